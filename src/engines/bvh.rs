//! The `bvh` crate: a binary BVH with its binned SAH builder (`build_par`, on rayon).
//!
//! The crate's traversals only return candidate shapes whose boxes the ray meets; each
//! candidate is tested with kdray's watertight test. For the closest hit the best-first
//! iterator (`nearest_traverse_iterator`) is used: it returns leaves in order of the distance
//! at which the ray enters their boxes, so the search can stop as soon as a leaf starts beyond
//! the best hit. That is much faster than testing every candidate of the plain iterator.
//!
//! Known limits, inherited from the crate: its ray/box test works on `[0, inf)` and ignores
//! `tmin`/`tmax`, so a ray with `tmin < 0` would miss hits behind its origin (the benchmark's
//! rays all start at `tmin = 0`); and a ray lying exactly in the plane of a box face counts as
//! missing that box, which can lose hits of axis-aligned rays. Disagreements that this causes
//! are reported by the benchmark, not hidden.

use super::{Engine, test_candidate};
use crate::geometry::{Hit, PreparedRay, Ray, Triangle, Vec3};
use crate::mesh::Mesh;
use crate::query::Intersector;
use anyhow::Result;
use bvh::aabb::{Aabb, Bounded};
use bvh::bounding_hierarchy::{BHShape, BoundingHierarchy};
use bvh::bvh::Bvh;
use nalgebra::{Point3, Vector3};
use std::time::Instant;

/// One triangle as the crate sees it.
struct Shape {
    tri: Triangle,
    /// Index in the mesh.
    index: u32,
    /// The triangle's box, padded (see [`build`]).
    bounds: Aabb<f32, 3>,
    /// Where the crate put this shape in its tree (it asks us to store it).
    node: usize,
}

fn point(v: Vec3) -> Point3<f32> {
    Point3::new(v.x, v.y, v.z)
}

impl Bounded<f32, 3> for Shape {
    fn aabb(&self) -> Aabb<f32, 3> {
        self.bounds
    }
}

impl BHShape<f32, 3> for Shape {
    fn set_bh_node_index(&mut self, index: usize) {
        self.node = index;
    }
    fn bh_node_index(&self) -> usize {
        self.node
    }
}

/// The crate's BVH over the mesh's non-degenerate triangles.
pub struct BvhEngine {
    bvh: Bvh<f32, 3>,
    shapes: Vec<Shape>,
    triangles: Vec<Triangle>,
}

/// Builds the engine on the current rayon pool.
pub fn build(mesh: &Mesh, _threads: usize) -> Result<Engine> {
    let triangles: Vec<Triangle> = mesh.triangles().collect();
    // The crate's slab test is not error-bounded: a ray through a vertex that is a box corner
    // can miss the box by an ulp. Padding each box by a millionth of the scene's size (far
    // above the rounding error, far below any triangle) makes the test conservative.
    let pad = Vec3::splat(mesh.bounds().max_abs_coordinate().max(f32::MIN_POSITIVE) * 1e-6);
    // Zero-area triangles are left out, as in kdray: they can never be hit.
    let mut shapes: Vec<Shape> = (0..triangles.len() as u32)
        .filter(|&i| !triangles[i as usize].is_degenerate())
        .map(|i| {
            let (tri, b) = (triangles[i as usize], triangles[i as usize].bounds());
            Shape { tri, index: i, bounds: Aabb::with_bounds(point(b.min - pad), point(b.max + pad)), node: 0 }
        })
        .collect();
    let start = Instant::now();
    let bvh = Bvh::build_par(&mut shapes);
    let build_seconds = start.elapsed().as_secs_f64();
    Ok(Engine { name: "bvh", build_seconds, intersector: Box::new(BvhEngine { bvh, shapes, triangles }) })
}

/// The crate's ray for `ray`, built field by field: `Ray::new` would normalize the direction,
/// and keeping kdray's direction keeps the crate's box distances in kdray's units of `t`.
fn bvh_ray(ray: &Ray) -> bvh::ray::Ray<f32, 3> {
    let d = ray.direction;
    bvh::ray::Ray {
        origin: point(ray.origin),
        direction: Vector3::new(d.x, d.y, d.z),
        inv_direction: Vector3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z),
    }
}

impl Intersector for BvhEngine {
    fn closest_hit(&self, ray: &Ray) -> Option<Hit> {
        if !ray.is_valid() {
            return None;
        }
        let prepared = PreparedRay::new(ray);
        let query = bvh_ray(ray);
        let mut best: Option<Hit> = None;
        for shape in self.bvh.nearest_traverse_iterator(&query, &self.shapes) {
            if let Some(b) = best {
                // Leaves come in order of the distance at which the ray enters their (padded)
                // boxes: once one starts beyond the best hit, so do all the rest.
                let entry = query.intersection_slice_for_aabb(&shape.bounds).map_or(f32::INFINITY, |s| s.0);
                if entry > b.t {
                    break;
                }
            }
            let tmax = best.map_or(ray.tmax, |b| b.t);
            test_candidate(&prepared, &shape.tri, shape.index, ray.tmin, tmax, &mut best);
        }
        best
    }

    fn any_hit(&self, ray: &Ray) -> bool {
        if !ray.is_valid() {
            return false;
        }
        let prepared = PreparedRay::new(ray);
        let query = bvh_ray(ray);
        self.bvh
            .traverse_iterator(&query, &self.shapes)
            .any(|s| prepared.intersect(&s.tri, ray.tmin, ray.tmax).is_some())
    }

    fn triangle(&self, index: u32) -> Option<Triangle> {
        self.triangles.get(index as usize).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engines::testing::{check_against_brute, test_mesh};

    #[test]
    fn agrees_with_brute_force() {
        let mesh = test_mesh();
        check_against_brute(build(&mesh, 1).unwrap().intersector.as_ref(), &mesh, 0);
    }
}
