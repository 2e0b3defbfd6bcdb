//! The finished tree's arrays, put together from the parts built in parallel: depth first, with
//! the empty leaves that are right children gathered at the end of the node array, so that the
//! traversal knows them for empty from their index alone, without loading them (half of the
//! empty-space cut-offs leave one). Every node is copied once, straight to its final place.
//!
//! The layout rules still hold: a left child is the next node, and a right child comes after
//! its sibling's whole subtree (or in the tail, when it is an empty leaf).

use std::mem::MaybeUninit;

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
    /// the kept nodes and of the tail, and where its first index goes; set by the plan.
    kept_at: u32,
    tail_at: u32,
    index_at: u32,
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

/// Running counts of the plan: kept nodes, tail nodes and indices placed so far.
#[derive(Default, Clone, Copy)]
struct Counts {
    kept: u32,
    tail: u32,
    indices: u32,
}

impl Part {
    pub fn whole(tree: Subtree) -> Part {
        Part::Whole(Whole { tree, to_tail: Flags::default(), kept_at: 0, tail_at: 0, index_at: 0 })
    }

    pub fn split(axis: Axis, position: f32, left: Part, right: Part) -> Part {
        Part::Split { axis, position, at: 0, children: Box::new([left, right]) }
    }

    /// The whole tree, copied out of its parts one array at a time (nodes, then bounds, then
    /// indices), each part's array freed as soon as it is copied: only one output array is
    /// filled on top of the parts at any time, which keeps the build's peak memory down. The
    /// parts are copied in parallel, each into its own range of the output, since the plan
    /// gives every part a contiguous range in each array.
    pub fn assemble(mut self) -> Layout {
        self.mark_tail(false);
        let mut counts = Counts::default();
        self.plan(&mut counts);
        let (kept, tail) = (counts.kept as usize, counts.tail as usize);
        let nodes = filled(kept + tail, |out| {
            let (kept_out, tail_out) = out.split_at_mut(kept);
            self.take_nodes(kept_out, tail_out, kept as u32);
        });
        let bounds = filled(kept + tail, |out| {
            let (kept_out, tail_out) = out.split_at_mut(kept);
            self.take_bounds(kept_out);
            tail_out.fill(MaybeUninit::new(Aabb::EMPTY)); // the tail's leaves are empty
        });
        let indices = filled(counts.indices as usize, |out| self.take_indices(out));
        let empty_tail = if tail == 0 { u32::MAX } else { kept as u32 };
        Layout { nodes, bounds, indices, empty_tail }
    }

    /// Marks, in every part, the empty right leaves that go to the tail (`is_right`: the
    /// part's root is the right child of the node above it).
    fn mark_tail(&mut self, is_right: bool) {
        match self {
            Part::Whole(w) => w.to_tail = to_tail(&w.tree.nodes, is_right),
            Part::Split { children, .. } => {
                let [left, right] = &mut **children;
                rayon::join(|| left.mark_tail(false), || right.mark_tail(true));
            }
        }
    }

    /// Decides where every part goes, in depth-first order: its place among the kept nodes,
    /// in the tail and in the index list.
    fn plan(&mut self, counts: &mut Counts) {
        match self {
            Part::Whole(w) => {
                let to_tail_count = w.to_tail.count() as u32;
                (w.kept_at, w.tail_at, w.index_at) = (counts.kept, counts.tail, counts.indices);
                counts.kept += w.tree.nodes.len() as u32 - to_tail_count;
                counts.tail += to_tail_count;
                counts.indices += w.tree.indices.len() as u32;
            }
            Part::Split { at, children, .. } => {
                *at = counts.kept;
                counts.kept += 1;
                children.iter_mut().for_each(|c| c.plan(counts));
            }
        }
    }

    /// Where the part's first kept node, tail node and index go (after the plan).
    fn first(&self) -> Counts {
        match self {
            Part::Whole(w) => Counts { kept: w.kept_at, tail: w.tail_at, indices: w.index_at },
            Part::Split { at, children, .. } => Counts { kept: *at, ..children[0].first() },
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

    /// Writes the part's kept nodes to `out` and its empty right leaves to `tail` (the part's
    /// ranges of the two, exactly), child and index references moved to their final values.
    fn take_nodes(&mut self, out: &mut [MaybeUninit<Node>], tail: &mut [MaybeUninit<Node>], kept: u32) {
        match self {
            Part::Whole(w) => {
                let nodes = std::mem::take(&mut w.tree.nodes);
                assert_eq!((out.len(), tail.len()), (nodes.len() - w.to_tail.count(), w.to_tail.count()));
                let (mut next_kept, mut next_tail) = (w.kept_at, kept + w.tail_at);
                let final_index: Vec<u32> = (0..nodes.len())
                    .map(|i| {
                        let slot = if w.to_tail.get(i) { &mut next_tail } else { &mut next_kept };
                        *slot += 1;
                        *slot - 1
                    })
                    .collect();
                let (mut out, mut tail) = (out.iter_mut(), tail.iter_mut());
                for (i, n) in nodes.into_iter().enumerate() {
                    let n = if n.is_leaf() {
                        Node::leaf(n.first() + w.index_at, n.count())
                    } else {
                        Node::internal(n.axis(), n.split(), final_index[n.right_child() as usize])
                    };
                    let slot = if w.to_tail.get(i) { tail.next() } else { out.next() };
                    slot.expect("the plan sized the ranges").write(n);
                }
            }
            Part::Split { axis, position, children, .. } => {
                let [left, right] = &mut **children;
                let right_first = right.first();
                out[0].write(Node::internal(*axis, *position, right.root_index(kept)));
                let left_first = left.first();
                let (left_out, right_out) = out[1..].split_at_mut((right_first.kept - left_first.kept) as usize);
                let (left_tail, right_tail) = tail.split_at_mut((right_first.tail - left_first.tail) as usize);
                rayon::join(
                    || left.take_nodes(left_out, left_tail, kept),
                    || right.take_nodes(right_out, right_tail, kept),
                );
            }
        }
    }

    /// Writes the bounds of the part's kept nodes to `out` (its range, exactly; those of the
    /// tail's leaves are empty) and returns the bounds of its root.
    fn take_bounds(&mut self, out: &mut [MaybeUninit<Aabb>]) -> Aabb {
        match self {
            Part::Whole(w) => {
                let bounds = std::mem::take(&mut w.tree.bounds);
                assert_eq!(out.len(), bounds.len() - w.to_tail.count(), "the plan sized the range");
                let root_bounds = bounds[0];
                let kept = bounds.into_iter().enumerate().filter(|(i, _)| !w.to_tail.get(*i)).map(|(_, b)| b);
                for (slot, b) in out.iter_mut().zip(kept) {
                    slot.write(b);
                }
                root_bounds
            }
            Part::Split { children, .. } => {
                let [left, right] = &mut **children;
                let (me, rest) = out.split_first_mut().expect("a split part has a node");
                let (left_out, right_out) = rest.split_at_mut((right.first().kept - left.first().kept) as usize);
                let (l, r) = rayon::join(|| left.take_bounds(left_out), || right.take_bounds(right_out));
                let bounds = l.union(&r);
                me.write(bounds);
                bounds
            }
        }
    }

    /// Writes the part's primitive indices to `out` (its range, exactly).
    fn take_indices(&mut self, out: &mut [MaybeUninit<u32>]) {
        match self {
            Part::Whole(w) => {
                let indices = std::mem::take(&mut w.tree.indices);
                assert_eq!(indices.len(), out.len(), "the plan sized the range");
                for (slot, i) in out.iter_mut().zip(indices) {
                    slot.write(i);
                }
            }
            Part::Split { children, .. } => {
                let [left, right] = &mut **children;
                let (left_out, right_out) = out.split_at_mut((right.first().indices - left.first().indices) as usize);
                rayon::join(|| left.take_indices(left_out), || right.take_indices(right_out));
            }
        }
    }
}

/// A vector of `len` items, every one of them written by `fill` (which must write the whole
/// slice it is given; the callers assert that their ranges are exactly the plan's sizes).
fn filled<T>(len: usize, fill: impl FnOnce(&mut [MaybeUninit<T>])) -> Vec<T> {
    let mut v = Vec::with_capacity(len);
    fill(&mut v.spare_capacity_mut()[..len]);
    // SAFETY: `fill` wrote all `len` items: every part writes exactly its range (asserted
    // where the items are written), and the parts' ranges tile the output.
    unsafe { v.set_len(len) };
    v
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
