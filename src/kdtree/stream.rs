//! Interleaved traversal of independent rays, for incoherent rays.
//!
//! On incoherent rays the single-ray loop waits on memory: every visited node is a likely cache
//! miss, and the next node's address depends on the previous load. Tracing several rays at
//! once hides that latency: each step advances one ray by one node and prefetches the node it
//! goes to next, then moves on to the next ray, so by the time a ray's turn comes back its node
//! has arrived. Each ray still takes exactly the single-ray path's decisions, in the same order,
//! so the answers are bit-identical.

use super::KdTree;
use super::traverse::{Silent, Walk, prefetch};
use crate::geometry::{Hit, Ray};

/// Rays in flight at once: enough loads outstanding to cover a memory round trip (8, 12, 16
/// and 32 measured on the dragon; 12 to 32 within noise of each other, 4 clearly slower).
const IN_FLIGHT: usize = 16;

impl KdTree {
    /// Answers `rays[i]` for every `i` in `which` into `out[i]`, up to [`IN_FLIGHT`] rays at a
    /// time, interleaved node by node. With `ANY_HIT` each ray stops at its first hit, as
    /// [`KdTree::first_hit`] does; otherwise the answer is [`KdTree::intersect`]'s.
    pub(super) fn trace_interleaved<const ANY_HIT: bool>(
        &self,
        rays: &[Ray],
        which: impl IntoIterator<Item = usize>,
        out: &mut [Option<Hit>],
    ) {
        let mut pending = which.into_iter();
        let mut slots: Vec<(usize, Walk)> = Vec::with_capacity(IN_FLIGHT);
        while slots.len() < IN_FLIGHT {
            match self.next_walk(rays, &mut pending, out) {
                Some(w) => slots.push(w),
                None => break,
            }
        }
        let mut k = 0;
        while !slots.is_empty() {
            let (i, walk) = &mut slots[k];
            if walk.step::<ANY_HIT, true, _>(self, &mut Silent) {
                prefetch(&self.nodes[walk.node as usize]);
                k += 1;
            } else {
                out[*i] = walk.best;
                match self.next_walk(rays, &mut pending, out) {
                    Some(w) => slots[k] = w,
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

    /// The walk of the next pending ray that enters the root box; the ones before it that miss
    /// are answered on the way.
    #[inline(always)]
    fn next_walk(
        &self,
        rays: &[Ray],
        pending: &mut impl Iterator<Item = usize>,
        out: &mut [Option<Hit>],
    ) -> Option<(usize, Walk)> {
        for i in pending {
            match Walk::start(self, &rays[i]) {
                Some(w) => {
                    prefetch(&self.nodes[0]);
                    return Some((i, w));
                }
                None => out[i] = None,
            }
        }
        None
    }
}
