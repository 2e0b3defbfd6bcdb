//! Unrelated rays walking the tree at once, one per lane of vector registers: the scattered
//! rays' tracer of the batch's AVX-512 copy (sixteen lanes) and of its AVX2 copy (eight).
//!
//! The interleaved tracer of `stream.rs` advances 16 walks in turn, one scalar step at a time;
//! on scattered rays it is bound by the instructions of those steps (about a hundred per node).
//! Here each lane holds one walk and a round advances every lane at an internal node by one
//! node with vector instructions: the lanes' nodes are gathered, the child choice is computed
//! in the lanes, the far children are pushed to per-lane stacks and the popped entries
//! gathered back. Lanes at a leaf are handled one by one, several triangles at a time
//! (`leaf.rs`): a lane that reaches a leaf asks for its triangles in that round and tests them
//! in the next, so that the load overlaps with the other lanes' steps. A lane whose walk ends
//! takes the next ray.
//!
//! Two such sets of sixteen walks take rounds in turn (four sets of eight with AVX2). At the
//! end of its round a set asks for the node each of its lanes goes to next, and the other
//! sets' rounds give those loads time to arrive before the gather; with one set the gather
//! came right after the requests. One thread, 300,000 rays, two sets of sixteen against one:
//! the dragon's diffuse and random rays 0.82-0.88 and 0.87-0.91 of the time, the others within
//! noise (0.95-1.03); three and four sets of sixteen were no faster than two.
//!
//! With AVX-512, new rays are set up sixteen at a time in the lanes too
//! ([`set_up_in_lanes`]): the reciprocals, the distance pad, the clip to the root box
//! and the triangle test's permutation and shear, which one ray at a time cost 15-23 ns, about
//! a fifth of a short walk. One thread, 300,000 rays, against the set-up one ray at a time:
//! Sponza's diffuse and random rays 0.61 and 0.91 of the time, the conference room's 0.92 and
//! 0.92, the bunny's 0.97 and 0.91, the dragon's 1.02 and 0.96.
//!
//! In the AVX-512 kernel a run's walks start below the root where that pays: the first
//! [`PROBED_RAYS`] rays of a run start where the descent of `start.rs` ends (its bounds
//! computed in the set-up's lanes, the descent taken in the lanes too, two gathers a level),
//! and the run goes on descending only if they skipped at least [`DESCENT_MIN_LEVELS`]
//! levels per ray. A lane-step of a round costs only about ten cycles, so a descent pays for
//! its set-up only where it skips many: the conference room's diffuse rays, which start just
//! outside its walls, skip about 7.6 levels, other scattered rays 0.1 to 4.2.
//!
//! The vector part of a round (the step at internal nodes and the node requests) is written
//! once per instruction set, behind [`LaneKernel`]; the rest (leaves, new rays and their
//! set-up, which runs in the kernel's [`Lanes`] type, the rounds) is shared. The AVX2 kernel
//! has no scatter and no mask registers: it pushes and pops with scalar stores and loads and
//! keeps its masks in vector lanes, turning them into bits where the shared part needs them.
//!
//! Each lane makes exactly the decisions of `Walk::step_flat` and starts from exactly the
//! set-up of `TraversalRay::entering` and `PreparedRay::new` (the same IEEE operations on the
//! same numbers, with no fused multiply-add, and `MINPS`/`MAXPS` only where no operand can be
//! NaN or with the one that can be NaN first, so that the other comes out as with `f32::max`),
//! so the answers are those of the single-ray queries, bit for bit.
//!
//! One thread, 300,000 rays, one set of sixteen against the interleaved scalar walks: the
//! bunny's diffuse and random rays 0.71 and 0.78 of the time, the dragon's 0.82 and 0.86, the
//! conference room's 0.74 and 0.95, Sponza's 0.95 and 0.79.
//!
//! `docs/traversal.md` says where a round's time goes and which changes to it were measured
//! and dropped.

use super::KdTree;
use super::lanes::{F32x8Avx2, F32x16, LaneMask, Lanes, set_bits};
use super::leaf::{Leaf, LeafWidth, test_leaf};
use super::start::segment_bounds_in_lanes;
use super::traverse::{DONE, SPLIT_ERROR, TRIANGLE_ERROR, TraversalRay, prefetch_all, unsplit_sides};
use crate::geometry::{Hit, PreparedRay, Ray, Vec3};
use std::arch::x86_64::*;

/// The first rays of a run in the AVX-512 lanes, whose walks start where the descent of
/// `start.rs` ends; the run keeps descending only if they skipped at least
/// [`DESCENT_MIN_LEVELS`] levels per ray on average (see [`Arrivals::note_descent`]).
const PROBED_RAYS: usize = 64;
/// The levels per ray a descent must skip to pay for itself in the lane walks. One thread,
/// 100,000 rays, every run descending against none: the conference room's diffuse rays (7.6
/// levels) 0.92-0.93 of the time, the bunny's (4.2) 0.98-1.01, random rays (1.8-2.7 levels)
/// 1.03-1.17.
const DESCENT_MIN_LEVELS: u32 = 6;

/// Stack entries per lane: one push per level, plus the bottom entry.
const STACK_DEPTH: usize = super::MAX_LEVELS as usize + 2;

/// One value per lane, aligned for a vector load.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct PerLane<T: Copy, const N: usize>([T; N]);

/// The walks of `N` lanes, structure of arrays: the vector part loads and stores whole
/// rows, the scalar part (leaves, new rays) reads and writes single lanes. Lane masks are
/// bits of a `u16` (`N` is at most 16).
struct Walks<const N: usize> {
    /// The lanes with a walk.
    active: u16,
    /// The lanes at a leaf whose triangles were asked for in the previous round.
    staged: u16,
    node: PerLane<u32, N>,
    t0: PerLane<f32, N>,
    t1: PerLane<f32, N>,
    best_t: PerLane<f32, N>,
    /// Stack length per lane; entry 0 is a bottom entry whose node is [`DONE`].
    stack_len: PerLane<u32, N>,
    origin: [PerLane<f32, N>; 3],
    direction: [PerLane<f32, N>; 3],
    inv_dir: [PerLane<f32, N>; 3],
    pad: PerLane<f32, N>,
    tmin: PerLane<f32, N>,
    /// Per axis, the lanes whose direction is negative on it.
    negative: [u16; 3],
    /// Per-lane stacks, entry `k` of lane `l` at `k * N + l`: the node, and the interval as
    /// one 64-bit word (`t0`'s bits low, `t1`'s high).
    stack_node: Vec<u32>,
    stack_t: Vec<u64>,
    prepared: [PreparedRay; N],
    best: [Option<Hit>; N],
    ray: [usize; N],
}

impl<const N: usize> Walks<N> {
    fn new() -> Walks<N> {
        let zero = PerLane([0.0f32; N]);
        let idle = PreparedRay::new(&Ray::new(Vec3::ZERO, Vec3::X));
        Walks {
            active: 0,
            staged: 0,
            node: PerLane([DONE; N]),
            t0: zero,
            t1: zero,
            best_t: zero,
            stack_len: PerLane([0; N]),
            origin: [zero; 3],
            direction: [zero; 3],
            inv_dir: [zero; 3],
            pad: zero,
            tmin: zero,
            negative: [0; 3],
            stack_node: vec![DONE; STACK_DEPTH * N],
            stack_t: vec![0; STACK_DEPTH * N],
            prepared: [idle; N],
            best: [None; N],
            ray: [usize::MAX; N],
        }
    }

    /// Pops lane `lane`'s top entry into its current node and interval.
    #[inline(always)]
    fn pop(&mut self, lane: usize) {
        let k = self.stack_len.0[lane] as usize - 1;
        self.stack_len.0[lane] = k as u32;
        let at = k * N + lane;
        self.node.0[lane] = self.stack_node[at];
        (self.t0.0[lane], self.t1.0[lane]) = unpack_interval(self.stack_t[at]);
    }

    /// Pushes `(node, t0, t1)` on lane `lane`'s stack.
    #[inline(always)]
    fn push(&mut self, lane: usize, node: u32, t0: f32, t1: f32) {
        let k = self.stack_len.0[lane] as usize;
        self.stack_len.0[lane] = k as u32 + 1;
        let at = k * N + lane;
        self.stack_node[at] = node;
        self.stack_t[at] = pack_interval(t0, t1);
    }
}

/// A stack entry's interval as one word, `t0`'s bits low and `t1`'s high (x86 is little-endian,
/// so in memory the word is the pair of floats `t0`, `t1`), so that the AVX-512 kernel moves an
/// entry's interval as one 64-bit element of a scatter or gather: a push scatters 16 elements
/// and a pop gathers 16 where separate `t0` and `t1` stacks took 32 each. One thread, 200,000
/// rays, both layouts in one process alternating pass by pass, 16 pairs, two runs: 0.92-0.97
/// of the time on six of the eight scattered kinds of the bunny, the dragon, Sponza and the
/// conference room, 0.97-0.995 on Sponza's and the conference room's diffuse rays; the AVX2
/// kernel, which reads the pairs with two gathers as before, level (0.98-1.01).
#[inline(always)]
fn pack_interval(t0: f32, t1: f32) -> u64 {
    u64::from(t0.to_bits()) | (u64::from(t1.to_bits()) << 32)
}

/// The interval of [`pack_interval`].
#[inline(always)]
fn unpack_interval(word: u64) -> (f32, f32) {
    (f32::from_bits(word as u32), f32::from_bits((word >> 32) as u32))
}

/// The vector part of a round for one instruction set, `N` lanes wide. Every method must
/// only be called from a function compiled with that set's features, into which it is inlined.
trait LaneKernel<const N: usize> {
    /// How a lane at a leaf tests its triangles.
    const LEAF_WIDTH: LeafWidth;

    /// The lane type new rays are set up in ([`set_up_in_lanes`]).
    type Floats: Lanes<N>;

    /// One step of every active lane at an internal node, as `Walk::step_flat` takes it;
    /// returns the active lanes at a leaf, which the round leaves alone.
    ///
    /// # Safety
    /// The processor must have the kernel's features (the caller is compiled with them).
    unsafe fn inner_round(tree: &KdTree, w: &mut Walks<N>) -> u16;

    /// Asks for the node of every lane whose walk goes on (a lane with no walk or at the end
    /// of one asks for the root); returns the lanes whose walk is over.
    ///
    /// # Safety
    /// As for [`LaneKernel::inner_round`].
    unsafe fn request_nodes(tree: &KdTree, w: &Walks<N>) -> u16;

    /// Whether walks start where [`LaneKernel::descend`] takes them (in the runs where that
    /// pays, [`Arrivals::note_descent`]) rather than at the root.
    const DESCENDS: bool = false;

    /// `KdTree::start_node` in the lanes for the group of `a`'s lanes in `descending`: the
    /// node where each walk starts, into `a.start`; a lane whose segment lies in an empty leaf
    /// of the stored tail leaves `a.enters` (its walk would end with no hit). Returns the
    /// levels descended, summed over the lanes.
    ///
    /// # Safety
    /// As for [`LaneKernel::inner_round`].
    unsafe fn descend(_tree: &KdTree, _a: &mut Arrivals<'_, N>) -> u32 {
        unreachable!("only a kernel that descends is asked to")
    }
}

/// The sixteen-lane kernel, in AVX-512 registers.
struct Avx512Lanes;

/// The eight-lane kernel, in AVX2 registers.
struct Avx2Lanes;

impl KdTree {
    super::isa::avx512_copy! {
        /// Answers `rays[i]` for every `i` in `which` into `out[i]`, two sets of sixteen walks in
        /// the lanes of AVX-512 registers; with `ANY_HIT` each ray stops at its first hit, as
        /// [`KdTree::first_hit`] does, otherwise the answer is [`KdTree::intersect`]'s.
        pub(super) fn trace_lanes_avx512<const ANY_HIT: bool>(&self, rays: &[Ray], which: &[usize], out: &mut [Option<Hit>]) {
            self.trace_lanes::<ANY_HIT, 16, 2, Avx512Lanes>(rays, which, out)
        }
    }

    super::isa::avx2_copy! {
        /// [`KdTree::trace_lanes_avx512`] with four sets of eight walks in the lanes of AVX2
        /// registers, so that as many walks are in flight (one thread, 100,000 rays, four
        /// sets against two, alternating pass by pass: the dragon's scattered rays 0.92-0.97
        /// of the time, the other meshes' 0.96-1.03).
        pub(super) fn trace_lanes_avx2<const ANY_HIT: bool>(&self, rays: &[Ray], which: &[usize], out: &mut [Option<Hit>]) {
            self.trace_lanes::<ANY_HIT, 8, 4, Avx2Lanes>(rays, which, out)
        }
    }

    /// The lane walks with kernel `K`, `SETS` sets of `N` lanes taking rounds in turn (so
    /// `SETS * N` walks in flight), inlined into that kernel's copy (above) so that the
    /// intrinsics compile to single instructions.
    #[inline(always)]
    fn trace_lanes<const ANY_HIT: bool, const N: usize, const SETS: usize, K: LaneKernel<N>>(
        &self,
        rays: &[Ray],
        which: &[usize],
        out: &mut [Option<Hit>],
    ) {
        let mut sets: [Walks<N>; SETS] = std::array::from_fn(|_| Walks::new());
        let mut pending = Arrivals::new(which, K::DESCENDS);
        for w in &mut sets {
            for lane in 0..N {
                if self.start_lane::<N, K>(w, lane, rays, &mut pending, out) {
                    w.active |= 1 << lane;
                }
            }
        }
        while sets.iter().any(|w| w.active != 0) {
            for w in &mut sets {
                if w.active != 0 {
                    self.round::<ANY_HIT, N, K>(w, rays, &mut pending, out);
                }
            }
        }
    }

    /// One round of the set `w`: a step of its lanes at internal nodes, the leaves of its lanes
    /// whose triangles were asked for in its previous round, new rays for the lanes whose walk
    /// ended, and a request for the node of every other lane, which the other set's round gives
    /// time to arrive (see the module documentation).
    #[inline(always)]
    fn round<const ANY_HIT: bool, const N: usize, K: LaneKernel<N>>(
        &self,
        w: &mut Walks<N>,
        rays: &[Ray],
        pending: &mut Arrivals<'_, N>,
        out: &mut [Option<Hit>],
    ) {
        // SAFETY: this function is only compiled into the kernel's copy (`trace_lanes`).
        let leaf = unsafe { K::inner_round(self, w) };
        let arriving = leaf & !w.staged;
        for lane in set_bits(arriving as u32) {
            let node = self.nodes[w.node.0[lane] as usize];
            prefetch_all(self.leaf_rows.leaf(node).values());
        }
        for lane in set_bits((leaf & !arriving) as u32) {
            self.leaf_lane::<ANY_HIT, N>(w, lane, K::LEAF_WIDTH);
        }
        w.staged = arriving;
        // SAFETY: as above.
        let done = unsafe { K::request_nodes(self, w) } & w.active;
        for lane in set_bits(done as u32) {
            out[w.ray[lane]] = w.best[lane];
            if !self.start_lane::<N, K>(w, lane, rays, pending, out) {
                w.active &= !(1 << lane);
            }
        }
    }

    /// Tests lane `lane`'s leaf, as `Walk::step_flat` does, `width` triangles at a time, and
    /// pops its next node.
    #[inline(always)]
    fn leaf_lane<const ANY_HIT: bool, const N: usize>(&self, w: &mut Walks<N>, lane: usize, width: LeafWidth) {
        let node = self.nodes[w.node.0[lane] as usize];
        // A leaf that starts beyond the closest hit is a stale stack entry: skipped.
        let leaf = if w.t0.0[lane] <= w.best_t.0[lane] { self.leaf_rows.leaf(node) } else { Leaf::EMPTY };
        let (best_t, best) = (&mut w.best_t.0[lane], &mut w.best[lane]);
        if test_leaf::<ANY_HIT>(&w.prepared[lane], leaf, w.tmin.0[lane], best_t, best, width) {
            // The pop below then reaches the bottom entry: the walk is over.
            w.stack_len.0[lane] = 1;
        }
        w.pop(lane);
    }

    /// Gives `lane` the next pending ray that enters the root box, answering the rays before
    /// it that miss; false when none is left.
    #[inline(always)]
    fn start_lane<const N: usize, K: LaneKernel<N>>(
        &self,
        w: &mut Walks<N>,
        lane: usize,
        rays: &[Ray],
        pending: &mut Arrivals<'_, N>,
        out: &mut [Option<Hit>],
    ) -> bool {
        loop {
            if pending.next == pending.group.len() && !self.set_up_next::<N, K>(pending, rays) {
                return false;
            }
            let k = pending.next;
            pending.next += 1;
            let (i, bit) = (pending.group[k], 1u16 << k);
            let ray = &rays[i];
            // Rays set up one by one start at the root, those set up in the lanes where the
            // descent left them (the root without one).
            let set_up = if pending.by_ray & bit != 0 {
                TraversalRay::entering(self, ray)
                    .map(|(tr, t0, t1)| (tr.inv_dir, tr.pad, t0, t1, PreparedRay::new(ray), 0))
            } else {
                (pending.enters & bit != 0).then(|| pending.set_up(k, ray))
            };
            let Some((inv_dir, pad, t0, t1, prepared, start)) = set_up else {
                out[i] = None;
                continue;
            };
            let bit = 1u16 << lane;
            for (a, inv) in inv_dir.into_iter().enumerate() {
                w.origin[a].0[lane] = ray.origin[a];
                w.direction[a].0[lane] = ray.direction[a];
                w.inv_dir[a].0[lane] = inv;
                w.negative[a] = if ray.direction[a] < 0.0 { w.negative[a] | bit } else { w.negative[a] & !bit };
            }
            w.pad.0[lane] = pad;
            w.tmin.0[lane] = ray.tmin;
            w.best_t.0[lane] = ray.tmax;
            (w.t0.0[lane], w.t1.0[lane]) = (t0, t1);
            w.node.0[lane] = start;
            w.stack_len.0[lane] = 1;
            w.prepared[lane] = prepared;
            w.best[lane] = None;
            w.ray[lane] = i;
            return true;
        }
    }

    /// Takes up to `N` more pending rays and computes their set-up in the lanes, and, while
    /// the run descends (see [`Arrivals::note_descent`]), the nodes where their walks start
    /// (`start.rs`); false when none is left.
    #[inline(always)]
    fn set_up_next<const N: usize, K: LaneKernel<N>>(&self, a: &mut Arrivals<'_, N>, rays: &[Ray]) -> bool {
        (a.group, a.rest) = a.rest.split_at(a.rest.len().min(N));
        a.next = 0;
        if a.group.is_empty() {
            return false;
        }
        // Inlined into the kernel's copy (`trace_lanes`), as this function is.
        set_up_in_lanes::<N, K::Floats>(self, a, rays);
        if K::DESCENDS && a.descend {
            // SAFETY: this function is only compiled into the kernel's copy (`trace_lanes`).
            let levels = unsafe { K::descend(self, a) };
            a.note_descent(levels);
        }
        true
    }
}

impl LaneKernel<16> for Avx512Lanes {
    const LEAF_WIDTH: LeafWidth = LeafWidth::Sixteen;
    /// One thread, 100,000 rays, against walks from the root, alternating pass by pass: the
    /// conference room's diffuse rays 0.92-0.93 of the time, the other scattered kinds
    /// 0.99-1.01 (their runs stop descending after the first rays). In the AVX2 kernel the
    /// descent did not pay even there (1.00-1.01), so its walks start at the root.
    const DESCENDS: bool = true;
    type Floats = F32x16;

    /// One step of every active lane at an internal node, as `Walk::step_flat` takes it;
    /// returns the active lanes at a leaf, which the round leaves alone.
    ///
    /// # Safety
    /// The processor must have AVX-512 F (the caller is compiled with it).
    #[inline(always)]
    unsafe fn inner_round(tree: &KdTree, w: &mut Walks<16>) -> u16 {
        let active = w.active;
        unsafe {
            let one = _mm512_set1_epi32(1);
            let three = _mm512_set1_epi32(3);
            let tail = _mm512_set1_epi32(tree.empty_tail as i32);
            let infinity = _mm512_set1_ps(f32::INFINITY);
            let lane_ids = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
            let interleave_low = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
            let interleave_high = _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
            let evens = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
            let odds = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
            // A node is two 32-bit words, the payload (split or first index) and the flags.
            let words = tree.nodes.as_ptr().cast::<i32>();
            let node = _mm512_load_si512(w.node.0.as_ptr().cast());
            let twice = _mm512_slli_epi32::<1>(node);
            let payload = _mm512_mask_i32gather_epi32::<4>(_mm512_setzero_si512(), active, twice, words);
            let flags =
                _mm512_mask_i32gather_epi32::<4>(_mm512_setzero_si512(), active, _mm512_add_epi32(twice, one), words);
            let axis = _mm512_and_si512(flags, three);
            let leaf = _mm512_mask_cmpeq_epi32_mask(active, axis, three);
            let inner = active & !leaf;
            if inner == 0 {
                return leaf;
            }
            // The ray's values on each lane's split axis.
            let on_x = _mm512_cmpeq_epi32_mask(axis, _mm512_setzero_si512());
            let on_y = _mm512_cmpeq_epi32_mask(axis, one);
            let on_z = !(on_x | on_y);
            // A macro rather than a closure: a closure is a function of its own, compiled
            // without the caller's target features.
            macro_rules! on_axis {
                ($rows:expr) => {{
                    let x = _mm512_load_ps($rows[0].0.as_ptr());
                    let y = _mm512_load_ps($rows[1].0.as_ptr());
                    let z = _mm512_load_ps($rows[2].0.as_ptr());
                    _mm512_mask_blend_ps(on_x, _mm512_mask_blend_ps(on_y, z, y), x)
                }};
            }
            let origin = on_axis!(w.origin);
            let inv_dir = on_axis!(w.inv_dir);
            let negative = (on_x & w.negative[0]) | (on_y & w.negative[1]) | (on_z & w.negative[2]);
            let split = _mm512_castsi512_ps(payload);
            let t_split = _mm512_mul_ps(_mm512_sub_ps(split, origin), inv_dir);
            let magnitude = _mm512_abs_ps(t_split);
            let pad =
                _mm512_add_ps(_mm512_load_ps(w.pad.0.as_ptr()), _mm512_mul_ps(_mm512_set1_ps(SPLIT_ERROR), magnitude));
            let mut near = _mm512_sub_ps(t_split, pad);
            let mut far = _mm512_add_ps(t_split, pad);
            let t0 = _mm512_load_ps(w.t0.0.as_ptr());
            let t1 = _mm512_load_ps(w.t1.0.as_ptr());
            let mut needs_first = _mm512_cmp_ps_mask::<_CMP_GE_OQ>(far, t0);
            let mut needs_second = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(near, t1);
            let unsplit = inner & !_mm512_cmp_ps_mask::<_CMP_LT_OQ>(magnitude, infinity);
            if unsplit != 0 {
                let mut axes = PerLane([0u32; 16]);
                let mut splits = PerLane([0f32; 16]);
                _mm512_store_si512(axes.0.as_mut_ptr().cast(), axis);
                _mm512_store_ps(splits.0.as_mut_ptr(), split);
                let (first, second) = unsplit_choice(w, unsplit, &axes.0, &splits.0);
                needs_first = (needs_first & !unsplit) | first;
                needs_second = (needs_second & !unsplit) | second;
                near = _mm512_mask_blend_ps(unsplit, near, _mm512_set1_ps(f32::NEG_INFINITY));
                far = _mm512_mask_blend_ps(unsplit, far, infinity);
            }
            // A node that starts beyond the closest hit needs nothing (a stale stack entry).
            let alive = inner & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(t0, _mm512_load_ps(w.best_t.0.as_ptr()));
            needs_first &= alive;
            needs_second &= alive;
            let both = needs_first & needs_second;
            let left = _mm512_add_epi32(node, one);
            let right = _mm512_srli_epi32::<2>(flags);
            let first = _mm512_mask_blend_epi32(negative, left, right);
            let second = _mm512_mask_blend_epi32(negative, right, left);
            // Push the far child where both are needed and it is stored.
            let push = both & _mm512_cmplt_epu32_mask(second, tail);
            let stack_len = _mm512_load_si512(w.stack_len.0.as_ptr().cast());
            let slot = _mm512_add_epi32(_mm512_slli_epi32::<4>(stack_len), lane_ids);
            let stack_node = w.stack_node.as_mut_ptr().cast::<i32>();
            let stack_t = w.stack_t.as_mut_ptr().cast::<i64>();
            _mm512_mask_i32scatter_epi32::<4>(stack_node, push, slot, second);
            // The intervals as (t0, t1) pairs, lanes 0-7 and 8-15, one 64-bit element each.
            let pushed_t0 = _mm512_max_ps(t0, near);
            let low = _mm512_castps_si512(_mm512_permutex2var_ps(pushed_t0, interleave_low, t1));
            let high = _mm512_castps_si512(_mm512_permutex2var_ps(pushed_t0, interleave_high, t1));
            let (slot_low, slot_high) = (_mm512_castsi512_si256(slot), _mm512_extracti64x4_epi64::<1>(slot));
            _mm512_mask_i32scatter_epi64::<8>(stack_t, push as u8, slot_low, low);
            _mm512_mask_i32scatter_epi64::<8>(stack_t, (push >> 8) as u8, slot_high, high);
            let stack_len = _mm512_mask_add_epi32(stack_len, push, stack_len, one);
            // Go on to the nearer needed child, or pop where no child is needed.
            let next = _mm512_mask_blend_epi32(needs_first, second, first);
            let goes_on = (needs_first | needs_second) & _mm512_cmplt_epu32_mask(next, tail);
            let pops = inner & !goes_on;
            let t1_next = _mm512_mask_blend_ps(both, t1, _mm512_min_ps(t1, far));
            let stack_len = _mm512_mask_sub_epi32(stack_len, pops, stack_len, one);
            let top = _mm512_add_epi32(_mm512_slli_epi32::<4>(stack_len), lane_ids);
            let node_next = _mm512_mask_i32gather_epi32::<4>(next, pops, top, stack_node.cast_const());
            // The popped pairs, split back into a `t0` row and a `t1` row.
            let (top_low, top_high) = (_mm512_castsi512_si256(top), _mm512_extracti64x4_epi64::<1>(top));
            let zero = _mm512_setzero_si512();
            let low = _mm512_mask_i32gather_epi64::<8>(zero, pops as u8, top_low, stack_t.cast_const());
            let high = _mm512_mask_i32gather_epi64::<8>(zero, (pops >> 8) as u8, top_high, stack_t.cast_const());
            let (low, high) = (_mm512_castsi512_ps(low), _mm512_castsi512_ps(high));
            let t0_next = _mm512_mask_blend_ps(pops, t0, _mm512_permutex2var_ps(low, evens, high));
            let t1_next = _mm512_mask_blend_ps(pops, t1_next, _mm512_permutex2var_ps(low, odds, high));
            _mm512_store_si512(w.node.0.as_mut_ptr().cast(), _mm512_mask_blend_epi32(inner, node, node_next));
            _mm512_store_ps(w.t0.0.as_mut_ptr(), _mm512_mask_blend_ps(inner, t0, t0_next));
            _mm512_store_ps(w.t1.0.as_mut_ptr(), _mm512_mask_blend_ps(inner, t1, t1_next));
            _mm512_store_si512(w.stack_len.0.as_mut_ptr().cast(), stack_len);
            leaf
        }
    }

    /// Sixteen prefetches without a loop. A loop over the lanes that tested each for the end of its walk before
    /// its prefetch took about seven instructions per lane; one thread, 300,000 rays, against
    /// it: the conference room's diffuse and random rays 0.93 and 0.96 of the time, Sponza's
    /// random rays 0.96, the bunny's diffuse and random rays 0.97 and 0.99, the dragon's
    /// 0.98-1.00.
    ///
    /// # Safety
    /// The processor must have AVX-512 F (the caller is compiled with it).
    #[inline(always)]
    unsafe fn request_nodes(tree: &KdTree, w: &Walks<16>) -> u16 {
        unsafe {
            let node = _mm512_load_si512(w.node.0.as_ptr().cast());
            let done = _mm512_cmpeq_epi32_mask(node, _mm512_set1_epi32(DONE as i32));
            let node = _mm512_mask_blend_epi32(done, node, _mm512_setzero_si512());
            let base = _mm512_set1_epi64(tree.nodes.as_ptr() as i64);
            let low = _mm512_cvtepu32_epi64(_mm512_castsi512_si256(node));
            let high = _mm512_cvtepu32_epi64(_mm512_extracti64x4_epi64::<1>(node));
            let mut addresses = PerLane([0u64; 16]);
            let at = addresses.0.as_mut_ptr();
            _mm512_store_si512(at.cast(), _mm512_add_epi64(base, _mm512_slli_epi64::<3>(low)));
            _mm512_store_si512(at.add(8).cast(), _mm512_add_epi64(base, _mm512_slli_epi64::<3>(high)));
            for &a in &addresses.0 {
                _mm_prefetch::<_MM_HINT_T0>(a as *const i8);
            }
            done
        }
    }

    /// Two gathers per level, until at most two lanes go on: those stragglers start where
    /// they are (any node on a descent's path is a right start), rather than keeping the
    /// other fourteen waiting. One thread, 100,000 rays, every run descending, against
    /// descending to the end: 0.95-0.97 of the time on the scattered kinds of the bunny and
    /// the conference room.
    ///
    /// # Safety
    /// As for [`LaneKernel::inner_round`].
    #[inline(always)]
    unsafe fn descend(tree: &KdTree, a: &mut Arrivals<'_, 16>) -> u32 {
        unsafe {
            let one = _mm512_set1_epi32(1);
            let tail = _mm512_set1_epi32(tree.empty_tail as i32);
            let (infinity, negative_infinity) = (_mm512_set1_ps(f32::INFINITY), _mm512_set1_ps(f32::NEG_INFINITY));
            let words = tree.nodes.as_ptr().cast::<i32>();
            macro_rules! rows {
                ($rows:expr) => {
                    [
                        _mm512_load_ps($rows[0].0.as_ptr()),
                        _mm512_load_ps($rows[1].0.as_ptr()),
                        _mm512_load_ps($rows[2].0.as_ptr()),
                    ]
                };
            }
            let (below, above) = (rows!(a.below), rows!(a.above));
            let mut node = _mm512_setzero_si512();
            let (mut going, mut in_tail, mut levels) = (a.descending, 0u16, 0);
            while going.count_ones() > 2 {
                let twice = _mm512_slli_epi32::<1>(node);
                let split =
                    _mm512_castsi512_ps(_mm512_mask_i32gather_epi32::<4>(_mm512_setzero_si512(), going, twice, words));
                let flags = _mm512_mask_i32gather_epi32::<4>(
                    _mm512_setzero_si512(),
                    going,
                    _mm512_add_epi32(twice, one),
                    words,
                );
                let axis = _mm512_and_si512(flags, _mm512_set1_epi32(3));
                // A leaf's axis field is 3, whose bounds (infinite) stop the lane.
                let on_x = _mm512_cmpeq_epi32_mask(axis, _mm512_setzero_si512());
                let on_y = _mm512_cmpeq_epi32_mask(axis, one);
                let on_z = _mm512_cmpeq_epi32_mask(axis, _mm512_set1_epi32(2));
                let high = _mm512_mask_blend_ps(
                    on_x,
                    _mm512_mask_blend_ps(on_y, _mm512_mask_blend_ps(on_z, infinity, above[2]), above[1]),
                    above[0],
                );
                let low = _mm512_mask_blend_ps(
                    on_x,
                    _mm512_mask_blend_ps(on_y, _mm512_mask_blend_ps(on_z, negative_infinity, below[2]), below[1]),
                    below[0],
                );
                let left = going & _mm512_cmp_ps_mask::<_CMP_GT_OQ>(split, high);
                let right = going & !left & _mm512_cmp_ps_mask::<_CMP_LT_OQ>(split, low);
                let next = _mm512_mask_blend_epi32(
                    left,
                    _mm512_mask_blend_epi32(right, node, _mm512_srli_epi32::<2>(flags)),
                    _mm512_add_epi32(node, one),
                );
                let moved = left | right;
                let into_tail = moved & _mm512_cmpge_epu32_mask(next, tail);
                in_tail |= into_tail;
                going = moved & !into_tail;
                levels += going.count_ones();
                node = _mm512_mask_blend_epi32(going, node, next);
            }
            _mm512_store_si512(a.start.0.as_mut_ptr().cast(), node);
            a.enters &= !in_tail;
            levels
        }
    }
}

impl LaneKernel<8> for Avx2Lanes {
    const LEAF_WIDTH: LeafWidth = LeafWidth::EightAvx2;
    type Floats = F32x8Avx2;

    /// [`Avx512Lanes::inner_round`] in eight lanes, with the same operations on the same
    /// numbers. The masks live in vector lanes (all ones or all zeros) and become bits where
    /// the shared part needs them; the far children are pushed with scalar stores (AVX2 has
    /// no scatter) and popped with scalar loads.
    #[inline(always)]
    unsafe fn inner_round(tree: &KdTree, w: &mut Walks<8>) -> u16 {
        unsafe {
            let zero = _mm256_setzero_si256();
            let one = _mm256_set1_epi32(1);
            let three = _mm256_set1_epi32(3);
            // Child indices are below 2^30, so a signed comparison with the tail clamped to
            // i32::MAX is the unsigned one of the other kernel.
            let tail = _mm256_set1_epi32(tree.empty_tail.min(i32::MAX as u32) as i32);
            let infinity = _mm256_set1_ps(f32::INFINITY);
            let lane_ids = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            let lane_bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
            // Bits of a lane mask to a vector mask, and back. Macros rather than closures: a
            // closure is a function of its own, compiled without the caller's features.
            macro_rules! vector_mask {
                ($bits:expr) => {
                    _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32($bits as i32), lane_bits), lane_bits)
                };
            }
            macro_rules! bits {
                ($mask:expr) => {
                    _mm256_movemask_ps(_mm256_castsi256_ps($mask)) as u16
                };
            }
            macro_rules! float_mask {
                ($float:expr) => {
                    _mm256_castps_si256($float)
                };
            }
            let active = vector_mask!(w.active);
            let words = tree.nodes.as_ptr().cast::<i32>();
            let node = _mm256_load_si256(w.node.0.as_ptr().cast());
            let twice = _mm256_slli_epi32::<1>(node);
            let payload = _mm256_mask_i32gather_epi32::<4>(zero, words, twice, active);
            let flags = _mm256_mask_i32gather_epi32::<4>(zero, words, _mm256_add_epi32(twice, one), active);
            let axis = _mm256_and_si256(flags, three);
            let leaf = _mm256_and_si256(_mm256_cmpeq_epi32(axis, three), active);
            let inner = _mm256_andnot_si256(leaf, active);
            let inner_bits = bits!(inner);
            if inner_bits == 0 {
                return bits!(leaf);
            }
            // The ray's values on each lane's split axis.
            let on_x = _mm256_cmpeq_epi32(axis, zero);
            let on_y = _mm256_cmpeq_epi32(axis, one);
            macro_rules! on_axis {
                ($rows:expr) => {{
                    let x = _mm256_load_ps($rows[0].0.as_ptr());
                    let y = _mm256_load_ps($rows[1].0.as_ptr());
                    let z = _mm256_load_ps($rows[2].0.as_ptr());
                    let yz = _mm256_blendv_ps(z, y, _mm256_castsi256_ps(on_y));
                    _mm256_blendv_ps(yz, x, _mm256_castsi256_ps(on_x))
                }};
            }
            let origin = on_axis!(w.origin);
            let inv_dir = on_axis!(w.inv_dir);
            let (x_bits, y_bits) = (bits!(on_x), bits!(on_y));
            let z_bits = !(x_bits | y_bits);
            let negative = vector_mask!((x_bits & w.negative[0]) | (y_bits & w.negative[1]) | (z_bits & w.negative[2]));
            let split = _mm256_castsi256_ps(payload);
            let t_split = _mm256_mul_ps(_mm256_sub_ps(split, origin), inv_dir);
            let magnitude = _mm256_and_ps(t_split, _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX)));
            let pad =
                _mm256_add_ps(_mm256_load_ps(w.pad.0.as_ptr()), _mm256_mul_ps(_mm256_set1_ps(SPLIT_ERROR), magnitude));
            let mut near = _mm256_sub_ps(t_split, pad);
            let mut far = _mm256_add_ps(t_split, pad);
            let t0 = _mm256_load_ps(w.t0.0.as_ptr());
            let t1 = _mm256_load_ps(w.t1.0.as_ptr());
            let mut needs_first = float_mask!(_mm256_cmp_ps::<_CMP_GE_OQ>(far, t0));
            let mut needs_second = float_mask!(_mm256_cmp_ps::<_CMP_LE_OQ>(near, t1));
            let unsplit = inner_bits & !bits!(float_mask!(_mm256_cmp_ps::<_CMP_LT_OQ>(magnitude, infinity)));
            if unsplit != 0 {
                let mut axes = PerLane([0u32; 8]);
                let mut splits = PerLane([0f32; 8]);
                _mm256_store_si256(axes.0.as_mut_ptr().cast(), axis);
                _mm256_store_ps(splits.0.as_mut_ptr(), split);
                let (first, second) = unsplit_choice(w, unsplit, &axes.0, &splits.0);
                let unsplit = vector_mask!(unsplit);
                needs_first = _mm256_or_si256(_mm256_andnot_si256(unsplit, needs_first), vector_mask!(first));
                needs_second = _mm256_or_si256(_mm256_andnot_si256(unsplit, needs_second), vector_mask!(second));
                let unsplit = _mm256_castsi256_ps(unsplit);
                near = _mm256_blendv_ps(near, _mm256_set1_ps(f32::NEG_INFINITY), unsplit);
                far = _mm256_blendv_ps(far, infinity, unsplit);
            }
            // A node that starts beyond the closest hit needs nothing (a stale stack entry).
            let best_t = _mm256_load_ps(w.best_t.0.as_ptr());
            let alive = _mm256_and_si256(inner, float_mask!(_mm256_cmp_ps::<_CMP_LE_OQ>(t0, best_t)));
            needs_first = _mm256_and_si256(needs_first, alive);
            needs_second = _mm256_and_si256(needs_second, alive);
            let both = _mm256_and_si256(needs_first, needs_second);
            let left = _mm256_add_epi32(node, one);
            let right = _mm256_srli_epi32::<2>(flags);
            let first = _mm256_blendv_epi8(left, right, negative);
            let second = _mm256_blendv_epi8(right, left, negative);
            // Push the far child where both are needed and it is stored.
            let push = bits!(_mm256_and_si256(both, _mm256_cmpgt_epi32(tail, second)));
            if push != 0 {
                let mut pushed = (PerLane([0u32; 8]), PerLane([0f32; 8]), PerLane([0f32; 8]));
                _mm256_store_si256(pushed.0.0.as_mut_ptr().cast(), second);
                _mm256_store_ps(pushed.1.0.as_mut_ptr(), _mm256_max_ps(t0, near));
                _mm256_store_ps(pushed.2.0.as_mut_ptr(), t1);
                for lane in set_bits(push as u32) {
                    w.push(lane, pushed.0.0[lane], pushed.1.0[lane], pushed.2.0[lane]);
                }
            }
            // Go on to the nearer needed child, or pop where no child is needed.
            let next = _mm256_blendv_epi8(second, first, needs_first);
            let goes_on = _mm256_and_si256(_mm256_or_si256(needs_first, needs_second), _mm256_cmpgt_epi32(tail, next));
            let pops = _mm256_andnot_si256(goes_on, inner);
            let t1_next = _mm256_blendv_ps(t1, _mm256_min_ps(t1, far), _mm256_castsi256_ps(both));
            // A popping lane's mask is -1: adding it takes one off the stack length.
            let stack_len = _mm256_add_epi32(_mm256_load_si256(w.stack_len.0.as_ptr().cast()), pops);
            let top = _mm256_add_epi32(_mm256_slli_epi32::<3>(stack_len), lane_ids);
            // The popping lanes' top entries, read one lane at a time and blended in. One
            // thread, 200,000 rays, against three masked gathers (node, t0, t1), both in one
            // process alternating, medians of 16 pairs, on an AMD EPYC (Zen 3): 0.91-0.97 of
            // the time on the scattered kinds of the bunny, the dragon, Sponza and the
            // conference room. Loading the nodes one lane at a time instead of the two gathers
            // above was level (0.98-1.01).
            let (mut node_next, mut t0_next, mut t1_next) = (next, t0, t1_next);
            let pop_bits = bits!(pops);
            if pop_bits != 0 {
                let mut tops = PerLane([0u32; 8]);
                _mm256_store_si256(tops.0.as_mut_ptr().cast(), top);
                for lane in set_bits(pop_bits as u32) {
                    // SAFETY: a popping lane's top is below its stack length, so in its stack.
                    let at = tops.0[lane] as usize;
                    let (node, (e0, e1)) =
                        (*w.stack_node.get_unchecked(at), unpack_interval(*w.stack_t.get_unchecked(at)));
                    let here = _mm256_cmpeq_epi32(lane_ids, _mm256_set1_epi32(lane as i32));
                    node_next = _mm256_blendv_epi8(node_next, _mm256_set1_epi32(node as i32), here);
                    let here = _mm256_castsi256_ps(here);
                    t0_next = _mm256_blendv_ps(t0_next, _mm256_set1_ps(e0), here);
                    t1_next = _mm256_blendv_ps(t1_next, _mm256_set1_ps(e1), here);
                }
            }
            _mm256_store_si256(w.node.0.as_mut_ptr().cast(), _mm256_blendv_epi8(node, node_next, inner));
            let inner_float = _mm256_castsi256_ps(inner);
            _mm256_store_ps(w.t0.0.as_mut_ptr(), _mm256_blendv_ps(t0, t0_next, inner_float));
            _mm256_store_ps(w.t1.0.as_mut_ptr(), _mm256_blendv_ps(t1, t1_next, inner_float));
            _mm256_store_si256(w.stack_len.0.as_mut_ptr().cast(), stack_len);
            bits!(leaf)
        }
    }

    /// Eight prefetches, the lanes at the end of a walk (or with none) asking for the root.
    #[inline(always)]
    unsafe fn request_nodes(tree: &KdTree, w: &Walks<8>) -> u16 {
        unsafe {
            let node = _mm256_load_si256(w.node.0.as_ptr().cast());
            let done = _mm256_cmpeq_epi32(node, _mm256_set1_epi32(DONE as i32));
            let mut index = PerLane([0u32; 8]);
            _mm256_store_si256(index.0.as_mut_ptr().cast(), _mm256_andnot_si256(done, node));
            for &i in &index.0 {
                _mm_prefetch::<_MM_HINT_T0>(tree.nodes.as_ptr().wrapping_add(i as usize).cast());
            }
            _mm256_movemask_ps(_mm256_castsi256_ps(done)) as u16
        }
    }
}

/// What `TraversalRay::entering` and `PreparedRay::new` compute, for the rays of `a` in the
/// lanes of `L` at once, with the same operations on the same numbers: for scattered rays that
/// set-up was about a fifth of a short walk (15-23 ns per ray on its own, one at a time).
/// Lanes whose ray takes those functions' rarer branches (an invalid ray, a direction with a
/// zero component, a reciprocal that overflowed, an empty tree) are marked `by_ray` and set up
/// by the functions themselves. Inlined into each kernel's copy, so that `L`'s operations are
/// single instructions; macros rather than closures for the same reason (a closure is a
/// function of its own, compiled without the copy's features).
#[inline(always)]
fn set_up_in_lanes<const N: usize, L: Lanes<N>>(tree: &KdTree, a: &mut Arrivals<'_, N>, rays: &[Ray]) {
    let rows = a.rows(rays);
    macro_rules! row {
        ($k:expr) => {
            L::from_array(rows[$k].0)
        };
    }
    let (o, d) = ([row!(0), row!(1), row!(2)], [row!(3), row!(4), row!(5)]);
    let (tmin, tmax) = (row!(6), row!(7));
    let (zero, one, infinity) = (L::splat(0.0), L::splat(1.0), L::splat(f32::INFINITY));
    macro_rules! finite {
        ($v:expr) => {
            $v.abs().cmplt(infinity)
        };
    }
    // The ray is valid and every direction component non-zero (so the clip's test for rays
    // parallel to an axis does not apply).
    let mut plain = tmin.cmple(tmax);
    for axis in 0..3 {
        plain &= finite!(o[axis]) & finite!(d[axis]) & d[axis].cmpne(zero);
    }
    let inv_dir = [one / d[0], one / d[1], one / d[2]];
    for v in inv_dir {
        plain &= finite!(v);
    }
    // TraversalRay::new: the origin's and the direction's largest magnitudes.
    macro_rules! magnitude {
        ($v:expr) => {
            $v[0].abs().max($v[1].abs()).max($v[2].abs())
        };
    }
    let scale = magnitude!(o) + L::splat(tree.scene_scale);
    let pad = L::splat(TRIANGLE_ERROR) * scale / magnitude!(d);
    macro_rules! pad_at {
        ($t:expr) => {
            pad + L::splat(SPLIT_ERROR) * $t.abs()
        };
    }
    // `clip` (traverse.rs) against the root box. Nothing here is NaN but a padded bound that
    // overflowed (infinity minus infinity), which `clip`'s comparisons skip; MAXPS and MINPS
    // return their second operand then, so the running bound goes second.
    let (mut t0, mut t1) = (tmin, tmax);
    for axis in 0..3 {
        let near = (L::splat(tree.root_box.min[axis]) - o[axis]) * inv_dir[axis];
        let far = (L::splat(tree.root_box.max[axis]) - o[axis]) * inv_dir[axis];
        let (near, far) = (near.min(far), near.max(far));
        t0 = (near - pad_at!(near)).max(t0);
        t1 = (far + pad_at!(far)).min(t1);
    }
    let enters = t0.cmple(t1) & t0.cmplt(infinity) & t1.cmpgt(L::splat(f32::NEG_INFINITY));
    // PreparedRay::new: the dominant axis kz (x on ties with y and z, then y on ties with z),
    // kx and ky after it, swapped where the direction points down kz. Axis numbers are held
    // as floats (0, 1, 2), exact, so that the lane type's selects serve.
    let m = [d[0].abs(), d[1].abs(), d[2].abs()];
    let x_major = m[0].cmpge(m[1]) & m[0].cmpge(m[2]);
    let y_major = !x_major & m[1].cmpge(m[2]);
    macro_rules! by_major {
        ($x:expr, $y:expr, $z:expr) => {
            L::select(x_major, L::splat($x), L::select(y_major, L::splat($y), L::splat($z)))
        };
    }
    // The direction's component on each lane's axis `k`.
    macro_rules! on_axis {
        ($k:expr) => {
            L::select($k.cmpeq(zero), d[0], L::select($k.cmpeq(one), d[1], d[2]))
        };
    }
    let kz = by_major!(0.0, 1.0, 2.0);
    let (kx, ky) = (by_major!(1.0, 2.0, 0.0), by_major!(2.0, 0.0, 1.0));
    let d_kz = on_axis!(kz);
    let down = d_kz.cmplt(zero);
    let (kx, ky) = (L::select(down, ky, kx), L::select(down, kx, ky));
    let shear = [on_axis!(kx) / d_kz, on_axis!(ky) / d_kz, one / d_kz];
    for axis in 0..3 {
        a.inv_dir[axis].0 = inv_dir[axis].to_array();
        a.shear[axis].0 = shear[axis].to_array();
    }
    for (row, k) in a.axes.iter_mut().zip([kx, ky, kz]) {
        row.0 = k.to_array();
    }
    a.pad.0 = pad.to_array();
    a.t0.0 = t0.to_array();
    a.t1.0 = t1.to_array();
    let plain = if tree.root_box.is_empty() { 0 } else { plain.bits() as u16 };
    a.by_ray = !plain;
    a.enters = enters.bits() as u16;
    if a.descend {
        let (below, above, certified) = segment_bounds_in_lanes(&o, &d, &inv_dir, (pad, t0, t1), tree.scene_scale);
        for axis in 0..3 {
            a.below[axis].0 = below[axis].to_array();
            a.above[axis].0 = above[axis].to_array();
        }
        a.descending = plain & a.enters & certified.bits() as u16;
    }
}

/// The rays not yet given to a lane, and the set-up of the next (up to) `N` of them, computed
/// in the lanes by [`set_up_in_lanes`].
struct Arrivals<'a, const N: usize> {
    /// The rays after the current group.
    rest: &'a [usize],
    /// The current group (at most `N` rays), and how many of them have gone to a lane or
    /// been answered as misses.
    group: &'a [usize],
    next: usize,
    /// The rays that enter the root box, and those set up one by one instead.
    enters: u16,
    by_ray: u16,
    inv_dir: [PerLane<f32, N>; 3],
    pad: PerLane<f32, N>,
    t0: PerLane<f32, N>,
    t1: PerLane<f32, N>,
    /// kx, ky, kz of the triangle test's axis permutation, and its shear.
    axes: [PerLane<f32, N>; 3],
    shear: [PerLane<f32, N>; 3],
    /// With a descent: per axis the segments' bounds (`start.rs`), the lanes whose walks
    /// may start below the root, and where they start (the root in the other lanes).
    below: [PerLane<f32, N>; 3],
    above: [PerLane<f32, N>; 3],
    descending: u16,
    start: PerLane<u32, N>,
    /// Whether the groups descend, and over the groups that did so far, the rays that
    /// descended and the levels they skipped.
    descend: bool,
    groups: u32,
    rays_descended: u32,
    levels: u32,
}

impl<'a, const N: usize> Arrivals<'a, N> {
    /// The arrivals of `which`, the first of them descending if `descend`.
    fn new(which: &'a [usize], descend: bool) -> Arrivals<'a, N> {
        let zero = PerLane([0.0f32; N]);
        Arrivals {
            rest: which,
            group: &[],
            next: 0,
            enters: 0,
            by_ray: 0,
            inv_dir: [zero; 3],
            pad: zero,
            t0: zero,
            t1: zero,
            axes: [zero; 3],
            shear: [zero; 3],
            below: [zero; 3],
            above: [zero; 3],
            descending: 0,
            start: PerLane([0; N]),
            descend,
            groups: 0,
            rays_descended: 0,
            levels: 0,
        }
    }

    /// Counts a group's descent, which skipped `levels` levels over its lanes, and after the
    /// groups of the first [`PROBED_RAYS`] rays goes on descending only if they skipped at
    /// least [`DESCENT_MIN_LEVELS`] levels per ray.
    #[inline(always)]
    fn note_descent(&mut self, levels: u32) {
        self.groups += 1;
        self.rays_descended += self.descending.count_ones();
        self.levels += levels;
        if self.groups as usize == PROBED_RAYS / N {
            self.descend = self.levels >= DESCENT_MIN_LEVELS * self.rays_descended.max(1);
            if !self.descend {
                // The walks from here on start at the root.
                self.start = PerLane([0; N]);
            }
        }
    }

    /// The group's rays' eight floats by row (origin, direction, `tmin`, `tmax`), the last ray
    /// repeated in the unused lanes.
    #[inline(always)]
    fn rows(&self, rays: &[Ray]) -> [PerLane<f32, N>; 8] {
        let mut rows = [PerLane([0f32; N]); 8];
        for lane in 0..N {
            let r = &rays[self.group[lane.min(self.group.len() - 1)]];
            let values = [r.origin.x, r.origin.y, r.origin.z, r.direction.x, r.direction.y, r.direction.z];
            for (row, v) in rows.iter_mut().zip(values.into_iter().chain([r.tmin, r.tmax])) {
                row.0[lane] = v;
            }
        }
        rows
    }

    /// The set-up of ray `k` of the group (`ray`), as `TraversalRay::entering` and
    /// `PreparedRay::new` give it: the reciprocals of its direction, its distance pad, its
    /// interval inside the root box, its prepared form and the node its walk starts at.
    #[inline(always)]
    fn set_up(&self, k: usize, ray: &Ray) -> ([f32; 3], f32, f32, f32, PreparedRay, u32) {
        let row = |rows: &[PerLane<f32, N>; 3]| [rows[0].0[k], rows[1].0[k], rows[2].0[k]];
        let axes = [0, 1, 2].map(|axis| self.axes[axis].0[k] as usize);
        let prepared = PreparedRay::from_parts(ray.origin, ray.direction, axes, row(&self.shear));
        (row(&self.inv_dir), self.pad.0[k], self.t0.0[k], self.t1.0[k], prepared, self.start.0[k])
    }
}

/// The lanes of `unsplit`, whose split distance is not finite, that need the first child and
/// those that need the second, from the single-ray choice (`unsplit_sides`).
#[cold]
fn unsplit_choice<const N: usize>(w: &Walks<N>, unsplit: u16, axes: &[u32; N], splits: &[f32; N]) -> (u16, u16) {
    let (mut first, mut second) = (0u16, 0u16);
    for lane in set_bits(unsplit as u32) {
        let a = axes[lane] as usize;
        let (left, right) = unsplit_sides(w.origin[a].0[lane], w.direction[a].0[lane], splits[lane]);
        let bit = 1u16 << lane;
        let left_is_first = w.negative[a] & bit == 0;
        let (needs_first, needs_second) = if left_is_first { (left, right) } else { (right, left) };
        first |= if needs_first { bit } else { 0 };
        second |= if needs_second { bit } else { 0 };
    }
    (first, second)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kdtree::start::SegmentBounds;
    use crate::kdtree::start::tests::scenes;
    use crate::kdtree::stream::Scattered;
    use crate::kdtree::{Isa, QueryStats};

    /// For each ray of `rays`, in groups of `N` as the lane walks take them: where the lanes'
    /// descent starts its walk (`Some(None)` for a segment in an empty leaf of the stored
    /// tail), or `None` for a ray that the set-up leaves to the single-ray functions or that
    /// misses the root box.
    fn lane_starts<const N: usize, K: LaneKernel<N>>(tree: &KdTree, rays: &[Ray]) -> Vec<Option<Option<u32>>> {
        let which: Vec<usize> = (0..rays.len()).collect();
        let mut a = Arrivals::<N>::new(&which, true);
        let mut starts = Vec::new();
        loop {
            (a.group, a.rest) = a.rest.split_at(a.rest.len().min(N));
            if a.group.is_empty() {
                return starts;
            }
            set_up_in_lanes::<N, K::Floats>(tree, &mut a, rays);
            let entered = a.enters & !a.by_ray;
            // SAFETY: the caller checked that the processor has the kernel's features.
            unsafe { K::descend(tree, &mut a) };
            for k in 0..a.group.len() {
                let bit = 1u16 << k;
                starts.push((entered & bit != 0).then(|| (a.enters & bit != 0).then(|| a.start.0[k])));
            }
        }
    }

    /// The lanes' descent ends on the scalar descent's path: where the scalar one ends, or
    /// (for the few lanes still going when the others have stopped) on the way there.
    fn check_lane_descent<const N: usize, K: LaneKernel<N>>() {
        let (mut compared, mut deep, mut at_end) = (0, 0, 0);
        for (strategy, tree, rays) in scenes() {
            for (ray, lane) in rays.iter().zip(lane_starts::<N, K>(&tree, &rays)) {
                let Some(lane) = lane else { continue };
                let (tr, t0, t1) = TraversalRay::entering(&tree, ray).expect("the lanes found it entering");
                let mut path = QueryStats::default();
                let scalar = tree.start_node(&SegmentBounds::new(ray, tr.pad, t0, t1, tree.scene_scale), &mut path);
                let label = format!("{strategy}, {N} lanes: {ray:?}");
                match lane {
                    None => assert_eq!(scalar, None, "{label}"),
                    Some(node) => {
                        assert!(Some(node) == scalar || path.traversed_nodes.contains(&node), "{label}: {node}");
                        at_end += (Some(node) == scalar) as usize;
                        deep += (node != 0) as usize;
                    }
                }
                compared += 1;
            }
        }
        assert!(compared > 1500 && deep > 500, "{compared} rays compared, {deep} started below the root");
        assert!(at_end * 5 > compared * 4, "{at_end} of {compared} where the scalar descent ends");
    }

    #[test]
    fn the_descent_in_lanes_follows_the_scalar_descent() {
        if Isa::Avx512.is_supported() {
            check_lane_descent::<16, Avx512Lanes>();
        }
    }

    #[test]
    fn lane_walks_from_the_descent_give_the_single_ray_answers() {
        for (strategy, tree, rays) in scenes() {
            for isa in [Isa::Avx2, Isa::Avx512].into_iter().filter(|isa| isa.is_supported()) {
                // Runs of `PROBED_RAYS` rays, which all descend, and one run of all.
                let all: Vec<usize> = (0..rays.len()).collect();
                let runs = all.chunks(PROBED_RAYS).chain([&all[..]]);
                for which in runs {
                    let mut closest = vec![None; rays.len()];
                    tree.trace_scattered::<false>(Scattered::Interleaved, &rays, which, &mut closest, isa);
                    let mut first = vec![None; rays.len()];
                    tree.trace_scattered::<true>(Scattered::Interleaved, &rays, which, &mut first, isa);
                    for &i in which {
                        let label = format!("{strategy}, {isa:?}, ray {i}: {:?}", rays[i]);
                        assert_eq!(closest[i], tree.intersect(&rays[i]), "{label}");
                        assert_eq!(first[i], tree.first_hit(&rays[i]), "{label}");
                    }
                }
            }
        }
    }
}
