//! Property-based fuzzing (proptest) of every parser of user files: the scene loader
//! (parse + compile), the y-tal HDF5 reader on files of both our writers (hdf5-pure's and
//! the streaming `h5stream`, contiguous and chunked + deflated), the MAT v5 and v7.3 readers, `load_any`, the row-file
//! reader and the calibration JSON. Inputs are valid files under a random list of edits
//! (bytes set, size-like fields of 1/2/4/8 bytes set to 0, 1, 2^k, 2^32−1, 2^64−1 or
//! anything, truncation, deleted and duplicated runs); scenes and calibrations also get
//! structure-aware edits (a JSON leaf replaced by an extreme number, a string, null, an
//! array or an object). Each must give a value or an error naming the file, never a
//! panic; proptest shrinks a failing input to a minimal list of edits.
//!
//! No unbounded allocation: each test runs again in a child process whose address space
//! is capped at 2 GiB (`prlimit --as`), so an allocation a size field asks for beyond the
//! file aborts the child and fails the test. (The cap is skipped, with a note, where
//! `prlimit` is missing.) A few hundred cases per reader; more:
//! `PROPTEST_CASES=5000 cargo test -p nlos-cli --test fuzz_props`. The seeded mutation
//! fuzzers (`crates/nlos-io/tests/fuzz_readers.rs`, `crates/nlos-render/tests/scene_fuzz.rs`)
//! stay beside these.

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use std::path::{Path, PathBuf};

const CAP_BYTES: u64 = 2 << 30;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Runs `test` of this binary in a child capped at [`CAP_BYTES`] of address space;
/// `None` without `prlimit`.
fn run_capped(test: &str) -> Option<std::process::Output> {
    let probe = std::process::Command::new("prlimit")
        .arg("--version")
        .output();
    if !matches!(&probe, Ok(o) if o.status.success()) {
        eprintln!("prlimit not found: {test} runs without the address-space cap");
        return None;
    }
    let exe = std::env::current_exe().expect("test binary");
    let out = std::process::Command::new("prlimit")
        .arg(format!("--as={CAP_BYTES}"))
        .arg("--")
        .arg(exe)
        .args([test, "--exact", "--test-threads=1", "--nocapture"])
        .env("NLOS_FUZZ_CAPPED", "1")
        .output()
        .expect("run the capped child");
    Some(out)
}

/// In the parent: runs `test` again in a capped child ([`run_capped`]) and asserts that
/// it passed; returns false. In the child (or without `prlimit`): returns true, and the
/// caller runs the cases itself.
fn in_capped_child(test: &str) -> bool {
    if std::env::var_os("NLOS_FUZZ_CAPPED").is_some() {
        return true;
    }
    let Some(out) = run_capped(test) else {
        return true;
    };
    assert!(
        out.status.success(),
        "{test} under a {CAP_BYTES}-byte address-space cap failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    false
}

/// The cap can fail: a child that allocates (and touches) 3 GiB dies.
#[test]
fn the_address_space_cap_stops_a_3_gib_allocation() {
    if std::env::var_os("NLOS_FUZZ_CAPPED").is_some() {
        let v = std::hint::black_box(vec![1u8; 3 << 30]);
        assert_eq!(v[v.len() - 1], 1);
        return;
    }
    if let Some(out) = run_capped("the_address_space_cap_stops_a_3_gib_allocation") {
        assert!(
            !out.status.success(),
            "a 3 GiB allocation passed under the cap"
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("memory allocation"), "{err}");
    }
}

fn runner(cases: u32) -> TestRunner {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(cases);
    TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    })
}

#[derive(Debug, Clone)]
enum Edit {
    Byte(Index, u8),
    /// A little-endian field of 1 << `width` bytes set to `value`.
    Field(Index, u8, u64),
    Truncate(Index),
    Delete(Index, usize),
    Duplicate(Index, usize),
}

fn size_value() -> impl Strategy<Value = u64> {
    prop_oneof![
        Just(0u64),
        Just(1),
        Just(u32::MAX as u64),
        Just(u64::MAX),
        (0..64u32).prop_map(|k| 1u64 << k),
        any::<u64>(),
    ]
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        3 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Edit::Byte(i, b)),
        3 => (any::<Index>(), 0..4u8, size_value()).prop_map(|(i, w, v)| Edit::Field(i, w, v)),
        1 => any::<Index>().prop_map(Edit::Truncate),
        1 => (any::<Index>(), 1..256usize).prop_map(|(i, n)| Edit::Delete(i, n)),
        1 => (any::<Index>(), 1..256usize).prop_map(|(i, n)| Edit::Duplicate(i, n)),
    ]
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(edit(), 1..6)
}

fn apply(valid: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = valid.to_vec();
    for e in edits {
        if b.is_empty() {
            break;
        }
        match *e {
            Edit::Byte(i, v) => {
                let at = i.index(b.len());
                b[at] = v;
            }
            Edit::Field(i, w, v) => {
                let n = (1usize << w).min(b.len());
                let at = i.index(b.len() - n + 1);
                b[at..at + n].copy_from_slice(&v.to_le_bytes()[..n]);
            }
            Edit::Truncate(i) => b.truncate(i.index(b.len())),
            Edit::Delete(i, n) => {
                let at = i.index(b.len());
                let end = (at + n).min(b.len());
                b.drain(at..end);
            }
            Edit::Duplicate(i, n) => {
                let at = i.index(b.len());
                let end = (at + n).min(b.len());
                let run = b[at..end].to_vec();
                b.splice(at..at, run);
            }
        }
    }
    b
}

/// A JSON leaf (by index among all leaves) replaced by something hostile.
#[derive(Debug, Clone)]
struct JsonEdit(Index, serde_json::Value);

fn hostile_value() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::json;
    prop_oneof![
        Just(json!(1e308)),
        Just(json!(-1e308)),
        Just(json!(-1)),
        Just(json!(0)),
        Just(json!(4294967296u64)),
        Just(json!(u64::MAX)),
        Just(json!(i64::MIN)),
        Just(json!(1e-320)),
        Just(json!(null)),
        Just(json!("")),
        Just(json!([])),
        Just(json!({})),
        Just(json!([1e308, -1e308, 0])),
        any::<f64>().prop_map(|v| json!(v)),
        any::<i64>().prop_map(|v| json!(v)),
    ]
}

/// Replaces leaf number `edit.0` (in document order) by `edit.1`.
fn apply_json(valid: &serde_json::Value, edits: &[JsonEdit]) -> String {
    fn count(v: &serde_json::Value) -> usize {
        match v {
            serde_json::Value::Array(a) => a.iter().map(count).sum(),
            serde_json::Value::Object(o) => o.values().map(count).sum(),
            _ => 1,
        }
    }
    fn replace(v: &mut serde_json::Value, k: &mut usize, with: &serde_json::Value) -> bool {
        match v {
            serde_json::Value::Array(a) => a.iter_mut().any(|x| replace(x, k, with)),
            serde_json::Value::Object(o) => o.values_mut().any(|x| replace(x, k, with)),
            leaf => {
                if *k == 0 {
                    *leaf = with.clone();
                    true
                } else {
                    *k -= 1;
                    false
                }
            }
        }
    }
    let mut v = valid.clone();
    for JsonEdit(i, with) in edits {
        let n = count(&v);
        if n == 0 {
            break;
        }
        let mut k = i.index(n);
        replace(&mut v, &mut k, with);
    }
    serde_json::to_string_pretty(&v).expect("json")
}

fn json_edits() -> impl Strategy<Value = Vec<JsonEdit>> {
    prop::collection::vec(
        (any::<Index>(), hostile_value()).prop_map(|(i, v)| JsonEdit(i, v)),
        1..4,
    )
}

/// `Ok`, or an error whose text names `name`; a panic fails the case (proptest catches
/// it and shrinks).
fn names_file<T, E: std::fmt::Display>(r: Result<T, E>, name: &str) -> Result<bool, TestCaseError> {
    match r {
        Ok(_) => Ok(true),
        Err(e) => {
            let msg = e.to_string();
            prop_assert!(msg.contains(name), "the error does not name {name}: {msg}");
            Ok(false)
        }
    }
}

/// Runs `read` on edited copies of `valid` written to `dir/name`; returns (read, refused).
fn fuzz_bytes<T, E: std::fmt::Display>(
    dir: &Path,
    name: &str,
    valid: &[u8],
    cases: u32,
    read: impl Fn(&Path) -> Result<T, E>,
) -> (u32, u32) {
    let path = dir.join(name);
    let counts = std::cell::Cell::new((0u32, 0u32));
    runner(cases)
        .run(&edits(), |e| {
            std::fs::write(&path, apply(valid, &e)).expect("write");
            let ok = names_file(read(&path), name)?;
            let (a, b) = counts.get();
            counts.set(if ok { (a + 1, b) } else { (a, b + 1) });
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    let (a, b) = counts.get();
    eprintln!("{name}: {a} read, {b} refused");
    (a, b)
}

fn small_capture(mode: nlos_core::CaptureMode) -> nlos_core::Capture {
    use nlos_core::{Capture, DVec3, PathTiming, ScanPoints, TimeAxis};
    let wall =
        |n: [usize; 2]| ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [1.0, 1.0], n);
    let time = TimeAxis::new(24, 0.003, 0.5, PathTiming::ExcludeDeviceLegs).expect("time");
    let (l, s) = match mode {
        nlos_core::CaptureMode::Exhaustive => (wall([2, 2]), wall([3, 2])),
        _ => (wall([4, 3]), wall([4, 3])),
    };
    let mut cap = Capture::zeros(mode, DVec3::Z, DVec3::Z, l, s, time).expect("capture");
    for (i, v) in cap.data.iter_mut().enumerate() {
        *v = (i % 13) as f32 * 0.5;
    }
    cap.scene_info = Some("{\"note\": \"fuzz\"}".into());
    cap
}

#[test]
fn hdf5_readers_survive_edited_files_of_both_writers() {
    if !in_capped_child("hdf5_readers_survive_edited_files_of_both_writers") {
        return;
    }
    let dir = tempfile::tempdir().expect("tmp");
    for mode in [
        nlos_core::CaptureMode::Confocal,
        nlos_core::CaptureMode::Exhaustive,
    ] {
        let cap = small_capture(mode);
        for writer in ["in-memory", "streamed", "chunked"] {
            let f = dir.path().join("valid.h5");
            match writer {
                "streamed" => {
                    nlos_io::h5stream::write_capture_streamed(&f, &cap, 5).expect("stream");
                }
                "chunked" => {
                    // Chunks of 3 transients, shuffle + deflate: the B-tree, the filter
                    // pipeline and zlib streams are in the edited bytes.
                    let layout = nlos_io::h5stream::HLayout::Chunked(nlos_io::h5stream::Chunking {
                        target_bytes: 3 * 4 * cap.time.bins,
                        deflate: Some(4),
                        shuffle: true,
                    });
                    nlos_io::h5stream::write_capture_streamed_with(&f, &cap, 5, layout)
                        .expect("stream");
                }
                _ => nlos_io::hdf5::write_capture(&f, &cap).expect("write"),
            }
            let valid = std::fs::read(&f).expect("read");
            let (_, refused) = fuzz_bytes(dir.path(), "edited.h5", &valid, 150, |p| {
                nlos_io::hdf5::read_capture(p)
            });
            assert!(refused > 0, "{mode:?} {writer}: nothing refused");
            fuzz_bytes(dir.path(), "edited_any.h5", &valid, 50, |p| {
                nlos_io::load_any(p)
            });
        }
    }
}

#[test]
fn mat_readers_survive_edited_files() {
    if !in_capped_child("mat_readers_survive_edited_files") {
        return;
    }
    let dir = tempfile::tempdir().expect("tmp");
    // MAT v5 (plain and compressed elements) and v7.3 (HDF5 with a user block).
    for rel in [
        "onsite/galvo_parameters.mat",
        "jitter/cmu_spad_jitter_info.mat",
        "jitter/cmu_spad_jitter.mat",
    ] {
        let Some(src) = nlos_testkit::data::shared_data_file(rel) else {
            eprintln!("skipping {rel}: no data folder");
            continue;
        };
        let valid = std::fs::read(&src).expect("read");
        let (_, refused) = fuzz_bytes(dir.path(), "edited.mat", &valid, 150, |p| {
            nlos_io::mat::read_mat(p)
        });
        assert!(refused > 0, "{rel}: nothing refused");
        fuzz_bytes(dir.path(), "edited_any.mat", &valid, 40, |p| {
            nlos_io::load_any(p)
        });
    }
}

#[test]
fn row_file_reader_survives_edited_files() {
    use nlos_io::rows::RowsFile;
    if !in_capped_child("row_file_reader_survives_edited_files") {
        return;
    }
    // A real checkpoint: scenes/exhaustive_small.json cut to 2 x 2 lasers and sensors
    // and 64 bins, rendered as one shard in blocks of 3 transients.
    let dir = tempfile::tempdir().expect("tmp");
    let scene = std::fs::read_to_string(root().join("scenes/exhaustive_small.json"))
        .expect("scene")
        .replace("\"n\": [4, 4]", "\"n\": [2, 2]")
        .replace("\"bins\": 512", "\"bins\": 64");
    std::fs::write(dir.path().join("tiny.json"), scene).expect("write");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_nlos"))
        .args(["--quiet", "render"])
        .arg(dir.path().join("tiny.json"))
        .arg("-o")
        .arg(dir.path().join("valid.h5"))
        .args(["--shard", "1/1", "--checkpoint-every", "3"])
        .output()
        .expect("nlos");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let f = dir.path().join("valid.shard-1-of-1.rows");
    assert_eq!(RowsFile::open(&f).expect("valid").blocks.len(), 6);
    let valid = std::fs::read(&f).expect("read");
    let (_, refused) = fuzz_bytes(dir.path(), "edited.rows", &valid, 300, |p| {
        let r = RowsFile::open(p)?;
        // Every block's rows of every output, a block at a time (what `nlos merge` does).
        for o in 0..r.header.outputs.len() {
            let b = r.header.outputs[o].time.bins;
            for blk in &r.blocks {
                let mut d = vec![0f32; blk.len * b];
                r.read_output_range(o, blk.start..blk.start + blk.len, &mut d)?;
            }
        }
        r.read_extra()?;
        Ok::<_, nlos_io::IoError>(r.missing())
    });
    assert!(refused > 0);
}

#[test]
fn scene_loader_survives_edited_scenes() {
    if !in_capped_child("scene_loader_survives_edited_scenes") {
        return;
    }
    let scenes = root().join("scenes");
    for name in ["patch.json", "exhaustive_small.json", "calib_tilted.json"] {
        let path = scenes.join(name);
        let text = std::fs::read_to_string(&path).expect("scene");
        let json: serde_json::Value = serde_json::from_str(&text).expect("json");
        let file = path.display().to_string();
        let load = |t: &str| {
            let scene = nlos_render::scene::parse_scene_file(t, &file)?;
            nlos_render::scene::compile_scene(&scene, &file, &scenes)
        };
        let check = |r: Result<_, nlos_render::scene::SceneError>| -> Result<(), TestCaseError> {
            if let Err(e) = r {
                let msg = e.to_string();
                prop_assert!(
                    msg.contains(&file) || msg.contains(".obj") || msg.contains(".gl"),
                    "the error names no file: {msg}"
                );
            }
            Ok(())
        };
        runner(120)
            .run(&json_edits(), |e| check(load(&apply_json(&json, &e))))
            .unwrap_or_else(|e| panic!("{name} (JSON edits): {e}"));
        runner(80)
            .run(&edits(), |e| {
                let bytes = apply(text.as_bytes(), &e);
                match String::from_utf8(bytes) {
                    Ok(t) => check(load(&t)),
                    Err(_) => Ok(()),
                }
            })
            .unwrap_or_else(|e| panic!("{name} (byte edits): {e}"));
    }
}

#[test]
fn calibration_json_survives_edits() {
    use nlos_calib::{Calibration, PointCalibration, PointStatus, WallPose};
    if !in_capped_child("calibration_json_survives_edits") {
        return;
    }
    let point = |status, g: Option<f64>| PointCalibration {
        status,
        direct_path_m: g.map(|_| 1.2),
        direct_path_sigma_m: g.map(|_| 0.001),
        measured_delay_ps: g.map(|_| 4000.0),
        model_delay_ps: Some(4001.0),
        wall_point: Some(nlos_core::DVec3::new(0.1, 0.0, 0.0)),
        direct_counts: g.map(|v| v * 100.0),
        gamma: g,
    };
    let cal = Calibration {
        wall: WallPose {
            normal: nlos_core::DVec3::Z,
            offset: 0.0,
            centre: nlos_core::DVec3::ZERO,
            u_axis: nlos_core::DVec3::X,
            v_axis: nlos_core::DVec3::Y,
            covariance: [[1e-6, 0.0, 0.0, 0.0]; 4],
            normal_sigma_deg: 0.1,
            offset_sigma_m: 0.001,
            chi2_per_dof: 1.0,
        },
        jitter: nlos_core::sensor::JitterModel::gaussian(40.0),
        bias_per_bin: 0.01,
        time_zero_m: 0.02,
        time_zero_sigma_m: 0.001,
        time_zero_ps: 66.7,
        gamma_scale: 1e-3,
        gamma_map: vec![Some(0.5), None],
        z_max_m: Some(2.0),
        points: vec![
            point(PointStatus::Inlier, Some(0.5)),
            point(PointStatus::Missed, None),
        ],
    };
    let text = cal.to_json().expect("json");
    assert_eq!(Calibration::from_json(&text).expect("valid"), cal);
    let json: serde_json::Value = serde_json::from_str(&text).expect("json");
    runner(200)
        .run(&json_edits(), |e| {
            let _ = Calibration::from_json(&apply_json(&json, &e));
            Ok(())
        })
        .unwrap_or_else(|e| panic!("calibration (JSON edits): {e}"));
    runner(200)
        .run(&edits(), |e| {
            if let Ok(t) = String::from_utf8(apply(text.as_bytes(), &e)) {
                let _ = Calibration::from_json(&t);
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("calibration (byte edits): {e}"));
}
