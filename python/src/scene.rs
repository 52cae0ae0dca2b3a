//! A render job from a scene file or inline JSON, with a calibration applied the way
//! `nlos render --calibration` applies it (crates/nlos-cli/src/calibration.rs: the wall
//! pose on the scene, then the sensor, time zero and Γ map on the job).

use crate::error::BindError;
use nlos_calib::Calibration;
use nlos_render::scene::{compile_scene, load_scene, parse_scene, parse_scene_file, SceneFile};
use nlos_render::RenderJob;
use std::path::{Path, PathBuf};

/// Where a scene comes from.
pub enum SceneSource {
    /// A scene file; relative paths in it are relative to its folder.
    File(PathBuf),
    /// Scene JSON (from a dict); relative paths resolve against `base`.
    Inline { json: String, base: PathBuf },
}

impl SceneSource {
    /// The name errors and reports use.
    pub fn name(&self) -> String {
        match self {
            SceneSource::File(p) => p.display().to_string(),
            SceneSource::Inline { .. } => "<inline>".into(),
        }
    }

    /// The scene's text (what `nlos render` stores as the capture's `scene_info`).
    pub fn text(&self) -> Result<String, BindError> {
        match self {
            SceneSource::File(p) => std::fs::read_to_string(p).map_err(|source| {
                BindError::Scene(nlos_render::scene::SceneError::Io {
                    file: p.display().to_string(),
                    source,
                })
            }),
            SceneSource::Inline { json, .. } => Ok(json.clone()),
        }
    }

    fn base(&self) -> PathBuf {
        match self {
            SceneSource::File(p) => p.parent().map(Path::to_path_buf).unwrap_or_default(),
            SceneSource::Inline { base, .. } => base.clone(),
        }
    }
}

/// The scene's wall takes the calibrated pose (centre, normal, in-plane axes).
fn apply_to_scene(cal: &Calibration, scene: &mut SceneFile) {
    let w = &cal.wall;
    scene.wall.center = w.centre.to_array();
    scene.wall.normal = w.normal.to_array();
    scene.wall.u_axis = Some(w.u_axis.to_array());
}

/// The job takes the calibrated jitter, background and time zero, and the Γ map when it
/// has one value per sensor point; otherwise a note says why the scene's Γ stays.
fn apply_to_job(cal: &Calibration, job: &mut RenderJob) -> Vec<String> {
    let mut notes = Vec::new();
    job.sensor.jitter = Some(cal.jitter);
    job.sensor.bias = cal.bias_per_bin;
    // measured path = true path + time zero: shift the window so bins hold measured time.
    job.setup.time.t_start_m -= cal.time_zero_m;
    let n = job.setup.sensors.len();
    if cal.gamma_map.len() == n && cal.gamma_map.iter().all(Option::is_some) {
        job.gamma =
            nlos_render::Gamma::Map(cal.gamma_map.iter().map(|g| g.unwrap_or(0.0)).collect());
    } else {
        notes.push(format!(
            "calibration Γ map has {} points ({} missed) for {n} sensor points: keeping the scene's Γ",
            cal.gamma_map.len(),
            cal.gamma_map.iter().filter(|g| g.is_none()).count()
        ));
    }
    notes
}

/// The render job of `scene`, with `cal` applied when given; notes go to `notes`.
pub fn load_job(
    scene: &SceneSource,
    cal: Option<&Calibration>,
    notes: &mut Vec<String>,
) -> Result<RenderJob, BindError> {
    let Some(cal) = cal else {
        return Ok(match scene {
            SceneSource::File(p) => load_scene(p)?,
            SceneSource::Inline { json, base } => parse_scene(json, base)?,
        });
    };
    let file = scene.name();
    let mut spec = parse_scene_file(&scene.text()?, &file)?;
    apply_to_scene(cal, &mut spec);
    let mut job = compile_scene(&spec, &file, &scene.base())?;
    notes.extend(apply_to_job(cal, &mut job));
    Ok(job)
}

/// A calibration from its JSON text; `name` (its file, or `<Calibration>`) goes in errors.
pub fn calibration(json: &str, name: &str) -> Result<Calibration, BindError> {
    Calibration::from_json(json).map_err(|source| BindError::Calib {
        what: format!("calibration {name}"),
        source,
    })
}
