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
