//! Rendered Meta-World clips: a segment's episode replayed through the bridge from the
//! generator's seed and the dataset's actions matches the dataset at every step, and its
//! frames are PNG files a browser shows. Needs the simulator venv (`PBRL_SIM_PYTHON`).
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

use datasets::Segment;
use envs::sim::MetaWorldDatagenConfig;
use label_app::render::Replayer;

#[test]
fn a_replayed_segment_renders_and_a_wrong_seed_is_caught() {
    let Some(python) = std::env::var_os("PBRL_SIM_PYTHON") else {
        assert!(
            std::env::var_os("PBRL_REQUIRE_SIM").is_none(),
            "PBRL_REQUIRE_SIM is set but PBRL_SIM_PYTHON is not"
        );
        eprintln!("skipped: no simulator venv (PBRL_SIM_PYTHON)");
        return;
    };
    let recipe = MetaWorldDatagenConfig {
        task: "push-v3".into(),
        episodes: 2,
        workers: 1,
        ..MetaWorldDatagenConfig::default()
    };
    let g = envs::sim::generate_metaworld_dataset(&recipe, python.as_ref(), &|_, _| {}).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let seg = Segment::new(1, 40, 5);
    let mut r = Replayer::new(&recipe, dir.path()).unwrap();
    let files = r.frames(&g.dataset, &seg).unwrap();
    assert_eq!(files.len(), 5);
    assert_eq!(files[0], "e1_s40_l5/000.png");
    let first = std::fs::read(dir.path().join(&files[0])).unwrap();
    let last = std::fs::read(dir.path().join(&files[4])).unwrap();
    let decode = |bytes: &[u8]| {
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        ((info.width, info.height), buf)
    };
    let ((w, h), a) = decode(&first);
    assert_eq!((w, h), label_app::render::FRAME_SIZE);
    assert!(a.iter().any(|&p| p != a[0]), "a blank frame");
    let (_, b) = decode(&last);
    assert_ne!(a, b, "the arm does not move over the clip");
    // Cached: asking again renders nothing new.
    assert_eq!(r.frames(&g.dataset, &seg).unwrap(), files);
    // Episodes of another seed are other episodes: the replay check refuses them.
    let other = MetaWorldDatagenConfig {
        seed: 7,
        ..recipe.clone()
    };
    let e = Replayer::new(&other, &dir.path().join("other"))
        .unwrap()
        .frames(&g.dataset, &seg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("left the dataset"), "{e}");
}
