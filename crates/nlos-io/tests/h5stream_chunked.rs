//! The streaming writer's chunked layout (`HLayout::Chunked`: chunks of all T bins × a
//! run of transients, a version-1 B-tree index, optional shuffle + deflate) against the
//! in-memory writer (`nlos_io::hdf5::write_capture`, contiguous H):
//! (a) our reader (hdf5-pure) reads every y-tal layout back bit-exactly, for chunks of
//! one transient to the whole capture, raw and compressed, at any block size;
//! (b) h5py sees the in-memory file's datasets, the chunk shape and filters asked for,
//! every chunk in the index, and partial reads equal, and y-tal reads every field
//! (tests/py/chunk_check.py); (c) a B-tree of three levels (5 000 chunks) and of two
//! levels are read by h5py and hdf5-pure, and the file's nodes are counted per level;
//! (d) misuse is an error and leaves no file; (e) a process killed mid-stream leaves its
//! temporary file, never the final name.

#![allow(clippy::unwrap_used)]

mod common;

use common::{build, python, CASES};
use nlos_core::{Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
use nlos_io::h5stream::{
    write_capture_streamed_with, CaptureHead, CaptureStream, ChunkPlan, Chunking, HLayout,
};
use nlos_io::hdf5::{read_capture, write_capture};
use std::path::Path;

fn layouts(bins: usize) -> Vec<(&'static str, HLayout)> {
    let t = 4 * bins;
    vec![
        ("one", HLayout::Chunked(Chunking::raw(t))),
        ("three", HLayout::Chunked(Chunking::raw(3 * t))),
        ("default", HLayout::default()),
        (
            "deflate",
            HLayout::Chunked(Chunking {
                target_bytes: 5 * t,
                deflate: Some(4),
                shuffle: false,
            }),
        ),
        (
            "shuffle",
            HLayout::Chunked(Chunking {
                target_bytes: 2 * t,
                deflate: Some(9),
                shuffle: true,
            }),
        ),
    ]
}

fn assert_same_bits(a: &Capture, b: &Capture, what: &str) {
    assert_eq!(a, b, "{what}");
    assert!(
        a.data
            .iter()
            .zip(&b.data)
            .all(|(x, y)| x.to_bits() == y.to_bits()),
        "{what}: H bits"
    );
}

#[test]
fn a_our_reader_reads_chunked_files_bit_exactly() {
    let dir = tempfile::tempdir().expect("tempdir");
    for case in CASES {
        let cap = build(case);
        for (name, layout) in layouts(cap.time.bins) {
            for block in [1, 5, cap.n_transients()] {
                let p = dir.path().join(format!("{case}-{name}-{block}.h5"));
                write_capture_streamed_with(&p, &cap, block, layout).expect("write");
                let back =
                    read_capture(&p).unwrap_or_else(|e| panic!("{case}/{name}/{block}: {e}"));
                assert_same_bits(&back, &cap, &format!("{case}/{name}/{block}"));
            }
        }
    }
}

#[test]
fn a_compressed_chunks_are_smaller_than_raw_ones() {
    // The test captures repeat with period 97 in k·31 + t·7: deflate must shrink them.
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = build("confocal_grid");
    let raw = dir.path().join("raw.h5");
    let z = dir.path().join("z.h5");
    let t = 4 * cap.time.bins;
    write_capture_streamed_with(&raw, &cap, 4, HLayout::Chunked(Chunking::raw(3 * t))).unwrap();
    write_capture_streamed_with(
        &z,
        &cap,
        4,
        HLayout::Chunked(Chunking {
            target_bytes: 3 * t,
            deflate: Some(6),
            shuffle: true,
        }),
    )
    .unwrap();
    let (a, b) = (
        std::fs::metadata(&raw).unwrap().len(),
        std::fs::metadata(&z).unwrap().len(),
    );
    assert!(b < a, "deflated {b} bytes, raw {a}");
}

/// The chunk shape h5py must report for `case` under `layout`, and the chunk count,
/// worked out by hand from y-tal's H shapes (tests/py/cases.py).
fn expected_chunks(case: &str, name: &str) -> (Vec<u64>, usize) {
    let shape = h_shape(case);
    let t = shape[0];
    // (chunk, count) per case and layout: one transient; 3; 5 (deflate); 2 (shuffle);
    // the whole capture (default, 1 MiB).
    let (chunk, count): (Vec<u64>, usize) = match (case, name) {
        (_, "default") => (shape.clone(), 1),
        ("confocal_grid", "one") => (vec![t, 1, 1], 12),
        ("confocal_grid", "three") => (vec![t, 1, 3], 4),
        ("confocal_grid", "deflate") => (vec![t, 1, 3], 4),
        ("confocal_grid", "shuffle") => (vec![t, 1, 2], 8),
        ("confocal_list", "one") => (vec![t, 1], 6),
        ("confocal_list", "three") => (vec![t, 3], 2),
        ("confocal_list", "deflate") => (vec![t, 5], 2),
        ("confocal_list", "shuffle") => (vec![t, 2], 3),
        ("single_list", "one") => (vec![t, 1], 5),
        ("single_list", "three") => (vec![t, 3], 2),
        ("single_list", "deflate") => (vec![t, 5], 1),
        ("single_list", "shuffle") => (vec![t, 2], 3),
        ("single_grid", "one") => (vec![t, 1, 1], 15),
        ("single_grid", "three") => (vec![t, 1, 3], 6),
        ("single_grid", "deflate") => (vec![t, 1, 5], 3),
        ("single_grid", "shuffle") => (vec![t, 1, 2], 9),
        ("exhaustive_grid", "one") => (vec![t, 1, 1, 1, 1], 24),
        ("exhaustive_grid", "three") => (vec![t, 1, 1, 1, 2], 12),
        ("exhaustive_grid", "deflate") => (vec![t, 1, 1, 2, 2], 8),
        ("exhaustive_grid", "shuffle") => (vec![t, 1, 1, 1, 2], 12),
        ("exhaustive_list", "one") => (vec![t, 1, 1], 12),
        ("exhaustive_list", "three") => (vec![t, 1, 3], 6),
        ("exhaustive_list", "deflate") => (vec![t, 1, 4], 3),
        ("exhaustive_list", "shuffle") => (vec![t, 1, 2], 6),
        _ => unreachable!(),
    };
    (chunk, count)
}

#[test]
fn a_chunk_plans_match_the_shapes_worked_out_by_hand() {
    for case in CASES {
        let cap = build(case);
        for (name, layout) in layouts(cap.time.bins) {
            let HLayout::Chunked(c) = layout else {
                unreachable!()
            };
            let (want, _) = expected_chunks(case, name);
            let plan = ChunkPlan::new(&h_shape(case), c.target_bytes);
            assert_eq!(plan.chunk, want, "{case}/{name}");
        }
    }
}

fn h_shape(case: &str) -> Vec<u64> {
    match case {
        "confocal_grid" => vec![50, 4, 3],
        "confocal_list" => vec![30, 6],
        "single_list" => vec![40, 5],
        "single_grid" => vec![24, 3, 5],
        "exhaustive_grid" => vec![20, 2, 2, 3, 2],
        "exhaustive_list" => vec![16, 3, 4],
        _ => unreachable!(),
    }
}

fn spec_entry(
    file: &Path,
    mem: &Path,
    case: Option<&str>,
    chunks: &[u64],
    layout: HLayout,
    num_chunks: usize,
) -> serde_json::Value {
    let HLayout::Chunked(c) = layout else {
        unreachable!()
    };
    serde_json::json!({
        "file": file, "mem": mem, "case": case, "chunks": chunks,
        "compression": c.deflate, "shuffle": c.shuffle, "num_chunks": num_chunks,
    })
}

#[test]
fn b_h5py_and_ytal_read_chunked_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut spec = Vec::new();
    for case in CASES {
        let cap = build(case);
        let mem = dir.path().join(format!("{case}.mem.h5"));
        write_capture(&mem, &cap).expect("write");
        for (name, layout) in layouts(cap.time.bins) {
            let p = dir.path().join(format!("{case}.{name}.h5"));
            write_capture_streamed_with(&p, &cap, 4, layout).expect("stream");
            let (chunks, count) = expected_chunks(case, name);
            spec.push(spec_entry(&p, &mem, Some(case), &chunks, layout, count));
        }
    }
    run_chunk_check(dir.path(), &spec);
}

fn run_chunk_check(dir: &Path, spec: &[serde_json::Value]) {
    let sp = dir.join("spec.json");
    std::fs::write(&sp, serde_json::to_string(spec).unwrap()).unwrap();
    let Some(out) = python("chunk_check.py", &[sp.to_str().expect("utf-8")]) else {
        return;
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.trim_end().ends_with("ALL OK"),
        "h5py / y-tal disagree with the chunked files:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A confocal list of `n` points, `bins` bins, every sample distinct.
fn long_list(n: usize, bins: usize) -> Capture {
    let pts: Vec<DVec3> = (0..n)
        .map(|i| DVec3::new(i as f64 * 1e-3, (i % 7) as f64 * 1e-2, 0.0))
        .collect();
    let normals = vec![DVec3::Z; n];
    let s = ScanPoints::new(pts, normals, None).unwrap();
    let time = TimeAxis::new(bins, 0.002, 0.1, PathTiming::ExcludeDeviceLegs).unwrap();
    let data = (0..n * bins).map(|i| i as f32 * 0.5).collect();
    Capture::from_data(
        CaptureMode::Confocal,
        DVec3::Z,
        DVec3::Z,
        s.clone(),
        s,
        time,
        data,
    )
    .unwrap()
}

/// Nodes of the chunk B-tree per level, found by their signature and type byte in the
/// file (the chunks' float32s of `long_list` never spell "TREE" followed by type 1).
fn nodes_per_level(p: &Path) -> Vec<usize> {
    let b = std::fs::read(p).unwrap();
    let mut count = Vec::new();
    for i in 0..b.len().saturating_sub(8) {
        if &b[i..i + 4] == b"TREE" && b[i + 4] == 1 {
            let level = b[i + 5] as usize;
            if count.len() <= level {
                count.resize(level + 1, 0);
            }
            count[level] += 1;
        }
    }
    count
}

#[test]
fn c_multi_level_b_trees_are_read_by_h5py_and_hdf5_pure() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut spec = Vec::new();
    // 64 entries a node: 5 000 one-transient chunks need 79 leaves, 2 nodes above them
    // and a root; 200 need 4 leaves and a root; 64 exactly one leaf.
    for (n, levels) in [
        (5000usize, vec![79, 2, 1]),
        (200, vec![4, 1]),
        (64, vec![1]),
        (65, vec![2, 1]),
    ] {
        let bins = 8;
        let cap = long_list(n, bins);
        let p = dir.path().join(format!("long{n}.h5"));
        let mem = dir.path().join(format!("long{n}.mem.h5"));
        let layout = HLayout::Chunked(Chunking::raw(4 * bins));
        write_capture_streamed_with(&p, &cap, 37, layout).expect("stream");
        write_capture(&mem, &cap).expect("write");
        assert_eq!(nodes_per_level(&p), levels, "{n} chunks");
        assert_same_bits(&read_capture(&p).expect("read"), &cap, &format!("{n}"));
        spec.push(spec_entry(&p, &mem, None, &[bins as u64, 1], layout, n));
    }
    // And compressed, three levels.
    let cap = long_list(5000, 8);
    let p = dir.path().join("long5000z.h5");
    let layout = HLayout::Chunked(Chunking {
        target_bytes: 32,
        deflate: Some(1),
        shuffle: true,
    });
    write_capture_streamed_with(&p, &cap, 1000, layout).expect("stream");
    assert_same_bits(&read_capture(&p).expect("read"), &cap, "5000z");
    spec.push(spec_entry(
        &p,
        &dir.path().join("long5000.mem.h5"),
        None,
        &[8, 1],
        layout,
        5000,
    ));
    run_chunk_check(dir.path(), &spec);
}

#[test]
fn d_misuse_is_an_error_and_leaves_no_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = build("exhaustive_grid");
    let bins = cap.time.bins;
    let head = CaptureHead::of(&cap);
    let p = dir.path().join("d.h5");
    let layout = HLayout::Chunked(Chunking::raw(4 * 4 * bins));
    let mut w = CaptureStream::create_with(&p, &head, layout).expect("create");
    w.write_rows(0, &cap.data[..6 * bins]).expect("first rows");
    for (start, len) in [(7, bins), (1, bins), (6, bins - 1)] {
        let e = w
            .write_rows(start, &cap.data[start * bins..start * bins + len])
            .expect_err("refused");
        assert!(e.to_string().contains("d.h5"), "{e}");
    }
    let e = w.finish().expect_err("incomplete");
    assert!(e.to_string().contains("6 written"), "{e}");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    // Dropped unfinished (a chunk written, the next half full): no file.
    let mut w = CaptureStream::create_with(&p, &head, layout).expect("create");
    w.write_rows(0, &cap.data[..6 * bins]).expect("rows");
    drop(w);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    // A deflate level past 9 and an empty chunk target are refused up front.
    for bad in [
        Chunking {
            target_bytes: 1024,
            deflate: Some(10),
            shuffle: false,
        },
        Chunking::raw(0),
    ] {
        let e = CaptureStream::create_with(&p, &head, HLayout::Chunked(bad))
            .err()
            .expect("refused");
        assert!(
            e.to_string().contains("d.h5") && e.to_string().contains("deflate"),
            "{e}"
        );
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

/// The child of `e_a_process_killed_mid_stream_leaves_no_file_under_the_final_name`:
/// streams half of a capture into `$NLOS_KILL_DIR/k.h5` (chunked, deflated) and into
/// `c.h5` (contiguous), then aborts (SIGABRT: no destructor runs, as with SIGKILL).
#[test]
fn e_child_streams_then_aborts() {
    let Some(dir) = std::env::var_os("NLOS_KILL_DIR") else {
        return;
    };
    let cap = long_list(300, 16);
    let layout = HLayout::Chunked(Chunking {
        target_bytes: 64 * 16,
        deflate: Some(3),
        shuffle: true,
    });
    let dir = Path::new(&dir);
    let mut w = CaptureStream::create_with(dir.join("k.h5"), &CaptureHead::of(&cap), layout)
        .expect("create");
    w.write_rows(0, &cap.data[..150 * 16]).expect("rows");
    let mut c = CaptureStream::create(dir.join("c.h5"), &CaptureHead::of(&cap)).expect("create");
    c.write_rows(0, &cap.data[..150 * 16]).expect("rows");
    std::process::abort();
}

#[test]
fn e_a_process_killed_mid_stream_leaves_no_file_under_the_final_name() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "e_child_streams_then_aborts", "--nocapture"])
        .env("NLOS_KILL_DIR", dir.path())
        .output()
        .expect("run the child");
    assert!(!out.status.success(), "the child must die");
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!dir.path().join("k.h5").exists(), "{names:?}");
    assert!(!dir.path().join("c.h5").exists(), "{names:?}");
    assert_eq!(names.len(), 2, "{names:?}");
    for name in &names {
        assert!(name.starts_with(".nlos-partial-"), "{names:?}");
        // Half the samples are on disk, but without a superblock the torn file is not
        // HDF5: it never reads as a capture (of zeros past the tear).
        let torn = dir.path().join(name);
        assert!(std::fs::metadata(&torn).unwrap().len() > 2 * 64 * 16 * 4);
        assert_eq!(&std::fs::read(&torn).unwrap()[..8], &[0; 8]);
        let e = read_capture(&torn).expect_err("a torn file is no capture");
        assert!(e.to_string().contains(".nlos-partial-"), "{e}");
    }
}
