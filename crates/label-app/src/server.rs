//! The HTTP side: one page and a small JSON API, every request carrying the session token.
//!
//! | route | what |
//! |---|---|
//! | `GET /?token=T` | the labelling page |
//! | `GET /api/state?token=T` | the session's [`State`](crate::State) |
//! | `GET /api/scene?token=T` | what the clips are drawn on: the maze's rows, or the table |
//! | `POST /api/answer?token=T` | `{"query": id, "answer": "first" \| "second" \| "tie" \| "skip"}` |
//! | `GET /clips/<segment>/<step>.png?token=T` | a rendered frame (Meta-World), by validated name only |
//!
//! The token may also come as the `x-pbrl-token` header. No other file is served: a frame
//! request names a segment and a step that are checked to be exactly that before the
//! session's `clips/` folder is read.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::rejection::JsonRejection;
use axum::extract::{DefaultBodyLimit, Path, Query, Request, State as AxumState};
use axum::http::{header, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;

use datasets::PreferenceLabel;
use oprl_baselines::Task;
use query_strategy::Answer;

use crate::session::Shared;

/// The largest request body accepted (an answer is about 40 bytes).
pub const MAX_BODY_BYTES: usize = 4096;

/// How long an answer waits for the journal before the request fails.
const ACK_TIMEOUT: Duration = Duration::from_secs(60);

const PAGE: &str = include_str!("page.html");

pub(crate) struct App {
    pub shared: Arc<Shared>,
    pub token: String,
    pub task: Task,
    /// The session's rendered frames: the one folder requests may read, by validated name.
    pub clips: std::path::PathBuf,
}

type AppRef = Arc<App>;

/// The router of a session.
pub(crate) fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/api/state", get(state))
        .route("/api/scene", get(scene))
        .route("/api/answer", post(answer))
        .route("/clips/{clip}/{frame}", get(frame))
        // Every route above is behind the token; only the 404 answer is not.
        .route_layer(middleware::from_fn_with_state(app.clone(), require_token))
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(app)
}

fn error(status: StatusCode, message: impl Into<String>) -> Response {
    (status, Json(serde_json::json!({ "error": message.into() }))).into_response()
}

/// Equal-time comparison of the token (no early exit on the first differing byte).
fn same(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

/// The session token, from the query string (`?token=`) or the `x-pbrl-token` header, checked
/// before any route's handler runs.
async fn require_token(
    AxumState(app): AxumState<AppRef>,
    request: Request,
    next: Next,
) -> Response {
    let query = Query::<HashMap<String, String>>::try_from_uri(request.uri())
        .map(|Query(q)| q)
        .unwrap_or_default();
    let given = query.get("token").map(String::as_str).or_else(|| {
        request
            .headers()
            .get("x-pbrl-token")
            .and_then(|v| v.to_str().ok())
    });
    match given {
        Some(t) if same(t, &app.token) => next.run(request).await,
        Some(_) => error(
            StatusCode::UNAUTHORIZED,
            "wrong session token: open the URL `pbrl label serve` printed",
        ),
        None => error(
            StatusCode::UNAUTHORIZED,
            "missing session token: open the URL `pbrl label serve` printed",
        ),
    }
}

async fn page() -> Response {
    ([(header::CACHE_CONTROL, "no-store")], Html(PAGE)).into_response()
}

async fn state(AxumState(app): AxumState<AppRef>) -> Response {
    let state = app.shared.lock().clone();
    Json(state).into_response()
}

async fn scene(AxumState(app): AxumState<AppRef>) -> Response {
    Json(match app.task {
        Task::Maze(layout) => serde_json::json!({ "kind": "maze", "rows": layout.rows() }),
        Task::MetaWorld(_) => serde_json::json!({ "kind": "table" }),
        Task::AntMaze(_) => serde_json::json!({ "kind": "plane" }),
    })
    .into_response()
}

/// An answer from the page.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AnswerBody {
    query: u64,
    answer: String,
}

async fn answer(
    AxumState(app): AxumState<AppRef>,
    body: Result<Json<AnswerBody>, JsonRejection>,
) -> Response {
    let Json(body) = match body {
        Ok(b) => b,
        Err(e) => {
            return error(
                e.status(),
                format!(
                    "expected {{\"query\": <id>, \"answer\": \"first\"|\"second\"|\"tie\"|\"skip\"}}: {}",
                    e.body_text()
                ),
            )
        }
    };
    let answer = match body.answer.as_str() {
        "first" => Answer::Label(PreferenceLabel::First),
        "second" => Answer::Label(PreferenceLabel::Second),
        "tie" => Answer::Label(PreferenceLabel::Tie),
        "skip" => Answer::Skip,
        other => {
            return error(
                StatusCode::BAD_REQUEST,
                format!("answer {other:?}: expected \"first\", \"second\", \"tie\" or \"skip\""),
            )
        }
    };
    let ack = match app.shared.submit(body.query, answer) {
        Ok(rx) => rx,
        Err(why) => return error(StatusCode::CONFLICT, why),
    };
    match tokio::time::timeout(ACK_TIMEOUT, ack).await {
        Ok(Ok(Ok(labelled))) => Json(serde_json::json!({
            "saved": matches!(answer, Answer::Label(_)),
            "labelled": labelled,
        }))
        .into_response(),
        Ok(Ok(Err(why))) => error(StatusCode::CONFLICT, why),
        Ok(Err(_)) => error(
            StatusCode::INTERNAL_SERVER_ERROR,
            "the labelling session stopped before the answer was saved",
        ),
        Err(_) => error(
            StatusCode::GATEWAY_TIMEOUT,
            "the answer was not saved within a minute",
        ),
    }
}

async fn frame(
    AxumState(app): AxumState<AppRef>,
    Path((clip, file)): Path<(String, String)>,
) -> Response {
    if !crate::render::valid_frame_path(&clip, &file) {
        return error(StatusCode::NOT_FOUND, "no such frame");
    }
    match tokio::fs::read(app.clips.join(&clip).join(&file)).await {
        Ok(bytes) => (
            [
                (header::CONTENT_TYPE, "image/png"),
                (header::CACHE_CONTROL, "private, max-age=3600"),
            ],
            bytes,
        )
            .into_response(),
        Err(_) => error(StatusCode::NOT_FOUND, "no such frame"),
    }
}

async fn not_found() -> Response {
    error(StatusCode::NOT_FOUND, "no such page")
}
