//! `pbrl label serve` as a person meets it: killed with -9 and restarted mid-session, and
//! driven in a real browser (Playwright on Debian's chromium) with clicks and keys.
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use label_app::testing::{request, waiting_query};

/// A `pbrl label serve` child and the URL it printed.
struct Server {
    child: Child,
    addr: SocketAddr,
    token: String,
    url: String,
}

fn serve(out: &Path, budget: usize, extra: &[&str]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pbrl"))
        .args([
            "label",
            "serve",
            "--task",
            "maze-medium",
            "--method",
            "opride",
        ])
        .args(["--scale", "tiny", "--budget", &budget.to_string()])
        .arg("--out")
        .arg(out)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let url = loop {
        let line = lines.next().expect("the server printed no URL").unwrap();
        if let Some(url) = line.strip_prefix("pbrl label: open ") {
            break url.to_string();
        }
    };
    // Keep draining stdout so the child never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    let rest = url.strip_prefix("http://").unwrap();
    let (host, token) = rest.split_once("/?token=").unwrap();
    Server {
        child,
        addr: host.parse().unwrap(),
        token: token.to_string(),
        url,
    }
}

fn state(s: &Server) -> serde_json::Value {
    let (status, body) = request(s.addr, "GET", &format!("/api/state?token={}", s.token), b"");
    assert_eq!(status, 200, "{body}");
    serde_json::from_str(&body).unwrap()
}

/// Answers the waiting query with `what`; returns the pair asked, as JSON.
fn answer(s: &Server, what: &str) -> serde_json::Value {
    let id = waiting_query(s.addr, &s.token);
    let st = state(s);
    let query = st["query"].clone();
    assert_eq!(query["id"], id);
    let (status, body) = request(
        s.addr,
        "POST",
        &format!("/api/answer?token={}", s.token),
        format!(r#"{{"query": {id}, "answer": "{what}"}}"#).as_bytes(),
    );
    assert_eq!(status, 200, "{body}");
    query
}

fn pair_of(query: &serde_json::Value) -> String {
    let item = |k: &str| {
        format!(
            "{}:{}:{}",
            query[k]["episode"], query[k]["start"], query[k]["weights"]
        )
    };
    format!("{} | {}", item("first"), item("second"))
}

fn journal_pairs(out: &Path) -> Vec<String> {
    std::fs::read_to_string(out.join("journal.jsonl"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let r: serde_json::Value = serde_json::from_str(l).unwrap();
            let item = |k: &str| {
                format!(
                    "{}:{}:{}",
                    r[k]["episode"],
                    r[k]["start"],
                    r[k].get("weights").unwrap_or(&serde_json::Value::Null)
                )
            };
            format!("{} | {}", item("first"), item("second"))
        })
        .collect()
}

#[test]
fn a_killed_session_resumes_at_the_next_unanswered_query() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("session");
    let mut s = serve(&out, 4, &[]);
    let asked: Vec<String> = ["first", "second"]
        .iter()
        .map(|w| pair_of(&answer(&s, w)))
        .collect();
    // The third query is on the page when the server dies.
    waiting_query(s.addr, &s.token);
    s.child.kill().unwrap(); // SIGKILL
    s.child.wait().unwrap();
    assert_eq!(journal_pairs(&out), asked);

    let mut s = serve(&out, 4, &["--exit-when-done"]);
    let id = waiting_query(s.addr, &s.token);
    let st = state(&s);
    assert_eq!((id, st["labelled"].as_u64()), (2, Some(2)), "{st}");
    let rest: Vec<String> = ["tie", "first"]
        .iter()
        .map(|w| pair_of(&answer(&s, w)))
        .collect();
    assert!(s.child.wait().unwrap().success());
    let journal = journal_pairs(&out);
    assert_eq!(journal, [asked, rest].concat());
    let mut distinct = journal.clone();
    distinct.sort();
    distinct.dedup();
    assert_eq!(distinct.len(), 4, "a pair was asked twice: {journal:?}");
    let labels: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("labels.json")).unwrap()).unwrap();
    assert_eq!(labels["labels"].as_array().unwrap().len(), 4);
}

/// Node, playwright-core and chromium, or `None` (skipped) where CI does not demand them.
fn browser() -> Option<(PathBuf, PathBuf)> {
    let modules = std::env::var_os("PBRL_NODE_MODULES")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/node/node_modules")
        });
    let chromium = PathBuf::from(
        std::env::var_os("PBRL_CHROMIUM").unwrap_or_else(|| "/usr/bin/chromium".into()),
    );
    let node_ok = Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let ok = node_ok && chromium.is_file() && modules.join("playwright-core").is_dir();
    if !ok {
        assert!(
            std::env::var_os("PBRL_REQUIRE_BROWSER").is_none(),
            "PBRL_REQUIRE_BROWSER is set but node, {} or {} is missing",
            chromium.display(),
            modules.join("playwright-core").display()
        );
        return None;
    }
    Some((modules, chromium))
}

#[test]
fn a_person_labels_an_opride_session_in_a_real_browser() {
    let Some((modules, chromium)) = browser() else {
        eprintln!("skipped: no node, playwright-core or chromium");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("session");
    let shots = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/label-browser");
    std::fs::create_dir_all(&shots).unwrap();
    // The server stays up after the last label, as for a person reading the final page.
    let mut s = serve(&out, 5, &[]);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser/label.cjs");
    let o = Command::new("node")
        .arg(&script)
        .arg(&s.url)
        .arg(&chromium)
        .arg(&shots)
        .env("NODE_PATH", &modules)
        .output()
        .unwrap();
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    s.child.kill().unwrap();
    s.child.wait().unwrap();
    assert!(o.status.success(), "{log}");
    assert!(log.contains("clip plays"), "{log}");
    // Five labels, in the journal and the label file, answered by the person.
    let journal = journal_pairs(&out);
    assert_eq!(journal.len(), 5, "{journal:?}");
    let labels: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("labels.json")).unwrap()).unwrap();
    let labels = labels["labels"].as_array().unwrap();
    let answers: Vec<&str> = labels
        .iter()
        .map(|l| l["label"].as_str().unwrap())
        .collect();
    // The script answers left (click), right (key →), equal (key =), left (key 1), right (click).
    assert_eq!(answers, ["first", "second", "tie", "first", "second"]);
    assert!(labels.iter().all(|l| l["teacher"] == "human:web"));
    for name in ["query.png", "finished.png"] {
        assert!(shots.join(name).is_file(), "{name} missing");
    }
}
