//! Generic captures (#19 item 1): histograms as N × T or T × N arrays in .npy, CSV,
//! .mat and HDF5 with a stated bin width and a geometry file, and their round trip
//! through y-tal HDF5.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use nlos_core::{DVec3, PathTiming};
use nlos_io::generic::{
    generic_capture, histograms, read_matrix, read_spots, read_voltages, write_npy, GenericTime,
    Layout, Matrix,
};
use std::process::Command;

fn matrix(rows: usize, cols: usize) -> Matrix {
    Matrix {
        source: "m".into(),
        rows,
        cols,
        data: (0..rows * cols).map(|i| (i * 7 % 23) as f64).collect(),
    }
}

#[test]
fn npy_and_csv_read_in_either_layout() {
    let dir = tempfile::tempdir().unwrap();
    let m = matrix(3, 5);
    let npy = dir.path().join("h.npy");
    write_npy(&npy, &m).unwrap();
    let back = read_matrix(&npy, None).unwrap();
    assert_eq!((back.rows, back.cols, &back.data), (3, 5, &m.data));
    // Spots × bins as given, and the transpose found by the spot count.
    let h = histograms(&npy, None, Layout::Auto, 3).unwrap();
    assert_eq!(h.data, m.data);
    let h = histograms(&npy, None, Layout::Auto, 5).unwrap();
    assert_eq!((h.rows, h.cols), (5, 3));
    assert_eq!(h.at(4, 2), m.at(2, 4));
    let err = histograms(&npy, None, Layout::Auto, 4)
        .unwrap_err()
        .to_string();
    assert!(err.contains("h.npy") && err.contains("4 spots"), "{err}");

    let csv = dir.path().join("h.csv");
    let mut text = String::from("# counts\nb0,b1,b2,b3,b4\n");
    for r in 0..3 {
        let row: Vec<String> = (0..5).map(|c| format!("{}", m.at(r, c))).collect();
        text.push_str(&row.join(", "));
        text.push('\n');
    }
    std::fs::write(&csv, text).unwrap();
    assert_eq!(read_matrix(&csv, None).unwrap().data, m.data);
    std::fs::write(&csv, "1,2,3\n4,x,6\n").unwrap();
    let err = read_matrix(&csv, None).unwrap_err().to_string();
    assert!(
        err.contains("h.csv") && err.contains("line 2") && err.contains("`x`"),
        "{err}"
    );
    std::fs::write(&csv, "1,2,3\n4,5\n").unwrap();
    assert!(read_matrix(&csv, None)
        .unwrap_err()
        .to_string()
        .contains("2 fields"));
    // A negative count is not a histogram.
    std::fs::write(&csv, "1,2,3\n4,-5,6\n").unwrap();
    let err = histograms(&csv, None, Layout::SpotsByBins, 2)
        .unwrap_err()
        .to_string();
    assert!(err.contains("spot 1 bin 1"), "{err}");
}

#[test]
fn fortran_order_and_integer_npy_are_read() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.npy");
    // A hand-made v1 header: uint16, Fortran order, shape (2, 3): columns stored first.
    let mut header = String::from("{'descr': '<u2', 'fortran_order': True, 'shape': (2, 3), }");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend((header.len() as u16).to_le_bytes());
    bytes.extend(header.as_bytes());
    for v in [1u16, 4, 2, 5, 3, 6] {
        bytes.extend(v.to_le_bytes());
    }
    std::fs::write(&p, &bytes).unwrap();
    let m = read_matrix(&p, None).unwrap();
    assert_eq!((m.rows, m.cols), (2, 3));
    assert_eq!(m.data, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    bytes.truncate(bytes.len() - 2);
    std::fs::write(&p, &bytes).unwrap();
    assert!(read_matrix(&p, None)
        .unwrap_err()
        .to_string()
        .contains("needed"));
}

#[test]
fn a_generic_array_round_trips_through_ytal_hdf5() {
    let dir = tempfile::tempdir().unwrap();
    let m = matrix(4, 16);
    let spots: Vec<DVec3> = (0..4)
        .map(|k| DVec3::new(0.1 * k as f64, 0.05, 1.0))
        .collect();
    let hist = Matrix {
        source: "h".into(),
        ..m.clone()
    };
    let time = GenericTime {
        bin_width_ps: 32.0,
        t_start_ps: 100.0,
        timing: PathTiming::IncludeDeviceLegs,
    };
    let cap =
        generic_capture(&hist, &spots, DVec3::ZERO, DVec3::new(0.02, 0.0, 0.0), time).unwrap();
    assert_eq!(cap.n_transients(), 4);
    assert_eq!(cap.transient(2)[5] as f64, m.at(2, 5));
    assert!((cap.time.bin_width_ps() - 32.0).abs() < 1e-9);
    let h5 = dir.path().join("g.h5");
    nlos_io::hdf5::write_capture(&h5, &cap).unwrap();
    let back = nlos_io::load_any(&h5).unwrap();
    // Counts, time axis, origins and spots bit for bit; the normals are re-normalised on
    // reading (1 ulp).
    assert_eq!(back.data, cap.data);
    assert_eq!(back.time, cap.time);
    assert_eq!(
        (back.laser_origin, back.sensor_origin),
        (cap.laser_origin, cap.sensor_origin)
    );
    assert_eq!(back.lasers.points, cap.lasers.points);
    assert_eq!(back.sensors.points, cap.sensors.points);
    for (a, b) in back.lasers.normals.iter().zip(&cap.lasers.normals) {
        assert!((*a - *b).length() < 1e-15, "{a} vs {b}");
    }
    let bad = GenericTime {
        bin_width_ps: 0.0,
        ..time
    };
    assert!(generic_capture(&hist, &spots, DVec3::ZERO, DVec3::ZERO, bad).is_err());
}

/// .mat (v5) and HDF5 files as a lab writes them with SciPy / h5py: several 2-D
/// variables need `var`, and the error lists them. Skipped without python3 + scipy + h5py.
#[test]
fn mat_and_hdf5_variables_are_chosen_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let script = format!(
        "import numpy as np, scipy.io as s, h5py\n\
         c = np.arange(12.0).reshape(3, 4)\n\
         s.savemat(r'{d}/lab.mat', {{'counts': c, 'voltages': np.arange(6.0).reshape(2, 3), 'spots': np.ones((3, 3))}})\n\
         s.savemat(r'{d}/one.mat', {{'counts': c, 'scalar': 1.0}})\n\
         f = h5py.File(r'{d}/lab.h5', 'w'); f['hist'] = c; f['pos'] = np.ones((3, 3)); f.close()\n",
        d = dir.path().display()
    );
    let ok = Command::new("python3")
        .args(["-c", &script])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        eprintln!(
            "SKIPPED: python3 with numpy, scipy and h5py is needed to write the .mat / HDF5 files"
        );
        return;
    }
    let d = dir.path();
    let want: Vec<f64> = (0..12).map(f64::from).collect();
    let err = read_matrix(d.join("lab.mat"), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("--var") && err.contains("counts") && err.contains("voltages"),
        "{err}"
    );
    assert_eq!(
        read_matrix(d.join("lab.mat"), Some("counts")).unwrap().data,
        want
    );
    assert_eq!(read_matrix(d.join("one.mat"), None).unwrap().data, want);
    let v = read_voltages(d.join("lab.mat"), Some("voltages")).unwrap();
    assert_eq!(v, vec![[0.0, 3.0], [1.0, 4.0], [2.0, 5.0]]);
    let err = read_matrix(d.join("lab.mat"), Some("nope"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("nope"), "{err}");
    assert_eq!(
        read_matrix(d.join("lab.h5"), Some("hist")).unwrap().data,
        want
    );
    let err = read_matrix(d.join("lab.h5"), None).unwrap_err().to_string();
    assert!(err.contains("hist") && err.contains("pos"), "{err}");
    assert_eq!(read_spots(d.join("lab.h5"), Some("pos")).unwrap().len(), 3);
}
