//! Hostile input for every capture reader: seeded mutations (`nlos_testkit::mutate`:
//! truncation, bit flips, random runs, size fields set to 0 / 2^k / all-ones, deleted and
//! duplicated ranges) of valid files. Each reader must return `Ok` or an error naming the
//! file — never panic, never allocate what a size field asks for beyond the file.
//! A failing case prints `(seed, case)`; `nlos_testkit::mutate::mutate(bytes, seed, case)`
//! rebuilds the file.
//!
//! A fixed, reproducible set of cases per run; the proptest-driven fuzzer of the same
//! readers (and the scene and calibration parsers) is `crates/nlos-cli/tests/fuzz_props.rs`. More cases: `NLOS_FUZZ_CASES=20000 cargo test -p nlos-io --test fuzz_readers`.

use nlos_io::rows::{OutputSpec, RowBlock, RowsFile, RowsHeader, RowsWriter};
use nlos_testkit::mutate::mutate;
use std::path::Path;

mod common;

fn cases(default: u64) -> u64 {
    std::env::var("NLOS_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Runs `read` on `cases` mutations of `valid`, written to `dir/name`.
fn fuzz<T, E: std::fmt::Display>(
    dir: &Path,
    name: &str,
    valid: &[u8],
    seed: u64,
    n: u64,
    read: impl Fn(&Path) -> Result<T, E>,
) -> (u64, u64) {
    let path = dir.join(name);
    let (mut ok, mut err) = (0, 0);
    for case in 0..n {
        let bytes = mutate(valid, seed, case);
        std::fs::write(&path, &bytes).expect("write");
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&path)));
        match r {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(e)) => {
                let msg = e.to_string();
                assert!(
                    msg.contains(name),
                    "{name} (seed {seed}, case {case}): the error does not name the file: {msg}"
                );
                err += 1;
            }
            Err(_) => panic!("{name}: reader panicked on mutation (seed {seed}, case {case})"),
        }
    }
    eprintln!("{name}: {n} mutations, {ok} read, {err} refused");
    (ok, err)
}

#[test]
fn hdf5_reader_survives_damaged_files() {
    let dir = tempfile::tempdir().expect("tmp");
    for (i, case) in ["confocal_grid", "exhaustive_list"].iter().enumerate() {
        let cap = common::build(case);
        let f = dir.path().join("valid.h5");
        nlos_io::hdf5::write_capture(&f, &cap).expect("write");
        let valid = std::fs::read(&f).expect("read");
        let (_, err) = fuzz(
            dir.path(),
            "damaged.h5",
            &valid,
            i as u64,
            cases(300),
            |p| nlos_io::hdf5::read_capture(p),
        );
        assert!(err > 0);
        fuzz(
            dir.path(),
            "damaged_any.h5",
            &valid,
            10 + i as u64,
            cases(100),
            |p| nlos_io::load_any(p),
        );
    }
}

#[test]
fn mat_readers_survive_damaged_files() {
    let dir = tempfile::tempdir().expect("tmp");
    // Small real files: MAT v5 (plain and compressed elements) and v7.3 (HDF5 with a
    // 512-byte user block).
    for (i, rel) in [
        "onsite/galvo_parameters.mat",
        "onsite/global_parameters.mat",
        "onsite/jitter_galvo_voltages.mat",
        "jitter/cmu_spad_jitter_info.mat",
        "jitter/cmu_spad_jitter.mat",
        "onsite/jitter_fit_reference.mat",
    ]
    .iter()
    .enumerate()
    {
        let Some(src) = nlos_testkit::data::shared_data_file(rel) else {
            eprintln!("skipping {rel}: no data folder");
            continue;
        };
        let valid = std::fs::read(&src).expect("read");
        let (_, err) = fuzz(
            dir.path(),
            "damaged.mat",
            &valid,
            100 + i as u64,
            cases(200),
            |p| nlos_io::mat::read_mat(p),
        );
        assert!(err > 0, "{rel}: no mutation was refused");
        fuzz(
            dir.path(),
            "damaged_any.mat",
            &valid,
            200 + i as u64,
            cases(60),
            |p| nlos_io::load_any(p),
        );
    }
}

#[test]
fn row_file_reader_survives_damaged_files() {
    let dir = tempfile::tempdir().expect("tmp");
    let cap = common::build("confocal_grid");
    let n = cap.n_transients();
    let f = dir.path().join("valid.rows");
    let header = RowsHeader {
        fingerprint: "0123456789abcdef".into(),
        n_transients: n,
        range: [0, n],
        shard: Some([1, 1]),
        outputs: vec![OutputSpec::of("", &cap)],
        extra_per_transient: 2,
        meta: serde_json::json!({"scene_text": "{}"}),
    };
    let mut w = RowsWriter::create(&f, header).expect("create");
    let bins = cap.time.bins;
    for (a, b) in [(0, 2), (2, n)] {
        w.append(&RowBlock {
            start: a,
            len: b - a,
            data: vec![cap.data[a * bins..b * bins].to_vec()],
            extra: (0..2 * (b - a) as u64).collect(),
        })
        .expect("append");
    }
    drop(w);
    let valid = std::fs::read(&f).expect("read");
    // The valid file reads back exactly.
    let r = RowsFile::open(&f).expect("open");
    let mut back = vec![0f32; n * bins];
    r.read_output_into(0, &mut back).expect("read");
    assert_eq!(back, cap.data);
    assert!(r.missing().is_empty());
    let (_, err) = fuzz(dir.path(), "damaged.rows", &valid, 300, cases(400), |p| {
        let r = RowsFile::open(p)?;
        let mut d = vec![0f32; r.header.n_transients * r.header.outputs[0].time.bins];
        r.read_output_into(0, &mut d)?;
        r.read_extra()?;
        Ok::<_, nlos_io::IoError>(r.missing())
    });
    assert!(err > 0);
}
