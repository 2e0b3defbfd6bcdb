//! Where a walk starts: a node whose cell holds the ray's whole segment, as deep as a
//! descent can tell that compares split positions with the segment's box instead of computing
//! split distances.
//!
//! A walk's first steps, while its segment in the root box lies on one side of each split,
//! take one child each and push nothing. The descent takes the same steps more cheaply: per
//! node one load and one comparison of the split position with the segment's extent on the
//! node's axis, where the walk computes the padded split distance and compares it with its
//! interval and branches on the outcome, which scattered rays mispredict. The walk then
//! starts at the descent's node with the interval it would have had there (one-sided steps do
//! not change it) and an empty stack, so it visits the nodes it would have visited after those
//! steps and finds the same hits, bit for bit.
//!
//! That equivalence rests on [`SegmentBounds`]: a split beyond its bounds must be one the walk
//! passes on one side, by the walk's own arithmetic. The bounds are computed with a margin and
//! then certified with that arithmetic at the bounds themselves; the walk's decision is
//! monotone in the split position from there on (shown at [`SegmentBounds::new`]), so it holds
//! for every split beyond. If a bound fails the check (none did on 20,000 rays of each kind
//! on the bunny and the conference room), the walk starts at the root.
//!
//! Who gains: rays whose segments are short against the cells they start in. The conference
//! room's diffuse rays start just outside its walls and roof and mostly leave the scene: the
//! node that holds their segment lies about eight levels down. One thread, 100,000 rays,
//! single rays, with and without the descent in one process, alternating pass by pass, two
//! runs: the conference room's diffuse rays 0.88 and 0.90 of the time, its random rays
//! 0.95-1.01; camera rays 1.00-1.09 (the bounds cost about 4 ns a ray and the descent stops
//! at the root); the other kinds and meshes 0.95-1.06. The AVX-512 lane walks of
//! `wide_walk.rs` descend in their lanes, with [`segment_bounds_in_lanes`], in the runs where
//! the descent skips enough levels to pay.

use super::KdTree;
use super::lanes::{LaneMask, Lanes};
use super::traverse::{Recorder, SPLIT_ERROR};
use crate::geometry::Ray;
use glam::{Vec3A, Vec4};

/// Per axis, split positions that the walk of one ray passes on one side: a split above
/// `above[a]` leaves the whole segment on its left (lower) side, one below `below[a]` on its
/// right side. Between them the descent stops.
#[derive(Clone, Copy, Debug)]
pub(super) struct SegmentBounds {
    below: [f32; 4],
    above: [f32; 4],
    /// Whether every finite bound passed the check; the descent may use them only then.
    certified: bool,
}

impl SegmentBounds {
    /// No bounds: the descent stops at the root.
    pub(super) const NONE: SegmentBounds =
        SegmentBounds { below: [f32::NEG_INFINITY; 4], above: [f32::INFINITY; 4], certified: true };

    /// The bounds of the walk of `ray` over `[t0, t1]` (its interval in the root box), whose
    /// distance pad is `pad`, in a tree whose root box lies within `scene_scale` of the origin
    /// on every axis.
    ///
    /// For a direction component `d != 0` the walk at a node computes
    /// `t = (split - o) * inv`, `pad(t) = pad + SPLIT_ERROR * |t|`, and takes only its near
    /// child when `t - pad(t) > t1`, only its far child when `t + pad(t) < t0`. With `d > 0`
    /// the near child is the left one; `t` is a non-decreasing function of the split (each
    /// rounding is monotone), and so are
    /// - `t - pad(t)` for `t >= 4 pad`: there `pad(t) < t / 2` (`SPLIT_ERROR` is `2^-21`),
    ///   so a step of one ulp of `t` moves `pad(t)` by at most half as much;
    /// - `t + pad(t)` for `t >= 0` (a sum of two non-decreasing terms) and for
    ///   `t <= -4 pad` (as above); in between it is at most `pad(4 pad) < 2.01 pad`.
    ///
    /// So with `tau = t(above)`, `tau >= 4 pad` and `tau - pad(tau) > t1` hold for every split
    /// above `above`, and with `tau = t(below)`, `tau + pad(tau) < t0` together with either
    /// `tau <= -4 pad` or `t0 > 2.01 pad` holds for every split below `below`. With `d < 0`
    /// the roles of the two bounds swap (the near child is the right one and `t` decreases).
    /// Split distances stay finite, as the walk's must for these branches, because the axis
    /// is given up when `(scene_scale + |o|) * |inv|` could overflow. A component `d == 0`
    /// makes the walk choose by the origin's side alone, so both bounds are the origin.
    ///
    /// Inlined into each instruction set's copy of the queries, and computed from the ray's
    /// own fields (`pad` is its `TraversalRay`'s) rather than from the walk's copies, which
    /// the query has just written to the stack. One thread, 100,000 rays, against a call
    /// that read the walk's copies, the two alternating pass by pass, medians of 20 pairs, two
    /// runs: the AVX-512 copy 0.95-0.99 of the time (the conference room's diffuse rays 0.94),
    /// the AVX2 copy 0.96-0.99, the baseline copy 0.99-1.0.
    #[inline(always)]
    pub(super) fn new(ray: &Ray, pad: f32, t0: f32, t1: f32, scene_scale: f32) -> SegmentBounds {
        // One axis per lane; the fourth lane's direction is zero, which needs no check, and
        // its bounds are replaced by those that stop every descent at a leaf (axis field 3).
        // The reciprocals are `TraversalRay::new`'s (the same division, which the compiler
        // computes once).
        let d = Vec3A::from(ray.direction);
        let (below, above, certified) = bounds_per_lane::<4, Vec4>(
            Vec3A::from(ray.origin).extend(0.0),
            d.extend(0.0),
            (Vec3A::ONE / d).extend(0.0),
            (Vec4::splat(pad), Vec4::splat(t0), Vec4::splat(t1)),
            scene_scale,
        );
        SegmentBounds {
            below: below.with_lane(3, f32::NEG_INFINITY).to_array(),
            above: above.with_lane(3, f32::INFINITY).to_array(),
            certified: certified.all(),
        }
    }
}

/// The bounds of [`SegmentBounds::new`] for one axis of one ray in each lane: the bounds below
/// and above, and whether they passed the check (always true where the bounds are infinite
/// or the direction is zero). `o`, `d` and `inv` are the origin's, the direction's and the
/// reciprocal's component on the lane's axis, `pad`, `t0` and `t1` the ray's [`TraversalRay`]
/// pad and interval in the root box. Without branches on the direction's signs (which
/// mispredict): the caller branches on the check's outcome alone, which is predicted, so the
/// descent does not wait for it. Macros rather than closures: a closure is a function of its
/// own, compiled without the caller's target features.
#[inline(always)]
fn bounds_per_lane<const N: usize, L: Lanes<N>>(
    o: L,
    d: L,
    inv: L,
    (pad, t0, t1): (L, L, L),
    scene_scale: f32,
) -> (L, L, L::Mask) {
    let (zero, infinity) = (L::splat(0.0), L::splat(f32::INFINITY));
    let reach = t0.abs().max(t1.abs());
    // In units of `t`: room for the pad at either end, the monotone region and rounding.
    let margin = L::splat(6.0) * pad + L::splat(4.0 * SPLIT_ERROR) * reach;
    let (start, end) = (o + d * t0, o + d * t1);
    let slack = d.abs() * margin + (o.abs() + d.abs() * reach) * L::splat(4.0 * f32::EPSILON);
    let (low, high) = (start.min(end) - slack, start.max(end) + slack);
    let unsplit = d.cmpeq(zero);
    let usable = !unsplit & ((L::splat(scene_scale) + o.abs()) * inv.abs()).cmplt(L::splat(f32::MAX / 4.0));
    let above = L::select(unsplit, o, L::select(usable, high, infinity));
    let below = L::select(unsplit, o, L::select(usable, low, L::splat(f32::NEG_INFINITY)));
    macro_rules! pad_at {
        ($t:expr) => {
            pad + L::splat(SPLIT_ERROR) * $t.abs()
        };
    }
    let negative = d.cmplt(zero);
    let (t_high, t_low) = ((high - o) * inv, (low - o) * inv);
    let near_t = L::select(negative, t_low, t_high);
    let far_t = L::select(negative, t_high, t_low);
    let near_only = near_t.cmpge(L::splat(4.0) * pad) & (near_t - pad_at!(near_t)).cmpgt(t1);
    let far_only =
        (far_t + pad_at!(far_t)).cmplt(t0) & (far_t.cmple(L::splat(-4.0) * pad) | t0.cmpgt(L::splat(2.01) * pad));
    (below, above, !usable | (near_only & far_only))
}

/// [`SegmentBounds::new`] for `N` rays at once, one ray per lane of `L`, for the lane walks'
/// set-up (`wide_walk.rs`): per axis the bounds below and above, and the lanes whose bounds
/// all passed the check. `o`, `d` and `inv` are the rays' origins, directions and reciprocals
/// by axis, `pad`, `t0` and `t1` their [`TraversalRay`] pads and intervals in the root box.
#[inline(always)]
// Only the x86-64 lane walks use it (its test runs everywhere).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(super) fn segment_bounds_in_lanes<const N: usize, L: Lanes<N>>(
    o: &[L; 3],
    d: &[L; 3],
    inv: &[L; 3],
    ray: (L, L, L),
    scene_scale: f32,
) -> ([L; 3], [L; 3], L::Mask) {
    let (mut below, mut above) = ([L::splat(0.0); 3], [L::splat(0.0); 3]);
    let mut certified = L::Mask::ALL;
    for a in 0..3 {
        let passed;
        (below[a], above[a], passed) = bounds_per_lane(o[a], d[a], inv[a], ray, scene_scale);
        certified &= passed;
    }
    (below, above, certified)
}

impl KdTree {
    /// The node where the walk bounded by `bounds` starts: the first node from the root at
    /// which the descent cannot tell the side (or a leaf), recording the nodes it passes as
    /// the walk would have; `None` when the segment lies in an empty leaf of the stored tail,
    /// which the walk would have skipped by index, ending with no hit.
    #[inline(always)]
    pub(super) fn start_node<R: Recorder>(&self, bounds: &SegmentBounds, rec: &mut R) -> Option<u32> {
        let mut node = 0u32;
        if !bounds.certified {
            return Some(node);
        }
        loop {
            let n = self.nodes[node as usize];
            // A leaf's axis field is 3, whose bounds stop every descent.
            let (side, split) = (n.axis(), n.split());
            let next = if split > bounds.above[side] {
                node + 1
            } else if split < bounds.below[side] {
                n.right_child()
            } else {
                return Some(node);
            };
            rec.visit(node);
            if next >= self.empty_tail {
                return None;
            }
            node = next;
        }
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::geometry::{Triangle, Vec3};
    use crate::kdtree::traverse::TraversalRay;
    use crate::kdtree::{BuildConfig, QueryStats, Strategy};
    use crate::mesh::Mesh;

    /// Rays of every kind the bounds must be right for: scattered ones, ones that start on
    /// split planes or just beside them and run along or across them, ones that start at a
    /// triangle and leave it (like diffuse bounces), short and reversed ranges, negative
    /// `tmin`, directions with zero, subnormal and huge components, far-away origins.
    fn rays(tree: &KdTree, triangles: &[Triangle], next: &mut impl FnMut() -> f32) -> Vec<Ray> {
        let mut point = || Vec3::new(next(), next(), next());
        let mut rays: Vec<Ray> = (0..400).map(|_| Ray::new(point() * 2.0 - 0.5, point() - 0.5)).collect();
        let mut cells = Vec::new();
        tree.walk_cells(|_, n, _, cell| {
            if !n.is_leaf() {
                cells.push((*n, *cell));
            }
        });
        for (k, (n, cell)) in cells.into_iter().enumerate().take(600) {
            let axis = n.axis();
            let mut origin = cell.min + (cell.max - cell.min) * point();
            // On the plane, an ulp beside it, or up to a few times the walk's pad away.
            let ulps = [0.0, 1.0, -1.0, 8.0, -24.0, 64.0, -160.0][k % 7];
            origin[axis] = n.split() + ulps * f32::EPSILON * n.split().abs().max(1.0);
            let mut direction = point() - 0.5;
            match k % 6 {
                0 => direction[axis] = 0.0,
                1 => direction[axis] = f32::MIN_POSITIVE / 8.0,
                2 => direction[axis] = -1e-30,
                3 => direction[axis] *= 1e-3,
                _ => {}
            }
            let mut ray = Ray::new(origin, direction);
            if k % 7 == 0 {
                ray.tmax = 0.01;
            }
            rays.push(ray);
        }
        for (k, t) in triangles.iter().enumerate().take(300) {
            let normal = t.normal().normalize_or_zero();
            let origin = (t.a + t.b + t.c) / 3.0 + normal * 1e-5;
            let direction = (normal + (point() - 0.5)).normalize_or_zero();
            let mut ray = Ray::new(origin, if direction == Vec3::ZERO { Vec3::X } else { direction });
            if k % 4 == 0 {
                ray.tmin = -0.5;
            }
            rays.push(ray);
        }
        for k in 0..64 {
            let mut ray = Ray::new(point() * 2.0 - 0.5, point() - 0.5);
            match k % 8 {
                0 => ray.origin *= 1e30,
                1 => ray.direction *= 1e-30,
                2 => ray.direction *= 1e30,
                3 => (ray.tmin, ray.tmax) = (-2.0, -0.1),
                4 => ray.tmin = f32::NEG_INFINITY,
                5 => ray.origin += Vec3::new(5.0, 5.0, 5.0),
                6 => (ray.tmin, ray.tmax) = (0.3, 0.3),
                _ => ray.direction = Vec3::new(0.0, 0.0, -1.0),
            }
            rays.push(ray);
        }
        rays
    }

    /// Trees of three build strategies over one random mesh, each with [`rays`] for it.
    pub(in crate::kdtree) fn scenes() -> Vec<(String, KdTree, Vec<Ray>)> {
        let mut seed = 11u64;
        let mut next = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let triangles: Vec<Triangle> = (0..400)
            .map(|_| {
                let a = Vec3::new(next(), next(), next());
                Triangle::new(a, a + 0.1 * Vec3::new(next(), next(), 0.0), a + 0.1 * Vec3::new(0.0, next(), next()))
            })
            .collect();
        let mesh = Mesh::from_triangles(&triangles).unwrap();
        let configs = [
            BuildConfig::default(),
            BuildConfig { strategy: Strategy::Endpoints, ..BuildConfig::default() },
            BuildConfig { strategy: Strategy::Uniform { samples: 7 }, cost_traversal: 0.5, ..BuildConfig::default() },
        ];
        configs
            .into_iter()
            .map(|config| {
                let tree = KdTree::build(&mesh, &config);
                let rays = rays(&tree, &triangles, &mut next);
                (config.strategy.to_string(), tree, rays)
            })
            .collect()
    }

    #[test]
    fn walks_from_the_descent_visit_and_find_what_walks_from_the_root_do() {
        for (strategy, tree, rays) in scenes() {
            let (mut skipped, mut descended) = (0, 0);
            for (i, ray) in rays.iter().enumerate() {
                let label = format!("{strategy}, ray {i}: {ray:?}");
                assert_eq!(tree.intersect_with_stats(ray), tree.traverse_from_root::<false>(ray), "{label}");
                let (occluded, stats) = tree.occluded_with_stats(ray);
                let (first, from_root) = tree.traverse_from_root::<true>(ray);
                assert_eq!((occluded, stats), (first.is_some(), from_root), "{label}");
                if let Some((tr, t0, t1)) = TraversalRay::entering(&tree, ray) {
                    let mut prefix = QueryStats::default();
                    tree.start_node(&SegmentBounds::new(ray, tr.pad, t0, t1, tree.scene_scale), &mut prefix);
                    skipped += prefix.traversed_nodes.len();
                    descended += (!prefix.traversed_nodes.is_empty()) as usize;
                }
            }
            // The comparison means something only if the descent goes somewhere.
            assert!(descended > 200 && skipped > 500, "{strategy}: {descended} rays descended, {skipped} nodes");
        }
    }

    #[test]
    fn the_bounds_in_lanes_are_the_scalar_bounds() {
        let mut compared = 0;
        for (strategy, tree, rays) in scenes() {
            // Rays whose direction has no zero component, in groups of four lanes.
            let set_up: Vec<(TraversalRay, f32, f32)> = rays
                .iter()
                .filter(|ray| ray.direction.to_array().iter().all(|&d| d != 0.0))
                .filter_map(|ray| TraversalRay::entering(&tree, ray))
                .collect();
            for group in set_up.chunks_exact(4) {
                let row = |f: &dyn Fn(&(TraversalRay, f32, f32)) -> f32| {
                    Vec4::from_array(std::array::from_fn(|l| f(&group[l])))
                };
                let axes = |f: &dyn Fn(&TraversalRay) -> [f32; 3]| std::array::from_fn(|a| row(&|g| f(&g.0)[a]));
                let (o, d, inv) = (axes(&|tr| tr.origin), axes(&|tr| tr.direction), axes(&|tr| tr.inv_dir));
                let (pad, t0, t1) = (row(&|g| g.0.pad), row(&|g| g.1), row(&|g| g.2));
                let (below, above, certified) =
                    segment_bounds_in_lanes::<4, Vec4>(&o, &d, &inv, (pad, t0, t1), tree.scene_scale);
                for (lane, (tr, t0, t1)) in group.iter().enumerate() {
                    let ray = Ray::new(Vec3::from(tr.origin), Vec3::from(tr.direction));
                    let scalar = SegmentBounds::new(&ray, tr.pad, *t0, *t1, tree.scene_scale);
                    let label = format!("{strategy}: origin {:?}, direction {:?}", tr.origin, tr.direction);
                    for a in 0..3 {
                        assert_eq!(below[a].to_array()[lane].to_bits(), scalar.below[a].to_bits(), "{label}");
                        assert_eq!(above[a].to_array()[lane].to_bits(), scalar.above[a].to_bits(), "{label}");
                    }
                    assert_eq!(certified.bits() >> lane & 1 == 1, scalar.certified, "{label}");
                    compared += 1;
                }
            }
        }
        assert!(compared > 1000, "{compared} rays compared");
    }
}
