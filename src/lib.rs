//! # cascade-rl
//!
//! Continual reinforcement learning with memory at multiple timescales, after C. Kaplanis,
//! *Continual Reinforcement Learning with Memory at Multiple Timescales* (PhD thesis, 2020).
//!
//! The thesis has one idea at three levels: memory kept at many timescales at once, as a
//! cascade of stores, each slower and larger than the one before, with flow in both directions
//! between neighbours.
//!
//! | module | what |
//! | --- | --- |
//! | [`memory`] | the cascades themselves (Benna-Fusi synapse, …); no RL inside |
//! | [`agent`] | the agents that use them (tabular Q(λ), …) |
//! | [`env`](mod@env) | environments with Gymnasium semantics, and the schedules that change them |
//! | [`experiment`] | configs, runs, metrics, checkpoints, figures: the thesis' experiments |
//! | [`nn`] | small MLPs with hand-written backprop, Adam |
//! | [`rng`] | the seeded random streams every run derives from its one seed |

#![warn(missing_docs)]

pub mod agent;
pub mod analysis;
pub mod env;
pub mod error;
pub mod experiment;
pub mod memory;
pub mod nn;
pub mod rng;
pub mod run;

pub use error::{Error, Result};
