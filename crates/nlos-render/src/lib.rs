//! # nlos-render
//!
//! Scenes, meshes, the BVH and the Eq. S13 transient integrators.
//!
//! ## How a scene flows
//!
//! scene JSON → [`RenderJob`] → kit `Prepared` (+ the method's state) → dispatcher →
//! integrator, per transient → [`RenderOutput`]
//!
//! 1. [`scene`] parses a scene file and compiles it into a [`RenderJob`] (the types of
//!    [`world`]: triangles with materials, the relay wall, the capture setup, Γ(s), the
//!    sensor and the [`RenderSettings`], among them the Monte Carlo [`Sampling`]).
//! 2. [`render()`] / [`render_with`] (the dispatcher, `render.rs`) validates the job and
//!    builds, once, what every integrator shares — the kit's `Prepared`: the hidden
//!    triangles in Morton order, the [`bvh`] of every occluder, the (l, s) pairs with
//!    Γ(s) of Eq. S14 — and what only the job's method uses (`MethodState`: the
//!    deterministic depth maps' occluders, the hierarchical cluster tree and probe cache,
//!    the Monte Carlo sampling plan).
//! 3. On a local thread pool, every transient is integrated on its own by the method's
//!    integrator of Eq. S13, which hands back its histogram and counters.
//! 4. The dispatcher gathers the transients in order, applies the sensor of Eq. S18 and
//!    adds the direct return: the [`RenderOutput`].
//!
//! ## Modules
//!
//! * [`world`]: the compiled scene ([`RenderJob`], [`Material`], [`Method`], [`Terms`],
//!   [`Sampling`], …); [`scene`]: the JSON loader; [`bvh`]: occlusion and closest-hit rays,
//!   depth maps; [`error`]: [`RenderError`].
//! * `kit` (private): the integrand kit every integrator shares — `Prepared`, `Pair`,
//!   `HiddenTri`, the single-bounce integrand (Eq. S13/S15), Γ(s), the Morton order, the
//!   `Accumulator` histogram, `TransientResult`, the piece `Subdivision`, `validate` and
//!   `thread_pool`. It imports neither the dispatcher nor an integrator.
//! * `integrators` (private): `deterministic`, `hierarchical`, `montecarlo` (Eq. S13) and
//!   `direct` (the first-bounce return). They import the kit, never the dispatcher nor
//!   each other.
//! * `render` (private, the items re-exported here): the dispatcher, [`RenderOptions`],
//!   [`Visibility`] and the output types.
//! * [`partial`]: steps 2–4 a slice of transients at a time ([`partial::Renderer`], for
//!   shards and checkpoints); [`simplified`]: the simplified forward models (Algorithm 1,
//!   the linear confocal model of Eq. S22) on the same kit.
//!
//! No module imports the module that dispatches to it: kit ← integrators ← dispatcher ←
//! `partial`, `simplified`.
//!
//! ## Example
//!
//! A 10 cm Lambertian patch 0.5 m in front of the wall, facing it, seen from a 2 × 2
//! confocal grid (Γ = 1 and an ideal sensor, the defaults), by the default deterministic
//! method. Each transient's energy matches the integrand of Eq. S13 at the patch centre,
//! Γ (ρ/π) A cos²θ cos²θ / r⁴ with cos θ = 0.5 m / r, to the patch's size.
//!
//! ```
//! use nlos_render::{render, scene::parse_scene};
//! use std::f64::consts::PI;
//! use std::path::Path;
//!
//! let json = r#"{
//!   "wall": {"center": [0, 0, 0], "normal": [0, 0, 1], "size_m": [2, 2]},
//!   "capture": {"mode": "confocal", "laser_origin": [1.5, 0, 0.5],
//!               "sensor_origin": [1.5, 0, 0.5],
//!               "scan": {"type": "grid", "n": [2, 2], "size_m": [0.2, 0.2]}},
//!   "time": {"bins": 1024, "bin_width": {"ps": 4}},
//!   "hidden": [{"shape": {"type": "rectangle", "size_m": [0.1, 0.1]},
//!               "translation": [0, 0, 0.5],
//!               "material": {"type": "lambertian", "albedo": 1}}],
//!   "render": {"threads": 1}
//! }"#;
//! let job = parse_scene(json, Path::new("."))?;
//! let out = render(&job, &|_done, _total| {})?;
//! let tau = &out.transient; // τ of Eq. S13 with Γ applied, before the sensor
//! assert_eq!(tau.n_transients(), 4);
//! assert_eq!(out.stats.energy_out_of_window, 0.0);
//! for k in 0..4 {
//!     let (_, (s, _)) = tau.pair_points(k);
//!     let r2 = (s - glam::DVec3::new(0.0, 0.0, 0.5)).length_squared();
//!     let cos2 = 0.25 / r2;
//!     let centre = 1.0 / PI * 0.01 * cos2 * cos2 / (r2 * r2);
//!     let total: f64 = tau.transient(k).iter().map(|&v| f64::from(v)).sum();
//!     assert!((total / centre - 1.0).abs() < 0.05, "{k}: {total} vs {centre}");
//!     // The signal arrives at the round-trip path 2|p − s|, no earlier than 2 × 0.5 m.
//!     let first = tau.transient(k).iter().position(|&v| v > 0.0);
//!     assert!(first.is_some_and(|i| i as f64 >= tau.time.bin_coord(1.0).floor()));
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
pub mod world;
pub use world::*;
pub mod scene;
pub mod simplified;

pub mod bvh;
pub mod dataset;
pub mod driver;
pub mod error;
mod integrators;
mod kit;
pub mod partial;
pub mod pilot;
mod render;
pub mod validation;

pub use error::RenderError;
pub use render::{render, render_with, RenderOptions, RenderOutput, RenderStats, Visibility};
// `Sampling` (from `world`, next to `RenderSettings`) is re-exported by `world::*`.
