//! Wavefront OBJ: vertex positions (`v`) and faces (`f`); everything else is skipped.
//!
//! The reader works on bytes rather than `str`, so names and comments in other encodings do
//! not stop it; only the numbers have to be ASCII.

use super::{Parsed, quoted};
use crate::geometry::Vec3;

/// Statements that carry no triangle geometry: normals, UVs, grouping, materials, points,
/// lines, and the free-form curve and surface statements of the OBJ specification.
#[rustfmt::skip]
const SKIPPED: &[&[u8]] = &[
    b"vn", b"vt", b"vp", b"o", b"g", b"s", b"mg", b"usemtl", b"mtllib", b"p", b"l",
    b"cstype", b"deg", b"bmat", b"step", b"curv", b"curv2", b"surf", b"parm", b"trim", b"hole",
    b"scrv", b"sp", b"end", b"con", b"bevel", b"c_interp", b"d_interp", b"lod", b"maplib",
    b"usemap", b"shadow_obj", b"trace_obj", b"ctech", b"stech", b"call", b"csh",
];

/// Parses OBJ text into positions and fan-triangulated faces, in file order.
pub(super) fn parse(bytes: &[u8]) -> Parsed {
    let mut reader = Reader::default();
    for_each_line(bytes, |number, line| reader.statement(number, line).map_err(|e| format!("line {number}: {e}")))?;
    reader.finish()
}

/// Calls `f` with each logical line and its 1-based number: comments (`#` to the end of the
/// line) removed, and lines ending in `\` joined to the next one.
fn for_each_line(bytes: &[u8], mut f: impl FnMut(usize, &[u8]) -> Result<(), String>) -> Result<(), String> {
    let mut joined = Vec::new();
    let mut joined_from = 0;
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let number = i + 1;
        let line = raw.split(|&b| b == b'#').next().unwrap_or_default().trim_ascii_end();
        if let Some(body) = line.strip_suffix(b"\\") {
            if joined.is_empty() {
                joined_from = number;
            }
            joined.extend_from_slice(body);
            joined.push(b' ');
        } else if joined.is_empty() {
            f(number, line)?;
        } else {
            joined.extend_from_slice(line);
            f(joined_from, &joined)?;
            joined.clear();
        }
    }
    if joined.is_empty() { Ok(()) } else { f(joined_from, &joined) }
}

/// The state of a parse: what has been read so far.
#[derive(Default)]
struct Reader {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    /// The largest positive index of each face that referred past the vertices read so far, with
    /// its line. Files normally define vertices first, so this stays empty; when it does not,
    /// those faces can only be checked once the final vertex count is known.
    forward: Vec<(usize, u64)>,
    /// Line number of the statement being read (for `forward`).
    line: usize,
    /// The current face's vertex indices, kept to reuse the allocation.
    corners: Vec<u32>,
}

impl Reader {
    fn statement(&mut self, number: usize, line: &[u8]) -> Result<(), String> {
        self.line = number;
        let mut words = line.split(u8::is_ascii_whitespace).filter(|w| !w.is_empty());
        let Some(keyword) = words.next() else {
            return Ok(());
        };
        match keyword {
            b"v" => self.vertex(words),
            b"f" => self.face(words),
            k if SKIPPED.contains(&k) => Ok(()),
            k => Err(format!("unknown statement {}", quoted(k))),
        }
    }

    /// `v x y z [w]`; extra numbers after `w` (vertex colours, a common extension) are allowed.
    fn vertex<'a>(&mut self, words: impl Iterator<Item = &'a [u8]>) -> Result<(), String> {
        let mut xyz = [0.0f32; 3];
        let mut found = 0;
        for word in words {
            let value = std::str::from_utf8(word)
                .ok()
                .and_then(|s| s.parse::<f32>().ok())
                .ok_or_else(|| format!("malformed number {}", quoted(word)))?;
            if let Some(slot) = xyz.get_mut(found) {
                if !value.is_finite() {
                    return Err(format!("coordinate {} is not a finite 32-bit float", quoted(word)));
                }
                *slot = value;
            }
            found += 1;
        }
        if found < 3 {
            return Err(format!("a vertex needs 3 coordinates, found {found}"));
        }
        // Indices are u32, so one more vertex could never be referenced.
        if self.positions.len() > u32::MAX as usize {
            return Err("too many vertices".into());
        }
        self.positions.push(Vec3::from_array(xyz));
        Ok(())
    }

    /// `f a b c ...`, each corner `v`, `v/t`, `v/t/n` or `v//n`, fan-triangulated from `a`.
    fn face<'a>(&mut self, words: impl Iterator<Item = &'a [u8]>) -> Result<(), String> {
        self.corners.clear();
        let mut furthest = 0;
        for word in words {
            let (index, given) = self.corner(word)?;
            furthest = furthest.max(given);
            self.corners.push(index);
        }
        let n = self.corners.len();
        if n < 3 {
            return Err(format!("a face needs at least 3 vertices, found {n}"));
        }
        if furthest > self.positions.len() as u64 {
            self.forward.push((self.line, furthest));
        }
        let c = &self.corners;
        self.triangles.extend(c.windows(2).skip(1).map(|w| [c[0], w[0], w[1]]));
        Ok(())
    }

    /// A face corner as a 0-based vertex index, with the positive index as written (0 for a
    /// negative one, which is checked here because it counts back from the vertices read so far).
    fn corner(&self, word: &[u8]) -> Result<(u32, u64), String> {
        let malformed = || format!("malformed face vertex {}", quoted(word));
        let mut parts = word.split(|&b| b == b'/');
        let vertex = parts.next().and_then(integer).ok_or_else(malformed)?;
        // The texture and normal parts are ignored but must be well-formed.
        for (k, part) in parts.enumerate() {
            if k >= 2 || !part.is_empty() && integer(part).is_none() {
                return Err(malformed());
            }
        }
        let count = self.positions.len() as u64;
        match vertex {
            0 => Err("face index 0 is invalid (OBJ indices start at 1)".into()),
            v if v > 0 => {
                let v = v as u64;
                let index = u32::try_from(v - 1).map_err(|_| format!("face index {v} out of range (too large)"))?;
                Ok((index, v))
            }
            v => {
                let back = v.unsigned_abs();
                if back > count {
                    return Err(format!("face index {v} out of range (only {count} vertices so far)"));
                }
                // count <= u32::MAX + 1 (see `vertex`), so this fits.
                Ok(((count - back) as u32, 0))
            }
        }
    }

    fn finish(self) -> Parsed {
        let count = self.positions.len() as u64;
        if let Some((line, index)) = self.forward.iter().find(|&&(_, index)| index > count) {
            return Err(format!("line {line}: face index {index} out of range (the file has {count} vertices)"));
        }
        Ok((self.positions, self.triangles))
    }
}

/// A decimal integer such as `12` or `-3`.
fn integer(word: &[u8]) -> Option<i64> {
    std::str::from_utf8(word).ok()?.parse().ok()
}
