//! Query speed of trees built with different traversal costs `C_t` (with `C_i = 1`), measured
//! side by side in one process: the trees of a mesh are built once, then every round traces
//! the same rays through each tree in turn, one `intersect` call at a time on this thread and
//! as one `intersect_all` batch on the rayon pool; each tree keeps its fastest pass. Ratios
//! are against the first cost given. Also prints each tree's size and the node steps and
//! triangle tests per ray (counted on every 30th ray), and checks that every tree gives the
//! first tree's hits.
//!
//! Usage: `cargo run --release --example cost_report -- MESH [--costs 4,1.5,2.5]
//! [--kinds camera,diffuse,random] [--count 300000] [--rounds 5]`
//!
//! `docs/build.md` ("Why the defaults are what they are") gives this report's figures.
use anyhow::{Result, ensure};
use clap::Parser;
use clap::builder::RangedU64ValueParser;
use kdray::geometry::{Hit, Ray};
use kdray::kdtree::{BuildConfig, KdTree};
use kdray::mesh::Mesh;
use kdray::query::Intersector;
use kdray::tools::rays::{RayKind, generate};
use std::path::PathBuf;
use std::time::Instant;

/// Query speed of trees built with different traversal costs, side by side.
#[derive(Parser)]
struct Options {
    /// The mesh.
    mesh: PathBuf,
    /// Traversal costs `C_t` to compare, comma-separated; ratios are against the first (by
    /// default the default cost, then 1.5 and 2.5).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true,
          default_values_t = [BuildConfig::default().cost_traversal, 1.5, 2.5])]
    costs: Vec<f32>,
    /// Ray kinds, comma-separated: camera, diffuse, random.
    #[arg(long, value_delimiter = ',', default_value = "camera,diffuse,random")]
    kinds: Vec<RayKind>,
    /// Rays per kind.
    #[arg(long, default_value_t = 300_000, value_parser = RangedU64ValueParser::<usize>::new().range(1..))]
    count: usize,
    /// Passes per tree and way of tracing; each keeps its fastest.
    #[arg(long, default_value_t = 5, value_parser = RangedU64ValueParser::<usize>::new().range(1..))]
    rounds: usize,
}

/// Fastest pass, in nanoseconds per ray, of each way of tracing.
#[derive(Clone, Copy)]
struct Best {
    single: f64,
    batch: f64,
}

fn main() {
    if let Err(e) = run() {
        eprintln!("cost_report: {e:#}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let options = Options::parse();
    let mesh = Mesh::load(&options.mesh)?;
    let configs: Vec<BuildConfig> =
        options.costs.iter().map(|&cost_traversal| BuildConfig { cost_traversal, ..BuildConfig::default() }).collect();
    for config in &configs {
        config.validate().map_err(anyhow::Error::msg)?;
    }
    let trees: Vec<KdTree> = configs.iter().map(|config| KdTree::build(&mesh, config)).collect();
    // The diffuse rays bounce off the default tree's hits; it is built again only when no cost
    // given is the default.
    let default_config = BuildConfig::default();
    let rebuilt;
    let default_tree = match configs.iter().position(|c| *c == default_config) {
        Some(i) => &trees[i],
        None => {
            rebuilt = KdTree::build(&mesh, &default_config);
            &rebuilt
        }
    };
    println!("{}: {} triangles, C_i = 1", options.mesh.display(), mesh.triangle_count());
    println!(
        "| rays | C_t | nodes | refs per triangle | node steps per ray | tests per ray | single ray Mrays/s | ratio | batch Mrays/s | ratio |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for &kind in &options.kinds {
        let rays = generate(kind, default_tree, &mesh.bounds(), options.count, 1).map_err(anyhow::Error::msg)?;
        let best = race(&trees, &rays, options.rounds)?;
        for (i, tree) in trees.iter().enumerate() {
            let (steps, tests) = counts(tree, &rays);
            println!(
                "| {kind} | {} | {} | {:.2} | {steps:.1} | {tests:.1} | {:.2} | {:.2}x | {:.2} | {:.2}x |",
                options.costs[i],
                tree.nodes().len(),
                tree.indices().len() as f64 / mesh.triangle_count() as f64,
                1e3 / best[i].single,
                best[0].single / best[i].single,
                1e3 / best[i].batch,
                best[0].batch / best[i].batch,
            );
        }
    }
    Ok(())
}

/// Traces `rays` through every tree, round by round, and checks the hits against the first
/// tree's.
fn race(trees: &[KdTree], rays: &[Ray], rounds: usize) -> Result<Vec<Best>> {
    let mut best = vec![Best { single: f64::INFINITY, batch: f64::INFINITY }; trees.len()];
    let mut reference: Option<Vec<Option<Hit>>> = None;
    for _ in 0..rounds {
        for (tree, best) in trees.iter().zip(&mut best) {
            let start = Instant::now();
            let single: Vec<Option<Hit>> = rays.iter().map(|r| tree.intersect(r)).collect();
            best.single = best.single.min(start.elapsed().as_secs_f64() * 1e9 / rays.len() as f64);
            let start = Instant::now();
            let batch = tree.intersect_all(rays);
            best.batch = best.batch.min(start.elapsed().as_secs_f64() * 1e9 / rays.len() as f64);
            ensure!(single == batch, "the batch path disagrees with single rays");
            match &reference {
                None => reference = Some(single),
                Some(hits) => ensure!(*hits == single, "trees of different costs disagree on a hit"),
            }
        }
    }
    Ok(best)
}

/// Node steps and triangle tests per ray, on every 30th ray.
fn counts(tree: &KdTree, rays: &[Ray]) -> (f64, f64) {
    let sample: Vec<&Ray> = rays.iter().step_by(30).collect();
    let (mut steps, mut tests) = (0u64, 0u64);
    for ray in &sample {
        let (_, stats) = tree.intersect_with_stats(ray);
        steps += stats.traversed_nodes.len() as u64;
        tests += stats.tested_triangles;
    }
    (steps as f64 / sample.len() as f64, tests as f64 / sample.len() as f64)
}
