//! Partial runs: how far each unit (one agent × one seed) of a run directory got, so that the
//! figures, `summary.json` and `report.*` of an unfinished run say so and measure only what
//! ran (issue 28).
//!
//! ## How far a unit got
//! - **Epoch kinds** (grid world, deep Q): the complete epochs, the rows of its `epochs.csv`
//!   (one is written at the end of each epoch); it is finished when it has them all. A row
//!   written after the last checkpoint (the unit was killed before the next) is data that ran:
//!   `cascade resume` writes it again, identically.
//! - **Step kinds** (continual SAC, policy consolidation, self-play): the environment step at
//!   which its last logged training episode ended; **deep-Q learning curves** (`report.kind =
//!   "curve"`, often one long epoch): the training episodes before its last test episode.
//!   Either is finished when its checkpoint is its final one ([`rundir::read_checkpoint_head`])
//!   and covers the config's length (a unit lengthened by `cascade extend` since is not); a
//!   unit without a checkpoint (archived results keep only the logs) when its logs reach the
//!   last hundredth of its length.
//! - A unit whose logs hold no row and which has no checkpoint is **not started**; a started
//!   unit that is not finished is **partial** (stopped, killed, or running now).
//!
//! ## What is measured on a partial run
//! A unit is *included* when it got somewhere (at least one complete epoch, or one logged
//! episode); units not started, or stopped inside their first epoch, are excluded and named.
//! Every metric of an agent — in `summary.json`'s tables and rankings, and in `report.*` — is
//! computed over its **horizon**: the epochs (or steps) that every included unit of every
//! agent of the same length ran, so that the agents a table compares were measured over the
//! same training. "Final performance" is the last epoch of each goal or task within the
//! horizon (the report's notes say which), or the last evaluation / last tenth of the steps
//! within it. An epoch or step beyond the horizon is never counted as "criterion never met",
//! nor as zero; within it, a time that is missing is one the criterion really missed.
//! Figures draw everything that ran (each point the mean over the seeds that ran it).
//!
//! ## How it is shown
//! A partial run's `summary.json` gets a `partial` field ([`Completeness`]: every unit's
//! `done` / `total` and state, the agents' horizons, and the [`Completeness::marker`] line);
//! its figures' titles start with "PARTIAL RUN" and their note line carries the marker; its
//! `report.*` carry the marker in the header (`report.json` and `report.csv` as structured
//! fields / rows). A finished run has none of these: its outputs are byte for byte those of
//! a finished run before this module existed.

use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::analysis::plot::{Series, thousands};
use crate::error::Result;
use crate::run::rundir;

/// The checkpoint's file name in every unit's directory.
const CHECKPOINT: &str = "checkpoint.safetensors";

/// Unfinished units the marker names one by one; with more, it summarises them.
const NAMED_UNITS: usize = 3;

/// Where a unit stands, as far as its data shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnitState {
    /// No row in its logs and no checkpoint.
    NotStarted,
    /// Started, not finished.
    Partial,
    /// Ran to its end.
    Finished,
}

/// What a unit's progress counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Counts {
    /// Complete epochs (rows of `epochs.csv`).
    Epochs,
    /// Environment steps (the end of the last logged episode).
    Steps,
    /// Training episodes (before the last test episode).
    Episodes,
}

impl Counts {
    /// `"epochs"` or `"steps"`.
    pub fn name(self) -> &'static str {
        match self {
            Counts::Epochs => "epochs",
            Counts::Steps => "steps",
            Counts::Episodes => "episodes",
        }
    }
}

/// How far one unit got.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitProgress {
    /// `<agent>/seed_<seed>`.
    pub unit: String,
    /// Agent name.
    pub agent: String,
    /// Seed.
    pub seed: u64,
    /// Epochs or steps done (its data's extent).
    pub done: u64,
    /// Epochs or steps in all.
    pub total: u64,
    /// Not started, partial or finished.
    pub state: UnitState,
}

impl UnitProgress {
    /// Whether its data enters the metrics: started, with at least one epoch or step.
    pub fn included(&self) -> bool {
        self.state != UnitState::NotStarted && self.done > 0
    }
}

/// One agent's horizon: what every included unit of the agents of its length ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Horizon {
    /// Agent name.
    pub agent: String,
    /// Epochs or steps every included unit of its length ran (0: no unit is included).
    pub done: u64,
    /// The agent's length in epochs or steps.
    pub total: u64,
    /// Its included seeds (the others are not started or have no complete epoch).
    pub seeds: Vec<u64>,
}

/// A run directory that is not finished: `summary.json`'s `partial` field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Completeness {
    /// The line figures and reports show, e.g. `PARTIAL: control/seed_3 2 of 4 epochs`.
    pub marker: String,
    /// What `done` and `total` count: `epochs` or `steps`.
    pub counts: String,
    /// Every unit, in the grid's order (agent-major).
    pub units: Vec<UnitProgress>,
    /// Per agent, in the config's order.
    pub horizons: Vec<Horizon>,
}

impl Completeness {
    /// The completeness of a grid whose units got as far as `units` say (in the grid's
    /// order); `None` when every unit finished.
    pub fn of(counts: Counts, units: Vec<UnitProgress>) -> Option<Self> {
        if units.iter().all(|u| u.state == UnitState::Finished) {
            return None;
        }
        let mut agents: Vec<(&str, u64)> = Vec::new();
        for u in &units {
            if !agents.iter().any(|a| a.0 == u.agent) {
                agents.push((&u.agent, u.total));
            }
        }
        let horizons = agents
            .iter()
            .map(|&(agent, total)| {
                let done = units
                    .iter()
                    .filter(|u| u.total == total && u.included())
                    .map(|u| u.done.min(total))
                    .min()
                    .unwrap_or(0);
                Horizon {
                    agent: agent.to_string(),
                    done,
                    total,
                    seeds: units
                        .iter()
                        .filter(|u| u.agent == agent && u.included())
                        .map(|u| u.seed)
                        .collect(),
                }
            })
            .collect();
        Some(Self {
            marker: marker(counts.name(), &units),
            counts: counts.name().to_string(),
            units,
            horizons,
        })
    }

    /// The horizon of `agent`.
    pub fn horizon(&self, agent: &str) -> Option<&Horizon> {
        self.horizons.iter().find(|h| h.agent == agent)
    }

    /// Whether `agent`'s unit of `seed` enters the metrics.
    pub fn included(&self, agent: &str, seed: u64) -> bool {
        self.horizon(agent).is_some_and(|h| h.seeds.contains(&seed))
    }

    /// The units whose data is left out of the metrics (not started, or started without a
    /// complete epoch / a logged point yet), as `unit (why)`.
    pub fn excluded(&self) -> Vec<String> {
        self.units
            .iter()
            .filter(|u| !u.included())
            .map(|u| match u.state {
                UnitState::NotStarted => format!("{} (not started)", u.unit),
                _ if self.counts == "epochs" => format!("{} (no complete epoch)", u.unit),
                _ => format!("{} (nothing logged yet)", u.unit),
            })
            .collect()
    }
}

/// `n` in the counts' unit: `2 of 4 epochs`, `1,024 of 2,560 steps`.
fn of_total(done: u64, total: u64, counts: &str) -> String {
    format!("{} of {} {counts}", thousands(done), thousands(total))
}

/// The marker line: each unfinished unit with its progress when there are at most
/// [`NAMED_UNITS`], else a count by state with the range of progress.
fn marker(counts: &str, units: &[UnitProgress]) -> String {
    let open: Vec<&UnitProgress> = units
        .iter()
        .filter(|u| u.state != UnitState::Finished)
        .collect();
    let finished = units.len() - open.len();
    let rest = match finished {
        0 => String::new(),
        1 => "; the other unit finished".to_string(),
        n => format!("; the other {n} units finished"),
    };
    if open.len() <= NAMED_UNITS {
        let named: Vec<String> = open
            .iter()
            .map(|u| match u.state {
                UnitState::NotStarted => format!("{} not started", u.unit),
                _ => format!("{} {}", u.unit, of_total(u.done, u.total, counts)),
            })
            .collect();
        return format!("PARTIAL: {}{rest}", named.join(", "));
    }
    let started: Vec<&&UnitProgress> = open
        .iter()
        .filter(|u| u.state != UnitState::NotStarted)
        .collect();
    let not_started = open.len() - started.len();
    let mut parts = Vec::new();
    if !started.is_empty() {
        let lo = started.iter().map(|u| u.done).min().unwrap_or(0);
        let hi = started.iter().map(|u| u.done).max().unwrap_or(0);
        let total = started[0].total;
        let range = if lo == hi {
            thousands(lo)
        } else {
            format!("{}–{}", thousands(lo), thousands(hi))
        };
        parts.push(if started.iter().all(|u| u.total == total) {
            format!(
                "{} stopped at {range} of {} {counts}",
                started.len(),
                thousands(total)
            )
        } else {
            format!("{} stopped at {range} {counts}", started.len())
        });
    }
    if not_started > 0 {
        parts.push(format!("{not_started} not started"));
    }
    format!(
        "PARTIAL: {} of {} units unfinished ({}){rest}",
        open.len(),
        units.len(),
        parts.join(", ")
    )
}

/// A figure title of a run that `c` says is partial ("PARTIAL RUN — " first).
pub fn title(c: Option<&Completeness>, title: String) -> String {
    match c {
        Some(_) => format!("PARTIAL RUN — {title}"),
        None => title,
    }
}

/// A figure's note line with the marker of a partial run first.
pub fn note(c: Option<&Completeness>, note: Option<String>) -> Option<String> {
    match (c, note) {
        (Some(c), Some(n)) => Some(format!("{} · {n}", c.marker)),
        (Some(c), None) => Some(c.marker.clone()),
        (None, n) => n,
    }
}

/// [`note`] of the present `parts`, joined by ` · ` (a figure's own note, its scale note).
pub fn notes(
    c: Option<&Completeness>,
    parts: impl IntoIterator<Item = Option<String>>,
) -> Option<String> {
    let joined = parts
        .into_iter()
        .flatten()
        .reduce(|a, b| format!("{a} · {b}"));
    note(c, joined)
}

/// `s`, or where it has no point (an agent none of whose units has data yet) a placeholder
/// that draws nothing but keeps the agent's legend entry and colour: `label (no data yet)`.
pub fn drawable(s: Series) -> Series {
    if !s.x.is_empty() && s.x.len() == s.y.len() {
        return s;
    }
    Series {
        label: format!("{} (no data yet)", s.label),
        x: vec![0.0],
        y: vec![f64::NAN],
        err: None,
    }
}

/// Whether the log at `path` holds a row after its header (reads its first block only).
pub fn has_rows(path: &Path) -> bool {
    let Ok(mut f) = std::fs::File::open(path) else {
        return false;
    };
    let mut buf = [0u8; 4096];
    let mut seen = Vec::new();
    while let Ok(n) = f.read(&mut buf) {
        if n == 0 {
            break;
        }
        seen.extend_from_slice(&buf[..n]);
        if let Some(i) = seen.iter().position(|&b| b == b'\n') {
            return seen.len() > i + 1;
        }
    }
    false
}

/// [`unit()`] of a step kind (continual SAC, policy consolidation, self-play), whose progress
/// is in its episodes log alone.
pub fn step_unit(
    dir: &Path,
    agent: &str,
    seed: u64,
    logged: Option<u64>,
    total: u64,
) -> Result<UnitProgress> {
    unit(dir, agent, seed, Counts::Steps, logged, None, total)
}

/// How far the unit of `agent` and `seed` in `dir` got. `logged`: its progress by the log
/// its figures read (complete epochs, or the step its last logged episode ended at), `None`
/// where that log does not exist; `other_log`: a log whose rows also show that it started
/// (the episodes of an epoch kind); `total`: its length.
pub fn unit(
    dir: &Path,
    agent: &str,
    seed: u64,
    counts: Counts,
    logged: Option<u64>,
    other_log: Option<&Path>,
    total: u64,
) -> Result<UnitProgress> {
    let done = logged.unwrap_or(0);
    let finished = match counts {
        Counts::Epochs => done >= total,
        Counts::Steps | Counts::Episodes => {
            match rundir::read_checkpoint_head(&dir.join(CHECKPOINT))? {
                Some(h) => {
                    let at = h
                        .stamp
                        .as_ref()
                        .and_then(|s| s.progress.as_ref())
                        .map(|p| p.done)
                        .or(h.done);
                    h.finished && at.is_none_or(|d| d >= total)
                }
                // An archived unit (committed results keep the logs and drop the checkpoint):
                // finished if its logs reach the last hundredth of its length, which a unit
                // killed before its first checkpoint does not.
                None => done as f64 >= 0.99 * total as f64,
            }
        }
    };
    let started = done > 0 || dir.join(CHECKPOINT).exists() || other_log.is_some_and(has_rows);
    let state = if finished {
        UnitState::Finished
    } else if started {
        UnitState::Partial
    } else {
        UnitState::NotStarted
    };
    Ok(UnitProgress {
        unit: format!("{agent}/seed_{seed}"),
        agent: agent.to_string(),
        seed,
        done: if finished { total } else { done },
        total,
        state,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn u(agent: &str, seed: u64, done: u64, total: u64, state: UnitState) -> UnitProgress {
        UnitProgress {
            unit: format!("{agent}/seed_{seed}"),
            agent: agent.into(),
            seed,
            done,
            total,
            state,
        }
    }

    #[test]
    fn a_finished_grid_has_no_completeness() {
        let units = vec![u("a", 0, 4, 4, UnitState::Finished)];
        assert_eq!(Completeness::of(Counts::Epochs, units), None);
    }

    #[test]
    fn the_horizon_is_what_every_included_unit_of_the_same_length_ran() {
        let units = vec![
            u("a", 0, 4, 4, UnitState::Finished),
            u("a", 1, 2, 4, UnitState::Partial),
            u("b", 0, 3, 4, UnitState::Partial),
            u("b", 1, 0, 4, UnitState::NotStarted),
            u("c", 0, 1, 8, UnitState::Partial),
        ];
        let c = Completeness::of(Counts::Epochs, units).unwrap();
        let h = |a: &str| c.horizon(a).unwrap().clone();
        assert_eq!((h("a").done, h("a").seeds), (2, vec![0, 1]));
        assert_eq!((h("b").done, h("b").seeds), (2, vec![0]));
        // Another length: its own horizon.
        assert_eq!(h("c").done, 1);
        assert!(!c.included("b", 1) && c.included("b", 0));
        assert_eq!(c.excluded(), ["b/seed_1 (not started)"]);
        // Four unfinished units: the compact form.
        assert_eq!(
            c.marker,
            "PARTIAL: 4 of 5 units unfinished (3 stopped at 1–3 epochs, 1 not started); the \
             other unit finished"
        );
    }

    #[test]
    fn the_marker_names_a_few_units_with_their_progress() {
        let units = vec![
            u("control", 3, 2, 4, UnitState::Partial),
            u("control", 4, 4, 4, UnitState::Finished),
            u("bf", 3, 0, 4, UnitState::NotStarted),
        ];
        let c = Completeness::of(Counts::Epochs, units).unwrap();
        assert_eq!(
            c.marker,
            "PARTIAL: control/seed_3 2 of 4 epochs, bf/seed_3 not started; the other unit \
             finished"
        );
        let steps = vec![u("pc", 3, 1024, 2560, UnitState::Partial)];
        let c = Completeness::of(Counts::Steps, steps).unwrap();
        assert_eq!(c.marker, "PARTIAL: pc/seed_3 1,024 of 2,560 steps");
        assert_eq!(
            note(Some(&c), Some("REDUCED SCALE".into())).unwrap(),
            "PARTIAL: pc/seed_3 1,024 of 2,560 steps · REDUCED SCALE"
        );
        assert_eq!(title(None, "t".into()), "t");
    }

    #[test]
    fn rows_after_the_header_show_a_start() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.csv");
        assert!(!has_rows(&p));
        std::fs::write(&p, "a,b\n").unwrap();
        assert!(!has_rows(&p));
        std::fs::write(&p, "a,b\n1,2\n").unwrap();
        assert!(has_rows(&p));
    }
}
