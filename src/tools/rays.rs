//! Seeded ray generators: camera, random and diffuse rays over a mesh.

use super::camera::Camera;
use crate::geometry::{Aabb, Ray, Vec3};
use crate::query::Intersector;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::f32::consts::PI;
use std::fmt;
use std::str::FromStr;

/// Which generator to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RayKind {
    /// Primary rays of the framing camera, pixel by pixel of a square image.
    Camera,
    /// Origin uniform in a box twice the size of the mesh's, direction uniform on the sphere.
    Random,
    /// Cosine-weighted bounces from the first hits of jittered camera rays.
    Diffuse,
}

impl FromStr for RayKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "camera" => Ok(RayKind::Camera),
            "random" => Ok(RayKind::Random),
            "diffuse" => Ok(RayKind::Diffuse),
            _ => Err(format!("unknown ray kind '{s}' (expected camera, random or diffuse)")),
        }
    }
}

impl fmt::Display for RayKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            RayKind::Camera => "camera",
            RayKind::Random => "random",
            RayKind::Diffuse => "diffuse",
        })
    }
}

/// Generates `count` rays of `kind` over a mesh with bounds `bounds`; `engine` answers the
/// first hits that diffuse rays bounce from. The same seed always gives the same rays.
///
/// ```
/// use kdray::geometry::{Triangle, Vec3};
/// use kdray::kdtree::{BuildConfig, KdTree};
/// use kdray::mesh::Mesh;
/// use kdray::tools::rays::{generate, RayKind};
/// let t = Triangle::new(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, -1.0, 0.0), Vec3::new(0.0, 1.0, 0.0));
/// let mesh = Mesh::from_triangles(&[t]).unwrap();
/// let tree = KdTree::build(&mesh, &BuildConfig::default());
/// let rays = generate(RayKind::Diffuse, &tree, &mesh.bounds(), 100, 7).unwrap();
/// assert_eq!(rays.len(), 100);
/// assert_eq!(rays, generate(RayKind::Diffuse, &tree, &mesh.bounds(), 100, 7).unwrap());
/// ```
pub fn generate(
    kind: RayKind,
    engine: &dyn Intersector,
    bounds: &Aabb,
    count: usize,
    seed: u64,
) -> Result<Vec<Ray>, String> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    match kind {
        RayKind::Camera => Ok(camera_rays(bounds, count)),
        RayKind::Random => Ok(random_rays(bounds, count, &mut rng)),
        RayKind::Diffuse => diffuse_rays(engine, bounds, count, &mut rng),
    }
}

/// Primary rays of [`Camera::framing`] for the pixels of the smallest square image with at
/// least `count` pixels, row by row, cut off after `count`.
pub fn camera_rays(bounds: &Aabb, count: usize) -> Vec<Ray> {
    let camera = Camera::framing(bounds);
    let side = (count as f64).sqrt().ceil() as u32;
    (0..count as u64)
        .map(|i| camera.pixel_ray((i % side as u64) as u32, (i / side as u64) as u32, side, side))
        .collect()
}

fn random_rays(bounds: &Aabb, count: usize, rng: &mut Pcg64Mcg) -> Vec<Ray> {
    let (center, half) = if bounds.is_empty() { (Vec3::ZERO, Vec3::ONE) } else { (bounds.center(), bounds.extent()) };
    (0..count)
        .map(|_| {
            let u = Vec3::new(rng.r#gen(), rng.r#gen(), rng.r#gen()) * 2.0 - Vec3::ONE;
            Ray::new(center + u * half, uniform_sphere(rng))
        })
        .collect()
}

fn uniform_sphere(rng: &mut Pcg64Mcg) -> Vec3 {
    let z: f32 = rng.gen_range(-1.0..=1.0);
    let phi: f32 = rng.gen_range(0.0..2.0 * PI);
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// A cosine-weighted direction around the unit vector `n`.
fn cosine_hemisphere(n: Vec3, rng: &mut Pcg64Mcg) -> Vec3 {
    let r: f32 = rng.r#gen::<f32>().sqrt();
    let phi: f32 = rng.gen_range(0.0..2.0 * PI);
    let (x, y) = (r * phi.cos(), r * phi.sin());
    let z = (1.0 - x * x - y * y).max(0.0).sqrt();
    let (t, b) = n.any_orthonormal_pair();
    (t * x + b * y + n * z).normalize()
}

fn diffuse_rays(engine: &dyn Intersector, bounds: &Aabb, count: usize, rng: &mut Pcg64Mcg) -> Result<Vec<Ray>, String> {
    let camera = Camera::framing(bounds);
    // Origins are lifted off the surface by a tiny fraction of the scene so that the bounce
    // does not hit its own triangle at t = 0.
    let lift = bounds.extent().length().max(f32::MIN_POSITIVE) * 1e-5;
    let mut out = Vec::with_capacity(count);
    let mut attempts = 0usize;
    while out.len() < count {
        let batch = (count - out.len()).max(1024);
        attempts += batch;
        if attempts > 64 * count.max(1024) {
            return Err("too few camera rays hit the mesh to make diffuse rays".into());
        }
        let primary: Vec<Ray> = (0..batch).map(|_| camera.ray(rng.r#gen(), rng.r#gen(), 1.0)).collect();
        let hits = engine.intersect_all(&primary);
        for (ray, hit) in primary.iter().zip(hits) {
            let Some(hit) = hit else { continue };
            let normal = engine_normal(engine, hit.triangle, ray);
            let Some(normal) = normal else { continue };
            let origin = ray.at(hit.t) + normal * lift;
            out.push(Ray::new(origin, cosine_hemisphere(normal, rng)));
            if out.len() == count {
                break;
            }
        }
    }
    Ok(out)
}

/// Unit normal of `triangle` facing against `ray`.
fn engine_normal(engine: &dyn Intersector, triangle: u32, ray: &Ray) -> Option<Vec3> {
    let n = engine.triangle(triangle)?.normal();
    if n == Vec3::ZERO {
        return None;
    }
    Some(if n.dot(ray.direction) > 0.0 { -n } else { n })
}
