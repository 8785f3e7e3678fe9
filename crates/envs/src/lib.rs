//! # envs
//!
//! Environments for pbrl. This crate holds the native environments (the didactic chain MDP
//! of the paper's Appendix E), exact planning on known layered dynamics ([`tabular`]), and
//! dataset generation from them.
#![warn(missing_docs)]

pub mod chain;
pub mod error;
pub mod policy;
pub mod tabular;

pub use chain::{ChainConfig, ChainMdp};
pub use error::{Error, Result};
pub use policy::Policy;
