//! Dataset file formats: files written by h5py and numpy read back exactly; our writers
//! round-trip; malformed files give errors that name the file and the key.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use datasets::{
    read_d4rl_hdf5, read_minari_hdf5, read_npz, write_d4rl_hdf5, write_npz, DatasetBuilder,
    OfflineDataset, Transition,
};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/formats")
        .join(name)
}

fn sample() -> OfflineDataset {
    let mut b = DatasetBuilder::new(3, 2, true);
    for e in 0..3 {
        for t in 0..4 {
            let o = [e as f32, t as f32, 0.5];
            let n = [e as f32, t as f32 + 1.0, 0.5];
            b.push(Transition {
                observation: &o,
                action: &[0.1 * t as f32, -0.2],
                next_observation: &n,
                reward: Some(t as f32),
                terminal: e == 1 && t == 3,
                timeout: e != 1 && t == 3,
            })
            .unwrap();
        }
        b.end_episode();
    }
    b.finish("sample", serde_json::json!({"k": 1})).unwrap()
}

#[test]
fn h5py_and_numpy_files_in_the_d4rl_layout_read_exactly() {
    for ds in [
        read_d4rl_hdf5(fixture("d4rl_h5py.hdf5")).unwrap(),
        read_npz(fixture("d4rl_numpy.npz")).unwrap(),
    ] {
        let c = ds.columns();
        // 12 rows: terminal at 4, timeouts at 8 and 11 without next_observations, so the two
        // timeout steps are dropped (as d4rl.qlearning_dataset does).
        assert_eq!(ds.len(), 10);
        assert_eq!(c.episode_offsets, vec![0, 5, 8, 10]);
        assert!(c.terminals[4] && !c.terminals[3]);
        assert!(c.timeouts[7] && c.timeouts[9]);
        assert_eq!(c.rewards.as_ref().unwrap()[..5], [0.0, 0.5, 1.0, 1.5, 2.0]);
        // The next observation is the following row inside an episode.
        assert_eq!(c.next_observations[..3], c.observations[3..6]);
        assert_eq!(
            ds.metadata().recipe["dropped_timeout_steps_without_next_observation"],
            2
        );
    }
    let a = read_d4rl_hdf5(fixture("d4rl_h5py.hdf5")).unwrap();
    let b = read_npz(fixture("d4rl_numpy.npz")).unwrap();
    assert_eq!(a.columns().observations, b.columns().observations);
}

#[test]
fn minari_episodes_read_with_next_observations_from_their_t_plus_one_rows() {
    let ds = read_minari_hdf5(fixture("minari_h5py.hdf5")).unwrap();
    let c = ds.columns();
    assert_eq!(c.episode_offsets, vec![0, 3, 7]);
    assert!(c.terminals[2] && !c.timeouts[2]);
    assert!(c.timeouts[6] && !c.terminals[6]);
    assert_eq!(c.next_observations[..3], c.observations[3..6]);
}

#[test]
fn our_writers_round_trip_every_column() {
    let ds = sample();
    let dir = tempfile::tempdir().unwrap();
    let h5 = dir.path().join("d.hdf5");
    write_d4rl_hdf5(&ds, &h5).unwrap();
    for compressed in [false, true] {
        let npz = dir.path().join(format!("d{compressed}.npz"));
        write_npz(&ds, &npz, compressed).unwrap();
        let back = read_npz(&npz).unwrap();
        assert_eq!(back.columns(), ds.columns(), "npz compressed={compressed}");
        assert_eq!(back.hash(), ds.hash());
    }
    let back = read_d4rl_hdf5(&h5).unwrap();
    assert_eq!(back.columns(), ds.columns());
    assert_eq!(back.hash(), ds.hash());
}

/// A dataset of `episodes` × 100 steps (observation 3, action 2).
fn long(episodes: usize) -> OfflineDataset {
    let mut b = DatasetBuilder::new(3, 2, true);
    for e in 0..episodes {
        for t in 0..100 {
            let o = [e as f32, t as f32, 0.25];
            let n = [e as f32, t as f32 + 1.0, 0.25];
            b.push(Transition {
                observation: &o,
                action: &[0.01 * t as f32, -0.5],
                next_observation: &n,
                reward: Some((e % 7) as f32),
                terminal: e % 3 == 0 && t == 99,
                timeout: e % 3 != 0 && t == 99,
            })
            .unwrap();
        }
        b.end_episode();
    }
    b.finish("long", serde_json::json!({})).unwrap()
}

#[test]
fn large_hdf5_files_we_write_read_back_here_and_in_h5py() {
    // 70 000 rows: more than one chunk, and more rows than hdf5-pure can encode as a single
    // chunk dimension libhdf5 accepts (see HDF5_CHUNK_ROWS).
    let ds = long(700);
    let dir = tempfile::tempdir().unwrap();
    let h5 = dir.path().join("big.hdf5");
    write_d4rl_hdf5(&ds, &h5).unwrap();
    let back = read_d4rl_hdf5(&h5).unwrap();
    assert_eq!(back.columns(), ds.columns());
    // The reference reader, when an interpreter with h5py is at hand (CI's simulator venv).
    if let Some(python) = std::env::var_os("PBRL_SIM_PYTHON") {
        let script = format!(
            "import h5py, numpy as np\n\
             with h5py.File(r'{p}', 'r') as f:\n\
             \x20   o, a, r = f['observations'][:], f['actions'][:], f['rewards'][:]\n\
             \x20   t, u = f['terminals'][:], f['timeouts'][:]\n\
             \x20   assert o.shape == (70000, 3) and o.dtype == np.float32, o.shape\n\
             \x20   assert a.shape == (70000, 2) and f['next_observations'].shape == (70000, 3)\n\
             \x20   assert t.dtype == np.bool_ and u.dtype == np.bool_, (t.dtype, u.dtype)\n\
             \x20   assert float(o[69999, 0]) == 699.0 and float(o[69999, 1]) == 99.0\n\
             \x20   assert int(t.sum()) == 234 and int(u.sum()) == 466\n\
             \x20   print(float(r.sum()), float(a[:, 0].sum()))\n",
            p = h5.display()
        );
        let out = std::process::Command::new(python)
            .args(["-c", &script])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "h5py could not read our file: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        let want_r: f64 = (0..700).map(|e| (e % 7) as f64 * 100.0).sum();
        assert!(
            text.starts_with(&format!("{want_r:.1} ")),
            "{text} vs {want_r}"
        );
    }
}

#[test]
fn minari_dict_observations_concatenate_in_the_bridge_order() {
    // Two episodes of a goal-conditioned Minari layout (PointMaze / AntMaze): observations
    // is a group of `observation` [T+1, 4], `achieved_goal` and `desired_goal` [T+1, 2].
    let mut fb = hdf5_pure::FileBuilder::new();
    let t = 3usize;
    for e in 0..2 {
        let mut g = fb.create_group(&format!("episode_{e}"));
        let mut o = g.create_group("observations");
        let col = |base: f32, w: usize| -> Vec<f32> {
            (0..(t + 1) * w)
                .map(|i| base + (e * 100 + i) as f32)
                .collect()
        };
        o.create_dataset("observation")
            .with_f32_data(&col(0.0, 4))
            .with_shape(&[(t + 1) as u64, 4]);
        o.create_dataset("desired_goal")
            .with_f32_data(&col(0.5, 2))
            .with_shape(&[(t + 1) as u64, 2]);
        o.create_dataset("achieved_goal")
            .with_f32_data(&col(0.25, 2))
            .with_shape(&[(t + 1) as u64, 2]);
        g.add_group(o.finish());
        g.create_dataset("actions")
            .with_f32_data(&vec![0.1; t * 2])
            .with_shape(&[t as u64, 2]);
        g.create_dataset("rewards").with_f32_data(&vec![1.0; t]);
        g.create_dataset("terminations")
            .with_u8_data(&[0, 0, u8::from(e == 0)]);
        g.create_dataset("truncations")
            .with_u8_data(&[0, 0, u8::from(e == 1)]);
        fb.add_group(g.finish());
    }
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("dict.hdf5");
    std::fs::write(&p, fb.finish().unwrap()).unwrap();
    let ds = read_minari_hdf5(&p).unwrap();
    assert_eq!((ds.obs_dim(), ds.len()), (8, 6));
    let c = ds.columns();
    // Row 0 of episode 0: achieved_goal [0.25, 1.25], observation [0..4), desired_goal [0.5, 1.5].
    assert_eq!(
        &c.observations[..8],
        &[0.25, 1.25, 0.0, 1.0, 2.0, 3.0, 0.5, 1.5]
    );
    // next_observations are the T+1 rows: row 1 of episode 0.
    assert_eq!(
        &c.next_observations[..8],
        &[2.25, 3.25, 4.0, 5.0, 6.0, 7.0, 2.5, 3.5]
    );
    assert_eq!(c.terminals, vec![false, false, true, false, false, false]);
    assert_eq!(c.timeouts, vec![false, false, false, false, false, true]);
    assert_eq!(datasets::DICT_OBSERVATION_ORDER[0], "achieved_goal");
}

#[test]
fn malformed_files_give_errors_naming_file_and_key() {
    let ds = sample();
    let dir = tempfile::tempdir().unwrap();
    // Truncated files.
    let h5 = dir.path().join("t.hdf5");
    write_d4rl_hdf5(&ds, &h5).unwrap();
    let bytes = std::fs::read(&h5).unwrap();
    std::fs::write(&h5, &bytes[..bytes.len() / 3]).unwrap();
    let err = read_d4rl_hdf5(&h5).unwrap_err().to_string();
    assert!(err.contains("t.hdf5"), "{err}");
    // Cut only at the very end (past every key): still refused, as truncated.
    let full = dir.path().join("end.hdf5");
    write_d4rl_hdf5(&ds, &full).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    std::fs::write(&full, &bytes[..bytes.len() - 1]).unwrap();
    let err = read_d4rl_hdf5(&full).unwrap_err().to_string();
    assert!(
        err.contains("end.hdf5") && err.contains("truncated"),
        "{err}"
    );
    let npz = dir.path().join("t.npz");
    write_npz(&ds, &npz, true).unwrap();
    let bytes = std::fs::read(&npz).unwrap();
    std::fs::write(&npz, &bytes[..bytes.len() / 2]).unwrap();
    let err = read_npz(&npz).unwrap_err().to_string();
    assert!(err.contains("t.npz"), "{err}");
    // A missing key and a length mismatch, via numpy-layout archives we assemble by hand.
    let write_members = |name: &str, members: &[(&str, &str, Vec<usize>, Vec<u8>)]| -> PathBuf {
        use std::io::Write;
        let p = dir.path().join(name);
        let mut zw = zip::ZipWriter::new(std::fs::File::create(&p).unwrap());
        for (key, descr, shape, data) in members {
            zw.start_file(
                format!("{key}.npy"),
                zip::write::SimpleFileOptions::default(),
            )
            .unwrap();
            let shape_text = if shape.len() == 1 {
                format!("({},)", shape[0])
            } else {
                format!("({}, {})", shape[0], shape[1])
            };
            let header = format!(
                "{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}\n"
            );
            zw.write_all(b"\x93NUMPY\x01\x00").unwrap();
            zw.write_all(&(header.len() as u16).to_le_bytes()).unwrap();
            zw.write_all(header.as_bytes()).unwrap();
            zw.write_all(data).unwrap();
        }
        zw.finish().unwrap();
        p
    };
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let p = write_members(
        "missing.npz",
        &[("observations", "<f4", vec![2, 1], f32s(&[0.0, 1.0]))],
    );
    let err = read_npz(&p).unwrap_err().to_string();
    assert!(
        err.contains("missing.npz") && err.contains("missing key `actions`"),
        "{err}"
    );
    let p = write_members(
        "short.npz",
        &[
            ("observations", "<f4", vec![2, 1], f32s(&[0.0, 1.0])),
            ("actions", "<f4", vec![3, 1], f32s(&[0.0, 1.0, 2.0])),
            ("terminals", "|b1", vec![2], vec![0, 0]),
            ("timeouts", "|b1", vec![2], vec![0, 1]),
        ],
    );
    let err = read_npz(&p).unwrap_err().to_string();
    assert!(
        err.contains("key `actions`: expected shape [2, d], found [3, 1]"),
        "{err}"
    );
    // A wrong dtype.
    let p = write_members(
        "dtype.npz",
        &[("observations", "<U3", vec![1, 1], vec![0; 12])],
    );
    let err = read_npz(&p).unwrap_err().to_string();
    assert!(
        err.contains("observations.npy") && err.contains("dtype"),
        "{err}"
    );
    // NaN.
    let p = write_members(
        "nan.npz",
        &[
            ("observations", "<f4", vec![2, 1], f32s(&[0.0, f32::NAN])),
            ("actions", "<f4", vec![2, 1], f32s(&[0.0, 1.0])),
            ("terminals", "|b1", vec![2], vec![0, 0]),
            ("timeouts", "|b1", vec![2], vec![0, 1]),
            ("next_observations", "<f4", vec![2, 1], f32s(&[1.0, 2.0])),
        ],
    );
    let err = read_npz(&p).unwrap_err().to_string();
    assert!(
        err.contains("nan.npz")
            && err.contains("not finite")
            && err.contains("`observations`, transition 1 of 2, entry 0 of 1"),
        "{err}"
    );
    // Not a file at all.
    assert!(read_d4rl_hdf5(dir.path().join("nope.hdf5"))
        .unwrap_err()
        .to_string()
        .contains("nope.hdf5"));
}

#[test]
fn a_header_declaring_petabytes_is_refused_before_allocating() {
    // Found by pbrl-fuzz: a mutated D4RL file whose dataset shape asks for 6.7 PB aborted the
    // process in the HDF5 library's fill buffer.
    let e = read_d4rl_hdf5(fixture("fuzz_huge_shape.hdf5"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("fuzz_huge_shape.hdf5") && e.contains("declares") && e.contains("corrupt"),
        "{e}"
    );
}

#[test]
fn a_dataset_minari_itself_wrote_reads_back_with_the_same_values() {
    // Minari's DataCollector (in CI's simulator venv, with tests/python/requirements.txt).
    let Some(python) = std::env::var_os("PBRL_SIM_PYTHON") else {
        eprintln!("skipped: PBRL_SIM_PYTHON is not set");
        return;
    };
    let has_minari = std::process::Command::new(&python)
        .args(["-c", "import minari, jax"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_minari {
        assert!(
            std::env::var_os("PBRL_REQUIRE_SIM").is_none(),
            "PBRL_REQUIRE_SIM is set but {python:?} has no minari[create] (crates/datasets/tests/python/requirements.txt)"
        );
        eprintln!("skipped: no minari in {python:?}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/minari_collect.py");
    let o = std::process::Command::new(&python)
        .arg(&script)
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let want: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).lines().last().unwrap()).unwrap();
    let ds = read_minari_hdf5(want["path"].as_str().unwrap()).unwrap();
    assert_eq!(ds.len() as u64, want["rows"].as_u64().unwrap());
    assert_eq!(ds.obs_dim() as u64, want["obs_dim"].as_u64().unwrap());
    let c = ds.columns();
    let obs_sum: f64 = c.observations.iter().map(|&v| f64::from(v)).sum();
    let want_sum = want["obs_sum"].as_f64().unwrap();
    assert!(
        (obs_sum - want_sum).abs() < 1e-3 * want_sum.abs().max(1.0),
        "{obs_sum} vs {want_sum}"
    );
    let rewards: f64 = c
        .rewards
        .as_ref()
        .unwrap()
        .iter()
        .map(|&v| f64::from(v))
        .sum();
    assert!((rewards - want["reward_sum"].as_f64().unwrap()).abs() < 1e-6);
    let timeouts = c.timeouts.iter().filter(|&&t| t).count() as u64;
    assert_eq!(timeouts, want["truncations"].as_u64().unwrap());
    assert_eq!(ds.num_episodes(), 3);
}

#[test]
fn a_chunk_claiming_bytes_past_the_end_is_refused_before_reading() {
    // Found by pbrl-fuzz: a mutated chunk index made the HDF5 library allocate and zero a
    // 4 GiB buffer (13-18 s) before finding the file too short.
    let e = read_d4rl_hdf5(fixture("fuzz_chunk_past_eof.hdf5"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("fuzz_chunk_past_eof.hdf5") && e.contains("past the file's end"),
        "{e}"
    );
}
