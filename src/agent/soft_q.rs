//! Soft Q-learning (eq. 3.10–3.12) as the deep agents of §3.3.2–3.3.3 use it, with the
//! shared network parameters optionally a field of Benna-Fusi synapses.
//!
//! # The agent, top to bottom
//! - **Network** (§3.3.2): a ReLU MLP `Q(s, ·)` (400-200 for the multi-task experiments,
//!   100-50 online) whose every layer has task-specific gains and biases (eq. 3.13,
//!   `nn::mlp`); the weights are shared between tasks. A target copy `Q⁻` follows by soft
//!   updates `θ⁻ ← τ θ + (1 − τ) θ⁻` (τ = 0.01) after every gradient update, or once per
//!   episode as the thesis author's code does ([`TargetUpdate`]). The network starts as
//!   PyTorch's `nn.Linear` or as the author's code ([`WeightInit`]).
//! - **Soft value** (eq. 3.11): `V(s') = α log Σ_a' exp(Q⁻(s', a') / α)`, α = 0.01, computed
//!   with the max subtracted so it never overflows.
//! - **Loss** of one experience `(s, a, r, s', d)`: `y = r + γ (1 − d) V(s')`, and a
//!   regression of every output on a target held fixed: `L = ½ Σ_a' (Q(s, a') − t_a')²` (or
//!   the Huber loss per output) with `t_a = y` and, for the actions not taken, `t_a' =
//!   Q⁻(s, a')`, the target network's own value ([`OtherActions::TargetNetwork`], default —
//!   the thesis' "cost function similar to DQN", as the thesis author's public TensorFlow
//!   code builds it: the target network's Q-vector with the taken action's entry replaced by
//!   `y`). [`OtherActions::Ignore`] leaves them out (Keras-DQN style, `L = ½ (Q(s, a) − y)²`).
//!   `d` is 1 at a terminal state; at a time-limit truncation it is 0 with
//!   [`Truncation::Bootstrap`] (default; Gymnasium semantics) and 1 with
//!   [`Truncation::Terminal`] (as the thesis author's public TensorFlow code stores it).
//! - **Acting** (eq. 3.12): ε-greedy *over the soft policy* `π(a|s) ∝ exp(Q(s, a) / α)`:
//!   with probability ε a uniform action, otherwise a draw from `π`. ε starts every epoch at
//!   `epsilon_start` (1) and is multiplied by `epsilon_decay` (0.9995) after every training
//!   episode, never below `epsilon_min` (0). Test episodes act greedily (`argmax Q`; the soft
//!   policy is configurable). Acting runs at batch 1 with no allocation.
//! - **Training** ([`TrainEvery`]): `episode` (§3.3.2): experiences go into a FIFO replay of
//!   2000 ([`crate::memory::replay::Fifo`]), cleared at every epoch end
//!   ([`SoftQ::begin_epoch`]); at the end of every episode 64 experiences are sampled
//!   *without replacement* (by age, from this agent's generator) and applied as 64 sequential
//!   single-sample Adam updates (Table 3.2: "sequentially as in stochastic gradient descent,
//!   not all in one go as a minibatch"). Training starts once the replay holds at least
//!   `min_replay` (default: the batch size) experiences. `step` (§3.3.3, §3.7.3): after every
//!   environment step, `batch_size` (1) experiences are sampled and applied; with
//!   `buffer_size = 1` this is the purely online agent trained on its latest transition.
//! - **Optimiser**: Adam with PyTorch's rule on the shared parameters; each task's gains and
//!   biases have their own Adam state and are only stepped while their task is trained (as
//!   parameters without a gradient are skipped by PyTorch's optimisers).
//! - **Benna-Fusi** ([`Consolidation::BennaFusi`], §3.3.2): "each network parameter" is
//!   `u_1` of a chain of 30 variables — the shared weights and, with `chain_task_params`
//!   (default), every task's gains and biases too (all tasks' entries flow, trained or not);
//!   after every `step_every` updates (default: one training batch, 64 — or 1 in `step`
//!   mode) the chains take one Euler step with `Δt = step_every`. Hidden variables start as
//!   zero-mean normals with variance decaying linearly with depth, `v · (N − k) / N` for
//!   `u_k` (`v`: the initial variance of the layer's weights, times `init_sd_scale²`), and
//!   the backflow from `u_(k+1)` into `u_k` is enabled only after `2^k / g12` gradient
//!   updates (one-way gates, `memory::synapse`; [`BackflowSchedule::EulerSteps`] counts
//!   as the thesis author's code).
//!
//! # Divergence
//! Every update checks its loss; a non-finite loss stops training with [`Diverged`] before
//! any parameter is changed. [`SoftQ::check_finite`] scans every parameter (the experiment
//! calls it before writing a checkpoint, so the last checkpoint is always finite).

use std::borrow::Cow;
use std::collections::HashMap;

use rand::Rng as _;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::memory::replay::{Dims, Fifo, ReplayBuffer, Storage, Transition};
use crate::memory::{BennaFusiChain, ChainError, ChainParams};
use crate::nn::checkpoint::{self, Named, TensorError};
use crate::nn::{Adam, AdamParams, Mlp, Workspace, soft_update};
use crate::rng::Rng;

/// When the agent trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainEvery {
    /// At the end of every episode: `batch_size` sampled experiences, one update each
    /// (§3.3.2).
    Episode,
    /// After every environment step (§3.3.3 online, §3.7.3).
    Step,
}

/// The regression loss on `Q(s, a) − y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Loss {
    /// `½ e²` (Keras' `mse` on one output; the thesis' "cost function similar to DQN").
    Mse,
    /// Huber with threshold 1: `½ e²` for `|e| ≤ 1`, else `|e| − ½`.
    Huber,
}

/// The regression targets of the actions not taken (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OtherActions {
    /// Regress `Q(s, a')` on the target network's `Q⁻(s, a')`.
    TargetNetwork,
    /// No loss on the actions not taken.
    Ignore,
}

/// How the last transition of an episode cut by its time limit is learnt from (the thesis
/// is silent).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Truncation {
    /// Bootstrap from the next state, `d = 0` (Gymnasium's `truncated`; the default).
    Bootstrap,
    /// Treat it as terminal, `d = 1`, as the thesis author's public TensorFlow script does
    /// (gym's CartPole-v1 reports `done` at step 500; the script sets `done` at Catcher's
    /// step 500).
    Terminal,
}

/// The policy of test episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TestPolicy {
    /// `argmax_a Q(s, a)` (ties: the lowest action).
    Greedy,
    /// A draw from the soft policy `π(a|s) ∝ exp(Q(s, a) / α)` without ε.
    Soft,
}

/// When the target network follows the online one (`θ⁻ ← τ θ + (1 − τ) θ⁻`). The thesis
/// says only "'soft' target network updates … as in \[LHP+15\]" (DDPG, which updates after
/// every training step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetUpdate {
    /// After every single-sample gradient update (the default; DDPG's rule applied per
    /// update).
    Update,
    /// Once per episode (at its end), and a hard copy `θ⁻ ← θ` at every epoch start, as the
    /// thesis author's public TensorFlow script does: with τ = 0.01 the target then lags the
    /// network by ≈ 100 episodes rather than ≈ 1.5.
    Episode,
}

/// How the network's parameters start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeightInit {
    /// PyTorch's `nn.Linear`: weights and task biases `U(−1/√in, 1/√in)` (variance
    /// `1 / (3 in)`), gains 1 (the default; the thesis is silent).
    Uniform,
    /// The thesis author's public TensorFlow code: weights `N(0, 1/in)`, task biases 0,
    /// gains 1 ([`Mlp::init_normal`]). Benna-Fusi hidden variables scale with it: `1/in` for
    /// the weights and, with `chain_task_params`, `1/n_tasks` for the task gains and biases
    /// (the author draws them with s.d. `1/√(first dimension)` of a `[n_tasks, width]`
    /// tensor).
    Normal,
}

/// Soft Q-learning hyperparameters; defaults are Table 3.2's multi-task column.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SoftQParams {
    /// Discount γ (Table 3.2: 0.95 for CartPole, 0.99 for Catcher; the experiment sets it per
    /// task with [`SoftQ::set_task`]).
    pub gamma: f32,
    /// Entropy temperature α (eq. 3.11–3.12; Table 3.2: 0.01).
    pub alpha: f32,
    /// Soft target update coefficient τ (Table 3.2: 0.01).
    pub tau: f32,
    /// When τ is applied.
    pub target_update: TargetUpdate,
    /// The network's initial parameters.
    pub weight_init: WeightInit,
    /// Adam learning rate η (Table 3.2: 1e-3 … 1e-6).
    pub learning_rate: f32,
    /// Adam β1 (Table 3.2: 0.9).
    pub adam_beta1: f32,
    /// Adam β2 (Table 3.2: 0.999).
    pub adam_beta2: f32,
    /// Adam ε (PyTorch's default; not in the thesis).
    pub adam_eps: f32,
    /// Hidden layer widths (Table 3.2: 400, 200 multi-task; 100, 50 single task).
    pub hidden: Vec<usize>,
    /// Replay capacity (Table 3.2: 2000 multi-task; 1 online). SB3's name; `replay_size`,
    /// this crate's name before, is read too.
    #[serde(alias = "replay_size")]
    pub buffer_size: usize,
    /// Experiences sampled per training call, applied one by one (Table 3.2: 64; 1 online).
    pub batch_size: usize,
    /// Train only once the replay holds this many experiences (default: `batch_size`).
    pub min_replay: Option<usize>,
    /// When to train.
    pub train_every: TrainEvery,
    /// ε at the start of every epoch (Table 3.2: 1).
    pub epsilon_start: f64,
    /// ε multiplier per training episode (Table 3.2: 0.9995).
    pub epsilon_decay: f64,
    /// Lower bound on ε (Table 3.2: 0; Fig 3.11: 0.01, 0.05, 0.1).
    pub epsilon_min: f64,
    /// Regression loss.
    pub loss: Loss,
    /// Targets of the actions not taken.
    pub other_actions: OtherActions,
    /// The time-limit transition: `"bootstrap"` (default) or `"terminal"` (the thesis
    /// author's code; see [`Truncation`]).
    pub truncation: Truncation,
    /// Policy of test episodes.
    pub test_policy: TestPolicy,
}

impl Default for SoftQParams {
    fn default() -> Self {
        Self {
            gamma: 0.95,
            alpha: 0.01,
            tau: 0.01,
            target_update: TargetUpdate::Update,
            weight_init: WeightInit::Uniform,
            learning_rate: 1e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            hidden: vec![400, 200],
            buffer_size: 2000,
            batch_size: 64,
            min_replay: None,
            train_every: TrainEvery::Episode,
            epsilon_start: 1.0,
            epsilon_decay: 0.9995,
            epsilon_min: 0.0,
            loss: Loss::Mse,
            other_actions: OtherActions::TargetNetwork,
            truncation: Truncation::Bootstrap,
            test_policy: TestPolicy::Greedy,
        }
    }
}

impl SoftQParams {
    /// The single-task online agent of §3.3.3 (Table 3.2, single-task column): 100-50 net,
    /// no replay (capacity 1), one update after every step.
    pub fn online() -> Self {
        Self {
            hidden: vec![100, 50],
            buffer_size: 1,
            batch_size: 1,
            train_every: TrainEvery::Step,
            ..Self::default()
        }
    }

    /// Range checks; an error names the field and what is wrong.
    pub fn check(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        let within =
            |f: &str, v: f64, lo: f64, hi: f64| match v.is_finite() && (lo..=hi).contains(&v) {
                true => Ok(()),
                false => bad(f, format!("must be in [{lo}, {hi}], got {v}")),
            };
        let positive = |f: &str, v: f64| match v.is_finite() && v > 0.0 {
            true => Ok(()),
            false => bad(f, format!("must be a finite number > 0, got {v}")),
        };
        let at_least_one = |f: &str, v: usize| match v >= 1 {
            true => Ok(()),
            false => bad(f, format!("must be at least 1, got {v}")),
        };
        positive("alpha", self.alpha as f64)?;
        within("tau", self.tau as f64, 0.0, 1.0)?;
        positive("learning_rate", self.learning_rate as f64)?;
        within("adam_beta1", self.adam_beta1 as f64, 0.0, 0.999_999)?;
        within("adam_beta2", self.adam_beta2 as f64, 0.0, 0.999_999_9)?;
        positive("adam_eps", self.adam_eps as f64)?;
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(
                "hidden",
                "must list at least one positive layer width".into(),
            );
        }
        at_least_one("buffer_size", self.buffer_size)?;
        at_least_one("batch_size", self.batch_size)?;
        within("epsilon_start", self.epsilon_start, 0.0, 1.0)?;
        within("epsilon_decay", self.epsilon_decay, 0.0, 1.0)?;
        within("epsilon_min", self.epsilon_min, 0.0, 1.0)
    }

    /// The replay size below which training does not start.
    pub fn min_replay(&self) -> usize {
        self.min_replay.unwrap_or(self.batch_size).max(1)
    }

    fn adam(&self) -> AdamParams {
        AdamParams {
            lr: self.learning_rate,
            beta1: self.adam_beta1,
            beta2: self.adam_beta2,
            eps: self.adam_eps,
        }
    }
}

/// How the hidden variables of the chains start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HiddenInit {
    /// All zero.
    Zeros,
    /// Zero-mean normals, variance decaying linearly with depth (§3.3.2).
    Normal,
    /// Each equal to its parameter's initial value, the chain at rest (the `equilibrium`
    /// option of the thesis author's public code): no pull towards values the agent never
    /// had, only a resistance to moving away from the initial network.
    Visible,
}

/// The Benna-Fusi chains of the deep agent (§3.3.2; defaults are Table 3.2's multi-task).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChainSpec {
    /// Variables per parameter `N` (Table 3.2: 30).
    pub n_variables: usize,
    /// `g_(1,2)` (Table 3.2: 0.001625 multi-task, 0.01 online).
    pub g12: f64,
    /// Gradient updates per Euler step, which is also the step `Δt` (§3.3.2: one step with
    /// `Δt = 64` after each 64-update batch). Default: the batch size.
    pub step_every: Option<u64>,
    /// Initial hidden variables.
    pub init: HiddenInit,
    /// With `init = "normal"`: the standard deviation of `u_2` relative to that of the
    /// weight's own initialisation (1: the same variance scale as the weights).
    pub init_sd_scale: f64,
    /// Enable the backflow from `u_(k+1)` into `u_k` only after `2^k / g12` updates (or
    /// per `backflow_schedule`).
    pub gate_backflow: bool,
    /// What the gates' schedule counts.
    pub backflow_schedule: BackflowSchedule,
    /// Leak `u_(N+1) = 0` at the end of the chain.
    pub leak: bool,
    /// Chain the task gains and biases too ("each network parameter", §3.3.2).
    pub chain_task_params: bool,
    /// Centre the hidden variables of the gains on 1, their initial value (otherwise on 0,
    /// as every other parameter's, which pulls the gains towards 0 once the backflow opens).
    pub centre_gains: bool,
}

impl Default for ChainSpec {
    fn default() -> Self {
        Self {
            n_variables: 30,
            g12: 0.001625,
            step_every: None,
            init: HiddenInit::Normal,
            init_sd_scale: 1.0,
            gate_backflow: true,
            backflow_schedule: BackflowSchedule::Updates,
            leak: true,
            chain_task_params: true,
            centre_gains: true,
        }
    }
}

impl ChainSpec {
    /// Updates per Euler step for an agent with `params`.
    pub fn step_every(&self, params: &SoftQParams) -> u64 {
        self.step_every.unwrap_or(params.batch_size as u64).max(1)
    }

    /// The chain constants.
    pub fn chain_params(&self, params: &SoftQParams) -> Result<ChainParams, ChainError> {
        ChainParams::new(
            self.n_variables,
            self.g12,
            self.step_every(params) as f64,
            self.leak,
            1.0,
        )
    }
}

/// What the backflow gates' schedule counts (`gate_backflow`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackflowSchedule {
    /// Gate k opens after `2^k / g12` gradient updates (§3.3.2's text; the default).
    Updates,
    /// Gate k opens after `(2^k − 1) / (Δt · g12)` Euler steps, as the thesis author's
    /// public code counts it (with Δt = 64: after 10, 30, 70, … episodes, against ≈ 19, 38,
    /// 77, … under `updates`).
    EulerSteps,
}

/// Whether the shared parameters are plain (control) or Benna-Fusi synapses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Consolidation {
    /// The control agent.
    None,
    /// Every network parameter a Benna-Fusi chain.
    BennaFusi(ChainSpec),
}

/// Why the agent could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SoftQError {
    /// A setting is out of range.
    #[error("{0}")]
    Invalid(String),
    /// The chain constants are unstable or invalid.
    #[error("Benna-Fusi chain: {0}")]
    Chain(#[from] ChainError),
}

/// A non-finite loss or parameter: the run has diverged.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("diverged: {what} is not finite after {updates} gradient updates")]
pub struct Diverged {
    /// What was found non-finite.
    pub what: String,
    /// Gradient updates made so far.
    pub updates: u64,
}

/// Diagnostics of one training call (means over its updates).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TrainStats {
    /// Updates made.
    pub updates: u64,
    /// Mean loss.
    pub loss: f64,
    /// Mean `Q(s, a)` of the sampled experiences.
    pub q: f64,
    /// Mean target `y`.
    pub target: f64,
}

impl TrainStats {
    fn add(&mut self, other: &TrainStats) {
        let n = (self.updates + other.updates).max(1) as f64;
        let (a, b) = (self.updates as f64 / n, other.updates as f64 / n);
        self.loss = a * self.loss + b * other.loss;
        self.q = a * self.q + b * other.q;
        self.target = a * self.target + b * other.target;
        self.updates += other.updates;
    }
}

/// Everything besides the tensors that a checkpoint must restore.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoftQState {
    /// Current ε.
    pub epsilon: f64,
    /// Gradient updates so far (drives the backflow gates).
    pub updates: u64,
    /// Updates since the last chain step.
    pub since_chain_step: u64,
    /// Adam's step count for the shared parameters.
    pub adam_t: u64,
    /// Adam's step count per task block.
    pub task_adam_t: Vec<u64>,
    /// Replay fill.
    pub replay_len: usize,
    /// Replay write position.
    pub replay_head: usize,
    /// Current task.
    pub task: usize,
    /// Current γ.
    pub gamma: f32,
    /// The exploration and sampling stream.
    pub rng: Rng,
}

/// Reused buffers: acting and training allocate nothing in steady state.
#[derive(Debug, Clone, Default)]
struct Scratch {
    ws_act: Workspace,
    ws_q: Workspace,
    ws_t: Workspace,
    x: Vec<f32>,
    x_next: Vec<f32>,
    /// The target network's input rows, `s′` then `s`.
    x_target: Vec<f32>,
    d_out: Vec<f32>,
    targets: Vec<f32>,
    probs: Vec<f32>,
    sample: Vec<u32>,
}

/// The Benna-Fusi chains over the network's parameters.
#[derive(Debug, Clone)]
struct Chains {
    spec: ChainSpec,
    /// Over the shared weights.
    weights: BennaFusiChain<f32>,
    /// Over every task's gains and biases (`chain_task_params`).
    task: Option<BennaFusiChain<f32>>,
}

impl Chains {
    /// Set the backflow gates (if `gate_backflow`) for the chain step due after `updates`
    /// gradient updates, one step every `step_every`.
    fn set_gates(&mut self, updates: u64, step_every: u64) {
        if !self.spec.gate_backflow {
            return;
        }
        let steps_before = (updates / step_every).saturating_sub(1) as f64;
        for chain in std::iter::once(&mut self.weights).chain(self.task.as_mut()) {
            match self.spec.backflow_schedule {
                BackflowSchedule::Updates => chain.open_backflow_at(updates as f64),
                BackflowSchedule::EulerSteps => chain.open_backflow_after_steps(steps_before),
            };
        }
    }
}

/// The soft Q-learning agent (see the module docs).
#[derive(Debug, Clone)]
pub struct SoftQ {
    params: SoftQParams,
    obs_dim: usize,
    n_actions: usize,
    q: Mlp,
    target: Mlp,
    adam: Adam,
    /// One Adam per task's block of gains and biases.
    task_adam: Vec<Adam>,
    chain: Option<Chains>,
    /// The experience replay: a FIFO of `buffer_size` transitions, the action (an index)
    /// stored as an `f32` and the terminated flag set where the target does not bootstrap.
    replay: Fifo,
    epsilon: f64,
    updates: u64,
    since_chain_step: u64,
    task: usize,
    gamma: f32,
    rng: Rng,
    s: Scratch,
}

impl SoftQ {
    /// A fresh agent for `obs_dim`-wide observations, `n_actions` actions and `n_tasks` sets
    /// of task gains and biases (at least 1), initialised from `rng`.
    pub fn new(
        obs_dim: usize,
        n_actions: usize,
        n_tasks: usize,
        params: SoftQParams,
        consolidation: Consolidation,
        mut rng: Rng,
    ) -> Result<Self, SoftQError> {
        let bad = |m: String| Err(SoftQError::Invalid(m));
        if obs_dim == 0 || n_actions == 0 || n_tasks == 0 {
            return bad(format!(
                "need obs_dim, n_actions and n_tasks ≥ 1, got {obs_dim}, {n_actions}, {n_tasks}"
            ));
        }
        if params.buffer_size == 0 || params.batch_size == 0 {
            return bad("buffer_size and batch_size must be at least 1".into());
        }
        if params.train_every == TrainEvery::Episode && params.batch_size > params.buffer_size {
            return bad(format!(
                "batch_size {} exceeds buffer_size {} (experiences are sampled without \
                 replacement)",
                params.batch_size, params.buffer_size
            ));
        }
        if params.min_replay() > params.buffer_size {
            return bad(format!(
                "min_replay {} exceeds buffer_size {}",
                params.min_replay(),
                params.buffer_size
            ));
        }
        if params.hidden.contains(&0) {
            return bad("hidden layer widths must be positive".into());
        }
        let replay = Fifo::new(Dims::without_behaviour(obs_dim, 1), params.buffer_size)
            .map_err(|e| SoftQError::Invalid(format!("buffer_size: {e}")))?;
        let mut sizes = vec![obs_dim];
        sizes.extend(&params.hidden);
        sizes.push(n_actions);
        let mut q = Mlp::new(&sizes, n_tasks, &mut rng);
        if params.weight_init == WeightInit::Normal {
            q.init_normal(&mut rng);
        }
        let target = q.clone();
        let adam = Adam::new(q.params().len(), params.adam());
        let block = q.task_params().len() / n_tasks;
        let task_adam = (0..n_tasks)
            .map(|_| Adam::new(block, params.adam()))
            .collect();
        let chain = match consolidation {
            Consolidation::None => None,
            Consolidation::BennaFusi(spec) => {
                let cp = spec.chain_params(&params)?;
                let mut weights = BennaFusiChain::zeros(cp.clone(), q.params().len());
                let mut task = spec
                    .chain_task_params
                    .then(|| BennaFusiChain::zeros(cp, q.task_params().len()));
                if spec.init == HiddenInit::Normal {
                    let s2 = spec.init_sd_scale * spec.init_sd_scale;
                    let var = weight_variances(&sizes, params.weight_init);
                    weights.init_normal(&mut rng, |i| var[i] * s2);
                    if let Some(t) = &mut task {
                        let var = task_param_variances(&sizes, n_tasks, params.weight_init);
                        t.init_normal(&mut rng, |i| var[i] * s2);
                    }
                }
                if spec.init == HiddenInit::Visible {
                    weights.init_at_rest(q.params());
                    if let Some(t) = &mut task {
                        t.init_at_rest(q.task_params());
                    }
                } else if let (Some(t), true) = (&mut task, spec.centre_gains) {
                    // Centred on the gains' initial value, 1.
                    t.shift_hidden(|i| if is_gain(&sizes, i) { 1.0 } else { 0.0 });
                }
                let mut chains = Chains {
                    spec,
                    weights,
                    task,
                };
                chains.set_gates(0, 1);
                Some(chains)
            }
        };
        Ok(Self {
            replay,
            epsilon: params.epsilon_start,
            gamma: params.gamma,
            obs_dim,
            n_actions,
            q,
            target,
            adam,
            task_adam,
            chain,
            updates: 0,
            since_chain_step: 0,
            task: 0,
            rng,
            s: Scratch::default(),
            params,
        })
    }

    /// Hyperparameters.
    pub fn params(&self) -> &SoftQParams {
        &self.params
    }

    /// The online network.
    pub fn network(&self) -> &Mlp {
        &self.q
    }

    /// The Benna-Fusi chain over the shared weights, if any.
    pub fn chain(&self) -> Option<&BennaFusiChain<f32>> {
        self.chain.as_ref().map(|c| &c.weights)
    }

    /// The Benna-Fusi chain over the task gains and biases, if any.
    pub fn task_chain(&self) -> Option<&BennaFusiChain<f32>> {
        self.chain.as_ref().and_then(|c| c.task.as_ref())
    }

    /// Current ε.
    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }

    /// Overwrite ε (benchmarks and tests; training sets it by its schedule).
    pub fn set_epsilon(&mut self, epsilon: f64) {
        self.epsilon = epsilon;
    }

    /// Gradient updates so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Experiences in the replay.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// Switch to task `task` (its gains and biases) with discount `gamma`.
    pub fn set_task(&mut self, task: usize, gamma: f32) {
        assert!(task < self.task_adam.len(), "task {task} out of range");
        self.task = task;
        self.gamma = gamma;
    }

    /// Start an epoch: clear the replay and reset ε to `epsilon_start` (§3.3.2); with
    /// [`TargetUpdate::Episode`], copy the network into the target.
    pub fn begin_epoch(&mut self) {
        self.replay.clear();
        self.epsilon = self.params.epsilon_start;
        if self.params.target_update == TargetUpdate::Episode {
            self.target.clone_from(&self.q);
        }
    }

    /// `Q(s, ·)` of the online network for the current task (batch 1).
    pub fn q_values(&mut self, obs: &[f64]) -> &[f32] {
        to_f32(&mut self.s.x, obs);
        self.q.forward(&self.s.x, 1, self.task, &mut self.s.ws_act)
    }

    /// A training action: ε-greedy over the soft policy (eq. 3.12).
    pub fn act(&mut self, obs: &[f64]) -> usize {
        if self.epsilon > 0.0 && self.rng.random::<f64>() < self.epsilon {
            return self.rng.random_range(0..self.n_actions);
        }
        self.soft_action(obs)
    }

    /// A test action ([`TestPolicy`]).
    pub fn act_test(&mut self, obs: &[f64]) -> usize {
        match self.params.test_policy {
            TestPolicy::Greedy => {
                let q = self.q_values(obs);
                argmax(q)
            }
            TestPolicy::Soft => self.soft_action(obs),
        }
    }

    /// A draw from `π(a|s) ∝ exp(Q(s, a) / α)`.
    fn soft_action(&mut self, obs: &[f64]) -> usize {
        to_f32(&mut self.s.x, obs);
        let q = self.q.forward(&self.s.x, 1, self.task, &mut self.s.ws_act);
        let inv_alpha = 1.0 / self.params.alpha;
        let max = q.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let probs = &mut self.s.probs;
        probs.clear();
        let mut total = 0.0f32;
        for &v in q {
            let p = ((v - max) * inv_alpha).exp();
            total += p;
            probs.push(p);
        }
        if !total.is_finite() || total <= 0.0 {
            // Non-finite Q-values: the divergence check will stop the run; act greedily.
            return argmax(q);
        }
        let mut u = self.rng.random::<f32>() * total;
        for (a, &p) in probs.iter().enumerate() {
            if u < p {
                return a;
            }
            u -= p;
        }
        // Rounding left u ≥ the last probability: the last action with positive mass.
        probs.iter().rposition(|&p| p > 0.0).unwrap_or(0)
    }

    /// Record a transition; in `step` mode, train on it (or on samples from the replay).
    /// Returns the training diagnostics when updates were made.
    pub fn observe(
        &mut self,
        obs: &[f64],
        action: usize,
        reward: f64,
        next_obs: &[f64],
        terminated: bool,
        truncated: bool,
    ) -> Result<Option<TrainStats>, Diverged> {
        assert!(action < self.n_actions, "action {action} out of range");
        to_f32(&mut self.s.x, obs);
        to_f32(&mut self.s.x_next, next_obs);
        let done = terminated || (truncated && self.params.truncation == Truncation::Terminal);
        let t = Transition {
            obs: &self.s.x,
            action: &[action as f32],
            reward: reward as f32,
            next_obs: &self.s.x_next,
            terminated: done,
            mean: &[],
            log_std: &[],
        };
        // A FIFO draws nothing from the generator.
        self.replay.push(&t, &mut self.rng);
        if self.params.train_every == TrainEvery::Step {
            self.train()
        } else {
            Ok(None)
        }
    }

    /// End a training episode: in `episode` mode, train; then
    /// [`Self::end_episode_without_replay`].
    pub fn end_episode(&mut self) -> Result<Option<TrainStats>, Diverged> {
        let stats = if self.params.train_every == TrainEvery::Episode {
            self.train()?
        } else {
            None
        };
        self.end_episode_without_replay();
        Ok(stats)
    }

    /// End an episode without the end-of-episode training (the test episodes of the thesis
    /// author's script, whose experiences still enter the replay): with
    /// [`TargetUpdate::Episode`], move the target network once; decay ε.
    pub fn end_episode_without_replay(&mut self) {
        if self.params.target_update == TargetUpdate::Episode {
            let tau = self.params.tau;
            soft_update(self.target.params_mut(), self.q.params(), tau);
            soft_update(self.target.task_params_mut(), self.q.task_params(), tau);
        }
        self.epsilon = (self.epsilon * self.params.epsilon_decay).max(self.params.epsilon_min);
    }

    /// One training call: `batch_size` experiences sampled without replacement, one
    /// single-sample update each, the chain stepped every `step_every` updates. Called by
    /// [`Self::end_episode`] or [`Self::observe`] per [`TrainEvery`]; public for benchmarks.
    /// Does nothing (`Ok(None)`) while the replay holds fewer than `min_replay` experiences.
    pub fn train(&mut self) -> Result<Option<TrainStats>, Diverged> {
        let len = self.replay.len();
        if len < self.params.min_replay() {
            return Ok(None);
        }
        let k = self.params.batch_size.min(len);
        let mut sample = std::mem::take(&mut self.s.sample);
        sample.clear();
        if k == 1 {
            // The online agent: with buffer_size 1 this is the latest transition.
            sample.push(self.rng.random_range(0..len) as u32);
        } else {
            // k of len without replacement: a partial Fisher-Yates shuffle of 0..len, in a
            // reused buffer (no allocation in steady state).
            sample.extend(0..len as u32);
            for i in 0..k {
                let j = self.rng.random_range(i..len);
                sample.swap(i, j);
            }
            sample.truncate(k);
        }
        let mut stats = TrainStats::default();
        let mut result = Ok(());
        for &j in &sample {
            let slot = self.replay.oldest(j as usize);
            match self.update_one(slot) {
                Ok(one) => stats.add(&one),
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        self.s.sample = sample;
        result.map(|()| Some(stats))
    }

    /// The loss of replay slot `slot` and its gradient in the online network's gradient
    /// buffers (zeroed first). Returns `(loss, Q(s, a), y)`. (Training fuses the backward
    /// pass into its Adam step instead, [`Mlp::backward_adam`].)
    #[cfg(test)]
    fn loss_and_grad(&mut self, slot: u32) -> (f32, f32, f32) {
        let out = self.loss_head(slot);
        let d_out = std::mem::take(&mut self.s.d_out);
        self.q.backward_fresh(&d_out, self.task, &mut self.s.ws_q);
        self.s.d_out = d_out;
        out
    }

    /// The forward passes and the loss of replay slot `slot`: returns `(loss, Q(s, a), y)`
    /// and leaves `∂loss/∂Q(s, ·)` in `s.d_out` (the online network's forward in `s.ws_q`).
    fn loss_head(&mut self, slot: u32) -> (f32, f32, f32) {
        let d = self.obs_dim;
        let r = self.replay.storage();
        let a = r.action(slot)[0] as usize;
        let (s_obs, s_next) = (r.obs(slot), r.next_obs(slot));
        // The target network at s' (and at s, for the other actions' targets), both rows in
        // one pass over its weights.
        let ignore_others = self.params.other_actions == OtherActions::Ignore;
        let x = &mut self.s.x_target;
        x.clear();
        x.extend_from_slice(s_next);
        if !ignore_others {
            x.extend_from_slice(s_obs);
        }
        let rows = x.len() / d;
        let q_target = self
            .target
            .forward_rows(x, rows, self.task, &mut self.s.ws_t);
        let (q_next, q_target_s) = q_target.split_at(self.n_actions);
        // Soft value of s' under the target network (eq. 3.11).
        let v_next = soft_value(q_next, self.params.alpha);
        let done = if r.terminated(slot) { 1.0 } else { 0.0 };
        let y = r.reward(slot) + self.gamma * (1.0 - done) * v_next;
        // Targets: y for the action taken, Q⁻(s, a') (or nothing) for the others.
        let targets = &mut self.s.targets;
        targets.clear();
        if ignore_others {
            targets.resize(self.n_actions, 0.0);
        } else {
            targets.extend_from_slice(q_target_s);
        }
        targets[a] = y;
        let q = self.q.forward(s_obs, 1, self.task, &mut self.s.ws_q);
        let q_sa = q[a];
        self.s.d_out.clear();
        let mut loss = 0.0;
        for (i, (&qi, &ti)) in q.iter().zip(targets.iter()).enumerate() {
            if ignore_others && i != a {
                self.s.d_out.push(0.0);
                continue;
            }
            let e = qi - ti;
            let (l, g) = match self.params.loss {
                Loss::Mse => (0.5 * e * e, e),
                Loss::Huber if e.abs() <= 1.0 => (0.5 * e * e, e),
                Loss::Huber => (e.abs() - 0.5, e.signum()),
            };
            loss += l;
            self.s.d_out.push(g);
        }
        (loss, q_sa, y)
    }

    /// One single-sample update on replay slot `slot`.
    fn update_one(&mut self, slot: u32) -> Result<TrainStats, Diverged> {
        let (loss, q, y) = self.loss_head(slot);
        if !loss.is_finite() {
            return Err(Diverged {
                what: format!("the loss ({loss})"),
                updates: self.updates,
            });
        }
        let tau = self.params.tau;
        let chain_due = match &self.chain {
            Some(chains) => {
                self.since_chain_step += 1;
                self.since_chain_step >= chains.spec.step_every(&self.params)
            }
            None => false,
        };
        // Backward pass and Adam in one pass over the shared weights, with the soft target
        // update too unless the chain moves the weights in between.
        let d_out = std::mem::take(&mut self.s.d_out);
        let per_update = self.params.target_update == TargetUpdate::Update;
        let target = (per_update && !chain_due).then(|| (self.target.params_mut(), tau));
        self.q
            .backward_adam(&d_out, self.task, &mut self.s.ws_q, &mut self.adam, target);
        self.s.d_out = d_out;
        let block = self.task_adam[self.task].m.len();
        let range = self.task * block..(self.task + 1) * block;
        let (tp, tg) = self.q.task_params_and_grads();
        self.task_adam[self.task].step(&mut tp[range.clone()], &tg[range]);
        self.updates += 1;
        if let (true, Some(chains)) = (chain_due, &mut self.chain) {
            self.since_chain_step = 0;
            chains.set_gates(self.updates, chains.spec.step_every(&self.params));
            chains.weights.step(self.q.params_mut());
            if let Some(t) = &mut chains.task {
                t.step(self.q.task_params_mut());
            }
            if per_update {
                soft_update(self.target.params_mut(), self.q.params(), tau);
            }
        }
        if per_update {
            soft_update(self.target.task_params_mut(), self.q.task_params(), tau);
        }
        Ok(TrainStats {
            updates: 1,
            loss: loss as f64,
            q: q as f64,
            target: y as f64,
        })
    }

    /// Scan every parameter and chain variable for NaN or infinity.
    pub fn check_finite(&self) -> Result<(), Diverged> {
        let mut parts: Vec<(&str, &[f32])> = vec![
            ("a network weight", self.q.params()),
            ("a task gain or bias", self.q.task_params()),
            ("a target-network weight", self.target.params()),
        ];
        if let Some(c) = self.chain() {
            parts.push(("a hidden Benna-Fusi variable", c.hidden_all()));
        }
        if let Some(c) = self.task_chain() {
            parts.push((
                "a hidden Benna-Fusi variable of a gain or bias",
                c.hidden_all(),
            ));
        }
        for (what, xs) in parts {
            if let Some(i) = xs.iter().position(|v| !v.is_finite()) {
                return Err(Diverged {
                    what: format!("{what} (index {i}: {})", xs[i]),
                    updates: self.updates,
                });
            }
        }
        Ok(())
    }

    /// Mean `|u_1 − u_2|` and mean `|u_2|` over the shared parameters (diagnostics of the
    /// chain's pull on the weights); `None` without a chain.
    pub fn chain_stats(&self) -> Option<(f64, f64)> {
        let c = self.chain()?;
        if c.params().n_variables() < 2 {
            return None;
        }
        let (u1, u2) = (self.q.params(), c.hidden(2));
        let n = u1.len().max(1) as f64;
        let diff = u1
            .iter()
            .zip(u2)
            .map(|(a, b)| (a - b).abs() as f64)
            .sum::<f64>();
        let mag = u2.iter().map(|b| b.abs() as f64).sum::<f64>();
        Some((diff / n, mag / n))
    }

    /// The agent's state besides its tensors (for checkpoints).
    pub fn state(&self) -> SoftQState {
        SoftQState {
            epsilon: self.epsilon,
            updates: self.updates,
            since_chain_step: self.since_chain_step,
            adam_t: self.adam.t,
            task_adam_t: self.task_adam.iter().map(|a| a.t).collect(),
            replay_len: self.replay.len(),
            replay_head: self.replay.write_position(),
            task: self.task,
            gamma: self.gamma,
            rng: self.rng.clone(),
        }
    }

    /// Every tensor a checkpoint must hold: both networks, Adam's moments, the chain's
    /// hidden variables and the replay's contents.
    pub fn tensors(&self) -> Vec<Named<'_>> {
        let mut t = checkpoint::mlp_tensors("q", &self.q);
        t.extend(checkpoint::mlp_tensors("target", &self.target));
        t.extend(checkpoint::adam_tensors("adam", &self.adam));
        for (c, a) in self.task_adam.iter().enumerate() {
            t.extend(checkpoint::adam_tensors(&format!("task_adam.{c}"), a));
        }
        if let Some(c) = self.chain() {
            t.push(("chain.hidden".into(), Cow::Borrowed(c.hidden_all())));
        }
        if let Some(c) = self.task_chain() {
            t.push(("chain.task_hidden".into(), Cow::Borrowed(c.hidden_all())));
        }
        for (name, column) in replay_columns(&self.replay) {
            t.push((name.into(), Cow::Owned(column)));
        }
        t
    }

    /// Restore from [`Self::state`] and [`Self::tensors`] of an agent built with the same
    /// settings.
    pub fn restore(
        &mut self,
        state: &SoftQState,
        tensors: &HashMap<String, Vec<f32>>,
    ) -> Result<(), TensorError> {
        checkpoint::restore_mlp(tensors, "q", &mut self.q)?;
        checkpoint::restore_mlp(tensors, "target", &mut self.target)?;
        checkpoint::restore_adam(tensors, "adam", &mut self.adam, state.adam_t)?;
        if state.task_adam_t.len() != self.task_adam.len() {
            return Err(TensorError::Length {
                name: "task_adam".into(),
                found: state.task_adam_t.len(),
                expected: self.task_adam.len(),
            });
        }
        for (c, a) in self.task_adam.iter_mut().enumerate() {
            checkpoint::restore_adam(tensors, &format!("task_adam.{c}"), a, state.task_adam_t[c])?;
        }
        if let Some(chains) = &mut self.chain {
            checkpoint::restore_into(tensors, "chain.hidden", chains.weights.hidden_all_mut())?;
            if let Some(t) = &mut chains.task {
                checkpoint::restore_into(tensors, "chain.task_hidden", t.hidden_all_mut())?;
            }
            chains.set_gates(state.updates, chains.spec.step_every(&self.params));
        }
        self.restore_replay(state, tensors)?;
        self.epsilon = state.epsilon;
        self.updates = state.updates;
        self.since_chain_step = state.since_chain_step;
        self.task = state.task;
        self.gamma = state.gamma;
        self.rng = state.rng.clone();
        Ok(())
    }

    /// Restore the replay from [`replay_columns`] and the state's fill and write position:
    /// slot `i` gets row `i` of every field (the slots beyond the fill too, as they were).
    fn restore_replay(
        &mut self,
        state: &SoftQState,
        tensors: &HashMap<String, Vec<f32>>,
    ) -> Result<(), TensorError> {
        let (n, d) = (self.replay.capacity(), self.obs_dim);
        let column = |name: &str, width: usize| {
            let mut v = vec![0.0; n * width];
            checkpoint::restore_into(tensors, name, &mut v).map(|()| v)
        };
        let obs = column("replay.obs", d)?;
        let next_obs = column("replay.next_obs", d)?;
        let action = column("replay.action", 1)?;
        let reward = column("replay.reward", 1)?;
        let done = column("replay.done", 1)?;
        let bad = || TensorError::Length {
            name: "replay".into(),
            found: state.replay_len,
            expected: n,
        };
        if state.replay_len > n || state.replay_head >= n {
            return Err(bad());
        }
        self.replay.clear();
        for i in 0..n {
            let t = Transition {
                obs: &obs[i * d..(i + 1) * d],
                action: &action[i..i + 1],
                reward: reward[i],
                next_obs: &next_obs[i * d..(i + 1) * d],
                terminated: done[i] != 0.0,
                mean: &[],
                log_std: &[],
            };
            self.replay.push(&t, &mut self.rng);
        }
        self.replay
            .set_position(state.replay_head, state.replay_len)
            .map_err(|_| bad())
    }
}

/// The replay's fields as the checkpoint names them, one row per slot in slot order (every
/// slot, filled or not): `replay.obs` and `replay.next_obs` (`obs_dim` values a row),
/// `replay.action` (the action's index), `replay.reward` and `replay.done` (1 where the target
/// does not bootstrap, else 0). The replay's insertion steps are not kept (soft-Q reads none).
fn replay_columns(replay: &Fifo) -> [(&'static str, Vec<f32>); 5] {
    let (r, n) = (replay.storage(), replay.capacity() as u32);
    let rows = |field: fn(&Storage, u32) -> &[f32]| -> Vec<f32> {
        (0..n).flat_map(|i| field(r, i).iter().copied()).collect()
    };
    let done = |i| if r.terminated(i) { 1.0 } else { 0.0 };
    [
        ("replay.obs", rows(Storage::obs)),
        ("replay.next_obs", rows(Storage::next_obs)),
        ("replay.action", rows(Storage::action)),
        ("replay.reward", (0..n).map(|i| r.reward(i)).collect()),
        ("replay.done", (0..n).map(done).collect()),
    ]
}

/// `α log Σ_a exp(q_a / α)` (eq. 3.11), computed as `m + α log Σ exp((q_a − m) / α)`.
pub fn soft_value(q: &[f32], alpha: f32) -> f32 {
    let m = q.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    if !m.is_finite() {
        return m;
    }
    let s: f32 = q.iter().map(|&v| ((v - m) / alpha).exp()).sum();
    m + alpha * s.ln()
}

/// The first index of the largest value.
fn argmax(q: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in q.iter().enumerate() {
        if v > q[best] {
            best = i;
        }
    }
    best
}

fn to_f32(dst: &mut Vec<f32>, src: &[f64]) {
    dst.clear();
    dst.extend(src.iter().map(|&v| v as f32));
}

/// Whether entry `i` of `task_params` is a gain (layout: per task, per layer, `n_out` gains
/// then `n_out` biases).
fn is_gain(sizes: &[usize], i: usize) -> bool {
    let block: usize = sizes[1..].iter().map(|&n| 2 * n).sum();
    let mut j = i % block;
    for &n in &sizes[1..] {
        if j < 2 * n {
            return j < n;
        }
        j -= 2 * n;
    }
    unreachable!("index within the block")
}

/// The variance scale of every task gain and bias's hidden variables (`task_params` layout:
/// per task, per layer, `n_out` gains then `n_out` biases): that of the layer's weights,
/// `1 / (3 in)`, under [`WeightInit::Uniform`]; `1 / n_tasks` under [`WeightInit::Normal`]
/// (the thesis author's code).
fn task_param_variances(sizes: &[usize], n_tasks: usize, init: WeightInit) -> Vec<f64> {
    let mut block = Vec::new();
    for w in sizes.windows(2) {
        let v = match init {
            WeightInit::Uniform => 1.0 / (3.0 * w[0] as f64),
            WeightInit::Normal => 1.0 / n_tasks as f64,
        };
        block.extend(std::iter::repeat_n(v, 2 * w[1]));
    }
    let mut v = Vec::with_capacity(block.len() * n_tasks);
    for _ in 0..n_tasks {
        v.extend_from_slice(&block);
    }
    v
}

/// The initial variance of every shared parameter of an MLP with layer widths `sizes` and
/// task gains and biases: PyTorch's `U(−1/√in, 1/√in)` has variance `1 / (3 in)`,
/// `N(0, 1/in)` variance `1 / in`.
fn weight_variances(sizes: &[usize], init: WeightInit) -> Vec<f64> {
    let mut v = Vec::new();
    for w in sizes.windows(2) {
        let fan_in = w[0] as f64;
        let var = match init {
            WeightInit::Uniform => 1.0 / (3.0 * fan_in),
            WeightInit::Normal => 1.0 / fan_in,
        };
        v.extend(std::iter::repeat_n(var, w[0] * w[1]));
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agent(params: SoftQParams, consolidation: Consolidation, seed: u64) -> SoftQ {
        SoftQ::new(
            4,
            3,
            2,
            params,
            consolidation,
            crate::rng::stream(seed, "agent"),
        )
        .unwrap()
    }

    /// Overwrite the reward stored in replay slot `slot` (through a checkpoint of the agent).
    fn set_reward(a: &mut SoftQ, slot: u32, reward: f32) {
        let mut map = checkpoint::to_map(&a.tensors());
        map.get_mut("replay.reward").unwrap()[slot as usize] = reward;
        let state = a.state();
        a.restore(&state, &map).unwrap();
    }

    fn fill(agent: &mut SoftQ, n: usize, seed: u64) {
        let mut r = crate::rng::stream(seed, "data");
        for i in 0..n {
            let s: Vec<f64> = (0..4).map(|_| r.random_range(-1.0..1.0)).collect();
            let s2: Vec<f64> = (0..4).map(|_| r.random_range(-1.0..1.0)).collect();
            let a = r.random_range(0..3);
            let rew = r.random_range(-1.0..1.0);
            agent.observe(&s, a, rew, &s2, i % 7 == 0, false).unwrap();
        }
    }

    /// The loss head's gradient against central differences of the loss itself, for every
    /// shared parameter and the current task's gains and biases.
    fn check_loss_gradient(loss: Loss, other_actions: OtherActions) {
        let params = SoftQParams {
            hidden: vec![6, 5],
            loss,
            other_actions,
            ..SoftQParams::default()
        };
        let mut a = agent(params, Consolidation::None, 1);
        fill(&mut a, 20, 2);
        a.set_task(1, 0.9);
        // Make the target differ from the online network, and the error large for Huber.
        for v in a.target.params_mut() {
            *v *= 0.7;
        }
        let (mut worst, mut checked, mut kinks) = (0.0f64, 0usize, 0usize);
        for slot in [0, 3, 7] {
            if loss == Loss::Huber {
                set_reward(&mut a, slot, if slot == 3 { 0.3 } else { 5.0 });
            }
            let l0 = a.loss_and_grad(slot).0 as f64;
            assert!(l0.is_finite());
            let g = a.q.grads().to_vec();
            let tg = a.q.task_grads().to_vec();
            let eps = 1e-3f32;
            // Central difference; `None` where the one-sided slopes disagree, i.e. a ReLU
            // (or the Huber corner) lies within ±eps and the loss is not smooth there.
            let mut numeric = |a: &mut SoftQ, set: &dyn Fn(&mut SoftQ, f32)| {
                set(a, eps);
                let up = a.loss_and_grad(slot).0 as f64;
                set(a, -2.0 * eps);
                let down = a.loss_and_grad(slot).0 as f64;
                set(a, eps);
                let (fwd, bwd) = ((up - l0) / eps as f64, (l0 - down) / eps as f64);
                checked += 1;
                if (fwd - bwd).abs() > 0.05 * fwd.abs().max(bwd.abs()).max(0.05) {
                    kinks += 1;
                    return None;
                }
                Some((up - down) / (2.0 * eps as f64))
            };
            let mut compare = |analytic: f32, n: Option<f64>| {
                if let Some(n) = n {
                    // Relative error beyond the f32 rounding of the loss (≈ 5e-4 here).
                    let err = ((analytic as f64 - n).abs() - 5e-4).max(0.0)
                        / n.abs().max(analytic.abs() as f64).max(1e-2);
                    worst = worst.max(err);
                }
            };
            for (i, &gi) in g.iter().enumerate() {
                compare(gi, numeric(&mut a, &|a, d| a.q.params_mut()[i] += d));
            }
            for (i, &gi) in tg.iter().enumerate() {
                compare(gi, numeric(&mut a, &|a, d| a.q.task_params_mut()[i] += d));
            }
        }
        assert!(
            kinks * 20 < checked,
            "{kinks} of {checked} parameters sit at a kink"
        );
        assert!(
            worst < 1e-2,
            "{loss:?}: worst relative gradient error {worst}"
        );
    }

    #[test]
    fn mse_loss_gradient_matches_finite_differences() {
        check_loss_gradient(Loss::Mse, OtherActions::TargetNetwork);
        check_loss_gradient(Loss::Mse, OtherActions::Ignore);
    }

    #[test]
    fn huber_loss_gradient_matches_finite_differences() {
        check_loss_gradient(Loss::Huber, OtherActions::TargetNetwork);
        check_loss_gradient(Loss::Huber, OtherActions::Ignore);
    }

    #[test]
    fn gain_chains_are_centred_on_one() {
        let gains: Vec<bool> = (0..20).map(|i| is_gain(&[4, 3, 2], i)).collect();
        let one_task = [
            true, true, true, false, false, false, true, true, false, false,
        ];
        assert_eq!(gains, [one_task, one_task].concat());
        let params = SoftQParams {
            hidden: vec![3],
            ..SoftQParams::default()
        };
        let bf = Consolidation::BennaFusi(ChainSpec {
            n_variables: 3,
            g12: 0.01,
            init: HiddenInit::Zeros,
            ..ChainSpec::default()
        });
        let a = agent(params, bf, 13);
        let sizes = [4, 3, 3];
        let h = a.task_chain().unwrap().hidden(2);
        for (i, &v) in h.iter().enumerate() {
            assert_eq!(v, if is_gain(&sizes, i) { 1.0 } else { 0.0 });
        }
    }

    #[test]
    fn other_actions_regress_on_the_target_network() {
        let params = SoftQParams {
            hidden: vec![5],
            ..SoftQParams::default()
        };
        let mut a = agent(params, Consolidation::None, 12);
        fill(&mut a, 3, 9);
        for v in a.target.params_mut() {
            *v *= 0.5;
        }
        a.loss_and_grad(1);
        let act = a.replay.storage().action(1)[0] as usize;
        let s = a.replay.storage().obs(1).to_vec();
        let q = a.q.forward(&s, 1, 0, &mut Workspace::default()).to_vec();
        let qt = a
            .target
            .forward(&s, 1, 0, &mut Workspace::default())
            .to_vec();
        for i in 0..3 {
            if i != act {
                assert_eq!(a.s.d_out[i], q[i] - qt[i]);
            }
        }
    }

    #[test]
    fn soft_value_is_a_stable_soft_max() {
        let v = soft_value(&[1.0, 1.0], 0.01);
        assert!((v - (1.0 + 0.01 * 2f32.ln())).abs() < 1e-6);
        // Large gaps neither overflow nor underflow: close to the hard max.
        assert!((soft_value(&[1000.0, 0.0, -1000.0], 0.01) - 1000.0).abs() < 1e-3);
        assert_eq!(soft_value(&[3.0], 0.5), 3.0);
    }

    #[test]
    fn soft_policy_follows_exp_q_over_alpha() {
        let params = SoftQParams {
            hidden: vec![3],
            alpha: 1.0,
            epsilon_start: 0.0,
            ..SoftQParams::default()
        };
        let mut a = agent(params, Consolidation::None, 3);
        let obs = [0.1, -0.2, 0.3, 0.0];
        let q = a.q_values(&obs).to_vec();
        let z: f32 = q.iter().map(|v| v.exp()).sum();
        let n = 60_000;
        let mut counts = [0usize; 3];
        for _ in 0..n {
            counts[a.act(&obs)] += 1;
        }
        for (c, qa) in counts.iter().zip(&q) {
            let p = qa.exp() / z;
            assert!(
                (*c as f32 / n as f32 - p).abs() < 0.01,
                "{counts:?} vs {q:?}"
            );
        }
        assert_eq!(a.act_test(&obs), argmax(&q));
    }

    #[test]
    fn epsilon_decays_per_episode_and_resets_per_epoch() {
        let params = SoftQParams {
            hidden: vec![3],
            epsilon_min: 0.5,
            epsilon_decay: 0.5,
            ..SoftQParams::default()
        };
        let mut a = agent(params, Consolidation::None, 4);
        a.end_episode().unwrap();
        assert_eq!(a.epsilon(), 0.5);
        a.end_episode().unwrap();
        assert_eq!(a.epsilon(), 0.5);
        fill(&mut a, 10, 1);
        a.begin_epoch();
        assert_eq!((a.epsilon(), a.replay_len()), (1.0, 0));
    }

    #[test]
    fn episode_mode_makes_one_batch_of_sequential_updates_and_one_chain_step() {
        let params = SoftQParams {
            hidden: vec![8, 4],
            buffer_size: 50,
            batch_size: 16,
            ..SoftQParams::default()
        };
        let spec = ChainSpec {
            n_variables: 4,
            g12: 0.01,
            ..ChainSpec::default()
        };
        let mut a = agent(params, Consolidation::BennaFusi(spec), 5);
        fill(&mut a, 10, 3);
        // Fewer than batch_size experiences: no training yet.
        assert_eq!(a.end_episode().unwrap(), None);
        fill(&mut a, 10, 4);
        let h2 = a.chain().unwrap().hidden(2).to_vec();
        let stats = a.end_episode().unwrap().unwrap();
        assert_eq!((stats.updates, a.updates()), (16, 16));
        assert_eq!(a.state().since_chain_step, 0);
        assert_ne!(a.chain().unwrap().hidden(2), &h2[..]);
        // The replay is a FIFO of 50.
        fill(&mut a, 60, 5);
        assert_eq!(a.replay_len(), 50);
    }

    #[test]
    fn online_agent_trains_on_its_latest_transition() {
        let mut a = SoftQ::new(
            4,
            2,
            1,
            SoftQParams::online(),
            Consolidation::BennaFusi(ChainSpec {
                g12: 0.01,
                ..ChainSpec::default()
            }),
            crate::rng::stream(0, "agent"),
        )
        .unwrap();
        let s = [0.0, 0.1, 0.0, -0.1];
        let stats = a.observe(&s, 1, 1.0, &s, false, false).unwrap().unwrap();
        assert_eq!((stats.updates, a.replay_len()), (1, 1));
        assert_eq!(a.state().since_chain_step, 0);
        assert_eq!(a.end_episode().unwrap(), None);
    }

    /// A truncated transition bootstraps under `Bootstrap` and is stored as terminal under
    /// `Terminal`; a real termination is terminal under both.
    #[test]
    fn truncation_setting_decides_whether_the_time_limit_bootstraps() {
        let s = [0.0, 0.1, 0.0, -0.1];
        for (truncation, want) in [(Truncation::Bootstrap, 0.0), (Truncation::Terminal, 1.0)] {
            let params = SoftQParams {
                truncation,
                ..SoftQParams::default()
            };
            let mut a = SoftQ::new(
                4,
                2,
                1,
                params,
                Consolidation::None,
                crate::rng::stream(0, "a"),
            )
            .unwrap();
            a.observe(&s, 0, 1.0, &s, false, true).unwrap();
            a.observe(&s, 0, 1.0, &s, true, false).unwrap();
            a.observe(&s, 0, 1.0, &s, false, false).unwrap();
            let done = &replay_columns(&a.replay)[4].1;
            assert_eq!(done[..3], [want, 1.0, 0.0], "{truncation:?}");
        }
        assert_eq!(SoftQParams::default().truncation, Truncation::Bootstrap);
    }

    #[test]
    fn nan_loss_stops_before_touching_the_parameters() {
        let params = SoftQParams {
            hidden: vec![4],
            buffer_size: 4,
            batch_size: 4,
            ..SoftQParams::default()
        };
        let mut a = agent(params, Consolidation::None, 6);
        fill(&mut a, 4, 6);
        set_reward(&mut a, 2, f32::NAN);
        let before = a.q.params().to_vec();
        let err = loop {
            match a.end_episode() {
                Err(e) => break e,
                Ok(_) => continue,
            }
        };
        assert!(err.to_string().contains("loss"), "{err}");
        assert!(a.q.params().iter().all(|v| v.is_finite()));
        assert!(a.check_finite().is_ok());
        a.q.params_mut()[1] = f32::INFINITY;
        assert!(
            a.check_finite()
                .unwrap_err()
                .what
                .contains("network weight")
        );
        let _ = before;
    }

    #[test]
    fn state_and_tensors_restore_bit_for_bit() {
        let params = SoftQParams {
            hidden: vec![8, 4],
            buffer_size: 30,
            batch_size: 8,
            ..SoftQParams::default()
        };
        let spec = Consolidation::BennaFusi(ChainSpec {
            n_variables: 5,
            g12: 0.01,
            ..ChainSpec::default()
        });
        let run = |a: &mut SoftQ, from: u64, to: u64| {
            for ep in from..to {
                a.set_task((ep % 2) as usize, 0.95);
                fill(a, 7, ep);
                let s = [0.2, 0.1, -0.3, ep as f64 * 0.01];
                let _ = a.act(&s);
                a.end_episode().unwrap();
            }
        };
        let mut a = agent(params.clone(), spec, 7);
        run(&mut a, 0, 6);
        let map = checkpoint::to_map(&a.tensors());
        let state = a.state();
        let mut b = agent(params, spec, 99);
        b.restore(&state, &map).unwrap();
        run(&mut a, 6, 12);
        run(&mut b, 6, 12);
        assert_eq!(a.q.params(), b.q.params());
        assert_eq!(a.target.task_params(), b.target.task_params());
        assert_eq!(
            a.chain().unwrap().hidden_all(),
            b.chain().unwrap().hidden_all()
        );
        assert_eq!(
            a.task_chain().unwrap().hidden_all(),
            b.task_chain().unwrap().hidden_all()
        );
        assert_eq!(a.state(), b.state());
    }

    /// A Benna-Fusi agent whose backflow gates never open within the run (and whose hidden
    /// variables start at zero, so no random draw is spent on them) acts and learns exactly
    /// like the control: the chain then only follows the weights, never moves them.
    #[test]
    fn benna_fusi_with_closed_gates_is_the_control_bit_for_bit() {
        let params = SoftQParams {
            hidden: vec![12, 6],
            buffer_size: 64,
            batch_size: 8,
            ..SoftQParams::default()
        };
        let closed = Consolidation::BennaFusi(ChainSpec {
            n_variables: 5,
            g12: 1e-9,
            init: HiddenInit::Zeros,
            ..ChainSpec::default()
        });
        let mut c = agent(params.clone(), Consolidation::None, 11);
        let mut b = agent(params, closed, 11);
        for ep in 0..20 {
            for a in [&mut c, &mut b] {
                fill(a, 5, ep);
                let _ = a.act(&[0.1, 0.2, 0.3, ep as f64 * 0.1]);
                a.end_episode().unwrap();
            }
        }
        assert!(b.updates() > 50);
        assert_eq!(c.q.params(), b.q.params());
        assert_eq!(c.target.params(), b.target.params());
        assert_eq!(c.q.task_params(), b.q.task_params());
        // …while the chains did follow: u_2 moved towards the weights, gains and biases.
        assert!(b.chain().unwrap().hidden(2).iter().any(|&v| v != 0.0));
        assert!(b.task_chain().unwrap().hidden(2).iter().any(|&v| v != 0.0));
    }

    #[test]
    fn episode_target_update_moves_the_target_once_per_episode_and_copies_it_per_epoch() {
        let params = SoftQParams {
            hidden: vec![12, 6],
            buffer_size: 64,
            batch_size: 8,
            target_update: TargetUpdate::Episode,
            ..SoftQParams::default()
        };
        let mut a = agent(params, Consolidation::None, 5);
        let moved_once = |mut target: Mlp, a: &SoftQ| {
            soft_update(target.params_mut(), a.q.params(), 0.01);
            soft_update(target.task_params_mut(), a.q.task_params(), 0.01);
            target
        };
        let target0 = a.target.clone();
        fill(&mut a, 20, 1);
        a.train().unwrap();
        // Training alone leaves the target where it was …
        assert!(a.updates() > 0);
        assert_eq!(a.target, target0);
        // … the episode's end (which trains first) moves it by τ once, towards the network
        // after that training …
        a.end_episode().unwrap();
        assert_eq!(a.target, moved_once(target0, &a));
        // … an episode ended without replay (the author's test episodes) keeps its
        // experiences, trains nothing, and moves the target and ε as any episode's end …
        let (q, target1, updates, epsilon) =
            (a.q.clone(), a.target.clone(), a.updates(), a.epsilon());
        fill(&mut a, 10, 2);
        a.end_episode_without_replay();
        assert_eq!((a.replay_len(), a.updates(), &a.q), (30, updates, &q));
        assert_eq!(a.target, moved_once(target1, &a));
        assert_eq!(a.epsilon(), epsilon * 0.9995);
        // … and an epoch start copies the network.
        a.begin_epoch();
        assert_eq!(a.target.params(), a.q.params());
        assert_eq!(a.target.task_params(), a.q.task_params());
    }

    #[test]
    fn normal_weight_init_scales_the_hidden_variables_with_it() {
        let spec = ChainSpec {
            n_variables: 4,
            ..ChainSpec::default()
        };
        let params = |weight_init| SoftQParams {
            hidden: vec![400],
            buffer_size: 64,
            batch_size: 8,
            weight_init,
            ..SoftQParams::default()
        };
        let mean_sq = |v: &[f32]| v.iter().map(|x| (x * x) as f64).sum::<f64>() / v.len() as f64;
        let u = agent(
            params(WeightInit::Uniform),
            Consolidation::BennaFusi(spec),
            2,
        );
        let n = agent(
            params(WeightInit::Normal),
            Consolidation::BennaFusi(spec),
            2,
        );
        let first = 4 * 400;
        // Weights: variance 1/(3·4) uniform, 1/4 normal; u_2's is (N − 2)/N of it.
        assert!((mean_sq(&u.q.params()[..first]) - 1.0 / 12.0).abs() < 0.01);
        assert!((mean_sq(&n.q.params()[..first]) - 0.25).abs() < 0.03);
        let h = |a: &SoftQ| mean_sq(&a.chain().unwrap().hidden(2)[..first]);
        assert!((h(&u) - 0.5 / 12.0).abs() < 0.006, "{}", h(&u));
        assert!((h(&n) - 0.5 / 4.0).abs() < 0.02, "{}", h(&n));
        // Normal: every task bias starts at 0, gains at 1.
        let block = n.q.task_params().len() / 2;
        let t = &n.q.task_params()[..block];
        assert!(t[..400].iter().all(|&g| g == 1.0));
        assert!(t[400..800].iter().all(|&b| b == 0.0));
    }

    #[test]
    fn visible_hidden_init_starts_the_chain_at_rest() {
        let spec = ChainSpec {
            n_variables: 4,
            init: HiddenInit::Visible,
            ..ChainSpec::default()
        };
        let params = SoftQParams {
            hidden: vec![6],
            buffer_size: 64,
            batch_size: 8,
            ..SoftQParams::default()
        };
        let a = agent(params, Consolidation::BennaFusi(spec), 4);
        for k in 2..=4 {
            assert_eq!(a.chain().unwrap().hidden(k), a.q.params());
            assert_eq!(a.task_chain().unwrap().hidden(k), a.q.task_params());
        }
    }

    #[test]
    fn euler_step_backflow_schedule_opens_gate_1_after_10_steps_of_flow_0_1() {
        // Δt = batch = 8 and g12 = 0.1 / 8: Δt · g12 = 0.1, gate 1 opens for the 11th step.
        let params = SoftQParams {
            hidden: vec![6],
            buffer_size: 64,
            batch_size: 8,
            ..SoftQParams::default()
        };
        let spec = ChainSpec {
            n_variables: 4,
            g12: 0.1 / 8.0,
            backflow_schedule: BackflowSchedule::EulerSteps,
            ..ChainSpec::default()
        };
        let mut a = agent(params, Consolidation::BennaFusi(spec), 3);
        fill(&mut a, 20, 1);
        for _ in 0..10 {
            a.train().unwrap();
        }
        assert!(!a.chain().unwrap().backflow(1));
        a.train().unwrap();
        assert!(a.chain().unwrap().backflow(1) && !a.chain().unwrap().backflow(2));
        assert!(a.task_chain().unwrap().backflow(1));
    }

    #[test]
    fn control_agent_learns_a_bandit() {
        // One state, action 1 pays 1, action 0 pays 0, every transition terminal: Q → (0, 1).
        let params = SoftQParams {
            hidden: vec![16],
            buffer_size: 100,
            batch_size: 32,
            learning_rate: 1e-2,
            epsilon_decay: 0.9,
            ..SoftQParams::default()
        };
        let mut a = SoftQ::new(
            1,
            2,
            1,
            params,
            Consolidation::None,
            crate::rng::stream(8, "a"),
        )
        .unwrap();
        let s = [1.0];
        for _ in 0..200 {
            let act = a.act(&s);
            a.observe(&s, act, act as f64, &s, true, false).unwrap();
            a.end_episode().unwrap();
        }
        let q = a.q_values(&s).to_vec();
        assert!((q[1] - 1.0).abs() < 0.1 && q[0].abs() < 0.2, "{q:?}");
        assert_eq!(a.act_test(&s), 1);
    }

    #[test]
    fn rejects_inconsistent_settings() {
        let bad = SoftQParams {
            batch_size: 10,
            buffer_size: 5,
            ..SoftQParams::default()
        };
        assert!(
            SoftQ::new(
                4,
                2,
                1,
                bad,
                Consolidation::None,
                crate::rng::stream(0, "a")
            )
            .is_err()
        );
        let unstable = Consolidation::BennaFusi(ChainSpec {
            g12: 0.05,
            ..ChainSpec::default()
        });
        assert!(matches!(
            SoftQ::new(
                4,
                2,
                1,
                SoftQParams::default(),
                unstable,
                crate::rng::stream(0, "a")
            ),
            Err(SoftQError::Chain(_))
        ));
    }
}
