//! The surface-area heuristic: the one place where split and leaf costs are computed.

use super::BuildConfig;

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
        let bonus = if n_left == 0 || n_right == 0 { 1.0 - self.empty_bonus } else { 1.0 };
        let inv = 1.0 / area_parent;
        self.traversal
            + self.intersection * bonus * (area_left * inv * n_left as f64 + area_right * inv * n_right as f64)
    }

    /// Traversal cost constant.
    pub fn traversal(&self) -> f64 {
        self.traversal
    }
}
