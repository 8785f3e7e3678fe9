//! A minimal blocking HTTP/1.1 client for the labelling server, for tests and scripts that
//! drive a session without a browser (the server's own tests, `pbrl`'s kill-and-resume
//! test).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

/// One HTTP/1.1 request over a fresh connection: (status, body); status 0 when the server
/// cannot be reached or closed the connection without an answer.
pub fn request(addr: SocketAddr, method: &str, target: &str, body: &[u8]) -> (u16, String) {
    let Ok(mut s) = TcpStream::connect(addr) else {
        return (0, String::new());
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(120)));
    let head = format!(
        "{method} {target} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    if s.write_all(head.as_bytes()).is_err() {
        return (0, String::new());
    }
    // A server may answer (413) before reading a long body; a reset then is fine.
    let _ = s.write_all(body);
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

/// Polls the state until a query waits, and returns its id. Panics (a test failure) when
/// the session fails or no query comes within two minutes.
pub fn waiting_query(addr: SocketAddr, token: &str) -> u64 {
    let t = Instant::now();
    loop {
        let (status, body) = request(addr, "GET", &format!("/api/state?token={token}"), b"");
        assert_eq!(status, 200, "{body}");
        let v: serde_json::Value = serde_json::from_str(&body)
            .unwrap_or_else(|e| panic!("the state is not JSON ({e}): {body}"));
        if v["phase"] == "asking" {
            if let Some(id) = v["query"]["id"].as_u64() {
                return id;
            }
        }
        assert_ne!(v["phase"], "failed", "{v}");
        assert!(t.elapsed() < Duration::from_secs(120), "no query came: {v}");
        std::thread::sleep(Duration::from_millis(50));
    }
}
