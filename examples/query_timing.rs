//! One-thread query timings of the default tree, for comparing two versions of the traversal
//! side by side: single rays (one `intersect` call per ray) and the batch's stream path
//! (`intersect_stream`: packets for coherent groups, the interleaved or lane walks for the
//! rest, on this thread alone), each the fastest of several passes, taken in turn. It prints a
//! checksum of the hits, so that two versions can be checked to answer alike.
//!
//! Usage: `cargo run --release --example query_timing -- MESH [--kinds camera,diffuse,random]
//! [--count 300000] [--rounds 5] [--rays FILE]`
//!
//! `docs/traversal.md` ("How to measure") describes how to compare two versions with it: run
//! both alternately, several times, and compare the fastest figures of each.
use anyhow::{Result, ensure};
use clap::Parser;
use clap::builder::RangedU64ValueParser;
use kdray::geometry::{Hit, Ray};
use kdray::kdtree::{BuildConfig, KdTree};
use kdray::mesh::Mesh;
use kdray::tools::rays::{RayKind, generate};
use kdray::tools::raysfile::read_rays;
use std::path::PathBuf;
use std::time::Instant;

/// One-thread query timings of the default tree.
#[derive(Parser)]
struct Options {
    /// The mesh.
    mesh: PathBuf,
    /// Ray kinds, comma-separated: camera, diffuse, random (seeded, as `kdray rays`).
    #[arg(long, value_delimiter = ',', default_value = "camera,diffuse,random")]
    kinds: Vec<RayKind>,
    /// Rays per kind.
    #[arg(long, default_value_t = 300_000, value_parser = RangedU64ValueParser::<usize>::new().range(1..))]
    count: usize,
    /// Passes per way of tracing; each keeps its fastest.
    #[arg(long, default_value_t = 5, value_parser = RangedU64ValueParser::<usize>::new().range(1..))]
    rounds: usize,
    /// A rays file to time instead of the generated kinds.
    #[arg(long)]
    rays: Option<PathBuf>,
}

fn main() {
    if let Err(e) = run() {
        eprintln!("query_timing: {e:#}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let options = Options::parse();
    let mesh = Mesh::load(&options.mesh)?;
    let tree = KdTree::build(&mesh, &BuildConfig::default());
    let batches: Vec<(String, Vec<Ray>)> = match &options.rays {
        Some(path) => vec![(path.display().to_string(), read_rays(path)?)],
        None => options
            .kinds
            .iter()
            .map(|&kind| Ok((kind.to_string(), generate(kind, &tree, &mesh.bounds(), options.count, 1)?)))
            .collect::<Result<_, String>>()
            .map_err(anyhow::Error::msg)?,
    };
    println!("{}: {} triangles, one thread", options.mesh.display(), mesh.triangle_count());
    println!("| rays | single ray ns/ray | stream ns/ray | stream speed-up | checksum |");
    println!("|---|---:|---:|---:|---:|");
    for (name, rays) in &batches {
        ensure!(!rays.is_empty(), "{name}: no rays");
        let (single, stream, checksum) = time(&tree, rays, options.rounds)?;
        println!("| {name} | {single:.1} | {stream:.1} | {:.2}x | {checksum} |", single / stream);
    }
    Ok(())
}

/// The fastest pass of each way, in nanoseconds per ray, and the checksum of the hits; fails
/// when the two ways disagree.
fn time(tree: &KdTree, rays: &[Ray], rounds: usize) -> Result<(f64, f64, u64)> {
    let per_ray = |start: Instant| start.elapsed().as_secs_f64() * 1e9 / rays.len() as f64;
    let (mut single, mut stream) = (f64::INFINITY, f64::INFINITY);
    let mut streamed = vec![None; rays.len()];
    let mut hits = Vec::new();
    for _ in 0..rounds {
        let start = Instant::now();
        hits = rays.iter().map(|r| tree.intersect(r)).collect::<Vec<_>>();
        single = single.min(per_ray(start));
        let start = Instant::now();
        tree.intersect_stream(rays, &mut streamed);
        stream = stream.min(per_ray(start));
        ensure!(hits == streamed, "the stream path disagrees with single rays");
    }
    Ok((single, stream, checksum(&hits)))
}

/// A sum over the hits of the triangle index and the bits of `t`.
fn checksum(hits: &[Option<Hit>]) -> u64 {
    hits.iter().flatten().fold(0u64, |sum, h| sum.wrapping_add(u64::from(h.triangle) + u64::from(h.t.to_bits())))
}
