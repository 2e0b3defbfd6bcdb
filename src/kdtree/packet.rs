//! Packet traversal for coherent rays: four rays walk the tree together (Wald, Slusallek,
//! Benthin and Wagner, "Interactive Rendering with Coherent Ray Tracing", 2001). Each node and
//! each triangle is loaded once for all four rays, and the split distances and the watertight
//! triangle test run in the four SIMD lanes of a [`Vec4`].
//!
//! Four rays travel together only when they are *coherent* (see [`is_coherent`]): the same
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

use super::stream::{Scattered, ScatteredChooser};
use super::traverse::{SPLIT_ERROR, TRIANGLE_ERROR, TraversalRay};
use super::{KdTree, MAX_LEVELS, Node, isa};
use crate::geometry::{
    Hit, Ray, Triangle, TriangleLanes, axis_permutation, edge_in_f64, intersect_in_f64, undecided_in_f32,
};
use glam::{BVec4A, Vec4};
use std::mem::MaybeUninit;

/// Rays per packet: the lanes of one SSE register.
pub const PACKET_SIZE: usize = 4;

/// Smallest cosine between two directions of a coherent packet (about 2.6 degrees apart).
const COHERENT_COSINE: f32 = 0.999;
/// Largest distance between two origins of a coherent packet, relative to the scene's size.
const COHERENT_ORIGIN_SPREAD: f32 = 1e-3;
/// The looser bounds of [`Coherence::Similar`] rays.
const SIMILAR_COSINE: f32 = 0.99;
const SIMILAR_ORIGIN_SPREAD: f32 = 0.02;

/// One pending far child: which rays still need it, and each ray's interval inside it.
#[derive(Clone, Copy)]
struct PacketEntry {
    node: u32,
    rays: BVec4A,
    tmin: Vec4,
    tmax: Vec4,
}

/// The per-lane constants of a coherent packet.
struct PacketRays {
    /// Origins, one vector per axis.
    origin: [Vec4; 3],
    /// Directions, one vector per axis (for the f64 triangle test).
    direction: [Vec4; 3],
    /// Reciprocal directions, one vector per axis.
    inv_dir: [Vec4; 3],
    /// Error bound of each ray's computed distances (see the single-ray traversal).
    pad: Vec4,
    /// Shared axis permutation of the watertight test.
    permutation: [usize; 3],
    /// Shear constants of the watertight test, per lane.
    shear: [Vec4; 3],
    tmin: Vec4,
    /// Whether the direction is negative on each axis (the same for every lane).
    dir_negative: [bool; 3],
}

/// True when four rays can share one packet traversal: all valid, no zero (or subnormal)
/// direction component, the same direction signs and dominant axis, and origins and directions
/// close to each other (`scene_scale` sets the scale of the origin test). Only speed depends on
/// this choice: [`KdTree::intersect_packet`] is exact for every group of rays.
pub fn is_coherent(rays: &[Ray; PACKET_SIZE], scene_scale: f32) -> bool {
    Lanes::gather(rays).is_coherent(scene_scale)
}

/// Four rays in structure-of-arrays form: one vector per coordinate.
struct Lanes {
    origin: [Vec4; 3],
    direction: [Vec4; 3],
    tmin: Vec4,
    tmax: Vec4,
}

impl Lanes {
    #[inline(always)]
    fn gather(rays: &[Ray; PACKET_SIZE]) -> Lanes {
        let lanes = |f: &dyn Fn(&Ray) -> f32| Vec4::new(f(&rays[0]), f(&rays[1]), f(&rays[2]), f(&rays[3]));
        Lanes {
            origin: [lanes(&|r| r.origin.x), lanes(&|r| r.origin.y), lanes(&|r| r.origin.z)],
            direction: [lanes(&|r| r.direction.x), lanes(&|r| r.direction.y), lanes(&|r| r.direction.z)],
            tmin: lanes(&|r| r.tmin),
            tmax: lanes(&|r| r.tmax),
        }
    }

    /// See [`is_coherent`].
    #[inline(always)]
    fn is_coherent(&self, scene_scale: f32) -> bool {
        self.coherence(scene_scale) == Coherence::Packet
    }

    /// How alike the four rays are (see [`Coherence`]).
    #[inline(always)]
    fn coherence(&self, scene_scale: f32) -> Coherence {
        let [dx, dy, dz] = self.direction;
        // Cheapest test first: on incoherent rays the sign test alone fails seven times in eight.
        let same_sign = |d: Vec4| matches!(d.cmplt(Vec4::ZERO).bitmask(), 0 | 0b1111);
        if !(same_sign(dx) && same_sign(dy) && same_sign(dz)) {
            return Coherence::Scattered;
        }
        let splat0 = |v: Vec4| Vec4::splat(v.x);
        let scale = Vec4::splat(scene_scale) + self.origin[0].abs().max(self.origin[1].abs()).max(self.origin[2].abs());
        let origin_gap = self.origin.iter().fold(Vec4::ZERO, |m, &o| m.max((o - splat0(o)).abs()));
        let near_origin = |spread: f32| origin_gap.cmple(splat0(scale) * Vec4::splat(spread));
        let dot = dx * splat0(dx) + dy * splat0(dy) + dz * splat0(dz);
        let len2 = dx * dx + dy * dy + dz * dz;
        let cos2 = dot * dot;
        let aligned = |cos: f32| dot.cmpgt(Vec4::ZERO) & cos2.cmpge(Vec4::splat(cos * cos) * len2 * splat0(len2));
        if !(near_origin(SIMILAR_ORIGIN_SPREAD) & aligned(SIMILAR_COSINE)).all() {
            return Coherence::Scattered;
        }
        let finite = |v: Vec4| v.abs().cmplt(Vec4::INFINITY);
        let valid = self.origin.iter().chain(&self.direction).fold(BVec4A::TRUE, |m, &v| m & finite(v))
            & self.tmin.cmple(self.tmax);
        // No zero or subnormal component, so that every reciprocal is finite.
        let normal = |d: Vec4| d.abs().cmpge(Vec4::splat(f32::MIN_POSITIVE));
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

/// How a batch query traces a group of four consecutive rays.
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
        #[cfg(target_arch = "x86_64")]
        if isa::use_avx512() {
            // SAFETY: `use_avx512` is true only on a processor with every feature it needs.
            return unsafe { self.packet_avx512::<ANY_HIT>(rays) };
        }
        self.packet_inline::<ANY_HIT>(rays)
    }

    isa::avx512_copy! {
        /// [`KdTree::packet`]'s AVX-512 copy.
        pub(super) fn packet_avx512<const ANY_HIT: bool>(&self, rays: &[Ray; PACKET_SIZE]) -> [Option<Hit>; PACKET_SIZE] {
            self.packet_inline::<ANY_HIT>(rays)
        }
    }

    /// [`KdTree::packet`]'s body, compiled into each instruction set's copy.
    #[inline(always)]
    pub(super) fn packet_inline<const ANY_HIT: bool>(&self, rays: &[Ray; PACKET_SIZE]) -> [Option<Hit>; PACKET_SIZE] {
        let lanes = Lanes::gather(rays);
        if lanes.is_coherent(self.scene_scale) {
            self.traverse_packet::<ANY_HIT>(rays, &lanes)
        } else {
            rays.each_ref().map(|r| self.trace_inline::<ANY_HIT>(r))
        }
    }

    /// Closest hits of a slice of rays, as [`KdTree::intersect`] gives them, written to `out`:
    /// each coherent group of four consecutive rays is traced as a packet, and all the other
    /// rays are traced interleaved, several at a time, to hide memory latency.
    pub fn intersect_stream(&self, rays: &[Ray], out: &mut [Option<Hit>]) {
        self.stream::<false>(rays, out, None);
    }

    /// [`KdTree::intersect_stream`] for any-hit queries.
    pub fn occluded_stream(&self, rays: &[Ray], out: &mut [bool]) {
        let mut hits = vec![None; rays.len()];
        self.stream::<true>(rays, &mut hits, None);
        for (o, h) in out.iter_mut().zip(&hits) {
            *o = h.is_some();
        }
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

    /// Packets for the coherent groups, alike rays one by one, and the scattered rest
    /// interleaved, or the way `chooser` picks; in the copy for the instruction set of
    /// [`query_isa`](super::query_isa).
    fn stream<const ANY_HIT: bool>(&self, rays: &[Ray], out: &mut [Option<Hit>], chooser: Option<&ScatteredChooser>) {
        #[cfg(target_arch = "x86_64")]
        if isa::use_avx512() {
            // SAFETY: `use_avx512` is true only on a processor with every feature it needs.
            return unsafe { self.stream_avx512::<ANY_HIT>(rays, out, chooser) };
        }
        self.stream_inline::<ANY_HIT>(rays, out, chooser)
    }

    isa::avx512_copy! {
        /// [`KdTree::stream`]'s AVX-512 copy.
        pub(super) fn stream_avx512<const ANY_HIT: bool>(
            &self,
            rays: &[Ray],
            out: &mut [Option<Hit>],
            chooser: Option<&ScatteredChooser>,
        ) {
            self.stream_inline::<ANY_HIT>(rays, out, chooser)
        }
    }

    /// [`KdTree::stream`]'s body, compiled into each instruction set's copy (so are the loops it
    /// calls, which are inlined for that reason).
    #[inline(always)]
    pub(super) fn stream_inline<const ANY_HIT: bool>(
        &self,
        rays: &[Ray],
        out: &mut [Option<Hit>],
        chooser: Option<&ScatteredChooser>,
    ) {
        assert_eq!(rays.len(), out.len(), "one answer per ray");
        let mut others = Vec::with_capacity(rays.len());
        for (g, group) in rays.chunks_exact(PACKET_SIZE).enumerate() {
            let group: &[Ray; PACKET_SIZE] = group.try_into().expect("chunks of PACKET_SIZE");
            let lanes = Lanes::gather(group);
            let first = g * PACKET_SIZE;
            let answers = &mut out[first..first + PACKET_SIZE];
            match lanes.coherence(self.scene_scale) {
                Coherence::Packet => answers.copy_from_slice(&self.traverse_packet::<ANY_HIT>(group, &lanes)),
                Coherence::Similar => {
                    for (a, r) in answers.iter_mut().zip(group) {
                        *a = self.trace_inline::<ANY_HIT>(r);
                    }
                }
                Coherence::Scattered => others.extend(first..first + PACKET_SIZE),
            }
        }
        others.extend(rays.len() - rays.len() % PACKET_SIZE..rays.len());
        match chooser {
            Some(chooser) => chooser.trace::<ANY_HIT>(self, rays, &others, out),
            None => self.trace_scattered::<ANY_HIT>(Scattered::Interleaved, rays, &others, out),
        }
    }

    /// The packet traversal loop: the single-ray loop of `traverse.rs` with a mask of the rays
    /// that need the current node. With `ANY_HIT` each ray leaves at its first hit.
    #[inline(always)]
    fn traverse_packet<const ANY_HIT: bool>(
        &self,
        rays: &[Ray; PACKET_SIZE],
        lanes: &Lanes,
    ) -> [Option<Hit>; PACKET_SIZE] {
        let mut best: [Option<Hit>; PACKET_SIZE] = [None; PACKET_SIZE];
        let Some((p, mut active, mut t0, mut t1)) = self.prepare_packet(rays, lanes) else {
            return best;
        };
        let mut best_t = lanes.tmax;
        // Rays that found their hit (any-hit only): they need no further node.
        let mut done = BVec4A::FALSE;
        // Left uninitialized, like the single-ray stack: zeroing it was 7% of a packet query
        // (the bunny's camera rays).
        let mut stack = [MaybeUninit::<PacketEntry>::uninit(); MAX_LEVELS as usize];
        let mut stack_len = 0usize;
        let mut node_index = 0u32;
        let tail = self.empty_tail;
        loop {
            let node: Node = self.nodes[node_index as usize];
            if !node.is_leaf() {
                let axis = node.axis();
                let left = node_index + 1;
                let right = node.right_child();
                let (first, second) = if p.dir_negative[axis] { (right, left) } else { (left, right) };
                let t_split = (Vec4::splat(node.split()) - p.origin[axis]) * p.inv_dir[axis];
                let pad = p.pad + Vec4::splat(SPLIT_ERROR) * t_split.abs();
                // A distance that overflowed sends its ray to both children with its interval.
                let finite = t_split.abs().cmplt(Vec4::INFINITY);
                let first_only = finite & (t_split - pad).cmpgt(t1);
                let second_only = finite & !first_only & (t_split + pad).cmplt(t0);
                let need_first = active & !second_only;
                let need_second = active & !first_only;
                let first_t1 = Vec4::select(finite, t1.min(t_split + pad), t1);
                let second_t0 = Vec4::select(finite, t0.max(t_split - pad), t0);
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
                let range = node.triangle_range();
                for (&tri, lanes) in self.indices[range.clone()].iter().zip(&self.leaf_triangles[range]) {
                    let hits = intersect4(&p, lanes, active, best_t);
                    for lane in set_lanes(hits.valid) {
                        let t = hits.t.to_array()[lane];
                        if ANY_HIT || Hit::beats(t, tri, &best[lane]) {
                            let inv = 1.0 / hits.det.to_array()[lane];
                            let (u, v) = (hits.v.to_array()[lane] * inv, hits.w.to_array()[lane] * inv);
                            best[lane] = Some(Hit { triangle: tri, t, u, v });
                            let mut ts = best_t.to_array();
                            ts[lane] = t;
                            best_t = Vec4::from_array(ts);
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
    /// `TraversalRay::new`, `TraversalRay::clip` and `PreparedRay::new`.
    #[inline(always)]
    fn prepare_packet(&self, rays: &[Ray; PACKET_SIZE], lanes: &Lanes) -> Option<(PacketRays, BVec4A, Vec4, Vec4)> {
        if self.root_box.is_empty() {
            return None;
        }
        let d = lanes.direction;
        let max_abs = |v: [Vec4; 3]| v[0].abs().max(v[1].abs()).max(v[2].abs());
        let inv_dir = d.map(|c| Vec4::ONE / c);
        let scale = max_abs(lanes.origin) + Vec4::splat(self.scene_scale);
        let pad = Vec4::splat(TRIANGLE_ERROR) * scale / max_abs(d);
        let pad_at = |t: Vec4| pad + Vec4::splat(SPLIT_ERROR) * t.abs();
        let (mut t0, mut t1) = (lanes.tmin, lanes.tmax);
        let mut overflow = BVec4A::FALSE;
        for (a, (&origin, &inv)) in lanes.origin.iter().zip(&inv_dir).enumerate() {
            let near = (Vec4::splat(self.root_box.min[a]) - origin) * inv;
            let far = (Vec4::splat(self.root_box.max[a]) - origin) * inv;
            overflow |= !(near.abs().cmplt(Vec4::INFINITY) & far.abs().cmplt(Vec4::INFINITY));
            let (near, far) = (near.min(far), near.max(far));
            t0 = t0.max(near - pad_at(near));
            t1 = t1.min(far + pad_at(far));
        }
        if overflow.any() {
            // A distance overflowed, where the vector min and max would differ from the scalar
            // ones on NaN: clip those rays the scalar way.
            let (mut a0, mut a1) = (t0.to_array(), t1.to_array());
            for l in set_lanes(overflow) {
                let clipped =
                    TraversalRay::new(&rays[l], self.scene_scale).clip(&self.root_box, rays[l].tmin, rays[l].tmax);
                (a0[l], a1[l]) = clipped.unwrap_or((f32::INFINITY, f32::NEG_INFINITY));
            }
            (t0, t1) = (Vec4::from_array(a0), Vec4::from_array(a1));
        }
        let active = t0.cmple(t1) & t0.cmplt(Vec4::INFINITY) & t1.cmpgt(Vec4::NEG_INFINITY);
        if !active.any() {
            return None;
        }
        // The watertight test's permutation and shear (every lane has the same dominant axis
        // and signs).
        let first = rays[0].direction;
        let [kx, ky, kz] = axis_permutation(first);
        let p = PacketRays {
            origin: lanes.origin,
            direction: d,
            inv_dir,
            pad,
            permutation: [kx, ky, kz],
            shear: [d[kx] / d[kz], d[ky] / d[kz], Vec4::ONE / d[kz]],
            tmin: lanes.tmin,
            dir_negative: [first.x < 0.0, first.y < 0.0, first.z < 0.0],
        };
        Some((p, active, t0, t1))
    }
}

/// The lane results of one triangle test: `valid` marks the lanes that hit within range.
struct LaneHits {
    valid: BVec4A,
    t: Vec4,
    det: Vec4,
    v: Vec4,
    w: Vec4,
}

/// The watertight test of [`PreparedRay::intersect`] for the four rays of a packet, in the same
/// operations and order, so each lane's result is bit-identical to the single-ray test. Only
/// lanes in `active` can hit; `tmax` is each lane's closest hit so far.
#[inline(always)]
fn intersect4(p: &PacketRays, tri: &TriangleLanes, active: BVec4A, tmax: Vec4) -> LaneHits {
    let [kx, ky, kz] = p.permutation;
    let [sx, sy, sz] = p.shear;
    // Vertex `vertex`'s coordinate `k` relative to each ray's origin.
    let rel = |vertex: usize, k: usize| Vec4::splat(tri.coordinate(k)[vertex]) - p.origin[k];
    let (a_z, b_z, c_z) = (rel(0, kz), rel(1, kz), rel(2, kz));
    let ax = rel(0, kx) - sx * a_z;
    let ay = rel(0, ky) - sy * a_z;
    let bx = rel(1, kx) - sx * b_z;
    let by = rel(1, ky) - sy * b_z;
    let cx = rel(2, kx) - sx * c_z;
    let cy = rel(2, ky) - sy * c_z;
    let mut u = cx * by - cy * bx;
    let mut v = ax * cy - ay * cx;
    let mut w = bx * ay - by * ax;
    let zero = active & (u.cmpeq(Vec4::ZERO) | v.cmpeq(Vec4::ZERO) | w.cmpeq(Vec4::ZERO));
    if zero.any() {
        // Exactly on an edge in f32: recompute those lanes in f64, as the single-ray test does.
        let (mut ua, mut va, mut wa) = (u.to_array(), v.to_array(), w.to_array());
        let (axa, aya, bxa, bya, cxa, cya) =
            (ax.to_array(), ay.to_array(), bx.to_array(), by.to_array(), cx.to_array(), cy.to_array());
        for l in set_lanes(zero) {
            ua[l] = edge_in_f64(cxa[l], bya[l], cya[l], bxa[l]);
            va[l] = edge_in_f64(axa[l], cya[l], aya[l], cxa[l]);
            wa[l] = edge_in_f64(bxa[l], aya[l], bya[l], axa[l]);
        }
        (u, v, w) = (Vec4::from_array(ua), Vec4::from_array(va), Vec4::from_array(wa));
    }
    let negative = u.cmplt(Vec4::ZERO) | v.cmplt(Vec4::ZERO) | w.cmplt(Vec4::ZERO);
    let positive = u.cmpgt(Vec4::ZERO) | v.cmpgt(Vec4::ZERO) | w.cmpgt(Vec4::ZERO);
    let det = u + v + w;
    let t = (u * (sz * a_z) + v * (sz * b_z) + w * (sz * c_z)) / det;
    let inside = active & !(negative & positive);
    let valid = inside & det.cmpne(Vec4::ZERO) & t.cmpge(p.tmin) & t.cmple(tmax) & t.abs().cmplt(Vec4::INFINITY);
    let mut hits = LaneHits { valid, t, det, v, w };
    if inside.any() {
        redo_undecided_lanes(p, &tri.triangle(), inside, [ax, ay, bx, by, cx, cy], tmax, &mut hits);
    }
    hits
}

/// Lanes that passed the sign test with a determinant within its rounding error are decided
/// again in f64: each inside lane asks the single-ray test's own `undecided_in_f32` with its
/// lane's values (the same f32 numbers, so the same lanes) and gets the same f64 answer. Out of
/// line: the packet loop runs it only when a lane is inside.
#[inline(never)]
fn redo_undecided_lanes(
    p: &PacketRays,
    tri: &Triangle,
    inside: BVec4A,
    sheared: [Vec4; 6],
    tmax: Vec4,
    hits: &mut LaneHits,
) {
    let (mut t, mut det, mut v, mut w) = (hits.t.to_array(), hits.det.to_array(), hits.v.to_array(), hits.w.to_array());
    let mut valid = hits.valid.bitmask();
    let lane = |x: &[Vec4; 3], l: usize| glam::Vec3::new(x[0].to_array()[l], x[1].to_array()[l], x[2].to_array()[l]);
    for l in set_lanes(inside) {
        let origin = lane(&p.origin, l);
        let rel = [tri.a - origin, tri.b - origin, tri.c - origin];
        if !undecided_in_f32(det[l], rel, sheared.map(|c| c.to_array()[l])) {
            continue;
        }
        let (tmin, tmax) = (p.tmin.to_array()[l], tmax.to_array()[l]);
        let hit = intersect_in_f64(origin, lane(&p.direction, l), p.permutation, tri, tmin, tmax);
        valid &= !(1 << l);
        if let Some(h) = hit {
            // det = 1 makes the caller's barycentrics `v / det`, `w / det` these exactly.
            (t[l], det[l], v[l], w[l]) = (h.t, 1.0, h.u, h.v);
            valid |= 1 << l;
        }
    }
    (hits.t, hits.det, hits.v, hits.w) =
        (Vec4::from_array(t), Vec4::from_array(det), Vec4::from_array(v), Vec4::from_array(w));
    hits.valid = BVec4A::from_array(std::array::from_fn(|l| valid & (1 << l) != 0));
}

/// The indices of the set lanes of `mask`, lowest first.
#[inline(always)]
fn set_lanes(mask: BVec4A) -> impl Iterator<Item = usize> {
    let bits = mask.bitmask();
    (0..PACKET_SIZE).filter(move |l| bits & (1 << l) != 0)
}
