//! Scene-file helpers of the scene tests (`crates/nlos-render/tests/scene_*.rs`): a
//! minimal valid scene as JSON, edits by JSON pointer, and parsing that must fail.
#![allow(clippy::unwrap_used)] // test support: a bad pointer is a bug in the test

use std::path::{Path, PathBuf};

use nlos_render::scene::{parse_scene, SceneError};
use nlos_render::RenderJob;
use serde_json::{json, Value};

/// The workspace's `scenes/` folder.
pub fn scenes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes")
}

/// A minimal valid scene: a 2 m wall at z = 0, a 4 x 4 confocal grid, one 10 cm patch.
pub fn base() -> Value {
    json!({
        "wall": {"center": [0, 0, 0], "normal": [0, 0, 1], "u_axis": [1, 0, 0], "size_m": [2, 2]},
        "capture": {
            "mode": "confocal",
            "laser_origin": [1, 0, 1],
            "sensor_origin": [1, 0, 1],
            "scan": {"type": "grid", "n": [4, 4], "size_m": [0.5, 0.5]}
        },
        "time": {"bins": 256},
        "hidden": [
            {"shape": {"type": "rectangle", "size_m": [0.1, 0.1]}, "translation": [0, 0, 0.5]}
        ]
    })
}

/// Sets the value at a JSON pointer (creating object members as needed).
pub fn set(v: &mut Value, pointer: &str, x: Value) {
    let (parent, key) = pointer.rsplit_once('/').unwrap();
    let p = if parent.is_empty() {
        v
    } else {
        v.pointer_mut(parent).unwrap()
    };
    match p {
        Value::Object(m) => {
            m.insert(key.to_string(), x);
        }
        Value::Array(a) => {
            let i: usize = key.parse().unwrap();
            a[i] = x;
        }
        _ => panic!("cannot set {pointer}"),
    }
}

pub fn remove(v: &mut Value, pointer: &str) {
    let (parent, key) = pointer.rsplit_once('/').unwrap();
    let p = if parent.is_empty() {
        v
    } else {
        v.pointer_mut(parent).unwrap()
    };
    p.as_object_mut().unwrap().remove(key);
}

pub fn parse_in(v: &Value, dir: &Path) -> Result<RenderJob, SceneError> {
    parse_scene(&v.to_string(), dir)
}

pub fn parse(v: &Value) -> Result<RenderJob, SceneError> {
    parse_in(v, Path::new("."))
}

/// The error message of a scene that must fail.
pub fn err(v: &Value) -> String {
    match parse(v) {
        Ok(_) => panic!("scene should have failed: {v}"),
        Err(e) => e.to_string(),
    }
}

pub fn err_in(v: &Value, dir: &Path) -> String {
    match parse_in(v, dir) {
        Ok(_) => panic!("scene should have failed: {v}"),
        Err(e) => e.to_string(),
    }
}

/// Asserts that `msg` contains every fragment.
pub fn assert_has(msg: &str, fragments: &[&str]) {
    for f in fragments {
        assert!(msg.contains(f), "expected {f:?} in the error:\n  {msg}");
    }
}
