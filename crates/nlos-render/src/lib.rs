//! # nlos-render
//!
//! Scenes, meshes, the BVH and the Eq. S13 transient integrators.
pub mod world;
pub use world::*;
pub mod scene;
pub mod simplified;

pub mod bvh;
pub mod error;
mod integrators;
mod kit;
pub mod partial;
mod render;

pub use error::RenderError;
pub use render::{render, render_with, RenderOptions, RenderOutput, RenderStats, Visibility};
// `Sampling` (from `world`, next to `RenderSettings`) is re-exported by `world::*`.
