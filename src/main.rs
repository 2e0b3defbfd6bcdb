//! The `kdray` command line: a thin layer over the library.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use kdray::brute::BruteForce;
use kdray::geometry::{Aabb, Ray, Vec3};
use kdray::kdtree::{BuildConfig, KdTree, MAX_LEVELS, Strategy};
use kdray::mesh::Mesh;
use kdray::query::Intersector;
use kdray::tools::bench::{self, BenchOptions, BuildOptions};
use kdray::tools::camera::Camera;
use kdray::tools::memory::CountingAllocator;
use kdray::tools::render::{Heatmap, Shade, View};
use kdray::tools::{dot, rays, raysfile, render};
use serde_json::json;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Counts heap bytes while `bench-build` measures a build's peak memory; at any other time an
/// allocation costs one relaxed load more than the system allocator's.
#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator::new();

#[derive(Parser)]
#[command(name = "kdray", version, about = "Build kd-trees over triangle meshes and trace rays through them")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Build a tree over the bundled bunny, print its stats, render it and draw the tree.
    Demo(DemoArgs),
    /// Mesh and tree statistics.
    Info(InfoArgs),
    /// The whole tree as JSON.
    Dump(DumpArgs),
    /// Trace a file of rays and write the hits.
    Trace(TraceArgs),
    /// Generate a file of rays over a mesh.
    Rays(RaysArgs),
    /// The tree as a Graphviz graph (dot, or svg/png through Graphviz).
    Dot(DotArgs),
    /// Render the mesh, or a heatmap of the traversal cost, as PNG.
    Render(RenderArgs),
    /// Ray throughput of kdray against brute force and the competitor engines compiled in.
    ///
    /// The environment variable KDRAY_ISA (baseline, avx2 or avx512) picks kdray's copy of the
    /// query loops, and KDRAY_EMBREE_CONFIG is passed on to Embree's rtcNewDevice (isa=avx2,
    /// say, for its AVX2 kernels).
    Bench(BenchArgs),
    /// Build time, tree shape and memory per strategy (and Embree's build, if compiled in).
    BenchBuild(BenchBuildArgs),
}

/// The build flags every command that takes a mesh accepts.
#[derive(Args, Clone)]
struct BuildArgs {
    /// Split strategy: sah, endpoints, uniform or uniform:N.
    #[arg(long, default_value = "sah", value_parser = parse_strategy)]
    strategy: Strategy,
    /// Number of tree levels allowed, at most 64, the traversal stack's size (1 = one leaf;
    /// 0 = 64) [default: round(8 + 1.3 log2 N)].
    #[arg(long, value_parser = clap::value_parser!(u32).range(0..=MAX_LEVELS as i64))]
    max_depth: Option<u32>,
    /// A node with at most this many triangles becomes a leaf.
    #[arg(long, default_value_t = BuildConfig::default().min_triangles)]
    min_triangles: u32,
    /// SAH cost of visiting a node.
    #[arg(long, default_value_t = BuildConfig::default().cost_traversal)]
    cost_traversal: f32,
    /// SAH cost of one ray/triangle test.
    #[arg(long, default_value_t = BuildConfig::default().cost_intersection)]
    cost_intersection: f32,
    /// Fraction of the cost forgiven for cutting off empty space (0..1).
    #[arg(long, default_value_t = BuildConfig::default().empty_bonus)]
    empty_bonus: f32,
    /// Never create empty leaves.
    #[arg(long)]
    no_empty_leaves: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

fn parse_strategy(s: &str) -> Result<Strategy, String> {
    s.parse()
}

impl BuildArgs {
    fn config(&self) -> Result<BuildConfig> {
        let config = BuildConfig {
            strategy: self.strategy,
            cost_traversal: self.cost_traversal,
            cost_intersection: self.cost_intersection,
            empty_bonus: self.empty_bonus,
            max_depth: self.max_depth,
            min_triangles: self.min_triangles,
            allow_empty_leaves: !self.no_empty_leaves,
        };
        config.validate().map_err(anyhow::Error::msg)?;
        Ok(config)
    }
}

#[derive(Args)]
struct DemoArgs {
    /// Folder for the pictures.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    #[command(flatten)]
    build: BuildArgs,
}

#[derive(Args)]
struct InfoArgs {
    mesh: PathBuf,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    build: BuildArgs,
}

#[derive(Args)]
struct DumpArgs {
    mesh: PathBuf,
    /// Print JSON (the only format).
    #[arg(long, required = true)]
    json: bool,
    #[command(flatten)]
    build: BuildArgs,
}

#[derive(Args)]
struct TraceArgs {
    mesh: PathBuf,
    /// Rays file: 32 bytes per ray, little-endian f32 ox oy oz tmin dx dy dz tmax.
    #[arg(long)]
    rays: PathBuf,
    /// Hits file to write: 8 bytes per ray, u32 triangle (0xFFFFFFFF = miss) and f32 t.
    #[arg(long)]
    out: PathBuf,
    /// Any-hit (shadow) queries: each hit is the first one found, not necessarily the closest.
    #[arg(long)]
    any_hit: bool,
    /// Write one JSON line per ray with its triangle tests and visited nodes.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Trace this many times and report the fastest pass.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    repeat: u32,
    /// Print a one-line JSON summary.
    #[arg(long)]
    json: bool,
    /// Use the brute-force oracle instead of the tree.
    #[arg(long)]
    brute_force: bool,
    #[command(flatten)]
    build: BuildArgs,
}

#[derive(Args)]
struct RaysArgs {
    mesh: PathBuf,
    /// camera, random or diffuse.
    #[arg(long)]
    kind: rays::RayKind,
    /// Number of rays.
    #[arg(long)]
    count: usize,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output rays file.
    #[arg(short = 'o', long = "out")]
    out: PathBuf,
    #[command(flatten)]
    build: BuildArgs,
}

#[derive(Args)]
struct DotArgs {
    mesh: PathBuf,
    /// Output file.
    #[arg(short = 'o', long = "out")]
    out: PathBuf,
    /// dot, svg or png (svg and png run Graphviz `dot`); by default the output's extension
    /// (`.svg`, `.png`) picks it, and any other name gets dot text.
    #[arg(long, value_parser = ["dot", "svg", "png"])]
    format: Option<String>,
    /// Draw only the top D levels (1 = the root alone); each subtree below is one marker.
    #[arg(long, value_name = "D", value_parser = clap::value_parser!(u32).range(1..))]
    depth: Option<u32>,
    #[command(flatten)]
    build: BuildArgs,
}

#[derive(Args)]
struct RenderArgs {
    mesh: PathBuf,
    /// Output PNG (the name must end in `.png`).
    #[arg(short = 'o', long = "out")]
    out: PathBuf,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Camera position (default: framing the mesh).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    eye: Option<Vec3>,
    /// Point looked at (default: centre of the mesh).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    target: Option<Vec3>,
    /// Up direction (default +y; not zero). One parallel to the view turns the image's
    /// horizontal axis to +x.
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    up: Option<Vec3>,
    /// Vertical field of view in degrees.
    #[arg(long)]
    fov: Option<f32>,
    /// normal, diffuse (with shadow rays), ao or ao:N (ambient occlusion, N rays per pixel).
    #[arg(long, default_value = "diffuse", value_parser = parse_shade)]
    shade: Shade,
    /// Draw traversed nodes or triangle tests per pixel instead of shading.
    #[arg(long, value_parser = parse_heatmap)]
    heatmap: Option<Heatmap>,
    /// Render with the brute-force oracle.
    #[arg(long, conflicts_with = "heatmap")]
    brute_force: bool,
    #[command(flatten)]
    build: BuildArgs,
}

#[derive(Args)]
struct BenchArgs {
    /// Meshes to benchmark, one after the other.
    #[arg(required = true)]
    meshes: Vec<PathBuf>,
    /// Ray kinds, comma-separated: camera, diffuse, random.
    #[arg(long, value_delimiter = ',', default_value = "camera,diffuse,random")]
    kinds: Vec<rays::RayKind>,
    /// Rays per kind.
    #[arg(long, default_value_t = 1_000_000)]
    count: usize,
    /// Seed of the ray generators.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Rays from a file (the `trace` format) instead of generated ones.
    #[arg(long, conflicts_with_all = ["kinds", "count", "seed"])]
    rays: Option<PathBuf>,
    /// Rays answered by brute force (spread over the batch; the time is extrapolated).
    #[arg(long, default_value_t = 2000)]
    brute_sample: usize,
    /// Timed passes per engine and batch; the fastest is reported (brute force runs once).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    repeat: u32,
    /// One JSON object per line per (mesh, kind, engine) instead of tables.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    build: BuildArgs,
}

#[derive(Args)]
struct BenchBuildArgs {
    /// Meshes to build trees over.
    #[arg(required_unless_present = "growth")]
    meshes: Vec<PathBuf>,
    /// Strategies (repeatable or comma-separated; default: sah, endpoints and uniform).
    #[arg(long = "strategy", value_delimiter = ',', value_parser = parse_strategy)]
    strategies: Vec<Strategy>,
    /// Builds per mesh and strategy; the fastest is reported.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    repeat: u32,
    /// Also build the dragon at its four resolutions and print the growth table.
    #[arg(long)]
    growth: bool,
    /// Folder with the dragon meshes for --growth.
    #[arg(long, default_value = "../shared/models")]
    models: PathBuf,
    /// One JSON object per line instead of tables.
    #[arg(long)]
    json: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let v: Vec<f32> =
        s.split(',').map(|p| p.trim().parse::<f32>()).collect::<Result<_, _>>().map_err(|e| format!("'{s}': {e}"))?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vec3::new(x, y, z)),
        _ => Err(format!("'{s}': expected three finite numbers x,y,z")),
    }
}

fn parse_shade(s: &str) -> Result<Shade, String> {
    s.parse()
}

fn parse_heatmap(s: &str) -> Result<Heatmap, String> {
    s.parse()
}

fn main() -> ExitCode {
    end_quietly_on_closed_pipe();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => e.exit(), // --help and --version
        Err(e) => {
            eprintln!("kdray: {}", one_line(&e.to_string()));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("kdray: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Lets a write to a closed pipe (`kdray dump mesh.ply --json | head -c 100`) end the process
/// quietly, as it does for other Unix tools. Rust programs ignore SIGPIPE by default, which
/// turns such a write into an error and makes `println!` panic with a backtrace.
fn end_quietly_on_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: runs first in `main`, before any other thread exists, and installs the default
    // action, a valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Clap's multi-line message folded into one line, without the usage and help hints.
fn one_line(message: &str) -> String {
    message
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn run(cli: Cli) -> Result<()> {
    kdray::kdtree::requested_isa().map_err(anyhow::Error::msg)?;
    let threads = match &cli.command {
        Command::Demo(a) => a.build.threads,
        Command::Info(a) => a.build.threads,
        Command::Dump(a) => a.build.threads,
        Command::Trace(a) => a.build.threads,
        Command::Rays(a) => a.build.threads,
        Command::Dot(a) => a.build.threads,
        Command::Render(a) => a.build.threads,
        Command::Bench(a) => a.build.threads,
        Command::BenchBuild(a) => a.threads,
    };
    if let Some(t) = threads {
        if t == 0 {
            bail!("--threads must be at least 1");
        }
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global().context("cannot start the thread pool")?;
    }
    match cli.command {
        Command::Demo(a) => demo(a),
        Command::Info(a) => info(a),
        Command::Dump(a) => dump(a),
        Command::Trace(a) => trace(a),
        Command::Rays(a) => make_rays(a),
        Command::Dot(a) => draw_tree(a),
        Command::Render(a) => render_image(a),
        Command::Bench(a) => run_bench(a),
        Command::BenchBuild(a) => run_bench_build(a),
    }
}

/// A spinner on stderr while `what` runs, shown only on a terminal.
fn with_spinner<T>(message: String, what: impl FnOnce() -> T) -> T {
    let bar = if std::io::stderr().is_terminal() { ProgressBar::new_spinner() } else { ProgressBar::hidden() };
    bar.set_message(message);
    bar.enable_steady_tick(Duration::from_millis(100));
    let out = what();
    bar.finish_and_clear();
    out
}

fn load(path: &Path) -> Result<Mesh> {
    Ok(with_spinner(format!("loading {}", path.display()), || Mesh::load(path))?)
}

fn build(mesh: &Mesh, args: &BuildArgs) -> Result<KdTree> {
    let config = args.config()?;
    let message = format!("building a kd-tree over {} triangles ({})", mesh.triangle_count(), config.strategy);
    Ok(with_spinner(message, || KdTree::build(mesh, &config)))
}

fn info(a: InfoArgs) -> Result<()> {
    let mesh = load(&a.mesh)?;
    let tree = build(&mesh, &a.build)?;
    print_info(&mesh, &tree, a.json);
    Ok(())
}

fn print_info(mesh: &Mesh, tree: &KdTree, as_json: bool) {
    let s = tree.stats();
    let mut value = serde_json::to_value(&s).expect("stats serialize");
    value["vertices"] = json!(mesh.vertex_count());
    value["strategy"] = json!(tree.config().strategy.to_string());
    value["max_levels"] = json!(tree.config().levels_for(mesh.triangle_count()));
    if as_json {
        println!("{value}");
        return;
    }
    println!("triangles           {}", s.triangles);
    println!("vertices            {}", mesh.vertex_count());
    println!("strategy            {}", tree.config().strategy);
    println!("nodes               {} ({} leaves, {} empty)", s.nodes, s.leaves, s.empty_leaves);
    println!("depth               {} (limit {} levels)", s.depth, tree.config().levels_for(mesh.triangle_count()));
    println!("avg leaf depth      {:.2}", s.avg_leaf_depth);
    println!("triangles per leaf  {:.2} average, {} max", s.avg_leaf_triangles, s.max_leaf_triangles);
    println!("index-list length   {} ({:.2} per triangle)", s.indices, s.indices as f64 / s.triangles.max(1) as f64);
    println!("SAH cost            {:.2}", s.sah_cost);
    println!("memory              {} bytes ({} per node)", s.memory_bytes, s.node_bytes);
    println!("build time          {:.3} s", s.build_s);
}

fn dump(a: DumpArgs) -> Result<()> {
    let mesh = load(&a.mesh)?;
    let tree = build(&mesh, &a.build)?;
    let nodes: Vec<_> = tree
        .nodes()
        .iter()
        .map(|n| {
            if n.is_leaf() {
                json!({"leaf": true, "first": n.first(), "count": n.count()})
            } else {
                json!({"leaf": false, "axis": n.axis(), "split": n.split(), "right": n.right_child()})
            }
        })
        .collect();
    let bounds: Vec<[f32; 6]> = tree.bounds().iter().map(box_array).collect();
    let out = json!({"nodes": nodes, "bounds": bounds, "indices": tree.indices()});
    let mut stdout = std::io::BufWriter::new(std::io::stdout().lock());
    serde_json::to_writer(&mut stdout, &out)?;
    writeln!(stdout)?;
    Ok(())
}

/// A box as `[minx, miny, minz, maxx, maxy, maxz]`; an empty box (no triangles) as zeros, since
/// JSON has no infinities.
fn box_array(b: &Aabb) -> [f32; 6] {
    if b.is_empty() { [0.0; 6] } else { [b.min.x, b.min.y, b.min.z, b.max.x, b.max.y, b.max.z] }
}

fn trace(a: TraceArgs) -> Result<()> {
    let mesh = load(&a.mesh)?;
    let rays = raysfile::read_rays(&a.rays)?;
    let (engine, build_s): (Box<dyn Intersector>, f64) = if a.brute_force {
        (Box::new(BruteForce::new(&mesh)), 0.0)
    } else {
        let tree = build(&mesh, &a.build)?;
        let s = tree.build_seconds();
        (Box::new(tree), s)
    };
    let mut best = f64::INFINITY;
    let mut hits = Vec::new();
    for _ in 0..a.repeat {
        let start = Instant::now();
        hits = if a.any_hit { engine.first_hit_all(&rays) } else { engine.intersect_all(&rays) };
        best = best.min(start.elapsed().as_secs_f64());
    }
    raysfile::write_hits(&a.out, &hits)?;
    if let Some(path) = &a.stats {
        write_ray_stats(path, &mesh, &a.build, &rays, a.any_hit)?;
    }
    if a.json {
        let n_hits = hits.iter().filter(|h| h.is_some()).count();
        println!(
            "{}",
            json!({"triangles": mesh.triangle_count(), "rays": rays.len(), "hits": n_hits,
                   "threads": rayon::current_num_threads(), "build_s": build_s, "trace_s": best,
                   "mrays_s": rays.len() as f64 / best / 1e6})
        );
    }
    Ok(())
}

fn write_ray_stats(path: &Path, mesh: &Mesh, args: &BuildArgs, rays: &[Ray], any_hit: bool) -> Result<()> {
    let tree = build(mesh, args)?;
    let file = std::fs::File::create(path).with_context(|| format!("{}: cannot create", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    for ray in rays {
        let stats = if any_hit { tree.occluded_with_stats(ray).1 } else { tree.intersect_with_stats(ray).1 };
        writeln!(
            out,
            "{}",
            json!({"tested_triangles": stats.tested_triangles, "traversed_nodes": stats.traversed_nodes})
        )
        .with_context(|| format!("{}: cannot write", path.display()))?;
    }
    out.flush().with_context(|| format!("{}: cannot write", path.display()))
}

fn make_rays(a: RaysArgs) -> Result<()> {
    // Fail with a message rather than an abort when the rays (and their file image) cannot fit.
    let mut probe: Vec<u8> = Vec::new();
    a.count
        .checked_mul(2 * std::mem::size_of::<Ray>())
        .and_then(|bytes| probe.try_reserve_exact(bytes).ok())
        .with_context(|| format!("--count {}: not enough memory for that many rays", a.count))?;
    drop(probe);
    let mesh = load(&a.mesh)?;
    let tree = build(&mesh, &a.build)?;
    let rays = rays::generate(a.kind, &tree, &mesh.bounds(), a.count, a.seed)
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("{}", a.mesh.display()))?;
    raysfile::write_rays(&a.out, &rays)
}

fn draw_tree(a: DotArgs) -> Result<()> {
    let format = match &a.format {
        Some(format) => format.as_str(),
        None if has_extension(&a.out, "svg") => "svg",
        None if has_extension(&a.out, "png") => "png",
        None => "dot",
    };
    // Checked before the build: Graphviz would read and write the same file.
    if format != "dot" && graphviz_source(&a.out) == a.out {
        bail!("{}: --format {format} needs an output other than the .dot file it is made from", a.out.display());
    }
    let mesh = load(&a.mesh)?;
    let tree = build(&mesh, &a.build)?;
    write_tree_picture(&tree, &a.out, format, a.depth)
}

/// Whether `path`'s extension is `ext`, in any case.
fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

/// The `.dot` file written next to an svg or png output, for Graphviz to read.
fn graphviz_source(out: &Path) -> PathBuf {
    out.with_extension("dot")
}

/// Writes the dot text, then runs Graphviz for svg or png. Without Graphviz the `.dot` file is
/// still written and the error says how to install it.
fn write_tree_picture(tree: &KdTree, out: &Path, format: &str, depth: Option<u32>) -> Result<()> {
    let text = dot::to_dot(tree, depth);
    if format == "dot" {
        return std::fs::write(out, text).with_context(|| format!("{}: cannot write", out.display()));
    }
    let dot_path = graphviz_source(out);
    std::fs::write(&dot_path, &text).with_context(|| format!("{}: cannot write", dot_path.display()))?;
    dot::run_graphviz(&dot_path, out, format)
        .with_context(|| format!("{} was written, but not {}", dot_path.display(), out.display()))
}

fn view_from(a: &RenderArgs, bounds: &Aabb) -> Result<View> {
    let mut camera = Camera::framing(bounds);
    if let Some(eye) = a.eye {
        camera.eye = eye;
    }
    if let Some(target) = a.target {
        camera.target = target;
    }
    if let Some(up) = a.up {
        if up == Vec3::ZERO {
            bail!("--up must not be zero");
        }
        camera.up = up;
    }
    if let Some(fov) = a.fov {
        if !(fov > 0.0 && fov < 180.0) {
            bail!("--fov must be between 0 and 180 degrees, got {fov}");
        }
        camera.fov_degrees = fov;
    }
    if camera.eye == camera.target {
        bail!("--eye and --target must differ");
    }
    if a.width == 0 || a.height == 0 || a.width > 16384 || a.height > 16384 {
        bail!("image size {}x{} must be between 1 and 16384 on each side", a.width, a.height);
    }
    Ok(View { camera, width: a.width, height: a.height })
}

/// A progress bar over the rows of an image, shown only on a terminal.
fn row_progress(rows: u32) -> ProgressBar {
    let bar = if std::io::stderr().is_terminal() { ProgressBar::new(rows as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} rows ({eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message("rendering");
    bar
}

fn render_image(a: RenderArgs) -> Result<()> {
    // Checked first, so that a long render is not thrown away at the end.
    if !has_extension(&a.out, "png") {
        bail!("{}: render writes PNG images; give the output a .png name", a.out.display());
    }
    let mesh = load(&a.mesh)?;
    let view = view_from(&a, &mesh.bounds())?;
    // The tree is built (under its own spinner) before the progress bar appears.
    let tree = if a.brute_force { None } else { Some(build(&mesh, &a.build)?) };
    let bar = row_progress(view.height);
    let tick = || bar.inc(1);
    let mut scale = None;
    let image = match (&tree, a.heatmap) {
        (None, _) => render::render(&BruteForce::new(&mesh), &view, a.shade, &tick),
        (Some(tree), Some(kind)) => {
            let (image, s) = render::heatmap(tree, &view, kind, &tick);
            scale = Some((kind, s));
            image
        }
        (Some(tree), None) => render::render(tree, &view, a.shade, &tick),
    };
    bar.finish_and_clear();
    if let Some((kind, s)) = scale {
        println!("heatmap of {}: {}", kind.caption(), scale_line(&s));
    }
    image.write_png(&a.out)
}

/// How to read a heatmap's colours.
fn scale_line(scale: &render::HeatScale) -> String {
    format!(
        "black = 0 ... pale yellow >= {} ({}th percentile of the non-zero pixels; max {})",
        scale.top,
        render::HeatScale::PERCENTILE,
        scale.max
    )
}

/// The bundled mesh the demo runs on.
fn demo_mesh() -> PathBuf {
    let bundled = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/bunny.ply");
    if bundled.exists() { bundled } else { PathBuf::from("assets/bunny.ply") }
}

fn demo(a: DemoArgs) -> Result<()> {
    let path = demo_mesh();
    let mesh = load(&path)?;
    println!("mesh: {}", path.display());
    let tree = build(&mesh, &a.build)?;
    print_info(&mesh, &tree, false);
    std::fs::create_dir_all(&a.out).with_context(|| format!("{}: cannot create folder", a.out.display()))?;

    let view = View { camera: Camera::framing(&mesh.bounds()), width: 800, height: 600 };
    let pixels = view.width as usize * view.height as usize;
    let start = Instant::now();
    let image = render::render(&tree, &view, Shade::Diffuse, &|| {});
    let secs = start.elapsed().as_secs_f64();
    println!(
        "traced {pixels} camera rays and their shadow rays in {secs:.3} s ({:.2} Mrays/s)",
        2.0 * pixels as f64 / secs / 1e6
    );
    let render_path = a.out.join("bunny.png");
    image.write_png(&render_path)?;
    println!("wrote {}", render_path.display());

    let (heat, scale) = render::heatmap(&tree, &view, Heatmap::Nodes, &|| {});
    let heat_path = a.out.join("bunny-heatmap-nodes.png");
    heat.write_png(&heat_path)?;
    println!("wrote {}: {}, {}", heat_path.display(), Heatmap::Nodes.caption(), scale_line(&scale));

    let dot_path = a.out.join("bunny-tree.dot");
    write_tree_picture(&tree, &dot_path, "dot", Some(5))?;
    println!("wrote {} (top 5 levels)", dot_path.display());
    let svg_path = a.out.join("bunny-tree.svg");
    match write_tree_picture(&tree, &svg_path, "svg", Some(5)) {
        Ok(()) => println!("wrote {}", svg_path.display()),
        Err(e) => println!("note: {e:#}"),
    }
    Ok(())
}

fn run_bench(a: BenchArgs) -> Result<()> {
    if a.count == 0 {
        bail!("--count must be at least 1");
    }
    let options = BenchOptions {
        meshes: a.meshes,
        kinds: a.kinds,
        count: a.count,
        seed: a.seed,
        rays_file: a.rays,
        threads: a.build.threads.unwrap_or(0),
        brute_sample: a.brute_sample,
        repeat: a.repeat as usize,
        build: a.build.config()?,
    };
    let json = a.json;
    bench::run_bench(&options, |rows| {
        if json {
            rows.iter().for_each(|r| println!("{}", serde_json::to_string(r).expect("rows serialize")));
        } else {
            println!("{}", bench::format_bench_table(rows));
        }
    })?;
    Ok(())
}

fn run_bench_build(a: BenchBuildArgs) -> Result<()> {
    let mut options = BuildOptions {
        meshes: a.meshes,
        repeat: a.repeat as usize,
        threads: a.threads.unwrap_or(0),
        ..BuildOptions::default()
    };
    if !a.strategies.is_empty() {
        options.strategies = a.strategies;
    }
    let print = |table: &str, row: serde_json::Value| {
        let mut row = row;
        row["table"] = json!(table);
        println!("{row}");
    };
    if !options.meshes.is_empty() {
        let rows = bench::run_build_bench(&options, Some(&ALLOCATOR), |r| {
            if a.json {
                print("build", serde_json::to_value(r).expect("rows serialize"));
            }
        })?;
        if !a.json {
            println!("{}", bench::format_build_table(&rows));
        }
    }
    if a.growth {
        let growth = BuildOptions { meshes: bench::growth_meshes(&a.models), ..options };
        let rows = bench::run_build_bench(&growth, Some(&ALLOCATOR), |_| {})?;
        let table = bench::growth_table(&rows);
        if a.json {
            table.iter().for_each(|r| print("growth", serde_json::to_value(r).expect("rows serialize")));
        } else {
            println!("growth (dragon at four resolutions):\n{}", bench::format_growth_table(&table));
        }
    }
    Ok(())
}
