//! y-tal layout: (a) our writer → our reader, bit-exact; (b) our writer → y-tal's reader
//! (`tal.io.read_capture`, via tests/py/ytal_read.py), every field; (c) y-tal's writer
//! (`tal.io.write_capture`, via tests/py/ytal_write.py) → our reader, every field.

mod common;

use common::{build, python, value, CASES};
use nlos_core::{CaptureMode, PathTiming};
use nlos_io::hdf5::{read_capture, write_capture};

#[test]
fn a_round_trip_through_our_own_reader_is_bit_exact() {
    let dir = tempfile::tempdir().expect("tempdir");
    for case in CASES {
        let cap = build(case);
        let p = dir.path().join(format!("{case}.h5"));
        write_capture(&p, &cap).expect("write");
        let back = read_capture(&p).unwrap_or_else(|e| panic!("{case}: {e}"));
        assert_eq!(back, cap, "{case}");
        for (a, b) in back.data.iter().zip(&cap.data) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        // Also through load_any, which dispatches on the HDF5 signature.
        assert_eq!(nlos_io::load_any(&p).expect("load_any"), cap, "{case}");
    }
}

#[test]
fn b_ytal_reads_what_we_write() {
    let dir = tempfile::tempdir().expect("tempdir");
    for case in CASES {
        let p = dir.path().join(format!("{case}.h5"));
        write_capture(&p, &build(case)).expect("write");
        let Some(out) = python("ytal_read.py", &[p.to_str().expect("utf-8 path"), case]) else {
            return;
        };
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.trim_end().ends_with("OK"),
            "{case}: y-tal rejected our file:\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn c_we_read_what_ytal_writes() {
    let dir = tempfile::tempdir().expect("tempdir");
    for case in CASES {
        // The gzip and int32 variants only for two cases: each python start costs seconds.
        let opts: &[&str] = if matches!(case, "confocal_grid" | "exhaustive_list") {
            &["", "gzip", "int32"]
        } else {
            &[""]
        };
        for &opt in opts {
            let p = dir.path().join(format!("{case}{opt}.h5"));
            let Some(out) = python(
                "ytal_write.py",
                &[p.to_str().expect("utf-8 path"), case, opt],
            ) else {
                return;
            };
            assert!(
                out.status.success(),
                "{case} {opt}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            let got = read_capture(&p).unwrap_or_else(|e| panic!("{case} {opt}: {e}"));
            let want = build(case);
            assert_eq!(got.mode, want.mode, "{case} {opt}");
            assert_eq!(got.time.bins, want.time.bins);
            // y-tal stores python floats as float64; the int32 variant stores float32.
            let tol = if opt == "int32" { 1e-7 } else { 0.0 };
            assert!(
                (got.time.bin_width_m - want.time.bin_width_m).abs() <= tol * want.time.bin_width_m,
                "{case} {opt}"
            );
            assert!(
                (got.time.t_start_m - want.time.t_start_m).abs() <= tol * want.time.t_start_m.abs(),
                "{case} {opt}"
            );
            assert_eq!(got.time.timing, want.time.timing);
            for (g, w, what) in [
                (&got.sensors, &want.sensors, "sensors"),
                (&got.lasers, &want.lasers, "lasers"),
            ] {
                assert_eq!(g.grid, w.grid, "{case} {opt} {what} grid");
                assert_eq!(g.len(), w.len());
                for i in 0..g.len() {
                    // float32 on disk: agree to float32 precision.
                    assert!(
                        (g.points[i] - w.points[i]).abs().max_element() < 1e-7,
                        "{case} {what} point {i}"
                    );
                    assert!(
                        (g.normals[i] - w.normals[i]).abs().max_element() < 1e-7,
                        "{case} {what} normal {i}"
                    );
                    assert!((g.normals[i].length() - 1.0).abs() < 1e-12);
                }
            }
            assert!((got.laser_origin - want.laser_origin).abs().max_element() < 1e-7);
            assert!((got.sensor_origin - want.sensor_origin).abs().max_element() < 1e-7);
            let bins = got.time.bins;
            for (i, &v) in got.data.iter().enumerate() {
                assert_eq!(v, value(i / bins, i % bins), "{case} {opt} sample {i}");
            }
            match opt {
                "int32" => assert_eq!(got.scene_info, None),
                // y-tal writes the dict as YAML.
                _ => assert_eq!(
                    got.scene_info.as_deref(),
                    Some("note: written by y-tal\noriginal_format: NLOS_IO_TEST\n"),
                    "{case} {opt}"
                ),
            }
        }
    }
}

#[test]
fn confocal_is_told_from_single_laser_by_the_laser_points() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("c.h5");
    write_capture(&p, &build("confocal_list")).expect("write");
    assert_eq!(read_capture(&p).expect("read").mode, CaptureMode::Confocal);
    write_capture(&p, &build("single_list")).expect("write");
    let s = read_capture(&p).expect("read");
    assert_eq!(s.mode, CaptureMode::SingleLaser);
    assert_eq!(s.time.timing, PathTiming::ExcludeDeviceLegs);
}

#[test]
fn damaged_files_are_errors_that_name_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = dir.path().join("good.h5");
    write_capture(&good, &build("confocal_grid")).expect("write");
    let bytes = std::fs::read(&good).expect("read");
    let bad = dir.path().join("bad.h5");
    for cut in [0, 8, 100, 500, bytes.len() / 2, bytes.len() - 1] {
        std::fs::write(&bad, &bytes[..cut]).expect("write");
        let e = read_capture(&bad).expect_err("truncated file must fail");
        assert!(e.to_string().contains("bad.h5"), "{e}");
    }
    // Flipped bytes anywhere: an error or a capture, never a panic.
    for i in (0..bytes.len()).step_by(97) {
        let mut b = bytes.clone();
        b[i] ^= 0x5a;
        std::fs::write(&bad, &b).expect("write");
        let _ = read_capture(&bad);
    }
    // An HDF5 file that is not a capture.
    let mut fb = hdf5_pure::FileBuilder::new();
    fb.create_dataset("x").with_f64_data(&[1.0]);
    fb.write(&bad).expect("write");
    let e = read_capture(&bad).expect_err("not a capture").to_string();
    assert!(e.contains("`H`") && e.contains("bad.h5"), "{e}");
}

#[test]
fn a_failed_write_leaves_no_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut cap = build("confocal_grid");
    cap.data.pop(); // inconsistent: the writer must refuse before creating anything
    let p = dir.path().join("out.h5");
    assert!(write_capture(&p, &cap).is_err());
    assert!(!p.exists());
    assert_eq!(
        std::fs::read_dir(dir.path()).expect("ls").count(),
        0,
        "no temporary file left"
    );
    // Into a folder that does not exist.
    assert!(write_capture(dir.path().join("nope/out.h5"), &build("confocal_grid")).is_err());
}

/// The LCT recording exported for y-tal: y-tal sees the same counts (scipy:
/// rect_data.sum() = 53190216, rect_data[31, 40, :].sum() = 11882, i.e. H[:, 31, 23]
/// with ix = i, iy = 63 - j)
/// and the same geometry.
#[test]
fn d_ytal_reads_the_lct_recording_we_export() {
    let Some(src) = nlos_testkit::data::shared_data_file("lct/data_s_u.mat") else {
        return;
    };
    let cap = nlos_io::import::load_lct(&src).expect("load");
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("s_u.h5");
    write_capture(&p, &cap).expect("write");
    let Some(out) = python("ytal_summary.py", &[p.to_str().expect("utf-8"), "31", "23"]) else {
        return;
    };
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{s}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let field = |k: &str| -> String {
        s.split_whitespace()
            .find_map(|kv| kv.strip_prefix(&format!("{k}=")))
            .unwrap_or_else(|| panic!("no {k} in {s}"))
            .to_string()
    };
    assert_eq!(field("shape"), "2048,64,64");
    assert_eq!(field("format"), "T_Sx_Sy");
    assert_eq!(field("sum").parse::<f64>().expect("num"), 53190216.0);
    assert_eq!(field("col").parse::<f64>().expect("num"), 11882.0);
    assert_eq!(
        field("delta_t").parse::<f64>().expect("num"),
        cap.time.bin_width_m
    );
    assert_eq!(field("t_start").parse::<f64>().expect("num"), 0.0);
    assert_eq!(field("legs"), "False");
    let k = 31 * 64 + 23;
    assert_eq!(
        field("x").parse::<f64>().expect("num"),
        cap.sensors.points[k].x
    );
    assert_eq!(
        field("y").parse::<f64>().expect("num"),
        cap.sensors.points[k].y
    );
    assert_eq!(read_capture(&p).expect("read back"), cap);
}
