//! Small multilayer perceptrons with hand-written backward passes, Adam, and soft target
//! updates.
//!
//! Every network in the thesis is a small MLP, and every loss it trains differentiates in
//! closed form with respect to the network's outputs, so there is no autodiff here: an agent
//! computes `∂L/∂output` from its loss head and pushes it back with [`Mlp::backward`]. Weights
//! live in flat `f32` vectors so that a Benna-Fusi chain (`memory::synapse`) acts on a network
//! exactly as on a Q-table. Why hand-written, and measured against PyTorch, candle and burn:
//! `design.md`, § Networks. Every loss head has a finite-difference gradient check in the tests.

pub mod adam;
pub mod checkpoint;
pub mod init;
pub mod mlp;
pub mod squashed_gaussian;

pub use adam::{Adam, AdamParams, soft_update};
pub use mlp::{Mlp, Workspace};
