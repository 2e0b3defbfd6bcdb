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
            if walk.step::<ANY_HIT, true, _>(self, &mut Silent) {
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
            if walk.restart(self, &rays[i]) {
                prefetch(&self.nodes[0]);
                return Some(i);
            }
            out[i] = None;
        }
        None
    }
}
