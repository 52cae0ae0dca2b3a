use nlos_core::{Capture, CaptureMode, PathTiming, ScanPoints, M_PER_PS};
use std::fmt::Write;

fn bounds(p: &ScanPoints) -> String {
    let (mut lo, mut hi) = (p.points[0], p.points[0]);
    for q in &p.points {
        lo = lo.min(*q);
        hi = hi.max(*q);
    }
    format!(
        "x [{:.4}, {:.4}] y [{:.4}, {:.4}] z [{:.4}, {:.4}] m",
        lo.x, hi.x, lo.y, hi.y, lo.z, hi.z
    )
}

fn points_line(name: &str, p: &ScanPoints) -> String {
    let grid = match p.grid {
        Some([a, b]) => format!("grid {a} x {b}"),
        None => "point list".to_string(),
    };
    if p.is_empty() {
        return format!("{name:<13}none");
    }
    format!("{name:<13}{} ({grid}); {}", p.len(), bounds(p))
}

/// A human-readable summary of a capture (what `nlos info FILE` prints).
pub fn describe(cap: &Capture) -> String {
    let mut s = String::new();
    let mode = match cap.mode {
        CaptureMode::Confocal => "confocal (laser spot = detection point)",
        CaptureMode::Exhaustive => "exhaustive (every laser point x every sensor point)",
        CaptureMode::SingleLaser => "single laser, many sensor points",
    };
    let _ = writeln!(s, "mode:        {mode}; {} transients", cap.n_transients());
    let _ = writeln!(s, "{}", points_line("sensors:", &cap.sensors));
    if cap.mode != CaptureMode::Confocal {
        let _ = writeln!(s, "{}", points_line("lasers:", &cap.lasers));
    }
    let o = |v: nlos_core::DVec3| format!("({:.4}, {:.4}, {:.4})", v.x, v.y, v.z);
    let _ = writeln!(
        s,
        "origins:     laser {}, sensor {} m",
        o(cap.laser_origin),
        o(cap.sensor_origin)
    );
    let t = &cap.time;
    let _ = writeln!(
        s,
        "time:        {} bins x {:.4} ps ({:.6} m of path), start {:.2} ps ({:.6} m), span {:.1} ps ({:.4} m)",
        t.bins,
        t.bin_width_ps(),
        t.bin_width_m,
        t.t_start_m / M_PER_PS,
        t.t_start_m,
        t.bins as f64 * t.bin_width_ps(),
        t.bins as f64 * t.bin_width_m
    );
    let timing = match t.timing {
        PathTiming::IncludeDeviceLegs => "includes the device legs |l-o| and |d-s|",
        PathTiming::ExcludeDeviceLegs => "wall-to-wall path only (device legs excluded)",
    };
    let _ = writeln!(s, "timing:      {timing}");
    let (mut mn, mut mx) = (f32::INFINITY, f32::NEG_INFINITY);
    let mut nonfinite = 0usize;
    for &v in &cap.data {
        if v.is_finite() {
            mn = mn.min(v);
            mx = mx.max(v);
        } else {
            nonfinite += 1;
        }
    }
    let mut per_bin = vec![0.0f64; t.bins];
    for tr in cap.data.chunks_exact(t.bins.max(1)) {
        for (p, &v) in per_bin.iter_mut().zip(tr) {
            if v.is_finite() {
                *p += v as f64;
            }
        }
    }
    let (peak, peak_v) =
        per_bin.iter().enumerate().fold(
            (0, f64::NEG_INFINITY),
            |a, (i, &v)| if v > a.1 { (i, v) } else { a },
        );
    let total: f64 = per_bin.iter().sum();
    let _ = writeln!(
        s,
        "counts:      total {total:.6e}, min {mn}, max {mx}{}",
        if nonfinite > 0 {
            format!(", {nonfinite} non-finite samples")
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        s,
        "peak bin:    {peak} ({:.1} ps, {:.4} m of path; {peak_v:.6e} summed over transients)",
        (t.t_start_m + (peak as f64 + 0.5) * t.bin_width_m) / M_PER_PS,
        t.bin_centre_m(peak)
    );
    match &cap.scene_info {
        Some(info) => {
            let one_line: String = info.split_whitespace().collect::<Vec<_>>().join(" ");
            let excerpt: String = one_line.chars().take(240).collect();
            let more = if one_line.chars().count() > 240 {
                " ..."
            } else {
                ""
            };
            let _ = writeln!(s, "scene_info:  {excerpt}{more}");
        }
        None => {
            let _ = writeln!(s, "scene_info:  (none)");
        }
    }
    s
}
