//! Split search of the `Uniform` and `Endpoints` strategies.
//!
//! Per node and axis the reference boxes are sorted once into start, end and planar positions;
//! the counts on each side of any candidate plane then come from binary searches, so a node
//! with `n` references costs `O(n log n)` whatever the number of candidates.

use super::{Builder, NodeWork, Prim, Split, sides};
use crate::geometry::{AXES, Aabb, Axis};

/// A node's triangles as a plain list of references, for the `Uniform` and `Endpoints`
/// strategies.
pub(crate) struct PrimList {
    pub prims: Vec<Prim>,
    pub candidates: Candidates,
}

impl NodeWork for PrimList {
    fn len(&self) -> usize {
        self.prims.len()
    }

    fn find_split(&self, builder: &Builder, cell: &Aabb) -> Option<Split> {
        best_split(builder, cell, &self.prims, self.candidates)
    }

    /// Clips each reference box to its child's cell (box against box, not the triangle:
    /// that refinement is the event sweep's "perfect splits"). Order is kept.
    fn split(self, _: &Builder, split: &Split, left_cell: &Aabb, right_cell: &Aabb) -> (Self, Self) {
        let candidates = self.candidates;
        if split.is_cut_off() {
            let empty = PrimList { prims: Vec::new(), candidates };
            return if split.n_left == 0 { (empty, self) } else { (self, empty) };
        }
        let mut left = Vec::with_capacity(self.prims.len() / 2 + 1);
        let mut right = Vec::with_capacity(self.prims.len() / 2 + 1);
        for p in &self.prims {
            let (to_left, to_right) = sides(p.bounds.min[split.axis], p.bounds.max[split.axis], split.position);
            if to_left {
                left.push(Prim { tri: p.tri, bounds: p.bounds.intersection(left_cell) });
            }
            if to_right {
                right.push(Prim { tri: p.tri, bounds: p.bounds.intersection(right_cell) });
            }
        }
        (PrimList { prims: left, candidates }, PrimList { prims: right, candidates })
    }

    fn triangles(&self) -> Vec<u32> {
        self.prims.iter().map(|p| p.tri).collect()
    }
}

/// Which planes are tried.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Candidates {
    /// `k` evenly spaced positions strictly inside the cell.
    Uniform(u32),
    /// Every end point of every reference box.
    Endpoints,
}

/// Sorted box end points of a node's references along one axis.
struct AxisProfile {
    /// `lo` of boxes with `lo < hi`.
    starts: Vec<f32>,
    /// `hi` of boxes with `lo < hi`.
    ends: Vec<f32>,
    /// Position of boxes flat on this axis (`lo == hi`).
    planars: Vec<f32>,
}

impl AxisProfile {
    fn new(prims: &[Prim], axis: Axis) -> AxisProfile {
        let mut p = AxisProfile { starts: Vec::new(), ends: Vec::new(), planars: Vec::new() };
        for prim in prims {
            let (lo, hi) = (prim.bounds.min[axis], prim.bounds.max[axis]);
            if lo == hi {
                p.planars.push(lo);
            } else {
                p.starts.push(lo);
                p.ends.push(hi);
            }
        }
        for v in [&mut p.starts, &mut p.ends, &mut p.planars] {
            v.sort_unstable_by(f32::total_cmp);
        }
        p
    }

    /// References on each side of the plane at `s`, following [`super::sides`]: left holds
    /// boxes starting below `s` and flat boxes at or below `s`; right holds boxes ending above `s`.
    #[inline]
    fn counts(&self, s: f32) -> (usize, usize) {
        let starts_below = self.starts.partition_point(|&x| x < s);
        let ends_at_or_below = self.ends.partition_point(|&x| x <= s);
        let planars_at_or_below = self.planars.partition_point(|&x| x <= s);
        let left = starts_below + planars_at_or_below;
        let right = (self.ends.len() - ends_at_or_below) + (self.planars.len() - planars_at_or_below);
        (left, right)
    }
}

/// The cheapest admissible split over all axes (x first, then y, then z; earlier wins ties),
/// whatever its cost relative to a leaf.
fn best_split(builder: &Builder, cell: &Aabb, prims: &[Prim], candidates: Candidates) -> Option<Split> {
    let n = prims.len();
    let mut best: Option<Split> = None;
    for axis in AXES {
        let (lo, hi) = (cell.min[axis], cell.max[axis]);
        if lo >= hi || lo.is_nan() {
            continue;
        }
        let profile = AxisProfile::new(prims, axis);
        let plane_cost = builder.cost.planes(cell, axis);
        let mut consider = |s: f32| {
            if !(lo < s && s < hi) {
                return;
            }
            let (nl, nr) = profile.counts(s);
            if !builder.admissible(n, nl, nr) {
                return;
            }
            let cost = plane_cost.at(s, nl, nr);
            if best.is_none_or(|b| cost < b.cost) {
                best = Some(Split { axis, position: s, cost, planar_left: true, n_left: nl, n_right: nr });
            }
        };
        match candidates {
            Candidates::Uniform(k) => {
                let step = (hi as f64 - lo as f64) / (k as f64 + 1.0);
                for i in 1..=k {
                    consider((lo as f64 + step * i as f64) as f32);
                }
            }
            Candidates::Endpoints => {
                let mut all: Vec<f32> =
                    profile.starts.iter().chain(&profile.ends).chain(&profile.planars).copied().collect();
                all.sort_unstable_by(f32::total_cmp);
                all.dedup();
                for s in all {
                    consider(s);
                }
            }
        }
    }
    best
}
