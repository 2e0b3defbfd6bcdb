//! The kd-tree: the 8-byte [`Node`], the build strategies and the traversal.
//!
//! ```
//! use kdray::geometry::{Ray, Triangle, Vec3};
//! use kdray::kdtree::{BuildConfig, KdTree};
//! use kdray::mesh::Mesh;
//!
//! let floor = Triangle::new(Vec3::new(-1.0, 0.0, -1.0), Vec3::new(1.0, 0.0, -1.0), Vec3::new(0.0, 0.0, 1.0));
//! let mesh = Mesh::from_triangles(&[floor]).unwrap();
//! let tree = KdTree::build(&mesh, &BuildConfig::default());
//! let hit = tree.intersect(&Ray::new(Vec3::new(0.0, 2.0, 0.0), Vec3::NEG_Y)).unwrap();
//! assert_eq!((hit.triangle, hit.t), (0, 2.0));
//! assert!(tree.occluded(&Ray::new(Vec3::new(0.0, 2.0, 0.0), Vec3::NEG_Y)));
//! ```

mod build;
mod config;
mod cost;
mod isa;
mod lanes;
mod leaf;
mod node;
mod packet;
mod start;
mod stats;
mod stream;
mod traverse;
#[cfg(target_arch = "x86_64")]
mod wide_walk;

pub use config::{BuildConfig, MAX_LEVELS, Strategy};
pub use cost::SahCost;
pub use isa::{Isa, query_isa, requested_isa};
pub use node::Node;
pub use packet::{PACKET_SIZE, is_coherent};
pub use stats::TreeStats;
pub(crate) use stream::{BATCH_CHUNK, ScatteredChooser};
pub use traverse::QueryStats;

use crate::geometry::{Aabb, Triangle};
use crate::mesh::Mesh;
use build::{Builder, EventNode, Prim, PrimList};
use leaf::LeafRows;
use rayon::prelude::*;
use std::time::Instant;

/// A kd-tree over the triangles of a mesh.
///
/// Nodes live in one array in depth-first order (left child of node `i` is node `i + 1`, and a
/// right child comes after its sibling's whole subtree), except that empty right leaves are
/// gathered at the end so the traversal can skip them by index;
/// `bounds[i]` is the box around every triangle referenced below node `i`; leaves point into
/// `indices`, the primitive-index list, so a triangle straddling a split is referenced from
/// several leaves. For the queries, each leaf also has a copy of its triangles and their mesh
/// indices, stored by row for the SIMD test of several triangles at once (`leaf.rs`): a
/// leaf's triangles are then one run of memory, where reading them through their indices cost
/// a cache miss each (the copies made single rays 1.15x to 1.3x faster on the dragon's
/// scattered rays; 40 bytes per reference, counted in [`TreeStats::memory_bytes`]).
#[derive(Clone, Debug)]
pub struct KdTree {
    nodes: Vec<Node>,
    bounds: Vec<Aabb>,
    indices: Vec<u32>,
    triangles: Vec<Triangle>,
    /// The leaves' triangles and mesh indices in leaf order, by row, so that a leaf's tests
    /// read one run of memory instead of an index and then a triangle elsewhere for each.
    leaf_rows: LeafRows,
    root_box: Aabb,
    /// Index of the first of the empty right leaves, which are stored last (the builder's
    /// assembly puts them there); `u32::MAX` when there are none.
    empty_tail: u32,
    /// Largest absolute coordinate of the root box, for the traversal's error bounds.
    scene_scale: f32,
    config: BuildConfig,
    build_seconds: f64,
}

/// A reference for every triangle that can be hit (zero-area ones are left out), in mesh
/// order. Collected at full length and then thinned: a parallel filter collects into pieces
/// and concatenates them, which took about twice as long on the dragon.
fn references(triangles: &[Triangle]) -> Vec<Prim> {
    const DEGENERATE: u32 = u32::MAX;
    let mut prims: Vec<Prim> = triangles
        .par_iter()
        .enumerate()
        .map(|(i, t)| Prim { tri: if t.is_degenerate() { DEGENERATE } else { i as u32 }, bounds: t.bounds() })
        .collect();
    prims.retain(|p| p.tri != DEGENERATE);
    prims
}

impl KdTree {
    /// Builds a tree over `mesh`. Zero-area triangles are left out (they can never be hit).
    ///
    /// # Panics
    /// If `config` fails [`BuildConfig::validate`], or the tree would exceed 2^30 nodes.
    pub fn build(mesh: &Mesh, config: &BuildConfig) -> KdTree {
        if let Err(e) = config.validate() {
            panic!("invalid build configuration: {e}");
        }
        let start = Instant::now();
        let triangles: Vec<Triangle> = (0..mesh.triangle_count()).into_par_iter().map(|i| mesh.triangle(i)).collect();
        let prims = references(&triangles);
        let root_box = prims.par_iter().map(|p| p.bounds).reduce(|| Aabb::EMPTY, |a, b| a.union(&b));
        let builder = Builder::new(&triangles, config, prims.len());
        let out = match config.strategy {
            Strategy::Sah => builder.build(root_box, EventNode::new(prims)),
            Strategy::Endpoints => {
                builder.build(root_box, PrimList { prims, candidates: build::Candidates::Endpoints })
            }
            Strategy::Uniform { samples } => {
                builder.build(root_box, PrimList { prims, candidates: build::Candidates::Uniform(samples) })
            }
        };
        let leaf_rows = LeafRows::new(&out.nodes, &out.indices, &triangles);
        KdTree {
            leaf_rows,
            nodes: out.nodes,
            bounds: out.bounds,
            empty_tail: out.empty_tail,
            indices: out.indices,
            root_box,
            scene_scale: root_box.max_abs_coordinate(),
            triangles,
            config: *config,
            build_seconds: start.elapsed().as_secs_f64(),
        }
    }

    /// The nodes in depth-first order; node 0 is the root.
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// Tight bounds of every node, same index as [`KdTree::nodes`].
    pub fn bounds(&self) -> &[Aabb] {
        &self.bounds
    }

    /// The primitive-index list the leaves point into.
    pub fn indices(&self) -> &[u32] {
        &self.indices
    }

    /// All triangles of the mesh, by mesh index (zero-area ones included but never referenced).
    pub fn triangles(&self) -> &[Triangle] {
        &self.triangles
    }

    /// Triangle indices referenced by leaf `node`.
    pub fn leaf_triangles(&self, node: usize) -> &[u32] {
        &self.indices[self.nodes[node].triangle_range()]
    }

    /// The box of the root cell: the bounds of all non-degenerate triangles.
    pub fn root_box(&self) -> Aabb {
        self.root_box
    }

    /// The configuration the tree was built with.
    pub fn config(&self) -> &BuildConfig {
        &self.config
    }

    /// Wall-clock seconds the build took.
    pub fn build_seconds(&self) -> f64 {
        self.build_seconds
    }
}
