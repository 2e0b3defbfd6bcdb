//! Competitor ray-tracing engines behind one interface, so `kdray bench` drives every one of
//! them the same way: each implements [`Intersector`] and reports the mesh's triangle index.
//!
//! Each engine sits behind a cargo feature that is off by default, so the default build needs
//! neither extra crates nor system libraries:
//!
//! | feature  | engines                 | what it is                                          |
//! |----------|-------------------------|-----------------------------------------------------|
//! | `embree` | `embree`                | Embree 3 (system `libembree3`), high-quality BVH     |
//! | `obvhs`  | `obvhs-cwbvh`, `obvhs-bvh2` | the `obvhs` crate: compressed wide BVH8 and BVH2 |
//! | `bvh`    | `bvh`                   | the `bvh` crate: binary SAH BVH                      |
//!
//! The BVH crates only find candidate triangles; the engines here test those with kdray's own
//! watertight [`crate::geometry::PreparedRay`] and the [`crate::geometry::Hit::beats`] tie rule,
//! so they measure the acceleration structure and should agree with kdray exactly. Embree uses
//! its own triangle test, so it may differ from kdray at edges and in the last bits of `t`.

#[cfg(feature = "bvh")]
pub mod bvh;
#[cfg(feature = "embree")]
pub mod embree;
#[cfg(feature = "obvhs")]
pub mod obvhs;

use crate::geometry::{Hit, PreparedRay, Triangle};
use crate::mesh::Mesh;
use crate::query::Intersector;
use anyhow::Result;

/// A built engine, ready for queries.
pub struct Engine {
    /// Name printed in tables, e.g. `embree`.
    pub name: &'static str,
    /// Seconds the acceleration structure took to build (what the engine itself timed, where
    /// it can separate that from copying the mesh in).
    pub build_seconds: f64,
    /// The queries.
    pub intersector: Box<dyn Intersector>,
}

/// Builds an engine over a mesh, using `threads` threads where the engine lets us choose.
pub type BuildFn = fn(mesh: &Mesh, threads: usize) -> Result<Engine>;

/// Every competitor compiled in, by name, in the order the benchmark runs them.
/// Adding an engine is one line here.
pub fn competitors() -> Vec<(&'static str, BuildFn)> {
    #[allow(unused_mut)] // empty when no feature is on
    let mut list: Vec<(&'static str, BuildFn)> = Vec::new();
    #[cfg(feature = "embree")]
    list.push(("embree", embree::build));
    #[cfg(feature = "obvhs")]
    list.push(("obvhs-cwbvh", obvhs::build_cwbvh));
    #[cfg(feature = "obvhs")]
    list.push(("obvhs-bvh2", obvhs::build_bvh2));
    #[cfg(feature = "bvh")]
    list.push(("bvh", bvh::build));
    list
}

/// One candidate of a closest-hit search: tests `tri` (mesh index `index`) in `[tmin, tmax]`
/// and keeps it in `best` when it wins by [`Hit::beats`]. Returns the hit's `t` when `best`
/// changed, else `+inf`, which is what the BVH crates' callbacks expect.
#[allow(dead_code)] // unused when no BVH crate feature is on
#[inline(always)]
pub(crate) fn test_candidate(
    prepared: &PreparedRay,
    tri: &Triangle,
    index: u32,
    tmin: f32,
    tmax: f32,
    best: &mut Option<Hit>,
) -> f32 {
    match prepared.intersect(tri, tmin, tmax) {
        Some(h) if Hit::beats(h.t, index, best) => {
            *best = Some(Hit { triangle: index, t: h.t, u: h.u, v: h.v });
            h.t
        }
        _ => f32::INFINITY,
    }
}

/// Shared correctness check for the engine tests: rays over a small mesh answered by an
/// engine and by [`crate::brute::BruteForce`].
#[cfg(test)]
pub(crate) mod testing {
    use crate::brute::BruteForce;
    use crate::geometry::{Ray, Triangle, Vec3};
    use crate::mesh::Mesh;
    use crate::query::Intersector;
    use crate::tools::rays::{RayKind, generate};

    /// A closed, bumpy mesh with shared edges: a sphere-like grid with triangles of very
    /// different sizes, which exercises both deep trees and edge cases.
    pub fn test_mesh() -> Mesh {
        let (rings, segments) = (24u32, 32u32);
        let mut positions = Vec::new();
        for r in 0..=rings {
            let theta = std::f32::consts::PI * r as f32 / rings as f32;
            for s in 0..segments {
                let phi = std::f32::consts::TAU * s as f32 / segments as f32;
                let radius = 1.0 + 0.2 * (3.0 * phi).sin() * (2.0 * theta).sin();
                positions.push(Vec3::new(theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin()) * radius);
            }
        }
        let mut indices = Vec::new();
        for r in 0..rings {
            for s in 0..segments {
                let a = r * segments + s;
                let b = r * segments + (s + 1) % segments;
                let (c, d) = (a + segments, b + segments);
                indices.push([a, b, d]);
                indices.push([a, d, c]);
            }
        }
        // A free-standing quad in front, so that some rays hit two separate surfaces.
        let base = positions.len() as u32;
        let quad = [Triangle::new(Vec3::new(-2.0, -2.0, 1.6), Vec3::new(0.0, -2.0, 1.6), Vec3::new(0.0, 0.0, 1.6))];
        for t in quad {
            positions.extend([t.a, t.b, t.c]);
        }
        indices.push([base, base + 1, base + 2]);
        Mesh::new(positions, indices).unwrap()
    }

    /// Camera, random and diffuse rays over `mesh`.
    pub fn test_rays(mesh: &Mesh) -> Vec<Ray> {
        let oracle = BruteForce::new(mesh);
        let mut rays = Vec::new();
        for kind in [RayKind::Camera, RayKind::Random, RayKind::Diffuse] {
            rays.extend(generate(kind, &oracle, &mesh.bounds(), 1500, 11).unwrap());
        }
        rays
    }

    /// Counts rays where `engine` disagrees with brute force; panics on a disagreement unless
    /// `allowed` says how many foreign-triangle-test differences are acceptable.
    ///
    /// Closest hit agrees when both miss, or both hit the same triangle, or both hit at
    /// `|t - t_ref| <= 1e-4 t_ref` (another triangle at the same place: a shared edge).
    /// Any-hit agrees when it equals "the closest hit exists".
    pub fn check_against_brute(engine: &dyn Intersector, mesh: &Mesh, allowed: usize) -> usize {
        let oracle = BruteForce::new(mesh);
        let rays = test_rays(mesh);
        let want = oracle.intersect_all(&rays);
        let got = engine.intersect_all(&rays);
        let occluded = engine.occluded_all(&rays);
        let mut bad = Vec::new();
        for (i, (w, g)) in want.iter().zip(&got).enumerate() {
            let ok = match (w, g) {
                (None, None) => true,
                (Some(w), Some(g)) => w.triangle == g.triangle || (g.t - w.t).abs() <= 1e-4 * w.t,
                _ => false,
            };
            if !ok || occluded[i] != w.is_some() {
                bad.push((i, *w, *g, occluded[i]));
            }
        }
        assert!(
            bad.len() <= allowed,
            "{} of {} rays disagree with brute force, first: {:?}",
            bad.len(),
            rays.len(),
            &bad[..bad.len().min(5)]
        );
        assert!(want.iter().filter(|h| h.is_some()).count() > rays.len() / 4, "test rays should mostly hit");
        bad.len()
    }
}
