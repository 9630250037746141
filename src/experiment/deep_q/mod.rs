//! Chapter 3's deep experiments (§3.3.2–3.3.3, §3.7): soft Q-learning agents, control and
//! Benna-Fusi, trained on CartPole, CartPoleLong and Catcher, in rotation or alone.
//!
//! One config section `[deep_q]` describes every figure: the task rotation, the epoch
//! schedule, the shared agent hyperparameters (Table 3.2), the agents compared (each may
//! override its learning rate, replay size, minimum ε or schedule), the metrics and which
//! figure the report draws. `experiments/fig3_4_*.toml` … `fig3_11_*.toml` are the thesis'
//! figures.
//!
//! # What is measured (precisely)
//! - **Test episodes** (`test_episodes = "extra"`, the default): after every `test_every` (10)
//!   training episodes *of the epoch* (after training episode `i` of the epoch, 0-based,
//!   whenever `(i + 1) % test_every == 0`), one test episode on the epoch's task with the test
//!   policy (`agent.test_policy`, no learning, no ε), in a separate copy of the environment
//!   with its own random stream, so testing never changes what the agent trains on. With
//!   `"in_epoch"`, the thesis author's script (the multi-task figure configs): episode `i` of
//!   the epoch is itself the test when `i % test_every == 0` (so an epoch of 20,000 has 2,000
//!   tests and 18,000 training episodes), played on the training environment with the test
//!   policy; its experiences enter the replay (the online agent trains on them), ε decays and
//!   a per-episode target moves after it, but no replay batch follows it; a test "after `n`
//!   episodes" then counts the earlier tests among the `n`.
//! - **Time to (re)learn** (Fig 3.4, 3.6–3.8): the number of training episodes into the epoch
//!   at the first test episode where the mean of the last `window` (10) test returns *of this
//!   epoch* is strictly above the task's threshold (450 CartPole and CartPoleLong, 10
//!   Catcher). With `full_window` (default) the mean only counts once the epoch has had
//!   `window` test episodes, so the earliest possible value is `window · test_every` = 100
//!   (`"in_epoch"`: 90, the 10th test being episode 90 of the epoch);
//!   without it, partial windows count from the first test. Empty in `epochs.csv` (∞ in the
//!   figures) if it never happens within the epoch.
//! - **Mean reward per epoch** (Fig 3.4, bottom): the mean return of the epoch's training
//!   episodes (`reward_measure = "train"`, default; the thesis' "reward per episode averaged
//!   over each epoch") or of its test episodes (`"test"`). Both are in `epochs.csv`.
//! - **Learning curves** (Fig 3.5, 3.9–3.11): the trailing moving average of the last
//!   `curve_window` test returns (1000 for Fig 3.5, 100 for the others; fewer at the start
//!   of the run), against the training episode after which the test ran; mean ± 1 s.d. over
//!   seeds.
//!
//! # Scale
//! `scale_mode = "epochs"` (multi-task figures): every epoch has `scale ·
//! episodes_per_epoch` episodes (rounded, at least 1), the number of epochs is kept, and ε's
//! decay per episode becomes `decay^(1/scale)` so that ε follows the thesis' curve as a
//! fraction of the epoch, and so does a target network moved once per episode
//! (`agent.target_update = "episode"`: `1 − τ` becomes `(1 − τ)^(1/scale)`; per-update τ and
//! the chains are not rescaled). `scale_mode = "truncate"` (single-task figures): the run is the
//! first `scale` fraction of the thesis' run — the same episodes, ε schedule and curve
//! window, stopped early — so a reduced figure is the beginning of the full one.
//!
//! # Decisions where the thesis is silent
//! - Observations are normalised per component, `(x − mean) / std` ([`ObsNorm`]; the thesis
//!   does not say). `env.cart_pole_obs` (CartPole and CartPoleLong) defaults to the raw
//!   state; `env.catcher_obs` (PLE's game state: paddle x, paddle velocity, fruit x, fruit y
//!   in pixels and pixels per frame) to the state divided by the 64-pixel screen size. The
//!   thesis author's public TensorFlow script divides Cart-Pole's state by the fixed scales
//!   `[0.75, 0.75, 0.07, 0.3]` and standardises Catcher's with the means
//!   `[29.9, 0.16, 22.5, 24.7]` and standard deviations `[13.9, 2.04, 17.4, 23.4]`
//!   ([`ObsNorm::AUTHOR_CART_POLE`], [`ObsNorm::AUTHOR_CATCHER`]); the reproduction configs
//!   `experiments/fig3_*.toml` use those. With Catcher's raw state the online control agent
//!   had not learnt Catcher after 3,000 episodes, with the /64 one it catches ≈ 11 fruit per
//!   episode after 600, as §3.3.3 reports ("all agents were able to learn a consistently
//!   good policy"). PLE's game-over reward is 0 here (the thesis states only the +1 / −1 of
//!   catching and missing).
//! - The 500-step limit: `agent.truncation` (`agent::soft_q::Truncation`) says whether the
//!   last transition of a time-limited episode bootstraps (`"bootstrap"`, the default,
//!   Gymnasium's semantics) or is terminal (`"terminal"`, as the thesis author's code stores
//!   it — gym's CartPole-v1 reports `done` at the limit and the script sets `done` at step 500
//!   of Catcher); the reproduction configs follow the author.
//! - The target network's schedule (`agent.target_update`: after every update, the default,
//!   or once per episode with a copy at every epoch start, as the author's script), the
//!   initial weights (`agent.weight_init`) and the backflow gates' count
//!   (`chain.backflow_schedule`): the multi-task configs (`fig3_4`, `fig3_6`, `fig3_8`) follow
//!   the author, whose once-per-episode target decides Fig 3.4
//!   (`docs/results/fig3_4_e2500/ablations/`); the online configs keep the defaults.
//! - Each task's environment keeps one random stream across its epochs; the test copies have
//!   their own.
//! - Several tasks share the network with one set of task gains and biases per distinct task;
//!   a task's γ comes from `[deep_q.gamma]`.
//!
//! A run diverging (a non-finite loss, or a non-finite weight found when a checkpoint is
//! due) stops with an error naming the agent, seed and episode; its last checkpoint, which
//! was finite, stays in place.

pub mod figures;
pub mod metrics;

use std::collections::VecDeque;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agent::soft_q::{
    ChainSpec, Consolidation, Diverged, SoftQ, SoftQParams, SoftQState, TargetUpdate, TrainEvery,
    TrainStats,
};
use crate::analysis::metrics::agents;
use crate::analysis::report::RunMetrics;
use crate::env::{CartPole, Catcher, Env, Step, TimeLimit, cart_pole, catcher};
use crate::error::{Error, Result};
use crate::experiment::agents::AgentEntry;
use crate::experiment::check::Check;
use crate::experiment::kind::{Experiment, Grid, UnitArgs, scaled};
use crate::rng::{self, Rng};
use crate::run::rundir::{self, Loaded, RunControl, Tensor};
use crate::run::runloop::{self, Layout, Marks, Resumable, Start, Unit};
use crate::run::tensorboard::EventWriter;
use std::any::Any;

/// A task of the rotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// CartPole-v1.
    CartPole,
    /// CartPole with the pole doubled (§3.7.2).
    CartPoleLong,
    /// PLE's Catcher.
    Catcher,
}

impl TaskKind {
    /// Its name in files and figures.
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::CartPole => "cart_pole",
            TaskKind::CartPoleLong => "cart_pole_long",
            TaskKind::Catcher => "catcher",
        }
    }

    /// Its name as the thesis writes it.
    pub fn title(self) -> &'static str {
        match self {
            TaskKind::CartPole => "Cart-Pole",
            TaskKind::CartPoleLong => "Cart-PoleLong",
            TaskKind::Catcher => "Catcher",
        }
    }
}

/// How `--scale` shortens the experiment (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleMode {
    /// Shorter epochs, same number of epochs, ε decay rescaled.
    Epochs,
    /// The first `scale` fraction of the run.
    Truncate,
}

/// Where an epoch's test episodes come from (Table 3.2 gives only "Test Frequency (Episodes)
/// 10"; see the module docs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TestEpisodes {
    /// After every `test_every` training episodes, one extra test episode on its own copy of
    /// the environment: nothing is learnt from it, and ε and the target do not move.
    #[default]
    Extra,
    /// The thesis author's script: episode `i` of the epoch (0-based) is a test episode when
    /// `i % test_every == 0`, played on the training environment; its experiences enter the
    /// replay (the online agent trains on them as it plays) and ε and a per-episode target
    /// move after it as after any episode, but no replay batch follows it. The epoch's
    /// `episodes_per_epoch` include its tests.
    InEpoch,
}

/// Which figure the report draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReportKind {
    /// Fig 3.4 / 3.8: time to (re)learn per task (top), mean reward per epoch (bottom).
    Relearn,
    /// Fig 3.6 / 3.7: time to (re)learn, one panel per agent group, one figure per task.
    EpochLengths,
    /// Fig 3.5, 3.9–3.11: moving average of test reward against training episodes.
    Curve,
}

/// Per-epoch reward measure of the relearn figure's bottom row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardMeasure {
    /// Mean return of the training episodes.
    Train,
    /// Mean return of the test episodes.
    Test,
}

/// A value per task kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerTask {
    /// CartPole-v1.
    pub cart_pole: f64,
    /// CartPoleLong.
    pub cart_pole_long: f64,
    /// Catcher.
    pub catcher: f64,
}

impl PerTask {
    /// The value for `task`.
    pub fn get(&self, task: TaskKind) -> f64 {
        match task {
            TaskKind::CartPole => self.cart_pole,
            TaskKind::CartPoleLong => self.cart_pole_long,
            TaskKind::Catcher => self.catcher,
        }
    }
}

fn default_gamma() -> PerTask {
    PerTask {
        cart_pole: 0.95,
        cart_pole_long: 0.95,
        catcher: 0.99,
    }
}

fn default_thresholds() -> PerTask {
    PerTask {
        cart_pole: 450.0,
        cart_pole_long: 450.0,
        catcher: 10.0,
    }
}

/// A per-component observation normalisation `(x − mean) / std`, applied to every
/// observation of the task (training and test episodes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObsNorm {
    /// Subtracted from each component.
    pub mean: [f64; OBS_DIM],
    /// Divides each component after the mean is subtracted (finite, > 0).
    pub std: [f64; OBS_DIM],
}

impl ObsNorm {
    /// The raw state.
    pub const IDENTITY: Self = Self {
        mean: [0.0; OBS_DIM],
        std: [1.0; OBS_DIM],
    };
    /// Catcher's state divided by the 64-pixel screen size (this crate's default; exactly
    /// the earlier `catcher_obs_scale = 1/64`, as 64 is a power of two).
    pub const CATCHER_SCREEN: Self = Self {
        mean: [0.0; OBS_DIM],
        std: [64.0; OBS_DIM],
    };
    /// Cart-Pole (cart position, cart velocity, pole angle, pole angular velocity) divided by
    /// fixed scales, as the thesis author's public TensorFlow script does
    /// (`state_means = [0, 0, 0, 0]`, `state_stds = [0.75, 0.75, 0.07, 0.3]`).
    pub const AUTHOR_CART_POLE: Self = Self {
        mean: [0.0; OBS_DIM],
        std: [0.75, 0.75, 0.07, 0.3],
    };
    /// Catcher (paddle x, paddle velocity, fruit x, fruit y) standardised with the means and
    /// standard deviations of the thesis author's public TensorFlow script.
    pub const AUTHOR_CATCHER: Self = Self {
        mean: [29.88745927, 0.15930137, 22.5392288, 24.73781436],
        std: [13.89457683, 2.04087944, 17.41686248, 23.38546788],
    };

    fn is_identity(&self) -> bool {
        *self == Self::IDENTITY
    }

    /// `(x − mean) / std` per component.
    pub fn apply(&self, mut obs: Vec<f64>) -> Vec<f64> {
        if !self.is_identity() {
            for ((x, m), s) in obs.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / s;
            }
        }
        obs
    }

    fn validate(&self, c: &Check<'_>, field: &str) -> Result<()> {
        for i in 0..OBS_DIM {
            c.ensure(
                self.mean[i].is_finite(),
                &format!("{field}.mean[{i}]"),
                &format!("must be a finite number, got {}", self.mean[i]),
            )?;
            c.positive(&format!("{field}.std[{i}]"), self.std[i])?;
        }
        Ok(())
    }
}

/// `[deep_q.env]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeepEnvConfig {
    /// Normalisation of CartPole's and CartPoleLong's observations (the thesis is silent;
    /// default: the raw state, [`ObsNorm::IDENTITY`]; the thesis author's code:
    /// [`ObsNorm::AUTHOR_CART_POLE`], which the reproduction configs use).
    pub cart_pole_obs: ObsNorm,
    /// Normalisation of Catcher's observations (the thesis is silent; default: the state
    /// / 64, [`ObsNorm::CATCHER_SCREEN`]; the thesis author's code:
    /// [`ObsNorm::AUTHOR_CATCHER`], which the reproduction configs use).
    pub catcher_obs: ObsNorm,
    /// Catcher's game-over reward (PLE: −5; the thesis states none, so 0).
    pub catcher_loss_reward: f64,
    /// Catcher's lives per episode: the episode ends at the miss that takes the last one (the
    /// thesis is silent; default: PLE's 3, [`catcher::INIT_LIVES`]; the thesis author's code:
    /// `Catcher(init_lives=1)`, an episode ends at the first miss, which the reproduction
    /// configs use). With one life a test episode scores above Fig 3.4's threshold of 10 only
    /// by catching every fruit up to the 11th; with three it may miss two.
    pub catcher_lives: u32,
    /// CartPoleLong's pole half-length (CartPole-v1: 0.5).
    pub long_half_length: f64,
}

impl Default for DeepEnvConfig {
    fn default() -> Self {
        Self {
            cart_pole_obs: ObsNorm::IDENTITY,
            catcher_obs: ObsNorm::CATCHER_SCREEN,
            catcher_loss_reward: 0.0,
            catcher_lives: catcher::INIT_LIVES,
            long_half_length: cart_pole::LONG_HALF_LENGTH,
        }
    }
}

/// `[deep_q.metrics]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeepMetrics {
    /// Test episodes in the time-to-(re)learn moving average (Fig 3.4: 10).
    pub window: usize,
    /// Only count full windows (see the module docs).
    pub full_window: bool,
    /// "Learnt" thresholds on the moving average (strictly above).
    pub threshold: PerTask,
    /// Bottom row of the relearn figure.
    pub reward_measure: RewardMeasure,
    /// Test episodes in the learning-curve moving average (Fig 3.5: 1000; Fig 3.9–3.11: 100).
    pub curve_window: usize,
    /// Points per plotted learning curve (the CSV keeps every test).
    pub curve_points: usize,
}

impl Default for DeepMetrics {
    fn default() -> Self {
        Self {
            window: 10,
            full_window: true,
            threshold: default_thresholds(),
            reward_measure: RewardMeasure::Train,
            curve_window: 1000,
            curve_points: 200,
        }
    }
}

/// `[deep_q.report]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeepReport {
    /// Which figure.
    pub kind: ReportKind,
    /// File stems: one for `relearn` and `curve`, one per task for `epoch_lengths`.
    pub figures: Vec<String>,
    /// The figure's title (the stem's figure number is prefixed).
    #[serde(default)]
    pub title: String,
}

/// How an agent's shared parameters consolidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeepConsolidation {
    /// The control.
    None,
    /// Benna-Fusi chains.
    BennaFusi,
}

/// `[[deep_q.agents]]`: one agent of the comparison: its name, its consolidation and
/// schedule ([`DeepOptions`]), and any [`SoftQParams`] field it changes of `[deep_q.agent]`
/// (e.g. `learning_rate`, `buffer_size`, `epsilon_min`).
pub type DeepAgentSpec = AgentEntry<DeepOptions>;

/// The deep Q-learning experiment's options per agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeepOptions {
    /// Legend label (default: the name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// `none` or `benna_fusi`.
    pub consolidation: DeepConsolidation,
    /// The chains (Benna-Fusi agents).
    #[serde(default)]
    pub chain: ChainSpec,
    /// Overrides `deep_q.episodes_per_epoch`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes_per_epoch: Option<u64>,
    /// Overrides `deep_q.epochs`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epochs: Option<u64>,
    /// Panel of the `epoch_lengths` figure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub group: Option<String>,
}

impl DeepAgentSpec {
    /// The legend label.
    pub fn label(&self) -> &str {
        self.options.label.as_deref().unwrap_or(&self.name)
    }

    /// The agent's consolidation.
    pub fn consolidation(&self) -> Consolidation {
        match self.options.consolidation {
            DeepConsolidation::None => Consolidation::None,
            DeepConsolidation::BennaFusi => Consolidation::BennaFusi(self.options.chain),
        }
    }
}

/// The `[deep_q]` section. Defaults are Table 3.2 (multi-task column) and §3.3.2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeepQConfig {
    /// The task rotation, one task per epoch.
    #[serde(default = "default_tasks")]
    pub tasks: Vec<TaskKind>,
    /// Number of epochs (Table 3.2: 40).
    #[serde(default = "default_epochs")]
    pub epochs: u64,
    /// Training episodes per epoch at scale 1 (Table 3.2: 20,000).
    #[serde(default = "default_episodes_per_epoch")]
    pub episodes_per_epoch: u64,
    /// Step limit per episode (Table 3.2: 500), a truncation.
    #[serde(default = "default_max_steps")]
    pub max_steps: u64,
    /// Training episodes between test episodes (Table 3.2: 10).
    #[serde(default = "default_test_every")]
    pub test_every: u64,
    /// Where the test episodes come from.
    #[serde(default)]
    pub test_episodes: TestEpisodes,
    /// How `--scale` shortens the run.
    #[serde(default = "default_scale_mode")]
    pub scale_mode: ScaleMode,
    /// Environment settings.
    #[serde(default)]
    pub env: DeepEnvConfig,
    /// Discount per task (Table 3.2: 0.95 CartPole, 0.99 Catcher).
    #[serde(default = "default_gamma")]
    pub gamma: PerTask,
    /// Hyperparameters shared by every agent.
    #[serde(default)]
    pub agent: SoftQParams,
    /// The agents to compare.
    pub agents: Vec<DeepAgentSpec>,
    /// Metrics.
    #[serde(default)]
    pub metrics: DeepMetrics,
    /// The figure.
    pub report: DeepReport,
    /// Checkpoint every this many episodes (and at every epoch end); default 2000.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_every: Option<u64>,
}

fn default_tasks() -> Vec<TaskKind> {
    vec![TaskKind::CartPole, TaskKind::Catcher]
}
fn default_epochs() -> u64 {
    40
}
fn default_episodes_per_epoch() -> u64 {
    20_000
}
fn default_max_steps() -> u64 {
    500
}
fn default_test_every() -> u64 {
    10
}
fn default_scale_mode() -> ScaleMode {
    ScaleMode::Epochs
}

/// One agent's schedule at a given scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Episodes per epoch.
    pub episodes_per_epoch: u64,
    /// Epochs begun (the last may be partial when truncated).
    pub epochs: u64,
    /// Training episodes in the whole run.
    pub total_episodes: u64,
    /// ε decay per episode.
    pub epsilon_decay: f64,
    /// τ of the soft target update (rescaled like ε's decay when it applies once per
    /// episode, `agent.target_update = "episode"`).
    pub tau: f32,
}

/// The bytes of one replay transition: two observations (≤ 8 floats each here), action,
/// reward, done.
const TRANSITION_BYTES: f64 = 4.0 * (2.0 * 8.0 + 3.0);

impl DeepQConfig {
    /// Check every value (see [`Check`]).
    fn validate_section(&self, c: &Check<'_>) -> Result<()> {
        c.ensure(
            !self.tasks.is_empty(),
            "deep_q.tasks",
            "must list at least one task",
        )?;
        c.at_least("deep_q.epochs", self.epochs, 1)?;
        c.at_least("deep_q.episodes_per_epoch", self.episodes_per_epoch, 1)?;
        c.at_least("deep_q.max_steps", self.max_steps, 1)?;
        c.at_least("deep_q.test_every", self.test_every, 1)?;
        self.validate_env(c)?;
        self.validate_shared_agent(c)?;
        c.agent_names("deep_q", self.agents.iter().map(|a| a.name.as_str()))?;
        for (i, s) in self.agents.iter().enumerate() {
            self.validate_agent(c, i, s)?;
        }
        self.validate_metrics_and_report(c)
    }

    /// The environments' settings and the discounts.
    fn validate_env(&self, c: &Check<'_>) -> Result<()> {
        let e = &self.env;
        e.cart_pole_obs.validate(c, "deep_q.env.cart_pole_obs")?;
        e.catcher_obs.validate(c, "deep_q.env.catcher_obs")?;
        c.ensure(
            e.catcher_loss_reward.is_finite(),
            "deep_q.env.catcher_loss_reward",
            "must be a finite number",
        )?;
        c.at_least("deep_q.env.catcher_lives", u64::from(e.catcher_lives), 1)?;
        c.positive("deep_q.env.long_half_length", e.long_half_length)?;
        for (name, g) in [
            ("cart_pole", self.gamma.cart_pole),
            ("cart_pole_long", self.gamma.cart_pole_long),
            ("catcher", self.gamma.catcher),
        ] {
            c.in_range(&format!("deep_q.gamma.{name}"), g, 0.0, 1.0)?;
        }
        Ok(())
    }

    /// The `[deep_q.agent]` hyperparameters every agent starts from.
    fn validate_shared_agent(&self, c: &Check<'_>) -> Result<()> {
        let a = &self.agent;
        a.check()
            .map_err(|(f, m)| Error::config(c.file, format!("deep_q.agent.{f}"), m))?;
        c.fits(
            "deep_q.agent.buffer_size",
            a.buffer_size as f64 * TRANSITION_BYTES,
            "the replay buffer",
        )
    }

    /// Agent `i`'s schedule, its chain and its parameters as merged.
    fn validate_agent(&self, c: &Check<'_>, i: usize, s: &DeepAgentSpec) -> Result<()> {
        let f = |name: &str| format!("deep_q.agents[{i}].{name}");
        // A shared value the agent keeps is named where it was written.
        let at = |name: &str| match s.sets(name) || (name == "buffer_size" && s.sets("replay_size"))
        {
            true => f(name),
            false => format!("deep_q.agent.{name}"),
        };
        let o = &s.options;
        if let Some(n) = o.episodes_per_epoch {
            c.at_least(&f("episodes_per_epoch"), n, 1)?;
        }
        if let Some(n) = o.epochs {
            c.at_least(&f("epochs"), n, 1)?;
        }
        let field = match o.episodes_per_epoch {
            Some(_) => f("episodes_per_epoch"),
            None => "deep_q.episodes_per_epoch".into(),
        };
        c.product(
            &field,
            &[
                o.episodes_per_epoch.unwrap_or(self.episodes_per_epoch),
                o.epochs.unwrap_or(self.epochs),
            ],
        )?;
        let params = s
            .params(&self.agent)
            .and_then(|p| p.check().map(|()| p))
            .map_err(|(n, m)| Error::config(c.file, at(&n), m))?;
        c.fits(
            &at("buffer_size"),
            params.buffer_size as f64 * TRANSITION_BYTES,
            "the replay buffer",
        )?;
        if o.consolidation == DeepConsolidation::BennaFusi {
            let chain = &o.chain;
            c.at_least(&f("chain.n_variables"), chain.n_variables as u64, 2)?;
            c.positive(&f("chain.g12"), chain.g12)?;
            if let Some(k) = chain.step_every {
                c.at_least(&f("chain.step_every"), k, 1)?;
            }
            c.ensure(
                chain.init_sd_scale.is_finite() && chain.init_sd_scale >= 0.0,
                &f("chain.init_sd_scale"),
                &format!("must be a finite number ≥ 0, got {}", chain.init_sd_scale),
            )?;
            chain
                .chain_params(&params)
                .map_err(|err| Error::config(c.file, f("chain.g12"), err.to_string()))?;
        }
        c.ensure(
            params.train_every == TrainEvery::Step || params.batch_size <= params.buffer_size,
            &f("buffer_size"),
            &format!(
                "must be at least agent.batch_size ({}): experiences are sampled \
                 without replacement",
                params.batch_size
            ),
        )?;
        c.ensure(
            params.min_replay() <= params.buffer_size,
            "deep_q.agent.min_replay",
            &format!(
                "must not exceed the replay size ({}) of agent '{}'",
                params.buffer_size, s.name
            ),
        )?;
        if self.report.kind == ReportKind::EpochLengths {
            c.ensure(
                o.group.is_some(),
                &f("group"),
                "every agent needs a group (its panel) for report.kind = \"epoch_lengths\"",
            )?;
        }
        Ok(())
    }

    /// The metrics' windows and thresholds, the report's figures and the checkpoint cadence.
    fn validate_metrics_and_report(&self, c: &Check<'_>) -> Result<()> {
        let m = &self.metrics;
        c.at_least("deep_q.metrics.window", m.window as u64, 1)?;
        c.at_least("deep_q.metrics.curve_window", m.curve_window as u64, 1)?;
        c.at_least("deep_q.metrics.curve_points", m.curve_points as u64, 2)?;
        for (name, t) in [
            ("cart_pole", m.threshold.cart_pole),
            ("cart_pole_long", m.threshold.cart_pole_long),
            ("catcher", m.threshold.catcher),
        ] {
            c.ensure(
                t.is_finite(),
                &format!("deep_q.metrics.threshold.{name}"),
                "must be a finite number",
            )?;
        }
        let r = &self.report;
        let want = match r.kind {
            ReportKind::EpochLengths => self.distinct_tasks().len(),
            _ => 1,
        };
        c.ensure(
            r.figures.len() == want,
            "deep_q.report.figures",
            &format!(
                "must name {want} figure file stem(s) for this report kind, got {}",
                r.figures.len()
            ),
        )?;
        for stem in &r.figures {
            c.ensure(
                !stem.is_empty()
                    && stem
                        .chars()
                        .all(|ch| ch.is_ascii_alphanumeric() || "_-.".contains(ch)),
                "deep_q.report.figures",
                &format!("'{stem}' must be a file stem of letters, digits, '_', '-' or '.'"),
            )?;
        }
        if let Some(k) = self.checkpoint_every {
            c.at_least("deep_q.checkpoint_every", k, 1)?;
        }
        Ok(())
    }

    /// The distinct tasks in order of first appearance (one set of gains and biases each).
    pub fn distinct_tasks(&self) -> Vec<TaskKind> {
        let mut out = Vec::new();
        for &t in &self.tasks {
            if !out.contains(&t) {
                out.push(t);
            }
        }
        out
    }

    /// The agent's hyperparameters: the shared ones with its overrides.
    pub fn agent_params(&self, spec: &DeepAgentSpec) -> Result<SoftQParams> {
        spec.run_params(&self.agent)
    }

    /// What `scale` shortens, per agent, with the field that sets it: each epoch's episodes
    /// (`scale_mode = "epochs"`) or the whole run's (`"truncate"`).
    pub fn scaled_lengths(&self) -> Vec<(String, u64)> {
        self.agents
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let epe = a
                    .options
                    .episodes_per_epoch
                    .unwrap_or(self.episodes_per_epoch);
                let field = match a.options.episodes_per_epoch {
                    Some(_) => format!("deep_q.agents[{i}].episodes_per_epoch"),
                    None => "deep_q.episodes_per_epoch".into(),
                };
                match self.scale_mode {
                    ScaleMode::Epochs => (field, epe),
                    ScaleMode::Truncate => (
                        field,
                        epe.saturating_mul(a.options.epochs.unwrap_or(self.epochs)),
                    ),
                }
            })
            .collect()
    }

    /// The agent's schedule at `scale` (see the module docs).
    pub fn schedule(&self, spec: &DeepAgentSpec, scale: f64) -> Schedule {
        let epe = spec
            .options
            .episodes_per_epoch
            .unwrap_or(self.episodes_per_epoch);
        let epochs = spec.options.epochs.unwrap_or(self.epochs);
        let decay = self.agent.epsilon_decay;
        let tau = self.agent.tau;
        match self.scale_mode {
            ScaleMode::Epochs => {
                let scaled = scaled(epe, scale);
                // A factor kept per episode, so that `1/scale` thesis episodes' worth is kept
                // per shortened one (exact at scale 1: `powf(1.0)`).
                let per_episode = |keep: f64| keep.powf(epe as f64 / scaled as f64);
                Schedule {
                    episodes_per_epoch: scaled,
                    epochs,
                    total_episodes: scaled.saturating_mul(epochs),
                    epsilon_decay: per_episode(decay),
                    // A target moved once per episode keeps its ≈ 1/τ episodes of lag as the
                    // same fraction of an epoch: 1 − τ' = (1 − τ)^(1/scale).
                    tau: match self.agent.target_update {
                        TargetUpdate::Episode => (1.0 - per_episode(1.0 - tau as f64)) as f32,
                        TargetUpdate::Update => tau,
                    },
                }
            }
            ScaleMode::Truncate => {
                let total = scaled(epe.saturating_mul(epochs), scale);
                Schedule {
                    episodes_per_epoch: epe,
                    epochs: total.div_ceil(epe),
                    total_episodes: total,
                    epsilon_decay: decay,
                    tau,
                }
            }
        }
    }

    /// Test episodes in the learning-curve moving average.
    pub fn curve_window(&self) -> usize {
        self.metrics.curve_window
    }
}

/// A task's environment: CartPole(-Long) or Catcher inside the step limit, with its
/// observation normalisation.
#[derive(Debug, Clone)]
enum TaskEnv {
    CartPole(TimeLimit<CartPole>, ObsNorm),
    Catcher(TimeLimit<Catcher>, ObsNorm),
}

impl TaskEnv {
    /// The environment of `task`, drawing from `rng`.
    fn new(task: TaskKind, cfg: &DeepQConfig, rng: Rng) -> Self {
        match task {
            TaskKind::CartPole | TaskKind::CartPoleLong => {
                let mut env = CartPole::new();
                if task == TaskKind::CartPoleLong {
                    env.set_half_length(cfg.env.long_half_length);
                }
                env.set_rng(rng);
                TaskEnv::CartPole(TimeLimit::new(env, cfg.max_steps), cfg.env.cart_pole_obs)
            }
            TaskKind::Catcher => {
                let mut env = Catcher::new();
                env.set_loss_reward(cfg.env.catcher_loss_reward);
                env.set_init_lives(cfg.env.catcher_lives);
                env.set_rng(rng);
                TaskEnv::Catcher(TimeLimit::new(env, cfg.max_steps), cfg.env.catcher_obs)
            }
        }
    }

    /// Its random stream.
    fn rng(&self) -> &Rng {
        match self {
            TaskEnv::CartPole(e, _) => e.inner().rng(),
            TaskEnv::Catcher(e, _) => e.inner().rng(),
        }
    }

    /// Replace its random stream (resuming).
    fn set_rng(&mut self, rng: Rng) {
        match self {
            TaskEnv::CartPole(e, _) => e.inner_mut().set_rng(rng),
            TaskEnv::Catcher(e, _) => e.inner_mut().set_rng(rng),
        }
    }

    /// Start an episode: the normalised first observation.
    fn reset(&mut self) -> Vec<f64> {
        match self {
            TaskEnv::CartPole(e, n) => n.apply(e.reset(None)),
            TaskEnv::Catcher(e, n) => n.apply(e.reset(None)),
        }
    }

    /// Take action `a`: the step, its observation normalised.
    fn step(&mut self, a: usize) -> Step<Vec<f64>> {
        let (mut st, n) = match self {
            TaskEnv::CartPole(e, n) => (e.step(&a), *n),
            TaskEnv::Catcher(e, n) => (e.step(&a), *n),
        };
        st.obs = n.apply(st.obs);
        st
    }
}

/// CartPole and Catcher both observe 4 numbers and take 2 actions (the thesis trains both on
/// one network for this reason).
const OBS_DIM: usize = 4;
/// Actions of every task.
const N_ACTIONS: usize = 2;

/// Column names of `episodes.csv` (one row per training episode).
pub const EPISODE_COLUMNS: [&str; 10] = [
    "episode",
    "epoch",
    "task",
    "length",
    "return",
    "epsilon",
    "updates",
    "loss",
    "q_mean",
    "total_steps",
];
/// Column names of `tests.csv` (one row per test episode): `episode` is the run's episode
/// count when the test ran, `episode_in_epoch` the epoch's episodes before it (its training
/// episodes, with extra tests; with in-epoch tests every earlier episode, tests included,
/// which is the test's own index in the epoch).
pub const TEST_COLUMNS: [&str; 7] = [
    "episode",
    "epoch",
    "task",
    "episode_in_epoch",
    "length",
    "return",
    "window_mean",
];
/// Column names of `epochs.csv`.
pub const EPOCH_COLUMNS: [&str; 7] = [
    "epoch",
    "task",
    "time_to_learn",
    "mean_train_return",
    "mean_test_return",
    "episodes",
    "tests",
];

/// File names inside a run's directory.
pub mod files {
    /// Per training episode.
    pub const EPISODES: &str = "episodes.csv";
    /// Per test episode.
    pub const TESTS: &str = "tests.csv";
    /// Per epoch.
    pub const EPOCHS: &str = "epochs.csv";
    /// The checkpoint.
    pub const CHECKPOINT: &str = "checkpoint.safetensors";
    /// TensorBoard event files.
    pub const TB_DIR: &str = "tb";
}

/// The run directory's logs (indices into [`Unit::logs`]), event file and checkpoint.
const LAYOUT: Layout<3> = Layout {
    logs: [
        (files::EPISODES, &EPISODE_COLUMNS),
        (files::TESTS, &TEST_COLUMNS),
        (files::EPOCHS, &EPOCH_COLUMNS),
    ],
    tb_dir: files::TB_DIR,
    checkpoint: files::CHECKPOINT,
};
/// `episodes.csv`.
const EPISODES: usize = 0;
/// `tests.csv`.
const TESTS: usize = 1;
/// `epochs.csv`.
const EPOCHS: usize = 2;

/// Running per-epoch measurements.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct EpochTracker {
    episodes: u64,
    train_return_sum: f64,
    tests: u64,
    test_return_sum: f64,
    window: VecDeque<f64>,
    time_to_learn: Option<u64>,
}

impl EpochTracker {
    /// Record a test that ran after `at` episodes of the epoch; returns the window mean when it
    /// counts.
    fn test(&mut self, ret: f64, at: u64, m: &DeepMetrics, threshold: f64) -> Option<f64> {
        self.tests += 1;
        self.test_return_sum += ret;
        self.window.push_back(ret);
        if self.window.len() > m.window {
            self.window.pop_front();
        }
        if m.full_window && self.window.len() < m.window {
            return None;
        }
        let mean = self.window.iter().sum::<f64>() / self.window.len() as f64;
        if self.time_to_learn.is_none() && mean > threshold {
            self.time_to_learn = Some(at);
        }
        Some(mean)
    }

    /// The epoch's row of `epochs.csv` ([`EPOCH_COLUMNS`]).
    fn row(&self, epoch: u64, task: usize) -> [Option<f64>; 7] {
        let mean = |s: f64, n: u64| (n > 0).then(|| s / n as f64);
        [
            Some(epoch as f64),
            Some(task as f64),
            self.time_to_learn.map(|v| v as f64),
            mean(self.train_return_sum, self.episodes),
            mean(self.test_return_sum, self.tests),
            Some(self.episodes as f64),
            Some(self.tests as f64),
        ]
    }
}

/// Everything besides the agent's tensors that a checkpoint restores.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunState {
    /// The next episode (global, 0-based; in-epoch tests count).
    episode: u64,
    total_steps: u64,
    agent: SoftQState,
    env_rngs: Vec<Rng>,
    test_env_rngs: Vec<Rng>,
    tracker: EpochTracker,
    episodes_csv_len: u64,
    tests_csv_len: u64,
    epochs_csv_len: u64,
    tb_path: String,
    tb_len: u64,
    finished: bool,
}

impl Resumable<3> for RunState {
    fn marks(&mut self) -> Marks<'_, 3> {
        Marks {
            csv_lens: [
                &mut self.episodes_csv_len,
                &mut self.tests_csv_len,
                &mut self.epochs_csv_len,
            ],
            tb_path: &mut self.tb_path,
            tb_len: &mut self.tb_len,
            finished: &mut self.finished,
            done: self.episode,
        }
    }
}

/// Build the agent of `spec` for `seed`.
pub fn build_agent(
    cfg: &DeepQConfig,
    spec: &DeepAgentSpec,
    sched: &Schedule,
    seed: u64,
) -> Result<SoftQ> {
    let mut params = cfg.agent_params(spec)?;
    params.epsilon_decay = sched.epsilon_decay;
    params.tau = sched.tau;
    SoftQ::new(
        OBS_DIM,
        N_ACTIONS,
        cfg.distinct_tasks().len(),
        params,
        spec.consolidation(),
        rng::stream(seed, "agent"),
    )
    .map_err(|e| Error::Run(format!("agent {}: {e}", spec.name)))
}

/// Run (or resume) one agent with one seed in `dir`. Returns the environment steps taken by
/// this invocation (training and test).
pub fn run_one(
    cfg: &DeepQConfig,
    scale: f64,
    spec: &DeepAgentSpec,
    seed: u64,
    dir: &Path,
    ctl: &RunControl,
) -> Result<u64> {
    let Some(mut run) = DeepRun::start(cfg, scale, spec, seed, dir, ctl)? else {
        return Ok(0);
    };
    let (epe, total) = (run.sched.episodes_per_epoch, run.sched.total_episodes);
    let ck_every = cfg.checkpoint_every.unwrap_or(2000);
    while run.state.episode < total {
        let at = run.begin_episode();
        // The episode is the author's test, or a training episode an extra test may follow.
        let test = if run.in_epoch_test_due(at) {
            Some(run.in_epoch_test(at)?)
        } else {
            run.train_episode(at)?;
            if run.extra_test_due(at) {
                Some(run.extra_test(at)?)
            } else {
                None
            }
        };
        if let Some(t) = test {
            run.log_test(at, &t)?;
        }

        run.state.episode += 1;
        let epoch_done = run.state.episode % epe == 0 || run.state.episode == total;
        if epoch_done {
            run.end_epoch(at)?;
        }
        let finished = run.state.episode == total;
        let interrupted = run.unit.interrupted();
        if finished
            || interrupted
            || epoch_done
            || runloop::crossed(ck_every, at.ep, run.state.episode)
        {
            run.checkpoint(finished)?;
        }
        run.unit.progress(1);
        if interrupted || run.unit.stop_now(finished) {
            break;
        }
    }
    Ok(run.steps_this_call)
}

/// One unit in progress: the agent, its environments, the checkpointed state and the open
/// logs; [`run_one`] calls its steps in order.
struct DeepRun<'a> {
    /// The experiment's section.
    cfg: &'a DeepQConfig,
    /// The agent's episode schedule at this scale.
    sched: Schedule,
    /// The distinct tasks of the rotation (one set of task gains and biases each).
    distinct: Vec<TaskKind>,
    /// The soft Q-learning agent.
    agent: SoftQ,
    /// Each distinct task's training environment.
    envs: Vec<TaskEnv>,
    /// Each distinct task's copy for the extra test episodes (its own random stream).
    test_envs: Vec<TaskEnv>,
    /// What the checkpoint holds besides the agent's tensors.
    state: RunState,
    /// The unit's logs and checkpoint.
    unit: Unit<3>,
    /// Environment steps of this invocation (training and test).
    steps_this_call: u64,
    /// TensorBoard's 100-episode means.
    tb_acc: TbAccumulator,
}

/// Where an episode sits in the run.
#[derive(Debug, Clone, Copy)]
struct At {
    /// The global episode (0-based; in-epoch tests count).
    ep: u64,
    /// Its epoch.
    epoch: u64,
    /// Its index in the epoch.
    in_epoch: u64,
    /// The epoch's task.
    kind: TaskKind,
    /// The task's index into the distinct tasks.
    ti: usize,
}

/// A test episode's results, as `tests.csv` logs them.
#[derive(Debug, Clone, Copy)]
struct TestResult {
    /// Its return.
    ret: f64,
    /// Its length in steps.
    length: u64,
    /// The epoch's episodes before it (see [`TEST_COLUMNS`]).
    at: u64,
    /// The run's episode count logged with it.
    logged_episode: u64,
}

impl<'a> DeepRun<'a> {
    /// Build the agent and the environments and open the unit, fresh or from its checkpoint;
    /// `None` if the checkpoint says the unit finished.
    fn start(
        cfg: &'a DeepQConfig,
        scale: f64,
        spec: &DeepAgentSpec,
        seed: u64,
        dir: &Path,
        ctl: &RunControl,
    ) -> Result<Option<Self>> {
        let sched = cfg.schedule(spec, scale);
        let distinct = cfg.distinct_tasks();
        let mut agent = build_agent(cfg, spec, &sched, seed)?;
        let envs_for = |stream: &str| -> Vec<TaskEnv> {
            let name = |t: TaskKind| format!("{stream}.{}", t.name());
            let env = |t: TaskKind| TaskEnv::new(t, cfg, rng::stream(seed, &name(t)));
            distinct.iter().map(|&t| env(t)).collect()
        };
        let mut envs = envs_for("env");
        let mut test_envs = envs_for("test_env");
        let (state, unit) = match Unit::start::<RunState>(dir, &LAYOUT, ctl)? {
            Start::Finished => return Ok(None),
            Start::Resume(mut ck) => {
                let epe = sched.episodes_per_epoch;
                restore(&mut ck, &mut agent, &mut envs, &mut test_envs, epe, dir)?;
                let unit = Unit::resume(dir, &LAYOUT, ctl, &mut ck.state)?;
                (ck.state, unit)
            }
            Start::Fresh => {
                let unit = Unit::create(dir, &LAYOUT, ctl)?;
                let st = RunState {
                    episode: 0,
                    total_steps: 0,
                    agent: agent.state(),
                    env_rngs: envs.iter().map(|e| e.rng().clone()).collect(),
                    test_env_rngs: test_envs.iter().map(|e| e.rng().clone()).collect(),
                    tracker: EpochTracker::default(),
                    episodes_csv_len: 0,
                    tests_csv_len: 0,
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
            sched,
            distinct,
            agent,
            envs,
            test_envs,
            state,
            unit,
            steps_this_call: 0,
            tb_acc: TbAccumulator::default(),
        }))
    }

    /// Where the next episode sits; at an epoch's start the agent clears its replay and resets
    /// ε (§3.3.2) and the epoch's measurements restart; the agent takes the task and its γ.
    fn begin_episode(&mut self) -> At {
        let ep = self.state.episode;
        let epe = self.sched.episodes_per_epoch;
        let (epoch, in_epoch) = (ep / epe, ep % epe);
        let kind = self.cfg.tasks[(epoch % self.cfg.tasks.len() as u64) as usize];
        let ti = self
            .distinct
            .iter()
            .position(|&d| d == kind)
            .expect("distinct");
        if in_epoch == 0 {
            self.agent.begin_epoch();
            self.state.tracker = EpochTracker::default();
        }
        self.agent.set_task(ti, self.cfg.gamma.get(kind) as f32);
        At {
            ep,
            epoch,
            in_epoch,
            kind,
            ti,
        }
    }

    /// Whether the episode is one of the author's in-epoch tests (`test_episodes = "in_epoch"`).
    fn in_epoch_test_due(&self, at: At) -> bool {
        self.cfg.test_episodes == TestEpisodes::InEpoch
            && at.in_epoch.is_multiple_of(self.cfg.test_every)
    }

    /// The author's test episode: the test policy on the training environment, its
    /// experiences learnt from, but no replay batch after it.
    fn in_epoch_test(&mut self, at: At) -> Result<TestResult> {
        let (length, ret, _) = play(&mut self.agent, &mut self.envs[at.ti], Policy::Test, true)
            .map_err(|d| diverged(&self.unit, d, at.ep))?;
        self.agent.end_episode_without_replay();
        self.state.total_steps += length;
        self.steps_this_call += length;
        Ok(TestResult {
            ret,
            length,
            at: at.in_epoch,
            logged_episode: at.ep,
        })
    }

    /// A training episode (ε-greedy, learning; the end-of-episode training), logged to
    /// `episodes.csv` and, as means over 100 episodes, to TensorBoard.
    fn train_episode(&mut self, at: At) -> Result<()> {
        let (length, ret, mut stats) =
            play(&mut self.agent, &mut self.envs[at.ti], Policy::Train, true)
                .map_err(|d| diverged(&self.unit, d, at.ep))?;
        let epsilon = self.agent.epsilon();
        let end = self.agent.end_episode();
        if let Some(s) = end.map_err(|d| diverged(&self.unit, d, at.ep))? {
            merge(&mut stats, &s);
        }
        let st = &mut self.state;
        st.total_steps += length;
        self.steps_this_call += length;
        st.tracker.episodes += 1;
        st.tracker.train_return_sum += ret;
        let has_stats = stats.updates > 0;
        self.unit.logs[EPISODES].row(&[
            Some(at.ep as f64),
            Some(at.epoch as f64),
            Some(at.ti as f64),
            Some(length as f64),
            Some(ret),
            Some(epsilon),
            Some(self.agent.updates() as f64),
            has_stats.then_some(stats.loss),
            has_stats.then_some(stats.q),
            Some(st.total_steps as f64),
        ])?;
        self.tb_acc.add(ret, length, &stats);
        if self.tb_acc.episodes == 100 {
            self.tb_acc
                .write(&mut self.unit.tb, at.ep as i64, epsilon)?;
        }
        Ok(())
    }

    /// Whether an extra test follows the training episode: after every `test_every` training
    /// episodes of the epoch (`test_episodes = "extra"`).
    fn extra_test_due(&self, at: At) -> bool {
        self.cfg.test_episodes == TestEpisodes::Extra
            && (at.in_epoch + 1).is_multiple_of(self.cfg.test_every)
    }

    /// An extra test episode: the test policy on the task's test copy of the environment,
    /// nothing learnt.
    fn extra_test(&mut self, at: At) -> Result<TestResult> {
        let (length, ret, _) = play(
            &mut self.agent,
            &mut self.test_envs[at.ti],
            Policy::Test,
            false,
        )
        .map_err(|d| diverged(&self.unit, d, at.ep))?;
        self.steps_this_call += length;
        Ok(TestResult {
            ret,
            length,
            at: self.state.tracker.episodes,
            logged_episode: at.ep + 1,
        })
    }

    /// Count a test in the epoch's time-to-(re)learn window and log it to `tests.csv` and
    /// TensorBoard.
    fn log_test(&mut self, at: At, t: &TestResult) -> Result<()> {
        let m = &self.cfg.metrics;
        let mean = self
            .state
            .tracker
            .test(t.ret, t.at, m, m.threshold.get(at.kind));
        self.unit.logs[TESTS].row(&[
            Some(t.logged_episode as f64),
            Some(at.epoch as f64),
            Some(at.ti as f64),
            Some(t.at as f64),
            Some(t.length as f64),
            Some(t.ret),
            mean,
        ])?;
        let tag = format!("test/return_{}", at.kind.name());
        self.unit.tb.add_scalar(&tag, t.ret as f32, at.ep as i64)
    }

    /// The epoch's end: its row of `epochs.csv` and its TensorBoard scalars (with a chain,
    /// how far its first two variables are apart).
    fn end_epoch(&mut self, at: At) -> Result<()> {
        let row = self.state.tracker.row(at.epoch, at.ti);
        self.unit.logs[EPOCHS].row(&row)?;
        let tb = &mut self.unit.tb;
        let step = at.epoch as i64;
        if let Some(t) = self.state.tracker.time_to_learn {
            tb.add_scalar("epoch/time_to_learn", t as f32, step)?;
        }
        if let Some(r) = row[3] {
            tb.add_scalar("epoch/mean_train_return", r as f32, step)?;
        }
        if let Some((diff, mag)) = self.agent.chain_stats() {
            tb.add_scalar("chain/mean_abs_u1_minus_u2", diff as f32, step)?;
            tb.add_scalar("chain/mean_abs_u2", mag as f32, step)?;
        }
        Ok(())
    }

    /// Take a checkpoint of the agent, the environments' random streams and the logs; a
    /// weight no longer finite ends the run instead, keeping the last checkpoint.
    fn checkpoint(&mut self, finished: bool) -> Result<()> {
        let last = self.state.episode - 1;
        self.agent
            .check_finite()
            .map_err(|d| diverged(&self.unit, d, last))?;
        let st = &mut self.state;
        st.agent = self.agent.state();
        st.env_rngs = self.envs.iter().map(|e| e.rng().clone()).collect();
        st.test_env_rngs = self.test_envs.iter().map(|e| e.rng().clone()).collect();
        let named = self.agent.tensors();
        let tensors: Vec<(&str, Tensor<'_>)> = named
            .iter()
            .map(|(n, t)| (n.as_str(), Tensor::F32(t)))
            .collect();
        self.unit.checkpoint(st, finished, &tensors)
    }
}

/// Restore the agent and the environments' random streams from `ck`. A unit lengthened
/// (`cascade extend`) after stopping mid-epoch goes on with that epoch, so the row its early
/// end wrote to `epochs.csv` is dropped.
fn restore(
    ck: &mut Loaded<RunState>,
    agent: &mut SoftQ,
    envs: &mut [TaskEnv],
    test_envs: &mut [TaskEnv],
    epe: u64,
    dir: &Path,
) -> Result<()> {
    let ck_path = LAYOUT.checkpoint_path(dir);
    let st = &ck.state;
    agent
        .restore(&st.agent, &ck.f32s)
        .map_err(|e| Error::Invalid {
            path: ck_path.clone(),
            message: format!("{e} (was the config changed?)"),
        })?;
    if st.env_rngs.len() != envs.len() || st.test_env_rngs.len() != test_envs.len() {
        return Err(Error::Invalid {
            path: ck_path,
            message: "checkpoint tasks do not match the config's".into(),
        });
    }
    for (e, r) in envs.iter_mut().zip(&st.env_rngs) {
        e.set_rng(r.clone());
    }
    for (e, r) in test_envs.iter_mut().zip(&st.test_env_rngs) {
        e.set_rng(r.clone());
    }
    if ck.state.finished && !ck.state.episode.is_multiple_of(epe) {
        let path = dir.join(files::EPOCHS);
        ck.state.epochs_csv_len = rundir::len_before_last_row(&path, ck.state.epochs_csv_len)?;
    }
    Ok(())
}

/// The error ending a unit whose agent diverged (`d`) in training episode `episode`.
fn diverged(unit: &Unit<3>, d: Diverged, episode: u64) -> Error {
    unit.diverged(&format!(
        "{} is not finite after {} gradient updates (training episode {episode})",
        d.what, d.updates
    ))
}

/// Which policy plays an episode.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Policy {
    /// ε-greedy over the soft policy ([`SoftQ::act`]).
    Train,
    /// The test policy ([`SoftQ::act_test`]).
    Test,
}

/// Play one episode of `env` to its end; with `learn`, every transition goes to the agent
/// (which stores it and, when it trains per step, trains). Returns the length, the return and
/// the statistics of the training done on the way.
fn play(
    agent: &mut SoftQ,
    env: &mut TaskEnv,
    policy: Policy,
    learn: bool,
) -> std::result::Result<(u64, f64, TrainStats), Diverged> {
    let mut obs = env.reset();
    let (mut length, mut ret) = (0u64, 0.0);
    let mut stats = TrainStats::default();
    loop {
        let a = match policy {
            Policy::Train => agent.act(&obs),
            Policy::Test => agent.act_test(&obs),
        };
        let step = env.step(a);
        if learn {
            let (r, term, trunc) = (step.reward, step.terminated, step.truncated);
            if let Some(s) = agent.observe(&obs, a, r, &step.obs, term, trunc)? {
                merge(&mut stats, &s);
            }
        }
        length += 1;
        ret += step.reward;
        let done = step.done();
        obs = step.obs;
        if done {
            return Ok((length, ret, stats));
        }
    }
}

/// Fold `s` into `total`: losses and means weighted by their updates.
fn merge(total: &mut TrainStats, s: &TrainStats) {
    let n = (total.updates + s.updates).max(1) as f64;
    let (a, b) = (total.updates as f64 / n, s.updates as f64 / n);
    total.loss = a * total.loss + b * s.loss;
    total.q = a * total.q + b * s.q;
    total.target = a * total.target + b * s.target;
    total.updates += s.updates;
}

/// Means over 100 episodes for TensorBoard (not checkpointed: TensorBoard is diagnostics).
#[derive(Debug, Default)]
struct TbAccumulator {
    episodes: u64,
    ret: f64,
    length: f64,
    stats: TrainStats,
}

impl TbAccumulator {
    /// Add one training episode.
    fn add(&mut self, ret: f64, length: u64, s: &TrainStats) {
        self.episodes += 1;
        self.ret += ret;
        self.length += length as f64;
        merge(&mut self.stats, s);
    }

    /// Write the means at `step` and start over.
    fn write(&mut self, tb: &mut EventWriter, step: i64, epsilon: f64) -> Result<()> {
        let n = self.episodes as f64;
        tb.add_scalar("episode/return_mean100", (self.ret / n) as f32, step)?;
        tb.add_scalar("episode/length_mean100", (self.length / n) as f32, step)?;
        tb.add_scalar("train/epsilon", epsilon as f32, step)?;
        if self.stats.updates > 0 {
            tb.add_scalar("train/loss", self.stats.loss as f32, step)?;
            tb.add_scalar("train/q_mean", self.stats.q as f32, step)?;
            tb.add_scalar("train/target_mean", self.stats.target as f32, step)?;
        }
        *self = Self::default();
        Ok(())
    }
}

/// Per-epoch results of one run, read back from its `epochs.csv` (empty: not started).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EpochSeries {
    /// Task index (into the distinct tasks) per epoch.
    pub task: Vec<usize>,
    /// Time to (re)learn per epoch (`None`: never within the epoch).
    pub time_to_learn: Vec<Option<f64>>,
    /// Mean training return per epoch.
    pub mean_train_return: Vec<Option<f64>>,
    /// Mean test return per epoch.
    pub mean_test_return: Vec<Option<f64>>,
}

/// Read a run's per-epoch results (one row per complete epoch). A non-finite value in a
/// column read here is refused ([`rundir::require_finite`]).
pub fn read_epochs(dir: &Path) -> Result<EpochSeries> {
    let path = dir.join(files::EPOCHS);
    let rows = rundir::read_columns(
        &path,
        &[
            "task",
            "time_to_learn",
            "mean_train_return",
            "mean_test_return",
        ],
    )?;
    let col = |i: usize| rows.iter().map(|r| r[i]).collect();
    Ok(EpochSeries {
        task: rows.iter().map(|r| r[0].unwrap_or(0.0) as usize).collect(),
        time_to_learn: col(1),
        mean_train_return: col(2),
        mean_test_return: col(3),
    })
}

/// One test episode read back from `tests.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TestEpisode {
    /// Training episodes completed before it.
    pub episode: f64,
    /// Its length in steps.
    pub length: f64,
    /// Its return.
    pub ret: f64,
}

/// A run's test episodes. A non-finite value in a column read here is refused
/// ([`rundir::require_finite`]).
pub fn read_tests(dir: &Path) -> Result<Vec<TestEpisode>> {
    let path = dir.join(files::TESTS);
    let rows = rundir::read_columns(&path, &["episode", "length", "return"])?;
    Ok(rows
        .iter()
        .filter_map(|r| {
            Some(TestEpisode {
                episode: r[0]?,
                length: r[1]?,
                ret: r[2]?,
            })
        })
        .collect())
}

impl Experiment for DeepQConfig {
    fn resolve_agents(&mut self) {
        for a in &mut self.agents {
            a.resolve(&self.agent);
        }
    }

    fn validate(&self, c: &Check<'_>, _scale: f64) -> Result<()> {
        self.validate_section(c)
    }

    fn scaled_lengths(&self) -> Vec<(String, u64)> {
        DeepQConfig::scaled_lengths(self)
    }

    fn grid(&self, scale: f64) -> Option<Grid> {
        Some(Grid {
            agents: self
                .agents
                .iter()
                .map(|a| (a.name.clone(), self.schedule(a, scale).total_episodes))
                .collect(),
            counts: "episodes",
        })
    }

    fn run_unit(&self, u: &UnitArgs<'_>) -> Result<u64> {
        run_one(self, u.scale, &self.agents[u.agent], u.seed, u.dir, u.ctl)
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

    /// The epochs, and the scale under `scale_mode = "truncate"` (under `"epochs"` the scale
    /// sets every epoch's length and ε's decay).
    fn growable_lengths(&self) -> Vec<String> {
        let mut paths = vec![
            "/deep_q/epochs".to_string(),
            "/deep_q/agents/0/epochs".into(),
        ];
        if self.scale_mode == ScaleMode::Truncate {
            paths.push("/scale".into());
        }
        paths
    }

    /// `new_scale` (under `scale_mode = "truncate"` only) and `epochs` (the experiment's and
    /// every agent's override), each at least its present value.
    fn extend(
        &mut self,
        scale: &mut f64,
        new_scale: Option<f64>,
        epochs: Option<u64>,
    ) -> Result<()> {
        let bad = |option: &str, message: String| Error::config("<command line>", option, message);
        if new_scale.is_none() && epochs.is_none() {
            return Err(bad(
                "extend",
                "nothing to extend: give --scale or --epochs".into(),
            ));
        }
        if let Some(s) = new_scale {
            if self.scale_mode != ScaleMode::Truncate {
                return Err(bad(
                    "--scale",
                    format!(
                        "under deep_q.scale_mode = \"epochs\" the scale sets every epoch's \
                         length and ε's decay, so a run at another scale begins differently; \
                         lengthen this one with --epochs (the scale stays {scale})"
                    ),
                ));
            }
            if s.is_nan() || s < *scale {
                return Err(bad(
                    "--scale",
                    format!(
                        "must be at least the run's scale {scale} (a run is lengthened, never \
                         shortened), got {s}"
                    ),
                ));
            }
            *scale = s;
        }
        if let Some(n) = epochs {
            let most = self
                .agents
                .iter()
                .filter_map(|a| a.options.epochs)
                .fold(self.epochs, u64::max);
            if n < most {
                return Err(bad(
                    "--epochs",
                    format!(
                        "must be at least the run's {most} epochs (a run is lengthened, never \
                         shortened), got {n}"
                    ),
                ));
            }
            self.epochs = n;
            for a in &mut self.agents {
                if a.options.epochs.is_some() {
                    a.options.epochs = Some(n);
                }
            }
        }
        Ok(())
    }

    fn as_any(&self) -> &dyn Any {
        self
    }

    /// Settings drop the figure's table, which a deep-Q section requires: a placeholder lets
    /// them read back (unit settings drop it again).
    fn complete_settings(section: &mut serde_json::Map<String, serde_json::Value>) {
        section
            .entry("report")
            .or_insert_with(|| serde_json::json!({ "kind": "relearn", "figures": [] }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observation_normalisation_is_per_component_and_keeps_the_old_catcher_scale() {
        let raw = vec![32.0, -3.0, 10.5, 63.0];
        assert_eq!(ObsNorm::IDENTITY.apply(raw.clone()), raw);
        // `std = 64` is bit for bit the former `catcher_obs_scale = 1/64`.
        let by_64: Vec<f64> = raw.iter().map(|v| v * (1.0 / 64.0)).collect();
        assert_eq!(ObsNorm::CATCHER_SCREEN.apply(raw.clone()), by_64);
        let cp = ObsNorm::AUTHOR_CART_POLE.apply(vec![0.75, -1.5, 0.035, 0.3]);
        assert_eq!(cp, [1.0, -2.0, 0.5, 1.0]);
        let c =
            ObsNorm::AUTHOR_CATCHER.apply(vec![29.88745927 + 13.89457683, 0.15930137, 0.0, 0.0]);
        assert!((c[0] - 1.0).abs() < 1e-12 && c[1] == 0.0 && c[2] < 0.0 && c[3] < 0.0);
        let d = DeepEnvConfig::default();
        assert_eq!(
            (d.cart_pole_obs, d.catcher_obs),
            (ObsNorm::IDENTITY, ObsNorm::CATCHER_SCREEN)
        );
    }

    #[test]
    fn catcher_lives_reach_the_game_and_default_to_ples() {
        let mut cfg: DeepQConfig = toml::from_str(
            "tasks = [\"catcher\"]\n[[agents]]\nname = \"c\"\nconsolidation = \"none\"\n\
             [report]\nkind = \"relearn\"\nfigures = [\"f\"]\n",
        )
        .unwrap();
        assert_eq!(cfg.env.catcher_lives, catcher::INIT_LIVES);
        for lives in [1, 3, 5] {
            cfg.env.catcher_lives = lives;
            let TaskEnv::Catcher(env, _) =
                TaskEnv::new(TaskKind::Catcher, &cfg, crate::rng::stream(0, "t"))
            else {
                panic!("a Catcher task makes a Catcher game");
            };
            assert_eq!(env.inner().init_lives(), lives);
        }
    }

    #[test]
    fn scaled_epochs_rescale_a_per_episode_tau_like_epsilon_decay() {
        let text = |target: &str| {
            format!(
                r#"tasks = ["cart_pole"]
episodes_per_epoch = 20000
[agent]
target_update = "{target}"
tau = 0.01
epsilon_decay = 0.9995
[[agents]]
name = "c"
consolidation = "none"
[report]
kind = "relearn"
figures = ["f"]
"#
            )
        };
        let cfg = |t: &str| -> DeepQConfig { toml::from_str(&text(t)).unwrap() };
        let (ep, up) = (cfg("episode"), cfg("update"));
        let spec = &ep.agents[0];
        // Scale 1: τ untouched (bit for bit).
        assert_eq!(ep.schedule(spec, 1.0).tau, 0.01);
        // Scale 1/8: 8 per-episode moves of 0.01 become one, as ε's 8 decays do.
        let s = ep.schedule(spec, 0.125);
        assert_eq!(s.episodes_per_epoch, 2500);
        assert!((s.epsilon_decay - 0.9995f64.powi(8)).abs() < 1e-12);
        assert!(
            (s.tau as f64 - (1.0 - 0.99f64.powi(8))).abs() < 1e-7,
            "{}",
            s.tau
        );
        // Per-update τ is not rescaled.
        assert_eq!(up.schedule(&up.agents[0], 0.125).tau, 0.01);
    }
}
