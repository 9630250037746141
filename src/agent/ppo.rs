//! Proximal policy optimisation (§4.2.1) and the policy-consolidation agent built on it
//! (§4.3.2). One agent, four objectives ([`Objective`]):
//! - `clip`: eq. 4.2, `L = E_t[min(r_t Â_t, clip(r_t, 1 − ε, 1 + ε) Â_t)]`;
//! - `fixed_kl`: eq. 4.1, `L = E_t[r_t Â_t − β D_KL]`, `r_t = π(a_t|s_t) / π_old(a_t|s_t)`;
//! - `adaptive_kl`: eq. 4.1 with β adapted after each update to keep `d = E_t[D_KL]` near
//!   `d_targ`: `d < d_targ / 1.5 ⇒ β ← β / 2`, `d > 1.5 d_targ ⇒ β ← 2 β` (the PPO paper's rule);
//! - `cascade` (policy consolidation, eq. 4.7–4.9): `L^PC = L^PG(π1) + L^PPO + L^CASC`, N
//!   networks π1..πN whose KL terms come from [`crate::memory::policy`]; with N = 1 it is
//!   fixed-KL PPO.
//!
//! The KL direction (`kl_direction`) is `D(π‖π_old)` by default, as for the thesis' main
//! results (§4.8.1); `old_new` is the PPO paper's `D(π_old‖π)`.
//!
//! Per iteration (Table 4.1): a rollout of `horizon` steps with π1, GAE(γ, λ) advantages,
//! then `epochs` passes over it in `minibatches` shuffled minibatches; every network takes
//! one Adam step per minibatch, on its own gradient clipped to a global norm of
//! `max_grad_norm`, at learning rate `learning_rate · ω^(1−k)` (Table 4.1). The old distributions
//! `π_k^old` are every network's outputs on the rollout's states at the start of the
//! iteration, held fixed through its epochs (§4.3.2).
//!
//! Networks (§4.7.1): diagonal-Gaussian policies with a state-independent log-std
//! (initialised to 0), an MLP of `hidden` ReLU layers for the mean. The value function
//! shares the visible policy's trunk by default (`value_net = "shared"`: "The value function
//! network shared parameters with the policy network", §4.7.1 — one extra output); the
//! author's code (built on OpenAI baselines) gives it a trunk of its own inside the same
//! optimiser group (`value_net = "separate"`). Hidden policies are copies of π1 at the
//! start (§4.7.1). In the author's code each hidden network also carries a value head that
//! no loss reaches; in shared mode ours do too (the unused output of a clone), in separate
//! mode they carry none — no loss reaches it either way, so nothing differs.
//!
//! Decisions from the thesis author's code (ChristosKap/policy_consolidation, `tc.py` and
//! `run_single.py`, on baselines' `ppo2`), each a field:
//! - minibatches: 32 of 64 samples (`nminibatches = 32`, the PPO paper's MuJoCo setting;
//!   Table 4.1's "64" read as the minibatch size); `minibatches = 64` gives 64 of 32;
//! - observations *and rewards* normalised by baselines' `VecNormalize`: running mean/var
//!   of observations, rewards divided by the running s.d. of the discounted return, both
//!   clipped to ±10 (`norm_obs`, `norm_reward`);
//! - advantages normalised per minibatch (mean 0, s.d. 1; `norm_advantages`);
//! - initialisation: orthogonal, gain √2 hidden, 0.01 policy mean, 1 value, biases 0
//!   (baselines' `fc`; [`crate::nn::init`]);
//! - Adam ε 1e-8 (TensorFlow's default the author's optimiser used; SB3's PPO uses 1e-5).
//! - The value loss: `value_coef · E[(V(s) − R)²]`, with Table 4.1's coefficient 0.5. The
//!   author's code weighted it 1 for the KL agents (the coefficient was not applied there)
//!   and `0.25` with value clipping for clipped PPO: `value_coef = 1` reaches the former.
//!
//! Time-limit truncation bootstraps by default (`truncation = "bootstrap"`, Gymnasium's
//! meaning: `r ← r + γ V(s_final)`, as SB3 does); baselines' `ppo2` ends the return at any
//! `done` (`truncation = "terminal"`). Actions are sampled unclipped (their log-probability
//! is of the sample) and clipped to the action space's bounds for the environment
//! (`clip_actions`), as SB3 and CleanRL do.

use rand::seq::SliceRandom;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::memory::policy::{
    BatchGaussian, CascadeParams, Gaussian, TermScratch, Tiled, Variances,
};
use crate::nn::init::orthogonal_mlp;
use crate::nn::{Adam, AdamParams, Mlp, Workspace};
use crate::rng::Rng;

/// ½ ln(2π).
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// Which surrogate objective the agent maximises (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Clipped PPO (eq. 4.2).
    Clip,
    /// Fixed-KL PPO (eq. 4.1).
    FixedKl,
    /// Adaptive-KL PPO.
    AdaptiveKl,
    /// Policy consolidation (eq. 4.7–4.9).
    Cascade,
}

/// Where the value function lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ValueNet {
    /// One more output of π1's network (§4.7.1).
    Shared,
    /// A network of its own, in π1's optimiser group (the author's code, SB3).
    Separate,
}

/// How a time-limit truncation ends the return.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Truncation {
    /// Bootstrap from the final observation's value (Gymnasium's meaning).
    Bootstrap,
    /// Treat it as terminal (baselines' `ppo2`, the author's code).
    Terminal,
}

/// PPO / PC hyperparameters; defaults are Table 4.1 and the module docs' decisions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoParams {
    /// The surrogate objective.
    pub objective: Objective,
    /// Clip coefficient ε (eq. 4.2; `clip` only).
    pub clip_range: f32,
    /// The KL terms (eq. 4.8–4.9), flat in the TOML table: `beta` (fixed-KL's β, adaptive-KL's
    /// initial β, PC's β; default 1, Table 4.1's PC value 0.5 set by the configs),
    /// `kl_direction` (each policy's own term), `n_policies`, `omega`, `omega12` and
    /// `cross_direction` (the cascade's, used by `objective = "cascade"` only).
    #[serde(flatten)]
    pub cascade: CascadeParams,
    /// Adaptive-KL target `d_targ` (Table 4.1: 0.01).
    pub d_targ: f64,
    /// Adaptive-KL band: β changes when `d` leaves `[d_targ / band, d_targ · band]` (1.5).
    pub adapt_band: f64,
    /// Adaptive-KL factor by which β changes (2).
    pub adapt_factor: f64,
    /// Discount γ (0.99).
    pub gamma: f64,
    /// GAE λ (0.95).
    pub gae_lambda: f64,
    /// Steps per rollout and env (2048).
    pub horizon: usize,
    /// Envs stepped side by side into one rollout (Table 4.1's "# Environments": 1; 16 in
    /// self-play): a rollout holds `horizon · num_envs` steps, time-major (step `t` of env
    /// `e` at `t · num_envs + e`), with GAE run along each env's own stream and the reward
    /// normaliser tracking each env's discounted return (baselines' `VecNormalize`).
    pub num_envs: usize,
    /// Passes over each rollout (10).
    pub epochs: usize,
    /// Minibatches per pass (32, so 64 samples each).
    pub minibatches: usize,
    /// Adam step size of π1 (3e-4; Humanoid 3e-5, §4.4.1); policy k uses
    /// `learning_rate · ω^(1−k)`. SB3's name; `lr`, this crate's name before, is read too.
    #[serde(alias = "lr")]
    pub learning_rate: f32,
    /// Adam β1 (0.9).
    pub adam_beta1: f32,
    /// Adam β2 (0.999).
    pub adam_beta2: f32,
    /// Adam ε (1e-8).
    pub adam_eps: f32,
    /// Value-loss coefficient (0.5).
    pub value_coef: f64,
    /// Global gradient-norm bound per network (0.5).
    pub max_grad_norm: f64,
    /// Hidden layer widths (64, 64).
    pub hidden: Vec<usize>,
    /// Where the value function lives.
    pub value_net: ValueNet,
    /// Normalise observations by their running mean and variance.
    pub norm_obs: bool,
    /// Normalise rewards by the running s.d. of the discounted return.
    pub norm_reward: bool,
    /// Clip bound of normalised observations and rewards (10).
    pub norm_clip: f64,
    /// Normalise advantages per minibatch.
    pub norm_advantages: bool,
    /// How a time-limit truncation ends the return.
    pub truncation: Truncation,
    /// Clip actions to the action space for the environment.
    pub clip_actions: bool,
}

impl Default for PpoParams {
    fn default() -> Self {
        Self {
            objective: Objective::Clip,
            clip_range: 0.2,
            cascade: CascadeParams::default(),
            d_targ: 0.01,
            adapt_band: 1.5,
            adapt_factor: 2.0,
            gamma: 0.99,
            gae_lambda: 0.95,
            horizon: 2048,
            num_envs: 1,
            epochs: 10,
            minibatches: 32,
            learning_rate: 3e-4,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            value_coef: 0.5,
            max_grad_norm: 0.5,
            hidden: vec![64, 64],
            value_net: ValueNet::Shared,
            norm_obs: true,
            norm_reward: true,
            norm_clip: 10.0,
            norm_advantages: true,
            truncation: Truncation::Bootstrap,
            clip_actions: true,
        }
    }
}

impl PpoParams {
    /// The KL cascade this agent's objective implies (N = 1 for fixed/adaptive KL).
    pub fn kl_cascade(&self) -> CascadeParams {
        CascadeParams {
            n_policies: match self.objective {
                Objective::Cascade => self.cascade.n_policies,
                _ => 1,
            },
            ..self.cascade
        }
    }

    /// Networks the agent trains.
    pub fn networks(&self) -> usize {
        self.kl_cascade().n_policies
    }

    /// Check the values; `Err((field, message))` names the field and the expected form.
    pub fn check(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        if self.horizon == 0 {
            return bad("horizon", "must be at least 1, got 0".into());
        }
        if self.num_envs == 0 || self.num_envs > 1024 {
            return bad(
                "num_envs",
                format!("must be 1..=1024, got {}", self.num_envs),
            );
        }
        if self.horizon > 1 << 24 || self.horizon * self.num_envs > 1 << 24 {
            return bad(
                "horizon",
                format!(
                    "must be at most 2^24 steps per rollout (horizon × num_envs), got {} × {}",
                    self.horizon, self.num_envs
                ),
            );
        }
        let batch = self.horizon * self.num_envs;
        if self.minibatches == 0 || !batch.is_multiple_of(self.minibatches) {
            return bad(
                "minibatches",
                format!(
                    "must divide the rollout (horizon × num_envs = {batch}) into equal minibatches, got {}",
                    self.minibatches
                ),
            );
        }
        if batch / self.minibatches < 2 {
            // One sample per minibatch: its advantage normalises to exactly 0, so the policy
            // loss and its gradient are 0 in every update and nothing is learnt.
            return bad(
                "minibatches",
                format!(
                    "must leave at least 2 samples per minibatch (horizon × num_envs = {batch} \
                     split {} ways leaves {}): a one-sample minibatch's normalised advantage is \
                     0, so the policy would never learn",
                    self.minibatches,
                    batch / self.minibatches
                ),
            );
        }
        if self.epochs == 0 || self.epochs > 1000 {
            return bad("epochs", format!("must be 1..=1000, got {}", self.epochs));
        }
        if self.hidden.is_empty() || self.hidden.iter().any(|&h| h == 0 || h > 4096) {
            return bad(
                "hidden",
                format!("must be 1 to 4096 units per layer, got {:?}", self.hidden),
            );
        }
        for (f, v) in [
            ("adam_beta1", self.adam_beta1),
            ("adam_beta2", self.adam_beta2),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return bad(f, format!("must be in [0, 1), got {v}"));
            }
        }
        for (f, v, lo, hi) in [
            ("gamma", self.gamma, 0.0, 1.0),
            ("gae_lambda", self.gae_lambda, 0.0, 1.0),
            ("clip_range", f64::from(self.clip_range), 0.0, 1.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return bad(f, format!("must be in [{lo}, {hi}], got {v}"));
            }
        }
        for (f, v) in [
            ("learning_rate", f64::from(self.learning_rate)),
            ("adam_eps", f64::from(self.adam_eps)),
            ("max_grad_norm", self.max_grad_norm),
            ("norm_clip", self.norm_clip),
            ("adapt_band", self.adapt_band),
            ("adapt_factor", self.adapt_factor),
            ("d_targ", self.d_targ),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, format!("must be a finite number > 0, got {v}"));
            }
        }
        if !(self.value_coef.is_finite() && self.value_coef >= 0.0) {
            return bad(
                "value_coef",
                format!("must be a finite number ≥ 0, got {}", self.value_coef),
            );
        }
        self.kl_cascade().check().or_else(|(f, m)| bad(f, m))
    }
}

/// Running mean and variance (Chan et al.'s parallel update, as baselines' and SB3's
/// `RunningMeanStd`, which start at count 1e-4, mean 0, variance 1).
#[derive(Debug, Clone, PartialEq)]
pub struct RunningMeanStd {
    /// Means.
    pub mean: Vec<f64>,
    /// Variances.
    pub var: Vec<f64>,
    /// Observations counted (plus the initial 1e-4).
    pub count: f64,
}

impl RunningMeanStd {
    /// Statistics of dimension `n` before any observation.
    pub fn new(n: usize) -> Self {
        Self {
            mean: vec![0.0; n],
            var: vec![1.0; n],
            count: 1e-4,
        }
    }

    /// Count one observation `x`.
    pub fn update(&mut self, x: &[f64]) {
        let tot = self.count + 1.0;
        for ((m, v), &xi) in self.mean.iter_mut().zip(&mut self.var).zip(x) {
            let delta = xi - *m;
            *m += delta / tot;
            *v = (*v * self.count + delta * delta * self.count / tot) / tot;
        }
        self.count = tot;
    }

    /// As one flat vector `[mean.., var.., count]` (for checkpoints).
    pub fn to_flat(&self) -> Vec<f64> {
        let mut v = self.mean.clone();
        v.extend_from_slice(&self.var);
        v.push(self.count);
        v
    }

    /// From [`Self::to_flat`]'s layout; `None` if the length is not `2n + 1`.
    pub fn from_flat(v: &[f64], n: usize) -> Option<Self> {
        (v.len() == 2 * n + 1).then(|| Self {
            mean: v[..n].to_vec(),
            var: v[n..2 * n].to_vec(),
            count: v[2 * n],
        })
    }
}

/// One policy network of the cascade with its optimiser state (π1's also holds the value
/// function).
#[derive(Debug, Clone)]
pub struct PolicyNet {
    /// The MLP: the mean (first `act_dim` outputs), then V in shared mode.
    pub mlp: Mlp,
    /// The state-independent log-standard-deviations.
    pub log_std: Vec<f32>,
    /// The value network (separate mode, π1 only).
    pub value: Option<Mlp>,
    /// Adam for `mlp`.
    pub adam: Adam,
    /// Adam for `log_std`.
    pub adam_log_std: Adam,
    /// Adam for `value`.
    pub adam_value: Option<Adam>,
    g_log_std: Vec<f32>,
    ws: Workspace,
    ws_value: Workspace,
}

impl PolicyNet {
    /// Clip the gradient to a global norm of `max` (over the MLP, log-std and value), then
    /// one Adam step; returns the norm before clipping.
    fn step(&mut self, max: f64) -> f64 {
        let mut n2 = sum_sq(self.mlp.grads()) + sum_sq(&self.g_log_std);
        if let Some(v) = &self.value {
            n2 += sum_sq(v.grads());
        }
        let norm = n2.sqrt();
        if norm > max {
            // tf.clip_by_global_norm / torch's clip_grad_norm_: g · max / norm.
            let s = (max / norm) as f32;
            self.mlp.grads_mut().iter_mut().for_each(|g| *g *= s);
            self.g_log_std.iter_mut().for_each(|g| *g *= s);
            if let Some(v) = &mut self.value {
                v.grads_mut().iter_mut().for_each(|g| *g *= s);
            }
        }
        let (w, g) = self.mlp.params_and_grads();
        self.adam.step(w, g);
        self.adam_log_std.step(&mut self.log_std, &self.g_log_std);
        if let (Some(v), Some(a)) = (&mut self.value, &mut self.adam_value) {
            let (w, g) = v.params_and_grads();
            a.step(w, g);
        }
        norm
    }
}

/// Diagnostics of one update (CleanRL's set, plus the cascade's).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UpdateStats {
    /// Mean policy-gradient surrogate loss of π1 (`−E[r Â]`, or the clipped one).
    pub policy_loss: f64,
    /// Mean value loss `E[(V − R)²]`.
    pub value_loss: f64,
    /// Mean KL-term value of π1's objective (own + cross terms; 0 for `clip`).
    pub kl_loss: f64,
    /// π1's entropy after the update.
    pub entropy: f64,
    /// `E[(r − 1) − log r]` of π1 (SB3's / CleanRL's estimator), over the minibatches.
    pub approx_kl: f64,
    /// Fraction of π1's samples with `|r − 1| > ε` (ε = `clip_range`).
    pub clip_fraction: f64,
    /// `1 − Var(R − V) / Var(R)` on the rollout.
    pub explained_variance: f64,
    /// β of π1's own KL term used in this update (adaptive-KL: before adapting).
    pub beta: f64,
    /// `E_s[D(π_k^old ‖ π_(k+1)^old)]` over the rollout's states, k = 1..N−1.
    pub neighbour_kl: Vec<f64>,
    /// Gradient norm of π1 before clipping, mean over minibatches.
    pub grad_norm: f64,
}

/// The rollout of one iteration.
#[derive(Debug, Clone, Default)]
struct Rollout {
    obs: Vec<f32>,
    actions: Vec<f32>,
    logp: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    /// The return ends after step t (terminal, or a cut treated as terminal / bootstrapped
    /// through the reward).
    ends: Vec<bool>,
    len: usize,
}

/// The PPO / PC agent.
#[derive(Debug, Clone)]
pub struct Ppo {
    params: PpoParams,
    cascade: CascadeParams,
    obs_dim: usize,
    act_dim: usize,
    low: Vec<f64>,
    high: Vec<f64>,
    /// π1..πN.
    nets: Vec<PolicyNet>,
    obs_rms: RunningMeanStd,
    ret_rms: RunningMeanStd,
    /// The discounted return the reward normaliser tracks, per env.
    ret: Vec<f64>,
    /// Current β of π1's own term (adaptive-KL changes it).
    beta: f64,
    rng: Rng,
    roll: Rollout,
    /// Scratch: the current action sample.
    action: Vec<f32>,
    env_action: Vec<f64>,
}

/// A minibatch's inputs to the loss heads.
struct Minibatch<'a> {
    idx: &'a [usize],
    adv: &'a [f64],
}

impl Ppo {
    /// A fresh agent for `obs_dim` observations and actions in `[low, high]`.
    pub fn new(obs_dim: usize, low: &[f64], high: &[f64], params: PpoParams, mut rng: Rng) -> Self {
        assert_eq!(low.len(), high.len());
        let act_dim = low.len();
        let cascade = params.kl_cascade();
        let shared = params.value_net == ValueNet::Shared;
        let mut sizes = vec![obs_dim];
        sizes.extend_from_slice(&params.hidden);
        sizes.push(act_dim + shared as usize);
        let n_layers = sizes.len() - 1;
        let sqrt2 = std::f32::consts::SQRT_2;
        let mut mlp = Mlp::new(&sizes, 0, &mut rng);
        orthogonal_mlp(
            &mut mlp,
            |l| {
                if l + 1 < n_layers {
                    vec![(sizes[l + 1], sqrt2)]
                } else if shared {
                    vec![(act_dim, 0.01), (1, 1.0)]
                } else {
                    vec![(act_dim, 0.01)]
                }
            },
            &mut rng,
        );
        let value = (!shared).then(|| {
            let mut vs = sizes.clone();
            *vs.last_mut().expect("sizes") = 1;
            let mut v = Mlp::new(&vs, 0, &mut rng);
            orthogonal_mlp(
                &mut v,
                |l| vec![(vs[l + 1], if l + 1 < n_layers { sqrt2 } else { 1.0 })],
                &mut rng,
            );
            v
        });
        let adam = |len: usize, k0: usize| {
            Adam::new(
                len,
                AdamParams {
                    lr: (f64::from(params.learning_rate) * cascade.lr_scale(k0)) as f32,
                    beta1: params.adam_beta1,
                    beta2: params.adam_beta2,
                    eps: params.adam_eps,
                },
            )
        };
        // Hidden policies start as copies of π1 (§4.7.1), without a value network.
        let nets = (0..cascade.n_policies)
            .map(|k0| PolicyNet {
                adam: adam(mlp.params().len(), k0),
                adam_log_std: adam(act_dim, k0),
                adam_value: value
                    .as_ref()
                    .filter(|_| k0 == 0)
                    .map(|v| adam(v.params().len(), 0)),
                value: value.clone().filter(|_| k0 == 0),
                mlp: mlp.clone(),
                log_std: vec![0.0; act_dim],
                g_log_std: vec![0.0; act_dim],
                ws: Workspace::default(),
                ws_value: Workspace::default(),
            })
            .collect();
        Self {
            beta: params.cascade.beta,
            cascade,
            obs_dim,
            act_dim,
            low: low.to_vec(),
            high: high.to_vec(),
            nets,
            obs_rms: RunningMeanStd::new(obs_dim),
            ret_rms: RunningMeanStd::new(1),
            ret: vec![0.0; params.num_envs],
            rng,
            roll: Rollout::default(),
            action: vec![0.0; act_dim],
            env_action: vec![0.0; act_dim],
            params,
        }
    }

    /// The hyperparameters.
    pub fn params(&self) -> &PpoParams {
        &self.params
    }

    /// π1..πN.
    pub fn nets(&self) -> &[PolicyNet] {
        &self.nets
    }

    /// π1..πN, mutable (checkpoint restore).
    pub fn nets_mut(&mut self) -> &mut [PolicyNet] {
        &mut self.nets
    }

    /// The agent's random stream (sampling actions, shuffling minibatches).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replace the random stream (checkpoint restore).
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }

    /// Observation and return normalisers, the tracked return of each env, and the current
    /// β.
    pub fn normaliser_state(&self) -> (&RunningMeanStd, &RunningMeanStd, &[f64], f64) {
        (&self.obs_rms, &self.ret_rms, &self.ret, self.beta)
    }

    /// Restore what [`Self::normaliser_state`] returned.
    pub fn set_normaliser_state(
        &mut self,
        obs: RunningMeanStd,
        ret: RunningMeanStd,
        r: &[f64],
        beta: f64,
    ) {
        assert_eq!(r.len(), self.params.num_envs, "one tracked return per env");
        self.obs_rms = obs;
        self.ret_rms = ret;
        self.ret = r.to_vec();
        self.beta = beta;
    }

    /// Forget the normalisers' statistics (the author's code built a new `VecNormalize` at
    /// every task switch; an option of the experiment, off by default).
    pub fn reset_normalisers(&mut self) {
        self.obs_rms = RunningMeanStd::new(self.obs_dim);
        self.ret_rms = RunningMeanStd::new(1);
        self.ret.fill(0.0);
    }

    /// Normalise a raw observation into `out`, first counting it if `count` (VecNormalize
    /// counts every observation the environment returns, reset ones included).
    pub fn normalise_obs(&mut self, raw: &[f64], count: bool, out: &mut Vec<f32>) {
        out.clear();
        if !self.params.norm_obs {
            out.extend(raw.iter().map(|&x| x as f32));
            return;
        }
        if count {
            self.obs_rms.update(raw);
        }
        let c = self.params.norm_clip;
        out.extend(
            raw.iter()
                .zip(&self.obs_rms.mean)
                .zip(&self.obs_rms.var)
                .map(|((&x, &m), &v)| ((x - m) / (v + 1e-8).sqrt()).clamp(-c, c) as f32),
        );
    }

    /// The reward the learner sees from env `env`: divided by the running s.d. of the
    /// discounted return and clipped (`norm_reward`); `done` resets that env's tracked
    /// return after this reward.
    pub fn normalise_reward(&mut self, env: usize, r: f64, done: bool) -> f64 {
        if !self.params.norm_reward {
            return r;
        }
        let ret = &mut self.ret[env];
        *ret = *ret * self.params.gamma + r;
        self.ret_rms.update(&[*ret]);
        if done {
            *ret = 0.0;
        }
        let c = self.params.norm_clip;
        (r / (self.ret_rms.var[0] + 1e-8).sqrt()).clamp(-c, c)
    }

    /// π1's mean (and the value) at one normalised observation.
    fn forward_one(&mut self, obs: &[f32]) -> f32 {
        let a = self.act_dim;
        let net = &mut self.nets[0];
        let out = net.mlp.forward(obs, 1, 0, &mut net.ws);
        self.action.copy_from_slice(&out[..a]);
        match &net.value {
            None => out[a],
            Some(v) => v.forward(obs, 1, 0, &mut net.ws_value)[0],
        }
    }

    /// V(s) of π1's value function at a normalised observation.
    pub fn value(&mut self, obs: &[f32]) -> f64 {
        f64::from(self.forward_one(obs))
    }

    /// Sample an action at the normalised observation `obs`, record the step's first half
    /// in the rollout, and return the action for the environment (clipped to its bounds if
    /// `clip_actions`).
    pub fn act(&mut self, obs: &[f32]) -> &[f64] {
        debug_assert_eq!(obs.len(), self.obs_dim);
        let v = self.forward_one(obs);
        let ls = &self.nets[0].log_std;
        let mut logp = 0.0f64;
        #[allow(clippy::needless_range_loop)] // five parallel arrays
        for i in 0..self.act_dim {
            let e: f64 = StandardNormal.sample(&mut self.rng);
            let s = f64::from(ls[i]).exp();
            let a = (f64::from(self.action[i]) + s * e) as f32;
            self.action[i] = a;
            logp += -0.5 * e * e - f64::from(ls[i]) - HALF_LN_2PI;
            let x = f64::from(a);
            self.env_action[i] = if self.params.clip_actions {
                x.clamp(self.low[i], self.high[i])
            } else {
                x
            };
        }
        let r = &mut self.roll;
        r.obs.extend_from_slice(obs);
        r.actions.extend_from_slice(&self.action);
        r.logp.push(logp as f32);
        r.values.push(v);
        &self.env_action
    }

    /// Sample an action of π1 at the normalised observation `obs` without recording it (the
    /// opponent's move in self-play: the same policy, not trained on), clipped like
    /// [`Self::act`]'s. Draws from the agent's random stream.
    pub fn sample(&mut self, obs: &[f32]) -> &[f64] {
        debug_assert_eq!(obs.len(), self.obs_dim);
        self.forward_one(obs);
        let ls = &self.nets[0].log_std;
        for (i, &l) in ls.iter().enumerate() {
            let e: f64 = StandardNormal.sample(&mut self.rng);
            let x = f64::from(self.action[i]) + f64::from(l).exp() * e;
            self.env_action[i] = if self.params.clip_actions {
                x.clamp(self.low[i], self.high[i])
            } else {
                x
            };
        }
        &self.env_action
    }

    /// The second half of the step: the (normalised) reward and whether the return ends
    /// here. For a truncation with `truncation = "bootstrap"`, pass `bootstrap = Some(V(s'))`
    /// and the discounted value is added to the reward.
    pub fn observe(&mut self, reward: f64, ends: bool, bootstrap: Option<f64>) {
        let r = reward + bootstrap.map_or(0.0, |v| self.params.gamma * v);
        self.roll.rewards.push(r as f32);
        self.roll.ends.push(ends);
        self.roll.len += 1;
    }

    /// Whether the rollout holds `horizon · num_envs` steps.
    pub fn rollout_full(&self) -> bool {
        self.roll.len >= self.params.horizon * self.params.num_envs
    }

    /// The deterministic action (mean, clipped) of policy `k0` at a raw observation, with
    /// the normalisers as they are (not counting it) — for evaluations.
    pub fn eval_action(&mut self, k0: usize, raw: &[f64], scratch: &mut Vec<f32>) -> Vec<f64> {
        self.normalise_obs(raw, false, scratch);
        let a = self.act_dim;
        let net = &mut self.nets[k0];
        let out = net.mlp.forward(scratch, 1, 0, &mut net.ws);
        (0..a)
            .map(|i| f64::from(out[i]).clamp(self.low[i], self.high[i]))
            .collect()
    }

    /// GAE(γ, λ) advantages and returns of the rollout, along each env's stream;
    /// `last_values[e]` = V of env `e`'s state after its last step.
    fn advantages(&self, last_values: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let r = &self.roll;
        let n = last_values.len();
        let (g, lam) = (self.params.gamma, self.params.gae_lambda);
        let mut adv = vec![0.0f64; r.len];
        for (e, &last_value) in last_values.iter().enumerate() {
            let mut next_adv = 0.0;
            for i in (e..r.len).step_by(n).rev() {
                let nonterminal = if r.ends[i] { 0.0 } else { 1.0 };
                let next_v = if i + n >= r.len {
                    last_value
                } else {
                    f64::from(r.values[i + n])
                };
                let delta =
                    f64::from(r.rewards[i]) + g * next_v * nonterminal - f64::from(r.values[i]);
                next_adv = delta + g * lam * nonterminal * next_adv;
                adv[i] = next_adv;
            }
        }
        let ret = adv
            .iter()
            .zip(&r.values)
            .map(|(a, &v)| a + f64::from(v))
            .collect();
        (adv, ret)
    }

    /// One iteration's update on the full rollout; `next_obs` holds the normalised
    /// observation after its last step of every env (`num_envs` rows). Clears the rollout.
    pub fn update(&mut self, next_obs: &[f32]) -> UpdateStats {
        let (t_len, a, d) = (self.roll.len, self.act_dim, self.obs_dim);
        assert_eq!(
            next_obs.len(),
            self.params.num_envs * d,
            "one next obs per env"
        );
        let last_values: Vec<f64> = next_obs.chunks_exact(d).map(|o| self.value(o)).collect();
        let (adv, ret) = self.advantages(&last_values);
        let n = self.nets.len();
        let shared = self.params.value_net == ValueNet::Shared;

        // π_k^old on every state of the rollout, fixed for this iteration (§4.3.2); the
        // clipped objective has no KL term and needs none.
        let obs = std::mem::take(&mut self.roll.obs);
        let uses_kl = self.params.objective != Objective::Clip;
        let old_means: Vec<Vec<f32>> = self
            .nets
            .iter_mut()
            .filter(|_| uses_kl)
            .map(|net| {
                let out = net.mlp.forward(&obs, t_len, 0, &mut net.ws);
                let w = net.mlp.n_out();
                out.chunks_exact(w)
                    .flat_map(|row| row[..a].iter().copied())
                    .collect()
            })
            .collect();
        let old_log_std: Vec<Vec<f32>> = self.nets.iter().map(|n| n.log_std.clone()).collect();
        let old_var: Vec<Variances> = old_log_std.iter().map(|l| Variances::of(l)).collect();
        let old_at = |k: usize, t: usize| Gaussian {
            mean: &old_means[k][t * a..(t + 1) * a],
            log_std: &old_log_std[k],
            var: &old_var[k],
        };
        let neighbour_kl = (0..n.saturating_sub(1))
            .map(|k| {
                (0..t_len)
                    .map(|t| crate::memory::policy::kl(old_at(k, t), old_at(k + 1, t)))
                    .sum::<f64>()
                    / t_len as f64
            })
            .collect();

        let mb_size = t_len / self.params.minibatches;
        let mut mb_olds = MbOlds::new(&old_log_std, mb_size, uses_kl);
        let mut kl_work = KlWork::default();
        let mut perm: Vec<usize> = (0..t_len).collect();
        let mut x = vec![0.0f32; mb_size * d];
        let mut mb_adv = vec![0.0f64; mb_size];
        let mut stats = UpdateStats {
            beta: self.beta,
            neighbour_kl,
            ..UpdateStats::default()
        };
        let mut own_kl_sum = 0.0;
        let mut n_mb = 0usize;
        let mut clipped = 0usize;
        // Per-minibatch buffers, reused across networks and minibatches.
        let (mut out, mut g_out, mut g_ls) = (Vec::new(), Vec::new(), Vec::new());
        let (mut values, mut g_v) = (Vec::new(), Vec::new());
        for _ in 0..self.params.epochs {
            perm.shuffle(&mut self.rng);
            for idx in perm.chunks_exact(mb_size) {
                for (row, &i) in x.chunks_exact_mut(d).zip(idx) {
                    row.copy_from_slice(&obs[i * d..(i + 1) * d]);
                }
                for (m, &i) in mb_adv.iter_mut().zip(idx) {
                    *m = adv[i];
                }
                if self.params.norm_advantages {
                    normalise(&mut mb_adv);
                }
                let mb = Minibatch { idx, adv: &mb_adv };
                mb_olds.gather(&old_means, idx, a);
                let olds = mb_olds.views();
                for k0 in 0..n {
                    let net = &mut self.nets[k0];
                    refill(&mut out, net.mlp.forward(&x, mb_size, 0, &mut net.ws));
                    zeros(&mut g_out, out.len());
                    zeros(&mut g_ls, a);
                    if k0 == 0 {
                        match &net.value {
                            Some(v) => {
                                refill(&mut values, v.forward(&x, mb_size, 0, &mut net.ws_value))
                            }
                            None => {
                                values.clear();
                                values.extend(out.chunks_exact(a + 1).map(|r| r[a]));
                            }
                        }
                        zeros(&mut g_v, mb_size);
                        let h = visible_head(
                            &self.params,
                            &self.cascade,
                            self.beta,
                            &out,
                            &net.log_std,
                            &values,
                            &mb,
                            &self.roll,
                            &ret,
                            (&olds, &mut kl_work),
                            (&mut g_out, &mut g_ls, &mut g_v),
                        );
                        stats.policy_loss += h.policy_loss;
                        stats.value_loss += h.value_loss;
                        stats.kl_loss += h.kl_loss;
                        stats.approx_kl += h.approx_kl;
                        own_kl_sum += h.own_kl;
                        clipped += h.clipped;
                        if shared {
                            for (row, gv) in g_out.chunks_exact_mut(a + 1).zip(&g_v) {
                                row[a] = *gv;
                            }
                        } else if let Some(v) = &mut net.value {
                            v.backward_fresh(&g_v, 0, &mut net.ws_value);
                        }
                    } else {
                        hidden_head(
                            &self.cascade,
                            k0,
                            &out,
                            &net.log_std,
                            (&olds, &mut kl_work),
                            (&mut g_out, &mut g_ls),
                            false,
                        );
                    }
                    // Every gradient of the net (MLP, log-σ, value) is written afresh here.
                    net.mlp.backward_fresh(&g_out, 0, &mut net.ws);
                    net.g_log_std.copy_from_slice(&g_ls);
                    let norm = net.step(self.params.max_grad_norm);
                    if k0 == 0 {
                        stats.grad_norm += norm;
                    }
                }
                n_mb += 1;
            }
        }
        let m = n_mb as f64;
        stats.policy_loss /= m;
        stats.value_loss /= m;
        stats.kl_loss /= m;
        stats.approx_kl /= m;
        stats.grad_norm /= m;
        stats.clip_fraction = clipped as f64 / (n_mb * mb_size) as f64;
        stats.entropy = self.nets[0]
            .log_std
            .iter()
            .map(|&l| f64::from(l) + 0.5 + HALF_LN_2PI)
            .sum();
        stats.explained_variance = explained_variance(&self.roll.values, &ret);
        if self.params.objective == Objective::AdaptiveKl {
            // The author's code adapts on the mean KL over the update's minibatches.
            let dkl = own_kl_sum / m;
            let p = &self.params;
            if dkl < p.d_targ / p.adapt_band {
                self.beta /= p.adapt_factor;
            } else if dkl > p.d_targ * p.adapt_band {
                self.beta *= p.adapt_factor;
            }
        }
        let cap = self.roll.obs.capacity().max(obs.capacity());
        self.roll = Rollout::default();
        self.roll.obs = obs;
        self.roll.obs.clear();
        self.roll.obs.reserve(cap);
        stats
    }
}

/// `Σ x²` in f64, over four interleaved partial sums: one running sum is a chain of
/// dependent additions (latency-bound, ≈ 4 cycles an element), four are one vector register.
fn sum_sq(g: &[f32]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = g.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += f64::from(x) * f64::from(x);
        }
    }
    let mut total = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for &x in rest {
        total += f64::from(x) * f64::from(x);
    }
    total
}

/// `buf = src`, reusing `buf`'s allocation.
fn refill(buf: &mut Vec<f32>, src: &[f32]) {
    buf.clear();
    buf.extend_from_slice(src);
}

/// `buf = [0; len]`, reusing `buf`'s allocation.
fn zeros(buf: &mut Vec<f32>, len: usize) {
    buf.clear();
    buf.resize(len, 0.0);
}

/// What the visible head computed on one minibatch.
#[derive(Debug, Default)]
struct HeadOut {
    policy_loss: f64,
    value_loss: f64,
    kl_loss: f64,
    own_kl: f64,
    approx_kl: f64,
    clipped: usize,
}

/// Every policy's old version `π_k^old` on one minibatch: its means gathered from the
/// rollout's (`m × A` each) and its tiled constants, fixed for the iteration (§4.3.2). Empty
/// for the clipped objective, which has no KL term.
struct MbOlds {
    means: Vec<Vec<f32>>,
    tiled: Vec<Tiled>,
}

impl MbOlds {
    /// For minibatches of `m` states of policies with these log-σ (none unless `uses_kl`).
    fn new(log_std: &[Vec<f32>], m: usize, uses_kl: bool) -> Self {
        let log_std = if uses_kl { log_std } else { &[] };
        let tiled = log_std
            .iter()
            .map(|l| {
                let mut t = Tiled::default();
                t.fill(l, m);
                t
            })
            .collect();
        Self {
            means: vec![Vec::new(); log_std.len()],
            tiled,
        }
    }

    /// The old means (`T × A` per policy) of the minibatch's rollout states `idx`.
    fn gather(&mut self, old_means: &[Vec<f32>], idx: &[usize], a: usize) {
        for (mb, all) in self.means.iter_mut().zip(old_means) {
            mb.clear();
            for &i in idx {
                mb.extend_from_slice(&all[i * a..(i + 1) * a]);
            }
        }
    }

    /// The policies as [`BatchGaussian`]s.
    fn views(&self) -> Vec<BatchGaussian<'_>> {
        self.means
            .iter()
            .zip(&self.tiled)
            .map(|(mean, tiled)| BatchGaussian { mean, tiled })
            .collect()
    }
}

/// Work buffers of [`cascade_terms`], reused across networks and minibatches.
#[derive(Debug, Default)]
struct KlWork {
    /// The trained policy's constants.
    tiled: Tiled,
    /// Its means, `m × A`.
    mean: Vec<f32>,
    /// Their gradient, `m × A`.
    g_mean: Vec<f32>,
    /// π1's policy-gradient term of `∂L/∂log σ` per state, `m × A`, added before the KL
    /// terms state by state.
    first: Vec<f32>,
    terms: TermScratch,
}

/// Policy `k0`'s KL terms of eq. 4.8–4.9 on a minibatch ([`CascadeParams::batch_terms`]):
/// the means are the first `A` columns of `out`'s rows, their gradients go to the same columns
/// of `g_out`, the log-σ gradient to `g_ls` (after `work.first` where `first`). Returns the
/// sums over states of the terms and of the own KL (with `value`; else zeros).
#[allow(clippy::too_many_arguments)]
fn cascade_terms(
    cascade: &CascadeParams,
    k0: usize,
    beta_own: f64,
    out: &[f32],
    log_std: &[f32],
    olds: &[BatchGaussian<'_>],
    (g_out, g_ls): (&mut [f32], &mut [f32]),
    first: bool,
    value: bool,
    work: &mut KlWork,
) -> (f64, f64) {
    let a = log_std.len();
    let m = olds[0].mean.len() / a;
    let w = out.len() / m;
    work.tiled.fill(log_std, m);
    work.mean.clear();
    work.g_mean.clear();
    for (row, g) in out.chunks_exact(w).zip(g_out.chunks_exact(w)) {
        work.mean.extend_from_slice(&row[..a]);
        work.g_mean.extend_from_slice(&g[..a]);
    }
    let new = BatchGaussian {
        mean: &work.mean,
        tiled: &work.tiled,
    };
    let sums = cascade.batch_terms(
        k0,
        beta_own,
        new,
        olds,
        1.0 / m as f64,
        &mut work.g_mean,
        g_ls,
        first.then_some(&work.first[..]),
        value,
        &mut work.terms,
    );
    for (g, gm) in g_out.chunks_exact_mut(w).zip(work.g_mean.chunks_exact(a)) {
        g[..a].copy_from_slice(gm);
    }
    sums
}

/// π1's loss head on a minibatch: the surrogate (clipped, or `r Â` plus the KL terms of
/// eq. 4.8–4.9 with β = `beta`), and the value loss. Writes `∂L/∂mean` into `g.0` (rows of
/// `out`'s width), `∂L/∂log σ` into `g.1` and `∂L/∂V` into `g.2`, all for the minibatch mean.
#[allow(clippy::too_many_arguments)]
fn visible_head(
    p: &PpoParams,
    cascade: &CascadeParams,
    beta: f64,
    out: &[f32],
    log_std: &[f32],
    values: &[f32],
    mb: &Minibatch<'_>,
    roll: &Rollout,
    ret: &[f64],
    (olds, work): (&[BatchGaussian<'_>], &mut KlWork),
    g: (&mut [f32], &mut [f32], &mut [f32]),
) -> HeadOut {
    let (g_out, g_ls, g_v) = g;
    let a = log_std.len();
    let w = out.len() / mb.idx.len();
    let m = mb.idx.len() as f64;
    let eps = f64::from(p.clip_range);
    let mut h = HeadOut::default();
    let uses_kl = p.objective != Objective::Clip;
    // With KL terms, the log-σ gradient's policy-gradient part waits in `work.first` and is
    // added state by state with them (cascade_terms), in the order of a per-state loop.
    zeros(&mut work.first, if uses_kl { mb.idx.len() * a } else { 0 });
    // The likelihood ratio's σ⁻² as `exp(−2 log σ)`, not `var.inv` (`1 / exp(2 log σ)`, which
    // the KL terms use): the two differ in the last bit, and this one is what every committed
    // PPO-clip result was computed with.
    let inv_var: Vec<f64> = log_std
        .iter()
        .map(|&l| (-2.0 * f64::from(l)).exp())
        .collect();
    for (j, &i) in mb.idx.iter().enumerate() {
        let mean = &out[j * w..j * w + a];
        let act = &roll.actions[i * a..(i + 1) * a];
        let mut logp = 0.0f64;
        for q in 0..a {
            let z = (f64::from(act[q]) - f64::from(mean[q])) * inv_var[q].sqrt();
            logp += -0.5 * z * z - f64::from(log_std[q]) - HALF_LN_2PI;
        }
        let log_ratio = logp - f64::from(roll.logp[i]);
        let r = log_ratio.exp();
        let adv = mb.adv[j];
        h.approx_kl += (r - 1.0) - log_ratio;
        if (r - 1.0).abs() > eps {
            h.clipped += 1;
        }
        // ∂L/∂log π for L = −surrogate.
        let dlogp = match p.objective {
            Objective::Clip => {
                let (un, cl) = (r * adv, r.clamp(1.0 - eps, 1.0 + eps) * adv);
                h.policy_loss -= un.min(cl);
                if un <= cl { -adv * r } else { 0.0 }
            }
            _ => {
                h.policy_loss -= r * adv;
                -adv * r
            }
        };
        // ∂log π/∂μ = (a − μ)/σ², ∂log π/∂log σ = ((a − μ)/σ)² − 1.
        for q in 0..a {
            let diff = f64::from(act[q]) - f64::from(mean[q]);
            g_out[j * w + q] += (dlogp * diff * inv_var[q] / m) as f32;
            let gl = (dlogp * (diff * diff * inv_var[q] - 1.0) / m) as f32;
            if uses_kl {
                work.first[j * a + q] = gl;
            } else {
                g_ls[q] += gl;
            }
        }
        let dv = f64::from(values[j]) - ret[i];
        h.value_loss += dv * dv;
        g_v[j] = (p.value_coef * 2.0 * dv / m) as f32;
    }
    if uses_kl {
        // The own term's KL is the one D(π1, π1^old) these terms start with.
        (h.kl_loss, h.own_kl) = cascade_terms(
            cascade,
            0,
            beta,
            out,
            log_std,
            olds,
            (g_out, g_ls),
            true,
            true,
            work,
        );
    }
    h.policy_loss /= m;
    h.value_loss /= m;
    h.kl_loss /= m;
    h.own_kl /= m;
    h.approx_kl /= m;
    h
}

/// Hidden policy `k0`'s loss head (eq. 4.8–4.9 only): writes `∂L/∂mean` and `∂L/∂log σ`;
/// returns the minibatch mean of its terms with `value` (the update needs only gradients).
fn hidden_head(
    cascade: &CascadeParams,
    k0: usize,
    out: &[f32],
    log_std: &[f32],
    (olds, work): (&[BatchGaussian<'_>], &mut KlWork),
    g: (&mut [f32], &mut [f32]),
    value: bool,
) -> f64 {
    let m = (olds[0].mean.len() / log_std.len()) as f64;
    let beta = cascade.beta_k(k0);
    let (total, _) = cascade_terms(cascade, k0, beta, out, log_std, olds, g, false, value, work);
    total / m
}

/// Normalise to mean 0, s.d. 1 (numpy's population s.d., + 1e-8 as baselines and SB3).
fn normalise(x: &mut [f64]) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let sd = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    for v in x {
        *v = (*v - mean) / (sd + 1e-8);
    }
}

/// `1 − Var(R − V) / Var(R)` (NaN when the returns do not vary).
fn explained_variance(values: &[f32], ret: &[f64]) -> f64 {
    let var = |it: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = it.collect();
        let n = v.len() as f64;
        let m = v.iter().sum::<f64>() / n;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n
    };
    let vr = var(&mut ret.iter().copied());
    let vd = var(&mut ret.iter().zip(values).map(|(r, &v)| r - f64::from(v)));
    if vr == 0.0 { f64::NAN } else { 1.0 - vd / vr }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::memory::policy::KlDirection;

    fn toy_roll(t: usize, a: usize, rng: &mut Rng) -> Rollout {
        let mut r = Rollout::default();
        for _ in 0..t {
            for _ in 0..a {
                r.actions.push(StandardNormal.sample(rng));
            }
            r.logp.push(-1.0 - rand::Rng::random::<f32>(rng));
            r.values.push(0.0);
            r.rewards.push(0.0);
            r.ends.push(false);
        }
        r.len = t;
        r
    }

    /// Finite differences of every loss head with respect to the network outputs and the
    /// log-std: the clipped surrogate, the KL surrogate in both directions with the cascade's
    /// cross term, the value loss, and each hidden policy's eq. 4.9 terms (the deepest one's
    /// absent k+1 term included).
    #[test]
    fn loss_heads_match_finite_differences() {
        let mut rng = crate::rng::stream(3, "t");
        let (a, m, n) = (2usize, 5usize, 3usize);
        let roll = toy_roll(m, a, &mut rng);
        let idx: Vec<usize> = (0..m).rev().collect();
        let adv: Vec<f64> = (0..m).map(|j| j as f64 - 1.7).collect();
        let ret: Vec<f64> = (0..m).map(|j| 0.3 * j as f64).collect();
        let rnd = |rng: &mut Rng, len: usize, s: f32| -> Vec<f32> {
            (0..len)
                .map(|_| s * Distribution::<f32>::sample(&StandardNormal, rng))
                .collect::<Vec<f32>>()
        };
        let old_means: Vec<Vec<f32>> = (0..n).map(|_| rnd(&mut rng, m * a, 0.5)).collect();
        let old_ls: Vec<Vec<f32>> = (0..n).map(|_| rnd(&mut rng, a, 0.2)).collect();
        let mut mb_olds = MbOlds::new(&old_ls, m, true);
        mb_olds.gather(&old_means, &idx, a);
        let olds = mb_olds.views();
        let values = rnd(&mut rng, m, 1.0);
        for (objective, dir) in [
            (Objective::Clip, KlDirection::NewOld),
            (Objective::Cascade, KlDirection::NewOld),
            (Objective::Cascade, KlDirection::OldNew),
        ] {
            let p = PpoParams {
                objective,
                clip_range: 0.2,
                cascade: CascadeParams {
                    own_direction: dir,
                    n_policies: n,
                    omega12: 1.3,
                    ..CascadeParams::default()
                },
                ..PpoParams::default()
            };
            let casc = p.kl_cascade();
            // Outputs near the actions so that ratios straddle the clip range.
            let w = a + 1;
            let mut out = vec![0.0f32; m * w];
            for j in 0..m {
                for q in 0..a {
                    out[j * w + q] = roll.actions[idx[j] * a + q]
                        + 0.4 * Distribution::<f32>::sample(&StandardNormal, &mut rng);
                }
                out[j * w + a] = values[j];
            }
            let ls = rnd(&mut rng, a, 0.3);
            let mb = Minibatch {
                idx: &idx,
                adv: &adv,
            };
            let loss = |out: &[f32], ls: &[f32]| {
                let vals: Vec<f32> = out.chunks_exact(w).map(|r| r[a]).collect();
                let (mut g1, mut g2, mut g3) = (vec![0.0; out.len()], vec![0.0; a], vec![0.0; m]);
                let h = visible_head(
                    &p,
                    &casc,
                    p.cascade.beta,
                    out,
                    ls,
                    &vals,
                    &mb,
                    &roll,
                    &ret,
                    (&olds, &mut KlWork::default()),
                    (&mut g1, &mut g2, &mut g3),
                );
                h.policy_loss + h.kl_loss + p.value_coef * h.value_loss
            };
            let vals: Vec<f32> = out.chunks_exact(w).map(|r| r[a]).collect();
            let (mut g_out, mut g_ls, mut g_v) =
                (vec![0.0f32; out.len()], vec![0.0f32; a], vec![0.0f32; m]);
            visible_head(
                &p,
                &casc,
                p.cascade.beta,
                &out,
                &ls,
                &vals,
                &mb,
                &roll,
                &ret,
                (&olds, &mut KlWork::default()),
                (&mut g_out, &mut g_ls, &mut g_v),
            );
            for (row, gv) in g_out.chunks_exact_mut(w).zip(&g_v) {
                row[a] = *gv;
            }
            let h = 1e-3f32;
            for e in 0..out.len() {
                let (mut up, mut dn) = (out.clone(), out.clone());
                up[e] += h;
                dn[e] -= h;
                let fd = (loss(&up, &ls) - loss(&dn, &ls)) / (2.0 * f64::from(h));
                assert!(
                    (fd - f64::from(g_out[e])).abs() < 2e-3 * (1.0 + fd.abs()),
                    "{objective:?} {dir:?} out {e}: fd {fd} vs {}",
                    g_out[e]
                );
            }
            for q in 0..a {
                let (mut up, mut dn) = (ls.clone(), ls.clone());
                up[q] += h;
                dn[q] -= h;
                let fd = (loss(&out, &up) - loss(&out, &dn)) / (2.0 * f64::from(h));
                assert!(
                    (fd - f64::from(g_ls[q])).abs() < 2e-3 * (1.0 + fd.abs()),
                    "{objective:?} {dir:?} log_std {q}: fd {fd} vs {}",
                    g_ls[q]
                );
            }
            if objective == Objective::Cascade {
                for k0 in 1..n {
                    let hidden = |out: &[f32], ls: &[f32]| {
                        let (mut g1, mut g2) = (vec![0.0; out.len()], vec![0.0; a]);
                        hidden_head(
                            &casc,
                            k0,
                            out,
                            ls,
                            (&olds, &mut KlWork::default()),
                            (&mut g1, &mut g2),
                            true,
                        )
                    };
                    let (mut g1, mut g2) = (vec![0.0f32; out.len()], vec![0.0f32; a]);
                    hidden_head(
                        &casc,
                        k0,
                        &out,
                        &ls,
                        (&olds, &mut KlWork::default()),
                        (&mut g1, &mut g2),
                        true,
                    );
                    for e in (0..out.len()).filter(|e| e % w < a) {
                        let (mut up, mut dn) = (out.clone(), out.clone());
                        up[e] += h;
                        dn[e] -= h;
                        let fd = (hidden(&up, &ls) - hidden(&dn, &ls)) / (2.0 * f64::from(h));
                        assert!(
                            (fd - f64::from(g1[e])).abs() < 2e-3 * (1.0 + fd.abs()),
                            "hidden {k0} out {e}"
                        );
                    }
                    for q in 0..a {
                        let (mut up, mut dn) = (ls.clone(), ls.clone());
                        up[q] += h;
                        dn[q] -= h;
                        let fd = (hidden(&out, &up) - hidden(&out, &dn)) / (2.0 * f64::from(h));
                        assert!(
                            (fd - f64::from(g2[q])).abs() < 2e-3 * (1.0 + fd.abs()),
                            "hidden {k0} log_std {q}"
                        );
                    }
                }
            }
        }
    }

    /// Run `iters` iterations on a toy 1-D problem (reward −a²); returns the agent.
    fn train(p: PpoParams, iters: usize) -> Ppo {
        let mut agent = Ppo::new(3, &[-1.0], &[1.0], p, crate::rng::stream(5, "agent"));
        let mut obs_n = Vec::new();
        let mut env_rng = crate::rng::stream(5, "env");
        let mut raw: Vec<f64> = (0..3)
            .map(|_| StandardNormal.sample(&mut env_rng))
            .collect();
        agent.normalise_obs(&raw, true, &mut obs_n);
        for _ in 0..iters {
            while !agent.rollout_full() {
                let act = agent.act(&obs_n)[0];
                let r = -(act - 0.5 * raw[0]).powi(2);
                raw = (0..3)
                    .map(|_| StandardNormal.sample(&mut env_rng))
                    .collect();
                let rn = agent.normalise_reward(0, r, false);
                agent.observe(rn, true, None);
                agent.normalise_obs(&raw, true, &mut obs_n);
            }
            agent.update(&obs_n);
        }
        agent
    }

    fn small() -> PpoParams {
        PpoParams {
            horizon: 64,
            minibatches: 4,
            epochs: 3,
            hidden: vec![8],
            ..PpoParams::default()
        }
    }

    /// With several envs the rollout is time-major and GAE runs along each env's own stream:
    /// the advantages of env `e` are those of a one-env agent given `e`'s steps alone.
    #[test]
    fn gae_runs_along_each_envs_stream() {
        let (n, t) = (3usize, 7usize);
        let p = |num_envs| PpoParams {
            num_envs,
            horizon: t,
            minibatches: 1,
            ..small()
        };
        use rand::Rng as _;
        let mut rng = crate::rng::stream(4, "gae");
        let mut many = Ppo::new(2, &[-1.0], &[1.0], p(n), crate::rng::stream(1, "a"));
        let mut streams: Vec<Rollout> = vec![Rollout::default(); n];
        for _ in 0..t {
            for s in streams.iter_mut() {
                let v: f32 = rng.random_range(-1.0..1.0);
                let r: f32 = rng.random_range(-1.0..1.0);
                let end = rng.random_range(0.0..1.0) < 0.3;
                for roll in [&mut many.roll, s] {
                    roll.values.push(v);
                    roll.rewards.push(r);
                    roll.ends.push(end);
                    roll.len += 1;
                }
            }
        }
        assert!(many.rollout_full());
        let last = [0.5, -0.25, 2.0];
        let (adv, ret) = many.advantages(&last);
        for (e, s) in streams.into_iter().enumerate() {
            let mut one = Ppo::new(2, &[-1.0], &[1.0], p(1), crate::rng::stream(1, "a"));
            one.roll = s;
            let (a1, r1) = one.advantages(&[last[e]]);
            for i in 0..t {
                assert_eq!(adv[i * n + e], a1[i], "env {e} step {i}");
                assert_eq!(ret[i * n + e], r1[i]);
            }
        }
    }

    /// Each env's reward normaliser tracks its own discounted return.
    #[test]
    fn reward_normaliser_tracks_a_return_per_env() {
        let mut a = Ppo::new(
            2,
            &[-1.0],
            &[1.0],
            PpoParams {
                num_envs: 2,
                ..small()
            },
            crate::rng::stream(1, "a"),
        );
        a.normalise_reward(0, 1.0, false);
        a.normalise_reward(1, -2.0, false);
        a.normalise_reward(0, 1.0, true);
        let g = a.params.gamma;
        // Env 0's return was 1, then 1·γ + 1 and reset at its end; env 1's is −2.
        assert_eq!(a.ret, vec![0.0, -2.0]);
        let mut b = RunningMeanStd::new(1);
        for x in [1.0, -2.0, g + 1.0] {
            b.update(&[x]);
        }
        assert_eq!(a.ret_rms, b);
    }

    /// With N = 1 the PC agent is fixed-KL PPO with the same β, bit for bit.
    #[test]
    fn a_cascade_of_one_is_fixed_kl_ppo() {
        for dir in [KlDirection::NewOld, KlDirection::OldNew] {
            let base = PpoParams {
                cascade: CascadeParams {
                    beta: 3.0,
                    own_direction: dir,
                    ..small().cascade
                },
                ..small()
            };
            let pc = train(
                PpoParams {
                    objective: Objective::Cascade,
                    cascade: CascadeParams {
                        n_policies: 1,
                        ..base.cascade
                    },
                    ..base.clone()
                },
                3,
            );
            let kl = train(
                PpoParams {
                    objective: Objective::FixedKl,
                    ..base
                },
                3,
            );
            assert_eq!(pc.nets().len(), 1);
            assert_eq!(pc.nets()[0].mlp.params(), kl.nets()[0].mlp.params());
            assert_eq!(pc.nets()[0].log_std, kl.nets()[0].log_std);
        }
    }

    /// With ω12 = 0 nothing of the hidden policies reaches π1: its training is the same as
    /// fixed-KL PPO's with β, whatever the hidden policies do.
    #[test]
    fn omega12_zero_leaves_the_visible_policy_alone() {
        let base = PpoParams {
            cascade: CascadeParams {
                beta: 0.5,
                omega12: 0.0,
                ..small().cascade
            },
            ..small()
        };
        let pc = train(
            PpoParams {
                objective: Objective::Cascade,
                cascade: CascadeParams {
                    n_policies: 4,
                    ..base.cascade
                },
                ..base.clone()
            },
            3,
        );
        let kl = train(
            PpoParams {
                objective: Objective::FixedKl,
                ..base.clone()
            },
            3,
        );
        assert_eq!(pc.nets()[0].mlp.params(), kl.nets()[0].mlp.params());
        // …while with ω12 = 1 it differs, and the hidden policies have moved.
        let pc1 = train(
            PpoParams {
                objective: Objective::Cascade,
                cascade: CascadeParams {
                    n_policies: 4,
                    omega12: 1.0,
                    ..base.cascade
                },
                ..base
            },
            3,
        );
        assert_ne!(pc1.nets()[0].mlp.params(), kl.nets()[0].mlp.params());
        assert_ne!(pc1.nets()[1].mlp.params(), pc1.nets()[2].mlp.params());
    }

    #[test]
    fn clipped_ppo_learns_a_one_step_problem() {
        let agent0 = train(
            PpoParams {
                horizon: 256,
                minibatches: 4,
                hidden: vec![16],
                ..PpoParams::default()
            },
            0,
        );
        let agent = train(
            PpoParams {
                horizon: 256,
                minibatches: 4,
                hidden: vec![16],
                learning_rate: 3e-3,
                ..PpoParams::default()
            },
            40,
        );
        // The optimal mean is 0.5 · x0 (raw); check on a few normalised inputs.
        let mut buf = Vec::new();
        let err = |ag: &mut Ppo, buf: &mut Vec<f32>| {
            [-1.0f64, 0.0, 1.0]
                .iter()
                .map(|&x| (ag.eval_action(0, &[x, 0.0, 0.0], buf)[0] - 0.5 * x).abs())
                .sum::<f64>()
        };
        let (mut a0, mut a1) = (agent0, agent);
        let (e0, e1) = (err(&mut a0, &mut buf), err(&mut a1, &mut buf));
        assert!(e1 < 0.5 * e0 && e1 < 0.4, "error before {e0}, after {e1}");
    }

    #[test]
    fn adaptive_beta_moves_by_the_factor() {
        let agent = train(
            PpoParams {
                objective: Objective::AdaptiveKl,
                cascade: CascadeParams {
                    beta: 1.0,
                    ..small().cascade
                },
                ..small()
            },
            4,
        );
        let b = agent.normaliser_state().3;
        let l = b.log2();
        assert!((l - l.round()).abs() < 1e-12 && b != 1.0, "β = {b}");
    }

    #[test]
    fn running_mean_std_matches_batch_statistics() {
        let mut r = RunningMeanStd::new(1);
        let xs = [1.0, 2.0, 4.0, 7.0];
        for x in xs {
            r.update(&[x]);
        }
        let m = xs.iter().sum::<f64>() / 4.0;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 4.0;
        assert!(
            (r.mean[0] - m).abs() < 1e-3 && (r.var[0] - v).abs() < 1e-2,
            "{r:?}"
        );
        assert_eq!(RunningMeanStd::from_flat(&r.to_flat(), 1), Some(r));
    }

    #[test]
    fn bad_params_name_the_field() {
        let e = PpoParams {
            minibatches: 3,
            ..PpoParams::default()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.0, "minibatches");
        let e = PpoParams {
            objective: Objective::Cascade,
            cascade: CascadeParams {
                n_policies: 0,
                ..CascadeParams::default()
            },
            ..PpoParams::default()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.0, "n_policies");
        let e = PpoParams {
            gamma: 1.5,
            ..PpoParams::default()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.0, "gamma");
    }
}
