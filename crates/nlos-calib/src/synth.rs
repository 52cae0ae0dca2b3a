//! Synthetic direct-return captures with known truth, for tests, the accuracy study
//! and examples: each scan ray hits a known plane (or, for outliers, something off it),
//! the direct return o → l → d is placed at its exact sub-bin path, blurred by the
//! nlos-core jitter kernel (Eq. S19–S21), offset by a bias and Poisson-sampled (Eq. S18)
//! from seeded streams.

use crate::error::{invalid, CalibError};
use crate::wall::{galvo_direction, Plane};
use glam::DVec3;
use nlos_core::{rng, Capture, CaptureMode, JitterModel, ScanPoints, SensorModel, TimeAxis};
use rand::RngExt;

/// Domain tag of the synthetic-scene random stream.
pub const SYNTH_DOMAIN: u64 = 0xCA11_B000 + 2;

/// What to simulate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthOptions {
    /// Expected direct-return photons per scan point.
    pub photons_per_point: f64,
    pub bias_per_bin: f64,
    pub jitter: JitterModel,
    /// Fraction of rays whose return comes from off the wall (5–30 cm in front or
    /// behind), and fraction with no return at all.
    pub outlier_fraction: f64,
    pub missed_fraction: f64,
    /// Added to every path (time zero), metres.
    pub time_zero_m: f64,
    pub time: TimeAxis,
    pub seed: u64,
}

/// The truth behind a synthetic capture.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthTruth {
    /// Path of each ray's return (without time zero); NaN when missed.
    pub path_m: Vec<f64>,
    pub outlier: Vec<bool>,
    pub missed: Vec<bool>,
}

/// A regular `n[0] × n[1]` grid of galvo directions over ±`half_angle` radians.
pub fn scan_rays(n: [usize; 2], half_angle: [f64; 2]) -> Vec<DVec3> {
    let mut v = Vec::with_capacity(n[0] * n[1]);
    for i in 0..n[0] {
        for j in 0..n[1] {
            let f = |k: usize, m: usize| {
                if m > 1 {
                    k as f64 / (m - 1) as f64 * 2.0 - 1.0
                } else {
                    0.0
                }
            };
            v.push(galvo_direction([
                f(i, n[0]) * half_angle[0],
                f(j, n[1]) * half_angle[1],
            ]));
        }
    }
    v
}

/// How the exact arrival is put into bins before the jitter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Binning {
    /// Split linearly between the two bins around it (the mean arrival is kept).
    Linear,
    /// All in the bin it falls in, as `nlos render`'s direct return does (an arrival
    /// error of up to ±½ bin, uniform: σ = bin/√12).
    OneBin,
}

/// A wall that is not flat: `plane` plus a height `height(u, v)` (metres, along the
/// plane's normal) over in-plane coordinates (u, v) = ((p − c)·u_axis, (p − c)·v_axis),
/// c = the plane's point nearest the origin, axes of [`crate::wall::in_plane_axes`].
pub struct Surface<'a> {
    pub plane: Plane,
    pub height: &'a dyn Fn(f64, f64) -> f64,
}

impl Surface<'_> {
    /// Range of the ray o + rω on the surface: fixed-point iteration from the plane
    /// (converges for slopes ≪ 1).
    pub fn ray_range(&self, o: DVec3, w: DVec3) -> Option<f64> {
        let n = self.plane.normal;
        let (u_ax, v_ax) = crate::wall::in_plane_axes(n);
        let c = -n * self.plane.offset;
        let mut r = self.plane.ray_range(o, w)?;
        for _ in 0..50 {
            let p = o + w * r;
            let h = (self.height)((p - c).dot(u_ax), (p - c).dot(v_ax));
            // n·(o + rω) + offset = h
            let next = (h - self.plane.offset - n.dot(o)) / n.dot(w);
            if (next - r).abs() < 1e-13 {
                return Some(next);
            }
            r = next;
        }
        r.is_finite().then_some(r)
    }
}

/// A capture (confocal, one transient per ray) of direct returns from `plane`.
pub fn direct_return_capture(
    plane: &Plane,
    laser_origin: DVec3,
    detector_origin: DVec3,
    rays: &[DVec3],
    opts: &SynthOptions,
) -> Result<(Capture, SynthTruth), CalibError> {
    let flat = |_: f64, _: f64| 0.0;
    let surface = Surface {
        plane: *plane,
        height: &flat,
    };
    direct_return_capture_on(
        &surface,
        laser_origin,
        detector_origin,
        rays,
        opts,
        Binning::Linear,
    )
}

/// [`direct_return_capture`] from a [`Surface`], with a choice of [`Binning`].
pub fn direct_return_capture_on(
    surface: &Surface<'_>,
    laser_origin: DVec3,
    detector_origin: DVec3,
    rays: &[DVec3],
    opts: &SynthOptions,
    binning: Binning,
) -> Result<(Capture, SynthTruth), CalibError> {
    let plane = &surface.plane;
    let a = detector_origin - laser_origin;
    let mut r = rng::stream(opts.seed, SYNTH_DOMAIN, 0);
    let n = rays.len();
    let mut truth = SynthTruth {
        path_m: vec![f64::NAN; n],
        outlier: vec![false; n],
        missed: vec![false; n],
    };
    let nominal: Vec<DVec3> = rays.iter().map(|w| laser_origin + w.normalize()).collect();
    let normals = vec![plane.normal.normalize(); n];
    let scan = ScanPoints::new(nominal, normals, None)?;
    let mut cap = Capture::zeros(
        CaptureMode::Confocal,
        laser_origin,
        detector_origin,
        scan.clone(),
        scan,
        opts.time,
    )?;
    for (k, w) in rays.iter().enumerate() {
        let w = w.normalize();
        let u: f64 = r.random();
        let v: f64 = r.random();
        let extra: f64 = r.random();
        if u < opts.missed_fraction {
            truth.missed[k] = true;
            continue;
        }
        let Some(mut range) = surface.ray_range(laser_origin, w) else {
            return Err(invalid(
                "direct_return_capture",
                format!("ray {k} misses the plane"),
            ));
        };
        if v < opts.outlier_fraction {
            truth.outlier[k] = true;
            let off = 0.05 + 0.25 * extra;
            range += if extra < 0.5 { -off } else { off };
        }
        let l = laser_origin + w * range;
        let path = range + (detector_origin - l).length();
        debug_assert!((path - (range + (a - w * range).length())).abs() < 1e-9);
        truth.path_m[k] = path;
        deposit(&mut cap, k, path, opts, binning);
    }
    Ok((sense(cap, opts)?, truth))
}

/// A capture (confocal, one transient per path) of direct returns whose paths the caller
/// computed (e.g. through a galvo's mirrors, the beam leaving away from the laser
/// origin): transient k holds `photons_per_point` at `paths_m[k]` + time zero (NaN: no
/// return), then the jitter, bias and Poisson counts of [`direct_return_capture`].
/// `outlier_fraction` and `missed_fraction` are not used; `dirs` only place the
/// capture's nominal scan points (laser origin + ω).
pub fn direct_return_capture_from_paths(
    paths_m: &[f64],
    laser_origin: DVec3,
    detector_origin: DVec3,
    dirs: &[DVec3],
    opts: &SynthOptions,
    binning: Binning,
) -> Result<Capture, CalibError> {
    if dirs.len() != paths_m.len() {
        return Err(invalid(
            "direct_return_capture_from_paths",
            format!("{} paths for {} directions", paths_m.len(), dirs.len()),
        ));
    }
    let nominal: Vec<DVec3> = dirs.iter().map(|w| laser_origin + w.normalize()).collect();
    let normals = vec![DVec3::NEG_Z; dirs.len()];
    let scan = ScanPoints::new(nominal, normals, None)?;
    let mut cap = Capture::zeros(
        CaptureMode::Confocal,
        laser_origin,
        detector_origin,
        scan.clone(),
        scan,
        opts.time,
    )?;
    for (k, &path) in paths_m.iter().enumerate() {
        if path.is_finite() {
            deposit(&mut cap, k, path, opts, binning);
        }
    }
    sense(cap, opts)
}

/// The exact arrival of `path` (plus time zero) into transient k, before the jitter.
fn deposit(cap: &mut Capture, k: usize, path: f64, opts: &SynthOptions, binning: Binning) {
    // Bin b represents a delay-0 peak at coordinate b + ½ (nlos-core's kernel), so
    // split the impulse linearly between the two bins around x − ½.
    let x = opts.time.bin_coord(path + opts.time_zero_m) - 0.5;
    let (b0, f) = match binning {
        Binning::Linear => (x.floor(), x - x.floor()),
        Binning::OneBin => ((x + 0.5).floor(), 0.0),
    };
    let row = cap.transient_mut(k);
    for (bin, wgt) in [(b0 as i64, 1.0 - f), (b0 as i64 + 1, f)] {
        if bin >= 0 && (bin as usize) < row.len() {
            row[bin as usize] += (opts.photons_per_point * wgt) as f32;
        }
    }
}

/// Jitter (Eq. S19–S21), bias and seeded Poisson counts (Eq. S18).
fn sense(mut cap: Capture, opts: &SynthOptions) -> Result<Capture, CalibError> {
    let sensor = SensorModel {
        jitter: Some(opts.jitter),
        bias: opts.bias_per_bin,
        poisson: true,
        seed: opts.seed,
    };
    sensor.validate()?;
    sensor.apply_expected(&mut cap);
    Ok(sensor.sample_counts(&cap))
}
