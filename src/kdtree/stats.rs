//! Tree statistics: shape, memory and the SAH cost of the whole tree.

use super::{KdTree, Node, SahCost};
use crate::geometry::Aabb;
use serde::Serialize;

/// Figures describing a built tree (what `kdray info` prints).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TreeStats {
    /// Triangles in the mesh (zero-area ones included).
    pub triangles: usize,
    /// Nodes in the tree.
    pub nodes: usize,
    /// Leaves in the tree.
    pub leaves: usize,
    /// Leaves without triangles.
    pub empty_leaves: usize,
    /// Edges from the root to the deepest leaf (a single leaf has depth 0).
    pub depth: u32,
    /// Mean depth of the leaves.
    pub avg_leaf_depth: f64,
    /// Mean number of triangles per leaf.
    pub avg_leaf_triangles: f64,
    /// Largest number of triangles in one leaf.
    pub max_leaf_triangles: usize,
    /// Length of the primitive-index list.
    pub indices: usize,
    /// Expected cost of a ray query by the surface-area heuristic, relative to the root cell.
    pub sah_cost: f64,
    /// Bytes per node (always 8).
    pub node_bytes: usize,
    /// Bytes used by nodes, node bounds, the index list and the leaves' triangle copies.
    pub memory_bytes: usize,
    /// Seconds the build took.
    pub build_s: f64,
}

impl KdTree {
    /// Computes the statistics of this tree.
    pub fn stats(&self) -> TreeStats {
        let cost = SahCost::new(&self.config);
        let root_area = self.root_box.surface_area();
        let mut s = TreeStats {
            triangles: self.triangles.len(),
            nodes: self.nodes.len(),
            leaves: 0,
            empty_leaves: 0,
            depth: 0,
            avg_leaf_depth: 0.0,
            avg_leaf_triangles: 0.0,
            max_leaf_triangles: 0,
            indices: self.indices.len(),
            sah_cost: 0.0,
            node_bytes: std::mem::size_of::<Node>(),
            memory_bytes: self.nodes.len() * std::mem::size_of::<Node>()
                + self.bounds.len() * std::mem::size_of::<Aabb>()
                + self.indices.len() * std::mem::size_of::<u32>()
                + self.leaf_rows.bytes(),
            build_s: self.build_seconds,
        };
        let mut depth_sum = 0u64;
        self.walk_cells(|_, node, depth, cell| {
            let weight = if root_area > 0.0 { cell.surface_area() / root_area } else { 1.0 };
            if node.is_leaf() {
                let n = node.count() as usize;
                s.leaves += 1;
                s.empty_leaves += (n == 0) as usize;
                s.depth = s.depth.max(depth);
                s.max_leaf_triangles = s.max_leaf_triangles.max(n);
                depth_sum += depth as u64;
                s.sah_cost += weight * cost.leaf(n);
            } else {
                s.sah_cost += weight * cost.traversal();
            }
        });
        s.avg_leaf_depth = depth_sum as f64 / s.leaves as f64;
        s.avg_leaf_triangles = s.indices as f64 / s.leaves as f64;
        s
    }

    /// Calls `f(index, node, depth, cell)` for every node, parents before children, where
    /// `cell` is the node's region of space (the root box cut by the splits above it).
    pub fn walk_cells(&self, mut f: impl FnMut(usize, &Node, u32, &Aabb)) {
        let mut stack = vec![(0usize, 0u32, self.root_box)];
        while let Some((i, depth, cell)) = stack.pop() {
            let node = &self.nodes[i];
            f(i, node, depth, &cell);
            if !node.is_leaf() {
                let (l, r) = cell.split(node.axis(), node.split());
                stack.push((node.right_child() as usize, depth + 1, r));
                stack.push((i + 1, depth + 1, l));
            }
        }
    }
}
