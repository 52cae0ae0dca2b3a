//! A confocal-grid fast path for Ψ and Ψᵀ of Eq. S22: the LCT forward model (O'Toole,
//! Lindell, Wetzstein, Nature 2018) as a linear operator on the native
//! [`ConfocalCube`] grid.
//!
//! For a confocal square grid whose voxel columns sit under the scan points and whose
//! depth samples z_t = (t + ½)·bin/2 match the path bins (t + ½)·bin, Eq. S22 with the
//! confocal 1/r⁴ falloff is τ(x′, y′, t) = Σ f(x, y, z) / r⁴ · [2r in bin t],
//! r² = (x′ − x)² + (y′ − y)² + z². In v = r² it is shift invariant:
//!
//! Ψ = M · D_b · Rᵀ · C · R · M,
//!
//! with R the LCT resampling z → v (rows v average 1/√x over fine samples, the Jacobian
//! dz/dv; [`crate::fourier`]), C the 3-D convolution with the light-cone kernel
//! h(x, y, v) = δ(x² + y² − v) (zero-padded FFT, cropped), Rᵀ back from v to the time
//! bins, and D_b the diagonal that restores the 1/r⁴ falloff and undoes the resampling's
//! gain: R spreads depth sample t over ≈ (2t+1)/m v-cells with weight ≈ 1/(t+½) each,
//! so Rᵀ·R gathers ≈ 2/(m·(t+½)) per unit of input, and h carries 1/norm; hence
//! b_t = norm · m · (t+½) / (2 · r_t⁴). M keeps the bins in `bin_range` on the output
//! side and the depth samples in `depth_range` (by default the same) on the input
//! side. The kernel keeps taps v < m only: the cropped output sees no others, and so
//! the zero-padded circular convolution is exactly linear (no wrap-around).
//!
//! The resampling is coarse where v-cells are wide in t (Δt ≈ m / (2t) bins), so the
//! model is good for depths t ≳ m/4 and poor near the wall; the real captures are
//! windowed (`bin_range`) well away from it. tests/confocal_op.rs measures the agreement
//! with the exact [`crate::Operator`].
//!
//! Ψᵀ = M · Rᵀ · Cᵀ · R · D_b · M applies the transposes in reverse order (Cᵀ is the correlation,
//! H* in the Fourier domain), so ⟨Ψx, y⟩ = ⟨x, Ψᵀy⟩ holds to float rounding. Cost
//! O(n²m log(n²m)) per application instead of O(n²·n²·m) for [`crate::Operator`].

use crate::fourier::{light_cone_linear, light_cone_shifts};
use crate::frame::ConfocalCube;
use crate::operator::LinearModel;
use crate::FitError;

/// Ψ on the n × n × m confocal grid, volume `[ix][iy][t]` → cube `[ix][iy][t]`.
#[derive(Debug, Clone)]
pub struct ConfocalOperator {
    /// Geometry of the grid (its `data` is unused and empty).
    grid: ConfocalCube,
    /// M · D_b of the module docs, per time bin.
    out_scale: Vec<f32>,
    bin_range: [usize; 2],
    depth_range: [usize; 2],
}

impl ConfocalOperator {
    /// Ψ for an n × n scan grid of pitch `pitch` (metres, x = y = `x0` + i·pitch) and m
    /// path bins of `bin_m` metres from path 0; voxel depth z_t = (t + ½)·bin/2. Depth
    /// samples and bins outside the half-open `bin_range` are zero.
    pub fn new(
        n: usize,
        m: usize,
        [x0, pitch, bin_m]: [f64; 3],
        bin_range: [usize; 2],
    ) -> Result<Self, FitError> {
        if n < 2 || m < 2 {
            return Err(FitError::Param {
                name: "confocal grid",
                why: format!("{n} × {n} × {m} needs at least 2 × 2 × 2"),
            });
        }
        if !(pitch.is_finite() && pitch > 0.0 && bin_m.is_finite() && bin_m > 0.0) {
            return Err(FitError::Param {
                name: "confocal grid",
                why: format!("pitch {pitch} m and bin {bin_m} m must be positive"),
            });
        }
        if bin_range[0] >= bin_range[1] || bin_range[1] > m {
            return Err(FitError::Param {
                name: "bin_range",
                why: format!("{bin_range:?} is empty or past the {m} bins of the grid"),
            });
        }
        let grid = ConfocalCube {
            n,
            m,
            x0,
            pitch,
            bin_m,
            data: Vec::new(),
        };
        let (_, norm) = light_cone_shifts(&grid, m);
        let out_scale = (0..m)
            .map(|t| {
                if t < bin_range[0] || t >= bin_range[1] {
                    return 0.0;
                }
                let tc = t as f64 + 0.5;
                let r = tc * bin_m / 2.0;
                (norm * m as f64 * tc / (2.0 * r.powi(4))) as f32
            })
            .collect();
        Ok(Self {
            grid,
            out_scale,
            bin_range,
            depth_range: bin_range,
        })
    }

    /// Restricts the volume to the depth samples in the half-open `depth_range` (by
    /// default the `bin_range`); the others are zero.
    pub fn with_depth_range(mut self, depth_range: [usize; 2]) -> Result<Self, FitError> {
        let m = self.grid.m;
        if depth_range[0] >= depth_range[1] || depth_range[1] > m {
            return Err(FitError::Param {
                name: "depth_range",
                why: format!("{depth_range:?} is empty or past the {m} depth samples"),
            });
        }
        self.depth_range = depth_range;
        Ok(self)
    }

    /// The grid this operator acts on (n, m, x0, pitch, bin; no data).
    pub fn grid(&self) -> &ConfocalCube {
        &self.grid
    }

    pub fn bin_range(&self) -> [usize; 2] {
        self.bin_range
    }

    pub fn depth_range(&self) -> [usize; 2] {
        self.depth_range
    }

    /// 1 for the depth samples in `depth_range`, else 0.
    fn mask(&self) -> Vec<f32> {
        let [lo, hi] = self.depth_range;
        (0..self.grid.m)
            .map(|t| (t >= lo && t < hi) as u8 as f32)
            .collect()
    }

    pub fn len(&self) -> usize {
        self.grid.n * self.grid.n * self.grid.m
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn with_data(&self, data: Vec<f32>) -> ConfocalCube {
        ConfocalCube {
            data,
            ..self.grid.clone()
        }
    }

    /// τ = Ψ f (module docs): `f` and the result are n·n·m long, `[ix][iy][t]`.
    pub fn forward(&self, f: &[f32]) -> Vec<f32> {
        assert_eq!(f.len(), self.len(), "volume length");
        let m = self.grid.m;
        let mut out = light_cone_linear(&self.with_data(f.to_vec()), &self.mask(), m, |h| h);
        for col in out.chunks_exact_mut(m) {
            col.iter_mut()
                .zip(&self.out_scale)
                .for_each(|(v, b)| *v *= b);
        }
        out
    }

    /// f = Ψᵀ τ, the exact transpose of [`ConfocalOperator::forward`].
    pub fn adjoint(&self, tau: &[f32]) -> Vec<f32> {
        assert_eq!(tau.len(), self.len(), "cube length");
        let m = self.grid.m;
        let cube = self.with_data(tau.to_vec());
        let mut f = light_cone_linear(&cube, &self.out_scale, m, |h| h.conj());
        let mask = self.mask();
        for col in f.chunks_exact_mut(m) {
            col.iter_mut().zip(&mask).for_each(|(v, k)| *v *= k);
        }
        f
    }
}

impl LinearModel for ConfocalOperator {
    fn dims(&self) -> [usize; 3] {
        [self.grid.n, self.grid.n, self.grid.m]
    }
    fn row_len(&self) -> usize {
        self.grid.m
    }
    fn n_measurements(&self) -> usize {
        self.len()
    }
    fn bin_range(&self) -> [usize; 2] {
        self.bin_range
    }
    fn forward(&self, f: &[f32]) -> Vec<f32> {
        ConfocalOperator::forward(self, f)
    }
    fn adjoint(&self, tau: &[f32]) -> Vec<f32> {
        ConfocalOperator::adjoint(self, tau)
    }
}
