//! Triangle meshes and their loaders: Wavefront OBJ, PLY and the `.cs350_binary` format.
//!
//! Triangle `i` of a [`Mesh`] is the i-th triangle in file order after fan triangulation
//! (polygon `v0 v1 v2 v3 ...` becomes `(v0, v1, v2), (v0, v2, v3), ...`). Every query reports
//! that index.
//!
//! [`Mesh::load`] picks the reader by file extension; [`Mesh::from_bytes`] and its per-format
//! shorthands parse data already in memory. Only positions and faces are read: normals, UVs,
//! colours, materials and any other data are skipped. The readers never panic on malformed
//! input; every problem becomes a [`MeshError`] whose message names the file and, where it
//! helps, the line, record or byte (vertex and record numbers in messages are 0-based, as in
//! [`Mesh::indices`]; OBJ face indices are quoted as written, 1-based).

mod cs350;
mod obj;
mod ply;

use crate::geometry::{Aabb, Triangle, Vec3};
use std::path::{Path, PathBuf};

/// What each parser returns: positions and triangles, or a message without the file name.
type Parsed = Result<(Vec<Vec3>, Vec<[u32; 3]>), String>;

/// A token from a file, quoted for an error message: lossily decoded and cut short, so that
/// binary garbage or a huge token cannot flood the message.
fn quoted(token: &[u8]) -> String {
    const LIMIT: usize = 40;
    let text = String::from_utf8_lossy(token);
    match text.char_indices().nth(LIMIT) {
        Some((cut, _)) => format!("'{}...'", &text[..cut]),
        None => format!("'{text}'"),
    }
}

/// The mesh file formats [`Mesh::load`] reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    /// Wavefront OBJ (`.obj`): positions and faces; normals, UVs, groups and materials are ignored.
    Obj,
    /// Stanford PLY (`.ply`), ASCII or binary of either byte order.
    Ply,
    /// The DigiPen CS350 course format (`.cs350_binary`).
    Cs350,
}

impl MeshFormat {
    /// The format that `path`'s extension names, compared case-insensitively.
    ///
    /// ```
    /// use kdray::mesh::MeshFormat;
    /// assert_eq!(MeshFormat::from_path("models/Bunny.PLY").unwrap(), MeshFormat::Ply);
    /// assert!(MeshFormat::from_path("notes.txt").is_err());
    /// ```
    pub fn from_path(path: impl AsRef<Path>) -> Result<MeshFormat, MeshError> {
        let path = path.as_ref();
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("obj") => Ok(MeshFormat::Obj),
            Some("ply") => Ok(MeshFormat::Ply),
            Some("cs350_binary") => Ok(MeshFormat::Cs350),
            other => {
                let shown = other.map_or(String::new(), |e| format!(".{e}"));
                Err(MeshError::invalid(
                    path,
                    format!("unknown mesh format '{shown}' (expected .obj, .ply or .cs350_binary)"),
                ))
            }
        }
    }
}

/// What went wrong while reading a mesh; its message names the file.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The file could not be read at all.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        error: std::io::Error,
    },
    /// The file was read but its contents are not a valid mesh.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, with a line number or byte offset where one helps.
        message: String,
    },
}

impl MeshError {
    /// An [`MeshError::Invalid`] for `path`.
    pub fn invalid(path: &Path, message: impl Into<String>) -> MeshError {
        MeshError::Invalid { path: path.to_path_buf(), message: message.into() }
    }
}

/// An indexed triangle mesh: vertex positions and, per triangle, three vertex indices.
///
/// Zero-area triangles and unused vertices are legal; queries never report a zero-area triangle.
///
/// ```
/// use kdray::geometry::Vec3;
/// use kdray::mesh::Mesh;
/// let mesh = Mesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2]]).unwrap();
/// assert_eq!(mesh.triangle_count(), 1);
/// assert_eq!(mesh.triangle(0).c, Vec3::Y);
/// ```
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    positions: Vec<Vec3>,
    indices: Vec<[u32; 3]>,
}

impl Mesh {
    /// Reads the mesh file at `path`, choosing the parser by its extension (see [`MeshFormat`]).
    ///
    /// The extension is checked before the file is opened, so an unsupported name fails fast.
    ///
    /// ```
    /// use kdray::mesh::Mesh;
    /// let mesh = Mesh::load("assets/cornell_box_original.ply")?;
    /// assert_eq!(mesh.triangle_count(), 36);
    /// # Ok::<(), kdray::mesh::MeshError>(())
    /// ```
    pub fn load(path: impl AsRef<Path>) -> Result<Mesh, MeshError> {
        let path = path.as_ref();
        let format = MeshFormat::from_path(path)?;
        let bytes = std::fs::read(path).map_err(|error| MeshError::Io { path: path.to_path_buf(), error })?;
        Mesh::from_bytes(format, &bytes, path)
    }

    /// Parses an in-memory mesh file of the given format; `path` is used only in error messages.
    ///
    /// ```
    /// use kdray::mesh::{Mesh, MeshFormat};
    /// let obj = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n";
    /// let mesh = Mesh::from_bytes(MeshFormat::Obj, obj, "square.obj").unwrap();
    /// assert_eq!(mesh.indices(), &[[0, 1, 2], [0, 2, 3]]);
    ///
    /// let err = Mesh::from_bytes(MeshFormat::Obj, b"f 1 2 3\n", "bad.obj").unwrap_err();
    /// let expected = "bad.obj: line 1: face index 3 out of range (the file has 0 vertices)";
    /// assert_eq!(err.to_string(), expected);
    /// ```
    pub fn from_bytes(format: MeshFormat, bytes: &[u8], path: impl AsRef<Path>) -> Result<Mesh, MeshError> {
        let parsed = match format {
            MeshFormat::Obj => obj::parse(bytes),
            MeshFormat::Ply => ply::parse(bytes),
            MeshFormat::Cs350 => cs350::parse(bytes),
        };
        parsed
            .and_then(|(positions, indices)| Mesh::new(positions, indices))
            .map_err(|message| MeshError::invalid(path.as_ref(), message))
    }

    /// Parses in-memory Wavefront OBJ text; `path` is used only in error messages.
    pub fn from_obj_bytes(bytes: &[u8], path: impl AsRef<Path>) -> Result<Mesh, MeshError> {
        Mesh::from_bytes(MeshFormat::Obj, bytes, path)
    }

    /// Parses an in-memory PLY file; `path` is used only in error messages.
    pub fn from_ply_bytes(bytes: &[u8], path: impl AsRef<Path>) -> Result<Mesh, MeshError> {
        Mesh::from_bytes(MeshFormat::Ply, bytes, path)
    }

    /// Parses an in-memory `.cs350_binary` file; `path` is used only in error messages.
    pub fn from_cs350_bytes(bytes: &[u8], path: impl AsRef<Path>) -> Result<Mesh, MeshError> {
        Mesh::from_bytes(MeshFormat::Cs350, bytes, path)
    }

    /// A mesh from positions and triangles, checking that every index is in range and every
    /// coordinate is finite.
    pub fn new(positions: Vec<Vec3>, indices: Vec<[u32; 3]>) -> Result<Mesh, String> {
        if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
            return Err(format!("vertex {i} has a NaN or infinite coordinate"));
        }
        let n = positions.len();
        for (t, tri) in indices.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&i| i as usize >= n) {
                return Err(format!("triangle {t} uses vertex index {bad}, but there are only {n} vertices"));
            }
        }
        Ok(Mesh { positions, indices })
    }

    /// A mesh made of independent triangles (three fresh vertices each).
    pub fn from_triangles(triangles: &[Triangle]) -> Result<Mesh, String> {
        let positions = triangles.iter().flat_map(|t| [t.a, t.b, t.c]).collect();
        let indices = (0..triangles.len() as u32).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
        Mesh::new(positions, indices)
    }

    /// Number of vertex records.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.indices.len()
    }

    /// Vertex positions.
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    /// Vertex indices of each triangle.
    pub fn indices(&self) -> &[[u32; 3]] {
        &self.indices
    }

    /// The corners of triangle `i`.
    pub fn triangle(&self, i: usize) -> Triangle {
        let [a, b, c] = self.indices[i];
        Triangle::new(self.positions[a as usize], self.positions[b as usize], self.positions[c as usize])
    }

    /// All triangles in order.
    pub fn triangles(&self) -> impl ExactSizeIterator<Item = Triangle> + '_ {
        (0..self.indices.len()).map(|i| self.triangle(i))
    }

    /// The box around all vertices used by triangles (unused vertices do not count).
    pub fn bounds(&self) -> Aabb {
        self.triangles().fold(Aabb::EMPTY, |b, t| b.union(&t.bounds()))
    }
}
