//! Adam \[KB14\] over a flat parameter vector, with PyTorch's update rule
//! (`p −= lr · m̂ / (√v̂ + eps)`, bias-corrected moments), so hyperparameters carry over.

use serde::{Deserialize, Serialize};

/// Adam's hyperparameters; defaults are PyTorch's (and Table 3.2's β1, β2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay β1.
    pub beta1: f32,
    /// Second-moment decay β2.
    pub beta2: f32,
    /// Denominator offset.
    pub eps: f32,
}

impl Default for AdamParams {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam's state for one parameter vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// Hyperparameters.
    pub params: AdamParams,
    /// Steps taken.
    pub t: u64,
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
}

impl Adam {
    /// Zero moments for `len` parameters.
    pub fn new(len: usize, params: AdamParams) -> Self {
        Self {
            params,
            t: 0,
            m: vec![0.0; len],
            v: vec![0.0; len],
        }
    }

    /// One update of `w` with gradient `g`.
    pub fn step(&mut self, w: &mut [f32], g: &[f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { self.step_avx2(w, g) };
            return;
        }
        self.step_impl(w, g);
    }

    /// [`Self::step_impl`] compiled for AVX2: the same operations (no fused multiply-adds),
    /// so the same results as the portable build, 8 lanes at a time. The two divisions per
    /// element (PyTorch's order) dominate the step; SSE2 does them 4 at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn step_avx2(&mut self, w: &mut [f32], g: &[f32]) {
        self.step_impl(w, g);
    }

    #[inline(always)]
    fn step_impl(&mut self, w: &mut [f32], g: &[f32]) {
        assert_eq!(
            w.len(),
            self.m.len(),
            "Adam state and parameters differ in length"
        );
        self.begin_step().dense(0, w, g, None);
    }

    /// Begins one step (`t` advances now) whose element-wise updates are then applied piece
    /// by piece with [`AdamStep`] — for a caller that produces the gradient piecewise and
    /// need not store it ([`crate::nn::Mlp::backward_adam`]). Pieces must cover every
    /// parameter exactly once for the step to equal [`Self::step`].
    pub fn begin_step(&mut self) -> AdamStep<'_> {
        self.t += 1;
        let AdamParams {
            lr,
            beta1,
            beta2,
            eps,
        } = self.params;
        let bc1 = 1.0 - beta1.powi(self.t.min(i32::MAX as u64) as i32);
        let bc2_sqrt = (1.0 - beta2.powi(self.t.min(i32::MAX as u64) as i32)).sqrt();
        AdamStep {
            m: &mut self.m,
            v: &mut self.v,
            c: Coefficients {
                beta1,
                beta2,
                eps,
                step: lr / bc1,
                bc2_sqrt,
            },
        }
    }
}

/// One Adam step in progress ([`Adam::begin_step`]): each call updates the parameters
/// `offset..offset + w.len()` of the vector the optimiser owns, given their gradient.
pub struct AdamStep<'a> {
    m: &'a mut [f32],
    v: &'a mut [f32],
    c: Coefficients,
}

impl AdamStep<'_> {
    /// Steps `w` (parameters `offset..`) with gradient `g`, then tracks them by `target`
    /// (`target ← target + τ (w − target)`) if given.
    #[inline(always)]
    pub fn dense(
        &mut self,
        offset: usize,
        w: &mut [f32],
        g: &[f32],
        target: Option<(&mut [f32], f32)>,
    ) {
        assert_eq!(g.len(), w.len(), "gradient and parameters differ in length");
        self.apply(offset, w, g.iter().copied(), target);
    }

    /// Steps `w` (parameters `offset..`) with the gradient `d · x` — one row of a single
    /// sample's weight gradient `δ xᵀ`, computed here and never stored — then tracks `w` by
    /// `target` if given. The same numbers as [`Self::dense`] on the stored products.
    #[inline(always)]
    pub fn outer_row(
        &mut self,
        offset: usize,
        w: &mut [f32],
        d: f32,
        x: &[f32],
        target: Option<(&mut [f32], f32)>,
    ) {
        assert_eq!(x.len(), w.len(), "input and parameter row differ in length");
        self.apply(offset, w, x.iter().map(|&xi| d * xi), target);
    }

    #[inline(always)]
    fn apply(
        &mut self,
        offset: usize,
        w: &mut [f32],
        g: impl Iterator<Item = f32>,
        target: Option<(&mut [f32], f32)>,
    ) {
        if let Some((t, _)) = &target {
            assert_eq!(t.len(), w.len(), "target and parameters differ in length");
        }
        let range = offset..offset + w.len();
        let (m, v) = (&mut self.m[range.clone()], &mut self.v[range]);
        // Once β2^t underflows 1 in f32 (t ≳ 17,000 for β2 = 0.999) the division by
        // √(1 − β2^t) = 1 is exact and is skipped: the same numbers, one division fewer per
        // weight (the step is bound by its divisions).
        if self.c.bc2_sqrt == 1.0 {
            update::<false>(w, g, m, v, target, &self.c);
        } else {
            update::<true>(w, g, m, v, target, &self.c);
        }
    }
}

/// One step's constants.
struct Coefficients {
    beta1: f32,
    beta2: f32,
    eps: f32,
    /// `lr / (1 − β1^t)`.
    step: f32,
    /// `√(1 − β2^t)`.
    bc2_sqrt: f32,
}

/// The element-wise step (PyTorch's order of operations), optionally tracked by a target.
/// `BC2`: divide by `bc2_sqrt` (it is 1 otherwise).
#[inline(always)]
fn update<const BC2: bool>(
    w: &mut [f32],
    g: impl Iterator<Item = f32>,
    m: &mut [f32],
    v: &mut [f32],
    target: Option<(&mut [f32], f32)>,
    c: &Coefficients,
) {
    let adam = |w: &mut f32, g: f32, m: &mut f32, v: &mut f32| {
        *m = flush(c.beta1 * *m + (1.0 - c.beta1) * g);
        *v = flush(c.beta2 * *v + (1.0 - c.beta2) * g * g);
        let root = if BC2 { v.sqrt() / c.bc2_sqrt } else { v.sqrt() };
        *w -= c.step * *m / (root + c.eps);
    };
    let params = w.iter_mut().zip(g).zip(m.iter_mut().zip(v));
    match target {
        None => params.for_each(|((w, g), (m, v))| adam(w, g, m, v)),
        Some((target, tau)) => {
            for (((w, g), (m, v)), t) in params.zip(target) {
                adam(w, g, m, v);
                *t += tau * (*w - *t);
            }
        }
    }
}

/// Moments below this magnitude are set to zero. A parameter whose gradient stays zero (a
/// dead ReLU unit) would otherwise see its first moment decay into subnormal floats within
/// about 800 steps, and arithmetic on subnormals is about 100× slower on x86 (measured: a
/// 400-200 network's Adam step went from ~40 µs to 1.2 ms). The effect on any step is below
/// `lr · 1e-30 / eps`.
pub const MOMENT_FLOOR: f32 = 1e-30;

#[inline(always)]
fn flush(x: f32) -> f32 {
    if x.abs() < MOMENT_FLOOR { 0.0 } else { x }
}

/// Polyak averaging `target ← τ · source + (1 − τ) · target` (soft target updates).
pub fn soft_update(target: &mut [f32], source: &[f32], tau: f32) {
    assert_eq!(
        target.len(),
        source.len(),
        "target and source differ in length"
    );
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { soft_update_avx2(target, source, tau) };
        return;
    }
    soft_update_impl(target, source, tau);
}

/// [`soft_update_impl`] for AVX2 (same operations, same results).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn soft_update_avx2(target: &mut [f32], source: &[f32], tau: f32) {
    soft_update_impl(target, source, tau);
}

#[inline(always)]
fn soft_update_impl(target: &mut [f32], source: &[f32], tau: f32) {
    for (t, &s) in target.iter_mut().zip(source) {
        *t += tau * (s - *t);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_by_lr_in_the_gradient_sign() {
        // With bias correction, the first step is lr · g/|g| (up to eps).
        let mut adam = Adam::new(2, AdamParams::default());
        let mut w = [1.0f32, 1.0];
        adam.step(&mut w, &[0.5, -3.0]);
        assert!((w[0] - (1.0 - 1e-3)).abs() < 1e-6);
        assert!((w[1] - (1.0 + 1e-3)).abs() < 1e-6);
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut adam = Adam::new(
            1,
            AdamParams {
                lr: 0.1,
                ..Default::default()
            },
        );
        let mut w = [5.0f32];
        for _ in 0..500 {
            let g = [2.0 * (w[0] - 2.0)];
            adam.step(&mut w, &g);
        }
        assert!((w[0] - 2.0).abs() < 1e-2, "{}", w[0]);
    }

    #[test]
    fn a_step_in_tracked_pieces_equals_step_then_soft_update() {
        let g: Vec<f32> = (0..37).map(|i| (i as f32 * 0.7).sin()).collect();
        let mut w: Vec<f32> = (0..37).map(|i| (i as f32 * 0.3).cos()).collect();
        let mut t: Vec<f32> = w.iter().map(|v| v * 0.5).collect();
        let (mut w2, mut t2) = (w.clone(), t.clone());
        let (mut a, mut a2) = (
            Adam::new(37, AdamParams::default()),
            Adam::new(37, AdamParams::default()),
        );
        for _ in 0..3 {
            a.step(&mut w, &g);
            soft_update(&mut t, &w, 0.01);
            let mut step = a2.begin_step();
            let (wa, wb) = w2.split_at_mut(20);
            let (ta, tb) = t2.split_at_mut(20);
            step.dense(0, wa, &g[..20], Some((ta, 0.01)));
            // The second piece as an outer-product row: g = d · x with d = 1.
            step.outer_row(20, wb, 1.0, &g[20..], Some((tb, 0.01)));
        }
        assert_eq!((w, t, a), (w2, t2, a2));
    }

    #[test]
    fn late_steps_skip_only_an_exact_division() {
        // Past the step where 1 − β2^t rounds to 1, the fast path must equal the full formula.
        let mut adam = Adam::new(3, AdamParams::default());
        adam.t = 20_000;
        adam.m = vec![0.3, -1e-3, 2.0];
        adam.v = vec![0.5, 1e-6, 4.0];
        let mut w = [1.0f32, -2.0, 0.5];
        let g = [0.1f32, -0.2, 3.0];
        let mut expected = w;
        let b2 = 0.999f32.powi(20_001);
        assert_eq!((1.0 - b2).sqrt(), 1.0);
        for i in 0..3 {
            let m = 0.9 * adam.m[i] + (1.0 - 0.9) * g[i];
            let v = 0.999 * adam.v[i] + (1.0 - 0.999) * g[i] * g[i];
            let step = 1e-3 / (1.0 - 0.9f32.powi(20_001));
            expected[i] -= step * m / (v.sqrt() / (1.0 - b2).sqrt() + 1e-8);
        }
        adam.step(&mut w, &g);
        assert_eq!(w, expected);
    }

    #[test]
    fn soft_update_interpolates() {
        let mut t = [0.0f32, 10.0];
        soft_update(&mut t, &[1.0, 0.0], 0.01);
        assert_eq!(t, [0.01, 9.9]);
    }
}
