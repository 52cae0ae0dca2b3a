//! The integrators, one per `Method`, each computing one transient from the kit's
//! `Prepared` (and, for some, the per-method state the dispatcher built next to it).
//! They import the kit, `bvh` and `world`, never the dispatcher (`render.rs`) nor each
//! other: the piece subdivision the hierarchical method falls back to is the kit's.
//!
//! * [`deterministic`]: Eq. S13 by adaptive subdivision, noise-free.
//! * [`hierarchical`]: Eq. S13 over a hierarchy of surface clusters, subdividing only
//!   where a cluster fails its tests.
//! * [`montecarlo`]: Eq. S13 by area sampling, optionally with inter-reflections.
//! * [`direct`]: the direct (first-bounce) return o → l → d, on its own time axis.

pub(crate) mod deterministic;
pub(crate) mod direct;
pub(crate) mod hierarchical;
pub(crate) mod montecarlo;
