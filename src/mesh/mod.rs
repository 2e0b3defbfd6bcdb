//! Triangle meshes and their loaders: Wavefront OBJ, PLY and the `.cs350_binary` format.
//!
//! Triangle `i` of a [`Mesh`] is the i-th triangle in file order after fan triangulation
//! (polygon `v0 v1 v2 v3 ...` becomes `(v0, v1, v2), (v0, v2, v3), ...`). Every query reports
//! that index.

use crate::geometry::{Aabb, Triangle, Vec3};
use std::path::{Path, PathBuf};

/// What went wrong while reading a mesh; its message names the file.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The file could not be read at all.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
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
