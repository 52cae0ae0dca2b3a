//! The serde description of a scene file ([`SceneFile`] and its parts).
//!
//! Every struct denies unknown fields, so a typo is an error naming the field. Variant
//! kinds (`"type": "grid"`, `"type": "lambertian"`, ...) are flat structs with a `type`
//! tag and optional fields rather than serde-tagged enums: serde reports the exact JSON
//! path of a bad value inside a flat struct, and the loader then checks which fields
//! each kind needs and accepts. docs/scene-format.md documents every field.

use nlos_core::{CaptureMode, PathTiming};
use serde::Deserialize;

use crate::world::Terms;

/// A whole scene file.
///
/// ```json
/// { "wall": {...}, "capture": {...}, "time": {...}, "gamma": {...},
///   "hidden": [...], "sensor": {...}, "render": {...} }
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// Free text, ignored.
    #[serde(default)]
    pub description: Option<String>,
    pub wall: WallSpec,
    pub capture: CaptureSpec,
    #[serde(default)]
    pub time: TimeSpec,
    /// Γ(s) of Eq. S14; absent means Γ = 1 at every sensor point.
    #[serde(default)]
    pub gamma: Option<GammaSpec>,
    #[serde(default)]
    pub hidden: Vec<HiddenSpec>,
    #[serde(default)]
    pub sensor: SensorSpec,
    #[serde(default)]
    pub render: RenderSpec,
}

impl SceneFile {
    /// Every file the scene names (meshes, point files, the Γ map file), as written in
    /// the scene (relative paths are relative to the scene file's folder).
    pub fn referenced_files(&self) -> Vec<&str> {
        let c = &self.capture;
        let patterns = [&c.scan, &c.lasers, &c.sensors];
        self.hidden
            .iter()
            .filter_map(|h| h.mesh.as_deref())
            .chain(
                patterns
                    .into_iter()
                    .filter_map(|p| p.as_ref().and_then(|p| p.path.as_deref())),
            )
            .chain(self.gamma.as_ref().and_then(|g| g.map_file.as_deref()))
            .collect()
    }
}

/// `"wall": {"center": [0,0,0], "normal": [0,0,1], "u_axis": [1,0,0], "size_m": [2,2], "albedo": 1}`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSpec {
    /// Centre of the patch, metres.
    pub center: [f64; 3],
    /// Unit normal toward the hidden scene and the devices.
    pub normal: [f64; 3],
    /// Unit in-plane axis u (perpendicular to the normal); v = normal × u. Default: the
    /// world axis (x, else y) least aligned with the normal, projected onto the plane.
    #[serde(default)]
    pub u_axis: Option<[f64; 3]>,
    /// Extent along u and v, metres.
    pub size_m: [f64; 2],
    /// Wall albedo ρ in [0, 1]; default 1.
    #[serde(default = "one")]
    pub albedo: f64,
}

/// `"capture": {"mode": "confocal", "laser_origin": [..], "sensor_origin": [..], "scan": PATTERN}`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureSpec {
    /// `confocal`, `exhaustive` or `single_laser`.
    pub mode: CaptureMode,
    /// Laser origin o, metres.
    pub laser_origin: [f64; 3],
    /// Detector origin d, metres.
    pub sensor_origin: [f64; 3],
    /// Confocal: the scan points (l = s).
    #[serde(default)]
    pub scan: Option<PatternSpec>,
    /// Exhaustive: the laser points.
    #[serde(default)]
    pub lasers: Option<PatternSpec>,
    /// Single laser: the one laser point on the wall, world metres.
    #[serde(default)]
    pub laser_point: Option<[f64; 3]>,
    /// Exhaustive and single laser: the sensor points.
    #[serde(default)]
    pub sensors: Option<PatternSpec>,
}

/// Kind of a scan pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PatternKind {
    Grid,
    Circles,
    Random,
    Spiral,
    File,
    List,
}

/// A set of points on the wall. Offsets (`center_uv`) and sizes are in the wall's (u, v)
/// frame, metres, relative to the wall centre.
///
/// ```json
/// {"type": "grid", "n": [64, 64], "size_m": [0.8, 0.8]}
/// {"type": "circles", "rings": 4, "points_per_ring": 16, "radius_m": 0.5}
/// {"type": "random", "count": 500, "size_m": [1, 1], "seed": 7}
/// {"type": "spiral", "count": 500, "radius_m": 0.5}
/// {"type": "file", "path": "points.csv"}
/// {"type": "list", "points": [[0, 0, 0], [0.1, 0, 0]]}
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatternSpec {
    #[serde(rename = "type")]
    pub kind: PatternKind,
    /// grid: cells along u and v.
    #[serde(default)]
    pub n: Option<[usize; 2]>,
    /// random, spiral: number of points.
    #[serde(default)]
    pub count: Option<usize>,
    /// grid, random: extent of the covered rectangle (default: the whole wall).
    #[serde(default)]
    pub size_m: Option<[f64; 2]>,
    /// grid, circles, random, spiral: centre offset in (u, v) (default [0, 0]).
    #[serde(default)]
    pub center_uv: Option<[f64; 2]>,
    /// circles: number of rings.
    #[serde(default)]
    pub rings: Option<usize>,
    /// circles: points on each ring.
    #[serde(default)]
    pub points_per_ring: Option<usize>,
    /// circles: radius of the outer ring; spiral: radius of the disk.
    #[serde(default)]
    pub radius_m: Option<f64>,
    /// random: seed of `nlos_core::rng::stream(seed, SCAN_PATTERN, 0)` (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
    /// file: CSV or JSON file, relative to the scene file.
    #[serde(default)]
    pub path: Option<String>,
    /// list: world points, metres.
    #[serde(default)]
    pub points: Option<Vec<[f64; 3]>>,
}

/// A duration given in picoseconds, nanoseconds or metres of optical path — exactly one
/// of them: `{"ps": 4}`, `{"ns": 0.004}` or `{"m": 0.0012}`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Duration {
    #[serde(default)]
    pub ps: Option<f64>,
    #[serde(default)]
    pub ns: Option<f64>,
    #[serde(default)]
    pub m: Option<f64>,
}

impl Duration {
    pub fn from_ps(v: f64) -> Self {
        Self {
            ps: Some(v),
            ..Self::default()
        }
    }
    pub fn from_m(v: f64) -> Self {
        Self {
            m: Some(v),
            ..Self::default()
        }
    }
    /// `(unit, value, metres of optical path)`, or an error unless exactly one unit is
    /// given.
    pub fn resolve(&self) -> Result<(&'static str, f64, f64), String> {
        match (self.ps, self.ns, self.m) {
            (Some(v), None, None) => Ok(("ps", v, v * nlos_core::M_PER_PS)),
            (None, Some(v), None) => Ok(("ns", v, v * 1e3 * nlos_core::M_PER_PS)),
            (None, None, Some(v)) => Ok(("m", v, v)),
            _ => Err("give exactly one of ps, ns, m (e.g. {\"ps\": 4})".into()),
        }
    }
}

/// `"time": {"bins": 2048, "bin_width": {"ps": 4}, "start": {"ps": 0}, "path_timing": "exclude_device_legs"}`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSpec {
    #[serde(default = "default_bins")]
    pub bins: usize,
    #[serde(default = "default_bin_width")]
    pub bin_width: Duration,
    /// Path length (or time) of the start of bin 0.
    #[serde(default = "default_start")]
    pub start: Duration,
    /// Whether |l−o| and |d−s| count in path time.
    #[serde(default = "default_timing")]
    pub path_timing: PathTiming,
}

impl Default for TimeSpec {
    fn default() -> Self {
        Self {
            bins: default_bins(),
            bin_width: default_bin_width(),
            start: default_start(),
            path_timing: default_timing(),
        }
    }
}

/// Γ(s) of Eq. S14: either from the geometry,
/// `{"photons_per_pulse": 1e8, "pulses": 1e5, "detector_area_m2": 5e-4, "spot_area_m2": 1e-5}`,
/// or a map, `{"map": [..]}` / `{"map_file": "gamma.csv"}` (one value per sensor point).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GammaSpec {
    #[serde(default)]
    pub photons_per_pulse: Option<f64>,
    /// Pulses accumulated per transient; N_o = photons_per_pulse × pulses (default 1).
    #[serde(default)]
    pub pulses: Option<f64>,
    /// Detector aperture A_d, m².
    #[serde(default)]
    pub detector_area_m2: Option<f64>,
    /// Spot area A_s on the wall seen by the detector, m².
    #[serde(default)]
    pub spot_area_m2: Option<f64>,
    #[serde(default)]
    pub map: Option<Vec<f64>>,
    #[serde(default)]
    pub map_file: Option<String>,
}

/// One hidden object: a mesh file or a procedural shape, a transform and a material.
///
/// ```json
/// {"mesh": "meshes/stanford-bunny.obj", "fit": {"size_m": 0.6, "center": [0, 0, 0.5]},
///  "rotation": {"euler_deg": [0, 180, 0]}, "material": {"type": "lambertian", "albedo": 1}}
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HiddenSpec {
    #[serde(default)]
    pub name: Option<String>,
    /// OBJ (`.obj`) or glTF (`.gltf`, `.glb`) file, relative to the scene file.
    #[serde(default)]
    pub mesh: Option<String>,
    #[serde(default)]
    pub shape: Option<ShapeSpec>,
    /// Normalise the mesh first: bounding-box centre to the origin, largest extent size_m.
    #[serde(default)]
    pub fit: Option<FitSpec>,
    #[serde(default)]
    pub scale: Option<Scale>,
    #[serde(default)]
    pub rotation: Option<RotationSpec>,
    #[serde(default)]
    pub translation: Option<[f64; 3]>,
    #[serde(default)]
    pub material: Option<MaterialSpec>,
    /// One reflectance factor in [0, 1] per triangle of the object, in the order the mesh
    /// or shape gives them: each triangle gets the material with its albedo (kd and ks
    /// for the lobed materials) multiplied by its factor. What `nlos fit` writes for a
    /// fitted surface's per-cell albedo.
    #[serde(default)]
    pub face_albedo: Option<Vec<f64>>,
    /// Drop zero-area triangles instead of failing (default false).
    #[serde(default)]
    pub drop_degenerate: bool,
}

/// `"fit": {"size_m": 0.6, "center": [0, 0, 0.5]}`
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitSpec {
    /// Largest bounding-box extent after fitting, metres.
    pub size_m: f64,
    /// Where the bounding-box centre goes (instead of `translation`).
    #[serde(default)]
    pub center: Option<[f64; 3]>,
}

/// A uniform factor or one per axis: `2.0` or `[1, 2, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(untagged, expecting = "a number or an array [sx, sy, sz]")]
pub enum Scale {
    Uniform(f64),
    PerAxis([f64; 3]),
}

/// `{"euler_deg": [rx, ry, rz]}` (R = Rz·Ry·Rx: about x first, then y, then z, fixed
/// axes) or `{"axis": [x, y, z], "angle_deg": a}` (right-handed).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotationSpec {
    #[serde(default)]
    pub euler_deg: Option<[f64; 3]>,
    #[serde(default)]
    pub axis: Option<[f64; 3]>,
    #[serde(default)]
    pub angle_deg: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeKind {
    Rectangle,
    Disk,
    Sphere,
}

/// A procedural shape in its local frame, centred at the origin:
/// `{"type": "rectangle", "size_m": [w, h], "subdivisions": 1}` (xy plane, normal +z,
/// 2·n² triangles), `{"type": "disk", "radius_m": r, "segments": 64}` (xy plane, a fan
/// of `segments` triangles), `{"type": "sphere", "radius_m": r, "subdivisions": 3}`
/// (icosphere, 20·4ⁿ triangles).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeSpec {
    #[serde(rename = "type")]
    pub kind: ShapeKind,
    #[serde(default)]
    pub size_m: Option<[f64; 2]>,
    #[serde(default)]
    pub radius_m: Option<f64>,
    #[serde(default)]
    pub subdivisions: Option<u32>,
    #[serde(default)]
    pub segments: Option<u32>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaterialKind {
    Lambertian,
    Phong,
    Retroreflective,
    CornerCube,
}

/// `{"type": "lambertian", "albedo": 0.8}`, `{"type": "phong", "kd": 0.5, "ks": 0.4,
/// "exponent": 20}`, `{"type": "retroreflective", "kd": 0.2, "ks": 0.7, "exponent": 50}`
/// (a lobe about the incident direction), `{"type": "corner_cube", "albedo": 0.6,
/// "beam_radius_m": 0.01}` (a retroreflecting sheet returning a beam onto a disk about
/// the laser spot: 1/r² in a confocal scan).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    #[serde(rename = "type")]
    pub kind: MaterialKind,
    #[serde(default)]
    pub albedo: Option<f64>,
    #[serde(default)]
    pub kd: Option<f64>,
    #[serde(default)]
    pub ks: Option<f64>,
    #[serde(default)]
    pub exponent: Option<f64>,
    #[serde(default)]
    pub beam_radius_m: Option<f64>,
}

/// `"sensor": {"jitter": {"sigma_ps": 60}, "bias": 0.005, "poisson": true, "seed": 1}`
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// Timing response (Eq. S19–S21); absent is ideal.
    #[serde(default)]
    pub jitter: Option<JitterSpec>,
    /// Background counts per bin b.
    #[serde(default)]
    pub bias: f64,
    #[serde(default)]
    pub poisson: bool,
    #[serde(default)]
    pub seed: u64,
}

/// Eq. S19–S21 parameters in picoseconds. Only `sigma_ps` is required; the defaults give
/// a pure Gaussian (`JitterModel::gaussian`): μ = 6σ, κ0 = 1 ps, κ1 = 1, γ = 0.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JitterSpec {
    pub sigma_ps: f64,
    #[serde(default)]
    pub mu_ps: Option<f64>,
    #[serde(default)]
    pub kappa0_ps: Option<f64>,
    #[serde(default)]
    pub kappa1: Option<f64>,
    #[serde(default)]
    pub gamma: Option<f64>,
}

/// `"render": {"method": {...}, "seed": 0, "threads": 0, "terms": {...}, "direct": false}`
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RenderSpec {
    #[serde(default)]
    pub method: Option<MethodSpec>,
    #[serde(default)]
    pub seed: u64,
    /// 0 = all cores.
    #[serde(default)]
    pub threads: usize,
    #[serde(default)]
    pub terms: Terms,
    #[serde(default)]
    pub direct: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MethodKind {
    Deterministic,
    Hierarchical,
    MonteCarlo,
}

/// `{"type": "deterministic", "max_solid_angle_sr": 1e-3, "max_footprint_bins": 0.5}` or
/// `{"type": "monte_carlo", "samples_per_point": 4096, "max_bounces": 3}`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodSpec {
    #[serde(rename = "type")]
    pub kind: MethodKind,
    #[serde(default)]
    pub max_solid_angle_sr: Option<f64>,
    #[serde(default)]
    pub max_footprint_bins: Option<f64>,
    /// Hierarchical only.
    #[serde(default)]
    pub cluster_solid_angle_sr: Option<f64>,
    #[serde(default)]
    pub cluster_footprint_bins: Option<f64>,
    #[serde(default)]
    pub samples_per_point: Option<u64>,
    #[serde(default)]
    pub max_bounces: Option<u32>,
    /// Monte Carlo only: `"independent"` (default) or `"stratified"`.
    #[serde(default)]
    pub sampling: Option<crate::world::Sampling>,
}

fn one() -> f64 {
    1.0
}
fn default_bins() -> usize {
    2048
}
fn default_bin_width() -> Duration {
    Duration::from_ps(4.0)
}
fn default_start() -> Duration {
    Duration::from_ps(0.0)
}
fn default_timing() -> PathTiming {
    PathTiming::ExcludeDeviceLegs
}
