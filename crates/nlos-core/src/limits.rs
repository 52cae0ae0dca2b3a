//! How large an input file a reader accepts, and which files count as files: the one
//! rule every reader of nlos applies (scene JSON and the point, Γ and mesh files it
//! names in nlos-render; captures, row files and .mat in nlos-io; the CLI's own
//! calibration, voltage and spec files). A reader first asks the file system for the
//! file's metadata, then [`check_input`] refuses what is not a regular file (a device
//! such as `/dev/zero`, a FIFO, a folder) or is larger than its limit, and the reader
//! reads at most that many bytes. The limits derive from the memory budget
//! ([`memory_budget_bytes`]): a file cannot be worth reading whole when it does not fit.
//!
//! This module does no I/O itself: the caller passes the metadata and `/proc/meminfo`.
//!
//! ```
//! use nlos_core::limits::{memory_budget_bytes, text_limit_bytes, FALLBACK_MEMORY_BYTES};
//! let budget = memory_budget_bytes(Some("MemAvailable:    8388608 kB\n"));
//! assert_eq!(budget, 4 << 30);
//! assert_eq!(memory_budget_bytes(None), FALLBACK_MEMORY_BYTES / 2);
//! assert_eq!(text_limit_bytes(budget), 256 << 20);
//! ```

use crate::CoreError;

/// Memory assumed when `/proc/meminfo` cannot be read: 8 GiB.
pub const FALLBACK_MEMORY_BYTES: u64 = 8 << 30;

/// Largest text input (scene, spec, calibration, CSV or JSON point list) regardless of
/// the budget: 256 MiB, far above any real one.
pub const MAX_TEXT_BYTES: u64 = 256 << 20;

/// The memory budget of a reader: half of `MemAvailable` in the text of `/proc/meminfo`
/// (a capture is held with at least one working copy), or half of
/// [`FALLBACK_MEMORY_BYTES`] when that is not given or has no such line.
pub fn memory_budget_bytes(meminfo: Option<&str>) -> u64 {
    let avail = meminfo.and_then(|s| {
        s.lines()
            .find(|l| l.starts_with("MemAvailable:"))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<u64>().ok())
            .map(|kb| kb.saturating_mul(1024))
    });
    avail.unwrap_or(FALLBACK_MEMORY_BYTES) / 2
}

/// Limit of a text input within `budget`: [`MAX_TEXT_BYTES`] or the budget if less.
pub fn text_limit_bytes(budget: u64) -> u64 {
    MAX_TEXT_BYTES.min(budget)
}

/// Limit of a binary input read whole (a capture, a .mat, a mesh): the budget itself.
pub fn binary_limit_bytes(budget: u64) -> u64 {
    budget
}

/// Checks the metadata of an input file (followed through symbolic links): a regular
/// file of at most `limit` bytes. Returns its length. The error says what the file is
/// instead (`what` names the expected content, e.g. "scene file").
pub fn check_input(meta: &std::fs::Metadata, limit: u64, what: &str) -> Result<u64, CoreError> {
    let ft = meta.file_type();
    if !ft.is_file() {
        let kind = if ft.is_dir() {
            "a folder"
        } else if is_device(&ft) {
            "a device"
        } else if is_fifo_or_socket(&ft) {
            "a pipe or socket"
        } else {
            "not a regular file"
        };
        return Err(CoreError::Input(format!(
            "expected a {what} (a regular file), found {kind}"
        )));
    }
    let len = meta.len();
    if len > limit {
        return Err(CoreError::Input(format!(
            "{what} of {len} bytes is over the limit of {limit} bytes (derived from the memory budget)"
        )));
    }
    Ok(len)
}

#[cfg(unix)]
fn is_device(ft: &std::fs::FileType) -> bool {
    use std::os::unix::fs::FileTypeExt;
    ft.is_block_device() || ft.is_char_device()
}
#[cfg(not(unix))]
fn is_device(_: &std::fs::FileType) -> bool {
    false
}
#[cfg(unix)]
fn is_fifo_or_socket(ft: &std::fs::FileType) -> bool {
    use std::os::unix::fs::FileTypeExt;
    ft.is_fifo() || ft.is_socket()
}
#[cfg(not(unix))]
fn is_fifo_or_socket(_: &std::fs::FileType) -> bool {
    false
}
