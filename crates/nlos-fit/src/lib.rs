//! # nlos-fit
//!
//! Reconstruction of a hidden scene from the transients of a [`Capture`]:
//!
//! - [`Operator`]: the matrix-free linear model of Eq. S22, τ = Ψf, for any scan pattern
//!   (grids, circles, point lists), confocal or not, with linear interpolation between
//!   bins and an exact adjoint Ψᵀ; optionally with the sensor's timing response (Eq. S19)
//!   folded in.
//! - [`poisson_tv`]: Eq. S23, Poisson likelihood + λ·TV over f ≥ 0, by monotone FISTA.
//! - Backprojection and filtered backprojection ([`backprojection`]).
//! - Confocal scans off the grid (circles, spirals, point lists) resampled onto a
//!   lattice with Voronoi weights, so that BP/FBP and Poisson-TV's Ψ take the
//!   light-cone paths of grids ([`gridding`]).
//! - LCT (O'Toole et al., Nature 2018) and f-k migration (Lindell et al., SIGGRAPH 2019)
//!   for confocal square grids ([`fourier`]), with rustfft and rayon.
//! - Phasor fields (Liu et al., Nature 2019) with the fast Rayleigh–Sommerfeld
//!   propagation of Liu et al. (Nat. Commun. 2020) for confocal and single-laser grids,
//!   and an exact phasor-field backprojection for any capture ([`phasor`]).
//!
//! Everything works in the [`WallFrame`]: x, y over the wall, z = depth into the hidden
//! scene. The result is a [`Volume`] with maximum-intensity projections and a depth map.
//!
//! ```
//! use nlos_core::{Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
//! use nlos_fit::{reconstruct, Method, ReconParams, VolumeBox};
//!
//! // A confocal 8×8 scan of a 0.5 m wall and one bright point 0.3 m behind its centre.
//! let wall = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.5, 0.5], [8, 8]);
//! let time = TimeAxis::from_ps(512, 8.0, 0.0, PathTiming::ExcludeDeviceLegs);
//! let mut cap = Capture::zeros(CaptureMode::Confocal, DVec3::ZERO, DVec3::ZERO,
//!     wall.clone(), wall, time).unwrap();
//! let target = DVec3::new(0.0, 0.0, 0.3);
//! for k in 0..cap.n_transients() {
//!     let s = cap.sensors.points[k];
//!     let bin = time.bin_coord(2.0 * (target - s).length()) as usize;
//!     cap.transient_mut(k)[bin] = 1.0;
//! }
//! let params = ReconParams {
//!     volume: Some(VolumeBox { min: [-0.25, -0.25, 0.1], max: [0.25, 0.25, 0.5] }),
//!     resolution: [8, 8, 20],
//!     ..ReconParams::default()
//! };
//! let vol = reconstruct(&cap, Method::Bp, &params, &|_, _| {}).unwrap();
//! let ([ix, iy, iz], _) = vol.argmax();
//! assert!((vol.centre(2, iz) - 0.3).abs() < 0.02);
//! assert!(vol.centre(0, ix).abs() < 0.07 && vol.centre(1, iy).abs() < 0.07);
//! ```

pub mod backprojection;
pub mod confocal_op;
mod error;
mod fft3;
pub mod fourier;
pub mod frame;
pub mod gridding;
pub mod operator;
pub mod phasor;
pub mod poisson_tv;
pub mod surface;
pub mod volume;
pub mod window;

pub use confocal_op::ConfocalOperator;
pub use error::FitError;
pub use frame::WallFrame;
pub use gridding::{GriddedOperator, Gridding};
pub use operator::{Falloff, LinearModel, Operator};
pub use phasor::{PfAlgorithm, PhasorParams, VirtualWave};
pub use poisson_tv::{LambdaSearch, LambdaTrial, PoissonTvSettings, SolveReport};
pub use volume::{correlation, Image, Projection, Volume, VolumeBox};

use nlos_core::{Capture, CaptureMode, JitterModel, TimeAxis};
use serde::{Deserialize, Serialize};

/// Ceiling on any one working array (volumes, padded FFT cubes): 8 GiB.
pub const MEMORY_LIMIT_BYTES: u128 = 8 << 30;

/// The reconstruction methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Backprojection: Ψᵀτ with g = 1.
    Bp,
    /// Filtered backprojection: Laplacian along z of [`Method::Bp`].
    Fbp,
    /// Light-cone transform (confocal square grids).
    Lct,
    /// f-k (Stolt) migration (confocal square grids).
    Fk,
    /// Eq. S23: Poisson NLL + λ TV with f ≥ 0 (any scan pattern).
    PoissonTv,
    /// Phasor fields, |Σ_ω RSD(virtual wave ∗ τ)|² ([`phasor`]; any scan pattern, fast
    /// for confocal and single-laser grids).
    Pf,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Bp => "bp",
            Method::Fbp => "fbp",
            Method::Lct => "lct",
            Method::Fk => "fk",
            Method::PoissonTv => "poisson-tv",
            Method::Pf => "pf",
        }
    }
}

/// Parameters of [`reconstruct`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReconParams {
    /// The volume in the wall frame; `None`: the scanned area (grid cells' extent) in
    /// x, y and the depths the time window can see in z.
    pub volume: Option<VolumeBox>,
    /// Voxels along x, y, z.
    pub resolution: [usize; 3],
    /// Half-open range of bins used; bins outside are treated as zero (the LCT authors
    /// zero the first 600 bins of their captures: `Some([600, 2048])`). `None`: all.
    pub bin_range: Option<[usize; 2]>,
    /// Sum this many bins into one before reconstructing; `None`: as many as fit in a
    /// path of one voxel depth dz (half a voxel of depth), at least 1.
    pub time_downsample: Option<usize>,
    /// LCT Wiener signal-to-noise ratio (the authors use 0.8 for their captures).
    pub lct_snr: f64,
    /// λ of Eq. S23 (with [`LambdaRule::Fixed`]).
    pub tv_lambda: f64,
    /// How Poisson-TV's λ is chosen.
    pub lambda_rule: LambdaRule,
    /// Poisson-TV iterations (maximum).
    pub iterations: usize,
    /// Poisson-TV relative-change stopping threshold.
    pub rel_tol: f64,
    /// Dual iterations of the TV prox.
    pub tv_iters: usize,
    /// Background counts per (original) bin, b of Eq. S18, for Poisson-TV.
    pub bias: f64,
    /// Attenuation g in Ψ for Poisson-TV (backprojection always uses g = 1).
    pub falloff: Falloff,
    /// Fold this timing response (Eq. S19) into Ψ for Poisson-TV.
    pub jitter: Option<JitterModel>,
    /// How BP and FBP backproject: voxel by voxel, or in the light-cone domain.
    pub backprojection: BpAlgorithm,
    /// Which Ψ Poisson-TV uses: the exact [`Operator`], or the confocal-grid fast path
    /// [`ConfocalOperator`] (by default whenever it applies).
    pub psi: PsiAlgorithm,
    /// Seed (the solvers are deterministic; kept for reproducible randomised variants).
    pub seed: u64,
    /// Phasor fields' virtual wavelength, cycles and propagation ([`Method::Pf`]).
    /// Left out of the JSON when default, so parameter files without phasor fields read
    /// and write exactly as before.
    #[serde(default, skip_serializing_if = "PhasorParams::is_default")]
    pub phasor: PhasorParams,
}

/// How [`Method::PoissonTv`] chooses λ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LambdaRule {
    /// [`ReconParams::tv_lambda`] as given.
    #[default]
    Fixed,
    /// Poisson thinning cross-validation, [`poisson_tv::solve_cv_lambda`] keyed by
    /// [`ReconParams::seed`] (`tv_lambda` is ignored; the chosen λ is in the report).
    CrossValidation,
}

/// The backprojection algorithm behind [`Method::Bp`] and [`Method::Fbp`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BpAlgorithm {
    /// The light-cone domain for confocal square grids, [`BpAlgorithm::Gridded`] for the
    /// other confocal scans, voxel by voxel otherwise.
    #[default]
    Auto,
    /// Ψᵀτ voxel by voxel (any scan pattern and capture mode).
    Exact,
    /// [`fourier::light_cone_backprojection`] (confocal square grids only).
    LightCone,
    /// A confocal scan off the grid resampled onto a lattice with its Voronoi weights,
    /// then the light-cone domain ([`gridding`]; any confocal scan).
    Gridded,
}

/// The Ψ behind [`Method::PoissonTv`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PsiAlgorithm {
    /// [`ConfocalOperator`] for confocal square grids with the default falloff
    /// ([`Falloff::InverseSquare`]) and no jitter folded in, [`GriddedOperator`] for the
    /// other confocal scans under the same conditions; [`Operator`] otherwise.
    #[default]
    Auto,
    /// [`Operator`] (any scan pattern, falloff and jitter).
    Exact,
    /// [`ConfocalOperator`] (confocal square grids, [`Falloff::InverseSquare`], no jitter).
    LightCone,
    /// [`GriddedOperator`]: the light-cone Ψ on a lattice interpolated to the scan points
    /// (any confocal scan, [`Falloff::InverseSquare`], no jitter).
    Gridded,
}

impl Default for ReconParams {
    fn default() -> Self {
        Self {
            volume: None,
            resolution: [64, 64, 64],
            bin_range: None,
            time_downsample: None,
            lct_snr: 0.8,
            tv_lambda: 0.0,
            lambda_rule: LambdaRule::Fixed,
            iterations: 50,
            rel_tol: 1e-4,
            tv_iters: 10,
            bias: 1e-3,
            falloff: Falloff::InverseSquare,
            jitter: None,
            backprojection: BpAlgorithm::Auto,
            psi: PsiAlgorithm::Auto,
            seed: 0,
            phasor: PhasorParams::default(),
        }
    }
}

pub(crate) fn check_capture(cap: &Capture) -> Result<(), FitError> {
    let bad = |s: String| Err(FitError::Capture(s));
    for (name, p) in [("laser", &cap.lasers), ("sensor", &cap.sensors)] {
        if p.points.is_empty() || p.points.len() != p.normals.len() {
            return bad(format!(
                "{} {name} points but {} normals",
                p.points.len(),
                p.normals.len()
            ));
        }
    }
    if cap.mode == CaptureMode::SingleLaser && cap.lasers.len() != 1 {
        return bad("a single-laser capture needs one laser point".into());
    }
    if cap.mode == CaptureMode::Confocal && cap.lasers.len() != cap.sensors.len() {
        return bad("a confocal capture needs as many laser as sensor points".into());
    }
    let n = cap.n_transients() as u128 * cap.time.bins as u128;
    if cap.data.len() as u128 != n || cap.time.bins == 0 {
        return bad(format!(
            "{} samples for {} transients × {} bins",
            cap.data.len(),
            cap.n_transients(),
            cap.time.bins
        ));
    }
    if !(cap.time.bin_width_m.is_finite()
        && cap.time.bin_width_m > 0.0
        && cap.time.t_start_m.is_finite())
    {
        return bad(format!(
            "time axis {:?} is not a positive finite bin width",
            cap.time
        ));
    }
    if let Some(i) = cap.data.iter().position(|v| !v.is_finite()) {
        return bad(format!(
            "sample {i} (transient {}, bin {}) is not finite",
            i / cap.time.bins,
            i % cap.time.bins
        ));
    }
    Ok(())
}

/// Sums `factor` consecutive bins into one (a coarser time axis over the same window).
fn coarsen(cap: &Capture, factor: usize, range: [usize; 2]) -> (Capture, [usize; 2]) {
    if factor <= 1 {
        return (cap.clone(), range);
    }
    let bins = cap.time.bins.div_ceil(factor);
    let time = TimeAxis {
        bins,
        bin_width_m: cap.time.bin_width_m * factor as f64,
        ..cap.time
    };
    let mut data = vec![0.0f32; cap.n_transients() * bins];
    use rayon::prelude::*;
    data.par_chunks_mut(bins)
        .zip(cap.data.par_chunks(cap.time.bins))
        .for_each(|(o, t)| {
            for (j, &v) in t.iter().enumerate().take(range[1]).skip(range[0]) {
                o[j / factor] += v;
            }
        });
    let mut out = cap.clone();
    out.time = time;
    out.data = data;
    (out, [range[0] / factor, range[1].div_ceil(factor)])
}

/// The default volume: the scan's extent in x, y (grid cells included) and the depths
/// the time window reaches.
pub fn auto_volume(
    cap: &Capture,
    frame: &WallFrame,
    bin_range: [usize; 2],
) -> Result<VolumeBox, FitError> {
    let geom = frame::pair_geometry(cap, frame);
    let mut min = [f64::INFINITY; 2];
    let mut max = [f64::NEG_INFINITY; 2];
    for p in cap.sensors.points.iter().chain(&cap.lasers.points) {
        let w = frame.to_wall(*p);
        for (a, c) in [w.x, w.y].into_iter().enumerate() {
            min[a] = min[a].min(c);
            max[a] = max[a].max(c);
        }
    }
    let mut pad = 0.0;
    if let Some([nx, ny]) = cap.sensors.grid {
        if nx > 1 {
            pad = (max[0] - min[0]) / (nx - 1) as f64 / 2.0;
        } else if ny > 1 {
            pad = (max[1] - min[1]) / (ny - 1) as f64 / 2.0;
        }
    }
    let span = (max[0] - min[0]).max(max[1] - min[1]).max(1e-3);
    for a in 0..2 {
        if max[a] - min[a] < 1e-9 {
            min[a] -= span / 2.0;
            max[a] += span / 2.0;
        }
        min[a] -= pad;
        max[a] += pad;
    }
    let off_min = geom
        .iter()
        .map(|g| g.offset_m)
        .fold(f64::INFINITY, f64::min);
    let off_max = geom
        .iter()
        .map(|g| g.offset_m + (g.l - g.s).length())
        .fold(0.0, f64::max);
    let t = cap.time;
    let z0 = ((t.t_start_m + bin_range[0] as f64 * t.bin_width_m - off_max) / 2.0).max(0.0);
    let z1 = (t.t_start_m + bin_range[1] as f64 * t.bin_width_m - off_min) / 2.0;
    if z1 <= z0 {
        return Err(FitError::Param {
            name: "bin_range",
            why: format!("the time window {bin_range:?} sees no depth in front of the wall"),
        });
    }
    Ok(VolumeBox {
        min: [min[0], min[1], z0],
        max: [max[0], max[1], z1],
    })
}

/// The number of path bins of `bin_m` of a light-cone/f-k cube: the window's last path
/// (or twice the box's depth), a multiple of 16.
fn cube_bins(
    capture: &Capture,
    frame: &WallFrame,
    range: [usize; 2],
    bbox: VolumeBox,
    bin_m: f64,
) -> usize {
    let t = capture.time;
    let geom = frame::pair_geometry(capture, frame);
    let off_min = geom
        .iter()
        .map(|g| g.offset_m)
        .fold(f64::INFINITY, f64::min);
    let path_hi = t.t_start_m + range[1] as f64 * t.bin_width_m - off_min;
    let path_hi = path_hi.max(2.0 * bbox.max[2]);
    ((path_hi / bin_m).ceil() as usize)
        .max(2)
        .next_multiple_of(16)
}

fn check_cube_memory(n: usize, m: usize) -> Result<(), FitError> {
    let bytes = 64 * (n as u128).pow(2) * m as u128;
    if bytes > MEMORY_LIMIT_BYTES {
        return Err(FitError::TooLarge {
            what: "the padded FFT cube",
            bytes,
            limit: MEMORY_LIMIT_BYTES,
        });
    }
    Ok(())
}

/// The native `n × n × m` volume of a cube method pooled onto `resolution` voxels in
/// `bbox` (maximum along depth for LCT and f-k, mean otherwise).
fn cube_to_box(
    cube: &frame::ConfocalCube,
    data: Vec<f32>,
    method: &'static str,
    resolution: [usize; 3],
    bbox: VolumeBox,
) -> Result<Volume, FitError> {
    let h = cube.pitch / 2.0;
    let native = Volume {
        dims: [cube.n, cube.n, cube.m],
        bbox: VolumeBox {
            min: [cube.x0 - h, cube.x0 - h, 0.0],
            max: [
                cube.x0 + (cube.n as f64 - 0.5) * cube.pitch,
                cube.x0 + (cube.n as f64 - 0.5) * cube.pitch,
                cube.m as f64 * cube.bin_m / 2.0,
            ],
        },
        data,
    };
    if method == "lct" || method == "fk" {
        native.resample_max_z(resolution, bbox)
    } else {
        // Backprojection's voxels are means over their depth, as Ψᵀ's linear
        // interpolation between bins is (max-pooling would sharpen peaks that FBP's
        // Laplacian then amplifies).
        native.resample(resolution, bbox)
    }
}

/// A confocal square-grid method in the light-cone/f-k frame: the capture binned to half
/// the voxel depth (`factor` bins), `transform` on the padded cube, and the native
/// `n × n × m` volume pooled onto `resolution` voxels in `bbox` ([`cube_to_box`]).
#[allow(clippy::too_many_arguments)]
fn fourier_volume(
    capture: &Capture,
    frame: &WallFrame,
    method: &'static str,
    range: [usize; 2],
    bbox: VolumeBox,
    factor: usize,
    resolution: [usize; 3],
    transform: &dyn Fn(&frame::ConfocalCube) -> Vec<f32>,
) -> Result<Volume, FitError> {
    let bin_m = capture.time.bin_width_m * factor as f64;
    let m = cube_bins(capture, frame, range, bbox, bin_m);
    check_cube_memory(capture.sensors.grid.map(|g| g[0]).unwrap_or(0), m)?;
    let cube = frame::confocal_cube(capture, frame, range, bin_m, m, method)?;
    let data = transform(&cube);
    cube_to_box(&cube, data, method, resolution, bbox)
}

/// The lattice of a confocal scan off the grid ([`gridding`]) and its transients
/// re-binned as for [`fourier_volume`] (`m` bins of `factor` source bins, point-major).
fn gridded_rows(
    capture: &Capture,
    frame: &WallFrame,
    method: &'static str,
    range: [usize; 2],
    bbox: VolumeBox,
    factor: usize,
    resolution: [usize; 3],
) -> Result<(Gridding, frame::ConfocalCube, Vec<f32>), FitError> {
    let xy = gridding::confocal_points(capture, frame)?;
    let voxel = (0..2)
        .map(|a| (bbox.max[a] - bbox.min[a]) / resolution[a] as f64)
        .fold(f64::INFINITY, f64::min);
    let grid = Gridding::new(&xy, &bbox, voxel)?;
    let bin_m = capture.time.bin_width_m * factor as f64;
    let m = cube_bins(capture, frame, range, bbox, bin_m);
    check_cube_memory(grid.n, m)?;
    let rows = frame::confocal_rows(capture, frame, range, bin_m, m, method)?;
    let cube = frame::ConfocalCube {
        n: grid.n,
        m,
        x0: grid.x0,
        pitch: grid.pitch,
        bin_m,
        data: Vec::new(),
    };
    Ok((grid, cube, rows))
}

/// Backprojection of a confocal scan off the grid: density-weighted resampling onto the
/// lattice, then the light-cone domain ([`gridding`]).
fn gridded_backprojection(
    capture: &Capture,
    frame: &WallFrame,
    method: &'static str,
    range: [usize; 2],
    bbox: VolumeBox,
    factor: usize,
    resolution: [usize; 3],
) -> Result<Volume, FitError> {
    let (grid, mut cube, rows) =
        gridded_rows(capture, frame, method, range, bbox, factor, resolution)?;
    cube.data = grid.spread(&rows, cube.m, Some(&grid.cell_weight));
    let data = fourier::light_cone_backprojection(&cube);
    cube_to_box(&cube, data, method, resolution, bbox)
}

/// Which Ψ Poisson-TV runs on ([`PsiAlgorithm`], `Auto` resolved).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Psi {
    Exact,
    LightCone,
    Gridded,
}

/// The Ψ of [`PsiAlgorithm`] for `cap`: `Auto` takes the light-cone Ψ on confocal square
/// grids and the gridded one on other confocal scans, when the falloff is the default
/// and no jitter is folded in.
fn choose_psi(cap: &Capture, params: &ReconParams) -> Result<Psi, FitError> {
    let square_grid = matches!(cap.sensors.grid, Some([a, b]) if a == b && a >= 2);
    let light_cone_model = cap.mode == CaptureMode::Confocal
        && params.falloff == Falloff::InverseSquare
        && params.jitter.is_none();
    let refuse = |method: &'static str, need: &'static str| {
        Err(FitError::Unsupported {
            method,
            need,
            got: format!(
                "is {:?} with grid {:?}, falloff {:?}, jitter {}",
                cap.mode,
                cap.sensors.grid,
                params.falloff,
                if params.jitter.is_some() {
                    "set"
                } else {
                    "none"
                }
            ),
        })
    };
    match params.psi {
        PsiAlgorithm::Exact => Ok(Psi::Exact),
        PsiAlgorithm::Auto if light_cone_model && square_grid => Ok(Psi::LightCone),
        PsiAlgorithm::Auto if light_cone_model => Ok(Psi::Gridded),
        PsiAlgorithm::Auto => Ok(Psi::Exact),
        PsiAlgorithm::LightCone if light_cone_model && square_grid => Ok(Psi::LightCone),
        PsiAlgorithm::LightCone => refuse(
            "poisson-tv with psi = light_cone",
            "a confocal square grid, falloff inverse_square and no jitter",
        ),
        PsiAlgorithm::Gridded if light_cone_model => Ok(Psi::Gridded),
        PsiAlgorithm::Gridded => refuse(
            "poisson-tv with psi = gridded",
            "a confocal capture, falloff inverse_square and no jitter",
        ),
    }
}

/// Reconstructs the hidden volume from `capture` with `method`.
///
/// `progress(done, total)` is called as work completes (per iteration for Poisson-TV).
/// LCT and f-k need a confocal square grid; the other methods take any scan pattern.
pub fn reconstruct(
    capture: &Capture,
    method: Method,
    params: &ReconParams,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Volume, FitError> {
    reconstruct_with_report(capture, method, params, progress).map(|(v, _)| v)
}

/// [`reconstruct`], also returning the Poisson-TV solver's report (objective per
/// iteration) when `method` is [`Method::PoissonTv`].
pub fn reconstruct_with_report(
    capture: &Capture,
    method: Method,
    params: &ReconParams,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Volume, Option<SolveReport>), FitError> {
    check_capture(capture)?;
    let range = params.bin_range.unwrap_or([0, capture.time.bins]);
    if range[0] >= range[1] || range[1] > capture.time.bins {
        return Err(FitError::Param {
            name: "bin_range",
            why: format!(
                "{range:?} is empty or past the capture's {} bins",
                capture.time.bins
            ),
        });
    }
    if params.resolution.contains(&0) {
        return Err(FitError::Param {
            name: "resolution",
            why: format!("{:?} has an empty axis", params.resolution),
        });
    }
    let frame = WallFrame::from_capture(capture)?;
    let bbox = match params.volume {
        Some(b) => {
            b.validate()?;
            b
        }
        None => auto_volume(capture, &frame, range)?,
    };
    let dz = (bbox.max[2] - bbox.min[2]) / params.resolution[2] as f64;
    let factor = match params.time_downsample {
        Some(0) => {
            return Err(FitError::Param {
                name: "time_downsample",
                why: "must be at least 1".into(),
            })
        }
        Some(f) => f,
        None => ((dz / capture.time.bin_width_m).floor() as usize).max(1),
    };
    progress(0, 1);
    // A confocal-grid method in the light-cone/f-k frame, by its cube transform.
    let on_cube = |transform: &dyn Fn(&frame::ConfocalCube) -> Vec<f32>| {
        fourier_volume(
            capture,
            &frame,
            method.name(),
            range,
            bbox,
            factor,
            params.resolution,
            transform,
        )
    };
    let out = match method {
        Method::Bp | Method::Fbp => {
            let light_cone = || on_cube(&fourier::light_cone_backprojection);
            let gridded = || {
                gridded_backprojection(
                    capture,
                    &frame,
                    method.name(),
                    range,
                    bbox,
                    factor,
                    params.resolution,
                )
            };
            let fourier = match params.backprojection {
                BpAlgorithm::Exact => None,
                BpAlgorithm::LightCone => Some(light_cone()?),
                BpAlgorithm::Gridded => Some(gridded()?),
                // Any capture LCT could take goes the fast way, any other confocal one
                // through the lattice; the rest (non-confocal) voxel by voxel.
                BpAlgorithm::Auto => match light_cone() {
                    Ok(v) => Some(v),
                    Err(FitError::Unsupported { .. }) => match gridded() {
                        Ok(v) => Some(v),
                        Err(FitError::Unsupported { .. }) => None,
                        Err(e) => return Err(e),
                    },
                    Err(e) => return Err(e),
                },
            };
            let mut vol = match fourier {
                Some(v) => v,
                None => {
                    let (cap, r) = coarsen(capture, factor, range);
                    let op = Operator::with_frame(
                        &cap,
                        frame,
                        params.resolution,
                        bbox,
                        Falloff::None,
                        None,
                        r,
                    )?;
                    Volume {
                        dims: params.resolution,
                        bbox,
                        data: backprojection::backproject(&op, &cap.data),
                    }
                }
            };
            if method == Method::Fbp {
                backprojection::laplacian_z(&mut vol);
            }
            (vol, None)
        }
        Method::Lct | Method::Fk => {
            if method == Method::Lct && !(params.lct_snr.is_finite() && params.lct_snr > 0.0) {
                return Err(FitError::Param {
                    name: "lct_snr",
                    why: format!("must be positive, got {}", params.lct_snr),
                });
            }
            let snr = params.lct_snr;
            let lct = |c: &frame::ConfocalCube| fourier::lct(c, snr);
            let transform: &dyn Fn(&frame::ConfocalCube) -> Vec<f32> = if method == Method::Lct {
                &lct
            } else {
                &fourier::fk
            };
            (on_cube(transform)?, None)
        }
        Method::PoissonTv if choose_psi(capture, params)? == Psi::Gridded => {
            let fast = poisson_tv_gridded(capture, &frame, range, bbox, factor, params, progress);
            match fast {
                Ok(out) => out,
                // A volume too shallow for the light-cone Ψ's resampling.
                Err(FitError::Unsupported { .. }) if params.psi == PsiAlgorithm::Auto => {
                    poisson_tv_exact(capture, frame, range, bbox, factor, params, progress)?
                }
                Err(e) => return Err(e),
            }
        }
        Method::PoissonTv if choose_psi(capture, params)? == Psi::LightCone => {
            let fast =
                poisson_tv_light_cone(capture, &frame, range, bbox, factor, params, progress);
            match fast {
                Ok(out) => out,
                // A confocal square grid that is not regular enough for the cube.
                Err(FitError::Unsupported { .. }) if params.psi == PsiAlgorithm::Auto => {
                    poisson_tv_exact(capture, frame, range, bbox, factor, params, progress)?
                }
                Err(e) => return Err(e),
            }
        }
        Method::PoissonTv => {
            poisson_tv_exact(capture, frame, range, bbox, factor, params, progress)?
        }
        Method::Pf => {
            let vol = phasor::phasor_field(
                capture,
                &frame,
                range,
                bbox,
                params.resolution,
                &params.phasor,
                progress,
            )?;
            (vol, None)
        }
    };
    progress(1, 1);
    Ok(out)
}

/// Eq. S23 with `op` on `tau` with the λ rule, iterations and background (per bin of
/// `factor` source bins) of `params`.
fn run_poisson_tv(
    op: &dyn LinearModel,
    tau: &[f32],
    params: &ReconParams,
    factor: usize,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Vec<f32>, SolveReport), FitError> {
    let settings = PoissonTvSettings {
        lambda: params.tv_lambda,
        bias: params.bias * factor as f64,
        max_iters: params.iterations,
        rel_tol: params.rel_tol,
        tv_iters: params.tv_iters,
    };
    match params.lambda_rule {
        LambdaRule::Fixed => poisson_tv::solve(op, tau, &settings, progress),
        LambdaRule::CrossValidation => poisson_tv::solve_cv_lambda(
            op,
            tau,
            &settings,
            &LambdaSearch::default(),
            params.seed,
            progress,
        ),
    }
}

/// [`Method::PoissonTv`] with the exact [`Operator`] on the (coarsened) capture.
fn poisson_tv_exact(
    capture: &Capture,
    frame: WallFrame,
    range: [usize; 2],
    bbox: VolumeBox,
    factor: usize,
    params: &ReconParams,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Volume, Option<SolveReport>), FitError> {
    let (cap, r) = coarsen(capture, factor, range);
    let op = Operator::with_frame(
        &cap,
        frame,
        params.resolution,
        bbox,
        params.falloff,
        params.jitter.as_ref(),
        r,
    )?;
    let (f, rep) = run_poisson_tv(&op, &cap.data, params, factor, progress)?;
    let vol = Volume {
        dims: params.resolution,
        bbox,
        data: f,
    };
    Ok((vol, Some(rep)))
}

/// [`Method::PoissonTv`] with the fast [`ConfocalOperator`] on the confocal cube (bins of
/// `factor` source bins), pooled onto `resolution` voxels in `bbox` by the mean. The
/// cube's modelled bins are those that every transient's window covers completely.
fn poisson_tv_light_cone(
    capture: &Capture,
    frame: &WallFrame,
    range: [usize; 2],
    bbox: VolumeBox,
    factor: usize,
    params: &ReconParams,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Volume, Option<SolveReport>), FitError> {
    let result = std::sync::Mutex::new(None);
    let solve_cube = |cube: &frame::ConfocalCube| -> Vec<f32> {
        let run = || {
            let op = light_cone_psi(capture, frame, range, bbox, cube, params)?;
            run_poisson_tv(&op, &cube.data, params, factor, progress)
        };
        let (f, rep) = match run() {
            Ok((f, rep)) => (f, Ok(rep)),
            Err(e) => (vec![0.0; cube.data.len()], Err(e)),
        };
        *result.lock().unwrap_or_else(|e| e.into_inner()) = Some(rep);
        f
    };
    let vol = fourier_volume(
        capture,
        frame,
        Method::PoissonTv.name(),
        range,
        bbox,
        factor,
        params.resolution,
        &solve_cube,
    )?;
    let rep = result
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .ok_or_else(|| FitError::Param {
            name: "psi",
            why: "the light-cone solve did not run".into(),
        })??;
    Ok((vol, Some(rep)))
}

/// The light-cone Ψ on `cube`'s grid for Poisson-TV: the bins that every transient's
/// window covers completely, the box's depths. `Unsupported` under
/// [`PsiAlgorithm::Auto`] for a box shallower than a quarter of the window.
fn light_cone_psi(
    capture: &Capture,
    frame: &WallFrame,
    range: [usize; 2],
    bbox: VolumeBox,
    cube: &frame::ConfocalCube,
    params: &ReconParams,
) -> Result<ConfocalOperator, FitError> {
    let (off_min, off_max) = frame::pair_geometry(capture, frame)
        .iter()
        .fold((f64::INFINITY, 0.0f64), |a, g| {
            (a.0.min(g.offset_m), a.1.max(g.offset_m))
        });
    let t = capture.time;
    let bin_m = cube.bin_m;
    let lo = ((t.t_start_m + range[0] as f64 * t.bin_width_m - off_min) / bin_m).ceil();
    let hi = ((t.t_start_m + range[1] as f64 * t.bin_width_m - off_max) / bin_m).floor();
    let lo = (lo.max(0.0) as usize).min(cube.m);
    let hi = (hi.max(0.0) as usize).min(cube.m);
    // The voxels: the box's depths (sample t covers [t, t+1)·bin/2).
    let z0 = ((2.0 * bbox.min[2] / cube.bin_m).floor().max(0.0) as usize).min(cube.m - 1);
    let z1 = ((2.0 * bbox.max[2] / cube.bin_m).ceil().max(0.0) as usize).min(cube.m);
    // The resampling's accuracy is measured from depth sample m/4 on
    // (tests/confocal_op.rs); shallower boxes take the exact Ψ unless asked.
    if params.psi == PsiAlgorithm::Auto && 4 * z0 < cube.m {
        return Err(FitError::Unsupported {
            method: "poisson-tv with the light-cone Ψ",
            need: "a volume starting at least a quarter of the time window deep",
            got: format!("starts at depth sample {z0} of {}", cube.m),
        });
    }
    ConfocalOperator::new(cube.n, cube.m, [cube.x0, cube.pitch, cube.bin_m], [lo, hi])?
        .with_depth_range([z0, z1.max(z0 + 1)])
}

/// [`Method::PoissonTv`] with the [`GriddedOperator`] (a confocal scan off the grid): the
/// scan points' transients re-binned to `factor` source bins, the volume on the lattice's
/// cube pooled onto `resolution` voxels in `bbox` by the mean.
fn poisson_tv_gridded(
    capture: &Capture,
    frame: &WallFrame,
    range: [usize; 2],
    bbox: VolumeBox,
    factor: usize,
    params: &ReconParams,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Volume, Option<SolveReport>), FitError> {
    let method = Method::PoissonTv.name();
    let (grid, cube, rows) = gridded_rows(
        capture,
        frame,
        method,
        range,
        bbox,
        factor,
        params.resolution,
    )?;
    let op = GriddedOperator::new(
        light_cone_psi(capture, frame, range, bbox, &cube, params)?,
        grid,
    )?;
    let (f, rep) = run_poisson_tv(&op, &rows, params, factor, progress)?;
    let vol = cube_to_box(&cube, f, method, params.resolution, bbox)?;
    Ok((vol, Some(rep)))
}
