//! # label-app
//!
//! Labelling with people, live: `pbrl label serve` runs a method's query loop with a person
//! behind it, through a page in their browser. The page shows the two segments of each query
//! as clips that play, loop and scrub (the point mass on the maze; the hand and the object on
//! the table, seen from above, for Meta-World), the per-step weights of a weighted query
//! under each clip, and buttons and keys for left, right, equal and skip. After every answer
//! the ensemble refits and the strategy (OPRIDE's VD, PT's uniform draw, …) chooses the next
//! pair from the answers so far, on the session's thread: the server never waits on it.
//!
//! Nothing is lost: an answer is acknowledged only once it is in the session's journal,
//! synced to disk ([`datasets::LabelJournal`]); a killed server restarted on the same
//! directory resumes at the next unanswered query. Safe by default: the server binds
//! 127.0.0.1 only, every request must carry the random session token of the URL it prints,
//! no file is served from disk, request bodies are bounded ([`server::MAX_BODY_BYTES`]), and a
//! malformed request gets a 4xx with a message.
//!
//! ```no_run
//! use label_app::{start, ServeConfig};
//! use oprl_baselines::{CellSpec, MethodConfig, Scale, Task};
//!
//! let spec = CellSpec {
//!     method: MethodConfig::resolve("opride")?,
//!     task: Task::parse("maze-medium")?,
//!     seed: 0,
//!     scale: Scale::Cpu,
//!     overrides: Default::default(),
//! };
//! let mut running = start(ServeConfig::new(spec, "labels/maze-medium".into()))?;
//! println!("open {}", running.url());
//! let finished = running.wait()?; // the person has answered every query
//! println!("labels saved to {}", finished.labels.display());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod error;
pub mod render;
pub mod server;
pub mod session;
pub mod testing;

use std::net::{Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::sync::{mpsc, Arc};

pub use error::{Error, Result};
pub use session::{Finished, ItemView, Phase, QueryView, State};

use oprl_baselines::{CellSpec, QuerySpec, RewardSpec};

/// What to serve.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// The method, task, seed and scale whose queries the person answers.
    pub spec: CellSpec,
    /// The session directory: `session.json`, `journal.jsonl`, and at the end `labels.json`,
    /// `reward.json`, `pt/`, `unirlhf/`.
    pub out: PathBuf,
    /// Port on 127.0.0.1 (0: one the system picks; the URL printed names it).
    pub port: u16,
    /// Who labels, recorded with every label as `human:<who>`.
    pub who: String,
}

impl ServeConfig {
    /// A session of `spec` in `out`, on a port the system picks, labelled by `human:web`.
    pub fn new(spec: CellSpec, out: PathBuf) -> Self {
        Self {
            spec,
            out,
            port: 0,
            who: "web".into(),
        }
    }
}

/// A session being served.
pub struct Running {
    addr: SocketAddr,
    token: String,
    shared: Arc<session::Shared>,
    labelling: Option<std::thread::JoinHandle<Result<Finished>>>,
    runtime: Option<tokio::runtime::Runtime>,
}

impl Running {
    /// The address the server listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The session token every request must carry.
    pub fn token(&self) -> &str {
        &self.token
    }

    /// The page's URL, token included.
    pub fn url(&self) -> String {
        format!("http://{}/?token={}", self.addr, self.token)
    }

    /// The session's state now.
    pub fn state(&self) -> State {
        self.shared.lock().clone()
    }

    /// Waits until the person has answered the whole budget and the labels are saved and
    /// exported (or the session failed); the server keeps serving, the page showing what was
    /// written, until the [`Running`] is dropped.
    pub fn wait(&mut self) -> Result<Finished> {
        let handle = self
            .labelling
            .take()
            .ok_or_else(|| Error::Session("the session was already waited for".into()))?;
        handle
            .join()
            .map_err(|_| Error::Session("the labelling thread panicked".into()))?
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(runtime) = self.runtime.take() {
            runtime.shutdown_background();
        }
    }
}

/// Starts a session: claims the directory (refusing one that holds another session), binds
/// 127.0.0.1, and runs the query loop on a thread of its own. Methods whose queries go
/// through the query loop only (PT, PT (OB), PT (OB + VD), OPRIDE and its variants): OPRL's
/// schedule cannot resume from a journal.
pub fn start(config: ServeConfig) -> Result<Running> {
    let spec = config.spec.clone();
    let budget = match &spec.method.reward {
        RewardSpec::Learned {
            budget, queries, ..
        } => {
            if matches!(queries, QuerySpec::Oprl { .. }) {
                return Err(Error::Session(format!(
                    "{}: OPRL's schedule trains members on labels of their own and cannot \
                     resume from a journal; label a query-loop method (pt, pt-ob-vd, opride, …)",
                    spec.method.name
                )));
            }
            *budget
        }
        RewardSpec::TrueReward => {
            return Err(Error::Session(format!(
                "{} learns from the dataset's reward: there is nothing to label",
                spec.method.name
            )))
        }
    };
    spec.settings()?;
    session::claim_directory(&config.out, &spec)?;
    let token = format!("{:032x}", rand::random::<u128>());
    let (tx, rx) = mpsc::channel();
    let shared = Arc::new(session::Shared::new(&spec, budget, tx));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| Error::io(&config.out, e))?;
    let bind = SocketAddr::from((Ipv4Addr::LOCALHOST, config.port));
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind(bind))
        .map_err(|e| Error::Session(format!("cannot listen on {bind}: {e}")))?;
    let addr = listener
        .local_addr()
        .map_err(|e| Error::Session(format!("{bind}: {e}")))?;
    let app = Arc::new(server::App {
        shared: Arc::clone(&shared),
        token: token.clone(),
        task: spec.task,
        clips: session::SessionFiles::new(&config.out).clips,
    });
    runtime.spawn(async move {
        if let Err(e) = axum::serve(listener, server::router(app)).await {
            tracing::error!(error = %e, "the labelling server stopped");
        }
    });
    let thread_shared = Arc::clone(&shared);
    let dir = config.out.clone();
    let labelling = std::thread::Builder::new()
        .name("labelling".into())
        .spawn(move || {
            let out = session::run(&spec, &config.out, &config.who, &thread_shared, rx);
            let mut state = thread_shared.lock();
            match &out {
                Ok(f) => {
                    state.phase = Phase::Finished;
                    state.message = format!("labels saved to {}", f.labels.display());
                    state.finished = Some(f.clone());
                }
                Err(e) => {
                    state.phase = Phase::Failed;
                    state.message = format!("{e} (the labels given so far are in the journal)");
                }
            }
            state.query = None;
            drop(state);
            out
        })
        .map_err(|e| Error::io(&dir, e))?;
    Ok(Running {
        addr,
        token,
        shared,
        labelling: Some(labelling),
        runtime: Some(runtime),
    })
}
