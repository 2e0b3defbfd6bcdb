//! The binary ray and hit files of `kdray trace`.
//!
//! Rays: 32 bytes each, little-endian f32 `ox oy oz tmin dx dy dz tmax`.
//! Hits: 8 bytes each, little-endian `u32 triangle` (`0xFFFFFFFF` for a miss) then `f32 t`
//! (`+inf` for a miss).

use crate::geometry::{Hit, Ray, Vec3};
use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::Path;

/// Bytes per ray record.
pub const RAY_BYTES: usize = 32;
/// Bytes per hit record.
pub const HIT_BYTES: usize = 8;
/// Triangle index written for a miss.
pub const MISS: u32 = u32::MAX;

/// Decodes ray records; `bytes.len()` must be a multiple of 32.
///
/// ```
/// use kdray::geometry::{Ray, Vec3};
/// use kdray::tools::raysfile::{decode_rays, encode_rays};
/// let rays = vec![Ray::new(Vec3::ONE, Vec3::Z)];
/// assert_eq!(decode_rays(&encode_rays(&rays)).unwrap(), rays);
/// ```
pub fn decode_rays(bytes: &[u8]) -> Result<Vec<Ray>> {
    if !bytes.len().is_multiple_of(RAY_BYTES) {
        bail!("size {} bytes is not a multiple of {RAY_BYTES} (one ray is 8 little-endian f32)", bytes.len());
    }
    Ok(bytes
        .chunks_exact(RAY_BYTES)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes(c[4 * i..4 * i + 4].try_into().unwrap());
            Ray { origin: Vec3::new(f(0), f(1), f(2)), tmin: f(3), direction: Vec3::new(f(4), f(5), f(6)), tmax: f(7) }
        })
        .collect())
}

/// Encodes rays as records.
pub fn encode_rays(rays: &[Ray]) -> Vec<u8> {
    let mut out = Vec::with_capacity(rays.len() * RAY_BYTES);
    for r in rays {
        for v in [r.origin.x, r.origin.y, r.origin.z, r.tmin, r.direction.x, r.direction.y, r.direction.z, r.tmax] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Reads a rays file.
pub fn read_rays(path: &Path) -> Result<Vec<Ray>> {
    let bytes = std::fs::read(path).with_context(|| format!("{}", path.display()))?;
    decode_rays(&bytes).with_context(|| format!("{}", path.display()))
}

/// Writes a rays file.
pub fn write_rays(path: &Path, rays: &[Ray]) -> Result<()> {
    write_file(path, &encode_rays(rays))
}

/// Encodes hits as records.
pub fn encode_hits(hits: &[Option<Hit>]) -> Vec<u8> {
    let mut out = Vec::with_capacity(hits.len() * HIT_BYTES);
    for h in hits {
        let (tri, t) = h.map_or((MISS, f32::INFINITY), |h| (h.triangle, h.t));
        out.extend_from_slice(&tri.to_le_bytes());
        out.extend_from_slice(&t.to_le_bytes());
    }
    out
}

/// Decodes hit records into `(triangle, t)` pairs, `None` for a miss.
pub fn decode_hits(bytes: &[u8]) -> Result<Vec<Option<(u32, f32)>>> {
    if !bytes.len().is_multiple_of(HIT_BYTES) {
        bail!("size {} bytes is not a multiple of {HIT_BYTES}", bytes.len());
    }
    Ok(bytes
        .chunks_exact(HIT_BYTES)
        .map(|c| {
            let tri = u32::from_le_bytes(c[0..4].try_into().unwrap());
            let t = f32::from_le_bytes(c[4..8].try_into().unwrap());
            (tri != MISS).then_some((tri, t))
        })
        .collect())
}

/// Writes a hits file.
pub fn write_hits(path: &Path, hits: &[Option<Hit>]) -> Result<()> {
    write_file(path, &encode_hits(hits))
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = std::fs::File::create(path).with_context(|| format!("{}: cannot create", path.display()))?;
    f.write_all(bytes).with_context(|| format!("{}: cannot write", path.display()))
}
