//! Continual tabular Q-learning in the grid world (§3.3.1; Fig 3.2 and Fig 3.3).
//!
//! Three agents (control, Benna-Fusi, modified Benna-Fusi) learn while the goal switches
//! between the upper-right and lower-left corners every epoch of 10,000 episodes, for 24
//! epochs (Table 3.1). Per epoch two times are measured, in environment steps from the
//! epoch's start:
//! - *time to first reward*: until the first successful pick-up;
//! - *time to learn a good policy*: until the moving average of the last `window` (20)
//!   episode lengths within the epoch drops below `good_policy_length` (13). Empty if it never
//!   does.
//!
//! `scale` multiplies the episodes per epoch (rounded, at least 1); the number of epochs and
//! every other setting stay as configured.

pub mod figures;
pub mod metrics;

use std::collections::VecDeque;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agent::q_lambda::{Consolidation, QLambda, QLambdaParams};
use crate::analysis::metrics::agents;
use crate::analysis::report::RunMetrics;
use crate::env::grid_world::{self, Corner, GridWorld};
use crate::env::schedule::TaskSwitch;
use crate::env::{Env, TimeLimit};
use crate::error::{Error, Result};
use crate::experiment::check::Check;
use crate::experiment::kind::{Experiment, Grid, UnitArgs, scaled};
use crate::memory::FlowScaling;
use crate::rng::{self, Rng};
use crate::run::rundir::{self, RunControl, Tensor};
use crate::run::runloop::{self, Layout, Marks, Resumable, Start, Unit};
use std::any::Any;

/// The `[gridworld]` section. Defaults are Table 3.1 and §3.3.1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridworldConfig {
    /// The environment.
    #[serde(default)]
    pub env: GridEnvConfig,
    /// The goal schedule.
    #[serde(default)]
    pub schedule: GoalSchedule,
    /// Q(λ) hyperparameters shared by all agents.
    #[serde(default)]
    pub q_lambda: QLambdaParams,
    /// The agents to compare (default: the three of §3.3.1).
    #[serde(default = "default_agents")]
    pub agents: Vec<AgentSpec>,
    /// Per-epoch metric thresholds.
    #[serde(default)]
    pub metrics: GridMetrics,
    /// When to record the value functions of Fig 3.3.
    #[serde(default)]
    pub snapshot: Snapshot,
    /// Checkpoint every this many episodes (default: every epoch).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_every: Option<u64>,
}

/// `[gridworld.env]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridEnvConfig {
    /// Side of the square grid.
    pub size: usize,
    /// Step limit per episode (truncation).
    pub max_steps: u64,
    /// Reward of a successful pick-up (not stated in the thesis; Fig 3.3 implies 10).
    pub pickup_reward: f64,
}

impl Default for GridEnvConfig {
    fn default() -> Self {
        Self {
            size: 10,
            max_steps: 20_000,
            pickup_reward: 10.0,
        }
    }
}

/// `[gridworld.schedule]`: the goal rotates through `goals`, one per epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GoalSchedule {
    /// Number of epochs.
    pub epochs: u64,
    /// Episodes per epoch at scale 1.
    pub episodes_per_epoch: u64,
    /// The goal corner of each task, in rotation.
    pub goals: Vec<Corner>,
}

impl Default for GoalSchedule {
    fn default() -> Self {
        Self {
            epochs: 24,
            episodes_per_epoch: 10_000,
            goals: vec![Corner::UpperRight, Corner::LowerLeft],
        }
    }
}

/// How an agent's Q-table consolidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConsolidationKind {
    /// The control agent.
    None,
    /// Benna-Fusi chains.
    BennaFusi,
    /// Benna-Fusi chains with flows scaled by the eligibility trace.
    Modified,
}

/// `[[gridworld.agents]]`: one agent of the comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    /// Name (a directory name and the legend label).
    pub name: String,
    /// `none`, `benna_fusi` or `modified`.
    pub consolidation: ConsolidationKind,
    /// Benna-Fusi variables per Q-value `N` (Table 3.1: 3).
    #[serde(default = "default_n_variables")]
    pub n_variables: usize,
    /// `g_(1,2)` (Table 3.1: 1e-5).
    #[serde(default = "default_g12")]
    pub g12: f64,
    /// The eligibility-trace multiple of the modified agent (Table 3.1: 10).
    #[serde(default = "default_trace_scale")]
    pub trace_scale: f64,
    /// Which flows of a pair the modified agent scales by `trace_scale · e(s,a)`:
    /// `"inflow"` (default; §3.3.1, "the flow from Q^k(s,a) to Q^(k+1)(s,a)", and the
    /// `mod_inflow` option of the thesis author's `benna_fusi.py`: only what flows into the
    /// deeper variable, the scaled conductance clipped at 1) or `"all_flows"` (both directions
    /// and the leak, unclipped; this crate's reading before issue 11). Ignored by the other
    /// agents.
    #[serde(default)]
    pub trace_scaling: FlowScaling,
    /// Overrides `q_lambda.learning_rate` for this agent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learning_rate: Option<f64>,
}

fn default_n_variables() -> usize {
    3
}
fn default_g12() -> f64 {
    1e-5
}
fn default_trace_scale() -> f64 {
    10.0
}

fn default_agents() -> Vec<AgentSpec> {
    let spec = |name: &str, consolidation| AgentSpec {
        name: name.into(),
        consolidation,
        n_variables: default_n_variables(),
        g12: default_g12(),
        trace_scale: default_trace_scale(),
        trace_scaling: FlowScaling::default(),
        learning_rate: None,
    };
    vec![
        spec("control", ConsolidationKind::None),
        spec("benna_fusi", ConsolidationKind::BennaFusi),
        spec("modified_benna_fusi", ConsolidationKind::Modified),
    ]
}

impl AgentSpec {
    /// The agent's consolidation.
    pub fn consolidation(&self) -> Consolidation {
        match self.consolidation {
            ConsolidationKind::None => Consolidation::None,
            ConsolidationKind::BennaFusi => Consolidation::BennaFusi {
                n_variables: self.n_variables,
                g12: self.g12,
            },
            ConsolidationKind::Modified => Consolidation::Modified {
                n_variables: self.n_variables,
                g12: self.g12,
                trace_scale: self.trace_scale,
                scaling: self.trace_scaling,
            },
        }
    }
}

/// `[gridworld.metrics]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridMetrics {
    /// "Good policy": the moving-average episode length must drop below this (Fig 3.2: 13).
    pub good_policy_length: f64,
    /// Episodes in the moving average (Fig 3.2: 20).
    pub window: usize,
}

impl Default for GridMetrics {
    fn default() -> Self {
        Self {
            good_policy_length: 13.0,
            window: 20,
        }
    }
}

/// `[gridworld.snapshot]`: the Fig 3.3 snapshot of `V^k`, taken after episode
/// `floor(fraction · episodes_per_epoch)` of epoch `epoch` (0-based) of the first seed.
/// The default, the middle of epoch 22, is an upper-right epoch that follows eleven
/// switches, as in Fig 3.3 where `V^1` points at (10,10) and the hidden values still at (0,0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Snapshot {
    /// The epoch (0-based).
    pub epoch: u64,
    /// Position within the epoch, in [0, 1).
    pub fraction: f64,
}

impl Default for Snapshot {
    fn default() -> Self {
        Self {
            epoch: 22,
            fraction: 0.5,
        }
    }
}

impl GridworldConfig {
    /// Check every value (see [`Check`]).
    fn validate_section(&self, c: &Check<'_>) -> Result<()> {
        let e = &self.env;
        c.at_least("gridworld.env.size", e.size as u64, 2)?;
        c.at_least("gridworld.env.max_steps", e.max_steps, 1)?;
        c.ensure(
            e.pickup_reward.is_finite(),
            "gridworld.env.pickup_reward",
            "must be a finite number",
        )?;
        let s = &self.schedule;
        c.at_least("gridworld.schedule.epochs", s.epochs, 1)?;
        c.at_least(
            "gridworld.schedule.episodes_per_epoch",
            s.episodes_per_epoch,
            1,
        )?;
        c.ensure(
            !s.goals.is_empty(),
            "gridworld.schedule.goals",
            "must list at least one corner",
        )?;
        let q = &self.q_lambda;
        c.in_range("gridworld.q_lambda.gamma", q.gamma, 0.0, 1.0)?;
        c.in_range("gridworld.q_lambda.lambda", q.lambda, 0.0, 1.0)?;
        c.in_range("gridworld.q_lambda.epsilon", q.epsilon, 0.0, 1.0)?;
        c.positive("gridworld.q_lambda.learning_rate", q.learning_rate)?;
        c.agent_names("gridworld", self.agents.iter().map(|a| a.name.as_str()))?;
        for (i, a) in self.agents.iter().enumerate() {
            let f = |name: &str| format!("gridworld.agents[{i}].{name}");
            if let Some(lr) = a.learning_rate {
                c.positive(&f("learning_rate"), lr)?;
            }
            if a.consolidation != ConsolidationKind::None {
                c.at_least(&f("n_variables"), a.n_variables as u64, 2)?;
                c.at_most(
                    &f("n_variables"),
                    a.n_variables as u64,
                    64,
                    "Fig 3.3 draws one value map per variable",
                )?;
                c.positive(&f("g12"), a.g12)?;
                if a.consolidation == ConsolidationKind::Modified {
                    c.positive(&f("trace_scale"), a.trace_scale)?;
                }
                a.consolidation()
                    .chain_params()
                    .map_err(|err| Error::config(c.file, f("g12"), err.to_string()))?;
            }
        }
        c.positive(
            "gridworld.metrics.good_policy_length",
            self.metrics.good_policy_length,
        )?;
        c.at_least("gridworld.metrics.window", self.metrics.window as u64, 1)?;
        c.ensure(
            self.snapshot.epoch < s.epochs,
            "gridworld.snapshot.epoch",
            &format!("must be below schedule.epochs ({})", s.epochs),
        )?;
        c.ensure(
            (0.0..1.0).contains(&self.snapshot.fraction),
            "gridworld.snapshot.fraction",
            &format!("must be in [0, 1), got {}", self.snapshot.fraction),
        )?;
        if let Some(k) = self.checkpoint_every {
            c.at_least("gridworld.checkpoint_every", k, 1)?;
        }
        c.product(
            "gridworld.schedule.episodes_per_epoch",
            &[s.epochs, s.episodes_per_epoch],
        )?;
        // Per unit: the visible Q-table, its trace and the chain's hidden tables, each
        // size² states × 4 actions of f64.
        let tables = self.agents.iter().map(|a| a.n_variables).max().unwrap_or(1) + 2;
        let cells = (e.size as f64).powi(2) * 4.0;
        c.fits(
            "gridworld.env.size",
            cells * 8.0 * tables as f64,
            &format!("{tables} tables of size² × 4 actions"),
        )?;
        Ok(())
    }

    /// Episodes per epoch at `scale`.
    pub fn episodes_per_epoch(&self, scale: f64) -> u64 {
        scaled(self.schedule.episodes_per_epoch, scale)
    }
}

/// Column names of `episodes.csv`.
pub const EPISODE_COLUMNS: [&str; 6] = [
    "episode",
    "epoch",
    "task",
    "length",
    "return",
    "total_steps",
];
/// Column names of `epochs.csv`.
pub const EPOCH_COLUMNS: [&str; 7] = [
    "epoch",
    "task",
    "time_to_first_reward",
    "time_to_good_policy",
    "mean_length",
    "mean_return",
    "episodes",
];

/// Running per-epoch measurements.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct EpochTracker {
    steps: u64,
    episodes: u64,
    return_sum: f64,
    first_reward: Option<u64>,
    good_policy: Option<u64>,
    window: VecDeque<u64>,
    window_sum: u64,
}

impl EpochTracker {
    /// Record one episode: its length, whether it was rewarded, its return.
    fn record(&mut self, length: u64, rewarded: bool, ret: f64, m: &GridMetrics) {
        self.steps += length;
        self.episodes += 1;
        self.return_sum += ret;
        if rewarded && self.first_reward.is_none() {
            self.first_reward = Some(self.steps);
        }
        self.window.push_back(length);
        self.window_sum += length;
        if self.window.len() > m.window {
            self.window_sum -= self.window.pop_front().expect("non-empty");
        }
        if self.good_policy.is_none()
            && self.window.len() == m.window
            && (self.window_sum as f64 / m.window as f64) < m.good_policy_length
        {
            self.good_policy = Some(self.steps);
        }
    }

    /// The epoch's row of `epochs.csv` ([`EPOCH_COLUMNS`]).
    fn row(&self, epoch: u64, task: usize) -> [Option<f64>; 7] {
        let n = self.episodes.max(1) as f64;
        [
            Some(epoch as f64),
            Some(task as f64),
            self.first_reward.map(|v| v as f64),
            self.good_policy.map(|v| v as f64),
            Some(self.steps as f64 / n),
            Some(self.return_sum / n),
            Some(self.episodes as f64),
        ]
    }
}

/// Everything besides the Q-tables that a checkpoint must restore.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunState {
    /// The next episode to run (global, 0-based).
    episode: u64,
    total_steps: u64,
    agent_rng: Rng,
    env_rng: Rng,
    tracker: EpochTracker,
    episodes_csv_len: u64,
    epochs_csv_len: u64,
    tb_path: String,
    tb_len: u64,
    finished: bool,
}

impl Resumable<2> for RunState {
    fn marks(&mut self) -> Marks<'_, 2> {
        Marks {
            csv_lens: [&mut self.episodes_csv_len, &mut self.epochs_csv_len],
            tb_path: &mut self.tb_path,
            tb_len: &mut self.tb_len,
            finished: &mut self.finished,
            done: self.episode,
        }
    }
}

/// The Fig 3.3 snapshot of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueSnapshot {
    /// Epoch of the snapshot (0-based).
    pub epoch: u64,
    /// Global episode after which it was taken.
    pub episode: u64,
    /// Goal corner during that epoch.
    pub goal: Corner,
    /// Side of the grid.
    pub size: usize,
    /// `values[k-1][y · size + x] = V^k(x, y)`.
    pub values: Vec<Vec<f64>>,
}

/// File names inside a run's directory.
pub mod files {
    /// Per-episode metrics.
    pub const EPISODES: &str = "episodes.csv";
    /// Per-epoch metrics.
    pub const EPOCHS: &str = "epochs.csv";
    /// The checkpoint.
    pub const CHECKPOINT: &str = "checkpoint.safetensors";
    /// The Fig 3.3 snapshot.
    pub const SNAPSHOT: &str = "values_snapshot.json";
    /// TensorBoard event files.
    pub const TB_DIR: &str = "tb";
}

/// The run directory's logs (indices into [`Unit::logs`]), event file and checkpoint.
const LAYOUT: Layout<2> = Layout {
    logs: [
        (files::EPISODES, &EPISODE_COLUMNS),
        (files::EPOCHS, &EPOCH_COLUMNS),
    ],
    tb_dir: files::TB_DIR,
    checkpoint: files::CHECKPOINT,
};
/// `episodes.csv`.
const EPISODES: usize = 0;
/// `epochs.csv`.
const EPOCHS: usize = 1;

/// Run (or resume) one agent with one seed in `dir`; with `take_snapshot`, record the Fig 3.3
/// value functions (for agents with a chain). Returns the environment steps taken by this
/// invocation.
pub fn run_one(
    cfg: &GridworldConfig,
    scale: f64,
    agent_spec: &AgentSpec,
    seed: u64,
    take_snapshot: bool,
    dir: &Path,
    ctl: &RunControl,
) -> Result<u64> {
    let Some(mut run) = GridRun::start(cfg, scale, agent_spec, seed, dir, ctl)? else {
        return Ok(0);
    };
    let (epe, total) = (run.epe, run.total_episodes);
    let snapshot_episode = (cfg.snapshot.epoch * epe
        + (cfg.snapshot.fraction * epe as f64).floor() as u64)
        .min(total - 1);
    let take_snapshot = take_snapshot && run.agent.chain().is_some();
    let ck_every = cfg.checkpoint_every.unwrap_or(epe);
    while run.state.episode < total {
        let ep = run.state.episode;
        let (epoch, task) = (run.switch.epoch(ep), run.switch.task(ep));
        run.episode(ep, epoch, task)?;
        if take_snapshot && ep == snapshot_episode {
            run.snapshot(ep, epoch, task, dir)?;
        }

        run.state.episode += 1;
        let epoch_done = run.state.episode % epe == 0;
        if epoch_done {
            run.end_epoch(epoch, task)?;
        }
        let finished = run.state.episode == total;
        let interrupted = run.unit.interrupted();
        if finished || interrupted || runloop::crossed(ck_every, ep, run.state.episode) {
            run.checkpoint(finished)?;
        }
        run.unit.progress(1);
        if interrupted || run.unit.stop_now(finished) {
            break;
        }
    }
    Ok(run.steps_this_call)
}

/// One unit in progress: the agent, the grid world, the checkpointed state and the open
/// logs; [`run_one`] calls its steps in order.
struct GridRun<'a> {
    /// The experiment's section.
    cfg: &'a GridworldConfig,
    /// The agent's entry.
    spec: &'a AgentSpec,
    /// Episodes per epoch at this scale.
    epe: u64,
    /// Episodes in the run.
    total_episodes: u64,
    /// Which goal each episode has.
    switch: TaskSwitch,
    /// The grid world inside its step limit.
    env: TimeLimit<GridWorld>,
    /// The Q(λ) agent.
    agent: QLambda,
    /// The environment's seed, given to its first reset.
    env_seed: u64,
    /// What the checkpoint holds besides the Q-tables.
    state: RunState,
    /// The unit's logs and checkpoint.
    unit: Unit<2>,
    /// Environment steps of this invocation.
    steps_this_call: u64,
    /// Steps of the episodes since TensorBoard's last 100-episode mean.
    tb_length_sum: u64,
}

impl<'a> GridRun<'a> {
    /// Build the agent and the grid world and open the unit, fresh or from its checkpoint;
    /// `None` if the checkpoint says the unit finished.
    fn start(
        cfg: &'a GridworldConfig,
        scale: f64,
        spec: &'a AgentSpec,
        seed: u64,
        dir: &Path,
        ctl: &RunControl,
    ) -> Result<Option<Self>> {
        let epe = cfg.episodes_per_epoch(scale);
        let switch = TaskSwitch {
            episodes_per_epoch: epe,
            n_tasks: cfg.schedule.goals.len(),
        };
        let e = cfg.env;
        let world = GridWorld::new(e.size, cfg.schedule.goals[0], e.pickup_reward);
        let mut env = TimeLimit::new(world, e.max_steps);
        let mut params = cfg.q_lambda;
        if let Some(lr) = spec.learning_rate {
            params.learning_rate = lr;
        }
        let mut agent = QLambda::new(
            params,
            spec.consolidation(),
            env.inner().n_states(),
            grid_world::N_ACTIONS,
            rng::stream(seed, "agent"),
        )
        .map_err(|err| Error::Run(format!("agent {}: {err}", spec.name)))?;
        let (state, unit) = match Unit::start::<RunState>(dir, &LAYOUT, ctl)? {
            Start::Finished => return Ok(None),
            Start::Resume(mut ck) => {
                let ck_path = LAYOUT.checkpoint_path(dir);
                restore_tables(&mut agent, &ck.f64s, &ck_path)?;
                agent.set_rng(ck.state.agent_rng.clone());
                env.inner_mut().set_rng(ck.state.env_rng.clone());
                let unit = Unit::resume(dir, &LAYOUT, ctl, &mut ck.state)?;
                (ck.state, unit)
            }
            Start::Fresh => {
                let unit = Unit::create(dir, &LAYOUT, ctl)?;
                let st = RunState {
                    episode: 0,
                    total_steps: 0,
                    agent_rng: agent.rng().clone(),
                    env_rng: env.inner().rng().clone(),
                    tracker: EpochTracker::default(),
                    episodes_csv_len: 0,
                    epochs_csv_len: 0,
                    tb_path: unit.tb_path(),
                    tb_len: 0,
                    finished: false,
                };
                (st, unit)
            }
        };
        unit.progress(state.episode);
        Ok(Some(Self {
            cfg,
            spec,
            epe,
            total_episodes: cfg.schedule.epochs * epe,
            switch,
            env,
            agent,
            env_seed: rng::derive_seed(seed, "env"),
            state,
            unit,
            steps_this_call: 0,
            tb_length_sum: 0,
        }))
    }

    /// Episode `ep` with goal `task`, the agent learning at every step (Gymnasium: the
    /// environment is seeded on its first reset only); logged to `episodes.csv` and the
    /// epoch's measurements, and every 100 episodes their mean length to TensorBoard. A
    /// Q-table that stopped being finite ends the unit before the episode is logged.
    fn episode(&mut self, ep: u64, epoch: u64, task: usize) -> Result<()> {
        let (env, agent) = (&mut self.env, &mut self.agent);
        env.inner_mut().set_goal(self.cfg.schedule.goals[task]);
        let mut s = env.reset((ep == 0).then_some(self.env_seed));
        let (mut length, mut ret) = (0u64, 0.0);
        let rewarded = loop {
            let a = agent.act(s);
            let step = env.step(&a);
            agent.update(s, a, step.reward, step.obs, step.terminated);
            length += 1;
            ret += step.reward;
            s = step.obs;
            if step.done() {
                break step.terminated;
            }
        };
        agent.end_episode();
        // Every chain variable feeds the visible table at each step, so a non-finite value
        // anywhere shows here within one step ([`Unit::diverged`] keeps the last good
        // checkpoint).
        let mass: f64 = agent.q().iter().map(|v| v.abs()).sum();
        if let Some(bad) = runloop::non_finite(&[("sum |Q|", mass)]) {
            return Err(self.unit.diverged(&format!("episode {ep} ({bad})")));
        }
        let st = &mut self.state;
        st.total_steps += length;
        self.steps_this_call += length;
        st.tracker.record(length, rewarded, ret, &self.cfg.metrics);
        self.unit.logs[EPISODES].row(&[
            Some(ep as f64),
            Some(epoch as f64),
            Some(task as f64),
            Some(length as f64),
            Some(ret),
            Some(st.total_steps as f64),
        ])?;
        self.tb_length_sum += length;
        if (ep + 1).is_multiple_of(100) {
            let mean = self.tb_length_sum as f32 / 100.0;
            self.unit
                .tb
                .add_scalar("episode/length_mean100", mean, ep as i64)?;
            self.tb_length_sum = 0;
        }
        Ok(())
    }

    /// Write Fig 3.3's snapshot: every chain variable's value function after episode `ep`.
    fn snapshot(&self, ep: u64, epoch: u64, task: usize, dir: &Path) -> Result<()> {
        let snap = ValueSnapshot {
            epoch,
            episode: ep,
            goal: self.cfg.schedule.goals[task],
            size: self.cfg.env.size,
            values: (1..=self.spec.n_variables)
                .map(|k| self.agent.values(k))
                .collect(),
        };
        rundir::write_json_atomic(&dir.join(files::SNAPSHOT), &snap)
    }

    /// The epoch's end: its row of `epochs.csv` and its TensorBoard scalars (each table's
    /// mean |Q|); the next epoch's measurements start.
    fn end_epoch(&mut self, epoch: u64, task: usize) -> Result<()> {
        let row = self.state.tracker.row(epoch, task);
        self.unit.logs[EPOCHS].row(&row)?;
        let tb = &mut self.unit.tb;
        let step = epoch as i64;
        let t = &self.state.tracker;
        for (tag, v) in [
            ("epoch/time_to_first_reward", t.first_reward),
            ("epoch/time_to_good_policy", t.good_policy),
        ] {
            if let Some(v) = v {
                tb.add_scalar(tag, v as f32, step)?;
            }
        }
        tb.add_scalar("epoch/mean_length", row[4].unwrap_or(0.0) as f32, step)?;
        let has_chain = self.agent.chain().is_some();
        let n_tables = if has_chain { self.spec.n_variables } else { 1 };
        for k in 1..=n_tables {
            let tab = self.agent.table(k);
            let mean_abs = tab.iter().map(|v| v.abs()).sum::<f64>() / tab.len() as f64;
            tb.add_scalar(&format!("chain/mean_abs_q{k}"), mean_abs as f32, step)?;
        }
        self.state.tracker = EpochTracker::default();
        Ok(())
    }

    /// Take a checkpoint: the Q-tables (with a chain, its hidden variables), the random
    /// streams and the logs.
    fn checkpoint(&mut self, finished: bool) -> Result<()> {
        self.state.agent_rng = self.agent.rng().clone();
        self.state.env_rng = self.env.inner().rng().clone();
        let mut tensors = vec![("q", Tensor::F64(self.agent.q()))];
        if let Some(chain) = self.agent.chain() {
            tensors.push(("hidden", Tensor::F64(chain.hidden_all())));
        }
        self.unit.checkpoint(&mut self.state, finished, &tensors)
    }
}

/// Restore the Q-tables (with a chain, its hidden variables) from a checkpoint's 64-bit tensors.
fn restore_tables(
    agent: &mut QLambda,
    f64s: &std::collections::HashMap<String, Vec<f64>>,
    path: &Path,
) -> Result<()> {
    let bad = |m: &str| Error::Invalid {
        path: path.to_owned(),
        message: m.to_string(),
    };
    let q = f64s
        .get("q")
        .ok_or_else(|| bad("checkpoint lacks the Q-table"))?;
    if q.len() != agent.q().len() {
        return Err(bad("checkpoint Q-table does not match the config's grid"));
    }
    agent.q_mut().copy_from_slice(q);
    if let Some(chain) = agent.chain_mut() {
        let h = f64s
            .get("hidden")
            .ok_or_else(|| bad("checkpoint lacks the Benna-Fusi chain"))?;
        if h.len() != chain.hidden_all().len() {
            return Err(bad("checkpoint chain does not match the config's agent"));
        }
        chain.hidden_all_mut().copy_from_slice(h);
    }
    Ok(())
}

/// Per-epoch results of one run, read back from its `epochs.csv`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpochSeries {
    /// Time to first reward per epoch.
    pub time_to_first_reward: Vec<Option<f64>>,
    /// Time to learn a good policy per epoch (`None`: never within the epoch).
    pub time_to_good_policy: Vec<Option<f64>>,
    /// Mean episode length per epoch.
    pub mean_length: Vec<Option<f64>>,
}

/// Read a run's per-epoch results (one row per complete epoch). A non-finite value in a
/// column read here is refused ([`rundir::require_finite`]).
pub fn read_epochs(dir: &Path) -> Result<EpochSeries> {
    let path = dir.join(files::EPOCHS);
    let rows = rundir::read_columns(
        &path,
        &["time_to_first_reward", "time_to_good_policy", "mean_length"],
    )?;
    let col = |i: usize| rows.iter().map(|r| r[i]).collect();
    Ok(EpochSeries {
        time_to_first_reward: col(0),
        time_to_good_policy: col(1),
        mean_length: col(2),
    })
}

impl Experiment for GridworldConfig {
    fn validate(&self, c: &Check<'_>, _scale: f64) -> Result<()> {
        self.validate_section(c)
    }

    fn scaled_lengths(&self) -> Vec<(String, u64)> {
        vec![(
            "gridworld.schedule.episodes_per_epoch".into(),
            self.schedule.episodes_per_epoch,
        )]
    }

    fn grid(&self, scale: f64) -> Option<Grid> {
        let per = self
            .schedule
            .epochs
            .saturating_mul(self.episodes_per_epoch(scale));
        Some(Grid::uniform(
            self.agents.iter().map(|a| a.name.as_str()),
            per,
            "episodes",
        ))
    }

    fn run_unit(&self, u: &UnitArgs<'_>) -> Result<u64> {
        // The first seed's units keep snapshots of their values (Fig 3.3).
        let spec = &self.agents[u.agent];
        run_one(self, u.scale, spec, u.seed, u.seed_index == 0, u.dir, u.ctl)
    }

    fn figures(&self, scale: f64, seeds: &[u64], root: &Path) -> Result<()> {
        figures::report(self, scale, seeds, root).map(|_| ())
    }

    fn no_metrics(&self, _name: &str) -> Option<String> {
        None
    }

    fn metrics(&self, summary: &serde_json::Value, path: &Path, m: &mut RunMetrics) -> Result<()> {
        metrics::add(self, &agents(path, summary)?, m);
        Ok(())
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
