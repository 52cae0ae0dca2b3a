//! # nlos-render
//!
//! Scenes, meshes, the BVH and the Eq. S13 transient integrators.
pub mod world;
pub use world::*;
pub mod scene;
pub mod simplified;

pub mod bvh;
mod cluster;
pub mod dataset;
mod deterministic;
mod direct;
pub mod driver;
pub mod error;
mod montecarlo;
pub mod partial;
mod render;
pub mod validation;

pub use error::RenderError;
pub use render::{
    render, render_with, RenderOptions, RenderOutput, RenderStats, Sampling, Visibility,
};
