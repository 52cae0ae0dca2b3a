//! The integrand kit: everything the integrators of Eq. S13 share, and nothing that picks
//! one. It imports neither the dispatcher (`render.rs`) nor any integrator.
//!
//! * [`setup`]: `validate` (refuse a job before any work) and `thread_pool`.
//! * [`prepared`]: `Prepared`, computed once per render: the hidden triangles
//!   (`HiddenTri`, in the Morton order of `morton_keys`), the BVH of every occluder, the
//!   (l, s) `Pair`s with Γ(s) of Eq. S14, and the single-bounce integrand of Eq. S13/S15.
//! * [`accumulator`]: the per-transient histogram with exact-overlap binning
//!   (`Accumulator`) and what one transient's integration returns (`TransientResult`).
//! * [`subdivision`]: the adaptive subdivision of a triangle into pieces
//!   (`Subdivision`), the deterministic integrator's whole method and the hierarchical
//!   one's exact fallback.

pub(crate) mod accumulator;
pub(crate) mod prepared;
pub(crate) mod setup;
pub(crate) mod subdivision;

pub(crate) use accumulator::{Accumulator, TransientResult};
pub(crate) use prepared::{morton_keys, HiddenTri, Pair, Prepared};
pub(crate) use setup::{thread_pool, validate};
pub(crate) use subdivision::Subdivision;
