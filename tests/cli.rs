//! The command line as scripts use it: outputs, formats, exit codes and error messages.

mod common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn kdray(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kdray")).args(args).output().expect("kdray runs")
}

fn ok(args: &[&str]) -> String {
    let out = kdray(args);
    assert!(out.status.success(), "kdray {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// Runs a command that must fail with exit status 2 and a one-line message; returns it.
fn fails(args: &[&str]) -> String {
    let out = kdray(args);
    assert_eq!(out.status.code(), Some(2), "kdray {args:?} should exit 2");
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "one-line message expected, got: {err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn temp_dir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A small closed mesh (a cube of 12 triangles) as OBJ.
fn cube(dir: &Path) -> PathBuf {
    let path = dir.join("cube.obj");
    let text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
                f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 4 7 3\nf 4 8 7\nf 1 5 8\nf 1 8 4\nf 2 3 7\nf 2 7 6\n";
    std::fs::write(&path, text).unwrap();
    path
}

fn bunny() -> String {
    common::asset("bunny.ply").to_str().unwrap().to_string()
}

#[test]
fn info_json_has_the_documented_fields() {
    let v: Value = serde_json::from_str(&ok(&["info", &bunny(), "--json"])).unwrap();
    for key in [
        "triangles",
        "vertices",
        "nodes",
        "leaves",
        "empty_leaves",
        "depth",
        "avg_leaf_depth",
        "avg_leaf_triangles",
        "max_leaf_triangles",
        "indices",
        "sah_cost",
        "node_bytes",
        "memory_bytes",
        "build_s",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    assert_eq!(v["triangles"], 69_451);
    assert_eq!(v["vertices"], 35_947);
    assert_eq!(v["node_bytes"], 8);
    assert!(v["depth"].as_u64().unwrap() < v["max_levels"].as_u64().unwrap());
}

#[test]
fn dump_matches_info_and_the_layout_rules() {
    let dir = temp_dir();
    let mesh = cube(dir.path());
    for flags in [&[][..], &["--strategy", "endpoints", "--no-empty-leaves"][..], &["--strategy", "uniform:7"][..]] {
        let mut args = vec!["dump", s(&mesh), "--json"];
        args.extend_from_slice(flags);
        let dump: Value = serde_json::from_str(&ok(&args)).unwrap();
        let mut info_args = vec!["info", s(&mesh), "--json"];
        info_args.extend_from_slice(flags);
        let info: Value = serde_json::from_str(&ok(&info_args)).unwrap();
        let nodes = dump["nodes"].as_array().unwrap();
        assert_eq!(nodes.len() as u64, info["nodes"].as_u64().unwrap());
        assert_eq!(dump["bounds"].as_array().unwrap().len(), nodes.len());
        assert_eq!(dump["indices"].as_array().unwrap().len() as u64, info["indices"].as_u64().unwrap());
        for (i, n) in nodes.iter().enumerate() {
            if n["leaf"] == false {
                assert!(n["right"].as_u64().unwrap() as usize > i + 1);
                assert!(n["axis"].as_u64().unwrap() < 3);
            } else {
                let end = n["first"].as_u64().unwrap() + n["count"].as_u64().unwrap();
                assert!(end as usize <= dump["indices"].as_array().unwrap().len());
            }
        }
    }
}

#[test]
fn trace_agrees_with_brute_force_for_every_generator() {
    let dir = temp_dir();
    let mesh = bunny();
    for kind in ["camera", "random", "diffuse"] {
        let rays = dir.path().join(format!("{kind}.rays"));
        ok(&["rays", &mesh, "--kind", kind, "--count", "3000", "--seed", "5", "-o", s(&rays)]);
        assert_eq!(std::fs::metadata(&rays).unwrap().len(), 3000 * 32);
        let tree_hits = dir.path().join("tree.hits");
        let brute_hits = dir.path().join("brute.hits");
        let summary: Value =
            serde_json::from_str(&ok(&["trace", &mesh, "--rays", s(&rays), "--out", s(&tree_hits), "--json"])).unwrap();
        assert_eq!(summary["rays"], 3000);
        ok(&["trace", &mesh, "--rays", s(&rays), "--out", s(&brute_hits), "--brute-force"]);
        let a = std::fs::read(&tree_hits).unwrap();
        assert_eq!(a.len(), 3000 * 8);
        assert!(a == std::fs::read(&brute_hits).unwrap(), "{kind}: tree and brute force disagree");
        let hits = a.chunks_exact(8).filter(|c| c[0..4] != [0xff; 4]).count();
        assert!(hits > 100, "{kind}: only {hits} hits: generator does not aim at the mesh");
        assert_eq!(summary["hits"], hits);
    }
}

#[test]
fn trace_treats_bad_rays_as_misses_and_writes_stats() {
    let dir = temp_dir();
    let mesh = cube(dir.path());
    let ray = |o: [f32; 3], tmin: f32, d: [f32; 3], tmax: f32| {
        [o[0], o[1], o[2], tmin, d[0], d[1], d[2], tmax].iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()
    };
    let mut bytes = Vec::new();
    bytes.extend(ray([0.5, 0.5, -1.0], 0.0, [0.0, 0.0, 1.0], f32::INFINITY)); // hits z = 0 at t = 1
    bytes.extend(ray([0.5, 0.5, -1.0], 0.0, [0.0, 0.0, 0.0], f32::INFINITY)); // zero direction
    bytes.extend(ray([f32::NAN, 0.5, -1.0], 0.0, [0.0, 0.0, 1.0], f32::INFINITY)); // NaN
    bytes.extend(ray([0.5, 0.5, -1.0], 2.0, [0.0, 0.0, 1.0], 1.0)); // tmin > tmax
    let rays = dir.path().join("r.rays");
    std::fs::write(&rays, &bytes).unwrap();
    let hits = dir.path().join("r.hits");
    let stats = dir.path().join("r.jsonl");
    ok(&["trace", s(&mesh), "--rays", s(&rays), "--out", s(&hits), "--stats", s(&stats), "--repeat", "3"]);
    let h = std::fs::read(&hits).unwrap();
    assert_eq!(u32::from_le_bytes(h[0..4].try_into().unwrap()), 0);
    assert_eq!(f32::from_le_bytes(h[4..8].try_into().unwrap()), 1.0);
    for r in 1..4 {
        assert_eq!(&h[8 * r..8 * r + 4], &[0xff; 4]);
        assert_eq!(f32::from_le_bytes(h[8 * r + 4..8 * r + 8].try_into().unwrap()), f32::INFINITY);
    }
    let lines: Vec<Value> =
        std::fs::read_to_string(&stats).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 4);
    assert!(lines[0]["tested_triangles"].as_u64().unwrap() >= 1);
    assert!(!lines[0]["traversed_nodes"].as_array().unwrap().is_empty());
    assert_eq!(lines[1]["tested_triangles"], 0);
}

#[test]
fn bad_input_gives_one_line_and_exit_2() {
    let dir = temp_dir();
    let mesh = cube(dir.path());
    let err = fails(&["info", "no/such/file.obj"]);
    assert!(err.contains("no/such/file.obj"), "{err}");
    let odd = dir.path().join("mesh.xyz");
    std::fs::write(&odd, "hello").unwrap();
    assert!(fails(&["info", s(&odd)]).contains("mesh.xyz"));
    let bad_obj = dir.path().join("bad.obj");
    std::fs::write(&bad_obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
    assert!(fails(&["info", s(&bad_obj)]).contains("bad.obj"));
    let short = dir.path().join("short.rays");
    std::fs::write(&short, [0u8; 33]).unwrap();
    let err = fails(&["trace", s(&mesh), "--rays", s(&short), "--out", s(&dir.path().join("h"))]);
    assert!(err.contains("short.rays") && err.contains("multiple of 32"), "{err}");
    assert!(fails(&["info", s(&mesh), "--strategy", "octree"]).contains("octree"));
    assert!(fails(&["info", s(&mesh), "--empty-bonus", "2"]).contains("empty_bonus"));
    fails(&["info", s(&mesh), "--threads", "0"]);
    fails(&["frobnicate"]);
}

#[test]
fn dot_has_one_graph_node_per_tree_node_and_one_edge_per_child() {
    let dir = temp_dir();
    let out = dir.path().join("tree.dot");
    let mesh = common::asset("spot.ply");
    ok(&["dot", s(&mesh), "-o", s(&out)]);
    let text = std::fs::read_to_string(&out).unwrap();
    let info: Value = serde_json::from_str(&ok(&["info", s(&mesh), "--json"])).unwrap();
    let nodes = info["nodes"].as_u64().unwrap() as usize;
    assert!(text.starts_with("digraph kdtree {") && text.trim_end().ends_with('}'));
    let declared = text.lines().filter(|l| l.trim_start().starts_with("NODE") && l.contains("[label=")).count();
    let edges = text.lines().filter(|l| l.contains("->")).count();
    assert_eq!(declared, nodes);
    assert_eq!(edges, nodes - 1);
    for i in 0..nodes {
        assert!(text.contains(&format!("NODE{i} [")), "NODE{i} missing");
    }
    assert!(text.contains("SplitPosition: "));
    assert!(text.contains(" subtriangles"));
}

#[test]
fn dot_depth_limit_collapses_subtrees() {
    let dir = temp_dir();
    let out = dir.path().join("top.dot");
    ok(&["dot", &bunny(), "-o", s(&out), "--depth", "3"]);
    let text = std::fs::read_to_string(&out).unwrap();
    let declared = text.lines().filter(|l| l.trim_start().starts_with("NODE") && l.contains("[label=")).count();
    assert!(declared <= 15, "{declared} nodes drawn for 3 levels");
    assert!(text.contains("MORE"), "collapsed subtrees are marked");
}

#[test]
fn svg_without_graphviz_still_writes_the_dot_file() {
    let dir = temp_dir();
    let out = dir.path().join("tree.svg");
    let mesh = cube(dir.path());
    let result = Command::new(env!("CARGO_BIN_EXE_kdray"))
        .args(["dot", s(&mesh), "-o", s(&out), "--format", "svg"])
        .env("PATH", "")
        .output()
        .unwrap();
    assert_eq!(result.status.code(), Some(2));
    let err = String::from_utf8(result.stderr).unwrap();
    assert!(err.contains("apt-get install graphviz"), "{err}");
    assert!(dir.path().join("tree.dot").exists());
}
