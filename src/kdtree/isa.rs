//! The instruction set the query loops run with, chosen once per process at run time.
//!
//! Every build targets the baseline x86-64 instruction set (SSE2), so that a binary runs on any
//! x86-64 processor. The query loops are compiled twice more, with AVX2 (and FMA, BMI1/2,
//! LZCNT and POPCNT) and with AVX-512 (F, VL, BW and DQ, with the AVX2 copy's features), and a
//! query runs the widest copy the processor has. All copies are the same source: Rust never
//! fuses a multiply and an add or reorders floating-point operations on its own, so they
//! compute the same IEEE operations in the same order and give bit-identical answers. The
//! wider sets give the compiler shorter code for the same work (comparisons into mask
//! registers, blends, three-operand forms), and the wider copies use wider lanes where the
//! work has them: the batch loop traces coherent groups of sixteen rays (AVX-512) or eight
//! (AVX2) as one packet, each lane with the operations of the four-lane packet (`lanes.rs`),
//! walks scattered rays sixteen or eight at a time in vector lanes (`wide_walk.rs`), and the
//! leaf test takes eight or sixteen triangles at a time (`leaf.rs`).
//!
//! The environment variable `KDRAY_ISA` (`baseline`, `avx2` or `avx512`) keeps a process on
//! the copy it names, to compare them or to rule a wider one out ([`requested_isa`]).
//!
//! The lane types' operations are intrinsics that need the copy's features, so they compile
//! to single instructions only once inlined into the copy. On the hot paths every function
//! between the copy and them is `#[inline(always)]`, and the generic loops avoid closures and
//! iterator adapters (`map`, `fold`) over lane values: a closure that the compiler does not
//! inline is a function of its own, compiled without the features, in which each operation
//! became a call (the AVX2 copy's eight-ray packets were 1.6x-6.2x slower than four-ray ones
//! until those closures went).

use std::sync::atomic::{AtomicU8, Ordering::Relaxed};

/// The instruction set the query loops run with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// The baseline x86-64 set (SSE2), or whatever the build targets on other architectures.
    Baseline,
    /// AVX2 with FMA, BMI1/2, LZCNT and POPCNT (x86-64-v3's vector features): processors
    /// without AVX-512.
    Avx2,
    /// AVX-512 F, VL, BW and DQ with AVX2, FMA, BMI1/2, LZCNT and POPCNT.
    Avx512,
}

impl Isa {
    /// The name `KDRAY_ISA` takes and tools print: `baseline`, `avx2` or `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// True when this processor can run the copy for this instruction set.
    pub fn is_supported(self) -> bool {
        match self {
            Isa::Baseline => true,
            Isa::Avx2 => avx2_supported(),
            Isa::Avx512 => avx512_supported(),
        }
    }
}

/// Defines a function's AVX-512 copy: the function as written, compiled with the features that
/// [`avx512_supported`] checks (x86-64 only; the two lists must stay the same, and an attribute
/// cannot take the list from a constant). Calling it is unsafe: the caller must have seen
/// [`query_isa`] name [`Isa::Avx512`] (or the processor must have those features).
macro_rules! avx512_copy {
    ($(#[$attr:meta])* $vis:vis fn $($rest:tt)*) => {
        $(#[$attr])*
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
        $vis fn $($rest)*
    };
}
pub(super) use avx512_copy;

/// Defines a function's AVX2 copy, as [`avx512_copy`] does, with the features that
/// [`avx2_supported`] checks. Calling it is unsafe: the caller must have seen [`query_isa`]
/// name [`Isa::Avx2`] (or the processor must have those features).
macro_rules! avx2_copy {
    ($(#[$attr:meta])* $vis:vis fn $($rest:tt)*) => {
        $(#[$attr])*
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
        $vis fn $($rest)*
    };
}
pub(super) use avx2_copy;

/// True when this processor has every feature of the AVX2 copies.
pub(super) fn avx2_supported() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
            && std::is_x86_feature_detected!("bmi1")
            && std::is_x86_feature_detected!("bmi2")
            && std::is_x86_feature_detected!("lzcnt")
            && std::is_x86_feature_detected!("popcnt")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// True when this processor has every feature of the AVX-512 copies: the AVX2 copies' and
/// AVX-512 F, VL, BW and DQ.
pub(super) fn avx512_supported() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx2_supported()
            && std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512vl")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512dq")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

const UNKNOWN: u8 = 0;
const BASELINE: u8 = 1;
const AVX2: u8 = 2;
const AVX512: u8 = 3;

/// The choice, made at the first query (one relaxed load per query after that).
static CHOSEN: AtomicU8 = AtomicU8::new(UNKNOWN);

/// The instruction set this process's queries run with: the widest this processor has
/// (AVX-512, else AVX2, else the baseline), unless `KDRAY_ISA` names another it has.
///
/// ```
/// let isa = kdray::kdtree::query_isa();
/// assert!(matches!(isa.name(), "baseline" | "avx2" | "avx512"));
/// assert!(isa.is_supported());
/// ```
#[inline]
pub fn query_isa() -> Isa {
    match CHOSEN.load(Relaxed) {
        BASELINE => Isa::Baseline,
        AVX2 => Isa::Avx2,
        AVX512 => Isa::Avx512,
        _ => choose(),
    }
}

#[cold]
fn choose() -> Isa {
    let widest = [Isa::Avx512, Isa::Avx2].into_iter().find(|isa| isa.is_supported()).unwrap_or(Isa::Baseline);
    let isa = requested_isa().ok().flatten().unwrap_or(widest);
    CHOSEN.store(
        match isa {
            Isa::Baseline => BASELINE,
            Isa::Avx2 => AVX2,
            Isa::Avx512 => AVX512,
        },
        Relaxed,
    );
    isa
}

/// What the environment variable `KDRAY_ISA` asks for: `None` when it is unset or empty, an
/// error naming the problem when it is not `baseline`, `avx2` or `avx512`, or names a set this
/// processor lacks. The queries cannot fail, so they take a bad value as unset; the
/// command-line tool calls this first and refuses to run instead.
///
/// ```
/// use kdray::kdtree::{Isa, query_isa, requested_isa};
/// match requested_isa() {
///     Ok(Some(Isa::Baseline)) => assert_eq!(query_isa(), Isa::Baseline),
///     Ok(_) => println!("queries run the {} copy", query_isa().name()),
///     Err(problem) => eprintln!("{problem}"),
/// }
/// ```
pub fn requested_isa() -> Result<Option<Isa>, String> {
    let Some(value) = std::env::var_os("KDRAY_ISA") else { return Ok(None) };
    let isa = match value.to_str() {
        Some("") => return Ok(None),
        Some("baseline") => Isa::Baseline,
        Some("avx2") => Isa::Avx2,
        Some("avx512") => Isa::Avx512,
        _ => return Err(format!("KDRAY_ISA must be 'baseline', 'avx2' or 'avx512', not {value:?}")),
    };
    if !isa.is_supported() {
        let features = match isa {
            Isa::Avx512 => "AVX-512 F/VL/BW/DQ, AVX2, FMA, BMI1/2, LZCNT and POPCNT",
            _ => "AVX2, FMA, BMI1/2, LZCNT and POPCNT",
        };
        return Err(format!("KDRAY_ISA={}, but this processor lacks some of {features}", isa.name()));
    }
    Ok(Some(isa))
}

#[cfg(test)]
mod tests {
    //! Both copies of every query loop against brute force, whatever copy this process's
    //! queries use: the oracle tests check the public queries, which run one copy only.
    use super::Isa;
    #[cfg(target_arch = "x86_64")]
    use super::{avx2_supported, avx512_supported};
    use crate::brute::BruteForce;
    use crate::geometry::{Hit, Ray, Triangle, Vec3};
    use crate::kdtree::{BuildConfig, KdTree, PACKET_SIZE};
    use crate::mesh::Mesh;
    use proptest::prelude::*;

    /// Grid coordinates (shared planes, origins on split planes) mixed with arbitrary ones.
    fn coordinate() -> impl Strategy<Value = f32> {
        prop_oneof![3 => (-4i32..=4).prop_map(|k| k as f32 * 0.5), 2 => -2.0f32..2.0]
    }

    fn point() -> impl Strategy<Value = Vec3> {
        (coordinate(), coordinate(), coordinate()).prop_map(|(x, y, z)| Vec3::new(x, y, z))
    }

    fn triangle() -> impl Strategy<Value = Triangle> {
        prop_oneof![
            2 => (point(), point(), point()).prop_map(|(a, b, c)| Triangle::new(a, b, c)),
            1 => (0usize..3, coordinate(), point(), point(), point()).prop_map(|(axis, v, mut a, mut b, mut c)| {
                (a[axis], b[axis], c[axis]) = (v, v, v);
                Triangle::new(a, b, c)
            }),
        ]
    }

    /// Scattered, axis-parallel (with ±0 components), nearly axis-parallel and denormal-small
    /// directions, at several lengths.
    fn direction() -> impl Strategy<Value = Vec3> {
        let shape = prop_oneof![
            3 => (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0).prop_map(|(x, y, z)| Vec3::new(x, y, z)),
            2 => (0usize..3, any::<bool>(), any::<bool>()).prop_map(|(axis, neg, neg_zero)| {
                let zero = if neg_zero { -0.0 } else { 0.0 };
                let mut d = Vec3::splat(zero);
                d[axis] = if neg { -1.0 } else { 1.0 };
                d
            }),
            1 => (0usize..3, -1e-3f32..1e-3, prop_oneof![Just(1e-40f32), Just(-1e-40), Just(1e-30)]).prop_map(
                |(axis, eps, tiny)| {
                    let mut d = Vec3::new(eps, tiny, -eps);
                    d[axis] = 1.0;
                    d
                }
            ),
        ];
        (shape, prop_oneof![Just(1.0f32), Just(1e-6), Just(1e6)]).prop_map(|(d, length)| d * length)
    }

    fn ray() -> impl Strategy<Value = Ray> {
        let range = prop_oneof![
            3 => Just((0.0f32, f32::INFINITY)),
            1 => (-1.0f32..1.0, 0.0f32..6.0).prop_map(|(a, len)| (a, a + len)),
            1 => Just((f32::NEG_INFINITY, f32::INFINITY)),
        ];
        (point(), direction(), range).prop_map(|(origin, direction, (tmin, tmax))| {
            // Unnormalized directions: the range in units of the direction's length.
            let scale = direction.length().recip();
            Ray { origin, direction, tmin: tmin * scale, tmax: tmax * scale }
        })
    }

    /// Four rays from one point with nearly equal directions, so that the packet path runs.
    fn packet() -> impl Strategy<Value = [Ray; PACKET_SIZE]> {
        (point(), direction(), prop::array::uniform3((-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0))).prop_map(
            |(origin, d, nudges)| {
                let mut rays = [Ray::new(origin, d); PACKET_SIZE];
                for (r, (x, y, z)) in rays[1..].iter_mut().zip(nudges) {
                    r.direction += Vec3::new(x, y, z) * 0.01 * d.length();
                }
                rays
            },
        )
    }

    /// Sixteen rays from one point with nearly equal directions (the AVX-512 batch's wide
    /// packets), some with their own ranges; with ±0 or tiny components the group falls back
    /// to groups of four.
    fn wide_group() -> impl Strategy<Value = Vec<Ray>> {
        let nudge =
            (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0, prop_oneof![3 => Just(None), 1 => (0.0f32..3.0).prop_map(Some)]);
        (point(), direction(), prop::collection::vec(nudge, 15)).prop_map(|(origin, d, nudges)| {
            let mut rays = vec![Ray::new(origin, d); 16];
            for (r, (x, y, z, tmax)) in rays[1..].iter_mut().zip(nudges) {
                r.direction += Vec3::new(x, y, z) * 0.003 * d.length();
                if let Some(tmax) = tmax {
                    r.tmax = tmax / r.direction.length();
                }
            }
            rays
        })
    }

    /// One wider copy (`$stream`, `$single`, `$packet`) against brute force and the baseline
    /// copy's answers, where `$supported` says the processor can run it: the batch, single
    /// rays, four-ray packets, and groups of sixteen alike rays (one sixteen-ray packet with
    /// AVX-512, two eight-ray ones with AVX2).
    #[cfg(target_arch = "x86_64")]
    macro_rules! check_copy {
        ($name:literal, $supported:ident, $stream:ident, $single:ident, $packet:ident,
         $tree:ident, $oracle:ident, $rays:ident, $expected:ident, $first:ident, $packets:ident, $groups:ident) => {
            if $supported() {
                // SAFETY: the processor has the copy's features.
                unsafe {
                    let mut hits = vec![None; $rays.len()];
                    $tree.$stream::<false>(&$rays, &mut hits, None);
                    prop_assert_eq!(&hits, &$expected, "{} batch", $name);
                    $tree.$stream::<true>(&$rays, &mut hits, None);
                    prop_assert_eq!(&hits, &$first, "{} batch any-hit", $name);
                    for (i, ray) in $rays.iter().enumerate() {
                        prop_assert_eq!($tree.$single::<false>(ray), $expected[i], "{} single ray {:?}", $name, ray);
                        prop_assert_eq!($tree.$single::<true>(ray), $first[i], "{} any-hit {:?}", $name, ray);
                    }
                    for group in &$packets {
                        prop_assert_eq!(
                            $tree.$packet::<false>(group),
                            $tree.packet_inline::<false>(group, Isa::Baseline)
                        );
                        prop_assert_eq!(
                            $tree.$packet::<true>(group),
                            $tree.packet_inline::<true>(group, Isa::Baseline)
                        );
                    }
                    let grouped: Vec<Ray> = $groups.concat();
                    let mut hits = vec![None; grouped.len()];
                    $tree.$stream::<false>(&grouped, &mut hits, None);
                    let mut first = vec![None; grouped.len()];
                    $tree.$stream::<true>(&grouped, &mut first, None);
                    for (i, ray) in grouped.iter().enumerate() {
                        prop_assert_eq!(hits[i], $oracle.intersect(ray), "{} wide packet {:?}", $name, ray);
                        let single = $tree.trace_inline::<true>(ray, Isa::Baseline);
                        prop_assert_eq!(first[i], single, "{} wide any-hit {:?}", $name, ray);
                    }
                }
            }
        };
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

        #[test]
        fn every_copy_of_the_query_loops_answers_like_brute_force(
            triangles in prop::collection::vec(triangle(), 1..40),
            rays in prop::collection::vec(ray(), 1..40),
            packets in prop::collection::vec(packet(), 1..4),
            wide_groups in prop::collection::vec(wide_group(), 1..3),
        ) {
            let mesh = Mesh::from_triangles(&triangles).unwrap();
            let tree = KdTree::build(&mesh, &BuildConfig::default());
            let oracle = BruteForce::new(&mesh);
            let expected: Vec<Option<Hit>> = rays.iter().map(|r| oracle.intersect(r)).collect();
            let mut hits = vec![None; rays.len()];
            tree.stream_inline::<false>(&rays, &mut hits, None, Isa::Baseline);
            prop_assert_eq!(&hits, &expected, "baseline batch");
            let mut first = vec![None; rays.len()];
            tree.stream_inline::<true>(&rays, &mut first, None, Isa::Baseline);
            for (i, ray) in rays.iter().enumerate() {
                prop_assert_eq!(tree.trace_inline::<false>(ray, Isa::Baseline), expected[i], "baseline single ray {:?}", ray);
                prop_assert_eq!(first[i], tree.trace_inline::<true>(ray, Isa::Baseline), "baseline batch any-hit {:?}", ray);
                prop_assert_eq!(first[i].is_some(), expected[i].is_some(), "baseline any-hit {:?}", ray);
            }
            for group in &packets {
                let packed = tree.packet_inline::<false>(group, Isa::Baseline);
                for (hit, ray) in packed.iter().zip(group) {
                    prop_assert_eq!(*hit, oracle.intersect(ray), "baseline packet {:?}", group);
                }
            }
            // Whatever `KDRAY_ISA` says: the processor decides whether a copy can run.
            #[cfg(target_arch = "x86_64")]
            {
                check_copy!("AVX2", avx2_supported, stream_avx2, trace_single_avx2, packet_avx2,
                    tree, oracle, rays, expected, first, packets, wide_groups);
                check_copy!("AVX-512", avx512_supported, stream_avx512, trace_single_avx512, packet_avx512,
                    tree, oracle, rays, expected, first, packets, wide_groups);
            }
        }
    }
}
