//! Benchmarks: ray throughput of kdray against the competitor engines (`kdray bench`) and the
//! builder's statistics (`kdray bench-build`).
//!
//! Everything here takes parsed options and returns result structs; the CLI only parses and
//! prints. Nothing here asserts on timings: the numbers are reported, never judged.
//!
//! Fairness rules of `kdray bench`: every engine answers the same rays, one engine after the
//! other, on one rayon pool of the same size; each timed batch is preceded by a short warm-up
//! so that no engine pays for first-touch page faults; and every answer is checked against
//! kdray's closest hits, with disagreements counted and shown.

use crate::brute::BruteForce;
use crate::engines::{self, Engine};
use crate::geometry::{Hit, Ray};
use crate::kdtree::{BuildConfig, KdTree, Strategy, TreeStats};
use crate::mesh::Mesh;
use crate::query::Intersector;
use crate::tools::memory::CountingAllocator;
use crate::tools::rays::{RayKind, generate};
use crate::tools::raysfile::read_rays;
use anyhow::{Context, Result};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Rays run untimed before each timed batch.
const WARMUP_RAYS: usize = 4096;
/// Disagreement examples kept per run.
const EXAMPLES: usize = 3;
/// Relative tolerance on `t` for engines with their own triangle test.
const T_TOLERANCE: f32 = 1e-4;

/// What `kdray bench` measures.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Meshes, each benchmarked in turn.
    pub meshes: Vec<PathBuf>,
    /// Ray generators to use (ignored when `rays_file` is given).
    pub kinds: Vec<RayKind>,
    /// Rays per kind.
    pub count: usize,
    /// Seed of the ray generators.
    pub seed: u64,
    /// Rays from a file (the `kdray trace` format) instead of the generators.
    pub rays_file: Option<PathBuf>,
    /// Rayon threads for every engine (0: rayon's default, one per core).
    pub threads: usize,
    /// Rays answered by brute force (evenly spread over the batch, then extrapolated).
    pub brute_sample: usize,
    /// Timed passes per engine and batch; the fastest counts. One pass of a fast engine over
    /// a million rays takes tens of milliseconds, short enough for one descheduled thread on a
    /// shared machine to halve it.
    pub repeat: usize,
    /// kdray's build configuration.
    pub build: BuildConfig,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            meshes: Vec::new(),
            kinds: vec![RayKind::Camera, RayKind::Diffuse, RayKind::Random],
            count: 1_000_000,
            seed: 1,
            rays_file: None,
            threads: 0,
            brute_sample: 2000,
            repeat: 3,
            build: BuildConfig::default(),
        }
    }
}

/// Which query a run times.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Query {
    /// Closest hit (`intersect_all`).
    Closest,
    /// Any hit in the ray's range (`occluded_all`), as for shadow rays.
    AnyHit,
}

/// One disagreement with kdray's closest hit, for the report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Disagreement {
    /// Index of the ray in the batch.
    pub ray: usize,
    /// kdray's answer, e.g. `tri 12 t=3.25` or `miss`.
    pub kdray: String,
    /// The engine's answer.
    pub engine: String,
}

/// One engine's run on one batch of rays: one table row or one JSON line.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EngineRun {
    /// Mesh file name.
    pub mesh: String,
    /// Triangles in the mesh.
    pub triangles: usize,
    /// Ray kind, or `file:NAME` for rays from a file.
    pub kind: String,
    /// Engine name as printed.
    pub engine: String,
    /// The query timed.
    pub query: Query,
    /// Rays in the batch.
    pub rays: usize,
    /// Rayon threads.
    pub threads: usize,
    /// The instruction set kdray's queries ran with ([`query_isa`](crate::kdtree::query_isa)).
    pub kdray_isa: &'static str,
    /// Build seconds of the engine's acceleration structure (none for brute force).
    pub build_s: Option<f64>,
    /// Seconds for the whole batch, the fastest of `passes` (extrapolated when `sampled`).
    pub seconds: f64,
    /// Timed passes over the batch (brute force, the sampled engine, runs once).
    pub passes: usize,
    /// Million rays per second.
    pub mrays_per_s: f64,
    /// kdray's Mrays/s for the same query divided by this engine's (above 1: kdray is faster).
    pub kdray_ratio: f64,
    /// For closest-hit rows: kdray's single-ray path (one `intersect` call per ray, no packets
    /// or interleaving) divided by this engine's.
    pub single_ray_ratio: Option<f64>,
    /// Rays whose answers were compared with kdray's.
    pub compared: usize,
    /// How many of them disagree.
    pub disagreements: usize,
    /// The first few disagreements.
    pub examples: Vec<Disagreement>,
    /// Rays actually run when the engine ran only a sample.
    pub sampled: Option<usize>,
}

/// Answers of one batch.
enum Answers {
    Closest(Vec<Option<Hit>>),
    AnyHit(Vec<bool>),
}

/// One of kdray's own query paths.
struct KdrayPath {
    name: &'static str,
    query: Query,
    run: fn(&KdTree, &[Ray]) -> Answers,
}

/// kdray's query paths, in order; the first is the reference every engine is checked against.
/// "kdray" is the default path (`kdray trace`, `intersect_all`): packets of four where rays
/// are coherent, the other rays interleaved or one by one, whichever the batch's first runs
/// find faster; "kdray single-ray" traces every ray
/// alone with [`KdTree::intersect`].
fn kdray_paths() -> Vec<KdrayPath> {
    vec![
        KdrayPath { name: "kdray", query: Query::Closest, run: |t, r| Answers::Closest(t.intersect_all(r)) },
        KdrayPath {
            name: SINGLE_RAY,
            query: Query::Closest,
            run: |t, r| Answers::Closest(crate::query::map_rays(r, |ray| t.intersect(ray))),
        },
        KdrayPath { name: "kdray any-hit", query: Query::AnyHit, run: |t, r| Answers::AnyHit(t.occluded_all(r)) },
    ]
}

/// How closely an answer has to match kdray's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tolerance {
    /// Same triangle and bit-identical `t`: for engines with kdray's own triangle test.
    Exact,
    /// Same triangle, or `|t - t_ref| <= 1e-4 t_ref` (the neighbour at a shared edge, or
    /// another rounding of the same point): for engines with their own triangle test.
    Foreign,
}

/// Whether `got` matches the reference hit `want` under `tolerance`.
pub fn hits_agree(want: &Option<Hit>, got: &Option<Hit>, tolerance: Tolerance) -> bool {
    match (want, got) {
        (None, None) => true,
        (Some(w), Some(g)) => match tolerance {
            Tolerance::Exact => w.triangle == g.triangle && w.t.to_bits() == g.t.to_bits(),
            Tolerance::Foreign => w.triangle == g.triangle || (g.t - w.t).abs() <= T_TOLERANCE * w.t,
        },
        _ => false,
    }
}

fn describe_hit(h: &Option<Hit>) -> String {
    h.map_or("miss".into(), |h| format!("tri {} t={}", h.triangle, h.t))
}

fn describe_occluded(o: bool) -> String {
    (if o { "occluded" } else { "not occluded" }).into()
}

/// Compares answers for rays `indices` (all rays when `None`) with kdray's closest hits
/// `reference`; `answers[k]` belongs to ray `indices[k]`. Returns the count and the first
/// examples.
fn compare(
    reference: &[Option<Hit>],
    answers: &Answers,
    indices: Option<&[usize]>,
    tolerance: Tolerance,
) -> (usize, Vec<Disagreement>) {
    let ray_of = |k: usize| indices.map_or(k, |ix| ix[k]);
    let mut count = 0;
    let mut examples = Vec::new();
    let mut note = |k: usize, engine: String| {
        count += 1;
        if examples.len() < EXAMPLES {
            let ray = ray_of(k);
            examples.push(Disagreement { ray, kdray: describe_hit(&reference[ray]), engine });
        }
    };
    match answers {
        Answers::Closest(hits) => {
            for (k, h) in hits.iter().enumerate() {
                if !hits_agree(&reference[ray_of(k)], h, tolerance) {
                    note(k, describe_hit(h));
                }
            }
        }
        Answers::AnyHit(occluded) => {
            for (k, &o) in occluded.iter().enumerate() {
                if o != reference[ray_of(k)].is_some() {
                    note(k, describe_occluded(o));
                }
            }
        }
    }
    (count, examples)
}

/// `n` indices spread evenly over `0..len` (all of them when `n >= len`). Camera rays come
/// row by row, so the first `n` would all be from the top of the picture.
pub fn sample_indices(len: usize, n: usize) -> Vec<usize> {
    if n >= len {
        return (0..len).collect();
    }
    (0..n).map(|k| (k as u128 * len as u128 / n as u128) as usize).collect()
}

/// The file name of `path`, for labels.
fn file_label(path: &Path) -> String {
    path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// A rayon pool with `threads` threads (0: rayon's default) and its actual size.
fn pool(threads: usize) -> Result<(rayon::ThreadPool, usize)> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().context("cannot start the thread pool")?;
    let n = pool.current_num_threads();
    Ok((pool, n))
}

/// A batch of rays to run every engine on.
struct Batch {
    kind: String,
    rays: Vec<Ray>,
}

fn batches(options: &BenchOptions, tree: &KdTree, mesh: &Mesh) -> Result<Vec<Batch>> {
    if let Some(file) = &options.rays_file {
        let rays = read_rays(file)?;
        anyhow::ensure!(!rays.is_empty(), "{}: no rays", file.display());
        return Ok(vec![Batch { kind: format!("file:{}", file_label(file)), rays }]);
    }
    options
        .kinds
        .iter()
        .map(|&kind| {
            let rays = generate(kind, tree, &mesh.bounds(), options.count, options.seed)
                .map_err(|e| anyhow::anyhow!("{kind} rays: {e}"))?;
            Ok(Batch { kind: kind.to_string(), rays })
        })
        .collect()
}

/// Everything the rows of one (mesh, batch) share.
struct RowContext<'a> {
    mesh: &'a str,
    triangles: usize,
    batch: &'a Batch,
    threads: usize,
    passes: usize,
}

impl RowContext<'_> {
    fn row(
        &self,
        engine: String,
        query: Query,
        build_s: Option<f64>,
        seconds: f64,
        (compared, disagreements, examples): Check,
        sampled: Option<usize>,
    ) -> EngineRun {
        let rays = self.batch.rays.len();
        EngineRun {
            mesh: self.mesh.to_string(),
            triangles: self.triangles,
            kind: self.batch.kind.clone(),
            engine,
            query,
            rays,
            threads: self.threads,
            kdray_isa: crate::kdtree::query_isa().name(),
            build_s,
            seconds,
            passes: if sampled.is_some() { 1 } else { self.passes },
            mrays_per_s: rays as f64 / seconds.max(f64::MIN_POSITIVE) / 1e6,
            kdray_ratio: 1.0,
            single_ray_ratio: None,
            compared,
            disagreements,
            examples,
            sampled,
        }
    }
}

/// Runs `kdray bench`: for every mesh and batch of rays, kdray's paths, brute force on a
/// sample, and every competitor compiled in. Rows come back in run order; `on_batch` sees the
/// rows of each (mesh, batch) as soon as they are complete (for streaming output).
pub fn run_bench(options: &BenchOptions, mut on_batch: impl FnMut(&[EngineRun]) + Send) -> Result<Vec<EngineRun>> {
    let (pool, threads) = pool(options.threads)?;
    let mut rows = Vec::new();
    for path in &options.meshes {
        let mesh = Mesh::load(path)?;
        let label = file_label(path);
        pool.install(|| bench_mesh(options, &mesh, &label, threads, &mut rows, &mut on_batch))
            .with_context(|| path.display().to_string())?;
    }
    Ok(rows)
}

fn bench_mesh(
    options: &BenchOptions,
    mesh: &Mesh,
    label: &str,
    threads: usize,
    rows: &mut Vec<EngineRun>,
    on_batch: &mut impl FnMut(&[EngineRun]),
) -> Result<()> {
    let tree = KdTree::build(mesh, &options.build);
    let brute = BruteForce::new(mesh);
    // Every engine is built once per mesh, before any ray is timed.
    let competitors: Vec<Engine> =
        engines::COMPETITORS.iter().map(|(_, build)| build(mesh, threads)).collect::<Result<_>>()?;
    for batch in batches(options, &tree, mesh)? {
        let cx = RowContext {
            mesh: label,
            triangles: mesh.triangle_count(),
            batch: &batch,
            threads,
            passes: options.repeat.max(1), // every contender runs at least once
        };
        let first = rows.len();
        let contenders = contenders(&tree, &competitors);
        let (seconds, checks, reference) = race(&contenders, &batch.rays, cx.passes);
        let mut runs: Vec<EngineRun> = contenders
            .iter()
            .zip(seconds)
            .zip(checks)
            .map(|((c, seconds), check)| cx.row(c.name.clone(), c.query, Some(c.build_s), seconds, check, None))
            .collect();
        // Brute force's row goes after kdray's paths, which come first among the contenders.
        runs.insert(kdray_paths().len(), run_brute(&cx, &brute, &reference, options.brute_sample));
        rows.extend(runs);
        fill_ratios(&mut rows[first..]);
        on_batch(&rows[first..]);
    }
    Ok(())
}

/// One timed query path of a batch: one of kdray's or a competitor's.
struct Contender<'a> {
    name: String,
    query: Query,
    build_s: f64,
    /// How its answers must match the reference.
    tolerance: Tolerance,
    run: QueryFn<'a>,
}

/// A query over a batch of rays.
type QueryFn<'a> = Box<dyn Fn(&[Ray]) -> Answers + 'a>;

/// kdray's paths (the first of them is the reference), then every competitor's closest-hit and
/// any-hit queries.
fn contenders<'a>(tree: &'a KdTree, competitors: &'a [Engine]) -> Vec<Contender<'a>> {
    let mut out: Vec<Contender> = kdray_paths()
        .into_iter()
        .map(|p| Contender {
            name: p.name.into(),
            query: p.query,
            build_s: tree.build_seconds(),
            tolerance: Tolerance::Exact,
            run: Box::new(move |r| (p.run)(tree, r)),
        })
        .collect();
    for engine in competitors {
        let e = engine.intersector.as_ref();
        for query in [Query::Closest, Query::AnyHit] {
            out.push(Contender {
                name: match query {
                    Query::Closest => engine.name.to_string(),
                    Query::AnyHit => format!("{} any-hit", engine.name),
                },
                query,
                build_s: engine.build_seconds,
                tolerance: Tolerance::Foreign,
                run: match query {
                    Query::Closest => Box::new(move |r| Answers::Closest(e.intersect_all(r))),
                    Query::AnyHit => Box::new(move |r| Answers::AnyHit(e.occluded_all(r))),
                },
            });
        }
    }
    out
}

/// Times every contender on `rays`, `passes` rounds (at least one) in which each runs once,
/// after a short untimed warm-up on the first few rays before its first run. Going round by
/// round lets the shared machine's slow spells of a few seconds fall on all contenders alike,
/// where timing all of one contender's passes before the next let a spell fall on one alone.
/// Returns each contender's fastest pass, the check of its first pass's answers against the
/// reference (the first contender's), and the reference closest hits.
fn race(contenders: &[Contender], rays: &[Ray], passes: usize) -> (Vec<f64>, Vec<Check>, Vec<Option<Hit>>) {
    let mut fastest = vec![f64::INFINITY; contenders.len()];
    let mut checks = Vec::with_capacity(contenders.len());
    let mut reference = Vec::new();
    for round in 0..passes.max(1) {
        for (i, c) in contenders.iter().enumerate() {
            if round == 0 {
                drop((c.run)(&rays[..rays.len().min(WARMUP_RAYS)]));
            }
            let start = Instant::now();
            let answers = (c.run)(rays);
            fastest[i] = fastest[i].min(start.elapsed().as_secs_f64());
            if round > 0 {
                continue;
            }
            if i == 0 {
                let Answers::Closest(hits) = answers else {
                    unreachable!("the first kdray path is the closest-hit one")
                };
                reference = hits;
                checks.push((0, 0, vec![]));
            } else {
                let (n, examples) = compare(&reference, &answers, None, c.tolerance);
                checks.push((rays.len(), n, examples));
            }
        }
    }
    (fastest, checks, reference)
}

/// Rays compared, disagreements among them, and the first few.
type Check = (usize, usize, Vec<Disagreement>);

/// Brute force on an even sample of the rays; its disagreements are kdray's errors, so they
/// must be zero.
fn run_brute(cx: &RowContext, brute: &BruteForce, reference: &[Option<Hit>], sample: usize) -> EngineRun {
    let rays = &cx.batch.rays;
    let indices = sample_indices(rays.len(), sample.max(1));
    let sampled: Vec<Ray> = indices.iter().map(|&i| rays[i]).collect();
    let start = Instant::now();
    let answers = Answers::Closest(brute.intersect_all(&sampled));
    let seconds = start.elapsed().as_secs_f64() * rays.len() as f64 / sampled.len() as f64;
    let (n, examples) = compare(reference, &answers, Some(&indices), Tolerance::Exact);
    let name = format!("brute force (sampled {}, extrapolated)", sampled.len());
    cx.row(name, Query::Closest, None, seconds, (sampled.len(), n, examples), Some(sampled.len()))
}

/// Name of kdray's closest-hit path without packets.
const SINGLE_RAY: &str = "kdray single-ray";

/// Sets each row's ratio against kdray's first path for the same query, and closest-hit rows'
/// ratio against kdray's single-ray path.
fn fill_ratios(rows: &mut [EngineRun]) {
    let kdray = |q: Query, rows: &[EngineRun]| {
        let names: Vec<&str> = kdray_paths().iter().filter(|p| p.query == q).map(|p| p.name).collect();
        rows.iter().find(|r| r.query == q && names.first() == Some(&r.engine.as_str())).map(|r| r.mrays_per_s)
    };
    let closest = kdray(Query::Closest, rows);
    let any = kdray(Query::AnyHit, rows);
    let single = rows.iter().find(|r| r.engine == SINGLE_RAY).map(|r| r.mrays_per_s);
    for r in rows.iter_mut() {
        let base = if r.query == Query::Closest { closest } else { any };
        r.kdray_ratio = base.map_or(f64::NAN, |b| b / r.mrays_per_s);
        r.single_ray_ratio = single.filter(|_| r.query == Query::Closest).map(|b| b / r.mrays_per_s);
    }
}

/// The human-readable table of `kdray bench` for rows of one (mesh, kind), with the
/// disagreement examples under their rows.
pub fn format_bench_table(rows: &[EngineRun]) -> String {
    let mut out = String::new();
    let Some(first) = rows.first() else { return out };
    let _ = writeln!(
        out,
        "{} ({} triangles) — {} rays: {}, threads: {}, kdray queries: {}",
        first.mesh, first.triangles, first.kind, first.rays, first.threads, first.kdray_isa
    );
    let _ = writeln!(
        out,
        "{:<44} {:>9} {:>10} {:>13} {:>14}  disagreements vs kdray",
        "engine", "build s", "Mrays/s", "kdray/engine", "single/engine"
    );
    for r in rows {
        let build = r.build_s.map_or("-".into(), |s| format!("{s:.3}"));
        let check =
            if r.compared == 0 { "(reference)".to_string() } else { format!("{} / {}", r.disagreements, r.compared) };
        let single = r.single_ray_ratio.map_or("-".into(), |x| format!("{x:.2}"));
        let _ = writeln!(
            out,
            "{:<44} {:>9} {:>10.3} {:>13.2} {:>14}  {check}",
            r.engine, build, r.mrays_per_s, r.kdray_ratio, single
        );
        for d in &r.examples {
            let _ = writeln!(out, "    ray {}: kdray {}, {} {}", d.ray, d.kdray, r.engine, d.engine);
        }
    }
    out
}

/// What `kdray bench-build` measures.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    /// Meshes, each built with every strategy.
    pub meshes: Vec<PathBuf>,
    /// Strategies, in order.
    pub strategies: Vec<Strategy>,
    /// Builds per (mesh, strategy); the fastest counts.
    pub repeat: usize,
    /// Rayon threads for the builds (0: rayon's default).
    pub threads: usize,
    /// Every other build setting.
    pub build: BuildConfig,
}

impl Default for BuildOptions {
    fn default() -> Self {
        BuildOptions {
            meshes: Vec::new(),
            strategies: vec![Strategy::Sah, Strategy::Endpoints, Strategy::Uniform { samples: 100 }],
            repeat: 1,
            threads: 0,
            build: BuildConfig::default(),
        }
    }
}

/// One build: one table row or one JSON line of `kdray bench-build`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BuildRow {
    /// Mesh file name.
    pub mesh: String,
    /// `kdray` or `embree`.
    pub engine: String,
    /// kdray's strategy, or `high-quality` for Embree.
    pub strategy: String,
    /// Triangles in the mesh.
    pub triangles: usize,
    /// Rayon threads.
    pub threads: usize,
    /// Fastest build seconds of the repeats.
    pub build_s: f64,
    /// Triangles per second of that build.
    pub triangles_per_s: f64,
    /// Tree shape and cost, for kdray builds.
    pub tree: Option<TreeFigures>,
    /// Bytes of the built structure per triangle.
    pub bytes_per_triangle: Option<f64>,
    /// Most heap bytes the build held at once above what was allocated before it, if they
    /// could be measured.
    pub peak_build_bytes: Option<usize>,
}

/// The kd-tree figures of a [`BuildRow`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TreeFigures {
    /// Nodes.
    pub nodes: usize,
    /// Leaves.
    pub leaves: usize,
    /// Depth of the deepest leaf.
    pub depth: u32,
    /// Length of the primitive-index list per triangle (how often a triangle is referenced).
    pub indices_per_triangle: f64,
    /// SAH cost of the tree.
    pub sah_cost: f64,
}

impl TreeFigures {
    fn new(stats: &TreeStats) -> TreeFigures {
        TreeFigures {
            nodes: stats.nodes,
            leaves: stats.leaves,
            depth: stats.depth,
            indices_per_triangle: stats.indices as f64 / stats.triangles.max(1) as f64,
            sah_cost: stats.sah_cost,
        }
    }
}

/// Runs `kdray bench-build` on `options.meshes`: one row per mesh and strategy, plus one for
/// Embree's high-quality build when the `embree` feature is on. `memory` is the installed
/// global allocator, if any, for the peak figures.
///
/// The repeats go round by round: each round builds the mesh once with every strategy and then
/// with Embree, and each row keeps its fastest build. The shared machine has slow spells of
/// seconds, and taking all of one engine's builds before the other's let such a spell fall on
/// one engine alone.
pub fn run_build_bench(
    options: &BuildOptions,
    memory: Option<&CountingAllocator>,
    mut on_row: impl FnMut(&BuildRow),
) -> Result<Vec<BuildRow>> {
    let (pool, threads) = pool(options.threads)?;
    let mut rows = Vec::new();
    for path in &options.meshes {
        let mesh = Mesh::load(path)?;
        let label = file_label(path);
        let configs: Vec<BuildConfig> =
            options.strategies.iter().map(|&strategy| BuildConfig { strategy, ..options.build }).collect();
        let mut fastest: Vec<Option<KdTree>> = configs.iter().map(|_| None).collect();
        let mut embree = EmbreeBuilds::new();
        for _ in 0..options.repeat.max(1) {
            for (config, best) in configs.iter().zip(&mut fastest) {
                let tree = pool.install(|| KdTree::build(&mesh, config));
                if best.as_ref().is_none_or(|b| tree.build_seconds() < b.build_seconds()) {
                    *best = Some(tree);
                }
            }
            pool.install(|| embree.build(&mesh, threads))?;
        }
        for (config, tree) in configs.iter().zip(fastest) {
            let tree = tree.expect("at least one build per strategy");
            // The peak comes from one more build, since counting allocations slows a parallel
            // build down (see `CountingAllocator`).
            let peak = memory.map(|m| m.measure(|| pool.install(|| KdTree::build(&mesh, config))).1);
            let row = kdray_build_row(&tree, &label, config, threads, peak);
            on_row(&row);
            rows.push(row);
        }
        if let Some(row) = embree.row(&mesh, &label, threads) {
            on_row(&row);
            rows.push(row);
        }
    }
    Ok(rows)
}

fn kdray_build_row(tree: &KdTree, label: &str, config: &BuildConfig, threads: usize, peak: Option<usize>) -> BuildRow {
    let stats = tree.stats();
    let n = tree.triangles().len();
    BuildRow {
        mesh: label.into(),
        engine: "kdray".into(),
        strategy: config.strategy.to_string(),
        triangles: n,
        threads,
        build_s: tree.build_seconds(),
        triangles_per_s: n as f64 / tree.build_seconds().max(f64::MIN_POSITIVE),
        tree: Some(TreeFigures::new(&stats)),
        bytes_per_triangle: Some(stats.memory_bytes as f64 / n.max(1) as f64),
        peak_build_bytes: peak,
    }
}

/// The fastest of Embree's high-quality builds of a mesh so far, when the `embree` feature is
/// on. Its memory goes through its own allocator, so the figures come from its memory monitor
/// callback.
#[cfg(feature = "embree")]
struct EmbreeBuilds(Option<(crate::engines::embree::EmbreeEngine, f64)>);

#[cfg(feature = "embree")]
impl EmbreeBuilds {
    fn new() -> EmbreeBuilds {
        EmbreeBuilds(None)
    }

    fn build(&mut self, mesh: &Mesh, threads: usize) -> Result<()> {
        let (engine, seconds) = crate::engines::embree::EmbreeEngine::new(mesh, threads, false)?;
        if self.0.as_ref().is_none_or(|b| seconds < b.1) {
            self.0 = Some((engine, seconds));
        }
        Ok(())
    }

    fn row(&self, mesh: &Mesh, label: &str, threads: usize) -> Option<BuildRow> {
        let (engine, seconds) = self.0.as_ref()?;
        let n = mesh.triangle_count();
        Some(BuildRow {
            mesh: label.into(),
            engine: "embree".into(),
            strategy: "high-quality".into(),
            triangles: n,
            threads,
            build_s: *seconds,
            triangles_per_s: n as f64 / seconds.max(f64::MIN_POSITIVE),
            tree: None,
            bytes_per_triangle: Some(engine.structure_bytes() as f64 / n.max(1) as f64),
            peak_build_bytes: Some(engine.build_peak_bytes()),
        })
    }
}

/// Without the `embree` feature there are no Embree builds.
#[cfg(not(feature = "embree"))]
struct EmbreeBuilds;

#[cfg(not(feature = "embree"))]
impl EmbreeBuilds {
    fn new() -> EmbreeBuilds {
        EmbreeBuilds
    }

    fn build(&mut self, _: &Mesh, _: usize) -> Result<()> {
        Ok(())
    }

    fn row(&self, _: &Mesh, _: &str, _: usize) -> Option<BuildRow> {
        None
    }
}

/// Human-readable megabytes.
fn mib(bytes: usize) -> String {
    format!("{:.1} MiB", bytes as f64 / (1024.0 * 1024.0))
}

/// The human-readable table of `kdray bench-build`.
pub fn format_build_table(rows: &[BuildRow]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<18} {:<7} {:<13} {:>9} {:>9} {:>11} {:>9} {:>9} {:>5} {:>8} {:>8} {:>8} {:>11}",
        "mesh",
        "engine",
        "strategy",
        "tris",
        "build s",
        "tris/s",
        "nodes",
        "leaves",
        "depth",
        "idx/tri",
        "SAH",
        "B/tri",
        "peak mem"
    );
    let opt = |v: Option<String>| v.unwrap_or_else(|| "n/a".into());
    for r in rows {
        let t = r.tree.as_ref();
        let _ = writeln!(
            out,
            "{:<18} {:<7} {:<13} {:>9} {:>9.3} {:>11.0} {:>9} {:>9} {:>5} {:>8} {:>8} {:>8} {:>11}",
            r.mesh,
            r.engine,
            r.strategy,
            r.triangles,
            r.build_s,
            r.triangles_per_s,
            opt(t.map(|t| t.nodes.to_string())),
            opt(t.map(|t| t.leaves.to_string())),
            opt(t.map(|t| t.depth.to_string())),
            opt(t.map(|t| format!("{:.2}", t.indices_per_triangle))),
            opt(t.map(|t| format!("{:.1}", t.sah_cost))),
            opt(r.bytes_per_triangle.map(|b| format!("{b:.1}"))),
            opt(r.peak_build_bytes.map(mib)),
        );
    }
    out
}

/// The dragon at its four resolutions (11k, 48k, 203k and 871k triangles), smallest first.
pub const GROWTH_MESHES: [&str; 4] = ["dragon_res4.ply", "dragon_res3.ply", "dragon_res2.ply", "dragon.ply"];

/// Paths of [`GROWTH_MESHES`] in `dir`.
pub fn growth_meshes(dir: &Path) -> Vec<PathBuf> {
    GROWTH_MESHES.iter().map(|m| dir.join(m)).collect()
}

/// One line of the growth table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GrowthRow {
    /// Mesh file name.
    pub mesh: String,
    /// `kdray` or `embree`.
    pub engine: String,
    /// Strategy, as in [`BuildRow`].
    pub strategy: String,
    /// Triangles.
    pub triangles: usize,
    /// Build seconds.
    pub build_s: f64,
    /// `build_s / (N log2 N)`, divided by the same figure for the smallest mesh: flat for
    /// O(N log N) growth, rising for worse.
    pub normalized: f64,
}

/// The growth table from build rows of the same meshes at several sizes: rows are grouped by
/// (engine, strategy) and normalised to the smallest mesh of their group.
pub fn growth_table(rows: &[BuildRow]) -> Vec<GrowthRow> {
    let per_n_log_n = |r: &BuildRow| {
        let n = r.triangles.max(2) as f64;
        r.build_s / (n * n.log2())
    };
    let mut groups: Vec<(String, String)> = Vec::new();
    for r in rows {
        let key = (r.engine.clone(), r.strategy.clone());
        if !groups.contains(&key) {
            groups.push(key);
        }
    }
    let mut out = Vec::new();
    for (engine, strategy) in groups {
        let mut group: Vec<&BuildRow> = rows.iter().filter(|r| r.engine == engine && r.strategy == strategy).collect();
        group.sort_by_key(|r| r.triangles);
        let base = per_n_log_n(group[0]);
        out.extend(group.iter().map(|r| GrowthRow {
            mesh: r.mesh.clone(),
            engine: engine.clone(),
            strategy: strategy.clone(),
            triangles: r.triangles,
            build_s: r.build_s,
            normalized: per_n_log_n(r) / base,
        }));
    }
    out
}

/// The human-readable growth table.
pub fn format_growth_table(rows: &[GrowthRow]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<18} {:<7} {:<13} {:>9} {:>9} {:>22}",
        "mesh", "engine", "strategy", "tris", "build s", "s/(N log2 N), rel."
    );
    for r in rows {
        let _ = writeln!(
            out,
            "{:<18} {:<7} {:<13} {:>9} {:>9.3} {:>22.2}",
            r.mesh, r.engine, r.strategy, r.triangles, r.build_s, r.normalized
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hit(triangle: u32, t: f32) -> Option<Hit> {
        Some(Hit { triangle, t, u: 0.1, v: 0.2 })
    }

    fn run(engine: &str, query: Query, mrays: f64) -> EngineRun {
        EngineRun {
            mesh: "bunny.ply".into(),
            triangles: 69451,
            kind: "camera".into(),
            engine: engine.into(),
            query,
            rays: 1000,
            threads: 2,
            kdray_isa: "baseline",
            build_s: Some(0.5),
            seconds: 1000.0 / (mrays * 1e6),
            passes: 1,
            mrays_per_s: mrays,
            kdray_ratio: 1.0,
            single_ray_ratio: None,
            compared: 1000,
            disagreements: 0,
            examples: vec![],
            sampled: None,
        }
    }

    #[test]
    fn tolerance_rules() {
        assert!(hits_agree(&None, &None, Tolerance::Exact));
        assert!(!hits_agree(&hit(1, 2.0), &None, Tolerance::Foreign));
        assert!(hits_agree(&hit(1, 2.0), &hit(1, 2.0), Tolerance::Exact));
        assert!(!hits_agree(&hit(1, 2.0), &hit(1, 2.000_001), Tolerance::Exact));
        assert!(hits_agree(&hit(1, 2.0), &hit(1, 2.1), Tolerance::Foreign), "same triangle is enough");
        assert!(hits_agree(&hit(1, 2.0), &hit(2, 2.0001), Tolerance::Foreign), "shared edge");
        assert!(!hits_agree(&hit(1, 2.0), &hit(2, 2.001), Tolerance::Foreign));
    }

    #[test]
    fn compare_counts_and_keeps_first_examples() {
        let reference = vec![hit(1, 1.0), None, hit(3, 3.0), hit(4, 4.0), None, hit(6, 1.0)];
        let answers = Answers::Closest(vec![None, hit(9, 1.0), hit(3, 3.0), hit(5, 9.0), hit(2, 1.0), hit(6, 1.0)]);
        let (n, ex) = compare(&reference, &answers, None, Tolerance::Foreign);
        assert_eq!(n, 4);
        assert_eq!(ex.len(), EXAMPLES);
        assert_eq!(ex[0], Disagreement { ray: 0, kdray: "tri 1 t=1".into(), engine: "miss".into() });
        let occluded = Answers::AnyHit(vec![true, true]);
        let (n, ex) = compare(&reference, &occluded, Some(&[0, 1]), Tolerance::Exact);
        assert_eq!((n, ex[0].ray, ex[0].engine.as_str()), (1, 1, "occluded"));
    }

    #[test]
    fn samples_are_spread_and_distinct() {
        assert_eq!(sample_indices(10, 20), (0..10).collect::<Vec<_>>());
        let s = sample_indices(1_000_000, 2000);
        assert_eq!((s.len(), s[0], s[1]), (2000, 0, 500));
        assert!(s.windows(2).all(|w| w[0] < w[1]) && *s.last().unwrap() < 1_000_000);
    }

    #[test]
    fn race_goes_round_by_round_and_checks_the_first_round() {
        use crate::geometry::Vec3;
        use std::cell::RefCell;
        use std::rc::Rc;
        let log = Rc::new(RefCell::new(Vec::new()));
        let rays = vec![Ray::new(Vec3::ZERO, Vec3::X); 5000];
        let contender = |name: &'static str, answer: Option<Hit>| {
            let log = Rc::clone(&log);
            Contender {
                name: name.into(),
                query: Query::Closest,
                build_s: 0.0,
                tolerance: Tolerance::Exact,
                run: Box::new(move |r: &[Ray]| {
                    log.borrow_mut().push((name, r.len()));
                    Answers::Closest(vec![answer; r.len()])
                }),
            }
        };
        let contenders = [contender("reference", hit(1, 2.0)), contender("other", hit(1, 2.5))];
        let (seconds, checks, reference) = race(&contenders, &rays, 3);
        let warm = WARMUP_RAYS;
        let expected =
            [("reference", warm), ("reference", 5000), ("other", warm), ("other", 5000), ("reference", 5000)];
        assert_eq!(log.borrow()[..5], expected);
        assert_eq!(log.borrow()[5..], [("other", 5000), ("reference", 5000), ("other", 5000)]);
        assert_eq!(seconds.len(), 2);
        assert!(seconds.iter().all(|s| s.is_finite()));
        assert_eq!(reference, vec![hit(1, 2.0); 5000]);
        assert_eq!((checks[0].0, checks[0].1), (0, 0));
        // Every answer of the other contender differs in t: all 5,000 disagree.
        assert_eq!((checks[1].0, checks[1].1), (5000, 5000));
        assert_eq!(checks[1].2.len(), EXAMPLES);
    }

    #[test]
    fn ratios_compare_like_with_like() {
        let mut rows = vec![
            run("kdray", Query::Closest, 10.0),
            run(SINGLE_RAY, Query::Closest, 5.0),
            run("kdray any-hit", Query::AnyHit, 30.0),
            run("embree", Query::Closest, 20.0),
            run("embree any-hit", Query::AnyHit, 15.0),
        ];
        fill_ratios(&mut rows);
        let ratios: Vec<f64> = rows.iter().map(|r| r.kdray_ratio).collect();
        assert_eq!(ratios, vec![1.0, 2.0, 1.0, 0.5, 2.0]);
        let single: Vec<Option<f64>> = rows.iter().map(|r| r.single_ray_ratio).collect();
        assert_eq!(single, vec![Some(0.5), Some(1.0), None, Some(0.25), None]);
    }

    #[test]
    fn bench_table_lists_rows_and_examples() {
        let mut rows = vec![run("kdray", Query::Closest, 10.0), run("embree", Query::Closest, 20.0)];
        rows[0].compared = 0;
        rows[1].disagreements = 2;
        rows[1].examples = vec![Disagreement { ray: 7, kdray: "tri 1 t=2".into(), engine: "miss".into() }];
        fill_ratios(&mut rows);
        let table = format_bench_table(&rows);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines[0], "bunny.ply (69451 triangles) — camera rays: 1000, threads: 2, kdray queries: baseline");
        assert!(lines[1].starts_with("engine") && lines[1].contains("kdray/engine"));
        assert!(lines[2].starts_with("kdray ") && lines[2].ends_with("(reference)"), "{}", lines[2]);
        assert!(lines[3].contains("20.000") && lines[3].contains("0.50") && lines[3].ends_with("2 / 1000"));
        assert_eq!(lines[4], "    ray 7: kdray tri 1 t=2, embree miss");
        assert!(format_bench_table(&[]).is_empty());
    }

    fn build_row(mesh: &str, triangles: usize, build_s: f64) -> BuildRow {
        BuildRow {
            mesh: mesh.into(),
            engine: "kdray".into(),
            strategy: "sah".into(),
            triangles,
            threads: 1,
            build_s,
            triangles_per_s: triangles as f64 / build_s,
            tree: None,
            bytes_per_triangle: None,
            peak_build_bytes: Some(3 * 1024 * 1024),
        }
    }

    #[test]
    fn build_table_says_na_for_missing_figures() {
        let table = format_build_table(&[build_row("a.ply", 1000, 0.25)]);
        let line = table.lines().nth(1).unwrap();
        assert!(line.starts_with("a.ply") && line.contains("4000") && line.contains("n/a"), "{line}");
        assert!(line.ends_with("3.0 MiB"), "{line}");
    }

    #[test]
    fn growth_is_normalised_to_the_smallest_mesh() {
        // Exactly N log2 N growth gives 1.0 everywhere; a quadratic one rises.
        let nlogn = |n: usize| n as f64 * (n as f64).log2() * 1e-7;
        let rows = vec![build_row("big", 4096, nlogn(4096)), build_row("small", 1024, nlogn(1024))];
        let g = growth_table(&rows);
        assert_eq!(g[0].mesh, "small");
        assert!((g[1].normalized - 1.0).abs() < 1e-12);
        let rows = vec![build_row("small", 1024, 1.0), build_row("big", 4096, 16.0)];
        assert!((growth_table(&rows)[1].normalized - 16.0 * 10.0 / (4.0 * 12.0)).abs() < 1e-12);
        assert!(format_growth_table(&g).lines().count() == 3);
    }
}
