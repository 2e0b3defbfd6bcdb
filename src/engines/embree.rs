//! Embree 3 (the system's `libembree3`, Debian's libembree-dev 3.13.5) through a small
//! hand-written FFI: one scene with one triangle geometry, `RTC_BUILD_QUALITY_HIGH`,
//! `rtcIntersect1` for closest hits and `rtcOccluded1` for any hits.
//!
//! Struct layouts and enum values are those of `/usr/include/embree3/*.h` for 3.13.5 with
//! `RTC_MAX_INSTANCE_LEVEL_COUNT == 1` and `RTC_MIN_WIDTH == 0` (see `rtcore_config.h`); the
//! size assertions below pin them.
//!
//! Embree has its own triangle test (not kdray's watertight one), so at shared edges it may
//! report the neighbouring triangle, and `t` may differ in the last bits; the benchmark
//! compares with a tolerance and reports what remains. Zero-area triangles are passed in (so
//! that Embree's `primID` is the mesh index); Embree can never report a hit on them.

use super::Engine;
use crate::geometry::{Hit, Ray, Triangle, Vec3};
use crate::mesh::Mesh;
use crate::query::Intersector;
use anyhow::{Result, bail};
use std::ffi::{CString, c_uint, c_void};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicIsize, Ordering};
use std::time::Instant;

/// The raw C interface: only what this engine calls.
#[allow(non_camel_case_types, missing_docs)]
mod ffi {
    use std::ffi::{c_char, c_uint, c_void};

    pub type RTCDevice = *mut c_void;
    pub type RTCScene = *mut c_void;
    pub type RTCGeometry = *mut c_void;

    pub const RTC_GEOMETRY_TYPE_TRIANGLE: c_uint = 0;
    pub const RTC_BUFFER_TYPE_INDEX: c_uint = 0;
    pub const RTC_BUFFER_TYPE_VERTEX: c_uint = 1;
    pub const RTC_FORMAT_UINT3: c_uint = 0x5003;
    pub const RTC_FORMAT_FLOAT3: c_uint = 0x9003;
    pub const RTC_BUILD_QUALITY_HIGH: c_uint = 2;
    pub const RTC_SCENE_FLAG_NONE: c_uint = 0;
    pub const RTC_SCENE_FLAG_ROBUST: c_uint = 1 << 2;
    pub const RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT: c_uint = 0;
    pub const RTC_INVALID_GEOMETRY_ID: c_uint = c_uint::MAX;
    pub const RTC_ERROR_NONE: c_uint = 0;

    /// `struct RTCRay` (16-byte aligned).
    #[repr(C, align(16))]
    #[derive(Clone, Copy)]
    pub struct RTCRay {
        pub org_x: f32,
        pub org_y: f32,
        pub org_z: f32,
        pub tnear: f32,
        pub dir_x: f32,
        pub dir_y: f32,
        pub dir_z: f32,
        pub time: f32,
        pub tfar: f32,
        pub mask: c_uint,
        pub id: c_uint,
        pub flags: c_uint,
    }

    /// `struct RTCHit` (16-byte aligned; one instance level).
    #[repr(C, align(16))]
    #[derive(Clone, Copy)]
    pub struct RTCHit {
        pub ng_x: f32,
        pub ng_y: f32,
        pub ng_z: f32,
        pub u: f32,
        pub v: f32,
        pub prim_id: c_uint,
        pub geom_id: c_uint,
        pub inst_id: [c_uint; 1],
    }

    /// `struct RTCRayHit`.
    #[repr(C)]
    #[derive(Clone, Copy)]
    pub struct RTCRayHit {
        pub ray: RTCRay,
        pub hit: RTCHit,
    }

    /// `struct RTCIntersectContext` with one instance level and no min-width field.
    #[repr(C)]
    pub struct RTCIntersectContext {
        pub flags: c_uint,
        pub filter: *const c_void,
        pub inst_id: [c_uint; 1],
    }

    const _: () = assert!(std::mem::size_of::<RTCRay>() == 48 && std::mem::align_of::<RTCRay>() == 16);
    const _: () = assert!(std::mem::size_of::<RTCHit>() == 32 && std::mem::align_of::<RTCHit>() == 16);
    const _: () = assert!(std::mem::size_of::<RTCRayHit>() == 80);
    const _: () = assert!(std::mem::size_of::<RTCIntersectContext>() == 24);

    pub type RTCMemoryMonitorFunction = extern "C" fn(user: *mut c_void, bytes: isize, post: bool) -> bool;

    // The library is linked by build.rs when the `embree` feature is on.
    unsafe extern "C" {
        pub fn rtcNewDevice(config: *const c_char) -> RTCDevice;
        pub fn rtcReleaseDevice(device: RTCDevice);
        pub fn rtcGetDeviceError(device: RTCDevice) -> c_uint;
        pub fn rtcSetDeviceMemoryMonitorFunction(
            device: RTCDevice,
            f: Option<RTCMemoryMonitorFunction>,
            user: *mut c_void,
        );
        pub fn rtcNewScene(device: RTCDevice) -> RTCScene;
        pub fn rtcReleaseScene(scene: RTCScene);
        pub fn rtcSetSceneFlags(scene: RTCScene, flags: c_uint);
        pub fn rtcSetSceneBuildQuality(scene: RTCScene, quality: c_uint);
        pub fn rtcAttachGeometry(scene: RTCScene, geometry: RTCGeometry) -> c_uint;
        pub fn rtcCommitScene(scene: RTCScene);
        pub fn rtcNewGeometry(device: RTCDevice, kind: c_uint) -> RTCGeometry;
        pub fn rtcReleaseGeometry(geometry: RTCGeometry);
        pub fn rtcCommitGeometry(geometry: RTCGeometry);
        pub fn rtcSetGeometryBuildQuality(geometry: RTCGeometry, quality: c_uint);
        pub fn rtcSetNewGeometryBuffer(
            geometry: RTCGeometry,
            kind: c_uint,
            slot: c_uint,
            format: c_uint,
            byte_stride: usize,
            count: usize,
        ) -> *mut c_void;
        pub fn rtcIntersect1(scene: RTCScene, context: *mut RTCIntersectContext, rayhit: *mut RTCRayHit);
        pub fn rtcOccluded1(scene: RTCScene, context: *mut RTCIntersectContext, ray: *mut RTCRay);
    }
}

/// Bytes Embree reports through its memory monitor: now and at most.
#[derive(Debug, Default)]
struct MemoryCounter {
    current: AtomicIsize,
    peak: AtomicIsize,
}

extern "C" fn monitor(user: *mut c_void, bytes: isize, _post: bool) -> bool {
    // SAFETY: `user` is the `MemoryCounter` boxed in `Device`, which outlives the device.
    let counter = unsafe { &*(user as *const MemoryCounter) };
    let now = counter.current.fetch_add(bytes, Ordering::Relaxed) + bytes;
    counter.peak.fetch_max(now, Ordering::Relaxed);
    true // never refuse an allocation
}

/// An Embree device plus the memory counter its monitor writes to.
struct Device {
    raw: NonNull<c_void>,
    memory: Box<MemoryCounter>,
}

impl Device {
    /// A device with `threads` build threads (0: Embree's default, all cores).
    fn new(threads: usize) -> Result<Device> {
        let mut config = if threads > 0 { format!("threads={threads}") } else { String::new() };
        // Extra settings for the device, such as `isa=avx2` to time Embree's AVX2 kernels on
        // a processor with AVX-512 (next to `KDRAY_ISA=avx2`).
        if let Some(extra) = std::env::var("KDRAY_EMBREE_CONFIG").ok().filter(|e| !e.is_empty()) {
            config = if config.is_empty() { extra } else { format!("{config},{extra}") };
        }
        let config = CString::new(config)?;
        // SAFETY: `config` is a valid C string for the duration of the call.
        let Some(raw) = NonNull::new(unsafe { ffi::rtcNewDevice(config.as_ptr()) }) else {
            bail!("rtcNewDevice failed (is libembree3 usable on this CPU?)");
        };
        let memory = Box::<MemoryCounter>::default();
        let user = &*memory as *const MemoryCounter as *mut c_void;
        // SAFETY: the device is valid; `user` stays valid as long as the device (same struct).
        unsafe { ffi::rtcSetDeviceMemoryMonitorFunction(raw.as_ptr(), Some(monitor), user) };
        Ok(Device { raw, memory })
    }

    fn check(&self, what: &str) -> Result<()> {
        // SAFETY: the device is valid.
        let code = unsafe { ffi::rtcGetDeviceError(self.raw.as_ptr()) };
        if code != ffi::RTC_ERROR_NONE {
            bail!("Embree error {code} in {what}");
        }
        Ok(())
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        // SAFETY: the device is valid and released once; scenes hold their own reference.
        unsafe { ffi::rtcReleaseDevice(self.raw.as_ptr()) };
    }
}

/// A committed Embree scene over one mesh.
pub struct EmbreeEngine {
    scene: NonNull<c_void>,
    triangles: Vec<Triangle>,
    /// Peak bytes Embree reported while committing the scene (its own allocator, which the
    /// counting Rust allocator cannot see).
    build_peak_bytes: usize,
    /// Bytes Embree still held for the scene after the commit (the BVH), ditto.
    structure_bytes: usize,
    /// Kept alive for the scene (and its memory monitor's counter); declared last so that it
    /// is dropped after the scene.
    _device: Device,
}

// SAFETY: Embree scenes are immutable after commit and its query functions may be called
// from any number of threads at once (Embree API documentation, "rtcIntersect1").
unsafe impl Sync for EmbreeEngine {}
// SAFETY: the handles are reference-counted objects not tied to the creating thread.
unsafe impl Send for EmbreeEngine {}

impl EmbreeEngine {
    /// Builds the scene, returning it with the seconds `rtcCommitScene` took; `threads` as in
    /// [`build`]. `robust` sets `RTC_SCENE_FLAG_ROBUST`, which makes Embree avoid optimizations
    /// that cost accuracy (rays through shared edges and vertices then rarely slip through).
    pub fn new(mesh: &Mesh, threads: usize, robust: bool) -> Result<(EmbreeEngine, f64)> {
        let device = Device::new(threads)?;
        // The first commit in a process also starts Embree's worker threads; pay for that on
        // a one-triangle scene so that the timed commit measures the build alone.
        let tiny = Mesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2]]).expect("valid mesh");
        let warm_up = Committed::new(&device, &tiny, robust)?;
        // SAFETY: the warm-up scene is valid and released once.
        unsafe { ffi::rtcReleaseScene(warm_up.scene.as_ptr()) };
        let c = Committed::new(&device, mesh, robust)?;
        let engine = EmbreeEngine {
            scene: c.scene,
            triangles: mesh.triangles().collect(),
            build_peak_bytes: c.peak_bytes,
            structure_bytes: c.structure_bytes,
            _device: device,
        };
        Ok((engine, c.seconds))
    }

    /// Peak bytes Embree reported (through `rtcSetDeviceMemoryMonitorFunction`) while it
    /// committed the scene, above what it held before.
    pub fn build_peak_bytes(&self) -> usize {
        self.build_peak_bytes
    }

    /// Bytes Embree reported as still allocated for the scene after the commit, above what it
    /// held before (the BVH and its build's leftovers; the vertex and index copies were
    /// allocated before and do not count).
    pub fn structure_bytes(&self) -> usize {
        self.structure_bytes
    }

    fn context() -> ffi::RTCIntersectContext {
        // What the header's inline rtcInitIntersectContext does.
        ffi::RTCIntersectContext {
            flags: ffi::RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT,
            filter: std::ptr::null(),
            inst_id: [ffi::RTC_INVALID_GEOMETRY_ID],
        }
    }
}

/// A committed scene and what its commit cost.
struct Committed {
    scene: NonNull<c_void>,
    seconds: f64,
    peak_bytes: usize,
    structure_bytes: usize,
}

impl Committed {
    /// Builds a scene over `mesh` on `device`, timing `rtcCommitScene` and reading its memory
    /// from the device's monitor. The caller owns (and releases) the scene.
    fn new(device: &Device, mesh: &Mesh, robust: bool) -> Result<Committed> {
        let dev = device.raw.as_ptr();
        // SAFETY: every handle is checked before use; buffers are sized by Embree for the
        // counts we give and filled within those bounds.
        unsafe {
            let geometry = ffi::rtcNewGeometry(dev, ffi::RTC_GEOMETRY_TYPE_TRIANGLE);
            if geometry.is_null() {
                device.check("rtcNewGeometry")?;
                bail!("rtcNewGeometry returned null");
            }
            fill_buffers(geometry, mesh);
            ffi::rtcSetGeometryBuildQuality(geometry, ffi::RTC_BUILD_QUALITY_HIGH);
            ffi::rtcCommitGeometry(geometry);
            let Some(scene) = NonNull::new(ffi::rtcNewScene(dev)) else {
                ffi::rtcReleaseGeometry(geometry);
                bail!("rtcNewScene failed");
            };
            let flags = if robust { ffi::RTC_SCENE_FLAG_ROBUST } else { ffi::RTC_SCENE_FLAG_NONE };
            ffi::rtcSetSceneFlags(scene.as_ptr(), flags);
            ffi::rtcSetSceneBuildQuality(scene.as_ptr(), ffi::RTC_BUILD_QUALITY_HIGH);
            ffi::rtcAttachGeometry(scene.as_ptr(), geometry);
            // The scene keeps its own reference to the geometry.
            ffi::rtcReleaseGeometry(geometry);
            let memory = &device.memory;
            let before = memory.current.load(Ordering::Relaxed);
            memory.peak.store(before, Ordering::Relaxed);
            let start = Instant::now();
            ffi::rtcCommitScene(scene.as_ptr());
            let seconds = start.elapsed().as_secs_f64();
            let above = |v: isize| (v - before).max(0) as usize;
            let committed = Committed {
                scene,
                seconds,
                peak_bytes: above(memory.peak.load(Ordering::Relaxed)),
                structure_bytes: above(memory.current.load(Ordering::Relaxed)),
            };
            if let Err(e) = device.check("rtcCommitScene") {
                ffi::rtcReleaseScene(scene.as_ptr());
                return Err(e);
            }
            Ok(committed)
        }
    }
}

/// Copies the mesh into Embree-owned vertex and index buffers. Embree allocates them with
/// the alignment and tail padding its SIMD loads need (a shared buffer would need us to pad
/// the last vertex to 16 readable bytes).
///
/// # Safety
/// `geometry` must be a valid triangle geometry.
unsafe fn fill_buffers(geometry: ffi::RTCGeometry, mesh: &Mesh) {
    let positions = mesh.positions();
    let indices = mesh.indices();
    // SAFETY: Embree returns buffers of `count * stride` bytes for the counts given.
    unsafe {
        let v = ffi::rtcSetNewGeometryBuffer(
            geometry,
            ffi::RTC_BUFFER_TYPE_VERTEX,
            0,
            ffi::RTC_FORMAT_FLOAT3,
            12,
            positions.len(),
        ) as *mut f32;
        for (i, p) in positions.iter().enumerate() {
            v.add(3 * i).copy_from_nonoverlapping(p.to_array().as_ptr(), 3);
        }
        let ix = ffi::rtcSetNewGeometryBuffer(
            geometry,
            ffi::RTC_BUFFER_TYPE_INDEX,
            0,
            ffi::RTC_FORMAT_UINT3,
            12,
            indices.len(),
        ) as *mut u32;
        for (i, t) in indices.iter().enumerate() {
            ix.add(3 * i).copy_from_nonoverlapping(t.as_ptr(), 3);
        }
    }
}

impl Drop for EmbreeEngine {
    fn drop(&mut self) {
        // SAFETY: the scene is valid and released once, before its device.
        unsafe { ffi::rtcReleaseScene(self.scene.as_ptr()) };
    }
}

fn embree_ray(ray: &Ray) -> ffi::RTCRay {
    ffi::RTCRay {
        org_x: ray.origin.x,
        org_y: ray.origin.y,
        org_z: ray.origin.z,
        tnear: ray.tmin,
        dir_x: ray.direction.x,
        dir_y: ray.direction.y,
        dir_z: ray.direction.z,
        time: 0.0,
        tfar: ray.tmax,
        mask: c_uint::MAX,
        id: 0,
        flags: 0,
    }
}

impl Intersector for EmbreeEngine {
    fn closest_hit(&self, ray: &Ray) -> Option<Hit> {
        if !ray.is_valid() {
            return None;
        }
        let mut context = EmbreeEngine::context();
        let mut rh = ffi::RTCRayHit {
            ray: embree_ray(ray),
            hit: ffi::RTCHit {
                ng_x: 0.0,
                ng_y: 0.0,
                ng_z: 0.0,
                u: 0.0,
                v: 0.0,
                prim_id: ffi::RTC_INVALID_GEOMETRY_ID,
                geom_id: ffi::RTC_INVALID_GEOMETRY_ID,
                inst_id: [ffi::RTC_INVALID_GEOMETRY_ID],
            },
        };
        // SAFETY: the scene is committed; both structs are valid and properly aligned.
        unsafe { ffi::rtcIntersect1(self.scene.as_ptr(), &mut context, &mut rh) };
        (rh.hit.geom_id != ffi::RTC_INVALID_GEOMETRY_ID).then_some(Hit {
            triangle: rh.hit.prim_id,
            t: rh.ray.tfar,
            u: rh.hit.u,
            v: rh.hit.v,
        })
    }

    fn any_hit(&self, ray: &Ray) -> bool {
        if !ray.is_valid() {
            return false;
        }
        let mut context = EmbreeEngine::context();
        let mut r = embree_ray(ray);
        // SAFETY: as in closest_hit.
        unsafe { ffi::rtcOccluded1(self.scene.as_ptr(), &mut context, &mut r) };
        // Embree marks an occluded ray by setting tfar to -inf.
        r.tfar == f32::NEG_INFINITY
    }

    fn triangle(&self, index: u32) -> Option<Triangle> {
        self.triangles.get(index as usize).copied()
    }
}

/// Builds the Embree engine with Embree's default scene flags, `threads` build threads (its
/// own TBB pool; queries run on the caller's rayon threads).
pub fn build(mesh: &Mesh, threads: usize) -> Result<Engine> {
    let (engine, build_seconds) = EmbreeEngine::new(mesh, threads, false)?;
    Ok(Engine { name: "embree", build_seconds, intersector: Box::new(engine) })
}

/// [`build`] with `RTC_SCENE_FLAG_ROBUST`.
pub fn build_robust(mesh: &Mesh, threads: usize) -> Result<Engine> {
    let (engine, build_seconds) = EmbreeEngine::new(mesh, threads, true)?;
    Ok(Engine { name: "embree-robust", build_seconds, intersector: Box::new(engine) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engines::testing::{check_against_brute, test_mesh};

    // Embree's triangle test is not kdray's: on rays aimed exactly at vertices and edge
    // midpoints it may pick the neighbour, miss at a boundary edge, or (without the robust
    // flag) slip through a crack to a triangle behind. Rays from the generators must agree.

    #[test]
    fn agrees_with_brute_force() {
        let mesh = test_mesh();
        let bad = check_against_brute(build(&mesh, 1).unwrap().intersector.as_ref(), &mesh, 150);
        eprintln!("embree: {bad} of 1500 rays aimed at vertices and edges disagree with brute force");
    }

    #[test]
    fn robust_agrees_with_brute_force() {
        let mesh = test_mesh();
        let bad = check_against_brute(build_robust(&mesh, 1).unwrap().intersector.as_ref(), &mesh, 40);
        eprintln!("embree-robust: {bad} of 1500 rays aimed at vertices and edges disagree with brute force");
    }

    #[test]
    fn reports_build_memory() {
        let (engine, seconds) = EmbreeEngine::new(&test_mesh(), 1, false).unwrap();
        assert!(seconds >= 0.0);
        assert!(engine.build_peak_bytes() > 0, "the memory monitor should see the BVH being allocated");
        assert!(engine.structure_bytes() > 0 && engine.structure_bytes() <= engine.build_peak_bytes());
    }
}
