//! Effective learning rates of the Benna-Fusi chain versus online gradient descent (§3.8,
//! Fig 3.12 — listed as Fig 3.13 in the thesis' list of figures).
//!
//! If a weight is the sum of its past modifications filtered by the chain, an update
//! `η ∇f_t` made at time `t` carries weight `η · r(T − t)` in `w_T`, where `r` is the
//! response of `u_1` to a unit input (eq. 3.17: `r(τ) ≈ 1/√(τ + 1)`). Online gradient descent
//! with `η_t = η/√t` (eq. 3.18) weighs the same update by `η/√t` instead: the chain favours
//! recent updates, OGD old ones.
//!
//! Here `r(τ)` is measured by simulating the chain: a unit input at time `t`, then `T − t`
//! Euler steps (so the latest update, at `t = T`, counts fully, matching eq. 3.17's indexing).
//! The thesis does not give the chain it used for the figure; the default (N = 8,
//! g12 = 0.5, Δt = 1) has timescales from 2 to 32,768 steps, covering T = 100.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::analysis::plot::{self, Figure, Panel, Series};
use crate::error::{Error, Result};
use crate::experiment::check::Check;
use crate::experiment::kind::{Experiment, Grid};
use crate::memory::{BennaFusiChain, ChainParams};
use crate::run::rundir;
use std::any::Any;

/// The `[effective_lr]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EffectiveLrConfig {
    /// The time `T` at which the weights are read (Fig 3.12: 100).
    pub horizon: u64,
    /// The base learning rate `η` (Fig 3.12: 1).
    pub eta: f64,
    /// Chain variables `N`.
    pub n_variables: usize,
    /// Chain `g_(1,2)`.
    pub g12: f64,
}

impl Default for EffectiveLrConfig {
    fn default() -> Self {
        Self {
            horizon: 100,
            eta: 1.0,
            n_variables: 8,
            g12: 0.5,
        }
    }
}

impl EffectiveLrConfig {
    /// Check every value.
    fn validate_section(&self, c: &Check<'_>) -> Result<()> {
        c.at_least("effective_lr.horizon", self.horizon, 1)?;
        // Four f64 curves and the update times, each `horizon` long.
        c.fits(
            "effective_lr.horizon",
            self.horizon as f64 * 40.0,
            "the curves of Fig 3.12",
        )?;
        c.positive("effective_lr.eta", self.eta)?;
        c.at_least("effective_lr.n_variables", self.n_variables as u64, 1)?;
        c.positive("effective_lr.g12", self.g12)?;
        self.chain()
            .map(|_| ())
            .map_err(|e| crate::Error::config(c.file, "effective_lr.g12", e.to_string()))
    }

    fn chain(&self) -> std::result::Result<ChainParams, crate::memory::ChainError> {
        ChainParams::new(self.n_variables, self.g12, 1.0, true, 1.0)
    }
}

/// The numbers behind Fig 3.12.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EffectiveLr {
    /// Update times `t = 1..=T`.
    pub t: Vec<u64>,
    /// Weight of update `t` in `w_T` under the Benna-Fusi chain.
    pub benna_fusi: Vec<f64>,
    /// `η / √t`: online gradient descent with a decaying learning rate.
    pub ogd: Vec<f64>,
    /// `η / √(T + 1 − t)`: the exact power law the chain approximates (eq. 3.17).
    pub power_law: Vec<f64>,
}

/// Compute the effective learning rates.
pub fn compute(cfg: &EffectiveLrConfig) -> Result<EffectiveLr> {
    let params = cfg.chain().map_err(|e| Error::Run(e.to_string()))?;
    let horizon = cfg.horizon;
    // Impulse response r(τ), τ = 0..T-1.
    let mut chain = BennaFusiChain::<f64>::zeros(params, 1);
    let mut u1 = [1.0f64];
    let mut response = Vec::with_capacity(horizon as usize);
    for _ in 0..horizon {
        response.push(u1[0]);
        chain.step(&mut u1);
    }
    let t: Vec<u64> = (1..=horizon).collect();
    Ok(EffectiveLr {
        benna_fusi: t
            .iter()
            .map(|&t| cfg.eta * response[(horizon - t) as usize])
            .collect(),
        ogd: t.iter().map(|&t| cfg.eta / (t as f64).sqrt()).collect(),
        power_law: t
            .iter()
            .map(|&t| cfg.eta / ((horizon + 1 - t) as f64).sqrt())
            .collect(),
        t,
    })
}

/// Compute, write `summary.json` and draw `fig3_12.{png,svg}` in `root`.
pub fn run(cfg: &EffectiveLrConfig, root: &Path) -> Result<()> {
    let r = compute(cfg)?;
    rundir::write_json_atomic(
        &root.join("summary.json"),
        &serde_json::json!({
            "figure": "fig3.12",
            "config": cfg,
            "effective_learning_rates": &r,
        }),
    )?;
    let x: Vec<f64> = r.t.iter().map(|&t| t as f64).collect();
    let series = |label: &str, y: &[f64]| Series {
        label: label.into(),
        x: x.clone(),
        y: y.to_vec(),
        err: None,
    };
    let fig = Figure {
        title: format!(
            "Fig 3.12: effective learning rates at T = {} (η = {})",
            cfg.horizon, cfg.eta
        ),
        note: Some(format!(
            "Benna-Fusi chain: N = {}, g12 = {}, Δt = 1",
            cfg.n_variables, cfg.g12
        )),
        rows: 1,
        cols: 1,
        panels: vec![Panel {
            title: "weight of the update made at t in w_T".into(),
            x_label: "update time t".into(),
            y_label: "effective learning rate η_t".into(),
            series: vec![
                series("Benna-Fusi (simulated chain)", &r.benna_fusi),
                series("OGD, η/√t", &r.ogd),
                series("η/√(T+1−t)", &r.power_law),
            ],
            log_x: false,
            log_y: false,
        }],
    };
    plot::write_line_figure(&root.join("fig3_12"), &fig)
}

impl Experiment for EffectiveLrConfig {
    fn validate(&self, c: &Check<'_>, _scale: f64) -> Result<()> {
        self.validate_section(c)
    }

    fn scaled_lengths(&self) -> Vec<(String, u64)> {
        Vec::new()
    }

    fn grid(&self, _scale: f64) -> Option<Grid> {
        None
    }

    fn figures(&self, _scale: f64, _seeds: &[u64], root: &Path) -> Result<()> {
        run(self, root)
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chain_favours_recent_updates_ogd_old_ones() {
        let r = compute(&EffectiveLrConfig::default()).unwrap();
        let n = r.t.len();
        assert_eq!(r.benna_fusi[n - 1], 1.0);
        assert!(r.benna_fusi.windows(2).all(|w| w[0] <= w[1]));
        assert!(r.ogd.windows(2).all(|w| w[0] >= w[1]));
        // The chain tracks the power law within a factor of 2 over most of the range.
        for i in 0..n - 5 {
            let ratio = r.benna_fusi[i] / r.power_law[i];
            assert!((0.5..2.0).contains(&ratio), "t = {}: ratio {ratio}", r.t[i]);
        }
    }
}
