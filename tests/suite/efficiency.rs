//! `*_efficiency_*` tests: the tree must test far fewer triangles than brute force. Measured by
//! counting ray/triangle tests, never by timing.

use crate::common;

use kdray::brute::BruteForce;
use kdray::geometry::{Aabb, Ray, Vec3};
use kdray::kdtree::{BuildConfig, KdTree};
use kdray::mesh::Mesh;
use rand::{Rng, SeedableRng};

/// Rays from random points in a box twice the mesh's size towards random points of the mesh box.
fn aimed_rays(bounds: &Aabb, count: usize, seed: u64) -> Vec<Ray> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let mut point = |scale: f32| {
        let u = Vec3::new(rng.r#gen(), rng.r#gen(), rng.r#gen()) * 2.0 - Vec3::ONE;
        bounds.center() + u * bounds.extent() * 0.5 * scale
    };
    (0..count)
        .map(|_| {
            let from = point(2.0);
            let to = point(1.0);
            Ray::new(from, to - from)
        })
        .collect()
}

/// Checks the per-ray and mean number of triangle tests against brute force's.
fn check_efficiency(mesh: &Mesh, rays: usize, max_fraction: f64, max_mean_fraction: f64) {
    let tree = KdTree::build(mesh, &BuildConfig::default());
    let brute = BruteForce::new(mesh).tested_per_query() as f64;
    let mut total = 0u64;
    let mut worst = 0u64;
    for ray in aimed_rays(&mesh.bounds(), rays, 2024) {
        let (_, stats) = tree.intersect_with_stats(&ray);
        worst = worst.max(stats.tested_triangles);
        total += stats.tested_triangles;
    }
    let mean = total as f64 / rays as f64;
    println!("brute force tests {brute} triangles per ray; the tree at most {worst}, on average {mean:.1}");
    assert!((worst as f64) < brute * max_fraction, "worst ray tests {worst} of {brute} triangles");
    assert!(mean < brute * max_mean_fraction, "mean {mean:.1} of {brute} triangles");
}

#[test]
fn bunny_efficiency_random_rays() {
    let mesh = Mesh::load(common::asset("bunny.ply")).unwrap();
    assert_eq!(mesh.triangle_count(), 69_451);
    check_efficiency(&mesh, 10_000, 1.0 / 6.0, 1.0 / 500.0);
}

#[test]
#[ignore = "needs ../shared/models"]
fn dragon_efficiency_random_rays() {
    let mesh = Mesh::load(common::shared_model("dragon.ply")).unwrap();
    check_efficiency(&mesh, 10_000, 1.0 / 60.0, 1.0 / 5000.0);
}
