use super::Vec3;

/// A ray `origin + t * direction` restricted to `tmin <= t <= tmax`.
///
/// The direction need not be normalized; `t` is measured in units of its length.
///
/// ```
/// use kdray::geometry::{Ray, Vec3};
/// let ray = Ray::new(Vec3::ZERO, Vec3::new(0.0, 0.0, 2.0));
/// assert_eq!(ray.at(1.5), Vec3::new(0.0, 0.0, 3.0));
/// assert!(ray.is_valid());
/// assert!(!Ray::new(Vec3::ZERO, Vec3::ZERO).is_valid());
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Where the ray starts (at `t = 0`).
    pub origin: Vec3,
    /// Direction of travel; any non-zero length.
    pub direction: Vec3,
    /// Smallest accepted hit distance.
    pub tmin: f32,
    /// Largest accepted hit distance (may be `+inf`).
    pub tmax: f32,
}

impl Ray {
    /// A ray accepting hits at `0 <= t < inf`.
    pub fn new(origin: Vec3, direction: Vec3) -> Ray {
        Ray { origin, direction, tmin: 0.0, tmax: f32::INFINITY }
    }

    /// The same ray with another accepted range.
    pub fn with_range(self, tmin: f32, tmax: f32) -> Ray {
        Ray { tmin, tmax, ..self }
    }

    /// The point at parameter `t`.
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.direction * t
    }

    /// True when the ray can hit anything: finite origin and direction, a non-zero direction,
    /// no NaN bound and `tmin <= tmax`. Queries treat every other ray as a miss.
    pub fn is_valid(&self) -> bool {
        self.origin.is_finite()
            && self.direction.is_finite()
            && self.direction != Vec3::ZERO
            && !self.tmin.is_nan()
            && !self.tmax.is_nan()
            && self.tmin <= self.tmax
    }
}

/// The closest hit of a ray: which triangle, at which `t`, and where on it.
///
/// `u` and `v` are barycentric coordinates: the hit point is
/// `(1 - u - v) * a + u * b + v * c` for the triangle's vertices `a`, `b`, `c`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Index of the triangle in file order.
    pub triangle: u32,
    /// Ray parameter of the hit.
    pub t: f32,
    /// Barycentric weight of the triangle's second vertex.
    pub u: f32,
    /// Barycentric weight of the triangle's third vertex.
    pub v: f32,
}

impl Hit {
    /// True when `self` should replace `best`: nearer, or as near with a lower triangle index.
    /// This single rule makes every engine report the same hit.
    #[inline(always)]
    pub fn beats(t: f32, triangle: u32, best: &Option<Hit>) -> bool {
        match best {
            None => true,
            Some(b) => t < b.t || (t == b.t && triangle < b.triangle),
        }
    }
}
