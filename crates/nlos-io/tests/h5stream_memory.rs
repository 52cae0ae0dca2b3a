//! The streaming y-tal writer's memory is one block of rows, not the capture: an
//! exhaustive 256 × 64 capture of 1024 bins (64 MiB of H) is written from rows generated
//! 64 transients at a time, and the process's peak resident set (Linux `VmHWM`) may not
//! grow by more than a quarter of the capture. Its own test binary, so that no other
//! test's memory is counted; the page cache of the written file is not resident memory.

#![cfg(target_os = "linux")]

use nlos_core::{CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
use nlos_io::h5stream::{CaptureHead, CaptureStream};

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

#[test]
fn peak_memory_while_streaming_is_a_block_not_the_capture() {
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
    let capture_bytes = n * bins * 4;
    assert_eq!(capture_bytes, 64 << 20);
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("big.h5");
    let mut rows = vec![0f32; block * bins];

    let before = vm_hwm();
    let mut w = CaptureStream::create(&p, &head).expect("create");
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
    eprintln!("peak RSS grew by {grew} bytes (capture {capture_bytes})");
    assert!(
        grew < capture_bytes / 4,
        "peak RSS grew by {grew} bytes while streaming a {capture_bytes}-byte capture"
    );

    let cap = nlos_io::hdf5::read_capture(&p).expect("read back");
    assert_eq!(cap.mode, CaptureMode::Exhaustive);
    assert_eq!(cap.n_transients(), n);
    assert_eq!(cap.scene_info.as_deref(), head.scene_info);
    assert!(cap
        .data
        .iter()
        .enumerate()
        .all(|(i, &v)| v == value(i / bins, i % bins)));
}
