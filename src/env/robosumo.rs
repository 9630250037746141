//! RoboSumo Ant-vs-Ant (feature `mujoco`): the two-player sumo ring of the thesis'
//! competitive self-play experiments (§4.2.2, §4.4.2, §4.7.2), `RoboSumo-Ant-vs-Ant-v0` of
//! openai/robosumo ("Continuous Adaptation via Meta-Learning in Nonstationary and
//! Competitive Environments", Al-Shedivat et al. 2018) rebuilt on MuJoCo 3.17.0.
//!
//! That repository has no licence, so nothing of it is copied: the scene
//! (`assets/robosumo_ant_vs_ant.xml`) and the rules below are written here from its published
//! facts (`robosumo/envs/sumo.py`, `agents.py`, `utils.py`, `assets/tatami.xml`,
//! `assets/ant.xml`), each stated where it is used.
//!
//! **Scene.** A tatami box of half-size 2.3 × 2.3 × 0.25 with its top at z = 0.5, four
//! border cylinders (radius 0.03) at x, y = ±2 on it, a floor plane; RK4, timestep 0.01,
//! frame skip 5, so `dt` = 0.05. Two ants, player 0's bodies, joints and motors first. The
//! ant is RoboSumo's, which has Gymnasium's `ant.xml` dimensions (torso sphere 0.25, legs
//! capsules of radius 0.08, hips ±30°, ankles 30°..70°, motors of gear 150 on controls in
//! [−1, 1]) with one difference kept: RoboSumo's scene builder sets the ants' geom density
//! to 10 (the body file says 5), so each ant is twice as heavy as Gymnasium's.
//!
//! **Reset.** `mj_resetData`, then each player's torso is placed at `(1.15 cos φ_i,
//! 1.15 sin φ_i, 1.25)` with `φ_0 = φ ~ U(0, 2π)`, `φ_1 = φ + π` (opposite each other,
//! both facing +x, as RoboSumo leaves the orientation alone), then `U(−0.1, 0.1)` is added
//! to every `qpos` entry (quaternions included, unnormalised — as RoboSumo does; MuJoCo
//! normalises them when it integrates) and `0.1·N(0, 1)` to every `qvel` entry, then
//! `mj_forward` and `mj_rnePostConstraint`.
//!
//! **Step.** `ctrl ← (a_0, a_1)` (MuJoCo clamps to the control range), `mj_step` × 5,
//! `mj_rnePostConstraint` (contact forces for the observations). A player *is out* when its
//! torso is below z = 0.29 (it has fallen off the tatami, whose top is at 0.5) or when
//! `max(|x|, |y|) ≥ 2.1` (RoboSumo's `tatami_size + 0.1`). The episode ends when a player
//! is out ([`Outcome::Win`] for the other, [`Outcome::BothOut`] if both are) or, with nobody
//! out, at the step limit ([`Outcome::Draw`]; 500 steps in training, 5000 in the thesis'
//! test matches, §4.4.2). RoboSumo's check is `steps > limit`, so its episodes end one step
//! later than the limit says, and it adds its draw penalty even when someone is out on that
//! step; here the limit is the number of steps, and an episode ends in exactly one outcome.
//!
//! **Observation** (per player, 120 numbers, RoboSumo's `Agent.get_obs`): own `qpos` (15:
//! torso position, quaternion, 8 joint angles), own `qvel` (14), `|clip(cfrc_ext, ±100)|`
//! of the player's 13 bodies (78), the opponent's torso `qpos` (7: position, quaternion),
//! and `|clip(cfrc_ext, ±100)|` of the opponent's torso (6). Positions are absolute.
//!
//! **Rewards.** Each step gives, per player, RoboSumo's *dense* shaping
//! ([`Shaping`]: control cost `−0.1 Σa²`, move-towards-opponent `0.1·max(v·d, 0)` with `v`
//! the player's xy velocity over the step and `d` the unit vector from its position before
//! the step to the opponent's after, push-out `−10·exp(−‖opponent's xy‖)`), and the thesis'
//! *sparse* reward at the end (§4.4.2): +2000 for a win, −2000 for a loss and −2000 for a
//! draw (RoboSumo's own draw penalty is −1000: [`DRAW_ROBOSUMO`]); when both are out each
//! player collects both its loss and its win, 0 (RoboSumo's additive rule). The curriculum
//! `α·dense + (1 − α)·sparse` is the trainer's ([`SumoStep::reward`]).

use mujoco_rs::prelude::{MjData, MjModel};
use rand::Rng as _;
use rand_distr::StandardNormal;

use super::mujoco::{clip, init, pairwise_sum};
use crate::error::{Error, Result};
use crate::rng::Rng;

/// The scene, compiled into the binary.
pub const SCENE_XML: &str = include_str!("assets/robosumo_ant_vs_ant.xml");
/// The environment's id.
pub const ID: &str = "RoboSumo-Ant-vs-Ant";
/// Numbers in one player's observation.
pub const OBS_DIM: usize = 120;
/// Numbers in one player's action (8 motors).
pub const ACT_DIM: usize = 8;
/// Physics steps per environment step.
pub const FRAME_SKIP: u32 = 5;
/// The thesis' training step limit (§4.4.2).
pub const TRAIN_STEPS: u32 = 500;
/// The thesis' test-match step limit (§4.4.2).
pub const TEST_STEPS: u32 = 5000;
/// The sparse reward of a win (the thesis' and RoboSumo's `WIN_REWARD`).
pub const WIN: f64 = 2000.0;
/// The thesis' sparse reward of a draw (§4.4.2).
pub const DRAW: f64 = -2000.0;
/// RoboSumo's own draw penalty, for reference.
pub const DRAW_ROBOSUMO: f64 = -1000.0;
/// A player is out below this torso height.
pub const FALL_Z: f64 = 0.29;
/// A player is out at `max(|x|, |y|)` this far from the centre.
pub const RING_EDGE: f64 = 2.1;
/// Radius of the start circle and height of the start.
pub const START_RADIUS: f64 = 1.15;
/// Height of the torsos at the start.
pub const START_Z: f64 = 1.25;
/// Half-width of the uniform `qpos` noise and s.d. of the Gaussian `qvel` noise at reset.
pub const RESET_NOISE: f64 = 0.1;
/// `|cfrc_ext|` is clipped to this in the observation.
pub const FORCE_CLIP: f64 = 100.0;
/// Coefficients of the dense shaping: control cost, move towards opponent, push out.
pub const CTRL_COEF: f64 = 0.1;
/// See [`CTRL_COEF`].
pub const MOVE_COEF: f64 = 0.1;
/// See [`CTRL_COEF`].
pub const PUSH_COEF: f64 = 10.0;

const NQ: usize = 15;
const NV: usize = 14;
const NBODY: usize = 13;

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Outcome {
    /// This player (0 or 1) won: the other is out.
    Win(usize),
    /// Both players are out on the same step.
    BothOut,
    /// Nobody was out by the step limit.
    Draw,
}

impl Outcome {
    /// The thesis' sparse reward of `player` for this outcome.
    pub fn sparse(self, player: usize) -> f64 {
        match self {
            Outcome::Win(w) if w == player => WIN,
            Outcome::Win(_) => -WIN,
            // Its loss and its win (RoboSumo adds the two).
            Outcome::BothOut => 0.0,
            Outcome::Draw => DRAW,
        }
    }

    /// The tournament score of `player`: 1 for a win, ½ for a draw (or both out), 0 for a
    /// loss (§4.4.2).
    pub fn score(self, player: usize) -> f64 {
        match self {
            Outcome::Win(w) if w == player => 1.0,
            Outcome::Win(_) => 0.0,
            Outcome::BothOut | Outcome::Draw => 0.5,
        }
    }
}

/// One player's dense reward terms for one step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Shaping {
    /// `−0.1 Σ a²` of the action as given.
    pub ctrl: f64,
    /// `0.1·max(v·d, 0)`.
    pub move_to_opponent: f64,
    /// `−10·exp(−‖opponent's xy‖)`.
    pub push_out: f64,
}

impl Shaping {
    /// The sum of the three terms (RoboSumo's order: control, push, move).
    pub fn total(&self) -> f64 {
        self.ctrl + self.push_out + self.move_to_opponent
    }
}

/// What one step of both players returns.
#[derive(Debug, Clone, PartialEq)]
pub struct SumoStep {
    /// Each player's observation.
    pub obs: [Vec<f64>; 2],
    /// Each player's dense shaping.
    pub shaping: [Shaping; 2],
    /// The outcome, if the episode ended on this step.
    pub outcome: Option<Outcome>,
}

impl SumoStep {
    /// Player `p`'s reward under the curriculum `α·dense + (1 − α)·sparse` (§4.7.2).
    pub fn reward(&self, p: usize, alpha: f64) -> f64 {
        let sparse = self.outcome.map_or(0.0, |o| o.sparse(p));
        alpha * self.shaping[p].total() + (1.0 - alpha) * sparse
    }

    /// Whether the episode ended.
    pub fn done(&self) -> bool {
        self.outcome.is_some()
    }
}

/// The two-player environment (call [`RoboSumo::reset`] before stepping).
pub struct RoboSumo {
    data: MjData<Box<MjModel>>,
    limit: u32,
    steps: u32,
    rng: Rng,
}

impl std::fmt::Debug for RoboSumo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RoboSumo")
            .field("limit", &self.limit)
            .field("steps", &self.steps)
            .field("qpos", &self.data.qpos())
            .finish_non_exhaustive()
    }
}

impl RoboSumo {
    /// The ring with episodes of at most `limit` steps ([`TRAIN_STEPS`], [`TEST_STEPS`]).
    pub fn new(limit: u32) -> Result<Self> {
        Self::from_xml(SCENE_XML, limit)
    }

    /// The rules on a scene of your own with the same bodies, joints and motors (tests).
    pub fn from_xml(xml: &str, limit: u32) -> Result<Self> {
        init()?;
        let model = MjModel::from_xml_string(xml)
            .map_err(|e| Error::Env(format!("{ID}: the scene does not compile: {e}")))?;
        let data = MjData::new(Box::new(model));
        let (nq, nv, nu, nbody) = (
            data.qpos().len(),
            data.qvel().len(),
            data.ctrl().len(),
            data.xpos().len(),
        );
        if (nq, nv, nu, nbody) != (2 * NQ, 2 * NV, 2 * ACT_DIM, 1 + 2 * NBODY) {
            return Err(Error::Env(format!(
                "{ID}: the scene has nq {nq}, nv {nv}, nu {nu}, {nbody} bodies; two ants need \
                 {}, {}, {}, {}",
                2 * NQ,
                2 * NV,
                2 * ACT_DIM,
                1 + 2 * NBODY
            )));
        }
        if limit == 0 {
            return Err(Error::Env(format!(
                "{ID}: the step limit must be at least 1"
            )));
        }
        Ok(Self {
            data,
            limit,
            steps: 0,
            rng: crate::rng::stream(0, ID),
        })
    }

    /// Seconds per environment step (0.05).
    pub fn dt(&self) -> f64 {
        self.data.model().opt().timestep * f64::from(FRAME_SKIP)
    }

    /// The step limit.
    pub fn limit(&self) -> u32 {
        self.limit
    }

    /// Steps taken in this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The MuJoCo model and data, for inspection.
    pub fn mj_data(&self) -> &MjData<Box<MjModel>> {
        &self.data
    }

    /// Player `p`'s torso position `(x, y, z)`.
    pub fn torso(&self, p: usize) -> [f64; 3] {
        let q = &self.data.qpos()[p * NQ..p * NQ + 3];
        [q[0], q[1], q[2]]
    }

    /// Whether player `p` is out of the ring (fallen below [`FALL_Z`] or past
    /// [`RING_EDGE`]).
    pub fn is_out(&self, p: usize) -> bool {
        let [x, y, z] = self.torso(p);
        z < FALL_Z || x.abs().max(y.abs()) >= RING_EDGE
    }

    /// Start a new episode; `Some(seed)` restarts the random stream.
    pub fn reset(&mut self, seed: Option<u64>) -> [Vec<f64>; 2] {
        if let Some(s) = seed {
            self.rng = crate::rng::stream(s, ID);
        }
        self.data.reset();
        let phi: f64 = self.rng.random_range(0.0..2.0 * std::f64::consts::PI);
        let mut qpos = self.data.qpos().to_vec();
        for p in 0..2 {
            let angle = phi + p as f64 * std::f64::consts::PI;
            qpos[p * NQ] = START_RADIUS * angle.cos();
            qpos[p * NQ + 1] = START_RADIUS * angle.sin();
            qpos[p * NQ + 2] = START_Z;
        }
        for q in &mut qpos {
            *q += self.rng.random_range(-RESET_NOISE..RESET_NOISE);
        }
        let qvel: Vec<f64> = (0..2 * NV)
            .map(|_| RESET_NOISE * self.rng.sample::<f64, _>(StandardNormal))
            .collect();
        self.reset_to(&qpos, &qvel)
    }

    /// A reset whose state is given: `mj_resetData`, `qpos`/`qvel`, `mj_forward`,
    /// `mj_rnePostConstraint` (tests place bodies by hand this way; the golden test starts
    /// from the reference's state). Panics if a length is wrong.
    pub fn reset_to(&mut self, qpos: &[f64], qvel: &[f64]) -> [Vec<f64>; 2] {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.data.rne_post_constraint();
        self.steps = 0;
        [self.obs(0), self.obs(1)]
    }

    /// Player `p`'s observation of the current state (see the module docs).
    pub fn obs(&self, p: usize) -> Vec<f64> {
        let d = &self.data;
        let o = 1 - p;
        let force = |b: &[f64; 6]| b.map(|f| clip(f, -FORCE_CLIP, FORCE_CLIP).abs());
        let mut obs = Vec::with_capacity(OBS_DIM);
        obs.extend_from_slice(&d.qpos()[p * NQ..(p + 1) * NQ]);
        obs.extend_from_slice(&d.qvel()[p * NV..(p + 1) * NV]);
        let bodies = 1 + p * NBODY..1 + (p + 1) * NBODY;
        obs.extend(d.cfrc_ext()[bodies].iter().flat_map(force));
        obs.extend_from_slice(&d.qpos()[o * NQ..o * NQ + 7]);
        obs.extend(force(&d.cfrc_ext()[1 + o * NBODY]));
        debug_assert_eq!(obs.len(), OBS_DIM);
        obs
    }

    /// Step both players. Panics if an action does not have [`ACT_DIM`] numbers.
    pub fn step(&mut self, actions: [&[f64]; 2]) -> SumoStep {
        for a in actions {
            assert_eq!(a.len(), ACT_DIM, "{ID}: an action has {ACT_DIM} numbers");
        }
        let before = [0, 1].map(|p| xy(self.torso(p)));
        {
            let ctrl = self.data.ctrl_mut();
            ctrl[..ACT_DIM].copy_from_slice(actions[0]);
            ctrl[ACT_DIM..].copy_from_slice(actions[1]);
        }
        for _ in 0..FRAME_SKIP {
            self.data.step();
        }
        self.data.rne_post_constraint();
        self.steps += 1;
        let after = [0, 1].map(|p| xy(self.torso(p)));
        let dt = self.dt();
        let shaping = [0, 1].map(|p| shaping(actions[p], before[p], after[p], after[1 - p], dt));
        let out = [self.is_out(0), self.is_out(1)];
        let outcome = match out {
            [true, true] => Some(Outcome::BothOut),
            [true, false] => Some(Outcome::Win(1)),
            [false, true] => Some(Outcome::Win(0)),
            [false, false] => (self.steps >= self.limit).then_some(Outcome::Draw),
        };
        SumoStep {
            obs: [self.obs(0), self.obs(1)],
            shaping,
            outcome,
        }
    }

    /// MuJoCo's whole integration state (see [`super::mujoco::MujocoEnv::physics_state`]).
    pub fn physics_state(&self) -> Vec<f64> {
        self.data.state(super::mujoco::INTEGRATION_STATE).to_vec()
    }

    /// Restore [`Self::physics_state`] and the step count.
    pub fn set_physics_state(&mut self, state: &[f64], steps: u32) -> Result<()> {
        self.data
            .set_state(state, super::mujoco::INTEGRATION_STATE)
            .map_err(|e| Error::Env(format!("{ID}: physics state does not fit: {e:?}")))?;
        self.steps = steps;
        Ok(())
    }

    /// The random stream (for checkpoints).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replace the random stream (checkpoint restore).
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }
}

fn xy(p: [f64; 3]) -> [f64; 2] {
    [p[0], p[1]]
}

/// RoboSumo's dense terms for one player: `action` as given, its xy before and after the
/// step, the opponent's xy after it. Sums follow numpy's order (`np.square(a).sum()`,
/// `np.linalg.norm`, `np.sum(v * d)`), so the terms are bit-equal to a numpy evaluation.
pub fn shaping(
    action: &[f64],
    before: [f64; 2],
    after: [f64; 2],
    opp: [f64; 2],
    dt: f64,
) -> Shaping {
    let ctrl = -CTRL_COEF * pairwise_sum(action.len(), |i| action[i] * action[i]);
    let v = [(after[0] - before[0]) / dt, (after[1] - before[1]) / dt];
    let d = [opp[0] - before[0], opp[1] - before[1]];
    let norm = (d[0] * d[0] + d[1] * d[1]).sqrt();
    let d = [d[0] / norm, d[1] / norm];
    let along = pairwise_sum(2, |i| v[i] * d[i]);
    let move_to_opponent = along.max(0.0) * MOVE_COEF;
    let push_out = -PUSH_COEF * (-(opp[0] * opp[0] + opp[1] * opp[1]).sqrt()).exp();
    Shaping {
        ctrl,
        move_to_opponent,
        push_out,
    }
}

/// Both players as one single-agent [`Env`](super::Env), for `cascade env rollout` and
/// tools that know only that interface: the observation is player 0's then player 1's (240),
/// the action player 0's then player 1's (16, each in [−1, 1]), the reward player 0's
/// `dense + sparse`; a win or both out is `terminated`, a draw `truncated`.
#[derive(Debug)]
pub struct JointView(pub RoboSumo);

impl super::Env for JointView {
    type Obs = Vec<f64>;
    type Action = Vec<f64>;

    fn observation_space(&self) -> super::Space {
        super::Space::Box {
            low: vec![f64::NEG_INFINITY; 2 * OBS_DIM],
            high: vec![f64::INFINITY; 2 * OBS_DIM],
        }
    }

    fn action_space(&self) -> super::Space {
        super::Space::Box {
            low: vec![-1.0; 2 * ACT_DIM],
            high: vec![1.0; 2 * ACT_DIM],
        }
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f64> {
        self.0.reset(seed).concat()
    }

    fn step(&mut self, action: &Vec<f64>) -> super::Step<Vec<f64>> {
        let st = self.0.step([&action[..ACT_DIM], &action[ACT_DIM..]]);
        super::Step {
            reward: st.shaping[0].total() + st.outcome.map_or(0.0, |o| o.sparse(0)),
            terminated: matches!(st.outcome, Some(Outcome::Win(_) | Outcome::BothOut)),
            truncated: st.outcome == Some(Outcome::Draw),
            obs: st.obs.concat(),
        }
    }
}
