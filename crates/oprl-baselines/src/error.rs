//! Errors of the `oprl-baselines` crate.

/// What can go wrong while running a method or an experiment.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value outside its valid range.
    #[error("invalid {config} config: field `{field}` {problem}")]
    Config {
        /// Which config.
        config: &'static str,
        /// Field name.
        field: &'static str,
        /// What is wrong, with the value found.
        problem: String,
    },
    /// An environment error.
    #[error(transparent)]
    Env(#[from] envs::Error),
    /// A data error.
    #[error(transparent)]
    Data(#[from] datasets::Error),
    /// A reward-model error.
    #[error(transparent)]
    Model(#[from] pref_model::Error),
    /// A query-loop error.
    #[error(transparent)]
    Query(#[from] query_strategy::Error),
    /// An error from offline RL.
    #[error(transparent)]
    OfflineRl(#[from] offline_rl::Error),
    /// A file or directory could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: std::path::PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// Cells of a sweep failed (each named, with its error); the finished ones are kept.
    #[error("{0}; the finished cells are kept, and a re-run computes the others")]
    Cells(String),
    /// A worker thread panicked (a bug, reported rather than propagated as a panic).
    #[error("worker thread failed: {0}")]
    Worker(String),
}

/// Result alias of the `oprl-baselines` crate.
pub type Result<T> = std::result::Result<T, Error>;
