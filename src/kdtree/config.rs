//! Build configuration: the cost constants, termination limits and split strategy.

use std::fmt;
use std::str::FromStr;

/// How candidate split planes are chosen; each candidate is scored by the surface-area heuristic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Strategy {
    /// `samples` positions spread evenly inside the node's box on each axis ("option A").
    Uniform {
        /// Candidates per axis.
        samples: u32,
    },
    /// Every triangle's bounding-box end points on each axis ("option B").
    Endpoints,
    /// The best builder we have: the O(N log N) event sweep with clipped ("perfect") splits.
    #[default]
    Sah,
}

impl fmt::Display for Strategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Strategy::Uniform { samples } => write!(f, "uniform:{samples}"),
            Strategy::Endpoints => write!(f, "endpoints"),
            Strategy::Sah => write!(f, "sah"),
        }
    }
}

impl FromStr for Strategy {
    type Err = String;

    /// Parses `sah`, `endpoints`, `uniform` (100 samples) or `uniform:N`.
    ///
    /// ```
    /// use kdray::kdtree::Strategy;
    /// assert_eq!("uniform:32".parse(), Ok(Strategy::Uniform { samples: 32 }));
    /// assert!("octree".parse::<Strategy>().is_err());
    /// ```
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "sah" => Ok(Strategy::Sah),
            "endpoints" => Ok(Strategy::Endpoints),
            "uniform" => Ok(Strategy::Uniform { samples: 100 }),
            _ => {
                let samples = s
                    .strip_prefix("uniform:")
                    .ok_or_else(|| format!("unknown strategy '{s}' (expected sah, endpoints, uniform or uniform:N)"))?;
                match samples.parse::<u32>() {
                    Ok(n) if n > 0 => Ok(Strategy::Uniform { samples: n }),
                    _ => Err(format!("bad sample count in '{s}': expected a whole number of at least 1")),
                }
            }
        }
    }
}

/// Hard limit on tree levels, set by the fixed-size traversal stack.
pub const MAX_LEVELS: u32 = 64;

/// Everything that controls a kd-tree build.
///
/// ```
/// use kdray::kdtree::{BuildConfig, Strategy};
/// let config = BuildConfig { strategy: Strategy::Endpoints, min_triangles: 4, ..BuildConfig::default() };
/// assert_eq!(config.levels_for(69_451), 29);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BuildConfig {
    /// How candidate planes are chosen.
    pub strategy: Strategy,
    /// Cost of visiting one internal node, relative to `cost_intersection`. The default, 4 (a
    /// node step costs four triangle tests), was measured for kdray's traversal: single rays
    /// trace faster with it than with smaller costs on most meshes, the trees are smaller
    /// and build faster; `docs/build.md` has the numbers. Architectural scenes traced in
    /// batches of scattered rays (the conference room, Sponza) do better with 1.5. pbrt's and
    /// the original specification's ratio is 1:80.
    pub cost_traversal: f32,
    /// Cost of one ray/triangle test (default 1).
    pub cost_intersection: f32,
    /// Fraction of the intersection cost forgiven when a split cuts off empty space (0..1).
    pub empty_bonus: f32,
    /// Number of levels allowed: `Some(1)` = a single root leaf; `Some(0)` = no explicit limit;
    /// `None` = the default `round(8 + 1.3 log2 N)`. Always capped at [`MAX_LEVELS`], the size
    /// of the traversal stack.
    pub max_depth: Option<u32>,
    /// A node with at most this many triangles becomes a leaf.
    pub min_triangles: u32,
    /// Whether splits may produce empty children (empty-space cut-offs).
    pub allow_empty_leaves: bool,
}

impl Default for BuildConfig {
    fn default() -> Self {
        BuildConfig {
            strategy: Strategy::Sah,
            cost_traversal: 4.0,
            cost_intersection: 1.0,
            empty_bonus: 0.2,
            max_depth: None,
            min_triangles: 1,
            allow_empty_leaves: true,
        }
    }
}

impl BuildConfig {
    /// The default level limit for `n` triangles: `round(8 + 1.3 log2 n)`.
    pub fn default_levels(n: usize) -> u32 {
        if n <= 1 { 8 } else { (8.0 + 1.3 * (n as f64).log2()).round() as u32 }
    }

    /// Levels actually allowed for `n` triangles, after defaults and the hard cap.
    pub fn levels_for(&self, n: usize) -> u32 {
        match self.max_depth {
            None => Self::default_levels(n).min(MAX_LEVELS),
            Some(0) => MAX_LEVELS,
            Some(levels) => levels.min(MAX_LEVELS),
        }
    }

    /// Checks that the numbers make sense, with a message naming the bad setting.
    pub fn validate(&self) -> Result<(), String> {
        let finite_non_negative = |name: &str, v: f32| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be a finite number >= 0, got {v}"))
            }
        };
        finite_non_negative("cost_traversal", self.cost_traversal)?;
        finite_non_negative("cost_intersection", self.cost_intersection)?;
        if !(0.0..=1.0).contains(&self.empty_bonus) {
            return Err(format!("empty_bonus must be between 0 and 1, got {}", self.empty_bonus));
        }
        if let Strategy::Uniform { samples: 0 } = self.strategy {
            return Err("uniform strategy needs at least 1 sample".into());
        }
        Ok(())
    }
}
