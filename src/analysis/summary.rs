//! A run's continual-learning metrics from the per-seed series of its `summary.json` (what
//! `cascade plot` extracts from the units' metrics files), as
//! [`crate::analysis::report::MetricValues`] for [`crate::analysis::report`] to tabulate.
//! What each kind reports (per seed, then mean and intervals over seeds) is its
//! [`crate::experiment::Experiment::metrics`], in the kind's `metrics` module. This module only reads:
//! `cascade report` first refreshes `summary.json` from the units' metrics files
//! ([`crate::run::report`]); a directory without them — the committed `docs/results/*`, which
//! keep only `summary.json` — is read from its `summary.json` alone.
//!
//! **A partial run** (some unit not finished: `summary.json`'s `partial` field, see
//! [`crate::analysis::partial`]) is measured over each agent's *horizon* only — the epochs (grid world,
//! deep Q), training episodes (deep-Q curves) or steps (continual SAC, policy consolidation)
//! that every included unit of the agents of its length ran — and over its included seeds
//! only (a unit not started, or without a complete epoch, is left out and named in the
//! notes). So an epoch that never ran is never "criterion never met" nor "never relearnt",
//! and never a zero: final performance is the last epoch of each goal or task within the
//! horizon (the notes say which epoch), the last evaluation in the step bins the horizon
//! covers, or the last tenth (fifth, for curves) of the horizon; areas and averages are over
//! the horizon; a time the criterion did not meet within a curve's horizon counts as the
//! horizon's length. The report's header carries the run's marker ([`crate::analysis::report`]).

use std::path::Path;

use crate::analysis::partial::Completeness;
use crate::analysis::report::RunMetrics;
use crate::error::{Error, Result};
use crate::experiment::ExperimentConfig;
use crate::run::rundir::run_dir;

/// Whether `cfg`'s kind has continual-learning metrics ([`crate::experiment::Experiment::no_metrics`]).
pub fn supported(cfg: &ExperimentConfig) -> bool {
    cfg.experiment().no_metrics(&cfg.name).is_none()
}

/// A run directory checked for a report: its config, and whether it holds units' metrics
/// files (see [`check`]).
#[derive(Debug, Clone)]
pub struct Checked {
    dir: std::path::PathBuf,
    cfg: ExperimentConfig,
    has_units: bool,
}

impl Checked {
    /// The run's resolved config.
    pub fn config(&self) -> &ExperimentConfig {
        &self.cfg
    }

    /// The run directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Whether it holds units' metrics files (else only `summary.json`).
    pub fn has_units(&self) -> bool {
        self.has_units
    }
}

/// The reference run directory `cfg`'s `reference` key names, beside `dir`.
pub fn configured_reference(cfg: &ExperimentConfig, dir: &Path) -> Option<std::path::PathBuf> {
    let name = cfg.reference.as_deref()?;
    Some(dir.parent().unwrap_or(Path::new("")).join(name))
}

/// Check that `dir` is a run directory of a kind with continual-learning metrics, without
/// changing anything (so that a bad directory among several is refused before any is
/// refreshed).
pub fn check(dir: &Path) -> Result<Checked> {
    if !dir.is_dir() {
        return Err(Error::Invalid {
            path: dir.to_owned(),
            message: if dir.exists() {
                "not a run directory (not a directory)".into()
            } else {
                "no such run directory".into()
            },
        });
    }
    let cfg = ExperimentConfig::load_run(dir)?;
    if !supported(&cfg) {
        return Err(unsupported(&cfg, dir));
    }
    let has_units = cfg.grid().is_some_and(|g| {
        g.agents
            .iter()
            .any(|(a, _)| cfg.seeds.iter().any(|&s| run_dir(dir, a, s).is_dir()))
    });
    Ok(Checked {
        dir: dir.to_owned(),
        cfg,
        has_units,
    })
}

/// The error for a run directory whose kind has no continual-learning metrics.
fn unsupported(cfg: &ExperimentConfig, dir: &Path) -> Error {
    Error::Invalid {
        path: dir.to_owned(),
        message: cfg
            .experiment()
            .no_metrics(&cfg.name)
            .unwrap_or_else(|| "has no continual-learning metrics".into()),
    }
}

/// The metrics of `dir` from its `summary.json` alone.
pub fn from_summary(cfg: &ExperimentConfig, dir: &Path) -> Result<RunMetrics> {
    let path = dir.join("summary.json");
    if !path.exists() {
        return Err(Error::Invalid {
            path: dir.to_owned(),
            message: "no summary.json and no units' metrics files to make it from".into(),
        });
    }
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let summary: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Invalid {
        path: path.clone(),
        message: e.to_string(),
    })?;
    let mut m = RunMetrics {
        // The config's name, not the directory's: a moved run reports the same bytes.
        run: cfg.name.clone(),
        dir: dir.to_owned(),
        seeds: cfg.seeds.clone(),
        metrics: Vec::new(),
        curves: Vec::new(),
        notes: Vec::new(),
        partial: match summary.get("partial") {
            None => None,
            Some(v) => Some(
                serde_json::from_value::<Completeness>(v.clone()).map_err(|e| Error::Invalid {
                    path: path.clone(),
                    message: format!("partial: {e}"),
                })?,
            ),
        },
    };
    if let Some(c) = &m.partial {
        let out = c.excluded();
        if !out.is_empty() {
            m.notes.push(format!(
                "PARTIAL: left out of every metric: {}",
                out.join(", ")
            ));
        }
    }
    if !supported(cfg) {
        return Err(unsupported(cfg, dir));
    }
    cfg.experiment().metrics(&summary, &path, &mut m)?;
    if cfg.seeds.len() == 1 {
        m.notes
            .push("one seed: every interval has zero width (the numbers are that seed's)".into());
    }
    Ok(m)
}
