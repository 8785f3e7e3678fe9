//! Importing preference labels written by the two most used offline PbRL codebases — the
//! Preference Transformer (`indices*`, `label_human` pickles) and Uni-RLHF
//! (`indices_1_*`, `indices_2_*`, `human_label_*` / `fake_label_*` pickles) — into a
//! [`PreferenceSet`] over an [`OfflineDataset`].
//!
//! Both tools store segment *start indices into a flattened dataset*: D4RL's
//! `qlearning_dataset` order, which drops every timeout step (and the dataset's last step).
//! A segment of `L` steps starting at flat index `q` maps onto our `(episode, step, L)` when
//! its `L` flat steps are consecutive steps of one episode; segments that cross an episode
//! boundary in the flat array (the tools slice the flat array blindly) cannot be represented
//! and are reported, never silently altered.

use std::path::{Path, PathBuf};

use crate::dataset::OfflineDataset;
use crate::error::{Error, Result};
use crate::pickle::{kind_name, read_pickle, PyValue};
use crate::preference::{LabelRecord, PreferenceLabel, PreferenceSet};
use crate::segment::{Segment, WeightedSegment};

/// How the foreign tool's flat indices count transitions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FlatIndexing {
    /// `d4rl.qlearning_dataset`: every transition except timeout steps and the last one.
    #[default]
    QlearningDataset,
    /// Every transition, in dataset order.
    Raw,
}

/// What an import did.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ImportReport {
    /// Queries in the files.
    pub queries: usize,
    /// Labels imported.
    pub imported: usize,
    /// Of them, ties.
    pub ties: usize,
    /// Queries not imported: (query index, why).
    pub skipped: Vec<(usize, String)>,
}

/// Which Uni-RLHF label set to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UniRlhfLabels {
    /// `human_label_*`: crowd-sourced labels.
    Human,
    /// `fake_label_*`: the scripted teacher's labels.
    Scripted,
}

fn fail(path: &Path, problem: String) -> Error {
    Error::Format {
        path: path.to_path_buf(),
        problem,
    }
}

/// An integer vector from a numpy array or a list of ints.
fn int_vector(path: &Path, v: &PyValue, what: &str) -> Result<Vec<i64>> {
    match v {
        PyValue::Array(a) if a.shape.len() == 1 => {
            a.to_i64().map_err(|e| fail(path, format!("{what}: {e}")))
        }
        PyValue::Array(a) => Err(fail(
            path,
            format!("{what}: expected shape (N,), found {:?}", a.shape),
        )),
        PyValue::List(items) => items
            .iter()
            .enumerate()
            .map(|(i, x)| match x {
                PyValue::Int(n) => Ok(*n),
                other => Err(fail(
                    path,
                    format!(
                        "{what}: entry {i} is a {}, expected an int",
                        kind_name(other)
                    ),
                )),
            })
            .collect(),
        other => Err(fail(
            path,
            format!(
                "{what}: expected a numpy array or a list of ints, found a {}",
                kind_name(other)
            ),
        )),
    }
}

fn find_file(dir: &Path, pred: impl Fn(&str) -> bool, what: &str) -> Result<PathBuf> {
    let entries = std::fs::read_dir(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut hits: Vec<PathBuf> = entries
        .flatten()
        .filter(|e| pred(&e.file_name().to_string_lossy()))
        .map(|e| e.path())
        .collect();
    hits.sort();
    match hits.len() {
        1 => Ok(hits.remove(0)),
        0 => Err(fail(dir, format!("no {what} file"))),
        n => Err(fail(
            dir,
            format!("{n} {what} files; expected one ({:?})", hits),
        )),
    }
}

/// The raw transition index of every flat index.
/// The dataset row of every flat index. `QlearningDataset` means the order of
/// `d4rl.qlearning_dataset` on the *file*: when the dataset was read from a file without
/// `next_observations`, the reader already dropped what that function drops (each timeout
/// step and the last one, marking the previous step a timeout) and the rows are its order;
/// otherwise its drop is applied here. Which case holds is read from the dataset's recipe,
/// never guessed by the caller.
fn flat_to_raw(dataset: &OfflineDataset, indexing: FlatIndexing) -> Vec<usize> {
    let n = dataset.len();
    let already =
        dataset.metadata().recipe[crate::formats::QLEARNING_ORDER].as_bool() == Some(true);
    match indexing {
        FlatIndexing::Raw => (0..n).collect(),
        FlatIndexing::QlearningDataset if already => (0..n).collect(),
        FlatIndexing::QlearningDataset => {
            let timeouts = &dataset.columns().timeouts;
            (0..n.saturating_sub(1)).filter(|&i| !timeouts[i]).collect()
        }
    }
}

struct Mapper<'a> {
    dataset: &'a OfflineDataset,
    flat: Vec<usize>,
    episode_of: Vec<usize>,
    length: usize,
}

impl<'a> Mapper<'a> {
    fn new(dataset: &'a OfflineDataset, length: usize, indexing: FlatIndexing) -> Self {
        let offsets = &dataset.columns().episode_offsets;
        let mut episode_of = vec![0; dataset.len()];
        for (e, w) in offsets.windows(2).enumerate() {
            episode_of[w[0]..w[1]].fill(e);
        }
        Self {
            flat: flat_to_raw(dataset, indexing),
            episode_of,
            dataset,
            length,
        }
    }

    /// The segment of flat start `q`: Ok(None) when it crosses an episode boundary.
    fn segment(
        &self,
        path: &Path,
        query: usize,
        q: i64,
    ) -> Result<std::result::Result<Segment, String>> {
        let l = self.length;
        if q < 0 || q as usize + l > self.flat.len() {
            return Err(fail(
                path,
                format!(
                    "query {query}: start index {q} with segment length {l} is out of range for a dataset of {} flat transitions",
                    self.flat.len()
                ),
            ));
        }
        let (a, b) = (self.flat[q as usize], self.flat[q as usize + l - 1]);
        let e = self.episode_of[a];
        if b - a != l - 1 || self.episode_of[b] != e {
            return Ok(Err(format!(
                "segment at flat index {q} crosses an episode boundary"
            )));
        }
        let start = a - self.dataset.columns().episode_offsets[e];
        Ok(Ok(Segment::new(e, start, l)))
    }
}

// The three columns and their files, the mapping settings and the provenance.
#[allow(clippy::too_many_arguments)]
fn assemble(
    dataset: &OfflineDataset,
    files: [&Path; 3],
    first: &[i64],
    second: &[i64],
    labels: &[PreferenceLabel],
    segment_length: usize,
    indexing: FlatIndexing,
    teacher: &str,
) -> Result<(PreferenceSet, ImportReport)> {
    if first.len() != second.len() || first.len() != labels.len() {
        return Err(fail(
            files[2],
            format!(
                "length mismatch: {} first indices ({}), {} second indices ({}), {} labels",
                first.len(),
                files[0].display(),
                second.len(),
                files[1].display(),
                labels.len()
            ),
        ));
    }
    if segment_length == 0 {
        return Err(fail(files[2], "segment length must be at least 1".into()));
    }
    let map = Mapper::new(dataset, segment_length, indexing);
    let mut set = PreferenceSet::new();
    let mut report = ImportReport {
        queries: labels.len(),
        ..ImportReport::default()
    };
    for (i, ((&a, &b), &label)) in first.iter().zip(second).zip(labels).enumerate() {
        let sa = map.segment(files[0], i, a)?;
        let sb = map.segment(files[1], i, b)?;
        let (sa, sb) = match (sa, sb) {
            (Ok(x), Ok(y)) => (x, y),
            (Err(why), _) | (_, Err(why)) => {
                report.skipped.push((i, why));
                continue;
            }
        };
        set.push(LabelRecord {
            first: WeightedSegment::from(sa),
            second: WeightedSegment::from(sb),
            label,
            dataset_hash: dataset.hash().to_string(),
            segment_length,
            teacher: teacher.to_string(),
            strategy: "imported".into(),
            round: i,
            seed: 0,
        })?;
        report.imported += 1;
        report.ties += usize::from(label == PreferenceLabel::Tie);
    }
    Ok((set, report))
}

fn label_of(path: &Path, i: usize, v: i64) -> Result<PreferenceLabel> {
    match v {
        0 => Ok(PreferenceLabel::First),
        1 => Ok(PreferenceLabel::Second),
        -1 => Ok(PreferenceLabel::Tie),
        _ => Err(fail(
            path,
            format!("label {i} is {v}; expected 0 (first), 1 (second) or -1 (tie)"),
        )),
    }
}

/// Imports a Preference Transformer label directory (`indices_num*`, `indices_2_num*`,
/// `label_human`; PT's AntMaze labels use segments of 100 steps).
pub fn import_pt_labels(
    dir: impl AsRef<Path>,
    dataset: &OfflineDataset,
    segment_length: usize,
    indexing: FlatIndexing,
) -> Result<(PreferenceSet, ImportReport)> {
    let dir = dir.as_ref();
    let f1 = find_file(
        dir,
        |n| n.starts_with("indices") && !n.starts_with("indices_2"),
        "first-indices (indices_num*)",
    )?;
    let f2 = find_file(
        dir,
        |n| n.starts_with("indices_2"),
        "second-indices (indices_2_num*)",
    )?;
    let fl = find_file(dir, |n| n.starts_with("label_human"), "label (label_human)")?;
    let first = int_vector(&f1, &read_pickle(&f1)?, "first indices")?;
    let second = int_vector(&f2, &read_pickle(&f2)?, "second indices")?;
    let raw = int_vector(&fl, &read_pickle(&fl)?, "labels")?;
    let labels = raw
        .iter()
        .enumerate()
        .map(|(i, &v)| label_of(&fl, i, v))
        .collect::<Result<Vec<_>>>()?;
    assemble(
        dataset,
        [&f1, &f2, &fl],
        &first,
        &second,
        &labels,
        segment_length,
        indexing,
        "imported:pt-human",
    )
}

/// Imports a Uni-RLHF label directory: the `human_label_*` or `fake_label_*` file and the
/// `indices_1_*` / `indices_2_*` files with the same suffix.
pub fn import_unirlhf_labels(
    dir: impl AsRef<Path>,
    dataset: &OfflineDataset,
    segment_length: usize,
    which: UniRlhfLabels,
    indexing: FlatIndexing,
) -> Result<(PreferenceSet, ImportReport)> {
    let dir = dir.as_ref();
    let prefix = match which {
        UniRlhfLabels::Human => "human_label_",
        UniRlhfLabels::Scripted => "fake_label_",
    };
    let fl = find_file(dir, |n| n.starts_with(prefix), prefix)?;
    let name = fl
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let suffix = &name[prefix.len()..];
    // Uni-RLHF names its files `…_num_<queries>_len_<segment length>_…`: a length that
    // contradicts the name would cut every segment at the wrong end.
    if let Some(named) = named_segment_length(suffix) {
        if named != segment_length {
            return Err(fail(
                &fl,
                format!(
                    "the file name says segments of {named} steps (`len_{named}`), but segment \
                     length {segment_length} was given"
                ),
            ));
        }
    }
    let f1 = find_file(
        dir,
        |n| n == format!("indices_1_{suffix}"),
        &format!("indices_1_{suffix}"),
    )?;
    let f2 = find_file(
        dir,
        |n| n == format!("indices_2_{suffix}"),
        &format!("indices_2_{suffix}"),
    )?;
    let first = int_vector(&f1, &read_pickle(&f1)?, "first indices")?;
    let second = int_vector(&f2, &read_pickle(&f2)?, "second indices")?;
    let labels = match read_pickle(&fl)? {
        PyValue::Array(a) if a.shape.len() == 2 && a.shape[1] == 2 => {
            let v = a.to_f64().map_err(|e| fail(&fl, e))?;
            v.chunks_exact(2)
                .enumerate()
                .map(|(i, p)| {
                    if !(p[0].is_finite() && p[1].is_finite()) {
                        return Err(fail(&fl, format!("label {i} is {p:?}: not finite")));
                    }
                    Ok(if p[0] > p[1] {
                        PreferenceLabel::First
                    } else if p[1] > p[0] {
                        PreferenceLabel::Second
                    } else {
                        PreferenceLabel::Tie
                    })
                })
                .collect::<Result<Vec<_>>>()?
        }
        other => {
            let raw = int_vector(&fl, &other, "labels")?;
            raw.iter()
                .enumerate()
                .map(|(i, &v)| label_of(&fl, i, v))
                .collect::<Result<Vec<_>>>()?
        }
    };
    let teacher = match which {
        UniRlhfLabels::Human => "imported:uni-rlhf-human",
        UniRlhfLabels::Scripted => "imported:uni-rlhf-scripted",
    };
    assemble(
        dataset,
        [&f1, &f2, &fl],
        &first,
        &second,
        &labels,
        segment_length,
        indexing,
        teacher,
    )
}

/// The segment length a Uni-RLHF label directory names (`…_len_<n>…` in its `human_label_*`
/// or `fake_label_*` file name), `None` when the name carries none.
pub fn unirlhf_segment_length(
    dir: impl AsRef<Path>,
    which: UniRlhfLabels,
) -> Result<Option<usize>> {
    let prefix = match which {
        UniRlhfLabels::Human => "human_label_",
        UniRlhfLabels::Scripted => "fake_label_",
    };
    let fl = find_file(dir.as_ref(), |n| n.starts_with(prefix), prefix)?;
    let name = fl
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(named_segment_length(&name[prefix.len()..]))
}

/// The `len_<n>` field of a Uni-RLHF file name, when it has one.
fn named_segment_length(name: &str) -> Option<usize> {
    let rest = &name[name.find("len_")? + 4..];
    let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
    digits.parse().ok()
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ExportReport {
    /// Files written.
    pub files: Vec<PathBuf>,
    /// Labels written.
    pub exported: usize,
    /// Labels not written: (record index, why). The tools' formats hold unweighted segments
    /// of one length that do not cross their flat indexing's gaps; anything else is listed
    /// here, never altered.
    pub skipped: Vec<(usize, String)>,
}

/// The columns the foreign formats store.
struct FlatColumns {
    first: Vec<i64>,
    second: Vec<i64>,
    answer: Vec<i64>,
    length: usize,
}

/// The flat start indices and the labels (0 first, 1 second, −1 tie) of every record the
/// foreign formats can hold.
fn flat_columns(
    labels: &PreferenceSet,
    dataset: &OfflineDataset,
    indexing: FlatIndexing,
) -> Result<(FlatColumns, ExportReport)> {
    labels.validate_for(dataset)?;
    let mut raw_to_flat = vec![None; dataset.len()];
    for (q, &raw) in flat_to_raw(dataset, indexing).iter().enumerate() {
        raw_to_flat[raw] = Some(q as i64);
    }
    let length = labels.records().first().map_or(0, |r| r.segment_length);
    let offsets = &dataset.columns().episode_offsets;
    let start = |item: &WeightedSegment| -> std::result::Result<i64, String> {
        if item.weights.is_some() {
            return Err(
                "a weighted item (random weights) has no representation in these formats".into(),
            );
        }
        let s = item.segment;
        let a = offsets[s.episode] + s.start;
        match (raw_to_flat[a], raw_to_flat[a + s.length - 1]) {
            (Some(q), Some(last)) if last - q == s.length as i64 - 1 => Ok(q),
            _ => Err(format!(
                "segment {s:?} includes a step the flat indexing drops (a timeout or the last step)"
            )),
        }
    };
    let (mut first, mut second, mut answer) = (Vec::new(), Vec::new(), Vec::new());
    let mut report = ExportReport::default();
    for (i, r) in labels.records().iter().enumerate() {
        if r.segment_length != length {
            report.skipped.push((
                i,
                format!(
                    "segment length {} differs from the first label's {length}",
                    r.segment_length
                ),
            ));
            continue;
        }
        match (start(&r.first), start(&r.second)) {
            (Ok(a), Ok(b)) => {
                first.push(a);
                second.push(b);
                answer.push(match r.label {
                    PreferenceLabel::First => 0,
                    PreferenceLabel::Second => 1,
                    PreferenceLabel::Tie => -1,
                });
            }
            (Err(why), _) | (_, Err(why)) => report.skipped.push((i, why)),
        }
    }
    report.exported = answer.len();
    Ok((
        FlatColumns {
            first,
            second,
            answer,
            length,
        },
        report,
    ))
}

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })
}

fn write_array(path: PathBuf, values: &[i64], wide: bool, report: &mut ExportReport) -> Result<()> {
    let array = crate::pickle::NdArray::from_i64(values, wide).map_err(|e| fail(&path, e))?;
    crate::pickle::write_pickle(&PyValue::Array(array), &path)?;
    report.files.push(path);
    Ok(())
}

/// Exports labels as a Preference Transformer label directory: `indices_num<N>` and
/// `indices_2_num<N>` (numpy int32 start indices into the flat dataset) and `label_human`
/// (a list of ints: 0 first, 1 second, −1 tie), the files [`import_pt_labels`] reads.
pub fn export_pt_labels(
    labels: &PreferenceSet,
    dataset: &OfflineDataset,
    dir: impl AsRef<Path>,
    indexing: FlatIndexing,
) -> Result<ExportReport> {
    let dir = dir.as_ref();
    create_dir(dir)?;
    let (
        FlatColumns {
            first,
            second,
            answer,
            ..
        },
        mut report,
    ) = flat_columns(labels, dataset, indexing)?;
    let n = answer.len();
    write_array(
        dir.join(format!("indices_num{n}")),
        &first,
        false,
        &mut report,
    )?;
    write_array(
        dir.join(format!("indices_2_num{n}")),
        &second,
        false,
        &mut report,
    )?;
    let list = PyValue::List(answer.iter().map(|&v| PyValue::Int(v)).collect());
    let path = dir.join("label_human");
    crate::pickle::write_pickle(&list, &path)?;
    report.files.push(path);
    Ok(report)
}

/// Exports labels as a Uni-RLHF label set: `indices_1_<suffix>.pkl`, `indices_2_<suffix>.pkl`
/// and `human_label_<suffix>.pkl` (numpy int64; 0 first, 1 second, −1 tie), with
/// `suffix = domain_<domain>_env_<env>_num_<N>_len_<L>_<id>`, the files
/// [`import_unirlhf_labels`] reads. `id` is derived from the labels and the dataset, so the
/// same export gives the same names.
pub fn export_unirlhf_labels(
    labels: &PreferenceSet,
    dataset: &OfflineDataset,
    dir: impl AsRef<Path>,
    domain: &str,
    env: &str,
    indexing: FlatIndexing,
) -> Result<ExportReport> {
    let dir = dir.as_ref();
    create_dir(dir)?;
    let (
        FlatColumns {
            first,
            second,
            answer,
            length,
        },
        mut report,
    ) = flat_columns(labels, dataset, indexing)?;
    let id = format!(
        "{:016x}{:016x}",
        crate::dataset::fnv1a64(labels.to_json().as_bytes()),
        crate::dataset::fnv1a64(dataset.hash().as_bytes())
    );
    let suffix = format!(
        "domain_{domain}_env_{env}_num_{}_len_{length}_{id}.pkl",
        answer.len()
    );
    write_array(
        dir.join(format!("indices_1_{suffix}")),
        &first,
        true,
        &mut report,
    )?;
    write_array(
        dir.join(format!("indices_2_{suffix}")),
        &second,
        true,
        &mut report,
    )?;
    write_array(
        dir.join(format!("human_label_{suffix}")),
        &answer,
        true,
        &mut report,
    )?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `d4rl.qlearning_dataset`'s transitions of a file with `timeouts`: every row but the
    /// last, skipping timeout rows (its `for i in range(N - 1)` loop).
    fn qlearning_rows(timeouts: &[bool]) -> Vec<usize> {
        (0..timeouts.len() - 1).filter(|&i| !timeouts[i]).collect()
    }

    /// A 5-episode D4RL-layout file whose observation is the file row, episodes of 200, 101,
    /// 200, 400 and 99 steps ending in timeouts (the AntMaze layout), with or without
    /// `next_observations`.
    fn file(with_next: bool, dir: &Path) -> (std::path::PathBuf, Vec<bool>) {
        let lens = [200usize, 101, 200, 400, 99];
        let n: usize = lens.iter().sum();
        let mut timeouts = vec![false; n];
        let mut end = 0;
        for l in lens {
            end += l;
            timeouts[end - 1] = true;
        }
        let obs: Vec<f32> = (0..n).map(|i| i as f32).collect();
        let mut fb = hdf5_pure::FileBuilder::new();
        fb.create_dataset("observations")
            .with_f32_data(&obs)
            .with_shape(&[n as u64, 1]);
        if with_next {
            let next: Vec<f32> = (0..n).map(|i| i as f32 + 1.0).collect();
            fb.create_dataset("next_observations")
                .with_f32_data(&next)
                .with_shape(&[n as u64, 1]);
        }
        fb.create_dataset("actions")
            .with_f32_data(&vec![0.0; n])
            .with_shape(&[n as u64, 1]);
        fb.create_dataset("rewards").with_f32_data(&vec![0.0; n]);
        fb.create_dataset("terminals").with_u8_data(&vec![0; n]);
        fb.create_dataset("timeouts")
            .with_u8_data(&timeouts.iter().map(|&t| u8::from(t)).collect::<Vec<_>>());
        let p = dir.join(format!("f{with_next}.hdf5"));
        std::fs::write(&p, fb.finish().unwrap()).unwrap();
        (p, timeouts)
    }

    #[test]
    fn qlearning_indices_address_the_same_file_rows_in_both_layouts() {
        let dir = tempfile::tempdir().unwrap();
        for with_next in [false, true] {
            let (p, timeouts) = file(with_next, dir.path());
            let ds = crate::read_d4rl_hdf5(&p).unwrap();
            let flat = flat_to_raw(&ds, FlatIndexing::QlearningDataset);
            let want = qlearning_rows(&timeouts);
            assert_eq!(flat.len(), want.len(), "with_next={with_next}");
            for (q, (&row, &file_row)) in flat.iter().zip(&want).enumerate() {
                assert_eq!(
                    ds.columns().observations[row],
                    file_row as f32,
                    "with_next={with_next}: flat index {q}"
                );
            }
        }
    }
}
