//! Pictures of trees in Graphviz `dot` form.
//!
//! One graph node `NODE<i>` per tree node `i` and one edge per parent/child pair, written in
//! depth-first order with the left (lower) child first. Internal nodes read
//! `SplitPosition: <axis> at <split>` and the number of triangle references below them; leaves
//! read `<k> triangles`. Internal nodes are ellipses coloured by split axis (x red, y green,
//! z blue), leaves are yellow boxes, empty leaves are dashed grey boxes, and subtrees cut off by
//! a level limit are dotted grey notes (`MORE<i>`, named after the subtree's root `i`).

use crate::geometry::axis_name;
use crate::kdtree::KdTree;
use std::fmt::Write as _;

/// Fill colours of internal nodes by split axis (x, y, z).
pub const AXIS_COLOURS: [&str; 3] = ["#f4a6a6", "#a6e3a6", "#a6c8f4"];
const LEAF_COLOUR: &str = "#fff2b3";
const EMPTY_COLOUR: &str = "#f2f2f2";

/// The tree as a Graphviz `digraph kdtree`. With `max_levels = Some(d)` only the top `d` levels
/// are drawn (`Some(1)`: the root alone; `Some(0)` counts as `Some(1)`) and each subtree below
/// them becomes one dotted marker node that tells how many nodes and triangle references it
/// holds.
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
pub fn to_dot(tree: &KdTree, max_levels: Option<u32>) -> String {
    let nodes = tree.nodes();
    let below = references_below(tree);
    let levels = max_levels.map(|d| d.max(1));
    let mut out = String::new();
    out.push_str("digraph kdtree {\n");
    let _ = writeln!(out, "  graph [{}];", graph_attributes(tree, levels));
    out.push_str("  node [fontname=\"Helvetica\", fontsize=10, style=filled, penwidth=0.8];\n");
    out.push_str("  edge [arrowsize=0.5, color=\"#555555\"];\n");
    // Depth-first, left child first, so that the file reads top-down like the tree.
    let mut stack = vec![(0usize, 0u32)];
    while let Some((i, depth)) = stack.pop() {
        let node = &nodes[i];
        if node.is_leaf() {
            let k = node.count();
            let style = if k == 0 {
                format!("shape=box, style=\"filled,dashed\", fillcolor=\"{EMPTY_COLOUR}\", fontcolor=\"#777777\"")
            } else {
                format!("shape=box, fillcolor=\"{LEAF_COLOUR}\"")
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
        let children = [i + 1, node.right_child() as usize];
        // Children one level below the last drawn one become markers.
        let cut = levels.is_some_and(|d| depth + 1 >= d);
        for child in children {
            if cut {
                let label = if nodes[child].is_leaf() {
                    format!("a leaf\\n{} triangles", below[child])
                } else {
                    format!("{} more nodes\\n{} subtriangles", subtree_size(tree, child), below[child])
                };
                let _ = writeln!(
                    out,
                    "  MORE{child} [label=\"{label}\", shape=note, style=\"filled,dotted\", fillcolor=\"#fafafa\", \
                     fontcolor=\"#666666\", fontsize=8];\n  NODE{i} -> MORE{child} [style=dotted];"
                );
            } else {
                let _ = writeln!(out, "  NODE{i} -> NODE{child};");
            }
        }
        if !cut {
            stack.push((children[1], depth + 1));
            stack.push((children[0], depth + 1));
        }
    }
    out.push_str("}\n");
    out
}

/// The graph's layout and its caption (a key to the colours).
fn graph_attributes(tree: &KdTree, levels: Option<u32>) -> String {
    let n = tree.nodes().len();
    let shown = match levels {
        Some(d) => format!("top {d} level{}", if d == 1 { "" } else { "s" }),
        None => "all levels".to_string(),
    };
    format!(
        "ordering=out, nodesep=0.12, ranksep=0.3, fontname=\"Helvetica\", fontsize=11, labelloc=t, \
         label=\"kd-tree: {n} nodes ({shown}); split along x: red, y: green, z: blue; \
         leaves: yellow boxes, empty leaves: dashed\""
    )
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
