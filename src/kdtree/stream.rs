//! Interleaved traversal of independent rays, for incoherent rays.
//!
//! On incoherent rays the single-ray loop waits on memory: every visited node is a likely cache
//! miss, and the next node's address depends on the previous load. Tracing several rays at
//! once hides that latency: each step advances one ray by one node and prefetches the node it
//! goes to next, then moves on to the next ray, so by the time a ray's turn comes back its node
//! has arrived. The steps are branch-free at internal nodes ([`Walk::step_flat`]): the
//! single-ray loop mispredicts the child choice at most nodes of a scattered ray, and with
//! several rays in flight a misprediction also throws away the others' work. Each ray still
//! takes exactly the single-ray path's decisions, in the same order, so the answers are
//! bit-identical.
//!
//! The batch's AVX-512 copy runs its scattered rays in the lanes of AVX-512 registers instead
//! (`wide_walk.rs`), two sets of sixteen walks, with the same decisions.
//!
//! Interleaving is not always faster: when the walks stay in the cache its own work shows. A
//! large batch therefore times both ways on its own rays and keeps the faster
//! ([`ScatteredChooser`]).

use super::traverse::{Walk, prefetch};
use super::{Isa, KdTree};
use crate::geometry::{Hit, Ray};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::Instant;

/// Rays in flight at once: enough loads outstanding to cover a memory round trip (8, 12, 16
/// and 32 measured on the dragon; 12 to 32 within noise of each other, 4 clearly slower).
const IN_FLIGHT: usize = 16;

impl KdTree {
    /// Answers `rays[i]` for every `i` in `which` into `out[i]`, up to [`IN_FLIGHT`] rays at a
    /// time, interleaved node by node. With `ANY_HIT` each ray stops at its first hit, as
    /// [`KdTree::first_hit`] does; otherwise the answer is [`KdTree::intersect`]'s.
    #[inline(always)]
    pub(super) fn trace_interleaved<const ANY_HIT: bool>(
        &self,
        rays: &[Ray],
        which: impl IntoIterator<Item = usize>,
        out: &mut [Option<Hit>],
    ) {
        let mut pending = which.into_iter();
        // Each slot holds a ray's index and its walk; walks are restarted in place, since a
        // walk with its stack is large enough that building and moving one per ray shows.
        let mut slots: Vec<(usize, Walk)> = Vec::with_capacity(IN_FLIGHT);
        while slots.len() < IN_FLIGHT {
            slots.push((usize::MAX, Walk::idle()));
            let (i, walk) = slots.last_mut().expect("just pushed");
            match self.restart_next(rays, &mut pending, out, walk) {
                Some(next) => *i = next,
                None => {
                    slots.pop();
                    break;
                }
            }
        }
        let mut k = 0;
        while !slots.is_empty() {
            let (i, walk) = &mut slots[k];
            if walk.step_flat::<ANY_HIT>(self) {
                prefetch(&self.nodes[walk.node as usize]);
                k += 1;
            } else {
                out[*i] = walk.best;
                match self.restart_next(rays, &mut pending, out, walk) {
                    Some(next) => *i = next,
                    None => {
                        slots.swap_remove(k);
                    }
                }
            }
            if k >= slots.len() {
                k = 0;
            }
        }
    }

    /// Restarts `walk` on the next pending ray that enters the root box and returns that ray's
    /// index; the rays before it that miss are answered on the way.
    #[inline(always)]
    fn restart_next(
        &self,
        rays: &[Ray],
        pending: &mut impl Iterator<Item = usize>,
        out: &mut [Option<Hit>],
        walk: &mut Walk,
    ) -> Option<usize> {
        for i in pending {
            if walk.restart_flat(self, &rays[i]) {
                prefetch(&self.nodes[walk.node as usize]);
                return Some(i);
            }
            out[i] = None;
        }
        None
    }
}

/// How a run of scattered rays (those that make no packet) is traced.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Scattered {
    /// The interleaved tracer above.
    Interleaved,
    /// One ray after the other, each to its end.
    OneByOne,
}

/// The most rays a batch hands to one rayon task (`map_ray_runs` in `query.rs`): enough to
/// amortize scheduling and the end of each run's lane walks (`wide_walk.rs`), where lanes fall
/// idle while the run's last walks finish; few enough to balance the load when some rays are
/// far costlier than others. Two threads, 1M rays, 4,096 against 1,024 (median of eight pairs
/// of passes in one process): closest hits 0.81-0.99 of the time on the twelve kinds of the
/// README's table (Sponza's diffuse rays 0.81), any-hit queries 0.84-0.96 on ten and 1.03-1.04
/// on the bunny's and the dragon's diffuse rays; 2,048 fell in between.
pub(crate) const BATCH_CHUNK: usize = 4096;

/// Runs each way of tracing is timed on before the faster one is chosen.
const PROBE_RUNS: u64 = 2;
/// After the probes, one run in this many takes the slower way, so a batch whose rays change
/// along the way can change its choice.
const RECHECK_EVERY: u64 = 128;
/// Batches with fewer rays than this are traced interleaved without timing: the probes of the
/// slower way would cost more than choosing can gain. Sixty-four runs, so that the four probe
/// runs are at most a sixteenth of a timed batch.
pub(crate) const CHOOSING_MIN_RAYS: usize = 64 * BATCH_CHUNK;
/// Runs with fewer scattered rays than this are not timed (too short to say much).
const TIMED_MIN_RAYS: usize = 64;

/// Chooses, for the runs of one batch query, the faster way to trace scattered rays, by
/// timing both on the batch's own rays. Interleaving hides the cache misses of rays whose
/// nodes are not in the cache and the mispredicted branches of long walks, but costs work of
/// its own: on this project's machine (one thread) the scalar walks in turn were 1.81x faster
/// than one ray at a time on the dragon's diffuse rays and 0.85x as fast on Sponza's diffuse
/// rays, whose short walks stay in the cache; the AVX-512 lanes of `wide_walk.rs` were 0.94x
/// as fast there until they set up their rays sixteen at a time (now 1.28x-2.51x faster on
/// every scattered kind measured), and which side a batch falls on depends on the machine as
/// much as on the scene. Both ways give the same
/// answers, bit for bit, so the choice changes only the speed.
#[derive(Debug, Default)]
pub(crate) struct ScatteredChooser {
    /// Per way: nanoseconds, rays and runs timed.
    nanos: [AtomicU64; 2],
    rays: [AtomicU64; 2],
    runs: [AtomicU64; 2],
    picks: AtomicU64,
}

impl ScatteredChooser {
    const WAYS: [Scattered; 2] = [Scattered::Interleaved, Scattered::OneByOne];

    /// A chooser for a batch of `rays` rays, or none when the batch is too small to be worth
    /// timing (see [`CHOOSING_MIN_RAYS`]).
    pub(crate) fn for_batch(rays: usize) -> Option<ScatteredChooser> {
        (rays >= CHOOSING_MIN_RAYS).then(ScatteredChooser::default)
    }

    /// The way to trace the next run: each way in turn until both have been timed
    /// [`PROBE_RUNS`] times, then the faster, with the slower now and then.
    pub(super) fn pick(&self) -> Scattered {
        let runs = self.runs.each_ref().map(|r| r.load(Relaxed));
        if runs.iter().any(|&r| r < PROBE_RUNS) {
            return if runs[0] <= runs[1] { Scattered::Interleaved } else { Scattered::OneByOne };
        }
        let per_ray = [0, 1].map(|w| self.nanos[w].load(Relaxed) as f64 / self.rays[w].load(Relaxed).max(1) as f64);
        let (faster, slower) = if per_ray[0] <= per_ray[1] { (0, 1) } else { (1, 0) };
        let pick = self.picks.fetch_add(1, Relaxed);
        Self::WAYS[if pick % RECHECK_EVERY == RECHECK_EVERY - 1 { slower } else { faster }]
    }

    /// Traces `rays[i]` for every `i` in `which` the way [`ScatteredChooser::pick`] says, and
    /// times it; `isa` as in [`KdTree::trace_scattered`].
    #[inline(always)]
    pub(super) fn trace<const ANY_HIT: bool>(
        &self,
        tree: &KdTree,
        rays: &[Ray],
        which: &[usize],
        out: &mut [Option<Hit>],
        isa: Isa,
    ) {
        let way = self.pick();
        let start = Instant::now();
        tree.trace_scattered::<ANY_HIT>(way, rays, which, out, isa);
        if which.len() >= TIMED_MIN_RAYS {
            self.record(way, start.elapsed().as_nanos() as u64, which.len());
        }
    }

    /// Counts a timed run of `rays` rays traced `way` in `nanos` nanoseconds.
    fn record(&self, way: Scattered, nanos: u64, rays: usize) {
        let w = way as usize;
        self.nanos[w].fetch_add(nanos, Relaxed);
        self.rays[w].fetch_add(rays as u64, Relaxed);
        self.runs[w].fetch_add(1, Relaxed);
    }
}

impl KdTree {
    /// Answers `rays[i]` for every `i` in `which` into `out[i]`, traced `way`, in the copy for
    /// `isa`, which must be the instruction set of the copy that calls this. The interleaved
    /// way runs its walks in the lanes of AVX-512 registers (sixteen per set) or of AVX2
    /// registers (eight per set) in those copies (`wide_walk.rs`), and sixteen scalar walks
    /// in turn in the baseline one.
    #[inline(always)]
    pub(super) fn trace_scattered<const ANY_HIT: bool>(
        &self,
        way: Scattered,
        rays: &[Ray],
        which: &[usize],
        out: &mut [Option<Hit>],
        isa: Isa,
    ) {
        match way {
            Scattered::Interleaved => match isa {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: the caller is the AVX-512 copy (see above), so the processor has
                // every feature of the AVX-512 copies.
                Isa::Avx512 => unsafe { self.trace_lanes_avx512::<ANY_HIT>(rays, which, out) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above, for the AVX2 copy.
                Isa::Avx2 => unsafe { self.trace_lanes_avx2::<ANY_HIT>(rays, which, out) },
                _ => self.trace_interleaved::<ANY_HIT>(rays, which.iter().copied(), out),
            },
            Scattered::OneByOne => {
                for &i in which {
                    out[i] = self.trace_one::<ANY_HIT>(&rays[i], isa);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Triangle, Vec3};
    use crate::kdtree::BuildConfig;
    use crate::mesh::Mesh;

    #[test]
    fn the_chooser_probes_both_ways_then_keeps_the_faster_and_rechecks_the_other() {
        let chooser = ScatteredChooser::default();
        for _ in 0..PROBE_RUNS {
            for way in [Scattered::Interleaved, Scattered::OneByOne] {
                assert_eq!(chooser.pick(), way, "probes alternate, the way with fewer runs first");
                let nanos = if way == Scattered::OneByOne { 50_000 } else { 90_000 };
                chooser.record(way, nanos, 1000);
            }
        }
        let picks: Vec<Scattered> = (0..2 * RECHECK_EVERY).map(|_| chooser.pick()).collect();
        let slower = picks.iter().filter(|&&w| w == Scattered::Interleaved).count();
        assert_eq!(slower, 2, "one recheck of the slower way per {RECHECK_EVERY} picks");
        assert!(ScatteredChooser::for_batch(CHOOSING_MIN_RAYS - 1).is_none());
    }

    #[test]
    fn both_ways_give_the_single_ray_answers() {
        let mut seed = 7u64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut point = || Vec3::new(next(), next(), next());
        let triangles: Vec<Triangle> = (0..300)
            .map(|_| {
                let a = point();
                Triangle::new(a, a + 0.2 * point(), a + 0.2 * point())
            })
            .collect();
        let tree = KdTree::build(&Mesh::from_triangles(&triangles).unwrap(), &BuildConfig::default());
        let mut rays: Vec<Ray> = (0..500).map(|_| Ray::new(point() * 2.0 - 0.5, point() - 0.5)).collect();
        // Rays the flat steps take out of their branch-free path: parallel to an axis plane
        // (split distances infinite or NaN), starting on split planes (the corners of the
        // triangles' boxes), some with a short `tmax`.
        for (k, t) in triangles.iter().enumerate().take(200) {
            let axis = k % 3;
            let mut direction = point() - 0.5;
            direction[axis] = 0.0;
            if k % 4 == 0 {
                direction[(axis + 1) % 3] = 0.0;
            }
            let origin = if k % 2 == 0 { t.bounds().min } else { t.bounds().max };
            let mut ray = Ray::new(origin, direction);
            if k % 5 == 0 {
                ray.tmax = 0.3;
            }
            rays.push(ray);
        }
        // Rays the sixteen-lane set-up leaves to the single-ray functions or must clip like
        // them: invalid rays, subnormal and huge components, infinite and reversed ranges,
        // rays that miss the root box or start far away.
        let tiny = f32::MIN_POSITIVE / 4.0;
        for k in 0..64 {
            let mut ray = Ray::new(point() * 2.0 - 0.5, point() - 0.5);
            match k % 8 {
                0 => ray.direction[k % 3] = tiny,
                1 => ray.direction[k % 3] = -tiny,
                2 => ray.origin[k % 3] = f32::NAN,
                3 => (ray.tmin, ray.tmax) = (1.0, 0.5),
                4 => ray.origin *= 1e30,
                5 => ray.tmin = f32::NEG_INFINITY,
                6 => ray.direction *= 1e-30,
                _ => ray.origin += Vec3::new(5.0, 5.0, 5.0),
            }
            rays.push(ray);
        }
        let which: Vec<usize> = (0..rays.len()).filter(|i| i % 3 != 1).collect();
        // Both ways in every copy this processor can run. A copy's loops are inlined into it,
        // so outside it they compile without its features, which changes their speed only.
        let isas = [Isa::Baseline, Isa::Avx2, Isa::Avx512].into_iter().filter(|isa| isa.is_supported());
        let ways = isas.flat_map(|isa| [(Scattered::Interleaved, isa), (Scattered::OneByOne, isa)]);
        for (way, isa) in ways {
            let mut closest = vec![None; rays.len()];
            tree.trace_scattered::<false>(way, &rays, &which, &mut closest, isa);
            let mut first = vec![None; rays.len()];
            tree.trace_scattered::<true>(way, &rays, &which, &mut first, isa);
            for i in 0..rays.len() {
                let wanted = which.contains(&i);
                let label = format!("{way:?}, {isa:?}, ray {i}");
                assert_eq!(closest[i], if wanted { tree.intersect(&rays[i]) } else { None }, "{label}");
                assert_eq!(first[i], if wanted { tree.first_hit(&rays[i]) } else { None }, "{label}");
            }
        }
    }
}
