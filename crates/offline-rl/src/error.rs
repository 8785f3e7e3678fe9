//! Errors of the `offline-rl` crate.

use std::path::PathBuf;

/// What can go wrong in offline RL.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Rewards whose count does not match the dataset.
    #[error("relabelling `{source_name}`: expected {expected} rewards (one per transition), found {found}")]
    RewardCount {
        /// Dataset source.
        source_name: String,
        /// Transitions in the dataset.
        expected: usize,
        /// Rewards supplied.
        found: usize,
    },
    /// Rewards that cannot be normalised (non-finite values, empty dataset).
    #[error("reward normalisation {scheme}: {problem}")]
    Normalization {
        /// The scheme.
        scheme: &'static str,
        /// What went wrong.
        problem: String,
    },
    /// A configuration value outside its valid range.
    #[error("invalid {config} config: field `{field}` {problem}")]
    Config {
        /// Which config, e.g. `iql`.
        config: &'static str,
        /// Field name.
        field: &'static str,
        /// What is wrong, with the value found.
        problem: String,
    },
    /// Training data that an algorithm cannot use.
    #[error("training data: {0}")]
    Training(String),
    /// A checkpoint that cannot be written, read or resumed.
    #[error("checkpoint {}: {problem}", path.display())]
    Checkpoint {
        /// The file or directory.
        path: PathBuf,
        /// What went wrong.
        problem: String,
    },
    /// An I/O error on a named file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// An error from candle (tensor files).
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// An error from the environments layer (policy shapes).
    #[error(transparent)]
    Env(#[from] envs::Error),
    /// An error from the data layer.
    #[error(transparent)]
    Data(#[from] datasets::Error),
}

/// Result alias of the `offline-rl` crate.
pub type Result<T> = std::result::Result<T, Error>;
