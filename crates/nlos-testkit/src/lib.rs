//! # nlos-testkit
//!
//! Test support shared by the nlos crates' tests, examples and benches — never a
//! dependency of a library (every user lists it under `[dev-dependencies]`; it is not
//! published). Asserting and printing `SKIPPED:` are its job.
//!
//! * [`data`]: where the real recordings live (`$NLOS_DATA` or `../shared/data`).
//! * [`mutate`]: seeded byte mutations for the hostile-input tests.
//! * [`galvo`]: a two-mirror galvo traced mirror by mirror (test data for the galvo fit).
//! * `render` (feature `render`): the render tests' fixtures (a wall, Lambertian squares,
//!   a `RenderJob` builder, meshes from `$NLOS_MESHES`, error metrics).
//! * `scene` (feature `render`): building and breaking JSON scene files.
//! * `bunny` (feature `render`): the supplement's bunny scene of the benches and studies.
//! * [`study`]: CPU seconds and environment-variable knobs of the timing and accuracy
//!   studies.
//!
//! ```
//! let valid = b"{\"time\": {\"bins\": 256}}";
//! let damaged = nlos_testkit::mutate::mutate(valid, 1, 7);
//! assert_eq!(damaged, nlos_testkit::mutate::mutate(valid, 1, 7));
//! ```

#[cfg(feature = "render")]
pub mod bunny;
pub mod data;
pub mod galvo;
pub mod mutate;
#[cfg(feature = "render")]
pub mod render;
#[cfg(feature = "render")]
pub mod scene;
pub mod study;
