//! Ray traversal: front to back with a small stack, as in Physically Based Rendering
//! (3rd ed., 4.4.3), stopping as soon as the closest hit is nearer than the next node. The loop
//! body is [`Walk::step`] (one node per step, the child choice in `Walk::next_child`). The
//! interleaved tracer of `stream.rs` advances several rays in turn with [`Walk::step_flat`],
//! the same walk without branches at internal nodes. Both start where the descent of
//! `start.rs` ends, which takes their first one-sided steps more cheaply.
//!
//! Robustness: split-plane distances and triangle distances carry rounding errors, so the
//! interval of each child is widened by a conservative bound on those errors. A node is then
//! skipped only when it provably cannot hold a nearer hit; the price is a few extra node visits
//! for rays that pass within an ulp of a split. Direction components of ±0 are handled by
//! looking at the origin's side of the plane.

use super::leaf::{Leaf, LeafWidth, test_leaf};
use super::start::SegmentBounds;
use super::{Isa, KdTree, MAX_LEVELS, Node, isa};
use crate::geometry::{Aabb, Hit, PreparedRay, Ray, Vec3};
use std::hint::select_unpredictable;
use std::mem::MaybeUninit;

/// Per-query counts, for tests and tools: how many ray/triangle tests ran and which nodes were
/// visited, in visiting order.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QueryStats {
    /// Number of ray/triangle tests.
    pub tested_triangles: u64,
    /// Indices of the visited nodes.
    pub traversed_nodes: Vec<u32>,
}

/// Observes a traversal. The silent recorder compiles to nothing, so the counting mode costs
/// the normal query path nothing.
pub(super) trait Recorder {
    fn visit(&mut self, node: u32);
    fn tests(&mut self, count: u32);
}

pub(super) struct Silent;

impl Recorder for Silent {
    #[inline(always)]
    fn visit(&mut self, _: u32) {}
    #[inline(always)]
    fn tests(&mut self, _: u32) {}
}

impl Recorder for QueryStats {
    fn visit(&mut self, node: u32) {
        self.traversed_nodes.push(node);
    }
    fn tests(&mut self, count: u32) {
        self.tested_triangles += count as u64;
    }
}

#[derive(Clone, Copy)]
pub(super) struct StackEntry {
    node: u32,
    tmin: f32,
    tmax: f32,
}

/// Relative rounding error allowed for one computed split distance.
pub(super) const SPLIT_ERROR: f32 = 4.0 * f32::EPSILON;
/// Multiple of `EPSILON * scale / |direction|` allowed for a computed triangle distance.
pub(super) const TRIANGLE_ERROR: f32 = 32.0 * f32::EPSILON;

/// Per-ray constants of the traversal.
#[derive(Clone)]
pub(super) struct TraversalRay {
    // Arrays rather than vectors: the loop reads them at a node's axis, and an array element is
    // one address computation where a vector's component by index is a choice of three.
    pub(super) origin: [f32; 3],
    pub(super) direction: [f32; 3],
    pub(super) inv_dir: [f32; 3],
    /// Absolute error bound (in `t`) of distances computed for this ray.
    pub(super) pad: f32,
}

impl TraversalRay {
    /// The constants of a valid ray (see [`Ray::is_valid`]).
    pub(super) fn new(ray: &Ray, scene_scale: f32) -> TraversalRay {
        debug_assert!(ray.is_valid());
        let scale = largest_magnitude(ray.origin) + scene_scale;
        // One SIMD division for the three reciprocals (the same correctly rounded quotients).
        let inv_dir = glam::Vec3A::ONE / glam::Vec3A::from(ray.direction);
        TraversalRay {
            origin: ray.origin.to_array(),
            direction: ray.direction.to_array(),
            inv_dir: inv_dir.to_array(),
            pad: TRIANGLE_ERROR * scale / largest_magnitude(ray.direction),
        }
    }

    /// The constants of `ray` and its parameter range inside the root box; `None` when the ray
    /// is invalid or misses that box (the query then answers no hit without a walk).
    #[inline(always)]
    pub(super) fn entering(tree: &KdTree, ray: &Ray) -> Option<(TraversalRay, f32, f32)> {
        if !ray.is_valid() {
            return None;
        }
        let tr = TraversalRay::new(ray, tree.scene_scale);
        let (t0, t1) = clip(&tree.root_box, ray, tr.pad)?;
        Some((tr, t0, t1))
    }

    /// Error bound for a split distance `t`.
    #[inline(always)]
    fn pad_at(&self, t: f32) -> f32 {
        self.pad + SPLIT_ERROR * t.abs()
    }
}

/// The largest of `v`'s absolute values, for a finite `v`. `max_element` also steps around
/// NaN, at two more instructions a comparison, which every query would pay.
#[inline(always)]
fn largest_magnitude(v: Vec3) -> f32 {
    let v = v.abs();
    let xy = if v.x > v.y { v.x } else { v.y };
    if xy > v.z { xy } else { v.z }
}

/// The padded parameter range of the valid `ray` inside `b`, intersected with its
/// `[tmin, tmax]`; `pad` is its [`TraversalRay`]'s distance pad. Inlined, so that each
/// instruction set's copy of the traversal has its own.
///
/// Straight-line code from the ray's own fields, which is all that a ray missing the root
/// box costs. It replaced a loop over the axes with a branch for a zero direction component,
/// which stayed a loop and read the walk's copies of the ray's numbers back from the stack
/// just after the query wrote them there (two of those reads span several writes, which the
/// processor cannot forward), and which took the bounds with the NaN-skipping `f32::max` and
/// `min` (two more instructions each). One thread, 100,000 rays, the two alternating pass by
/// pass, medians of 20 pairs, in the AVX-512 copy: 0.93-0.99 of the time on eleven of the
/// twelve cells of the README's table (Sponza's diffuse rays, 98% of which miss the box,
/// 0.83), the dragon's diffuse rays 1.01. In the AVX2 and the baseline copies (14 pairs):
/// Sponza's diffuse rays 0.70-0.71, the conference room's 0.89-0.92, the other camera and
/// diffuse cells 0.94-1.0. The ranges are the loop's (a property test compares them).
#[inline(always)]
pub(super) fn clip(b: &Aabb, ray: &Ray, pad: f32) -> Option<(f32, f32)> {
    if b.is_empty() {
        return None;
    }
    let (o, d) = (ray.origin.to_array(), ray.direction.to_array());
    // Parallel to an axis's planes, the ray is inside their slab all along or never. Inside,
    // that axis's distances below are infinite (or NaN, zero times infinity, where the origin
    // lies on a plane) and leave the range as it is.
    if d.contains(&0.0) && (0..3).any(|a| d[a] == 0.0 && (o[a] < b.min[a] || o[a] > b.max[a])) {
        return None;
    }
    let inv_dir = (glam::Vec3A::ONE / glam::Vec3A::from(ray.direction)).to_array();
    let pad_at = |t: f32| pad + SPLIT_ERROR * t.abs();
    let (mut t0, mut t1) = (ray.tmin, ray.tmax);
    for a in 0..3 {
        let near = (b.min[a] - o[a]) * inv_dir[a];
        let far = (b.max[a] - o[a]) * inv_dir[a];
        // Selected, not branched on: the baseline copy branched here, on the direction's
        // sign, which scattered rays mispredict. On the AMD EPYC (Zen 3), one thread, 200,000
        // rays, three runs of each version alternating (fastest of five passes, means of the
        // runs), the baseline copy's single rays: Sponza's diffuse and random rays 0.95 and
        // 0.94 of the time, the conference room's 0.98 and 0.95, Sponza's camera rays 1.01.
        let ordered = near <= far;
        let (near, far) = (select_unpredictable(ordered, near, far), select_unpredictable(ordered, far, near));
        // A NaN bound (infinity minus infinity after an overflow, or the cases above) fails
        // the comparison, and the running bound stays, as `f32::max` and `min` would keep it.
        let (entry, exit) = (near - pad_at(near), far + pad_at(far));
        t0 = if entry > t0 { entry } else { t0 };
        t1 = if exit < t1 { exit } else { t1 };
    }
    (t0 <= t1 && t0 < f32::INFINITY && t1 > f32::NEG_INFINITY).then_some((t0, t1))
}

impl KdTree {
    /// The closest hit with `ray.tmin <= t <= ray.tmax`; ties go to the lowest triangle index.
    /// An invalid ray (see [`Ray::is_valid`]) is a miss.
    ///
    /// ```
    /// use kdray::geometry::{Ray, Triangle, Vec3};
    /// use kdray::kdtree::{BuildConfig, KdTree};
    /// use kdray::mesh::Mesh;
    ///
    /// // Two parallel floors, at y = 0 and y = 1.
    /// let floor = |y: f32| Triangle::new(Vec3::new(-1.0, y, -1.0), Vec3::new(1.0, y, -1.0), Vec3::new(0.0, y, 1.0));
    /// let tree = KdTree::build(&Mesh::from_triangles(&[floor(0.0), floor(1.0)]).unwrap(), &BuildConfig::default());
    /// // The direction need not be normalized: `t` is in units of its length.
    /// let down = Ray::new(Vec3::new(0.0, 3.0, 0.0), Vec3::new(0.0, -2.0, 0.0));
    /// let hit = tree.intersect(&down).unwrap();
    /// assert_eq!((hit.triangle, hit.t), (1, 1.0));
    /// // A range that starts past the upper floor finds the lower one.
    /// assert_eq!(tree.intersect(&down.with_range(1.2, f32::INFINITY)).unwrap().triangle, 0);
    /// assert!(tree.intersect(&down.with_range(0.0, 0.5)).is_none());
    /// ```
    #[inline]
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        self.trace_single::<false>(ray)
    }

    /// True when anything is hit with `ray.tmin <= t <= ray.tmax`; returns at the first hit.
    ///
    /// A shadow ray from a surface point towards a light covers the range up to the light
    /// only:
    ///
    /// ```
    /// use kdray::geometry::{Ray, Triangle, Vec3};
    /// use kdray::kdtree::{BuildConfig, KdTree};
    /// use kdray::mesh::Mesh;
    ///
    /// let blocker = Triangle::new(Vec3::new(-1.0, 1.0, -1.0), Vec3::new(1.0, 1.0, -1.0), Vec3::new(0.0, 1.0, 1.0));
    /// let tree = KdTree::build(&Mesh::from_triangles(&[blocker]).unwrap(), &BuildConfig::default());
    /// let point = Vec3::ZERO;
    /// let to_light = |light: Vec3| Ray::new(point, light - point).with_range(1e-4, 1.0 - 1e-4);
    /// assert!(tree.occluded(&to_light(Vec3::new(0.0, 2.0, 0.0))));
    /// assert!(!tree.occluded(&to_light(Vec3::new(0.0, 0.5, 0.0))));
    /// ```
    #[inline]
    pub fn occluded(&self, ray: &Ray) -> bool {
        self.trace_single::<true>(ray).is_some()
    }

    /// Some hit with `ray.tmin <= t <= ray.tmax`, the first the traversal finds (not necessarily
    /// the closest): what [`KdTree::occluded`] stops at, for callers that want to know which.
    #[inline]
    pub fn first_hit(&self, ray: &Ray) -> Option<Hit> {
        self.trace_single::<true>(ray)
    }

    /// [`KdTree::intersect`] that also counts triangle tests and records visited nodes.
    ///
    /// ```
    /// use kdray::geometry::{Ray, Vec3};
    /// use kdray::kdtree::{BuildConfig, KdTree};
    /// use kdray::mesh::Mesh;
    ///
    /// let mesh = Mesh::load("assets/bunny.ply")?;
    /// let tree = KdTree::build(&mesh, &BuildConfig::default());
    /// let ray = Ray::new(Vec3::new(0.0, 0.1, 1.0), Vec3::new(0.0, 0.0, -1.0));
    /// let (hit, stats) = tree.intersect_with_stats(&ray);
    /// assert_eq!(hit, tree.intersect(&ray));
    /// assert_eq!(stats.traversed_nodes[0], 0, "every walk starts at the root");
    /// assert!(stats.tested_triangles < 100, "a few leaves, not the mesh's 69,451 triangles");
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn intersect_with_stats(&self, ray: &Ray) -> (Option<Hit>, QueryStats) {
        let mut stats = QueryStats::default();
        let hit = self.traverse::<false, _>(ray, &mut stats, LeafWidth::Four);
        (hit, stats)
    }

    /// [`KdTree::occluded`] that also counts triangle tests and records visited nodes.
    pub fn occluded_with_stats(&self, ray: &Ray) -> (bool, QueryStats) {
        let mut stats = QueryStats::default();
        let hit = self.traverse::<true, _>(ray, &mut stats, LeafWidth::Four);
        (hit.is_some(), stats)
    }

    /// [`KdTree::first_hit`] with `ANY_HIT`, [`KdTree::intersect`] without, in the copy for
    /// the instruction set of [`query_isa`](super::query_isa).
    #[inline(always)]
    fn trace_single<const ANY_HIT: bool>(&self, ray: &Ray) -> Option<Hit> {
        match isa::query_isa() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `query_isa` names a set only where the processor has all its features.
            Isa::Avx512 => unsafe { self.trace_single_avx512::<ANY_HIT>(ray) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Isa::Avx2 => unsafe { self.trace_single_avx2::<ANY_HIT>(ray) },
            _ => self.trace_inline::<ANY_HIT>(ray, Isa::Baseline),
        }
    }

    isa::avx512_copy! {
        /// [`KdTree::trace_single`]'s AVX-512 copy.
        pub(super) fn trace_single_avx512<const ANY_HIT: bool>(&self, ray: &Ray) -> Option<Hit> {
            self.trace_inline::<ANY_HIT>(ray, Isa::Avx512)
        }
    }

    isa::avx2_copy! {
        /// [`KdTree::trace_single`]'s AVX2 copy; never inlined, so that the AVX2 batch's rays
        /// traced one by one run it as single rays do ([`KdTree::trace_one`]).
        #[inline(never)]
        pub(super) fn trace_single_avx2<const ANY_HIT: bool>(&self, ray: &Ray) -> Option<Hit> {
            self.trace_inline::<ANY_HIT>(ray, Isa::Avx2)
        }
    }

    /// One ray of a batch traced to its end on its own, in the calling copy for `isa` (which
    /// the processor must have). The AVX2 copy calls the single-ray query's own function: the
    /// walk compiled into its batch loop ([`KdTree::trace_inline`]) shared that large
    /// function's registers and frame and was slower. On an AMD EPYC (Zen 3, which has AVX2
    /// but not AVX-512), one thread, 200,000-300,000 rays, the two ways in one process
    /// alternating, medians of 12-16 pairs' time ratios: with every scattered ray of the batch
    /// traced one by one, 0.92-0.97 of the time on the scattered kinds of the bunny, Sponza and
    /// the conference room, the same time as single rays; with the batch's own choice of way,
    /// the conference room's diffuse rays (where one by one wins) 0.94, the rest 0.97-1.03.
    /// The baseline copy keeps the walk inline: out of line it took 1.02-1.17 of the time one
    /// by one. The AVX-512 copy keeps it inline too, not having been measured on such a
    /// processor this way.
    #[inline(always)]
    pub(super) fn trace_one<const ANY_HIT: bool>(&self, ray: &Ray, isa: Isa) -> Option<Hit> {
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the caller's copy is the AVX2 one, so the processor has its features.
            Isa::Avx2 => unsafe { self.trace_single_avx2::<ANY_HIT>(ray) },
            _ => self.trace_inline::<ANY_HIT>(ray, isa),
        }
    }

    /// The single-ray traversal compiled into its caller, for the batch loops, which are
    /// compiled once per instruction set themselves; `isa` is the copy's.
    #[inline(always)]
    pub(super) fn trace_inline<const ANY_HIT: bool>(&self, ray: &Ray, isa: Isa) -> Option<Hit> {
        self.traverse::<ANY_HIT, _>(ray, &mut Silent, LeafWidth::single_ray(isa))
    }

    /// The traversal loop. With `ANY_HIT` it returns the first hit found, otherwise the closest.
    #[inline(always)]
    fn traverse<const ANY_HIT: bool, R: Recorder>(&self, ray: &Ray, rec: &mut R, width: LeafWidth) -> Option<Hit> {
        let mut walk = Walk::start(self, ray, rec, true)?;
        while walk.step::<ANY_HIT, R>(self, rec, width) {}
        walk.best
    }

    /// The walk of [`KdTree::traverse`] from the root, without the descent of `start.rs`,
    /// recording every node it visits: what the descent's walks must match.
    #[cfg(test)]
    pub(super) fn traverse_from_root<const ANY_HIT: bool>(&self, ray: &Ray) -> (Option<Hit>, QueryStats) {
        let mut stats = QueryStats::default();
        let Some(mut walk) = Walk::start(self, ray, &mut stats, false) else {
            return (None, stats);
        };
        while walk.step::<ANY_HIT, _>(self, &mut stats, LeafWidth::Four) {}
        (walk.best, stats)
    }
}

/// One ray's traversal: front to back with a stack, one node per step. The single-ray queries
/// run a walk to its end with [`Walk::step`]; the interleaved tracer (`stream.rs`) advances
/// several walks in turn with [`Walk::step_flat`].
#[derive(Clone)]
pub(super) struct Walk {
    tr: TraversalRay,
    prepared: PreparedRay,
    dir_negative: [bool; 3],
    tmin: f32,
    best_t: f32,
    /// The answer so far; the answer once the walk is over.
    pub(super) best: Option<Hit>,
    /// The node the next step handles.
    pub(super) node: u32,
    t0: f32,
    t1: f32,
    stack_len: usize,
    /// How far the current leaf is, when leaves are staged: 0 not yet seen, 1 its triangles
    /// asked for.
    leaf_stage: u8,
    /// Pending far children; entries at and above `stack_len` are unwritten or stale. Left
    /// uninitialized: zeroing 768 bytes per ray was 3-4% of a conference-room query.
    stack: [MaybeUninit<StackEntry>; STACK_SIZE],
}

/// Room for a push per level, plus the flat walks' bottom entry and the entry they write
/// before knowing whether it counts.
const STACK_SIZE: usize = MAX_LEVELS as usize + 2;

/// The node index of a flat walk's bottom stack entry: popping it ends the walk.
pub(super) const DONE: u32 = u32::MAX;

impl Walk {
    /// The walk of `ray` for one query, at the node the descent of `start.rs` finds (the root
    /// unless `descend`), which records in `rec` the nodes it passes; `None` when the ray is
    /// invalid, misses the root box or has its segment in an empty leaf of the stored tail (a
    /// walk from the root would end with no hit).
    ///
    /// Built only once the ray is known to enter the root box, field by field. The single-ray
    /// queries used to restart an idle walk: LLVM kept the idle walk's two dozen stores at the
    /// start of every query, though the walk was then overwritten or dropped, and for the
    /// many rays that miss the box they were a large part of the work. One thread, 100,000
    /// rays, the two ways in one process, median of 30 paired passes, three runs: 0.78-0.97 of
    /// the time in the AVX-512 copy (Sponza's diffuse rays, 98% of which miss the box,
    /// 0.78-0.81), the dragon's diffuse rays 0.96-1.01 (`docs/traversal.md`, "Kept").
    #[inline(always)]
    fn start<R: Recorder>(tree: &KdTree, ray: &Ray, rec: &mut R, descend: bool) -> Option<Walk> {
        let (tr, t0, t1) = TraversalRay::entering(tree, ray)?;
        let bounds =
            if descend { SegmentBounds::new(ray, tr.pad, t0, t1, tree.scene_scale) } else { SegmentBounds::NONE };
        let mut walk = Walk::at_root(ray, tr, t0, t1);
        // Last, so that the misprediction at the descent's end throws away none of the set-up
        // above.
        walk.node = tree.start_node(&bounds, rec)?;
        Some(walk)
    }

    /// The walk of `ray`, whose constants are `tr` and whose interval in the root box is
    /// `[t0, t1]`, at the root with an empty stack.
    #[inline(always)]
    fn at_root(ray: &Ray, tr: TraversalRay, t0: f32, t1: f32) -> Walk {
        let d = ray.direction;
        Walk {
            tr,
            prepared: PreparedRay::new(ray),
            dir_negative: [d.x < 0.0, d.y < 0.0, d.z < 0.0],
            tmin: ray.tmin,
            best_t: ray.tmax,
            best: None,
            node: 0,
            t0,
            t1,
            stack_len: 0,
            leaf_stage: 0,
            stack: [MaybeUninit::uninit(); STACK_SIZE],
        }
    }

    /// A walk with no ray yet, for the interleaved tracer's slots; [`Walk::restart_flat`] gives
    /// it one.
    #[inline(always)]
    pub(super) fn idle() -> Walk {
        let none = Ray::new(Vec3::ZERO, Vec3::X);
        Walk::at_root(&none, TraversalRay::new(&none, 0.0), 0.0, 0.0)
    }

    /// Handles the current node and moves to the next; false when the walk is over. With
    /// `ANY_HIT` the walk ends at the first hit.
    #[inline(always)]
    fn step<const ANY_HIT: bool, R: Recorder>(&mut self, tree: &KdTree, rec: &mut R, width: LeafWidth) -> bool {
        let node: Node = tree.nodes[self.node as usize];
        if !node.is_leaf() {
            rec.visit(self.node);
            // The right child's line, asked for before the choice of child is known: when the
            // walk goes there next (or pops it later), the load has a head start of the whole
            // choice. The left child is the next node, mostly in the same line. One thread,
            // 300,000 rays, against no request: the dragon's diffuse and random rays 0.90-0.94
            // and 0.92-0.97 of the time, the bunny's 0.97 and 0.94-0.95, the others 0.96-1.02.
            prefetch_address(tree.nodes.as_ptr().wrapping_add(node.right_child() as usize).cast());
            if let Some(next) = self.next_child(node, tree.empty_tail) {
                self.node = next;
                return true;
            }
        } else {
            let leaf = tree.leaf_rows.leaf(node);
            rec.visit(self.node);
            rec.tests(leaf.len() as u32);
            // Eight at a time with AVX-512 (four for leaves of up to four triangles), against
            // four at a time, one thread, 100,000 rays, the two alternating pass by pass, two
            // runs: the bunny's diffuse rays 0.95-0.98 of the time, Sponza's random rays 0.95,
            // the conference room's 0.96, the others 0.94-1.02. Sixteen at a time was slower
            // (up to 1.1x the time on camera rays); sixteen for leaves of more than eight
            // mixed (bunny diffuse 0.92-0.94, bunny random 1.02, the dragon 0.98-1.04).
            if test_leaf::<ANY_HIT>(&self.prepared, leaf, self.tmin, &mut self.best_t, &mut self.best, width) {
                return false;
            }
        }
        // Next node: skip every pending node that starts beyond the closest hit.
        while self.stack_len > 0 {
            self.stack_len -= 1;
            // SAFETY: entries below `stack_len` were written by `push`.
            let e = unsafe { self.stack[self.stack_len].assume_init() };
            if e.tmin <= self.best_t {
                (self.node, self.t0, self.t1) = (e.node, e.tmin, e.tmax);
                return true;
            }
        }
        false
    }

    /// The child of internal `node` to visit next, pushing the far child when the ray needs
    /// both; `None` when the ray needs no non-empty child (empty right leaves sit at the end of
    /// the array, at and after `tail`, known empty without a load).
    #[inline(always)]
    fn next_child(&mut self, node: Node, tail: u32) -> Option<u32> {
        let tr = &self.tr;
        let axis = node.axis();
        let split = node.split();
        let left = self.node + 1;
        let right = node.right_child();
        let (first, second) = if self.dir_negative[axis] { (right, left) } else { (left, right) };
        let t_split = (split - tr.origin[axis]) * tr.inv_dir[axis];
        let next = if t_split.abs() < f32::INFINITY {
            let pad = tr.pad_at(t_split);
            if t_split - pad > self.t1 {
                first
            } else if t_split + pad < self.t0 {
                second
            } else {
                if second < tail {
                    self.push(second, self.t0.max(t_split - pad), self.t1);
                }
                self.t1 = self.t1.min(t_split + pad);
                first
            }
        } else {
            match unsplit_sides(tr.origin[axis], tr.direction[axis], split) {
                (true, true) => {
                    if second < tail {
                        self.push(second, self.t0, self.t1);
                    }
                    first
                }
                (true, false) => left,
                _ => right,
            }
        };
        (next < tail).then_some(next)
    }

    #[inline(always)]
    fn push(&mut self, node: u32, tmin: f32, tmax: f32) {
        self.stack[self.stack_len] = MaybeUninit::new(StackEntry { node, tmin, tmax });
        self.stack_len += 1;
    }
}

impl Walk {
    /// [`Walk::start`] in an interleaved tracer's slot, for [`Walk::step_flat`] (the stack's
    /// old entries are never read again, so they stay); false where `start` gives `None`. The
    /// stack starts with an entry whose node is [`DONE`], so that popping never needs to ask
    /// whether the stack is empty.
    #[inline(always)]
    pub(super) fn restart_flat(&mut self, tree: &KdTree, ray: &Ray) -> bool {
        let Some(walk) = Walk::start(tree, ray, &mut Silent, true) else {
            return false;
        };
        *self = walk;
        self.push(DONE, f32::NEG_INFINITY, f32::NEG_INFINITY);
        true
    }

    /// [`Walk::step`] without branches at internal nodes, for the interleaved tracer: the
    /// child choice, the push, and the pop when no child is needed are computed and selected,
    /// not branched on. On scattered rays the single-ray loop mispredicts a branch at most
    /// nodes, and in an interleaved loop each misprediction also throws away the work of the
    /// other rays in flight. A leaf takes two steps: the first prefetches its triangles, the
    /// second tests them, so that those loads overlap with other rays' work. The walk visits
    /// the nodes of [`Walk::step`] in the same order, except that a popped node that starts
    /// beyond the closest hit takes a step of its own (which pops again). False when the walk
    /// is over.
    #[inline(always)]
    pub(super) fn step_flat<const ANY_HIT: bool>(&mut self, tree: &KdTree) -> bool {
        debug_assert!(self.node < tree.nodes.len() as u32);
        // SAFETY: a walk that goes on is at a node of the tree: the root, a child (below the
        // empty tail, so stored) or a pushed one.
        let node: Node = unsafe { *tree.nodes.get_unchecked(self.node as usize) };
        if node.is_leaf() {
            // A leaf that starts beyond the closest hit is a stale stack entry: skipped.
            let leaf = if self.t0 <= self.best_t { tree.leaf_rows.leaf(node) } else { Leaf::EMPTY };
            if self.leaf_stage == 0 && !leaf.is_empty() {
                prefetch_all(leaf.values());
                self.leaf_stage = 1;
                return true;
            }
            self.leaf_stage = 0;
            if test_leaf::<ANY_HIT>(&self.prepared, leaf, self.tmin, &mut self.best_t, &mut self.best, LeafWidth::Four)
            {
                return false;
            }
            self.stack_len -= 1;
            // SAFETY: a walk that goes on has not popped its bottom entry, so the entries below
            // `stack_len` were written by `push`.
            let e = unsafe { self.stack.get_unchecked(self.stack_len).assume_init() };
            (self.node, self.t0, self.t1) = (e.node, e.tmin, e.tmax);
            return self.node != DONE;
        }
        let tr = &self.tr;
        let axis = node.axis();
        let split = node.split();
        let (left, right) = (self.node + 1, node.right_child());
        let negative = self.dir_negative[axis];
        let first = if negative { right } else { left };
        let second = if negative { left } else { right };
        let t_split = (split - tr.origin[axis]) * tr.inv_dir[axis];
        let (t0, t1) = (self.t0, self.t1);
        let (needs_first, needs_second, near, far) = if t_split.abs() < f32::INFINITY {
            let pad = tr.pad_at(t_split);
            let (near, far) = (t_split - pad, t_split + pad);
            // The single-ray loop's `far < t0` and `near > t1` negated (nothing here is NaN).
            (far >= t0, near <= t1, near, far)
        } else {
            let (left_side, right_side) = unsplit_sides(tr.origin[axis], tr.direction[axis], split);
            let (first_side, second_side) = if negative { (right_side, left_side) } else { (left_side, right_side) };
            (first_side, second_side, f32::NEG_INFINITY, f32::INFINITY)
        };
        // A node that starts beyond the closest hit needs nothing (a stale stack entry).
        let alive = t0 <= self.best_t;
        let (needs_first, needs_second) = (needs_first & alive, needs_second & alive);
        let both = needs_first & needs_second;
        // Written whether or not it is pushed: a store is cheaper than a branch.
        debug_assert!(self.stack_len < STACK_SIZE);
        // SAFETY: at most one entry per level above the bottom one, so `stack_len` is below
        // `MAX_LEVELS + 2`.
        *unsafe { self.stack.get_unchecked_mut(self.stack_len) } =
            MaybeUninit::new(StackEntry { node: second, tmin: t0.max(near), tmax: t1 });
        self.stack_len += (both & (second < tree.empty_tail)) as usize;
        let next = if needs_first { first } else { second };
        let goes_on = (needs_first | needs_second) & (next < tree.empty_tail);
        // SAFETY: as above, the bottom entry at least was written by `push`.
        let top = unsafe { self.stack.get_unchecked(self.stack_len - 1).assume_init() };
        let t1_next = if both { t1.min(far) } else { t1 };
        self.node = if goes_on { next } else { top.node };
        self.t0 = if goes_on { t0 } else { top.tmin };
        self.t1 = if goes_on { t1_next } else { top.tmax };
        self.stack_len -= (!goes_on) as usize;
        self.node != DONE
    }
}

/// The children needed, as `(left, right)`, by a ray whose distance to the split plane is not
/// finite: the origin's side alone for a ray parallel to the plane, both for a ray in it (or so
/// nearly parallel that the distance overflowed). Every walk makes this choice here.
#[inline(always)]
pub(super) fn unsplit_sides(origin: f32, direction: f32, split: f32) -> (bool, bool) {
    if direction == 0.0 && origin != split { (origin < split, origin > split) } else { (true, true) }
}

/// Lines that [`prefetch_all`] asks for without a loop: 512 bytes, a leaf of twelve triangles.
const UNROLLED_LINES: usize = 8;

/// Asks for every cache line of `items` ahead of their use.
///
/// The first [`UNROLLED_LINES`] requests go without a loop, their offsets clamped to the last
/// byte (a short run asks for its last line again instead of the next run's); only longer runs
/// loop over the rest. A loop over every line, whose trip count is the leaf's size, often
/// mispredicted its exit: valgrind's branch simulation (20,000 of the bunny's diffuse rays,
/// AVX2 lane walks) put 2.7 of the walks' 19.4 mispredicted branches per ray there, 1.6 of
/// 18.0 now (the branch for leaves of more than twelve triangles). On an AMD EPYC (Zen 3),
/// one thread, 200,000 rays, `intersect_stream`, both ways in one process alternating pass by
/// pass, medians of 12 pairs: the scattered kinds of the bunny, the dragon, Sponza and the
/// conference room took 0.94-0.99 of the time in the AVX2 copy (the conference room's random
/// and diffuse rays 0.94 and 0.95, the dragon's diffuse rays 0.96), the camera kinds 1.00-1.01;
/// the baseline copy's interleaved walks 0.98-1.00. Four lines without a loop gave 0.97-1.00,
/// twelve and sixteen no more than eight.
#[inline(always)]
pub(super) fn prefetch_all<T>(items: &[T]) {
    let start = items.as_ptr().cast::<u8>();
    let last = std::mem::size_of_val(items).saturating_sub(1);
    for line in 0..UNROLLED_LINES {
        prefetch_address(start.wrapping_add((line * 64).min(last)));
    }
    // The last byte's line, which the stride skips when the run does not start a line.
    prefetch_address(start.wrapping_add(last));
    // The range below is empty without this test too, but then the loop's trip count is
    // worked out for every leaf: 1.001-1.008 of the time on the scattered kinds (12 pairs).
    if last >= UNROLLED_LINES * 64 {
        for offset in (UNROLLED_LINES * 64..last).step_by(64) {
            prefetch_address(start.wrapping_add(offset));
        }
    }
}

/// Asks for the cache line of `p` ahead of its use.
#[inline(always)]
pub(super) fn prefetch<T>(p: &T) {
    prefetch_address((p as *const T).cast());
}

#[inline(always)]
fn prefetch_address(p: *const u8) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is only a hint; it cannot fault, whatever the address.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(p.cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Ordinary coordinates, and those where the clip's arithmetic overflows or rounds to
    /// zero: huge and subnormal values, zeros of both signs.
    fn coordinate() -> impl Strategy<Value = f32> {
        prop_oneof![
            6 => -1e3f32..1e3,
            1 => -1e-30f32..1e-30,
            1 => prop::sample::select(vec![0.0, -0.0, 1e-45, -1e-45, 1e-40, 3e38, -3e38, 1e30, -2e36]),
        ]
    }

    fn vector() -> impl Strategy<Value = Vec3> {
        (coordinate(), coordinate(), coordinate()).prop_map(|(x, y, z)| Vec3::new(x, y, z))
    }

    fn bound() -> impl Strategy<Value = f32> {
        prop_oneof![3 => -1e3f32..1e3, 1 => prop::sample::select(vec![0.0, f32::INFINITY, f32::NEG_INFINITY, 1e-3])]
    }

    /// The clip as a loop over the axes, with `f32::max` and `min` and a branch for a zero
    /// direction component: the reference for [`clip`].
    fn clip_by_axis(b: &Aabb, ray: &Ray, tr: &TraversalRay) -> Option<(f32, f32)> {
        if b.is_empty() {
            return None;
        }
        let (mut t0, mut t1) = (ray.tmin, ray.tmax);
        for a in 0..3 {
            if tr.direction[a] == 0.0 {
                if tr.origin[a] < b.min[a] || tr.origin[a] > b.max[a] {
                    return None;
                }
                continue;
            }
            let near = (b.min[a] - tr.origin[a]) * tr.inv_dir[a];
            let far = (b.max[a] - tr.origin[a]) * tr.inv_dir[a];
            let (near, far) = if near <= far { (near, far) } else { (far, near) };
            t0 = t0.max(near - tr.pad_at(near));
            t1 = t1.min(far + tr.pad_at(far));
        }
        (t0 <= t1 && t0 < f32::INFINITY && t1 > f32::NEG_INFINITY).then_some((t0, t1))
    }

    proptest! {
        /// The queries' straight-line clip gives the loop's range (or its miss) on every
        /// valid ray, overflows and zero direction components included, and the largest
        /// magnitude is `max_element`'s.
        #[test]
        fn the_straight_line_clip_is_the_loop(
            origin in vector(),
            direction in vector().prop_filter("a valid ray", |d| *d != Vec3::ZERO),
            corners in (vector(), vector()),
            range in (bound(), bound()),
            scene_scale in prop::sample::select(vec![0.0f32, 1.0, 1e3, 3e38]),
        ) {
            let ray = Ray::new(origin, direction).with_range(range.0.min(range.1), range.0.max(range.1));
            prop_assert!(ray.is_valid());
            let b = Aabb::new(corners.0.min(corners.1), corners.0.max(corners.1));
            let tr = TraversalRay::new(&ray, scene_scale);
            prop_assert_eq!(clip(&b, &ray, tr.pad), clip_by_axis(&b, &ray, &tr));
            // A zero component with the origin on one of that axis's planes, or just outside.
            for a in (0..3).filter(|&a| direction[a] == 0.0) {
                for (plane, nudge) in [(b.min[a], 0.0), (b.max[a], 0.0), (b.min[a], -1.0), (b.max[a], 1.0)] {
                    let mut o = origin;
                    o[a] = plane + nudge;
                    let on = Ray::new(o, direction).with_range(ray.tmin, ray.tmax);
                    let tr = TraversalRay::new(&on, scene_scale);
                    prop_assert_eq!(clip(&b, &on, tr.pad), clip_by_axis(&b, &on, &tr));
                }
            }
            prop_assert_eq!(clip(&Aabb::EMPTY, &ray, tr.pad), None);
            for v in [origin, direction] {
                prop_assert_eq!(largest_magnitude(v).to_bits(), v.abs().max_element().to_bits());
            }
        }
    }
}
