//! Concealed effects on a rendered scene: the generator puts effects of the catalogue
//! with random parameters on the rendered expectation (τ∗j of Eq. S18) and draws
//! Poisson counts; the diagnoser sees only the counts and the nominal expectation.
//! The many-seed study behind docs/studies/diagnosis-concealed.md is `examples/confusion.rs`.

mod common;

use common::{nominal, with_counts};
use nlos_diagnose::generate::{conceal, random_injections, random_params, Injection};
use nlos_diagnose::{diagnose, fit_from, locate, Diagnosis, Effect, LocateOptions, CATALOGUE};

/// Every injected parameter within 5 Fisher standard errors of its fit.
fn check_params(d: &Diagnosis, inj: &[Injection]) {
    for i in inj {
        let f = d
            .found
            .iter()
            .find(|f| f.effect == i.effect)
            .unwrap_or_else(|| panic!("{:?} not found", i.effect));
        for (pv, &truth) in f.params.iter().zip(&i.params) {
            let err = (pv.value - truth).abs();
            assert!(
                err <= 5.0 * pv.std_err + 1e-6 * truth.abs(),
                "{:?}.{}: fitted {} ± {}, injected {truth}",
                i.effect,
                pv.name,
                pv.value,
                pv.std_err
            );
        }
    }
}

/// Refit χ²/dof within 5 standard deviations of 1 (sd ≈ √(2/dof)).
fn check_chi2(d: &Diagnosis) {
    let c = d.final_fit.chi2_per_dof;
    let sd = (2.0 / d.final_fit.dof).sqrt();
    assert!((c - 1.0).abs() < 5.0 * sd + 0.01, "refit χ²/dof {c}");
}

/// Locate: on counts drawn from the very model that is fitted (scale free), nothing is
/// flagged in at least 95 % of 40 seeds (α = 1 % family-wise).
#[test]
fn same_model_counts_flag_nothing_in_95_percent_of_seeds() {
    let nom = nominal();
    let mut flagged = 0;
    for seed in 0..40u64 {
        let p = with_counts(conceal(&nom.problem, nom.scale, &[], 1000 + seed));
        let f = fit_from(&p, None, &[]).expect("nuisance fit");
        let loc = locate(
            &p,
            &f.mu,
            &LocateOptions {
                bootstrap: 200,
                seed,
                ..Default::default()
            },
            &|_, _| {},
        );
        if loc.any_flagged() {
            flagged += 1;
        }
    }
    eprintln!("false alarms: {flagged} of 40 seeds");
    assert!(flagged <= 2, "{flagged} of 40 same-model seeds flagged");
}

/// Each effect of the catalogue alone (sensor-side and geometry): located, named (and
/// nothing else accepted), its parameters within tolerance, and the refit at χ²/dof ≈ 1.
#[test]
fn each_effect_alone_is_located_named_fitted_and_explained() {
    let nom = nominal();
    for (i, &e) in CATALOGUE
        .iter()
        .filter(|&&e| e != Effect::MeasuredResponse && e.applicable(&nom.problem))
        .enumerate()
    {
        for seed in 0..2u64 {
            let inj = [Injection {
                effect: e,
                params: random_params(e, &nom.problem, nom.scale, seed, i as u64),
            }];
            let p = with_counts(conceal(&nom.problem, nom.scale, &inj, 50 + seed));
            let (d, _, _) = diagnose(&p, &common::opts(100), &|_, _| {}).expect("diagnose");
            let named: Vec<Effect> = d.found.iter().map(|f| f.effect).collect();
            eprintln!(
                "{e:?} seed {seed}: found {named:?}, χ²/dof {:.4} → {:.4}",
                d.nuisance.chi2_per_dof, d.final_fit.chi2_per_dof
            );
            // A weak effect can be significant for the likelihood-ratio test of its
            // model without any single region passing the family-wise threshold; a
            // clear one must be located.
            if d.nuisance.chi2_per_dof > 1.2 {
                assert!(d.before.any_flagged(), "{e:?}: nothing located");
            }
            assert_eq!(named, vec![e], "{e:?} seed {seed}");
            check_params(&d, &inj);
            check_chi2(&d);
            assert!(
                !d.after.any_flagged(),
                "{e:?}: still flagged after the refit"
            );
        }
    }
}

/// Two effects at once with different signatures are both found.
#[test]
fn two_effects_at_once_are_separated() {
    let nom = nominal();
    let pairs = [
        (Effect::Bias, Effect::TimingResponse),
        (Effect::Gain, Effect::TimeZero),
        (Effect::PileUp, Effect::PointDelay),
    ];
    for (j, (a, b)) in pairs.into_iter().enumerate() {
        let inj = random_injections(&[a, b], &nom.problem, nom.scale, 7, 10 * j as u64);
        let p = with_counts(conceal(&nom.problem, nom.scale, &inj, 77 + j as u64));
        let (d, _, _) = diagnose(&p, &common::opts(100), &|_, _| {}).expect("diagnose");
        let mut named: Vec<Effect> = d.found.iter().map(|f| f.effect).collect();
        named.sort();
        let mut want = vec![a, b];
        want.sort();
        eprintln!("{a:?}+{b:?}: found {named:?}");
        assert_eq!(named, want);
        check_params(&d, &inj);
        check_chi2(&d);
    }
}

/// A tilted relay wall used to be named as the sensor-side gradients it resembles to
/// first order (point_delay, gain, time_zero). With the wall pose in the catalogue the
/// tilt is named as itself, beating the best sensor-side explanation by far in BIC; and
/// real per-point delays plus a Γ gradient are still named as those, not as a tilt.
#[test]
fn wall_tilt_and_sensor_gradients_separate() {
    let nom = nominal();
    let pose = [Effect::WallPose];
    for seed in 0..1u64 {
        let mut params = random_params(Effect::WallPose, &nom.problem, nom.scale, 60 + seed, 0);
        params[2] = 0.0; // a pure tilt
        let inj = [Injection {
            effect: Effect::WallPose,
            params,
        }];
        let p = with_counts(conceal(&nom.problem, nom.scale, &inj, 600 + seed));
        let (d, _, _) = diagnose(&p, &common::opts(100), &|_, _| {}).expect("diagnose");
        let named: Vec<Effect> = d.found.iter().map(|f| f.effect).collect();
        assert_eq!(named, pose, "tilt seed {seed}");
        check_params(&d, &inj);
        check_chi2(&d);
        // Without the wall pose the diagnoser falls back on the sensor-side gradients.
        let mut o = common::opts(100);
        o.candidates.retain(|&e| e != Effect::WallPose);
        let (d2, _, _) = diagnose(&p, &o, &|_, _| {}).expect("diagnose");
        let named2: Vec<Effect> = d2.found.iter().map(|f| f.effect).collect();
        eprintln!(
            "tilt {:?}: wall_pose BIC {:.1}, χ²/dof {:.4}; without it {named2:?} BIC {:.1}, χ²/dof {:.4}",
            inj[0].params, d.final_fit.bic, d.final_fit.chi2_per_dof, d2.final_fit.bic,
            d2.final_fit.chi2_per_dof
        );
        assert!(
            named2
                .iter()
                .any(|e| [Effect::PointDelay, Effect::Gain, Effect::TimeZero].contains(e)),
            "{named2:?}"
        );
        assert!(d2.final_fit.bic > d.final_fit.bic + 10.0);
    }
    // Per-point delays and a Γ gradient together: named as themselves.
    let inj = random_injections(
        &[Effect::PointDelay, Effect::Gain],
        &nom.problem,
        nom.scale,
        62,
        0,
    );
    let p = with_counts(conceal(&nom.problem, nom.scale, &inj, 620));
    let (d, _, _) = diagnose(&p, &common::opts(100), &|_, _| {}).expect("diagnose");
    let mut named: Vec<Effect> = d.found.iter().map(|f| f.effect).collect();
    named.sort();
    eprintln!("point_delay+gain: found {named:?}");
    assert_eq!(named, vec![Effect::PointDelay, Effect::Gain]);
    check_params(&d, &inj);
    check_chi2(&d);
    // A tilt and a real Γ gradient at once: both.
    let inj = random_injections(
        &[Effect::WallPose, Effect::Gain],
        &nom.problem,
        nom.scale,
        63,
        0,
    );
    let p = with_counts(conceal(&nom.problem, nom.scale, &inj, 630));
    let (d, _, _) = diagnose(&p, &common::opts(100), &|_, _| {}).expect("diagnose");
    let mut named: Vec<Effect> = d.found.iter().map(|f| f.effect).collect();
    named.sort();
    eprintln!("wall_pose+gain: found {named:?}");
    assert_eq!(named, vec![Effect::Gain, Effect::WallPose]);
    check_params(&d, &inj);
    check_chi2(&d);
}

/// Inter-reflection on the corner scene (the two-square scene of the other tests has
/// almost none: 2·10⁻⁵ of its signal): the higher-bounce part the single-bounce
/// simulation left out is named and its amplitude fitted, over seeds.
#[test]
fn inter_reflection_in_a_corner_is_named_and_fitted() {
    let nom = common::corner();
    let g = nom.problem.geometry.as_ref().expect("basis");
    let higher: f64 = g.higher.as_ref().expect("higher bounces").iter().sum();
    let single: f64 = g.diffuse.iter().sum();
    eprintln!(
        "corner: higher bounces {:.2} % of the single bounce",
        100.0 * higher / single
    );
    for seed in 0..2u64 {
        let e = Effect::InterReflection;
        let inj = [Injection {
            effect: e,
            params: random_params(e, &nom.problem, nom.scale, 70 + seed, 0),
        }];
        let mut p = nom.problem.clone();
        p.y = conceal(&nom.problem, nom.scale, &inj, 700 + seed);
        let (d, _, _) = diagnose(&p, &common::opts(100), &|_, _| {}).expect("diagnose");
        let named: Vec<Effect> = d.found.iter().map(|f| f.effect).collect();
        eprintln!(
            "inter_reflection {:?} seed {seed}: found {named:?} {:?}, χ²/dof {:.4} → {:.4}",
            inj[0].params,
            d.found
                .iter()
                .map(|f| f.params[0].value)
                .collect::<Vec<_>>(),
            d.nuisance.chi2_per_dof,
            d.final_fit.chi2_per_dof
        );
        assert_eq!(named, vec![e], "seed {seed}");
        check_params(&d, &inj);
        check_chi2(&d);
    }
}
