use super::{Axis, Vec3};

/// An axis-aligned bounding box given by its two extreme corners.
///
/// The empty box has `min = +inf` and `max = -inf`, so growing it by a point gives that point.
///
/// ```
/// use kdray::geometry::{Aabb, Vec3};
/// let mut b = Aabb::EMPTY;
/// b.grow(Vec3::new(0.0, 0.0, 0.0));
/// b.grow(Vec3::new(1.0, 2.0, 3.0));
/// assert_eq!(b.surface_area(), 22.0);
/// assert!(b.contains_point(Vec3::new(0.5, 1.0, 1.5)));
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: Vec3,
    /// Largest corner.
    pub max: Vec3,
}

impl Aabb {
    /// The box that contains nothing.
    pub const EMPTY: Aabb = Aabb { min: Vec3::splat(f32::INFINITY), max: Vec3::splat(f32::NEG_INFINITY) };

    /// A box from its two corners.
    pub fn new(min: Vec3, max: Vec3) -> Aabb {
        Aabb { min, max }
    }

    /// The smallest box containing all `points`.
    pub fn from_points<'a>(points: impl IntoIterator<Item = &'a Vec3>) -> Aabb {
        let mut b = Aabb::EMPTY;
        for p in points {
            b.grow(*p);
        }
        b
    }

    /// True when the box contains no point (some `min > max`).
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z
    }

    /// Enlarges the box to contain `p`.
    pub fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// The smallest box containing both boxes.
    pub fn union(&self, other: &Aabb) -> Aabb {
        Aabb::new(self.min.min(other.min), self.max.max(other.max))
    }

    /// The common part of both boxes (possibly empty).
    pub fn intersection(&self, other: &Aabb) -> Aabb {
        Aabb::new(self.min.max(other.min), self.max.min(other.max))
    }

    /// Edge lengths (zero for an empty box).
    pub fn extent(&self) -> Vec3 {
        if self.is_empty() { Vec3::ZERO } else { self.max - self.min }
    }

    /// Centre point of the box.
    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    /// Surface area, the measure the surface-area heuristic weights children by.
    /// Computed in f64 so that flat and huge boxes keep their precision.
    pub fn surface_area(&self) -> f64 {
        let e = self.extent();
        let (x, y, z) = (e.x as f64, e.y as f64, e.z as f64);
        2.0 * (x * y + y * z + z * x)
    }

    /// True when `p` lies inside or on the boundary.
    pub fn contains_point(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    /// True when `other` lies inside this box (an empty `other` always does).
    pub fn contains_box(&self, other: &Aabb) -> bool {
        other.is_empty() || (other.min.cmpge(self.min).all() && other.max.cmple(self.max).all())
    }

    /// Surface areas of the two halves cut by the plane `axis = position`, without building
    /// them. To score many planes of one axis, take [`Aabb::plane_areas`] once instead.
    #[inline]
    pub fn split_areas(&self, axis: Axis, position: f32) -> (f64, f64) {
        self.plane_areas(axis).at(position)
    }

    /// The areas of the halves cut by planes across `axis`, with everything that does not
    /// depend on the plane worked out once (the split searches score every candidate plane).
    #[inline]
    pub fn plane_areas(&self, axis: Axis) -> PlaneAreas {
        let e = self.extent();
        let (eu, ev) = (e[(axis + 1) % 3] as f64, e[(axis + 2) % 3] as f64);
        PlaneAreas { cap: eu * ev, ring: eu + ev, lo: self.min[axis] as f64, hi: self.max[axis] as f64 }
    }

    /// The two halves of the box cut by the plane `axis = position`.
    pub fn split(&self, axis: Axis, position: f32) -> (Aabb, Aabb) {
        let mut left = *self;
        let mut right = *self;
        left.max[axis] = position;
        right.min[axis] = position;
        (left, right)
    }

    /// The axis along which the box is longest (x on ties).
    pub fn longest_axis(&self) -> Axis {
        let e = self.extent();
        if e.x >= e.y && e.x >= e.z {
            0
        } else if e.y >= e.z {
            1
        } else {
            2
        }
    }

    /// Largest absolute coordinate of either corner; 0 for an empty box.
    pub fn max_abs_coordinate(&self) -> f32 {
        if self.is_empty() { 0.0 } else { self.min.abs().max(self.max.abs()).max_element() }
    }
}

impl Default for Aabb {
    fn default() -> Self {
        Aabb::EMPTY
    }
}

/// The halves' areas for planes across one axis of a box (from [`Aabb::plane_areas`]).
///
/// ```
/// use kdray::geometry::{Aabb, Vec3};
/// let b = Aabb::new(Vec3::ZERO, Vec3::new(2.0, 1.0, 1.0));
/// assert_eq!(b.plane_areas(0).at(1.0), (6.0, 6.0)); // two unit cubes
/// assert_eq!(b.plane_areas(0).at(1.0), b.split_areas(0, 1.0));
/// ```
#[derive(Clone, Copy, Debug)]
pub struct PlaneAreas {
    /// Area of one face parallel to the planes, and half its perimeter.
    cap: f64,
    ring: f64,
    lo: f64,
    hi: f64,
}

impl PlaneAreas {
    /// Surface areas of the two halves cut by the plane at `position`.
    #[inline(always)]
    pub fn at(&self, position: f32) -> (f64, f64) {
        let p = position as f64;
        let left = (p - self.lo).max(0.0);
        let right = (self.hi - p).max(0.0);
        (2.0 * (self.cap + left * self.ring), 2.0 * (self.cap + right * self.ring))
    }
}
