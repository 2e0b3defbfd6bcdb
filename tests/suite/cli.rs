//! The command line as scripts use it: outputs, formats, exit codes and error messages.

use crate::common;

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

/// A reader that stops early (`kdray dump ... --json | head -c 100`) ends kdray quietly, without the
/// panic and backtrace that Rust's default (SIGPIPE ignored, `println!` panicking) would print.
#[test]
fn a_closed_pipe_ends_kdray_quietly() {
    use std::io::Read;
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_kdray"))
        .args(["dump", &bunny(), "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("kdray runs");
    let mut start = [0u8; 100];
    child.stdout.take().expect("piped").read_exact(&mut start).expect("kdray writes");
    assert!(start.starts_with(b"{"), "dump writes JSON");
    // The dump is megabytes long, so kdray is still writing when the pipe closes here.
    let out = child.wait_with_output().expect("kdray ends");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.is_empty(), "nothing on stderr expected, got: {err}");
    assert!(!out.status.success(), "cut off before the end, so not a success");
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
        let any_hits = dir.path().join("any.hits");
        ok(&["trace", &mesh, "--rays", s(&rays), "--out", s(&any_hits), "--any-hit"]);
        let any = std::fs::read(&any_hits).unwrap();
        let missed = |c: &[u8]| c[0..4] == [0xff; 4];
        assert!(any.chunks_exact(8).zip(a.chunks_exact(8)).all(|(x, y)| missed(x) == missed(y)), "{kind}: any-hit");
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
    // The traversal stack holds 64 levels; a deeper limit is refused, not quietly lowered.
    assert!(fails(&["info", s(&mesh), "--max-depth", "65"]).contains("--max-depth"));
    assert!(ok(&["info", s(&mesh), "--max-depth", "64"]).contains("limit 64 levels"));
    let huge =
        fails(&["rays", s(&mesh), "--kind", "camera", "--count", "100000000000000", "-o", s(&dir.path().join("r"))]);
    assert!(huge.contains("--count"), "{huge}");
    assert!(fails(&["bench", s(&mesh), "--repeat", "0"]).contains("--repeat"));
    // A mesh no camera ray hits (its one triangle has no area) gives no diffuse rays; the
    // message names the mesh among those benchmarked.
    let flat = dir.path().join("flat.obj");
    std::fs::write(&flat, "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n").unwrap();
    let err = fails(&["bench", s(&mesh), s(&flat), "--kinds", "diffuse", "--count", "10"]);
    assert!(err.contains("flat.obj") && err.contains("diffuse"), "{err}");
    // Graphviz would read and write the same file.
    let own_source = dir.path().join("tree.dot");
    assert!(fails(&["dot", s(&mesh), "-o", s(&own_source), "--format", "svg"]).contains("tree.dot"));
    assert!(!own_source.exists());
    // A render is PNG; another name is refused before any work, not written as PNG.
    let jpeg = dir.path().join("render.jpg");
    assert!(fails(&["render", s(&mesh), "-o", s(&jpeg)]).contains("render.jpg"));
    assert!(!jpeg.exists());
    let png = dir.path().join("render.png");
    assert!(fails(&["render", s(&mesh), "-o", s(&png), "--up", "0,0,0"]).contains("--up"));
    fails(&["frobnicate"]);
}

fn kdray_with_isa(isa: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kdray")).env("KDRAY_ISA", isa).args(args).output().expect("kdray runs")
}

/// `KDRAY_ISA` keeps the queries on the copy of the loops it names (`baseline`, and `avx2`
/// and `avx512` where the processor has them), each of which answers exactly as the copy the
/// processor would pick; the bench says which one ran; a value that names no instruction set
/// is refused in one line.
#[test]
fn every_instruction_set_gives_the_same_hits_and_bad_names_are_refused() {
    use kdray::kdtree::Isa;
    let dir = temp_dir();
    let mesh = bunny();
    let isas: Vec<Isa> = [Isa::Baseline, Isa::Avx2, Isa::Avx512].into_iter().filter(|i| i.is_supported()).collect();
    for kind in ["camera", "diffuse", "random"] {
        let rays = dir.path().join(format!("{kind}.rays"));
        ok(&["rays", &mesh, "--kind", kind, "--count", "4000", "--seed", "9", "-o", s(&rays)]);
        let chosen = dir.path().join("chosen.hits");
        ok(&["trace", &mesh, "--rays", s(&rays), "--out", s(&chosen)]);
        for isa in &isas {
            let copy = dir.path().join(format!("{}.hits", isa.name()));
            let out = kdray_with_isa(isa.name(), &["trace", &mesh, "--rays", s(&rays), "--out", s(&copy)]);
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            let same = std::fs::read(&chosen).unwrap() == std::fs::read(&copy).unwrap();
            assert!(same, "{kind}: the {} copy disagrees with the chosen one", isa.name());
        }
    }
    let spot = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/spot.ply");
    let bench = ["bench", s(&spot), "--kinds", "random", "--count", "200", "--brute-sample", "20", "--json"];
    let out = kdray_with_isa("baseline", &bench);
    let row: Value = serde_json::from_str(String::from_utf8(out.stdout).unwrap().lines().next().unwrap()).unwrap();
    assert_eq!(row["kdray_isa"], "baseline");
    let chosen: Value = serde_json::from_str(ok(&bench).lines().next().unwrap()).unwrap();
    assert!(isas.iter().any(|isa| chosen["kdray_isa"] == isa.name()), "{chosen}");
    let out = kdray_with_isa("sse9", &["info", &mesh]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("KDRAY_ISA") && err.contains("sse9"), "{err}");
}

/// `kdray bench --repeat R` times every engine R times and still prints one row per engine,
/// with kdray agreeing with brute force.
#[test]
fn bench_prints_one_json_row_per_engine_whatever_the_repeat() {
    let spot = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/spot.ply");
    let rows = |repeat: &str| -> Vec<Value> {
        let args = ["bench", s(&spot), "--kinds", "random", "--count", "500", "--brute-sample", "50", "--json"];
        ok(&[&args[..], &["--repeat", repeat]].concat()).lines().map(|l| serde_json::from_str(l).unwrap()).collect()
    };
    let (once, thrice) = (rows("1"), rows("3"));
    assert_eq!(once.len(), thrice.len());
    for (a, b) in once.iter().zip(&thrice) {
        assert_eq!((&a["engine"], &a["disagreements"]), (&b["engine"], &b["disagreements"]));
        let sampled = a["sampled"].is_u64();
        assert_eq!(
            (a["passes"].as_u64(), b["passes"].as_u64()),
            if sampled { (Some(1), Some(1)) } else { (Some(1), Some(3)) }
        );
    }
    let brute = thrice.iter().find(|r| r["engine"].as_str().unwrap().starts_with("brute force")).unwrap();
    assert_eq!((brute["compared"].as_u64(), brute["disagreements"].as_u64()), (Some(50), Some(0)));
}

/// The statements of a dot file as the tests read it: node declarations and edges, after
/// checking that quotes and braces balance.
struct DotGraph {
    declared: Vec<String>,
    edges: Vec<(String, String)>,
}

fn parse_dot(text: &str) -> DotGraph {
    // Drop quoted strings (labels may hold anything), minding escaped quotes.
    let mut bare = String::new();
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '"' {
            loop {
                match chars.next() {
                    Some('\\') => {
                        chars.next();
                    }
                    Some('"') => break,
                    Some(_) => {}
                    None => panic!("unterminated string"),
                }
            }
            bare.push_str("\"\"");
        } else {
            bare.push(c);
        }
    }
    let mut depth = 0i32;
    for c in bare.chars() {
        match c {
            '{' | '[' => depth += 1,
            '}' | ']' => depth -= 1,
            _ => {}
        }
        assert!(depth >= 0, "a closing brace without an opening one");
    }
    assert_eq!(depth, 0, "braces do not balance");
    let body = bare.trim().strip_prefix("digraph kdtree {").expect("a digraph named kdtree").strip_suffix('}').unwrap();
    let mut graph = DotGraph { declared: Vec::new(), edges: Vec::new() };
    for statement in body.split(';').map(str::trim).filter(|st| !st.is_empty()) {
        let head = statement.split('[').next().unwrap().trim();
        if let Some((from, to)) = head.split_once("->") {
            graph.edges.push((from.trim().to_string(), to.trim().to_string()));
        } else if !["graph", "node", "edge"].contains(&head) {
            assert!(head.chars().all(|c| c.is_ascii_alphanumeric()), "odd statement {statement}");
            graph.declared.push(head.to_string());
        }
    }
    graph
}

/// Parses a dot file and checks it draws a tree: every name declared once, every edge between
/// declared names, every node but the root the target of exactly one edge.
fn check_dot_tree(text: &str) -> DotGraph {
    let graph = parse_dot(text);
    let mut names = std::collections::HashSet::new();
    for name in &graph.declared {
        assert!(names.insert(name.as_str()), "{name} declared twice");
    }
    let mut parents = std::collections::HashMap::new();
    for (from, to) in &graph.edges {
        assert!(names.contains(from.as_str()) && names.contains(to.as_str()), "edge {from} -> {to}");
        assert!(parents.insert(to.as_str(), from.as_str()).is_none(), "{to} has two parents");
    }
    assert!(names.contains("NODE0") && !parents.contains_key("NODE0"));
    assert_eq!(parents.len(), names.len() - 1, "every node but the root has a parent");
    graph
}

#[test]
fn dot_has_one_graph_node_per_tree_node_and_one_edge_per_child() {
    let dir = temp_dir();
    let mesh = common::asset("spot.ply");
    let info: Value = serde_json::from_str(&ok(&["info", s(&mesh), "--json"])).unwrap();
    let out = dir.path().join("tree.dot");
    ok(&["dot", s(&mesh), "-o", s(&out)]);
    let text = std::fs::read_to_string(&out).unwrap();
    let graph = check_dot_tree(&text);
    let nodes = info["nodes"].as_u64().unwrap() as usize;
    let mut declared = graph.declared.clone();
    declared.sort_by_key(|name| name.strip_prefix("NODE").and_then(|i| i.parse::<usize>().ok()));
    assert!(declared.iter().enumerate().all(|(i, name)| *name == format!("NODE{i}")), "NODE0 .. NODE{}", nodes - 1);
    assert_eq!(declared.len(), nodes);
    assert_eq!(graph.edges.len(), nodes - 1);
    assert!(text.contains("SplitPosition: ") && text.contains(" subtriangles\""));
    // A tree small enough to have leaves near the root.
    let cube_out = dir.path().join("cube.dot");
    ok(&["dot", s(&cube(dir.path())), "-o", s(&cube_out)]);
    let text = std::fs::read_to_string(&cube_out).unwrap();
    check_dot_tree(&text);
    assert!(text.contains(" triangles\""));
}

/// Depth of every node of a `dump --json` tree (root 0).
fn node_depths(dump: &Value) -> Vec<u32> {
    let nodes = dump["nodes"].as_array().unwrap();
    let mut depth = vec![0u32; nodes.len()];
    for (i, n) in nodes.iter().enumerate() {
        if n["leaf"] == false {
            depth[i + 1] = depth[i] + 1;
            depth[n["right"].as_u64().unwrap() as usize] = depth[i] + 1;
        }
    }
    depth
}

#[test]
fn dot_depth_limit_draws_the_top_levels_and_marks_the_rest() {
    let dir = temp_dir();
    let mesh = common::asset("spot.ply");
    let dump: Value = serde_json::from_str(&ok(&["dump", s(&mesh), "--json"])).unwrap();
    let depths = node_depths(&dump);
    for levels in [1u32, 4] {
        let out = dir.path().join("top.dot");
        ok(&["dot", s(&mesh), "-o", s(&out), "--depth", &levels.to_string()]);
        let text = std::fs::read_to_string(&out).unwrap();
        let graph = check_dot_tree(&text);
        let drawn = graph.declared.iter().filter(|n| n.starts_with("NODE")).count();
        let markers = graph.declared.iter().filter(|n| n.starts_with("MORE")).count();
        assert_eq!(drawn, depths.iter().filter(|&&d| d < levels).count(), "{levels} levels");
        assert_eq!(markers, depths.iter().filter(|&&d| d == levels).count(), "{levels} levels");
        assert!(markers > 0 && text.contains("more nodes"), "collapsed subtrees are marked");
    }
    fails(&["dot", s(&mesh), "-o", s(&dir.path().join("x.dot")), "--depth", "0"]);
}

/// Whether Graphviz `dot` runs here.
fn graphviz_installed() -> bool {
    Command::new("dot").arg("-V").output().is_ok_and(|o| o.status.success())
}

#[test]
fn svg_and_png_through_graphviz() {
    if !graphviz_installed() {
        eprintln!("note: Graphviz is not installed; skipping the svg and png checks (apt-get install graphviz)");
        return;
    }
    let dir = temp_dir();
    let mesh = common::asset("spot.ply");
    let svg = dir.path().join("tree.svg");
    ok(&["dot", s(&mesh), "-o", s(&svg), "--format", "svg", "--depth", "4"]);
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("<svg") && text.trim_end().ends_with("</svg>"), "not an SVG");
    assert!(text.contains("SplitPosition: "));
    check_dot_tree(&std::fs::read_to_string(dir.path().join("tree.dot")).unwrap());
    // Without --format, the extension picks it.
    let png = dir.path().join("tree.png");
    ok(&["dot", s(&mesh), "-o", s(&png), "--depth", "4"]);
    let decoder = png::Decoder::new(std::fs::File::open(&png).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let frame = reader.next_frame(&mut buf).expect("a PNG that decodes");
    assert!(frame.width > 100 && frame.height > 50, "{}x{}", frame.width, frame.height);
}

#[test]
fn svg_and_png_without_graphviz_still_write_the_dot_file() {
    let dir = temp_dir();
    let mesh = cube(dir.path());
    for (format, flags) in [("svg", &["--format", "svg"][..]), ("png", &["--format", "png"][..]), ("svg", &[][..])] {
        let out = dir.path().join(format!("tree-{format}{}.{format}", flags.len()));
        let result = Command::new(env!("CARGO_BIN_EXE_kdray"))
            .args(["dot", s(&mesh), "-o", s(&out)])
            .args(flags)
            .env("PATH", "")
            .output()
            .unwrap();
        assert_eq!(result.status.code(), Some(2));
        let err = String::from_utf8(result.stderr).unwrap();
        assert_eq!(err.trim_end().lines().count(), 1, "one-line message expected, got: {err}");
        let dot_file = out.with_extension("dot");
        assert!(err.contains("apt-get install graphviz") && err.contains(s(&dot_file)), "{err}");
        assert!(!out.exists());
        check_dot_tree(&std::fs::read_to_string(&dot_file).unwrap());
    }
}

#[test]
fn demo_writes_a_render_a_heatmap_and_a_tree_even_without_graphviz() {
    let dir = temp_dir();
    let out = dir.path().join("demo");
    let result =
        Command::new(env!("CARGO_BIN_EXE_kdray")).args(["demo", "--out", s(&out)]).env("PATH", "").output().unwrap();
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(result.status.success(), "demo failed: {}", String::from_utf8_lossy(&result.stderr));
    assert!(stdout.contains("apt-get install graphviz"), "says how to get the svg: {stdout}");
    for name in ["bunny.png", "bunny-heatmap-nodes.png"] {
        let decoder = png::Decoder::new(std::fs::File::open(out.join(name)).unwrap());
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let frame = reader.next_frame(&mut buf).unwrap();
        assert_eq!((frame.width, frame.height), (800, 600), "{name}");
    }
    let graph = check_dot_tree(&std::fs::read_to_string(out.join("bunny-tree.dot")).unwrap());
    assert!(graph.declared.iter().any(|n| n.starts_with("MORE")), "the top levels only");
    assert!(!out.join("bunny-tree.svg").exists());
}
