//! Tools built on the tree: cameras and ray generators, the binary ray and hit files, renders
//! and traversal-cost heatmaps, and Graphviz pictures of trees.

pub mod bench;
pub mod camera;
pub mod dot;
mod font;
pub mod memory;
pub mod rays;
pub mod raysfile;
pub mod render;
