//! Competitor ray-tracing engines behind one interface, so `kdray bench` drives every one of
//! them the same way: each implements [`Intersector`] and reports the mesh's triangle index.
//!
//! Each engine sits behind a cargo feature that is off by default, so the default build needs
//! neither extra crates nor system libraries:
//!
//! | feature  | engines                 | what it is                                          |
//! |----------|-------------------------|-----------------------------------------------------|
//! | `embree` | `embree`, `embree-robust` | Embree 3 (system `libembree3`), high-quality BVH, default and `RTC_SCENE_FLAG_ROBUST` |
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
pub const COMPETITORS: &[(&str, BuildFn)] = &[
    #[cfg(feature = "embree")]
    ("embree", embree::build),
    #[cfg(feature = "embree")]
    ("embree-robust", embree::build_robust),
    #[cfg(feature = "obvhs")]
    ("obvhs-cwbvh", obvhs::build_cwbvh),
    #[cfg(feature = "obvhs")]
    ("obvhs-bvh2", obvhs::build_bvh2),
    #[cfg(feature = "bvh")]
    ("bvh", bvh::build),
];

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
        let quad = [Triangle::new(Vec3::new(-0.9, -0.9, 1.3), Vec3::new(0.2, -0.9, 1.3), Vec3::new(0.2, 0.2, 1.3))];
        for t in quad {
            positions.extend([t.a, t.b, t.c]);
        }
        indices.push([base, base + 1, base + 2]);
        Mesh::new(positions, indices).unwrap()
    }

    /// Camera, random and diffuse rays over `mesh`, plus rays aimed exactly at vertices and
    /// edge midpoints, where triangle tests of different engines are most likely to differ.
    pub fn test_rays(mesh: &Mesh) -> Vec<Ray> {
        use rand::{Rng, SeedableRng};
        let oracle = BruteForce::new(mesh);
        let mut rays = Vec::new();
        for kind in [RayKind::Camera, RayKind::Random, RayKind::Diffuse] {
            rays.extend(generate(kind, &oracle, &mesh.bounds(), 1500, 11).unwrap());
        }
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        let (center, extent) = (mesh.bounds().center(), mesh.bounds().extent());
        for _ in 0..1500 {
            let tri = mesh.triangle(rng.gen_range(0..mesh.triangle_count()));
            let target = match rng.gen_range(0..3) {
                0 => tri.a,
                1 => (tri.a + tri.b) * 0.5,
                _ => (tri.a + tri.b + tri.c) / 3.0,
            };
            let u = Vec3::new(rng.r#gen(), rng.r#gen(), rng.r#gen()) * 2.0 - Vec3::ONE;
            let origin = center + u * extent * 1.5;
            rays.push(Ray::new(origin, target - origin));
        }
        rays
    }

    /// Rays from the generators at the start of [`test_rays`]; the rest are aimed at vertices
    /// and edges.
    const GENERATED: usize = 4500;

    /// Checks `engine` against brute force and returns how many rays aimed at vertices and
    /// edges disagree; panics if any generated ray disagrees or more than `allowed_on_edges`
    /// aimed ones do. Engines using kdray's triangle test get `allowed_on_edges = 0`.
    ///
    /// Closest hit agrees when both miss, or both hit the same triangle, or both hit at
    /// `|t - t_ref| <= 1e-4 t_ref` (another triangle at the same place: a shared edge).
    /// Any-hit agrees when it equals "the closest hit exists".
    pub fn check_against_brute(engine: &dyn Intersector, mesh: &Mesh, allowed_on_edges: usize) -> usize {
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
        let generated: Vec<_> = bad.iter().filter(|b| b.0 < GENERATED).collect();
        assert!(
            generated.is_empty(),
            "{} generated rays disagree with brute force: {:?}",
            generated.len(),
            &generated[..generated.len().min(5)]
        );
        let on_edges = bad.len();
        assert!(
            on_edges <= allowed_on_edges,
            "{on_edges} rays aimed at vertices and edges disagree with brute force, first: {:?}",
            &bad[..bad.len().min(5)]
        );
        let hits = want.iter().filter(|h| h.is_some()).count();
        assert!(hits > rays.len() / 3, "only {hits} of {} test rays hit: the check would be weak", rays.len());
        on_edges
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{check_against_brute, test_mesh};
    use crate::kdtree::{BuildConfig, KdTree};

    /// The check every engine faces, on kdray itself: same test, so no disagreement at all,
    /// not even on the rays aimed at vertices and edges.
    #[test]
    fn kdray_passes_the_engine_check() {
        let mesh = test_mesh();
        assert_eq!(check_against_brute(&KdTree::build(&mesh, &BuildConfig::default()), &mesh, 0), 0);
    }

    #[test]
    fn competitors_build_under_their_listed_names() {
        for (name, build) in super::COMPETITORS {
            assert_eq!(build(&test_mesh(), 1).unwrap().name, *name);
        }
    }

    #[test]
    fn competitors_have_distinct_names() {
        let mut names: Vec<&str> = super::COMPETITORS.iter().map(|c| c.0).collect();
        let all = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), all);
    }
}
