//! Our wall mis-calibration geometry (`nlos_calib::miscal`) against the authors' own
//! ablation files `onsite/miscali_*.mat` (Fig. S3): from the true wall, the scanner
//! origin, the scan centre and the nominal grid alone, we rebuild the rotated normal,
//! the believed and the true scan points and the RMS displacement `positions_error`.

use nlos_calib::miscal::{aimed_at_believed_grid, Miscalibration, Rotation};
use nlos_calib::Plane;
use nlos_core::DVec3;
use nlos_io::mat::{read_mat, MatFile};
use nlos_testkit::data::shared_data_file;

/// (file, rotation, angle): `miscali_<+α>` is ccw, `miscali_<−α>` cw, `miscali_fwd-<α>`
/// forward.
fn files() -> Vec<(String, Rotation, f64)> {
    let mut v = vec![("miscali_0.mat".to_string(), Rotation::CounterClockwise, 0.0)];
    for a in ["2.5", "5", "7.5", "10"] {
        let x: f64 = a.parse().expect("angle");
        v.push((format!("miscali_{a}.mat"), Rotation::CounterClockwise, x));
        v.push((format!("miscali_-{a}.mat"), Rotation::Clockwise, x));
        v.push((format!("miscali_fwd-{a}.mat"), Rotation::Forward, x));
    }
    v
}

fn vec3(m: &MatFile, name: &str) -> DVec3 {
    let z = &m.get(name).expect(name).data;
    DVec3::new(z[0], z[1], z[2])
}

fn points(m: &MatFile, name: &str) -> Vec<DVec3> {
    let c = m.get_dims(name, &[3, 4096]).expect(name);
    (0..4096)
        .map(|k| DVec3::new(c.data[3 * k], c.data[3 * k + 1], c.data[3 * k + 2]))
        .collect()
}

fn positions(m: &MatFile, name: &str) -> Vec<[f64; 2]> {
    let c = m.get_dims(name, &[2, 4096]).expect(name);
    (0..4096)
        .map(|k| [c.data[2 * k], c.data[2 * k + 1]])
        .collect()
}

#[test]
fn displacement_and_scan_points_match_the_authors_miscali_files() {
    let Some(grid_file) = shared_data_file("onsite/checkerboard_grid.mat") else {
        return;
    };
    // The scan centre: the centroid of the real capture's scan points (scanner frame).
    let real = read_mat(&grid_file).expect("read checkerboard_grid.mat");
    let real_pts = points(&real, "coordinates");
    let centre = real_pts.iter().copied().sum::<DVec3>() / real_pts.len() as f64;
    let origin = DVec3::ZERO;
    let up = DVec3::Y;
    let mut seen = 0;
    for (name, rotation, angle_deg) in files() {
        let path = shared_data_file(&format!("onsite/{name}")).expect("data folder");
        let m = read_mat(&path).expect("read miscali file");
        let wall = Plane {
            normal: vec3(&m, "z_basis"),
            offset: m.scalar("w").expect("w"),
        };
        let grid = positions(&m, "positions");
        let mis = Miscalibration {
            rotation,
            angle_deg,
        };
        let ours = aimed_at_believed_grid(&wall, origin, up, centre, &grid, mis).expect(&name);
        // The rotated normal and offset.
        let nm = vec3(&m, "z_basis_miscali");
        assert!(
            (ours.believed_wall.normal - nm).length() < 1e-9,
            "{name}: normal"
        );
        let wm = m.scalar("w_miscali").expect("w_miscali");
        assert!(
            (ours.believed_wall.offset - wm).abs() < 1e-9,
            "{name}: offset"
        );
        // Point by point: believed points, true points, their true wall coordinates.
        let worst = |a: &[DVec3], b: &[DVec3]| {
            a.iter()
                .zip(b)
                .map(|(p, q)| (*p - *q).length())
                .fold(0.0f64, f64::max)
        };
        let believed = worst(&ours.believed_points, &points(&m, "coordinates_miscali"));
        let truth = worst(&ours.true_points, &points(&m, "coordinates_delay"));
        let pm = positions(&m, "positions_miscali");
        let pos = ours
            .true_positions
            .iter()
            .zip(&pm)
            .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt())
            .fold(0.0f64, f64::max);
        assert!(
            believed < 1e-6,
            "{name}: believed points off by {believed} m"
        );
        assert!(truth < 1e-6, "{name}: true points off by {truth} m");
        assert!(pos < 1e-6, "{name}: true positions off by {pos} m");
        // The RMS displacement, within 2 % of the file's positions_error.
        let rms = ours.rms_displacement_m;
        if angle_deg == 0.0 {
            assert!(!m.contains("positions_error"));
            assert!(rms < 1e-12, "{name}: {rms}");
        } else {
            let theirs = m.scalar("positions_error").expect("positions_error");
            let rel = (rms - theirs).abs() / theirs;
            eprintln!(
                "{name}: ours {rms:.6} m, theirs {theirs:.6} m ({:.2e})",
                rel
            );
            assert!(rel < 0.02, "{name}: {rms} vs {theirs}");
        }
        seen += 1;
    }
    assert_eq!(seen, 13);
}
