//! Errors of the labelling app.

use std::path::{Path, PathBuf};

/// What can go wrong in a labelling session.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or socket operation failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file, directory or address.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The session cannot run as asked (another session's directory, a method that cannot
    /// be labelled live, the thread stopped).
    #[error("labelling session: {0}")]
    Session(String),
    /// From the experiment layer (dataset, reward model, query loop).
    #[error(transparent)]
    Experiment(#[from] oprl_baselines::Error),
    /// From the data layer (journal, label files).
    #[error(transparent)]
    Data(#[from] datasets::Error),
}

impl Error {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Result alias of the labelling app.
pub type Result<T> = std::result::Result<T, Error>;
