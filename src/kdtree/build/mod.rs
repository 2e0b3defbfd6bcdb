//! Building the tree: the recursion shared by all strategies, leaf creation and the
//! depth-first node layout. How a node's split is found, and how its triangles are handed to
//! its children, lives in the strategy modules behind [`NodeWork`]:
//! `planes` (uniform samples and end points over plain reference lists) and `sweep`
//! (the O(N log N) event sweep with perfect splits).

mod assemble;
mod planes;
mod sweep;

pub(crate) use assemble::Layout;

pub(crate) use planes::{Candidates, PrimList};
pub(crate) use sweep::EventNode;

use super::cost::SahCost;
use super::{BuildConfig, Node};
use crate::geometry::{Aabb, Axis, Triangle};
use assemble::Part;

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
    /// Where triangles lying in the plane go (the event sweep picks the cheaper side).
    pub planar_left: bool,
    /// Triangles on each side.
    pub n_left: usize,
    pub n_right: usize,
}

impl Split {
    /// True for an empty-space cut-off: one side gets nothing, the other everything. Its
    /// triangles' boxes lie inside the non-empty child already, so they move there unchanged.
    pub fn is_cut_off(&self) -> bool {
        self.n_left == 0 || self.n_right == 0
    }
}

/// The triangles of one node in the form a strategy works on.
pub(crate) trait NodeWork: Sized + Send {
    /// Number of triangles in the node.
    fn len(&self) -> usize;
    /// The cheapest admissible split, whatever its cost relative to a leaf.
    fn find_split(&self, builder: &Builder, cell: &Aabb) -> Option<Split>;
    /// Hands the triangles to the two children.
    fn split(self, builder: &Builder, split: &Split, left_cell: &Aabb, right_cell: &Aabb) -> (Self, Self);
    /// Triangle indices of the node, for a leaf.
    fn triangles(&self) -> Vec<u32>;
}

/// Which side(s) of the plane `axis = position` a reference with box `[lo, hi]` goes to.
///
/// A box touching the plane from one side stays on that side; a box lying in the plane goes
/// left. Every strategy counts and partitions with this one rule, so counts and children agree.
#[inline]
pub(crate) fn sides(lo: f32, hi: f32, position: f32) -> (bool, bool) {
    (lo < position || (lo == position && hi == position), hi > position)
}

/// Nodes, bounds and indices of a (sub)tree laid out depth first.
#[derive(Default)]
pub(crate) struct Subtree {
    pub nodes: Vec<Node>,
    pub bounds: Vec<Aabb>,
    pub indices: Vec<u32>,
}

/// Nodes with at least this many references build their two children in parallel, as parts
/// of their own (dozens of tasks for a million triangles).
const PARALLEL_MIN_PRIMS: usize = 32 * 1024;

/// State shared by the whole build.
pub(crate) struct Builder<'a> {
    pub triangles: &'a [Triangle],
    pub config: BuildConfig,
    pub cost: SahCost,
    pub levels: u32,
}

impl<'a> Builder<'a> {
    pub fn new(triangles: &'a [Triangle], config: &BuildConfig, usable: usize) -> Builder<'a> {
        Builder { triangles, config: *config, cost: SahCost::new(config), levels: config.levels_for(usable) }
    }

    /// Builds the whole tree over `work` inside `cell`.
    pub fn build<W: NodeWork>(&self, cell: Aabb, work: W) -> Layout {
        self.part(cell, work, 0).assemble()
    }

    /// The subtree of a node: its two children built in parallel, each as a part of its own,
    /// when the node is big; otherwise built in one piece.
    fn part<W: NodeWork>(&self, cell: Aabb, work: W, depth: u32) -> Part {
        let mut out = Subtree::default();
        if work.len() < PARALLEL_MIN_PRIMS {
            self.build_node(&mut out, cell, work, depth);
            return Part::whole(out);
        }
        match self.divide(cell, work, depth) {
            Err(work) => {
                self.make_leaf(&mut out, work.triangles());
                Part::whole(out)
            }
            Ok((split, [(left_cell, left), (right_cell, right)])) => {
                let (left, right) =
                    rayon::join(|| self.part(left_cell, left, depth + 1), || self.part(right_cell, right, depth + 1));
                Part::split(split.axis, split.position, left, right)
            }
        }
    }

    /// The node's split with each child's cell and triangles, or the node's triangles back
    /// when it becomes a leaf.
    fn divide<W: NodeWork>(&self, cell: Aabb, work: W, depth: u32) -> Result<(Split, [(Aabb, W); 2]), W> {
        let Some(split) = self.choose_split(&cell, &work, depth) else {
            return Err(work);
        };
        let (left_cell, right_cell) = cell.split(split.axis, split.position);
        let (left, right) = work.split(self, &split, &left_cell, &right_cell);
        Ok((split, [(left_cell, left), (right_cell, right)]))
    }

    fn build_node<W: NodeWork>(&self, out: &mut Subtree, cell: Aabb, work: W, depth: u32) {
        let (split, [(left_cell, left), (right_cell, right)]) = match self.divide(cell, work, depth) {
            Ok(divided) => divided,
            Err(work) => return self.make_leaf(out, work.triangles()),
        };
        let me = out.nodes.len();
        out.nodes.push(Node::leaf(0, 0)); // placeholder until the right child's index is known
        out.bounds.push(Aabb::EMPTY);
        self.build_node(out, left_cell, left, depth + 1);
        let right_index = out.nodes.len();
        self.build_node(out, right_cell, right, depth + 1);
        out.nodes[me] = Node::internal(split.axis, split.position, right_index as u32);
        out.bounds[me] = out.bounds[me + 1].union(&out.bounds[right_index]);
    }

    /// The cheapest split of the node, or `None` when it should become a leaf.
    fn choose_split<W: NodeWork>(&self, cell: &Aabb, work: &W, depth: u32) -> Option<Split> {
        let n = work.len();
        if n <= self.config.min_triangles as usize || depth + 1 >= self.levels || cell.surface_area() <= 0.0 {
            return None;
        }
        let split = work.find_split(self, cell)?;
        (split.cost < self.cost.leaf(n)).then_some(split)
    }

    fn make_leaf(&self, out: &mut Subtree, mut triangles: Vec<u32>) {
        // Ascending order keeps leaves identical however the build was scheduled.
        triangles.sort_unstable();
        let first = out.indices.len() as u32;
        let bounds = triangles.iter().fold(Aabb::EMPTY, |b, &t| b.union(&self.triangles[t as usize].bounds()));
        out.nodes.push(Node::leaf(first, triangles.len() as u32));
        out.indices.extend(triangles);
        out.bounds.push(bounds);
    }

    /// True when a split with these counts is allowed at all.
    #[inline]
    ///
    /// A split must leave each child with fewer triangles than the parent, so that the build
    /// always makes progress. The one exception is an empty-space cut-off (allowed only with
    /// `allow_empty_leaves`): one child is empty and the other keeps every triangle in a
    /// strictly smaller cell. Candidates lie strictly inside the cell and a cut-off leaves no
    /// candidate between the cell's new face and the geometry on that side, so at most two
    /// cut-offs per axis can follow each other before a real split or a leaf.
    pub fn admissible(&self, n: usize, n_left: usize, n_right: usize) -> bool {
        if n_left == 0 || n_right == 0 {
            return self.config.allow_empty_leaves && n_left.max(n_right) == n;
        }
        n_left < n && n_right < n
    }
}
