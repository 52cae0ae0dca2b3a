//! A small version of the real-data diagnosis against a rendered scene
//! (docs/diagnosis.md, "Against a rendered scene"): the Onsite checkerboard capture,
//! its planar target read off our LCT reconstruction (`recon_scene`), the scene written
//! with the capture's scan points, device origins and time axis, rendered by nlos-render,
//! and the real counts diagnosed against it — pooled 8 × 8 points and 8 bins so that it
//! runs in CI time. Skips (`SKIPPED:`) without the shared data folder.

#[path = "../examples/common/real.rs"]
mod real;

use nlos_diagnose::recon_scene::{pool_capture, write_scene};
use nlos_diagnose::{diagnose, DiagnoseOptions, Effect, LocateOptions, Problem};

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
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = write_scene(dir.path(), "checkerboard", &surface, &measured, &frame, 16)
        .expect("write scene");
    let job = nlos_render::scene::load_scene(&scene).expect("the written scene loads");
    let t = std::time::Instant::now();
    let out = nlos_render::render(&job, &|_, _| {}).expect("render");
    eprintln!(
        "rendered {} points x {} bins in {:.1} s",
        out.expected.n_transients(),
        out.expected.time.bins,
        t.elapsed().as_secs_f64()
    );
    // Raw bins 400..1976: every point's recorded gate ends between raw bins 1985 and
    // 2092 (the rows are shifted to put the direct return at bin 0); pooled 50..247.
    let (first, last) = (50, 247);
    let p = Problem::from_captures(&out.expected, &measured)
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

    let opts = DiagnoseOptions {
        locate: LocateOptions {
            bootstrap: 50,
            ..Default::default()
        },
        ..Default::default()
    };
    let (d, _, _) = diagnose(&p, &opts, &|_, _| {}).expect("diagnose");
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
