//! The surface-area heuristic: the one place where split and leaf costs are computed.

use super::BuildConfig;
use crate::geometry::{Aabb, Axis, PlaneAreas};

/// SAH cost constants taken from a [`BuildConfig`].
///
/// The expected cost of a split of parent `P` into `L` and `R` is
/// `cost_traversal + cost_intersection * (SA(L)/SA(P) * n_L + SA(R)/SA(P) * n_R)`,
/// with the intersection term scaled by `1 - empty_bonus` when one side is empty (so that
/// cutting off empty space is favoured, as in pbrt). A leaf with `n` triangles costs
/// `cost_intersection * n`.
#[derive(Clone, Copy, Debug)]
pub struct SahCost {
    traversal: f64,
    intersection: f64,
    empty_bonus: f64,
}

impl SahCost {
    /// Cost constants of `config`.
    pub fn new(config: &BuildConfig) -> SahCost {
        SahCost {
            traversal: config.cost_traversal as f64,
            intersection: config.cost_intersection as f64,
            empty_bonus: config.empty_bonus as f64,
        }
    }

    /// Cost of making a leaf of `n` triangles.
    #[inline]
    pub fn leaf(&self, n: usize) -> f64 {
        self.intersection * n as f64
    }

    /// Cost of a split; `area_*` are surface areas, `n_*` triangle counts on each side.
    #[inline]
    pub fn split(&self, area_parent: f64, area_left: f64, area_right: f64, n_left: usize, n_right: usize) -> f64 {
        self.split_scaled(1.0 / area_parent, area_left, area_right, n_left, n_right)
    }

    /// [`SahCost::split`] with the parent's area given as its inverse.
    #[inline(always)]
    fn split_scaled(&self, inv_parent: f64, area_left: f64, area_right: f64, n_left: usize, n_right: usize) -> f64 {
        let bonus = if n_left == 0 || n_right == 0 { 1.0 - self.empty_bonus } else { 1.0 };
        // Counts go through i64: the conversion from a signed integer is one instruction, from
        // usize a sequence of several, and this is the inner loop of the event sweep.
        let (n_left, n_right) = (n_left as i64 as f64, n_right as i64 as f64);
        self.traversal
            + self.intersection * bonus * (area_left * inv_parent * n_left + area_right * inv_parent * n_right)
    }

    /// The cost of splitting `cell` on `axis`, ready to score many planes: everything that does
    /// not depend on the plane is worked out once.
    pub(crate) fn planes(&self, cell: &Aabb, axis: Axis) -> PlaneCost {
        PlaneCost { sah: *self, areas: cell.plane_areas(axis), inv_parent: 1.0 / cell.surface_area() }
    }

    /// Traversal cost constant.
    pub fn traversal(&self) -> f64 {
        self.traversal
    }
}

/// [`SahCost::split`] for the planes of one axis of one cell (from [`SahCost::planes`]): the
/// same value, bit for bit, as computing the two children's areas with
/// [`Aabb::split_areas`] and calling `split`, with the plane-independent terms hoisted.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PlaneCost {
    sah: SahCost,
    areas: PlaneAreas,
    inv_parent: f64,
}

impl PlaneCost {
    /// Cost of the split at `position` with these counts on each side.
    #[inline(always)]
    pub fn at(&self, position: f32, n_left: usize, n_right: usize) -> f64 {
        let (area_left, area_right) = self.areas.at(position);
        self.sah.split_scaled(self.inv_parent, area_left, area_right, n_left, n_right)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vec3;

    #[test]
    fn plane_cost_equals_the_split_cost_bit_for_bit() {
        let config =
            BuildConfig { cost_traversal: 1.5, cost_intersection: 1.0, empty_bonus: 0.2, ..Default::default() };
        let sah = SahCost::new(&config);
        let cell = Aabb::new(Vec3::new(-0.3, 0.1, 2.0), Vec3::new(0.7, 0.35, 2.9));
        for axis in 0..3 {
            let planes = sah.planes(&cell, axis);
            for k in 1..20 {
                let position = cell.min[axis] + (cell.max[axis] - cell.min[axis]) * k as f32 / 20.0;
                for (n_left, n_right) in [(0, 9), (3, 7), (9, 0), (1000, 12345)] {
                    let (area_left, area_right) = cell.split_areas(axis, position);
                    let expected = sah.split(cell.surface_area(), area_left, area_right, n_left, n_right);
                    assert_eq!(planes.at(position, n_left, n_right).to_bits(), expected.to_bits());
                }
            }
        }
    }
}
