//! The JSON scene loader: a scene file ([`SceneFile`]) becomes a [`RenderJob`].
//!
//! The format is documented field by field in `docs/scene-format.md`; the shipped scenes
//! are in `scenes/`. Every problem is a [`SceneError`] that names the scene file and the
//! JSON path of the offending field; no input makes the loader panic.
//!
//! ```
//! use nlos_render::scene::parse_scene;
//! use std::path::Path;
//!
//! let json = r#"{
//!   "wall": {"center": [0, 0, 0], "normal": [0, 0, 1], "size_m": [1, 1]},
//!   "capture": {"mode": "confocal", "laser_origin": [0, 0, 1], "sensor_origin": [0, 0, 1],
//!               "scan": {"type": "grid", "n": [4, 4]}},
//!   "hidden": [{"shape": {"type": "rectangle", "size_m": [0.1, 0.1]},
//!               "translation": [0, 0, 0.5]}]
//! }"#;
//! let job = parse_scene(json, Path::new(".")).unwrap();
//! assert_eq!(job.setup.sensors.len(), 16);
//! assert_eq!(job.geometry.triangles.len(), 2 + 2); // the patch and the wall
//!
//! let err = parse_scene(&json.replace("\"size_m\": [1, 1]", "\"size_m\": [1, 1], \"albdo\": 1"),
//!     Path::new(".")).unwrap_err();
//! assert!(err.to_string().starts_with("<inline>: wall.albdo: unknown field `albdo`"), "{err}");
//! ```

mod mesh;
mod pattern;
mod spec;

pub use spec::*;

use std::path::{Path, PathBuf};

use glam::DVec3;
use nlos_core::{Capture, CaptureMode, JitterModel, ScanPoints, SensorModel, TimeAxis};
use thiserror::Error;

use crate::world::{
    CaptureSetup, Gamma, Geometry, Material, Method, RenderJob, RenderSettings, Role, Wall,
};

pub use mesh::{load_mesh, rotation_matrix, shape_triangles, DEGENERATE_AREA_M2};
pub use pattern::{EDGE_TOLERANCE_M, PLANE_TOLERANCE_M};

/// Errors of the scene loader. Each names the scene file; field errors name the JSON
/// path too (`hidden[1].material.albedo`).
#[derive(Debug, Error)]
pub enum SceneError {
    /// The scene file itself could not be read.
    #[error("{file}: cannot read the scene file")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    /// The text is not JSON.
    #[error("{file}:{line}:{column}: malformed JSON: {msg}")]
    Syntax {
        file: String,
        line: usize,
        column: usize,
        msg: String,
    },
    /// A field is unknown, missing, of the wrong type or out of range.
    #[error("{file}: {path}: {msg}")]
    Field {
        file: String,
        path: String,
        msg: String,
    },
    /// A mesh, point or Γ file referenced by the scene is missing or bad.
    #[error("{file}: {path}: {referenced}: {msg}")]
    Referenced {
        file: String,
        path: String,
        referenced: String,
        msg: String,
    },
    /// The capture would not fit in memory.
    #[error("{file}: {path}: {msg}")]
    TooLarge {
        file: String,
        path: String,
        msg: String,
    },
    /// A bug in the loader (a caught panic); please report it with the scene.
    #[error("{file}: internal error of the scene loader: {msg}")]
    Internal { file: String, msg: String },
}

impl SceneError {
    /// The JSON path the error is about, if any.
    pub fn json_path(&self) -> Option<&str> {
        match self {
            SceneError::Field { path, .. }
            | SceneError::Referenced { path, .. }
            | SceneError::TooLarge { path, .. } => Some(path),
            _ => None,
        }
    }
}

/// Where errors point: the scene file's name and the folder relative paths start from.
pub(crate) struct Ctx {
    pub file: String,
    pub base: PathBuf,
    pub memory_limit: u128,
}

impl Ctx {
    pub fn field(&self, path: impl Into<String>, msg: impl Into<String>) -> SceneError {
        SceneError::Field {
            file: self.file.clone(),
            path: path.into(),
            msg: msg.into(),
        }
    }
    pub fn referenced(
        &self,
        path: impl Into<String>,
        referenced: &Path,
        msg: impl Into<String>,
    ) -> SceneError {
        SceneError::Referenced {
            file: self.file.clone(),
            path: path.into(),
            referenced: referenced.display().to_string(),
            msg: msg.into(),
        }
    }
    pub fn too_large(&self, path: impl Into<String>, msg: impl Into<String>) -> SceneError {
        SceneError::TooLarge {
            file: self.file.clone(),
            path: path.into(),
            msg: msg.into(),
        }
    }
    pub fn resolve(&self, rel: &str) -> PathBuf {
        self.base.join(rel)
    }

    /// A unit vector (length within 1e-3 of 1, renormalised).
    pub fn unit(&self, path: &str, v: [f64; 3]) -> Result<DVec3, SceneError> {
        let v = DVec3::from_array(v);
        let len = v.length();
        if !len.is_finite() || len == 0.0 {
            return Err(self.field(path, "is a zero vector; expected a unit vector"));
        }
        if (len - 1.0).abs() > UNIT_TOLERANCE {
            return Err(self.field(path, format!("has length {len}; expected a unit vector")));
        }
        Ok(v / len)
    }
    pub fn in01(&self, path: &str, v: f64) -> Result<f64, SceneError> {
        if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
            return Err(self.field(path, format!("expected a number in [0, 1], got {v}")));
        }
        Ok(v)
    }
    pub fn positive(&self, path: &str, v: f64) -> Result<f64, SceneError> {
        if !(v.is_finite() && v > 0.0) {
            return Err(self.field(path, format!("expected a positive number, got {v}")));
        }
        Ok(v)
    }
    pub fn non_negative(&self, path: &str, v: f64) -> Result<f64, SceneError> {
        if !(v.is_finite() && v >= 0.0) {
            return Err(self.field(path, format!("expected a number >= 0, got {v}")));
        }
        Ok(v)
    }
    pub fn finite3(&self, path: &str, v: [f64; 3]) -> Result<DVec3, SceneError> {
        if v.iter().any(|x| !x.is_finite()) {
            return Err(self.field(path, format!("expected finite numbers, got {v:?}")));
        }
        Ok(DVec3::from_array(v))
    }
}

/// How far a unit vector's length may be from 1 before it is an error.
pub const UNIT_TOLERANCE: f64 = 1e-3;

/// Default memory limit when /proc/meminfo cannot be read: 8 GiB.
pub const FALLBACK_MEMORY_BYTES: u128 = nlos_core::limits::FALLBACK_MEMORY_BYTES as u128;

/// The largest capture the loader accepts, in bytes: half of `MemAvailable` from
/// /proc/meminfo (the renderer keeps the expectation and the Poisson draw), or half of
/// 8 GiB when that cannot be read (`nlos_core::limits::memory_budget_bytes`).
pub fn memory_limit_bytes() -> u128 {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok();
    nlos_core::limits::memory_budget_bytes(meminfo.as_deref()) as u128
}

/// Reads an input file whole within its limit (`nlos_core::limits`: the text limit for
/// scene, point and Γ files, the memory budget for meshes); a device, pipe or folder, or
/// a file over the limit, is an error that says so.
pub fn read_input(path: &Path, what: &str, binary: bool) -> std::io::Result<Vec<u8>> {
    use nlos_core::limits;
    use std::io::Read;
    let invalid = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidInput, m);
    let meta = std::fs::metadata(path)?;
    let budget = memory_limit_bytes() as u64;
    let limit = if binary {
        limits::binary_limit_bytes(budget)
    } else {
        limits::text_limit_bytes(budget)
    };
    limits::check_input(&meta, limit, what).map_err(|e| invalid(e.to_string()))?;
    let mut out = Vec::new();
    std::fs::File::open(path)?
        .take(limit.saturating_add(1))
        .read_to_end(&mut out)?;
    if out.len() as u64 > limit {
        return Err(invalid(format!(
            "{what} grew over the limit of {limit} bytes while being read"
        )));
    }
    Ok(out)
}

/// [`read_input`] of a UTF-8 text file.
pub fn read_input_text(path: &Path, what: &str) -> std::io::Result<String> {
    String::from_utf8(read_input(path, what, false)?).map_err(|e| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{what} is not UTF-8 text: {e}"),
        )
    })
}

/// Reads and compiles a scene file. Relative paths in it are relative to its folder.
pub fn load_scene(path: &Path) -> Result<RenderJob, SceneError> {
    let file = path.display().to_string();
    let text = read_input_text(path, "scene file").map_err(|source| SceneError::Io {
        file: file.clone(),
        source,
    })?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let ctx = Ctx {
        file,
        base,
        memory_limit: memory_limit_bytes(),
    };
    compile_guarded(&text, &ctx)
}

/// Compiles scene JSON text; relative paths are resolved against `base_dir`. Errors name
/// the file `<inline>`.
pub fn parse_scene(json: &str, base_dir: &Path) -> Result<RenderJob, SceneError> {
    let ctx = Ctx {
        file: "<inline>".into(),
        base: base_dir.to_path_buf(),
        memory_limit: memory_limit_bytes(),
    };
    compile_guarded(json, &ctx)
}

/// Parses the JSON into a [`SceneFile`] without compiling it (`file` names the source in
/// errors).
pub fn parse_scene_file(json: &str, file: &str) -> Result<SceneFile, SceneError> {
    let mut de = serde_json::Deserializer::from_str(json);
    let parsed: Result<SceneFile, _> = serde_path_to_error::deserialize(&mut de);
    let scene = parsed.map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        json_error(file, &path, inner)
    })?;
    de.end().map_err(|e| json_error(file, ".", e))?;
    Ok(scene)
}

fn json_error(file: &str, path: &str, e: serde_json::Error) -> SceneError {
    use serde_json::error::Category;
    match e.classify() {
        Category::Data => SceneError::Field {
            file: file.into(),
            path: if path == "." {
                "(top level)".into()
            } else {
                path.into()
            },
            msg: e.to_string(),
        },
        Category::Syntax | Category::Eof | Category::Io => {
            let mut msg = e.to_string();
            // serde_json appends " at line L column C"; the variant carries them already.
            if let Some(i) = msg.rfind(" at line ") {
                msg.truncate(i);
            }
            SceneError::Syntax {
                file: file.into(),
                line: e.line(),
                column: e.column(),
                msg,
            }
        }
    }
}

fn compile_guarded(text: &str, ctx: &Ctx) -> Result<RenderJob, SceneError> {
    let scene = parse_scene_file(text, &ctx.file)?;
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| compile(&scene, ctx))) {
        Ok(r) => r,
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "panic".into());
            Err(SceneError::Internal {
                file: ctx.file.clone(),
                msg,
            })
        }
    }
}

/// Compiles a parsed scene. Relative paths resolve against `base_dir`; `file` names the
/// scene in errors.
pub fn compile_scene(
    scene: &SceneFile,
    file: &str,
    base_dir: &Path,
) -> Result<RenderJob, SceneError> {
    let ctx = Ctx {
        file: file.into(),
        base: base_dir.to_path_buf(),
        memory_limit: memory_limit_bytes(),
    };
    compile(scene, &ctx)
}

fn compile(scene: &SceneFile, ctx: &Ctx) -> Result<RenderJob, SceneError> {
    let wall = compile_wall(&scene.wall, ctx)?;
    let time = compile_time(&scene.time, ctx)?;
    let setup = compile_capture(&scene.capture, &wall, time, ctx)?;
    let gamma = compile_gamma(scene.gamma.as_ref(), setup.sensors.len(), ctx)?;

    let mut geometry = Geometry::default();
    for (i, h) in scene.hidden.iter().enumerate() {
        let faces = mesh::build_hidden(h, &format!("hidden[{i}]"), ctx)?;
        if h.face_albedo.is_some() {
            geometry.push_faces(faces, Role::Hidden);
        } else {
            let material = faces[0].1;
            geometry.push_mesh(faces.into_iter().map(|(t, _)| t), material, Role::Hidden);
        }
    }
    geometry.push_mesh(
        wall.triangles(),
        Material::Lambertian {
            albedo: wall.albedo,
        },
        Role::Wall,
    );

    let sensor = compile_sensor(&scene.sensor, ctx)?;
    let settings = compile_render(&scene.render, ctx)?;
    Ok(RenderJob {
        geometry,
        wall,
        setup,
        gamma,
        sensor,
        settings,
    })
}

fn compile_wall(w: &WallSpec, ctx: &Ctx) -> Result<Wall, SceneError> {
    let centre = ctx.finite3("wall.center", w.center)?;
    let normal = ctx.unit("wall.normal", w.normal)?;
    let u_axis = match w.u_axis {
        Some(u) => {
            let u = ctx.unit("wall.u_axis", u)?;
            if u.dot(normal).abs() > UNIT_TOLERANCE {
                return Err(ctx.field(
                    "wall.u_axis",
                    format!(
                        "must be perpendicular to wall.normal (u·n = {})",
                        u.dot(normal)
                    ),
                ));
            }
            (u - normal * u.dot(normal)).normalize()
        }
        None => {
            let a = if normal.x.abs() < 0.9 {
                DVec3::X
            } else {
                DVec3::Y
            };
            (a - normal * a.dot(normal)).normalize()
        }
    };
    for (k, s) in w.size_m.iter().enumerate() {
        ctx.positive(&format!("wall.size_m[{k}]"), *s)?;
    }
    let albedo = ctx.in01("wall.albedo", w.albedo)?;
    Ok(Wall {
        centre,
        normal,
        u_axis,
        size: w.size_m,
        albedo,
    })
}

fn compile_time(t: &TimeSpec, ctx: &Ctx) -> Result<TimeAxis, SceneError> {
    if t.bins == 0 {
        return Err(ctx.field("time.bins", "must be at least 1"));
    }
    let (unit, value, w) = t
        .bin_width
        .resolve()
        .map_err(|m| ctx.field("time.bin_width", m))?;
    if !(w.is_finite() && w > 0.0) {
        return Err(ctx.field(
            format!("time.bin_width.{unit}"),
            format!("expected a positive number, got {value}"),
        ));
    }
    let (unit, _, s) = t.start.resolve().map_err(|m| ctx.field("time.start", m))?;
    if !s.is_finite() {
        return Err(ctx.field(format!("time.start.{unit}"), "expected a finite number"));
    }
    TimeAxis::new(t.bins, w, s, t.path_timing).map_err(|e| ctx.field("time", e.to_string()))
}

fn compile_capture(
    c: &CaptureSpec,
    wall: &Wall,
    time: TimeAxis,
    ctx: &Ctx,
) -> Result<CaptureSetup, SceneError> {
    let laser_origin = ctx.finite3("capture.laser_origin", c.laser_origin)?;
    let sensor_origin = ctx.finite3("capture.sensor_origin", c.sensor_origin)?;
    let mode_name = match c.mode {
        CaptureMode::Confocal => "confocal",
        CaptureMode::Exhaustive => "exhaustive",
        CaptureMode::SingleLaser => "single_laser",
    };
    let (need, forbid): (&[&str], &[&str]) = match c.mode {
        CaptureMode::Confocal => (&["scan"], &["lasers", "laser_point", "sensors"]),
        CaptureMode::Exhaustive => (&["lasers", "sensors"], &["scan", "laser_point"]),
        CaptureMode::SingleLaser => (&["laser_point", "sensors"], &["scan", "lasers"]),
    };
    let present = |f: &str| match f {
        "scan" => c.scan.is_some(),
        "lasers" => c.lasers.is_some(),
        "laser_point" => c.laser_point.is_some(),
        _ => c.sensors.is_some(),
    };
    for f in need {
        if !present(f) {
            return Err(ctx.field(
                format!("capture.{f}"),
                format!("is required by a {mode_name} capture"),
            ));
        }
    }
    for f in forbid {
        if present(f) {
            return Err(ctx.field(
                format!("capture.{f}"),
                format!(
                    "does not apply to a {mode_name} capture (it takes {})",
                    need.join(" and ")
                ),
            ));
        }
    }
    let build = |name: &str, p: &Option<PatternSpec>| -> Result<ScanPoints, SceneError> {
        match p {
            Some(p) => pattern::build(p, &format!("capture.{name}"), wall, ctx),
            None => Err(ctx.field(format!("capture.{name}"), "is required")),
        }
    };
    let (lasers, sensors) = match c.mode {
        CaptureMode::Confocal => {
            let s = build("scan", &c.scan)?;
            (s.clone(), s)
        }
        CaptureMode::Exhaustive => (build("lasers", &c.lasers)?, build("sensors", &c.sensors)?),
        CaptureMode::SingleLaser => {
            let p = c.laser_point.unwrap_or_default();
            let p = ctx.finite3("capture.laser_point", p)?;
            let p = pattern::on_wall(p, wall).map_err(|m| ctx.field("capture.laser_point", m))?;
            let l = ScanPoints::new(vec![p], vec![wall.normal], None)
                .map_err(|e| ctx.field("capture.laser_point", e.to_string()))?;
            (l, build("sensors", &c.sensors)?)
        }
    };
    let n = match c.mode {
        CaptureMode::Exhaustive => lasers.len().checked_mul(sensors.len()),
        _ => Some(sensors.len()),
    };
    let n =
        n.ok_or_else(|| ctx.too_large("capture", "the number of laser × sensor pairs overflows"))?;
    Capture::check_size(n, time.bins, ctx.memory_limit).map_err(|e| {
        ctx.too_large(
            "capture",
            format!("{e} (half the available memory); use fewer points or bins, or a narrower time window"),
        )
    })?;
    Ok(CaptureSetup {
        mode: c.mode,
        laser_origin,
        sensor_origin,
        lasers,
        sensors,
        time,
    })
}

fn compile_gamma(g: Option<&GammaSpec>, n_sensors: usize, ctx: &Ctx) -> Result<Gamma, SceneError> {
    let Some(g) = g else {
        return Ok(Gamma::Map(vec![1.0; n_sensors]));
    };
    let geometric = [
        g.photons_per_pulse.is_some(),
        g.detector_area_m2.is_some(),
        g.spot_area_m2.is_some(),
    ];
    let forms = [
        geometric.iter().any(|&b| b) || g.pulses.is_some(),
        g.map.is_some(),
        g.map_file.is_some(),
    ];
    let count = forms.iter().filter(|&&b| b).count();
    if count != 1 {
        return Err(ctx.field(
            "gamma",
            "give exactly one of: photons_per_pulse + detector_area_m2 + spot_area_m2 (Eq. S14), map, map_file",
        ));
    }
    if forms[0] {
        let need = |v: Option<f64>, name: &str| -> Result<f64, SceneError> {
            match v {
                Some(v) => ctx.positive(&format!("gamma.{name}"), v),
                None => Err(ctx.field(
                    format!("gamma.{name}"),
                    "is required for Γ from the geometry (Eq. S14)",
                )),
            }
        };
        let n_o = need(g.photons_per_pulse, "photons_per_pulse")?;
        let pulses = match g.pulses {
            Some(p) => ctx.positive("gamma.pulses", p)?,
            None => 1.0,
        };
        let photons = n_o * pulses;
        if !photons.is_finite() {
            return Err(ctx.field("gamma.pulses", "photons_per_pulse × pulses overflows"));
        }
        return Ok(Gamma::FromGeometry {
            photons_per_pulse: photons,
            detector_area_m2: need(g.detector_area_m2, "detector_area_m2")?,
            spot_area_m2: need(g.spot_area_m2, "spot_area_m2")?,
        });
    }
    let (values, path) = if let Some(m) = &g.map {
        (m.clone(), "gamma.map".to_string())
    } else {
        let rel = g.map_file.clone().unwrap_or_default();
        let p = ctx.resolve(&rel);
        (
            pattern::read_numbers(&p, ctx, "gamma.map_file")?,
            "gamma.map_file".to_string(),
        )
    };
    if values.len() != n_sensors {
        return Err(ctx.field(
            path,
            format!(
                "has {} values but the capture has {n_sensors} sensor points",
                values.len()
            ),
        ));
    }
    for (i, v) in values.iter().enumerate() {
        if !(v.is_finite() && *v >= 0.0) {
            return Err(ctx.field(
                format!("{path}[{i}]"),
                format!("expected a finite number >= 0, got {v}"),
            ));
        }
    }
    Ok(Gamma::Map(values))
}

fn compile_sensor(s: &SensorSpec, ctx: &Ctx) -> Result<SensorModel, SceneError> {
    let jitter = match &s.jitter {
        None => None,
        Some(j) => {
            let sigma = ctx.positive("sensor.jitter.sigma_ps", j.sigma_ps)?;
            let base = JitterModel::gaussian(sigma);
            let m = JitterModel {
                mu_ps: match j.mu_ps {
                    Some(v) => ctx.positive("sensor.jitter.mu_ps", v)?,
                    None => base.mu_ps,
                },
                sigma_ps: sigma,
                kappa0_ps: match j.kappa0_ps {
                    Some(v) => ctx.positive("sensor.jitter.kappa0_ps", v)?,
                    None => base.kappa0_ps,
                },
                kappa1: match j.kappa1 {
                    Some(v) => ctx.positive("sensor.jitter.kappa1", v)?,
                    None => base.kappa1,
                },
                gamma: match j.gamma {
                    Some(v) => ctx.non_negative("sensor.jitter.gamma", v)?,
                    None => base.gamma,
                },
            };
            m.validate()
                .map_err(|e| ctx.field("sensor.jitter", e.to_string()))?;
            Some(m)
        }
    };
    let bias = ctx.non_negative("sensor.bias", s.bias)?;
    let model = SensorModel {
        jitter,
        bias,
        poisson: s.poisson,
        seed: s.seed,
    };
    model
        .validate()
        .map_err(|e| ctx.field("sensor", e.to_string()))?;
    Ok(model)
}

/// Default tolerances of the deterministic integrator.
pub const DEFAULT_MAX_SOLID_ANGLE_SR: f64 = 1e-3;
pub const DEFAULT_MAX_FOOTPRINT_BINS: f64 = 0.5;
/// Default cluster thresholds of the hierarchical integrator (BENCHMARKS.md).
pub const DEFAULT_CLUSTER_SOLID_ANGLE_SR: f64 = 2e-3;
pub const DEFAULT_CLUSTER_FOOTPRINT_BINS: f64 = 64.0;
/// The hierarchical integrator's time-footprint limit for what is not clustered. Wider
/// than `deterministic`'s: on the bunny 8 bins give the same capture as 0.5 bins to
/// 3·10⁻⁸ (rel. L2 at 4 ps) in a ninth of the CPU time (BENCHMARKS.md, "Time at equal
/// error").
pub const DEFAULT_HIERARCHICAL_MAX_FOOTPRINT_BINS: f64 = 8.0;
/// Default Monte Carlo settings.
pub const DEFAULT_SAMPLES_PER_POINT: u64 = 4096;
pub const DEFAULT_MAX_BOUNCES: u32 = 3;

fn compile_render(r: &RenderSpec, ctx: &Ctx) -> Result<RenderSettings, SceneError> {
    let method = match &r.method {
        None => Method::Deterministic {
            max_solid_angle_sr: DEFAULT_MAX_SOLID_ANGLE_SR,
            max_footprint_bins: DEFAULT_MAX_FOOTPRINT_BINS,
        },
        Some(m) => {
            let (name, forbidden): (&str, &[(&str, bool)]) = match m.kind {
                MethodKind::Deterministic => (
                    "deterministic",
                    &[
                        ("samples_per_point", m.samples_per_point.is_some()),
                        ("max_bounces", m.max_bounces.is_some()),
                        ("sampling", m.sampling.is_some()),
                        ("cluster_solid_angle_sr", m.cluster_solid_angle_sr.is_some()),
                        ("cluster_footprint_bins", m.cluster_footprint_bins.is_some()),
                    ],
                ),
                MethodKind::Hierarchical => (
                    "hierarchical",
                    &[
                        ("samples_per_point", m.samples_per_point.is_some()),
                        ("max_bounces", m.max_bounces.is_some()),
                        ("sampling", m.sampling.is_some()),
                    ],
                ),
                MethodKind::MonteCarlo => (
                    "monte_carlo",
                    &[
                        ("max_solid_angle_sr", m.max_solid_angle_sr.is_some()),
                        ("max_footprint_bins", m.max_footprint_bins.is_some()),
                        ("cluster_solid_angle_sr", m.cluster_solid_angle_sr.is_some()),
                        ("cluster_footprint_bins", m.cluster_footprint_bins.is_some()),
                    ],
                ),
            };
            if let Some((f, _)) = forbidden.iter().find(|(_, set)| *set) {
                return Err(ctx.field(
                    format!("render.method.{f}"),
                    format!("does not apply to the {name} method"),
                ));
            }
            match m.kind {
                MethodKind::Deterministic => Method::Deterministic {
                    max_solid_angle_sr: match m.max_solid_angle_sr {
                        Some(v) => ctx.positive("render.method.max_solid_angle_sr", v)?,
                        None => DEFAULT_MAX_SOLID_ANGLE_SR,
                    },
                    max_footprint_bins: match m.max_footprint_bins {
                        Some(v) => ctx.positive("render.method.max_footprint_bins", v)?,
                        None => DEFAULT_MAX_FOOTPRINT_BINS,
                    },
                },
                MethodKind::Hierarchical => {
                    let get = |f: &str, v: Option<f64>, d: f64| match v {
                        Some(v) => ctx.positive(&format!("render.method.{f}"), v),
                        None => Ok(d),
                    };
                    Method::Hierarchical {
                        cluster_solid_angle_sr: get(
                            "cluster_solid_angle_sr",
                            m.cluster_solid_angle_sr,
                            DEFAULT_CLUSTER_SOLID_ANGLE_SR,
                        )?,
                        cluster_footprint_bins: get(
                            "cluster_footprint_bins",
                            m.cluster_footprint_bins,
                            DEFAULT_CLUSTER_FOOTPRINT_BINS,
                        )?,
                        max_solid_angle_sr: get(
                            "max_solid_angle_sr",
                            m.max_solid_angle_sr,
                            DEFAULT_MAX_SOLID_ANGLE_SR,
                        )?,
                        max_footprint_bins: get(
                            "max_footprint_bins",
                            m.max_footprint_bins,
                            DEFAULT_HIERARCHICAL_MAX_FOOTPRINT_BINS,
                        )?,
                    }
                }
                MethodKind::MonteCarlo => {
                    let samples = m.samples_per_point.unwrap_or(DEFAULT_SAMPLES_PER_POINT);
                    if samples == 0 {
                        return Err(
                            ctx.field("render.method.samples_per_point", "must be at least 1")
                        );
                    }
                    let bounces = m.max_bounces.unwrap_or(DEFAULT_MAX_BOUNCES);
                    if bounces == 0 {
                        return Err(ctx.field("render.method.max_bounces", "must be at least 1"));
                    }
                    Method::MonteCarlo {
                        samples_per_point: samples,
                        max_bounces: bounces,
                    }
                }
            }
        }
    };
    Ok(RenderSettings {
        method,
        seed: r.seed,
        threads: r.threads,
        terms: r.terms,
        direct: r.direct,
        sampling: r
            .method
            .as_ref()
            .and_then(|m| m.sampling)
            .unwrap_or_default(),
    })
}
