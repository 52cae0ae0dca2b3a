//! Small numerics, written once for every crate: special functions ([`erfc`],
//! [`ln_erfc`]), small dense linear algebra ([`invert`], [`invert_spd`], [`invert3`],
//! [`sym3_eigen`]), the Poisson deviance with its one floor ([`poisson_deviance`],
//! [`DEVIANCE_FLOOR`]), binned delay kernels ([`midpoint_kernel`], [`gaussian_kernel`])
//! and their convolution ([`convolve_delay`], [`convolve_delay_f32`]), and parallel sums
//! with the same bits at any thread count ([`par_sum`], [`ordered_sum`], [`par_dot_f32`]).
//!
//! Matrices here are at most ~10 × 10 and kernels a few hundred bins, so plain slices
//! and O(n³) or O(n·k) loops are the right tool.
//!
//! ```
//! use nlos_core::numerics::{convolve_delay, gaussian_kernel, poisson_deviance};
//!
//! // A Gaussian of σ = 2 bins (Eq. S20, binned) blurs a spike without losing its mass.
//! let (lo, w) = gaussian_kernel(2.0, 64);
//! let mut x = vec![0.0; 64];
//! x[30] = 100.0;
//! let y = convolve_delay(&x, lo, &w);
//! assert!((y.iter().sum::<f64>() - 100.0).abs() < 1e-9);
//! // A perfect model has deviance 0.
//! assert!(poisson_deviance(&y, &y).abs() < 1e-9);
//! ```

mod kernel;
mod linalg;
mod poisson;
mod special;
mod sum;

pub use kernel::{convolve_delay, convolve_delay_f32, gaussian_kernel, midpoint_kernel};
pub use linalg::{invert, invert3, invert_spd, sym3_eigen};
pub use poisson::{poisson_deviance, poisson_deviance_term, DEVIANCE_FLOOR};
pub use special::{erfc, ln_erfc};
pub use sum::{ordered_sum, par_dot_f32, par_sum, SUM_BLOCK};
