//! The Benna-Fusi synapse (thesis §3.2.1, \[BF16\]): every parameter is a chain of
//! communicating variables `u_1 .. u_N`, each slower and larger than the one before.
//!
//! # Thesis names
//! - `u_k`: the k-th variable of a parameter's chain; `u_1` is the visible parameter (a Q-value
//!   or a network weight), `u_2 .. u_N` are hidden.
//! - `C_k = 2^(k-1)`: the "beaker size" of variable k.
//! - `g_(k,k+1) = g12 · 2^-(k-1)`: the "tube width" between variables k and k+1
//!   (ratios of eq. 3.2–3.5 / \[BF16\]); `g12` is the first one.
//! - the leak: `u_(N+1) = 0`, so the last variable drains slowly towards zero.
//! - `dt`: the Euler step (the thesis' η in eq. 3.4–3.5 is this time step).
//!
//! The chain acts on a flat parameter vector, so the same code serves a Q-table and a network:
//! the caller owns `u_1` (the live parameters) and passes it to [`BennaFusiChain::step`]; the
//! chain owns the hidden variables `u_2 .. u_N`.
//!
//! # Order of input and flow
//! Eq. 3.4 adds the external modification `Δw` and the flow `g12 (u_2 − u_1)` in one Euler
//! step. Here the learner writes `Δw` into `u_1` first (that is what an optimiser such as Adam
//! does to a network weight), then [`BennaFusiChain::step`] moves the flows computed from the
//! updated values. The two orders differ by `dt · g12 · Δw / C_1` per step, which is below
//! 1e-5 · Δw for the tabular settings of Table 3.1. [`BennaFusiChain::step_with_input`] is the
//! literal simultaneous form of eq. 3.4 for users who want it.
//!
//! # The deep agent's extras (§3.3.2)
//! - [`BennaFusiChain::init_normal`]: hidden variables drawn from normals whose variance
//!   decays linearly with depth, `Var(u_k) = v_i · (N − k) / N` for parameter i with
//!   visible-weight variance `v_i` (approximately the equilibrium of \[BF16\] for random
//!   uncorrelated memories; `u_N` starts at 0, as in the thesis author's public code); means
//!   are zero.
//! - Backflow gates: "flow from `u_(k+1)` to `u_k` was only enabled after `2^k / g12`
//!   gradient updates". Decision: a closed gate k removes the coupling term
//!   `g_(k,k+1) (u_(k+1) − u_k)` from `u_k`'s equation only, so `u_k` is not pulled by a
//!   deeper variable that has not yet adapted, while `u_(k+1)` keeps receiving
//!   `g_(k,k+1) (u_k − u_(k+1))` and so adapts to the agent's experience (mass is not
//!   conserved while a gate is closed). All gates start open; [`BennaFusiChain::set_backflow`]
//!   sets one, [`BennaFusiChain::open_backflow_at`] applies the thesis' schedule,
//!   [`BennaFusiChain::open_backflow_after_steps`] the thesis author's public code's (gate k
//!   opens after `(2^k − 1) / (Δt · g12)` Euler steps: `⌊log2(1 + steps · Δt · g12)⌋` gates
//!   open). The leak of `u_N` is never gated.
//!
//! # Scaled flows (the modified agent of §3.3.1)
//! [`BennaFusiChain::step_scaled`] multiplies flows of parameter i by a per-parameter scale
//! `s_i` (the modified tabular agent passes `trace_scale · e_t(s,a)`); [`FlowScaling`] says
//! which flows. The default, [`FlowScaling::Inflow`], is the thesis' sentence read literally
//! ("the flow from `Q^k(s,a)` to `Q^(k+1)(s,a)` … was scaled by a multiple of the eligibility
//! trace", §3.3.1) and what the `mod_inflow` option of the thesis author's public
//! `benna_fusi.py` computes: only the inflow of each deeper variable is scaled,
//! `u_(k+1) += dt/C_(k+1) · min(s_i g_(k,k+1), 1/dt) (u_k − u_(k+1))`, with the scaled
//! conductance clipped as in that code (the clip is `1` there, where `dt` is folded into the
//! conductances); the pull of `u_(k+1)` on `u_k` and the leak keep their plain conductances,
//! so a parameter with `s_i = 0` still relaxes towards its deeper variables (mass is not
//! conserved while `s_i ≠ 1`). [`FlowScaling::AllFlows`] scales every conductance of the
//! parameter, both directions and the leak, without a clip: a parameter with `s_i = 0` is
//! frozen.

use num_traits::Float;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Which flows of a parameter [`BennaFusiChain::step_scaled`] multiplies by its scale (see the
/// module docs, "Scaled flows").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowScaling {
    /// Only the flow from `u_k` into `u_(k+1)`, the scaled conductance clipped at `1/dt`
    /// (thesis §3.3.1; `mod_inflow` in the thesis author's `benna_fusi.py`). The default.
    #[default]
    Inflow,
    /// Every conductance of the parameter: both directions between neighbours and the leak.
    AllFlows,
}

/// Why a chain setting was rejected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ChainError {
    /// The chain needs at least one variable.
    #[error("n_variables must be at least 1, got {0}")]
    NoVariables(usize),
    /// `g12`, `dt` and the maximum flow scale must be finite and positive.
    #[error("{name} must be finite and > 0, got {value}")]
    NotPositive {
        /// Which setting.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// An Euler step would drain a variable by more than it holds (§3.3.2).
    #[error(
        "unstable chain: variable u_{k} loses a fraction {outflow:.4} of its difference to its \
         neighbours per Euler step ((g_(k-1,k) + g_(k,k+1)) * dt * max_flow_scale / C_k), which \
         must be below 1; lower g12, dt or the flow scale"
    )]
    Unstable {
        /// The 1-based index of the variable that overshoots.
        k: usize,
        /// Its outflow fraction per step.
        outflow: f64,
    },
}

/// The constants of a Benna-Fusi chain: sizes `C_k`, conductances `g_(k,k+1)` and the step.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainParams {
    n: usize,
    /// `C_k` for k = 1..N (index k-1).
    capacity: Vec<f64>,
    /// `g_(k,k+1)` for k = 1..N (index k-1); the last one is the leak (0 without leak).
    conductance: Vec<f64>,
    dt: f64,
}

impl ChainParams {
    /// The chain of eq. 3.2–3.5 with `n` variables: `C_k = 2^(k-1)`,
    /// `g_(k,k+1) = g12 · 2^-(k-1)`, Euler step `dt`, and the leak `u_(N+1) = 0` when `leak`.
    ///
    /// `max_flow_scale` is the largest per-element flow scale that will be passed to
    /// [`BennaFusiChain::step_scaled`] (1 for the plain chain; `10` for the modified agent of
    /// §3.3.1, whose scale is `10 · e_t(s,a)` with traces at most 1). The setting is rejected if
    /// any variable's outflow `(g_(k-1,k) + g_(k,k+1)) · dt · max_flow_scale / C_k` reaches 1:
    /// such an Euler step overshoots, oscillates or turns values negative (§3.3.2).
    pub fn new(
        n: usize,
        g12: f64,
        dt: f64,
        leak: bool,
        max_flow_scale: f64,
    ) -> Result<Self, ChainError> {
        if n == 0 {
            return Err(ChainError::NoVariables(n));
        }
        for (name, value) in [("g12", g12), ("dt", dt), ("max_flow_scale", max_flow_scale)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ChainError::NotPositive { name, value });
            }
        }
        let capacity: Vec<f64> = (0..n).map(|k| 2f64.powi(k as i32)).collect();
        let mut conductance: Vec<f64> = (0..n).map(|k| g12 * 0.5f64.powi(k as i32)).collect();
        if !leak {
            conductance[n - 1] = 0.0;
        }
        for k in 0..n {
            let above = if k == 0 { 0.0 } else { conductance[k - 1] };
            let outflow = (above + conductance[k]) * dt * max_flow_scale / capacity[k];
            if outflow >= 1.0 {
                return Err(ChainError::Unstable { k: k + 1, outflow });
            }
        }
        Ok(Self {
            n,
            capacity,
            conductance,
            dt,
        })
    }

    /// Number of variables `N` per parameter.
    pub fn n_variables(&self) -> usize {
        self.n
    }

    /// `C_k` for 1-based `k`.
    pub fn capacity(&self, k: usize) -> f64 {
        self.capacity[k - 1]
    }

    /// `g_(k,k+1)` for 1-based `k` (for `k = N`: the leak, 0 without leak).
    pub fn conductance(&self, k: usize) -> f64 {
        self.conductance[k - 1]
    }

    /// The Euler step `dt`.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The shortest and longest memory timescales `C_1 / g_(1,2)` and `C_N / g_(N,N+1)`
    /// (the latter infinite without leak).
    pub fn timescales(&self) -> (f64, f64) {
        let last = self.n - 1;
        let long = if self.conductance[last] > 0.0 {
            self.capacity[last] / self.conductance[last]
        } else {
            f64::INFINITY
        };
        (self.capacity[0] / self.conductance[0], long)
    }
}

/// Hidden variables `u_2 .. u_N` of a Benna-Fusi chain over `len` parameters.
///
/// Storage is variable-major (`hidden[(k-2) * len + i]` is `u_k` of parameter i), so every
/// step is a sequence of contiguous, vectorisable passes. One extra block of zeros after
/// `u_N` stands for the leak's `u_(N+1) = 0`.
#[derive(Debug, Clone)]
pub struct BennaFusiChain<T> {
    params: ChainParams,
    len: usize,
    /// `u_2 .. u_N`, then `len` zeros for `u_(N+1)`.
    hidden: Vec<T>,
    /// Per-variable `dt / C_k` and `g_(k,k+1)` in `T`, cached for the hot loop.
    dt_over_c: Vec<T>,
    g: Vec<T>,
    /// `1 / dt`: the clip of a scaled inflow conductance under [`FlowScaling::Inflow`].
    g_max: T,
    /// Per variable k (index k-1): 1 when `u_(k+1)` flows back into `u_k`, 0 when that
    /// backflow gate is closed (§3.3.2); the last entry (the leak) is always 1.
    back: Vec<T>,
    /// Scratch: the flow into the current variable from the one above, per parameter.
    carry: Vec<T>,
}

impl<T: Float> BennaFusiChain<T> {
    /// A chain for `len` parameters with every hidden variable at zero.
    pub fn zeros(params: ChainParams, len: usize) -> Self {
        let n = params.n_variables();
        let cast = |x: f64| T::from(x).expect("chain constant representable");
        let dt_over_c = (1..=n)
            .map(|k| cast(params.dt() / params.capacity(k)))
            .collect();
        let g = (1..=n).map(|k| cast(params.conductance(k))).collect();
        Self {
            len,
            hidden: vec![T::zero(); n * len],
            dt_over_c,
            g,
            g_max: cast(1.0 / params.dt()),
            back: vec![T::one(); n],
            carry: vec![T::zero(); len],
            params,
        }
    }

    /// Draw every hidden variable from a zero-mean normal whose variance decays linearly
    /// with depth (§3.3.2): `u_k` of parameter i has variance
    /// `variance(i) · (N − k) / N`, where `variance(i)` is that of the visible weight.
    pub fn init_normal<R: rand::Rng + ?Sized>(
        &mut self,
        rng: &mut R,
        variance: impl Fn(usize) -> f64,
    ) {
        let n = self.params.n_variables();
        let sd: Vec<f64> = (0..self.len).map(|i| variance(i).max(0.0).sqrt()).collect();
        for k in 2..=n {
            let depth = ((n - k) as f64 / n as f64).sqrt();
            for (v, s) in self.hidden_mut(k).iter_mut().zip(&sd) {
                let z: f64 = rng.sample(rand_distr::StandardNormal);
                *v = T::from(z * s * depth).expect("finite initial value");
            }
        }
    }

    /// Add `mean(i)` to every hidden variable of parameter i (to centre the chain of a
    /// parameter whose initial distribution is not centred on zero, e.g. a gain of 1).
    pub fn shift_hidden(&mut self, mean: impl Fn(usize) -> T) {
        let len = self.len;
        for k in 2..=self.params.n_variables() {
            for (i, v) in self.hidden_mut(k)[..len].iter_mut().enumerate() {
                *v = *v + mean(i);
            }
        }
    }

    /// Open or close backflow gate `k` (1-based, `1..N`): whether `u_(k+1)` flows back into
    /// `u_k` (see the module docs).
    pub fn set_backflow(&mut self, k: usize, enabled: bool) {
        assert!(
            (1..self.params.n_variables()).contains(&k),
            "backflow gate {k} out of 1..N"
        );
        self.back[k - 1] = if enabled { T::one() } else { T::zero() };
    }

    /// Whether backflow gate `k` (1-based, `1..N`) is open.
    pub fn backflow(&self, k: usize) -> bool {
        assert!(
            (1..self.params.n_variables()).contains(&k),
            "backflow gate {k} out of 1..N"
        );
        self.back[k - 1] != T::zero()
    }

    /// The schedule of §3.3.2: gate k is open iff `updates ≥ 2^k / g12`, with `updates` the
    /// number of gradient updates so far. Returns the number of open gates.
    pub fn open_backflow_at(&mut self, updates: f64) -> usize {
        let g12 = self.params.conductance(1);
        self.open_gates(|k| updates >= 2f64.powi(k as i32) / g12)
    }

    /// The thesis author's schedule, counted in Euler steps: gate k is open iff
    /// `1 + steps · Δt · g12 ≥ 2^k` (after `(2^k − 1) / (Δt · g12)` steps), with `steps` the
    /// number of Euler steps taken before this one. Returns the number of open gates.
    pub fn open_backflow_after_steps(&mut self, steps: f64) -> usize {
        let flow = self.params.dt() * self.params.conductance(1);
        self.open_gates(|k| 1.0 + steps * flow >= 2f64.powi(k as i32))
    }

    fn open_gates(&mut self, open_k: impl Fn(usize) -> bool) -> usize {
        let mut open = 0;
        for k in 1..self.params.n_variables() {
            let enabled = open_k(k);
            self.set_backflow(k, enabled);
            open += enabled as usize;
        }
        open
    }

    /// The update count at which backflow gate `k` opens under [`Self::open_backflow_at`].
    pub fn backflow_opens_at(&self, k: usize) -> f64 {
        2f64.powi(k as i32) / self.params.conductance(1)
    }

    /// The constants of this chain.
    pub fn params(&self) -> &ChainParams {
        &self.params
    }

    /// Number of parameters the chain spans.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the chain spans no parameters.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Set every hidden variable to its parameter's visible value `u1`: the chain at rest
    /// (no flow until `u1` moves, leak aside).
    pub fn init_at_rest(&mut self, u1: &[T]) {
        assert_eq!(u1.len(), self.len, "one visible value per parameter");
        for k in 2..=self.params.n_variables() {
            self.hidden_mut(k).copy_from_slice(u1);
        }
    }

    /// `u_k` of every parameter, for 1-based `k` in `2..=N`.
    pub fn hidden(&self, k: usize) -> &[T] {
        assert!(
            (2..=self.params.n_variables()).contains(&k),
            "hidden variable index {k} out of 2..=N"
        );
        &self.hidden[(k - 2) * self.len..(k - 1) * self.len]
    }

    /// Mutable `u_k`, for 1-based `k` in `2..=N` (initialisation, checkpoint restore).
    pub fn hidden_mut(&mut self, k: usize) -> &mut [T] {
        assert!(
            (2..=self.params.n_variables()).contains(&k),
            "hidden variable index {k} out of 2..=N"
        );
        &mut self.hidden[(k - 2) * self.len..(k - 1) * self.len]
    }

    /// All hidden variables `u_2 .. u_N`, variable-major (for checkpoints).
    pub fn hidden_all(&self) -> &[T] {
        &self.hidden[..self.hidden_len()]
    }

    /// All hidden variables, mutable (for checkpoint restore).
    pub fn hidden_all_mut(&mut self) -> &mut [T] {
        let end = self.hidden_len();
        &mut self.hidden[..end]
    }

    fn hidden_len(&self) -> usize {
        (self.params.n_variables() - 1) * self.len
    }

    /// One Euler step of eq. 3.4–3.5 (without the input term, see the module docs) on the live
    /// parameters `u1`: `u_k += dt/C_k · (g_(k-1,k)(u_(k-1) − u_k) + g_(k,k+1)(u_(k+1) − u_k))`,
    /// all flows computed from the values before the step.
    pub fn step(&mut self, u1: &mut [T]) {
        self.step_impl(u1, None::<&[T]>, None);
    }

    /// [`Self::step`] with the flows of parameter i that `which` names multiplied by
    /// `scale[i]` (the modified Benna-Fusi agent of §3.3.1 passes `10 · e_t(s,a)`; see the
    /// module docs, "Scaled flows").
    pub fn step_scaled(&mut self, u1: &mut [T], scale: &[T], which: FlowScaling) {
        assert_eq!(scale.len(), self.len, "one flow scale per parameter");
        self.step_impl(u1, None::<&[T]>, Some((scale, which)));
    }

    /// The literal eq. 3.4: `u_1 += dt/C_1 · (Δw + g12 (u_2 − u_1))`, with eq. 3.5 for k > 1,
    /// all in one simultaneous Euler step.
    pub fn step_with_input(&mut self, u1: &mut [T], dw: &[T]) {
        assert_eq!(dw.len(), self.len, "one input per parameter");
        self.step_impl(u1, Some(dw), None);
    }

    fn step_impl(&mut self, u1: &mut [T], dw: Option<&[T]>, scale: Option<Scale<'_, T>>) {
        assert_eq!(u1.len(), self.len, "u1 must have one entry per parameter");
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { self.step_blocks_avx2(u1, dw, scale) };
            return;
        }
        self.step_blocks(u1, dw, scale);
    }

    /// [`Self::step_blocks`] compiled for AVX2 (same arithmetic, no fused multiply-adds, so
    /// the same results as the portable build, 8 lanes at a time).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn step_blocks_avx2(
        &mut self,
        u1: &mut [T],
        dw: Option<&[T]>,
        scale: Option<Scale<'_, T>>,
    ) {
        self.step_blocks(u1, dw, scale);
    }

    /// The Euler step, [`STEP_BLOCK`] parameters at a time: each block walks down the whole
    /// chain while its variables and flows stay in the L1 cache, so every hidden variable is
    /// read and written once per step (each parameter's chain is independent, so blocking
    /// does not change any result).
    #[inline(always)]
    fn step_blocks(&mut self, u1: &mut [T], dw: Option<&[T]>, scale: Option<Scale<'_, T>>) {
        let (n, len) = (self.params.n_variables(), self.len);
        let mut b0 = 0;
        while b0 < len {
            let b1 = (b0 + STEP_BLOCK).min(len);
            // carry[i]: flow from u_(k-1) into u_k, g_(k-1,k) (u_(k-1) − u_k), at the old
            // values.
            let carry = &mut self.carry[..b1 - b0];
            carry.fill(T::zero());
            for k in 0..n {
                // 0-based k is u_(k+1); hidden block j is u_(j+2); the last block is the
                // leak's 0.
                let (upper, lower) = self.hidden.split_at_mut(k * len);
                let uk: &mut [T] = if k == 0 {
                    &mut u1[b0..b1]
                } else {
                    &mut upper[(k - 1) * len + b0..(k - 1) * len + b1]
                };
                let input = if k == 0 { dw.map(|d| &d[b0..b1]) } else { None };
                flow_pass(
                    uk,
                    &lower[b0..b1],
                    carry,
                    (self.g[k], self.dt_over_c[k], self.back[k]),
                    scale.map(|(s, which)| (&s[b0..b1], which, self.g_max)),
                    input,
                );
            }
            b0 = b1;
        }
    }
}

/// A per-parameter flow scale and which flows it scales.
type Scale<'a, T> = (&'a [T], FlowScaling);

/// Parameters per block of [`BennaFusiChain::step`]: two variables' worth of a block plus its
/// flows (3 × 2 KiB in f32) fit in any L1 data cache.
const STEP_BLOCK: usize = 512;

/// One variable's Euler update, `u_k += dt/C_k · (in + input − back · out)` with
/// `out = g_(k,k+1) · (u_k − u_(k+1))` and `back` the backflow gate (1 open, 0 closed);
/// then `in ← out` for the next variable down. With a scale `s`: under
/// [`FlowScaling::AllFlows`] `out` is multiplied by `s` for both; under
/// [`FlowScaling::Inflow`] only the `in` passed down is, as `min(s · g, g_max) · (u_k − u_(k+1))`.
#[inline(always)]
fn flow_pass<T: Float>(
    uk: &mut [T],
    below: &[T],
    carry: &mut [T],
    (g, dt_c, back): (T, T, T),
    scale: Option<(&[T], FlowScaling, T)>,
    input: Option<&[T]>,
) {
    let n = uk.len();
    let (below, carry) = (&below[..n], &mut carry[..n]);
    let input = input.map(|d| &d[..n]);
    for i in 0..n {
        let diff = uk[i] - below[i];
        let (out, down) = match scale {
            None => (g * diff, g * diff),
            Some((s, FlowScaling::AllFlows, _)) => {
                let f = g * diff * s[i];
                (f, f)
            }
            Some((s, FlowScaling::Inflow, g_max)) => (g * diff, (s[i] * g).min(g_max) * diff),
        };
        let mut delta = carry[i] - back * out;
        if let Some(dw) = input {
            delta = delta + dw[i];
        }
        uk[i] = uk[i] + dt_c * delta;
        carry[i] = down;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn total_mass(params: &ChainParams, u1: &[f64], chain: &BennaFusiChain<f64>) -> f64 {
        let mut m: f64 = u1.iter().sum::<f64>() * params.capacity(1);
        for k in 2..=params.n_variables() {
            m += chain.hidden(k).iter().sum::<f64>() * params.capacity(k);
        }
        m
    }

    #[test]
    fn constants_follow_the_thesis_ratios() {
        let p = ChainParams::new(4, 0.1, 1.0, true, 1.0).unwrap();
        assert_eq!(
            (1..=4).map(|k| p.capacity(k)).collect::<Vec<_>>(),
            [1.0, 2.0, 4.0, 8.0]
        );
        assert_eq!(
            (1..=4).map(|k| p.conductance(k)).collect::<Vec<_>>(),
            [0.1, 0.05, 0.025, 0.0125]
        );
        assert_eq!(p.timescales(), (10.0, 640.0));
    }

    #[test]
    fn mass_is_conserved_without_leak_and_input() {
        let p = ChainParams::new(6, 0.3, 1.0, false, 1.0).unwrap();
        let mut chain = BennaFusiChain::<f64>::zeros(p.clone(), 3);
        let mut u1 = vec![1.0, -2.0, 0.5];
        for k in 2..=6 {
            for (i, v) in chain.hidden_mut(k).iter_mut().enumerate() {
                *v = (k as f64 - i as f64) * 0.1;
            }
        }
        let m0 = total_mass(&p, &u1, &chain);
        for _ in 0..10_000 {
            chain.step(&mut u1);
        }
        let m1 = total_mass(&p, &u1, &chain);
        assert!((m0 - m1).abs() < 1e-9, "mass {m0} -> {m1}");
        // And it equilibrates to the mass-weighted mean.
        let total_c: f64 = (1..=6).map(|k| p.capacity(k)).sum();
        let mean0 = (1.0
            + (0..5)
                .map(|j| (j as f64 + 2.0) * 0.1 * p.capacity(j + 2))
                .sum::<f64>())
            / total_c;
        assert!((u1[0] - mean0).abs() < 1e-3, "u1 {} vs {mean0}", u1[0]);
    }

    #[test]
    fn leak_drains_mass() {
        let p = ChainParams::new(3, 0.2, 1.0, true, 1.0).unwrap();
        let mut chain = BennaFusiChain::<f64>::zeros(p.clone(), 1);
        let mut u1 = vec![1.0];
        let m0 = total_mass(&p, &u1, &chain);
        for _ in 0..100 {
            chain.step(&mut u1);
        }
        assert!(total_mass(&p, &u1, &chain) < m0);
    }

    /// N = 3, g12 = 0.5, dt = 1, leak: C = (1, 2, 4), g = (0.5, 0.25, 0.125).
    /// From u = (1, 0, 0):
    ///   step 1: flows out of u1: 0.5·(1−0) = 0.5; u2→u3: 0; u3→leak: 0
    ///           u1 = 1 − 0.5 = 0.5; u2 = 0 + (0.5 − 0)/2 = 0.25; u3 = 0
    ///   step 2: f12 = 0.5·(0.5 − 0.25) = 0.125; f23 = 0.25·(0.25 − 0) = 0.0625; f3 = 0
    ///           u1 = 0.5 − 0.125 = 0.375; u2 = 0.25 + (0.125 − 0.0625)/2 = 0.28125;
    ///           u3 = 0 + 0.0625/4 = 0.015625
    ///   step 3: f12 = 0.5·(0.375 − 0.28125) = 0.046875; f23 = 0.25·(0.28125 − 0.015625)
    ///           = 0.06640625; f3 = 0.125·0.015625 = 0.001953125
    ///           u1 = 0.328125; u2 = 0.28125 + (0.046875 − 0.06640625)/2 = 0.271484375;
    ///           u3 = 0.015625 + (0.06640625 − 0.001953125)/4 = 0.03173828125
    #[test]
    fn hand_worked_three_variable_example() {
        let p = ChainParams::new(3, 0.5, 1.0, true, 1.0).unwrap();
        let mut chain = BennaFusiChain::<f64>::zeros(p, 1);
        let mut u1 = vec![1.0];
        let expected = [
            (0.5, 0.25, 0.0),
            (0.375, 0.28125, 0.015625),
            (0.328125, 0.271484375, 0.03173828125),
        ];
        for (a, b, c) in expected {
            chain.step(&mut u1);
            assert_eq!((u1[0], chain.hidden(2)[0], chain.hidden(3)[0]), (a, b, c));
        }
    }

    #[test]
    fn input_form_matches_apply_then_flow_to_first_order() {
        let p = ChainParams::new(3, 0.01, 1.0, true, 1.0).unwrap();
        let mut a = BennaFusiChain::<f64>::zeros(p.clone(), 1);
        let mut b = BennaFusiChain::<f64>::zeros(p, 1);
        let (mut ua, mut ub) = (vec![0.0], vec![0.0]);
        for t in 0..100 {
            let dw = if t % 7 == 0 { 1.0 } else { -0.1 };
            a.step_with_input(&mut ua, &[dw]);
            ub[0] += dw;
            b.step(&mut ub);
        }
        assert!((ua[0] - ub[0]).abs() < 0.05 * ua[0].abs().max(1.0));
    }

    #[test]
    fn scale_zero_freezes_and_scale_one_is_plain() {
        let p = ChainParams::new(3, 0.05, 1.0, true, 10.0).unwrap();
        let mut plain = BennaFusiChain::<f64>::zeros(p.clone(), 2);
        let mut scaled = BennaFusiChain::<f64>::zeros(p, 2);
        let (mut u, mut v) = (vec![1.0, 1.0], vec![1.0, 1.0]);
        for _ in 0..5 {
            plain.step(&mut u);
            scaled.step_scaled(&mut v, &[1.0, 0.0], FlowScaling::AllFlows);
        }
        assert_eq!(u[0], v[0]);
        assert_eq!(v[1], 1.0);
        assert_eq!(scaled.hidden(2)[1], 0.0);
    }

    /// N = 3, g12 = 0.5, dt = 1, leak: g = (0.5, 0.25, 0.125), C = (1, 2, 4); u = (0, 1, 0).
    /// Scale 0 under `Inflow`: u1 += 0.5 · (1 − 0) = 0.5; u2 gets no inflow and loses
    /// 0.25 · (1 − 0) / 2 = 0.125 to u3's direction; u3 gets no inflow (its leak is 0).
    /// Under `AllFlows` the same scale freezes the whole chain.
    #[test]
    fn inflow_scaling_keeps_the_backflow_and_all_flows_freezes() {
        let p = ChainParams::new(3, 0.5, 1.0, true, 1.0).unwrap();
        let start = |p: &ChainParams| {
            let mut c = BennaFusiChain::<f64>::zeros(p.clone(), 1);
            c.hidden_mut(2)[0] = 1.0;
            c
        };
        let mut inflow = start(&p);
        let mut u = vec![0.0];
        inflow.step_scaled(&mut u, &[0.0], FlowScaling::Inflow);
        assert_eq!(
            (u[0], inflow.hidden(2)[0], inflow.hidden(3)[0]),
            (0.5, 0.875, 0.0)
        );
        let mut all = start(&p);
        let mut v = vec![0.0];
        all.step_scaled(&mut v, &[0.0], FlowScaling::AllFlows);
        assert_eq!((v[0], all.hidden(2)[0], all.hidden(3)[0]), (0.0, 1.0, 0.0));
    }

    #[test]
    fn inflow_scale_one_is_plain_and_large_scales_are_clipped() {
        let p = ChainParams::new(3, 0.5, 1.0, true, 1.0).unwrap();
        let mut plain = BennaFusiChain::<f64>::zeros(p.clone(), 1);
        let mut scaled = BennaFusiChain::<f64>::zeros(p.clone(), 1);
        let (mut u, mut v) = (vec![1.0], vec![1.0]);
        for _ in 0..5 {
            plain.step(&mut u);
            scaled.step_scaled(&mut v, &[1.0], FlowScaling::Inflow);
        }
        assert_eq!(u, v);
        assert_eq!(plain.hidden_all(), scaled.hidden_all());
        // Scale 100: u2's inflow conductance 0.5 · 100 is clipped at 1/dt = 1, so
        // u2 += 1/2 · 1 · (1 − 0) = 0.5 while u1 loses only its plain 0.5 · (1 − 0).
        let mut clipped = BennaFusiChain::<f64>::zeros(p, 1);
        let mut w = vec![1.0];
        clipped.step_scaled(&mut w, &[100.0], FlowScaling::Inflow);
        assert_eq!((w[0], clipped.hidden(2)[0]), (0.5, 0.5));
    }

    #[test]
    fn flow_scaling_names_are_checked() {
        #[derive(Deserialize)]
        struct Cfg {
            scaling: FlowScaling,
        }
        let ok: Cfg = toml::from_str("scaling = \"all_flows\"").unwrap();
        assert_eq!(ok.scaling, FlowScaling::AllFlows);
        let err = toml::from_str::<Cfg>("scaling = \"both\"").err().unwrap();
        assert!(err.to_string().contains("inflow"), "{err}");
        assert_eq!(FlowScaling::default(), FlowScaling::Inflow);
    }

    #[test]
    fn unstable_settings_are_rejected() {
        // u1's outflow is g12·dt/C1.
        assert!(matches!(
            ChainParams::new(3, 0.5, 2.0, true, 1.0),
            Err(ChainError::Unstable { k: 1, .. })
        ));
        // Table 3.1 with the modified agent's scale of 10 is stable.
        assert!(ChainParams::new(3, 1e-5, 1.0, true, 10.0).is_ok());
        // The deep agent of §3.3.2: g12 = 0.001625, dt = 64 gives 0.104.
        assert!(ChainParams::new(30, 0.001625, 64.0, true, 1.0).is_ok());
        assert!(matches!(
            ChainParams::new(3, -1.0, 1.0, true, 1.0),
            Err(ChainError::NotPositive { name: "g12", .. })
        ));
        assert_eq!(
            ChainParams::new(0, 0.1, 1.0, true, 1.0),
            Err(ChainError::NoVariables(0))
        );
    }

    /// \[BF16\]: a unit modification of u1 decays roughly as t^-1/2 between the shortest and
    /// the longest timescale of the chain. Fit the log-log slope over that range.
    #[test]
    fn impulse_response_decays_as_inverse_square_root() {
        let n = 12;
        let p = ChainParams::new(n, 0.5, 1.0, true, 1.0).unwrap();
        let (short, long) = p.timescales();
        let mut chain = BennaFusiChain::<f64>::zeros(p, 1);
        let mut u1 = vec![1.0];
        let mut samples = Vec::new();
        let (t0, t1) = (10.0 * short, long / 30.0);
        let mut next = t0;
        for t in 1..=(t1 as usize) {
            chain.step(&mut u1);
            if t as f64 >= next {
                samples.push(((t as f64).ln(), u1[0].ln()));
                next *= 1.5;
            }
        }
        assert!(samples.len() > 10);
        let n_s = samples.len() as f64;
        let (mx, my) = samples
            .iter()
            .fold((0.0, 0.0), |(a, b), (x, y)| (a + x / n_s, b + y / n_s));
        let cov: f64 = samples.iter().map(|(x, y)| (x - mx) * (y - my)).sum();
        let var: f64 = samples.iter().map(|(x, _)| (x - mx).powi(2)).sum();
        let slope = cov / var;
        assert!(
            (slope + 0.5).abs() < 0.1,
            "log-log slope {slope}, expected ≈ -0.5"
        );
    }

    #[test]
    fn closed_backflow_gate_makes_the_coupling_one_way() {
        let p = ChainParams::new(3, 0.2, 1.0, true, 1.0).unwrap();
        let mut chain = BennaFusiChain::<f64>::zeros(p, 1);
        chain.hidden_mut(2)[0] = 1.0;
        chain.set_backflow(1, false);
        assert!(!chain.backflow(1) && chain.backflow(2));
        let mut u1 = vec![0.0];
        chain.step(&mut u1);
        // u1 feels nothing from u2; u2 still drains into u1's direction (towards 0) and u3.
        assert_eq!(u1[0], 0.0);
        // u2 += dt/C2 · (g12 (u1 − u2) − g23 (u2 − u3)) = 0.5 · (−0.2 − 0.1) = −0.15
        assert!((chain.hidden(2)[0] - 0.85).abs() < 1e-12);
        chain.set_backflow(1, true);
        chain.step(&mut u1);
        assert!(u1[0] > 0.0);
    }

    #[test]
    fn backflow_schedule_opens_gate_k_after_2_pow_k_over_g12_updates() {
        let p = ChainParams::new(30, 0.001625, 64.0, true, 1.0).unwrap();
        let mut chain = BennaFusiChain::<f32>::zeros(p, 2);
        assert_eq!(chain.open_backflow_at(0.0), 0);
        // Gate 1 opens at 2 / 0.001625 ≈ 1230.8 updates.
        assert_eq!(chain.open_backflow_at(1230.0), 0);
        assert_eq!(chain.open_backflow_at(1231.0), 1);
        assert!(chain.backflow(1) && !chain.backflow(2));
        // 40 epochs × 20,000 episodes × 64 updates open gates 1..=16 only.
        assert_eq!(chain.open_backflow_at(40.0 * 20_000.0 * 64.0), 16);
        assert!((chain.backflow_opens_at(3) - 8.0 / 0.001625).abs() < 1e-9);
    }

    #[test]
    fn euler_step_schedule_opens_gate_k_after_2_pow_k_minus_1_over_dt_g12_steps() {
        // Δt · g12 = 64 · 0.1 / 64 = 0.1 (the author's multi-task flow).
        let p = ChainParams::new(30, 0.1 / 64.0, 64.0, true, 1.0).unwrap();
        let mut chain = BennaFusiChain::<f32>::zeros(p, 2);
        assert_eq!(chain.open_backflow_after_steps(0.0), 0);
        assert_eq!(chain.open_backflow_after_steps(9.0), 0);
        assert_eq!(chain.open_backflow_after_steps(10.0), 1);
        assert_eq!(chain.open_backflow_after_steps(29.0), 1);
        assert_eq!(chain.open_backflow_after_steps(30.0), 2);
        assert!(chain.backflow(2) && !chain.backflow(3));
        // 40 epochs × 20,000 episodes: gates 1..=16.
        assert_eq!(chain.open_backflow_after_steps(800_000.0), 16);
    }

    #[test]
    fn normal_initialisation_has_linearly_decaying_variance() {
        let n = 5;
        let p = ChainParams::new(n, 0.01, 1.0, true, 1.0).unwrap();
        let len = 40_000;
        let mut chain = BennaFusiChain::<f64>::zeros(p, len);
        let mut rng = crate::rng::stream(9, "init");
        chain.init_normal(&mut rng, |_| 4.0);
        for k in 2..=n {
            let h = chain.hidden(k);
            let mean = h.iter().sum::<f64>() / len as f64;
            let var = h.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / len as f64;
            let want = 4.0 * (n - k) as f64 / n as f64;
            assert!(mean.abs() < 0.05, "u_{k} mean {mean}");
            if k == n {
                assert_eq!(var, 0.0);
            } else {
                assert!(
                    (var / want - 1.0).abs() < 0.05,
                    "u_{k} variance {var} vs {want}"
                );
            }
        }
    }
}
