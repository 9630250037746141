//! Environments with Gymnasium's semantics, and the schedules that make them non-stationary.
//!
//! `reset(seed)` seeds the environment's random stream when a seed is given (and otherwise
//! continues it, as Gymnasium does) and returns the first observation; `step(action)` returns
//! the next observation, the reward, and two flags: `terminated` (the MDP reached a terminal
//! state: do not bootstrap) and `truncated` (the episode was cut, e.g. by a time limit:
//! bootstrap from the next observation).

pub mod cart_pole;
pub mod catcher;
pub mod continuous;
pub mod grid_world;
#[cfg(feature = "mujoco")]
pub mod mujoco;
pub mod pendulum;
pub mod registry;
#[cfg(feature = "mujoco")]
pub mod robosumo;
pub mod schedule;
pub mod vector;
pub mod wrappers;

pub use cart_pole::CartPole;
pub use catcher::Catcher;
pub use grid_world::{Corner, GridWorld};
#[cfg(feature = "mujoco")]
pub use mujoco::{Body, MujocoEnv, Variant};
pub use pendulum::Pendulum;
pub use vector::{VecEnv, VecStep};
pub use wrappers::TimeLimit;

/// An observation or action space.
#[derive(Debug, Clone, PartialEq)]
pub enum Space {
    /// `{0, 1, .., n-1}`.
    Discrete(usize),
    /// A box `low ≤ x ≤ high`, element-wise.
    Box {
        /// Lower bounds.
        low: Vec<f64>,
        /// Upper bounds.
        high: Vec<f64>,
    },
}

/// What one environment step returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step<O> {
    /// The next observation.
    pub obs: O,
    /// The reward for the transition.
    pub reward: f64,
    /// A terminal state was reached: the value of `obs` is zero.
    pub terminated: bool,
    /// The episode was cut short (time limit): `obs` is not terminal.
    pub truncated: bool,
}

impl<O> Step<O> {
    /// Whether the episode is over for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// An environment with Gymnasium's reset/step contract.
pub trait Env {
    /// Observation type.
    type Obs;
    /// Action type.
    type Action;

    /// The observation space.
    fn observation_space(&self) -> Space;
    /// The action space.
    fn action_space(&self) -> Space;
    /// Start a new episode; a `seed` reseeds the environment's random stream.
    fn reset(&mut self, seed: Option<u64>) -> Self::Obs;
    /// Take one action.
    fn step(&mut self, action: &Self::Action) -> Step<Self::Obs>;
}
