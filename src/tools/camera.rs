//! A pinhole camera, by default framing a box.

use crate::geometry::{Aabb, Ray, Vec3};

/// A pinhole camera looking from `eye` towards `target`.
///
/// ```
/// use kdray::geometry::{Aabb, Vec3};
/// use kdray::tools::camera::Camera;
/// let cam = Camera::framing(&Aabb::new(Vec3::splat(-1.0), Vec3::splat(1.0)));
/// let centre = cam.ray(0.5, 0.5, 1.0);
/// assert!(centre.direction.dot(cam.target - cam.eye) > 0.0);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Position of the pinhole.
    pub eye: Vec3,
    /// Point in the centre of the image.
    pub target: Vec3,
    /// Up direction (need not be orthogonal to the view direction).
    pub up: Vec3,
    /// Vertical field of view in degrees.
    pub fov_degrees: f32,
}

impl Camera {
    /// A camera looking at the centre of `bounds` from the front, slightly above and to the
    /// right, far enough that the whole box fits into a 45 degree view.
    pub fn framing(bounds: &Aabb) -> Camera {
        let (center, radius) = if bounds.is_empty() {
            (Vec3::ZERO, 1.0)
        } else {
            (bounds.center(), (bounds.extent().length() * 0.5).max(f32::MIN_POSITIVE))
        };
        let fov_degrees = 45.0f32;
        let distance = radius / (fov_degrees.to_radians() * 0.5).sin() * 1.05;
        let view = Vec3::new(0.35, 0.3, 1.0).normalize();
        Camera { eye: center + view * distance, target: center, up: Vec3::Y, fov_degrees }
    }

    /// The primary ray through the image point `(x, y)`, both in `0..1` (0,0 = top left), for
    /// an image of the given `aspect` ratio (width / height). The direction is normalized.
    pub fn ray(&self, x: f32, y: f32, aspect: f32) -> Ray {
        let forward = (self.target - self.eye).normalize_or(Vec3::NEG_Z);
        let right = forward.cross(self.up).normalize_or(Vec3::X);
        let up = right.cross(forward);
        let half_h = (self.fov_degrees.to_radians() * 0.5).tan();
        let half_w = half_h * aspect;
        let dir = forward + right * ((2.0 * x - 1.0) * half_w) + up * ((1.0 - 2.0 * y) * half_h);
        Ray::new(self.eye, dir.normalize())
    }

    /// The ray through the centre of pixel `(px, py)` of a `width` x `height` image.
    pub fn pixel_ray(&self, px: u32, py: u32, width: u32, height: u32) -> Ray {
        let x = (px as f32 + 0.5) / width as f32;
        let y = (py as f32 + 0.5) / height as f32;
        self.ray(x, y, width as f32 / height as f32)
    }
}
