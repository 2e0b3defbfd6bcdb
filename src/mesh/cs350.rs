//! The `.cs350_binary` format of DigiPen's CS350 course.
//!
//! Layout (all little-endian, no padding): `CS350`, `u32 vertexCount`, `u32 indexCount`, three
//! `u8` flags (positions, normals, UVs), then `vertexCount` interleaved vertices (position xyz,
//! normal xyz if flagged, uv if flagged; all f32), then `indexCount` `i32` indices. With
//! `indexCount = 0` every three consecutive vertices form a triangle.

use super::Parsed;
use crate::geometry::Vec3;

const SIGNATURE: &[u8; 5] = b"CS350";
const HEADER_LEN: usize = 16;

/// Parses a whole `.cs350_binary` file, rejecting truncated files and trailing bytes.
pub(super) fn parse(bytes: &[u8]) -> Parsed {
    if !bytes.starts_with(SIGNATURE) {
        return Err("not a .cs350_binary file (it does not start with 'CS350')".into());
    }
    let Some((header, body)) = bytes.split_first_chunk::<HEADER_LEN>() else {
        return Err(format!("truncated: the header needs {HEADER_LEN} bytes, the file has {}", bytes.len()));
    };
    let [_, _, _, _, _, v0, v1, v2, v3, i0, i1, i2, i3, positions, normals, uvs] = *header;
    let vertex_count = u32::from_le_bytes([v0, v1, v2, v3]);
    let index_count = u32::from_le_bytes([i0, i1, i2, i3]);
    let stride = stride(positions, normals, uvs)?;

    // u64 cannot overflow here: at most 2^32 * 32 + 2^32 * 4 bytes.
    let vertex_bytes = u64::from(vertex_count) * stride as u64;
    let index_bytes = u64::from(index_count) * 4;
    let expected = vertex_bytes + index_bytes;
    let actual = body.len() as u64;
    if actual < expected {
        return Err(format!(
            "truncated: {vertex_count} vertices of {stride} bytes and {index_count} indices need \
             {} bytes, the file has {}",
            expected + HEADER_LEN as u64,
            bytes.len()
        ));
    }
    if actual > expected {
        return Err(format!("{} trailing bytes after the mesh data", actual - expected));
    }
    // Both sizes now fit in usize, since together they equal body.len().
    let (vertex_data, index_data) = body.split_at(vertex_bytes as usize);

    let positions: Vec<Vec3> = vertex_data.chunks_exact(stride).map(position).collect();
    let triangles = if index_count == 0 { soup(vertex_count)? } else { indexed(index_data, vertex_count)? };
    Ok((positions, triangles))
}

/// Bytes per vertex for the header flags, each of which must be 0 or 1.
fn stride(positions: u8, normals: u8, uvs: u8) -> Result<usize, String> {
    if positions != 1 {
        return Err(format!("the positions flag is {positions}, but it must be 1"));
    }
    let flag = |value: u8, name: &str| match value {
        0 | 1 => Ok(usize::from(value)),
        _ => Err(format!("the {name} flag is {value}, but it must be 0 or 1")),
    };
    Ok(12 + 12 * flag(normals, "normals")? + 8 * flag(uvs, "UVs")?)
}

/// The position at the start of one vertex record (at least 12 bytes long).
fn position(vertex: &[u8]) -> Vec3 {
    let mut xyz = [0.0f32; 3];
    for (value, b) in xyz.iter_mut().zip(vertex.chunks_exact(4)) {
        *value = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    }
    Vec3::from_array(xyz)
}

/// Triangles of a non-indexed file: vertices (0, 1, 2), (3, 4, 5), ...
fn soup(vertex_count: u32) -> Result<Vec<[u32; 3]>, String> {
    if !vertex_count.is_multiple_of(3) {
        return Err(format!("a non-indexed mesh needs a multiple of 3 vertices, but it has {vertex_count}"));
    }
    Ok((0..vertex_count / 3).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect())
}

/// Triangles from `i32` index triples, each checked against the vertex count.
fn indexed(data: &[u8], vertex_count: u32) -> Result<Vec<[u32; 3]>, String> {
    if !data.len().is_multiple_of(12) {
        return Err(format!("the index count {} is not a multiple of 3", data.len() / 4));
    }
    let index = |k: usize, b: &[u8]| {
        let value = i32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        u32::try_from(value).ok().filter(|&v| v < vertex_count).ok_or_else(|| {
            format!("index {k} (triangle {}) is {value}, out of range for {vertex_count} vertices", k / 3)
        })
    };
    let flat = data.chunks_exact(4).enumerate().map(|(k, b)| index(k, b)).collect::<Result<Vec<u32>, String>>()?;
    Ok(flat.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect())
}
