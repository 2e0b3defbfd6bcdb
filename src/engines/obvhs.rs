//! The `obvhs` crate's BVHs: a compressed wide BVH8 (CWBVH) and a binary BVH2, both built
//! with its PLOC builder and [`BvhBuildParams::medium_build`] (the preset its author describes
//! as "around the same build time as embree").
//!
//! obvhs calls back for every candidate primitive; the callback runs kdray's watertight test,
//! so any disagreement with kdray points at the traversal, not at the triangle test.
//!
//! Known difference, from obvhs 0.4's CWBVH node test (`cwbvh/node.rs`): it clamps the entry
//! distance of child boxes to an absolute `EPSILON = 1e-4` instead of the ray's `tmin`, so a
//! box the ray leaves before `t = 1e-4` is skipped, and hits that close to the origin can be
//! lost (diffuse bounces in a small mesh like the bunny, ~0.15 units across). The benchmark
//! reports these as disagreements; BVH2 has no such clamp.

use super::{Engine, test_candidate};
use crate::geometry::{Hit, PreparedRay, Ray, Triangle};
use crate::mesh::Mesh;
use crate::query::Intersector;
use anyhow::Result;
use glam_obvhs::Vec3A;
use obvhs::BvhBuildParams;
use obvhs::bvh2::Bvh2;
use obvhs::cwbvh::CwBvh;
use std::time::{Duration, Instant};

/// Which obvhs tree, with the triangles in the order its leaves refer to them.
enum Tree {
    Cwbvh(CwBvh),
    Bvh2(Bvh2),
}

/// An obvhs tree plus, per primitive slot of its leaves, the triangle and its mesh index.
pub struct ObvhsEngine {
    tree: Tree,
    /// `slots[i]` is what leaf slot `i` refers to (obvhs reorders primitives while building).
    slots: Vec<(Triangle, u32)>,
    triangles: Vec<Triangle>,
}

/// Builds the CWBVH engine.
pub fn build_cwbvh(mesh: &Mesh, _threads: usize) -> Result<Engine> {
    build(mesh, "obvhs-cwbvh", |tris| {
        let bvh = obvhs::cwbvh::builder::build_cwbvh_from_tris(tris, params(), &mut Duration::default());
        let order = bvh.primitive_indices.clone();
        (Tree::Cwbvh(bvh), order)
    })
}

/// Builds the BVH2 engine.
pub fn build_bvh2(mesh: &Mesh, _threads: usize) -> Result<Engine> {
    build(mesh, "obvhs-bvh2", |tris| {
        let bvh = obvhs::bvh2::builder::build_bvh2_from_tris(tris, params(), &mut Duration::default());
        let order = bvh.primitive_indices.clone();
        (Tree::Bvh2(bvh), order)
    })
}

fn params() -> BvhBuildParams {
    BvhBuildParams::medium_build()
}

/// Converts the mesh, times `make` (which returns the tree and its primitive order) and maps
/// the order back to mesh indices. The builder runs on the current rayon pool, so the thread
/// count is the caller's.
fn build(
    mesh: &Mesh,
    name: &'static str,
    make: impl FnOnce(&[obvhs::triangle::Triangle]) -> (Tree, Vec<u32>),
) -> Result<Engine> {
    let triangles: Vec<Triangle> = mesh.triangles().collect();
    // Zero-area triangles are left out, as in kdray: they can never be hit, and rounding
    // could make the watertight test report one.
    let ids: Vec<u32> = (0..triangles.len() as u32).filter(|&i| !triangles[i as usize].is_degenerate()).collect();
    let input: Vec<obvhs::triangle::Triangle> = ids.iter().map(|&i| convert(&triangles[i as usize])).collect();
    let start = Instant::now();
    let (tree, order) = make(&input);
    let build_seconds = start.elapsed().as_secs_f64();
    let slots = order.iter().map(|&p| (triangles[ids[p as usize] as usize], ids[p as usize])).collect();
    Ok(Engine { name, build_seconds, intersector: Box::new(ObvhsEngine { tree, slots, triangles }) })
}

fn convert(t: &Triangle) -> obvhs::triangle::Triangle {
    let v = |p: crate::geometry::Vec3| Vec3A::new(p.x, p.y, p.z);
    obvhs::triangle::Triangle { v0: v(t.a), v1: v(t.b), v2: v(t.c) }
}

fn obvhs_ray(ray: &Ray) -> obvhs::ray::Ray {
    let v = |p: crate::geometry::Vec3| Vec3A::new(p.x, p.y, p.z);
    obvhs::ray::Ray::new(v(ray.origin), v(ray.direction), ray.tmin, ray.tmax)
}

impl Intersector for ObvhsEngine {
    fn closest_hit(&self, ray: &Ray) -> Option<Hit> {
        if !ray.is_valid() {
            return None;
        }
        let prepared = PreparedRay::new(ray);
        let mut best = None;
        // The callback tests with obvhs's current `tmax` (the best `t` so far, inclusive, so
        // that ties are seen) and returns `t` only for a better hit, which shrinks `tmax`.
        let mut test = |r: &obvhs::ray::Ray, slot: usize| {
            let (tri, index) = self.slots[slot];
            test_candidate(&prepared, &tri, index, r.tmin, r.tmax, &mut best)
        };
        let mut hit = obvhs::ray::RayHit::none();
        match &self.tree {
            Tree::Cwbvh(b) => b.ray_traverse(obvhs_ray(ray), &mut hit, &mut test),
            Tree::Bvh2(b) => b.ray_traverse(obvhs_ray(ray), &mut hit, &mut test),
        };
        best
    }

    fn any_hit(&self, ray: &Ray) -> bool {
        if !ray.is_valid() {
            return false;
        }
        let prepared = PreparedRay::new(ray);
        // obvhs stops at the first callback value below `tmax`; -inf is below any `tmax`,
        // including a hit exactly at `tmax`, which kdray's closed range accepts.
        let test = |r: &obvhs::ray::Ray, slot: usize| {
            let tri = &self.slots[slot].0;
            if prepared.intersect(tri, r.tmin, r.tmax).is_some() { f32::NEG_INFINITY } else { f32::INFINITY }
        };
        let missed = match &self.tree {
            Tree::Cwbvh(b) => b.ray_traverse_miss(obvhs_ray(ray), test),
            Tree::Bvh2(b) => b.ray_traverse_miss(obvhs_ray(ray), test),
        };
        !missed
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
    fn cwbvh_agrees_with_brute_force() {
        let mesh = test_mesh();
        check_against_brute(build_cwbvh(&mesh, 1).unwrap().intersector.as_ref(), &mesh, 0);
    }

    #[test]
    fn bvh2_agrees_with_brute_force() {
        let mesh = test_mesh();
        check_against_brute(build_bvh2(&mesh, 1).unwrap().intersector.as_ref(), &mesh, 0);
    }
}
