//! The policy-consolidation cascade (§4.3.2, eq. 4.6–4.9): N policies π1..πN, the visible π1
//! and N − 1 hidden ones, each pulled towards where it was at the start of the iteration
//! (`β_k · D(π_k‖π_k^old)`, eq. 4.8) and towards its neighbours' old versions (eq. 4.9). Like
//! [`crate::memory::synapse`] this module knows nothing of RL: it gives the cascade's
//! coefficients and, per state, each policy's KL terms with their gradients with respect to
//! the policy's own distribution parameters. An agent (PPO, `crate::agent::ppo`) adds the
//! policy-gradient term for π1 and pushes the gradients back through the networks.
//!
//! Names, as in the thesis:
//! - `beta` (β): the coefficient of π1's own KL term; `β_k = β · ω^(k−1)` (eq. 4.8) — deeper
//!   policies are held more strongly to their past, so they move on longer timescales (the
//!   `C_k` of the synaptic chain, eq. 4.3).
//! - `omega` (ω): the ratio of timescales of neighbouring policies; the pull of π_k towards
//!   the shallower `π_(k−1)^old` is weighted ω, towards the deeper `π_(k+1)^old` 1 (eq. 4.9).
//! - `omega12` (ω_(1,2)): how strongly π1 is pulled towards `π2^old`.
//! - The deepest policy has no deeper neighbour: `π_(N+1)^old := π_N`, whose KL to itself is
//!   zero, so its term is absent.
//!
//! The distributions are diagonal Gaussians with a mean and a log-standard-deviation per
//! action dimension, and every KL is in closed form per state.

use serde::{Deserialize, Serialize};

/// Direction of a KL term between a policy being trained (`new`) and a fixed one (`old`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KlDirection {
    /// `D_KL(π ‖ π_old)`: the thesis' choice for its main results (§4.3.2, §4.8.1), and the
    /// author's code's `cross_kls = ['new', 'new']`.
    NewOld,
    /// `D_KL(π_old ‖ π)`: the PPO paper's direction (eq. 4.1).
    OldNew,
}

/// A diagonal Gaussian for one state: per-dimension mean, log-standard-deviation and its
/// variances.
#[derive(Debug, Clone, Copy)]
pub struct Gaussian<'a> {
    /// Means.
    pub mean: &'a [f32],
    /// Log-standard-deviations.
    pub log_std: &'a [f32],
    /// `σ²` and `σ⁻²` of `log_std`: the policies' log-σ do not depend on the state, so a
    /// minibatch computes them once per policy, not once per state and term.
    pub var: &'a Variances,
}

/// `σ² = exp(2 log σ)` and `σ⁻² = 1 / σ²` per dimension, in f64 (a [`Gaussian::var`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Variances {
    /// `σ²`.
    pub var: Vec<f64>,
    /// `σ⁻²`.
    pub inv: Vec<f64>,
}

impl Variances {
    /// The variances of `log_std`.
    pub fn of(log_std: &[f32]) -> Self {
        let var: Vec<f64> = log_std
            .iter()
            .map(|&l| (2.0 * f64::from(l)).exp())
            .collect();
        let inv = var.iter().map(|v| 1.0 / v).collect();
        Self { var, inv }
    }
}

/// `D_KL(p ‖ q) = Σ_i log σq − log σp + (σp² + (μp − μq)²) / (2 σq²) − ½`.
pub fn kl(p: Gaussian<'_>, q: Gaussian<'_>) -> f64 {
    let mut d = 0.0f64;
    for i in 0..p.mean.len() {
        let (lp, lq) = (f64::from(p.log_std[i]), f64::from(q.log_std[i]));
        let dm = f64::from(p.mean[i]) - f64::from(q.mean[i]);
        let (vp, ivq) = (p.var.var[i], q.var.inv[i]);
        d += lq - lp + 0.5 * (vp + dm * dm) * ivq - 0.5;
    }
    d
}

/// Add `c · ∂D/∂(mean, log_std)` of the trained distribution `new` to `g_mean`, `g_log_std`,
/// where `D` is the KL between `new` and the fixed `old` in direction `dir`; returns `D`.
///
/// - `D(new‖old)`: `∂/∂μ = (μ − μ_old) / σ_old²`, `∂/∂log σ = σ² / σ_old² − 1`;
/// - `D(old‖new)`: `∂/∂μ = (μ − μ_old) / σ²`, `∂/∂log σ = 1 − (σ_old² + (μ − μ_old)²) / σ²`.
pub fn kl_grad(
    new: Gaussian<'_>,
    old: Gaussian<'_>,
    dir: KlDirection,
    c: f64,
    g_mean: &mut [f32],
    g_log_std: &mut [f32],
) -> f64 {
    let mut d = 0.0f64;
    for i in 0..new.mean.len() {
        let (l, lo) = (f64::from(new.log_std[i]), f64::from(old.log_std[i]));
        let dm = f64::from(new.mean[i]) - f64::from(old.mean[i]);
        // Products with σ⁻² in place of quotients: a division costs ≈ 10× a multiplication.
        let (dd, gm, gl) = match dir {
            KlDirection::NewOld => {
                let (v, ivo) = (new.var.var[i], old.var.inv[i]);
                (
                    lo - l + 0.5 * (v + dm * dm) * ivo - 0.5,
                    dm * ivo,
                    v * ivo - 1.0,
                )
            }
            KlDirection::OldNew => {
                let (vo, iv) = (old.var.var[i], new.var.inv[i]);
                let q = (vo + dm * dm) * iv;
                (l - lo + 0.5 * q - 0.5, dm * iv, 1.0 - q)
            }
        };
        d += dd;
        g_mean[i] += (c * gm) as f32;
        g_log_std[i] += (c * gl) as f32;
    }
    d
}

/// One policy's per-dimension constants (log σ, σ², σ⁻², in f64) repeated for every state of
/// a minibatch (`m × A`, row-major), so that a minibatch's KL terms are flat loops over `m · A`
/// elements (vectorised) rather than `m` loops over `A` (six, for HalfCheetah).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tiled {
    /// `log σ`.
    pub log_std: Vec<f64>,
    /// `σ²`, as [`Variances::of`].
    pub var: Vec<f64>,
    /// `σ⁻²`, as [`Variances::of`].
    pub inv: Vec<f64>,
}

impl Tiled {
    /// `log_std`'s constants for `m ≥ 1` states, reusing the allocations (the values of
    /// [`Variances::of`], computed by the same expressions).
    pub fn fill(&mut self, log_std: &[f32], m: usize) {
        let a = log_std.len();
        for v in [&mut self.log_std, &mut self.var, &mut self.inv] {
            v.resize(a * m, 0.0);
        }
        for (q, &l) in log_std.iter().enumerate() {
            let var = (2.0 * f64::from(l)).exp();
            self.log_std[q] = f64::from(l);
            self.var[q] = var;
            self.inv[q] = 1.0 / var;
        }
        for v in [&mut self.log_std, &mut self.var, &mut self.inv] {
            let (first, rest) = v.split_at_mut(a);
            for row in rest.chunks_exact_mut(a) {
                row.copy_from_slice(first);
            }
        }
    }
}

/// A diagonal Gaussian policy on every state of a minibatch: its means (`m × A`, row-major)
/// and its [`Tiled`] constants.
#[derive(Debug, Clone, Copy)]
pub struct BatchGaussian<'a> {
    /// Means, `m × A`.
    pub mean: &'a [f32],
    /// log σ, σ² and σ⁻², `m × A`.
    pub tiled: &'a Tiled,
}

/// [`kl_grad`] on every element of a minibatch at once: adds `c · ∂D/∂μ` to `g_mean[e]`,
/// writes `c · ∂D/∂log σ` (as f32) to `g_log_std[e]` and, where `dd` is given, the element's
/// share of `D` (whose sum over a state's `A` elements, in order, is [`kl_grad`]'s value).
/// Every element's arithmetic is [`kl_grad`]'s, so the results are the same to the bit.
pub fn kl_grad_batch(
    new: BatchGaussian<'_>,
    old: BatchGaussian<'_>,
    dir: KlDirection,
    c: f64,
    g_mean: &mut [f32],
    g_log_std: &mut [f32],
    dd: Option<&mut [f64]>,
) {
    let (n, o) = (new.tiled, old.tiled);
    let len = new.mean.len();
    let (nm, om) = (&new.mean[..len], &old.mean[..len]);
    let (g_mean, g_log_std) = (&mut g_mean[..len], &mut g_log_std[..len]);
    match dir {
        KlDirection::NewOld => {
            let (v, ivo) = (&n.var[..len], &o.inv[..len]);
            for e in 0..len {
                let dm = f64::from(nm[e]) - f64::from(om[e]);
                g_mean[e] += (c * (dm * ivo[e])) as f32;
                g_log_std[e] = (c * (v[e] * ivo[e] - 1.0)) as f32;
            }
            if let Some(dd) = dd {
                let (l, lo) = (&n.log_std[..len], &o.log_std[..len]);
                for (e, d) in dd[..len].iter_mut().enumerate() {
                    let dm = f64::from(nm[e]) - f64::from(om[e]);
                    *d = lo[e] - l[e] + 0.5 * (v[e] + dm * dm) * ivo[e] - 0.5;
                }
            }
        }
        KlDirection::OldNew => {
            let (vo, iv) = (&o.var[..len], &n.inv[..len]);
            for e in 0..len {
                let dm = f64::from(nm[e]) - f64::from(om[e]);
                let q = (vo[e] + dm * dm) * iv[e];
                g_mean[e] += (c * (dm * iv[e])) as f32;
                g_log_std[e] = (c * (1.0 - q)) as f32;
            }
            if let Some(dd) = dd {
                let (l, lo) = (&n.log_std[..len], &o.log_std[..len]);
                for (e, d) in dd[..len].iter_mut().enumerate() {
                    let dm = f64::from(nm[e]) - f64::from(om[e]);
                    let q = (vo[e] + dm * dm) * iv[e];
                    *d = l[e] - lo[e] + 0.5 * q - 0.5;
                }
            }
        }
    }
}

/// Work buffers of [`CascadeParams::batch_terms`], reused across calls.
#[derive(Debug, Clone, Default)]
pub struct TermScratch {
    /// Per term, each element's `∂/∂log σ` share (`m × A`).
    g_log_std: [Vec<f32>; 3],
    /// Per term, each element's share of the KL (`m × A`).
    dd: [Vec<f64>; 3],
}

/// The cascade's hyperparameters (Table 4.1). Flattened into an agent's parameters (PPO's),
/// so unknown fields are refused there, not here.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CascadeParams {
    /// β of eq. 4.8; also fixed-KL PPO's β and adaptive-KL's initial one. Default 1 (the
    /// adaptive-KL start of PPO's paper, and this crate's default since its first version, so
    /// that a clip agent's logged β and checkpoints of agents that leave β unset stay as
    /// they were); Table 4.1's PC β of 0.5 is set by every PC config.
    pub beta: f64,
    /// Direction of each policy's own term `D(π_k, π_k^old)` (eq. 4.8; thesis: new‖old);
    /// `kl_direction` in a config.
    #[serde(rename = "kl_direction")]
    pub own_direction: KlDirection,
    /// N: policies in the cascade, the visible one included (Table 4.1: 7 hidden → 8).
    pub n_policies: usize,
    /// ω of eq. 4.8–4.9 (Table 4.1: 4).
    pub omega: f64,
    /// ω_(1,2) of eq. 4.9 (Table 4.1: 1).
    pub omega12: f64,
    /// Direction of the terms between neighbours (eq. 4.9; thesis and author's code:
    /// new‖old, i.e. `D(π_k ‖ π_(k±1)^old)`).
    pub cross_direction: KlDirection,
}

impl Default for CascadeParams {
    fn default() -> Self {
        Self {
            beta: 1.0,
            own_direction: KlDirection::NewOld,
            n_policies: 8,
            omega: 4.0,
            omega12: 1.0,
            cross_direction: KlDirection::NewOld,
        }
    }
}

impl CascadeParams {
    /// `β_k = β · ω^(k−1)` for the 0-based index `k0 = k − 1` (eq. 4.8).
    pub fn beta_k(&self, k0: usize) -> f64 {
        self.beta * self.omega.powi(k0 as i32)
    }

    /// The factor `ω^(1−k)` by which policy `k0 = k − 1`'s learning rate is scaled (Table 4.1).
    pub fn lr_scale(&self, k0: usize) -> f64 {
        self.omega.powi(-(k0 as i32))
    }

    /// The KL terms of policy `k0` (0-based) at one state, with their gradients (scaled by
    /// `weight`, e.g. `1 / batch`) added to `g_mean`, `g_log_std`; returns the terms' value
    /// (unweighted). `olds[j]` is `π_(j+1)^old` at this state; `beta_own` is `β_k` (the
    /// adaptive-KL agent passes its current β instead of [`Self::beta_k`]).
    ///
    /// - own term (eq. 4.8): `β_k · D(π_k, π_k^old)`;
    /// - k = 1 (eq. 4.9): `ω_(1,2) · D(π1 ‖ π2^old)`;
    /// - k ≥ 2 (eq. 4.9): `ω · D(π_k ‖ π_(k−1)^old) + D(π_k ‖ π_(k+1)^old)`, the last absent
    ///   for k = N.
    #[allow(clippy::too_many_arguments)]
    pub fn policy_terms(
        &self,
        k0: usize,
        beta_own: f64,
        new: Gaussian<'_>,
        olds: &[Gaussian<'_>],
        weight: f64,
        g_mean: &mut [f32],
        g_log_std: &mut [f32],
    ) -> f64 {
        let n = self.n_policies;
        debug_assert_eq!(olds.len(), n);
        let mut total = beta_own
            * kl_grad(
                new,
                olds[k0],
                self.own_direction,
                weight * beta_own,
                g_mean,
                g_log_std,
            );
        let mut cross = |j: usize, c: f64| {
            c * kl_grad(
                new,
                olds[j],
                self.cross_direction,
                weight * c,
                g_mean,
                g_log_std,
            )
        };
        if k0 == 0 {
            if n > 1 && self.omega12 != 0.0 {
                total += cross(1, self.omega12);
            }
        } else {
            total += cross(k0 - 1, self.omega);
            if k0 + 1 < n {
                total += cross(k0 + 1, 1.0);
            }
        }
        total
    }

    /// The terms of policy `k0` (0-based) and their gradients, in order, for which
    /// [`Self::policy_terms`] is called once per state: the same arithmetic, so the same
    /// bits, on a whole minibatch of `m` states (vectorised over its `m × A` elements).
    ///
    /// `new` is π_k on the minibatch; `olds[j]` is `π_(j+1)^old` on it. Adds each term's
    /// `weight`-scaled `∂/∂μ` to `g_mean` (`m × A`) and its `∂/∂log σ` to `g_log_std` (`A`):
    /// state by state, after that state's element of `first_log_std` (`m × A`) where given
    /// (the policy-gradient term of π1, which [`Self::policy_terms`]' caller adds first), so
    /// that every sum is taken in the per-state loop's order. With `value`, returns the sums
    /// over states of the terms' value (as [`Self::policy_terms`] returns) and of the own
    /// term's KL `D(π_k, π_k^old)`; otherwise (0, 0).
    #[allow(clippy::too_many_arguments)]
    pub fn batch_terms(
        &self,
        k0: usize,
        beta_own: f64,
        new: BatchGaussian<'_>,
        olds: &[BatchGaussian<'_>],
        weight: f64,
        g_mean: &mut [f32],
        g_log_std: &mut [f32],
        first_log_std: Option<&[f32]>,
        value: bool,
        scratch: &mut TermScratch,
    ) -> (f64, f64) {
        let n = self.n_policies;
        debug_assert_eq!(olds.len(), n);
        // (old policy, direction, coefficient), in policy_terms' order.
        let mut terms = [(k0, self.own_direction, beta_own); 3];
        let mut len = 1;
        let mut cross = |j: usize, c: f64| {
            terms[len] = (j, self.cross_direction, c);
            len += 1;
        };
        if k0 == 0 {
            if n > 1 && self.omega12 != 0.0 {
                cross(1, self.omega12);
            }
        } else {
            cross(k0 - 1, self.omega);
            if k0 + 1 < n {
                cross(k0 + 1, 1.0);
            }
        }
        let terms = &terms[..len];
        let elems = new.mean.len();
        for (t, &(j, dir, c)) in terms.iter().enumerate() {
            let gl = &mut scratch.g_log_std[t];
            gl.resize(elems, 0.0);
            let dd = &mut scratch.dd[t];
            dd.resize(elems, 0.0);
            let dd = if value { Some(&mut dd[..]) } else { None };
            kl_grad_batch(new, olds[j], dir, weight * c, g_mean, gl, dd);
        }
        let a = g_log_std.len();
        let (mut total, mut own) = (0.0, 0.0);
        for s in 0..elems / a {
            let row = s * a..(s + 1) * a;
            for (q, g) in g_log_std.iter_mut().enumerate() {
                if let Some(first) = first_log_std {
                    *g += first[row.start + q];
                }
                for t in 0..terms.len() {
                    *g += scratch.g_log_std[t][row.start + q];
                }
            }
            if value {
                let d = |t: usize| scratch.dd[t][row.clone()].iter().fold(0.0, |d, &x| d + x);
                let d_own = d(0);
                let mut v = beta_own * d_own;
                for (t, &(_, _, c)) in terms.iter().enumerate().skip(1) {
                    v += c * d(t);
                }
                total += v;
                own += d_own;
            }
        }
        (total, own)
    }

    /// Check the parameters; `Err` names the field and the expected form.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if self.n_policies == 0 || self.n_policies > 64 {
            return Err((
                "n_policies",
                format!("must be 1..=64, got {}", self.n_policies),
            ));
        }
        for (name, v) in [
            ("beta", self.beta),
            ("omega", self.omega),
            ("omega12", self.omega12),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((name, format!("must be a finite number ≥ 0, got {v}")));
            }
        }
        if self.omega <= 0.0 {
            return Err(("omega", format!("must be > 0, got {}", self.omega)));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Gaussian over test data; its variances are leaked (a few bytes per test).
    fn g<'a>(m: &'a [f32], l: &'a [f32]) -> Gaussian<'a> {
        Gaussian {
            mean: m,
            log_std: l,
            var: Box::leak(Box::new(Variances::of(l))),
        }
    }

    #[test]
    fn kl_is_zero_on_equal_and_positive_otherwise() {
        let (m, l) = ([0.3f32, -1.0], [0.1f32, -0.5]);
        assert!(kl(g(&m, &l), g(&m, &l)).abs() < 1e-12);
        let (m2, l2) = ([0.0f32, -0.7], [0.3f32, -0.2]);
        assert!(kl(g(&m, &l), g(&m2, &l2)) > 0.0);
        // Equal variances: KL = Σ dm² / (2σ²).
        let k = kl(g(&[1.0], &[0.0]), g(&[0.0], &[0.0]));
        assert!((k - 0.5).abs() < 1e-12);
    }

    /// Finite differences of both directions with respect to the new distribution.
    #[test]
    fn kl_gradients_match_finite_differences() {
        let old_m = [0.2f32, -0.4, 0.9];
        let old_l = [-0.3f32, 0.2, 0.0];
        let new_m = [0.5f32, -0.1, 0.4];
        let new_l = [0.1f32, -0.2, 0.3];
        for dir in [KlDirection::NewOld, KlDirection::OldNew] {
            let f = |m: &[f32], l: &[f32]| match dir {
                KlDirection::NewOld => kl(g(m, l), g(&old_m, &old_l)),
                KlDirection::OldNew => kl(g(&old_m, &old_l), g(m, l)),
            };
            let (mut gm, mut gl) = ([0.0f32; 3], [0.0f32; 3]);
            let d = kl_grad(
                g(&new_m, &new_l),
                g(&old_m, &old_l),
                dir,
                1.0,
                &mut gm,
                &mut gl,
            );
            assert!((d - f(&new_m, &new_l)).abs() < 1e-9);
            let h = 1e-3f32;
            for i in 0..3 {
                let (mut mp, mut mm) = (new_m, new_m);
                mp[i] += h;
                mm[i] -= h;
                let fd = (f(&mp, &new_l) - f(&mm, &new_l)) / (2.0 * f64::from(h));
                assert!(
                    (fd - f64::from(gm[i])).abs() < 1e-3,
                    "{dir:?} mean {i}: {fd} vs {}",
                    gm[i]
                );
                let (mut lp, mut lm) = (new_l, new_l);
                lp[i] += h;
                lm[i] -= h;
                let fd = (f(&new_m, &lp) - f(&new_m, &lm)) / (2.0 * f64::from(h));
                assert!(
                    (fd - f64::from(gl[i])).abs() < 1e-3,
                    "{dir:?} log_std {i}: {fd} vs {}",
                    gl[i]
                );
            }
        }
    }

    /// Each policy's terms of eq. 4.8–4.9, summed by hand, and their finite-difference
    /// gradient — including the deepest policy, whose deeper term is absent.
    #[test]
    fn cascade_terms_follow_eq_4_8_and_4_9() {
        let p = CascadeParams {
            n_policies: 3,
            beta: 0.5,
            omega: 4.0,
            omega12: 1.5,
            ..CascadeParams::default()
        };
        let means = [[0.1f32, 0.2], [0.4, -0.3], [-0.2, 0.5]];
        let logs = [[0.0f32, -0.1], [0.2, 0.1], [-0.3, 0.0]];
        let olds: Vec<Gaussian> = (0..3).map(|j| g(&means[j], &logs[j])).collect();
        let new_m = [0.3f32, -0.1];
        let new_l = [0.05f32, 0.15];
        let nk = |m: &[f32], l: &[f32], j: usize| kl(g(m, l), olds[j]);
        for k0 in 0..3 {
            let by_hand = |m: &[f32], l: &[f32]| {
                let own = p.beta_k(k0) * nk(m, l, k0);
                own + match k0 {
                    0 => 1.5 * nk(m, l, 1),
                    1 => 4.0 * nk(m, l, 0) + nk(m, l, 2),
                    _ => 4.0 * nk(m, l, 1),
                }
            };
            let (mut gm, mut gl) = ([0.0f32; 2], [0.0f32; 2]);
            let v = p.policy_terms(
                k0,
                p.beta_k(k0),
                g(&new_m, &new_l),
                &olds,
                1.0,
                &mut gm,
                &mut gl,
            );
            assert!((v - by_hand(&new_m, &new_l)).abs() < 1e-9, "k0 {k0}");
            let h = 1e-3f32;
            for i in 0..2 {
                let (mut mp, mut mm) = (new_m, new_m);
                mp[i] += h;
                mm[i] -= h;
                let fd = (by_hand(&mp, &new_l) - by_hand(&mm, &new_l)) / (2.0 * f64::from(h));
                assert!((fd - f64::from(gm[i])).abs() < 2e-3, "k0 {k0} mean {i}");
                let (mut lp, mut lm) = (new_l, new_l);
                lp[i] += h;
                lm[i] -= h;
                let fd = (by_hand(&new_m, &lp) - by_hand(&new_m, &lm)) / (2.0 * f64::from(h));
                assert!((fd - f64::from(gl[i])).abs() < 2e-3, "k0 {k0} log_std {i}");
            }
        }
        assert_eq!(p.beta_k(2), 0.5 * 16.0);
        assert_eq!(p.lr_scale(2), 1.0 / 16.0);
    }

    /// The tiles hold [`Variances::of`]'s values for every state.
    #[test]
    fn tiles_repeat_the_variances() {
        let l = [0.3f32, -1.2, 0.0];
        let mut t = Tiled::default();
        t.fill(&[9.0, 9.0], 5);
        t.fill(&l, 4);
        let v = Variances::of(&l);
        assert_eq!(t.var.len(), 12);
        for s in 0..4 {
            assert_eq!(t.var[s * 3..s * 3 + 3], v.var[..]);
            assert_eq!(t.inv[s * 3..s * 3 + 3], v.inv[..]);
            assert_eq!(
                t.log_std[s * 3..s * 3 + 3],
                [0.3f64 as f32 as f64, -1.2f32 as f64, 0.0]
            );
        }
    }

    /// The minibatch form gives every bit of the per-state loop it replaces: gradients, log-σ
    /// gradient after a per-state first term, the terms' value and the own KL, for every policy
    /// of a cascade, both directions, and with ω12 = 0.
    #[test]
    fn batch_terms_equal_the_per_state_loop_bit_for_bit() {
        let (a, m, n) = (3usize, 7usize, 4usize);
        let mut x = 0.37f32;
        let mut rnd = |len: usize, s: f32| -> Vec<f32> {
            (0..len)
                .map(|_| {
                    x = (x * 7.31 + 0.113).fract();
                    s * (x - 0.5)
                })
                .collect()
        };
        let old_means: Vec<Vec<f32>> = (0..n).map(|_| rnd(m * a, 2.0)).collect();
        let old_ls: Vec<Vec<f32>> = (0..n).map(|_| rnd(a, 1.0)).collect();
        let new_mean = rnd(m * a, 2.0);
        let new_ls = rnd(a, 1.0);
        let first = rnd(m * a, 0.1);
        let g0 = rnd(m * a, 0.1);
        let old_var: Vec<Variances> = old_ls.iter().map(|l| Variances::of(l)).collect();
        let new_var = Variances::of(&new_ls);
        let old_tiles: Vec<Tiled> = old_ls
            .iter()
            .map(|l| {
                let mut t = Tiled::default();
                t.fill(l, m);
                t
            })
            .collect();
        let mut new_tiles = Tiled::default();
        new_tiles.fill(&new_ls, m);
        let batch_olds: Vec<BatchGaussian> = (0..n)
            .map(|k| BatchGaussian {
                mean: &old_means[k],
                tiled: &old_tiles[k],
            })
            .collect();
        let mut scratch = TermScratch::default();
        for (own, cross, omega12) in [
            (KlDirection::NewOld, KlDirection::NewOld, 1.5),
            (KlDirection::OldNew, KlDirection::NewOld, 0.0),
            (KlDirection::NewOld, KlDirection::OldNew, 1.0),
        ] {
            let p = CascadeParams {
                n_policies: n,
                beta: 0.7,
                own_direction: own,
                cross_direction: cross,
                omega12,
                ..CascadeParams::default()
            };
            for k0 in 0..n {
                let weight = 1.0 / m as f64;
                // The per-state loop, as the agent ran it.
                let (mut gm, mut gl) = (g0.clone(), vec![0.0f32; a]);
                let (mut total, mut own_kl) = (0.0, 0.0);
                for s in 0..m {
                    for q in 0..a {
                        gl[q] += first[s * a + q];
                    }
                    let row = s * a..(s + 1) * a;
                    let olds: Vec<Gaussian> = (0..n)
                        .map(|k| Gaussian {
                            mean: &old_means[k][row.clone()],
                            log_std: &old_ls[k],
                            var: &old_var[k],
                        })
                        .collect();
                    let new = Gaussian {
                        mean: &new_mean[row.clone()],
                        log_std: &new_ls,
                        var: &new_var,
                    };
                    let beta = p.beta_k(k0);
                    total += p.policy_terms(k0, beta, new, &olds, weight, &mut gm[row], &mut gl);
                    own_kl += match own {
                        KlDirection::NewOld => kl(new, olds[k0]),
                        KlDirection::OldNew => kl(olds[k0], new),
                    };
                }
                let (mut bm, mut bl) = (g0.clone(), vec![0.0f32; a]);
                let new = BatchGaussian {
                    mean: &new_mean,
                    tiled: &new_tiles,
                };
                let sums = p.batch_terms(
                    k0,
                    p.beta_k(k0),
                    new,
                    &batch_olds,
                    weight,
                    &mut bm,
                    &mut bl,
                    Some(&first),
                    true,
                    &mut scratch,
                );
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&bm), bits(&gm), "{own:?} {cross:?} k0 {k0}: means");
                assert_eq!(bits(&bl), bits(&gl), "{own:?} {cross:?} k0 {k0}: log σ");
                assert_eq!(sums.0.to_bits(), total.to_bits(), "k0 {k0}: value");
                assert_eq!(sums.1.to_bits(), own_kl.to_bits(), "k0 {k0}: own KL");
                // Without the value, the same gradients.
                let (mut cm, mut cl) = (g0.clone(), vec![0.0f32; a]);
                let none = p.batch_terms(
                    k0,
                    p.beta_k(k0),
                    new,
                    &batch_olds,
                    weight,
                    &mut cm,
                    &mut cl,
                    Some(&first),
                    false,
                    &mut scratch,
                );
                assert_eq!(
                    (bits(&cm), bits(&cl), none),
                    (bits(&gm), bits(&gl), (0.0, 0.0))
                );
            }
        }
    }

    #[test]
    fn omega12_zero_cuts_the_visible_policy_off() {
        let p = CascadeParams {
            n_policies: 2,
            omega12: 0.0,
            ..CascadeParams::default()
        };
        let olds = [g(&[0.0], &[0.0]), g(&[5.0], &[1.0])];
        let (mut gm, mut gl) = ([0.0f32], [0.0f32]);
        // π1 equals its own old version, so with ω12 = 0 nothing pulls it.
        let v = p.policy_terms(0, p.beta_k(0), olds[0], &olds, 1.0, &mut gm, &mut gl);
        assert_eq!((v, gm[0], gl[0]), (0.0, 0.0, 0.0));
    }
}
