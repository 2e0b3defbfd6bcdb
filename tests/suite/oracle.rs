//! Property tests: every strategy and configuration answers exactly like brute force on random
//! and adversarial meshes and rays.

use kdray::brute::BruteForce;
use kdray::geometry::{Hit, PreparedRay, Ray, Triangle, Vec3};
use kdray::kdtree::{BuildConfig, KdTree, PACKET_SIZE, Strategy as SplitStrategy};
use kdray::mesh::Mesh;
use kdray::query::Intersector;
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

/// Where a unit-sized scene is put: a scale (tiny, unit or huge) and an offset of up to 10,000
/// times the scene's size, so that coordinates carry large rounding errors relative to the
/// triangles, which the traversal's error bounds must cover.
fn placement() -> impl Strategy<Value = (f32, Vec3)> {
    let scale = prop_oneof![Just(1e-3f32), Just(1.0), Just(1e3), 1e-2f32..1e2];
    let magnitude = prop_oneof![Just(0.0f32), Just(10.0), Just(1e3), Just(1e4)];
    (scale, magnitude, point()).prop_map(|(scale, magnitude, p)| (scale, p * magnitude * scale))
}

/// The scene point `p` moved to `placement`.
fn placed(p: Vec3, (scale, offset): (f32, Vec3)) -> Vec3 {
    p * scale + offset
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

/// The plain definition of the closest hit: the scalar test on every non-degenerate triangle.
fn naive_closest(mesh: &Mesh, ray: &Ray) -> Option<Hit> {
    if !ray.is_valid() {
        return None;
    }
    let prepared = PreparedRay::new(ray);
    let mut best: Option<Hit> = None;
    for (i, t) in mesh.triangles().enumerate().filter(|(_, t)| !t.is_degenerate()) {
        if let Some(h) = prepared.intersect(&t, ray.tmin, best.map_or(ray.tmax, |b| b.t))
            && Hit::beats(h.t, i as u32, &best)
        {
            best = Some(Hit { triangle: i as u32, t: h.t, u: h.u, v: h.v });
        }
    }
    best
}

/// The batch queries (packets for coherent groups, interleaved single rays for the rest) agree
/// with brute force ray for ray; the first hits they report are real hits.
fn assert_stream_agrees(tree: &KdTree, oracle: &BruteForce, rays: &[Ray]) -> Result<(), TestCaseError> {
    let expected: Vec<_> = rays.iter().map(|r| oracle.intersect(r)).collect();
    prop_assert_eq!(tree.intersect_all(rays), expected.clone());
    prop_assert_eq!(tree.occluded_all(rays), expected.iter().map(Option::is_some).collect::<Vec<_>>());
    let first: Vec<_> = rays.iter().map(|r| tree.first_hit(r)).collect();
    prop_assert_eq!(tree.first_hit_all(rays), first);
    Ok(())
}

/// Four rays around `base`: the same ray, or origins and directions nudged by `nudges` (small
/// enough that the group usually counts as coherent, so that it takes the packet path).
fn packet_around(base: Ray, nudges: [(Vec3, Vec3); PACKET_SIZE - 1]) -> [Ray; PACKET_SIZE] {
    let scale = base.direction.length();
    let mut rays = [base; PACKET_SIZE];
    for (r, (dorigin, ddirection)) in rays[1..].iter_mut().zip(nudges) {
        r.origin += dorigin * 1e-4;
        r.direction += ddirection * 0.01 * scale;
    }
    rays
}

fn nudge() -> impl Strategy<Value = (Vec3, Vec3)> {
    let unit = || (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0).prop_map(|(x, y, z)| Vec3::new(x, y, z));
    prop_oneof![
        1 => Just((Vec3::ZERO, Vec3::ZERO)),
        3 => (unit(), unit()),
        1 => (Just(Vec3::ZERO), unit()),
    ]
}

/// The packet answers of four rays equal the single-ray answers bit for bit, and brute force.
fn assert_packet_agrees(tree: &KdTree, oracle: &BruteForce, rays: &[Ray; PACKET_SIZE]) -> Result<(), TestCaseError> {
    let hits = tree.intersect_packet(rays);
    let occluded = tree.occluded_packet(rays);
    for (i, ray) in rays.iter().enumerate() {
        let expected = oracle.intersect(ray);
        prop_assert_eq!(hits[i], expected, "packet closest hit differs for ray {} of {:?}", i, rays);
        prop_assert_eq!(occluded[i], expected.is_some(), "packet occluded differs for ray {} of {:?}", i, rays);
    }
    Ok(())
}

/// Cases per property: 400, or `PROPTEST_CASES` for a longer search
/// (`PROPTEST_CASES=200000 cargo test --release --test oracle` takes about six minutes here and
/// found the sliver case in the regressions file).
fn cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|n| n.parse().ok()).unwrap_or(400)
}

proptest! {
    // Empty meshes are rejected by two properties (about 2% of cases); the limit on rejections
    // grows with the case count so that a long search does not stop on it.
    #![proptest_config(ProptestConfig { cases: cases(), max_global_rejects: cases().max(1024), ..ProptestConfig::default() })]

    #[test]
    fn tree_matches_brute_force(mesh in mesh(), config in config(), rays in prop::collection::vec(ray(), 1..48)) {
        let tree = KdTree::build(&mesh, &config);
        let oracle = BruteForce::new(&mesh);
        for ray in &rays {
            assert_agrees(&tree, &oracle, ray)?;
        }
        assert_stream_agrees(&tree, &oracle, &rays)?;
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

    #[test]
    fn scaled_and_displaced_scenes_agree(
        mesh in mesh(),
        config in config(),
        at in placement(),
        picks in prop::collection::vec((any::<prop::sample::Index>(), 0.0f32..1.0, 0.0f32..1.0, point()), 1..24),
        rays in prop::collection::vec(ray(), 1..24),
    ) {
        prop_assume!(mesh.triangle_count() > 0);
        let moved: Vec<Triangle> =
            mesh.triangles().map(|t| Triangle::new(placed(t.a, at), placed(t.b, at), placed(t.c, at))).collect();
        let mesh = Mesh::from_triangles(&moved).unwrap();
        let tree = KdTree::build(&mesh, &config);
        let oracle = BruteForce::new(&mesh);
        // Free rays, their ranges scaled with the scene, and rays aimed at points of triangles.
        for ray in &rays {
            let ray = Ray { origin: placed(ray.origin, at), tmin: ray.tmin * at.0, tmax: ray.tmax * at.0, ..*ray };
            assert_agrees(&tree, &oracle, &ray)?;
        }
        for (pick, u, v, from) in picks {
            let t = mesh.triangle(pick.index(mesh.triangle_count()));
            let target = t.a + (t.b - t.a) * u + (t.c - t.a) * v.min(1.0 - u).max(0.0);
            let from = placed(from, at);
            assert_agrees(&tree, &oracle, &Ray::new(from, target - from))?;
        }
    }

    #[test]
    fn brute_force_prefilter_drops_no_hit(
        mesh in mesh(),
        rays in prop::collection::vec(ray(), 1..32),
        picks in prop::collection::vec((any::<prop::sample::Index>(), 0.0f32..1.0, 0.0f32..1.0, point()), 1..16),
    ) {
        let oracle = BruteForce::new(&mesh);
        let mut all = rays;
        if mesh.triangle_count() > 0 {
            for (pick, u, v, from) in picks {
                let t = mesh.triangle(pick.index(mesh.triangle_count()));
                all.push(Ray::new(from, t.a + (t.b - t.a) * u + (t.c - t.a) * v.min(1.0 - u).max(0.0) - from));
            }
        }
        for ray in &all {
            let expected = naive_closest(&mesh, ray);
            prop_assert_eq!(oracle.intersect(ray), expected, "brute force differs from the plain loop for {:?}", ray);
            prop_assert_eq!(oracle.occluded(ray), expected.is_some());
        }
    }

    #[test]
    fn packets_match_brute_force(
        mesh in mesh(),
        config in config(),
        groups in prop::collection::vec((ray(), nudge(), nudge(), nudge()), 1..16),
    ) {
        let tree = KdTree::build(&mesh, &config);
        let oracle = BruteForce::new(&mesh);
        let mut all = Vec::new();
        for (base, a, b, c) in groups {
            let rays = packet_around(base, [a, b, c]);
            assert_packet_agrees(&tree, &oracle, &rays)?;
            all.extend(rays);
        }
        assert_stream_agrees(&tree, &oracle, &all)?;
    }

    #[test]
    fn packets_aimed_at_triangles_agree(
        mesh in mesh(),
        config in config(),
        picks in prop::collection::vec(
            (any::<prop::sample::Index>(), (0.0f32..1.0, 0.0f32..1.0), prop::array::uniform4((-0.01f32..0.01, -0.01f32..0.01)), point()),
            1..16,
        ),
    ) {
        prop_assume!(mesh.triangle_count() > 0);
        let tree = KdTree::build(&mesh, &config);
        let oracle = BruteForce::new(&mesh);
        for (pick, (u0, v0), offsets, from) in picks {
            // Four rays from one origin at nearby points of one triangle, often on its edges.
            let t = mesh.triangle(pick.index(mesh.triangle_count()));
            let rays = offsets.map(|(du, dv)| {
                let (u, v) = ((u0 + du).clamp(0.0, 1.0), (v0 + dv).clamp(0.0, 1.0));
                let target = t.a + (t.b - t.a) * u + (t.c - t.a) * v.min(1.0 - u).max(0.0);
                Ray::new(from, target - from)
            });
            assert_packet_agrees(&tree, &oracle, &rays)?;
        }
    }
}

/// The generators above do exercise the packet path: most nudged groups are coherent.
#[test]
fn nudged_groups_are_mostly_coherent() {
    let base = Ray::new(Vec3::new(0.5, -1.0, 0.25), Vec3::new(0.3, 1.0, -0.2));
    let mut coherent = 0;
    for i in 0..100 {
        let f = |k: i32| ((i * 37 + k * 11) % 21 - 10) as f32 / 10.0;
        let nudges = [0, 1, 2].map(|j| (Vec3::new(f(j), f(j + 3), f(j + 5)), Vec3::new(f(j + 7), f(j + 2), f(j + 9))));
        coherent += kdray::kdtree::is_coherent(&packet_around(base, nudges), 2.0) as usize;
    }
    assert!(coherent >= 90, "only {coherent} of 100 groups are coherent");
}
