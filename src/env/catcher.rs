//! Catcher (§3.3.2), ported rule for rule from the PyGame Learning Environment's (PLE)
//! `ple/games/catcher.py` as driven by PLE's `PLE.act` with its defaults (`fps=30`,
//! `frame_skip=1`, `num_steps=1`, `force_fps=True`), on pygame 2's integer rectangles.
//!
//! A paddle at the bottom of a `width × height` screen (64 × 64 here, PLE's default) moves left
//! and right to catch a fruit that falls from a random place above the top edge.
//!
//! - Sizes, derived from the screen as PLE does (numpy's `round`, halves to even):
//!   fruit `round(0.06 h)` square (4 px), paddle `round(0.2 w) × round(0.04 h)` (13 × 3 px).
//!   Speeds: paddle push `0.021 w` px per frame (1.344), fruit `0.00095 h` px per ms (0.0608)
//!   times the frame time `dt = 1000/fps` ms (33.3̅), i.e. ≈ 2.03 px per frame.
//! - Positions are the centres of pygame `Rect`s, which are integers: every assigned centre is
//!   rounded half away from zero (what pygame 2.6 does with a float, checked; pygame 1.x is
//!   reported to truncate, which would change the game). A
//!   rectangle's corner is `centre − size / 2` (integer division). The paddle's centre starts at
//!   `round(w/2 − pw/2) = 26`, `y = h − ph − 3 = 58`, at rest.
//! - Fruit spawn: centre `x` uniform over `range(2s, w − 2s, s)` = {8, 12, …, 52} and `y = −k`,
//!   `k` uniform over `range(s, h/2, s)` = {4, 8, …, 28}, drawn from this environment's own
//!   random stream (`rng::stream(seed, "catcher")`) where PLE uses numpy's `RandomState`.
//! - Actions (`Discrete(2)`): 0 = PLE's "left" (key `a`, index 0 of PLE's action set),
//!   1 = "right" (key `d`, index 1). PLE's third action, NOOP, is left out so that Catcher shares
//!   CartPole's action space (the thesis trains both on one network); any other action panics.
//! - One step = one PLE frame, in PLE's order:
//!   1. a fruit whose centre is at or below the bottom (`y ≥ h`) is missed: reward −1, one life
//!      lost, a new fruit spawns;
//!   2. a fruit whose rectangle overlaps the paddle's (pygame's `colliderect`: strict overlap)
//!      is caught: reward +1, a new fruit spawns;
//!   3. the paddle moves: `v ← 0.9 (v ± 0.021 w)`, `x' = x + v`; if `x' ≤ 0` then `x' = 0` and
//!      `v = 0`; if `x' + pw ≥ w` then `x' = w − pw` and `v = 0` (these bounds are on the
//!      *centre*, as in PLE, so half the paddle can leave the screen on the left while on the
//!      right it stops at centre 51, 6 px short of the wall);
//!      the centre becomes `round(x')`. The push does not scale with `dt`;
//!   4. the fruit falls: `y ← round(y + 0.00095 h · dt)` (+2 px per frame at 64 × 64).
//!   5. with no lives left the game is over: `terminated`. PLE adds its `loss` reward (−5 by
//!      default) on that step; the thesis states only +1 / −1, so ours defaults to 0
//!      ([`Catcher::set_loss_reward`] restores PLE's). Steps after the game is over change
//!      nothing and pay 0, as `PLE.act` does.
//! - Reward: PLE pays the change in score; the score only moves by the integer-valued events
//!   above, so summing the events is exact. The catch and miss rewards are PLE's ±1.
//! - Observation (`Box`, 4 numbers): PLE's `getGameState()` in its order — paddle centre `x`,
//!   paddle velocity, fruit centre `x`, fruit centre `y` (`y` grows downwards).
//! - Lives: PLE's default of 3 ([`INIT_LIVES`]; the thesis is silent, and its author's script
//!   plays `Catcher(init_lives=1)`, where the first miss ends the game:
//!   [`Catcher::set_init_lives`]); episodes are also cut at 500 steps ([`MAX_STEPS`], the
//!   thesis' episode length) by [`TimeLimit`] ([`Catcher::with_time_limit`]).
//!
//! The golden test (`tests/golden_envs.rs`, data from PLE itself by
//! `scripts/golden/make_catcher.py`) replays PLE trajectories step for step. A paddle that
//! always heads for the fruit catches every one: 13 to 15 fruit in 500 steps (depending on the
//! spawn heights; ≈ 13.5 on average), the "max reward about 14" of §3.3.2 (unit test below).

use rand::Rng as _;

use super::{Env, Space, Step, TimeLimit};
use crate::rng::Rng;

/// The thesis' episode length for Catcher.
pub const MAX_STEPS: u64 = 500;
/// PLE's default screen side, px.
pub const SIZE: u32 = 64;
/// PLE's default number of lives.
pub const INIT_LIVES: u32 = 3;
/// PLE's default frame rate: each step advances `1000 / FPS` ms.
pub const FPS: f64 = 30.0;
/// Move left.
pub const LEFT: usize = 0;
/// Move right.
pub const RIGHT: usize = 1;

/// Name of this environment's random stream.
const STREAM: &str = "catcher";

/// numpy's `np.round(percent * x).astype(int)`: rounds halves to even.
fn percent_round_int(size: u32, percent: f64) -> i64 {
    (f64::from(size) * percent).round_ties_even() as i64
}

/// pygame 2's conversion of a float coordinate to a `Rect` integer: half away from zero.
fn rect_round(v: f64) -> i64 {
    v.round() as i64
}

/// The Catcher game (see the module docs).
#[derive(Debug, Clone)]
pub struct Catcher {
    width: i64,
    height: i64,
    init_lives: u32,
    fruit_size: i64,
    /// px per ms.
    fruit_fall_speed: f64,
    /// Velocity added per frame by a push, px per frame.
    player_speed: f64,
    paddle_width: i64,
    paddle_height: i64,
    /// Milliseconds per frame.
    dt: f64,
    catch_reward: f64,
    miss_reward: f64,
    loss_reward: f64,
    paddle_x: i64,
    paddle_y: i64,
    paddle_vel: f64,
    fruit_x: i64,
    fruit_y: i64,
    lives: u32,
    rng: Rng,
}

impl Default for Catcher {
    fn default() -> Self {
        Self::new()
    }
}

impl Catcher {
    /// The thesis' Catcher: 64 × 64, PLE's 3 lives, 30 frames per second.
    pub fn new() -> Self {
        Self::with_size(SIZE, SIZE)
    }

    /// A `width × height` screen (PLE's constructor arguments), 3 lives, 30 frames per second;
    /// sizes and speeds are derived as PLE derives them. Panics on a screen too small for the
    /// game (under 16 px a side).
    pub fn with_size(width: u32, height: u32) -> Self {
        assert!(
            width >= 16 && height >= 16,
            "catcher screen {width}×{height} too small (16 px a side at least)"
        );
        let mut env = Self {
            width: i64::from(width),
            height: i64::from(height),
            init_lives: INIT_LIVES,
            fruit_size: percent_round_int(height, 0.06),
            fruit_fall_speed: 0.00095 * f64::from(height),
            player_speed: 0.021 * f64::from(width),
            paddle_width: percent_round_int(width, 0.2),
            paddle_height: percent_round_int(height, 0.04),
            dt: 1000.0 / FPS,
            catch_reward: 1.0,
            miss_reward: -1.0,
            loss_reward: 0.0,
            paddle_x: 0,
            paddle_y: 0,
            paddle_vel: 0.0,
            fruit_x: 0,
            fruit_y: 0,
            lives: INIT_LIVES,
            rng: crate::rng::stream(0, STREAM),
        };
        env.new_game();
        env
    }

    /// This environment inside a [`TimeLimit`] of [`MAX_STEPS`] steps.
    pub fn with_time_limit(self) -> TimeLimit<Self> {
        TimeLimit::new(self, MAX_STEPS)
    }

    /// Screen width, px.
    pub fn width(&self) -> i64 {
        self.width
    }

    /// Screen height, px.
    pub fn height(&self) -> i64 {
        self.height
    }

    /// Side of the (square) fruit, px.
    pub fn fruit_size(&self) -> i64 {
        self.fruit_size
    }

    /// Paddle `(width, height)`, px.
    pub fn paddle_size(&self) -> (i64, i64) {
        (self.paddle_width, self.paddle_height)
    }

    /// Lives left in this game.
    pub fn lives(&self) -> u32 {
        self.lives
    }

    /// Set the lives left (tests, checkpoint restore); 0 ends the game.
    pub fn set_lives(&mut self, lives: u32) {
        self.lives = lives;
    }

    /// Lives at the start of a game.
    pub fn init_lives(&self) -> u32 {
        self.init_lives
    }

    /// Change the lives of the next game (from the next reset on).
    pub fn set_init_lives(&mut self, lives: u32) {
        assert!(lives > 0, "a game needs at least one life");
        self.init_lives = lives;
    }

    /// Reward for the step on which the game is lost (PLE's `loss`; here 0 by default).
    pub fn loss_reward(&self) -> f64 {
        self.loss_reward
    }

    /// Change the game-over reward (PLE's default is −5).
    pub fn set_loss_reward(&mut self, reward: f64) {
        self.loss_reward = reward;
    }

    /// Whether the game is over (no lives left).
    pub fn game_over(&self) -> bool {
        self.lives == 0
    }

    /// The observation `[paddle x, paddle velocity, fruit x, fruit y]`.
    pub fn obs(&self) -> Vec<f64> {
        vec![
            self.paddle_x as f64,
            self.paddle_vel,
            self.fruit_x as f64,
            self.fruit_y as f64,
        ]
    }

    /// Overwrite the paddle's centre `x` and velocity and the fruit's centre (tests,
    /// checkpoint restore); returns the matching observation.
    pub fn set_state(
        &mut self,
        paddle_x: i64,
        paddle_vel: f64,
        fruit_x: i64,
        fruit_y: i64,
    ) -> Vec<f64> {
        self.paddle_x = paddle_x;
        self.paddle_vel = paddle_vel;
        self.set_fruit(fruit_x, fruit_y);
        self.obs()
    }

    /// Move the fruit's centre.
    pub fn set_fruit(&mut self, x: i64, y: i64) {
        self.fruit_x = x;
        self.fruit_y = y;
    }

    /// The fruit spawn positions: the centre `x` values and the values of `-y`.
    pub fn spawn_positions(&self) -> (Vec<i64>, Vec<i64>) {
        let s = self.fruit_size as usize;
        let xs = (2 * self.fruit_size..self.width - 2 * self.fruit_size)
            .step_by(s)
            .collect();
        let ys = (self.fruit_size..self.height / 2).step_by(s).collect();
        (xs, ys)
    }

    /// The random stream (for checkpoints).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replace the random stream (checkpoint restore).
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }

    /// PLE's `Catcher.init`: full lives, paddle centred at rest, a new fruit.
    fn new_game(&mut self) {
        self.lives = self.init_lives;
        self.paddle_x = rect_round(self.width as f64 / 2.0 - self.paddle_width as f64 / 2.0);
        self.paddle_y = self.height - self.paddle_height - 3;
        self.paddle_vel = 0.0;
        self.spawn_fruit();
    }

    /// PLE's `Fruit.reset`: a uniform choice of `x`, then of the height above the screen.
    fn spawn_fruit(&mut self) {
        let s = self.fruit_size;
        let n_x = (self.width - 4 * s + s - 1) / s;
        let n_y = (self.height / 2 - s + s - 1) / s;
        let i = self.rng.random_range(0..n_x);
        let j = self.rng.random_range(0..n_y);
        self.fruit_x = 2 * s + i * s;
        self.fruit_y = -(s + j * s);
    }

    /// pygame's `Rect.colliderect` of the paddle's and the fruit's rectangles.
    fn caught(&self) -> bool {
        let (pw, ph, fs) = (self.paddle_width, self.paddle_height, self.fruit_size);
        let (px, py) = (self.paddle_x - pw / 2, self.paddle_y - ph / 2);
        let (fx, fy) = (self.fruit_x - fs / 2, self.fruit_y - fs / 2);
        px < fx + fs && py < fy + fs && px + pw > fx && py + ph > fy
    }
}

impl Env for Catcher {
    type Obs = Vec<f64>;
    type Action = usize;

    /// `Box` bounds (not all reachable): paddle `x ∈ [0, w − pw]`, velocity within
    /// `±9 · 0.021 w` (the fixed point of `v ← 0.9 (v + push)`), fruit `x ∈ [0, w]`,
    /// fruit `y ∈ [−h/2, h + ⌈fall per frame⌉]`.
    fn observation_space(&self) -> Space {
        let v = 9.0 * self.player_speed;
        let fall = (self.fruit_fall_speed * self.dt).ceil();
        Space::Box {
            low: vec![0.0, -v, 0.0, -((self.height / 2) as f64)],
            high: vec![
                (self.width - self.paddle_width) as f64,
                v,
                self.width as f64,
                self.height as f64 + fall,
            ],
        }
    }

    fn action_space(&self) -> Space {
        Space::Discrete(2)
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f64> {
        if let Some(seed) = seed {
            self.rng = crate::rng::stream(seed, STREAM);
        }
        self.new_game();
        self.obs()
    }

    fn step(&mut self, action: &usize) -> Step<Vec<f64>> {
        let dx = match *action {
            LEFT => 0.0 - self.player_speed,
            RIGHT => 0.0 + self.player_speed,
            a => panic!("catcher action {a} out of 0..2"),
        };
        if self.game_over() {
            return Step {
                obs: self.obs(),
                reward: 0.0,
                terminated: true,
                truncated: false,
            };
        }
        let mut reward = 0.0;
        if self.fruit_y >= self.height {
            reward += self.miss_reward;
            self.lives -= 1;
            self.spawn_fruit();
        }
        if self.caught() {
            reward += self.catch_reward;
            self.spawn_fruit();
        }
        // The paddle: damped velocity, bounds on the centre, integer centre.
        self.paddle_vel += dx;
        self.paddle_vel *= 0.9;
        let mut x = self.paddle_x as f64 + self.paddle_vel;
        if x <= 0.0 {
            self.paddle_vel = 0.0;
            x = 0.0;
        }
        if x + self.paddle_width as f64 >= self.width as f64 {
            self.paddle_vel = 0.0;
            x = (self.width - self.paddle_width) as f64;
        }
        self.paddle_x = rect_round(x);
        // The fruit falls a fixed distance per frame.
        self.fruit_y = rect_round(self.fruit_y as f64 + self.fruit_fall_speed * self.dt);
        let terminated = self.game_over();
        if terminated {
            reward += self.loss_reward;
        }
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

    /// Head for the fruit: the scripted "perfect" catcher.
    fn chase(obs: &[f64]) -> usize {
        if obs[2] < obs[0] { LEFT } else { RIGHT }
    }

    #[test]
    fn sizes_and_speeds_as_ple_derives_them() {
        let env = Catcher::new();
        assert_eq!(env.fruit_size(), 4);
        assert_eq!(env.paddle_size(), (13, 3));
        assert_eq!(env.player_speed, 1.344);
        assert_eq!(env.fruit_fall_speed * env.dt, 0.0608 * (1000.0 / 30.0));
        let (xs, ys) = env.spawn_positions();
        assert_eq!(xs, (8..=52).step_by(4).collect::<Vec<_>>());
        assert_eq!(ys, (4..=28).step_by(4).collect::<Vec<_>>());
        // numpy's round: halves to even (0.04 · 50 = 2, 0.06 · 25 = 1.5 → 2).
        assert_eq!(percent_round_int(25, 0.06), 2);
        assert_eq!(percent_round_int(50, 0.05), 2);
    }

    #[test]
    fn start_and_spawns() {
        let mut env = Catcher::new();
        let (xs, ys) = env.spawn_positions();
        let mut seen_x = std::collections::BTreeSet::new();
        let mut seen_y = std::collections::BTreeSet::new();
        let first = env.reset(Some(9));
        for _ in 0..2000 {
            let obs = env.reset(None);
            assert_eq!((obs[0], obs[1]), (26.0, 0.0));
            assert_eq!(env.lives(), INIT_LIVES);
            seen_x.insert(obs[2] as i64);
            seen_y.insert(-obs[3] as i64);
        }
        assert_eq!(seen_x.into_iter().collect::<Vec<_>>(), xs);
        assert_eq!(seen_y.into_iter().collect::<Vec<_>>(), ys);
        assert_eq!(env.reset(Some(9)), first);
    }

    #[test]
    fn paddle_velocity_is_damped_and_positions_are_rounded() {
        let mut env = Catcher::new();
        env.reset(Some(0));
        env.set_state(26, 0.0, 8, -28);
        let s = env.step(&RIGHT);
        // v = 0.9 · 1.344 = 1.2096; x = round(26 + 1.2096) = 27.
        assert_eq!(s.obs[..2], [27.0, 0.9 * 1.344]);
        let s = env.step(&LEFT);
        // v = 0.9 (1.2096 − 1.344) = −0.12096: round(26.879) = 27, the paddle stays.
        assert_eq!(s.obs[0], 27.0);
        assert!((s.obs[1] + 0.12096).abs() < 1e-12);
        // Half away from zero, as pygame 2 rounds.
        assert_eq!(rect_round(2.5), 3);
        assert_eq!(rect_round(-2.5), -3);
        assert_eq!(rect_round(0.49999999999999994), 0);
    }

    #[test]
    fn paddle_stops_at_the_bounds() {
        let mut env = Catcher::new();
        env.reset(Some(0));
        env.set_state(1, -3.0, 8, -28);
        let s = env.step(&LEFT);
        assert_eq!(s.obs[..2], [0.0, 0.0]);
        env.set_state(50, 3.0, 8, -28);
        let s = env.step(&RIGHT);
        assert_eq!(s.obs[..2], [51.0, 0.0]);
        // Pushing into the wall from rest keeps the paddle there.
        for _ in 0..5 {
            assert_eq!(env.step(&RIGHT).obs[..2], [51.0, 0.0]);
        }
    }

    #[test]
    fn fruit_falls_two_pixels_a_frame() {
        let mut env = Catcher::new();
        env.reset(Some(0));
        env.set_state(26, 0.0, 52, -28);
        for k in 1..=10 {
            assert_eq!(env.step(&LEFT).obs[2..], [52.0, (-28 + 2 * k) as f64]);
        }
    }

    #[test]
    fn catch_pays_one_and_respawns() {
        let mut env = Catcher::new();
        env.reset(Some(0));
        // Paddle rect y ∈ [57, 60); fruit centre 56 → rect [54, 58): overlap.
        env.set_state(26, 0.0, 26, 56);
        let s = env.step(&LEFT);
        assert_eq!(s.reward, 1.0);
        assert!(!s.terminated);
        assert_eq!(env.lives(), INIT_LIVES);
        assert!(s.obs[3] < 0.0, "new fruit above the screen: {:?}", s.obs);
        // Just beside the paddle (rect x ∈ [20, 33)): fruit rect [33, 37) does not overlap.
        env.set_state(26, 0.0, 35, 56);
        assert_eq!(env.step(&LEFT).reward, 0.0);
        // Fruit rect [54, 58) above the paddle's top? centre 54 → [52, 56): no overlap.
        env.set_state(26, 0.0, 26, 54);
        assert_eq!(env.step(&LEFT).reward, 0.0);
    }

    #[test]
    fn with_one_life_the_first_miss_ends_the_game_from_the_next_reset() {
        let mut env = Catcher::new();
        env.set_init_lives(1);
        // The game in play keeps its lives; the next one starts with one.
        assert_eq!(env.lives(), INIT_LIVES);
        env.reset(Some(0));
        assert_eq!(env.lives(), 1);
        env.set_state(0, 0.0, 52, 64);
        let s = env.step(&LEFT);
        assert_eq!((s.reward, s.terminated, env.lives()), (-1.0, true, 0));
    }

    #[test]
    fn misses_cost_a_life_and_the_last_ends_the_game() {
        let mut env = Catcher::new();
        env.reset(Some(0));
        for lives in (0..INIT_LIVES).rev() {
            env.set_state(0, 0.0, 52, 64);
            let s = env.step(&LEFT);
            assert_eq!(s.reward, -1.0);
            assert_eq!(env.lives(), lives);
            assert_eq!(s.terminated, lives == 0);
        }
        // Over: nothing moves, nothing is paid.
        let s = env.step(&RIGHT);
        assert!(s.terminated);
        assert_eq!(s.reward, 0.0);
        assert_eq!(env.step(&RIGHT).obs, s.obs);
        env.reset(None);
        assert_eq!(env.lives(), INIT_LIVES);
    }

    #[test]
    fn ple_loss_reward_on_game_over() {
        let mut env = Catcher::new();
        env.set_loss_reward(-5.0);
        env.reset(Some(0));
        env.set_lives(1);
        env.set_state(0, 0.0, 52, 64);
        let s = env.step(&LEFT);
        assert_eq!((s.reward, s.terminated), (-6.0, true));
    }

    #[test]
    fn chasing_the_fruit_scores_about_fourteen_per_500_steps() {
        // §3.3.2: "Catcher, which has max reward about 14". The chaser catches every fruit;
        // how many fall in 500 steps (13 to 15) depends on the spawn heights.
        let mut env = Catcher::new().with_time_limit();
        let mut totals = Vec::new();
        for seed in 0..100 {
            let mut obs = env.reset(Some(seed));
            let mut total = 0.0;
            loop {
                let s = env.step(&chase(&obs));
                assert!(s.reward >= 0.0, "missed a fruit (seed {seed})");
                total += s.reward;
                if s.done() {
                    assert!(s.truncated);
                    break;
                }
                obs = s.obs;
            }
            totals.push(total);
        }
        assert!(
            totals.iter().all(|t| (13.0..=15.0).contains(t)),
            "{totals:?}"
        );
        let mean = totals.iter().sum::<f64>() / totals.len() as f64;
        assert!((13.3..=14.0).contains(&mean), "mean {mean}");
    }

    #[test]
    fn random_play_loses_the_game() {
        let mut env = Catcher::new().with_time_limit();
        let mut rng = crate::rng::stream(0, "test");
        env.reset(Some(0));
        let (mut total, mut steps) = (0.0, 0);
        loop {
            let s = env.step(&rng.random_range(0..2));
            total += s.reward;
            steps += 1;
            if s.done() {
                assert!(s.terminated, "random play should lose within 500 steps");
                break;
            }
        }
        assert!(total <= 0.0 && steps < 500, "{total} in {steps}");
    }

    #[test]
    #[should_panic(expected = "out of 0..2")]
    fn noop_is_not_an_action() {
        Catcher::new().step(&2);
    }
}
