//! The benchmark functions on a small bundled mesh with few rays: every row is there, kdray
//! agrees with brute force, and the output serializes. Timings are never asserted on.

use kdray::engines;
use kdray::kdtree::{BuildConfig, KdTree, Strategy};
use kdray::mesh::Mesh;
use kdray::tools::bench::{self, BenchOptions, BuildOptions, Query};
use kdray::tools::memory::CountingAllocator;
use kdray::tools::rays::{RayKind, generate};
use kdray::tools::raysfile::write_rays;
use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};

// Installed here so that the build benchmark can measure peak memory, as in the binary.
#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator::new();

/// The tests of this file run one at a time: a measurement counts every thread's allocations
/// and frees, so another test freeing memory meanwhile would lower the measured peak (seen
/// once under load: the peak came out below the size of the finished tree).
fn one_at_a_time() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn spot() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/spot.ply")
}

fn small_bench() -> BenchOptions {
    BenchOptions { meshes: vec![spot()], count: 3000, brute_sample: 300, threads: 2, ..BenchOptions::default() }
}

#[test]
fn bench_runs_every_engine_on_every_kind_and_kdray_matches_brute_force() {
    let _serial = one_at_a_time();
    let options = small_bench();
    let mut batches = 0;
    let rows = bench::run_bench(&options, |rows| {
        batches += 1;
        assert!(bench::format_bench_table(rows).lines().count() > rows.len());
    })
    .unwrap();
    let per_kind = 4 + 2 * engines::COMPETITORS.len();
    assert_eq!(batches, 3);
    assert_eq!(rows.len(), 3 * per_kind);
    for kind in ["camera", "diffuse", "random"] {
        let of_kind: Vec<_> = rows.iter().filter(|r| r.kind == kind).collect();
        assert_eq!(of_kind.len(), per_kind, "{kind}");
        let kdray = of_kind.iter().find(|r| r.engine == "kdray").unwrap();
        assert_eq!((kdray.kdray_ratio, kdray.rays, kdray.threads), (1.0, 3000, 2));
        let single = of_kind.iter().find(|r| r.engine == "kdray single-ray").unwrap();
        assert_eq!((single.compared, single.disagreements, single.single_ray_ratio), (3000, 0, Some(1.0)));
        let any = of_kind.iter().find(|r| r.engine == "kdray any-hit").unwrap();
        assert_eq!((any.query, any.compared, any.disagreements), (Query::AnyHit, 3000, 0));
        let brute = of_kind.iter().find(|r| r.engine.starts_with("brute force (sampled 300")).unwrap();
        assert_eq!((brute.sampled, brute.compared, brute.disagreements), (Some(300), 300, 0), "{kind}: {brute:?}");
        // Every engine is timed `repeat` times (3 by default); brute force once.
        assert!(of_kind.iter().all(|r| r.passes == if r.sampled.is_some() { 1 } else { 3 }), "{kind}");
        for r in &of_kind {
            assert!(r.mrays_per_s > 0.0 && r.kdray_ratio > 0.0, "{r:?}");
            assert!(serde_json::to_string(r).unwrap().contains("\"mrays_per_s\""));
        }
    }
}

#[test]
fn bench_reads_rays_from_a_file() {
    let _serial = one_at_a_time();
    let mesh = Mesh::load(spot()).unwrap();
    let tree = KdTree::build(&mesh, &BuildConfig::default());
    let rays = generate(RayKind::Random, &tree, &mesh.bounds(), 500, 3).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("random.rays");
    write_rays(&file, &rays).unwrap();
    let options = BenchOptions { rays_file: Some(file), ..small_bench() };
    let rows = bench::run_bench(&options, |_| {}).unwrap();
    assert!(rows.iter().all(|r| r.kind == "file:random.rays" && r.rays == 500));
    assert!(rows.iter().filter(|r| r.engine.starts_with("kdray") || r.sampled.is_some()).all(|r| r.disagreements == 0));
}

#[test]
fn build_bench_reports_every_strategy_with_peak_memory() {
    let _serial = one_at_a_time();
    let options = BuildOptions { meshes: vec![spot()], threads: 1, repeat: 2, ..BuildOptions::default() };
    let mut seen = 0;
    let rows = bench::run_build_bench(&options, Some(&ALLOCATOR), |_| seen += 1).unwrap();
    let kdray: Vec<_> = rows.iter().filter(|r| r.engine == "kdray").collect();
    assert_eq!(kdray.iter().map(|r| r.strategy.as_str()).collect::<Vec<_>>(), ["sah", "endpoints", "uniform:100"]);
    assert_eq!(seen, rows.len());
    for r in &kdray {
        let tree = r.tree.as_ref().unwrap();
        assert_eq!(r.triangles, 5856);
        assert!(tree.nodes > 1 && tree.leaves > 1 && tree.depth > 0 && tree.indices_per_triangle >= 1.0, "{r:?}");
        // The tree's own arrays alone are allocated during the build.
        let bytes = r.bytes_per_triangle.unwrap() * r.triangles as f64;
        assert!(r.peak_build_bytes.unwrap() as f64 >= bytes, "{r:?}");
    }
    assert_eq!(rows.len(), 3 + cfg!(feature = "embree") as usize);
    assert!(bench::format_build_table(&rows).lines().count() == rows.len() + 1);
}

#[test]
fn build_bench_without_an_allocator_has_no_peak() {
    let _serial = one_at_a_time();
    let options = BuildOptions { meshes: vec![spot()], strategies: vec![Strategy::Sah], ..BuildOptions::default() };
    let rows = bench::run_build_bench(&options, None, |_| {}).unwrap();
    assert_eq!(rows[0].peak_build_bytes, None);
    assert!(bench::format_build_table(&rows).lines().nth(1).unwrap().ends_with("n/a"));
}

fn kdray(args: &[&str]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_kdray")).args(args).output().unwrap();
    assert!(out.status.success(), "kdray {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn cli_bench_prints_one_json_line_per_engine() {
    let _serial = one_at_a_time();
    let spot = spot();
    let out = kdray(&["bench", spot.to_str().unwrap(), "--kinds", "camera,random", "--count", "400", "--json"]);
    let rows: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 2 * (4 + 2 * engines::COMPETITORS.len()));
    assert!(rows.iter().all(|r| r["mesh"] == "spot.ply" && r["rays"] == 400));
    let table = kdray(&["bench", spot.to_str().unwrap(), "--kinds", "diffuse", "--count", "300", "--threads", "1"]);
    assert!(table.starts_with("spot.ply (5856 triangles) — diffuse rays: 300, threads: 1"), "{table}");
}

#[test]
fn cli_bench_build_takes_a_strategy_list() {
    let _serial = one_at_a_time();
    let spot = spot();
    let out = kdray(&["bench-build", spot.to_str().unwrap(), "--strategy", "sah,uniform:8", "--json"]);
    let rows: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let kdray_rows: Vec<_> = rows.iter().filter(|r| r["engine"] == "kdray").collect();
    assert_eq!(kdray_rows.iter().map(|r| r["strategy"].as_str().unwrap()).collect::<Vec<_>>(), ["sah", "uniform:8"]);
    assert!(kdray_rows.iter().all(|r| r["table"] == "build" && r["peak_build_bytes"].as_u64().unwrap() > 0));
}
