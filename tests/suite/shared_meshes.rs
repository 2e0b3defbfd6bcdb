//! Opt-in checks on the large meshes in `../shared/models` (run with `-- --ignored`; CI does).

use crate::common::{check_structure, shared_model};
use kdray::brute::BruteForce;
use kdray::kdtree::{BuildConfig, KdTree, MAX_LEVELS, Strategy};
use kdray::mesh::Mesh;
use kdray::query::Intersector;
use kdray::tools::rays::{RayKind, generate};

fn load(name: &str) -> Mesh {
    Mesh::load(shared_model(name)).unwrap()
}

fn configs() -> Vec<BuildConfig> {
    let d = BuildConfig::default();
    vec![
        d,
        BuildConfig { strategy: Strategy::Endpoints, allow_empty_leaves: false, ..d },
        BuildConfig { strategy: Strategy::Uniform { samples: 100 }, min_triangles: 4, ..d },
        BuildConfig { max_depth: Some(8), empty_bonus: 0.8, ..d },
        BuildConfig { max_depth: Some(1), ..d },
    ]
}

#[test]
#[ignore = "needs ../shared/models"]
fn structure_of_real_meshes() {
    for name in ["bunny_res2.ply", "dragon_res3.ply", "sponza_dabrovic.ply", "teapot_newell.ply"] {
        let mesh = load(name);
        for config in configs() {
            let tree = KdTree::build(&mesh, &config);
            check_structure(&tree, &mesh, &config).unwrap_or_else(|e| panic!("{name} {config:?}: {e}"));
            if config.max_depth == Some(1) {
                assert_eq!(tree.nodes().len(), 1);
            }
        }
    }
}

#[test]
#[ignore = "needs ../shared/models"]
fn full_dragon_depth_is_its_own_not_the_stack_limit() {
    // With no explicit level limit the build must stop by cost alone, below the hard limit of
    // the traversal stack; with the default limit the tree respects it and stays valid.
    let mesh = load("dragon.ply");
    let free = KdTree::build(&mesh, &BuildConfig { max_depth: Some(0), ..BuildConfig::default() });
    let natural = free.stats().depth;
    let tree = KdTree::build(&mesh, &BuildConfig::default());
    let limit = BuildConfig::default().levels_for(mesh.triangle_count());
    println!(
        "dragon: depth {} with the default limit of {limit} levels, {natural} without a limit",
        tree.stats().depth
    );
    assert!(natural + 1 < MAX_LEVELS, "the unlimited build reached the stack limit ({natural})");
    assert!(tree.stats().depth < limit);
    check_structure(&tree, &mesh, &BuildConfig::default()).unwrap();
}

/// The tree agrees with brute force on a sample of every generator's rays, for every strategy.
fn agrees_on_generated_rays(name: &str, count: usize, strategies: &[Strategy]) {
    let mesh = load(name);
    let oracle = BruteForce::new(&mesh);
    let trees: Vec<KdTree> = strategies
        .iter()
        .copied()
        .map(|strategy| KdTree::build(&mesh, &BuildConfig { strategy, ..BuildConfig::default() }))
        .collect();
    for kind in [RayKind::Camera, RayKind::Random, RayKind::Diffuse] {
        let rays = generate(kind, &oracle, &mesh.bounds(), count, 11).unwrap();
        let expected = oracle.intersect_all(&rays);
        for tree in &trees {
            let strategy = tree.config().strategy;
            let got = tree.intersect_all(&rays);
            let wrong = got.iter().zip(&expected).filter(|(a, b)| a != b).count();
            assert_eq!(wrong, 0, "{name} {strategy} {kind}: {wrong} of {count} rays differ from brute force");
            let occluded = tree.occluded_all(&rays);
            assert!(
                occluded.iter().zip(&expected).all(|(o, e)| *o == e.is_some()),
                "{name} {strategy} {kind}: any-hit"
            );
        }
    }
}

#[test]
#[ignore = "needs ../shared/models"]
fn dragon_agrees_with_brute_force() {
    agrees_on_generated_rays(
        "dragon.ply",
        600,
        &[Strategy::Sah, Strategy::Endpoints, Strategy::Uniform { samples: 100 }],
    );
}

#[test]
#[ignore = "needs ../shared/models"]
fn scenes_agree_with_brute_force() {
    for name in ["sponza_dabrovic.ply", "conference.ply", "lost_empire.ply", "sports_car.ply"] {
        agrees_on_generated_rays(name, 600, &[Strategy::Sah]);
    }
}
