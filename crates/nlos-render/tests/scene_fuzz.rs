//! Hostile scene files: seeded mutations (`nlos_testkit::mutate`, incl. numbers replaced by
//! 1e308, -1, 0, 2^32, NaN, 1e999) of every shipped scene, parsed and compiled. Each must
//! give a scene or a `SceneError` naming the file — never a panic, never an allocation
//! driven by a size field beyond the capture limit. A failing case prints
//! `(seed, case)`. More cases: `NLOS_FUZZ_CASES=5000 cargo test -p nlos-render --test scene_fuzz`.

use nlos_testkit::mutate::mutate;
use std::path::PathBuf;

#[test]
fn scene_loader_survives_damaged_scene_files() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scenes");
    let n: u64 = std::env::var("NLOS_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(150);
    let mut names: Vec<PathBuf> = std::fs::read_dir(&root)
        .expect("scenes/")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    names.sort();
    assert!(names.len() >= 5, "{names:?}");
    let (mut ok, mut refused) = (0, 0);
    for (i, path) in names.iter().enumerate() {
        let valid = std::fs::read(path).expect("read");
        let file = path.display().to_string();
        for case in 0..n {
            let bytes = mutate(&valid, 500 + i as u64, case);
            let Ok(text) = String::from_utf8(bytes) else {
                continue;
            };
            let r = std::panic::catch_unwind(|| {
                let scene = nlos_render::scene::parse_scene_file(&text, &file)?;
                nlos_render::scene::compile_scene(&scene, &file, &root)
            });
            match r {
                Ok(Ok(_)) => ok += 1,
                Ok(Err(e)) => {
                    let msg = format!("{e}");
                    assert!(
                        msg.contains(&file) || msg.contains(".obj") || msg.contains(".gl"),
                        "{file} case {case}: error names no file: {msg}"
                    );
                    refused += 1;
                }
                Err(_) => panic!(
                    "{file}: scene loader panicked (seed {}, case {case})",
                    500 + i
                ),
            }
        }
    }
    eprintln!("{ok} mutated scenes compiled, {refused} refused");
    assert!(refused > 0 && ok > 0);
}
