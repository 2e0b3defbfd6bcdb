//! Renders: PNG files of the requested size, identical images from the tree and brute force.

use crate::common;

use std::process::Command;

fn render(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_kdray")).arg("render").args(args).output().unwrap();
    assert!(out.status.success(), "render {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    // stderr is a pipe here, not a terminal: no spinner, no progress bar, nothing at all.
    assert!(out.stderr.is_empty(), "render {args:?} wrote to stderr: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

fn decode(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn tree_and_brute_force_renders_are_identical() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = common::asset("spot.ply");
    let mesh = mesh.to_str().unwrap();
    for shade in ["normal", "diffuse", "ao:4"] {
        let a = dir.path().join(format!("tree-{shade}.png"));
        let b = dir.path().join(format!("brute-{shade}.png"));
        let size = ["--width", "72", "--height", "40", "--shade", shade];
        render(&[&[mesh, "-o", a.to_str().unwrap()][..], &size].concat());
        render(&[&[mesh, "-o", b.to_str().unwrap(), "--brute-force"][..], &size].concat());
        let (w, h, pixels) = decode(&a);
        assert_eq!((w, h), (72, 40));
        assert!(pixels == decode(&b).2, "{shade}: images differ");
        assert!(pixels.chunks(3).any(|p| p != [30, 30, 38]), "{shade}: nothing visible");
    }
}

#[test]
fn heatmaps_have_the_requested_size_and_print_their_scale() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = common::asset("bunny.ply");
    for kind in ["nodes", "triangles"] {
        let out = dir.path().join(format!("{kind}.png"));
        let text = render(&[
            mesh.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--width",
            "50",
            "--height",
            "30",
            "--heatmap",
            kind,
        ]);
        // "... black = 0 ... pale yellow >= P (99th percentile of the non-zero pixels; max M)"
        let number_after = |key: &str| -> u64 {
            let rest = &text[text.find(key).unwrap_or_else(|| panic!("no '{key}' in {text}")) + key.len()..];
            rest.split(|c: char| !c.is_ascii_digit()).next().unwrap().parse().unwrap()
        };
        assert!(text.contains("black = 0 ... "), "{text}");
        let (top, max) = (number_after("pale yellow >= "), number_after("max "));
        assert!(1 <= top && top <= max, "{text}");
        let (w, h, _) = decode(&out);
        assert_eq!((w, h), (50, 30));
        // Large enough for a legend with labels.
        let big = dir.path().join(format!("{kind}-big.png"));
        render(&[mesh.to_str().unwrap(), "-o", big.to_str().unwrap(), "--heatmap", kind]);
        let (w, h, _) = decode(&big);
        assert_eq!((w, h), (640, 480));
    }
}

#[test]
fn camera_options_are_checked() {
    let mesh = common::asset("spot.ply");
    let out = Command::new(env!("CARGO_BIN_EXE_kdray"))
        .args(["render", mesh.to_str().unwrap(), "-o", "/nonexistent-dir/x.png", "--eye", "1,2"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected three"));
}
