//! Building the tree: the recursion shared by all strategies, leaf creation and the
//! depth-first node layout. How a node's split is chosen lives in the strategy modules.

mod planes;

use super::cost::SahCost;
use super::{BuildConfig, Node, Strategy};
use crate::geometry::{Aabb, Axis, Triangle};

/// A triangle reference inside a node: which triangle, and the part of its box inside the node.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Prim {
    pub tri: u32,
    pub bounds: Aabb,
}

/// A chosen split plane and its SAH cost.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Split {
    pub axis: Axis,
    pub position: f32,
    pub cost: f64,
}

/// Which side(s) of the plane `axis = position` a reference with box `[lo, hi]` goes to.
///
/// A box touching the plane from one side stays on that side; a box lying in the plane goes
/// left. Every strategy counts and partitions with this one rule, so counts and children agree.
#[inline]
pub(crate) fn sides(lo: f32, hi: f32, position: f32) -> (bool, bool) {
    (
        lo < position || (lo == position && hi == position),
        hi > position,
    )
}

/// Nodes, bounds and indices of a (sub)tree laid out depth first.
#[derive(Default)]
pub(crate) struct Subtree {
    pub nodes: Vec<Node>,
    pub bounds: Vec<Aabb>,
    pub indices: Vec<u32>,
}

impl Subtree {
    /// Appends `other`, moving its child and index references past what is already here.
    fn append(&mut self, other: Subtree) {
        let node_offset = self.nodes.len() as u32;
        let index_offset = self.indices.len() as u32;
        self.nodes.extend(
            other
                .nodes
                .into_iter()
                .map(|n| n.relocated(node_offset, index_offset)),
        );
        self.bounds.extend(other.bounds);
        self.indices.extend(other.indices);
    }
}

/// Nodes with at least this many references build their two children in parallel.
const PARALLEL_MIN_PRIMS: usize = 4096;

/// State shared by the whole build.
pub(crate) struct Builder<'a> {
    pub triangles: &'a [Triangle],
    pub config: BuildConfig,
    pub cost: SahCost,
    pub levels: u32,
}

impl<'a> Builder<'a> {
    pub fn new(triangles: &'a [Triangle], config: &BuildConfig, usable: usize) -> Builder<'a> {
        Builder {
            triangles,
            config: *config,
            cost: SahCost::new(config),
            levels: config.levels_for(usable),
        }
    }

    /// Builds the whole tree over `prims` inside `cell`.
    pub fn build(&self, cell: Aabb, prims: Vec<Prim>) -> Subtree {
        let mut out = Subtree::default();
        self.build_node(&mut out, cell, prims, 0);
        out
    }

    fn subtree(&self, cell: Aabb, prims: Vec<Prim>, depth: u32) -> Subtree {
        let mut out = Subtree::default();
        self.build_node(&mut out, cell, prims, depth);
        out
    }

    fn build_node(&self, out: &mut Subtree, cell: Aabb, prims: Vec<Prim>, depth: u32) {
        let split = self.choose_split(&cell, &prims, depth);
        let Some(split) = split else {
            self.make_leaf(out, &prims);
            return;
        };
        let (left_cell, right_cell) = cell.split(split.axis, split.position);
        let (left, right) = partition(&prims, split, &left_cell, &right_cell);
        drop(prims);
        let me = out.nodes.len();
        out.nodes.push(Node::leaf(0, 0)); // placeholder until the right child's index is known
        out.bounds.push(Aabb::EMPTY);
        let right_index = if left.len() + right.len() >= PARALLEL_MIN_PRIMS {
            let (l, r) = rayon::join(
                || self.subtree(left_cell, left, depth + 1),
                || self.subtree(right_cell, right, depth + 1),
            );
            out.append(l);
            let right_index = out.nodes.len();
            out.append(r);
            right_index
        } else {
            self.build_node(out, left_cell, left, depth + 1);
            let right_index = out.nodes.len();
            self.build_node(out, right_cell, right, depth + 1);
            right_index
        };
        out.nodes[me] = Node::internal(split.axis, split.position, right_index as u32);
        out.bounds[me] = out.bounds[me + 1].union(&out.bounds[right_index]);
    }

    /// The cheapest split of the node, or `None` when it should become a leaf.
    fn choose_split(&self, cell: &Aabb, prims: &[Prim], depth: u32) -> Option<Split> {
        let n = prims.len();
        if n <= self.config.min_triangles as usize
            || depth + 1 >= self.levels
            || cell.surface_area() <= 0.0
        {
            return None;
        }
        let split = match self.config.strategy {
            Strategy::Uniform { samples } => {
                planes::best_split(self, cell, prims, planes::Candidates::Uniform(samples))
            }
            Strategy::Endpoints | Strategy::Sah => {
                planes::best_split(self, cell, prims, planes::Candidates::Endpoints)
            }
        }?;
        (split.cost < self.cost.leaf(n)).then_some(split)
    }

    fn make_leaf(&self, out: &mut Subtree, prims: &[Prim]) {
        let first = out.indices.len() as u32;
        out.indices.extend(prims.iter().map(|p| p.tri));
        let bounds = prims.iter().fold(Aabb::EMPTY, |b, p| {
            b.union(&self.triangles[p.tri as usize].bounds())
        });
        out.nodes.push(Node::leaf(first, prims.len() as u32));
        out.bounds.push(bounds);
    }

    /// True when a split with these counts is allowed at all.
    #[inline]
    pub fn admissible(&self, n: usize, n_left: usize, n_right: usize) -> bool {
        n_left < n && n_right < n && (self.config.allow_empty_leaves || (n_left > 0 && n_right > 0))
    }

    /// SAH cost of splitting `cell` at `axis = position` with these counts.
    #[inline]
    pub fn split_cost(
        &self,
        cell: &Aabb,
        axis: Axis,
        position: f32,
        n_left: usize,
        n_right: usize,
    ) -> f64 {
        let (l, r) = cell.split(axis, position);
        self.cost.split(
            cell.surface_area(),
            l.surface_area(),
            r.surface_area(),
            n_left,
            n_right,
        )
    }
}

/// Splits the references of a node into those of its two children, clipping each box to its
/// child's cell. Order is kept, so leaves list triangles in a deterministic order.
fn partition(
    prims: &[Prim],
    split: Split,
    left_cell: &Aabb,
    right_cell: &Aabb,
) -> (Vec<Prim>, Vec<Prim>) {
    let mut left = Vec::with_capacity(prims.len() / 2 + 1);
    let mut right = Vec::with_capacity(prims.len() / 2 + 1);
    for p in prims {
        let (to_left, to_right) = sides(
            p.bounds.min[split.axis],
            p.bounds.max[split.axis],
            split.position,
        );
        if to_left {
            left.push(Prim {
                tri: p.tri,
                bounds: p.bounds.intersection(left_cell),
            });
        }
        if to_right {
            right.push(Prim {
                tri: p.tri,
                bounds: p.bounds.intersection(right_cell),
            });
        }
    }
    (left, right)
}
