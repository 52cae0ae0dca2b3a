//! `describe` reports the numbers of the capture, not just its shape.

mod common;

#[test]
fn describe_reports_mode_geometry_time_and_counts() {
    let cap = common::build("confocal_grid");
    let d = nlos_io::describe(&cap);
    // Sum over k < 12, t < 50 of ((31k + 7t) mod 97) / 4.
    let total: f64 = (0..12)
        .flat_map(|k| (0..50).map(move |t| common::value(k, t) as f64))
        .sum();
    assert!(d.contains("confocal"), "{d}");
    assert!(d.contains("12 transients"), "{d}");
    assert!(d.contains("12 (grid 4 x 3)"), "{d}");
    assert!(d.contains("50 bins"), "{d}");
    // 3 mm of path = 10.0069 ps.
    assert!(d.contains("10.0069 ps (0.003000 m of path)"), "{d}");
    assert!(d.contains("includes the device legs"), "{d}");
    assert!(d.contains(&format!("total {total:.6e}")), "{d}");
    assert!(d.contains("min 0, max 24"), "{d}");
    assert!(d.contains("NLOS_IO_TEST"), "{d}");
    // Peak bin: the bin whose sum over the 12 transients is largest.
    let per_bin: Vec<f64> = (0..50)
        .map(|t| (0..12).map(|k| common::value(k, t) as f64).sum())
        .collect();
    let peak = (0..50).fold(0, |b, t| if per_bin[t] > per_bin[b] { t } else { b });
    assert!(d.contains(&format!("peak bin:    {peak} ")), "{d}");
}
