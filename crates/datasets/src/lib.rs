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
//!
//! ```
//! use datasets::{DatasetBuilder, Transition, WeightedSegment};
//!
//! // Four steps of a 1-d walk, then its 3-step windows as query items.
//! let mut b = DatasetBuilder::new(1, 1, true);
//! for t in 0..4 {
//!     let (s, s2) = ([t as f32], [t as f32 + 1.0]);
//!     b.push(Transition {
//!         observation: &s,
//!         action: &[1.0],
//!         next_observation: &s2,
//!         reward: Some(t as f32),
//!         terminal: false,
//!         timeout: t == 3,
//!     })?;
//! }
//! let dataset = b.finish("walk", serde_json::json!({"steps": 4}))?;
//! let windows = dataset.windows(3, 1);
//! assert_eq!(windows.len(), 2);
//! let item = WeightedSegment::weighted(windows[1], vec![1.0, -0.5, 0.25])?;
//! assert_eq!(dataset.true_return(&item, "doc")?, 1.0 - 1.0 + 0.75);
//! # Ok::<(), datasets::Error>(())
//! ```
#![warn(missing_docs)]

pub mod atomic;
pub mod batch;
pub mod dataset;
pub mod error;
pub mod formats;
pub mod interop;
pub mod journal;
pub mod json;
pub mod pickle;
pub mod preference;
pub mod seed;
pub mod segment;
pub mod testing;

pub use atomic::write_atomic;
pub use batch::SegmentBatch;
pub use dataset::{
    fnv1a64, DatasetBuilder, DatasetColumns, DatasetMetadata, Fnv1a, OfflineDataset, SegmentView,
    Transition,
};
pub use error::{Error, Result};
pub use formats::{
    read_d4rl_hdf5, read_minari_hdf5, read_npz, write_d4rl_hdf5, write_npz, DICT_OBSERVATION_ORDER,
    HDF5_CHUNK_ROWS,
};
pub use interop::{
    export_pt_labels, export_unirlhf_labels, import_pt_labels, import_unirlhf_labels,
    unirlhf_segment_length, ExportReport, FlatIndexing, ImportReport, UniRlhfLabels,
};
pub use journal::LabelJournal;
pub use pickle::{read_pickle, write_pickle, NdArray, PyValue};
pub use preference::{
    LabelRecord, PreferenceLabel, PreferencePair, PreferenceSet, PREFERENCE_SET_FORMAT,
    PREFERENCE_SET_VERSION,
};
pub use segment::{Segment, WeightedSegment};
