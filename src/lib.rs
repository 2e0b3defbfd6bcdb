//! kdray: a kd-tree over triangle meshes that answers closest-hit and any-hit ray queries fast.
//!
//! Layers, bottom to top: [`geometry`] (vectors, boxes, rays, the watertight triangle test) →
//! [`mesh`] (loading OBJ, PLY and `.cs350_binary`) → [`kdtree`] (the 8-byte node, the build
//! strategies, traversal) → [`tools`] (ray generators, file formats, pictures, benchmarks) →
//! the `kdray` CLI. [`engines`] wraps competitor ray tracers (optional features) for the benchmarks.

#![warn(missing_docs)]

pub mod brute;
pub mod engines;
pub mod geometry;
pub mod kdtree;
pub mod mesh;
pub mod query;
pub mod tools;

/// The README's examples, compiled and run by `cargo test`.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
