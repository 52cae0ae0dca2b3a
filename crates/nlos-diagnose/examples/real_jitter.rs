//! Real data for docs/diagnosis.md: the Onsite system's 16 measured instrument responses
//! (../shared/data/onsite/jitter_histograms.mat) diagnosed against the authors' own
//! S19–S21 fit (jitter_fit_reference.mat), each histogram on its own, in the window of
//! the authors' reference histogram (bins 4275..5299 of 4 ps). Prints a Markdown table.
//!
//! cargo run --release -p nlos-diagnose --example real_jitter

use nlos_calib::AuthorsJitterFit;
use nlos_diagnose::{diagnose, DiagnoseOptions, Effect, LocateOptions, Problem};
use nlos_testkit::data::shared_data_file;

fn main() {
    let (Some(hp), Some(rp)) = (
        shared_data_file("onsite/jitter_histograms.mat"),
        shared_data_file("onsite/jitter_fit_reference.mat"),
    ) else {
        return;
    };
    let h = nlos_io::mat::read_mat(&hp).expect("read jitter_histograms.mat");
    let data = h.get("data").expect("data");
    let (rows, cols) = (data.dims[0], data.dims[1]);
    let rf = nlos_io::mat::read_mat(&rp).expect("read jitter_fit_reference.mat");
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
    let (w0, w1) = (4275usize, 5299usize);
    // Their curve without their background b (the catalogue's bias fits it afresh).
    let curve: Vec<f64> = authors
        .curve(w1 - w0, 1.0)
        .iter()
        .map(|v| (v - authors.b.abs()).max(0.0))
        .collect();
    let opts = DiagnoseOptions {
        candidates: vec![
            Effect::TimeZero,
            Effect::TimingResponse,
            Effect::Bias,
            Effect::PileUp,
            Effect::Afterpulsing,
        ],
        locate: LocateOptions {
            bootstrap: 400,
            windows: 32,
            ..Default::default()
        },
        ..Default::default()
    };
    println!("| row | counts | χ²/dof authors' fit (scale only) | flagged windows (ps from window start) | found (ΔBIC) | χ²/dof after |");
    println!("|---|---|---|---|---|---|");
    for r in 0..rows {
        let y: Vec<f64> = (w0..w1).map(|i| data.data[r + rows * i]).collect();
        assert!(w1 <= cols);
        let p = Problem::new(
            curve.clone(),
            y.clone(),
            1,
            w1 - w0,
            4.0,
            0.0,
            vec![[0.0, 0.0]],
        )
        .expect("problem");
        let (d, _, _) = diagnose(&p, &opts, &|_, _| {}).expect("diagnose");
        let found: Vec<String> = d
            .found
            .iter()
            .map(|f| {
                let ps: Vec<String> = f
                    .params
                    .iter()
                    .map(|p| format!("{} {:.3}±{:.2} {}", p.name, p.value, p.std_err, p.unit))
                    .collect();
                format!(
                    "{} ({:.0}: {})",
                    f.effect.name(),
                    f.delta_bic,
                    ps.join(", ")
                )
            })
            .collect();
        println!(
            "| {r} | {:.0} | {:.2} | {} | {} | {:.3} |",
            y.iter().sum::<f64>(),
            d.nuisance.chi2_per_dof,
            d.before
                .flagged_time_ranges_ps
                .iter()
                .map(|w| format!("{:.0}–{:.0}", w[0], w[1]))
                .collect::<Vec<_>>()
                .join(", "),
            found.join("; "),
            d.final_fit.chi2_per_dof
        );
    }
}
