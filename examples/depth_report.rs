//! Prints the leaf-depth histogram of a mesh's tree and the path to its deepest leaf.
//! Usage: cargo run --release --example depth_report -- MESH [MAX_DEPTH]
use kdray::kdtree::{BuildConfig, KdTree};
use kdray::mesh::Mesh;
use kdray::tools::dot::references_below;

fn main() {
    let mut args = std::env::args().skip(1);
    let path = args.next().expect("usage: depth_report MESH [MAX_DEPTH]");
    let max_depth = args.next().map(|s| s.parse().unwrap());
    let mesh = Mesh::load(&path).unwrap();
    let tree = KdTree::build(&mesh, &BuildConfig { max_depth, ..BuildConfig::default() });
    let below = references_below(&tree);
    let mut hist = vec![0usize; 65];
    let mut parent = vec![usize::MAX; tree.nodes().len()];
    let mut deepest = (0, 0);
    tree.walk_cells(|i, node, depth, _| {
        if node.is_leaf() {
            hist[depth as usize] += 1;
            deepest = deepest.max((depth, i));
        } else {
            parent[i + 1] = i;
            parent[node.right_child() as usize] = i;
        }
    });
    for (d, n) in hist.iter().enumerate().filter(|(_, n)| **n > 0) {
        println!("depth {d:2}: {n} leaves");
    }
    let mut path = vec![deepest.1];
    while parent[*path.last().unwrap()] != usize::MAX {
        path.push(parent[*path.last().unwrap()]);
    }
    for &i in path.iter().rev() {
        let n = tree.nodes()[i];
        let b = tree.bounds()[i].extent();
        if n.is_leaf() {
            println!("leaf {i}: {:?} bounds {b:?}", tree.leaf_triangles(i));
        } else {
            println!("node {i}: axis {} at {} refs {} bounds {b:?}", n.axis(), n.split(), below[i]);
        }
    }
}
