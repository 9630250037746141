//! Tabular naive Q(λ) with ε-greedy exploration (eq. 3.6–3.9), with the Q-table optionally
//! a field of Benna-Fusi synapses (§3.3.1).
//!
//! Per transition `(s, a, r, s')`:
//! 1. `δ = r + γ max_a' Q(s', a') − Q(s, a)` (eq. 3.6; the max is 0 at a terminal `s'`);
//! 2. replacing traces: `e(s, a) ← 1` for the visited pair, `e ← γλ e` for all others (eq. 3.8);
//! 3. `Q ← Q + η δ e` for every pair (eq. 3.9) — for the Benna-Fusi agents this is `Δw`,
//!    written into `u_1 = Q^1`;
//! 4. Benna-Fusi agents: one Euler step of the chain with `Δt = 1` (eq. 3.4–3.5); the modified
//!    agent scales flows of pair `(s, a)` by `trace_scale · e(s, a)`, so only parameters in use
//!    are consolidated. Which flows is a [`FlowScaling`]: by default only the flow from
//!    `Q^k(s,a)` into `Q^(k+1)(s,a)` (§3.3.1's wording; the `mod_inflow` option of the thesis
//!    author's `benna_fusi.py`), so deeper values still flow back into an unvisited pair's
//!    `Q^1`; [`FlowScaling::AllFlows`] scales every conductance of the pair, freezing
//!    unvisited pairs.
//!
//! "Naive" Q(λ): traces are not cut after exploratory actions (unlike Watkins's Q(λ)).
//! Traces are reset to zero at the start of each episode, and a trace that decays below
//! [`TRACE_FLOOR`] is set to zero: below it the update `η δ e` is under 1e-9 and the float
//! would soon turn subnormal, which costs two orders of magnitude in speed on x86.

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use crate::memory::{BennaFusiChain, ChainError, ChainParams, FlowScaling};
use crate::rng::Rng;

/// Traces below this are set to zero (see the module docs).
pub const TRACE_FLOOR: f64 = 1e-10;

/// Q(λ) hyperparameters; defaults are Table 3.1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QLambdaParams {
    /// Discount factor γ.
    pub gamma: f64,
    /// Trace decay λ ∈ [0, 1].
    pub lambda: f64,
    /// Exploration rate ε of the ε-greedy policy.
    pub epsilon: f64,
    /// Learning rate η.
    pub learning_rate: f64,
}

impl Default for QLambdaParams {
    fn default() -> Self {
        Self {
            gamma: 0.9,
            lambda: 0.9,
            epsilon: 0.05,
            learning_rate: 0.1,
        }
    }
}

/// How the Q-table consolidates (§3.3.1's three agents).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Consolidation {
    /// The control: a plain Q-table.
    None,
    /// Every Q(s, a) is a Benna-Fusi chain of `n_variables` with first conductance `g12`.
    BennaFusi {
        /// Variables per chain `N`.
        n_variables: usize,
        /// `g_(1,2)`.
        g12: f64,
    },
    /// As `BennaFusi`, with flows of pair (s, a) scaled by `trace_scale · e(s, a)`.
    Modified {
        /// Variables per chain `N`.
        n_variables: usize,
        /// `g_(1,2)`.
        g12: f64,
        /// The eligibility-trace multiple (10 in Table 3.1).
        trace_scale: f64,
        /// Which flows the trace scales (see the module docs).
        scaling: FlowScaling,
    },
}

impl Consolidation {
    /// The chain constants for this agent (`None` for the control); `Δt = 1` (§3.3.1).
    pub fn chain_params(&self) -> Result<Option<ChainParams>, ChainError> {
        match *self {
            Consolidation::None => Ok(None),
            Consolidation::BennaFusi { n_variables, g12 } => {
                ChainParams::new(n_variables, g12, 1.0, true, 1.0).map(Some)
            }
            // Traces are at most 1, so the largest flow scale is `trace_scale` (under
            // `Inflow` the check is conservative: only inflows are scaled, and clipped).
            Consolidation::Modified {
                n_variables,
                g12,
                trace_scale,
                ..
            } => ChainParams::new(n_variables, g12, 1.0, true, trace_scale).map(Some),
        }
    }
}

/// The tabular agent (see the module docs).
#[derive(Debug, Clone)]
pub struct QLambda {
    params: QLambdaParams,
    n_actions: usize,
    /// `Q^1(s, a)` at `s · n_actions + a`: the visible values (`u_1` of each chain).
    q: Vec<f64>,
    trace: Vec<f64>,
    chain: Option<BennaFusiChain<f64>>,
    /// `Some((trace_scale, scaling))` for the modified agent; `scale` is its per-pair flow
    /// scale.
    trace_scale: Option<(f64, FlowScaling)>,
    scale: Vec<f64>,
    rng: Rng,
}

impl QLambda {
    /// A zero-initialised agent for `n_states × n_actions` pairs; `rng` drives exploration.
    pub fn new(
        params: QLambdaParams,
        consolidation: Consolidation,
        n_states: usize,
        n_actions: usize,
        rng: Rng,
    ) -> Result<Self, ChainError> {
        let len = n_states * n_actions;
        let chain = consolidation
            .chain_params()?
            .map(|p| BennaFusiChain::zeros(p, len));
        let trace_scale = match consolidation {
            Consolidation::Modified {
                trace_scale,
                scaling,
                ..
            } => Some((trace_scale, scaling)),
            _ => None,
        };
        Ok(Self {
            params,
            n_actions,
            q: vec![0.0; len],
            trace: vec![0.0; len],
            chain,
            trace_scale,
            scale: vec![0.0; if trace_scale.is_some() { len } else { 0 }],
            rng,
        })
    }

    /// ε-greedy action in state `s`; ties between greedy actions are broken uniformly. A
    /// row of NaNs (a diverged table, which the experiment's loop detects at the episode's
    /// end) has no greedy action: the action is then uniform.
    pub fn act(&mut self, s: usize) -> usize {
        if self.rng.random::<f64>() < self.params.epsilon {
            return self.rng.random_range(0..self.n_actions);
        }
        let row = &self.q[s * self.n_actions..(s + 1) * self.n_actions];
        let best = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let ties = row.iter().filter(|&&v| v == best).count();
        if ties == 0 {
            return self.rng.random_range(0..self.n_actions);
        }
        let mut pick = if ties > 1 {
            self.rng.random_range(0..ties)
        } else {
            0
        };
        for (a, &v) in row.iter().enumerate() {
            if v == best {
                if pick == 0 {
                    return a;
                }
                pick -= 1;
            }
        }
        unreachable!("a maximum exists")
    }

    /// Learn from one transition (steps 1–4 of the module docs).
    pub fn update(&mut self, s: usize, a: usize, r: f64, s_next: usize, terminated: bool) {
        let na = self.n_actions;
        let p = self.params;
        // eq. 3.6
        let v_next = if terminated {
            0.0
        } else {
            self.q[s_next * na..(s_next + 1) * na]
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max)
        };
        let delta = r + p.gamma * v_next - self.q[s * na + a];
        // eq. 3.8 (replacing traces), then eq. 3.9: Q += η δ e.
        let decay = p.gamma * p.lambda;
        let step = p.learning_rate * delta;
        for e in self.trace.iter_mut() {
            *e *= decay;
            if *e < TRACE_FLOOR {
                *e = 0.0;
            }
        }
        self.trace[s * na + a] = 1.0;
        for (q, e) in self.q.iter_mut().zip(&self.trace) {
            *q += step * e;
        }
        // eq. 3.4–3.5: one chain step with Δt = 1.
        if let Some(chain) = &mut self.chain {
            match self.trace_scale {
                None => chain.step(&mut self.q),
                Some((k, which)) => {
                    for (s, e) in self.scale.iter_mut().zip(&self.trace) {
                        *s = k * e;
                    }
                    chain.step_scaled(&mut self.q, &self.scale, which);
                }
            }
        }
    }

    /// End of an episode: traces are cleared.
    pub fn end_episode(&mut self) {
        self.trace.fill(0.0);
    }

    /// The hyperparameters.
    pub fn params(&self) -> &QLambdaParams {
        &self.params
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// The visible Q-table `Q^1`.
    pub fn q(&self) -> &[f64] {
        &self.q
    }

    /// The visible Q-table, mutable (checkpoint restore).
    pub fn q_mut(&mut self) -> &mut [f64] {
        &mut self.q
    }

    /// The Benna-Fusi chain, if any.
    pub fn chain(&self) -> Option<&BennaFusiChain<f64>> {
        self.chain.as_ref()
    }

    /// The Benna-Fusi chain, mutable (checkpoint restore).
    pub fn chain_mut(&mut self) -> Option<&mut BennaFusiChain<f64>> {
        self.chain.as_mut()
    }

    /// `Q^k` for 1-based `k` (`k = 1` is the visible table; `k > 1` needs a chain).
    pub fn table(&self, k: usize) -> &[f64] {
        if k == 1 {
            &self.q
        } else {
            self.chain
                .as_ref()
                .expect("hidden Q-values need a Benna-Fusi agent")
                .hidden(k)
        }
    }

    /// `V^k(s) = max_a Q^k(s, a)` for every state (§3.3.1, Fig 3.3).
    pub fn values(&self, k: usize) -> Vec<f64> {
        self.table(k)
            .chunks(self.n_actions)
            .map(|row| row.iter().copied().fold(f64::NEG_INFINITY, f64::max))
            .collect()
    }

    /// The exploration stream (for checkpoints).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replace the exploration stream (checkpoint restore).
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agent(c: Consolidation) -> QLambda {
        QLambda::new(
            QLambdaParams::default(),
            c,
            4,
            2,
            crate::rng::stream(0, "test"),
        )
        .unwrap()
    }

    #[test]
    fn one_step_matches_eq_3_6_to_3_9() {
        let mut ag = agent(Consolidation::None);
        // First transition: δ = 10, only (0, 1) has a trace.
        ag.update(0, 1, 10.0, 1, false);
        assert_eq!(ag.q()[1], 1.0);
        // Second: from (1, 0), r = 0, s' = 0 whose max is 1: δ = 0.9.
        ag.update(1, 0, 0.0, 0, false);
        let delta: f64 = 0.9 * 1.0;
        assert!((ag.q()[2] - 0.1 * delta).abs() < 1e-15);
        // (0, 1) got η δ γλ on top.
        assert!((ag.q()[1] - (1.0 + 0.1 * delta * 0.81)).abs() < 1e-15);
    }

    #[test]
    fn a_row_of_nans_still_gives_an_action() {
        let mut ag = agent(Consolidation::None);
        ag.q_mut().fill(f64::NAN);
        for _ in 0..50 {
            assert!(ag.act(1) < 2);
        }
    }

    #[test]
    fn terminal_transitions_do_not_bootstrap() {
        let mut ag = agent(Consolidation::None);
        ag.q_mut()[2..4].fill(100.0);
        ag.update(0, 0, 1.0, 1, true);
        assert_eq!(ag.q()[0], 0.1);
    }

    #[test]
    fn greedy_ties_are_broken_uniformly() {
        let mut ag = QLambda::new(
            QLambdaParams {
                epsilon: 0.0,
                ..Default::default()
            },
            Consolidation::None,
            1,
            5,
            crate::rng::stream(1, "t"),
        )
        .unwrap();
        let mut counts = [0; 5];
        for _ in 0..5000 {
            counts[ag.act(0)] += 1;
        }
        assert!(counts.iter().all(|&c| c > 850), "{counts:?}");
        ag.q_mut()[3] = 1.0;
        assert!((0..100).all(|_| ag.act(0) == 3));
    }

    #[test]
    fn benna_fusi_agent_consolidates_into_hidden_values() {
        let mut ag = agent(Consolidation::BennaFusi {
            n_variables: 3,
            g12: 0.01,
        });
        for _ in 0..50 {
            ag.update(0, 0, 1.0, 1, true);
            ag.end_episode();
        }
        assert!(ag.table(2)[0] > 0.0);
        assert!(ag.table(3)[0] > 0.0);
        assert_eq!(ag.table(2)[1], 0.0);
        assert_eq!(ag.values(2).len(), 4);
    }

    fn modified(scaling: FlowScaling) -> QLambda {
        agent(Consolidation::Modified {
            n_variables: 3,
            g12: 0.01,
            trace_scale: 10.0,
            scaling,
        })
    }

    #[test]
    fn all_flows_modified_agent_only_consolidates_traced_pairs() {
        let mut ag = modified(FlowScaling::AllFlows);
        ag.q_mut()[7] = 5.0; // never visited: no trace, so no flow
        ag.update(0, 0, 1.0, 1, false);
        assert_eq!(ag.table(2)[7], 0.0);
        assert_eq!(ag.q()[7], 5.0);
        assert!(ag.table(2)[0] > 0.0);
    }

    /// The two readings of §3.3.1 differ on a pair that is not visited: under `Inflow` its
    /// deeper values still flow back into `Q^1` (and `Q^1` does not flow into them); under
    /// `AllFlows` nothing moves.
    #[test]
    fn inflow_modified_agent_recalls_into_unvisited_pairs() {
        let (mut inflow, mut all) = (
            modified(FlowScaling::Inflow),
            modified(FlowScaling::AllFlows),
        );
        for ag in [&mut inflow, &mut all] {
            ag.chain_mut().unwrap().hidden_mut(2)[7] = 4.0;
            ag.q_mut()[6] = 5.0;
            ag.update(0, 0, 1.0, 1, false);
        }
        // Inflow: Q^1(7) += g12 · (4 − 0) = 0.04; Q^2(7) gets no inflow from Q^1, loses
        // g23 · 4 / C2 = 0.005 · 4 / 2 = 0.01 towards Q^3.
        assert!((inflow.q()[7] - 0.04).abs() < 1e-15, "{}", inflow.q()[7]);
        assert!((inflow.table(2)[7] - 3.99).abs() < 1e-15);
        // Q^1(6) = 5 relaxes towards Q^2(6) = 0, but Q^2(6) receives nothing.
        assert!(inflow.q()[6] < 5.0);
        assert_eq!(inflow.table(2)[6], 0.0);
        // All flows: the unvisited pairs are frozen.
        assert_eq!((all.q()[7], all.table(2)[7]), (0.0, 4.0));
        assert_eq!((all.q()[6], all.table(2)[6]), (5.0, 0.0));
        // The visited pair consolidates under both.
        assert!(inflow.table(2)[0] > 0.0 && all.table(2)[0] > 0.0);
    }

    #[test]
    fn unstable_modified_agent_is_rejected() {
        let c = Consolidation::Modified {
            n_variables: 3,
            g12: 0.2,
            trace_scale: 10.0,
            scaling: FlowScaling::Inflow,
        };
        assert!(matches!(
            c.chain_params(),
            Err(ChainError::Unstable { k: 1, .. })
        ));
    }
}
