//! The many-seed study of docs/studies/diagnosis-concealed.md: every effect of the catalogue concealed
//! with random parameters in the test scene (tests/common), pairs of effects, a pure
//! wall tilt diagnosed with and without the geometry effects, and same-model data;
//! prints Markdown tables.
//!
//! cargo run --release -p nlos-diagnose --example confusion -- [SEEDS] [geometry]
//!
//! `geometry`: only the rows with a geometry effect, same-model data and the
//! sensor-side effects a geometry effect resembles (time zero, per-point delay, gain).

#[path = "../tests/common/mod.rs"]
mod common;

use common::{nominal, with_counts};
use nlos_diagnose::generate::{conceal, random_injections, random_params, Injection};
use nlos_diagnose::{diagnose, DiagnoseOptions, Diagnosis, Effect, CATALOGUE, GEOMETRY_EFFECTS};

struct Row {
    label: String,
    found: Vec<Vec<Effect>>,
    located: usize,
    unflagged_after: usize,
    chi2: Vec<f64>,
    /// (effect, param name, |error|, std err, truth)
    errs: Vec<(Effect, &'static str, f64, f64, f64)>,
}

fn run(label: &str, inj: &[Injection], y: Vec<f64>, rows: &mut Vec<Row>) {
    run_with(label, inj, y, &common::opts(200), rows)
}

fn run_with(
    label: &str,
    inj: &[Injection],
    y: Vec<f64>,
    opts: &DiagnoseOptions,
    rows: &mut Vec<Row>,
) {
    let p = with_counts(y);
    let (d, _, _): (Diagnosis, _, _) = diagnose(&p, opts, &|_, _| {}).expect("diagnose");
    if std::env::var_os("CONFUSION_VERBOSE").is_some() {
        // One line per step and per found effect: what the greedy search did.
        eprintln!(
            "{label}: truth {:?}",
            inj.iter()
                .map(|i| (i.effect.name(), &i.params))
                .collect::<Vec<_>>()
        );
        for (k, st) in d.steps.iter().enumerate() {
            let c: Vec<String> = st
                .candidates
                .iter()
                .take(4)
                .map(|c| format!("{} {:.1}", c.effect.name(), c.delta_bic))
                .collect();
            eprintln!("  step {}: {}", k + 1, c.join(", "));
        }
        for f in &d.found {
            let v: Vec<String> = f
                .params
                .iter()
                .map(|p| format!("{} {:.4} ± {:.4}", p.name, p.value, p.std_err))
                .collect();
            eprintln!("  found {}: {}", f.effect.name(), v.join(", "));
        }
        eprintln!("  chi2/dof after {:.4}", d.final_fit.chi2_per_dof);
    }
    let row = match rows.iter_mut().position(|r| r.label == label) {
        Some(i) => &mut rows[i],
        None => {
            rows.push(Row {
                label: label.to_string(),
                found: vec![],
                located: 0,
                unflagged_after: 0,
                chi2: vec![],
                errs: vec![],
            });
            rows.last_mut().expect("row")
        }
    };
    row.found.push(d.found.iter().map(|f| f.effect).collect());
    row.located += d.before.any_flagged() as usize;
    row.unflagged_after += (!d.after.any_flagged()) as usize;
    row.chi2.push(d.final_fit.chi2_per_dof);
    for i in inj {
        if let Some(f) = d.found.iter().find(|f| f.effect == i.effect) {
            for (pv, &t) in f.params.iter().zip(&i.params) {
                row.errs
                    .push((i.effect, pv.name, (pv.value - t).abs(), pv.std_err, t));
            }
        }
    }
}

fn main() {
    let seeds: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let which = std::env::args().nth(2);
    let subset = which.as_deref() == Some("geometry");
    // Any other second argument: a comma-separated list of row labels to run alone.
    let only: Option<Vec<String>> = which
        .as_deref()
        .filter(|w| *w != "geometry")
        .map(|w| w.split(',').map(str::to_string).collect());
    let keep = |label: &str| {
        if let Some(only) = &only {
            return only.iter().any(|o| o == label);
        }
        !subset
            || label == "none"
            || ["time_zero", "point_delay", "gain"].contains(&label)
            || GEOMETRY_EFFECTS.iter().any(|e| label.contains(e.name()))
    };
    let nom = nominal();
    let mut rows = Vec::new();
    let t0 = std::time::Instant::now();
    for seed in 0..seeds {
        if keep("none") {
            run(
                "none",
                &[],
                conceal(&nom.problem, nom.scale, &[], 900 + seed),
                &mut rows,
            );
        }
        for (i, &e) in CATALOGUE
            .iter()
            .filter(|&&e| e != Effect::MeasuredResponse && e.applicable(&nom.problem))
            .enumerate()
        {
            if !keep(e.name()) {
                continue;
            }
            let inj = [Injection {
                effect: e,
                params: random_params(e, &nom.problem, nom.scale, 1000 + seed, i as u64),
            }];
            let y = conceal(&nom.problem, nom.scale, &inj, 2000 + seed);
            run(e.name(), &inj, y, &mut rows);
        }
        let pairs = [
            (Effect::Bias, Effect::TimingResponse),
            (Effect::Gain, Effect::TimeZero),
            (Effect::PileUp, Effect::PointDelay),
            (Effect::Afterpulsing, Effect::Gain),
            (Effect::TimingResponse, Effect::Afterpulsing),
            (Effect::WallPose, Effect::Gain),
            (Effect::WallPose, Effect::TimeZero),
            (Effect::Occluder, Effect::Bias),
            (Effect::NonLambertian, Effect::Gain),
            (Effect::NonLambertian, Effect::TimingResponse),
        ];
        for (j, (a, b)) in pairs.into_iter().enumerate() {
            if !keep(&format!("{}+{}", a.name(), b.name())) {
                continue;
            }
            let inj =
                random_injections(&[a, b], &nom.problem, nom.scale, 3000 + seed, 10 * j as u64);
            let y = conceal(&nom.problem, nom.scale, &inj, 4000 + seed);
            run(&format!("{}+{}", a.name(), b.name()), &inj, y, &mut rows);
        }
        // A pure tilt (no offset), with the whole catalogue and with the sensor side only
        // (what the diagnoser could name before the geometry effects).
        if keep("wall_pose (tilt only)") {
            let mut params =
                random_params(Effect::WallPose, &nom.problem, nom.scale, 5000 + seed, 0);
            params[2] = 0.0;
            let inj = [Injection {
                effect: Effect::WallPose,
                params,
            }];
            let y = conceal(&nom.problem, nom.scale, &inj, 6000 + seed);
            run("wall_pose (tilt only)", &inj, y.clone(), &mut rows);
            let mut sensor_side = common::opts(200);
            sensor_side
                .candidates
                .retain(|e| !GEOMETRY_EFFECTS.contains(e));
            run_with(
                "wall_pose (tilt only), sensor-side catalogue",
                &[],
                y,
                &sensor_side,
                &mut rows,
            );
        }
        eprintln!("seed {seed} done, {:.0} s", t0.elapsed().as_secs_f64());
    }
    let cols: Vec<Effect> = CATALOGUE
        .iter()
        .copied()
        .filter(|&e| e != Effect::MeasuredResponse && e.applicable(&nom.problem))
        .collect();
    println!("Seeds per row: {seeds}. Entries: how often each effect was accepted.\n");
    print!("| injected | exact | located | clean after |");
    for c in &cols {
        print!(" {} |", c.name());
    }
    println!(" χ²/dof after (mean, min–max) |");
    print!("|---|---|---|---|");
    for _ in &cols {
        print!("---|");
    }
    println!("---|");
    for r in &rows {
        let want: Vec<&str> = if r.label == "none" {
            vec![]
        } else {
            r.label.split(' ').next().unwrap_or("").split('+').collect()
        };
        let exact = r
            .found
            .iter()
            .filter(|f| {
                let mut a: Vec<&str> = f.iter().map(|e| e.name()).collect();
                let mut b = want.clone();
                a.sort();
                b.sort();
                a == b
            })
            .count();
        print!(
            "| {} | {exact}/{n} | {}/{n} | {}/{n} |",
            r.label,
            r.located,
            r.unflagged_after,
            n = r.found.len()
        );
        for c in &cols {
            print!(" {} |", r.found.iter().filter(|f| f.contains(c)).count());
        }
        let m = r.chi2.iter().sum::<f64>() / r.chi2.len() as f64;
        let lo = r.chi2.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = r.chi2.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        println!(" {m:.3} ({lo:.3}–{hi:.3}) |");
    }
    println!("\nParameter errors of the single-effect rows (found cases):\n");
    println!("| effect | parameter | median |error| | median |error|/truth | RMS pull (error/σ) | within 3σ |");
    println!("|---|---|---|---|---|---|");
    for r in rows
        .iter()
        .filter(|r| !r.label.contains('+') && r.label != "none" && !r.label.contains(','))
    {
        let mut names: Vec<&str> = Vec::new();
        for e in &r.errs {
            if !names.contains(&e.1) {
                names.push(e.1);
            }
        }
        for name in names {
            let v: Vec<_> = r.errs.iter().filter(|e| e.1 == name).collect();
            let med = |mut x: Vec<f64>| {
                x.sort_by(f64::total_cmp);
                x[x.len() / 2]
            };
            let abs = med(v.iter().map(|e| e.2).collect());
            // Relative errors of non-zero truths only (a pure tilt's offset is 0).
            let rel: Vec<f64> = v
                .iter()
                .filter(|e| e.4 != 0.0)
                .map(|e| e.2 / e.4.abs())
                .collect();
            let rel = if rel.is_empty() {
                "—".to_string()
            } else {
                format!("{:.3}", med(rel))
            };
            let pull = (v.iter().map(|e| (e.2 / e.3).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            let within = v.iter().filter(|e| e.2 <= 3.0 * e.3).count();
            println!(
                "| {} | {name} | {abs:.3e} | {rel} | {pull:.2} | {within}/{} |",
                r.label,
                v.len()
            );
        }
    }
    eprintln!("total {:.0} s", t0.elapsed().as_secs_f64());
}
