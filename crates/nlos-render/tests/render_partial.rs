//! Rendering in slices (`nlos_render::partial`, behind `nlos render --shard` and
//! `--resume`) gives the same bits as one [`render`] call, at any slicing and thread count.

use nlos_core::{CaptureMode, JitterModel, PathTiming, TimeAxis};
use nlos_render::partial::{sum_stats, OutputKind, Renderer};
use nlos_render::*;

use nlos_testkit::render::*;

/// A Phong square behind a tilted Lambertian one, confocal scan of 7 points, with jitter
/// (Eq. S19), bias, Poisson counts (Eq. S18) and the direct return.
fn scene(method: Method) -> RenderJob {
    let (g, s) = two_squares_and_a_row(7);
    let time = TimeAxis::new(400, 0.004, 0.3, PathTiming::ExcludeDeviceLegs).expect("axis");
    let mut j = job(g, CaptureMode::Confocal, &s, &s, time, method);
    j.sensor.jitter = Some(JitterModel::gaussian(30.0));
    j.sensor.bias = 0.01;
    j.sensor.poisson = true;
    j.sensor.seed = 11;
    j.settings.direct = true;
    j.settings.terms.interreflection = matches!(method, Method::MonteCarlo { .. });
    j
}

fn whole(out: &RenderOutput, kind: OutputKind) -> &nlos_core::Capture {
    let c = match kind {
        OutputKind::Expected => Some(&out.expected),
        OutputKind::Counts => out.counts.as_ref(),
        OutputKind::Direct => out.direct.as_ref(),
        OutputKind::DirectCounts => out.direct_counts.as_ref(),
        OutputKind::ThreeBounce => out.three_bounce.as_ref(),
        OutputKind::StdError => out.std_error.as_ref(),
    };
    c.unwrap_or_else(|| panic!("render() has no {kind:?}"))
}

#[test]
fn slices_at_any_thread_count_are_the_bits_of_one_render() {
    let mc = Method::MonteCarlo {
        samples_per_point: 400,
        max_bounces: 3,
    };
    let stratified = RenderOptions {
        sampling: Sampling::Stratified,
        ..Default::default()
    };
    for (method, opts) in [
        (det(), RenderOptions::default()),
        (mc, RenderOptions::default()),
        (mc, stratified),
    ] {
        let mut j = scene(method);
        let reference = render_with(&j, &opts, &quiet).expect("render");
        let n = reference.expected.n_transients();
        let want = if matches!(method, Method::MonteCarlo { .. }) {
            6
        } else {
            4
        };
        for (threads, cuts) in [
            (1, vec![0, 7]),
            (2, vec![0, 3, 4, 7]),
            (3, vec![0, 1, 2, 6, 7]),
        ] {
            j.settings.threads = threads;
            let r = Renderer::new(&j, &opts).expect("renderer");
            assert_eq!(r.n_transients(), n);
            let kinds: Vec<OutputKind> = r.outputs().iter().map(|o| o.0).collect();
            assert_eq!(kinds.len(), want, "{kinds:?}");
            let mut stats = Vec::new();
            let mut joined: Vec<Vec<f32>> = vec![Vec::new(); r.outputs().len()];
            for w in cuts.windows(2) {
                let rows = r.render_rows(w[0]..w[1], &quiet).expect("rows");
                assert_eq!((rows.start, rows.len), (w[0], w[1] - w[0]));
                stats.extend(rows.stats);
                for (acc, block) in joined.iter_mut().zip(rows.data) {
                    acc.extend(block);
                }
            }
            for ((kind, skel), data) in r.outputs().iter().zip(&joined) {
                let w = whole(&reference, *kind);
                assert_eq!(skel.time, w.time, "{kind:?} time axis");
                assert_eq!(skel.lasers, w.lasers);
                assert!(
                    w.total() > 0.0,
                    "{kind:?} is empty: the test would prove nothing"
                );
                // Same bits (f32 equality would let -0.0 == 0.0 through).
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(data),
                    bits(&w.data),
                    "{kind:?} at {threads} threads {cuts:?}"
                );
            }
            let s = sum_stats(&stats);
            let rs = &reference.stats;
            assert_eq!(
                (s.shadow_rays, s.paths, s.continuation_rays),
                (rs.shadow_rays, rs.paths, rs.continuation_rays)
            );
            assert_eq!(s.energy_binned.to_bits(), rs.energy_binned.to_bits());
            assert_eq!(
                s.energy_out_of_window.to_bits(),
                rs.energy_out_of_window.to_bits()
            );
        }
    }
}

#[test]
fn a_range_outside_the_capture_is_an_error() {
    let j = scene(det());
    let r = Renderer::new(&j, &RenderOptions::default()).expect("renderer");
    let e = r.render_rows(5..9, &quiet).expect_err("out of range");
    assert!(e.to_string().contains("0..7"), "{e}");
    assert_eq!(r.render_rows(3..3, &quiet).expect("empty").len, 0);
}
