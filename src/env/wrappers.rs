//! Wrappers that change an environment's episode structure, as Gymnasium's do.

use super::{Env, Space, Step};

/// Gymnasium's `TimeLimit`: truncates an episode after `max_steps` steps (unless it terminated
/// on that step).
#[derive(Debug, Clone)]
pub struct TimeLimit<E> {
    env: E,
    max_steps: u64,
    elapsed: u64,
}

impl<E> TimeLimit<E> {
    /// Wrap `env` with a limit of `max_steps` steps per episode.
    pub fn new(env: E, max_steps: u64) -> Self {
        Self {
            env,
            max_steps,
            elapsed: 0,
        }
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.env
    }

    /// The wrapped environment, mutable (to change its dynamics between steps).
    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.env
    }

    /// Steps taken in the current episode.
    pub fn elapsed(&self) -> u64 {
        self.elapsed
    }
}

impl<E: Env> Env for TimeLimit<E> {
    type Obs = E::Obs;
    type Action = E::Action;

    fn observation_space(&self) -> Space {
        self.env.observation_space()
    }

    fn action_space(&self) -> Space {
        self.env.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> E::Obs {
        self.elapsed = 0;
        self.env.reset(seed)
    }

    fn step(&mut self, action: &E::Action) -> Step<E::Obs> {
        let mut step = self.env.step(action);
        self.elapsed += 1;
        if self.elapsed >= self.max_steps && !step.terminated {
            step.truncated = true;
        }
        step
    }
}
