//! Errors of the `query-strategy` crate.

/// What can go wrong while choosing, asking or learning from queries.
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
    /// A candidate pool that cannot serve the strategy.
    #[error("candidate pool: {0}")]
    Pool(String),
    /// An error from the data layer.
    #[error(transparent)]
    Data(#[from] datasets::Error),
    /// An error from a reward model.
    #[error(transparent)]
    Model(#[from] pref_model::Error),
    /// The person labelling could not be asked or could not answer (their terminal failed or
    /// closed); the answers given so far are kept.
    #[error("labeller: {problem}")]
    Labeller {
        /// What happened.
        problem: String,
        /// The terminal's error, where there was one.
        #[source]
        source: Option<std::io::Error>,
    },
    /// An error raised by a query-loop observer (evaluation, logging).
    #[error("query-loop observer: {0}")]
    Observer(Box<dyn std::error::Error + Send + Sync>),
}

/// Result alias of the `query-strategy` crate.
pub type Result<T> = std::result::Result<T, Error>;
