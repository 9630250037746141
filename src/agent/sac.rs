//! Soft actor-critic as used in chapter 5 (§5.2.1): twin Q networks with the clipped double-Q
//! minimum, a state-value network `V` with a Polyak-averaged target copy, a tanh-squashed
//! diagonal-Gaussian policy, and automatic entropy tuning toward a target entropy — the
//! stable-baselines SAC [HRE+18] the thesis adapted. Optionally the MTR-IRM policy penalty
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
        }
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
    sa_pi: Vec<f32>,
    eps: Vec<f32>,
    draws: Vec<squashed_gaussian::Draw>,
    d_pi: Vec<f32>,
    d1: Vec<f32>,
    d2: Vec<f32>,
    d_v: Vec<f32>,
    q_target: Vec<f32>,
    logp: Vec<f32>,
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
    /// sub-buffer batches with their weights `|D_i| / |D_cascade|`.
    pub fn update(&mut self, batch: &BatchRef<'_>, irm: &[(f32, BatchRef<'_>)]) -> SacStats {
        let n = batch.len();
        let (od, ad) = (self.obs_dim, self.act_dim);
        let alpha = self.alpha();
        let gamma = self.params.gamma;
        let h = self.target_entropy();
        let mut scratch = std::mem::take(&mut self.scratch);
        let s = &mut scratch;

        // Fresh reparameterised actions ã ~ π(·|s).
        let pi_out = self.pi.forward(batch.obs, n, 0, &mut s.ws_pi);
        s.eps.clear();
        for _ in 0..n * ad {
            s.eps.push(StandardNormal.sample(&mut self.rng));
        }
        s.draws.clear();
        s.logp.clear();
        s.sa_pi.clear();
        for b in 0..n {
            let row = &pi_out[b * 2 * ad..(b + 1) * 2 * ad];
            let mut lp = 0.0;
            s.sa_pi.extend_from_slice(&batch.obs[b * od..(b + 1) * od]);
            for j in 0..ad {
                let d = draw(row[j], row[ad + j], s.eps[b * ad + j]);
                lp += d.log_prob;
                s.sa_pi.push(d.a);
                s.draws.push(d);
            }
            s.logp.push(lp);
        }
        concat_rows(&mut s.sa, batch.obs, od, batch.action, ad);

        // Forward passes with the pre-update parameters, on two threads.
        {
            let (q1n, q2n, vn, vtn) = (&self.q1, &self.q2, &self.v, &self.v_target);
            let Scratch {
                ws_q1,
                ws_q2,
                ws_q1_pi,
                ws_q2_pi,
                ws_v,
                ws_vt,
                sa,
                sa_pi,
                ..
            } = &mut *s;
            let (sa, sa_pi) = (&*sa, &*sa_pi);
            rayon::join(
                || {
                    q1n.forward(sa, n, 0, ws_q1);
                    q1n.forward(sa_pi, n, 0, ws_q1_pi);
                    vn.forward(batch.obs, n, 0, ws_v);
                },
                || {
                    q2n.forward(sa, n, 0, ws_q2);
                    q2n.forward(sa_pi, n, 0, ws_q2_pi);
                    vtn.forward(batch.next_obs, n, 0, ws_vt);
                },
            );
        }
        let (q1, q2) = (s.ws_q1.output(), s.ws_q2.output());
        let (q1_pi, q2_pi) = (s.ws_q1_pi.output(), s.ws_q2_pi.output());
        let (v, v_next) = (s.ws_v.output(), s.ws_vt.output());

        let inv_n = 1.0 / n as f32;
        let mut stats = SacStats {
            alpha,
            ..Default::default()
        };
        // eq. 5.2–5.3
        s.q_target.clear();
        s.d1.clear();
        s.d2.clear();
        s.d_v.clear();
        for b in 0..n {
            let target = batch.reward[b] + gamma * (1.0 - batch.terminated[b]) * v_next[b];
            s.q_target.push(target);
            s.d1.push((q1[b] - target) * inv_n);
            s.d2.push((q2[b] - target) * inv_n);
            stats.q_loss += 0.25 * ((q1[b] - target).powi(2) + (q2[b] - target).powi(2)) * inv_n;
            // eq. 5.1
            let v_target = q1_pi[b].min(q2_pi[b]) - alpha * s.logp[b];
            s.d_v.push((v[b] - v_target) * inv_n);
            stats.v_loss += 0.5 * (v[b] - v_target).powi(2) * inv_n;
            stats.policy_loss += (alpha * s.logp[b] - q1_pi[b]) * inv_n;
            stats.entropy -= s.logp[b] * inv_n;
            stats.q_mean += q1[b] * inv_n;
            stats.v_mean += v[b] * inv_n;
        }

        // eq. 5.4: ∂J_π/∂(μ, ls) = α ∂logp/∂(μ, ls) − ∂Q1/∂a · ∂a/∂(μ, ls), per sample / n.
        let d_q1_pi = vec![-inv_n; n];
        self.q1.input_grad(&d_q1_pi, 0, &mut s.ws_q1_pi);
        let dq_da = s.ws_q1_pi.input_grad();
        s.d_pi.clear();
        s.d_pi.resize(n * 2 * ad, 0.0);
        for b in 0..n {
            for j in 0..ad {
                let d = s.draws[b * ad + j];
                // dq_da already carries −1/n.
                let g = dq_da[b * (od + ad) + od + j];
                s.d_pi[b * 2 * ad + j] = alpha * d.dlogp_dmu * inv_n + g * d.da_dmu;
                s.d_pi[b * 2 * ad + ad + j] = alpha * d.dlogp_dls * inv_n + g * d.da_dls;
            }
        }
        // Backward passes, on two threads: [Q1, Q2] and [π (+ IRM), V].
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
                ..
            } = &mut *s;
            let (lambda, ad) = (params.lambda_irm, *act_dim);
            rayon::join(
                || {
                    q1.zero_grad();
                    q1.backward(d1, 0, ws_q1);
                    q2.zero_grad();
                    q2.backward(d2, 0, ws_q2);
                },
                || {
                    pi.zero_grad();
                    pi.backward(d_pi, 0, ws_pi);
                    // eq. 5.12: the IRM penalty, one batch per cascade sub-buffer.
                    if !irm.is_empty() {
                        stats.irm_penalty = irm_penalty_grad(pi, rng, ad, lambda, irm, alpha);
                    }
                    v.zero_grad();
                    v.backward(d_v, 0, ws_v);
                },
            );
        }

        // Entropy coefficient: ∂/∂logα of −E[logα (logp + H)] = −E[logp + H].
        let g_alpha = -s.logp.iter().map(|lp| lp + h).sum::<f32>() * inv_n;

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

    /// Adds `∂/∂φ [λ Σ_i w_i g_i²]` to the policy's gradients and returns the penalty.
    #[cfg(test)]
    fn irm_penalty_grad(&mut self, irm: &[(f32, BatchRef<'_>)], alpha: f32) -> f32 {
        let (ad, lambda) = (self.act_dim, self.params.lambda_irm);
        irm_penalty_grad(&mut self.pi, &mut self.rng, ad, lambda, irm, alpha)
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

/// Adds `∂/∂φ [λ Σ_i w_i g_i²]` (eq. 5.12) to the policy `pi`'s gradients and returns the
/// penalty; `irm` holds each cascade sub-buffer's weight `|D_i| / |D_cascade|` and batch.
fn irm_penalty_grad(
    pi: &mut Mlp,
    rng: &mut Rng,
    ad: usize,
    lambda: f32,
    irm: &[(f32, BatchRef<'_>)],
    alpha: f32,
) -> f32 {
    let mut penalty = 0.0;
    let mut ws = Workspace::default();
    for (weight, b) in irm {
        let n = b.len();
        if n == 0 {
            continue;
        }
        let out = pi.forward(b.obs, n, 0, &mut ws).to_vec();
        let eps: Vec<f32> = (0..n * ad)
            .map(|_| StandardNormal.sample(&mut *rng))
            .collect();
        let terms: Vec<_> = (0..n * ad)
            .map(|k| {
                let (row, j) = (k / ad, k % ad);
                irm_term(out[row * 2 * ad + j], out[row * 2 * ad + ad + j], eps[k])
            })
            .collect();
        // g_i = α · mean over samples of Σ_j h
        let g = alpha * terms.iter().map(|t| t.h).sum::<f32>() / n as f32;
        penalty += lambda * weight * g * g;
        // ∂(λ w g²)/∂(μ, ls) = 2 λ w g · α/n · ∂h/∂(μ, ls)
        let c = 2.0 * lambda * weight * g * alpha / n as f32;
        let mut d = vec![0.0f32; n * 2 * ad];
        for (k, t) in terms.iter().enumerate() {
            let (row, j) = (k / ad, k % ad);
            d[row * 2 * ad + j] = c * t.dh_dmu;
            d[row * 2 * ad + ad + j] = c * t.dh_dls;
        }
        pi.backward(&d, 0, &mut ws);
    }
    penalty
}

/// Map a squashed action in `[−1, 1]` onto `[low, high]`.
pub fn scale_action(a: &[f32], low: &[f64], high: &[f64]) -> Vec<f64> {
    a.iter()
        .zip(low.iter().zip(high))
        .map(|(&a, (&lo, &hi))| lo + (a as f64 + 1.0) * 0.5 * (hi - lo))
        .collect()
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

    /// The policy gradient pushed into π matches finite differences of J_π with Q fixed.
    #[test]
    fn policy_gradient_matches_finite_differences() {
        let (od, ad, n) = (3, 2, 4);
        let params = SacParams {
            hidden: vec![8],
            batch_size: n,
            ..Default::default()
        };
        let mut rng = crate::rng::stream(0, "sac-test");
        let data = toy_batch(n, od, ad, &mut rng);
        let mut agent = Sac::new(od, ad, params, crate::rng::stream(1, "sac"));
        // J_π on fixed noise, as a function of the policy parameters.
        let eps: Vec<f32> = {
            let mut r = agent.rng.clone();
            (0..n * ad).map(|_| StandardNormal.sample(&mut r)).collect()
        };
        let alpha = agent.alpha();
        let j_pi = |pi: &Mlp, q1: &Mlp| -> f64 {
            let mut ws = Workspace::default();
            let out = pi.forward(&data[0], n, 0, &mut ws).to_vec();
            let mut total = 0.0f64;
            for b in 0..n {
                let mut sa = data[0][b * od..(b + 1) * od].to_vec();
                let mut lp = 0.0;
                for j in 0..ad {
                    let d = draw(
                        out[b * 2 * ad + j],
                        out[b * 2 * ad + ad + j],
                        eps[b * ad + j],
                    );
                    lp += d.log_prob;
                    sa.push(d.a);
                }
                let mut wq = Workspace::default();
                let q = q1.forward(&sa, 1, 0, &mut wq)[0];
                total += (alpha * lp - q) as f64;
            }
            total / n as f64
        };
        let pi0 = agent.pi.clone();
        let q10 = agent.q1.clone();
        let b = BatchRef {
            obs: &data[0],
            action: &data[1],
            reward: &data[2],
            next_obs: &data[3],
            terminated: &data[4],
        };
        agent.update(&b, &[]);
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

    #[test]
    fn irm_penalty_gradient_matches_finite_differences() {
        let (od, ad, n) = (2, 2, 5);
        let params = SacParams {
            hidden: vec![6],
            lambda_irm: 0.7,
            ..Default::default()
        };
        let mut rng = crate::rng::stream(2, "irm-test");
        let data = toy_batch(n, od, ad, &mut rng);
        let b = BatchRef {
            obs: &data[0],
            action: &data[1],
            reward: &data[2],
            next_obs: &data[3],
            terminated: &data[4],
        };
        let mut agent = Sac::new(od, ad, params, crate::rng::stream(3, "sac"));
        let alpha = agent.alpha();
        let noise_rng = agent.rng.clone();
        let penalty = |pi: &Mlp| -> f64 {
            let mut r = noise_rng.clone();
            let mut ws = Workspace::default();
            let out = pi.forward(&data[0], n, 0, &mut ws).to_vec();
            let eps: Vec<f32> = (0..n * ad).map(|_| StandardNormal.sample(&mut r)).collect();
            let mut g = 0.0f64;
            for (k, &e) in eps.iter().enumerate() {
                let (row, j) = (k / ad, k % ad);
                g += irm_term(out[row * 2 * ad + j], out[row * 2 * ad + ad + j], e).h as f64;
            }
            let g = alpha as f64 * g / n as f64;
            0.7 * 0.5 * g * g
        };
        let pi0 = agent.pi.clone();
        agent.pi.zero_grad();
        let p = agent.irm_penalty_grad(&[(0.5, b)], alpha);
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
