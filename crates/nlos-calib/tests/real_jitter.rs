//! Eq. S19–S21 fitted to real instrument responses: the Onsite system's 16 wall-spot
//! histograms (compared with the authors' own fit) and the CMU SPAD response.

use nlos_calib::jitter::model_expectation;
use nlos_calib::{fit_jitter, AuthorsJitterFit, JitterFitOptions, ModelFit, TailModel};
use nlos_core::numerics::poisson_deviance;
use nlos_io::mat::read_mat;
use nlos_testkit::data::shared_data_file;
use rayon::prelude::*;

fn describe(m: &ModelFit) -> String {
    let p: Vec<String> = m
        .params
        .iter()
        .map(|e| format!("{}={:.4}±{:.2e}", e.name, e.value, e.std_err))
        .collect();
    format!(
        "{:?}: D={:.1} dof={} D/dof={:.3} chi2/dof={:.3} BIC={:.1} FWHM={:.1}ps A={:.0} b={:.4} tail(obs {:.0} / model {:.0}, D_tail {:.1} over {} bins) [{}]",
        m.kind, m.deviance, m.dof, m.deviance / m.dof as f64, m.chi2_per_dof(), m.bic, m.fwhm_ps, m.amplitude.value, m.bias.value,
        m.tail.observed_excess, m.tail.model_excess, m.tail.deviance, m.tail.bins, p.join(" ")
    )
}

#[test]
fn onsite_jitter_fit_beats_the_authors_on_their_own_histogram() {
    let (Some(hp), Some(rp)) = (
        shared_data_file("onsite/jitter_histograms.mat"),
        shared_data_file("onsite/jitter_fit_reference.mat"),
    ) else {
        return;
    };
    let h = read_mat(&hp).expect("read jitter_histograms.mat");
    let data = h.get("data").expect("data");
    assert_eq!(data.dims, vec![16, 6411]);
    let row = |r: usize| -> Vec<f64> { (0..6411).map(|i| data.data[r + 16 * i]).collect() };
    let rf = read_mat(&rp).expect("read jitter_fit_reference.mat");
    let sc = |n: &str| rf.scalar(n).expect(n);
    let authors = AuthorsJitterFit {
        mu: sc("mu"),
        sigma: sc("sigma"),
        kappa0: sc("kappa_0"),
        kappa1: sc("kappa_1"),
        gamma: sc("gamma"),
        t0: sc("t_0"),
        b: sc("b"),
    };
    let hist_ref = rf.get("hist").expect("hist").data.clone();
    let stored_curve = rf.get("sample_jitter").expect("sample_jitter").data.clone();

    // Their `hist` is row 15 cropped to bins [4275, 5299) and normalised to sum 1.
    let y15 = row(15);
    let (w0, w1) = (4275usize, 5299usize);
    let y = &y15[w0..w1];
    let n_counts: f64 = y.iter().sum();
    for (a, b) in y.iter().zip(&hist_ref) {
        assert!(
            (a / n_counts - b).abs() < 1e-12,
            "the reference hist is row 15, bins 4275..5299"
        );
    }

    let opts = JitterFitOptions {
        window: Some((w0, w1)),
        ..Default::default()
    };
    let fit = fit_jitter(&y15, 4.0, &opts).expect("fit row 15");
    eprintln!("ours  {}", describe(&fit.s19));
    for a in &fit.alternatives {
        eprintln!("alt   {}", describe(a));
    }
    eprintln!(
        "best by BIC: {:?}; FWHM {:.2} bins; model {:?}; shift {:.2} ps",
        fit.best_by_bic, fit.fwhm_bins, fit.model, fit.shift_ps
    );

    // The authors' fit on the same counts, three readings of it.
    // (a) Their stored curve, as their code compares it (λ = N·curve, sums to 1.135 N).
    let lam_a: Vec<f64> = stored_curve.iter().map(|v| v * n_counts).collect();
    // (b) The stored curve rescaled to the observed total (the most favourable scale).
    let s: f64 = stored_curve.iter().sum();
    let lam_b: Vec<f64> = stored_curve.iter().map(|v| v / s * n_counts).collect();
    // (c) Their parameters evaluated in their stated conventions, rescaled likewise.
    let c = authors.curve(w1 - w0, 1.0);
    let sc_: f64 = c.iter().sum();
    let lam_c: Vec<f64> = c.iter().map(|v| v / sc_ * n_counts).collect();
    let chi = |l: &[f64]| -> f64 { y.iter().zip(l).map(|(y, l)| (y - l).powi(2) / l).sum() };
    let dof = (w1 - w0 - 7) as f64;
    let (da, db, dc) = (
        poisson_deviance(y, &lam_a),
        poisson_deviance(y, &lam_b),
        poisson_deviance(y, &lam_c),
    );
    eprintln!(
        "authors (a) stored curve as-is: D={da:.1} D/dof={:.2} chi2/dof={:.2}",
        da / dof,
        chi(&lam_a) / dof
    );
    eprintln!(
        "authors (b) stored curve rescaled: D={db:.1} D/dof={:.2} chi2/dof={:.2}",
        db / dof,
        chi(&lam_b) / dof
    );
    eprintln!(
        "authors (c) parameters re-evaluated: D={dc:.1} D/dof={:.2} chi2/dof={:.2}",
        dc / dof,
        chi(&lam_c) / dof
    );
    let (jm, shift) = authors.to_jitter_model(4.0, 1.0);
    // (d) Their shape (converted to S20) with shift, amplitude and b re-fitted by ML
    // (their curve sits ~7 bins late): the most favourable reading of their shape.
    let pk = nlos_calib::fit_peak(y, &jm, 4.0, &nlos_calib::PeakOptions::default())
        .expect("peak")
        .expect("hit");
    let kk = |i: f64| -> f64 {
        (0..8)
            .map(|s| jm.eval((i + (s as f64 + 0.5) / 8.0 - pk.bin_coord) * 4.0 + jm.mu_ps))
            .sum::<f64>()
            / 8.0
    };
    let norm: f64 = (-3000..4000).map(|i| kk(i as f64)).sum();
    let lam_d: Vec<f64> = (0..y.len())
        .map(|i| pk.signal * kk(i as f64) / norm + pk.background)
        .collect();
    let dd = poisson_deviance(y, &lam_d);
    eprintln!(
        "authors (d) their shape, shift/A/b re-fitted: D={dd:.1} D/dof={:.2} chi2/dof={:.2} (peak at window bin {:.2})",
        dd / dof,
        chi(&lam_d) / dof,
        pk.bin_coord
    );
    assert!(
        fit.deviance < dd,
        "ours {} vs their re-positioned shape {dd}",
        fit.deviance
    );
    eprintln!(
        "authors in our conventions: {jm:?}, shift {shift:.1} ps, peak {:.1} ps on the window axis",
        shift + jm.mu_ps
    );
    // Residual structure of ours, in 32-bin blocks after the peak.
    let lam = model_expectation(&fit.s19, 4.0, w0, w1, fit.window);
    let pk = (fit.peak_ps / 4.0) as usize - w0;
    let mut blocks = String::new();
    for b0 in (pk..(w1 - w0)).step_by(32) {
        let e = (b0 + 32).min(w1 - w0);
        let (o, m): (f64, f64) = (y[b0..e].iter().sum(), lam[b0..e].iter().sum());
        blocks.push_str(&format!(" +{}:{:.0}/{:.0}", b0 - pk, o, m));
    }
    eprintln!("obs/model per 32 bins after the peak:{blocks}");

    assert!(
        fit.deviance < db.min(dc).min(da),
        "our deviance {} vs the authors' {da}, {db}, {dc}",
        fit.deviance
    );
    assert!(
        (fit.fwhm_bins - 46.0).abs() < 4.0,
        "FWHM {} bins vs the authors' 46",
        fit.fwhm_bins
    );
    // Eq. S20 with 2σ²: the same Gaussian as the authors' 4σ² form, σ·√2 = 76.36 ps.
    assert!(
        (fit.model.sigma_ps - jm.sigma_ps).abs() < 3.0,
        "sigma {} vs {}",
        fit.model.sigma_ps,
        jm.sigma_ps
    );
    // The long tail is two delayed echoes, not an S21 tail: the echo model wins by BIC
    // and explains the tail region.
    assert_eq!(fit.best_by_bic, TailModel::Emg2Echoes);
    let echo = fit
        .alternatives
        .iter()
        .find(|a| a.kind == TailModel::Emg2Echoes)
        .expect("echo fit");
    assert!(
        echo.deviance < 0.25 * fit.s19.deviance,
        "{} vs {}",
        echo.deviance,
        fit.s19.deviance
    );
    assert!(echo.tail.deviance < 0.1 * fit.s19.tail.deviance);
    let d1 = echo.param("echo1_delay_ps").expect("delay").value;
    let d2 = echo.param("echo2_delay_ps").expect("delay").value;
    let (lo, hi) = (d1.min(d2), d1.max(d2));
    assert!(
        (lo - 940.0).abs() < 60.0 && (hi - 1340.0).abs() < 60.0,
        "echo delays {lo}, {hi} ps"
    );
}

#[test]
fn onsite_all_sixteen_spots_give_a_consistent_response() {
    let Some(hp) = shared_data_file("onsite/jitter_histograms.mat") else {
        return;
    };
    let h = read_mat(&hp).expect("read jitter_histograms.mat");
    let data = h.get("data").expect("data");
    let opts = JitterFitOptions {
        alternatives: false,
        ..Default::default()
    };
    let fits: Vec<_> = (0..16usize)
        .into_par_iter()
        .map(|r| {
            let y: Vec<f64> = (0..6411).map(|i| data.data[r + 16 * i]).collect();
            fit_jitter(&y, 4.0, &opts).expect("fit")
        })
        .collect();
    let mut fwhm = Vec::new();
    for (r, f) in fits.iter().enumerate() {
        eprintln!(
            "spot {r:2}: peak {:.1}±{:.2} ps FWHM {:.1} bins sigma {:.2}±{:.2} ps b {:.2}±{:.2} D/dof {:.2}",
            f.peak_ps, f.std_err.peak_ps, f.fwhm_bins, f.model.sigma_ps, f.std_err.sigma_ps, f.bias, f.std_err.bias, f.deviance / f.dof as f64
        );
        fwhm.push(f.fwhm_bins);
        // Eq. S20's σ agrees with the authors' once their 4σ² is converted (76.4 ps).
        assert!(
            (f.model.sigma_ps - 76.4).abs() < 6.0,
            "spot {r}: sigma {}",
            f.model.sigma_ps
        );
    }
    let mean = fwhm.iter().sum::<f64>() / 16.0;
    for f in &fwhm {
        assert!((f - mean).abs() < 6.0, "FWHM {f} vs mean {mean}");
    }
}

#[test]
fn cmu_spad_response_fits_with_the_saturated_bin_censored() {
    let Some(p) = shared_data_file("jitter/cmu_spad_jitter.mat") else {
        return;
    };
    let m = read_mat(&p).expect("read cmu_spad_jitter.mat (v7.3)");
    let y = m.get("counts_1").expect("counts_1").data.clone();
    let t = m.get("t_1").expect("t_1").data.clone();
    let bin_ps = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64 * 1e12;
    let opts = JitterFitOptions {
        saturation: Some(65535.0),
        ..Default::default()
    };
    let fit = fit_jitter(&y, bin_ps, &opts).expect("fit");
    eprintln!(
        "CMU bin {bin_ps:.4} ps, {} bins used of {}",
        fit.bins_used,
        y.len()
    );
    eprintln!("ours  {}", describe(&fit.s19));
    for a in &fit.alternatives {
        eprintln!("alt   {}", describe(a));
    }
    assert_eq!(
        fit.bins_used,
        y.len() - 1,
        "exactly the one clipped bin is censored"
    );
    assert!(
        fit.fwhm_ps > 10.0 && fit.fwhm_ps < 60.0,
        "FWHM {} ps",
        fit.fwhm_ps
    );
    assert!(fit
        .alternatives
        .iter()
        .any(|a| a.kind == TailModel::S19PlusExp));
}
