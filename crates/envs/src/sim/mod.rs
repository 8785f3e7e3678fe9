//! The simulator bridge: a Python server (shipped in this crate, `python/pbrl_sim_server.py`)
//! hosts Gymnasium environments — Meta-World MT1 tasks and any registered Gymnasium or
//! gymnasium-robotics environment (AntMaze, PointMaze) — and speaks a compact binary protocol
//! over its stdin/stdout. One server process holds `num_envs` environments and steps them all
//! per call ([`SimEnv::step_all`]), which amortises the round trip. The project manages the
//! Python side: [`setup`] creates a venv under the cache directory with the pinned
//! requirements (run by `pbrl sim setup`, and automatically the first time a simulator is
//! needed). A simulator that dies or hangs is
//! reported, restarted, and the episode can be retried ([`Error::Simulator`] is `retryable`).

mod datagen;
mod env;
mod protocol;
mod setup;

pub use datagen::{generate_metaworld_dataset, GeneratedMetaWorld, MetaWorldDatagenConfig};
pub use env::SimEnv;
pub use protocol::{Frame, SimSpec, SimTask};
pub use setup::{cache_dir, python, setup, venv_python};

use protocol::{f32s, Process};

use crate::error::Error;

// One module per seam: the Python environment (`setup`), the wire protocol and server process
// (`protocol`), the environments behind a server (`env`), Meta-World data generation
// (`datagen`).

/// The server script, embedded so the binary works from anywhere.
pub const SERVER: &str = include_str!("../../python/pbrl_sim_server.py");
/// The pinned simulator requirements.
pub const REQUIREMENTS: &str = include_str!("../../python/requirements.txt");

fn sim_err(message: String, retryable: bool) -> Error {
    Error::Simulator { message, retryable }
}
