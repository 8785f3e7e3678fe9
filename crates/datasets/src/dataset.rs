//! Columnar offline datasets and zero-copy segment views.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::segment::{Segment, WeightedSegment};

/// Where a dataset came from and how it was made. The hash identifies its contents; label
/// sets record it so that labels are never applied to another dataset by mistake.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetMetadata {
    /// Short source name, e.g. `chain-mdp` or `metaworld/push-v3`.
    pub source: String,
    /// The generator's recipe (configuration and seed), as JSON, so the data can be remade.
    pub recipe: serde_json::Value,
    /// Content hash (`fnv1a64:` + 16 hex digits) over shapes, boundaries and every column.
    pub hash: String,
}

/// The columns of a dataset, row-major: step `t` of the observations is
/// `observations[t * obs_dim .. (t + 1) * obs_dim]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DatasetColumns {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// `[n, obs_dim]` observations.
    pub observations: Vec<f32>,
    /// `[n, act_dim]` actions.
    pub actions: Vec<f32>,
    /// `[n, obs_dim]` next observations.
    pub next_observations: Vec<f32>,
    /// `[n]` ground-truth rewards, when the source has them.
    pub rewards: Option<Vec<f32>>,
    /// `[n]` true terminal flags (the episode ended in an absorbing state).
    pub terminals: Vec<bool>,
    /// `[n]` time-limit truncations (not terminals).
    pub timeouts: Vec<bool>,
    /// Episode boundaries: `episode_offsets[e] .. episode_offsets[e + 1]` are the steps of
    /// episode `e`; starts at 0 and ends at `n`.
    pub episode_offsets: Vec<usize>,
}

/// A reward-free (or reward-carrying) offline dataset in columnar `f32` storage.
#[derive(Debug, Clone, PartialEq)]
pub struct OfflineDataset {
    columns: DatasetColumns,
    metadata: DatasetMetadata,
}

fn check_len(column: &'static str, found: usize, rows: usize, width: usize) -> Result<()> {
    if found != rows * width {
        return Err(Error::ColumnLength {
            column,
            expected: rows * width,
            shape: if width == 1 {
                format!("[{rows}]")
            } else {
                format!("[{rows}, {width}]")
            },
            found,
        });
    }
    Ok(())
}

/// Every value of a `[rows, width]` column finite; the error names the row (the
/// transition) and the column of the first that is not.
fn check_finite(column: &str, values: &[f32], width: usize) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => {
            let w = width.max(1);
            Err(Error::NonFinite {
                what: format!(
                    "dataset column `{column}`, transition {} of {}, entry {} of {w}",
                    index / w,
                    values.len() / w,
                    index % w
                ),
                index,
                value: values[index],
            })
        }
        None => Ok(()),
    }
}

/// FNV-1a, 64 bit: a stable, dependency-free content hash (identity, not security), fed
/// incrementally. The one FNV of the workspace (dataset hashes, cache keys, file ids, IQL's
/// data fingerprint).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fnv1a(u64);

/// The 64-bit FNV-1a hash of `bytes` (the hash behind [`OfflineDataset::hash`]): stable across
/// runs and platforms, for cache keys and file ids, not for security.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h = Fnv1a::new();
    h.bytes(bytes);
    h.0
}

impl Default for Fnv1a {
    fn default() -> Self {
        Self::new()
    }
}

impl Fnv1a {
    /// The hash of nothing (FNV's offset basis).
    pub fn new() -> Self {
        Fnv1a(0xcbf2_9ce4_8422_2325)
    }
    /// The hash so far.
    pub fn value(&self) -> u64 {
        self.0
    }
    /// Feeds `data`.
    pub fn bytes(&mut self, data: &[u8]) {
        for &b in data {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn usize(&mut self, v: usize) {
        self.bytes(&(v as u64).to_le_bytes());
    }
    fn floats(&mut self, v: &[f32]) {
        self.usize(v.len());
        for x in v {
            self.bytes(&x.to_le_bytes());
        }
    }
    fn bools(&mut self, v: &[bool]) {
        self.usize(v.len());
        for &x in v {
            self.bytes(&[u8::from(x)]);
        }
    }
}

fn content_hash(c: &DatasetColumns) -> String {
    let mut h = Fnv1a::new();
    h.usize(c.obs_dim);
    h.usize(c.act_dim);
    h.usize(c.episode_offsets.len());
    for &o in &c.episode_offsets {
        h.usize(o);
    }
    h.floats(&c.observations);
    h.floats(&c.actions);
    h.floats(&c.next_observations);
    match &c.rewards {
        Some(r) => {
            h.bytes(&[1]);
            h.floats(r);
        }
        None => h.bytes(&[0]),
    }
    h.bools(&c.terminals);
    h.bools(&c.timeouts);
    format!("fnv1a64:{:016x}", h.0)
}

impl OfflineDataset {
    /// Validates the columns (shapes, boundaries, finite values) and computes the hash.
    pub fn from_columns(
        columns: DatasetColumns,
        source: impl Into<String>,
        recipe: serde_json::Value,
    ) -> Result<Self> {
        let c = &columns;
        if c.obs_dim == 0 {
            return Err(Error::InvalidDataset("obs_dim must be at least 1".into()));
        }
        let n = c.terminals.len();
        check_len("observations", c.observations.len(), n, c.obs_dim)?;
        check_len("actions", c.actions.len(), n, c.act_dim)?;
        check_len("next_observations", c.next_observations.len(), n, c.obs_dim)?;
        check_len("timeouts", c.timeouts.len(), n, 1)?;
        if let Some(r) = &c.rewards {
            check_len("rewards", r.len(), n, 1)?;
            check_finite("rewards", r, 1)?;
        }
        check_finite("observations", &c.observations, c.obs_dim)?;
        check_finite("actions", &c.actions, c.act_dim)?;
        check_finite("next_observations", &c.next_observations, c.obs_dim)?;
        let offsets = &c.episode_offsets;
        if offsets.first() != Some(&0) || offsets.last() != Some(&n) {
            return Err(Error::InvalidDataset(format!(
                "episode_offsets must start at 0 and end at the number of steps ({n}), found {:?}..{:?}",
                offsets.first(),
                offsets.last()
            )));
        }
        if let Some(e) = offsets.windows(2).position(|w| w[1] <= w[0]) {
            return Err(Error::InvalidDataset(format!(
                "episode {e} is empty or episode_offsets decrease ({} then {})",
                offsets[e],
                offsets[e + 1]
            )));
        }
        let hash = content_hash(c);
        Ok(Self {
            metadata: DatasetMetadata {
                source: source.into(),
                recipe,
                hash,
            },
            columns,
        })
    }

    /// Metadata: source, recipe, content hash.
    pub fn metadata(&self) -> &DatasetMetadata {
        &self.metadata
    }

    /// Content hash, as recorded in label sets.
    pub fn hash(&self) -> &str {
        &self.metadata.hash
    }

    /// The raw columns.
    pub fn columns(&self) -> &DatasetColumns {
        &self.columns
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.columns.obs_dim
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.columns.act_dim
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.columns.terminals.len()
    }

    /// True when the dataset holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of episodes.
    pub fn num_episodes(&self) -> usize {
        self.columns.episode_offsets.len() - 1
    }

    /// Length of episode `e` (0 when `e` is out of range).
    pub fn episode_len(&self, e: usize) -> usize {
        let o = &self.columns.episode_offsets;
        if e + 1 < o.len() {
            o[e + 1] - o[e]
        } else {
            0
        }
    }

    /// Whether ground-truth rewards are present.
    pub fn has_rewards(&self) -> bool {
        self.columns.rewards.is_some()
    }

    /// Checks that `segment` lies inside its episode.
    pub fn check_segment(&self, segment: &Segment) -> Result<()> {
        let n_ep = self.num_episodes();
        let fail = |problem: String| Error::SegmentOutOfRange {
            segment: segment.to_string(),
            problem,
        };
        if segment.episode >= n_ep {
            return Err(fail(format!(
                "episode index {} out of range (dataset has {n_ep} episodes)",
                segment.episode
            )));
        }
        if segment.length == 0 {
            return Err(fail("length must be at least 1".into()));
        }
        let len = self.episode_len(segment.episode);
        if segment.start + segment.length > len {
            return Err(fail(format!(
                "ends after the episode's last step (episode length {len})"
            )));
        }
        Ok(())
    }

    /// A zero-copy view of `segment`.
    pub fn segment(&self, segment: &Segment) -> Result<SegmentView<'_>> {
        self.check_segment(segment)?;
        let begin = self.columns.episode_offsets[segment.episode] + segment.start;
        Ok(SegmentView {
            dataset: self,
            segment: *segment,
            begin,
        })
    }

    /// Every window of `length` steps starting at multiples of `stride` in every episode
    /// long enough to hold one.
    pub fn windows(&self, length: usize, stride: usize) -> Vec<Segment> {
        let stride = stride.max(1);
        let mut out = Vec::new();
        if length == 0 {
            return out;
        }
        for e in 0..self.num_episodes() {
            let len = self.episode_len(e);
            let mut start = 0;
            while start + length <= len {
                out.push(Segment::new(e, start, length));
                start += stride;
            }
        }
        out
    }

    /// The ground-truth weighted return `Σ_h w_h r_h` of an item; fails when the dataset has
    /// no rewards or the item does not fit.
    pub fn true_return(&self, item: &WeightedSegment, needed_by: &str) -> Result<f64> {
        item.check()?;
        let view = self.segment(&item.segment)?;
        let rewards = view.rewards().ok_or_else(|| Error::MissingRewards {
            source_name: self.metadata.source.clone(),
            needed_by: needed_by.to_string(),
        })?;
        Ok(item.weighted_sum(rewards))
    }
}

/// A borrowed view of one segment: slices into the dataset's columns, no copies.
#[derive(Debug, Clone, Copy)]
pub struct SegmentView<'a> {
    dataset: &'a OfflineDataset,
    segment: Segment,
    begin: usize,
}

impl<'a> SegmentView<'a> {
    fn rows(&self, data: &'a [f32], width: usize) -> &'a [f32] {
        &data[self.begin * width..(self.begin + self.segment.length) * width]
    }

    /// The segment viewed.
    pub fn segment(&self) -> Segment {
        self.segment
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.segment.length
    }

    /// Always false: segments hold at least one step.
    pub fn is_empty(&self) -> bool {
        self.segment.length == 0
    }

    /// Global index of the first step in the dataset's columns.
    pub fn first_index(&self) -> usize {
        self.begin
    }

    /// `[length, obs_dim]` observations.
    pub fn observations(&self) -> &'a [f32] {
        let c = &self.dataset.columns;
        self.rows(&c.observations, c.obs_dim)
    }

    /// `[length, act_dim]` actions.
    pub fn actions(&self) -> &'a [f32] {
        let c = &self.dataset.columns;
        self.rows(&c.actions, c.act_dim)
    }

    /// `[length, obs_dim]` next observations.
    pub fn next_observations(&self) -> &'a [f32] {
        let c = &self.dataset.columns;
        self.rows(&c.next_observations, c.obs_dim)
    }

    /// `[length]` ground-truth rewards, when the dataset has them.
    pub fn rewards(&self) -> Option<&'a [f32]> {
        self.dataset
            .columns
            .rewards
            .as_deref()
            .map(|r| self.rows(r, 1))
    }

    /// Observation of step `h` of the segment.
    pub fn observation(&self, h: usize) -> &'a [f32] {
        let d = self.dataset.columns.obs_dim;
        &self.observations()[h * d..(h + 1) * d]
    }

    /// Action of step `h` of the segment.
    pub fn action(&self, h: usize) -> &'a [f32] {
        let d = self.dataset.columns.act_dim;
        &self.actions()[h * d..(h + 1) * d]
    }

    /// `[length]` terminal flags.
    pub fn terminals(&self) -> &'a [bool] {
        &self.dataset.columns.terminals[self.begin..self.begin + self.segment.length]
    }

    /// `[length]` timeout flags.
    pub fn timeouts(&self) -> &'a [bool] {
        &self.dataset.columns.timeouts[self.begin..self.begin + self.segment.length]
    }
}

/// Builds a dataset step by step, episode by episode.
#[derive(Debug, Clone)]
pub struct DatasetBuilder {
    columns: DatasetColumns,
    rewards: Vec<f32>,
    with_rewards: bool,
}

/// One transition handed to [`DatasetBuilder::push`].
#[derive(Debug, Clone, Copy)]
pub struct Transition<'a> {
    /// Observation.
    pub observation: &'a [f32],
    /// Action.
    pub action: &'a [f32],
    /// Next observation.
    pub next_observation: &'a [f32],
    /// Ground-truth reward, when known.
    pub reward: Option<f32>,
    /// The episode ended in an absorbing state.
    pub terminal: bool,
    /// The episode was cut by a time limit.
    pub timeout: bool,
}

impl DatasetBuilder {
    /// An empty builder; `with_rewards` says whether every transition carries a reward.
    pub fn new(obs_dim: usize, act_dim: usize, with_rewards: bool) -> Self {
        Self {
            columns: DatasetColumns {
                obs_dim,
                act_dim,
                episode_offsets: vec![0],
                ..DatasetColumns::default()
            },
            rewards: Vec::new(),
            with_rewards,
        }
    }

    /// Appends a transition to the current episode.
    pub fn push(&mut self, t: Transition<'_>) -> Result<()> {
        let c = &mut self.columns;
        let row = c.terminals.len();
        for (column, found, width) in [
            ("observation", t.observation.len(), c.obs_dim),
            ("action", t.action.len(), c.act_dim),
            ("next_observation", t.next_observation.len(), c.obs_dim),
        ] {
            if found != width {
                return Err(Error::InvalidDataset(format!(
                    "step {row}: {column} has {found} values, expected {width}"
                )));
            }
        }
        match (t.reward, self.with_rewards) {
            (Some(r), true) => self.rewards.push(r),
            (None, false) => {}
            (Some(_), false) => {
                return Err(Error::InvalidDataset(format!(
                    "step {row}: a reward was given to a reward-free builder"
                )))
            }
            (None, true) => {
                return Err(Error::InvalidDataset(format!("step {row}: reward missing")))
            }
        }
        c.observations.extend_from_slice(t.observation);
        c.actions.extend_from_slice(t.action);
        c.next_observations.extend_from_slice(t.next_observation);
        c.terminals.push(t.terminal);
        c.timeouts.push(t.timeout);
        Ok(())
    }

    /// Closes the current episode (no-op when it is empty).
    pub fn end_episode(&mut self) {
        let n = self.columns.terminals.len();
        if self.columns.episode_offsets.last() != Some(&n) {
            self.columns.episode_offsets.push(n);
        }
    }

    /// Closes the last episode and validates the dataset.
    pub fn finish(
        mut self,
        source: impl Into<String>,
        recipe: serde_json::Value,
    ) -> Result<OfflineDataset> {
        self.end_episode();
        if self.with_rewards {
            self.columns.rewards = Some(self.rewards);
        }
        OfflineDataset::from_columns(self.columns, source, recipe)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::testing::tiny;

    #[test]
    fn views_slice_the_right_rows_without_copying() {
        let ds = tiny();
        assert_eq!(ds.num_episodes(), 2);
        assert_eq!(ds.episode_len(1), 4);
        let v = ds.segment(&Segment::new(1, 1, 2)).unwrap();
        assert_eq!(v.observations(), &[11.0, -11.0, 12.0, -12.0]);
        assert_eq!(v.rewards().unwrap(), &[11.0, 12.0]);
        assert_eq!(v.action(1), &[1.2]);
        let base = ds.columns().observations.as_ptr();
        // The view points into the dataset's own buffer.
        assert_eq!(v.observations().as_ptr(), base.wrapping_add(2 * (3 + 1)));
    }

    #[test]
    fn out_of_range_segments_are_rejected_with_the_reason() {
        let ds = tiny();
        let e = ds.segment(&Segment::new(2, 0, 1)).unwrap_err().to_string();
        assert!(e.contains("episode index 2 out of range"), "{e}");
        let e = ds.segment(&Segment::new(0, 2, 2)).unwrap_err().to_string();
        assert!(e.contains("episode length 3"), "{e}");
    }

    #[test]
    fn weighted_true_return_and_hash() {
        let ds = tiny();
        let item = WeightedSegment::weighted(Segment::new(0, 0, 3), vec![1.0, -1.0, 0.5]).unwrap();
        assert_eq!(ds.true_return(&item, "test").unwrap(), 0.0 - 1.0 + 1.0);
        assert!(ds.hash().starts_with("fnv1a64:"));
        assert_eq!(ds.hash(), tiny().hash());
        assert_eq!(ds.windows(3, 1).len(), 1 + 2);
    }

    #[test]
    fn bad_columns_name_the_column_and_shape() {
        let c = DatasetColumns {
            obs_dim: 2,
            act_dim: 1,
            observations: vec![0.0; 5],
            actions: vec![0.0; 3],
            next_observations: vec![0.0; 6],
            rewards: None,
            terminals: vec![false; 3],
            timeouts: vec![false; 3],
            episode_offsets: vec![0, 3],
        };
        let e = OfflineDataset::from_columns(c, "x", serde_json::Value::Null)
            .unwrap_err()
            .to_string();
        assert!(e.contains("`observations`") && e.contains("[3, 2]"), "{e}");
    }
}
