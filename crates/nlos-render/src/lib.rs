//! # nlos-render
//!
//! Scenes, meshes, the BVH and the Eq. S13 transient integrators.
pub mod world;
pub use world::*;
pub mod scene;
