//! CartPole-v1 (§3.3.2), ported rule for rule from Gymnasium 1.4.0's `CartPoleEnv`, and the
//! thesis' CartPoleLong (§3.7.2).
//!
//! - State `(x, ẋ, θ, θ̇)` in f64, as the reference keeps it. The observation is that state
//!   rounded to f32 (the reference returns a float32 array), stored as `Vec<f64>`.
//! - Actions (`Discrete(2)`): 0 pushes the cart left with force `-force_mag`, 1 pushes it right
//!   with `+force_mag`; any other action panics (the reference asserts).
//! - Dynamics: the frictionless equations of Florian's note that the reference cites, with
//!   Gymnasium's constants — gravity 9.8, cart mass 1.0, pole mass 0.1, pole *half*-length 0.5,
//!   force 10, `tau` 0.02 s — and the explicit Euler integrator (positions advance with the old
//!   velocities). Every expression is evaluated in
//!   the reference's order so that the f64 state matches it bit for bit (the golden test
//!   `tests/golden_envs.rs` checks this against Gymnasium itself).
//! - Termination: `x < -2.4`, `x > 2.4`, `θ < -12°` or `θ > 12°`, with 12° computed as the
//!   reference does, `12 · 2π / 360` rad.
//! - Reward: 1 for every step, the terminating step included. Stepping on after termination
//!   (undefined behaviour in Gymnasium, which only warns) keeps simulating and pays 0 while the
//!   state stays out of bounds, exactly as Gymnasium 1.x's `steps_beyond_terminated` logic does;
//!   [`Env::reset`] clears it.
//! - Start: each state variable uniform in `[-0.05, 0.05)` from this environment's own random
//!   stream (`rng::stream(seed, "cart_pole")`). Gymnasium draws from numpy's generator, whose
//!   stream we do not reproduce; the golden tests set the start state explicitly with
//!   [`CartPole::set_state`] instead.
//! - Episode limit: 500 steps ([`MAX_STEPS`]), applied by wrapping in [`TimeLimit`]
//!   ([`CartPole::with_time_limit`]), as `gymnasium.make("CartPole-v1")` does.
//! - Knobs: gravity, the masses, the pole half-length and the force are typed setters that take
//!   effect at the next step, so a schedule can change them mid-episode. Derived quantities
//!   (total mass `m_c + m_p`, `polemass_length = m_p · l`) are recomputed from the knobs at every
//!   step, with the reference's arithmetic. (Gymnasium computes them once in `__init__`, so
//!   assigning `env.unwrapped.length` in Python leaves a stale `polemass_length`; we do not copy
//!   that quirk — set both there to compare.)
//!
//! **CartPoleLong** ([`CartPole::long`]): the thesis doubles the pole length. Decision: the
//! half-length goes from 0.5 to 1.0 ([`LONG_HALF_LENGTH`]) and `polemass_length` follows it
//! (0.05 → 0.1), i.e. a physically consistent pole twice as long with the same mass; everything
//! else, including the 500-step limit, is CartPole-v1's.

use std::f64::consts::PI;

use rand::Rng as _;

use super::{Env, Space, Step, TimeLimit};
use crate::rng::Rng;

/// Gymnasium's step limit for CartPole-v1 (the `TimeLimit` that `make` adds).
pub const MAX_STEPS: u64 = 500;
/// Gravity, m/s².
pub const GRAVITY: f64 = 9.8;
/// Cart mass, kg.
pub const MASS_CART: f64 = 1.0;
/// Pole mass, kg.
pub const MASS_POLE: f64 = 0.1;
/// Half the pole's length, m (Gymnasium's `length`).
pub const HALF_LENGTH: f64 = 0.5;
/// CartPoleLong's half-length: the pole doubled (§3.7.2).
pub const LONG_HALF_LENGTH: f64 = 1.0;
/// Magnitude of the push, N.
pub const FORCE_MAG: f64 = 10.0;
/// Seconds per step.
pub const TAU: f64 = 0.02;
/// The episode ends when `|x|` exceeds this, m.
pub const X_THRESHOLD: f64 = 2.4;
/// Half-width of the start distribution of every state variable.
pub const START_BOUND: f64 = 0.05;

/// The episode ends when `|θ|` exceeds this: 12°, computed as the reference does.
pub fn theta_threshold() -> f64 {
    12.0 * 2.0 * PI / 360.0
}

/// Name of this environment's random stream (see [`crate::rng::stream`]).
const STREAM: &str = "cart_pole";

/// The cart-pole system (see the module docs).
#[derive(Debug, Clone)]
pub struct CartPole {
    gravity: f64,
    mass_cart: f64,
    mass_pole: f64,
    half_length: f64,
    force_mag: f64,
    state: [f64; 4],
    /// Gymnasium's `steps_beyond_terminated`: `None` until the step that terminates.
    steps_beyond_terminated: Option<u64>,
    rng: Rng,
}

impl Default for CartPole {
    fn default() -> Self {
        Self::new()
    }
}

impl CartPole {
    /// CartPole-v1 with Gymnasium's constants. Call [`Env::reset`] before stepping (the state is
    /// all zeros until then).
    pub fn new() -> Self {
        Self {
            gravity: GRAVITY,
            mass_cart: MASS_CART,
            mass_pole: MASS_POLE,
            half_length: HALF_LENGTH,
            force_mag: FORCE_MAG,
            state: [0.0; 4],
            steps_beyond_terminated: None,
            rng: crate::rng::stream(0, STREAM),
        }
    }

    /// CartPoleLong (§3.7.2): CartPole-v1 with the pole doubled, half-length
    /// [`LONG_HALF_LENGTH`].
    pub fn long() -> Self {
        let mut env = Self::new();
        env.set_half_length(LONG_HALF_LENGTH);
        env
    }

    /// This environment inside the standard [`TimeLimit`] of [`MAX_STEPS`] steps.
    pub fn with_time_limit(self) -> TimeLimit<Self> {
        TimeLimit::new(self, MAX_STEPS)
    }

    /// Gravity, m/s².
    pub fn gravity(&self) -> f64 {
        self.gravity
    }

    /// Change gravity (from the next step on).
    pub fn set_gravity(&mut self, gravity: f64) {
        self.gravity = gravity;
    }

    /// Cart mass, kg.
    pub fn mass_cart(&self) -> f64 {
        self.mass_cart
    }

    /// Change the cart mass (from the next step on).
    pub fn set_mass_cart(&mut self, mass: f64) {
        self.mass_cart = mass;
    }

    /// Pole mass, kg.
    pub fn mass_pole(&self) -> f64 {
        self.mass_pole
    }

    /// Change the pole mass (from the next step on).
    pub fn set_mass_pole(&mut self, mass: f64) {
        self.mass_pole = mass;
    }

    /// Half the pole's length, m (Gymnasium's `length`).
    pub fn half_length(&self) -> f64 {
        self.half_length
    }

    /// Change the pole's half-length (from the next step on); `polemass_length` follows.
    pub fn set_half_length(&mut self, half_length: f64) {
        self.half_length = half_length;
    }

    /// Magnitude of the push, N.
    pub fn force_mag(&self) -> f64 {
        self.force_mag
    }

    /// Change the magnitude of the push (from the next step on).
    pub fn set_force_mag(&mut self, force_mag: f64) {
        self.force_mag = force_mag;
    }

    /// The state `[x, ẋ, θ, θ̇]` in full precision.
    pub fn state(&self) -> [f64; 4] {
        self.state
    }

    /// Overwrite the state `[x, ẋ, θ, θ̇]` (tests, checkpoint restore); like assigning
    /// `env.unwrapped.state` in Gymnasium, it leaves the termination bookkeeping alone, so call
    /// it after [`Env::reset`]. Returns the matching observation.
    pub fn set_state(&mut self, state: [f64; 4]) -> Vec<f64> {
        self.state = state;
        self.obs()
    }

    /// The random stream (for checkpoints).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replace the random stream (checkpoint restore).
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }

    /// The observation: the state rounded to f32, as the reference returns it.
    fn obs(&self) -> Vec<f64> {
        self.state.iter().map(|&v| f64::from(v as f32)).collect()
    }

    /// Whether a state is out of bounds (the reference's termination test, comparisons and
    /// all: a NaN state is *not* out of bounds, as in Python, which `!range.contains` would
    /// change).
    #[allow(clippy::manual_range_contains)]
    fn out_of_bounds(&self) -> bool {
        let [x, _, theta, _] = self.state;
        let thr = theta_threshold();
        x < -X_THRESHOLD || x > X_THRESHOLD || theta < -thr || theta > thr
    }
}

impl Env for CartPole {
    type Obs = Vec<f64>;
    type Action = usize;

    /// `Box`: `±[4.8, ∞, 24°, ∞]` as float32, the reference's bounds.
    fn observation_space(&self) -> Space {
        let high = [
            X_THRESHOLD * 2.0,
            f64::INFINITY,
            theta_threshold() * 2.0,
            f64::INFINITY,
        ]
        .map(|v| f64::from(v as f32));
        Space::Box {
            low: high.iter().map(|v| -v).collect(),
            high: high.to_vec(),
        }
    }

    fn action_space(&self) -> Space {
        Space::Discrete(2)
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f64> {
        if let Some(seed) = seed {
            self.rng = crate::rng::stream(seed, STREAM);
        }
        for v in &mut self.state {
            *v = self.rng.random_range(-START_BOUND..START_BOUND);
        }
        self.steps_beyond_terminated = None;
        self.obs()
    }

    fn step(&mut self, action: &usize) -> Step<Vec<f64>> {
        let force = match *action {
            0 => -self.force_mag,
            1 => self.force_mag,
            a => panic!("cart-pole action {a} out of 0..2"),
        };
        let [x, x_dot, theta, theta_dot] = self.state;
        let total_mass = self.mass_pole + self.mass_cart;
        let polemass_length = self.mass_pole * self.half_length;
        let (sin, cos) = (theta.sin(), theta.cos());
        // Same association as the reference, term by term (no fused multiply-adds in Rust).
        let temp = (force + polemass_length * (theta_dot * theta_dot) * sin) / total_mass;
        let theta_acc = (self.gravity * sin - cos * temp)
            / (self.half_length * (4.0 / 3.0 - self.mass_pole * (cos * cos) / total_mass));
        let x_acc = temp - polemass_length * theta_acc * cos / total_mass;
        // Explicit Euler: positions move with the old velocities.
        self.state = [
            x + TAU * x_dot,
            x_dot + TAU * x_acc,
            theta + TAU * theta_dot,
            theta_dot + TAU * theta_acc,
        ];
        let terminated = self.out_of_bounds();
        let reward = if !terminated {
            1.0
        } else if let Some(n) = self.steps_beyond_terminated.as_mut() {
            *n += 1;
            0.0
        } else {
            self.steps_beyond_terminated = Some(0);
            1.0
        };
        Step {
            obs: self.obs(),
            reward,
            terminated,
            truncated: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threshold_is_twelve_degrees() {
        assert!((theta_threshold() - 12f64.to_radians()).abs() < 1e-15);
        assert_eq!(theta_threshold(), 0.20943951023931953);
    }

    #[test]
    fn starts_are_small_seeded_and_f32() {
        let mut env = CartPole::new();
        let first = env.reset(Some(5));
        for _ in 0..1000 {
            let obs = env.reset(None);
            assert!(obs.iter().all(|v| v.abs() <= f64::from(START_BOUND as f32)));
            assert!(obs.iter().all(|&v| f64::from(v as f32) == v));
            assert!(env.state().iter().all(|v| v.abs() < START_BOUND));
        }
        assert_eq!(env.reset(Some(5)), first);
    }

    #[test]
    fn pushes_accelerate_the_cart_and_tip_the_pole_the_other_way() {
        let mut env = CartPole::new();
        env.reset(Some(0));
        env.set_state([0.0; 4]);
        env.step(&1);
        let [_, x_dot, _, theta_dot] = env.state();
        assert!(x_dot > 0.0 && theta_dot < 0.0, "{:?}", env.state());
        env.set_state([0.0; 4]);
        env.step(&0);
        let [_, x_dot, _, theta_dot] = env.state();
        assert!(x_dot < 0.0 && theta_dot > 0.0);
        // Euler: the first step from rest leaves the positions where they were.
        assert_eq!(env.state()[0], 0.0);
        assert_eq!(env.state()[2], 0.0);
    }

    #[test]
    fn one_step_by_hand() {
        // From rest, pushing right: temp = 10/1.1, θ̈ = -temp / (0.5 (4/3 - 0.1/1.1)).
        let mut env = CartPole::new();
        env.reset(Some(0));
        env.set_state([0.0; 4]);
        env.step(&1);
        let temp = 10.0 / 1.1;
        let theta_acc = (0.0 - temp) / (0.5 * (4.0 / 3.0 - 0.1 / 1.1));
        let x_acc = temp - 0.05 * theta_acc / 1.1;
        assert_eq!(env.state(), [0.0, 0.02 * x_acc, 0.0, 0.02 * theta_acc]);
    }

    #[test]
    fn terminates_past_each_threshold_paying_one() {
        let thr = theta_threshold();
        for (state, expect) in [
            ([2.39, 0.0, 0.0, 0.0], false),
            ([2.41, 0.0, 0.0, 0.0], true),
            ([-2.41, 0.0, 0.0, 0.0], true),
            ([0.0, 0.0, thr - 1e-3, 0.0], false),
            ([0.0, 0.0, thr + 1e-3, 0.0], true),
            ([0.0, 0.0, -thr - 1e-3, 0.0], true),
        ] {
            let mut env = CartPole::new();
            env.reset(Some(0));
            env.set_state(state);
            // A step with zero velocities moves no position (Euler), so the test is on `state`.
            let s = env.step(&1);
            assert_eq!(s.terminated, expect, "{state:?}");
            assert_eq!(s.reward, 1.0);
            assert!(!s.truncated);
        }
    }

    #[test]
    fn steps_after_termination_pay_zero_until_reset() {
        let mut env = CartPole::new();
        env.reset(Some(0));
        env.set_state([2.5, 0.0, 0.0, 0.0]);
        assert_eq!(env.step(&0).reward, 1.0);
        let s = env.step(&0);
        assert!(s.terminated);
        assert_eq!(s.reward, 0.0);
        assert_eq!(env.step(&0).reward, 0.0);
        env.reset(None);
        env.set_state([2.5, 0.0, 0.0, 0.0]);
        assert_eq!(env.step(&0).reward, 1.0);
    }

    #[test]
    fn random_play_falls_within_a_few_dozen_steps() {
        let mut env = CartPole::new().with_time_limit();
        let mut rng = crate::rng::stream(1, "test");
        env.reset(Some(1));
        let mut lengths = Vec::new();
        let mut n = 0;
        while lengths.len() < 200 {
            n += 1;
            let s = env.step(&rng.random_range(0..2));
            if s.done() {
                assert!(s.terminated);
                lengths.push(n);
                n = 0;
                env.reset(None);
            }
        }
        let mean = lengths.iter().sum::<usize>() as f64 / lengths.len() as f64;
        assert!((15.0..35.0).contains(&mean), "mean random episode {mean}");
    }

    #[test]
    fn truncates_at_500_when_balanced() {
        // A simple controller on the pole angle and angular velocity balances for 500 steps.
        let mut env = CartPole::new().with_time_limit();
        let mut obs = env.reset(Some(2));
        for t in 1..=MAX_STEPS {
            let a = usize::from(obs[2] + 0.5 * obs[3] > 0.0);
            let s = env.step(&a);
            assert!(!s.terminated, "fell at step {t}");
            assert_eq!(s.truncated, t == MAX_STEPS);
            obs = s.obs;
        }
    }

    #[test]
    fn long_pole_falls_slower() {
        let tilt = [0.0, 0.0, 0.1, 0.0];
        let mut short = CartPole::new();
        let mut long = CartPole::long();
        assert_eq!(long.half_length(), 2.0 * short.half_length());
        short.reset(Some(0));
        long.reset(Some(0));
        short.set_state(tilt);
        long.set_state(tilt);
        short.step(&0);
        long.step(&0);
        assert!(long.state()[3] > 0.0 && long.state()[3] < short.state()[3]);
    }

    #[test]
    #[should_panic(expected = "out of 0..2")]
    fn bad_action_panics() {
        let mut env = CartPole::new();
        env.reset(Some(0));
        env.step(&2);
    }

    #[test]
    fn spaces() {
        let env = CartPole::new();
        assert_eq!(env.action_space(), Space::Discrete(2));
        let Space::Box { low, high } = env.observation_space() else {
            panic!("box expected")
        };
        assert_eq!(high[0], f64::from(4.8f32));
        assert_eq!(high[1], f64::INFINITY);
        assert_eq!(low[2], -high[2]);
    }
}
