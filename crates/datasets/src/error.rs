//! Errors of the `datasets` crate.

use std::path::PathBuf;

/// Everything that can go wrong while building, reading or validating pbrl data.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file in a foreign format (pickle, npz, HDF5) that cannot be read as expected.
    #[error("{}: {problem}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What was expected and what was found.
        problem: String,
    },
    /// A column does not have the length its declared shape requires.
    #[error("dataset column `{column}`: expected {expected} values ({shape}), found {found}")]
    ColumnLength {
        /// Column name, e.g. `observations`.
        column: &'static str,
        /// Number of values the shape requires.
        expected: usize,
        /// Human-readable shape, e.g. `[120, 39]`.
        shape: String,
        /// Number of values supplied.
        found: usize,
    },
    /// A dataset-level inconsistency that is not a plain column length.
    #[error("invalid dataset: {0}")]
    InvalidDataset(String),
    /// A segment that does not fit in the dataset.
    #[error("segment {segment}: {problem}")]
    SegmentOutOfRange {
        /// The offending segment, rendered as `episode/start+length`.
        segment: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A weighted segment whose weight vector has the wrong length.
    #[error(
        "weighted segment {segment}: expected {expected} weights (one per step), found {found}"
    )]
    WeightLength {
        /// The offending segment.
        segment: String,
        /// Segment length.
        expected: usize,
        /// Weights supplied.
        found: usize,
    },
    /// A non-finite value where finite numbers are required.
    #[error("{what}: value {value} at index {index} is not finite")]
    NonFinite {
        /// Which quantity.
        what: String,
        /// Position of the value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The dataset carries no reward column but one was needed.
    #[error(
        "dataset `{source_name}` has no reward column; {needed_by} needs ground-truth rewards"
    )]
    MissingRewards {
        /// The dataset's source name.
        source_name: String,
        /// Who needed them.
        needed_by: String,
    },
    /// A preference-set file could not be parsed.
    #[error("{}: cannot parse preference set: {message}", path.display())]
    Parse {
        /// File read.
        path: PathBuf,
        /// Parser message (line and column included).
        message: String,
    },
    /// A preference-set file declares a version this build cannot read.
    #[error("{}: unsupported preference-set version {found} (this build reads version {expected})", path.display())]
    Version {
        /// File read.
        path: PathBuf,
        /// Supported version.
        expected: u32,
        /// Version found.
        found: u32,
    },
    /// One entry of a preference set is invalid.
    #[error("{source_name}: label entry {entry}: {problem}")]
    InvalidEntry {
        /// File path, or `<memory>` for an in-memory set.
        source_name: String,
        /// Zero-based entry index.
        entry: usize,
        /// What is wrong.
        problem: String,
    },
    /// An I/O error with the path involved.
    #[error("{}: {source}", path.display())]
    Io {
        /// File involved.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
}

/// Result alias of the `datasets` crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
