//! The brute-force oracle: every query tests every triangle.

use crate::geometry::{Hit, PreparedRay, Ray, Triangle};
use crate::mesh::Mesh;
use glam::Vec4;

/// Answers the same queries as the kd-tree by testing every triangle. Slow, obviously right:
/// the oracle that tests compare against.
///
/// Every triangle is tested for every ray. To make that affordable on big meshes, four
/// triangles at a time go through a vector prefilter that computes the watertight test's edge
/// functions exactly as [`PreparedRay::intersect`] does and drops only the triangles that test
/// rejects for certain (edge functions of strictly mixed signs); every other triangle gets the
/// scalar test itself. The answers are therefore those of the scalar test on every triangle.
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
    /// The usable triangles' corners, structure of arrays: `corners[v][axis][k]` is coordinate
    /// `axis` of corner `v` (a, b, c) of triangle `usable[k]`.
    corners: [[Vec<f32>; 3]; 3],
}

impl BruteForce {
    /// Prepares the triangles of `mesh`.
    pub fn new(mesh: &Mesh) -> BruteForce {
        let triangles: Vec<Triangle> = mesh.triangles().collect();
        let usable: Vec<u32> =
            (0..triangles.len() as u32).filter(|&i| !triangles[i as usize].is_degenerate()).collect();
        let coordinate = |v: usize, axis: usize| -> Vec<f32> {
            usable
                .iter()
                .map(|&i| {
                    let t = &triangles[i as usize];
                    [t.a, t.b, t.c][v][axis]
                })
                .collect()
        };
        let corners = [0, 1, 2].map(|v| [0, 1, 2].map(|axis| coordinate(v, axis)));
        BruteForce { triangles, usable, corners }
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
        self.for_each_candidate(ray, &prepared, |k| {
            let i = self.usable[k];
            if let Some(h) = prepared.intersect(&self.triangles[i as usize], ray.tmin, best_t)
                && Hit::beats(h.t, i, &best)
            {
                best_t = h.t;
                best = Some(Hit { triangle: i, t: h.t, u: h.u, v: h.v });
            }
            false
        });
        best
    }

    /// True when anything is hit in the ray's range.
    pub fn occluded(&self, ray: &Ray) -> bool {
        if !ray.is_valid() {
            return false;
        }
        let prepared = PreparedRay::new(ray);
        let mut hit = false;
        self.for_each_candidate(ray, &prepared, |k| {
            hit = prepared.intersect(&self.triangles[self.usable[k] as usize], ray.tmin, ray.tmax).is_some();
            hit
        });
        hit
    }

    /// Calls `test(k)`, in increasing `k`, for every usable triangle `k` that the watertight test
    /// might not reject, until `test` returns true.
    fn for_each_candidate(&self, ray: &Ray, prepared: &PreparedRay, mut test: impl FnMut(usize) -> bool) {
        let [kx, ky, kz] = prepared.permutation();
        let [sx, sy, _] = prepared.shear();
        let o = ray.origin;
        let (ox, oy, oz) = (Vec4::splat(o[kx]), Vec4::splat(o[ky]), Vec4::splat(o[kz]));
        let (sx, sy) = (Vec4::splat(sx), Vec4::splat(sy));
        let n = self.usable.len();
        let whole = n - n % 4;
        // The nine coordinate arrays in the ray's axis order, cut to whole groups of four.
        let arrays = |v: usize| [kx, ky, kz].map(|axis| &self.corners[v][axis][..whole]);
        let [[ax_, ay_, az_], [bx_, by_, bz_], [cx_, cy_, cz_]] = [arrays(0), arrays(1), arrays(2)];
        for k in (0..whole).step_by(4) {
            // Corner coordinates relative to the origin, sheared: as in `PreparedRay::intersect`.
            let load = |a: &[f32]| Vec4::from_slice(&a[k..k + 4]);
            let corner = |x: &[f32], y: &[f32], z: &[f32]| {
                let z = load(z) - oz;
                ((load(x) - ox) - sx * z, (load(y) - oy) - sy * z)
            };
            let ((ax, ay), (bx, by), (cx, cy)) = (corner(ax_, ay_, az_), corner(bx_, by_, bz_), corner(cx_, cy_, cz_));
            let u = cx * by - cy * bx;
            let v = ax * cy - ay * cx;
            let w = bx * ay - by * ax;
            let zero = Vec4::ZERO;
            let negative = u.cmplt(zero) | v.cmplt(zero) | w.cmplt(zero);
            let positive = u.cmpgt(zero) | v.cmpgt(zero) | w.cmpgt(zero);
            // A zero edge function is recomputed in f64 by the scalar test, so keep it.
            let exact_zero = u.cmpeq(zero) | v.cmpeq(zero) | w.cmpeq(zero);
            let maybe = (!(negative & positive) | exact_zero).bitmask();
            if maybe != 0 {
                for lane in 0..4 {
                    if maybe & (1 << lane) != 0 && test(k + lane) {
                        return;
                    }
                }
            }
        }
        for k in whole..n {
            if test(k) {
                return;
            }
        }
    }
}
