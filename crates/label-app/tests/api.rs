//! The labelling server's API without a browser: a whole session answered over HTTP, and
//! the security checks (token, path traversal, bounded bodies, bad JSON, double answers).
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

use label_app::testing::{request, waiting_query};
use label_app::{start, Phase, ServeConfig};
use oprl_baselines::{CellSpec, MethodConfig, RewardSpec, Scale, Task};

fn spec(method: &str, budget: usize) -> CellSpec {
    let mut method = MethodConfig::resolve(method).unwrap();
    if let RewardSpec::Learned { budget: b, .. } = &mut method.reward {
        *b = budget;
    }
    CellSpec {
        method,
        task: Task::parse("maze-medium").unwrap(),
        seed: 0,
        scale: Scale::Tiny,
        overrides: Default::default(),
    }
}

#[test]
fn a_session_answered_over_http_is_journalled_saved_and_exported() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("session");
    let mut running = start(ServeConfig::new(spec("pt", 3), out.clone())).unwrap();
    let (addr, token) = (running.addr(), running.token().to_string());
    assert!(addr.ip().is_loopback());
    let answer = |id: u64, what: &str| {
        request(
            addr,
            "POST",
            &format!("/api/answer?token={token}"),
            format!(r#"{{"query": {id}, "answer": "{what}"}}"#).as_bytes(),
        )
    };

    // The page and the API need the token, as a query parameter or a header.
    let (status, page) = request(addr, "GET", &format!("/?token={token}"), b"");
    assert_eq!(status, 200);
    assert!(page.contains("Which segment is better?"));
    for target in [
        "/",
        "/api/state",
        "/api/state?token=wrong",
        "/api/scene?token=",
    ] {
        let (status, body) = request(addr, "GET", target, b"");
        assert_eq!(status, 401, "{target}: {body}");
        assert!(body.contains("token"), "{body}");
    }
    // Nothing from the disk is served, however the path is spelt.
    for target in [
        format!("/../../etc/passwd?token={token}"),
        format!("/%2e%2e/%2e%2e/etc/passwd?token={token}"),
        format!("/api/../session.json?token={token}"),
        format!("/journal.jsonl?token={token}"),
        format!("/clips/..%2f..%2fetc/passwd?token={token}"),
        format!("/clips/..%2f..%2f/session.json?token={token}"),
        format!("/clips/e1_s2_l3/000.png?token={token}"),
    ] {
        let (status, body) = request(addr, "GET", &target, b"");
        assert!(status == 404 || status == 400, "{target}: {status} {body}");
        assert!(!body.contains("root:") && !body.contains("pbrl-label-journal"));
    }
    let (status, scene) = request(addr, "GET", &format!("/api/scene?token={token}"), b"");
    assert_eq!(status, 200);
    assert!(scene.contains(r#""kind":"maze""#), "{scene}");

    let first = waiting_query(addr, &token);
    assert_eq!(first, 0);
    // Malformed and oversized requests: a 4xx with a message, and the query still waits.
    let bad: [(&[u8], u16); 4] = [
        (b"{not json", 400),
        (br#"{"query": 0}"#, 422),
        (br#"{"query": 0, "answer": "both"}"#, 400),
        (br#"{"query": 0, "answer": "first", "extra": 1}"#, 422),
    ];
    for (body, want) in bad {
        let (status, text) = request(addr, "POST", &format!("/api/answer?token={token}"), body);
        assert_eq!(status, want, "{}: {text}", String::from_utf8_lossy(body));
        assert!(text.contains("error"), "{text}");
    }
    let huge = vec![b' '; 64 * 1024];
    let (status, _) = request(addr, "POST", &format!("/api/answer?token={token}"), &huge);
    assert!(status == 413 || status == 0, "{status}");
    let (status, text) = answer(7, "first");
    assert_eq!(status, 409, "{text}");
    assert_eq!(waiting_query(addr, &token), 0);

    // Two tabs answering the same query at once: one is saved, the other refused.
    let results: Vec<(u16, String)> = std::thread::scope(|s| {
        let a = s.spawn(|| answer(0, "first"));
        let b = s.spawn(|| answer(0, "second"));
        vec![a.join().unwrap(), b.join().unwrap()]
    });
    let mut statuses: Vec<u16> = results.iter().map(|r| r.0).collect();
    statuses.sort_unstable();
    assert_eq!(statuses, vec![200, 409], "{results:?}");
    assert!(results.iter().any(|r| r.1.contains(r#""labelled":1"#)));

    // A skip costs a query but writes nothing; the rest are labels.
    let id = waiting_query(addr, &token);
    assert_eq!(id, 1);
    let (status, text) = answer(id, "skip");
    assert_eq!(status, 200, "{text}");
    assert!(text.contains(r#""saved":false"#), "{text}");
    let id = waiting_query(addr, &token);
    let (status, text) = answer(id, "tie");
    assert_eq!(status, 200, "{text}");
    let finished = running.wait().unwrap();
    let state = running.state();
    assert_eq!(state.phase, Phase::Finished);
    assert_eq!((state.labelled, state.skipped), (2, 1));

    // The journal, the label file and the PT export hold the same two labels.
    let journal = std::fs::read_to_string(out.join("journal.jsonl")).unwrap();
    assert_eq!(journal.lines().count(), 3, "{journal}"); // header + 2 labels
    let settings = spec("pt", 3).settings().unwrap();
    let (dataset, _) = Task::parse("maze-medium")
        .unwrap()
        .dataset(&settings)
        .unwrap();
    let labels = datasets::PreferenceSet::load_for(&finished.labels, &dataset).unwrap();
    assert_eq!(labels.len(), 2);
    assert!(labels.records().iter().all(|r| r.teacher == "human:web"));
    assert_eq!(labels.records()[1].label, datasets::PreferenceLabel::Tie);
    assert_eq!(finished.exported, 2);
    let (back, _) = datasets::import_pt_labels(
        finished.pt.as_ref().unwrap(),
        &dataset,
        25,
        datasets::FlatIndexing::QlearningDataset,
    )
    .unwrap();
    let pairs = |s: &datasets::PreferenceSet| -> Vec<_> {
        s.records().iter().map(|r| (r.pair(), r.label)).collect()
    };
    assert_eq!(pairs(&back), pairs(&labels));
    // After the end the state says what was written, and answers are refused.
    let (status, body) = request(addr, "GET", &format!("/api/state?token={token}"), b"");
    assert_eq!(status, 200);
    assert!(
        body.contains("labels.json") && body.contains("pbrl run --method pt"),
        "{body}"
    );
    assert_eq!(answer(2, "first").0, 409);

    // The directory is this session's: another method there is refused, its files kept.
    let e = start(ServeConfig::new(spec("opride", 3), out.clone()))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("holds a session of pt"), "{e}");
    assert!(out.join("labels.json").is_file());
}

#[test]
fn methods_that_cannot_be_labelled_live_say_why() {
    let dir = tempfile::tempdir().unwrap();
    for (method, why) in [
        ("oprl", "cannot resume from a journal"),
        ("true-reward", "nothing to label"),
    ] {
        let e = start(ServeConfig::new(spec(method, 3), dir.path().join(method)))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(why), "{method}: {e}");
    }
}
