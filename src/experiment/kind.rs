//! What every experiment kind provides: [`Experiment`], the interface the run machinery
//! ([`crate::run`]) and the reports ([`crate::analysis`]) call, and never a kind's own code.
//!
//! A kind is a config section (`[gridworld]`, `[deep_q]`, …) that implements [`Experiment`]
//! and is named once in the registry of kinds (`for_each_kind!` in [`crate::experiment`]).
//! The trait lives in its own file so that a kind depends on it without depending on the
//! registry that lists the kinds.

use std::any::Any;
use std::path::Path;

use crate::analysis::report::RunMetrics;
use crate::error::{Error, Result};
use crate::experiment::check::Check;
use crate::run::rundir::RunControl;

/// A length (steps, episodes, pulls) `n` of a config at `scale`: rounded to the nearest whole
/// number, at least 1. Every kind sizes its runs with it.
pub fn scaled(n: u64, scale: f64) -> u64 {
    ((n as f64 * scale).round() as u64).max(1)
}

/// An experiment's grid of units: its agents with each one's length per seed.
#[derive(Debug, Clone)]
pub struct Grid {
    /// Agent names, in the config's order, with the steps or episodes of one unit.
    pub agents: Vec<(String, u64)>,
    /// What a unit's length counts: `"steps"` or `"episodes"`.
    pub counts: &'static str,
}

impl Grid {
    /// A grid whose agents all run `length` (steps or episodes, as `counts` says).
    pub fn uniform<'a>(
        names: impl IntoIterator<Item = &'a str>,
        length: u64,
        counts: &'static str,
    ) -> Self {
        Grid {
            agents: names.into_iter().map(|n| (n.to_string(), length)).collect(),
            counts,
        }
    }
}

/// One unit of a grid (one agent × one seed) as [`Experiment::run_unit`] receives it.
#[derive(Debug, Clone, Copy)]
pub struct UnitArgs<'a> {
    /// The run's `scale` (a fraction of the thesis' length).
    pub scale: f64,
    /// Index of the agent in the section's `agents`.
    pub agent: usize,
    /// The unit's seed.
    pub seed: u64,
    /// Index of the seed in the config's `seeds` (0: the run's first seed).
    pub seed_index: usize,
    /// The unit's directory, `<run>/<agent>/seed_<seed>`, already created.
    pub dir: &'a Path,
    /// Its identity, checkpoint cadence, interrupts and progress.
    pub ctl: &'a RunControl,
}

/// One experiment kind: a config section that knows how to check itself, the grid of units it
/// runs, how to run one, and how to draw and measure the result. Object-safe: the run
/// machinery holds a `&dyn Experiment`.
pub trait Experiment: Any + Send + Sync + std::fmt::Debug {
    /// Check every value of the section (`scale` is the config's); the error names the first
    /// offending field.
    fn validate(&self, c: &Check<'_>, scale: f64) -> Result<()>;

    /// What `scale` shortens, as (dotted field, length): the scale must leave at least one of
    /// each.
    fn scaled_lengths(&self) -> Vec<(String, u64)>;

    /// Fail early, before a run directory is made, if this build cannot run the section (a
    /// feature it was built without).
    fn check_available(&self) -> Result<()> {
        Ok(())
    }

    /// The grid of units at `scale`; `None` for a kind computed whole in its figure step.
    fn grid(&self, scale: f64) -> Option<Grid>;

    /// Run (or resume) one unit of [`Self::grid`]; returns the environment steps it took.
    fn run_unit(&self, unit: &UnitArgs<'_>) -> Result<u64> {
        let _ = unit;
        Err(Error::Run("this experiment has no grid of units".into()))
    }

    /// Draw the figures and write `summary.json` under `root` from the units' metrics files
    /// (or compute the whole experiment, for a kind without a grid).
    fn figures(&self, scale: f64, seeds: &[u64], root: &Path) -> Result<()>;

    /// Why `cascade report` has no continual-learning metrics for this kind, in one sentence
    /// about a run called `name`; `None` if it has them ([`Self::metrics`]).
    fn no_metrics(&self, name: &str) -> Option<String> {
        Some(format!(
            "'{name}' is not a continual-learning experiment (no tasks or settings to report on)"
        ))
    }

    /// The continual-learning metrics of a run from its `summary.json` (`summary`, read from
    /// `path`), added to `m`.
    fn metrics(&self, summary: &serde_json::Value, path: &Path, m: &mut RunMetrics) -> Result<()> {
        let _ = (summary, path, m);
        Err(Error::Run(
            "this experiment has no continual-learning metrics".into(),
        ))
    }

    /// The settings of a unit (JSON pointers into the unit's settings) that only say how long
    /// it runs, where a longer run begins exactly as the shorter one (`cascade extend`).
    /// `scale` is the run's scale field, which a kind may name (`"/scale"`).
    fn growable_lengths(&self) -> Vec<String> {
        Vec::new()
    }

    /// Lengthen the section for `cascade extend` (`scale`: the run's, which it may raise to
    /// `new_scale`; `epochs`: a new epoch count), so that every unit's run so far is the
    /// beginning of the longer one. The default refuses: most schedules depend on the total.
    fn extend(
        &mut self,
        scale: &mut f64,
        new_scale: Option<f64>,
        epochs: Option<u64>,
    ) -> Result<()> {
        let _ = (scale, new_scale, epochs);
        Err(Error::config(
            "<command line>",
            "extend",
            "only deep Q-learning runs (Fig 3.4–3.11) can be extended: the other experiments' \
             schedules depend on their total length",
        ))
    }

    /// Write every agent's hyperparameter table out in full ([`AgentEntry::resolve`]), so that
    /// the run's `config.toml` and its units' settings show the values that ran. Called after
    /// parsing, and on a checkpoint's settings before they are compared.
    ///
    /// [`AgentEntry::resolve`]: crate::experiment::agents::AgentEntry::resolve
    fn resolve_agents(&mut self) {}

    /// The section as [`Any`], for code that needs its concrete type (e.g. `cascade
    /// tournament` and the self-play section).
    fn as_any(&self) -> &dyn Any;

    /// Fill in, in a unit's settings (the section as JSON without its `report` table and
    /// labels), whatever the section needs to be read back as a config; called by
    /// [`crate::experiment::ExperimentConfig::upgrade_unit_settings`].
    fn complete_settings(section: &mut serde_json::Map<String, serde_json::Value>)
    where
        Self: Sized,
    {
        let _ = section;
    }
}
