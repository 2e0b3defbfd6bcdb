//! Pictures of trees in Graphviz `dot` form.
//!
//! One graph node `NODE<i>` per tree node `i` and one edge per parent/child pair. Internal
//! nodes read `SplitPosition: <axis> at <split>` and the number of triangle references below
//! them; leaves read `<k> triangles`. Internal nodes are coloured by split axis (x red, y green,
//! z blue), leaves are boxes, empty leaves are dashed grey.

use crate::geometry::axis_name;
use crate::kdtree::KdTree;
use std::fmt::Write as _;

const AXIS_COLOURS: [&str; 3] = ["#f4a6a6", "#a6e3a6", "#a6c8f4"];

/// The tree as a Graphviz `digraph kdtree`. With `max_depth = Some(d)` only nodes up to depth
/// `d` are drawn (root depth 0) and each cut-off subtree becomes one dotted marker node.
///
/// ```
/// use kdray::geometry::{Triangle, Vec3};
/// use kdray::kdtree::{BuildConfig, KdTree};
/// use kdray::mesh::Mesh;
/// use kdray::tools::dot::to_dot;
/// let mesh = Mesh::from_triangles(&[Triangle::new(Vec3::ZERO, Vec3::X, Vec3::Y)]).unwrap();
/// let dot = to_dot(&KdTree::build(&mesh, &BuildConfig::default()), None);
/// assert!(dot.starts_with("digraph kdtree {"));
/// assert!(dot.contains("NODE0 [label=\"1 triangles\""));
/// ```
pub fn to_dot(tree: &KdTree, max_depth: Option<u32>) -> String {
    let nodes = tree.nodes();
    let below = references_below(tree);
    let mut out = String::new();
    out.push_str("digraph kdtree {\n");
    out.push_str("  node [fontname=\"Helvetica\", fontsize=10, style=filled];\n");
    out.push_str("  edge [arrowsize=0.6];\n");
    let mut stack = vec![(0usize, 0u32)];
    while let Some((i, depth)) = stack.pop() {
        let node = &nodes[i];
        if node.is_leaf() {
            let k = node.count();
            let style = if k == 0 {
                "shape=box, style=\"filled,dashed\", fillcolor=\"#eeeeee\", fontcolor=\"#888888\""
            } else {
                "shape=box, fillcolor=\"#fff2b3\""
            };
            let _ = writeln!(out, "  NODE{i} [label=\"{k} triangles\", {style}];");
            continue;
        }
        let _ = writeln!(
            out,
            "  NODE{i} [label=\"SplitPosition: {} at {}\\n{} subtriangles\", shape=ellipse, fillcolor=\"{}\"];",
            axis_name(node.axis()),
            node.split(),
            below[i],
            AXIS_COLOURS[node.axis()]
        );
        for child in [i + 1, node.right_child() as usize] {
            if max_depth.is_some_and(|d| depth >= d) {
                let _ = writeln!(
                    out,
                    "  MORE{child} [label=\"... {} nodes, {} subtriangles\", shape=plaintext, style=dotted];\n  NODE{i} -> MORE{child} [style=dotted];",
                    subtree_size(tree, child),
                    below[child]
                );
            } else {
                let _ = writeln!(out, "  NODE{i} -> NODE{child};");
                stack.push((child, depth + 1));
            }
        }
    }
    out.push_str("}\n");
    out
}

/// For every node, the sum of the counts of the leaves below it.
pub fn references_below(tree: &KdTree) -> Vec<u64> {
    let nodes = tree.nodes();
    let mut below = vec![0u64; nodes.len()];
    // Children always come after their parent, so one backward pass suffices.
    for i in (0..nodes.len()).rev() {
        let n = &nodes[i];
        below[i] = if n.is_leaf() { n.count() as u64 } else { below[i + 1] + below[n.right_child() as usize] };
    }
    below
}

/// Number of nodes in the subtree rooted at `i`.
fn subtree_size(tree: &KdTree, i: usize) -> usize {
    let nodes = tree.nodes();
    // The subtree of node i occupies a contiguous range ending just before the right child of
    // the nearest ancestor whose left subtree contains i; walking it is simplest.
    let mut count = 0;
    let mut stack = vec![i];
    while let Some(n) = stack.pop() {
        count += 1;
        if !nodes[n].is_leaf() {
            stack.push(n + 1);
            stack.push(nodes[n].right_child() as usize);
        }
    }
    count
}

/// Runs Graphviz `dot -T<format>` on `dot_path`, writing `out`.
pub fn run_graphviz(dot_path: &std::path::Path, out: &std::path::Path, format: &str) -> anyhow::Result<()> {
    let status = std::process::Command::new("dot").arg(format!("-T{format}")).arg(dot_path).arg("-o").arg(out).status();
    match status {
        Ok(s) if s.success() => Ok(()),
        Ok(s) => anyhow::bail!("Graphviz dot failed ({s})"),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            anyhow::bail!("Graphviz is not installed (on Debian or Ubuntu: apt-get install graphviz)")
        }
        Err(e) => anyhow::bail!("cannot run Graphviz dot: {e}"),
    }
}
