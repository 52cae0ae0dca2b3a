//! # nlos-ablation
//!
//! Studies that run the whole pipeline. Today: the relay-wall mis-calibration ablation of
//! the supplement's Fig. S3 (`nlos sweep`, docs/ablation.md). A capture (rendered once
//! from a scene, or a real one) is reconstructed while assuming the wall rotated
//! clockwise, counter-clockwise or forward by each angle (nlos-calib's `miscal`), with
//! and without Poisson noise; every cell's metrics go to CSV and JSON and its front MIP
//! into a figure grid. Cells run in parallel; each finished cell is written atomically to
//! `DIR/cells/`, and a rerun skips the cells already there.
//!
//! **Why a crate of its own.** The study needs nlos-render (the scene, its rendering and
//! the ray-cast ground truth), nlos-fit (the reconstructions), nlos-calib (the rotated
//! wall and the believed scan points) and nlos-io (captures and volumes as resume
//! state). Those libraries do not depend on each other beyond nlos-core; putting the
//! study into any one of them would add a dependency edge between libraries only for it.
//! Here it sits above them, below the CLI, where a test can call it.
//!
//! ```no_run
//! use nlos_ablation::{run, SweepSpec};
//! use std::path::Path;
//!
//! let path = Path::new("scenes/sweeps/bunny.json");
//! let spec = SweepSpec::load(path).unwrap();
//! let done = run(&spec, path, Path::new("out/sweep"), 0, &|_, _, _| {}).unwrap();
//! println!("{} cells, {} skipped", done.total, done.skipped);
//! std::fs::write("out/sweep/metrics.csv", &done.metrics_csv).unwrap();
//! ```
#![allow(clippy::result_large_err)] // error values are built once, on the cold path

mod error;

pub use error::AblationError;

use nlos_calib::miscal::{
    aimed_at_believed_grid, believed_points, rotate_vector, Miscalibration, Rotation,
};
use nlos_calib::{Calibration, Plane};
use nlos_core::{Capture, DVec3, ScanPoints, SensorModel};
use nlos_fit::{
    correlation, reconstruct, BpAlgorithm, Method, Projection, ReconParams, Volume, VolumeBox,
    WallFrame,
};
use nlos_io::hdf5::{read_capture, read_volume, write_capture, write_volume, VolumeFile};
use nlos_render::{bvh::Occluders, Role};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// What a sweep's progress callback counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Transients of the scene's one render.
    Render,
    /// Cells of the sweep (the ones done by an earlier run included).
    Cells,
}

/// A finished sweep: its cells and the final outputs, for the caller to write.
#[derive(Debug, Clone)]
pub struct SweepOutcome {
    pub total: u64,
    /// Cells found done in `cells/` and not recomputed.
    pub skipped: u64,
    /// When the sweep started (after the worker threads).
    pub started: Instant,
    /// `metrics.csv`: one line per cell.
    pub metrics_csv: String,
    /// `metrics.json`: the spec, the wall, the volume box and every cell.
    pub metrics_json: String,
    /// `sweep.png`: the Fig. S3-like grid of front MIPs.
    pub figure: nlos_io::figure::PanelGrid,
}

/// The sweep file. Paths are relative to the file's folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    /// A scene (docs/scene-format.md), rendered once with the true wall.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// Or a capture file (y-tal HDF5, LCT or Onsite .mat), reconstructed as measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture: Option<String>,
    /// With `capture`: its calibration (`nlos calibrate`'s JSON); the scan points move
    /// onto the calibrated wall first, and that wall is the one the sweep rotates.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<String>,
    /// The scanner's vertical axis, in the capture's frame.
    #[serde(default = "default_up")]
    pub up: [f64; 3],
    #[serde(default = "default_directions")]
    pub directions: Vec<Rotation>,
    #[serde(default = "default_angles")]
    pub angles_deg: Vec<f64>,
    /// Which noise cases: `false` = expected counts, `true` = one Poisson draw (Eq. S18).
    /// Default `[false, true]` for a scene, `[false]` (the measured counts) for a capture.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<Vec<bool>>,
    /// Seed of the Poisson draw.
    #[serde(default = "default_seed")]
    pub noise_seed: u64,
    #[serde(default = "default_method")]
    pub method: Method,
    /// nlos-fit's reconstruction parameters (the volume defaults to the correctly
    /// calibrated reconstruction's box and is kept for every cell).
    #[serde(default)]
    pub reconstruction: ReconParams,
    /// Depth maps keep voxels above this fraction of the volume maximum.
    #[serde(default = "default_threshold")]
    pub depth_threshold: f32,
}

fn default_up() -> [f64; 3] {
    [0.0, 1.0, 0.0]
}
fn default_directions() -> Vec<Rotation> {
    Rotation::ALL.to_vec()
}
fn default_angles() -> Vec<f64> {
    vec![0.0, 2.5, 5.0, 7.5, 10.0]
}
fn default_seed() -> u64 {
    1
}
fn default_method() -> Method {
    Method::Fbp
}
fn default_threshold() -> f32 {
    0.3
}

impl SweepSpec {
    /// Reads and checks a sweep file (and that its `scene` or `capture` is a file).
    pub fn load(path: &Path) -> Result<Self, AblationError> {
        let text = nlos_render::scene::read_input_text(path, "sweep file").map_err(|source| {
            AblationError::ReadSpec {
                path: path.to_path_buf(),
                source,
            }
        })?;
        let bad = |detail: String| AblationError::Spec {
            path: path.to_path_buf(),
            detail,
        };
        let spec: SweepSpec = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        spec.validate().map_err(bad)?;
        for (field, rel) in [("scene", &spec.scene), ("capture", &spec.capture)] {
            if let Some(rel) = rel {
                let p = resolve(path, rel);
                if !p.is_file() {
                    return Err(bad(format!(
                        "field `{field}`: {} is not a file",
                        p.display()
                    )));
                }
            }
        }
        Ok(spec)
    }

    fn validate(&self) -> Result<(), String> {
        match (&self.scene, &self.capture) {
            (Some(_), Some(_)) => {
                return Err("fields `scene` and `capture`: give one, not both".to_string())
            }
            (None, None) => return Err("field `scene` or `capture`: one is required".to_string()),
            _ => {}
        }
        if self.calibration.is_some() && self.capture.is_none() {
            return Err(
                "field `calibration`: only with `capture` (a scene's wall is known exactly; \
                 give the calibration to `nlos render --calibration` instead)"
                    .to_string(),
            );
        }
        let up = DVec3::from_array(self.up);
        if !up.is_finite() || up.length() < 1e-9 {
            return Err(format!(
                "field `up`: expected a non-zero finite vector, got {:?}",
                self.up
            ));
        }
        if self.directions.is_empty() {
            return Err(
                "field `directions`: expected at least one of \"cw\", \"ccw\", \"fwd\"".to_string(),
            );
        }
        if (1..self.directions.len()).any(|i| self.directions[..i].contains(&self.directions[i])) {
            return Err("field `directions`: each direction at most once".to_string());
        }
        if self.angles_deg.is_empty() {
            return Err("field `angles_deg`: expected at least one angle".to_string());
        }
        for (i, &a) in self.angles_deg.iter().enumerate() {
            if !(a.is_finite() && (0.0..=45.0).contains(&a)) {
                return Err(format!(
                    "field `angles_deg[{i}]`: expected an angle in [0, 45] degrees, got {a}"
                ));
            }
            if self.angles_deg[..i].contains(&a) {
                return Err(format!("field `angles_deg[{i}]`: {a} is listed twice"));
            }
        }
        if let Some(n) = &self.noise {
            if n.is_empty() || (n.len() == 2 && n[0] == n[1]) || n.len() > 2 {
                return Err(format!(
                    "field `noise`: expected [false], [true] or [false, true], got {n:?}"
                ));
            }
            if self.capture.is_some() && n.contains(&true) {
                return Err(
                    "field `noise`: a measured capture already holds its noise; use [false]"
                        .to_string(),
                );
            }
        }
        if self.angles_deg.iter().any(|&a| a != 0.0)
            && matches!(self.method, Method::Lct | Method::Fk)
        {
            return Err(format!(
                "field `method`: {} needs a regular grid on a plane, but a mis-calibrated wall \
                 moves the believed scan points off it; use \"bp\", \"fbp\" or \"poisson_tv\"",
                self.method.name()
            ));
        }
        if !(self.depth_threshold.is_finite() && (0.0..1.0).contains(&self.depth_threshold)) {
            return Err(format!(
                "field `depth_threshold`: expected a fraction in [0, 1), got {}",
                self.depth_threshold
            ));
        }
        Ok(())
    }

    /// The noise cases of the sweep, in order.
    pub fn noise_cases(&self) -> Vec<bool> {
        self.noise.clone().unwrap_or_else(|| {
            if self.scene.is_some() {
                vec![false, true]
            } else {
                vec![false]
            }
        })
    }
}

/// One cell: a noise case, and a wall error (`None`: the correctly calibrated wall).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cell {
    noise: bool,
    error: Option<Miscalibration>,
}

impl Cell {
    fn id(&self) -> String {
        let n = if self.noise { "noisy" } else { "clean" };
        match self.error {
            None => format!("{n}-0"),
            Some(m) => format!("{n}-{}-{}", m.rotation.name(), m.angle_deg),
        }
    }
}

/// A small front-MIP picture of a cell (normalised to its maximum).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Picture {
    rows: usize,
    cols: usize,
    data: Vec<f32>,
}

/// What a finished cell writes to `cells/<id>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CellResult {
    id: String,
    noise: bool,
    direction: Option<Rotation>,
    angle_deg: f64,
    /// RMS / largest distance between where the reconstruction puts the scan points
    /// (believed wall coordinates) and where they were (true wall coordinates), metres.
    rms_displacement_m: f64,
    max_displacement_m: f64,
    /// The authors' convention (galvo aimed at the believed grid; their positions_error).
    rms_displacement_aimed_m: f64,
    /// ‖v⁺ − r⁺‖ / ‖r⁺‖, v⁺ = max(v, 0)/max(v), r the reference reconstruction.
    volume_nrmse: f64,
    /// Pearson correlation of the volume with the reference.
    correlation: f64,
    /// RMS depth-map difference over pixels valid in both, metres.
    depth_rmse_m: f64,
    /// Fraction of the reference's valid depth pixels that are valid here too.
    depth_coverage: f64,
    /// Scene sweeps: RMS difference between the depth map and the true one (the first
    /// hidden surface along the true wall's normal above each pixel, ray-cast through the
    /// scene's triangles), over pixels valid in both, metres; `None` for real captures.
    #[serde(default)]
    truth_depth_rmse_m: Option<f64>,
    /// Scene sweeps: fraction of the true surface's pixels with a valid depth here.
    #[serde(default)]
    truth_depth_coverage: Option<f64>,
    seconds: f64,
    mip: Picture,
}

/// The plane of a capture's (planar) sensor points, oriented towards the scanner `o`.
pub fn wall_plane(pts: &ScanPoints, o: DVec3) -> Result<Plane, AblationError> {
    let m = pts.len() as f64;
    let c = pts.points.iter().copied().sum::<DVec3>() / m;
    let n = pts
        .normals
        .iter()
        .copied()
        .sum::<DVec3>()
        .try_normalize()
        .ok_or_else(|| {
            AblationError::Wall("the capture's scan-point normals cancel out: no wall plane".into())
        })?;
    let mut plane = Plane {
        normal: n,
        offset: -n.dot(c),
    };
    let extent = pts
        .points
        .iter()
        .map(|p| (*p - c).length())
        .fold(0.0f64, f64::max);
    let worst = pts
        .points
        .iter()
        .map(|p| plane.distance(*p).abs())
        .fold(0.0f64, f64::max);
    if worst > 1e-3 * extent.max(1e-3) {
        return Err(AblationError::Wall(format!("the scan points are not on one plane (a point is {worst:.3e} m off it): the sweep rotates a planar wall")));
    }
    if plane.distance(o) < 0.0 {
        plane.normal = -plane.normal;
        plane.offset = -plane.offset;
    }
    if plane.distance(o) < 1e-6 {
        return Err(AblationError::Wall(format!(
            "the scanner origin {o:?} lies on the wall: cannot rotate the wall about it"
        )));
    }
    Ok(plane)
}

/// The capture as a system believing the mis-calibrated wall sees it: the same
/// transients, at the believed scan points with rotated normals.
pub fn believed_capture(
    cap: &Capture,
    plane: &Plane,
    up: DVec3,
    m: Miscalibration,
) -> Result<(Capture, [f64; 3]), AblationError> {
    let o = cap.laser_origin;
    let move_points =
        |pts: &ScanPoints, origin: DVec3| -> Result<(ScanPoints, [f64; 2]), AblationError> {
            let scan = believed_points(plane, origin, up, &pts.points, m)?;
            let normals = pts
                .normals
                .iter()
                .map(|&n| rotate_vector(plane, up, m, n).map(|v| v.normalize()))
                .collect::<Result<Vec<_>, _>>()?;
            let moved = ScanPoints::new(scan.believed_points, normals, pts.grid)?;
            Ok((moved, [scan.rms_displacement_m, scan.max_displacement_m]))
        };
    let mut out = cap.clone();
    let (sensors, [rms, max]) = move_points(&cap.sensors, cap.sensor_origin)?;
    out.lasers = if cap.lasers == cap.sensors && cap.laser_origin == cap.sensor_origin {
        sensors.clone()
    } else {
        move_points(&cap.lasers, o)?.0
    };
    out.sensors = sensors;
    // The authors' convention on the same scan: aim at the true coordinates on the
    // believed wall.
    let centre = cap.sensors.points.iter().copied().sum::<DVec3>() / cap.sensors.len() as f64;
    let tf = nlos_calib::miscal::plane_frame(plane, cap.sensor_origin, up, centre)?;
    let grid: Vec<[f64; 2]> = cap.sensors.points.iter().map(|&p| tf.coords(p)).collect();
    let aimed = aimed_at_believed_grid(plane, cap.sensor_origin, up, centre, &grid, m)?;
    Ok((out, [rms, max, aimed.rms_displacement_m]))
}

fn positive_normalised(v: &[f32]) -> Vec<f64> {
    let m = v.iter().cloned().fold(0.0f32, f32::max) as f64;
    v.iter()
        .map(|&x| {
            if m > 0.0 {
                (x as f64).max(0.0) / m
            } else {
                0.0
            }
        })
        .collect()
}

/// (volume_nrmse, correlation, depth_rmse_m, depth_coverage) of `v` against `r`.
pub fn metrics(v: &Volume, r: &Volume, threshold: f32) -> (f64, f64, f64, f64) {
    let (a, b) = (positive_normalised(&v.data), positive_normalised(&r.data));
    let num: f64 = a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    let nrmse = if den > 0.0 {
        (num / den).sqrt()
    } else {
        f64::NAN
    };
    let corr = correlation(&v.data, &r.data);
    let (dv, dr) = (v.depth_map(threshold), r.depth_map(threshold));
    let (mut s, mut n, mut nr) = (0.0, 0usize, 0usize);
    for (x, y) in dv.data.iter().zip(&dr.data) {
        if y.is_finite() {
            nr += 1;
            if x.is_finite() {
                s += ((x - y) as f64).powi(2);
                n += 1;
            }
        }
    }
    let rmse = if n > 0 {
        (s / n as f64).sqrt()
    } else {
        f64::NAN
    };
    let cov = if nr > 0 {
        n as f64 / nr as f64
    } else {
        f64::NAN
    };
    (nrmse, corr, rmse, cov)
}

fn picture(v: &Volume) -> Picture {
    let img = v.mip(Projection::Front);
    let m = img.data.iter().cloned().fold(0.0f32, f32::max);
    Picture {
        rows: img.rows,
        cols: img.cols,
        data: img
            .data
            .iter()
            .map(|&x| if m > 0.0 { x.max(0.0) / m } else { 0.0 })
            .collect(),
    }
}

fn volume_file(v: &Volume, method: Method) -> VolumeFile {
    VolumeFile {
        dims: v.dims,
        bbox_min: v.bbox.min,
        bbox_max: v.bbox.max,
        data: v.data.clone(),
        method: method.name().to_string(),
        info: "nlos sweep reference: correctly calibrated wall, no added noise".into(),
    }
}

struct Sources {
    clean: Capture,
    noisy: Option<Capture>,
    plane: Plane,
    up: DVec3,
    /// Scene sweeps: the hidden geometry and the true wall frame, for the ground truth.
    truth: Option<(Occluders, WallFrame)>,
}

/// (RMS depth error, coverage) of `v`'s depth map against the true surface: pixel (x, y)
/// of the volume's box, ray-cast from the true wall along its normal.
pub fn truth_depth(v: &Volume, occ: &Occluders, frame: &WallFrame, threshold: f32) -> (f64, f64) {
    let [nx, ny, _] = v.dims;
    let dv = v.depth_map(threshold);
    let (mut s, mut n, mut nt) = (0.0, 0usize, 0usize);
    for ix in 0..nx {
        for iy in 0..ny {
            let at = frame.to_world(DVec3::new(v.centre(0, ix), v.centre(1, iy), 0.0));
            let Some((_, t)) = occ.closest_hit(at, frame.n, 1e-6) else {
                continue;
            };
            if t < v.bbox.min[2] || t > v.bbox.max[2] {
                continue;
            }
            nt += 1;
            // depth_map's layout: the front view (row 0 = largest y, col 0 = largest x).
            let d = dv.data[(ny - 1 - iy) * nx + (nx - 1 - ix)];
            if d.is_finite() {
                s += (d as f64 - t).powi(2);
                n += 1;
            }
        }
    }
    let rmse = if n > 0 {
        (s / n as f64).sqrt()
    } else {
        f64::NAN
    };
    (
        rmse,
        if nt > 0 {
            n as f64 / nt as f64
        } else {
            f64::NAN
        },
    )
}

impl Sources {
    fn capture(&self, noise: bool) -> &Capture {
        if noise {
            self.noisy.as_ref().unwrap_or(&self.clean)
        } else {
            &self.clean
        }
    }
}

fn run_cell(
    cell: Cell,
    src: &Sources,
    spec: &SweepSpec,
    params: &ReconParams,
    reference: Option<&Volume>,
) -> Result<(CellResult, Volume), AblationError> {
    let t0 = Instant::now();
    let cap = src.capture(cell.noise);
    let (believed, disp) = match cell.error {
        None => (cap.clone(), [0.0; 3]),
        Some(m) => believed_capture(cap, &src.plane, src.up, m)?,
    };
    // The 0° cell is a regular grid and the rotated ones are not: `auto` would
    // backproject the one in the light-cone domain and the others through the lattice
    // (nlos_fit::gridding) or voxel by voxel, and the metrics would measure the
    // algorithms' difference. Every cell uses the same one.
    let params = &ReconParams {
        backprojection: match params.backprojection {
            BpAlgorithm::Auto => BpAlgorithm::Exact,
            b => b,
        },
        ..params.clone()
    };
    let vol = reconstruct(&believed, spec.method, params, &|_, _| {}).map_err(|source| {
        AblationError::Reconstruct {
            cell: cell.id(),
            source,
        }
    })?;
    let (nrmse, corr, drmse, cov) = metrics(&vol, reference.unwrap_or(&vol), spec.depth_threshold);
    let truth = src
        .truth
        .as_ref()
        .map(|(occ, frame)| truth_depth(&vol, occ, frame, spec.depth_threshold));
    Ok((
        CellResult {
            id: cell.id(),
            noise: cell.noise,
            direction: cell.error.map(|m| m.rotation),
            angle_deg: cell.error.map_or(0.0, |m| m.angle_deg),
            rms_displacement_m: disp[0],
            max_displacement_m: disp[1],
            rms_displacement_aimed_m: disp[2],
            volume_nrmse: nrmse,
            correlation: corr,
            depth_rmse_m: drmse,
            depth_coverage: cov,
            truth_depth_rmse_m: truth.map(|t| t.0),
            truth_depth_coverage: truth.map(|t| t.1),
            seconds: t0.elapsed().as_secs_f64(),
            mip: picture(&vol),
        },
        vol,
    ))
}

fn read_cell(path: &Path) -> Result<CellResult, AblationError> {
    let text = std::fs::read_to_string(path).map_err(|source| AblationError::ReadCell {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| AblationError::DamagedCell {
        path: path.to_path_buf(),
        source,
    })
}

/// `rel` relative to the sweep file's folder (absolute paths stay).
fn resolve(spec_path: &Path, rel: &str) -> PathBuf {
    let p = Path::new(rel);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        spec_path.parent().unwrap_or(Path::new(".")).join(p)
    }
}

/// The capture the sweep reconstructs: a real one, or the scene rendered once (cached in
/// `cells/source.h5` so that a resumed sweep does not render again).
fn load_sources(
    spec: &SweepSpec,
    spec_path: &Path,
    cells_dir: &Path,
    threads: usize,
    progress: &(dyn Fn(Phase, u64, u64) + Sync),
) -> Result<Sources, AblationError> {
    let up = DVec3::from_array(spec.up).normalize();
    let mut hidden = None;
    let (clean, sensor) = if let Some(rel) = &spec.capture {
        let path = resolve(spec_path, rel);
        let mut cap = nlos_io::load_any(&path)?;
        if let Some(c) = &spec.calibration {
            let cp = resolve(spec_path, c);
            let cal = load_calibration(&cp).map_err(|e| AblationError::Field {
                path: spec_path.to_path_buf(),
                field: "calibration",
                source: Box::new(e),
            })?;
            nlos_calib::apply::apply_to_capture(&cal, &mut cap).map_err(|source| {
                AblationError::ApplyCalibration {
                    calibration: cp.clone(),
                    capture: path.clone(),
                    source,
                }
            })?;
        }
        (cap, None)
    } else {
        let rel = spec.scene.as_deref().unwrap_or_default();
        let scene_path = resolve(spec_path, rel);
        let mut job =
            nlos_render::scene::load_scene(&scene_path).map_err(|e| AblationError::Field {
                path: spec_path.to_path_buf(),
                field: "scene",
                source: Box::new(e.into()),
            })?;
        job.settings.direct = false;
        job.settings.threads = threads;
        let g = &job.geometry;
        hidden = Some(
            g.triangles
                .iter()
                .zip(&g.role)
                .filter(|(_, r)| **r == Role::Hidden)
                .map(|(t, _)| *t)
                .collect::<Vec<_>>(),
        );
        let cached = cells_dir.join("source.h5");
        let cap = if cached.is_file() {
            read_capture(&cached).map_err(|source| AblationError::DamagedSource {
                path: cached.clone(),
                source,
            })?
        } else {
            let out = nlos_render::render(&job, &|d, t| progress(Phase::Render, d, t)).map_err(
                |source| AblationError::Render {
                    path: scene_path.clone(),
                    source,
                },
            )?;
            write_capture(&cached, &out.expected)?;
            out.expected
        };
        (cap, Some(job.sensor))
    };
    let noisy = if spec.noise_cases().contains(&true) {
        let s = SensorModel {
            seed: spec.noise_seed,
            ..sensor.unwrap_or_default()
        };
        Some(s.sample_counts(&clean))
    } else {
        None
    };
    let plane = wall_plane(&clean.sensors, clean.laser_origin)?;
    let truth = match hidden {
        Some(tris) => Some((Occluders::build(&tris), WallFrame::from_capture(&clean)?)),
        None => None,
    };
    Ok(Sources {
        clean,
        noisy,
        plane,
        up,
        truth,
    })
}

fn load_calibration(path: &Path) -> Result<Calibration, AblationError> {
    let text = nlos_render::scene::read_input_text(path, "calibration").map_err(|source| {
        AblationError::ReadCalibration {
            path: path.to_path_buf(),
            source,
        }
    })?;
    Calibration::from_json(&text).map_err(|source| AblationError::Calibration {
        path: path.to_path_buf(),
        source,
    })
}

/// Runs the sweep of `spec` (read from `spec_path`, which its paths are relative to) into
/// `out/cells/` on `threads` worker threads (0 = all cores), skipping the cells already
/// there, and returns the final outputs. `progress(phase, done, total)` counts the
/// render of a scene sweep, then the cells.
pub fn run(
    spec: &SweepSpec,
    spec_path: &Path,
    out: &Path,
    threads: usize,
    progress: &(dyn Fn(Phase, u64, u64) + Sync),
) -> Result<SweepOutcome, AblationError> {
    let cells_dir = out.join("cells");
    std::fs::create_dir_all(&cells_dir).map_err(|source| AblationError::CreateDir {
        path: cells_dir.clone(),
        source,
    })?;
    // A folder holds the cells of one sweep: refuse to mix in another spec's cells (or
    // cells of an edited scene: its text is part of the record).
    let scene_text = match &spec.scene {
        Some(rel) => {
            let p = resolve(spec_path, rel);
            Some(
                std::fs::read_to_string(&p)
                    .map_err(|source| AblationError::ReadScene { path: p, source })?,
            )
        }
        None => None,
    };
    let spec_json = serde_json::to_string_pretty(&serde_json::json!({
        "spec": spec,
        "scene_text": scene_text,
    }))?;
    let spec_file = cells_dir.join("spec.json");
    if spec_file.is_file() {
        let old = std::fs::read_to_string(&spec_file)?;
        if old != spec_json {
            return Err(AblationError::DifferentSweep {
                out: out.to_path_buf(),
                spec_file,
            });
        }
    } else {
        nlos_io::write_text_atomic(&spec_file, &spec_json)?;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(AblationError::ThreadPool)?;
    pool.install(|| sweep(spec, spec_path, &cells_dir, threads, progress))
}

fn sweep(
    spec: &SweepSpec,
    spec_path: &Path,
    cells_dir: &Path,
    threads: usize,
    progress: &(dyn Fn(Phase, u64, u64) + Sync),
) -> Result<SweepOutcome, AblationError> {
    let t0 = Instant::now();
    let src = load_sources(spec, spec_path, cells_dir, threads, progress)?;
    let noise_cases = spec.noise_cases();
    let mut cells = Vec::new();
    for &noise in &noise_cases {
        cells.push(Cell { noise, error: None });
        for &rotation in &spec.directions {
            for &angle_deg in spec.angles_deg.iter().filter(|&&a| a != 0.0) {
                cells.push(Cell {
                    noise,
                    error: Some(Miscalibration {
                        rotation,
                        angle_deg,
                    }),
                });
            }
        }
    }
    let cell_path = |c: &Cell| cells_dir.join(format!("{}.json", c.id()));
    let total = cells.len() as u64;
    let skipped = cells.iter().filter(|c| cell_path(c).is_file()).count() as u64;
    let cb = |done: u64, total: u64| progress(Phase::Cells, done, total);
    let done = AtomicU64::new(skipped);
    cb(skipped, total);

    // The reference: the correctly calibrated, noise-free reconstruction. Its box is
    // every cell's box.
    let reference_cell = Cell {
        noise: false,
        error: None,
    };
    let ref_vol_path = cells_dir.join("reference.h5");
    let reference = if cell_path(&reference_cell).is_file() && ref_vol_path.is_file() {
        let f = read_volume(&ref_vol_path)?;
        Volume {
            dims: f.dims,
            bbox: VolumeBox {
                min: f.bbox_min,
                max: f.bbox_max,
            },
            data: f.data,
        }
    } else {
        let (res, vol) = run_cell(reference_cell, &src, spec, &spec.reconstruction, None)?;
        write_volume(&ref_vol_path, &volume_file(&vol, spec.method))?;
        nlos_io::write_text_atomic(&cell_path(&reference_cell), &serde_json::to_string(&res)?)?;
        // (Without a noise-free case the reference is not itself a cell of the sweep.)
        if noise_cases.contains(&false) {
            cb(done.fetch_add(1, Ordering::SeqCst) + 1, total);
        }
        vol
    };
    let mut params = spec.reconstruction.clone();
    params.volume = Some(reference.bbox);

    let todo: Vec<Cell> = cells
        .iter()
        .copied()
        .filter(|c| !cell_path(c).is_file())
        .collect();
    todo.par_iter()
        .try_for_each(|&c| -> Result<(), AblationError> {
            let (res, _) = run_cell(c, &src, spec, &params, Some(&reference))?;
            nlos_io::write_text_atomic(&cell_path(&c), &serde_json::to_string(&res)?)?;
            cb(done.fetch_add(1, Ordering::SeqCst) + 1, total);
            Ok(())
        })?;

    let results: Vec<CellResult> = cells
        .iter()
        .map(|c| read_cell(&cell_path(c)))
        .collect::<Result<_, _>>()?;
    let metrics_csv = metrics_csv(&results);
    let table: Vec<serde_json::Value> = results
        .iter()
        .map(|r| {
            let mut v = serde_json::to_value(r).unwrap_or_default();
            if let Some(o) = v.as_object_mut() {
                o.remove("mip");
            }
            v
        })
        .collect();
    let record = serde_json::json!({
        "nlos_version": env!("CARGO_PKG_VERSION"),
        "sweep_file": spec_path.display().to_string(),
        "spec": spec,
        "wall": { "normal": src.plane.normal.to_array(), "offset": src.plane.offset },
        "scanner_origin": src.clean.laser_origin.to_array(),
        "volume": { "min": reference.bbox.min, "max": reference.bbox.max, "dims": reference.dims },
        "cells": table,
        "skipped_cells": skipped,
        "seconds": t0.elapsed().as_secs_f64(),
    });
    let metrics_json = serde_json::to_string_pretty(&record)?;
    let figure = figure(
        &results,
        spec,
        &noise_cases,
        spec.capture.is_some(),
        &reference.bbox,
    )
    .map_err(nlos_io::IoError::from)?;
    Ok(SweepOutcome {
        total,
        skipped,
        started: t0,
        metrics_csv,
        metrics_json,
        figure,
    })
}

fn metrics_csv(results: &[CellResult]) -> String {
    let mut s = String::from(
        "id,noise,direction,angle_deg,rms_displacement_m,max_displacement_m,\
         rms_displacement_aimed_m,volume_nrmse,correlation,depth_rmse_m,depth_coverage,\
         truth_depth_rmse_m,truth_depth_coverage,seconds\n",
    );
    for r in results {
        s.push_str(&format!(
            "{},{},{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.4},{},{},{:.3}\n",
            r.id,
            r.noise,
            r.direction.map_or("none", Rotation::name),
            r.angle_deg,
            r.rms_displacement_m,
            r.max_displacement_m,
            r.rms_displacement_aimed_m,
            r.volume_nrmse,
            r.correlation,
            r.depth_rmse_m,
            r.depth_coverage,
            r.truth_depth_rmse_m
                .map_or(String::new(), |v| format!("{v:.6}")),
            r.truth_depth_coverage
                .map_or(String::new(), |v| format!("{v:.4}")),
            r.seconds
        ));
    }
    s
}

/// The Fig. S3-like grid: one row per (noise case, direction) in the sweep file's order,
/// one column per angle (the 0° column repeats the correctly calibrated cell of that
/// noise case); each tile the cell's front MIP (normalised to its maximum) in viridis over
/// the volume box's x and y, framed red (noise-free synthetic), yellow (noisy synthetic)
/// or blue (measured), as in the supplement.
fn figure(
    results: &[CellResult],
    spec: &SweepSpec,
    noise_cases: &[bool],
    measured: bool,
    bbox: &VolumeBox,
) -> Result<nlos_io::figure::PanelGrid, nlos_io::figure::FigureError> {
    use nlos_io::figure::{Axis, ColourBar, PanelGrid, Tile, Unit};
    let find = |noise: bool, dir: Rotation, angle: f64| {
        results.iter().find(|r| {
            r.noise == noise && r.angle_deg == angle && (angle == 0.0 || r.direction == Some(dir))
        })
    };
    let colour = |noise: bool| match (measured, noise) {
        (true, _) => [40, 90, 220],
        (false, false) => [220, 40, 40],
        (false, true) => [235, 200, 30],
    };
    let case = |noise: bool| match (measured, noise) {
        (true, _) => "measured",
        (false, false) => "noise-free",
        (false, true) => "Poisson noise",
    };
    let mut rows = Vec::new();
    let mut tiles = Vec::new();
    for &noise in noise_cases {
        for &dir in &spec.directions {
            rows.push(format!("{}, {}", case(noise), dir.name()));
            for &angle in &spec.angles_deg {
                tiles.push(match find(noise, dir, angle) {
                    Some(r)
                        if !r.mip.data.is_empty()
                            && r.mip.data.len() == r.mip.rows * r.mip.cols =>
                    {
                        Some(Tile::new(
                            r.mip.cols,
                            r.mip.rows,
                            r.mip.data.iter().map(|&v| v as f64).collect(),
                            colour(noise),
                        )?)
                    }
                    _ => None,
                });
            }
        }
    }
    let caption = if measured {
        "front MIP of each cell (blue frame: measured); rows: direction of the wall error, columns: its angle"
    } else {
        "front MIP of each cell (red frame: noise-free, yellow: Poisson noise); rows: direction, columns: angle of the wall error"
    };
    PanelGrid::new(
        "Relay-wall mis-calibration sweep",
        caption,
        Axis::new("x", Unit::Metre, bbox.max[0], bbox.min[0])?,
        Axis::new("y", Unit::Metre, bbox.min[1], bbox.max[1])?,
        ColourBar::linear("MIP / cell maximum", Some((0.0, 1.0)))?,
        spec.angles_deg.iter().map(|a| format!("{a}°")).collect(),
        rows,
        tiles,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tilted_planar_scan_gives_its_plane_facing_the_scanner() {
        let n = DVec3::new(0.1, 0.0, 1.0).normalize();
        let u = n.cross(DVec3::Y).normalize();
        let scan = ScanPoints::grid_on_plane(DVec3::new(0.0, 0.0, 0.2), n, u, [1.0, 1.0], [4, 4]);
        let o = DVec3::new(0.0, 0.0, 1.5);
        let p = wall_plane(&scan, o).expect("planar");
        assert!(p.distance(o) > 0.0);
        assert!((p.normal.dot(n).abs() - 1.0).abs() < 1e-12);
        for q in &scan.points {
            assert!(p.distance(*q).abs() < 1e-12);
        }
        let on_wall = scan.points[5];
        assert!(matches!(
            wall_plane(&scan, on_wall),
            Err(AblationError::Wall(_))
        ));
    }

    #[test]
    fn spec_fields_out_of_range_are_named() {
        let spec: SweepSpec =
            serde_json::from_str(r#"{"scene": "s.json", "angles_deg": [0, 50]}"#).expect("json");
        let e = spec.validate().expect_err("50 degrees");
        assert!(e.starts_with("field `angles_deg[1]`"), "{e}");
        let spec: SweepSpec =
            serde_json::from_str(r#"{"scene": "s.json", "capture": "c.h5"}"#).expect("json");
        assert!(spec.validate().is_err());
    }
}
