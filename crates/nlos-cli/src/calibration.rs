//! Applying a `nlos calibrate` result (calibration.json) to a render: the join of
//! calibration and render types (a measured capture is `nlos_calib::apply`'s).

use anyhow::{Context, Result};
use nlos_calib::Calibration;
use nlos_render::scene::SceneFile;
use std::path::Path;

pub fn load(path: &Path) -> Result<Calibration> {
    let text = crate::output::read_text_input(path, "calibration")?;
    Calibration::from_json(&text).with_context(|| format!("calibration {}", path.display()))
}

/// The scene's wall takes the calibrated pose (centre, normal, in-plane axes); its size
/// and albedo stay. Scan patterns are laid out on the calibrated wall.
pub fn apply_to_scene(cal: &Calibration, scene: &mut SceneFile) {
    let w = &cal.wall;
    scene.wall.center = w.centre.to_array();
    scene.wall.normal = w.normal.to_array();
    scene.wall.u_axis = Some(w.u_axis.to_array());
}

/// A render job takes the calibrated sensor (jitter, background) and time zero; and the
/// calibrated Γ map when it has one value per sensor point of the job.
pub fn apply_to_job(cal: &Calibration, job: &mut nlos_render::RenderJob) -> Vec<String> {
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

/// The render job of `scene`, with `calibration` applied when given (scene-level wall
/// pose first, then the job-level sensor, time zero and Γ; notes go to stderr).
pub fn load_job(
    scene: &Path,
    calibration: Option<&Path>,
    quiet: bool,
) -> Result<nlos_render::RenderJob> {
    let Some(cal_path) = calibration else {
        return Ok(nlos_render::scene::load_scene(scene)?);
    };
    let cal = load(cal_path)?;
    let file = scene.display().to_string();
    let text = nlos_render::scene::read_input_text(scene, "scene file")
        .with_context(|| format!("cannot read {file}"))?;
    let mut spec = nlos_render::scene::parse_scene_file(&text, &file)?;
    apply_to_scene(&cal, &mut spec);
    let base = scene.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut job = nlos_render::scene::compile_scene(&spec, &file, &base)?;
    for note in apply_to_job(&cal, &mut job) {
        if !quiet {
            eprintln!("note: {note}");
        }
    }
    Ok(job)
}
