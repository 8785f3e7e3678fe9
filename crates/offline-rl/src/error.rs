//! Errors of the `offline-rl` crate.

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
    /// An error from the data layer.
    #[error(transparent)]
    Data(#[from] datasets::Error),
}

/// Result alias of the `offline-rl` crate.
pub type Result<T> = std::result::Result<T, Error>;
