//! The leaves' copies of their triangles, stored by row, and the leaf test that reads them
//! several triangles at a time.
//!
//! A leaf's entries `first..first + n` of the primitive-index list have their triangles copied
//! to `rows[10 * first..10 * (first + n)]`, in ten rows of `n` values: the nine coordinates in
//! [`TriangleLanes`] order (the x of vertices `a`, `b`, `c`, then their y, then their z), then
//! the mesh indices (as the bits of f32 values). One coordinate of consecutive triangles is
//! then one run of memory, so one load brings it into SIMD lanes, one triangle per lane: four
//! lanes for the interleaved walks and the baseline copy's single rays, eight (one masked
//! load, four for leaves of up to four triangles) for single rays in the AVX-512 copy, sixteen
//! for the AVX-512 lane walks, where most leaves are then one
//! block (at the default cost a leaf those walks reach holds 8 to 16 triangles on the scanned
//! meshes). Packets test one triangle at a time against their rays and read its coordinates
//! from the rows. A leaf is still one run of 40 bytes per entry, and its mesh indices are in
//! it, so a hit costs no load elsewhere.
//!
//! Each lane runs the operations of the one-triangle test
//! ([`PreparedRay::intersect_lanes`](crate::geometry::PreparedRay::intersect_lanes)) on its
//! triangle, in the same order, so the answers are that test's bit for bit; the few lanes that
//! need f64 (an edge function of exactly zero, a determinant within its rounding error, or
//! coordinates that overflowed) are left to it.
//!
//! Against the former copies (one 40-byte record per triangle, tested one at a time), one
//! thread, 150,000 rays, both versions alternating four times (fastest of each, new/old time):
//! the AVX-512 lane walks, the batch's path for scattered rays, 0.82 on the bunny's diffuse
//! rays, 0.93 on its random ones, 0.88 and 0.90 on the conference room's, 0.87 on Sponza's
//! random rays, 0.94 and 0.98 on the dragon's; single rays 0.97-1.03 and coherent packets
//! 0.97-1.03. In the baseline copy, single rays 0.92-1.02, batches 0.98-1.06. Sixteen lanes for
//! single rays too were slower (up to 1.1x the time on camera rays).

use super::Node;
use super::lanes::{LaneMask, Lanes};
use crate::geometry::{Hit, PreparedRay, Triangle, TriangleHit, TriangleLanes};
use glam::Vec4;
use rayon::prelude::*;

/// Values per entry: nine coordinates and the mesh index.
const ROWS: usize = 10;
/// Zeros after the last leaf, so that every block's `N` floats from a row (up to sixteen) lie
/// inside the rows: the four-lane loads read past a leaf's last row and drop what they read
/// there; the eight- and sixteen-lane loads are masked to the leaf's own values.
const PADDING: usize = 16;

/// The leaves' triangles by row (see the module documentation).
#[derive(Clone, Debug, Default)]
pub(super) struct LeafRows {
    rows: Vec<f32>,
}

impl LeafRows {
    /// The copies of the triangles `indices` names, for the leaves among `nodes`.
    pub(super) fn new(nodes: &[Node], indices: &[u32], triangles: &[Triangle]) -> LeafRows {
        let mut leaves: Vec<(usize, usize)> = nodes
            .iter()
            .filter(|n| n.is_leaf() && n.count() > 0)
            .map(|n| (n.first() as usize, n.count() as usize))
            .collect();
        leaves.sort_unstable();
        let mut rows = vec![0.0f32; ROWS * indices.len() + PADDING];
        // Each leaf's own piece of the rows, so that the leaves fill in parallel.
        let mut pieces = Vec::with_capacity(leaves.len());
        let mut rest: &mut [f32] = &mut rows;
        let mut at = 0;
        for &(first, n) in &leaves {
            assert!(first >= at, "leaves share entries of the primitive-index list");
            let (_, tail) = rest.split_at_mut(ROWS * (first - at));
            let (piece, tail) = tail.split_at_mut(ROWS * n);
            pieces.push((piece, first));
            (rest, at) = (tail, first + n);
        }
        pieces.into_par_iter().for_each(|(piece, first)| {
            let n = piece.len() / ROWS;
            for (k, &index) in indices[first..first + n].iter().enumerate() {
                let coords = TriangleLanes::new(&triangles[index as usize]).coordinates();
                for (row, value) in coords.into_iter().enumerate() {
                    piece[row * n + k] = value;
                }
                piece[9 * n + k] = f32::from_bits(index);
            }
        });
        LeafRows { rows }
    }

    /// The copies of leaf `node`'s triangles.
    #[inline(always)]
    pub(super) fn leaf(&self, node: Node) -> Leaf<'_> {
        let (first, n) = (node.first() as usize, node.count() as usize);
        Leaf { rows: &self.rows[ROWS * first..ROWS * (first + n) + PADDING], n }
    }

    /// Bytes of the copies.
    pub(super) fn bytes(&self) -> usize {
        self.rows.len() * std::mem::size_of::<f32>()
    }
}

/// One leaf's triangles: its ten rows of `n` values, and the padding or the next leaf's values
/// after them (which the four-lane loads may read and drop).
#[derive(Clone, Copy)]
pub(super) struct Leaf<'a> {
    rows: &'a [f32],
    n: usize,
}

impl<'a> Leaf<'a> {
    /// A leaf with no triangles.
    pub(super) const EMPTY: Leaf<'static> = Leaf { rows: &[0.0; PADDING], n: 0 };

    /// Number of triangles.
    #[inline(always)]
    pub(super) fn len(&self) -> usize {
        self.n
    }

    /// True when the leaf has no triangles.
    #[inline(always)]
    pub(super) fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The leaf's own values (for prefetching).
    #[inline(always)]
    pub(super) fn values(&self) -> &'a [f32] {
        &self.rows[..ROWS * self.n]
    }

    /// Mesh index of triangle `k`.
    ///
    /// # Panics
    /// If `k` is not below [`Leaf::len`].
    #[inline(always)]
    pub(super) fn index(&self, k: usize) -> u32 {
        assert!(k < self.n, "triangle {k} of a leaf of {}", self.n);
        // SAFETY: `k < n`, so the value is in row 9 of the leaf's own ten.
        unsafe { self.value(9, k) }.to_bits()
    }

    /// Triangle `k` in the layout of the one-triangle test.
    ///
    /// # Panics
    /// If `k` is not below [`Leaf::len`].
    #[inline(always)]
    pub(super) fn lanes(&self, k: usize) -> TriangleLanes {
        assert!(k < self.n, "triangle {k} of a leaf of {}", self.n);
        // SAFETY: `k < n` and `row < 9`. (Checked indexing cost nine bounds checks per
        // triangle in the packets' leaf loop.)
        TriangleLanes::from_coordinates(std::array::from_fn(|row| unsafe { self.value(row, k) }))
    }

    /// The three rows of coordinate `axis`: value `k` of row `v` is that coordinate of vertex
    /// `v` (`a`, `b`, `c`) of triangle `k`.
    ///
    /// # Panics
    /// If `axis` is not below 3.
    #[inline(always)]
    pub(super) fn coordinate_rows(&self, axis: usize) -> [&'a [f32]; 3] {
        assert!(axis < 3, "no axis {axis}");
        let n = self.n;
        let rows = &self.rows[3 * axis * n..];
        [&rows[..n], &rows[n..2 * n], &rows[2 * n..3 * n]]
    }

    /// Value `k` of row `row`.
    ///
    /// # Safety
    /// `k < n` and `row < 10`, so that `row * n + k < 10 n`, inside the slice.
    #[inline(always)]
    unsafe fn value(&self, row: usize, k: usize) -> f32 {
        debug_assert!(k < self.n && row < ROWS);
        // SAFETY: the caller's promise.
        unsafe { *self.rows.get_unchecked(row * self.n + k) }
    }
}

/// How many triangles [`test_leaf`] tests at a time. The wider ones only where the copy's
/// instruction set is (`isa.rs`): AVX2 for [`LeafWidth::EightAvx2`], AVX-512 for the others.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code, reason = "the wider tests are x86-64 only"))]
pub(super) enum LeafWidth {
    /// Four lanes of SSE: both copies' interleaved walks, and single rays in the baseline copy.
    Four,
    /// Eight lanes of AVX-512VL for leaves of more than four triangles, four for smaller ones:
    /// single rays in the AVX-512 copy.
    Eight,
    /// Sixteen lanes of AVX-512: the lane walks (`wide_walk.rs`).
    Sixteen,
    /// Eight lanes of AVX2 for leaves of more than four triangles, four for smaller ones:
    /// single rays and the lane walks in the AVX2 copy.
    EightAvx2,
}

impl LeafWidth {
    /// Single rays' width in the copy for `isa`: eight at a time in the AVX-512 and AVX2
    /// copies, four in the baseline one.
    #[inline(always)]
    pub(super) fn single_ray(isa: super::Isa) -> LeafWidth {
        match isa {
            super::Isa::Avx512 => LeafWidth::Eight,
            super::Isa::Avx2 => LeafWidth::EightAvx2,
            super::Isa::Baseline => LeafWidth::Four,
        }
    }
}

/// Tests `ray` against the triangles of `leaf` for hits with `tmin <= t <= best_t`: the closest
/// goes to `best` and `best_t` (ties to the lowest index). With `ANY_HIT` the first hit in the
/// leaf's order goes to `best` and the answer is true: the walk is over. `width` says how many
/// triangles a block tests at a time. The answers are those of testing one triangle after
/// another in the leaf's order, at every width. Every walk (single ray, interleaved, lanes)
/// tests its leaves here.
#[inline(always)]
pub(super) fn test_leaf<const ANY_HIT: bool>(
    ray: &PreparedRay,
    leaf: Leaf<'_>,
    tmin: f32,
    best_t: &mut f32,
    best: &mut Option<Hit>,
    width: LeafWidth,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    match width {
        LeafWidth::Sixteen => return test_leaf_in::<ANY_HIT, 16, super::lanes::F32x16>(ray, leaf, tmin, best_t, best),
        LeafWidth::Eight if leaf.n > 4 => {
            return test_leaf_in::<ANY_HIT, 8, super::lanes::F32x8>(ray, leaf, tmin, best_t, best);
        }
        LeafWidth::EightAvx2 if leaf.n > 4 => {
            return test_leaf_in::<ANY_HIT, 8, super::lanes::F32x8Avx2>(ray, leaf, tmin, best_t, best);
        }
        LeafWidth::Eight | LeafWidth::EightAvx2 | LeafWidth::Four => {}
    }
    let _ = width;
    test_leaf_in::<ANY_HIT, 4, Vec4>(ray, leaf, tmin, best_t, best)
}

/// [`test_leaf`] in blocks of `N` triangles.
#[inline(always)]
fn test_leaf_in<const ANY_HIT: bool, const N: usize, L: Lanes<N>>(
    ray: &PreparedRay,
    leaf: Leaf<'_>,
    tmin: f32,
    best_t: &mut f32,
    best: &mut Option<Hit>,
) -> bool {
    let n = leaf.n;
    for j in (0..n).step_by(N) {
        // SAFETY: `j < n`, and a leaf's rows are followed by at least `PADDING >= N` floats of
        // the next leaf or the padding, so every row's `N` floats from `j` are readable.
        let Some(block) = (unsafe { test_block::<N, L>(ray, leaf.rows.as_ptr().add(j), n, n - j, (tmin, *best_t)) })
        else {
            continue;
        };
        let lanes = block.hits | block.left;
        if !lanes.any() {
            // Lanes inside but beyond the range: nothing to take.
            continue;
        }
        let (t, det, v, w) = (block.t.to_array(), block.det.to_array(), block.v.to_array(), block.w.to_array());
        // In the leaf's order, the block's hits with those the one-triangle test decides.
        for lane in lanes.set_lanes() {
            let k = j + lane;
            let hit = if block.left.bits() & (1 << lane) != 0 {
                test_alone(ray, &leaf, k, tmin, *best_t)
            } else {
                let inv = 1.0 / det[lane];
                Some(TriangleHit { t: t[lane], u: v[lane] * inv, v: w[lane] * inv })
            };
            let Some(h) = hit else { continue };
            let hit = Hit { triangle: leaf.index(k), t: h.t, u: h.u, v: h.v };
            if ANY_HIT {
                *best = Some(hit);
                return true;
            }
            // The block tested against the closest hit before it; a later hit in the block
            // that is farther than one taken in the meantime loses here.
            if Hit::beats(h.t, hit.triangle, best) {
                *best_t = h.t;
                *best = Some(hit);
            }
        }
    }
    false
}

/// The one-triangle test of triangle `k` of `leaf`, for the rare lanes that need it. Out of
/// line and compiled for the baseline instruction set whichever copy calls it: in the AVX-512
/// copy, LLVM turned the gathering of the triangle's nine coordinates into a 512-bit gather,
/// and the constant it needs was loaded into a 512-bit register at every ray's start. On this
/// machine any 512-bit instruction, even a load, slows the core down for a while after it (a
/// chain of dependent adds with one such load every 400,000 adds ran 1.3x-1.7x slower; with a
/// 128- or 256-bit load or multiply instead, within 1.1x), so that load slowed the whole walk
/// of every single ray. The single rays' copies now use no 512-bit register.
#[cold]
#[inline(never)]
fn test_alone(ray: &PreparedRay, leaf: &Leaf<'_>, k: usize, tmin: f32, tmax: f32) -> Option<TriangleHit> {
    ray.intersect_lanes(&leaf.lanes(k), tmin, tmax)
}

/// What [`test_block`] finds: the lanes that hit within the range (with their distances,
/// determinants and the edge functions `v` and `w`, whose quotients by the determinant are the
/// barycentrics), and the lanes it leaves to the one-triangle test.
struct Block<L: Lanes<N>, const N: usize> {
    hits: L::Mask,
    left: L::Mask,
    t: L,
    det: L,
    v: L,
    w: L,
}

/// The watertight test of `ray` on the `min(count, N)` triangles of a leaf's rows from `rows`
/// (`stride` floats between rows), lane by lane with the operations of
/// [`PreparedRay::intersect_lanes`] in its order; `None` when no lane's triangle contains the
/// ray in its projection, decided before the division and the error bound, which most blocks
/// then skip. Written without closures: a closure does not take on the target features of the
/// AVX-512 copy it is inlined into, and its intrinsics would stay calls.
///
/// # Safety
/// Each of the nine coordinate rows must have `N` readable floats from `rows`.
#[inline(always)]
unsafe fn test_block<const N: usize, L: Lanes<N>>(
    ray: &PreparedRay,
    rows: *const f32,
    stride: usize,
    count: usize,
    (tmin, tmax): (f32, f32),
) -> Option<Block<L, N>> {
    let origin = ray.origin().to_array();
    let [kx, ky, kz] = ray.permutation();
    let [sx, sy, sz] = ray.shear();
    let zero = L::splat(0.0);
    let active = L::lanes_below(count);
    // rel[axis][vertex]: that coordinate of that vertex of each lane's triangle, relative to
    // the origin, as the one-triangle test's `x - origin.x` and so on.
    let mut rel = [[zero; 3]; 3];
    for (axis, vertices) in rel.iter_mut().enumerate() {
        let o = L::splat(origin[axis]);
        for (vertex, value) in vertices.iter_mut().enumerate() {
            // SAFETY: row `3 * axis + vertex` has `N` readable floats (the caller's promise).
            *value = unsafe { L::load_masked(rows.add((3 * axis + vertex) * stride), active) } - o;
        }
    }
    // The sheared coordinates of the three vertices.
    let (mut x, mut y) = ([zero; 3], [zero; 3]);
    for v in 0..3 {
        x[v] = rel[kx][v] - L::splat(sx) * rel[kz][v];
        y[v] = rel[ky][v] - L::splat(sy) * rel[kz][v];
    }
    // u = cx * by - cy * bx, v = ax * cy - ay * cx, w = bx * ay - by * ax.
    let u = x[2] * y[1] - y[2] * x[1];
    let v = x[0] * y[2] - y[0] * x[2];
    let w = x[1] * y[0] - y[1] * x[0];
    let zeros = u.cmpeq(zero) | v.cmpeq(zero) | w.cmpeq(zero);
    let negative = u.cmplt(zero) | v.cmplt(zero) | w.cmplt(zero);
    let positive = u.cmpgt(zero) | v.cmpgt(zero) | w.cmpgt(zero);
    let inside = active & !zeros & !(negative & positive);
    let on_edge = active & zeros;
    if !(inside | on_edge).any() {
        return None;
    }
    let det = u + v + w;
    // The one-triangle test's maxima over the vertices and over the sheared coordinates. They
    // are taken in another order here, which matters only when one is not finite: such lanes
    // go to the one-triangle test.
    let (mut s, mut p) = (zero, zero);
    for vertices in &rel {
        for r in vertices {
            s = s.max(r.abs());
        }
    }
    for vertex in 0..3 {
        p = p.max(x[vertex].abs()).max(y[vertex].abs());
    }
    let infinity = L::splat(f32::INFINITY);
    let finite = s.cmplt(infinity) & p.cmplt(infinity);
    let undecided = det.abs().cmple(L::splat(crate::geometry::DET_ERROR) * s * p) | det.cmpne(det);
    let decided = finite & !undecided;
    let t = (u * (rel[kz][0] * L::splat(sz)) + v * (rel[kz][1] * L::splat(sz)) + w * (rel[kz][2] * L::splat(sz))) / det;
    let in_range = t.cmpge(L::splat(tmin)) & t.cmple(L::splat(tmax)) & t.abs().cmplt(infinity);
    Some(Block { hits: inside & decided & in_range, left: on_edge | (inside & !decided), t, det, v, w })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Ray, Vec3};

    /// Random triangles and rays, with coordinates on a coarse grid half the time so that rays
    /// meet vertices and edges exactly and edge functions come out zero, and triangles so thin
    /// that the determinant is undecided in f32.
    #[test]
    fn every_width_answers_as_one_triangle_after_another_bit_for_bit() {
        let mut next = crate::geometry::test_coordinates(11);
        let bits = |h: &Option<Hit>| h.map(|h| [h.triangle, h.t.to_bits(), h.u.to_bits(), h.v.to_bits()]);
        let (mut hits, mut tested) = (0, 0);
        for i in 0..20_000 {
            let n = 1 + i % 37;
            let [o, aim] = [(); 2].map(|()| Vec3::new(next(), next(), next()));
            let triangles: Vec<Triangle> = (0..n)
                .map(|k| {
                    let [a, b, mut c] = [(); 3].map(|()| Vec3::new(next(), next(), next()));
                    if (i + k) % 8 == 7 {
                        c = a + (b - a) * 0.37 + Vec3::splat(1e-7);
                    }
                    Triangle::new(a, b, c)
                })
                .collect();
            // Random directions (axis-parallel ones too) and directions at a triangle's edge
            // or inside it, so that a good share of the triangles are hit.
            let aimed = triangles[i % n];
            let d = match i % 4 {
                0 if aim.x > 1.0 => Vec3::new(0.0, aim.y, 0.0),
                0 => aim,
                1 => (aimed.a + aimed.b) * 0.5 - o,
                _ => (aimed.a + aimed.b + aimed.c) / 3.0 - o,
            };
            if d == Vec3::ZERO {
                continue;
            }
            let ray = PreparedRay::new(&Ray::new(o, d));
            let (tmin, tmax) = if i % 5 == 4 { (0.25, 0.5 + next().abs()) } else { (0.0, f32::INFINITY) };
            // The leaf in a tree's rows, after another leaf, with mesh indices out of order.
            let indices: Vec<u32> = (0..n as u32 + 3).rev().collect();
            let mut mesh_triangles = vec![Triangle::new(Vec3::ZERO, Vec3::X, Vec3::Y); n + 3];
            for (k, &index) in indices[3..].iter().enumerate() {
                mesh_triangles[index as usize] = triangles[k];
            }
            let nodes = [Node::leaf(0, 3), Node::leaf(3, n as u32)];
            let rows = LeafRows::new(&nodes, &indices, &mesh_triangles);
            for any_hit in [false, true] {
                let (mut expected_t, mut expected) = (tmax, None);
                for (k, t) in triangles.iter().enumerate() {
                    if let Some(h) = ray.intersect_lanes(&TriangleLanes::new(t), tmin, expected_t) {
                        let hit = Hit { triangle: indices[3 + k], t: h.t, u: h.u, v: h.v };
                        if any_hit {
                            expected = Some(hit);
                            break;
                        }
                        if Hit::beats(h.t, hit.triangle, &expected) {
                            (expected_t, expected) = (h.t, Some(hit));
                        }
                    }
                }
                let mut widths = vec![LeafWidth::Four];
                #[cfg(target_arch = "x86_64")]
                if super::super::isa::avx2_supported() {
                    widths.push(LeafWidth::EightAvx2);
                }
                #[cfg(target_arch = "x86_64")]
                if super::super::isa::avx512_supported() {
                    widths.extend([LeafWidth::Eight, LeafWidth::Sixteen]);
                }
                for width in widths {
                    let (mut t, mut got) = (tmax, None);
                    let stopped = if any_hit {
                        test_leaf::<true>(&ray, rows.leaf(nodes[1]), tmin, &mut t, &mut got, width)
                    } else {
                        test_leaf::<false>(&ray, rows.leaf(nodes[1]), tmin, &mut t, &mut got, width)
                    };
                    assert_eq!(bits(&got), bits(&expected), "ray {i}, width {width:?}, any-hit {any_hit}");
                    assert_eq!(stopped, any_hit && expected.is_some());
                    tested += 1;
                }
                hits += expected.is_some() as u32;
            }
        }
        assert!(hits > 10_000 && tested > 40_000, "only {hits} hits in {tested} tests: the test would say little");
    }
}
