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

    /// Set the steps taken in the current episode (checkpoint restore).
    pub fn set_elapsed(&mut self, elapsed: u64) {
        self.elapsed = elapsed;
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

/// An environment whose gravity can be changed between steps (§5.4).
pub trait Gravity {
    /// The gravity currently in force, in the environment's own convention.
    fn gravity(&self) -> f64;
    /// Change the gravity; takes effect from the next step.
    fn set_gravity(&mut self, g: f64);
}

impl<E: Gravity> Gravity for TimeLimit<E> {
    fn gravity(&self) -> f64 {
        self.env.gravity()
    }

    fn set_gravity(&mut self, g: f64) {
        self.env.set_gravity(g)
    }
}

/// Appends the current gravity to every observation (§5.4: "the value of the gravity setting
/// was appended to the state vector of the agent").
#[derive(Debug, Clone)]
pub struct AppendGravity<E> {
    env: E,
}

impl<E> AppendGravity<E> {
    /// Wrap `env`.
    pub fn new(env: E) -> Self {
        Self { env }
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.env
    }

    /// The wrapped environment, mutable.
    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.env
    }
}

impl<E: Gravity> Gravity for AppendGravity<E> {
    fn gravity(&self) -> f64 {
        self.env.gravity()
    }

    fn set_gravity(&mut self, g: f64) {
        self.env.set_gravity(g)
    }
}

impl<E: Env<Obs = Vec<f64>> + Gravity> Env for AppendGravity<E> {
    type Obs = Vec<f64>;
    type Action = E::Action;

    fn observation_space(&self) -> Space {
        match self.env.observation_space() {
            Space::Box { mut low, mut high } => {
                low.push(f64::NEG_INFINITY);
                high.push(f64::INFINITY);
                Space::Box { low, high }
            }
            other => other,
        }
    }

    fn action_space(&self) -> Space {
        self.env.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f64> {
        let mut obs = self.env.reset(seed);
        obs.push(self.env.gravity());
        obs
    }

    fn step(&mut self, action: &E::Action) -> Step<Vec<f64>> {
        let mut step = self.env.step(action);
        step.obs.push(self.env.gravity());
        step
    }
}

impl Gravity for super::cart_pole::CartPole {
    fn gravity(&self) -> f64 {
        super::cart_pole::CartPole::gravity(self)
    }

    fn set_gravity(&mut self, g: f64) {
        super::cart_pole::CartPole::set_gravity(self, g)
    }
}

impl Gravity for super::pendulum::Pendulum {
    fn gravity(&self) -> f64 {
        super::pendulum::Pendulum::gravity(self)
    }

    fn set_gravity(&mut self, g: f64) {
        super::pendulum::Pendulum::set_gravity(self, g)
    }
}
