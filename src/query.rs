//! Queries common to every engine, and their parallel batch forms.

use crate::brute::BruteForce;
use crate::geometry::{Hit, Ray, Triangle};
use crate::kdtree::{BATCH_CHUNK, KdTree, ScatteredChooser};
use rayon::prelude::*;

/// The fewest rays handed to one rayon task (see [`run_length`]).
const MIN_RUN: usize = 64;

/// Runs per thread that a batch too small for runs of [`BATCH_CHUNK`] is cut into.
const RUNS_PER_THREAD: usize = 4;

/// The length of the runs a batch of `rays` rays is cut into on `threads` threads:
/// [`BATCH_CHUNK`], or shorter where that would leave threads without a run. Runs of 4,096
/// would give `bench`'s 2,000-ray brute-force sample, whose every ray tests every triangle, to
/// one thread of two.
fn run_length(rays: usize, threads: usize) -> usize {
    rays.div_ceil(RUNS_PER_THREAD * threads.max(1)).clamp(MIN_RUN, BATCH_CHUNK)
}

/// `query` over consecutive runs of rays (each [`run_length`] long but the last, in order) on
/// the current rayon pool. Each run answers into a buffer of its own (on the heap: 80 KB of
/// closest hits would be a large frame on a caller's stack), copied into the result's
/// uninitialized memory: filling the result with defaults first was one thread writing 20 MB
/// per million closest hits before the parallel part began.
fn map_ray_runs<T: Copy + Default + Send>(rays: &[Ray], query: impl Fn(&[Ray], &mut [T]) + Sync) -> Vec<T> {
    let run = run_length(rays.len(), rayon::current_num_threads());
    let mut out = Vec::with_capacity(rays.len());
    out.spare_capacity_mut()[..rays.len()].par_chunks_mut(run).zip(rays.par_chunks(run)).for_each(|(slots, rays)| {
        let mut answers = vec![T::default(); rays.len()];
        query(rays, &mut answers);
        for (slot, &answer) in slots.iter_mut().zip(answers.iter()) {
            slot.write(answer);
        }
    });
    // SAFETY: the runs' slots cover the first `rays.len()` elements exactly (the same chunk
    // size over slices of the same length), and each run wrote all of its slots; a panic in a
    // run propagates before this line, leaving the vector empty.
    unsafe { out.set_len(rays.len()) };
    out
}

/// `query` for every ray, in order, in parallel as [`map_ray_runs`] schedules it.
pub(crate) fn map_rays<T: Copy + Default + Send>(rays: &[Ray], query: impl Fn(&Ray) -> T + Sync) -> Vec<T> {
    map_ray_runs(rays, |rays, answers| {
        for (a, r) in answers.iter_mut().zip(rays) {
            *a = query(r);
        }
    })
}

/// Anything that answers closest-hit and any-hit ray queries.
///
/// ```
/// use kdray::geometry::{Ray, Triangle, Vec3};
/// use kdray::kdtree::{BuildConfig, KdTree};
/// use kdray::mesh::Mesh;
/// use kdray::query::Intersector;
/// let t = Triangle::new(Vec3::new(-1.0, -1.0, 3.0), Vec3::new(1.0, -1.0, 3.0), Vec3::new(0.0, 1.0, 3.0));
/// let tree = KdTree::build(&Mesh::from_triangles(&[t]).unwrap(), &BuildConfig::default());
/// let rays = vec![Ray::new(Vec3::ZERO, Vec3::Z), Ray::new(Vec3::ZERO, Vec3::NEG_Z)];
/// let hits = tree.intersect_all(&rays);
/// assert_eq!(hits[0].map(|h| h.triangle), Some(0));
/// assert!(hits[1].is_none());
/// ```
pub trait Intersector: Sync {
    /// The closest hit in the ray's range, lowest triangle index on ties.
    fn closest_hit(&self, ray: &Ray) -> Option<Hit>;

    /// Whether anything is hit in the ray's range.
    fn any_hit(&self, ray: &Ray) -> bool;

    /// Some hit in the ray's range, not necessarily the closest: the hit an any-hit query
    /// stops at. By default the closest hit.
    fn first_hit(&self, ray: &Ray) -> Option<Hit> {
        self.closest_hit(ray)
    }

    /// [`Intersector::closest_hit`] for a run of rays on the calling thread, written to `out`
    /// (one answer per ray). Engines that trace several rays at once override it; the batch
    /// queries below are built on it.
    fn closest_hits(&self, rays: &[Ray], out: &mut [Option<Hit>]) {
        for (o, r) in out.iter_mut().zip(rays) {
            *o = self.closest_hit(r);
        }
    }

    /// [`Intersector::any_hit`] for a run of rays on the calling thread, as
    /// [`Intersector::closest_hits`].
    fn any_hits(&self, rays: &[Ray], out: &mut [bool]) {
        for (o, r) in out.iter_mut().zip(rays) {
            *o = self.any_hit(r);
        }
    }

    /// [`Intersector::first_hit`] for a run of rays on the calling thread, as
    /// [`Intersector::closest_hits`].
    fn first_hits(&self, rays: &[Ray], out: &mut [Option<Hit>]) {
        for (o, r) in out.iter_mut().zip(rays) {
            *o = self.first_hit(r);
        }
    }

    /// [`Intersector::first_hit`] for every ray, in parallel on the current rayon pool.
    fn first_hit_all(&self, rays: &[Ray]) -> Vec<Option<Hit>> {
        map_ray_runs(rays, |r, out| self.first_hits(r, out))
    }

    /// The corners of triangle `index` of the mesh, if there is one.
    fn triangle(&self, index: u32) -> Option<Triangle>;

    /// [`Intersector::closest_hit`] for every ray, in parallel on the current rayon pool.
    fn intersect_all(&self, rays: &[Ray]) -> Vec<Option<Hit>> {
        map_ray_runs(rays, |r, out| self.closest_hits(r, out))
    }

    /// [`Intersector::any_hit`] for every ray, in parallel on the current rayon pool.
    fn occluded_all(&self, rays: &[Ray]) -> Vec<bool> {
        map_ray_runs(rays, |r, out| self.any_hits(r, out))
    }
}

impl Intersector for KdTree {
    fn closest_hit(&self, ray: &Ray) -> Option<Hit> {
        self.intersect(ray)
    }
    fn any_hit(&self, ray: &Ray) -> bool {
        self.occluded(ray)
    }
    fn first_hit(&self, ray: &Ray) -> Option<Hit> {
        KdTree::first_hit(self, ray)
    }
    /// Coherent groups of four (sixteen on processors with AVX-512) go through the packet
    /// traversal, the other rays through the interleaved tracer (see
    /// [`KdTree::intersect_stream`]).
    fn closest_hits(&self, rays: &[Ray], out: &mut [Option<Hit>]) {
        self.intersect_stream(rays, out);
    }
    /// Packets and interleaved rays, as [`Intersector::closest_hits`].
    fn any_hits(&self, rays: &[Ray], out: &mut [bool]) {
        self.occluded_stream(rays, out);
    }
    /// Packets and interleaved rays, as [`Intersector::closest_hits`].
    fn first_hits(&self, rays: &[Ray], out: &mut [Option<Hit>]) {
        self.first_hit_stream(rays, out);
    }
    /// Packets for coherent groups; the scattered rays interleaved or one by one, whichever
    /// the batch's first runs find faster (the answers are the same either way).
    fn intersect_all(&self, rays: &[Ray]) -> Vec<Option<Hit>> {
        let chooser = ScatteredChooser::for_batch(rays.len());
        map_ray_runs(rays, |r, out| self.intersect_run(r, out, chooser.as_ref()))
    }
    /// As [`Intersector::intersect_all`], each ray stopping at its first hit. Each run turns
    /// its hits into flags on its own thread (the whole batch's hits turned into flags
    /// afterwards on one thread made any-hit queries on camera rays slower than closest-hit).
    fn occluded_all(&self, rays: &[Ray]) -> Vec<bool> {
        let chooser = ScatteredChooser::for_batch(rays.len());
        map_ray_runs(rays, |r, out| self.occluded_run(r, out, chooser.as_ref()))
    }
    /// As [`Intersector::intersect_all`], each ray stopping at its first hit.
    fn first_hit_all(&self, rays: &[Ray]) -> Vec<Option<Hit>> {
        let chooser = ScatteredChooser::for_batch(rays.len());
        map_ray_runs(rays, |r, out| self.first_hit_run(r, out, chooser.as_ref()))
    }
    fn triangle(&self, index: u32) -> Option<Triangle> {
        self.triangles().get(index as usize).copied()
    }
}

impl Intersector for BruteForce {
    fn closest_hit(&self, ray: &Ray) -> Option<Hit> {
        self.intersect(ray)
    }
    fn any_hit(&self, ray: &Ray) -> bool {
        self.occluded(ray)
    }
    fn triangle(&self, index: u32) -> Option<Triangle> {
        self.triangles().get(index as usize).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vec3;

    /// Large batches go in runs of `BATCH_CHUNK`; small ones still reach every thread.
    #[test]
    fn runs_are_long_for_large_batches_and_spread_small_ones_over_the_threads() {
        assert_eq!(run_length(1_000_000, 2), BATCH_CHUNK);
        assert_eq!(run_length(2_000, 2), 250);
        assert_eq!(run_length(2_000, 1), 500);
        assert_eq!(run_length(10, 8), MIN_RUN);
        assert_eq!(run_length(0, 0), MIN_RUN);
        for (rays, threads) in [(2_000usize, 2), (8_192, 2), (50_000, 16), (100_000, 4)] {
            assert!(rays.div_ceil(run_length(rays, threads)) >= threads, "{rays} rays, {threads} threads");
        }
    }

    /// Every ray gets its own answer, in order, whatever the batch's length against the run
    /// length (empty, just over the shortest run, one short of a full run, exactly one, one
    /// over, several, many).
    #[test]
    fn batches_answer_every_ray_in_order() {
        for n in [
            0,
            1,
            MIN_RUN + 1,
            BATCH_CHUNK - 1,
            BATCH_CHUNK,
            BATCH_CHUNK + 1,
            5 * BATCH_CHUNK + 17,
            40 * BATCH_CHUNK + 3,
        ] {
            let rays: Vec<Ray> = (0..n).map(|i| Ray::new(Vec3::new(i as f32, 0.0, 0.0), Vec3::X)).collect();
            let answers = map_rays(&rays, |r| r.origin.x as u32);
            assert_eq!(answers, (0..n as u32).collect::<Vec<_>>(), "{n} rays");
        }
    }
}
