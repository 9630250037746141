//! `cascade status <run dir>`: where every unit of a run directory stands — steps (or
//! episodes) done of its total, finished / running / stopped / damaged / not started, when
//! its last checkpoint was taken — and the grid's overall progress and ETA, however the
//! directory was run (one process, `--shard`s on several machines, a scheduler's job array).
//!
//! Everything comes from the directory itself: each checkpoint's stamp (progress, time, rate:
//! [`rundir::Progress`]) and each unit's lock file (held: running, with the holder's pid and
//! host). Every checkpoint is read whole and checked as `cascade resume` checks it
//! ([`rundir::read_checkpoint_head`]: its checksum over every byte, its header, that its
//! tensors are all there): one that fails is shown as `damaged`, with the reason, since
//! `resume` would refuse it. Checkpoints of versions before stamps show their progress from
//! the run state's `step` or `episode` field where they have one.

use std::path::Path;

use crate::analysis::plot::thousands;
use crate::error::{Error, Result};
use crate::run::LOCK_FILE;
use crate::run::rundir::{self, Lock, run_dir};

/// Where one unit stands.
#[derive(Debug, Clone, PartialEq)]
pub enum State {
    /// No checkpoint yet (and no process on it).
    NotStarted,
    /// A process holds the unit's lock (the holder, as `pid N on host H`).
    Running(String),
    /// Checkpointed part-way and nobody is running it: `cascade resume` continues it.
    Stopped,
    /// Its last checkpoint is its final one.
    Finished,
    /// Its checkpoint fails the check `cascade resume` makes (bad checksum, truncated,
    /// unparsable), and nobody is running it: why, in one line.
    Damaged(String),
}

/// One unit's line of the report.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitStatus {
    /// `<agent>/seed_<seed>`.
    pub unit: String,
    /// Steps or episodes in all.
    pub total: u64,
    /// Steps or episodes done at the last checkpoint, if known.
    pub done: Option<u64>,
    /// Finished, running, stopped, damaged or not started.
    pub state: State,
    /// When the last checkpoint was taken (seconds since the Unix epoch), if known.
    pub checkpoint_time: Option<u64>,
    /// Steps or episodes per second just before the last checkpoint, if recorded.
    pub rate: Option<f64>,
}

/// Every unit of the run directory `root`, in the grid's order, and what they count.
pub fn units(root: &Path) -> Result<(Vec<UnitStatus>, &'static str)> {
    let cfg = crate::experiment::ExperimentConfig::load_run(root)?;
    let grid = cfg.grid().ok_or_else(|| Error::Invalid {
        path: root.to_owned(),
        message: "this experiment has no agent × seed grid (it is computed by `cascade plot`)"
            .into(),
    })?;
    // A finished unit short of its total was lengthened since (`cascade extend`): it will
    // resume, so it counts as stopped.
    let growable = !cfg.growable_lengths().is_empty();
    let mut out = Vec::new();
    for (agent, total) in &grid.agents {
        for &seed in &cfg.seeds {
            let dir = run_dir(root, agent, seed);
            let unit = format!("{agent}/seed_{seed}");
            let (head, damage) =
                match rundir::read_checkpoint_head(&dir.join("checkpoint.safetensors")) {
                    Ok(head) => (head, None),
                    Err(Error::Invalid { message, .. }) => (None, Some(message)),
                    Err(e) => (None, Some(e.to_string())),
                };
            let holder = Lock::holder(&dir.join(LOCK_FILE));
            let (mut done, mut time, mut rate, mut finished) = (None, None, None, false);
            if let Some(h) = &head {
                finished = h.finished;
                done = h.done;
                if let Some(p) = h.stamp.as_ref().and_then(|s| s.progress.as_ref()) {
                    (done, time, rate) = (Some(p.done), Some(p.unix_time), Some(p.rate));
                }
                time = time.or(h.modified);
            }
            let state = match (holder, &head) {
                (Some(h), _) => State::Running(h),
                (None, None) => damage.map_or(State::NotStarted, State::Damaged),
                (None, Some(_)) if finished && !(growable && done.is_some_and(|d| d < *total)) => {
                    State::Finished
                }
                (None, Some(_)) => State::Stopped,
            };
            out.push(UnitStatus {
                unit,
                total: *total,
                done,
                state,
                checkpoint_time: time,
                rate,
            });
        }
    }
    Ok((out, grid.counts))
}

/// The same as JSON (`cascade status --json`): `{"run", "counts", "units": [{"unit", "total",
/// "done", "state" ("not_started" | "running" | "stopped" | "finished" | "damaged"), "holder"
/// (running: `pid N on host H`), "reason" (damaged: why), "checkpoint_time" (Unix seconds),
/// "rate" (per second)}]}`, absent values as `null`.
pub fn json(name: &str, units: &[UnitStatus], counts: &str) -> serde_json::Value {
    let units: Vec<serde_json::Value> = units
        .iter()
        .map(|u| {
            let (state, holder, reason) = match &u.state {
                State::NotStarted => ("not_started", None, None),
                State::Running(h) => ("running", Some(h.as_str()), None),
                State::Stopped => ("stopped", None, None),
                State::Finished => ("finished", None, None),
                State::Damaged(why) => ("damaged", None, Some(why.as_str())),
            };
            serde_json::json!({
                "unit": u.unit,
                "total": u.total,
                "done": u.done,
                "state": state,
                "holder": holder,
                "reason": reason,
                "checkpoint_time": u.checkpoint_time,
                "rate": u.rate,
            })
        })
        .collect();
    serde_json::json!({ "run": name, "counts": counts, "units": units })
}

/// The report `cascade status` prints: one line per unit, then the grid's totals and ETA
/// (remaining work over the summed recent rates of the running units), relative to `now`
/// (seconds since the Unix epoch).
pub fn report(name: &str, units: &[UnitStatus], counts: &str, now: u64) -> String {
    let width = units.iter().map(|u| u.unit.len()).max().unwrap_or(4).max(4);
    let mut out = format!("{name}: {} units\n", units.len());
    out.push_str(&format!(
        "{:width$}  {:>34}  {:<10}  last checkpoint\n",
        "unit",
        format!("{counts} done / total"),
        "state"
    ));
    let (mut done_all, mut total_all, mut left, mut rate_all) = (0u64, 0u64, 0u64, 0.0);
    let mut by_state = [0usize; 5];
    for u in units {
        let done = if u.state == State::Finished {
            u.done.unwrap_or(u.total).max(u.total)
        } else {
            u.done.unwrap_or(0)
        };
        done_all = done_all.saturating_add(done.min(u.total));
        total_all = total_all.saturating_add(u.total);
        let progress = match (u.done, &u.state) {
            (None, State::NotStarted) => "—".to_string(),
            (None, _) => "?".to_string(),
            (Some(d), _) => format!(
                "{} / {} ({:.1} %)",
                thousands(d),
                thousands(u.total),
                100.0 * d as f64 / u.total.max(1) as f64
            ),
        };
        let (state, k) = match &u.state {
            State::NotStarted => ("not started".to_string(), 0),
            State::Running(h) => (format!("running ({h})"), 1),
            State::Stopped => ("stopped".to_string(), 2),
            State::Finished => ("finished".to_string(), 3),
            State::Damaged(_) => ("damaged".to_string(), 4),
        };
        by_state[k] += 1;
        if u.state != State::Finished {
            left = left.saturating_add(u.total.saturating_sub(done));
        }
        if let (State::Running(_), Some(r)) = (&u.state, u.rate) {
            rate_all += r;
        }
        let when = match (&u.state, u.checkpoint_time) {
            (State::Damaged(why), _) => why.clone(),
            (_, None) => String::new(),
            (_, Some(t)) => {
                let rate = u
                    .rate
                    .filter(|_| matches!(u.state, State::Running(_)))
                    .map(|r| format!(", {} {counts}/s", thousands(r.round() as u64)))
                    .unwrap_or_default();
                format!("{}{rate}", ago(now.saturating_sub(t)))
            }
        };
        out.push_str(&format!(
            "{:width$}  {progress:>34}  {state:<10}  {when}\n",
            u.unit
        ));
    }
    let eta = if by_state[3] == units.len() {
        "done".to_string()
    } else if rate_all > 0.0 {
        format!(
            "ETA {} at the running units' recent rates",
            duration(left as f64 / rate_all)
        )
    } else if by_state[1] > 0 {
        "no ETA yet: the running units have not checkpointed in this process".to_string()
    } else {
        "no ETA: nothing is running".to_string()
    };
    // Damaged units are counted only where there are any, so the line reads as before.
    let damaged = match by_state[4] {
        0 => String::new(),
        n => format!(", {n} damaged"),
    };
    out.push_str(&format!(
        "overall: {} finished, {} running, {} stopped{damaged}, {} not started; {} of {} \
         {counts} ({:.1} %); {eta}\n",
        by_state[3],
        by_state[1],
        by_state[2],
        by_state[0],
        thousands(done_all),
        thousands(total_all),
        100.0 * done_all as f64 / total_all.max(1) as f64
    ));
    out
}

/// A time span in the largest sensible unit (`42 s`, `7 min`, `3.2 h`, `2.1 days`).
fn duration(secs: f64) -> String {
    if secs < 90.0 {
        format!("{secs:.0} s")
    } else if secs < 5400.0 {
        format!("{:.0} min", secs / 60.0)
    } else if secs < 172_800.0 {
        format!("{:.1} h", secs / 3600.0)
    } else {
        format!("{:.1} days", secs / 86_400.0)
    }
}

fn ago(secs: u64) -> String {
    format!("{} ago", duration(secs as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(name: &str, done: Option<u64>, state: State, rate: Option<f64>) -> UnitStatus {
        UnitStatus {
            unit: name.into(),
            total: 1000,
            done,
            state,
            checkpoint_time: done.map(|_| 100),
            rate,
        }
    }

    #[test]
    fn the_report_counts_states_and_projects_the_remaining_work_at_the_running_rates() {
        let units = [
            unit("a/seed_0", Some(1000), State::Finished, Some(9.0)),
            unit(
                "b/seed_0",
                Some(400),
                State::Running("pid 7 on host h".into()),
                Some(10.0),
            ),
            unit("c/seed_0", Some(200), State::Stopped, Some(5.0)),
            unit("d/seed_0", None, State::NotStarted, None),
        ];
        let text = report("grid", &units, "steps", 160);
        assert!(text.contains("400 / 1,000 (40.0 %)"), "{text}");
        assert!(text.contains("running (pid 7 on host h)"), "{text}");
        assert!(text.contains("60 s ago, 10 steps/s"), "{text}");
        // 600 + 800 + 1000 left at 10 steps/s (only the running unit's rate counts).
        assert!(text.contains("ETA 4 min"), "{text}");
        assert!(
            text.contains(
                "1 finished, 1 running, 1 stopped, 1 not started; 1,600 of 4,000 steps (40.0 %)"
            ),
            "{text}"
        );
        let idle = report("grid", &units[2..], "steps", 160);
        assert!(idle.contains("no ETA: nothing is running"), "{idle}");
        let fresh = [unit("b/seed_0", None, State::Running("pid 7".into()), None)];
        let fresh = report("grid", &fresh, "steps", 160);
        assert!(fresh.contains("no ETA yet"), "{fresh}");
        assert!(report("grid", &units[..1], "steps", 160).contains("; done"));
    }

    #[test]
    fn a_damaged_unit_is_shown_with_its_reason_and_counted() {
        let why = "damaged checkpoint: truncated: its tensors take 96 bytes after the header, 40 are there";
        let units = [
            unit("a/seed_0", Some(1000), State::Finished, None),
            unit("b/seed_0", None, State::Damaged(why.into()), None),
        ];
        let text = report("grid", &units, "steps", 160);
        let line = text.lines().find(|l| l.starts_with("b/seed_0")).unwrap();
        assert!(line.contains("damaged") && line.contains(why), "{line}");
        assert!(
            text.contains("1 finished, 0 running, 0 stopped, 1 damaged, 0 not started"),
            "{text}"
        );
        assert!(!text.contains("; done"), "{text}");
        let j = json("grid", &units, "steps");
        assert_eq!(j["units"][1]["state"], "damaged");
        assert_eq!(j["units"][1]["reason"], why);
        assert_eq!(j["units"][0]["reason"], serde_json::Value::Null);
        // Without damaged units the line reads as it always has.
        let fine = report("grid", &units[..1], "steps", 160);
        assert!(
            fine.contains("1 finished, 0 running, 0 stopped, 0 not started"),
            "{fine}"
        );
    }

    #[test]
    fn numbers_read_as_people_write_them() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(20_000_768), "20,000,768");
        assert_eq!(duration(42.0), "42 s");
        assert_eq!(duration(600.0), "10 min");
        assert_eq!(duration(7200.0), "2.0 h");
        assert_eq!(duration(3.0 * 86_400.0), "3.0 days");
    }
}
