//! The finished tree's arrays, put together from the parts built in parallel: depth first, with
//! the empty leaves that are right children gathered at the end of the node array, so that the
//! traversal knows them for empty from their index alone, without loading them (half of the
//! empty-space cut-offs leave one). Every node is copied once, straight to its final place.
//!
//! The layout rules still hold: a left child is the next node, and a right child comes after
//! its sibling's whole subtree (or in the tail, when it is an empty leaf).

use super::Subtree;
use crate::geometry::{Aabb, Axis};
use crate::kdtree::Node;

/// A tree built in parts: the nodes built in parallel keep their two children's arrays apart
/// until the whole tree is done, so that every node is copied into place once, at the end,
/// rather than once per parallel level above it (which took 10-14% of the dragon's build).
pub(super) enum Part {
    Whole(Whole),
    Split {
        axis: Axis,
        position: f32,
        /// Final index of this node, once planned.
        at: u32,
        children: Box<[Part; 2]>,
    },
}

/// A part built in one piece.
pub(super) struct Whole {
    tree: Subtree,
    /// Per node, whether it is an empty right leaf that goes to the tail; set by the plan.
    to_tail: Flags,
    /// Where the part's first kept node and its first tail node go, counted from the start of
    /// the kept nodes and of the tail; set by the plan.
    kept_at: u32,
    tail_at: u32,
}

/// The tree's final arrays.
pub(crate) struct Layout {
    pub nodes: Vec<Node>,
    pub bounds: Vec<Aabb>,
    pub indices: Vec<u32>,
    /// Index of the first of the empty right leaves, which are stored last; `u32::MAX` when
    /// there are none.
    pub empty_tail: u32,
}

/// Running counts of the plan: kept nodes and tail nodes placed so far.
#[derive(Default)]
struct Counts {
    kept: u32,
    tail: u32,
}

impl Part {
    pub fn whole(tree: Subtree) -> Part {
        Part::Whole(Whole { tree, to_tail: Flags::default(), kept_at: 0, tail_at: 0 })
    }

    pub fn split(axis: Axis, position: f32, left: Part, right: Part) -> Part {
        Part::Split { axis, position, at: 0, children: Box::new([left, right]) }
    }

    fn index_count(&self) -> usize {
        match self {
            Part::Whole(w) => w.tree.indices.len(),
            Part::Split { children, .. } => children.iter().map(Part::index_count).sum(),
        }
    }

    /// The whole tree, copied out of its parts one array at a time (nodes, then bounds, then
    /// indices), each part's array freed as soon as it is copied: only one output array is
    /// filled on top of the parts at any time, which keeps the build's peak memory down.
    pub fn assemble(mut self) -> Layout {
        let mut counts = Counts::default();
        self.plan(false, &mut counts);
        let (kept, total) = (counts.kept, counts.kept + counts.tail);
        let mut nodes = Vec::with_capacity(total as usize);
        let mut tail = Vec::with_capacity(counts.tail as usize);
        self.take_nodes(&mut nodes, &mut tail, kept, &mut 0);
        debug_assert_eq!((nodes.len(), tail.len()), (kept as usize, counts.tail as usize));
        nodes.extend(tail);
        let mut bounds = Vec::with_capacity(total as usize);
        self.take_bounds(&mut bounds);
        bounds.resize(total as usize, Aabb::EMPTY); // the tail's leaves are empty
        let mut indices = Vec::with_capacity(self.index_count());
        self.take_indices(&mut indices);
        let empty_tail = if counts.tail == 0 { u32::MAX } else { kept };
        Layout { nodes, bounds, indices, empty_tail }
    }

    /// Decides where every node goes, in depth-first order: the part's place among the kept
    /// nodes and in the tail, and which of its nodes go to the tail. `is_right`: the part's
    /// root is the right child of the node above it.
    fn plan(&mut self, is_right: bool, counts: &mut Counts) {
        match self {
            Part::Whole(w) => {
                w.to_tail = to_tail(&w.tree.nodes, is_right);
                let to_tail_count = w.to_tail.count() as u32;
                (w.kept_at, w.tail_at) = (counts.kept, counts.tail);
                counts.kept += w.tree.nodes.len() as u32 - to_tail_count;
                counts.tail += to_tail_count;
            }
            Part::Split { at, children, .. } => {
                *at = counts.kept;
                counts.kept += 1;
                children[0].plan(false, counts);
                children[1].plan(true, counts);
            }
        }
    }

    /// Final index of the part's root (`kept`: the number of kept nodes, where the tail starts).
    fn root_index(&self, kept: u32) -> u32 {
        match self {
            Part::Whole(w) if w.to_tail.get(0) => kept + w.tail_at,
            Part::Whole(w) => w.kept_at,
            Part::Split { at, .. } => *at,
        }
    }

    /// Appends the part's kept nodes to `out` and its empty right leaves to `tail`, child and
    /// index references moved to their final values (`index_offset`: the indices of the parts
    /// before this one).
    fn take_nodes(&mut self, out: &mut Vec<Node>, tail: &mut Vec<Node>, kept: u32, index_offset: &mut u32) {
        match self {
            Part::Whole(w) => {
                let (mut next_kept, mut next_tail) = (w.kept_at, kept + w.tail_at);
                let final_index: Vec<u32> = (0..w.tree.nodes.len())
                    .map(|i| {
                        let slot = if w.to_tail.get(i) { &mut next_tail } else { &mut next_kept };
                        *slot += 1;
                        *slot - 1
                    })
                    .collect();
                for (i, n) in std::mem::take(&mut w.tree.nodes).into_iter().enumerate() {
                    let n = if n.is_leaf() {
                        Node::leaf(n.first() + *index_offset, n.count())
                    } else {
                        Node::internal(n.axis(), n.split(), final_index[n.right_child() as usize])
                    };
                    if w.to_tail.get(i) { tail.push(n) } else { out.push(n) }
                }
                *index_offset += w.tree.indices.len() as u32;
            }
            Part::Split { axis, position, at, children } => {
                debug_assert_eq!(out.len(), *at as usize);
                out.push(Node::internal(*axis, *position, children[1].root_index(kept)));
                children[0].take_nodes(out, tail, kept, index_offset);
                children[1].take_nodes(out, tail, kept, index_offset);
            }
        }
    }

    /// Appends the bounds of the part's kept nodes to `out` (those of the tail's leaves are
    /// empty) and returns the bounds of its root.
    fn take_bounds(&mut self, out: &mut Vec<Aabb>) -> Aabb {
        match self {
            Part::Whole(w) => {
                let bounds = std::mem::take(&mut w.tree.bounds);
                let root_bounds = bounds[0];
                out.extend(bounds.into_iter().enumerate().filter(|(i, _)| !w.to_tail.get(*i)).map(|(_, b)| b));
                root_bounds
            }
            Part::Split { children, .. } => {
                let me = out.len();
                out.push(Aabb::EMPTY);
                let bounds = children[0].take_bounds(out).union(&children[1].take_bounds(out));
                out[me] = bounds;
                bounds
            }
        }
    }

    /// Appends the part's primitive indices to `out`.
    fn take_indices(&mut self, out: &mut Vec<u32>) {
        match self {
            Part::Whole(w) => out.extend(std::mem::take(&mut w.tree.indices)),
            Part::Split { children, .. } => children.iter_mut().for_each(|c| c.take_indices(out)),
        }
    }
}

/// Which nodes of a depth-first subtree are empty leaves that are right children (`is_right`:
/// its root is one too, when it is an empty leaf).
fn to_tail(nodes: &[Node], is_right: bool) -> Flags {
    let is_empty_leaf = |n: &Node| n.is_leaf() && n.count() == 0;
    let mut to_tail = Flags::new(nodes.len());
    for n in nodes.iter().filter(|n| !n.is_leaf()) {
        let r = n.right_child() as usize;
        if is_empty_leaf(&nodes[r]) {
            to_tail.set(r);
        }
    }
    if is_right && is_empty_leaf(&nodes[0]) {
        to_tail.set(0);
    }
    to_tail
}

/// One bit per node: the flags of every part are alive at once while the tree is assembled,
/// at the build's peak memory.
#[derive(Default)]
struct Flags(Vec<u64>);

impl Flags {
    fn new(len: usize) -> Flags {
        Flags(vec![0; len.div_ceil(64)])
    }

    fn set(&mut self, i: usize) {
        self.0[i / 64] |= 1 << (i % 64);
    }

    fn get(&self, i: usize) -> bool {
        self.0[i / 64] >> (i % 64) & 1 == 1
    }

    fn count(&self) -> usize {
        self.0.iter().map(|w| w.count_ones() as usize).sum()
    }
}
