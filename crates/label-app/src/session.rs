//! A labelling session: the method's query loop on a thread of its own, a [`WebTeacher`]
//! standing in for the person (it publishes each query and waits for the page's answer),
//! and the state the web page reads.

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, MutexGuard};

use rand::rngs::StdRng;
use serde::Serialize;

use datasets::{LabelJournal, LabelRecord, OfflineDataset, PreferencePair, WeightedSegment};
use oprl_baselines::{learn_reward_with, CellSpec, LabelSession, Task};
use query_strategy::{Answer, Teacher};

use crate::error::{Error, Result};

/// Where the session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Building the dataset, opening the journal.
    Starting,
    /// Refitting the ensemble on the labels so far and choosing the next pair.
    Choosing,
    /// A query waits for the person's answer.
    Asking,
    /// An answer is being written to the journal.
    Saving,
    /// The last label is in: fitting the final reward model and relabelling the dataset.
    Fitting,
    /// Done: the labels are saved and exported.
    Finished,
    /// Stopped by an error (the labels given so far are in the journal).
    Failed,
}

/// One item of the query on the page.
#[derive(Debug, Clone, Serialize)]
pub struct ItemView {
    /// Episode index.
    pub episode: usize,
    /// First step.
    pub start: usize,
    /// Steps.
    pub length: usize,
    /// Per-step weights (weighted queries), or `None`.
    pub weights: Option<Vec<f32>>,
    /// The points the clip draws, one per step: the point mass's `(x, y)` on the maze, or
    /// the Meta-World hand's and object's `(x, y)` on the table, seen from above.
    pub path: Vec<[f32; 2]>,
    /// A second path (the Meta-World object), empty for the maze.
    pub object: Vec<[f32; 2]>,
    /// The goal's `(x, y)` where the observation holds it (Meta-World's last three values).
    pub goal: Option<[f32; 2]>,
    /// Rendered frames, one per step (`/clips/<segment>/<step>.png`, Meta-World replayed
    /// through the bridge); empty where the clip is drawn from the positions instead.
    pub frames: Vec<String>,
}

/// The query waiting for an answer.
#[derive(Debug, Clone, Serialize)]
pub struct QueryView {
    /// Its id (the query's round); an answer names it.
    pub id: u64,
    /// Left item.
    pub first: ItemView,
    /// Right item.
    pub second: ItemView,
}

/// The files a finished session wrote.
#[derive(Debug, Clone, Serialize)]
pub struct Finished {
    /// pbrl's label file.
    pub labels: PathBuf,
    /// Labels also written in the Preference Transformer's and Uni-RLHF's formats: the
    /// unweighted ones (those formats hold no weights).
    pub exported: usize,
    /// The Preference Transformer's files (none when no label is unweighted).
    pub pt: Option<PathBuf>,
    /// Uni-RLHF's files (likewise).
    pub unirlhf: Option<PathBuf>,
    /// The reward model's diagnostics (`reward.json`).
    pub reward: PathBuf,
    /// The command that trains a policy on the labels.
    pub next: String,
}

/// What the page shows.
#[derive(Debug, Clone, Serialize)]
pub struct State {
    /// Where the session is.
    pub phase: Phase,
    /// One sentence on it.
    pub message: String,
    /// The task.
    pub task: String,
    /// The method's name.
    pub method: String,
    /// The method's one-line description (its query strategy).
    pub strategy: String,
    /// Queries to answer in all.
    pub budget: usize,
    /// Labels given (journalled), this session's and a resumed one's.
    pub labelled: usize,
    /// Queries skipped in this session.
    pub skipped: usize,
    /// The query waiting for an answer (phase `asking`).
    pub query: Option<QueryView>,
    /// What was written (phase `finished`).
    pub finished: Option<Finished>,
}

/// An answer handed from the server to the teacher, with the channel its acknowledgement
/// (the labels now journalled) goes back on.
pub(crate) struct Submitted {
    pub query: u64,
    pub answer: Answer,
    pub ack: tokio::sync::oneshot::Sender<std::result::Result<usize, String>>,
}

/// The state shared by the server and the session thread.
pub struct Shared {
    state: Mutex<State>,
    answers: Mutex<mpsc::Sender<Submitted>>,
}

impl Shared {
    pub(crate) fn new(spec: &CellSpec, budget: usize, answers: mpsc::Sender<Submitted>) -> Self {
        Self {
            state: Mutex::new(State {
                phase: Phase::Starting,
                message: "building the dataset and opening the journal".into(),
                task: spec.task.name(),
                method: spec.method.name.clone(),
                strategy: spec.method.description.clone(),
                budget,
                labelled: 0,
                skipped: 0,
                query: None,
                finished: None,
            }),
            answers: Mutex::new(answers),
        }
    }

    /// The state, locked (a poisoned lock still holds a consistent state: every change is
    /// one assignment).
    pub fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Claims query `id` for an answer: it must be the one waiting. The claim moves the
    /// session to `saving`, so a second tab answering the same query is refused.
    pub(crate) fn submit(
        &self,
        id: u64,
        answer: Answer,
    ) -> std::result::Result<
        tokio::sync::oneshot::Receiver<std::result::Result<usize, String>>,
        String,
    > {
        let mut state = self.lock();
        let waiting = state.query.as_ref().map(|q| q.id);
        if state.phase != Phase::Asking || waiting != Some(id) {
            return Err(match waiting {
                Some(w) => format!("query {id} is not waiting for an answer (query {w} is)"),
                None => format!(
                    "query {id} is not waiting for an answer (answered already, perhaps in \
                     another tab; the session is {:?})",
                    state.phase
                )
                .to_lowercase(),
            });
        }
        let (ack, rx) = tokio::sync::oneshot::channel();
        let sent = self
            .answers
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .send(Submitted {
                query: id,
                answer,
                ack,
            });
        if sent.is_err() {
            return Err("the labelling session has stopped".into());
        }
        state.phase = Phase::Saving;
        state.message = "saving the answer".into();
        state.query = None;
        Ok(rx)
    }
}

/// The teacher behind the page: each query is published and the answer awaited.
pub struct WebTeacher {
    name: String,
    shared: Arc<Shared>,
    answers: mpsc::Receiver<Submitted>,
    task: Task,
    next_id: u64,
    pending: Option<tokio::sync::oneshot::Sender<std::result::Result<usize, String>>>,
    replayer: Option<crate::render::Replayer>,
}

impl WebTeacher {
    pub(crate) fn new(
        who: &str,
        shared: Arc<Shared>,
        answers: mpsc::Receiver<Submitted>,
        task: Task,
        first_id: u64,
        replayer: Option<crate::render::Replayer>,
    ) -> Self {
        Self {
            name: format!("human:{who}"),
            shared,
            answers,
            task,
            next_id: first_id,
            pending: None,
            replayer,
        }
    }

    fn item(&mut self, dataset: &OfflineDataset, item: &WeightedSegment) -> ItemView {
        let frames = match self.replayer.as_mut() {
            None => Vec::new(),
            Some(r) => match r.frames(dataset, &item.segment) {
                Ok(files) => files.into_iter().map(|f| format!("/clips/{f}")).collect(),
                Err(e) => {
                    tracing::warn!(error = %e, "no rendered clip");
                    Vec::new()
                }
            },
        };
        let view = dataset.segment(&item.segment).ok();
        let obs = view.as_ref().map(|v| v.observations()).unwrap_or_default();
        let d = dataset.obs_dim();
        let point = |t: usize, i: usize| [obs[t * d + i], obs[t * d + i + 1]];
        let steps = obs.len().checked_div(d).unwrap_or(0);
        let (path, object) = match self.task {
            // The point mass: (x, y) are the first two observations.
            Task::Maze(_) if d >= 2 => ((0..steps).map(|t| point(t, 0)).collect(), Vec::new()),
            // Meta-World: hand at 0..3, the first object at 4..7.
            Task::MetaWorld(_) if d >= 6 => (
                (0..steps).map(|t| point(t, 0)).collect(),
                (0..steps).map(|t| point(t, 4)).collect(),
            ),
            // AntMaze (D4RL's x, y first) and anything else with two values.
            _ if d >= 2 => ((0..steps).map(|t| point(t, 0)).collect(), Vec::new()),
            _ => (Vec::new(), Vec::new()),
        };
        let goal = match self.task {
            Task::MetaWorld(_) if d >= 39 && steps > 0 => Some(point(0, d - 3)),
            _ => None,
        };
        ItemView {
            frames,
            goal,
            episode: item.segment.episode,
            start: item.segment.start,
            length: item.segment.length,
            weights: item.weights.clone(),
            path,
            object,
        }
    }
}

impl Teacher for WebTeacher {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn answer(
        &mut self,
        dataset: &OfflineDataset,
        pair: &PreferencePair,
        _rng: &mut StdRng,
    ) -> query_strategy::Result<Answer> {
        let id = self.next_id;
        self.next_id += 1;
        let view = QueryView {
            id,
            first: self.item(dataset, &pair.first),
            second: self.item(dataset, &pair.second),
        };
        {
            let mut state = self.shared.lock();
            state.phase = Phase::Asking;
            state.message = "which segment is better?".into();
            state.query = Some(view);
        }
        loop {
            let Ok(sub) = self.answers.recv() else {
                return Err(query_strategy::Error::Labeller {
                    problem: "the web server stopped; the answers so far are in the journal".into(),
                    source: None,
                });
            };
            if sub.query != id {
                let _ = sub
                    .ack
                    .send(Err(format!("query {} is not waiting", sub.query)));
                continue;
            }
            match sub.answer {
                Answer::Skip => {
                    let mut state = self.shared.lock();
                    state.skipped += 1;
                    if state.labelled + state.skipped >= state.budget {
                        state.phase = Phase::Fitting;
                        state.message = "skipped; that was the last query: fitting the reward \
                                         model and relabelling the dataset"
                            .into();
                    } else {
                        state.phase = Phase::Choosing;
                        state.message = "skipped; choosing the next pair".into();
                    }
                    let _ = sub.ack.send(Ok(state.labelled));
                }
                Answer::Label(_) => self.pending = Some(sub.ack),
            }
            return Ok(sub.answer);
        }
    }

    fn on_recorded(&mut self, _record: &LabelRecord) {
        let mut state = self.shared.lock();
        state.labelled += 1;
        // A skip spends a query too: the loop asks `budget` queries in all (a resumed
        // session, the rest after its journalled labels).
        let (n, k) = (state.labelled, state.budget);
        if n + state.skipped >= k {
            state.phase = Phase::Fitting;
            state.message = format!(
                "the last answer is saved ({n} labels for {k} queries); fitting the reward model \
                 and relabelling the dataset"
            );
        } else {
            state.phase = Phase::Choosing;
            state.message =
                format!("saved; the ensemble refits on {n} labels and chooses the next pair");
        }
        if let Some(ack) = self.pending.take() {
            let _ = ack.send(Ok(n));
        }
    }
}

/// The session directory's files.
pub(crate) struct SessionFiles {
    pub spec: PathBuf,
    pub journal: PathBuf,
    pub labels: PathBuf,
    pub reward: PathBuf,
    pub pt: PathBuf,
    pub unirlhf: PathBuf,
    pub clips: PathBuf,
}

impl SessionFiles {
    pub fn new(dir: &Path) -> Self {
        Self {
            spec: dir.join("session.json"),
            journal: dir.join("journal.jsonl"),
            labels: dir.join("labels.json"),
            reward: dir.join("reward.json"),
            pt: dir.join("pt"),
            unirlhf: dir.join("unirlhf"),
            clips: dir.join("clips"),
        }
    }
}

/// Refuses a directory that holds another session's spec; writes this one's otherwise.
pub(crate) fn claim_directory(dir: &Path, spec: &CellSpec) -> Result<()> {
    let files = SessionFiles::new(dir);
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let text = serde_json::to_string_pretty(spec).map_err(|e| Error::Session(e.to_string()))?;
    match std::fs::read_to_string(&files.spec) {
        Ok(held) => {
            let held: CellSpec = serde_json::from_str(&held)
                .map_err(|e| Error::Session(format!("{}: {e}", files.spec.display())))?;
            if &held != spec {
                return Err(Error::Session(format!(
                    "{} holds a session of {} on {} (seed {}); its labels are kept: use another \
                     --out",
                    dir.display(),
                    held.method.name,
                    held.task.name(),
                    held.seed
                )));
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            std::fs::write(&files.spec, text).map_err(|e| Error::io(&files.spec, e))
        }
        Err(e) => Err(Error::io(&files.spec, e)),
    }
}

/// The session thread: the query loop with the web teacher, then the files.
pub(crate) fn run(
    spec: &CellSpec,
    dir: &Path,
    who: &str,
    shared: &Arc<Shared>,
    answers: mpsc::Receiver<Submitted>,
) -> Result<Finished> {
    let files = SessionFiles::new(dir);
    let settings = spec.settings()?;
    let (dataset, _) = spec.task.dataset(&settings)?;
    let (mut journal, labels) = LabelJournal::open(&files.journal, &dataset)?;
    {
        let mut state = shared.lock();
        state.labelled = labels.len();
        state.phase = Phase::Choosing;
        state.message = if labels.is_empty() {
            "choosing the first pair".into()
        } else {
            format!(
                "resumed with {} labels from the journal; refitting and choosing the next pair",
                labels.len()
            )
        };
    }
    // Meta-World segments are rendered by replaying their episodes; a failure to start the
    // renderer leaves the clips drawn from the positions.
    let replayer = match spec.task.metaworld_datagen(&settings) {
        None => None,
        Some(recipe) => match crate::render::Replayer::new(&recipe, &files.clips) {
            Ok(r) => Some(r),
            Err(e) => {
                tracing::warn!(error = %e, "clips are drawn, not rendered");
                None
            }
        },
    };
    let mut teacher = WebTeacher::new(
        who,
        Arc::clone(shared),
        answers,
        spec.task,
        labels.len() as u64,
        replayer,
    );
    let learned = learn_reward_with(
        spec,
        &dataset,
        Some(LabelSession {
            teacher: &mut teacher,
            journal: &mut journal,
            labels,
        }),
    )?;
    learned.labels.save(&files.labels)?;
    // The PT and Uni-RLHF formats hold unweighted segments only: the weighted queries of
    // OPRIDE's RW stay in pbrl's file alone, and no empty export is written.
    let exportable = learned
        .labels
        .records()
        .iter()
        .filter(|r| r.first.weights.is_none() && r.second.weights.is_none())
        .count();
    let mut exported = 0;
    if exportable > 0 {
        let indexing = datasets::FlatIndexing::QlearningDataset;
        exported =
            datasets::export_pt_labels(&learned.labels, &dataset, &files.pt, indexing)?.exported;
        let domain = match spec.task {
            Task::Maze(_) => "maze",
            Task::MetaWorld(_) => "metaworld",
            Task::AntMaze(_) => "antmaze",
        };
        datasets::export_unirlhf_labels(
            &learned.labels,
            &dataset,
            &files.unirlhf,
            domain,
            &spec.task.name(),
            indexing,
        )?;
    }
    let reward = serde_json::json!({
        "diagnostics": learned.diagnostics,
        "selection": learned.selection,
    });
    std::fs::write(
        &files.reward,
        serde_json::to_string_pretty(&reward).map_err(|e| Error::Session(e.to_string()))?,
    )
    .map_err(|e| Error::io(&files.reward, e))?;
    // The session's own setting changes travel with the command that trains on its labels.
    let mut settings_flag = String::new();
    if !spec.overrides.is_empty() {
        let path = dir.join("settings.json");
        let text = serde_json::to_string_pretty(&spec.overrides)
            .map_err(|e| Error::Session(e.to_string()))?;
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
        settings_flag = format!(" --settings {}", path.display());
    }
    Ok(Finished {
        next: format!(
            "pbrl run --method {} --task {} --scale {}{settings_flag} --labels pbrl:{}",
            spec.method.name,
            spec.task.name(),
            spec.scale.name(),
            files.labels.display()
        ),
        labels: files.labels,
        exported,
        pt: (exported > 0).then_some(files.pt),
        unirlhf: (exported > 0).then_some(files.unirlhf),
        reward: files.reward,
    })
}
