//! # datasets
//!
//! The data vocabulary every pbrl crate speaks:
//!
//! - [`OfflineDataset`]: columnar `f32` storage of observations, actions, next observations,
//!   optional rewards, terminals, timeouts and episode boundaries, with [`DatasetMetadata`]
//!   (source, recipe, content hash) and zero-copy [`SegmentView`]s.
//! - [`Segment`] and [`WeightedSegment`]: the query items `(w, τ)` of the paper.
//! - [`PreferencePair`], [`LabelRecord`] and [`PreferenceSet`]: answered queries in a
//!   versioned JSON format whose reader names the file, entry and problem on bad input.
//! - [`SegmentBatch`]: padded batches of segments, the input layout of reward models.
#![warn(missing_docs)]

pub mod batch;
pub mod dataset;
pub mod error;
pub mod formats;
pub mod interop;
pub mod journal;
pub mod pickle;
pub mod preference;
pub mod segment;
pub mod testing;

pub use batch::SegmentBatch;
pub use dataset::{
    DatasetBuilder, DatasetColumns, DatasetMetadata, OfflineDataset, SegmentView, Transition,
};
pub use error::{Error, Result};
pub use formats::{read_d4rl_hdf5, read_minari_hdf5, read_npz, write_d4rl_hdf5, write_npz};
pub use interop::{
    import_pt_labels, import_unirlhf_labels, FlatIndexing, ImportReport, UniRlhfLabels,
};
pub use journal::LabelJournal;
pub use pickle::{read_pickle, NdArray, PyValue};
pub use preference::{
    LabelRecord, PreferenceLabel, PreferencePair, PreferenceSet, PREFERENCE_SET_FORMAT,
    PREFERENCE_SET_VERSION,
};
pub use segment::{Segment, WeightedSegment};
