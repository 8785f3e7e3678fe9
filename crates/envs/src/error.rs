//! Errors of the `envs` crate.

/// What can go wrong while building or using an environment.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value outside its valid range.
    #[error("invalid {config} config: field `{field}` {problem}")]
    Config {
        /// Which config, e.g. `chain`.
        config: &'static str,
        /// Field name.
        field: &'static str,
        /// What is wrong, with the value found.
        problem: String,
    },
    /// A table whose length does not match the environment's shape.
    #[error("{what}: expected {expected} values ({shape}), found {found}")]
    Shape {
        /// Which table.
        what: &'static str,
        /// Expected count.
        expected: usize,
        /// Shape description.
        shape: String,
        /// Count found.
        found: usize,
    },
    /// The simulator process failed (died, hung, or reported an error).
    #[error("simulator: {message}")]
    Simulator {
        /// What happened.
        message: String,
        /// Whether restarting and retrying the episode may succeed (a crash or hang, not a
        /// bad request).
        retryable: bool,
    },
    /// An error from the data layer.
    #[error(transparent)]
    Data(#[from] datasets::Error),
}

/// Result alias of the `envs` crate.
pub type Result<T> = std::result::Result<T, Error>;
