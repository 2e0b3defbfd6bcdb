//! Property tests: every strategy and configuration answers exactly like brute force on random
//! and adversarial meshes and rays.

use kdray::brute::BruteForce;
use kdray::geometry::{PreparedRay, Ray, Triangle, Vec3};
use kdray::kdtree::{BuildConfig, KdTree, Strategy as SplitStrategy};
use kdray::mesh::Mesh;
use proptest::prelude::*;

/// Coordinates on a coarse grid, so that triangles share planes, lie exactly on split planes
/// and rays start on them; mixed with arbitrary values.
fn coordinate() -> impl Strategy<Value = f32> {
    prop_oneof![
        3 => (-4i32..=4).prop_map(|k| k as f32 * 0.5),
        2 => -2.0f32..2.0,
    ]
}

fn point() -> impl Strategy<Value = Vec3> {
    (coordinate(), coordinate(), coordinate()).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

/// A triangle: general, axis-aligned (one coordinate shared), or zero-area.
fn triangle() -> impl Strategy<Value = Triangle> {
    prop_oneof![
        6 => (point(), point(), point()).prop_map(|(a, b, c)| Triangle::new(a, b, c)),
        3 => (0usize..3, coordinate(), point(), point(), point()).prop_map(|(axis, v, mut a, mut b, mut c)| {
            a[axis] = v;
            b[axis] = v;
            c[axis] = v;
            Triangle::new(a, b, c)
        }),
        1 => (point(), point()).prop_map(|(a, b)| Triangle::new(a, b, a + (b - a) * 0.5)),
        1 => point().prop_map(|a| Triangle::new(a, a, a)),
    ]
}

/// A soup with some triangles duplicated.
fn mesh() -> impl Strategy<Value = Mesh> {
    (prop::collection::vec(triangle(), 0..48), prop::collection::vec(any::<prop::sample::Index>(), 0..6)).prop_map(
        |(mut tris, dups)| {
            if !tris.is_empty() {
                for d in dups {
                    let t = tris[d.index(tris.len())];
                    tris.push(t);
                }
            }
            Mesh::from_triangles(&tris).unwrap()
        },
    )
}

fn direction() -> impl Strategy<Value = Vec3> {
    prop_oneof![
        4 => (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0).prop_map(|(x, y, z)| Vec3::new(x, y, z) * 3.0),
        2 => (0usize..3, prop::bool::ANY).prop_map(|(axis, neg)| {
            let mut d = Vec3::ZERO;
            d[axis] = if neg { -1.0 } else { 1.0 };
            d
        }),
        2 => (0usize..3, -1.0f32..1.0, -1.0f32..1.0).prop_map(|(axis, p, q)| {
            let mut d = Vec3::new(p, q, p - q);
            d[axis] = 0.0;
            d
        }),
        1 => (0usize..3, -0.2f32..0.2).prop_map(|(axis, eps)| {
            let mut d = Vec3::splat(eps);
            d[axis] = 1.0;
            d
        }),
    ]
}

fn ray() -> impl Strategy<Value = Ray> {
    let range = prop_oneof![
        3 => Just((0.0f32, f32::INFINITY)),
        1 => (-1.0f32..1.0, 0.0f32..6.0).prop_map(|(a, len)| (a, a + len)),
        1 => Just((f32::NEG_INFINITY, f32::INFINITY)),
    ];
    (point(), direction(), range).prop_map(|(o, d, (tmin, tmax))| Ray { origin: o, direction: d, tmin, tmax })
}

fn config() -> impl Strategy<Value = BuildConfig> {
    let strategy = prop_oneof![
        Just(SplitStrategy::Sah),
        Just(SplitStrategy::Endpoints),
        Just(SplitStrategy::Uniform { samples: 100 }),
        (1u32..8).prop_map(|samples| SplitStrategy::Uniform { samples }),
    ];
    (
        strategy,
        prop_oneof![Just(Some(1u32)), Just(Some(2)), Just(Some(8)), Just(Some(0)), Just(None)],
        0u32..4,
        any::<bool>(),
        0.0f32..0.9,
        1.0f32..200.0,
    )
        .prop_map(|(strategy, max_depth, min_triangles, allow_empty_leaves, empty_bonus, ci)| BuildConfig {
            strategy,
            max_depth,
            min_triangles,
            allow_empty_leaves,
            empty_bonus,
            cost_intersection: ci,
            ..BuildConfig::default()
        })
}

fn assert_agrees(tree: &KdTree, oracle: &BruteForce, ray: &Ray) -> Result<(), TestCaseError> {
    let expected = oracle.intersect(ray);
    prop_assert_eq!(tree.intersect(ray), expected, "closest hit differs for {:?}", ray);
    prop_assert_eq!(tree.occluded(ray), expected.is_some(), "occluded differs for {:?}", ray);
    prop_assert_eq!(tree.intersect_with_stats(ray).0, expected);
    // The first hit an any-hit query finds must be a real hit in the ray's range.
    let first = tree.first_hit(ray);
    prop_assert_eq!(first.is_some(), expected.is_some());
    if let Some(h) = first {
        let again = PreparedRay::new(ray).intersect(&tree.triangles()[h.triangle as usize], ray.tmin, ray.tmax);
        prop_assert_eq!(again.map(|a| a.t), Some(h.t));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn tree_matches_brute_force(mesh in mesh(), config in config(), rays in prop::collection::vec(ray(), 1..48)) {
        let tree = KdTree::build(&mesh, &config);
        let oracle = BruteForce::new(&mesh);
        for ray in &rays {
            assert_agrees(&tree, &oracle, ray)?;
        }
    }

    #[test]
    fn rays_aimed_at_triangles_agree(mesh in mesh(), config in config(), picks in prop::collection::vec((any::<prop::sample::Index>(), 0.0f32..1.0, 0.0f32..1.0, point()), 1..32)) {
        prop_assume!(mesh.triangle_count() > 0);
        let tree = KdTree::build(&mesh, &config);
        let oracle = BruteForce::new(&mesh);
        for (pick, u, v, from) in picks {
            // Aim at a point of a triangle (often an edge or vertex: u + v may exceed 1).
            let t = mesh.triangle(pick.index(mesh.triangle_count()));
            let target = t.a + (t.b - t.a) * u + (t.c - t.a) * v.min(1.0 - u).max(0.0);
            let ray = Ray::new(from, target - from);
            assert_agrees(&tree, &oracle, &ray)?;
        }
    }
}
