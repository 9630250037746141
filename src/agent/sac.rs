//! Soft actor-critic as used in chapter 5 (§5.2.1): twin Q networks with the clipped double-Q
//! minimum, a state-value network `V` with a Polyak-averaged target copy, a tanh-squashed
//! diagonal-Gaussian policy, and automatic entropy tuning toward a target entropy — the
//! stable-baselines SAC \[HRE+18\] the thesis adapted. Optionally the MTR-IRM policy penalty
//! (eq. 5.12–5.13).
//!
//! One update on a batch `(s, a, r, s', d)`, every loss evaluated with the parameters from
//! before the update (as the stable-baselines graph does), then all steps applied:
//! - eq. 5.3: `Q̂ = r + γ (1 − d) V_target(s')`;
//! - eq. 5.2: `J_Q(θ_i) = ½ E[(Q_i(s, a) − Q̂)²]`, i = 1, 2;
//! - eq. 5.1: `J_V = ½ E[(V(s) − (min_i Q_i(s, ã) − α log π(ã|s)))²]`, `ã ~ π(·|s)` fresh;
//! - eq. 5.4: `J_π = E[α log π(ã|s) − Q_1(s, ã)]` (through `ã`'s reparameterisation);
//! - entropy: `J(log α) = −E[log α · (log π(ã|s) + H_target)]`, `H_target = −dim(A)`;
//! - `V_target ← τ V + (1 − τ) V_target`.
//!
//! Actions inside the agent (and in the replay buffer) are the squashed values in `[−1, 1]`;
//! [`scale_action`] maps them onto the environment's bounds.
//!
//! MTR-IRM (eq. 5.12): the policy loss gains `λ_IRM Σ_i (|D_i| / |D_cascade|) · g_i²` with
//! `g_i = ∂/∂w E_{s ∈ D_i}[α log π(w · u | s)]` at `w = 1`, one batch per cascade sub-buffer
//! (the overflow excluded). The thesis writes `w · a`; here the dummy scales the pre-squash
//! Gaussian sample `u`, where `log π` is a density over `u` (see `nn::squashed_gaussian`).
//!
//! §5.8's corrections for extrapolation error, each off by default and each needing the
//! behaviour policy's Gaussian `µ = (mean, log-std)` recorded with every transition
//! ([`Behaviour`], passed to [`Sac::update_off_policy`]):
//! - weighted importance sampling (eq. 5.15, [`ImportanceSampling`]): every per-sample value
//!   loss (both Q losses and the V loss) is multiplied by `ρ_t = x_t / mean_B(x)`, with
//!   `x_t = π(a_t|s_t)` (the thesis' choice) or `x_t = π(a_t|s_t) / µ(a_t|s_t)` (the variant
//!   it also tried). The thesis states no truncation, so none is applied; the weights are
//!   self-normalised (mean 1 over the batch) and held constant in the gradient.
//! - ReF-ER (eq. 5.16–5.18, [`RefEr`]): `ρ_t = π(a_t|s_t) / µ(a_t|s_t)`; a sample is
//!   near-policy when `1/c_max < ρ_t < c_max`. The policy gradient becomes
//!   `β ĝ_near − (1 − β) ∇ E_B[KL(µ_t ‖ π(·|s_t))]`, where `ĝ_near` is eq. 5.4's gradient
//!   with far-policy samples' terms skipped (still divided by the whole batch size), and
//!   after each update `β ← (1 − η) β` if the batch's far fraction exceeds `D`, else
//!   `β ← (1 − η) β + η` (eq. 5.18; the batch is a uniform sample of the database, so its far
//!   fraction estimates `n_far / N`). The value losses are unchanged (eq. 5.16 concerns the
//!   policy gradient only).
//! - BRAC value penalty (eq. 5.19, `brac_alpha`): `D = KL(π(·|s) ‖ µ(·|s))`, subtracted as
//!   `α_brac D(s)` from the V target (`J_V`'s target becomes
//!   `min_i Q_i(s, ã) − α log π(ã|s) − α_brac D(s)`, so `V` estimates eq. 5.19's penalised
//!   return, as the entropy term does for SAC), and added to the policy loss
//!   (`J_π + α_brac E_B[D(s)]`, BRAC's actor objective).

use rand::Rng as _;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::nn::squashed_gaussian::{self, draw, irm_term};
use crate::nn::{Adam, AdamParams, Mlp, Workspace, soft_update};
use crate::rng::Rng;

/// SAC hyperparameters; defaults are Table 5.1 and stable-baselines' SAC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacParams {
    /// Discount γ.
    pub gamma: f32,
    /// Target-network Polyak coefficient τ (Table 5.1: 0.005, every step).
    pub tau: f32,
    /// Adam learning rate for every network and for `log α` (Table 5.1: 3e-4).
    pub learning_rate: f32,
    /// Minibatch size (Table 5.1: 256).
    pub batch_size: usize,
    /// Hidden layer widths of every network (Table 5.1: two of 256).
    pub hidden: Vec<usize>,
    /// Environment steps before the first update (uniformly random actions until then).
    pub learning_starts: u64,
    /// Target entropy; `None` means `−dim(A)`.
    pub target_entropy: Option<f32>,
    /// Initial entropy coefficient α (stable-baselines' `ent_coef = 'auto'` starts at 1).
    pub initial_alpha: f32,
    /// IRM penalty coefficient λ_IRM (Table 5.1: 0.1), used by MTR-IRM only.
    pub lambda_irm: f32,
    /// Weighted importance sampling of the value losses (eq. 5.15; §5.8.1). Default off.
    pub importance_sampling: ImportanceSampling,
    /// ReF-ER (eq. 5.16–5.18; §5.8.2). Default off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refer: Option<RefEr>,
    /// BRAC value-penalty coefficient α_brac (eq. 5.19; §5.8.3); 0 = off.
    pub brac_alpha: f32,
}

/// Which importance-sampling factors weight the value losses (eq. 5.15).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImportanceSampling {
    /// No weighting.
    #[default]
    Off,
    /// `ρ_t ∝ π(a_t|s_t)`, normalised by the batch mean (the thesis' weighted IS).
    Policy,
    /// `ρ_t ∝ π(a_t|s_t) / µ(a_t|s_t)`, normalised by the batch mean (the variant the
    /// thesis reports trying with "similar results").
    Ratio,
}

/// ReF-ER's constants (eq. 5.16–5.18). The thesis gives none; the defaults are those of
/// ReF-ER's paper \[NK19\]: `C = 4` (here held constant, without NK19's annealing of `c_max`),
/// `D = 0.1`, and `η` = NK19's learning rate 1e-4.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefEr {
    /// `c_max > 1`: samples with `1/c_max < ρ < c_max` are near-policy (may be infinite).
    pub c_max: f32,
    /// `D`: the target fraction of far-policy samples.
    pub target_far: f32,
    /// `η_β`: step of β's update (eq. 5.18).
    pub eta: f32,
}

impl Default for RefEr {
    fn default() -> Self {
        Self {
            c_max: 4.0,
            target_far: 0.1,
            eta: 1e-4,
        }
    }
}

/// The behaviour policy's Gaussian parameters of each transition of a batch (`len × act`,
/// row-major; log-stds already clipped), as recorded in the replay database.
#[derive(Debug, Clone, Copy)]
pub struct Behaviour<'a> {
    /// Pre-squash means.
    pub mean: &'a [f32],
    /// Log standard deviations.
    pub log_std: &'a [f32],
}

impl Default for SacParams {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            tau: 0.005,
            learning_rate: 3e-4,
            batch_size: 256,
            hidden: vec![256, 256],
            learning_starts: 100,
            target_entropy: None,
            initial_alpha: 1.0,
            lambda_irm: 0.1,
            importance_sampling: ImportanceSampling::Off,
            refer: None,
            brac_alpha: 0.0,
        }
    }
}

impl SacParams {
    /// Range checks; an error names the field (relative to the parameters' table, e.g.
    /// `refer.c_max`) and what is wrong.
    pub fn check(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((f.to_string(), m));
        let unit = |f: &str, v: f32| match (0.0..=1.0).contains(&v) {
            true => Ok(()),
            false => bad(f, format!("must be in [0, 1], got {v}")),
        };
        let positive = |f: &str, v: f32| match v.is_finite() && v > 0.0 {
            true => Ok(()),
            false => bad(f, format!("must be a finite number > 0, got {v}")),
        };
        let non_negative = |f: &str, v: f32| match v.is_finite() && v >= 0.0 {
            true => Ok(()),
            false => bad(f, format!("must be a finite number ≥ 0, got {v}")),
        };
        if let Some(r) = self.refer {
            if r.c_max.is_nan() || r.c_max <= 1.0 {
                return bad(
                    "refer.c_max",
                    format!("must be > 1 (or inf), got {}", r.c_max),
                );
            }
            unit("refer.target_far", r.target_far)?;
            unit("refer.eta", r.eta)?;
        }
        non_negative("brac_alpha", self.brac_alpha)?;
        unit("gamma", self.gamma)?;
        unit("tau", self.tau)?;
        positive("learning_rate", self.learning_rate)?;
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1, got 0".into());
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(
                "hidden",
                "must list one or more positive layer widths".into(),
            );
        }
        positive("initial_alpha", self.initial_alpha)?;
        non_negative("lambda_irm", self.lambda_irm)
    }
}

/// A minibatch of transitions, row-major (`len × obs_dim` etc.), actions in `[−1, 1]`.
#[derive(Debug, Clone, Copy)]
pub struct BatchRef<'a> {
    /// Observations.
    pub obs: &'a [f32],
    /// Actions taken (squashed, in `[−1, 1]`).
    pub action: &'a [f32],
    /// Rewards.
    pub reward: &'a [f32],
    /// Next observations.
    pub next_obs: &'a [f32],
    /// 1 where `next_obs` is terminal (no bootstrap), else 0.
    pub terminated: &'a [f32],
}

impl BatchRef<'_> {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }
}

/// Diagnostics of one update (CleanRL-style).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SacStats {
    /// Mean of the two Q losses.
    pub q_loss: f32,
    /// Value loss.
    pub v_loss: f32,
    /// Policy loss (without the IRM penalty).
    pub policy_loss: f32,
    /// IRM penalty (0 without IRM).
    pub irm_penalty: f32,
    /// Entropy coefficient α.
    pub alpha: f32,
    /// Mean `−log π` of the fresh actions (an entropy estimate).
    pub entropy: f32,
    /// Mean Q_1 on the batch.
    pub q_mean: f32,
    /// Mean V on the batch.
    pub v_mean: f32,
    /// Largest importance weight of the batch (eq. 5.15; 1 without IS).
    pub is_weight_max: f32,
    /// Fraction of far-policy samples in the batch (ReF-ER; 0 without it).
    pub far_fraction: f32,
    /// ReF-ER's β after the update (1 without ReF-ER).
    pub refer_beta: f32,
    /// Mean `KL(π ‖ µ)` over the batch (BRAC's divergence; 0 without BRAC).
    pub brac_kl: f32,
}

/// What the policy did at one step: the action and its Gaussian's parameters (stored in the
/// replay buffer for importance sampling and behaviour regularisation).
#[derive(Debug, Clone, PartialEq)]
pub struct Act {
    /// Squashed action in `[−1, 1]`.
    pub action: Vec<f32>,
    /// Gaussian mean (pre-squash).
    pub mean: Vec<f32>,
    /// Gaussian log standard deviation (clipped).
    pub log_std: Vec<f32>,
}

/// The networks, optimisers and entropy coefficient of SAC.
#[derive(Debug, Clone)]
pub struct Sac {
    /// Hyperparameters.
    pub params: SacParams,
    obs_dim: usize,
    act_dim: usize,
    q1: Mlp,
    q2: Mlp,
    v: Mlp,
    v_target: Mlp,
    pi: Mlp,
    opt_q1: Adam,
    opt_q2: Adam,
    opt_v: Adam,
    opt_pi: Adam,
    log_alpha: f32,
    opt_alpha: Adam,
    /// ReF-ER's β (eq. 5.18), 1 until adapted.
    refer_beta: f32,
    rng: Rng,
    scratch: Scratch,
}

/// Reused buffers for one update.
#[derive(Debug, Clone, Default)]
struct Scratch {
    ws_pi: Workspace,
    ws_q1: Workspace,
    ws_q2: Workspace,
    ws_q1_pi: Workspace,
    ws_q2_pi: Workspace,
    ws_v: Workspace,
    ws_vt: Workspace,
    ws_act: Workspace,
    sa: Vec<f32>,
    fresh: FreshActions,
    d_pi: Vec<f32>,
    d1: Vec<f32>,
    d2: Vec<f32>,
    d_v: Vec<f32>,
    q_target: Vec<f32>,
    corr: Corrections,
    irm: IrmScratch,
}

/// Fresh reparameterised actions `ã ~ π(·|s)` for one batch.
#[derive(Debug, Clone, Default)]
struct FreshActions {
    /// The unit-normal draws, `n × act`.
    eps: Vec<f32>,
    /// Each dimension's draw, `n × act`.
    draws: Vec<squashed_gaussian::Draw>,
    /// Each sample's `log π(ã|s)`.
    logp: Vec<f32>,
    /// The rows `[s | ã]`, `n × (obs + act)`.
    sa_pi: Vec<f32>,
}

/// Per-sample terms of §5.8's corrections for one update.
#[derive(Debug, Clone, Default)]
struct Corrections {
    /// Per-sample value-loss weight (eq. 5.15).
    w_value: Vec<f32>,
    /// Per-sample weight of eq. 5.4's policy gradient (ReF-ER's β or 0).
    w_policy: Vec<f32>,
    /// Per-sample BRAC divergence `KL(π ‖ µ)`.
    brac_kl: Vec<f32>,
    /// Extra policy-output gradient (ReF-ER's KL and BRAC's penalty), `n × 2 act`, not yet
    /// divided by `n`.
    d_extra: Vec<f32>,
}

impl Sac {
    /// A fresh agent for `obs_dim`-dimensional observations and `act_dim`-dimensional actions.
    pub fn new(obs_dim: usize, act_dim: usize, params: SacParams, mut rng: Rng) -> Self {
        let sizes = |n_in: usize, n_out: usize| {
            let mut s = vec![n_in];
            s.extend(&params.hidden);
            s.push(n_out);
            s
        };
        let q1 = Mlp::new(&sizes(obs_dim + act_dim, 1), 0, &mut rng);
        let q2 = Mlp::new(&sizes(obs_dim + act_dim, 1), 0, &mut rng);
        let v = Mlp::new(&sizes(obs_dim, 1), 0, &mut rng);
        let v_target = v.clone();
        let pi = Mlp::new(&sizes(obs_dim, 2 * act_dim), 0, &mut rng);
        let adam = |n: &Mlp| {
            Adam::new(
                n.params().len(),
                AdamParams {
                    lr: params.learning_rate,
                    ..Default::default()
                },
            )
        };
        Self {
            obs_dim,
            act_dim,
            opt_q1: adam(&q1),
            opt_q2: adam(&q2),
            opt_v: adam(&v),
            opt_pi: adam(&pi),
            log_alpha: params.initial_alpha.ln(),
            opt_alpha: Adam::new(
                1,
                AdamParams {
                    lr: params.learning_rate,
                    ..Default::default()
                },
            ),
            q1,
            q2,
            v,
            v_target,
            pi,
            refer_beta: 1.0,
            rng,
            scratch: Scratch::default(),
            params,
        }
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// The entropy coefficient α.
    pub fn alpha(&self) -> f32 {
        self.log_alpha.exp()
    }

    fn target_entropy(&self) -> f32 {
        self.params.target_entropy.unwrap_or(-(self.act_dim as f32))
    }

    /// Sample an action for one observation (`deterministic`: `tanh(μ)`, for evaluation).
    pub fn act(&mut self, obs: &[f32], deterministic: bool) -> Act {
        let out = self.pi.forward(obs, 1, 0, &mut self.scratch.ws_act);
        let (mean, raw_ls) = out.split_at(self.act_dim);
        let mut act = Act {
            action: Vec::with_capacity(self.act_dim),
            mean: mean.to_vec(),
            log_std: raw_ls
                .iter()
                .map(|&l| squashed_gaussian::clip_log_std(l).0)
                .collect(),
        };
        for j in 0..self.act_dim {
            let e = if deterministic {
                0.0
            } else {
                StandardNormal.sample(&mut self.rng)
            };
            act.action.push(draw(mean[j], raw_ls[j], e).a);
        }
        act
    }

    /// A uniformly random action in `[−1, 1]` (before `learning_starts`), with the Gaussian
    /// parameters of the current policy recorded beside it.
    pub fn random_act(&mut self, obs: &[f32]) -> Act {
        let mut act = self.act(obs, true);
        for a in &mut act.action {
            *a = self.rng.random_range(-1.0..1.0);
        }
        act
    }

    /// One gradient update on `batch`; with `irm`, the MTR-IRM penalty over the given
    /// sub-buffer batches with their weights `|D_i| / |D_cascade|`. Panics if a §5.8
    /// correction is on (it needs [`Sac::update_off_policy`]).
    pub fn update(&mut self, batch: &BatchRef<'_>, irm: &[(f32, BatchRef<'_>)]) -> SacStats {
        self.update_off_policy(batch, None, irm)
    }

    /// Whether any of §5.8's corrections (IS, ReF-ER, BRAC) is on.
    pub fn uses_behaviour(&self) -> bool {
        let p = &self.params;
        p.importance_sampling != ImportanceSampling::Off || p.refer.is_some() || p.brac_alpha > 0.0
    }

    /// [`Sac::update`] with the behaviour policy of each transition, which §5.8's corrections
    /// need (see the module docs).
    pub fn update_off_policy(
        &mut self,
        batch: &BatchRef<'_>,
        behaviour: Option<&Behaviour<'_>>,
        irm: &[(f32, BatchRef<'_>)],
    ) -> SacStats {
        assert!(
            behaviour.is_some() || !self.uses_behaviour(),
            "SAC's §5.8 corrections need the behaviour policy of each transition"
        );
        let n = batch.len();
        let (od, ad) = (self.obs_dim, self.act_dim);
        let alpha = self.alpha();
        let gamma = self.params.gamma;
        let h = self.target_entropy();
        let mut scratch = std::mem::take(&mut self.scratch);
        let s = &mut scratch;

        concat_rows(&mut s.sa, batch.obs, od, batch.action, ad);
        let inv_n = 1.0 / n as f32;
        // Every forward pass uses the pre-update parameters; they run on two threads in two
        // phases of equal work (two network passes on each side in each phase):
        // 1. π(s) and fresh reparameterised actions ã ~ π(·|s), then Q1(s, a)
        //    | Q2(s, a), V_target(s');
        // 2. Q1(s, ã) and its input gradient ∂Q1/∂ã (for eq. 5.4) | Q2(s, ã), V(s).
        {
            let Sac {
                pi,
                q1,
                q2,
                v,
                v_target,
                rng,
                ..
            } = &mut *self;
            let Scratch {
                ws_pi,
                ws_q1,
                ws_q2,
                ws_q1_pi,
                ws_q2_pi,
                ws_v,
                ws_vt,
                sa,
                fresh,
                ..
            } = &mut *s;
            let sa = &*sa;
            rayon::join(
                || {
                    let pi_out = pi.forward(batch.obs, n, 0, ws_pi);
                    fresh.sample(pi_out, batch.obs, od, rng);
                    q1.forward(sa, n, 0, ws_q1);
                },
                || {
                    q2.forward(sa, n, 0, ws_q2);
                    v_target.forward(batch.next_obs, n, 0, ws_vt);
                },
            );
            let sa_pi = &*fresh.sa_pi;
            rayon::join(
                || {
                    q1.forward(sa_pi, n, 0, ws_q1_pi);
                    // eq. 5.4's −∂Q1/∂ã, per sample / n.
                    q1.input_grad(&vec![-inv_n; n], 0, ws_q1_pi);
                },
                || {
                    q2.forward(sa_pi, n, 0, ws_q2_pi);
                    v.forward(batch.obs, n, 0, ws_v);
                },
            );
        }
        let far = self.behaviour_terms(batch, behaviour, s.ws_pi.output(), &mut s.corr);
        let (q1, q2) = (s.ws_q1.output(), s.ws_q2.output());
        let (q1_pi, q2_pi) = (s.ws_q1_pi.output(), s.ws_q2_pi.output());
        let (v, v_next) = (s.ws_v.output(), s.ws_vt.output());

        let mut stats = SacStats {
            alpha,
            is_weight_max: s.corr.w_value.iter().copied().fold(f32::MIN, f32::max),
            far_fraction: far as f32 * inv_n,
            ..Default::default()
        };
        let brac = self.params.brac_alpha;
        // eq. 5.2–5.3
        s.q_target.clear();
        s.d1.clear();
        s.d2.clear();
        s.d_v.clear();
        for b in 0..n {
            let target = batch.reward[b] + gamma * (1.0 - batch.terminated[b]) * v_next[b];
            s.q_target.push(target);
            // eq. 5.15: w = ρ_t (1 without importance sampling).
            let w = s.corr.w_value[b] * inv_n;
            s.d1.push((q1[b] - target) * w);
            s.d2.push((q2[b] - target) * w);
            stats.q_loss += 0.25 * ((q1[b] - target).powi(2) + (q2[b] - target).powi(2)) * w;
            // eq. 5.1, with BRAC's value penalty (eq. 5.19)
            let v_target =
                q1_pi[b].min(q2_pi[b]) - alpha * s.fresh.logp[b] - brac * s.corr.brac_kl[b];
            s.d_v.push((v[b] - v_target) * w);
            stats.v_loss += 0.5 * (v[b] - v_target).powi(2) * w;
            stats.policy_loss +=
                (alpha * s.fresh.logp[b] - q1_pi[b] + brac * s.corr.brac_kl[b]) * inv_n;
            stats.brac_kl += s.corr.brac_kl[b] * inv_n;
            stats.entropy -= s.fresh.logp[b] * inv_n;
            stats.q_mean += q1[b] * inv_n;
            stats.v_mean += v[b] * inv_n;
        }

        // eq. 5.4: ∂J_π/∂(μ, ls) = α ∂logp/∂(μ, ls) − ∂Q1/∂a · ∂a/∂(μ, ls), per sample / n.
        let dq_da = s.ws_q1_pi.input_grad();
        s.d_pi.clear();
        s.d_pi.resize(n * 2 * ad, 0.0);
        for b in 0..n {
            // ReF-ER (eq. 5.16): β for near-policy samples, 0 for far ones (1 without it).
            let wp = s.corr.w_policy[b];
            for j in 0..ad {
                let d = s.fresh.draws[b * ad + j];
                // dq_da already carries −1/n.
                let g = dq_da[b * (od + ad) + od + j];
                let (im, il) = (b * 2 * ad + j, b * 2 * ad + ad + j);
                s.d_pi[im] = wp * (alpha * d.dlogp_dmu * inv_n + g * d.da_dmu);
                s.d_pi[il] = wp * (alpha * d.dlogp_dls * inv_n + g * d.da_dls);
            }
        }
        if !s.corr.d_extra.is_empty() {
            for (d, e) in s.d_pi.iter_mut().zip(&s.corr.d_extra) {
                *d += e * inv_n;
            }
        }
        // eq. 5.18
        if let Some(r) = self.params.refer {
            let goal = if far as f32 * inv_n > r.target_far {
                0.0
            } else {
                1.0
            };
            self.refer_beta += r.eta * (goal - self.refer_beta);
        }
        stats.refer_beta = if self.params.refer.is_some() {
            self.refer_beta
        } else {
            1.0
        };
        // Backward passes, on two threads: [π (+ IRM), Q1] and [Q2, V].
        {
            let Sac {
                q1,
                q2,
                v,
                pi,
                rng,
                params,
                act_dim,
                ..
            } = &mut *self;
            let Scratch {
                ws_q1,
                ws_q2,
                ws_v,
                ws_pi,
                d1,
                d2,
                d_v,
                d_pi,
                irm: irm_scratch,
                ..
            } = &mut *s;
            let (lambda, ad) = (params.lambda_irm, *act_dim);
            rayon::join(
                || {
                    pi.backward_fresh(d_pi, 0, ws_pi);
                    // eq. 5.12: the IRM penalty, one batch per cascade sub-buffer.
                    if !irm.is_empty() {
                        stats.irm_penalty =
                            irm_penalty_grad(pi, rng, ad, lambda, irm, alpha, irm_scratch);
                    }
                    q1.backward_fresh(d1, 0, ws_q1);
                },
                || {
                    q2.backward_fresh(d2, 0, ws_q2);
                    v.backward_fresh(d_v, 0, ws_v);
                },
            );
        }

        // Entropy coefficient: ∂/∂logα of −E[logα (logp + H)] = −E[logp + H].
        let g_alpha = -s.fresh.logp.iter().map(|lp| lp + h).sum::<f32>() * inv_n;

        // Apply every step, on two threads.
        {
            let Sac {
                q1,
                q2,
                v,
                v_target,
                pi,
                opt_q1,
                opt_q2,
                opt_v,
                opt_pi,
                opt_alpha,
                log_alpha,
                params,
                ..
            } = &mut *self;
            rayon::join(
                || {
                    let (p, g) = q1.params_and_grads();
                    opt_q1.step(p, g);
                    let (p, g) = q2.params_and_grads();
                    opt_q2.step(p, g);
                },
                || {
                    let (p, g) = pi.params_and_grads();
                    opt_pi.step(p, g);
                    let (p, g) = v.params_and_grads();
                    opt_v.step(p, g);
                    let mut la = [*log_alpha];
                    opt_alpha.step(&mut la, &[g_alpha]);
                    *log_alpha = la[0];
                    soft_update(v_target.params_mut(), v.params(), params.tau);
                },
            );
        }
        self.scratch = scratch;
        stats
    }

    /// Fill the per-sample weights and extra policy gradients of §5.8's corrections for
    /// `batch` (policy outputs `pi_out`, `n × 2 act`, raw log-stds); returns the number of
    /// far-policy samples (ReF-ER).
    fn behaviour_terms(
        &self,
        batch: &BatchRef<'_>,
        behaviour: Option<&Behaviour<'_>>,
        pi_out: &[f32],
        s: &mut Corrections,
    ) -> usize {
        let (n, ad) = (batch.len(), self.act_dim);
        let p = &self.params;
        s.w_value.clear();
        s.w_value.resize(n, 1.0);
        s.w_policy.clear();
        s.w_policy.resize(n, 1.0);
        s.brac_kl.clear();
        s.brac_kl.resize(n, 0.0);
        s.d_extra.clear();
        let Some(mu) = behaviour else {
            return 0;
        };
        if p.refer.is_some() || p.brac_alpha > 0.0 {
            s.d_extra.resize(n * 2 * ad, 0.0);
        }
        let beta = self.refer_beta;
        let log_c = p.refer.map(|r| r.c_max.ln());
        let mut far = 0;
        // log of the unnormalised IS factor x_t, per sample.
        let mut log_x = Vec::with_capacity(n);
        for b in 0..n {
            let (mut log_pi, mut log_mu, mut corr) = (0.0f32, 0.0f32, 0.0f32);
            for j in 0..ad {
                let k = b * ad + j;
                let (m, (ls, pass)) = (
                    pi_out[b * 2 * ad + j],
                    squashed_gaussian::clip_log_std(pi_out[b * 2 * ad + ad + j]),
                );
                let (bm, bls) = (mu.mean[k], mu.log_std[k]);
                let a = batch.action[k];
                log_pi += squashed_gaussian::pre_squash_log_density(a, m, ls);
                log_mu += squashed_gaussian::pre_squash_log_density(a, bm, bls);
                corr += squashed_gaussian::squash_correction(a);
                let gate = if pass { 1.0 } else { 0.0 };
                let (im, il) = (b * 2 * ad + j, b * 2 * ad + ad + j);
                if p.refer.is_some() {
                    // −(1 − β) ĝ^D: descend (1 − β) KL(µ_t ‖ π) (eq. 5.17), wrt π = q.
                    let kl = squashed_gaussian::gaussian_kl(bm, bls, m, ls);
                    s.d_extra[im] += (1.0 - beta) * kl.d_mu_q;
                    s.d_extra[il] += (1.0 - beta) * gate * kl.d_ls_q;
                }
                if p.brac_alpha > 0.0 {
                    // α_brac KL(π ‖ µ_t) (eq. 5.19), wrt π = p.
                    let kl = squashed_gaussian::gaussian_kl(m, ls, bm, bls);
                    s.brac_kl[b] += kl.kl;
                    s.d_extra[im] += p.brac_alpha * kl.d_mu_p;
                    s.d_extra[il] += p.brac_alpha * gate * kl.d_ls_p;
                }
            }
            let log_rho = log_pi - log_mu;
            if let Some(lc) = log_c {
                // Near-policy iff 1/c_max < ρ < c_max (NaN counts as far).
                if !(log_rho > -lc && log_rho < lc) {
                    far += 1;
                    s.w_policy[b] = 0.0;
                } else {
                    s.w_policy[b] = beta;
                }
            }
            log_x.push(match p.importance_sampling {
                ImportanceSampling::Off => 0.0,
                ImportanceSampling::Policy => log_pi + corr,
                ImportanceSampling::Ratio => log_rho,
            });
        }
        if p.importance_sampling != ImportanceSampling::Off {
            importance_weights(&log_x, &mut s.w_value);
        }
        far
    }

    /// ReF-ER's β (checkpoints).
    pub fn refer_beta(&self) -> f32 {
        self.refer_beta
    }

    /// Set ReF-ER's β (checkpoint restore).
    pub fn set_refer_beta(&mut self, beta: f32) {
        self.refer_beta = beta;
    }

    /// Adds `∂/∂φ [λ Σ_i w_i g_i²]` to the policy's gradients and returns the penalty.
    #[cfg(test)]
    fn irm_penalty_grad(&mut self, irm: &[(f32, BatchRef<'_>)], alpha: f32) -> f32 {
        let (ad, lambda) = (self.act_dim, self.params.lambda_irm);
        let mut sc = IrmScratch::default();
        irm_penalty_grad(&mut self.pi, &mut self.rng, ad, lambda, irm, alpha, &mut sc)
    }

    /// The networks, for checkpoints and inspection: `(name, network)`.
    pub fn networks(&self) -> [(&'static str, &Mlp); 5] {
        [
            ("q1", &self.q1),
            ("q2", &self.q2),
            ("v", &self.v),
            ("v_target", &self.v_target),
            ("pi", &self.pi),
        ]
    }

    /// Mutable networks, in the order of [`Sac::networks`] (checkpoint restore).
    pub fn networks_mut(&mut self) -> [(&'static str, &mut Mlp); 5] {
        [
            ("q1", &mut self.q1),
            ("q2", &mut self.q2),
            ("v", &mut self.v),
            ("v_target", &mut self.v_target),
            ("pi", &mut self.pi),
        ]
    }

    /// The optimisers, for checkpoints: `(name, optimiser)` (`alpha` is `log α`'s).
    pub fn optimisers_mut(&mut self) -> [(&'static str, &mut Adam); 5] {
        [
            ("q1", &mut self.opt_q1),
            ("q2", &mut self.opt_q2),
            ("v", &mut self.opt_v),
            ("pi", &mut self.opt_pi),
            ("alpha", &mut self.opt_alpha),
        ]
    }

    /// `log α` (checkpoints).
    pub fn log_alpha(&self) -> f32 {
        self.log_alpha
    }

    /// Set `log α` (checkpoint restore).
    pub fn set_log_alpha(&mut self, v: f32) {
        self.log_alpha = v;
    }

    /// The agent's random stream (checkpoints).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replace the random stream (checkpoint restore).
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }
}

/// Reused buffers of the IRM penalty.
#[derive(Debug, Clone, Default)]
struct IrmScratch {
    ws: Workspace,
    obs: Vec<f32>,
    d: Vec<f32>,
}

/// Adds `∂/∂φ [λ Σ_i w_i g_i²]` (eq. 5.12) to the policy `pi`'s gradients and returns the
/// penalty; `irm` holds each cascade sub-buffer's weight `|D_i| / |D_cascade|` and batch.
/// The sub-buffer batches go through the policy together (one forward and one backward over
/// their concatenation, each row's output gradient scaled by its own sub-buffer's factor).
fn irm_penalty_grad(
    pi: &mut Mlp,
    rng: &mut Rng,
    ad: usize,
    lambda: f32,
    irm: &[(f32, BatchRef<'_>)],
    alpha: f32,
    sc: &mut IrmScratch,
) -> f32 {
    let rows: usize = irm.iter().map(|(_, b)| b.len()).sum();
    if rows == 0 {
        return 0.0;
    }
    sc.obs.clear();
    for (_, b) in irm {
        sc.obs.extend_from_slice(b.obs);
    }
    let out = pi.forward(&sc.obs, rows, 0, &mut sc.ws);
    sc.d.clear();
    sc.d.resize(rows * 2 * ad, 0.0);
    let mut penalty = 0.0;
    let mut row0 = 0;
    for (weight, b) in irm {
        let n = b.len();
        if n == 0 {
            continue;
        }
        // g_i = α · mean over samples of Σ_j h; `d` first holds ∂h/∂(μ, ls).
        let mut sum_h = 0.0;
        for k in 0..n * ad {
            let (r, j) = ((row0 + k / ad) * 2 * ad, k % ad);
            let t = irm_term(
                out[r + j],
                out[r + ad + j],
                StandardNormal.sample(&mut *rng),
            );
            sum_h += t.h;
            sc.d[r + j] = t.dh_dmu;
            sc.d[r + ad + j] = t.dh_dls;
        }
        let g = alpha * sum_h / n as f32;
        penalty += lambda * weight * g * g;
        // ∂(λ w g²)/∂(μ, ls) = 2 λ w g · α/n · ∂h/∂(μ, ls)
        let c = 2.0 * lambda * weight * g * alpha / n as f32;
        for v in &mut sc.d[row0 * 2 * ad..(row0 + n) * 2 * ad] {
            *v *= c;
        }
        row0 += n;
    }
    pi.backward(&sc.d, 0, &mut sc.ws);
    penalty
}

/// Self-normalised importance weights (eq. 5.15): `ρ_t = x_t / mean_B(x)` from `log x_t`,
/// computed as `exp(log x_t − max)` so that tiny densities do not underflow to 0/0.
pub fn importance_weights(log_x: &[f32], out: &mut Vec<f32>) {
    let top = log_x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    out.clear();
    out.extend(log_x.iter().map(|&l| (l - top).exp()));
    let mean = out.iter().sum::<f32>() / out.len().max(1) as f32;
    for w in out.iter_mut() {
        *w /= mean;
    }
}

/// Map a squashed action in `[−1, 1]` onto `[low, high]`.
pub fn scale_action(a: &[f32], low: &[f64], high: &[f64]) -> Vec<f64> {
    a.iter()
        .zip(low.iter().zip(high))
        .map(|(&a, (&lo, &hi))| lo + (a as f64 + 1.0) * 0.5 * (hi - lo))
        .collect()
}

impl FreshActions {
    /// Draw `ã ~ π(·|s)` for the states `obs` (`n × od`) from the policy outputs `pi_out`
    /// (`n × 2 act`: pre-squash means, then raw log-stds).
    fn sample(&mut self, pi_out: &[f32], obs: &[f32], od: usize, rng: &mut Rng) {
        let ad = pi_out.len() / (obs.len() / od) / 2;
        self.eps.clear();
        self.eps
            .extend((0..pi_out.len() / 2).map(|_| -> f32 { StandardNormal.sample(&mut *rng) }));
        self.draws.clear();
        self.logp.clear();
        self.sa_pi.clear();
        for ((row, s), e) in pi_out
            .chunks_exact(2 * ad)
            .zip(obs.chunks_exact(od))
            .zip(self.eps.chunks_exact(ad))
        {
            let mut lp = 0.0;
            self.sa_pi.extend_from_slice(s);
            for j in 0..ad {
                let d = draw(row[j], row[ad + j], e[j]);
                lp += d.log_prob;
                self.sa_pi.push(d.a);
                self.draws.push(d);
            }
            self.logp.push(lp);
        }
    }
}

/// Row-wise concatenation `[x | y]` into `out`.
fn concat_rows(out: &mut Vec<f32>, x: &[f32], xw: usize, y: &[f32], yw: usize) {
    out.clear();
    for (xr, yr) in x.chunks_exact(xw).zip(y.chunks_exact(yw)) {
        out.extend_from_slice(xr);
        out.extend_from_slice(yr);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn toy_batch(n: usize, od: usize, ad: usize, rng: &mut Rng) -> [Vec<f32>; 5] {
        let mut v = |k: usize, lo: f32, hi: f32| {
            (0..k)
                .map(|_| rng.random_range(lo..hi))
                .collect::<Vec<f32>>()
        };
        [
            v(n * od, -1.0, 1.0),
            v(n * ad, -1.0, 1.0),
            v(n, -1.0, 1.0),
            v(n * od, -1.0, 1.0),
            vec![0.0; n],
        ]
    }

    /// A [`BatchRef`] over `toy_batch`'s fields.
    fn as_batch(data: &[Vec<f32>; 5]) -> BatchRef<'_> {
        BatchRef {
            obs: &data[0],
            action: &data[1],
            reward: &data[2],
            next_obs: &data[3],
            terminated: &data[4],
        }
    }

    /// A [`Behaviour`] over `toy_behaviour`'s fields.
    fn as_behaviour(mu: &[Vec<f32>; 2]) -> Behaviour<'_> {
        Behaviour {
            mean: &mu[0],
            log_std: &mu[1],
        }
    }

    /// The policy gradient pushed into π matches finite differences of J_π with Q fixed.
    #[test]
    fn policy_gradient_matches_finite_differences() {
        check_policy_gradient(SacParams::default(), None);
    }

    /// The same with BRAC's penalty `α_brac KL(π ‖ µ)` in the policy loss (eq. 5.19).
    #[test]
    fn brac_policy_gradient_matches_finite_differences() {
        let params = SacParams {
            brac_alpha: 0.7,
            ..Default::default()
        };
        check_policy_gradient(params, None);
    }

    /// The same with ReF-ER at β = 0.6 and a tight `c_max` (some samples far-policy):
    /// `β · (1/n) Σ_near ℓ_b + (1 − β) (1/n) Σ_b KL(µ_b ‖ π_b)` (eq. 5.16–5.17).
    #[test]
    fn refer_policy_gradient_matches_finite_differences() {
        let params = SacParams {
            refer: Some(RefEr {
                c_max: 1.5,
                ..Default::default()
            }),
            ..Default::default()
        };
        check_policy_gradient(params, Some(0.6));
    }

    /// Random behaviour Gaussians for `n × ad` actions.
    fn toy_behaviour(n: usize, ad: usize, rng: &mut Rng) -> [Vec<f32>; 2] {
        [
            (0..n * ad).map(|_| rng.random_range(-1.0..1.0)).collect(),
            (0..n * ad).map(|_| rng.random_range(-1.0..0.0)).collect(),
        ]
    }

    fn check_policy_gradient(mut params: SacParams, beta: Option<f32>) {
        let (od, ad, n) = (3, 2, 6);
        params.hidden = vec![8];
        params.batch_size = n;
        let mut rng = crate::rng::stream(0, "sac-test");
        let data = toy_batch(n, od, ad, &mut rng);
        let behaviour = toy_behaviour(n, ad, &mut rng);
        let [bm, bls] = &behaviour;
        let mut agent = Sac::new(od, ad, params.clone(), crate::rng::stream(1, "sac"));
        if let Some(b) = beta {
            agent.set_refer_beta(b);
        }
        let beta = agent.refer_beta();
        // J_π on fixed noise, as a function of the policy parameters.
        let eps: Vec<f32> = {
            let mut r = agent.rng.clone();
            (0..n * ad).map(|_| StandardNormal.sample(&mut r)).collect()
        };
        let alpha = agent.alpha();
        // ReF-ER's near-policy set, from the parameters before the update (held fixed).
        let near: Vec<bool> = {
            let mut ws = Workspace::default();
            let out = agent.pi.forward(&data[0], n, 0, &mut ws).to_vec();
            (0..n)
                .map(|b| {
                    let Some(r) = params.refer else { return true };
                    let mut lr = 0.0;
                    for j in 0..ad {
                        let (m, ls) = (out[b * 2 * ad + j], out[b * 2 * ad + ad + j]);
                        let a = data[1][b * ad + j];
                        lr += squashed_gaussian::pre_squash_log_density(a, m, ls)
                            - squashed_gaussian::pre_squash_log_density(
                                a,
                                bm[b * ad + j],
                                bls[b * ad + j],
                            );
                    }
                    lr.abs() < r.c_max.ln()
                })
                .collect()
        };
        if params.refer.is_some() {
            assert!(
                near.iter().any(|&x| x) && near.iter().any(|&x| !x),
                "{near:?}"
            );
        }
        let j_pi = |pi: &Mlp, q1: &Mlp| -> f64 {
            let mut ws = Workspace::default();
            let out = pi.forward(&data[0], n, 0, &mut ws).to_vec();
            let mut total = 0.0f64;
            for b in 0..n {
                let mut sa = data[0][b * od..(b + 1) * od].to_vec();
                let (mut lp, mut kl_pi_mu, mut kl_mu_pi) = (0.0, 0.0, 0.0);
                for j in 0..ad {
                    let (m, ls) = (out[b * 2 * ad + j], out[b * 2 * ad + ad + j]);
                    let d = draw(m, ls, eps[b * ad + j]);
                    lp += d.log_prob;
                    sa.push(d.a);
                    let (mm, ml) = (bm[b * ad + j], bls[b * ad + j]);
                    kl_pi_mu += squashed_gaussian::gaussian_kl(m, ls, mm, ml).kl as f64;
                    kl_mu_pi += squashed_gaussian::gaussian_kl(mm, ml, m, ls).kl as f64;
                }
                let mut wq = Workspace::default();
                let q = q1.forward(&sa, 1, 0, &mut wq)[0];
                let sac = (alpha * lp - q) as f64 + params.brac_alpha as f64 * kl_pi_mu;
                total += match params.refer {
                    None => sac,
                    Some(_) => {
                        let w = if near[b] { beta as f64 } else { 0.0 };
                        w * sac + (1.0 - beta as f64) * kl_mu_pi
                    }
                };
            }
            total / n as f64
        };
        let pi0 = agent.pi.clone();
        let q10 = agent.q1.clone();
        let b = as_batch(&data);
        let mu = as_behaviour(&behaviour);
        agent.update_off_policy(&b, Some(&mu), &[]);
        // `update` consumed the same noise (the rng was cloned above) and left π's gradient.
        let grads = agent.pi.grads().to_vec();
        let h = 1e-3f32;
        let mut worst = 0.0f64;
        for i in (0..pi0.params().len()).step_by(3) {
            let mut p = pi0.clone();
            p.params_mut()[i] += h;
            let up = j_pi(&p, &q10);
            p.params_mut()[i] -= 2.0 * h;
            let down = j_pi(&p, &q10);
            let num = (up - down) / (2.0 * h as f64);
            let err =
                (grads[i] as f64 - num).abs() / num.abs().max(grads[i].abs() as f64).max(1e-2);
            worst = worst.max(err);
        }
        assert!(worst < 3e-2, "worst relative error {worst}");
    }

    /// eq. 5.15: π/µ weights are exactly 1 on on-policy data; π weights are proportional to
    /// π(a|s) with mean 1.
    #[test]
    fn importance_weights_are_one_on_policy_and_self_normalised() {
        let (od, ad, n) = (3, 2, 8);
        let params = SacParams {
            hidden: vec![8],
            importance_sampling: ImportanceSampling::Ratio,
            ..Default::default()
        };
        let mut rng = crate::rng::stream(5, "is-test");
        let data = toy_batch(n, od, ad, &mut rng);
        let mut agent = Sac::new(od, ad, params, crate::rng::stream(6, "sac"));
        let mut ws = Workspace::default();
        let out = agent.pi.forward(&data[0], n, 0, &mut ws).to_vec();
        // On-policy: the behaviour is the current policy.
        let (mut bm, mut bls) = (Vec::new(), Vec::new());
        for b in 0..n {
            bm.extend_from_slice(&out[b * 2 * ad..b * 2 * ad + ad]);
            bls.extend(
                out[b * 2 * ad + ad..(b + 1) * 2 * ad]
                    .iter()
                    .map(|&l| squashed_gaussian::clip_log_std(l).0),
            );
        }
        let b = as_batch(&data);
        let mu = Behaviour {
            mean: &bm,
            log_std: &bls,
        };
        let mut c = Corrections::default();
        agent.behaviour_terms(&b, Some(&mu), &out, &mut c);
        assert!(c.w_value.iter().all(|&w| w == 1.0), "{:?}", c.w_value);
        agent.params.importance_sampling = ImportanceSampling::Policy;
        agent.behaviour_terms(&b, Some(&mu), &out, &mut c);
        let mean = c.w_value.iter().sum::<f32>() / n as f32;
        assert!((mean - 1.0).abs() < 1e-5);
        // Proportional to π(a|s): compare ratios of two samples with the densities.
        let dens = |k: usize| -> f64 {
            (0..ad)
                .map(|j| {
                    let a = data[1][k * ad + j];
                    (squashed_gaussian::pre_squash_log_density(a, bm[k * ad + j], bls[k * ad + j])
                        + squashed_gaussian::squash_correction(a)) as f64
                })
                .sum::<f64>()
                .exp()
        };
        let want = dens(0) / dens(1);
        let got = (c.w_value[0] / c.w_value[1]) as f64;
        assert!((got / want - 1.0).abs() < 1e-3, "{got} vs {want}");
        let mut w = Vec::new();
        importance_weights(&[-1000.0, -1001.0], &mut w);
        assert!(w.iter().all(|x| x.is_finite()) && (w[0] / w[1] - 1f32.exp()).abs() < 1e-4);
    }

    /// ReF-ER with `c_max = ∞` (every sample near-policy, β stays 1) is plain SAC, bit for
    /// bit; BRAC with α_brac = 0 and IS off likewise.
    #[test]
    fn refer_with_infinite_c_max_is_plain_sac() {
        let (od, ad, n) = (3, 2, 8);
        let base = SacParams {
            hidden: vec![8],
            ..Default::default()
        };
        let refer = SacParams {
            refer: Some(RefEr {
                c_max: f32::INFINITY,
                ..Default::default()
            }),
            ..base.clone()
        };
        let mut rng = crate::rng::stream(7, "refer-test");
        let mut plain = Sac::new(od, ad, base, crate::rng::stream(8, "sac"));
        let mut other = Sac::new(od, ad, refer, crate::rng::stream(8, "sac"));
        for _ in 0..5 {
            let data = toy_batch(n, od, ad, &mut rng);
            let behaviour = toy_behaviour(n, ad, &mut rng);
            let b = as_batch(&data);
            let mu = as_behaviour(&behaviour);
            let s1 = plain.update_off_policy(&b, Some(&mu), &[]);
            let s2 = other.update_off_policy(&b, Some(&mu), &[]);
            assert_eq!(s2.far_fraction, 0.0);
            assert_eq!(s2.refer_beta, 1.0);
            assert_eq!(s1.q_loss, s2.q_loss);
        }
        for ((_, a), (_, b)) in plain.networks().iter().zip(other.networks().iter()) {
            assert_eq!(a.params(), b.params());
        }
    }

    /// eq. 5.18: β decays while the far fraction exceeds D and recovers otherwise.
    #[test]
    fn refer_beta_follows_the_far_fraction() {
        let (od, ad, n) = (3, 2, 8);
        let params = |c_max: f32| SacParams {
            hidden: vec![8],
            refer: Some(RefEr {
                c_max,
                target_far: 0.1,
                eta: 0.1,
            }),
            ..Default::default()
        };
        let mut rng = crate::rng::stream(9, "beta-test");
        let data = toy_batch(n, od, ad, &mut rng);
        let behaviour = toy_behaviour(n, ad, &mut rng);
        let b = as_batch(&data);
        let mu = as_behaviour(&behaviour);
        // c_max barely above 1: (almost) every sample is far.
        let mut tight = Sac::new(od, ad, params(1.000_01), crate::rng::stream(1, "s"));
        let s = tight.update_off_policy(&b, Some(&mu), &[]);
        assert!(s.far_fraction > 0.1);
        assert!((s.refer_beta - 0.9).abs() < 1e-6, "{}", s.refer_beta);
        let mut loose = Sac::new(od, ad, params(f32::INFINITY), crate::rng::stream(1, "s"));
        loose.set_refer_beta(0.5);
        let s = loose.update_off_policy(&b, Some(&mu), &[]);
        assert!((s.refer_beta - 0.55).abs() < 1e-6, "{}", s.refer_beta);
    }

    #[test]
    fn irm_penalty_gradient_matches_finite_differences() {
        // Two sub-buffer batches of different sizes and weights (they go through the policy
        // as one concatenated batch).
        let (od, ad) = (2, 2);
        let params = SacParams {
            hidden: vec![6],
            lambda_irm: 0.7,
            ..Default::default()
        };
        let mut rng = crate::rng::stream(2, "irm-test");
        let subs = [
            (0.5f32, toy_batch(5, od, ad, &mut rng)),
            (0.25, toy_batch(3, od, ad, &mut rng)),
        ];
        let irm: Vec<(f32, BatchRef<'_>)> = subs.iter().map(|(w, d)| (*w, as_batch(d))).collect();
        let mut agent = Sac::new(od, ad, params, crate::rng::stream(3, "sac"));
        let alpha = agent.alpha();
        let noise_rng = agent.rng.clone();
        // λ Σ_i w_i g_i², evaluated batch by batch with the same noise stream.
        let penalty = |pi: &Mlp| -> f64 {
            let mut r = noise_rng.clone();
            let mut total = 0.0f64;
            for (w, data) in &subs {
                let n = data[2].len();
                let mut ws = Workspace::default();
                let out = pi.forward(&data[0], n, 0, &mut ws).to_vec();
                let mut g = 0.0f64;
                for k in 0..n * ad {
                    let (row, j) = (k / ad, k % ad);
                    let e = StandardNormal.sample(&mut r);
                    g += irm_term(out[row * 2 * ad + j], out[row * 2 * ad + ad + j], e).h as f64;
                }
                let g = alpha as f64 * g / n as f64;
                total += 0.7 * *w as f64 * g * g;
            }
            total
        };
        let pi0 = agent.pi.clone();
        agent.pi.zero_grad();
        let p = agent.irm_penalty_grad(&irm, alpha);
        assert!((p as f64 - penalty(&pi0)).abs() < 1e-4 * penalty(&pi0).max(1.0));
        let grads = agent.pi.grads().to_vec();
        let h = 1e-3f32;
        let mut worst = 0.0f64;
        for (i, &gi) in grads.iter().enumerate() {
            let mut q = pi0.clone();
            q.params_mut()[i] += h;
            let up = penalty(&q);
            q.params_mut()[i] -= 2.0 * h;
            let down = penalty(&q);
            let num = (up - down) / (2.0 * h as f64);
            let err = (gi as f64 - num).abs() / num.abs().max(gi.abs() as f64).max(1e-3);
            worst = worst.max(err);
        }
        assert!(worst < 5e-2, "worst relative error {worst}");
    }

    #[test]
    fn actions_are_bounded_and_scaled() {
        let mut agent = Sac::new(3, 1, SacParams::default(), crate::rng::stream(4, "s"));
        for _ in 0..50 {
            let a = agent.act(&[0.1, -0.4, 2.0], false);
            assert!(a.action[0].abs() <= 1.0);
        }
        assert_eq!(
            scale_action(&[-1.0, 0.0, 1.0], &[-2.0; 3], &[2.0; 3]),
            [-2.0, 0.0, 2.0]
        );
    }
}
