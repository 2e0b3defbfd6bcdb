//! Geometry: vectors, axis-aligned boxes, rays and the watertight ray/triangle test.
//!
//! Everything above this layer (mesh loading, the kd-tree, the tools) is built from these types.

mod aabb;
mod ray;
mod triangle;

pub use aabb::{Aabb, PlaneAreas};
pub use glam::Vec3;
pub use ray::{Hit, Ray};
pub(crate) use triangle::axis_permutation;
#[cfg(test)]
pub(crate) use triangle::test_coordinates;
#[cfg(test)]
pub(crate) use triangle::undecided_in_f32;
pub(crate) use triangle::{DET_ERROR, edge_in_f64, intersect_in_f64};
pub use triangle::{PreparedRay, Triangle, TriangleHit, TriangleLanes};

/// One of the three coordinate axes.
pub type Axis = usize;

/// The three axes in order, for loops over `x`, `y` and `z`.
pub const AXES: [Axis; 3] = [0, 1, 2];

/// Name of an axis as used in labels and messages (`x`, `y` or `z`).
pub fn axis_name(axis: Axis) -> char {
    ['x', 'y', 'z'][axis]
}
