//! Phasor-field reconstruction (Liu et al., "Non-line-of-sight imaging using phasor-field
//! virtual wave optics", Nature 2019), with the fast Rayleigh–Sommerfeld form of Liu,
//! Guillén, La Manna, Buttafava, Velten ("Phasor field diffraction based reconstruction
//! for fast non-line-of-sight imaging systems", Nat. Commun. 2020).
//!
//! The pipeline, in the [`WallFrame`] (time is optical path length in metres):
//!
//! 1. The virtual wave v(t) = e^{iΩt}·e^{−t²/2σ²}, Ω = 2π/λ_v, σ = cycles·λ_v/6 (its ±3σ
//!    envelope holds `cycles` periods: y-tal's convention), is convolved along time with
//!    every transient in the frequency domain, where only the band ω_m ∈ Ω ± 3/σ of the
//!    DFT is kept: P_k(ω_m) = V(ω_m)/T · Ĥ_k(ω_m), Ĥ_k(ω) = Σ_j H_k\[j\] e^{−iω τ_kj}, with
//!    τ_kj the wall-to-wall path of bin j (device legs removed by the phase), T the DFT
//!    period and V(ω) = √(2π)σ e^{−σ²(ω−Ω)²/2} (so Σ_m P_k(ω_m) e^{iω_m τ} = (H_k ∗ v)(τ)).
//! 2. Each frequency's wall field is propagated to every depth plane by the
//!    Rayleigh–Sommerfeld diffraction integral (RSD, without its obliquity factor, as in
//!    y-tal): U(x) = Σ_k P_k(ω) e^{iω(|l_k−x| + |x−s_k|)} / (|l_k−x|·|x−s_k|).
//! 3. The intensity is I(x) = |Σ_m U_m(x)|² (the virtual camera's image at t = 0).
//!
//! Two ways to compute step 2:
//! - **RSD by FFT** ([`PfAlgorithm::Rsd`]) for a confocal or single-laser capture whose
//!   sensors form a planar regular grid with one pitch p on both axes: on a plane at depth
//!   z the sum over the grid is a 2-D convolution with the kernel K(r) = e^{2iωd}/d²
//!   (confocal: both legs |x−s|) or e^{iωd}/d (single laser; the laser leg
//!   e^{iω|l−x|}/|l−x| multiplies the result), d = √(|r|² + z²), done by zero-padded FFTs.
//!   The kernel is even in both lateral axes, so its 2-D DFT is formed from one quadrant
//!   by M/2+1 row and M/2+1 column FFTs; for a confocal capture the sum over frequencies
//!   is taken in the Fourier domain, so each plane needs one inverse FFT.
//! - **Direct** ([`PfAlgorithm::Direct`]), any capture: the filtered transient
//!   g_k(τ) = Σ_m P_k(ω_m) e^{iω_m τ} is tabulated on a fine grid of τ (one inverse FFT per
//!   transient, step ≤ λ_v/32) and backprojected voxel by voxel, exactly summing over
//!   every transient (laser point, sensor point): I(x) = |Σ_k g_k(|l_k−x|+|x−s_k|) /
//!   (|l_k−x||x−s_k|)|², with linear interpolation of g_k between table samples
//!   (amplitude error ≤ (π/32)²/2 ≈ 0.5 % at λ_v).

use crate::frame::{self, GridLayout, PairGeom, WallFrame};
use crate::volume::{Volume, VolumeBox};
use crate::{FitError, MEMORY_LIMIT_BYTES};
use nlos_core::{Capture, CaptureMode, DVec3};
use rayon::prelude::*;
use rustfft::num_complex::{Complex32, Complex64};
use rustfft::{Fft, FftPlanner};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Parameters of [`Method::Pf`](crate::Method::Pf) (`ReconParams::phasor`).
///
/// ```json
/// "phasor": { "wavelength_m": 0.044, "cycles": 4, "algorithm": "auto" }
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhasorParams {
    /// Virtual wavelength λ_v in metres of optical path; `None`: 4 × the scan spacing
    /// (y-tal's `pf.solve` has no default; tools/ytal_compare.py and its docs use 4 ×
    /// the pitch). Must be at least twice the scan spacing (the wall must sample the
    /// virtual wave at its Nyquist rate, Liu et al. 2019).
    pub wavelength_m: Option<f64>,
    /// Number of cycles of the virtual wave: σ = cycles·λ_v/6.
    pub cycles: f64,
    /// How the field is propagated from the wall to the voxels.
    pub algorithm: PfAlgorithm,
}

impl PhasorParams {
    /// Whether these are the defaults (then `ReconParams` leaves them out of its JSON).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl Default for PhasorParams {
    fn default() -> Self {
        Self {
            wavelength_m: None,
            cycles: 4.0,
            algorithm: PfAlgorithm::Auto,
        }
    }
}

/// The propagation behind [`Method::Pf`](crate::Method::Pf).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PfAlgorithm {
    /// RSD by FFT whenever it applies (confocal or single-laser capture on a planar
    /// regular grid), direct otherwise.
    #[default]
    Auto,
    /// The fast RSD (Liu et al. 2020): per frequency and depth plane a 2-D convolution by
    /// FFT; refused with [`FitError::Unsupported`] where it does not apply.
    Rsd,
    /// The phasor-field backprojection voxel by voxel (any capture).
    Direct,
}

/// The virtual wave's band on the DFT of the time window.
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualWave {
    /// λ_v, metres of path.
    pub wavelength_m: f64,
    pub cycles: f64,
    /// Envelope σ = cycles·λ_v/6, metres of path.
    pub sigma_m: f64,
    /// DFT length N and period T = N × bin width (metres of path).
    pub dft_len: usize,
    pub period_m: f64,
    /// First (signed) DFT index of the band; the band is `first ..= first + weights.len() - 1`.
    pub first: i64,
    /// V(ω_m)/T for each frequency of the band.
    pub weights: Vec<f64>,
}

impl VirtualWave {
    /// The band ω_m = 2πm/T, m = round(T/λ_v ∓ 3T/(2πσ)) (y-tal's `gaussian_package_filter`),
    /// on a DFT of at least `min_len` bins of `bin_m` spanning at least `min_period_m`.
    pub fn new(
        wavelength_m: f64,
        cycles: f64,
        bin_m: f64,
        min_len: usize,
        min_period_m: f64,
    ) -> Result<Self, FitError> {
        let sigma_m = cycles * wavelength_m / 6.0;
        let want = (min_period_m / bin_m).ceil().max(min_len as f64).max(2.0);
        if !want.is_finite() || want > 1e9 {
            return Err(FitError::Param {
                name: "phasor.cycles",
                why: format!("a pulse of σ = {sigma_m:.3e} m needs a DFT of {want:.3e} bins"),
            });
        }
        let dft_len = fft_size(want as usize);
        let period_m = dft_len as f64 * bin_m;
        let centre = period_m / wavelength_m;
        let spread = period_m / (2.0 * std::f64::consts::PI * sigma_m);
        let first = (centre - 3.0 * spread).round() as i64;
        let last = (centre + 3.0 * spread).round() as i64;
        if 2 * last >= dft_len as i64 {
            return Err(FitError::Param {
                name: "phasor.wavelength_m",
                why: format!(
                    "the virtual wave's band (λ_v = {wavelength_m:.4} m, {cycles} cycles) reaches \
                     wavelength {:.4} m, below twice the bin width ({:.4} m): shorten the \
                     bins or take a longer wavelength or more cycles",
                    period_m / last as f64,
                    bin_m
                ),
            });
        }
        let omega_c = 2.0 * std::f64::consts::PI / wavelength_m;
        let norm = (2.0 * std::f64::consts::PI).sqrt() * sigma_m / period_m;
        let weights = (first..=last)
            .map(|m| {
                let dw = 2.0 * std::f64::consts::PI * m as f64 / period_m - omega_c;
                norm * (-0.5 * sigma_m * sigma_m * dw * dw).exp()
            })
            .collect();
        Ok(Self {
            wavelength_m,
            cycles,
            sigma_m,
            dft_len,
            period_m,
            first,
            weights,
        })
    }

    /// Angular frequency (radians per metre of path) of band entry `i`.
    pub fn omega(&self, i: usize) -> f64 {
        2.0 * std::f64::consts::PI * (self.first + i as i64) as f64 / self.period_m
    }

    /// Spacing of the band's angular frequencies.
    pub fn d_omega(&self) -> f64 {
        2.0 * std::f64::consts::PI / self.period_m
    }

    pub fn len(&self) -> usize {
        self.weights.len()
    }

    pub fn is_empty(&self) -> bool {
        self.weights.is_empty()
    }
}

/// The smallest even n ≥ `min` whose only prime factors are 2, 3 and 5 (fast for rustfft).
fn fft_size(min: usize) -> usize {
    let mut n = min.max(2);
    loop {
        if n.is_multiple_of(2) {
            let mut r = n;
            for p in [2, 3, 5] {
                while r.is_multiple_of(p) {
                    r /= p;
                }
            }
            if r == 1 {
                return n;
            }
        }
        n += 1;
    }
}

/// How the RSD convolution applies to a capture: the sensor grid, whether the laser
/// leg is the sensor leg (confocal) or one fixed point.
struct RsdCase {
    grid: GridLayout,
    laser: Option<DVec3>,
}

/// Whether the fast RSD applies: a confocal or single-laser capture whose sensors form a
/// regular grid with one pitch on both axes, lying in the wall plane.
fn rsd_case(cap: &Capture, frame: &WallFrame, geom: &[PairGeom]) -> Result<RsdCase, FitError> {
    const METHOD: &str = "pf with the RSD convolution";
    let laser = match cap.mode {
        CaptureMode::Confocal => None,
        CaptureMode::SingleLaser => Some(geom[0].l),
        CaptureMode::Exhaustive => {
            return Err(FitError::Unsupported {
                method: METHOD,
                need: "a confocal or single-laser capture",
                got: "is exhaustive (several lasers × sensors)".into(),
            })
        }
    };
    let grid = frame::regular_grid(&cap.sensors, frame, METHOD)?;
    if let Some((k, g)) = geom
        .iter()
        .enumerate()
        .find(|(_, g)| g.s.z.abs() > 1e-3 * grid.pitch)
    {
        return Err(FitError::Unsupported {
            method: METHOD,
            need: "scan points in one plane",
            got: format!("has sensor {k} {:.3e} m off the wall plane", g.s.z),
        });
    }
    Ok(RsdCase { grid, laser })
}

/// Median distance from each point to its nearest other point (0 for fewer than two
/// distinct points): the scan spacing of a point list (the pitch, for a grid).
fn median_spacing(pts: &[DVec3]) -> f64 {
    let mut sorted: Vec<DVec3> = pts.to_vec();
    sorted.sort_by(|a, b| a.x.total_cmp(&b.x));
    let mut nn: Vec<f64> = (0..sorted.len())
        .into_par_iter()
        .map(|i| {
            let p = sorted[i];
            let mut best = f64::INFINITY;
            for q in sorted[i + 1..].iter() {
                if q.x - p.x >= best {
                    break;
                }
                let d = (*q - p).length();
                if d > 0.0 {
                    best = best.min(d);
                }
            }
            for q in sorted[..i].iter().rev() {
                if p.x - q.x >= best {
                    break;
                }
                let d = (*q - p).length();
                if d > 0.0 {
                    best = best.min(d);
                }
            }
            best
        })
        .filter(|d| d.is_finite())
        .collect();
    if nn.is_empty() {
        return 0.0;
    }
    nn.sort_by(f64::total_cmp);
    nn[nn.len() / 2]
}

/// The scan spacing that λ_v is checked against: the sensor grid's pitch, else the
/// median nearest-neighbour distance of the sensor points (the detection aperture, where
/// the virtual wave is sampled; the laser points of an exhaustive capture act as separate
/// virtual sources and are not checked).
fn scan_spacing(cap: &Capture, frame: &WallFrame, grid: Option<&GridLayout>) -> f64 {
    if let Some(g) = grid {
        return g.pitch;
    }
    let wall: Vec<DVec3> = cap
        .sensors
        .points
        .iter()
        .map(|&q| frame.to_wall(q))
        .collect();
    median_spacing(&wall)
}

fn check_bytes(what: &'static str, bytes: u128) -> Result<(), FitError> {
    if bytes > MEMORY_LIMIT_BYTES {
        return Err(FitError::TooLarge {
            what,
            bytes,
            limit: MEMORY_LIMIT_BYTES,
        });
    }
    Ok(())
}

/// Distance from `p` to the axis-aligned box `b`.
fn box_distance(p: DVec3, b: &VolumeBox) -> f64 {
    let d = DVec3::new(
        (b.min[0] - p.x).max(p.x - b.max[0]).max(0.0),
        (b.min[1] - p.y).max(p.y - b.max[1]).max(0.0),
        (b.min[2] - p.z).max(p.z - b.max[2]).max(0.0),
    );
    d.length()
}

/// [`Method::Pf`](crate::Method::Pf): the phasor-field volume over `bbox` at
/// `resolution`, from the bins `range` of `cap` (all at their own width; `time_downsample`
/// does not apply: summing bins would low-pass the band).
///
/// `progress(done, total)` counts depth planes (RSD) or voxel columns (direct).
pub fn phasor_field(
    cap: &Capture,
    frame: &WallFrame,
    range: [usize; 2],
    bbox: VolumeBox,
    resolution: [usize; 3],
    params: &PhasorParams,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Volume, FitError> {
    let geom = frame::pair_geometry(cap, frame);
    let case = match params.algorithm {
        PfAlgorithm::Direct => None,
        PfAlgorithm::Rsd => Some(rsd_case(cap, frame, &geom)?),
        PfAlgorithm::Auto => match rsd_case(cap, frame, &geom) {
            Ok(c) => Some(c),
            Err(FitError::Unsupported { .. }) => None,
            Err(e) => return Err(e),
        },
    };
    if !(params.cycles.is_finite() && params.cycles > 0.0) {
        return Err(FitError::Param {
            name: "phasor.cycles",
            why: format!("must be a positive number, got {}", params.cycles),
        });
    }
    let spacing = scan_spacing(cap, frame, case.as_ref().map(|c| &c.grid));
    let wavelength = match params.wavelength_m {
        Some(w) if !(w.is_finite() && w > 0.0) => {
            return Err(FitError::Param {
                name: "phasor.wavelength_m",
                why: format!("must be a positive number of metres, got {w}"),
            })
        }
        Some(w) => w,
        None if spacing > 0.0 => 4.0 * spacing,
        None => {
            return Err(FitError::Param {
                name: "phasor.wavelength_m",
                why: "the scan has no spacing to derive the default (4 × spacing) from; \
                      give the wavelength"
                    .into(),
            })
        }
    };
    if wavelength < 2.0 * spacing * (1.0 - 1e-9) {
        return Err(FitError::Param {
            name: "phasor.wavelength_m",
            why: format!(
                "{wavelength:.4} m is below twice the scan spacing ({spacing:.4} m): the wall \
                 samples the virtual wave below its Nyquist rate (Liu et al. 2019 need \
                 spacing ≤ λ_v/2)"
            ),
        });
    }
    let vox = Volume {
        dims: resolution,
        bbox,
        data: Vec::new(),
    };
    if vox.centre(2, 0) <= 0.0 {
        return Err(FitError::Param {
            name: "volume",
            why: format!(
                "phasor fields need voxels in front of the wall (depth > 0); the first \
                 voxel centre is at z = {:.4} m",
                vox.centre(2, 0)
            ),
        });
    }

    // The DFT period T must hold every path difference between a voxel's path and a data
    // sample, plus 4σ of the pulse, so the periodic band sum never wraps (step 1).
    let t = cap.time;
    let (off_min, off_max) = geom.iter().fold((f64::INFINITY, 0.0f64), |a, g| {
        (a.0.min(g.offset_m), a.1.max(g.offset_m))
    });
    let data_lo = t.bin_centre_m(range[0]) - off_max;
    let data_hi = t.bin_centre_m(range[1] - 1) - off_min;
    let corners: Vec<DVec3> = (0..8)
        .map(|c| {
            DVec3::new(
                if c & 1 == 0 { bbox.min[0] } else { bbox.max[0] },
                if c & 2 == 0 { bbox.min[1] } else { bbox.max[1] },
                if c & 4 == 0 { bbox.min[2] } else { bbox.max[2] },
            )
        })
        .collect();
    let (need_lo, need_hi) = geom.iter().fold((f64::INFINITY, 0.0f64), |a, g| {
        let lo = box_distance(g.l, &bbox) + box_distance(g.s, &bbox);
        let hi = corners
            .iter()
            .map(|&c| (g.l - c).length() + (c - g.s).length())
            .fold(0.0, f64::max);
        (a.0.min(lo), a.1.max(hi))
    });
    let sigma = params.cycles * wavelength / 6.0;
    let min_period = (need_hi - data_lo).max(data_hi - need_lo) + 4.0 * sigma;
    let wave = VirtualWave::new(
        wavelength,
        params.cycles,
        t.bin_width_m,
        range[1] - range[0],
        min_period,
    )?;
    let spectra = wall_spectra(cap, &geom, range, &wave)?;
    match case {
        Some(c) => rsd_volume(&c, &spectra, &wave, bbox, resolution, progress),
        None => direct_volume(
            cap.mode,
            &geom,
            &spectra,
            &wave,
            [need_lo, need_hi],
            vox,
            progress,
        ),
    }
}

/// Step 1: the band of every transient's spectrum times the virtual wave,
/// `out[k·nf + i] = P_k(ω_i)` (module docs).
fn wall_spectra(
    cap: &Capture,
    geom: &[PairGeom],
    range: [usize; 2],
    wave: &VirtualWave,
) -> Result<Vec<Complex32>, FitError> {
    let nf = wave.len();
    let n = wave.dft_len;
    let ntr = cap.n_transients();
    check_bytes(
        "the phasor-field wall spectra",
        8 * ntr as u128 * nf as u128,
    )?;
    let fft = FftPlanner::<f32>::new().plan_fft_forward(n);
    let scratch_len = fft.get_inplace_scratch_len();
    let zero = Complex32::new(0.0, 0.0);
    let t = cap.time;
    let mut out = vec![zero; ntr * nf];
    out.par_chunks_mut(nf).enumerate().for_each_init(
        || (vec![zero; n], vec![zero; scratch_len]),
        |(buf, scratch), (k, row)| {
            buf.fill(zero);
            let tr = cap.transient(k);
            for (b, &v) in buf.iter_mut().zip(&tr[range[0]..range[1]]) {
                b.re = v;
            }
            fft.process_with_scratch(buf, scratch);
            // Bin j' of the window is at wall-to-wall path t0 + j'·bin, so
            // Ĥ(ω_m) = e^{−iω_m t0} · DFT[m] (ω_m·bin = 2πm/N).
            let t0 = t.bin_centre_m(range[0]) - geom[k].offset_m;
            for (i, r) in row.iter_mut().enumerate() {
                let m = (wave.first + i as i64).rem_euclid(n as i64) as usize;
                let x = buf[m];
                let phase = Complex64::from_polar(wave.weights[i], -wave.omega(i) * t0);
                let v = Complex64::new(x.re as f64, x.im as f64) * phase;
                *r = Complex32::new(v.re as f32, v.im as f32);
            }
        },
    );
    Ok(out)
}

/// Which kernel a plane convolution uses: confocal e^{2iωd}/d², or one leg e^{iωd}/d.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Legs {
    Confocal,
    One,
}

impl Legs {
    fn factor(self) -> f64 {
        match self {
            Legs::Confocal => 2.0,
            Legs::One => 1.0,
        }
    }

    /// K at distance d for ω: e^{icωd}/d^c, c = 2 (confocal) or 1.
    fn kernel(self, omega: f64, d: f64) -> Complex64 {
        let c = self.factor();
        Complex64::from_polar(1.0 / d.powi(c as i32), c * omega * d)
    }
}

/// The zero-padded 2-D FFT convolution of an `nx × ny` field (pitch p) with an even
/// lateral kernel, evaluated on an `nox × noy` output window whose point (i, j) sits at
/// grid offset (i + ax, j + ay): out(i, j) = Σ_{jx,jy} f(jx, jy)·K((i+ax−jx)p, (j+ay−jy)p).
/// Arrays are `mx × my`, row-major (`[qx·my + qy]`).
pub(crate) struct PlaneConv {
    nx: usize,
    ny: usize,
    nox: usize,
    noy: usize,
    ax: i64,
    ay: i64,
    mx: usize,
    my: usize,
    fwd_x: Arc<dyn Fft<f32>>,
    fwd_y: Arc<dyn Fft<f32>>,
    inv_x: Arc<dyn Fft<f32>>,
    inv_y: Arc<dyn Fft<f32>>,
    scratch_len: usize,
    /// fold(q) = min(q, M − q): the quadrant index of a circular index.
    fold_x: Vec<usize>,
    fold_y: Vec<usize>,
}

/// Per-thread buffers of a [`PlaneConv`].
pub(crate) struct ConvScratch {
    row: Vec<Complex32>,
    col: Vec<Complex32>,
    half: Vec<Complex32>,
    fft: Vec<Complex32>,
}

impl PlaneConv {
    pub(crate) fn new(field: [usize; 2], window: [usize; 2], offset: [i64; 2]) -> Self {
        let size = |n: usize, no: usize, a: i64| {
            let reach = (a - n as i64 + 1).abs().max((a + no as i64 - 1).abs()) as usize;
            fft_size((n + no - 1).max(2 * reach))
        };
        let mx = size(field[0], window[0], offset[0]);
        let my = size(field[1], window[1], offset[1]);
        let mut planner = FftPlanner::<f32>::new();
        let (fwd_x, inv_x) = (planner.plan_fft_forward(mx), planner.plan_fft_inverse(mx));
        let (fwd_y, inv_y) = (planner.plan_fft_forward(my), planner.plan_fft_inverse(my));
        let scratch_len = [&fwd_x, &fwd_y, &inv_x, &inv_y]
            .iter()
            .map(|p| p.get_inplace_scratch_len())
            .max()
            .unwrap_or(0);
        let fold = |m: usize| (0..m).map(|q| q.min(m - q)).collect();
        Self {
            nx: field[0],
            ny: field[1],
            nox: window[0],
            noy: window[1],
            ax: offset[0],
            ay: offset[1],
            mx,
            my,
            fwd_x,
            fwd_y,
            inv_x,
            inv_y,
            scratch_len,
            fold_x: fold(mx),
            fold_y: fold(my),
        }
    }

    fn len(&self) -> usize {
        self.mx * self.my
    }

    /// Quadrant size: (mx/2 + 1) × (my/2 + 1).
    fn quad(&self) -> (usize, usize) {
        (self.mx / 2 + 1, self.my / 2 + 1)
    }

    pub(crate) fn scratch(&self) -> ConvScratch {
        let zero = Complex32::new(0.0, 0.0);
        let (hx, hy) = self.quad();
        ConvScratch {
            row: vec![zero; self.my],
            col: vec![zero; self.mx],
            half: vec![zero; hx * hy],
            fft: vec![zero; self.scratch_len],
        }
    }

    /// Lateral offsets (in pitches) of the kernel quadrant entries: `(ix, iy)` for entry
    /// `ix·(my/2+1) + iy`.
    fn quad_offsets(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let (hx, hy) = self.quad();
        (0..hx).flat_map(move |ix| (0..hy).map(move |iy| (ix, iy)))
    }

    /// The 2-D DFT of the field, zero-padded: `out` (mx × my).
    fn forward_field(&self, field: &[Complex32], out: &mut [Complex32], s: &mut ConvScratch) {
        let zero = Complex32::new(0.0, 0.0);
        out.fill(zero);
        for jx in 0..self.nx {
            let row = &mut out[jx * self.my..(jx + 1) * self.my];
            row[..self.ny].copy_from_slice(&field[jx * self.ny..(jx + 1) * self.ny]);
            self.fwd_y.process_with_scratch(row, &mut s.fft);
        }
        for qy in 0..self.my {
            for qx in 0..self.mx {
                s.col[qx] = if qx < self.nx {
                    out[qx * self.my + qy]
                } else {
                    zero
                };
            }
            self.fwd_x.process_with_scratch(&mut s.col, &mut s.fft);
            for qx in 0..self.mx {
                out[qx * self.my + qy] = s.col[qx];
            }
        }
    }

    /// The kernel's 2-D DFT quadrant from its values on the quadrant of lateral offsets
    /// (`quad`, [`PlaneConv::quad_offsets`] order). The circular kernel is even in both
    /// axes, so its DFT is too: M/2+1 row FFTs of the even rows, then M/2+1 column FFTs
    /// of the even columns of the result. `quad` is overwritten with the DFT quadrant.
    fn kernel_spectrum(&self, quad: &mut [Complex32], s: &mut ConvScratch) {
        let (hx, hy) = self.quad();
        for ix in 0..hx {
            for (qy, r) in s.row.iter_mut().enumerate() {
                *r = quad[ix * hy + self.fold_y[qy]];
            }
            self.fwd_y.process_with_scratch(&mut s.row, &mut s.fft);
            s.half[ix * hy..(ix + 1) * hy].copy_from_slice(&s.row[..hy]);
        }
        for ky in 0..hy {
            for (qx, c) in s.col.iter_mut().enumerate() {
                *c = s.half[self.fold_x[qx] * hy + ky];
            }
            self.fwd_x.process_with_scratch(&mut s.col, &mut s.fft);
            for kx in 0..hx {
                quad[kx * hy + ky] = s.col[kx];
            }
        }
    }

    /// `acc += field_spectrum ⊙ kernel_spectrum` (the kernel's quadrant unfolded).
    fn multiply_add(&self, field: &[Complex32], kq: &[Complex32], acc: &mut [Complex32]) {
        let (_, hy) = self.quad();
        for qx in 0..self.mx {
            let krow = &kq[self.fold_x[qx] * hy..];
            let f = &field[qx * self.my..(qx + 1) * self.my];
            let a = &mut acc[qx * self.my..(qx + 1) * self.my];
            for qy in 0..self.my {
                a[qy] += f[qy] * krow[self.fold_y[qy]];
            }
        }
    }

    /// The inverse 2-D DFT of `spec` (destroyed), scaled by 1/(mx·my), on the output
    /// window: `out[i·noy + j]`.
    fn inverse_window(&self, spec: &mut [Complex32], out: &mut [Complex32], s: &mut ConvScratch) {
        for row in spec.chunks_exact_mut(self.my) {
            self.inv_y.process_with_scratch(row, &mut s.fft);
        }
        let scale = 1.0 / (self.mx * self.my) as f32;
        for j in 0..self.noy {
            let qy = (j as i64 + self.ay).rem_euclid(self.my as i64) as usize;
            for qx in 0..self.mx {
                s.col[qx] = spec[qx * self.my + qy];
            }
            self.inv_x.process_with_scratch(&mut s.col, &mut s.fft);
            for i in 0..self.nox {
                let qx = (i as i64 + self.ax).rem_euclid(self.mx as i64) as usize;
                out[i * self.noy + j] = s.col[qx] * scale;
            }
        }
    }

    /// One convolution of `field` with the kernel `legs` at depth `z` and frequency
    /// `omega` (pitch `pitch`): the fast RSD of one plane, for the tests.
    #[cfg(test)]
    pub(crate) fn propagate(
        &self,
        field: &[Complex32],
        legs: Legs,
        omega: f64,
        z: f64,
        pitch: f64,
    ) -> Vec<Complex32> {
        let mut s = self.scratch();
        let zero = Complex32::new(0.0, 0.0);
        let mut spec = vec![zero; self.len()];
        self.forward_field(field, &mut spec, &mut s);
        let mut kq: Vec<Complex32> = self
            .quad_offsets()
            .map(|(ix, iy)| {
                let d = (((ix * ix + iy * iy) as f64) * pitch * pitch + z * z).sqrt();
                let k = legs.kernel(omega, d);
                Complex32::new(k.re as f32, k.im as f32)
            })
            .collect();
        self.kernel_spectrum(&mut kq, &mut s);
        let mut acc = vec![zero; self.len()];
        self.multiply_add(&spec, &kq, &mut acc);
        let mut out = vec![zero; self.nox * self.noy];
        self.inverse_window(&mut acc, &mut out, &mut s);
        out
    }
}

/// Step 2 by the fast RSD: the native volume on the grid's lateral lattice (pitch p,
/// covering the box's voxel centres) at the box's voxel depths, then resampled onto the
/// requested voxels (the identity when they coincide, e.g. the default box at one voxel
/// per scan point).
fn rsd_volume(
    case: &RsdCase,
    spectra: &[Complex32],
    wave: &VirtualWave,
    bbox: VolumeBox,
    resolution: [usize; 3],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Volume, FitError> {
    let g = &case.grid;
    let p = g.pitch;
    let nf = wave.len();
    let target = Volume {
        dims: resolution,
        bbox,
        data: Vec::new(),
    };
    // Output lattice: x0 + (i + ax)·p covering the voxel centres (likewise y).
    let lattice = |a: usize, g0: f64| -> (i64, usize) {
        let lo = (target.centre(a, 0) - g0) / p;
        let hi = (target.centre(a, resolution[a] - 1) - g0) / p;
        let first = (lo + 1e-6).floor() as i64;
        let last = ((hi - 1e-6).ceil() as i64).max(first);
        (first, (last - first + 1) as usize)
    };
    let (ax, nox) = lattice(0, g.x0);
    let (ay, noy) = lattice(1, g.y0);
    let nz = resolution[2];
    let conv = PlaneConv::new([g.nx, g.ny], [nox, noy], [ax, ay]);
    let per_thread = 8 * (conv.len() as u128 * 2 + (nox * noy) as u128 * 4);
    check_bytes(
        "the phasor-field RSD spectra",
        8 * nf as u128 * conv.len() as u128
            + per_thread * rayon::current_num_threads() as u128
            + 4 * (nox * noy * nz) as u128,
    )?;
    let zero = Complex32::new(0.0, 0.0);

    // The wall field of each frequency on the grid, and its padded 2-D DFT.
    let mut field_spec = vec![zero; nf * conv.len()];
    field_spec
        .par_chunks_mut(conv.len())
        .enumerate()
        .for_each_init(
            || (conv.scratch(), vec![zero; g.nx * g.ny]),
            |(s, field), (i, out)| {
                for (f, &k) in field.iter_mut().zip(&g.order) {
                    *f = spectra[k * nf + i];
                }
                conv.forward_field(field, out, s);
            },
        );

    let legs = if case.laser.is_none() {
        Legs::Confocal
    } else {
        Legs::One
    };
    let (w0, dw) = (wave.omega(0), wave.d_omega());
    let done = AtomicU64::new(0);
    let planes: Vec<Vec<f32>> = (0..nz)
        .into_par_iter()
        .map_init(
            || {
                (
                    conv.scratch(),
                    vec![zero; conv.len()],
                    vec![zero; conv.len()],
                )
            },
            |(s, acc, tmp), iz| {
                let z = target.centre(2, iz);
                // Kernel quadrant e^{icω_m d}/d^c, stepped along m by e^{icΔω d}.
                let (mut kern, step): (Vec<Complex64>, Vec<Complex64>) = conv
                    .quad_offsets()
                    .map(|(ix, iy)| {
                        let d = (((ix * ix + iy * iy) as f64) * p * p + z * z).sqrt();
                        (
                            legs.kernel(w0, d),
                            Complex64::from_polar(1.0, legs.factor() * dw * d),
                        )
                    })
                    .unzip();
                let mut kq = vec![zero; kern.len()];
                let mut window = vec![zero; nox * noy];
                // Single laser: the laser leg e^{iω_m|l−x|}/|l−x| at each output point.
                let (mut lleg, lstep): (Vec<Complex64>, Vec<Complex64>) = match case.laser {
                    None => (Vec::new(), Vec::new()),
                    Some(l) => (0..nox * noy)
                        .map(|o| {
                            let x = DVec3::new(
                                g.x0 + (ax + (o / noy) as i64) as f64 * p,
                                g.y0 + (ay + (o % noy) as i64) as f64 * p,
                                z,
                            );
                            let r = (x - l).length();
                            (
                                Complex64::from_polar(1.0 / r, w0 * r),
                                Complex64::from_polar(1.0, dw * r),
                            )
                        })
                        .unzip(),
                };
                let mut sum = vec![Complex64::new(0.0, 0.0); lleg.len()];
                acc.fill(zero);
                for i in 0..nf {
                    for ((q, k), st) in kq.iter_mut().zip(kern.iter_mut()).zip(&step) {
                        *q = Complex32::new(k.re as f32, k.im as f32);
                        *k *= st;
                    }
                    conv.kernel_spectrum(&mut kq, s);
                    let fs = &field_spec[i * conv.len()..(i + 1) * conv.len()];
                    if legs == Legs::Confocal {
                        // Σ over frequencies in the Fourier domain (the inverse is linear).
                        conv.multiply_add(fs, &kq, acc);
                    } else {
                        tmp.fill(zero);
                        conv.multiply_add(fs, &kq, tmp);
                        conv.inverse_window(tmp, &mut window, s);
                        for ((a, u), (ll, ls)) in
                            sum.iter_mut().zip(&window).zip(lleg.iter_mut().zip(&lstep))
                        {
                            *a += Complex64::new(u.re as f64, u.im as f64) * *ll;
                            *ll *= ls;
                        }
                    }
                }
                let plane: Vec<f32> = if legs == Legs::Confocal {
                    conv.inverse_window(acc, &mut window, s);
                    window.iter().map(|u| u.norm_sqr()).collect()
                } else {
                    sum.iter().map(|u| u.norm_sqr() as f32).collect()
                };
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, nz as u64);
                plane
            },
        )
        .collect();

    let mut data = vec![0.0f32; nox * noy * nz];
    for (iz, plane) in planes.iter().enumerate() {
        for (o, &v) in plane.iter().enumerate() {
            data[o * nz + iz] = v;
        }
    }
    let h = p / 2.0;
    let native = Volume {
        dims: [nox, noy, nz],
        bbox: VolumeBox {
            min: [
                g.x0 + ax as f64 * p - h,
                g.y0 + ay as f64 * p - h,
                bbox.min[2],
            ],
            max: [
                g.x0 + (ax + nox as i64) as f64 * p - h,
                g.y0 + (ay + noy as i64) as f64 * p - h,
                bbox.max[2],
            ],
        },
        data,
    };
    let same = native.dims == resolution
        && (0..2).all(|a| {
            (native.bbox.min[a] - bbox.min[a]).abs() <= 1e-6 * p
                && (native.bbox.max[a] - bbox.max[a]).abs() <= 1e-6 * p
        });
    if same {
        Ok(Volume { bbox, ..native })
    } else {
        native.resample(resolution, bbox)
    }
}

/// Step 2 voxel by voxel: the filtered transients tabulated over the paths `need`
/// (one inverse FFT each, step ≤ λ_v/32), backprojected with the RSD weights.
fn direct_volume(
    mode: CaptureMode,
    geom: &[PairGeom],
    spectra: &[Complex32],
    wave: &VirtualWave,
    need: [f64; 2],
    vox: Volume,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Volume, FitError> {
    let nf = wave.len();
    let up = ((32.0 * wave.period_m / wave.dft_len as f64) / wave.wavelength_m)
        .ceil()
        .max(1.0) as usize;
    let len = fft_size(wave.dft_len * up);
    let step = wave.period_m / len as f64;
    let q_lo = (need[0] / step).floor() as i64 - 1;
    let q_hi = (need[1] / step).ceil() as i64 + 1;
    let tlen = (q_hi - q_lo + 1) as usize;
    let ntr = geom.len();
    let [nx, ny, nz] = vox.dims;
    check_bytes(
        "the phasor-field transient tables",
        8 * ntr as u128 * tlen as u128 + 4 * (nx * ny * nz) as u128,
    )?;
    let zero = Complex32::new(0.0, 0.0);
    let fft = FftPlanner::<f32>::new().plan_fft_inverse(len);
    let scratch_len = fft.get_inplace_scratch_len();
    // g_k(q·step) = Σ_m P_k(ω_m) e^{2πi m q / len}.
    let mut table = vec![zero; ntr * tlen];
    table.par_chunks_mut(tlen).enumerate().for_each_init(
        || (vec![zero; len], vec![zero; scratch_len]),
        |(buf, scratch), (k, out)| {
            buf.fill(zero);
            for i in 0..nf {
                let m = (wave.first + i as i64).rem_euclid(len as i64) as usize;
                buf[m] = spectra[k * nf + i];
            }
            fft.process_with_scratch(buf, scratch);
            for (j, o) in out.iter_mut().enumerate() {
                *o = buf[(q_lo + j as i64).rem_euclid(len as i64) as usize];
            }
        },
    );
    let confocal = mode == CaptureMode::Confocal;
    let done = AtomicU64::new(0);
    let total = (nx * ny) as u64;
    let zs = vox.centres(2);
    let mut data = vec![0.0f32; nx * ny * nz];
    data.par_chunks_mut(nz).enumerate().for_each(|(col, out)| {
        let (x, y) = (vox.centre(0, col / ny), vox.centre(1, col % ny));
        for (o, &z) in out.iter_mut().zip(&zs) {
            let p = DVec3::new(x, y, z);
            let mut acc = Complex64::new(0.0, 0.0);
            for (k, g) in geom.iter().enumerate() {
                let ds = (p - g.s).length();
                let dl = if confocal { ds } else { (g.l - p).length() };
                let u = (dl + ds) / step - q_lo as f64;
                let j = (u.floor().max(0.0) as usize).min(tlen - 2);
                let f = (u - j as f64) as f32;
                let row = &table[k * tlen..(k + 1) * tlen];
                let v = row[j] * (1.0 - f) + row[j + 1] * f;
                let w = 1.0 / (dl * ds);
                acc += Complex64::new(v.re as f64 * w, v.im as f64 * w);
            }
            *o = acc.norm_sqr() as f32;
        }
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
    });
    Ok(Volume { data, ..vox })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic complex field on an nx × ny grid.
    fn field(nx: usize, ny: usize) -> Vec<Complex32> {
        (0..nx * ny)
            .map(|i| {
                let a = i as f32;
                Complex32::new((a * 0.37).sin() + 0.3, (a * 0.91).cos() - 0.1)
            })
            .collect()
    }

    /// The fast RSD of one plane against the direct sum
    /// U(x) = Σ_s f(s) e^{icω|x−s|}/|x−s|^c (module docs, step 2), for both kernels,
    /// output windows equal to, inside and beyond the grid, and non-square grids.
    #[test]
    fn fft_rsd_matches_the_direct_rsd_sum() {
        let pitch = 0.02;
        for (nf, win, off, legs, z) in [
            ([12, 12], [12, 12], [0i64, 0i64], Legs::Confocal, 0.3),
            ([12, 9], [12, 9], [0, 0], Legs::One, 0.25),
            ([10, 7], [14, 5], [-2, 1], Legs::Confocal, 0.12),
            ([8, 8], [6, 11], [3, -4], Legs::One, 0.5),
        ] {
            let f = field(nf[0], nf[1]);
            let conv = PlaneConv::new(nf, win, off);
            let omega = 2.0 * std::f64::consts::PI / (4.0 * pitch);
            let fast = conv.propagate(&f, legs, omega, z, pitch);
            let mut worst = 0.0f64;
            let mut peak = 0.0f64;
            for i in 0..win[0] {
                for j in 0..win[1] {
                    let mut u = Complex64::new(0.0, 0.0);
                    for jx in 0..nf[0] {
                        for jy in 0..nf[1] {
                            let dx = (i as i64 + off[0] - jx as i64) as f64 * pitch;
                            let dy = (j as i64 + off[1] - jy as i64) as f64 * pitch;
                            let d = (dx * dx + dy * dy + z * z).sqrt();
                            let v = f[jx * nf[1] + jy];
                            u += Complex64::new(v.re as f64, v.im as f64) * legs.kernel(omega, d);
                        }
                    }
                    let got = fast[i * win[1] + j];
                    let e = (Complex64::new(got.re as f64, got.im as f64) - u).norm();
                    worst = worst.max(e);
                    peak = peak.max(u.norm());
                }
            }
            assert!(peak > 0.0);
            eprintln!("{nf:?} → {win:?} at {off:?} {legs:?}: {:.2e}", worst / peak);
            assert!(
                worst <= 1e-6 * peak,
                "{nf:?} → {win:?} at {off:?} {legs:?}: worst {worst:e} vs peak {peak:e} ({:e})",
                worst / peak
            );
        }
    }

    #[test]
    fn the_band_follows_ytal_gaussian_package() {
        // 2048 bins of 1.2 mm, λ = 4.4 cm, 4 cycles: σ = 2.93 cm; the band is
        // round(N·bin/λ ∓ 3·N·bin/(2πσ)).
        let bin = 0.0012;
        let w = VirtualWave::new(0.044, 4.0, bin, 2048, 0.0).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(w.dft_len, 2048);
        let t = 2048.0 * bin;
        let sigma = 4.0 * 0.044 / 6.0;
        let c = t / 0.044;
        let s = t / (2.0 * std::f64::consts::PI * sigma);
        assert_eq!(w.first, (c - 3.0 * s).round() as i64);
        assert_eq!(w.first + w.len() as i64 - 1, (c + 3.0 * s).round() as i64);
        // The weight peaks near the centre frequency at √(2π)σ/T.
        let top = w.weights.iter().cloned().fold(0.0, f64::max);
        let want = (2.0 * std::f64::consts::PI).sqrt() * sigma / t;
        assert!((top - want).abs() < 1e-3 * want, "{top} vs {want}");
        assert_eq!(fft_size(2049), 2160);
        assert_eq!(fft_size(127), 128);
        assert_eq!(fft_size(7), 8);
    }
}
