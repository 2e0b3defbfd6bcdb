//! Structure checks: the hand-computed splits of the specification, and the invariants of
//! trees built over small meshes with several configurations.

use crate::common;

use crate::common::check_structure;
use kdray::geometry::{Ray, Triangle, Vec3};
use kdray::kdtree::{BuildConfig, KdTree, Strategy};
use kdray::mesh::Mesh;

/// Six unit triangles at the given corners, each with vertices at corner, corner + (1,0,0)
/// and corner + (1,1,0), z = 0.
fn six_triangles() -> Mesh {
    let corners = [(0.0, 0.0), (1.0, 2.0), (2.0, 3.0), (4.0, 0.0), (6.0, 0.0), (7.0, 2.0)];
    let tris: Vec<Triangle> = corners
        .iter()
        .map(|&(x, y)| {
            let c = Vec3::new(x, y, 0.0);
            Triangle::new(c, c + Vec3::X, c + Vec3::new(1.0, 1.0, 0.0))
        })
        .collect();
    Mesh::from_triangles(&tris).unwrap()
}

const ALL_STRATEGIES: [Strategy; 3] = [Strategy::Sah, Strategy::Endpoints, Strategy::Uniform { samples: 100 }];

/// The setting of the specification's hand checks: no empty leaves and no depth limit to speak of.
fn hand_check_config(
    strategy: Strategy,
    cost_traversal: f32,
    cost_intersection: f32,
    min_triangles: u32,
) -> BuildConfig {
    BuildConfig {
        strategy,
        cost_traversal,
        cost_intersection,
        min_triangles,
        max_depth: Some(1000),
        allow_empty_leaves: false,
        ..BuildConfig::default()
    }
}

#[test]
fn hand_check_split_between_three_and_four() {
    for strategy in ALL_STRATEGIES {
        let config = hand_check_config(strategy, 1.0, 80.0, 3);
        let tree = KdTree::build(&six_triangles(), &config);
        let root = tree.nodes()[0];
        assert!(!root.is_leaf(), "{strategy}: root should split");
        assert_eq!(root.axis(), 0, "{strategy}: split axis");
        assert!((3.0..=4.0).contains(&root.split()), "{strategy}: split at {}", root.split());
        assert_eq!(tree.nodes().len(), 3, "{strategy}: root and two leaves");
        assert_eq!(tree.leaf_triangles(1), &[0, 1, 2]);
        assert_eq!(tree.leaf_triangles(2), &[3, 4, 5]);
    }
}

#[test]
fn hand_check_expensive_traversal_gives_one_leaf() {
    for strategy in ALL_STRATEGIES {
        let config = hand_check_config(strategy, 1000.0, 64.0, 1);
        let tree = KdTree::build(&six_triangles(), &config);
        assert_eq!(tree.nodes().len(), 1, "{strategy}");
        assert_eq!(tree.nodes()[0].count(), 6);
    }
}

#[test]
fn one_level_is_a_single_leaf_that_tests_everything() {
    let mesh = six_triangles();
    let tree = KdTree::build(&mesh, &BuildConfig { max_depth: Some(1), ..BuildConfig::default() });
    assert_eq!(tree.nodes().len(), 1);
    let ray = Ray::new(Vec3::new(0.5, 0.2, 1.0), Vec3::NEG_Z);
    let (hit, stats) = tree.intersect_with_stats(&ray);
    assert_eq!(hit.unwrap().triangle, 0);
    assert_eq!(stats.tested_triangles, 6);
    assert_eq!(stats.traversed_nodes, vec![0]);
}

#[test]
fn empty_mesh_and_single_triangle() {
    let empty = Mesh::default();
    let tree = KdTree::build(&empty, &BuildConfig::default());
    assert_eq!(tree.nodes().len(), 1);
    assert!(tree.intersect(&Ray::new(Vec3::ZERO, Vec3::X)).is_none());
    assert_eq!(tree.stats().depth, 0);

    let one = Mesh::from_triangles(&[Triangle::new(Vec3::ZERO, Vec3::X, Vec3::Y)]).unwrap();
    let tree = KdTree::build(&one, &BuildConfig::default());
    let hit = tree.intersect(&Ray::new(Vec3::new(0.25, 0.25, -1.0), Vec3::Z)).unwrap();
    assert_eq!((hit.triangle, hit.t), (0, 1.0));
}

#[test]
fn structure_holds_on_a_random_soup() {
    // A deterministic soup big enough for deep trees.
    let mesh = soup(3000, 12345);
    for strategy in [Strategy::Sah, Strategy::Endpoints, Strategy::Uniform { samples: 16 }] {
        for allow_empty_leaves in [true, false] {
            for max_depth in [None, Some(0), Some(3), Some(12)] {
                let config = BuildConfig { strategy, allow_empty_leaves, max_depth, ..BuildConfig::default() };
                let tree = KdTree::build(&mesh, &config);
                check_structure(&tree, &mesh, &config).unwrap_or_else(|e| panic!("{config:?}: {e}"));
                assert!(tree.stats().depth < config.levels_for(mesh.triangle_count()));
            }
        }
    }
}

fn soup(count: usize, seed: u64) -> Mesh {
    let mut state = seed;
    let mut next = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 40) as f32) / (1u64 << 24) as f32
    };
    let tris: Vec<Triangle> = (0..count)
        .map(|_| {
            let c = Vec3::new(next(), next(), next()) * 10.0;
            let s = next() * 0.8;
            Triangle::new(c, c + Vec3::new(s, next() * s, next() * s), c + Vec3::new(next() * s, s, next() * s))
        })
        .collect();
    Mesh::from_triangles(&tris).unwrap()
}

/// The tree of `mesh` built on a pool of `threads` threads.
fn build_with_threads(mesh: &Mesh, config: &BuildConfig, threads: usize) -> KdTree {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| KdTree::build(mesh, config))
}

#[test]
fn bunny_tree_built_in_parallel_parts_is_identical_for_any_thread_count() {
    // 69,451 triangles: the top levels are built as parallel parts and assembled at the end.
    let mesh = Mesh::load(common::asset("bunny.ply")).unwrap();
    let config = BuildConfig::default();
    let one = build_with_threads(&mesh, &config, 1);
    check_structure(&one, &mesh, &config).unwrap();
    let two = build_with_threads(&mesh, &config, 2);
    assert!(one.nodes() == two.nodes() && one.bounds() == two.bounds() && one.indices() == two.indices());
}

#[test]
fn tree_is_identical_for_any_thread_count() {
    let mesh = soup(12_000, 99);
    for strategy in ALL_STRATEGIES {
        let config = BuildConfig { strategy, ..BuildConfig::default() };
        let one = build_with_threads(&mesh, &config, 1);
        for threads in [2, 3] {
            let other = build_with_threads(&mesh, &config, threads);
            assert!(one.nodes() == other.nodes(), "{strategy}: nodes differ with {threads} threads");
            assert!(one.bounds() == other.bounds(), "{strategy}: bounds differ with {threads} threads");
            assert!(one.indices() == other.indices(), "{strategy}: indices differ with {threads} threads");
        }
    }
}

#[test]
fn perfect_splits_beat_box_splits_on_a_soup() {
    // Clipping straddlers to their cells tightens boxes, so the greedy build finds cheaper trees.
    let mesh = soup(20_000, 7);
    let sah = KdTree::build(&mesh, &BuildConfig::default());
    let config = BuildConfig::default();
    check_structure(&sah, &mesh, &config).unwrap();
    let endpoints = KdTree::build(&mesh, &BuildConfig { strategy: Strategy::Endpoints, ..config });
    assert!(sah.stats().sah_cost <= endpoints.stats().sah_cost * 1.001, "perfect splits should not cost more");
}
