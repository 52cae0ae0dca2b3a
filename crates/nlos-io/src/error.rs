use std::path::PathBuf;
use thiserror::Error;

/// Everything that can go wrong reading or writing a file. Every variant names the file;
/// variants about a part of a file also name the variable / dataset.
#[derive(Debug, Error)]
pub enum IoError {
    #[error("{}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file is not in the format it claims to be, or is damaged.
    #[error("{}: malformed {format} file: {detail}", path.display())]
    Malformed {
        path: PathBuf,
        format: &'static str,
        detail: String,
    },
    /// A variable or dataset that the reader needs is absent.
    #[error("{}: no variable/dataset `{name}`{note}", path.display())]
    Missing {
        path: PathBuf,
        name: String,
        /// Extra context, e.g. what the file does hold (starts with a separator or is empty).
        note: String,
    },
    /// A variable or dataset exists but has the wrong type, shape or value.
    #[error("{}: `{name}`: expected {expected}, found {found}", path.display())]
    Unexpected {
        path: PathBuf,
        name: String,
        expected: String,
        found: String,
    },
    /// The HDF5 library refused a dataset or the file.
    #[error("{}: HDF5 error at `{name}`: {detail}", path.display())]
    Hdf5 {
        path: PathBuf,
        name: String,
        detail: String,
    },
    /// A size field asks for more memory than the reader allows.
    #[error("{}: `{name}` would need {bytes} bytes, over the limit of {limit} bytes", path.display())]
    TooLarge {
        path: PathBuf,
        name: String,
        bytes: u128,
        limit: u128,
    },
    /// `load_any` could not tell what kind of capture file this is.
    #[error("{}: not a recognised capture file: {detail}", path.display())]
    UnknownFormat { path: PathBuf, detail: String },
    /// The capture read from a file (or passed in) is inconsistent.
    #[error("{}: invalid capture", path.display())]
    Capture {
        path: PathBuf,
        #[source]
        source: nlos_core::CoreError,
    },
    /// No row files to assemble a capture from.
    #[error("no row files given")]
    NoRowFiles,
    /// Row files of different renders (scene, seed or settings) given together.
    #[error("{} is from another run than {} (fingerprint {fingerprint} vs {first_fingerprint}: different scene, seed or settings)", path.display(), first.display())]
    OtherRun {
        path: PathBuf,
        first: PathBuf,
        fingerprint: String,
        first_fingerprint: String,
    },
    /// A row file with another number of per-transient counters than the caller expects.
    #[error("{}: {got} counters per transient, expected {expected}", path.display())]
    RowCounters {
        path: PathBuf,
        got: usize,
        expected: usize,
    },
    /// A row file whose blocks do not yet hold every transient of its range.
    #[error("{} is incomplete: transients {start}..{end} missing ({ranges} ranges); finish it with `nlos render --resume`", path.display())]
    IncompleteRows {
        path: PathBuf,
        start: usize,
        end: usize,
        ranges: usize,
    },
    /// Transients that none of the row files holds.
    #[error("transients {start}..{end} are in none of the files{}: a shard is missing", of_shards.map(|n| format!(" (of {n} shards)")).unwrap_or_default())]
    RowsGap {
        start: usize,
        end: usize,
        of_shards: Option<usize>,
    },
    /// Shards of different splits (`--shard K/N` with different N) given together.
    #[error("{} is shard {shard} but {} is shard {first_shard}: shards of one render all split it into the same N parts", path.display(), first.display())]
    ShardSplits {
        path: PathBuf,
        shard: String,
        first: PathBuf,
        first_shard: String,
    },
    /// Two row files holding the same transients.
    #[error("{} overlaps another file (transients {start}..{end}): the same shard given twice?", path.display())]
    RowsOverlap {
        path: PathBuf,
        start: usize,
        end: usize,
    },
    /// Writing one output capture of a render failed.
    #[error("writing output `{tag}`")]
    Output {
        tag: String,
        #[source]
        source: Box<IoError>,
    },
    /// An input that is not a regular file or is over its size limit
    /// (`nlos_core::limits`).
    #[error("{}: {detail}", path.display())]
    Input { path: PathBuf, detail: String },
    /// An image could not be encoded or its arguments are inconsistent.
    #[error("{}: image: {detail}", path.display())]
    Image { path: PathBuf, detail: String },
}

impl IoError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        IoError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    pub(crate) fn unexpected(
        path: &std::path::Path,
        name: &str,
        expected: impl Into<String>,
        found: impl Into<String>,
    ) -> Self {
        IoError::Unexpected {
            path: path.to_path_buf(),
            name: name.to_string(),
            expected: expected.into(),
            found: found.into(),
        }
    }
    pub(crate) fn capture(path: &std::path::Path, source: nlos_core::CoreError) -> Self {
        IoError::Capture {
            path: path.to_path_buf(),
            source,
        }
    }
}
