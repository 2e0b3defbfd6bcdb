//! The integration tests, one module per area, in one test binary: `cargo test --release` links
//! every test binary with the release profile's fat link-time optimization, and the eight
//! binaries these modules used to be took 22 to 49 seconds of a core apiece, 302 in all, where
//! this one takes 83 (a clean `cargo test --release --no-run` on this project's 2-core machine:
//! 7m06s before, 6m11s after). The benchmark's tests (`tests/bench.rs`) stay in a binary of
//! their own: they install a counting allocator, whose peak-memory readings other tests would
//! disturb.
//!
//! One area alone: `cargo test --release --test suite oracle::`.

mod cli;
mod common;
mod efficiency;
mod mesh_loading;
mod oracle;
mod packets;
mod render;
mod shared_meshes;
mod structure;
