//! Effects in data that are not from our own sensor model: the rendered expectation
//! convolved with the measured CMU SPAD impulse response
//! (../shared/data/jitter/cmu_spad_jitter.mat) instead of the parametric S19–S21 one.

mod common;

use common::{nominal, with_counts};
use nlos_diagnose::generate::{conceal, Injection};
use nlos_diagnose::{diagnose, Effect};
use nlos_testkit::data::shared_data_file;

fn cmu_curve() -> Option<(Vec<f64>, f64)> {
    let p = shared_data_file("jitter/cmu_spad_jitter.mat")?;
    let m = nlos_io::mat::read_mat(&p).expect("read cmu_spad_jitter.mat");
    let y = m.get("counts_1").expect("counts_1").data.clone();
    let t = &m.get("t_1").expect("t_1").data;
    Some((y, (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64 * 1e12))
}

#[test]
fn a_measured_response_is_found_as_a_timing_response_and_as_itself() {
    let Some((curve, bin_ps)) = cmu_curve() else {
        return;
    };
    let nom = nominal();
    let truth = nom
        .problem
        .clone()
        .with_response(&curve, bin_ps)
        .expect("kernel");
    let inj = [Injection {
        effect: Effect::MeasuredResponse,
        params: vec![],
    }];
    let y = conceal(&truth, nom.scale, &inj, 5);

    // The diagnoser does not know the curve: the parametric timing response explains it.
    let blind = with_counts(y.clone());
    let (d, _, _) = diagnose(&blind, &common::opts(100), &|_, _| {}).expect("diagnose");
    let named: Vec<Effect> = d.found.iter().map(|f| f.effect).collect();
    eprintln!(
        "blind: found {named:?}, χ²/dof {:.4} → {:.4}",
        d.nuisance.chi2_per_dof, d.final_fit.chi2_per_dof
    );
    for f in &d.found {
        eprintln!("  {:?}: {:?}", f.effect, f.params);
    }
    assert!(d.before.any_flagged());
    assert_eq!(named.first(), Some(&Effect::TimingResponse));
    assert!(
        (d.final_fit.chi2_per_dof - 1.0).abs() < 0.1,
        "χ²/dof {}",
        d.final_fit.chi2_per_dof
    );

    // Offered the measured curve, the diagnoser prefers it and the refit reaches χ²/dof ≈ 1.
    let mut told = with_counts(y);
    told.response = truth.response.clone();
    let (d, _, _) = diagnose(&told, &common::opts(100), &|_, _| {}).expect("diagnose");
    let named: Vec<Effect> = d.found.iter().map(|f| f.effect).collect();
    eprintln!(
        "told: found {named:?}, χ²/dof → {:.4}",
        d.final_fit.chi2_per_dof
    );
    assert_eq!(named, vec![Effect::MeasuredResponse]);
    let sd = (2.0 / d.final_fit.dof).sqrt();
    assert!((d.final_fit.chi2_per_dof - 1.0).abs() < 5.0 * sd + 0.01);
    assert!(!d.after.any_flagged());
}
