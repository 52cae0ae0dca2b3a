//! A small version of the real-data diagnosis against a rendered scene
//! (docs/studies/diagnosis-real-data.md, "The Onsite checkerboard against a rendered scene" and "S-U
//! against a rendered scene"): the hidden surface read off our LCT reconstruction
//! (`recon_scene`: the checkerboard's plane, the S-U letters' height field), the scene
//! written with the capture's scan points, device origins and time axis, rendered by
//! nlos-render, and the real counts diagnosed against it — pooled 8 × 8 points and 8 bins
//! so that it runs in CI time. Skips without the shared data folder.

#[path = "../examples/common/real.rs"]
mod real;

use nlos_diagnose::recon_scene::{pool_capture, write_scene};
use nlos_diagnose::{diagnose, DiagnoseOptions, Effect, LocateOptions, Problem};

/// `surface` written as a scene with `measured`'s scan and time axis (`write_scene`),
/// loaded back by the scene loader and rendered: the expected counts.
fn render_written_scene(
    name: &str,
    surface: &nlos_diagnose::recon_scene::Surface,
    measured: &nlos_core::Capture,
    frame: &nlos_diagnose::recon_scene::WallFrame,
) -> nlos_core::Capture {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = write_scene(dir.path(), name, surface, measured, frame, 16).expect("write scene");
    let job = nlos_render::scene::load_scene(&scene).expect("the written scene loads");
    let t = std::time::Instant::now();
    let out = nlos_render::render(&job, &|_, _| {}).expect("render");
    eprintln!(
        "rendered {} points x {} bins in {:.1} s",
        out.expected.n_transients(),
        out.expected.time.bins,
        t.elapsed().as_secs_f64()
    );
    out.expected
}

/// The diagnosis with 50 bootstrap draws (CI time), what it found printed.
fn diagnose_logged(p: &Problem) -> nlos_diagnose::Diagnosis {
    let opts = DiagnoseOptions {
        locate: LocateOptions {
            bootstrap: 50,
            ..Default::default()
        },
        ..Default::default()
    };
    let (d, _, _) = diagnose(p, &opts, &|_, _| {}).expect("diagnose");
    for f in &d.found {
        eprintln!(
            "found {:?} (ΔBIC {:.0}): {:?}",
            f.effect, f.delta_bic, f.params
        );
    }
    eprintln!(
        "χ²/dof {:.2} -> {:.2}",
        d.nuisance.chi2_per_dof, d.final_fit.chi2_per_dof
    );
    d
}

#[test]
fn checkerboard_against_its_rendered_plane_finds_the_recorded_floor() {
    let real = real::named("checkerboard").expect("a named capture");
    let Some(cap) = real.load() else {
        return;
    };
    let vol = real.lct(&cap);
    let frame = real::frame(&cap);
    let surface = real::surface(&vol, &frame, real.model);
    let plane = surface.plane.expect("a plane");
    eprintln!(
        "plane z = {:.4} + {:.4} x + {:.4} y (tilt {:.1}°, RMS {:.1} mm over {} columns); {} facets",
        plane.z0,
        plane.slope[0],
        plane.slope[1],
        plane.tilt_deg(),
        1e3 * plane.rms_m,
        plane.used,
        surface.facets.len()
    );
    // docs/reconstruction.md: LCT's brightest voxel at 0.478 m, f-k's at 0.459 m.
    assert!((0.40..0.56).contains(&plane.z0), "plane depth {}", plane.z0);

    let measured = pool_capture(&cap, 8, 8).expect("pool");
    let expected = render_written_scene("checkerboard", &surface, &measured, &frame);
    // Raw bins 400..1976: every point's recorded gate ends between raw bins 1985 and
    // 2092 (the rows are shifted to put the direct return at bin 0); pooled 50..247.
    let (first, last) = (50, 247);
    let p = Problem::from_captures(&expected, &measured)
        .expect("same scan")
        .crop(first, last)
        .expect("crop");

    // The floor measured directly: the mean count in the bins before any hidden path can
    // arrive (the shortest wall → facet → wall path over every point and facet).
    let shortest = measured
        .sensors
        .points
        .iter()
        .flat_map(|s| {
            surface
                .facets
                .iter()
                .flat_map(move |f| f.corners.iter().map(move |c| 2.0 * c.distance(*s)))
        })
        .fold(f64::INFINITY, f64::min);
    let quiet_end = ((shortest - measured.time.t_start_m) / measured.time.bin_width_m) as usize;
    assert!(
        quiet_end > first + 5,
        "no quiet bins before the first return"
    );
    let (mut sum, mut m) = (0.0, 0usize);
    for k in 0..p.n {
        for b in 0..(quiet_end - first) {
            sum += p.y[k * p.bins + b];
            m += 1;
        }
    }
    let floor = sum / m as f64;
    eprintln!(
        "floor before the first return (pooled bins {first}..{quiet_end}): {floor:.2} counts/bin"
    );

    let d = diagnose_logged(&p);
    let bias = d
        .found
        .iter()
        .find(|f| f.effect == Effect::Bias)
        .expect("the recorded floor is found as a bias");
    let b = bias.params[0].value;
    assert!(
        (b - floor).abs() < 0.1 * floor,
        "fitted bias {b} vs the floor before the first return {floor}"
    );
    // The render and the recording agree in time: the scene's plane (from LCT), scan
    // points, scanner origin and time axis put the returns within a pooled bin.
    if let Some(t0) = d.found.iter().find(|f| f.effect == Effect::TimeZero) {
        let t = t0.params[0].value;
        assert!(
            t.abs() < p.bin_ps,
            "time zero {t} ps (bins of {} ps)",
            p.bin_ps
        );
    }
    // The instrument's own response (onsite/jitter_histograms.mat, docs/calibration.md):
    // σ = 72–77 ps; seen through 32 ps bins and the render's blur it may only widen.
    let tr = d
        .found
        .iter()
        .find(|f| f.effect == Effect::TimingResponse)
        .expect("the SPAD's timing response is found");
    let sigma = tr.params[0].value;
    assert!(
        (70.0..160.0).contains(&sigma),
        "timing response σ {sigma} ps"
    );
    assert!(d.before.any_flagged());
    assert!(
        d.final_fit.chi2_per_dof < 0.5 * d.nuisance.chi2_per_dof,
        "χ²/dof {} -> {}",
        d.nuisance.chi2_per_dof,
        d.final_fit.chi2_per_dof
    );
}

/// The height-field scene of the S-U letters against the real counts: the render agrees
/// with the recording in time (no time zero or per-point delay beyond a pooled bin), the
/// SPAD's slow tail that the sharp facets lack is found as a timing response with a
/// substantial tail, and the refit at least halves χ²/dof.
#[test]
fn s_u_against_its_rendered_height_field_finds_the_spad_tail() {
    let real = real::named("s_u").expect("a named capture");
    let Some(cap) = real.load() else {
        return;
    };
    let vol = real.lct(&cap);
    let frame = real::frame(&cap);
    let surface = real::surface(&vol, &frame, real.model);
    eprintln!(
        "{} of {} columns kept, depths {:.3}..{:.3} m",
        surface.kept, surface.columns, surface.depth_range[0], surface.depth_range[1]
    );
    // docs/reconstruction.md: the S at ≈ 0.58 m, the U at ≈ 1.04 m.
    assert!(
        surface.depth_range[0] > 0.45 && surface.depth_range[0] < 0.65,
        "nearest facet {} m",
        surface.depth_range[0]
    );
    assert!(
        surface.depth_range[1] > 0.95 && surface.depth_range[1] < 1.2,
        "farthest facet {} m",
        surface.depth_range[1]
    );

    let measured = pool_capture(&cap, 8, 8).expect("pool");
    let expected = render_written_scene("s_u", &surface, &measured, &frame);
    // Raw bins 1024..2048 (the full run's window), pooled by 8.
    let p = Problem::from_captures(&expected, &measured)
        .expect("same scan")
        .crop(128, 256)
        .expect("crop");
    let d = diagnose_logged(&p);
    assert!(d.before.any_flagged());
    let tr = d
        .found
        .iter()
        .find(|f| f.effect == Effect::TimingResponse)
        .expect("the SPAD's slow tail is found as a timing response");
    // The full run (16 ps bins): a 52 % tail of 223 ps on a σ of one bin.
    let (tail, decay) = (tr.params[1].value, tr.params[2].value);
    assert!(tail > 0.2, "timing response tail fraction {tail}");
    assert!(
        (100.0..600.0).contains(&decay),
        "timing response tail decay {decay} ps"
    );
    for f in &d.found {
        if f.effect == Effect::TimeZero {
            let t = f.params[0].value;
            assert!(
                t.abs() < p.bin_ps,
                "time zero {t} ps (bins of {} ps)",
                p.bin_ps
            );
        }
        if f.effect == Effect::PointDelay {
            for q in &f.params {
                assert!(
                    q.value.abs() < p.bin_ps,
                    "per-point delay {} {} ps (bins of {} ps)",
                    q.name,
                    q.value,
                    p.bin_ps
                );
            }
        }
    }
    assert!(
        d.final_fit.chi2_per_dof < 0.5 * d.nuisance.chi2_per_dof,
        "χ²/dof {} -> {}",
        d.nuisance.chi2_per_dof,
        d.final_fit.chi2_per_dof
    );
}
