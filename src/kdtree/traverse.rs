//! Ray traversal: front to back with a small stack, as in Physically Based Rendering
//! (3rd ed., 4.4.3), stopping as soon as the closest hit is nearer than the next node.
//!
//! Robustness: split-plane distances and triangle distances carry rounding errors, so the
//! interval of each child is widened by a conservative bound on those errors. A node is then
//! skipped only when it provably cannot hold a nearer hit; the price is a few extra node visits
//! for rays that pass within an ulp of a split. Direction components of ±0 are handled by
//! looking at the origin's side of the plane.

use super::{KdTree, MAX_LEVELS, Node};
use crate::geometry::{Aabb, Hit, PreparedRay, Ray, Vec3};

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
trait Recorder {
    fn visit(&mut self, node: u32);
    fn tests(&mut self, count: u32);
}

struct Silent;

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

#[derive(Clone, Copy, Default)]
struct StackEntry {
    node: u32,
    tmin: f32,
    tmax: f32,
}

/// Relative rounding error allowed for one computed split distance.
pub(super) const SPLIT_ERROR: f32 = 4.0 * f32::EPSILON;
/// Multiple of `EPSILON * scale / |direction|` allowed for a computed triangle distance.
pub(super) const TRIANGLE_ERROR: f32 = 32.0 * f32::EPSILON;

/// Per-ray constants of the traversal.
pub(super) struct TraversalRay {
    origin: Vec3,
    direction: Vec3,
    pub(super) inv_dir: Vec3,
    /// Absolute error bound (in `t`) of distances computed for this ray.
    pub(super) pad: f32,
}

impl TraversalRay {
    pub(super) fn new(ray: &Ray, scene_scale: f32) -> TraversalRay {
        let scale = ray.origin.abs().max_element() + scene_scale;
        TraversalRay {
            origin: ray.origin,
            direction: ray.direction,
            inv_dir: ray.direction.recip(),
            pad: TRIANGLE_ERROR * scale / ray.direction.abs().max_element(),
        }
    }

    /// Error bound for a split distance `t`.
    #[inline(always)]
    fn pad_at(&self, t: f32) -> f32 {
        self.pad + SPLIT_ERROR * t.abs()
    }

    /// The padded parameter range inside `b`, intersected with `[tmin, tmax]`.
    pub(super) fn clip(&self, b: &Aabb, tmin: f32, tmax: f32) -> Option<(f32, f32)> {
        if b.is_empty() {
            return None;
        }
        let (mut t0, mut t1) = (tmin, tmax);
        for a in 0..3 {
            if self.direction[a] == 0.0 {
                if self.origin[a] < b.min[a] || self.origin[a] > b.max[a] {
                    return None;
                }
                continue;
            }
            let near = (b.min[a] - self.origin[a]) * self.inv_dir[a];
            let far = (b.max[a] - self.origin[a]) * self.inv_dir[a];
            let (near, far) = if near <= far { (near, far) } else { (far, near) };
            t0 = t0.max(near - self.pad_at(near));
            t1 = t1.min(far + self.pad_at(far));
        }
        (t0 <= t1 && t0 < f32::INFINITY && t1 > f32::NEG_INFINITY).then_some((t0, t1))
    }
}

impl KdTree {
    /// The closest hit with `ray.tmin <= t <= ray.tmax`; ties go to the lowest triangle index.
    /// An invalid ray (see [`Ray::is_valid`]) is a miss.
    #[inline]
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        self.traverse::<false, _>(ray, &mut Silent)
    }

    /// True when anything is hit with `ray.tmin <= t <= ray.tmax`; returns at the first hit.
    #[inline]
    pub fn occluded(&self, ray: &Ray) -> bool {
        self.traverse::<true, _>(ray, &mut Silent).is_some()
    }

    /// Some hit with `ray.tmin <= t <= ray.tmax`, the first the traversal finds (not necessarily
    /// the closest): what [`KdTree::occluded`] stops at, for callers that want to know which.
    #[inline]
    pub fn first_hit(&self, ray: &Ray) -> Option<Hit> {
        self.traverse::<true, _>(ray, &mut Silent)
    }

    /// [`KdTree::intersect`] that also counts triangle tests and records visited nodes.
    pub fn intersect_with_stats(&self, ray: &Ray) -> (Option<Hit>, QueryStats) {
        let mut stats = QueryStats::default();
        let hit = self.traverse::<false, _>(ray, &mut stats);
        (hit, stats)
    }

    /// [`KdTree::occluded`] that also counts triangle tests and records visited nodes.
    pub fn occluded_with_stats(&self, ray: &Ray) -> (bool, QueryStats) {
        let mut stats = QueryStats::default();
        let hit = self.traverse::<true, _>(ray, &mut stats);
        (hit.is_some(), stats)
    }

    /// The traversal loop. With `ANY_HIT` it returns the first hit found, otherwise the closest.
    #[inline(always)]
    fn traverse<const ANY_HIT: bool, R: Recorder>(&self, ray: &Ray, rec: &mut R) -> Option<Hit> {
        if !ray.is_valid() {
            return None;
        }
        let tr = TraversalRay::new(ray, self.scene_scale);
        let (mut t0, mut t1) = tr.clip(&self.root_box, ray.tmin, ray.tmax)?;
        let prepared = PreparedRay::new(ray);
        let dir_negative = [ray.direction.x < 0.0, ray.direction.y < 0.0, ray.direction.z < 0.0];

        let mut best: Option<Hit> = None;
        let mut best_t = ray.tmax;
        let mut stack = [StackEntry::default(); MAX_LEVELS as usize];
        let mut stack_len = 0usize;
        let mut node_index = 0u32;
        loop {
            rec.visit(node_index);
            let node: Node = self.nodes[node_index as usize];
            if !node.is_leaf() {
                let axis = node.axis();
                let split = node.split();
                let left = node_index + 1;
                let right = node.right_child();
                let (first, second) = if dir_negative[axis] { (right, left) } else { (left, right) };
                let t_split = (split - tr.origin[axis]) * tr.inv_dir[axis];
                // Empty right leaves sit at the end of the array: known empty without a load.
                let tail = self.empty_tail;
                if t_split.abs() < f32::INFINITY {
                    let pad = tr.pad_at(t_split);
                    if t_split - pad > t1 {
                        node_index = first;
                    } else if t_split + pad < t0 {
                        node_index = second;
                    } else {
                        if second < tail {
                            stack[stack_len] = StackEntry { node: second, tmin: t0.max(t_split - pad), tmax: t1 };
                            stack_len += 1;
                        }
                        node_index = first;
                        t1 = t1.min(t_split + pad);
                    }
                } else if tr.direction[axis] == 0.0 && tr.origin[axis] != split {
                    // Parallel to the plane: only the origin's side can be hit.
                    node_index = if tr.origin[axis] < split { left } else { right };
                } else {
                    // In the plane, or so nearly parallel that the distance overflowed: both.
                    if second < tail {
                        stack[stack_len] = StackEntry { node: second, tmin: t0, tmax: t1 };
                        stack_len += 1;
                    }
                    node_index = first;
                }
                if node_index < tail {
                    continue;
                }
            } else {
                let entries = &self.indices[node.triangle_range()];
                rec.tests(entries.len() as u32);
                for &tri in entries {
                    if let Some(h) = prepared.intersect(&self.triangles[tri as usize], ray.tmin, best_t) {
                        if ANY_HIT {
                            return Some(Hit { triangle: tri, t: h.t, u: h.u, v: h.v });
                        }
                        if Hit::beats(h.t, tri, &best) {
                            best_t = h.t;
                            best = Some(Hit { triangle: tri, t: h.t, u: h.u, v: h.v });
                        }
                    }
                }
            }

            // Next node: skip every pending node that starts beyond the closest hit.
            loop {
                if stack_len == 0 {
                    return best;
                }
                stack_len -= 1;
                let e = stack[stack_len];
                if e.tmin <= best_t {
                    node_index = e.node;
                    t0 = e.tmin;
                    t1 = e.tmax;
                    break;
                }
            }
        }
    }
}
