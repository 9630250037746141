//! The 10×10 grid world of §3.3.1.
//!
//! - States: cells `(x, y)`, `0 ≤ x, y < size`, `y` growing upwards; the observation is the
//!   cell index `y · size + x` (a `Discrete(size²)` space).
//! - Actions (`Discrete(5)`): 0 up, 1 down, 2 left, 3 right — deterministic moves to a
//!   neighbouring cell, staying put at the edge — and 4 pick-up.
//! - Reward: `pickup_reward` for a pick-up at the goal, which also terminates the episode;
//!   0 otherwise (a pick-up elsewhere does nothing). The thesis states no reward size; the
//!   value axis of Fig 3.3 (≈ 10) implies 10, the default.
//! - Start: a cell drawn uniformly from all `size²` cells at every reset. The thesis does not
//!   say; Fig 3.2's threshold of a 20-episode mean episode length below 13 only makes sense with
//!   random starts (from a fixed far corner the shortest episode is 19 steps).
//! - The goal is a corner and can be moved between episodes ([`GridWorld::set_goal`]); the
//!   thesis alternates upper-right and lower-left. The 20,000-step limit of Table 3.1 is a
//!   [`super::TimeLimit`] around this environment.

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use super::{Env, Space, Step};
use crate::rng::Rng;

/// A corner of the grid, where the goal can sit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Corner {
    /// `(size-1, size-1)`.
    UpperRight,
    /// `(0, 0)`.
    LowerLeft,
    /// `(0, size-1)`.
    UpperLeft,
    /// `(size-1, 0)`.
    LowerRight,
}

impl Corner {
    /// The cell `(x, y)` of this corner in a grid of side `size`.
    pub fn cell(self, size: usize) -> (usize, usize) {
        let m = size - 1;
        match self {
            Corner::UpperRight => (m, m),
            Corner::LowerLeft => (0, 0),
            Corner::UpperLeft => (0, m),
            Corner::LowerRight => (m, 0),
        }
    }
}

/// Number of actions: four moves and pick-up.
pub const N_ACTIONS: usize = 5;
/// The pick-up action.
pub const PICK_UP: usize = 4;

/// The grid world (see the module docs).
#[derive(Debug, Clone)]
pub struct GridWorld {
    size: usize,
    goal: (usize, usize),
    pickup_reward: f64,
    pos: (usize, usize),
    rng: Rng,
}

impl GridWorld {
    /// A `size × size` grid with the goal in `goal` and the given pick-up reward.
    pub fn new(size: usize, goal: Corner, pickup_reward: f64) -> Self {
        assert!(size >= 2, "grid side must be at least 2");
        Self {
            size,
            goal: goal.cell(size),
            pickup_reward,
            pos: (0, 0),
            rng: crate::rng::stream(0, "grid_world"),
        }
    }

    /// Side length of the grid.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Move the goal (takes effect immediately; the schedule calls it between episodes).
    pub fn set_goal(&mut self, goal: Corner) {
        self.goal = goal.cell(self.size);
    }

    /// The goal cell.
    pub fn goal(&self) -> (usize, usize) {
        self.goal
    }

    /// The agent's cell.
    pub fn position(&self) -> (usize, usize) {
        self.pos
    }

    /// Number of states, `size²`.
    pub fn n_states(&self) -> usize {
        self.size * self.size
    }

    /// The observation (state index) of a cell.
    pub fn index(&self, (x, y): (usize, usize)) -> usize {
        y * self.size + x
    }

    /// The random stream (for checkpoints).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replace the random stream (checkpoint restore).
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }

    /// Put the agent in a cell (checkpoint restore, tests).
    pub fn set_position(&mut self, pos: (usize, usize)) {
        assert!(pos.0 < self.size && pos.1 < self.size, "cell off the grid");
        self.pos = pos;
    }
}

impl Env for GridWorld {
    type Obs = usize;
    type Action = usize;

    fn observation_space(&self) -> Space {
        Space::Discrete(self.n_states())
    }

    fn action_space(&self) -> Space {
        Space::Discrete(N_ACTIONS)
    }

    fn reset(&mut self, seed: Option<u64>) -> usize {
        if let Some(seed) = seed {
            self.rng = crate::rng::stream(seed, "grid_world");
        }
        self.pos = (
            self.rng.random_range(0..self.size),
            self.rng.random_range(0..self.size),
        );
        self.index(self.pos)
    }

    fn step(&mut self, action: &usize) -> Step<usize> {
        let (x, y) = self.pos;
        let m = self.size - 1;
        let mut reward = 0.0;
        let mut terminated = false;
        match *action {
            0 => self.pos = (x, (y + 1).min(m)),
            1 => self.pos = (x, y.saturating_sub(1)),
            2 => self.pos = (x.saturating_sub(1), y),
            3 => self.pos = ((x + 1).min(m), y),
            PICK_UP => {
                if self.pos == self.goal {
                    reward = self.pickup_reward;
                    terminated = true;
                }
            }
            a => panic!("grid world action {a} out of 0..{N_ACTIONS}"),
        }
        Step {
            obs: self.index(self.pos),
            reward,
            terminated,
            truncated: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::TimeLimit;

    #[test]
    fn moves_stay_on_the_grid() {
        let mut env = GridWorld::new(10, Corner::UpperRight, 10.0);
        env.reset(Some(1));
        env.set_position((0, 0));
        assert_eq!(env.step(&1).obs, 0); // down at the bottom edge
        assert_eq!(env.step(&2).obs, 0); // left at the left edge
        assert_eq!(env.step(&0).obs, 10); // up
        assert_eq!(env.step(&3).obs, 11); // right
        env.set_position((9, 9));
        assert_eq!(env.step(&0).obs, 99);
        assert_eq!(env.step(&3).obs, 99);
    }

    #[test]
    fn pick_up_only_pays_at_the_goal() {
        let mut env = GridWorld::new(10, Corner::UpperRight, 10.0);
        env.reset(Some(1));
        env.set_position((8, 9));
        let s = env.step(&PICK_UP);
        assert_eq!((s.reward, s.terminated), (0.0, false));
        env.step(&3);
        let s = env.step(&PICK_UP);
        assert_eq!((s.reward, s.terminated, s.obs), (10.0, true, 99));
        env.set_goal(Corner::LowerLeft);
        env.set_position((9, 9));
        assert!(!env.step(&PICK_UP).terminated);
    }

    #[test]
    fn starts_are_uniform_and_seeded() {
        let mut env = GridWorld::new(10, Corner::UpperRight, 10.0);
        let first = env.reset(Some(3));
        let mut counts = [0usize; 100];
        counts[first] += 1;
        for _ in 1..100_000 {
            counts[env.reset(None)] += 1;
        }
        let (min, max) = (counts.iter().min().unwrap(), counts.iter().max().unwrap());
        assert!(*min > 850 && *max < 1150, "start counts {min}..{max}");
        assert_eq!(env.reset(Some(3)), first);
    }

    #[test]
    fn time_limit_truncates() {
        let mut env = TimeLimit::new(GridWorld::new(10, Corner::UpperRight, 10.0), 3);
        env.reset(Some(0));
        env.inner_mut().set_position((0, 0));
        assert!(!env.step(&1).done());
        assert!(!env.step(&1).done());
        let s = env.step(&1);
        assert!(s.truncated && !s.terminated);
    }
}
