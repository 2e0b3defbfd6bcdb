//! Criterion benchmark of the kd-tree builder on the bundled Stanford bunny (69,451
//! triangles), one group member per strategy. The sample size is kept small so that the whole
//! run takes well under a minute; use `kdray bench-build` for the big meshes.

use criterion::{Criterion, criterion_group, criterion_main};
use kdray::kdtree::{BuildConfig, KdTree, Strategy};
use kdray::mesh::Mesh;
use std::hint::black_box;
use std::time::Duration;

fn builds(c: &mut Criterion) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/bunny.ply");
    let mesh = Mesh::load(path).expect("assets/bunny.ply is bundled with the repository");
    let mut group = c.benchmark_group("build bunny");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    for strategy in [Strategy::Sah, Strategy::Endpoints, Strategy::Uniform { samples: 100 }] {
        let config = BuildConfig { strategy, ..BuildConfig::default() };
        group.bench_function(strategy.to_string(), |b| b.iter(|| KdTree::build(black_box(&mesh), &config)));
    }
    group.finish();
}

criterion_group!(benches, builds);
criterion_main!(benches);
