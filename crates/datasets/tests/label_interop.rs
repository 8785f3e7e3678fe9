//! The label importers against real files written by the Preference Transformer and
//! Uni-RLHF codebases (copied from their repositories, see `data/labels/README.md`), mapped
//! onto datasets of the right length that the tests build.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use datasets::{
    import_pt_labels, import_unirlhf_labels, read_pickle, DatasetBuilder, FlatIndexing,
    OfflineDataset, PreferenceLabel, PyValue, Transition, UniRlhfLabels,
};

fn data(dir: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/labels")
        .join(dir)
}

/// `episodes` episodes of `len` steps, each ending in a timeout, observation = global index.
fn dataset(episodes: usize, len: usize) -> OfflineDataset {
    let mut b = DatasetBuilder::new(1, 1, false);
    let mut i = 0.0f32;
    for _ in 0..episodes {
        for t in 0..len {
            b.push(Transition {
                observation: &[i],
                action: &[0.0],
                next_observation: &[i + 1.0],
                reward: None,
                terminal: false,
                timeout: t + 1 == len,
            })
            .unwrap();
            i += 1.0;
        }
        b.end_episode();
    }
    b.finish("interop-test", serde_json::Value::Null).unwrap()
}

#[test]
fn preference_transformer_antmaze_labels_import_with_their_counts() {
    // antmaze-medium-play-v2: 1000 episodes of 1000 steps, timeouts at the ends.
    let ds = dataset(1000, 1000);
    let (set, report) = import_pt_labels(
        data("pt-antmaze-medium-play-v2"),
        &ds,
        100,
        FlatIndexing::QlearningDataset,
    )
    .unwrap();
    println!(
        "PT antmaze: {} imported ({} ties), {} skipped",
        report.imported,
        report.ties,
        report.skipped.len()
    );
    assert_eq!(report.queries, 1000);
    assert_eq!(report.imported + report.skipped.len(), 1000);
    assert!(report.imported > 800, "{report:?}");
    let count = |l| set.records().iter().filter(|r| r.label == l).count();
    // The README's counts over all 1000: 488 ties, 269 second, 243 first.
    assert!(
        count(PreferenceLabel::Tie) <= 488
            && count(PreferenceLabel::Second) <= 269
            && count(PreferenceLabel::First) <= 243
    );
    assert_eq!(report.ties, count(PreferenceLabel::Tie));
    for r in set.records() {
        assert_eq!(r.first.segment.length, 100);
        assert!(
            r.first.segment.start + 100 <= 999,
            "inside the 999 non-timeout steps"
        );
        assert_eq!(r.dataset_hash, ds.hash());
    }
    // Every skip is an episode crossing, and it is reported.
    assert!(report
        .skipped
        .iter()
        .all(|(_, why)| why.contains("crosses an episode boundary")));
    // The mapping is exact: flat index q = episode·999 + step.
    let first = read_pickle(data("pt-antmaze-medium-play-v2").join("indices_num1000")).unwrap();
    let PyValue::Array(a) = first else {
        panic!("numpy array")
    };
    let q0 = a.to_i64().unwrap()[set.records()[0].round];
    let s0 = set.records()[0].first.segment;
    assert_eq!(q0 as usize, s0.episode * 999 + s0.start);
}

#[test]
fn uni_rlhf_human_and_scripted_labels_import() {
    // hopper-medium-replay-v2 has 402 000 transitions; 402 episodes of 1000 steps cover them.
    let ds = dataset(402, 1000);
    for (which, n) in [
        (UniRlhfLabels::Human, 2000),
        (UniRlhfLabels::Scripted, 2000),
    ] {
        let (set, report) = import_unirlhf_labels(
            data("unirlhf-hopper-medium-replay-v2"),
            &ds,
            200,
            which,
            FlatIndexing::QlearningDataset,
        )
        .unwrap();
        println!(
            "Uni-RLHF {which:?}: {} imported ({} ties), {} skipped",
            report.imported,
            report.ties,
            report.skipped.len()
        );
        assert_eq!(report.queries, n);
        assert_eq!(set.len(), report.imported);
        // The file names say `len_200`: another length is refused, naming the file.
        let err = import_unirlhf_labels(
            data("unirlhf-hopper-medium-replay-v2"),
            &ds,
            50,
            which,
            FlatIndexing::QlearningDataset,
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("len_200") && err.contains("segment length 50") && err.contains(".pkl"),
            "{err}"
        );
        assert!(report.imported > 1000, "{which:?}: {report:?}");
        assert!(set.records().iter().all(|r| r.first.segment.length == 200));
        assert!(set
            .records()
            .iter()
            .any(|r| r.label == PreferenceLabel::First));
        assert!(set
            .records()
            .iter()
            .any(|r| r.label == PreferenceLabel::Second));
    }
}

#[test]
fn malformed_and_mismatched_files_give_errors_naming_the_file() {
    // A dataset too short for the indices: out-of-range starts are an error, not a skip.
    let short = dataset(10, 100);
    let err = import_pt_labels(
        data("pt-antmaze-medium-play-v2"),
        &short,
        100,
        FlatIndexing::QlearningDataset,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("indices_num1000") && err.contains("out of range"),
        "{err}"
    );
    // A truncated pickle.
    let dir = tempfile::tempdir().unwrap();
    for f in ["indices_num1000", "indices_2_num1000", "label_human"] {
        std::fs::copy(
            data("pt-antmaze-medium-play-v2").join(f),
            dir.path().join(f),
        )
        .unwrap();
    }
    let bytes = std::fs::read(dir.path().join("label_human")).unwrap();
    std::fs::write(dir.path().join("label_human"), &bytes[..bytes.len() / 2]).unwrap();
    let ds = dataset(1000, 1000);
    let err = import_pt_labels(dir.path(), &ds, 100, FlatIndexing::QlearningDataset)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("label_human") && err.contains("truncated"),
        "{err}"
    );
    // Labels with another length than the indices.
    std::fs::write(
        dir.path().join("label_human"),
        [0x80, 0x04, b']', b'(', b'K', 0, b'K', 1, b'e', b'.'],
    )
    .unwrap();
    let err = import_pt_labels(dir.path(), &ds, 100, FlatIndexing::QlearningDataset)
        .unwrap_err()
        .to_string();
    assert!(err.contains("length mismatch"), "{err}");
    // A label value that is not 0, 1 or -1.
    std::fs::write(
        dir.path().join("label_human"),
        [0x80, 0x04, b']', b'(', b'K', 7, b'e', b'.'],
    )
    .unwrap();
    let err = import_pt_labels(dir.path(), &ds, 100, FlatIndexing::QlearningDataset)
        .unwrap_err()
        .to_string();
    assert!(err.contains("label 0 is 7"), "{err}");
    // A missing file.
    std::fs::remove_file(dir.path().join("indices_2_num1000")).unwrap();
    let err = import_pt_labels(dir.path(), &ds, 100, FlatIndexing::QlearningDataset)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no second-indices"), "{err}");
}

/// The real PT labels imported onto a dataset, then exported and imported again: the same
/// label set, in the files the tools read.
#[test]
fn exported_labels_import_back_identically_in_both_formats() {
    use datasets::{export_pt_labels, export_unirlhf_labels, WeightedSegment};
    let ds = dataset(1000, 1000);
    let (set, _) = import_pt_labels(
        data("pt-antmaze-medium-play-v2"),
        &ds,
        100,
        FlatIndexing::QlearningDataset,
    )
    .unwrap();
    let same = |a: &datasets::PreferenceSet, b: &datasets::PreferenceSet| {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.records().iter().zip(b.records()) {
            assert_eq!(
                (&x.first, &x.second, x.label),
                (&y.first, &y.second, y.label)
            );
        }
    };
    let out = tempfile::tempdir().unwrap();
    let pt = out.path().join("pt");
    let report = export_pt_labels(&set, &ds, &pt, FlatIndexing::QlearningDataset).unwrap();
    assert_eq!((report.exported, report.skipped.len()), (set.len(), 0));
    assert_eq!(report.files.len(), 3);
    let (back, r) = import_pt_labels(&pt, &ds, 100, FlatIndexing::QlearningDataset).unwrap();
    assert!(r.skipped.is_empty());
    same(&set, &back);
    // The index files are int32 numpy arrays, like PT's own.
    match read_pickle(pt.join(format!("indices_num{}", set.len()))).unwrap() {
        PyValue::Array(a) => assert_eq!(
            (a.dtype.as_str(), a.shape.clone()),
            ("<i4", vec![set.len()])
        ),
        other => panic!("expected an array, found {other:?}"),
    }

    let uni = out.path().join("uni");
    let report = export_unirlhf_labels(
        &set,
        &ds,
        &uni,
        "antmaze",
        "antmaze-medium-play-v2",
        FlatIndexing::QlearningDataset,
    )
    .unwrap();
    assert_eq!(report.exported, set.len());
    let (back, _) = import_unirlhf_labels(
        &uni,
        &ds,
        100,
        UniRlhfLabels::Human,
        FlatIndexing::QlearningDataset,
    )
    .unwrap();
    same(&set, &back);

    // A weighted item cannot be written in these formats: it is reported, not altered.
    let mut weighted = datasets::PreferenceSet::new();
    let mut r = set.records()[0].clone();
    r.first = WeightedSegment::weighted(r.first.segment, vec![0.5; 100]).unwrap();
    weighted.push(r).unwrap();
    weighted.push(set.records()[1].clone()).unwrap();
    let report = export_pt_labels(
        &weighted,
        &ds,
        out.path().join("w"),
        FlatIndexing::QlearningDataset,
    )
    .unwrap();
    assert_eq!(report.exported, 1);
    assert_eq!(report.skipped.len(), 1);
    assert!(
        report.skipped[0].1.contains("weighted"),
        "{:?}",
        report.skipped
    );

    // Python reads the files as the tools do, when an interpreter with numpy is at hand
    // (CI's simulator venv).
    if let Some(python) = std::env::var_os("PBRL_SIM_PYTHON") {
        let script = format!(
            "import pickle, numpy as np\n\
             a = pickle.load(open(r'{pt}/indices_num{n}', 'rb'))\n\
             l = pickle.load(open(r'{pt}/label_human', 'rb'))\n\
             assert isinstance(a, np.ndarray) and a.dtype == np.int32 and a.shape == ({n},)\n\
             assert isinstance(l, list) and set(l) <= {{-1, 0, 1}} and len(l) == {n}\n\
             print(int(a[0]), l[0])\n",
            pt = pt.display(),
            n = set.len()
        );
        let out = std::process::Command::new(python)
            .args(["-c", &script])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "python could not read the export: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let first_label = match set.records()[0].label {
            PreferenceLabel::First => 0,
            PreferenceLabel::Second => 1,
            PreferenceLabel::Tie => -1,
        };
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(text.trim().ends_with(&format!(" {first_label}")), "{text}");
    }
}
