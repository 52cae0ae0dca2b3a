//! The streaming y-tal writer's memory is one block of rows, not the capture: an
//! exhaustive 256 × 64 capture of 1024 bins (64 MiB of H) is written contiguous from rows
//! generated 64 transients at a time, and the process's peak resident set (Linux
//! `VmHWM`) may not grow by more than a quarter of the capture. Its own test binary, so
//! that no other test's memory is counted; the page cache of the written file is not
//! resident memory. (h5stream_memory_chunked.rs measures the chunked layout.)

#![cfg(target_os = "linux")]

mod stream_memory;

use nlos_io::h5stream::HLayout;
use stream_memory::{stream_and_read_back, CAPTURE_BYTES};

#[test]
fn peak_memory_while_streaming_is_a_block_not_the_capture() {
    let s = stream_and_read_back(HLayout::Contiguous);
    assert!(
        s.grew < CAPTURE_BYTES / 4,
        "peak RSS grew by {} bytes while streaming a {CAPTURE_BYTES}-byte capture",
        s.grew
    );
    // Contiguous: the writer holds no copy, and the file holds every raw sample.
    assert_eq!(s.held_bytes, 0);
    assert!(s.file_bytes >= CAPTURE_BYTES as u64);
}
