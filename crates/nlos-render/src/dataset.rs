//! Random scenes for learning-based methods (`nlos dataset`): a base scene's wall,
//! capture, time axis and sensor with random hidden objects per scene (mesh from a
//! folder, size, position, rotation, material class and its parameters) drawn from
//! seeded streams ([`draw`]), and the ground truth seen from the wall ([`ground_truth`]);
//! docs/scale.md, "Datasets".

use crate::{RenderJob, Role};
use nlos_core::{rng, Capture, CaptureMode, DVec3, PathTiming, TimeAxis};
use rand::RngExt;
use serde::Deserialize;
use std::path::PathBuf;

/// A dataset spec that cannot be used, or ground truth that cannot be laid out.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A field of the spec file `file` is out of range.
    #[error("{file}: {detail}")]
    Spec { file: String, detail: String },
    #[error(transparent)]
    Core(#[from] nlos_core::CoreError),
}

/// A `[min, max]` range sampled uniformly.
pub type Range2 = [f64; 2];

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    /// Scene whose wall, capture, time, sensor, Γ and render settings every scene uses
    /// (its `hidden` list is replaced).
    pub base: PathBuf,
    pub count: usize,
    pub seed: u64,
    /// Folder of .obj / .gltf / .glb meshes, one picked per scene.
    pub meshes: PathBuf,
    /// Largest bounding-box extent, metres.
    pub size_m: Range2,
    /// Bounding-box centre, metres, per axis (wall frame of the base scene's coordinates).
    pub center_x: Range2,
    pub center_y: Range2,
    pub center_z: Range2,
    pub albedo: Range2,
    /// Uniformly random orientation (default true).
    #[serde(default = "yes")]
    pub rotate: bool,
    /// Objects per scene, `[min, max]` integers (default [1, 1]).
    #[serde(default = "one_object")]
    pub objects: [usize; 2],
    /// Material classes drawn uniformly per object: "lambertian" (albedo from `albedo`),
    /// "phong" (the specular lobe) and "retroreflective", both with kd = albedo·(1 − ks)
    /// (default ["lambertian"]).
    #[serde(default = "lambertian_only")]
    pub materials: Vec<MaterialClass>,
    /// Specular fraction of the phong and retroreflective lobes (default [0.2, 0.6]).
    #[serde(default = "default_ks")]
    pub ks: Range2,
    /// Lobe exponent of phong and retroreflective materials (default [10, 100]).
    #[serde(default = "default_exponent")]
    pub exponent: Range2,
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "snake_case")]
pub enum MaterialClass {
    Lambertian,
    Phong,
    Retroreflective,
}

fn yes() -> bool {
    true
}
fn one_object() -> [usize; 2] {
    [1, 1]
}
fn lambertian_only() -> Vec<MaterialClass> {
    vec![MaterialClass::Lambertian]
}
fn default_ks() -> Range2 {
    [0.2, 0.6]
}
fn default_exponent() -> Range2 {
    [10.0, 100.0]
}

fn check_range(name: &str, r: Range2, lo: f64) -> Result<(), String> {
    if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] && r[0] >= lo) {
        return Err(format!(
            "`{name}`: expected [min, max] with {lo} <= min <= max, got {r:?}"
        ));
    }
    Ok(())
}

/// The hidden objects of scene `i`, each drawn from its own stream (the same whatever
/// the shard): object 0 from stream `i` (as when scenes had one object), object j > 0
/// from stream `i + j·2^40`, and the number of objects from stream `2^63 + i`.
pub fn draw(spec: &DatasetSpec, meshes: &[PathBuf], i: usize) -> Vec<serde_json::Value> {
    let [lo, hi] = spec.objects;
    let count = if lo == hi {
        lo
    } else {
        let mut r = rng::stream(spec.seed, rng::domain::DATASET, (1 << 63) + i as u64);
        lo + ((r.random::<f64>() * (hi - lo + 1) as f64) as usize).min(hi - lo)
    };
    (0..count)
        .map(|j| draw_object(spec, meshes, i as u64 + ((j as u64) << 40), j))
        .collect()
}

/// One hidden object drawn from stream `id`.
fn draw_object(spec: &DatasetSpec, meshes: &[PathBuf], id: u64, j: usize) -> serde_json::Value {
    let mut r = rng::stream(spec.seed, rng::domain::DATASET, id);
    let mut u = |a: Range2| a[0] + (a[1] - a[0]) * r.random::<f64>();
    let mesh = &meshes[((u([0.0, 1.0]) * meshes.len() as f64) as usize).min(meshes.len() - 1)];
    let size = u(spec.size_m);
    let center = [u(spec.center_x), u(spec.center_y), u(spec.center_z)];
    let albedo = u(spec.albedo);
    // Uniform rotation: axis uniform on the sphere, angle with density (1 − cos θ)/π.
    let z = u([-1.0, 1.0]);
    let phi = u([0.0, std::f64::consts::TAU]);
    let s = (1.0 - z * z).sqrt();
    let axis = [s * phi.cos(), s * phi.sin(), z];
    let angle = loop {
        let t = u([0.0, std::f64::consts::PI]);
        if u([0.0, 2.0]) <= 1.0 - t.cos() {
            break t.to_degrees();
        }
    };
    // Drawn after the draws of the one-object, Lambertian-only datasets, so those stay
    // the same scenes; only drawn when there is a choice.
    let class = match spec.materials.as_slice() {
        [one] => *one,
        many => many[((u([0.0, 1.0]) * many.len() as f64) as usize).min(many.len() - 1)],
    };
    let material = match class {
        MaterialClass::Lambertian => serde_json::json!({"type": "lambertian", "albedo": albedo}),
        MaterialClass::Phong | MaterialClass::Retroreflective => {
            let ks = u(spec.ks);
            let exponent = u(spec.exponent);
            let kind = if class == MaterialClass::Phong {
                "phong"
            } else {
                "retroreflective"
            };
            serde_json::json!({"type": kind, "kd": albedo * (1.0 - ks), "ks": ks, "exponent": exponent})
        }
    };
    let mut obj = serde_json::json!({
        "name": if j == 0 { "object".to_string() } else { format!("object_{j}") },
        "mesh": mesh.display().to_string(),
        "fit": {"size_m": size},
        "translation": center,
        "material": material,
        "drop_degenerate": true,
    });
    if spec.rotate {
        obj["rotation"] = serde_json::json!({"axis": axis, "angle_deg": angle});
    }
    obj
}

impl DatasetSpec {
    /// Checks every range and count; errors name the spec `file` and the field.
    pub fn validate(&self, file: &str) -> Result<(), DatasetError> {
        let bad = |detail: String| DatasetError::Spec {
            file: file.to_string(),
            detail,
        };
        check_range("size_m", self.size_m, 1e-6).map_err(bad)?;
        for (n, r) in [
            ("center_x", self.center_x),
            ("center_y", self.center_y),
            ("center_z", self.center_z),
        ] {
            check_range(n, r, f64::NEG_INFINITY).map_err(bad)?;
        }
        check_range("albedo", self.albedo, 0.0).map_err(bad)?;
        if self.albedo[1] > 1.0 {
            return Err(bad(format!(
                "`albedo`: expected a range within [0, 1], got {:?}",
                self.albedo
            )));
        }
        check_range("ks", self.ks, 0.0).map_err(bad)?;
        if self.ks[1] > 1.0 {
            return Err(bad(format!(
                "`ks`: expected a range within [0, 1], got {:?}",
                self.ks
            )));
        }
        check_range("exponent", self.exponent, 0.0).map_err(bad)?;
        let [lo, hi] = self.objects;
        if lo == 0 || lo > hi || hi > 1000 {
            return Err(bad(format!(
                "`objects`: expected [min, max] with 1 <= min <= max <= 1000, got {:?}",
                self.objects
            )));
        }
        if self.materials.is_empty() {
            return Err(bad(
                "`materials`: expected at least one of \"lambertian\", \"phong\", \"retroreflective\"".into(),
            ));
        }
        Ok(())
    }
}

/// Names of the ground-truth maps of [`ground_truth`], in its order.
pub const GROUND_TRUTH: [&str; 6] = [
    "depth", "normal_x", "normal_y", "normal_z", "albedo", "mask",
];

/// Depth, normal and albedo of the hidden surface seen from each sensor point along the
/// wall normal (the first hit; 0 and mask 0 where nothing is hit), each as a one-bin
/// capture on the sensor points (drawn like the capture's previews), named as in
/// [`GROUND_TRUTH`].
pub fn ground_truth(job: &RenderJob) -> Result<Vec<(&'static str, Capture)>, DatasetError> {
    let g = &job.geometry;
    let hidden: Vec<usize> = (0..g.triangles.len())
        .filter(|&i| g.role[i] == Role::Hidden)
        .collect();
    let tris: Vec<_> = hidden.iter().map(|&i| g.triangles[i]).collect();
    let occ = crate::bvh::Occluders::build(&tris);
    let sensors = &job.setup.sensors;
    let n = sensors.len();
    let mut maps = vec![vec![0f32; n]; 6]; // depth, nx, ny, nz, albedo, mask
    for k in 0..n {
        let (s, ns) = (sensors.points[k], sensors.normals[k]);
        if let Some((t, d)) = occ.closest_hit(s, ns, 1e-6) {
            let tri = tris[t].map(|v| v.as_dvec3());
            let mut nrm: DVec3 = (tri[1] - tri[0]).cross(tri[2] - tri[0]).normalize_or_zero();
            if nrm.dot(ns) > 0.0 {
                nrm = -nrm; // facing the wall
            }
            let albedo = g.materials[g.material[hidden[t]] as usize].diffuse_albedo();
            for (m, v) in maps.iter_mut().zip([d, nrm.x, nrm.y, nrm.z, albedo, 1.0]) {
                m[k] = v as f32;
            }
        }
    }
    let time = TimeAxis::new(1, 1.0, 0.0, PathTiming::ExcludeDeviceLegs)?;
    let mut out = Vec::with_capacity(maps.len());
    for (name, m) in GROUND_TRUTH.iter().zip(maps) {
        let cap = Capture::from_data(
            CaptureMode::Confocal,
            job.setup.sensor_origin,
            job.setup.sensor_origin,
            sensors.clone(),
            sensors.clone(),
            time,
            m,
        )?;
        out.push((*name, cap));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> DatasetSpec {
        serde_json::from_str(
            r#"{"base": "b.json", "count": 4, "seed": 3, "meshes": "m", "size_m": [0.2, 0.3],
            "center_x": [-0.1, 0.1], "center_y": [-0.1, 0.1], "center_z": [0.5, 0.6],
            "albedo": [0.5, 0.9], "materials": ["lambertian", "phong"], "objects": [1, 3]}"#,
        )
        .expect("spec")
    }

    #[test]
    fn scenes_are_drawn_from_their_own_streams_and_bad_ranges_name_the_field() {
        let s = spec();
        s.validate("spec.json").expect("valid");
        let meshes = vec![PathBuf::from("/m/a.obj"), PathBuf::from("/m/b.obj")];
        assert_eq!(draw(&s, &meshes, 2), draw(&s, &meshes, 2));
        assert_ne!(draw(&s, &meshes, 2), draw(&s, &meshes, 3));
        for objs in (0..4).map(|i| draw(&s, &meshes, i)) {
            assert!((1..=3).contains(&objs.len()));
        }
        let mut bad = spec();
        bad.albedo = [0.5, 1.5];
        let e = bad
            .validate("spec.json")
            .expect_err("albedo > 1")
            .to_string();
        assert!(e.starts_with("spec.json: `albedo`"), "{e}");
    }
}
