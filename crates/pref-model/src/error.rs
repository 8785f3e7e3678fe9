//! Errors of the `pref-model` crate.

/// What can go wrong while building, training or applying a reward model.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Input whose shape does not match the model.
    #[error("{what}: expected {expected}, found {found}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// Expected shape.
        expected: String,
        /// Shape found.
        found: String,
    },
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
    /// Training could not proceed.
    #[error("training {model}: {problem}")]
    Training {
        /// Which model.
        model: &'static str,
        /// What went wrong.
        problem: String,
    },
    /// An error from candle (tensor shapes, devices, safetensors).
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
    /// A saved model that does not match what is being loaded.
    #[error("{}: {problem}", path.display())]
    Checkpoint {
        /// The file.
        path: std::path::PathBuf,
        /// What does not match.
        problem: String,
    },
    /// An I/O error with the path involved.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// An error from the data layer.
    #[error(transparent)]
    Data(#[from] datasets::Error),
}

/// Result alias of the `pref-model` crate.
pub type Result<T> = std::result::Result<T, Error>;
