//! Pendulum-v1, ported rule for rule from Gymnasium 1.4.0's `PendulumEnv` (the swing-up task
//! of chapters 4–5, with gravity as the knob that non-stationary schedules turn).
//!
//! - State `(θ, θ̇)` in f64 (θ = 0 upright, unbounded: it is not wrapped). The observation is
//!   `[cos θ, sin θ, θ̇]` rounded to f32, as the reference returns a float32 array, stored as
//!   `Vec<f64>`.
//! - Action (`Box([-2], [2])`): the torque `u`, a one-element `Vec<f64>`; it is clipped to
//!   `[-max_torque, max_torque]` first (a NaN stays NaN, as with `np.clip`), and a vector of any
//!   other length panics.
//! - Cost, from the state *before* the step and the clipped torque:
//!   `normalize(θ)² + 0.1 θ̇² + 0.001 u²`, with `normalize(θ) = ((θ + π) mod 2π) − π` and `mod`
//!   Python's floored modulo (result takes the divisor's sign). Reward = −cost.
//! - Dynamics (semi-implicit Euler, `dt` 0.05, mass 1, length 1, gravity `g`):
//!   `θ̇' = clip(θ̇ + (3g/(2l) sin θ + 3/(m l²) u) dt, −8, 8)`, then `θ' = θ + θ̇' dt` — the
//!   velocity is clipped *before* it moves the angle, as in the reference. Every expression is
//!   evaluated in the reference's order, so the state matches Gymnasium bit for bit
//!   (`tests/golden_envs.rs`).
//! - Precision decision: all arithmetic is f64, which is what the reference does when it is
//!   given a float64 action (the golden data are made that way). Given a *float32* action,
//!   numpy 2 keeps `u²` and `3/(m l²) · u` in float32 (NEP 50), so results differ from ours in
//!   the last bits of those terms; we do not model that.
//! - Never terminates; the episode limit is 200 steps ([`MAX_STEPS`]) through [`TimeLimit`]
//!   ([`Pendulum::with_time_limit`]), as `gymnasium.make("Pendulum-v1")` does.
//! - Start: `θ ~ U[-π, π)`, `θ̇ ~ U[-1, 1)` from this environment's own random stream
//!   (`rng::stream(seed, "pendulum")`); the reference draws from numpy's generator, which we do
//!   not reproduce, so the golden tests set the state with [`Pendulum::set_state`].
//! - Knobs: gravity `g` (default 10.0, the reference's constructor argument), mass and length;
//!   typed setters that take effect at the next step.

use std::f64::consts::PI;

use rand::Rng as _;

use super::{Env, Space, Step, TimeLimit};
use crate::rng::Rng;

/// Gymnasium's step limit for Pendulum-v1.
pub const MAX_STEPS: u64 = 200;
/// Default gravity, m/s² (the reference's `g=10.0`).
pub const DEFAULT_GRAVITY: f64 = 10.0;
/// Largest angular speed, rad/s.
pub const MAX_SPEED: f64 = 8.0;
/// Largest torque.
pub const MAX_TORQUE: f64 = 2.0;
/// Seconds per step.
pub const DT: f64 = 0.05;
/// Default mass.
pub const MASS: f64 = 1.0;
/// Default length.
pub const LENGTH: f64 = 1.0;

/// Name of this environment's random stream.
const STREAM: &str = "pendulum";

/// `((x + π) mod 2π) − π` with Python's floored modulo: the angle mapped into `[-π, π)`.
pub fn angle_normalize(x: f64) -> f64 {
    py_mod(x + PI, 2.0 * PI) - PI
}

/// Python's (and numpy's) float modulo: `fmod`, moved into the divisor's sign.
fn py_mod(a: f64, b: f64) -> f64 {
    let m = a % b;
    if m != 0.0 {
        if (b < 0.0) != (m < 0.0) { m + b } else { m }
    } else {
        0.0f64.copysign(b)
    }
}

/// The inverted pendulum (see the module docs).
#[derive(Debug, Clone)]
pub struct Pendulum {
    g: f64,
    m: f64,
    l: f64,
    theta: f64,
    theta_dot: f64,
    rng: Rng,
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new(DEFAULT_GRAVITY)
    }
}

impl Pendulum {
    /// Pendulum-v1 with gravity `g` (Gymnasium's default is [`DEFAULT_GRAVITY`]). Call
    /// [`Env::reset`] before stepping (the state is zero until then).
    pub fn new(g: f64) -> Self {
        Self {
            g,
            m: MASS,
            l: LENGTH,
            theta: 0.0,
            theta_dot: 0.0,
            rng: crate::rng::stream(0, STREAM),
        }
    }

    /// This environment inside the standard [`TimeLimit`] of [`MAX_STEPS`] steps.
    pub fn with_time_limit(self) -> TimeLimit<Self> {
        TimeLimit::new(self, MAX_STEPS)
    }

    /// Gravity.
    pub fn gravity(&self) -> f64 {
        self.g
    }

    /// Change gravity (from the next step on).
    pub fn set_gravity(&mut self, g: f64) {
        self.g = g;
    }

    /// Mass of the pendulum.
    pub fn mass(&self) -> f64 {
        self.m
    }

    /// Change the mass (from the next step on).
    pub fn set_mass(&mut self, m: f64) {
        self.m = m;
    }

    /// Length of the pendulum.
    pub fn length(&self) -> f64 {
        self.l
    }

    /// Change the length (from the next step on).
    pub fn set_length(&mut self, l: f64) {
        self.l = l;
    }

    /// The state `(θ, θ̇)` in full precision.
    pub fn state(&self) -> (f64, f64) {
        (self.theta, self.theta_dot)
    }

    /// Overwrite the state (tests, checkpoint restore); returns the matching observation.
    pub fn set_state(&mut self, theta: f64, theta_dot: f64) -> Vec<f64> {
        self.theta = theta;
        self.theta_dot = theta_dot;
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

    fn obs(&self) -> Vec<f64> {
        [self.theta.cos(), self.theta.sin(), self.theta_dot]
            .iter()
            .map(|&v| f64::from(v as f32))
            .collect()
    }
}

impl Env for Pendulum {
    type Obs = Vec<f64>;
    type Action = Vec<f64>;

    /// `Box`: `[-1, -1, -8]` to `[1, 1, 8]`.
    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![-1.0, -1.0, -MAX_SPEED],
            high: vec![1.0, 1.0, MAX_SPEED],
        }
    }

    /// `Box`: `[-2]` to `[2]`.
    fn action_space(&self) -> Space {
        Space::Box {
            low: vec![-MAX_TORQUE],
            high: vec![MAX_TORQUE],
        }
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f64> {
        if let Some(seed) = seed {
            self.rng = crate::rng::stream(seed, STREAM);
        }
        self.theta = self.rng.random_range(-PI..PI);
        self.theta_dot = self.rng.random_range(-1.0..1.0);
        self.obs()
    }

    fn step(&mut self, action: &Vec<f64>) -> Step<Vec<f64>> {
        assert_eq!(
            action.len(),
            1,
            "pendulum action must have 1 element, got {}",
            action.len()
        );
        let (th, thdot) = (self.theta, self.theta_dot);
        let (g, m, l) = (self.g, self.m, self.l);
        let u = action[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        let an = angle_normalize(th);
        let cost = an * an + 0.1 * (thdot * thdot) + 0.001 * (u * u);
        let new_thdot = thdot + (3.0 * g / (2.0 * l) * th.sin() + 3.0 / (m * (l * l)) * u) * DT;
        let new_thdot = new_thdot.clamp(-MAX_SPEED, MAX_SPEED);
        self.theta = th + new_thdot * DT;
        self.theta_dot = new_thdot;
        Step {
            obs: self.obs(),
            reward: -cost,
            terminated: false,
            truncated: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_matches_python_modulo() {
        // Values printed by Python 3: ((x + pi) % (2*pi)) - pi.
        assert_eq!(angle_normalize(0.0), 0.0);
        assert_eq!(angle_normalize(PI), -PI);
        assert_eq!(angle_normalize(-PI), -PI);
        assert!((angle_normalize(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15);
        assert!((angle_normalize(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-15);
        assert_eq!(py_mod(-1.0, 3.0), 2.0);
        assert_eq!(py_mod(1.0, -3.0), -2.0);
        assert_eq!(py_mod(-6.0, 3.0), 0.0);
        assert!(py_mod(-6.0, 3.0).is_sign_positive());
        for k in -20..20 {
            let x = 0.37 * f64::from(k);
            let n = angle_normalize(x);
            assert!((-PI..PI).contains(&n), "{x} -> {n}");
        }
    }

    #[test]
    fn torque_is_clipped_before_cost_and_dynamics() {
        let mut a = Pendulum::default();
        let mut b = Pendulum::default();
        a.set_state(0.0, 0.0);
        b.set_state(0.0, 0.0);
        let sa = a.step(&vec![5.0]);
        let sb = b.step(&vec![2.0]);
        assert_eq!(sa, sb);
        // At rest upright, cost is 0.001 u² with u = 2, and θ̇' = 3 u dt.
        assert_eq!(sa.reward, -0.004);
        assert_eq!(a.state().1, 3.0 * 2.0 * DT);
    }

    #[test]
    fn speed_is_clipped_before_the_angle_moves() {
        let mut env = Pendulum::default();
        env.set_state(PI / 2.0, 7.9);
        env.step(&vec![2.0]);
        let (th, thdot) = env.state();
        assert_eq!(thdot, MAX_SPEED);
        assert_eq!(th, PI / 2.0 + MAX_SPEED * DT);
        env.set_state(-PI / 2.0, -7.9);
        env.step(&vec![-2.0]);
        assert_eq!(env.state().1, -MAX_SPEED);
    }

    #[test]
    fn cost_uses_the_normalized_angle_of_the_old_state() {
        let mut env = Pendulum::default();
        env.set_state(2.0 * PI + 0.5, 1.0);
        let s = env.step(&vec![0.0]);
        let an = angle_normalize(2.0 * PI + 0.5);
        assert!((an - 0.5).abs() < 1e-12);
        assert_eq!(s.reward, -(an * an + 0.1));
        assert!(!s.terminated && !s.truncated);
    }

    #[test]
    fn gravity_pulls_harder_when_larger() {
        let mut weak = Pendulum::new(7.0);
        let mut strong = Pendulum::new(7.0);
        strong.set_gravity(12.5);
        weak.set_state(0.3, 0.0);
        strong.set_state(0.3, 0.0);
        weak.step(&vec![0.0]);
        strong.step(&vec![0.0]);
        let expect = |g: f64| 3.0 * g / 2.0 * 0.3f64.sin() * DT;
        assert_eq!(weak.state().1, expect(7.0));
        assert_eq!(strong.state().1, expect(12.5));
    }

    #[test]
    fn observation_is_cos_sin_speed_in_f32() {
        let mut env = Pendulum::default();
        let obs = env.set_state(1.0, -0.5);
        assert_eq!(
            obs,
            vec![
                f64::from(1f64.cos() as f32),
                f64::from(1f64.sin() as f32),
                -0.5
            ]
        );
    }

    #[test]
    fn starts_are_uniform_and_seeded() {
        let mut env = Pendulum::default();
        let first = env.reset(Some(4));
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        for _ in 0..10_000 {
            env.reset(None);
            let (th, thdot) = env.state();
            assert!((-PI..PI).contains(&th) && (-1.0..1.0).contains(&thdot));
            lo = lo.min(th);
            hi = hi.max(th);
        }
        assert!(lo < -3.1 && hi > 3.1);
        assert_eq!(env.reset(Some(4)), first);
    }

    #[test]
    fn truncates_at_200() {
        let mut env = Pendulum::default().with_time_limit();
        env.reset(Some(0));
        for t in 1..=MAX_STEPS {
            let s = env.step(&vec![0.0]);
            assert!(!s.terminated);
            assert_eq!(s.truncated, t == MAX_STEPS);
        }
    }

    #[test]
    #[should_panic(expected = "1 element")]
    fn wrong_action_length_panics() {
        Pendulum::default().step(&vec![0.0, 1.0]);
    }
}
