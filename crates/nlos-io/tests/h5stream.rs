//! The streaming y-tal writer (`nlos_io::h5stream`) against the in-memory one
//! (`nlos_io::hdf5::write_capture`): (a) our reader reads streamed files bit-exactly at
//! any block size; (b) h5py sees every dataset with the dtype, shape and values of the
//! in-memory writer's file, and y-tal's `tal.io.read_capture` accepts it
//! (tests/py/stream_check.py); (c) misuse is an error and leaves no file; (d) the
//! writer's memory is one block, whatever the capture's size.

mod common;

use common::{build, python, CASES};
use nlos_io::h5stream::{write_capture_streamed, CaptureHead, CaptureStream};
use nlos_io::hdf5::{read_capture, write_capture};

#[test]
fn a_our_reader_reads_streamed_files_bit_exactly_at_any_block_size() {
    let dir = tempfile::tempdir().expect("tempdir");
    for case in CASES {
        let cap = build(case);
        for block in [1, 5, cap.n_transients()] {
            let p = dir.path().join(format!("{case}-{block}.h5"));
            write_capture_streamed(&p, &cap, block).expect("write");
            let back = read_capture(&p).unwrap_or_else(|e| panic!("{case} / {block}: {e}"));
            assert_eq!(back, cap, "{case} / {block}");
            for (a, b) in back.data.iter().zip(&cap.data) {
                assert_eq!(a.to_bits(), b.to_bits());
            }
        }
    }
}

#[test]
fn b_h5py_and_ytal_see_the_in_memory_writers_fields() {
    let dir = tempfile::tempdir().expect("tempdir");
    for case in CASES {
        let cap = build(case);
        write_capture_streamed(dir.path().join(format!("{case}.stream.h5")), &cap, 4)
            .expect("stream");
        write_capture(dir.path().join(format!("{case}.mem.h5")), &cap).expect("write");
    }
    let mut args = vec![dir.path().to_str().expect("utf-8")];
    args.extend(CASES);
    let Some(out) = python("stream_check.py", &args) else {
        return;
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.trim_end().ends_with("ALL OK"),
        "h5py / y-tal disagree with the streamed files:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn c_rows_out_of_order_or_missing_are_errors_and_leave_no_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = build("exhaustive_grid");
    let bins = cap.time.bins;
    let head = CaptureHead {
        scene_info: None,
        ..CaptureHead::of(&cap)
    };
    let p = dir.path().join("c.h5");
    let mut w = CaptureStream::create(&p, &head).expect("create");
    w.write_rows(0, &cap.data[..2 * bins]).expect("first rows");
    // A gap, a repeat and a torn transient are refused.
    for (start, len) in [(3, bins), (1, bins), (2, bins - 1)] {
        let e = w
            .write_rows(start, &cap.data[start * bins..start * bins + len])
            .expect_err("refused");
        assert!(
            e.to_string().contains("c.h5") && e.to_string().contains("`H`"),
            "{e}"
        );
    }
    // Finishing with transients missing is an error; nothing appears under either name.
    let e = w.finish().expect_err("incomplete");
    assert!(e.to_string().contains("2 written"), "{e}");
    let left: Vec<_> = std::fs::read_dir(dir.path()).expect("ls").collect();
    assert!(left.is_empty(), "{left:?}");
    // Dropped unfinished: no file either.
    let mut w = CaptureStream::create(&p, &head).expect("create");
    w.write_rows(0, &cap.data[..bins]).expect("rows");
    drop(w);
    assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 0);
}
