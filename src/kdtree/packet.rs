//! Packet traversal for coherent rays: several rays walk the tree together (Wald, Slusallek,
//! Benthin and Wagner, "Interactive Rendering with Coherent Ray Tracing", 2001). Each node and
//! each triangle is loaded once for all of them, and the split distances and the watertight
//! triangle test run in SIMD lanes (`lanes.rs`): four rays in a [`Vec4`] for
//! [`KdTree::intersect_packet`] and the baseline batch loop, sixteen in an AVX-512 register
//! in the batch loop's AVX-512 copy, which tries each group of sixteen consecutive rays as one
//! packet before it looks at its groups of four.
//!
//! Rays travel together only when they are *coherent* (see [`is_coherent`]): the same
//! direction signs on every axis, so that they agree on which child is near; the same dominant
//! axis, so that the triangle test uses one axis permutation; and nearly the same origin and
//! direction, so that they visit nearly the same nodes. `intersect_packet` answers other groups
//! ray by ray; the batch queries (`intersect_stream` and friends) send groups of unrelated rays
//! to the interleaved tracer of `stream.rs` instead (or, in a large batch, one by one where
//! timing finds that faster), and only groups of alike rays ray by ray.
//!
//! Every lane performs exactly the floating-point operations of the single-ray path
//! ([`KdTree::intersect`]) in the same order, with the same error padding, so a packet returns
//! bit-identical hits; the tests check that on every ray they run.

use super::lanes::{LaneMask, Lanes};
use super::leaf::Leaf;
use super::stream::{BATCH_CHUNK, Scattered, ScatteredChooser};
use super::traverse::{SPLIT_ERROR, TRIANGLE_ERROR, TraversalRay, clip};
use super::{Isa, KdTree, MAX_LEVELS, Node, isa};
use crate::geometry::{DET_ERROR, Hit, Ray, Triangle, axis_permutation, edge_in_f64, intersect_in_f64};
use glam::Vec4;
use std::mem::MaybeUninit;

/// Rays per packet of [`KdTree::intersect_packet`]: the lanes of one SSE register.
pub const PACKET_SIZE: usize = 4;

/// Rays per packet in the batch loops' AVX-512 copy: the lanes of one AVX-512 register. Sixteen
/// neighbouring camera rays share most of their nodes: on the bunny's camera rays a packet
/// visits 1.7 nodes per ray at this width against 3.6 at four.
#[cfg(target_arch = "x86_64")]
const WIDE_PACKET_SIZE: usize = 16;

/// Rays per packet in the batch loops' AVX2 copy: the lanes of one AVX2 register.
#[cfg(target_arch = "x86_64")]
const AVX2_PACKET_SIZE: usize = 8;

/// Rays per piece of an any-hit stream's hit buffer: a multiple of every packet size, so that
/// the pieces form the groups the whole slice would, and as long as a batch's run, so that a
/// run's lane walks start and end once.
const FLAG_PIECE: usize = BATCH_CHUNK;

/// Smallest cosine between two directions of a coherent packet (about 2.6 degrees apart).
const COHERENT_COSINE: f32 = 0.999;
/// Largest distance between two origins of a coherent packet, relative to the scene's size.
const COHERENT_ORIGIN_SPREAD: f32 = 1e-3;
/// The looser bounds of [`Coherence::Similar`] rays.
const SIMILAR_COSINE: f32 = 0.99;
const SIMILAR_ORIGIN_SPREAD: f32 = 0.02;

/// One pending far child: which rays still need it, and each ray's interval inside it.
#[derive(Clone, Copy)]
struct PacketEntry<L, M> {
    node: u32,
    rays: M,
    tmin: L,
    tmax: L,
}

/// The per-lane constants of a coherent packet.
struct PacketRays<L> {
    /// Origins, one vector per axis.
    origin: [L; 3],
    /// Reciprocal directions, one vector per axis.
    inv_dir: [L; 3],
    /// Error bound of each ray's computed distances (see the single-ray traversal).
    pad: L,
    /// Shared axis permutation of the watertight test.
    permutation: [usize; 3],
    /// Shear constants of the watertight test, per lane.
    shear: [L; 3],
    tmin: L,
    /// Whether the direction is negative on each axis (the same for every lane).
    dir_negative: [bool; 3],
}

/// True when four rays can share one packet traversal: all valid, no zero (or subnormal)
/// direction component, the same direction signs and dominant axis, and origins and directions
/// close to each other (`scene_scale` sets the scale of the origin test). Only speed depends on
/// this choice: [`KdTree::intersect_packet`] is exact for every group of rays.
pub fn is_coherent(rays: &[Ray; PACKET_SIZE], scene_scale: f32) -> bool {
    RayLanes::<PACKET_SIZE, Vec4>::gather(rays).is_coherent(scene_scale)
}

/// `N` rays in structure-of-arrays form: one vector per coordinate.
struct RayLanes<const N: usize, L> {
    origin: [L; 3],
    direction: [L; 3],
    tmin: L,
    tmax: L,
}

impl<const N: usize, L: Lanes<N>> RayLanes<N, L> {
    #[inline(always)]
    fn gather(rays: &[Ray; N]) -> RayLanes<N, L> {
        // Rows filled in a loop rather than by closures (see `relative`).
        let mut rows = [[0.0f32; N]; 8];
        for (i, r) in rays.iter().enumerate() {
            let values =
                [r.origin.x, r.origin.y, r.origin.z, r.direction.x, r.direction.y, r.direction.z, r.tmin, r.tmax];
            for (row, v) in rows.iter_mut().zip(values) {
                row[i] = v;
            }
        }
        let row = |k: usize| L::from_array(rows[k]);
        RayLanes { origin: [row(0), row(1), row(2)], direction: [row(3), row(4), row(5)], tmin: row(6), tmax: row(7) }
    }

    /// See [`is_coherent`].
    #[inline(always)]
    fn is_coherent(&self, scene_scale: f32) -> bool {
        self.coherence(scene_scale) == Coherence::Packet
    }

    /// How alike the rays are (see [`Coherence`]).
    #[inline(always)]
    fn coherence(&self, scene_scale: f32) -> Coherence {
        let [dx, dy, dz] = self.direction;
        let zero = L::splat(0.0);
        // Cheapest test first: on incoherent rays the sign test alone fails nearly always.
        let same_sign = |d: L| {
            let negative = d.cmplt(zero);
            !negative.any() || negative.all()
        };
        if !(same_sign(dx) && same_sign(dy) && same_sign(dz)) {
            return Coherence::Scattered;
        }
        let scale = L::splat(scene_scale) + self.origin[0].abs().max(self.origin[1].abs()).max(self.origin[2].abs());
        // Loops rather than folds (see `relative`).
        let mut origin_gap = zero;
        for &o in &self.origin {
            origin_gap = origin_gap.max((o - o.splat_first()).abs());
        }
        let near_origin = |spread: f32| origin_gap.cmple(scale.splat_first() * L::splat(spread));
        let dot = dx * dx.splat_first() + dy * dy.splat_first() + dz * dz.splat_first();
        let len2 = dx * dx + dy * dy + dz * dz;
        let cos2 = dot * dot;
        let aligned = |cos: f32| dot.cmpgt(zero) & cos2.cmpge(L::splat(cos * cos) * len2 * len2.splat_first());
        if !(near_origin(SIMILAR_ORIGIN_SPREAD) & aligned(SIMILAR_COSINE)).all() {
            return Coherence::Scattered;
        }
        let finite = |v: L| v.abs().cmplt(L::splat(f32::INFINITY));
        let mut valid = self.tmin.cmple(self.tmax);
        for &v in self.origin.iter().chain(&self.direction) {
            valid &= finite(v);
        }
        // No zero or subnormal component, so that every reciprocal is finite.
        let normal = |d: L| d.abs().cmpge(L::splat(f32::MIN_POSITIVE));
        let (mx, my, mz) = (dx.abs(), dy.abs(), dz.abs());
        // The dominant axis as `PreparedRay` picks it, lane by lane.
        let x_major = mx.cmpge(my) & mx.cmpge(mz);
        let y_major = !x_major & my.cmpge(mz);
        let z_major = !x_major & !y_major;
        let same_axis = x_major.all() || y_major.all() || z_major.all();
        let packet = valid
            & normal(dx)
            & normal(dy)
            & normal(dz)
            & near_origin(COHERENT_ORIGIN_SPREAD)
            & aligned(COHERENT_COSINE);
        if same_axis && packet.all() { Coherence::Packet } else { Coherence::Similar }
    }
}

/// The largest magnitude of each lane's three values.
#[inline(always)]
fn max_abs<const N: usize, L: Lanes<N>>(v: [L; 3]) -> L {
    v[0].abs().max(v[1].abs()).max(v[2].abs())
}

/// Three vertex coordinates on one axis, relative to each lane's origin on that axis.
#[inline(always)]
fn relative<const N: usize, L: Lanes<N>>(values: [f32; 3], origin: L) -> [L; 3] {
    [L::splat(values[0]) - origin, L::splat(values[1]) - origin, L::splat(values[2]) - origin]
}

/// A scalar look at two rays of a group (the first and the last) before the group is gathered
/// into lanes: false when they fail the coherence test's conditions between them (direction
/// signs, angle, origin distance), so that the group cannot be coherent. On scattered rays
/// this saves the wide gather nearly always.
#[inline(always)]
#[cfg(target_arch = "x86_64")]
fn may_cohere(a: &Ray, b: &Ray, scene_scale: f32) -> bool {
    let (da, db) = (a.direction, b.direction);
    if da.cmplt(glam::Vec3::ZERO) != db.cmplt(glam::Vec3::ZERO) {
        return false;
    }
    let dot = da.dot(db);
    let scale = scene_scale + a.origin.abs().max_element();
    dot > 0.0
        && dot * dot >= COHERENT_COSINE * COHERENT_COSINE * da.length_squared() * db.length_squared()
        && (a.origin - b.origin).abs().max_element() <= scale * COHERENT_ORIGIN_SPREAD
}

/// How a batch query traces a group of consecutive rays.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Coherence {
    /// Coherent: one packet traversal.
    Packet,
    /// Alike but not packet-coherent (a lens camera's rays, say): ray by ray, since rays that
    /// follow nearly the same path find their nodes in the cache, and interleaving them would
    /// only add work (measured 1.5x slower than single rays on such rays of the dragon).
    Similar,
    /// Unrelated rays: the interleaved tracer, which overlaps their cache misses.
    Scattered,
}

impl KdTree {
    /// The closest hits of four rays, as [`KdTree::intersect`] gives them, traced as one packet
    /// when the rays are coherent (see [`is_coherent`]) and ray by ray otherwise.
    ///
    /// ```
    /// use kdray::geometry::{Ray, Triangle, Vec3};
    /// use kdray::kdtree::{BuildConfig, KdTree};
    /// use kdray::mesh::Mesh;
    /// let wall = Triangle::new(Vec3::new(-9.0, -9.0, 5.0), Vec3::new(9.0, -9.0, 5.0), Vec3::new(0.0, 9.0, 5.0));
    /// let tree = KdTree::build(&Mesh::from_triangles(&[wall]).unwrap(), &BuildConfig::default());
    /// let rays = [0.0, 0.01, 0.02, 0.03].map(|x| Ray::new(Vec3::ZERO, Vec3::new(x, 0.0, 1.0)));
    /// let hits = tree.intersect_packet(&rays);
    /// assert_eq!(hits, rays.map(|r| tree.intersect(&r)));
    /// ```
    pub fn intersect_packet(&self, rays: &[Ray; PACKET_SIZE]) -> [Option<Hit>; PACKET_SIZE] {
        self.packet::<false>(rays)
    }

    /// [`KdTree::occluded`] for four rays, traced as one packet when they are coherent; each
    /// ray stops at its first hit.
    pub fn occluded_packet(&self, rays: &[Ray; PACKET_SIZE]) -> [bool; PACKET_SIZE] {
        self.packet::<true>(rays).map(|h| h.is_some())
    }

    /// [`KdTree::first_hit`] for four rays, traced as one packet when they are coherent: each
    /// ray's answer is the hit its any-hit traversal stops at.
    pub fn first_hit_packet(&self, rays: &[Ray; PACKET_SIZE]) -> [Option<Hit>; PACKET_SIZE] {
        self.packet::<true>(rays)
    }

    /// One packet traversal when the rays are coherent, four single-ray ones otherwise, in the
    /// copy for the instruction set of [`query_isa`](super::query_isa).
    fn packet<const ANY_HIT: bool>(&self, rays: &[Ray; PACKET_SIZE]) -> [Option<Hit>; PACKET_SIZE] {
        match isa::query_isa() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `query_isa` names a set only where the processor has all its features.
            Isa::Avx512 => unsafe { self.packet_avx512::<ANY_HIT>(rays) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { self.packet_avx2::<ANY_HIT>(rays) },
            _ => self.packet_inline::<ANY_HIT>(rays, Isa::Baseline),
        }
    }

    isa::avx512_copy! {
        /// [`KdTree::packet`]'s AVX-512 copy.
        pub(super) fn packet_avx512<const ANY_HIT: bool>(&self, rays: &[Ray; PACKET_SIZE]) -> [Option<Hit>; PACKET_SIZE] {
            self.packet_inline::<ANY_HIT>(rays, Isa::Avx512)
        }
    }

    isa::avx2_copy! {
        /// [`KdTree::packet`]'s AVX2 copy.
        pub(super) fn packet_avx2<const ANY_HIT: bool>(&self, rays: &[Ray; PACKET_SIZE]) -> [Option<Hit>; PACKET_SIZE] {
            self.packet_inline::<ANY_HIT>(rays, Isa::Avx2)
        }
    }

    /// [`KdTree::packet`]'s body, compiled into each instruction set's copy.
    #[inline(always)]
    pub(super) fn packet_inline<const ANY_HIT: bool>(
        &self,
        rays: &[Ray; PACKET_SIZE],
        isa: Isa,
    ) -> [Option<Hit>; PACKET_SIZE] {
        let lanes = RayLanes::<PACKET_SIZE, Vec4>::gather(rays);
        if lanes.is_coherent(self.scene_scale) {
            self.traverse_packet::<ANY_HIT, PACKET_SIZE, Vec4>(rays, &lanes)
        } else {
            rays.each_ref().map(|r| self.trace_inline::<ANY_HIT>(r, isa))
        }
    }

    /// Closest hits of a slice of rays, as [`KdTree::intersect`] gives them, written to `out`:
    /// each coherent group of consecutive rays is traced as a packet, and all the other rays
    /// are traced interleaved, several at a time, to hide memory latency.
    pub fn intersect_stream(&self, rays: &[Ray], out: &mut [Option<Hit>]) {
        self.stream::<false>(rays, out, None);
    }

    /// [`KdTree::intersect_stream`] for any-hit queries.
    pub fn occluded_stream(&self, rays: &[Ray], out: &mut [bool]) {
        self.occluded_run(rays, out, None);
    }

    /// [`KdTree::intersect_stream`] for [`KdTree::first_hit`].
    pub fn first_hit_stream(&self, rays: &[Ray], out: &mut [Option<Hit>]) {
        self.stream::<true>(rays, out, None);
    }

    /// [`KdTree::intersect_stream`] for one run of a batch: the scattered rays are traced the
    /// way `chooser` finds faster over the batch's runs (interleaved without one).
    pub(crate) fn intersect_run(&self, rays: &[Ray], out: &mut [Option<Hit>], chooser: Option<&ScatteredChooser>) {
        self.stream::<false>(rays, out, chooser);
    }

    /// [`KdTree::first_hit_stream`] for one run of a batch, as [`KdTree::intersect_run`].
    pub(crate) fn first_hit_run(&self, rays: &[Ray], out: &mut [Option<Hit>], chooser: Option<&ScatteredChooser>) {
        self.stream::<true>(rays, out, chooser);
    }

    /// [`KdTree::occluded_stream`] for one run of a batch, as [`KdTree::intersect_run`]: the
    /// first hits of pieces of [`FLAG_PIECE`] rays go to a buffer and come out as flags. The
    /// buffer is on the heap (one allocation per call) rather than 80 KB of the caller's stack.
    pub(crate) fn occluded_run(&self, rays: &[Ray], out: &mut [bool], chooser: Option<&ScatteredChooser>) {
        assert_eq!(rays.len(), out.len(), "one answer per ray");
        let mut buffer = vec![None; rays.len().min(FLAG_PIECE)];
        for (rays, out) in rays.chunks(FLAG_PIECE).zip(out.chunks_mut(FLAG_PIECE)) {
            let hits = &mut buffer[..rays.len()];
            self.stream::<true>(rays, hits, chooser);
            for (o, h) in out.iter_mut().zip(hits.iter()) {
                *o = h.is_some();
            }
        }
    }

    /// Packets for the coherent groups, alike rays one by one, and the scattered rest
    /// interleaved, or the way `chooser` picks; in the copy for the instruction set of
    /// [`query_isa`](super::query_isa).
    fn stream<const ANY_HIT: bool>(&self, rays: &[Ray], out: &mut [Option<Hit>], chooser: Option<&ScatteredChooser>) {
        match isa::query_isa() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `query_isa` names a set only where the processor has all its features.
            Isa::Avx512 => unsafe { self.stream_avx512::<ANY_HIT>(rays, out, chooser) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { self.stream_avx2::<ANY_HIT>(rays, out, chooser) },
            _ => self.stream_inline::<ANY_HIT>(rays, out, chooser, Isa::Baseline),
        }
    }

    isa::avx512_copy! {
        /// [`KdTree::stream`]'s AVX-512 copy, which also traces coherent groups of sixteen rays
        /// as one packet in AVX-512 registers.
        pub(super) fn stream_avx512<const ANY_HIT: bool>(
            &self,
            rays: &[Ray],
            out: &mut [Option<Hit>],
            chooser: Option<&ScatteredChooser>,
        ) {
            self.stream_inline::<ANY_HIT>(rays, out, chooser, Isa::Avx512)
        }
    }

    isa::avx2_copy! {
        /// [`KdTree::stream`]'s AVX2 copy, whose scattered rays walk in the lanes of AVX2
        /// registers, eight at a time (`wide_walk.rs`).
        pub(super) fn stream_avx2<const ANY_HIT: bool>(
            &self,
            rays: &[Ray],
            out: &mut [Option<Hit>],
            chooser: Option<&ScatteredChooser>,
        ) {
            self.stream_inline::<ANY_HIT>(rays, out, chooser, Isa::Avx2)
        }
    }

    /// [`KdTree::stream`]'s body, compiled into each instruction set's copy (so are the loops it
    /// calls, which are inlined for that reason); `isa` is the copy's. In the AVX-512 copy each
    /// coherent group of [`WIDE_PACKET_SIZE`] rays is one packet, in the AVX2 copy each of
    /// [`AVX2_PACKET_SIZE`], and the other groups go on to the four-ray classification.
    #[inline(always)]
    pub(super) fn stream_inline<const ANY_HIT: bool>(
        &self,
        rays: &[Ray],
        out: &mut [Option<Hit>],
        chooser: Option<&ScatteredChooser>,
        isa: Isa,
    ) {
        assert_eq!(rays.len(), out.len(), "one answer per ray");
        let mut others = Vec::with_capacity(rays.len());
        let narrow_from = match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => {
                self.stream_wide::<ANY_HIT, WIDE_PACKET_SIZE, super::lanes::F32x16>(rays, out, &mut others, isa)
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => {
                self.stream_wide::<ANY_HIT, AVX2_PACKET_SIZE, super::lanes::F32x8Avx2>(rays, out, &mut others, isa)
            }
            _ => 0,
        };
        self.stream_quads::<ANY_HIT>(&rays[narrow_from..], narrow_from, &mut out[narrow_from..], &mut others, isa);
        match chooser {
            Some(chooser) => chooser.trace::<ANY_HIT>(self, rays, &others, out, isa),
            None => self.trace_scattered::<ANY_HIT>(Scattered::Interleaved, rays, &others, out, isa),
        }
    }

    /// The whole groups of `N` rays: one packet each for the coherent ones, in the `N` lanes
    /// of `L`, the four-ray classification for the others; the index after the last whole
    /// group. Only the copies for the vector sets of `L` call it (`isa` is theirs).
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn stream_wide<const ANY_HIT: bool, const N: usize, L: Lanes<N>>(
        &self,
        rays: &[Ray],
        out: &mut [Option<Hit>],
        others: &mut Vec<usize>,
        isa: Isa,
    ) -> usize {
        for (g, group) in rays.chunks_exact(N).enumerate() {
            let group: &[Ray; N] = group.try_into().expect("chunks of N");
            let first = g * N;
            // No closures here: a closure is a function of its own, compiled without the
            // copy's features, and the lane types' operations would not be inlined into it.
            let lanes = if may_cohere(&group[0], &group[N - 1], self.scene_scale) {
                Some(RayLanes::<N, L>::gather(group))
            } else {
                None
            };
            if let Some(lanes) = lanes
                && lanes.is_coherent(self.scene_scale)
            {
                let answers = self.traverse_packet::<ANY_HIT, N, L>(group, &lanes);
                out[first..first + N].copy_from_slice(&answers);
            } else {
                let range = first..first + N;
                self.stream_quads::<ANY_HIT>(&rays[range.clone()], first, &mut out[range], others, isa);
            }
        }
        rays.len() - rays.len() % N
    }

    /// The groups of four of `rays` (which start at index `first` of the batch): packets for
    /// the coherent ones, one by one for alike ones; the indices of the others, and of the
    /// rays after the last whole group, go to `others`.
    #[inline(always)]
    fn stream_quads<const ANY_HIT: bool>(
        &self,
        rays: &[Ray],
        first: usize,
        out: &mut [Option<Hit>],
        others: &mut Vec<usize>,
        isa: Isa,
    ) {
        for (g, group) in rays.chunks_exact(PACKET_SIZE).enumerate() {
            let group: &[Ray; PACKET_SIZE] = group.try_into().expect("chunks of PACKET_SIZE");
            let lanes = RayLanes::<PACKET_SIZE, Vec4>::gather(group);
            let start = g * PACKET_SIZE;
            let answers = &mut out[start..start + PACKET_SIZE];
            match lanes.coherence(self.scene_scale) {
                Coherence::Packet => {
                    answers.copy_from_slice(&self.traverse_packet::<ANY_HIT, PACKET_SIZE, Vec4>(group, &lanes))
                }
                Coherence::Similar => {
                    for (a, r) in answers.iter_mut().zip(group) {
                        *a = self.trace_one::<ANY_HIT>(r, isa);
                    }
                }
                Coherence::Scattered => others.extend(first + start..first + start + PACKET_SIZE),
            }
        }
        others.extend(first + rays.len() - rays.len() % PACKET_SIZE..first + rays.len());
    }

    /// The packet traversal loop: the single-ray loop of `traverse.rs` with a mask of the rays
    /// that need the current node. With `ANY_HIT` each ray leaves at its first hit.
    #[inline(always)]
    fn traverse_packet<const ANY_HIT: bool, const N: usize, L: Lanes<N>>(
        &self,
        rays: &[Ray; N],
        lanes: &RayLanes<N, L>,
    ) -> [Option<Hit>; N] {
        let mut best: [Option<Hit>; N] = [None; N];
        let Some((p, mut active, mut t0, mut t1)) = self.prepare_packet(rays, lanes) else {
            return best;
        };
        let mut best_t = lanes.tmax;
        // Rays that found their hit (any-hit only): they need no further node.
        let mut done = L::Mask::NONE;
        // Left uninitialized, like the single-ray stack: zeroing it was 7% of a packet query
        // (the bunny's camera rays).
        let mut stack = [MaybeUninit::<PacketEntry<L, L::Mask>>::uninit(); MAX_LEVELS as usize];
        let mut stack_len = 0usize;
        let mut node_index = 0u32;
        let tail = self.empty_tail;
        let infinity = L::splat(f32::INFINITY);
        loop {
            let node: Node = self.nodes[node_index as usize];
            if !node.is_leaf() {
                let axis = node.axis();
                let left = node_index + 1;
                let right = node.right_child();
                let (first, second) = if p.dir_negative[axis] { (right, left) } else { (left, right) };
                let t_split = (L::splat(node.split()) - p.origin[axis]) * p.inv_dir[axis];
                let pad = p.pad + L::splat(SPLIT_ERROR) * t_split.abs();
                // A distance that overflowed sends its ray to both children with its interval.
                let finite = t_split.abs().cmplt(infinity);
                let first_only = finite & (t_split - pad).cmpgt(t1);
                let second_only = finite & !first_only & (t_split + pad).cmplt(t0);
                let need_first = active & !second_only;
                let need_second = active & !first_only;
                let first_t1 = L::select(finite, t1.min(t_split + pad), t1);
                let second_t0 = L::select(finite, t0.max(t_split - pad), t0);
                let go_first = need_first.any() && first < tail;
                let go_second = need_second.any() && second < tail;
                if go_first {
                    if go_second {
                        stack[stack_len] = MaybeUninit::new(PacketEntry {
                            node: second,
                            rays: need_second,
                            tmin: second_t0,
                            tmax: t1,
                        });
                        stack_len += 1;
                    }
                    (node_index, active, t1) = (first, need_first, first_t1);
                    continue;
                }
                if go_second {
                    (node_index, active, t0) = (second, need_second, second_t0);
                    continue;
                }
            } else {
                let leaf = self.leaf_rows.leaf(node);
                // The rows of the permuted axes, found once per leaf.
                let [rows_x, rows_y, rows_z] = p.permutation.map(|axis| leaf.coordinate_rows(axis));
                for k in 0..leaf.len() {
                    let vertices = |[a, b, c]: [&[f32]; 3]| [a[k], b[k], c[k]];
                    let coordinates = [vertices(rows_x), vertices(rows_y), vertices(rows_z)];
                    let hits = intersect_lanes(&p, rays, coordinates, leaf, k, active, best_t);
                    for lane in hits.valid.set_lanes() {
                        let t = hits.t.to_array()[lane];
                        // The mesh index is read on a hit only: it is another row, often
                        // another cache line.
                        let tri = leaf.index(k);
                        if ANY_HIT || Hit::beats(t, tri, &best[lane]) {
                            let inv = 1.0 / hits.det.to_array()[lane];
                            let (u, v) = (hits.v.to_array()[lane] * inv, hits.w.to_array()[lane] * inv);
                            best[lane] = Some(Hit { triangle: tri, t, u, v });
                            best_t = best_t.with_lane(lane, t);
                        }
                    }
                    if ANY_HIT {
                        done |= hits.valid;
                        active &= !hits.valid;
                        if !active.any() {
                            break;
                        }
                    }
                }
            }

            // Next node: the pending one nearest the top of the stack that some ray still needs,
            // that is, that starts no farther than the ray's closest hit.
            loop {
                if stack_len == 0 {
                    return best;
                }
                stack_len -= 1;
                // SAFETY: entries below `stack_len` were written by the push above.
                let e = unsafe { stack[stack_len].assume_init() };
                let still = e.rays & !done & e.tmin.cmple(best_t);
                if still.any() {
                    (node_index, active, t0, t1) = (e.node, still, e.tmin, e.tmax);
                    break;
                }
            }
        }
    }

    /// Per-lane constants and each ray's interval inside the root box, for coherent rays;
    /// `None` when no ray enters the box. Lane for lane the same operations as
    /// `TraversalRay::new`, `traverse::clip` and `PreparedRay::new`.
    #[inline(always)]
    #[allow(clippy::type_complexity)]
    fn prepare_packet<const N: usize, L: Lanes<N>>(
        &self,
        rays: &[Ray; N],
        lanes: &RayLanes<N, L>,
    ) -> Option<(PacketRays<L>, L::Mask, L, L)> {
        if self.root_box.is_empty() {
            return None;
        }
        let d = lanes.direction;
        let infinity = L::splat(f32::INFINITY);
        let one = L::splat(1.0);
        let inv_dir = [one / d[0], one / d[1], one / d[2]];
        let scale = max_abs::<N, L>(lanes.origin) + L::splat(self.scene_scale);
        let pad = L::splat(TRIANGLE_ERROR) * scale / max_abs::<N, L>(d);
        let (mut t0, mut t1) = (lanes.tmin, lanes.tmax);
        let mut overflow = L::Mask::NONE;
        for (a, (&origin, &inv)) in lanes.origin.iter().zip(&inv_dir).enumerate() {
            let near = (L::splat(self.root_box.min[a]) - origin) * inv;
            let far = (L::splat(self.root_box.max[a]) - origin) * inv;
            overflow |= !(near.abs().cmplt(infinity) & far.abs().cmplt(infinity));
            let (near, far) = (near.min(far), near.max(far));
            t0 = t0.max(near - (pad + L::splat(SPLIT_ERROR) * near.abs()));
            t1 = t1.min(far + (pad + L::splat(SPLIT_ERROR) * far.abs()));
        }
        if overflow.any() {
            // A distance overflowed, where the vector max and min, in this order, would differ
            // from `clip`'s comparisons on NaN: clip those rays the scalar way.
            let (mut a0, mut a1) = (t0.to_array(), t1.to_array());
            for l in overflow.set_lanes() {
                let clipped = clip(&self.root_box, &rays[l], TraversalRay::new(&rays[l], self.scene_scale).pad);
                (a0[l], a1[l]) = clipped.unwrap_or((f32::INFINITY, f32::NEG_INFINITY));
            }
            (t0, t1) = (L::from_array(a0), L::from_array(a1));
        }
        let active = t0.cmple(t1) & t0.cmplt(infinity) & t1.cmpgt(L::splat(f32::NEG_INFINITY));
        if !active.any() {
            return None;
        }
        // The watertight test's permutation and shear (every lane has the same dominant axis
        // and signs).
        let first = rays[0].direction;
        let [kx, ky, kz] = axis_permutation(first);
        let p = PacketRays {
            origin: lanes.origin,
            inv_dir,
            pad,
            permutation: [kx, ky, kz],
            shear: [d[kx] / d[kz], d[ky] / d[kz], L::splat(1.0) / d[kz]],
            tmin: lanes.tmin,
            dir_negative: [first.x < 0.0, first.y < 0.0, first.z < 0.0],
        };
        Some((p, active, t0, t1))
    }
}

/// The lane results of one triangle test: `valid` marks the lanes that hit within range.
struct LaneHits<L, M> {
    valid: M,
    t: L,
    det: L,
    v: L,
    w: L,
}

/// The watertight test of [`PreparedRay::intersect`](crate::geometry::PreparedRay::intersect)
/// for the rays of a packet, in the same operations and order, so each lane's result is
/// bit-identical to the single-ray test, on triangle `k` of `leaf`, whose coordinates along
/// the axes `kx`, `ky`, `kz` of the permutation are `x`, `y`, `z` (one per vertex). Only lanes
/// in `active` can hit; `tmax` is each lane's closest hit so far. `rays` are the packet's rays,
/// for the rare lanes decided in f64.
#[inline(always)]
fn intersect_lanes<const N: usize, L: Lanes<N>>(
    p: &PacketRays<L>,
    rays: &[Ray; N],
    [x, y, z]: [[f32; 3]; 3],
    leaf: Leaf<'_>,
    k: usize,
    active: L::Mask,
    tmax: L,
) -> LaneHits<L, L::Mask> {
    let [kx, ky, kz] = p.permutation;
    let [sx, sy, sz] = p.shear;
    let zero = L::splat(0.0);
    // The permuted coordinates of the three vertices, relative to each ray's origin.
    // Functions rather than closures here and below: a closure that is not inlined is compiled
    // without the copy's features, and so are the lane operations in it (the AVX2 lanes'
    // each became a call).
    let [a_z, b_z, c_z] = relative::<N, L>(z, p.origin[kz]);
    let [a_x, b_x, c_x] = relative::<N, L>(x, p.origin[kx]);
    let [a_y, b_y, c_y] = relative::<N, L>(y, p.origin[ky]);
    let ax = a_x - sx * a_z;
    let ay = a_y - sy * a_z;
    let bx = b_x - sx * b_z;
    let by = b_y - sy * b_z;
    let cx = c_x - sx * c_z;
    let cy = c_y - sy * c_z;
    let mut u = cx * by - cy * bx;
    let mut v = ax * cy - ay * cx;
    let mut w = bx * ay - by * ax;
    let on_edge = active & (u.cmpeq(zero) | v.cmpeq(zero) | w.cmpeq(zero));
    if on_edge.any() {
        // Exactly on an edge in f32: recompute those lanes in f64, as the single-ray test does.
        let (mut ua, mut va, mut wa) = (u.to_array(), v.to_array(), w.to_array());
        let (axa, aya, bxa, bya, cxa, cya) =
            (ax.to_array(), ay.to_array(), bx.to_array(), by.to_array(), cx.to_array(), cy.to_array());
        for l in on_edge.set_lanes() {
            ua[l] = edge_in_f64(cxa[l], bya[l], cya[l], bxa[l]);
            va[l] = edge_in_f64(axa[l], cya[l], aya[l], cxa[l]);
            wa[l] = edge_in_f64(bxa[l], aya[l], bya[l], axa[l]);
        }
        (u, v, w) = (L::from_array(ua), L::from_array(va), L::from_array(wa));
    }
    let negative = u.cmplt(zero) | v.cmplt(zero) | w.cmplt(zero);
    let positive = u.cmpgt(zero) | v.cmpgt(zero) | w.cmpgt(zero);
    let det = u + v + w;
    let t = (u * (sz * a_z) + v * (sz * b_z) + w * (sz * c_z)) / det;
    let inside = active & !(negative & positive);
    let valid = inside & det.cmpne(zero) & t.cmpge(p.tmin) & t.cmple(tmax) & t.abs().cmplt(L::splat(f32::INFINITY));
    let mut hits = LaneHits { valid, t, det, v, w };
    if inside.any() {
        let rel = [a_x, a_y, a_z, b_x, b_y, b_z, c_x, c_y, c_z];
        let undecided = inside & undecided_lanes(det, &rel, &[ax, ay, bx, by, cx, cy]);
        if undecided.any() {
            let mut answers = LaneAnswers {
                valid: hits.valid.bits(),
                t: hits.t.to_array(),
                det: hits.det.to_array(),
                v: hits.v.to_array(),
                w: hits.w.to_array(),
            };
            redo_undecided_lanes(
                rays,
                p.permutation,
                &leaf.lanes(k).triangle(),
                undecided,
                &tmax.to_array(),
                &mut answers,
            );
            hits = LaneHits {
                valid: L::Mask::from_bits(answers.valid),
                t: L::from_array(answers.t),
                det: L::from_array(answers.det),
                v: L::from_array(answers.v),
                w: L::from_array(answers.w),
            };
        }
    }
    hits
}

/// The single-ray test's `undecided_in_f32` (`geometry/triangle.rs`) in every lane at once,
/// with the same answer in each: `rel` are the nine vertex coordinates relative to the origin
/// (in any order: a maximum is exact whatever the order), `sheared` the six sheared ones.
/// `x.abs().max(m)` skips a NaN `x` as `f32::max` does, since the SIMD maximum returns its
/// second operand on NaN and `m` never is NaN.
#[inline(always)]
fn undecided_lanes<const N: usize, L: Lanes<N>>(det: L, rel: &[L; 9], sheared: &[L; 6]) -> L::Mask {
    // Loops rather than folds (see `relative`).
    let (mut s, mut p) = (L::splat(0.0), L::splat(0.0));
    for x in rel {
        s = x.abs().max(s);
    }
    for x in sheared {
        p = x.abs().max(p);
    }
    det.abs().cmple(L::splat(DET_ERROR) * s * p) | det.cmpne(det)
}

/// [`LaneHits`] as plain numbers, for the out-of-line part of the test.
struct LaneAnswers<const N: usize> {
    valid: u32,
    t: [f32; N],
    det: [f32; N],
    v: [f32; N],
    w: [f32; N],
}

/// The lanes in `undecided` (whose determinant is within its rounding error) decided again by
/// the single-ray test's f64 test, so they get its answers. Out of line and rare: only slivers
/// thinner than the f32 spacing get here. It reads plain numbers only (the lane types'
/// operations are compiled into the callers' instruction-set copies, not here; a mask's
/// lanes are plain bits).
#[cold]
#[inline(never)]
fn redo_undecided_lanes<const N: usize, M: LaneMask>(
    rays: &[Ray; N],
    permutation: [usize; 3],
    tri: &Triangle,
    undecided: M,
    tmax: &[f32; N],
    answers: &mut LaneAnswers<N>,
) {
    for l in undecided.set_lanes() {
        let ray = &rays[l];
        let hit = intersect_in_f64(ray.origin, ray.direction, permutation, tri, ray.tmin, tmax[l]);
        answers.valid &= !(1 << l);
        if let Some(h) = hit {
            // det = 1 makes the caller's barycentrics `v / det`, `w / det` these exactly.
            (answers.t[l], answers.det[l], answers.v[l], answers.w[l]) = (h.t, 1.0, h.u, h.v);
            answers.valid |= 1 << l;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::undecided_in_f32;
    use glam::Vec3;
    use proptest::prelude::*;

    /// Ordinary values, and the ones where vector and scalar maxima could part: zeros of both
    /// signs, subnormals, infinities and NaN.
    fn value() -> impl Strategy<Value = f32> {
        prop_oneof![
            4 => -1e3f32..1e3,
            1 => -1e-30f32..1e-30,
            1 => prop::sample::select(vec![0.0, -0.0, 1e-45, -1e-45, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 3e38]),
        ]
    }

    /// `undecided_lanes` in `N` lanes against `undecided_in_f32` on each lane's numbers.
    fn check<const N: usize, L: Lanes<N>>(values: &[f32], det_scale: f32) -> Result<(), TestCaseError> {
        let lanes = |i: usize| L::from_array(std::array::from_fn(|l| values[N * i + l]));
        let det = lanes(0) * L::splat(det_scale);
        let rel: [L; 9] = std::array::from_fn(|i| lanes(1 + i));
        let sheared: [L; 6] = std::array::from_fn(|i| lanes(10 + i));
        let flags = undecided_lanes(det, &rel, &sheared).bits();
        for l in 0..N {
            let at = |v: &L| v.to_array()[l];
            let vertex = |v: usize| Vec3::new(at(&rel[3 * v]), at(&rel[3 * v + 1]), at(&rel[3 * v + 2]));
            let expected = undecided_in_f32(at(&det), [vertex(0), vertex(1), vertex(2)], sheared.map(|c| at(&c)));
            prop_assert_eq!(flags & (1 << l) != 0, expected, "lane {} of {}", l, N);
        }
        Ok(())
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn check_sixteen(values: &[f32], det_scale: f32) -> Result<(), TestCaseError> {
        check::<16, crate::kdtree::lanes::F32x16>(values, det_scale)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn wide_coherent_groups(rays: &[Ray], scene_scale: f32) -> usize {
        use crate::kdtree::lanes::F32x16;
        rays.chunks_exact(WIDE_PACKET_SIZE)
            .filter(|g| {
                let group: &[Ray; WIDE_PACKET_SIZE] = (*g).try_into().unwrap();
                may_cohere(&group[0], &group[WIDE_PACKET_SIZE - 1], scene_scale)
                    && RayLanes::<WIDE_PACKET_SIZE, F32x16>::gather(group).is_coherent(scene_scale)
            })
            .count()
    }

    /// A camera's rays travel as sixteen-ray packets in the AVX-512 batch (all groups but
    /// those that wrap around a row end), and random rays never do.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn camera_rays_travel_as_wide_packets() {
        if !is_x86_feature_detected!("avx512f") {
            return;
        }
        let bounds = crate::geometry::Aabb::new(Vec3::ZERO, Vec3::new(1.0, 0.8, 0.6));
        let camera = crate::tools::rays::camera_rays(&bounds, 90_000);
        // SAFETY: the processor has AVX-512F.
        let coherent = unsafe { wide_coherent_groups(&camera, 1.0) };
        let groups = camera.len() / WIDE_PACKET_SIZE;
        assert!(coherent * 100 >= groups * 90, "{coherent} of {groups} camera groups of sixteen are coherent");
        let random: Vec<Ray> = (0..4000)
            .map(|i| {
                let f = i as f32;
                Ray::new(
                    Vec3::new(f.sin(), f.cos(), (3.0 * f).sin()),
                    Vec3::new((7.0 * f).cos(), (5.0 * f).sin(), (2.0 * f).cos()),
                )
            })
            .collect();
        // SAFETY: as above.
        assert_eq!(unsafe { wide_coherent_groups(&random, 1.0) }, 0);
    }

    proptest! {
        /// Every lane of `undecided_lanes` answers as `undecided_in_f32` does on that lane's
        /// numbers, in four lanes and (where the processor has AVX-512) in sixteen.
        #[test]
        fn undecided_lanes_answer_like_the_scalar_check(
            values in prop::collection::vec(value(), 16 * 16),
            det_scale in prop::sample::select(vec![1.0f32, 1e-6, 1e-12, 0.0]),
        ) {
            check::<4, Vec4>(&values, det_scale)?;
            #[cfg(target_arch = "x86_64")]
            if is_x86_feature_detected!("avx512f") {
                // SAFETY: the processor has AVX-512F.
                unsafe { check_sixteen(&values, det_scale)? };
            }
        }
    }
}
