//! `nlos dataset SPEC.json -o DIR`: many scenes for learning-based methods — a base
//! scene with random hidden objects per scene (`nlos_render::dataset`), each rendered
//! like `nlos render --resume`, with ground truth seen from the wall beside it
//! (docs/scale.md, "Datasets").

use anyhow::{bail, Context, Result};
use nlos_render::dataset::{self, DatasetSpec};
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

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let file = args.spec.display().to_string();
    let text = crate::output::read_text_input(&args.spec, "dataset spec")?;
    let spec: DatasetSpec =
        serde_json::from_str(&text).with_context(|| format!("{file}: invalid dataset spec"))?;
    let base_dir = args
        .spec
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    spec.validate(&file)?;
    let mut inputs = crate::output::Inputs::new();
    inputs.add("dataset spec", &args.spec);
    let base_path = base_dir.join(&spec.base);
    let base_text = crate::output::read_text_input(&base_path, "base scene")
        .with_context(|| format!("{file}: `base`"))?;
    inputs.add("base scene", &base_path);
    let index_path = args.output.join(match args.shard.as_deref() {
        None => "dataset.json".to_string(),
        Some(s) => format!("dataset.shard-{}.json", s.replace('/', "-of-")),
    });
    inputs.check(&index_path)?;
    let mut base: serde_json::Value = serde_json::from_str(&base_text)
        .with_context(|| format!("{}: malformed JSON", base_path.display()))?;
    let defaulted = default_method(&mut base);
    if defaulted && !quiet {
        eprintln!(
            "dataset: {} names no render.method: every scene renders with the hierarchical \
             integrator at its defaults (the dataset default; {DEFAULT_METHOD_ERROR}); set \
             render.method in the base scene to choose another",
            base_path.display()
        );
    }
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
            let (k, n) = crate::args::parse_shard(s)?;
            nlos_core::rows::shard_range(k, n, spec.count)
        }
        None => 0..spec.count,
    };
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("cannot create {}", args.output.display()))?;
    let mut index = Vec::new();
    for i in range {
        let dir = args.output.join(format!("scene_{i:04}"));
        let objects = dataset::draw(&spec, &meshes, i);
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
        inputs.check(&scene_path)?;
        crate::output::write_text_atomic(&scene_path, &serde_json::to_string_pretty(&scene)?)?;
        if !quiet {
            let names: Vec<&str> = objects.iter().filter_map(|o| o["mesh"].as_str()).collect();
            eprintln!("scene {i}: {}", names.join(", "));
        }
        let code = super::render::render(
            super::render::Request::resume_default(&scene_path, &capture, args.threads)?,
            quiet,
        )?;
        if code != ExitCode::SUCCESS {
            return Ok(code);
        }
        let job = nlos_render::scene::load_scene(&scene_path)?;
        write_ground_truth(&job, &dir)?;
    }
    crate::output::write_text_atomic(
        &index_path,
        &serde_json::to_string_pretty(&serde_json::json!({
            "spec": spec_value(&text),
            "method": base["render"]["method"],
            "method_is_dataset_default": defaulted,
            "scenes": index,
        }))?,
    )?;
    Ok(ExitCode::SUCCESS)
}

/// What the dataset default is measured to cost in accuracy (docs/scale.md, "Choosing a
/// method"; `crates/nlos-render/tests/dataset_default.rs`).
pub const DEFAULT_METHOD_ERROR: &str =
    "within 2 % per scan point (RMS) of the exact deterministic integral on the shipped meshes";

/// Gives a base scene without `render.method` the dataset default, the hierarchical
/// integrator at its default thresholds (a deterministic render of a dataset's first
/// scene took 736 s where the hierarchical one took 1.5 CPU-s at 0.22 % per point;
/// #20). True when it did.
pub fn default_method(base: &mut serde_json::Value) -> bool {
    let Some(obj) = base.as_object_mut() else {
        return false; // not a scene: the render reports it
    };
    let render = obj.entry("render").or_insert_with(|| serde_json::json!({}));
    match render.as_object_mut() {
        Some(r) if !r.contains_key("method") => {
            r.insert("method".into(), serde_json::json!({"type": "hierarchical"}));
            true
        }
        _ => false,
    }
}

fn spec_value(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or(serde_json::Value::Null)
}

/// The ground-truth maps of `job` (`nlos_render::dataset::ground_truth`) as
/// `gt_NAME.exr` in the layout of the capture's previews, plus a depth PNG.
fn write_ground_truth(job: &nlos_render::RenderJob, dir: &Path) -> Result<()> {
    for (name, cap) in dataset::ground_truth(job)? {
        let (w, h, img) = nlos_io::image::steady_image(&cap);
        let px: Vec<f32> = img.iter().map(|&v| v as f32).collect();
        nlos_io::image::write_exr(dir.join(format!("gt_{name}.exr")), w, h, &px)?;
        if name == "depth" {
            nlos_io::image::steady_figure(
                &cap,
                "Ground truth: depth along the wall normal (0: nothing hit)",
                nlos_io::figure::ColourBar::linear("depth along the wall normal (m)", None)?,
            )?
            .write_png(dir.join("gt_depth.png"))?;
        }
    }
    Ok(())
}
