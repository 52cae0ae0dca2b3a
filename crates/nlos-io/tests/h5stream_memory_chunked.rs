//! The chunked streaming writer's memory is one chunk (and its deflated copy), not the
//! capture: an exhaustive 256 × 64 capture of 1024 bins (64 MiB of H) is written from
//! rows generated 64 transients at a time into 1 MiB chunks with shuffle + deflate, and
//! the process's peak resident set (Linux `VmHWM`) may not grow by more than an eighth
//! of the capture (the writer holds ~2 MiB). Its own test binary, so that no other
//! test's memory is counted (h5stream_memory.rs measures the contiguous layout).

#![cfg(target_os = "linux")]

mod stream_memory;

use nlos_io::h5stream::{Chunking, HLayout};
use stream_memory::{stream_and_read_back, CAPTURE_BYTES};

#[test]
fn peak_memory_while_streaming_chunks_is_a_chunk_not_the_capture() {
    let s = stream_and_read_back(HLayout::Chunked(Chunking {
        target_bytes: Chunking::DEFAULT_TARGET,
        deflate: Some(4),
        shuffle: true,
    }));
    assert!(s.held_bytes <= 2 * Chunking::DEFAULT_TARGET + 4096);
    assert!(
        s.grew < CAPTURE_BYTES / 8,
        "peak RSS grew by {} bytes while streaming a {CAPTURE_BYTES}-byte capture",
        s.grew
    );
    // Compressed: smaller than the raw samples.
    assert!(s.file_bytes < CAPTURE_BYTES as u64);
}
