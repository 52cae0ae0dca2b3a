//! The two-mirror galvo as a ray model with parameters: voltages → beam angles
//! (θ = ε + β·V, [`GalvoModel`]), beam angles → ray ([`GalvoGeometry`]: which mirror the
//! beam meets first, the mirror separation, per-axis angle offsets), the galvo-parameter
//! file ([`GalvoSpec`]: each geometry parameter given or fitted), and the joint fit of
//! the free parameters with the wall pose from the direct-return timing, choosing among
//! the candidate models by BIC ([`fit_galvo_wall`]). Derivation: docs/calibration.md §3,
//! "Galvo model".

use crate::error::{invalid, CalibError};
use crate::wall::{
    beam_path, fit_wall_with, tangent_basis, BeamStart, Covariances, Nuisance, Plane,
    RayObservation, TimeZero, WallFit, WallFitOptions,
};
use glam::DVec3;
use nlos_core::numerics::invert_spd;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::Value;

pub use crate::wall::GalvoModel;

/// Which mirror the laser meets first. The first mirror's deflection is carried through
/// the second unchanged in its own axis (the second mirror's normal is perpendicular
/// to it), so for x first ω_x = sin θx exactly, for y first ω_y = sin θy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MirrorOrder {
    /// ω = (sin θx, cos θx sin θy, cos θx cos θy); the beam leaves the y mirror at
    /// o + e·tan θx·x̂.
    XFirst,
    /// ω = (sin θx cos θy, sin θy, cos θx cos θy) (nlos's built-in
    /// [`crate::galvo_direction`]); the beam leaves the x mirror at o + e·tan θy·ŷ.
    YFirst,
}

impl MirrorOrder {
    pub fn name(self) -> &'static str {
        match self {
            MirrorOrder::XFirst => "x_first",
            MirrorOrder::YFirst => "y_first",
        }
    }
}

/// The galvo's ray geometry in the scanner frame (z along the undeflected beam, x
/// horizontal, y vertical; o = where the undeflected beam leaves the second mirror).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GalvoGeometry {
    pub order: MirrorOrder,
    /// Distance e between the two mirrors' pivots along the undeflected beam, metres.
    pub separation_m: f64,
    /// Added to the optical angles (θx, θy) of ε + β·V: the mirrors' zero errors, rad.
    pub offset_rad: [f64; 2],
}

impl Default for GalvoGeometry {
    /// The built-in model: y mirror first, no separation, no offsets.
    fn default() -> Self {
        Self {
            order: MirrorOrder::YFirst,
            separation_m: 0.0,
            offset_rad: [0.0; 2],
        }
    }
}

/// A beam as it leaves the scanner.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeamRay {
    pub origin: DVec3,
    /// Unit direction.
    pub dir: DVec3,
    /// Path between the mirrors beyond the undeflected beam's e, metres.
    pub internal_path_m: f64,
}

impl BeamRay {
    pub fn start(&self) -> BeamStart {
        BeamStart {
            origin: self.origin,
            internal_path_m: self.internal_path_m,
        }
    }
}

impl GalvoGeometry {
    /// The beam for optical angles θ (before the offsets), leaving from around `o`.
    ///
    /// With the first mirror turning the beam by θ₁ about an axis perpendicular to it,
    /// the beam crosses the gap in a plane that contains the second mirror's axis, so it
    /// meets that axis at e·tan θ₁ from o after a path e/cos θ₁; the second mirror then
    /// turns it by θ₂ about its own (fixed) axis:
    ///
    /// x first: ω = R_x(θy) R_y(θx) ẑ = (sin θx, cos θx sin θy, cos θx cos θy),
    ///          q = o + e tan θx x̂;
    /// y first: ω = R_y(θx) R_x(θy) ẑ = (sin θx cos θy, sin θy, cos θx cos θy),
    ///          q = o + e tan θy ŷ;
    /// internal path s = e (1/cos θ₁ − 1).
    pub fn beam(&self, theta: [f64; 2], o: DVec3) -> BeamRay {
        let tx = theta[0] + self.offset_rad[0];
        let ty = theta[1] + self.offset_rad[1];
        let (sx, cx) = tx.sin_cos();
        let (sy, cy) = ty.sin_cos();
        let e = self.separation_m;
        match self.order {
            MirrorOrder::XFirst => BeamRay {
                origin: o + DVec3::X * (e * sx / cx),
                dir: DVec3::new(sx, cx * sy, cx * cy),
                internal_path_m: e * (1.0 / cx - 1.0),
            },
            MirrorOrder::YFirst => BeamRay {
                origin: o + DVec3::Y * (e * sy / cy),
                dir: DVec3::new(sx * cy, sy, cx * cy),
                internal_path_m: e * (1.0 / cy - 1.0),
            },
        }
    }
}

/// A galvo parameter that is either given or to be fitted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setting<T> {
    Given(T),
    Fit,
}

impl<T: Serialize> Serialize for Setting<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Setting::Given(v) => v.serialize(s),
            Setting::Fit => s.serialize_str("fit"),
        }
    }
}

/// The galvo-parameter file (docs/calibration.md §3, "Galvo-parameter file"):
///
/// ```json
/// { "beta": [[-0.0697, 0.0], [0.0, 0.0698]], "epsilon": [0.0, 0.0],
///   "order": "y_first", "separation_m": 0.012, "offset_rad": [0.001, -0.002] }
/// ```
///
/// `beta` (rad/V, row-major: θx = ε₀ + β₀₀Vx + β₀₁Vy) and `epsilon` (rad) are required;
/// `order` (`x_first`, `y_first` or `fit`), `separation_m` (metres ≥ 0 or `fit`) and
/// `offset_rad` ([θx, θy] rad or `fit`) default to the built-in model (y first, 0, 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GalvoSpec {
    pub beta: [[f64; 2]; 2],
    pub epsilon: [f64; 2],
    pub order: Setting<MirrorOrder>,
    pub separation_m: Setting<f64>,
    pub offset_rad: Setting<[f64; 2]>,
}

/// Largest plausible mirror separation (m) and angle offset (rad) in a galvo file.
const MAX_SEPARATION_M: f64 = 0.5;
const MAX_OFFSET_RAD: f64 = 0.5;

fn describe(v: &Value) -> String {
    let s = v.to_string();
    if s.len() > 60 {
        format!(
            "{}…",
            &s[..s.char_indices().nth(60).map_or(s.len(), |c| c.0)]
        )
    } else {
        s
    }
}

impl GalvoSpec {
    /// Every parameter given.
    pub fn given(linear: GalvoModel, geometry: GalvoGeometry) -> Self {
        Self {
            beta: linear.beta,
            epsilon: linear.epsilon,
            order: Setting::Given(geometry.order),
            separation_m: Setting::Given(geometry.separation_m),
            offset_rad: Setting::Given(geometry.offset_rad),
        }
    }
    /// β and ε given, the geometry fitted (`--galvo-model auto`).
    pub fn fit_all(linear: GalvoModel) -> Self {
        Self {
            beta: linear.beta,
            epsilon: linear.epsilon,
            order: Setting::Fit,
            separation_m: Setting::Fit,
            offset_rad: Setting::Fit,
        }
    }
    pub fn linear(&self) -> GalvoModel {
        GalvoModel {
            beta: self.beta,
            epsilon: self.epsilon,
        }
    }
    /// Whether any parameter is to be fitted.
    pub fn has_free(&self) -> bool {
        self.order == Setting::Fit
            || self.separation_m == Setting::Fit
            || self.offset_rad == Setting::Fit
    }
    /// The model when every parameter is given.
    pub fn geometry(&self) -> Option<GalvoGeometry> {
        match (self.order, self.separation_m, self.offset_rad) {
            (Setting::Given(order), Setting::Given(separation_m), Setting::Given(offset_rad)) => {
                Some(GalvoGeometry {
                    order,
                    separation_m,
                    offset_rad,
                })
            }
            _ => None,
        }
    }
    pub fn to_json(&self) -> Result<String, CalibError> {
        serde_json::to_string_pretty(self).map_err(|e| invalid("GalvoSpec::to_json", e.to_string()))
    }

    /// Parses and checks a galvo-parameter file; `source` (the file name) heads every
    /// error, which names the field, what was expected and what was found. Absent
    /// geometry fields are the built-in model's.
    pub fn from_json(text: &str, source: &str) -> Result<Self, CalibError> {
        Self::parse(text, source, false)
    }

    /// [`GalvoSpec::from_json`] with absent geometry fields fitted instead
    /// (`--galvo-model auto`): what the file states is held, the rest is chosen by BIC.
    pub fn from_json_fitting_absent(text: &str, source: &str) -> Result<Self, CalibError> {
        Self::parse(text, source, true)
    }

    /// A file's explicit fields, absent ones given their default or fitted.
    fn parse(text: &str, source: &str, fit_absent: bool) -> Result<Self, CalibError> {
        let err = |field: &str, expected: &str, found: String| CalibError::GalvoFile {
            file: source.to_string(),
            field: field.to_string(),
            expected: expected.to_string(),
            found,
        };
        let root: Value = serde_json::from_str(text).map_err(|e| {
            err(
                "(file)",
                "a JSON object",
                format!(
                    "invalid JSON at line {} column {}: {e}",
                    e.line(),
                    e.column()
                ),
            )
        })?;
        let Value::Object(map) = root else {
            return Err(err("(file)", "a JSON object", describe(&root)));
        };
        const FIELDS: [&str; 5] = ["beta", "epsilon", "order", "separation_m", "offset_rad"];
        if let Some(k) = map.keys().find(|k| !FIELDS.contains(&k.as_str())) {
            return Err(err(
                k,
                "one of beta, epsilon, order, separation_m, offset_rad",
                "an unknown field".into(),
            ));
        }
        let finite = |v: &Value| v.as_f64().filter(|x| x.is_finite());
        let pair = |field: &str, what: &str, v: &Value| -> Result<[f64; 2], CalibError> {
            match v
                .as_array()
                .map(|a| a.iter().map(finite).collect::<Vec<_>>())
            {
                Some(a) if a.len() == 2 && a.iter().all(Option::is_some) => {
                    Ok([a[0].unwrap_or(0.0), a[1].unwrap_or(0.0)])
                }
                _ => Err(err(field, what, describe(v))),
            }
        };
        let beta_what = "a 2 × 2 array of finite numbers [[b00, b01], [b10, b11]] (rad/V)";
        let beta_v = map
            .get("beta")
            .ok_or_else(|| err("beta", beta_what, "nothing (missing)".into()))?;
        let rows = beta_v
            .as_array()
            .filter(|a| a.len() == 2)
            .ok_or_else(|| err("beta", beta_what, describe(beta_v)))?;
        let beta = [
            pair("beta", beta_what, &rows[0])
                .map_err(|_| err("beta", beta_what, describe(beta_v)))?,
            pair("beta", beta_what, &rows[1])
                .map_err(|_| err("beta", beta_what, describe(beta_v)))?,
        ];
        let eps_what = "two finite numbers [e0, e1] (rad)";
        let epsilon = pair(
            "epsilon",
            eps_what,
            map.get("epsilon")
                .ok_or_else(|| err("epsilon", eps_what, "nothing (missing)".into()))?,
        )?;
        let det = beta[0][0] * beta[1][1] - beta[0][1] * beta[1][0];
        if det.abs() < 1e-12 {
            return Err(err(
                "beta",
                "an invertible matrix (the two mirrors move independently)",
                format!("{beta:?} (singular: determinant {det:e})"),
            ));
        }
        let is_fit = |v: &Value| v.as_str() == Some("fit");
        let order = match map.get("order") {
            None if fit_absent => Setting::Fit,
            None => Setting::Given(MirrorOrder::YFirst),
            Some(v) => match v.as_str() {
                Some("x_first") => Setting::Given(MirrorOrder::XFirst),
                Some("y_first") => Setting::Given(MirrorOrder::YFirst),
                Some("fit") => Setting::Fit,
                _ => {
                    return Err(err(
                        "order",
                        "\"x_first\", \"y_first\" or \"fit\"",
                        describe(v),
                    ))
                }
            },
        };
        let sep_what = "a separation in metres in [0, 0.5] or \"fit\"";
        let separation_m = match map.get("separation_m") {
            None if fit_absent => Setting::Fit,
            None => Setting::Given(0.0),
            Some(v) if is_fit(v) => Setting::Fit,
            Some(v) => match finite(v) {
                Some(x) if (0.0..=MAX_SEPARATION_M).contains(&x) => Setting::Given(x),
                _ => return Err(err("separation_m", sep_what, describe(v))),
            },
        };
        let off_what = "two angles [θx, θy] in radians, each within ±0.5, or \"fit\"";
        let offset_rad = match map.get("offset_rad") {
            None if fit_absent => Setting::Fit,
            None => Setting::Given([0.0; 2]),
            Some(v) if is_fit(v) => Setting::Fit,
            Some(v) => {
                let p = pair("offset_rad", off_what, v)?;
                if p.iter().any(|x| x.abs() > MAX_OFFSET_RAD) {
                    return Err(err("offset_rad", off_what, describe(v)));
                }
                Setting::Given(p)
            }
        };
        Ok(Self {
            beta,
            epsilon,
            order,
            separation_m,
            offset_rad,
        })
    }

    /// The candidate models: each order the file allows × separation given or free ×
    /// offsets given or free (a free parameter also has a candidate with it held at
    /// its default, 0, so that BIC can prefer the smaller model).
    pub fn candidates(&self) -> Vec<Candidate> {
        let orders = match self.order {
            Setting::Given(o) => vec![o],
            Setting::Fit => vec![MirrorOrder::XFirst, MirrorOrder::YFirst],
        };
        let seps = match self.separation_m {
            Setting::Given(e) => vec![(e, false)],
            Setting::Fit => vec![(0.0, false), (0.0, true)],
        };
        let offs = match self.offset_rad {
            Setting::Given(o) => vec![(o, false)],
            Setting::Fit => vec![([0.0; 2], false), ([0.0; 2], true)],
        };
        let mut out = Vec::new();
        for &order in &orders {
            for &(separation_m, sep_free) in &seps {
                for &(offset_rad, off_free) in &offs {
                    out.push(Candidate {
                        start: GalvoGeometry {
                            order,
                            separation_m,
                            offset_rad,
                        },
                        separation_free: sep_free,
                        offsets_free: off_free,
                    });
                }
            }
        }
        out
    }
}

/// One candidate galvo model: a start and which of its parameters are free.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub start: GalvoGeometry,
    pub separation_free: bool,
    pub offsets_free: bool,
}

impl Candidate {
    /// e.g. `y_first+separation+offsets`.
    pub fn name(&self) -> String {
        let mut s = self.start.order.name().to_string();
        if self.separation_free {
            s.push_str("+separation");
        }
        if self.offsets_free {
            s.push_str("+offsets");
        }
        s
    }
    fn n_free(&self) -> usize {
        usize::from(self.separation_free) + 2 * usize::from(self.offsets_free)
    }
    /// The geometry with free parameters g = ([e], [ox, oy]).
    fn with(&self, g: &[f64]) -> GalvoGeometry {
        let mut geo = self.start;
        let mut k = 0;
        if self.separation_free {
            geo.separation_m = g[k];
            k += 1;
        }
        if self.offsets_free {
            geo.offset_rad = [g[k], g[k + 1]];
        }
        geo
    }
    fn free_values(&self) -> Vec<f64> {
        let mut g = Vec::new();
        if self.separation_free {
            g.push(self.start.separation_m);
        }
        if self.offsets_free {
            g.extend(self.start.offset_rad);
        }
        g
    }
}

/// How one candidate fitted (a row of the report in `calibration.json` and on the CLI).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GalvoModelFit {
    /// e.g. `y_first+separation+offsets`.
    pub name: String,
    pub order: MirrorOrder,
    pub separation_m: f64,
    /// 1σ when fitted (`None` when given).
    pub separation_sigma_m: Option<f64>,
    pub offset_rad: [f64; 2],
    pub offset_sigma_rad: Option<[f64; 2]>,
    /// Free parameters (galvo only; the wall and time zero come on top).
    pub free_parameters: usize,
    /// RMS of the path residuals over this model's inliers, mm.
    pub path_rms_mm: f64,
    /// χ²/dof over this model's inliers (dof = inliers − wall − galvo parameters).
    pub chi2_per_dof: f64,
    pub inliers: usize,
    /// χ² + k ln n over the spots every candidate keeps as inliers (n of them, k the
    /// parameters of wall, time zero and galvo); `None` when the fit failed.
    pub bic: Option<f64>,
    pub selected: bool,
    /// Why the model could not be fitted or compared (e.g. a singular Jacobian: the
    /// parameter is not identifiable from this scan).
    pub note: Option<String>,
}

/// The galvo models fitted and the one chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GalvoReport {
    /// How the model was decided: "given" (every parameter in the file) or "bic".
    pub selection: String,
    /// Spots in the BIC comparison (inliers of every candidate).
    pub bic_points: usize,
    pub models: Vec<GalvoModelFit>,
    /// The chosen model as a galvo-parameter file (give it back with `--galvo`).
    pub model: GalvoSpecJson,
}

/// [`GalvoSpec`] with every parameter given, as stored in `calibration.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GalvoSpecJson {
    pub beta: [[f64; 2]; 2],
    pub epsilon: [f64; 2],
    pub order: MirrorOrder,
    pub separation_m: f64,
    pub offset_rad: [f64; 2],
}

/// The wall fitted with the chosen galvo model.
#[derive(Debug, Clone, PartialEq)]
pub struct GalvoWallFit {
    pub wall: WallFit,
    pub geometry: GalvoGeometry,
    /// The chosen model's beams, one per observation.
    pub beams: Vec<BeamRay>,
    pub report: GalvoReport,
}

struct CandidateFit {
    geometry: GalvoGeometry,
    g: Vec<f64>,
    g_cov: Vec<f64>,
    wall: WallFit,
    beams: Vec<BeamRay>,
    /// What the final wall fit carried from g (`None` when nothing is fitted).
    nuisance: Option<Nuisance>,
    k: usize,
}

/// Beams for voltages through a linear map and a geometry.
pub fn beams(
    linear: &GalvoModel,
    geo: &GalvoGeometry,
    volts: &[[f64; 2]],
    o: DVec3,
) -> Vec<BeamRay> {
    volts
        .iter()
        .map(|&v| geo.beam(linear.angles(v), o))
        .collect()
}

/// Fits the wall with the galvo model of `spec`: when every parameter is given, one
/// [`fit_wall_on`](crate::wall::fit_wall_on) on its beams; otherwise every [`GalvoSpec::candidates`] model is
/// fitted jointly with the wall (and a fitted time zero) by Levenberg–Marquardt on the
/// path residuals of the inliers, the inliers re-selected with the fitted beams, and the
/// model with the lowest BIC chosen. `obs[k].dir` is ignored (the galvo gives it).
pub fn fit_galvo_wall(
    obs: &[RayObservation],
    volts: &[[f64; 2]],
    spec: &GalvoSpec,
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &WallFitOptions,
) -> Result<GalvoWallFit, CalibError> {
    let linear = spec.linear();
    linear.validate()?;
    if volts.len() != obs.len() {
        return Err(invalid(
            "fit_galvo_wall",
            format!(
                "{} voltage pairs for {} observations",
                volts.len(),
                obs.len()
            ),
        ));
    }
    if let Some(k) = volts
        .iter()
        .position(|v| !(v[0].is_finite() && v[1].is_finite()))
    {
        return Err(invalid(
            "galvo voltages",
            format!("scan point {k}: voltages {:?} are not finite", volts[k]),
        ));
    }
    let candidates = spec.candidates();
    // Only the chosen candidate's pose covariance is reported, so with several the
    // robust one (the costly part) is left out of their fits and evaluated once, for
    // the chosen one, at the end.
    let covariances = if candidates.len() > 1 {
        Covariances::ModelOnly
    } else {
        Covariances::ModelAndRobust
    };
    // Candidates are independent: fitted in parallel, collected in order (same bits at
    // any thread count).
    let fits: Vec<Result<CandidateFit, CalibError>> = candidates
        .par_iter()
        .map(|c| {
            fit_candidate(
                c,
                obs,
                volts,
                &linear,
                laser_origin,
                detector_origin,
                opts,
                covariances,
            )
        })
        .collect();
    // BIC over the spots every successful candidate keeps.
    let n = obs.len();
    let common: Vec<usize> = (0..n)
        .filter(|&i| fits.iter().flatten().all(|f| f.wall.inlier[i]))
        .collect();
    let mut rows = Vec::new();
    let mut best: Option<(usize, f64)> = None;
    for (ci, (c, f)) in candidates.iter().zip(&fits).enumerate() {
        let row = match f {
            Ok(f) => {
                let chi2: f64 = common
                    .iter()
                    .map(|&i| (f.wall.residual_m[i] / obs[i].sigma_m).powi(2))
                    .sum();
                let bic =
                    (!common.is_empty()).then(|| chi2 + f.k as f64 * (common.len() as f64).ln());
                let inl: Vec<usize> = (0..n).filter(|&i| f.wall.inlier[i]).collect();
                let rms = (inl
                    .iter()
                    .map(|&i| f.wall.residual_m[i].powi(2))
                    .sum::<f64>()
                    / inl.len().max(1) as f64)
                    .sqrt();
                let sd = |k: usize| f.g_cov[k * f.g.len() + k].max(0.0).sqrt();
                let (sep_s, off_s) = match (c.separation_free, c.offsets_free) {
                    (true, true) => (Some(sd(0)), Some([sd(1), sd(2)])),
                    (true, false) => (Some(sd(0)), None),
                    (false, true) => (None, Some([sd(0), sd(1)])),
                    (false, false) => (None, None),
                };
                if let Some(b) = bic {
                    if b.is_finite() && best.is_none_or(|(_, bb)| b < bb) {
                        best = Some((ci, b));
                    }
                }
                GalvoModelFit {
                    name: c.name(),
                    order: f.geometry.order,
                    separation_m: f.geometry.separation_m,
                    separation_sigma_m: sep_s,
                    offset_rad: f.geometry.offset_rad,
                    offset_sigma_rad: off_s,
                    free_parameters: c.n_free(),
                    path_rms_mm: 1e3 * rms,
                    chi2_per_dof: f.wall.chi2_per_dof,
                    inliers: inl.len(),
                    bic,
                    selected: false,
                    note: None,
                }
            }
            Err(e) => GalvoModelFit {
                name: c.name(),
                order: c.start.order,
                separation_m: c.start.separation_m,
                separation_sigma_m: None,
                offset_rad: c.start.offset_rad,
                offset_sigma_rad: None,
                free_parameters: c.n_free(),
                path_rms_mm: f64::NAN,
                chi2_per_dof: f64::NAN,
                inliers: 0,
                bic: None,
                selected: false,
                note: Some(e.to_string()),
            },
        };
        rows.push(row);
    }
    let Some((chosen, _)) = best else {
        // Every candidate failed: the first error is the most telling.
        let mut errs = fits.into_iter().filter_map(Result::err);
        return Err(errs.next().unwrap_or_else(|| CalibError::Degenerate {
            what: "fit_galvo_wall",
            detail: "no candidate galvo model could be compared".into(),
        }));
    };
    rows[chosen].selected = true;
    let Some(Ok(mut f)) = fits.into_iter().nth(chosen) else {
        return Err(CalibError::Degenerate {
            what: "fit_galvo_wall",
            detail: "the chosen galvo model has no fit".into(),
        });
    };
    if covariances == Covariances::ModelOnly {
        // The chosen candidate's final wall fit again, now with its robust covariance:
        // the same inputs, so the same plane, inliers and residuals.
        f.wall = fit_wall_with(
            &with_dirs(obs, &f.beams),
            &starts(&f.beams),
            laser_origin,
            detector_origin,
            opts,
            f.nuisance.as_ref(),
            Covariances::ModelAndRobust,
        )?;
    }
    let geo = f.geometry;
    Ok(GalvoWallFit {
        wall: f.wall,
        geometry: geo,
        beams: f.beams,
        report: GalvoReport {
            selection: if spec.has_free() { "bic" } else { "given" }.into(),
            bic_points: common.len(),
            models: rows,
            model: GalvoSpecJson {
                beta: spec.beta,
                epsilon: spec.epsilon,
                order: geo.order,
                separation_m: geo.separation_m,
                offset_rad: geo.offset_rad,
            },
        },
    })
}

fn starts(beams: &[BeamRay]) -> Vec<BeamStart> {
    beams.iter().map(BeamRay::start).collect()
}

fn with_dirs(obs: &[RayObservation], beams: &[BeamRay]) -> Vec<RayObservation> {
    obs.iter()
        .zip(beams)
        .map(|(o, b)| RayObservation { dir: b.dir, ..*o })
        .collect()
}

/// One candidate: the wall with the start geometry (inliers, plane, δ), then the joint
/// fit of (tilt α, β, offset w, [δ], g), the wall re-fitted with the fitted beams, and
/// the joint fit repeated until the inliers settle (at most 3 rounds). The intermediate
/// wall fits evaluate only the model-based covariance; the final one `covariances`.
#[allow(clippy::too_many_arguments)]
fn fit_candidate(
    c: &Candidate,
    obs: &[RayObservation],
    volts: &[[f64; 2]],
    linear: &GalvoModel,
    o: DVec3,
    d: DVec3,
    opts: &WallFitOptions,
    covariances: Covariances,
) -> Result<CandidateFit, CalibError> {
    let theta: Vec<[f64; 2]> = volts.iter().map(|&v| linear.angles(v)).collect();
    let beams_for = |g: &[f64]| -> Vec<BeamRay> {
        let geo = c.with(g);
        theta.iter().map(|&t| geo.beam(t, o)).collect()
    };
    let ng = c.n_free();
    let mut g = c.free_values();
    let fit = |b: &[BeamRay], nu: Option<&Nuisance>, cov: Covariances| {
        fit_wall_with(&with_dirs(obs, b), &starts(b), o, d, opts, nu, cov)
    };
    let b0 = beams_for(&g);
    let first = if ng > 0 {
        Covariances::ModelOnly
    } else {
        covariances
    };
    let mut wall = fit(&b0, None, first)?;
    let mut nuisance = None;
    let est_t0 = opts.time_zero == TimeZero::Estimate;
    let mut g_cov = vec![0.0; ng * ng];
    if ng > 0 {
        for _round in 0..3 {
            let joint = joint_fit(&wall, &g, c, &theta, obs, o, d, est_t0)?;
            g = joint.g;
            g_cov = joint.g_cov;
            let b = beams_for(&g);
            let next = fit(&b, None, Covariances::ModelOnly)?;
            let settled = next.inlier == wall.inlier;
            wall = next;
            if settled {
                break;
            }
        }
        // The final pose, with the galvo parameters' covariance carried into it.
        let b = beams_for(&g);
        let h = 1e-7;
        let dpath: Vec<Vec<f64>> = (0..obs.len())
            .map(|i| {
                (0..ng)
                    .map(|k| {
                        let mut gp = g.clone();
                        let mut gm = g.clone();
                        gp[k] += h;
                        gm[k] -= h;
                        let p = |gg: &[f64]| {
                            let bm = c.with(gg).beam(theta[i], o);
                            beam_path(&wall.plane, bm.origin, bm.dir, d)
                                .map(|x| x + bm.internal_path_m)
                        };
                        match (p(&gp), p(&gm)) {
                            (Some(u), Some(l)) => (u - l) / (2.0 * h),
                            _ => 0.0,
                        }
                    })
                    .collect()
            })
            .collect();
        let nu = Nuisance {
            dpath,
            cov: g_cov.clone(),
        };
        wall = fit(&b, Some(&nu), covariances)?;
        nuisance = Some(nu);
    }
    let np = if est_t0 { 4 } else { 3 };
    Ok(CandidateFit {
        geometry: c.with(&g),
        beams: beams_for(&g),
        g,
        g_cov,
        wall,
        nuisance,
        k: np + ng,
    })
}

struct Joint {
    g: Vec<f64>,
    /// Marginal covariance of g (inflated by max(1, χ²/dof)).
    g_cov: Vec<f64>,
}

/// Levenberg–Marquardt on p = (α, β, w, [δ], g) over the inliers of `wall`, the plane
/// n = normalize(n0 + α e1 + β e2) about the wall's normal, residuals
/// (L_i − s_i − |l_i − q_i| − |d − l_i| − δ)/σ_i with the beams of g.
#[allow(clippy::too_many_arguments)]
fn joint_fit(
    wall: &WallFit,
    g0: &[f64],
    c: &Candidate,
    theta: &[[f64; 2]],
    obs: &[RayObservation],
    o: DVec3,
    d: DVec3,
    est_t0: bool,
) -> Result<Joint, CalibError> {
    let ng = g0.len();
    let nq = if est_t0 { 4 } else { 3 };
    let np = nq + ng;
    let idx: Vec<usize> = (0..obs.len()).filter(|&i| wall.inlier[i]).collect();
    let mut n0 = wall.plane.normal;
    let mut p: Vec<f64> = [0.0, 0.0, wall.plane.offset, wall.time_zero_m]
        .into_iter()
        .take(nq)
        .chain(g0.iter().copied())
        .collect();
    let delta_fixed = wall.time_zero_m;
    let resid = |n0: DVec3, p: &[f64]| -> Option<Vec<f64>> {
        let (e1, e2) = tangent_basis(n0);
        let plane = Plane {
            normal: (n0 + e1 * p[0] + e2 * p[1]).normalize(),
            offset: p[2],
        };
        let delta = if est_t0 { p[3] } else { delta_fixed };
        let geo = c.with(&p[nq..]);
        idx.iter()
            .map(|&i| {
                let b = geo.beam(theta[i], o);
                let m = beam_path(&plane, b.origin, b.dir, d)? + b.internal_path_m + delta;
                Some((obs[i].path_m - m) / obs[i].sigma_m)
            })
            .collect()
    };
    let chi2 = |r: &[f64]| r.iter().map(|x| x * x).sum::<f64>();
    let jacobian = |n0: DVec3, p: &[f64]| -> Option<Vec<Vec<f64>>> {
        // Column k: ∂(model)/∂p_k / σ = −∂r/∂p_k.
        (0..np)
            .map(|k| {
                let h = 1e-7;
                let mut pp = p.to_vec();
                let mut pm = p.to_vec();
                pp[k] += h;
                pm[k] -= h;
                let (u, l) = (resid(n0, &pp)?, resid(n0, &pm)?);
                Some(
                    u.iter()
                        .zip(&l)
                        .map(|(a, b)| -(a - b) / (2.0 * h))
                        .collect(),
                )
            })
            .collect()
    };
    let degenerate = |detail: &str| CalibError::Degenerate {
        what: "galvo model fit",
        detail: format!("{}: {detail}", c.name()),
    };
    let mut r = resid(n0, &p).ok_or_else(|| degenerate("a ray misses the wall"))?;
    let mut lambda = 1e-3;
    for _it in 0..100 {
        let jac = jacobian(n0, &p).ok_or_else(|| degenerate("a ray misses the wall"))?;
        let mut jtj = vec![0.0; np * np];
        let mut jtr = vec![0.0; np];
        for a in 0..np {
            for b in 0..np {
                jtj[a * np + b] = (0..idx.len()).map(|i| jac[a][i] * jac[b][i]).sum();
            }
            jtr[a] = (0..idx.len()).map(|i| jac[a][i] * r[i]).sum();
        }
        let c0 = chi2(&r);
        let mut improved = false;
        for _try in 0..20 {
            let mut damped = jtj.clone();
            for a in 0..np {
                damped[a * np + a] *= 1.0 + lambda;
            }
            let Some(inv) = invert_spd(&damped, np) else {
                lambda *= 10.0;
                continue;
            };
            let step: Vec<f64> = (0..np)
                .map(|a| (0..np).map(|b| inv[a * np + b] * jtr[b]).sum())
                .collect();
            let trial: Vec<f64> = p.iter().zip(&step).map(|(x, s)| x + s).collect();
            match resid(n0, &trial) {
                Some(rt) if chi2(&rt) <= c0 => {
                    // Re-centre the tangent parameters on the new normal.
                    let (e1, e2) = tangent_basis(n0);
                    n0 = (n0 + e1 * trial[0] + e2 * trial[1]).normalize();
                    p = trial;
                    p[0] = 0.0;
                    p[1] = 0.0;
                    r = resid(n0, &p).ok_or_else(|| degenerate("a ray misses the wall"))?;
                    lambda = (lambda * 0.3).max(1e-12);
                    improved = true;
                    break;
                }
                _ => lambda *= 10.0,
            }
        }
        let c1 = chi2(&r);
        if !improved || (c0 - c1) <= 1e-12 * c0.max(1e-300) {
            break;
        }
    }
    let jac = jacobian(n0, &p).ok_or_else(|| degenerate("a ray misses the wall"))?;
    let mut jtj = vec![0.0; np * np];
    for a in 0..np {
        for b in 0..np {
            jtj[a * np + b] = (0..idx.len()).map(|i| jac[a][i] * jac[b][i]).sum();
        }
    }
    // Jacobi scaling before the inverse: the parameters mix metres and radians.
    let sc: Vec<f64> = (0..np)
        .map(|a| jtj[a * np + a].max(1e-300).sqrt())
        .collect();
    let scaled: Vec<f64> = (0..np * np)
        .map(|ab| jtj[ab] / (sc[ab / np] * sc[ab % np]))
        .collect();
    let inv = invert_spd(&scaled, np).ok_or_else(|| {
        degenerate("the normal equations are singular: the galvo parameters are not identifiable from this scan together with the wall pose")
    })?;
    let dof = idx.len().saturating_sub(np).max(1) as f64;
    let infl = (chi2(&r) / dof).max(1.0);
    let g_cov: Vec<f64> = (0..ng * ng)
        .map(|kl| {
            let (k, l) = (nq + kl / ng, nq + kl % ng);
            inv[k * np + l] / (sc[k] * sc[l]) * infl
        })
        .collect();
    if g_cov.iter().any(|v| !v.is_finite()) || (0..ng).any(|k| g_cov[k * ng + k] <= 0.0) {
        return Err(degenerate("the galvo parameters' covariance is not finite"));
    }
    Ok(Joint {
        g: p[nq..].to_vec(),
        g_cov,
    })
}
