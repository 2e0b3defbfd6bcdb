//! Helpers shared by the integration tests.
#![allow(dead_code)]

use kdray::kdtree::{BuildConfig, KdTree};
use kdray::mesh::Mesh;
use std::path::PathBuf;

/// Path of a mesh in `../shared/models`, failing clearly when the folder is absent.
pub fn shared_model(name: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/models").join(name);
    assert!(p.exists(), "{} is missing: these ignored tests need ../shared/models", p.display());
    p
}

/// Path of a mesh bundled in `assets/`.
pub fn asset(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets").join(name)
}

/// Checks every structural invariant of a tree; returns the first violation.
pub fn check_structure(tree: &KdTree, mesh: &Mesh, config: &BuildConfig) -> Result<(), String> {
    let nodes = tree.nodes();
    let bounds = tree.bounds();
    if bounds.len() != nodes.len() {
        return Err(format!("{} bounds for {} nodes", bounds.len(), nodes.len()));
    }
    let levels = config.levels_for(mesh.triangle_count());
    let mut result = Ok(());
    // Triangle count below each node, computed bottom-up from the leaves.
    let mut below = vec![0usize; nodes.len()];
    for i in (0..nodes.len()).rev() {
        let n = &nodes[i];
        if n.is_leaf() {
            below[i] = n.count() as usize;
        } else {
            let r = n.right_child() as usize;
            if r <= i + 1 || r >= nodes.len() {
                return Err(format!("node {i}: right child {r} out of order"));
            }
            below[i] = below[i + 1] + below[r];
        }
    }
    // Empty leaves that are right children come after every other node (the traversal knows
    // them for empty from their index).
    let mut empty_right = vec![false; nodes.len()];
    for n in nodes.iter().filter(|n| !n.is_leaf()) {
        let r = n.right_child() as usize;
        empty_right[r] = nodes[r].is_leaf() && nodes[r].count() == 0;
    }
    if let Some(first) = empty_right.iter().position(|&e| e)
        && let Some(j) = empty_right[first..].iter().position(|&e| !e)
    {
        return Err(format!("node {} comes after the empty right leaf {first}", first + j));
    }
    tree.walk_cells(|i, node, depth, _cell| {
        if result.is_err() {
            return;
        }
        if depth + 1 > levels {
            result = Err(format!("node {i} at depth {depth} exceeds {levels} levels"));
        }
        if node.is_leaf() {
            let range = node.triangle_range();
            if range.end > tree.indices().len() {
                result = Err(format!("leaf {i}: range {range:?} outside the index list"));
                return;
            }
            for &t in &tree.indices()[range] {
                let tb = mesh.triangle(t as usize).bounds();
                if !bounds[i].contains_box(&tb) {
                    result = Err(format!("leaf {i}: bounds do not contain triangle {t}"));
                }
            }
        } else {
            let (l, r) = (i + 1, node.right_child() as usize);
            let parent_tris = distinct(tree, i);
            // An empty-space cut-off keeps every triangle on one side (in a smaller cell).
            let cut_off = config.allow_empty_leaves && (below[l] == 0 || below[r] == 0);
            for c in [l, r] {
                if !cut_off && distinct(tree, c) >= parent_tris {
                    result = Err(format!("node {i}: child {c} is not smaller than its parent"));
                }
                if !config.allow_empty_leaves && below[c] == 0 {
                    result = Err(format!("node {i}: empty child {c} with empty leaves disallowed"));
                }
                if !bounds[i].contains_box(&bounds[c]) {
                    result = Err(format!("node {i}: bounds do not contain child {c}"));
                }
            }
        }
    });
    result
}

/// Number of distinct triangles referenced below node `i`.
fn distinct(tree: &KdTree, i: usize) -> usize {
    let mut tris = Vec::new();
    let mut stack = vec![i];
    while let Some(n) = stack.pop() {
        let node = tree.nodes()[n];
        if node.is_leaf() {
            tris.extend_from_slice(tree.leaf_triangles(n));
        } else {
            stack.push(n + 1);
            stack.push(node.right_child() as usize);
        }
    }
    tris.sort_unstable();
    tris.dedup();
    tris.len()
}
