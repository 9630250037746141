//! The tanh-squashed diagonal Gaussian policy head of SAC (§5.2.1), with closed-form
//! gradients of its reparameterised log-probability.
//!
//! The policy network outputs a mean `μ` and a log standard deviation `ls` per action
//! dimension (`ls` clipped to `[LOG_STD_MIN, LOG_STD_MAX]`, as in the stable-baselines SAC the
//! thesis adapted). An action is drawn by reparameterisation, `u = μ + σ ε` with
//! `ε ~ N(0, 1)` and `σ = exp(ls)`, then squashed, `a = tanh(u)`. Its log-probability, with the
//! change-of-variables correction (stable-baselines' `EPS = 1e-6`):
//!
//! `log π(a|s) = Σ_j [ −ε_j²/2 − ls_j − ½ log 2π − log(1 − a_j² + EPS) ]`.
//!
//! All derivatives below hold `ε` fixed (the reparameterisation trick).

/// Lower clip of the log standard deviation.
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clip of the log standard deviation.
pub const LOG_STD_MAX: f32 = 2.0;
/// Offset inside the squash correction's logarithm.
pub const EPS: f32 = 1e-6;

const HALF_LOG_2PI: f32 = 0.918_938_5;

/// One action dimension of one sample: its squashed value and the derivatives SAC needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Draw {
    /// Pre-squash action `u = μ + σ ε`.
    pub u: f32,
    /// Squashed action `a = tanh(u)`.
    pub a: f32,
    /// This dimension's term of `log π(a|s)`.
    pub log_prob: f32,
    /// `∂ log π / ∂μ`.
    pub dlogp_dmu: f32,
    /// `∂ log π / ∂ls` (0 where `ls` is clipped).
    pub dlogp_dls: f32,
    /// `∂a/∂μ = 1 − a²`.
    pub da_dmu: f32,
    /// `∂a/∂ls` (0 where `ls` is clipped).
    pub da_dls: f32,
}

/// `1 − tanh²(u)` computed as `1 / cosh²(u)`, which keeps its relative precision where
/// `tanh(u)` is close to ±1 (stable-baselines computes `1 − a²`, which loses it there).
#[inline]
fn sech2(u: f32) -> f32 {
    let c = u.cosh();
    1.0 / (c * c)
}

/// Clip a raw log-std output; returns the value and whether the gradient passes.
#[inline]
pub fn clip_log_std(raw: f32) -> (f32, bool) {
    if raw < LOG_STD_MIN {
        (LOG_STD_MIN, false)
    } else if raw > LOG_STD_MAX {
        (LOG_STD_MAX, false)
    } else {
        (raw, true)
    }
}

/// Draw one dimension from `μ`, raw log-std `raw_ls` and noise `eps`.
#[inline]
pub fn draw(mu: f32, raw_ls: f32, eps: f32) -> Draw {
    let (ls, pass) = clip_log_std(raw_ls);
    let sigma = ls.exp();
    let u = mu + sigma * eps;
    let a = u.tanh();
    let s = sech2(u);
    let log_prob = -0.5 * eps * eps - ls - HALF_LOG_2PI - (s + EPS).ln();
    // d/du [−log(1 − tanh²u + EPS)] = 2 a s / (s + EPS)
    let f = 2.0 * a * s / (s + EPS);
    let gate = if pass { 1.0 } else { 0.0 };
    Draw {
        u,
        a,
        log_prob,
        dlogp_dmu: f,
        dlogp_dls: gate * (-1.0 + f * sigma * eps),
        da_dmu: s,
        da_dls: gate * s * sigma * eps,
    }
}

/// The IRM term of one dimension (eq. 5.13 with the dummy `w` scaling the pre-squash action):
/// `h = ∂/∂w log π(w·u | s) at w = 1`, and its derivatives with respect to `μ` and `ls`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IrmTerm {
    /// `h`.
    pub h: f32,
    /// `∂h/∂μ`.
    pub dh_dmu: f32,
    /// `∂h/∂ls` (0 where `ls` is clipped).
    pub dh_dls: f32,
}

/// [`IrmTerm`] for one dimension.
///
/// `log N(w u; μ, σ)` contributes `−(u − μ) u / σ² = −ε u / σ`; the squash correction
/// `−log(1 − tanh²(w u) + EPS)` contributes `f(u) · u` with `f(u) = 2 a s / (s + EPS)`,
/// `s = 1 − a²`. With `u = μ + σ ε`:
/// `∂(−ε u/σ)/∂μ = −ε/σ`, `∂(−ε u/σ)/∂ls = ε μ / σ`, and
/// `∂(f u)/∂u = f'(u) u + f(u)` with `f'(u) = 2 [s²/(s + EPS) − 2 a² s EPS/(s + EPS)²]`,
/// `∂u/∂μ = 1`, `∂u/∂ls = σ ε`.
#[inline]
pub fn irm_term(mu: f32, raw_ls: f32, eps: f32) -> IrmTerm {
    let (ls, pass) = clip_log_std(raw_ls);
    let sigma = ls.exp();
    let u = mu + sigma * eps;
    let a = u.tanh();
    let s = sech2(u);
    let f = 2.0 * a * s / (s + EPS);
    let df = 2.0 * (s * s / (s + EPS) - 2.0 * a * a * s * EPS / ((s + EPS) * (s + EPS)));
    let db_du = df * u + f;
    let gate = if pass { 1.0 } else { 0.0 };
    IrmTerm {
        h: -eps * u / sigma + f * u,
        dh_dmu: -eps / sigma + db_du,
        dh_dls: gate * (eps * mu / sigma + db_du * sigma * eps),
    }
}

/// `log N(atanh(a); μ, σ)` for one dimension: the pre-squash Gaussian log-density of a stored
/// squashed action `a` (clamped to `±(1 − 1e-6)` so `atanh` stays finite), with `ls` the
/// clipped log-std. The squash correction `−log(1 − a² + EPS)` is the same for every policy
/// evaluated at the same `a`, so it cancels in importance ratios `π/µ` (eq. 5.16) and is
/// added separately where the density itself is needed (eq. 5.15).
#[inline]
pub fn pre_squash_log_density(a: f32, mu: f32, ls: f32) -> f32 {
    let u = a.clamp(-1.0 + 1e-6, 1.0 - 1e-6).atanh();
    let z = (u - mu) * (-ls).exp();
    -0.5 * z * z - ls - HALF_LOG_2PI
}

/// The squash correction of one dimension of a stored action: `−log(1 − a² + EPS)`.
#[inline]
pub fn squash_correction(a: f32) -> f32 {
    -(1.0 - a * a + EPS).ln()
}

/// `KL(p ‖ q)` between two one-dimensional Gaussians `p = N(μ_p, e^{2 ls_p})`,
/// `q = N(μ_q, e^{2 ls_q})`, and its derivatives. The tanh squash is the same bijection for
/// both, so this is also the KL between the squashed policies (ReF-ER's eq. 5.17 and BRAC's
/// divergence in eq. 5.19, summed over action dimensions):
///
/// `KL = ls_q − ls_p + (σ_p² + (μ_p − μ_q)²) / (2 σ_q²) − ½`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussianKl {
    /// The divergence.
    pub kl: f32,
    /// `∂KL/∂μ_p = (μ_p − μ_q) / σ_q²`.
    pub d_mu_p: f32,
    /// `∂KL/∂ls_p = σ_p² / σ_q² − 1`.
    pub d_ls_p: f32,
    /// `∂KL/∂μ_q = (μ_q − μ_p) / σ_q²`.
    pub d_mu_q: f32,
    /// `∂KL/∂ls_q = 1 − (σ_p² + (μ_p − μ_q)²) / σ_q²`.
    pub d_ls_q: f32,
}

/// [`GaussianKl`] of `p = (mu_p, ls_p)` and `q = (mu_q, ls_q)` (log-stds already clipped).
#[inline]
pub fn gaussian_kl(mu_p: f32, ls_p: f32, mu_q: f32, ls_q: f32) -> GaussianKl {
    let inv_var_q = (-2.0 * ls_q).exp();
    let var_p = (2.0 * ls_p).exp();
    let diff = mu_p - mu_q;
    let num = var_p + diff * diff;
    GaussianKl {
        kl: ls_q - ls_p + 0.5 * num * inv_var_q - 0.5,
        d_mu_p: diff * inv_var_q,
        d_ls_p: var_p * inv_var_q - 1.0,
        d_mu_q: -diff * inv_var_q,
        d_ls_q: 1.0 - num * inv_var_q,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn num(f: impl Fn(f64) -> f64, x: f64) -> f64 {
        let h = 1e-4;
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    /// The same quantities in f64, written directly from their definitions.
    fn log_prob64(mu: f64, ls: f64, eps: f64) -> f64 {
        let u = mu + ls.exp() * eps;
        let a = u.tanh();
        let z = (u - mu) / ls.exp();
        -0.5 * z * z
            - ls
            - 0.5 * (2.0 * std::f64::consts::PI).ln()
            - (1.0 - a * a + EPS as f64).ln()
    }

    fn log_prob_w64(mu: f64, ls: f64, eps: f64, w: f64) -> f64 {
        let u = (mu + ls.exp() * eps) * w;
        let a = u.tanh();
        let z = (u - mu) / ls.exp();
        -0.5 * z * z
            - ls
            - 0.5 * (2.0 * std::f64::consts::PI).ln()
            - (1.0 - a * a + EPS as f64).ln()
    }

    fn irm_h64(mu: f64, ls: f64, eps: f64) -> f64 {
        num(|w| log_prob_w64(mu, ls, eps, w), 1.0)
    }

    #[test]
    fn derivatives_match_finite_differences() {
        for &(mu, ls, eps) in &[
            (0.3f32, -0.5f32, 0.7f32),
            (-1.2, 0.4, -1.5),
            (2.0, -1.0, 0.2),
            (0.0, 0.0, 0.0),
        ] {
            let d = draw(mu, ls, eps);
            let (m, l, e) = (mu as f64, ls as f64, eps as f64);
            assert!(
                (d.log_prob as f64 - log_prob64(m, l, e)).abs()
                    < 1e-4 * log_prob64(m, l, e).abs().max(1.0)
            );
            let close = |a: f32, b: f64| (a as f64 - b).abs() < 2e-3 * b.abs().max(1.0);
            assert!(close(d.dlogp_dmu, num(|x| log_prob64(x, l, e), m)));
            assert!(close(d.dlogp_dls, num(|x| log_prob64(m, x, e), l)));
            assert!(close(d.da_dmu, num(|x| (x + l.exp() * e).tanh(), m)));
            assert!(close(d.da_dls, num(|x| (m + x.exp() * e).tanh(), l)));
            let t = irm_term(mu, ls, eps);
            assert!(
                close(t.h, irm_h64(m, l, e)),
                "h {} vs {}",
                t.h,
                irm_h64(m, l, e)
            );
            assert!(close(t.dh_dmu, num(|x| irm_h64(x, l, e), m)));
            assert!(close(t.dh_dls, num(|x| irm_h64(m, x, e), l)));
        }
    }

    #[test]
    fn gaussian_kl_matches_its_definition_and_finite_differences() {
        let kl64 = |mp: f64, lp: f64, mq: f64, lq: f64| {
            // E_p[log p − log q] by the definition of both log-densities.
            let (vp, vq) = ((2.0 * lp).exp(), (2.0 * lq).exp());
            lq - lp + (vp + (mp - mq).powi(2)) / (2.0 * vq) - 0.5
        };
        for &(mp, lp, mq, lq) in &[
            (0.3f32, -0.5f32, -0.2f32, 0.1f32),
            (-1.2, 0.4, 0.5, -1.0),
            (0.0, 0.0, 0.0, 0.0),
        ] {
            let k = gaussian_kl(mp, lp, mq, lq);
            let (a, b, c, d) = (mp as f64, lp as f64, mq as f64, lq as f64);
            let close = |x: f32, y: f64| (x as f64 - y).abs() < 2e-3 * y.abs().max(1.0);
            assert!(close(k.kl, kl64(a, b, c, d)));
            assert!(close(k.d_mu_p, num(|x| kl64(x, b, c, d), a)));
            assert!(close(k.d_ls_p, num(|x| kl64(a, x, c, d), b)));
            assert!(close(k.d_mu_q, num(|x| kl64(a, b, x, d), c)));
            assert!(close(k.d_ls_q, num(|x| kl64(a, b, c, x), d)));
        }
        assert_eq!(gaussian_kl(0.4, -0.3, 0.4, -0.3).kl, 0.0);
        // The pre-squash density of a drawn action is the draw's log-prob minus the squash
        // correction.
        let d = draw(0.2, -0.4, 0.9);
        let lp = pre_squash_log_density(d.a, 0.2, -0.4) + squash_correction(d.a);
        assert!((lp - d.log_prob).abs() < 1e-3, "{lp} vs {}", d.log_prob);
    }

    #[test]
    fn clipped_log_std_blocks_its_gradient() {
        let d = draw(0.1, 5.0, 0.3);
        assert_eq!(d.dlogp_dls, 0.0);
        assert_eq!(d.da_dls, 0.0);
        assert!((d.log_prob - draw(0.1, LOG_STD_MAX, 0.3).log_prob).abs() < 1e-6);
    }
}
