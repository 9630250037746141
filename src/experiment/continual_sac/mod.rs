//! Continual SAC with a replay database under a changing gravity (chapter 5, §5.4).
//!
//! Each agent is SAC (`agent::sac`) with one replay database (`memory::replay`): FIFO,
//! reservoir, half-reservoir-half-FIFO, MTR, or MTR with the IRM policy penalty. The gravity
//! follows a [`ValueSchedule`] (fixed, linear or sine, updated every `interval` steps, Fig 5.3)
//! and can be appended to the observation (§5.4). Every environment step is followed by one
//! update (Table 5.1: training frequency 1, batch 256) once `learning_starts` steps have been
//! taken with uniformly random actions.
//!
//! Logged per run: every training episode (`episodes.csv`: return, length, gravity); every
//! `eval.every_episodes` episodes, one deterministic episode (`tanh(μ)`) at each evaluation
//! gravity (`evals.csv`); every `log_every` steps the update diagnostics and the buffer
//! occupancy (`updates.csv`, TensorBoard). Checkpoints hold the networks, Adam moments,
//! `log α`, the whole replay database and every random stream, taken at the first episode
//! boundary after each `checkpoint_every` steps; a resumed run continues bit-identically.
//!
//! `scale` multiplies `total_steps` and the schedule's `steps` together (so a shortened run
//! sees the whole gravity schedule, compressed).
//!
//! ## Environments
//! Pendulum-v1 (gravity `g` > 0, default 10) in every build; with the cargo feature `mujoco`
//! (after `scripts/setup_mujoco.sh`) the MuJoCo v5 bodies HalfCheetah-v5, Ant-v5, Walker2d-v5
//! and Humanoid-v5, whose gravity is the z component of the model's gravity in m/s²
//! (negative; −9.81 by default), as in the thesis (Fig 5.3: −7 … −17). Without the feature a
//! config naming a MuJoCo body parses (so `cascade plot` works anywhere) but running it fails
//! with a one-line error saying how to enable MuJoCo.
//!
//! Differences from the thesis: it used Roboschool's Ant and HalfCheetah (§5.4, footnote 1),
//! which are no longer maintained; we use Gymnasium's MuJoCo v5 bodies, whose observations,
//! rewards and action bounds differ from Roboschool's, so returns are not comparable in
//! absolute terms, only in ranking. The authors' released code changed the Ant's density
//! rather than its gravity; we follow the thesis text and change the gravity of both bodies.
//!
//! ## Settings (Fig 5.3, §5.9)
//! Fixed −9.81 (`gravity` absent); linear −7 → −17 over 5 M steps; sine between −7 and −17
//! with period 4 M over 12 M steps (3 full cycles, starting at −7); the gravity is recomputed
//! every 1000 steps and appended to the observation. The multitask setting (Fig 5.12) draws
//! the gravity uniformly from [−17, −7): the thesis says only that it was "randomly sampled
//! … throughout training", so we redraw it at the same 1000-step interval as the other
//! settings (Table 5.1's gravity adjustment interval), mid-episode like them.

pub mod figures;
pub mod metrics;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agent::sac::{Act, BatchRef, Behaviour, Sac, SacParams, SacStats, scale_action};
use crate::analysis::metrics::agents;
use crate::analysis::report::RunMetrics;
use crate::env::continuous::{self, ContinuousEnv};
use crate::env::schedule::ValueSchedule;
use crate::env::{Space, Step};
use crate::error::{Error, Result};
use crate::experiment::agents::AgentEntry;
use crate::experiment::check::Check;
use crate::experiment::kind::{Experiment, Grid, UnitArgs, scaled};
use crate::memory::replay::{
    AnyReplay, Batch, Dims, ReplayBuffer, ReplayConfig, ReplayKind, ReplayParts, Transition,
};
use crate::rng::{self, Rng};
use crate::run::rundir::{RunControl, Tensor};
use crate::run::runloop::{self, Layout, Marks, Resumable, Start, Unit};
use std::any::Any;

/// One agent of the comparison: its name, its replay database and IRM penalty, and any
/// [`SacParams`] field it changes of `[continual_sac.sac]` (§5.8's `importance_sampling`,
/// `refer`, `brac_alpha`, …).
pub type SacAgentSpec = AgentEntry<SacOptions>;

/// The continual-SAC experiment's options per agent.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SacOptions {
    /// The replay database.
    #[serde(default)]
    pub replay: ReplayConfig,
    /// Add the MTR-IRM policy penalty (eq. 5.12; needs an MTR database).
    #[serde(default)]
    pub irm: bool,
}

/// `[continual_sac.eval]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Evaluate every this many training episodes (Table 5.1: 100).
    pub every_episodes: u64,
    /// Gravities to evaluate at (empty: the training gravity of the moment).
    pub gravities: Vec<f64>,
    /// Episodes per gravity (Table 5.1: 1).
    pub episodes: u64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            every_episodes: 100,
            gravities: Vec::new(),
            episodes: 1,
        }
    }
}

/// The `[continual_sac]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContinualSacConfig {
    /// The environment: a continuous-control id of the registry
    /// ([`crate::env::continuous::ids`]), Pendulum-v1 or a MuJoCo body (feature `mujoco`).
    pub env: String,
    /// Environment steps per run at scale 1.
    pub total_steps: u64,
    /// The gravity over training (default: the environment's own, fixed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gravity: Option<ValueSchedule>,
    /// Append the current gravity to the observation (§5.4).
    #[serde(default)]
    pub append_gravity: bool,
    /// The agents.
    pub agents: Vec<SacAgentSpec>,
    /// SAC hyperparameters shared by all agents (Table 5.1).
    #[serde(default)]
    pub sac: SacParams,
    /// Evaluation protocol.
    #[serde(default)]
    pub eval: EvalConfig,
    /// Log update diagnostics every this many steps.
    #[serde(default = "default_log_every")]
    pub log_every: u64,
    /// Checkpoint at the first episode end after every this many steps.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: u64,
    /// Episode step limit replacing the environment's own (Gymnasium's 200 / 1000); for
    /// smoke tests only — the thesis' experiments use the environment's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode_steps: Option<u64>,
    /// A line shown under every figure's title: how a dedicated reduced config departs from
    /// the thesis' scale (`--scale` below 1 adds its own line).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub figure_note: Option<String>,
}

/// `log_every`'s default.
fn default_log_every() -> u64 {
    1000
}

/// `checkpoint_every`'s default.
fn default_checkpoint_every() -> u64 {
    50_000
}

impl ContinualSacConfig {
    /// Check every value.
    fn validate_section(&self, c: &Check<'_>) -> Result<()> {
        c.continuous_env("continual_sac.env", &self.env)?;
        c.at_least("continual_sac.total_steps", self.total_steps, 1)?;
        c.at_most(
            "continual_sac.total_steps",
            self.total_steps,
            crate::experiment::check::MAX_UNIT_LENGTH,
            "the most one unit may run",
        )?;
        let s = &self.sac;
        s.check()
            .map_err(|(f, m)| Error::config(c.file, format!("continual_sac.sac.{f}"), m))?;
        c.agent_names("continual_sac", self.agents.iter().map(|a| a.name.as_str()))?;
        for (i, a) in self.agents.iter().enumerate() {
            let f = |n: &str| format!("continual_sac.agents[{i}].{n}");
            let o = &a.options;
            o.replay
                .check()
                .map_err(|e| Error::config(c.file, f("replay"), e.to_string()))?;
            // A transition: two observations (up to 64 floats each for the bodies here),
            // the action, reward and flags.
            c.fits(
                &f("replay.buffer_size"),
                o.replay.capacity as f64 * 4.0 * (2.0 * 64.0 + 8.0),
                "the replay buffer",
            )?;
            c.ensure(
                !o.irm || o.replay.kind == ReplayKind::Mtr,
                &f("irm"),
                "the IRM penalty needs replay.kind = \"mtr\"",
            )?;
            a.params(s)
                .and_then(|p| p.check())
                .map_err(|(n, m)| Error::config(c.file, f(&n), m))?;
        }
        if let Some(n) = self.episode_steps {
            c.at_least("continual_sac.episode_steps", n, 1)?;
        }
        if let Some(g) = &self.gravity {
            c.ensure(
                g.from.is_finite() && g.to.is_finite(),
                "continual_sac.gravity",
                "from and to must be finite",
            )?;
            // A fixed schedule reads only `from`.
            let ends: &[(&str, f64)] = match g.kind {
                crate::env::schedule::ScheduleKind::Fixed => &[("from", g.from)],
                _ => &[("from", g.from), ("to", g.to)],
            };
            for &(end, v) in ends {
                crate::env::registry::check_gravity(&self.env, v).map_err(|m| {
                    Error::config(c.file, format!("continual_sac.gravity.{end}"), m)
                })?;
            }
            c.at_least("continual_sac.gravity.steps", g.steps, 1)?;
            c.at_least("continual_sac.gravity.interval", g.interval, 1)?;
        }
        c.at_least(
            "continual_sac.eval.every_episodes",
            self.eval.every_episodes,
            1,
        )?;
        for (i, &g) in self.eval.gravities.iter().enumerate() {
            crate::env::registry::check_gravity(&self.env, g).map_err(|m| {
                Error::config(c.file, format!("continual_sac.eval.gravities[{i}]"), m)
            })?;
        }
        c.at_least("continual_sac.log_every", self.log_every, 1)?;
        c.at_least("continual_sac.checkpoint_every", self.checkpoint_every, 1)
    }

    /// Steps per run at `scale`.
    pub fn total_steps(&self, scale: f64) -> u64 {
        scaled(self.total_steps, scale)
    }

    /// The gravity schedule at `scale`.
    pub fn schedule(&self, scale: f64) -> ValueSchedule {
        match self.gravity {
            Some(mut g) => {
                g.steps = scaled(g.steps, scale);
                g
            }
            None => ValueSchedule::fixed(
                crate::env::registry::default_gravity(&self.env)
                    .expect("a continuous-control env has a gravity"),
            ),
        }
    }
}

fn bounds(space: &Space) -> (Vec<f64>, Vec<f64>) {
    match space {
        Space::Box { low, high } => (low.clone(), high.clone()),
        Space::Discrete(_) => unreachable!("SAC environments have box action spaces"),
    }
}

/// File names in a run directory.
pub mod files {
    /// Training episodes.
    pub const EPISODES: &str = "episodes.csv";
    /// Evaluation episodes.
    pub const EVALS: &str = "evals.csv";
    /// Update diagnostics.
    pub const UPDATES: &str = "updates.csv";
    /// The checkpoint.
    pub const CHECKPOINT: &str = "checkpoint.safetensors";
    /// TensorBoard.
    pub const TB_DIR: &str = "tb";
}

/// `episodes.csv`'s columns.
const EPISODE_COLUMNS: [&str; 5] = ["episode", "step", "return", "length", "gravity"];
/// `evals.csv`'s columns.
const EVAL_COLUMNS: [&str; 4] = ["episode", "step", "gravity", "return"];
/// `updates.csv`'s columns (after `step`, also TensorBoard's `update/…` scalars).
const UPDATE_COLUMNS: [&str; 14] = [
    "step",
    "q_loss",
    "v_loss",
    "policy_loss",
    "irm_penalty",
    "alpha",
    "entropy",
    "q_mean",
    "v_mean",
    "buffer_len",
    "is_weight_max",
    "far_fraction",
    "refer_beta",
    "brac_kl",
];

/// The run directory's logs (indices into [`Unit::logs`]), event file and checkpoint.
const LAYOUT: Layout<3> = Layout {
    logs: [
        (files::EPISODES, &EPISODE_COLUMNS),
        (files::EVALS, &EVAL_COLUMNS),
        (files::UPDATES, &UPDATE_COLUMNS),
    ],
    tb_dir: files::TB_DIR,
    checkpoint: files::CHECKPOINT,
};
const EPISODES: usize = 0;
const EVALS: usize = 1;
const UPDATES: usize = 2;

/// Scalar state of a run, saved in the checkpoint beside the tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunState {
    step: u64,
    episode: u64,
    agent_rng: Rng,
    env_rng: Rng,
    eval_rng: Rng,
    replay_rng: Rng,
    log_alpha: f32,
    #[serde(default = "one")]
    refer_beta: f32,
    adam_t: Vec<u64>,
    replay: ReplayParts,
    episodes_len: u64,
    evals_len: u64,
    updates_len: u64,
    tb_path: String,
    tb_len: u64,
    finished: bool,
}

impl Resumable<3> for RunState {
    fn marks(&mut self) -> Marks<'_, 3> {
        Marks {
            csv_lens: [
                &mut self.episodes_len,
                &mut self.evals_len,
                &mut self.updates_len,
            ],
            tb_path: &mut self.tb_path,
            tb_len: &mut self.tb_len,
            finished: &mut self.finished,
            done: self.step,
        }
    }
}

/// `refer_beta`'s default in a checkpoint written before it was saved.
fn one() -> f32 {
    1.0
}

/// `obs` as the agent sees it, in `out`: as f32, with the gravity `gravity` appended if given.
fn obs_f32(obs: &[f64], gravity: Option<f64>, out: &mut Vec<f32>) {
    out.clear();
    out.extend(obs.iter().map(|&v| v as f32));
    if let Some(g) = gravity {
        out.push(g as f32);
    }
}

/// Run (or resume) one agent with one seed in `dir`; returns the environment steps taken.
pub fn run_one(
    cfg: &ContinualSacConfig,
    scale: f64,
    spec: &SacAgentSpec,
    seed: u64,
    dir: &Path,
    ctl: &RunControl,
) -> Result<u64> {
    let mut run = SacRun::new(cfg, scale, spec, seed)?;
    let Some((mut st, mut unit)) = run.start_or_resume(dir, ctl)? else {
        return Ok(0);
    };
    unit.progress(st.step);
    let mut bufs = run.buffers();
    let mut steps_this_call = 0u64;

    while st.step < run.total {
        let episode_start = st.step;
        let (ret, len) = run.episode(&mut st, &mut unit, &mut bufs)?;
        steps_this_call += len;
        run.log_episode(&st, &mut unit, ret, len)?;
        st.episode += 1;
        if st.episode % cfg.eval.every_episodes == 0 {
            run.evaluate_and_log(&st, &mut unit)?;
        }
        let finished = st.step >= run.total;
        // At the first episode boundary after each `checkpoint_every` steps.
        let interrupted = unit.interrupted();
        if finished || interrupted || runloop::crossed(cfg.checkpoint_every, episode_start, st.step)
        {
            run.checkpoint(&mut st, &mut unit, finished)?;
        }
        if interrupted || unit.stop_now(finished) {
            return Ok(steps_this_call);
        }
    }
    Ok(steps_this_call)
}

/// One unit in play: its training and evaluation envs, the agent, its replay database and
/// the random streams a checkpoint saves.
struct SacRun<'a> {
    /// The experiment's section.
    cfg: &'a ContinualSacConfig,
    /// The agent run.
    spec: &'a SacAgentSpec,
    /// The unit's seed.
    seed: u64,
    /// Environment steps of the run at its scale.
    total: u64,
    /// The gravity over training, at the run's scale.
    schedule: ValueSchedule,
    /// The training env.
    env: Box<dyn ContinuousEnv>,
    /// The evaluation env.
    eval_env: Box<dyn ContinuousEnv>,
    /// Lower action bounds (the agent acts in [−1, 1]).
    low: Vec<f64>,
    /// Upper action bounds.
    high: Vec<f64>,
    /// The agent.
    agent: Sac,
    /// The replay database's transition sizes.
    dims: Dims,
    /// The replay database.
    replay: AnyReplay,
    /// The replay database's random stream (insertion and sampling).
    replay_rng: Rng,
    /// The evaluation episodes' seeds.
    eval_rng: Rng,
    /// The training env's seed at the run's first reset.
    env_seed: u64,
}

/// What the loop reuses from step to step: the update's batch, one batch per MTR
/// sub-buffer for the IRM penalty, and the current and next observations.
struct Buffers {
    /// The update's batch.
    batch: Batch,
    /// One batch per sub-buffer of the cascade (MTR-IRM only; empty otherwise).
    irm: Vec<Batch>,
    /// The current observation (with the gravity if appended).
    obs: Vec<f32>,
    /// The next observation.
    next: Vec<f32>,
}

impl<'a> SacRun<'a> {
    /// Build the envs, the agent and its replay database for `spec` with `seed`.
    fn new(
        cfg: &'a ContinualSacConfig,
        scale: f64,
        spec: &'a SacAgentSpec,
        seed: u64,
    ) -> Result<Self> {
        let total = cfg.total_steps(scale);
        let schedule = cfg.schedule(scale);
        let env = continuous::make(&cfg.env, cfg.episode_steps)?;
        let eval_env = continuous::make(&cfg.env, cfg.episode_steps)?;
        let (low, high) = bounds(&env.action_space());
        let base_obs = match env.observation_space() {
            Space::Box { low, .. } => low.len(),
            Space::Discrete(_) => unreachable!("SAC environments have box observations"),
        };
        let obs_dim = base_obs + cfg.append_gravity as usize;
        let act_dim = low.len();
        let agent = Sac::new(
            obs_dim,
            act_dim,
            spec.run_params(&cfg.sac)?,
            rng::stream(seed, "agent"),
        );
        let dims = Dims::new(obs_dim, act_dim);
        let replay = spec
            .options
            .replay
            .build(dims)
            .map_err(|e| Error::Run(format!("{}: {e}", spec.name)))?;
        Ok(Self {
            cfg,
            spec,
            seed,
            total,
            schedule,
            env,
            eval_env,
            low,
            high,
            agent,
            dims,
            replay,
            replay_rng: rng::stream(seed, "replay"),
            eval_rng: rng::stream(seed, "eval"),
            env_seed: rng::derive_seed(seed, "env"),
        })
    }

    /// Open the unit in `dir`: restore the agent, the replay database and the random streams
    /// from its checkpoint, or start fresh; `None` if the checkpoint says it finished.
    fn start_or_resume(
        &mut self,
        dir: &Path,
        ctl: &RunControl,
    ) -> Result<Option<(RunState, Unit<3>)>> {
        let ck_path = LAYOUT.checkpoint_path(dir);
        Ok(Some(match Unit::start::<RunState>(dir, &LAYOUT, ctl)? {
            Start::Finished => return Ok(None),
            Start::Resume(mut ck) => {
                let st = &ck.state;
                restore_agent(&mut self.agent, &ck.f32s, st, &ck_path)?;
                self.replay = restore_replay(st.replay.clone(), &ck.f32s, &ck_path)?;
                self.env.set_rng_state(st.env_rng.clone());
                self.replay_rng = st.replay_rng.clone();
                self.eval_rng = st.eval_rng.clone();
                let unit = Unit::resume(dir, &LAYOUT, ctl, &mut ck.state)?;
                (ck.state, unit)
            }
            Start::Fresh => {
                let unit = Unit::create(dir, &LAYOUT, ctl)?;
                (self.fresh_state(&unit), unit)
            }
        }))
    }

    /// The state of a run not started yet, logging to `unit`.
    fn fresh_state(&self, unit: &Unit<3>) -> RunState {
        RunState {
            step: 0,
            episode: 0,
            agent_rng: self.agent.rng().clone(),
            env_rng: self.env.rng_state(),
            eval_rng: self.eval_rng.clone(),
            replay_rng: self.replay_rng.clone(),
            log_alpha: self.agent.log_alpha(),
            refer_beta: self.agent.refer_beta(),
            adam_t: Vec::new(),
            replay: self.replay.to_parts(),
            episodes_len: 0,
            evals_len: 0,
            updates_len: 0,
            tb_path: unit.tb_path(),
            tb_len: 0,
            finished: false,
        }
    }

    /// The loop's buffers, sized for the (possibly restored) replay database.
    fn buffers(&self) -> Buffers {
        let batch_size = self.cfg.sac.batch_size;
        let nb = self.replay.as_mtr().map(|m| m.nb()).unwrap_or(0);
        Buffers {
            batch: Batch::new(self.dims, batch_size),
            irm: (0..if self.spec.options.irm { nb } else { 0 })
                .map(|_| Batch::new(self.dims, batch_size))
                .collect(),
            obs: Vec::with_capacity(self.dims.obs),
            next: Vec::with_capacity(self.dims.obs),
        }
    }

    /// One training episode (the env is seeded on the run's first reset only; the gravity
    /// follows the schedule, mid-episode too), each step followed by one update once
    /// `learning_starts` steps have been taken (Table 5.1); its return and length.
    fn episode(
        &mut self,
        st: &mut RunState,
        unit: &mut Unit<3>,
        bufs: &mut Buffers,
    ) -> Result<(f64, u64)> {
        let g = self.schedule.value_at_seeded(st.step, self.seed);
        self.env.set_gravity(g);
        let raw = self.env.reset((st.step == 0).then_some(self.env_seed));
        obs_f32(&raw, self.cfg.append_gravity.then_some(g), &mut bufs.obs);
        let (mut ret, mut len) = (0.0f64, 0u64);
        loop {
            let g = self.schedule.value_at_seeded(st.step, self.seed);
            if g != self.env.gravity() {
                self.env.set_gravity(g);
            }
            let step = self.act_and_store(st.step, bufs);
            st.step += 1;
            ret += step.reward;
            len += 1;
            std::mem::swap(&mut bufs.obs, &mut bufs.next);
            if st.step > self.cfg.sac.learning_starts {
                self.update_and_log(st.step, unit, bufs)?;
            }
            if step.done() || st.step >= self.total {
                return Ok((ret, len));
            }
        }
    }

    /// Act on `bufs.obs` at step `step` (uniformly at random before `learning_starts`), step
    /// the env, put its next observation in `bufs.next` and the transition, with the
    /// behaviour policy's mean and log-std, in the replay database; the env's step.
    fn act_and_store(&mut self, step: u64, bufs: &mut Buffers) -> Step<Vec<f64>> {
        let Act {
            action,
            mean,
            log_std,
        } = if step < self.cfg.sac.learning_starts {
            self.agent.random_act(&bufs.obs)
        } else {
            self.agent.act(&bufs.obs, false)
        };
        let step = self.env.step(&scale_action(&action, &self.low, &self.high));
        let g = self.cfg.append_gravity.then_some(self.env.gravity());
        obs_f32(&step.obs, g, &mut bufs.next);
        self.replay.push(
            &Transition {
                obs: &bufs.obs,
                action: &action,
                reward: step.reward as f32,
                next_obs: &bufs.next,
                terminated: step.terminated,
                mean: &mean,
                log_std: &log_std,
            },
            &mut self.replay_rng,
        );
        step
    }

    /// One update after step `step`; a non-finite loss ends the run ([`Unit::diverged`]);
    /// every `log_every` steps its diagnostics and the database's occupancy are logged.
    fn update_and_log(&mut self, step: u64, unit: &mut Unit<3>, bufs: &mut Buffers) -> Result<()> {
        let stats = self.update(bufs);
        let losses = [
            ("q_loss", f64::from(stats.q_loss)),
            ("v_loss", f64::from(stats.v_loss)),
            ("policy_loss", f64::from(stats.policy_loss)),
        ];
        if let Some(bad) = runloop::non_finite(&losses) {
            return Err(unit.diverged(&format!("step {step} ({bad})")));
        }
        if step.is_multiple_of(self.cfg.log_every) {
            self.log_update(step, &stats, unit)?;
        }
        Ok(())
    }

    /// One update from a batch of the replay database, with the behaviour policy of each
    /// transition; with the IRM penalty (eq. 5.12) also a batch from every non-empty MTR
    /// sub-buffer, weighted by its share of the cascade's transitions.
    fn update(&mut self, bufs: &mut Buffers) -> SacStats {
        let batch_size = self.cfg.sac.batch_size;
        self.replay
            .sample(batch_size, &mut self.replay_rng, &mut bufs.batch);
        let mut irm = Vec::new();
        if let (true, Some(mtr)) = (self.spec.options.irm, self.replay.as_mtr()) {
            let cascade = mtr.cascade_len().max(1) as f32;
            for (i, b) in bufs.irm.iter_mut().enumerate() {
                let sub = mtr.sub_buffer(i).len();
                if sub > 0 {
                    mtr.sample_from(i, batch_size, &mut self.replay_rng, b);
                    irm.push((sub as f32 / cascade, i));
                }
            }
        }
        let irm_refs: Vec<(f32, BatchRef<'_>)> = irm
            .iter()
            .map(|&(w, i)| (w, batch_ref(&bufs.irm[i])))
            .collect();
        let behaviour = Behaviour {
            mean: bufs.batch.mean(),
            log_std: bufs.batch.log_std(),
        };
        self.agent
            .update_off_policy(&batch_ref(&bufs.batch), Some(&behaviour), &irm_refs)
    }

    /// One row of `updates.csv` at step `step` and the same values, with the replay
    /// database's occupancy, in TensorBoard.
    fn log_update(&self, step: u64, stats: &SacStats, unit: &mut Unit<3>) -> Result<()> {
        let row = [
            step as f64,
            stats.q_loss as f64,
            stats.v_loss as f64,
            stats.policy_loss as f64,
            stats.irm_penalty as f64,
            stats.alpha as f64,
            stats.entropy as f64,
            stats.q_mean as f64,
            stats.v_mean as f64,
            self.replay.len() as f64,
            stats.is_weight_max as f64,
            stats.far_fraction as f64,
            stats.refer_beta as f64,
            stats.brac_kl as f64,
        ];
        unit.logs[UPDATES].row(&row.map(Some))?;
        let tb = &mut unit.tb;
        for (name, v) in UPDATE_COLUMNS.iter().zip(row).skip(1) {
            tb.add_scalar(&format!("update/{name}"), v as f32, step as i64)?;
        }
        let replay = &self.replay;
        for (label, n) in replay.occupancy_labels().iter().zip(replay.occupancy()) {
            tb.add_scalar(&format!("replay/{label}"), n as f32, step as i64)?;
        }
        Ok(())
    }

    /// The episode just ended (return `ret`, `len` steps): the progress bar, one row of
    /// `episodes.csv` and its return in TensorBoard.
    fn log_episode(&self, st: &RunState, unit: &mut Unit<3>, ret: f64, len: u64) -> Result<()> {
        unit.progress(len);
        unit.logs[EPISODES].row(&[
            Some(st.episode as f64),
            Some(st.step as f64),
            Some(ret),
            Some(len as f64),
            Some(self.env.gravity()),
        ])?;
        unit.tb
            .add_scalar("episode/return", ret as f32, st.step as i64)
    }

    /// `eval.episodes` deterministic episodes at each evaluation gravity (default: the
    /// training gravity of the moment), one row of `evals.csv` and a scalar each.
    fn evaluate_and_log(&mut self, st: &RunState, unit: &mut Unit<3>) -> Result<()> {
        let cfg = self.cfg;
        let gravities = if cfg.eval.gravities.is_empty() {
            vec![self.env.gravity()]
        } else {
            cfg.eval.gravities.clone()
        };
        for g in gravities {
            for _ in 0..cfg.eval.episodes {
                let r = evaluate(
                    &mut self.agent,
                    self.eval_env.as_mut(),
                    g,
                    cfg.append_gravity,
                    &self.low,
                    &self.high,
                    &mut self.eval_rng,
                );
                unit.logs[EVALS].row(&[
                    Some(st.episode as f64),
                    Some(st.step as f64),
                    Some(g),
                    Some(r),
                ])?;
                unit.tb
                    .add_scalar(&format!("eval/return_g{g}"), r as f32, st.step as i64)?;
            }
        }
        Ok(())
    }

    /// Write the checkpoint ([`save`]'s tensors beside `st`), `finished` or not.
    fn checkpoint(&mut self, st: &mut RunState, unit: &mut Unit<3>, finished: bool) -> Result<()> {
        let named = save(
            st,
            &mut self.agent,
            &self.replay,
            self.env.as_ref(),
            &self.replay_rng,
            &self.eval_rng,
        );
        let tensors: Vec<(&str, Tensor<'_>)> = named
            .iter()
            .map(|(n, v)| (n.as_str(), Tensor::F32(v)))
            .collect();
        unit.checkpoint(st, finished, &tensors)
    }
}

/// The agent's view of a sampled batch.
fn batch_ref(b: &Batch) -> BatchRef<'_> {
    BatchRef {
        obs: b.obs(),
        action: b.action(),
        reward: b.reward(),
        next_obs: b.next_obs(),
        terminated: b.terminated(),
    }
}

/// One deterministic episode at gravity `g` (seeded from the evaluation stream).
fn evaluate(
    agent: &mut Sac,
    env: &mut dyn ContinuousEnv,
    g: f64,
    append: bool,
    low: &[f64],
    high: &[f64],
    rng: &mut Rng,
) -> f64 {
    use rand::Rng as _;
    env.set_gravity(g);
    let raw = env.reset(Some(rng.random()));
    let mut obs = Vec::new();
    obs_f32(&raw, append.then_some(g), &mut obs);
    let mut ret = 0.0;
    loop {
        let a = agent.act(&obs, true);
        let step = env.step(&scale_action(&a.action, low, high));
        ret += step.reward;
        if step.done() {
            return ret;
        }
        obs_f32(&step.obs, append.then_some(g), &mut obs);
    }
}

/// Put the agent's scalars, the random streams and the replay database's bookkeeping in `st`;
/// returns the tensors of the checkpoint (networks, Adam moments, the replay slab).
fn save(
    st: &mut RunState,
    agent: &mut Sac,
    replay: &AnyReplay,
    env: &dyn ContinuousEnv,
    replay_rng: &Rng,
    eval_rng: &Rng,
) -> Vec<(String, Vec<f32>)> {
    st.agent_rng = agent.rng().clone();
    st.env_rng = env.rng_state();
    st.replay_rng = replay_rng.clone();
    st.eval_rng = eval_rng.clone();
    st.log_alpha = agent.log_alpha();
    st.refer_beta = agent.refer_beta();
    st.replay = replay.to_parts();
    let mut named: Vec<(String, Vec<f32>)> = Vec::new();
    for (name, net) in agent.networks() {
        named.push((format!("{name}.params"), net.params().to_vec()));
    }
    st.adam_t.clear();
    for (name, opt) in agent.optimisers_mut() {
        st.adam_t.push(opt.t);
        named.push((format!("adam.{name}.m"), opt.m.clone()));
        named.push((format!("adam.{name}.v"), opt.v.clone()));
    }
    // The replay slab is large: store it as a tensor rather than inside the JSON state.
    let data = std::mem::take(&mut st.replay.data);
    named.push(("replay.data".into(), data));
    named
}

/// Restore the agent's networks, Adam moments, scalars and random stream from a checkpoint
/// (`path`, for errors) written by [`save`].
fn restore_agent(
    agent: &mut Sac,
    f32s: &std::collections::HashMap<String, Vec<f32>>,
    st: &RunState,
    path: &Path,
) -> Result<()> {
    let get = |name: &str, len: usize| -> Result<&Vec<f32>> {
        let v = f32s.get(name).ok_or_else(|| Error::Invalid {
            path: path.to_owned(),
            message: format!("checkpoint lacks {name}"),
        })?;
        if v.len() != len {
            return Err(Error::Invalid {
                path: path.to_owned(),
                message: format!("checkpoint {name} does not match the config's networks"),
            });
        }
        Ok(v)
    };
    for (name, net) in agent.networks_mut() {
        let len = net.params().len();
        net.params_mut()
            .copy_from_slice(get(&format!("{name}.params"), len)?);
    }
    for ((name, opt), &t) in agent.optimisers_mut().into_iter().zip(&st.adam_t) {
        let len = opt.m.len();
        opt.m.copy_from_slice(get(&format!("adam.{name}.m"), len)?);
        opt.v.copy_from_slice(get(&format!("adam.{name}.v"), len)?);
        opt.t = t;
    }
    agent.set_log_alpha(st.log_alpha);
    agent.set_refer_beta(st.refer_beta);
    agent.set_rng(st.agent_rng.clone());
    Ok(())
}

/// The replay database of a checkpoint (`path`, for errors): its bookkeeping `parts` and
/// the slab `replay.data`.
fn restore_replay(
    mut parts: ReplayParts,
    f32s: &std::collections::HashMap<String, Vec<f32>>,
    path: &Path,
) -> Result<AnyReplay> {
    parts.data = f32s
        .get("replay.data")
        .cloned()
        .ok_or_else(|| Error::Invalid {
            path: path.to_owned(),
            message: "checkpoint lacks replay.data".into(),
        })?;
    AnyReplay::from_parts(parts).map_err(|e| Error::Invalid {
        path: path.to_owned(),
        message: format!("checkpoint replay database: {e}"),
    })
}

impl Experiment for ContinualSacConfig {
    fn resolve_agents(&mut self) {
        for a in &mut self.agents {
            a.resolve(&self.sac);
        }
    }

    fn validate(&self, c: &Check<'_>, _scale: f64) -> Result<()> {
        self.validate_section(c)
    }

    fn scaled_lengths(&self) -> Vec<(String, u64)> {
        vec![("continual_sac.total_steps".into(), self.total_steps)]
    }

    fn check_available(&self) -> Result<()> {
        continuous::make(&self.env, None).map(|_| ())
    }

    fn grid(&self, scale: f64) -> Option<Grid> {
        let names = self.agents.iter().map(|a| a.name.as_str());
        Some(Grid::uniform(names, self.total_steps(scale), "steps"))
    }

    fn run_unit(&self, u: &UnitArgs<'_>) -> Result<u64> {
        run_one(self, u.scale, &self.agents[u.agent], u.seed, u.dir, u.ctl)
    }

    fn figures(&self, scale: f64, seeds: &[u64], root: &Path) -> Result<()> {
        figures::report(self, scale, seeds, root)
    }

    fn no_metrics(&self, _name: &str) -> Option<String> {
        None
    }

    fn metrics(&self, summary: &serde_json::Value, path: &Path, m: &mut RunMetrics) -> Result<()> {
        metrics::add(&agents(path, summary)?, m);
        Ok(())
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
