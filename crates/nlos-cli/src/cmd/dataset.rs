//! `nlos dataset SPEC.json -o DIR`: many scenes for learning-based methods — a base
//! scene's wall, capture, time axis and sensor with random hidden objects per scene
//! (mesh from a folder, size, position, rotation, material class and its parameters),
//! each rendered like `nlos render`
//! with ground truth seen from the wall beside it (docs/scale.md, "Datasets").

use anyhow::{bail, Context, Result};
use nlos_core::{rng, DVec3};
use rand::RngExt;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset spec (JSON; see docs/scale.md).
    spec: PathBuf,
    /// Output folder: DIR/scene_NNNN/{scene.json, capture.h5, ..., gt_*.exr}, DIR/dataset.json.
    #[arg(short, long)]
    output: PathBuf,
    /// Only scenes of shard K of N (1-based, contiguous), for cluster job arrays.
    #[arg(long, value_name = "K/N")]
    shard: Option<String>,
    /// Worker threads per render (0 = all cores).
    #[arg(long)]
    threads: Option<usize>,
}

/// A `[min, max]` range sampled uniformly.
type Range2 = [f64; 2];

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Spec {
    /// Scene whose wall, capture, time, sensor, Γ and render settings every scene uses
    /// (its `hidden` list is replaced).
    base: PathBuf,
    count: usize,
    seed: u64,
    /// Folder of .obj / .gltf / .glb meshes, one picked per scene.
    meshes: PathBuf,
    /// Largest bounding-box extent, metres.
    size_m: Range2,
    /// Bounding-box centre, metres, per axis (wall frame of the base scene's coordinates).
    center_x: Range2,
    center_y: Range2,
    center_z: Range2,
    albedo: Range2,
    /// Uniformly random orientation (default true).
    #[serde(default = "yes")]
    rotate: bool,
    /// Objects per scene, `[min, max]` integers (default [1, 1]).
    #[serde(default = "one_object")]
    objects: [usize; 2],
    /// Material classes drawn uniformly per object: "lambertian" (albedo from `albedo`),
    /// "phong" (the specular lobe) and "retroreflective", both with kd = albedo·(1 − ks)
    /// (default ["lambertian"]).
    #[serde(default = "lambertian_only")]
    materials: Vec<MaterialClass>,
    /// Specular fraction of the phong and retroreflective lobes (default [0.2, 0.6]).
    #[serde(default = "default_ks")]
    ks: Range2,
    /// Lobe exponent of phong and retroreflective materials (default [10, 100]).
    #[serde(default = "default_exponent")]
    exponent: Range2,
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq, Debug)]
#[serde(rename_all = "snake_case")]
enum MaterialClass {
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

fn check_range(name: &str, r: Range2, lo: f64) -> Result<()> {
    if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] && r[0] >= lo) {
        bail!("`{name}`: expected [min, max] with {lo} <= min <= max, got {r:?}");
    }
    Ok(())
}

/// The hidden objects of scene `i`, each drawn from its own stream (the same whatever
/// the shard): object 0 from stream `i` (as when scenes had one object), object j > 0
/// from stream `i + j·2^40`, and the number of objects from stream `2^63 + i`.
fn draw(spec: &Spec, meshes: &[PathBuf], i: usize) -> Vec<serde_json::Value> {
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
fn draw_object(spec: &Spec, meshes: &[PathBuf], id: u64, j: usize) -> serde_json::Value {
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

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let file = args.spec.display().to_string();
    let text =
        std::fs::read_to_string(&args.spec).with_context(|| format!("cannot read {file}"))?;
    let spec: Spec =
        serde_json::from_str(&text).with_context(|| format!("{file}: invalid dataset spec"))?;
    let base_dir = args
        .spec
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    check_range("size_m", spec.size_m, 1e-6).with_context(|| file.clone())?;
    for (n, r) in [
        ("center_x", spec.center_x),
        ("center_y", spec.center_y),
        ("center_z", spec.center_z),
    ] {
        check_range(n, r, f64::NEG_INFINITY).with_context(|| file.clone())?;
    }
    check_range("albedo", spec.albedo, 0.0).with_context(|| file.clone())?;
    if spec.albedo[1] > 1.0 {
        bail!(
            "{file}: `albedo`: expected a range within [0, 1], got {:?}",
            spec.albedo
        );
    }
    check_range("ks", spec.ks, 0.0).with_context(|| file.clone())?;
    if spec.ks[1] > 1.0 {
        bail!(
            "{file}: `ks`: expected a range within [0, 1], got {:?}",
            spec.ks
        );
    }
    check_range("exponent", spec.exponent, 0.0).with_context(|| file.clone())?;
    let [lo, hi] = spec.objects;
    if lo == 0 || lo > hi || hi > 1000 {
        bail!(
            "{file}: `objects`: expected [min, max] with 1 <= min <= max <= 1000, got {:?}",
            spec.objects
        );
    }
    if spec.materials.is_empty() {
        bail!("{file}: `materials`: expected at least one of \"lambertian\", \"phong\", \"retroreflective\"");
    }
    let base_path = base_dir.join(&spec.base);
    let base_text = std::fs::read_to_string(&base_path)
        .with_context(|| format!("{file}: `base`: cannot read {}", base_path.display()))?;
    let base: serde_json::Value = serde_json::from_str(&base_text)
        .with_context(|| format!("{}: malformed JSON", base_path.display()))?;
    let mesh_dir = base_dir.join(&spec.meshes);
    let mut meshes: Vec<PathBuf> = std::fs::read_dir(&mesh_dir)
        .with_context(|| format!("{file}: `meshes`: cannot list {}", mesh_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "obj" | "gltf" | "glb"))
        })
        .map(|p| std::fs::canonicalize(&p).unwrap_or(p))
        .collect();
    meshes.sort();
    if meshes.is_empty() {
        bail!(
            "{file}: `meshes`: no .obj, .gltf or .glb file in {}",
            mesh_dir.display()
        );
    }
    let range = match args.shard.as_deref() {
        Some(s) => {
            let (k, n) = super::render::parse_shard(s)?;
            super::render::shard_range(k, n, spec.count)
        }
        None => 0..spec.count,
    };
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("cannot create {}", args.output.display()))?;
    let mut index = Vec::new();
    for i in range {
        let dir = args.output.join(format!("scene_{i:04}"));
        let objects = draw(&spec, &meshes, i);
        index.push(
            serde_json::json!({"scene": i, "dir": dir.display().to_string(), "objects": objects}),
        );
        let capture = dir.join("capture.h5");
        if capture.exists() && dir.join("gt_depth.exr").exists() {
            continue; // done by an earlier (interrupted) run
        }
        std::fs::create_dir_all(&dir)?;
        let mut scene = base.clone();
        scene["hidden"] = serde_json::json!(objects);
        scene["description"] = format!("dataset {file}, scene {i}").into();
        let scene_path = dir.join("scene.json");
        crate::output::write_text_atomic(&scene_path, &serde_json::to_string_pretty(&scene)?)?;
        if !quiet {
            let names: Vec<&str> = objects.iter().filter_map(|o| o["mesh"].as_str()).collect();
            eprintln!("scene {i}: {}", names.join(", "));
        }
        let code = super::render::render_file(&scene_path, &capture, args.threads, quiet)?;
        if code != ExitCode::SUCCESS {
            return Ok(code);
        }
        let job = nlos_render::scene::load_scene(&scene_path)?;
        write_ground_truth(&job, &dir)?;
    }
    crate::output::write_text_atomic(
        &args.output.join(match args.shard.as_deref() {
            None => "dataset.json".to_string(),
            Some(s) => format!("dataset.shard-{}.json", s.replace('/', "-of-")),
        }),
        &serde_json::to_string_pretty(
            &serde_json::json!({"spec": spec_value(&text), "scenes": index}),
        )?,
    )?;
    Ok(ExitCode::SUCCESS)
}

fn spec_value(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or(serde_json::Value::Null)
}

/// Depth, normal and albedo of the hidden surface seen from each sensor point along the
/// wall normal (the first hit; 0 and mask 0 where nothing is hit), as EXR maps in the
/// layout of the capture's previews, plus a depth PNG.
fn write_ground_truth(job: &nlos_render::RenderJob, dir: &Path) -> Result<()> {
    let g = &job.geometry;
    let hidden: Vec<usize> = (0..g.triangles.len())
        .filter(|&i| g.role[i] == nlos_render::Role::Hidden)
        .collect();
    let tris: Vec<_> = hidden.iter().map(|&i| g.triangles[i]).collect();
    let occ = nlos_render::bvh::Occluders::build(&tris);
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
            let albedo = match g.materials[g.material[hidden[t]] as usize] {
                nlos_render::Material::Lambertian { albedo } => albedo,
                nlos_render::Material::Phong { kd, .. }
                | nlos_render::Material::Retroreflective { kd, .. } => kd,
            };
            for (m, v) in maps.iter_mut().zip([d, nrm.x, nrm.y, nrm.z, albedo, 1.0]) {
                m[k] = v as f32;
            }
        }
    }
    let time = nlos_core::TimeAxis::new(1, 1.0, 0.0, nlos_core::PathTiming::ExcludeDeviceLegs)?;
    for (name, m) in [
        "depth", "normal_x", "normal_y", "normal_z", "albedo", "mask",
    ]
    .iter()
    .zip(maps)
    {
        let cap = nlos_core::Capture::from_data(
            nlos_core::CaptureMode::Confocal,
            job.setup.sensor_origin,
            job.setup.sensor_origin,
            sensors.clone(),
            sensors.clone(),
            time,
            m,
        )?;
        let (w, h, img) = nlos_io::image::steady_image(&cap);
        let px: Vec<f32> = img.iter().map(|&v| v as f32).collect();
        nlos_io::image::write_exr(dir.join(format!("gt_{name}.exr")), w, h, &px)?;
        if *name == "depth" {
            nlos_io::image::write_png(dir.join("gt_depth.png"), w, h, &img, &Default::default())?;
        }
    }
    Ok(())
}
