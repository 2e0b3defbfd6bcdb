//! The brute-force oracle: every query tests every triangle.

use crate::geometry::{Hit, PreparedRay, Ray, Triangle};
use crate::mesh::Mesh;

/// Answers the same queries as the kd-tree by testing every triangle. Slow, obviously right:
/// the oracle that tests compare against.
///
/// ```
/// use kdray::brute::BruteForce;
/// use kdray::geometry::{Ray, Triangle, Vec3};
/// use kdray::mesh::Mesh;
/// let t = Triangle::new(Vec3::new(-1.0, -1.0, 3.0), Vec3::new(1.0, -1.0, 3.0), Vec3::new(0.0, 1.0, 3.0));
/// let oracle = BruteForce::new(&Mesh::from_triangles(&[t]).unwrap());
/// assert_eq!(oracle.intersect(&Ray::new(Vec3::ZERO, Vec3::Z)).unwrap().t, 3.0);
/// ```
#[derive(Clone, Debug)]
pub struct BruteForce {
    triangles: Vec<Triangle>,
    /// Indices of the triangles with non-zero area, the only ones that can be hit.
    usable: Vec<u32>,
}

impl BruteForce {
    /// Prepares the triangles of `mesh`.
    pub fn new(mesh: &Mesh) -> BruteForce {
        let triangles: Vec<Triangle> = mesh.triangles().collect();
        let usable = (0..triangles.len() as u32).filter(|&i| !triangles[i as usize].is_degenerate()).collect();
        BruteForce { triangles, usable }
    }

    /// All triangles of the mesh, by index.
    pub fn triangles(&self) -> &[Triangle] {
        &self.triangles
    }

    /// Number of triangles that a query tests.
    pub fn tested_per_query(&self) -> usize {
        self.usable.len()
    }

    /// The closest hit, lowest triangle index on ties; invalid rays miss.
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        if !ray.is_valid() {
            return None;
        }
        let prepared = PreparedRay::new(ray);
        let mut best: Option<Hit> = None;
        let mut best_t = ray.tmax;
        for &i in &self.usable {
            if let Some(h) = prepared.intersect(&self.triangles[i as usize], ray.tmin, best_t) {
                if Hit::beats(h.t, i, &best) {
                    best_t = h.t;
                    best = Some(Hit { triangle: i, t: h.t, u: h.u, v: h.v });
                }
            }
        }
        best
    }

    /// True when anything is hit in the ray's range.
    pub fn occluded(&self, ray: &Ray) -> bool {
        if !ray.is_valid() {
            return false;
        }
        let prepared = PreparedRay::new(ray);
        self.usable.iter().any(|&i| prepared.intersect(&self.triangles[i as usize], ray.tmin, ray.tmax).is_some())
    }
}
