//! The set-up both streaming-memory test binaries share (each binary holds one test, so
//! no other test's memory is counted): an exhaustive 256 × 64 capture of 1024 bins (64 MiB
//! of H) streamed from rows generated 64 transients at a time, the growth of the
//! process's peak resident set (Linux `VmHWM`) measured around the writer, and the file
//! read back and compared sample by sample.

use nlos_core::{CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
use nlos_io::h5stream::{CaptureHead, CaptureStream, HLayout};

/// Bytes of H in the capture: 64 MiB.
pub const CAPTURE_BYTES: usize = 64 << 20;

fn value(k: usize, t: usize) -> f32 {
    ((k * 131 + t * 17) % 1009) as f32 * 0.5
}

/// Peak resident set of this process so far, bytes.
fn vm_hwm() -> usize {
    let s = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    let line = s
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .expect("VmHWM line");
    let kb: usize = line
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .expect("VmHWM kB");
    kb << 10
}

/// What one streamed write measured.
pub struct Streamed {
    /// Growth of the peak resident set while the writer ran, bytes.
    pub grew: usize,
    /// Size of the written file, bytes.
    pub file_bytes: u64,
    /// Bytes the writer said it holds right after it was created.
    pub held_bytes: usize,
}

/// Streams the 64 MiB capture with `layout`, reads it back and checks every sample, the
/// mode, the transient count and the scene info; returns what it measured.
pub fn stream_and_read_back(layout: HLayout) -> Streamed {
    let (bins, block) = (1024usize, 64usize);
    let wall =
        |n: [usize; 2]| ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [1.0, 1.0], n);
    let lasers = wall([16, 16]);
    let sensors = wall([8, 8]);
    let time = TimeAxis::new(bins, 0.003, 0.5, PathTiming::ExcludeDeviceLegs).expect("time");
    let head = CaptureHead {
        mode: CaptureMode::Exhaustive,
        laser_origin: DVec3::Z,
        sensor_origin: DVec3::Z,
        lasers: &lasers,
        sensors: &sensors,
        time,
        scene_info: Some("{\"note\": \"streamed\"}"),
    };
    let n = lasers.len() * sensors.len();
    assert_eq!(n * bins * 4, CAPTURE_BYTES);
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("big.h5");
    let mut rows = vec![0f32; block * bins];

    let before = vm_hwm();
    let mut w = CaptureStream::create_with(&p, &head, layout).expect("create");
    let held_bytes = w.held_bytes();
    for start in (0..n).step_by(block) {
        for (i, tr) in rows.chunks_exact_mut(bins).enumerate() {
            for (t, v) in tr.iter_mut().enumerate() {
                *v = value(start + i, t);
            }
        }
        w.write_rows(start, &rows).expect("rows");
    }
    w.finish().expect("finish");
    let grew = vm_hwm().saturating_sub(before);
    eprintln!("peak RSS grew by {grew} bytes (capture {CAPTURE_BYTES})");

    let file_bytes = std::fs::metadata(&p).expect("size").len();
    let cap = nlos_io::hdf5::read_capture(&p).expect("read back");
    assert_eq!(cap.mode, CaptureMode::Exhaustive);
    assert_eq!(cap.n_transients(), n);
    assert_eq!(cap.scene_info.as_deref(), head.scene_info);
    assert!(cap
        .data
        .iter()
        .enumerate()
        .all(|(i, &v)| v == value(i / bins, i % bins)));
    Streamed {
        grew,
        file_bytes,
        held_bytes,
    }
}
