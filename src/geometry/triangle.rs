use super::{Aabb, Ray, Vec3};
use glam::{Vec4, Vec4Swizzles};

/// A triangle given by its three corners.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Triangle {
    /// First vertex.
    pub a: Vec3,
    /// Second vertex.
    pub b: Vec3,
    /// Third vertex.
    pub c: Vec3,
}

impl Triangle {
    /// A triangle from its corners.
    pub fn new(a: Vec3, b: Vec3, c: Vec3) -> Triangle {
        Triangle { a, b, c }
    }

    /// The box around the three vertices.
    pub fn bounds(&self) -> Aabb {
        Aabb::new(self.a.min(self.b).min(self.c), self.a.max(self.b).max(self.c))
    }

    /// True when the triangle has zero area: its edge cross product, computed in f64, is zero.
    ///
    /// Such triangles are kept in meshes (indices stay stable) but can never be hit.
    pub fn is_degenerate(&self) -> bool {
        let d =
            |p: Vec3, q: Vec3| [(q.x as f64) - (p.x as f64), (q.y as f64) - (p.y as f64), (q.z as f64) - (p.z as f64)];
        let e1 = d(self.a, self.b);
        let e2 = d(self.a, self.c);
        let n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
        n == [0.0, 0.0, 0.0]
    }

    /// The box around the part of the triangle inside `cell`, or `None` when they do not meet.
    ///
    /// The triangle is clipped against the six planes of `cell` in f64 (Sutherland-Hodgman)
    /// and the result rounded outwards to f32, so the box never misses a part of the triangle.
    /// This is what "perfect splits" clip with.
    ///
    /// ```
    /// use kdray::geometry::{Aabb, Triangle, Vec3};
    /// let t = Triangle::new(Vec3::ZERO, Vec3::new(2.0, 0.0, 0.0), Vec3::new(0.0, 2.0, 0.0));
    /// let cell = Aabb::new(Vec3::new(1.0, -1.0, -1.0), Vec3::new(3.0, 3.0, 1.0));
    /// let b = t.clipped_bounds(&cell).unwrap();
    /// assert_eq!((b.min.x, b.max.x, b.max.y), (1.0, 2.0, 1.0));
    /// ```
    pub fn clipped_bounds(&self, cell: &Aabb) -> Option<Aabb> {
        let mut clip = Clipper::new(self);
        clip.clip_axes(cell, 0..3)?;
        clip.bounds(cell)
    }

    /// [`Triangle::clipped_bounds`] in each half of a cell split at a plane on `axis`, with the
    /// same results as two calls. The halves share their planes on the axes before `axis`, and
    /// the clipping against those is done once.
    ///
    /// ```
    /// use kdray::geometry::{Aabb, Triangle, Vec3};
    /// let t = Triangle::new(Vec3::ZERO, Vec3::new(2.0, 0.0, 0.0), Vec3::new(0.0, 2.0, 0.0));
    /// let (left, right) = Aabb::new(Vec3::splat(-1.0), Vec3::splat(3.0)).split(1, 1.0);
    /// assert_eq!(t.clipped_bounds_in_halves(&left, &right, 1), [t.clipped_bounds(&left), t.clipped_bounds(&right)]);
    /// ```
    pub fn clipped_bounds_in_halves(&self, left: &Aabb, right: &Aabb, axis: usize) -> [Option<Aabb>; 2] {
        debug_assert!((0..axis).all(|k| left.min[k] == right.min[k] && left.max[k] == right.max[k]));
        let mut shared = Clipper::new(self);
        if shared.clip_axes(left, 0..axis).is_none() {
            return [None, None];
        }
        let mut other = shared.clone();
        let in_left = shared.clip_axes(left, axis..3).and_then(|()| shared.bounds(left));
        let in_right = other.clip_axes(right, axis..3).and_then(|()| other.bounds(right));
        [in_left, in_right]
    }

    /// Unit normal by the right-hand rule over `a`, `b`, `c` (zero for a degenerate triangle).
    pub fn normal(&self) -> Vec3 {
        (self.b - self.a).cross(self.c - self.a).normalize_or_zero()
    }
}

/// A triangle being clipped plane by plane.
#[derive(Clone)]
struct Clipper {
    /// The polygon so far, and room for the next; the two trade roles after every step (by
    /// index: swapping the polygons themselves copied both arrays each time).
    polygons: [Polygon; 2],
    current: usize,
    /// The triangle's own box: a plane it does not cross cuts nothing off.
    tri_box: Aabb,
}

impl Clipper {
    fn new(t: &Triangle) -> Clipper {
        let mut polygon = Polygon::default();
        for p in [t.a, t.b, t.c] {
            polygon.push([p.x as f64, p.y as f64, p.z as f64]);
        }
        Clipper { polygons: [polygon, Polygon::default()], current: 0, tri_box: t.bounds() }
    }

    /// Clips against the planes of `cell` on `axes` (the lower one first on each axis); `None`
    /// when nothing is left.
    fn clip_axes(&mut self, cell: &Aabb, axes: std::ops::Range<usize>) -> Option<()> {
        for axis in axes {
            for (bound, keep_below) in [(cell.min[axis] as f64, false), (cell.max[axis] as f64, true)] {
                let crossed = if keep_below {
                    (self.tri_box.max[axis] as f64) > bound
                } else {
                    (self.tri_box.min[axis] as f64) < bound
                };
                if !crossed {
                    continue;
                }
                let [first, second] = &mut self.polygons;
                let (from, to) = if self.current == 0 { (first, second) } else { (second, first) };
                clip_polygon(from, axis, bound, keep_below, to);
                self.current = 1 - self.current;
                if to.len == 0 {
                    return None;
                }
            }
        }
        Some(())
    }

    /// The polygon's box rounded outwards to f32 and cut to `cell`; `None` when empty.
    fn bounds(&self, cell: &Aabb) -> Option<Aabb> {
        let polygon = &self.polygons[self.current];
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in &polygon.points[..polygon.len] {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        // Rounding is monotone, so rounding the extremes gives the extremes of the rounded
        // corners, for six roundings instead of six per corner.
        let b = Aabb::new(Vec3::from_array(lo.map(round_down)), Vec3::from_array(hi.map(round_up)));
        let b = b.intersection(cell);
        (!b.is_empty()).then_some(b)
    }
}

/// A convex polygon on the stack: a triangle clipped by the six planes of a box has at most
/// nine corners.
#[derive(Clone, Default)]
struct Polygon {
    points: [[f64; 3]; 9],
    len: usize,
}

impl Polygon {
    fn push(&mut self, p: [f64; 3]) {
        self.points[self.len] = p;
        self.len += 1;
    }
}

/// One Sutherland-Hodgman step: the part of `poly` on one side of the plane `axis = bound`
/// (below it when `keep_below`), written to `out`.
fn clip_polygon(poly: &Polygon, axis: usize, bound: f64, keep_below: bool, out: &mut Polygon) {
    out.len = 0;
    let inside = |p: &[f64; 3]| if keep_below { p[axis] <= bound } else { p[axis] >= bound };
    let points = &poly.points[..poly.len];
    let Some(mut prev) = points.last() else { return };
    for cur in points {
        let (cur_in, prev_in) = (inside(cur), inside(prev));
        if cur_in != prev_in {
            let t = (bound - prev[axis]) / (cur[axis] - prev[axis]);
            let mut p = [0.0; 3];
            for k in 0..3 {
                p[k] = prev[k] + (cur[k] - prev[k]) * t;
            }
            p[axis] = bound;
            out.push(p);
        }
        if cur_in {
            out.push(*cur);
        }
        prev = cur;
    }
}

/// The largest f32 not above `x`.
fn round_down(x: f64) -> f32 {
    let f = x as f32;
    if f as f64 > x { f.next_down() } else { f }
}

/// The smallest f32 not below `x`.
fn round_up(x: f64) -> f32 {
    let f = x as f32;
    if (f as f64) < x { f.next_up() } else { f }
}

/// A triangle stored by coordinate, for [`PreparedRay::intersect_lanes`]: the x coordinates of
/// vertices `a`, `b`, `c`, then their y and their z coordinates. 36 bytes; the lane test
/// brings each coordinate of the three vertices into SIMD lanes 0-2 with one unaligned load.
///
/// ```
/// use kdray::geometry::{Triangle, TriangleLanes, Vec3};
/// let t = Triangle::new(Vec3::ZERO, Vec3::X, Vec3::Y);
/// assert_eq!(TriangleLanes::new(&t).triangle(), t);
/// assert_eq!(TriangleLanes::new(&t).coordinate(0), [0.0, 1.0, 0.0]);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct TriangleLanes {
    coords: [f32; 9],
}

const _: () = assert!(std::mem::size_of::<TriangleLanes>() == 36);

impl TriangleLanes {
    /// The lanes of `t`.
    pub fn new(t: &Triangle) -> TriangleLanes {
        let (a, b, c) = (t.a, t.b, t.c);
        TriangleLanes { coords: [a.x, b.x, c.x, a.y, b.y, c.y, a.z, b.z, c.z] }
    }

    /// The lanes from the nine coordinates in their order: the x of `a`, `b`, `c`, then their
    /// y, then their z.
    #[inline(always)]
    pub(crate) fn from_coordinates(coords: [f32; 9]) -> TriangleLanes {
        TriangleLanes { coords }
    }

    /// The nine coordinates in their order (see [`TriangleLanes::from_coordinates`]).
    #[inline(always)]
    pub(crate) fn coordinates(&self) -> [f32; 9] {
        self.coords
    }

    /// Coordinate `axis` of the three vertices.
    ///
    /// # Panics
    /// If `axis` is not 0, 1 or 2.
    #[inline(always)]
    pub fn coordinate(&self, axis: usize) -> [f32; 3] {
        let c = &self.coords[3 * axis..3 * axis + 3];
        [c[0], c[1], c[2]]
    }

    /// The x, y and z coordinates of the three vertices in lanes 0-2; lane 3 holds whatever
    /// follows (another coordinate), which the tests never read. Three loads of four floats
    /// from inside the nine: x and y as they lie, z from one float earlier, rotated.
    #[inline(always)]
    fn lanes(&self) -> [Vec4; 3] {
        let c = &self.coords;
        [load4(&c[0..4]), load4(&c[3..7]), load4(&c[5..9]).yzwx()]
    }

    /// The triangle back.
    #[inline]
    pub fn triangle(&self) -> Triangle {
        let [x, y, z] = [0, 1, 2].map(|k| self.coordinate(k));
        let vertex = |i: usize| Vec3::new(x[i], y[i], z[i]);
        Triangle::new(vertex(0), vertex(1), vertex(2))
    }
}

/// Four consecutive floats as one unaligned SIMD load. `Vec4::from_slice` builds the vector
/// from four scalar reads, which compile to two to four loads and shuffles.
#[inline(always)]
fn load4(values: &[f32]) -> Vec4 {
    let four: &[f32; 4] = values.try_into().expect("four floats");
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `four` is four readable floats; the load has no alignment requirement.
    return Vec4::from(unsafe { std::arch::x86_64::_mm_loadu_ps(four.as_ptr()) });
    #[cfg(not(target_arch = "x86_64"))]
    Vec4::from_array(*four)
}

/// A hit of a ray on one triangle: distance and barycentric coordinates of `b` and `c`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangleHit {
    /// Ray parameter of the hit.
    pub t: f32,
    /// Barycentric weight of `b`.
    pub u: f32,
    /// Barycentric weight of `c`.
    pub v: f32,
}

/// The axis of the largest component of `d` (the first of equal ones), the `kz` of
/// [`PreparedRay`]. Without branches: for scattered rays the dominant axis is a coin toss per
/// ray, and a mispredicted branch costs about as much as a node step.
#[inline(always)]
fn dominant_axis(d: Vec3) -> usize {
    let m = d.abs();
    let x_major = (m.x >= m.y) & (m.x >= m.z);
    // Not x: y when it is at least z, else z (also when a comparison meets NaN).
    (!x_major) as usize * (2 - (m.y >= m.z) as usize)
}

/// The axis permutation `[kx, ky, kz]` of [`PreparedRay`] for direction `d`: `kz` is the
/// dominant axis, and `kx`, `ky` are swapped when `d` points down `kz`, which keeps the winding of
/// the projected triangle independent of the direction's sign. Branch-free, like
/// [`dominant_axis`].
#[inline(always)]
pub(crate) fn axis_permutation(d: Vec3) -> [usize; 3] {
    let kz = dominant_axis(d);
    let (kx, ky) = ([1, 2, 0][kz], [2, 0, 1][kz]);
    let swap = (d.to_array()[kz] < 0.0) as usize * (kx ^ ky);
    [kx ^ swap, ky ^ swap, kz]
}

/// A ray prepared for the watertight ray/triangle test of Woop, Benthin and Wald (JCGT 2013).
///
/// The test shears space so that the ray runs along +z from the origin; a triangle is hit when
/// the origin lies inside its 2-D projection, decided by the signs of three edge functions.
/// Edges shared by two triangles produce the same edge function with opposite sign, so a ray
/// through a shared edge or vertex always hits at least one of them: nothing slips through.
/// Edge functions that come out exactly zero are recomputed in f64, as the paper prescribes.
///
/// ```
/// use kdray::geometry::{PreparedRay, Ray, Triangle, Vec3};
/// let tri = Triangle::new(Vec3::new(-1.0, -1.0, 5.0), Vec3::new(1.0, -1.0, 5.0), Vec3::new(0.0, 1.0, 5.0));
/// let ray = PreparedRay::new(&Ray::new(Vec3::ZERO, Vec3::Z));
/// let hit = ray.intersect(&tri, 0.0, f32::INFINITY).unwrap();
/// assert_eq!(hit.t, 5.0);
/// ```
#[derive(Clone, Copy, Debug)]
pub struct PreparedRay {
    origin: Vec3,
    direction: Vec3,
    kx: usize,
    ky: usize,
    kz: usize,
    sx: f32,
    sy: f32,
    sz: f32,
}

impl PreparedRay {
    /// Precomputes the axis permutation and shear for `ray`. The direction must be non-zero.
    #[inline]
    pub fn new(ray: &Ray) -> PreparedRay {
        let d = ray.direction;
        let [kx, ky, kz] = axis_permutation(d);
        // The three quotients in one SIMD division.
        let c = d.to_array();
        let [sx, sy, sz, _] = (Vec4::new(c[kx], c[ky], 1.0, 1.0) / Vec4::splat(c[kz])).to_array();
        PreparedRay { origin: ray.origin, direction: d, kx, ky, kz, sx, sy, sz }
    }

    /// A prepared ray from parts computed elsewhere: the batch's sixteen-lane set-up computes
    /// the permutation and shear of [`PreparedRay::new`] for sixteen rays at once, with the same
    /// operations, and must pass what `new` would compute for `origin` and `direction`. (That
    /// set-up is x86-64 only.)
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    pub(crate) fn from_parts(origin: Vec3, direction: Vec3, [kx, ky, kz]: [usize; 3], [sx, sy, sz]: [f32; 3]) -> Self {
        debug_assert_eq!([kx, ky, kz], axis_permutation(direction));
        PreparedRay { origin, direction, kx, ky, kz, sx, sy, sz }
    }

    /// The ray's origin.
    #[inline(always)]
    pub fn origin(&self) -> Vec3 {
        self.origin
    }

    /// The axis permutation `(kx, ky, kz)`: `kz` is the direction's dominant axis.
    #[inline]
    pub fn permutation(&self) -> [usize; 3] {
        [self.kx, self.ky, self.kz]
    }

    /// The shear constants `(sx, sy, sz)` of the test.
    #[inline]
    pub fn shear(&self) -> [f32; 3] {
        [self.sx, self.sy, self.sz]
    }

    /// Intersects the ray with `tri`, accepting hits with `tmin <= t <= tmax`.
    ///
    /// A zero determinant (ray in the triangle's plane) is a miss. Zero-area triangles are
    /// left out by the engines altogether (see [`Triangle::is_degenerate`]). A triangle that
    /// passes the f32 sign test with a determinant within the f32 rounding error (a sliver, or a
    /// triangle tiny for its distance from the origin) is decided again in f64, so that a
    /// reported hit lies on the triangle.
    #[inline(always)]
    pub fn intersect(&self, tri: &Triangle, tmin: f32, tmax: f32) -> Option<TriangleHit> {
        let (kx, ky, kz) = (self.kx, self.ky, self.kz);
        let a = tri.a - self.origin;
        let b = tri.b - self.origin;
        let c = tri.c - self.origin;
        let ax = a[kx] - self.sx * a[kz];
        let ay = a[ky] - self.sy * a[kz];
        let bx = b[kx] - self.sx * b[kz];
        let by = b[ky] - self.sy * b[kz];
        let cx = c[kx] - self.sx * c[kz];
        let cy = c[ky] - self.sy * c[kz];
        let mut u = cx * by - cy * bx;
        let mut v = ax * cy - ay * cx;
        let mut w = bx * ay - by * ax;
        if u == 0.0 || v == 0.0 || w == 0.0 {
            u = edge_in_f64(cx, by, cy, bx);
            v = edge_in_f64(ax, cy, ay, cx);
            w = edge_in_f64(bx, ay, by, ax);
        }
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        self.hit_at(tri, [a, b, c], [ax, ay, bx, by, cx, cy], [u, v, w], tmin, tmax)
    }

    /// [`PreparedRay::intersect`] on a triangle in lanes, with the same answer bit for bit: the
    /// same operations on the same numbers, three vertices at a time: the sheared coordinates
    /// of all vertices take two SIMD multiplies and subtractions, the three edge functions two
    /// multiplies and a subtraction on rotated lanes, where the scalar test repeats each per
    /// vertex or per edge. Scattered single rays through the kd-tree took 0.85x to 0.98x of
    /// their time with the scalar test when it came in (one thread, bunny, dragon, conference).
    ///
    /// ```
    /// use kdray::geometry::{PreparedRay, Ray, Triangle, TriangleLanes, Vec3};
    /// let tri = Triangle::new(Vec3::new(-1.0, -1.0, 5.0), Vec3::new(1.0, -1.0, 5.0), Vec3::new(0.0, 1.0, 5.0));
    /// let ray = PreparedRay::new(&Ray::new(Vec3::ZERO, Vec3::Z));
    /// let hit = ray.intersect_lanes(&TriangleLanes::new(&tri), 0.0, f32::INFINITY);
    /// assert_eq!(hit, ray.intersect(&tri, 0.0, f32::INFINITY));
    /// ```
    #[inline(always)]
    pub fn intersect_lanes(&self, tri: &TriangleLanes, tmin: f32, tmax: f32) -> Option<TriangleHit> {
        let [x, y, z] = tri.lanes();
        let rel = [x - self.origin.x, y - self.origin.y, z - self.origin.z];
        let (rel_x, rel_y, rel_z) = (rel[self.kx], rel[self.ky], rel[self.kz]);
        // Lane i: vertex i's sheared coordinates, as the scalar test's ax/bx/cx and ay/by/cy.
        let sheared_x = rel_x - self.sx * rel_z;
        let sheared_y = rel_y - self.sy * rel_z;
        // Lane i pairs the vertices after i: (b, c), (c, a), (a, b), giving u, v, w in turn.
        let (x1, y1) = (sheared_x.yzxw(), sheared_y.yzxw());
        let (x2, y2) = (sheared_x.zxyw(), sheared_y.zxyw());
        let mut edges = x2 * y1 - y2 * x1;
        if edges.cmpeq(Vec4::ZERO).bitmask() & 0b111 != 0 {
            let (x1, y1, x2, y2) = (x1.to_array(), y1.to_array(), x2.to_array(), y2.to_array());
            edges = Vec4::from_array(std::array::from_fn(|i| edge_in_f64(x2[i], y1[i], y2[i], x1[i])));
        }
        let negative = edges.cmplt(Vec4::ZERO).bitmask() & 0b111;
        let positive = edges.cmpgt(Vec4::ZERO).bitmask() & 0b111;
        if negative != 0 && positive != 0 {
            return None;
        }
        self.hit_in_lanes(tri, rel, [sheared_x, sheared_y], rel_z, edges, (tmin, tmax))
    }

    /// The scalar test's [`PreparedRay::hit_at`] computed from the lanes: the same operations
    /// in the same order (the maxima over the vertices and the sheared coordinates, the
    /// distance's three products), so the same hit. Inlined: each test that passed the signs
    /// went out of line twice, through an array copy of the lanes, and those two calls took 6%
    /// of the samples of a batch of the bunny's diffuse rays in perf.
    #[inline(always)]
    fn hit_in_lanes(
        &self,
        tri: &TriangleLanes,
        rel: [Vec4; 3],
        [sx, sy]: [Vec4; 2],
        rel_z: Vec4,
        edges: Vec4,
        (tmin, tmax): (f32, f32),
    ) -> Option<TriangleHit> {
        let [u, v, w, _] = edges.to_array();
        let det = u + v + w;
        // undecided_in_f32 over lanes 0-2 (lane 3 holds no vertex).
        let vertices = rel[0].abs().max(rel[1].abs()).max(rel[2].abs());
        let s = vertices.x.max(vertices.y).max(vertices.z);
        let sheared = sx.abs().max(sy.abs());
        let p = sheared.x.max(sheared.y).max(sheared.z);
        if det_undecided(det, s, p) {
            return self.undecided_lanes(tri, tmin, tmax);
        }
        let [ua, vb, wc, _] = (edges * (rel_z * self.sz)).to_array();
        hit_from_products(det, [ua, vb, wc], [v, w], tmin, tmax)
    }

    /// A triangle of the lane test that [`undecided_in_f32`] flags, decided in f64.
    #[cold]
    #[inline(never)]
    fn undecided_lanes(&self, tri: &TriangleLanes, tmin: f32, tmax: f32) -> Option<TriangleHit> {
        intersect_in_f64(self.origin, self.direction, self.permutation(), &tri.triangle(), tmin, tmax)
    }

    /// The rest of [`PreparedRay::intersect`] once the origin is inside the triangle's
    /// projection (or on its edge): the distance, the range check and the barycentrics. Out of
    /// line: few tests get this far, and the loops that inline the test stay small (the
    /// traversal's leaves use the lane test, whose `hit_in_lanes` computes the same inline).
    #[inline(never)]
    fn hit_at(
        &self,
        tri: &Triangle,
        rel: [Vec3; 3],
        sheared: [f32; 6],
        [u, v, w]: [f32; 3],
        tmin: f32,
        tmax: f32,
    ) -> Option<TriangleHit> {
        let det = u + v + w;
        if undecided_in_f32(det, rel, sheared) {
            return intersect_in_f64(self.origin, self.direction, self.permutation(), tri, tmin, tmax);
        }
        let kz = self.kz;
        let (az, bz, cz) = (self.sz * rel[0][kz], self.sz * rel[1][kz], self.sz * rel[2][kz]);
        hit_from_products(det, [u * az, v * bz, w * cz], [v, w], tmin, tmax)
    }
}

/// The end of the watertight test, shared by the scalar and lane tests: the distance from the
/// edge functions' products with the scaled vertex depths (`u * az`, `v * bz`, `w * cz`), the
/// range check and the barycentrics of `b` and `c` (`v` and `w` over `det`).
#[inline(always)]
fn hit_from_products(det: f32, [ua, vb, wc]: [f32; 3], [v, w]: [f32; 2], tmin: f32, tmax: f32) -> Option<TriangleHit> {
    let t = (ua + vb + wc) / det;
    // Written so that a NaN t fails the test; a t that overflowed is no hit either.
    if !(t >= tmin && t <= tmax && t.abs() < f32::INFINITY) {
        return None;
    }
    let inv = 1.0 / det;
    Some(TriangleHit { t, u: v * inv, v: w * inv })
}

/// An edge function `p * q - r * s` of the watertight test recomputed in f64, for one that came
/// out exactly zero in f32 (the ray meets the edge or its extension within rounding). Every
/// test (scalar, lanes, packets) calls this one, so they answer alike on edges.
#[inline]
pub(crate) fn edge_in_f64(p: f32, q: f32, r: f32, s: f32) -> f32 {
    ((p as f64) * (q as f64) - (r as f64) * (s as f64)) as f32
}

/// Bound on the rounding error of the f32 determinant, as a multiple of `EPSILON * S * P`
/// (`S` the largest vertex coordinate relative to the origin, `P` the largest sheared 2-D
/// coordinate): each sheared coordinate is off by at most ~5 `EPSILON * S`, each edge function
/// by ~28 `EPSILON * S * P`, their sum by ~110. Rounded up for margin.
pub(crate) const DET_ERROR: f32 = 128.0 * f32::EPSILON;

/// True when the f32 test's determinant `det` may be wrong in sign or hugely off in size: it
/// is no larger than the rounding error its edge functions can carry. This happens for slivers
/// thinner than the f32 spacing at their distance from the origin; the distance computed from
/// such a determinant can land far from the triangle, where no tree cell holding the
/// triangle sees it. `rel` are the vertices relative to the origin, `sheared` their 2-D
/// coordinates. The packet test computes it in its lanes (`undecided_lanes` in
/// `kdtree/packet.rs`, checked against this function in a property test).
///
/// The price: watertightness rests on both triangles of an edge computing its edge function
/// the same way. Two triangles decided in f64 still do; between a sliver decided in f64 and a
/// neighbour decided in f32, a ray within rounding distance of their shared edge could in
/// principle be refused by both. That is confined to triangles the f32 test cannot resolve at
/// all, where it would otherwise report a hit at a meaningless distance.
#[inline(always)]
pub(crate) fn undecided_in_f32(det: f32, rel: [Vec3; 3], sheared: [f32; 6]) -> bool {
    let s = rel[0].abs().max(rel[1].abs()).max(rel[2].abs()).max_element();
    let p = sheared.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    det_undecided(det, s, p)
}

/// [`undecided_in_f32`] from the largest vertex coordinate `s` and the largest sheared
/// coordinate `p` (the lane test computes them in its lanes).
#[inline(always)]
fn det_undecided(det: f32, s: f32, p: f32) -> bool {
    det.abs() <= DET_ERROR * s * p || det.is_nan()
}

/// The watertight test redone in f64 from the f32 inputs (origin, direction and vertices, the
/// axis permutation of the f32 test), for a triangle [`undecided_in_f32`] flags: rare, and then
/// exact enough that a hit is a point of the triangle. Shared by the single-ray and the packet
/// tests, so both answer bit for bit alike.
#[cold]
#[inline(never)]
pub(crate) fn intersect_in_f64(
    origin: Vec3,
    direction: Vec3,
    [kx, ky, kz]: [usize; 3],
    tri: &Triangle,
    tmin: f32,
    tmax: f32,
) -> Option<TriangleHit> {
    let d = direction.as_dvec3();
    let (sx, sy, sz) = (d[kx] / d[kz], d[ky] / d[kz], 1.0 / d[kz]);
    let rel = |p: Vec3| p.as_dvec3() - origin.as_dvec3();
    let (a, b, c) = (rel(tri.a), rel(tri.b), rel(tri.c));
    let sheared = |p: glam::DVec3| (p[kx] - sx * p[kz], p[ky] - sy * p[kz]);
    let ((ax, ay), (bx, by), (cx, cy)) = (sheared(a), sheared(b), sheared(c));
    let u = cx * by - cy * bx;
    let v = ax * cy - ay * cx;
    let w = bx * ay - by * ax;
    if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
        return None;
    }
    let det = u + v + w;
    if det == 0.0 {
        return None;
    }
    let t = ((u * a[kz] + v * b[kz] + w * c[kz]) * sz / det) as f32;
    if !(t >= tmin && t <= tmax && t.abs() < f32::INFINITY) {
        return None;
    }
    Some(TriangleHit { t, u: (v / det) as f32, v: (w / det) as f32 })
}

/// Seeded coordinates for the tests that compare triangle tests bit for bit: uniform in
/// [-2, 2), snapped to a grid of quarters half the time, so that rays meet vertices and edges
/// exactly and edge functions come out zero.
#[cfg(test)]
pub(crate) fn test_coordinates(mut seed: u64) -> impl FnMut() -> f32 {
    move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let x = ((seed >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0;
        if seed & 1 == 0 { (x * 4.0).round() / 4.0 } else { x }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tri() -> Triangle {
        Triangle::new(Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 0.0, 1.0), Vec3::new(0.0, 1.0, 1.0))
    }

    #[test]
    fn clipped_boxes_hold_the_triangle_inside_the_cell_and_halves_agree() {
        let mut seed = 99u64;
        // Uniform in [-2, 2).
        let mut next = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0
        };
        for _ in 0..2000 {
            let [a, b, c, p, q] = [(); 5].map(|()| Vec3::new(next(), next(), next()));
            let t = Triangle::new(a, b, c);
            let cell = Aabb::new(p.min(q), p.max(q));
            let (axis, f) = ((next() + 2.0) as usize % 3, (next() + 2.0) / 4.0);
            let position = cell.min[axis] + (cell.max[axis] - cell.min[axis]) * f;
            let (left, right) = cell.split(axis, position);
            let halves = t.clipped_bounds_in_halves(&left, &right, axis);
            assert_eq!(halves, [t.clipped_bounds(&left), t.clipped_bounds(&right)]);
            // Every sampled point of the triangle inside a cell lies in that cell's box.
            for (half, b) in [(left, halves[0]), (right, halves[1]), (cell, t.clipped_bounds(&cell))] {
                for i in 0..=8 {
                    for j in 0..=8 - i {
                        let (u, v) = (i as f32 / 8.0, j as f32 / 8.0);
                        let x = t.a + (t.b - t.a) * u + (t.c - t.a) * v;
                        if half.contains_point(x) {
                            let b = b.expect("a point of the triangle is in the cell");
                            assert!(b.contains_point(x), "{x} of {t:?} outside {b:?}, cell {half:?}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_axis_permutation_is_the_dominant_axis_with_the_winding_kept() {
        let reference = |d: Vec3| {
            let m = d.abs();
            let kz = if m.x >= m.y && m.x >= m.z {
                0
            } else if m.y >= m.z {
                1
            } else {
                2
            };
            let (kx, ky) = ((kz + 1) % 3, (kz + 2) % 3);
            if d[kz] < 0.0 { [ky, kx, kz] } else { [kx, ky, kz] }
        };
        // Every sign, ties between components, zeros of both signs, NaN.
        let values = [-2.0, -1.0, -0.0, 0.0, 1.0, 2.0, f32::NAN];
        for &x in &values {
            for &y in &values {
                for &z in &values {
                    let d = Vec3::new(x, y, z);
                    assert_eq!(axis_permutation(d), reference(d), "{d}");
                }
            }
        }
    }

    #[test]
    fn the_lane_test_answers_as_the_scalar_test_bit_for_bit() {
        let mut next = test_coordinates(7);
        let bits = |h: Option<TriangleHit>| h.map(|h| [h.t.to_bits(), h.u.to_bits(), h.v.to_bits()]);
        let mut hits = 0;
        for i in 0..200_000 {
            let [a, b, mut c, o, d] = [(); 5].map(|()| Vec3::new(next(), next(), next()));
            // Slivers, which the f64 path decides, in one case in eight.
            if i % 8 == 7 {
                c = a + (b - a) * 0.37 + Vec3::splat(1e-7);
            }
            let tri = Triangle::new(a, b, c);
            // Random directions (axis-parallel ones among them, with zero components), and
            // directions aimed at the middle of an edge or inside the triangle.
            let d = match i % 3 {
                0 if d.x > 1.0 => Vec3::new(0.0, d.y, 0.0),
                0 => d,
                1 => (a + b) * 0.5 - o,
                _ => (a + b + c) / 3.0 - o,
            };
            if d == Vec3::ZERO {
                continue;
            }
            let ray = PreparedRay::new(&Ray::new(o, d));
            // Finite ranges too, some of them ending near the hit.
            let (tmin, tmax) = if i % 4 == 3 { (0.25, 0.5 + next().abs()) } else { (0.0, f32::INFINITY) };
            let scalar = ray.intersect(&tri, tmin, tmax);
            assert_eq!(bits(ray.intersect_lanes(&TriangleLanes::new(&tri), tmin, tmax)), bits(scalar));
            hits += scalar.is_some() as u32;
        }
        assert!(hits > 10_000, "only {hits} hits: the test would say little");
    }

    #[test]
    fn hits_from_both_sides_with_unnormalized_direction() {
        let front = PreparedRay::new(&Ray::new(Vec3::new(0.25, 0.25, 0.0), Vec3::new(0.0, 0.0, 4.0)));
        let h = front.intersect(&tri(), 0.0, f32::INFINITY).unwrap();
        assert_eq!(h.t, 0.25);
        assert!((h.u - 0.25).abs() < 1e-6 && (h.v - 0.25).abs() < 1e-6);
        let back = PreparedRay::new(&Ray::new(Vec3::new(0.25, 0.25, 3.0), Vec3::new(0.0, 0.0, -1.0)));
        assert_eq!(back.intersect(&tri(), 0.0, f32::INFINITY).unwrap().t, 2.0);
    }

    #[test]
    fn respects_the_accepted_range() {
        let r = PreparedRay::new(&Ray::new(Vec3::new(0.25, 0.25, 0.0), Vec3::Z));
        assert!(r.intersect(&tri(), 0.0, 0.5).is_none());
        assert!(r.intersect(&tri(), 1.5, 9.0).is_none());
        assert!(r.intersect(&tri(), 1.0, 1.0).is_some());
    }

    #[test]
    fn shared_edge_does_not_leak() {
        // Two triangles sharing the diagonal of the unit square; rays along the diagonal.
        let t1 = Triangle::new(Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 0.0, 1.0), Vec3::new(1.0, 1.0, 1.0));
        let t2 = Triangle::new(Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 1.0, 1.0), Vec3::new(0.0, 1.0, 1.0));
        for i in 1..100 {
            let s = i as f32 / 100.0;
            let r = PreparedRay::new(&Ray::new(Vec3::new(s, s, 0.0), Vec3::new(0.001, -0.002, 1.0)));
            let hits = [&t1, &t2].iter().filter(|t| r.intersect(t, 0.0, f32::INFINITY).is_some()).count();
            assert!(hits >= 1, "ray {i} slipped through the shared edge");
        }
    }

    #[test]
    fn zero_area_triangles_are_recognized() {
        let flat = Triangle::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), Vec3::new(2.0, 2.0, 2.0));
        assert!(flat.is_degenerate());
        let point = Triangle::new(Vec3::ONE, Vec3::ONE, Vec3::ONE);
        assert!(point.is_degenerate());
        assert!(!tri().is_degenerate());
    }

    #[test]
    fn sliver_hits_are_points_of_the_sliver() {
        // A sliver 5e-8 high and 3 long (its third corner within an f32 step of the middle of
        // its long edge), and a ray that passes it at t = 1 just outside. The f32 edge functions
        // carry more error than their sum, so the f32 test took it for a hit at t = 0.85, far
        // from the sliver (found by the oracle property test).
        let sliver = Triangle::new(
            Vec3::new(-1.1808087, 1.5, -2.0),
            Vec3::new(1.5, 1.3244221, -0.6390441),
            Vec3::new(0.15959561, 1.4122111, -1.319522),
        );
        assert!(!sliver.is_degenerate());
        let ray = Ray::new(Vec3::new(-1.0, 0.0, 0.13484639), Vec3::new(2.0411308, 1.3544755, -1.0068429));
        assert_eq!(PreparedRay::new(&ray).intersect(&sliver, 0.0, f32::INFINITY), None);
        // A sliver 2^-22 high that the ray does cross, half-way up: hit, at the right distance.
        let h = 2.0f32.powi(-22);
        let thin = Triangle::new(Vec3::ZERO, Vec3::X, Vec3::new(0.5, h, 0.0));
        let ray = Ray::new(Vec3::new(0.5, h / 2.0, 1.0), Vec3::NEG_Z);
        let hit = PreparedRay::new(&ray).intersect(&thin, 0.0, f32::INFINITY).unwrap();
        assert_eq!(hit.t, 1.0);
        assert!((hit.u - 0.25).abs() < 1e-6 && (hit.v - 0.5).abs() < 1e-6, "{hit:?}");
    }

    #[test]
    fn ray_in_the_triangle_plane_misses() {
        let r = PreparedRay::new(&Ray::new(Vec3::new(-1.0, 0.25, 1.0), Vec3::X));
        assert!(r.intersect(&tri(), 0.0, f32::INFINITY).is_none());
    }
}
