//! The skeleton every experiment's `run_one` shares: open or resume one unit's logs (one
//! agent, one seed), checkpoint them on a cadence with the agent's tensors, count progress and
//! stop on request.
//!
//! What it does not do is the experiment: the loop itself (episodes, steps, rollouts), what a
//! row holds, when to evaluate, and what the agent's state and tensors are stay in the
//! experiment's `run_one`, which reads top to bottom as a CleanRL script does. A unit's files
//! are any number of named CSV logs, one TensorBoard event file and one checkpoint
//! ([`Layout`]); the experiment's own serde state records how long each log was at the last
//! checkpoint through [`Resumable`], so resuming cuts them back to those lengths and the
//! state's JSON keeps the experiment's own field names.
//!
//! Nothing here assumes episodes: the unit of progress (the bar's position), of `stop_after`
//! (see [`Unit::stop_now`]) and of the checkpoint cadence (see [`crossed`]) is whatever the
//! caller counts.
//!
//! # Example
//! A step-based loop (collect a rollout, then one update) with two logs:
//! ```
//! use std::path::Path;
//! use cascade_rl::error::Result;
//! use cascade_rl::run::rundir::{RunControl, Tensor};
//! use cascade_rl::run::runloop::{self, Layout, Marks, Resumable, Start, Unit};
//! use serde::{Deserialize, Serialize};
//!
//! const LAYOUT: Layout<2> = Layout {
//!     logs: [
//!         ("episodes.csv", &["episode", "step", "return"]),
//!         ("updates.csv", &["update", "step", "loss"]),
//!     ],
//!     tb_dir: "tb",
//!     checkpoint: "checkpoint.safetensors",
//! };
//! const EPISODES: usize = 0;
//! const UPDATES: usize = 1;
//!
//! #[derive(Serialize, Deserialize)]
//! struct State {
//!     step: u64,
//!     update: u64,
//!     episode: u64,
//!     episodes_len: u64,
//!     updates_len: u64,
//!     tb_path: String,
//!     tb_len: u64,
//!     finished: bool,
//! }
//!
//! impl Resumable<2> for State {
//!     fn marks(&mut self) -> Marks<'_, 2> {
//!         Marks {
//!             csv_lens: [&mut self.episodes_len, &mut self.updates_len],
//!             tb_path: &mut self.tb_path,
//!             tb_len: &mut self.tb_len,
//!             finished: &mut self.finished,
//!             done: self.update,
//!         }
//!     }
//! }
//!
//! fn run_one(dir: &Path, ctl: &RunControl, total_updates: u64) -> Result<u64> {
//!     let mut weights = vec![0.0f32; 8]; // the agent
//!     let (mut st, mut unit) = match Unit::start::<State>(dir, &LAYOUT, ctl)? {
//!         Start::Finished => return Ok(0),
//!         Start::Resume(mut ck) => {
//!             weights.copy_from_slice(&ck.f32s["weights"]);
//!             let unit = Unit::resume(dir, &LAYOUT, ctl, &mut ck.state)?;
//!             (ck.state, unit)
//!         }
//!         Start::Fresh => {
//!             let unit = Unit::create(dir, &LAYOUT, ctl)?;
//!             let st = State {
//!                 step: 0, update: 0, episode: 0, episodes_len: 0, updates_len: 0,
//!                 tb_path: unit.tb_path(), tb_len: 0, finished: false,
//!             };
//!             (st, unit)
//!         }
//!     };
//!     unit.progress(st.step);
//!     let mut steps_this_call = 0;
//!     while st.update < total_updates {
//!         // Collect a rollout (act, step, store); one row per finished episode.
//!         let rollout_start = st.step;
//!         for _ in 0..2048 {
//!             st.step += 1;
//!             let (done, ret) = (st.step % 200 == 0, -1.0);
//!             if done {
//!                 let row = [st.episode as f64, st.step as f64, ret];
//!                 unit.logs[EPISODES].row(&row.map(Some))?;
//!                 st.episode += 1;
//!             }
//!         }
//!         steps_this_call += 2048;
//!         // One update of the agent, then its diagnostics.
//!         st.update += 1;
//!         unit.logs[UPDATES].row(&[Some(st.update as f64), Some(st.step as f64), Some(0.0)])?;
//!         unit.tb.add_scalar("train/loss", 0.0, st.step as i64)?;
//!         if runloop::crossed(10_000, rollout_start, st.step) {
//!             // evaluate; log its rows
//!         }
//!         let finished = st.update == total_updates;
//!         // SIGINT / SIGTERM: checkpoint here, where the cadence could, then return.
//!         let interrupted = unit.interrupted();
//!         if finished || interrupted || runloop::crossed(10, st.update - 1, st.update) {
//!             unit.checkpoint(&mut st, finished, &[("weights", Tensor::F32(&weights))])?;
//!         }
//!         unit.progress(2048);
//!         if interrupted || unit.stop_now(finished) {
//!             break;
//!         }
//!     }
//!     Ok(steps_this_call)
//! }
//!
//! // Stopped after 15 updates (the checkpoint at 10 kept), then resumed to the end.
//! # let dir = tempfile::tempdir().unwrap();
//! # let dir = dir.path();
//! let ctl = RunControl { stop_after: Some(15), ..Default::default() };
//! assert_eq!(run_one(dir, &ctl, 20)?, 15 * 2048);
//! assert_eq!(run_one(dir, &ctl, 20)?, 10 * 2048);
//! assert_eq!(run_one(dir, &ctl, 20)?, 0);
//! # Ok::<(), cascade_rl::error::Error>(())
//! ```

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{Error, Result};
use crate::run::interrupt;
use crate::run::rundir::{self, Covered, CsvLog, Loaded, Progress, RunControl, Stamp, Tensor};
use crate::run::tensorboard::EventWriter;

/// The files of one unit's run directory: `N` CSV logs, a TensorBoard directory and a
/// checkpoint, named relative to the directory.
#[derive(Debug, Clone, Copy)]
pub struct Layout<const N: usize> {
    /// Each log's file name and header, in the order of [`Unit::logs`] and
    /// [`Marks::csv_lens`].
    pub logs: [(&'static str, &'static [&'static str]); N],
    /// The directory of the TensorBoard event file.
    pub tb_dir: &'static str,
    /// The checkpoint's file name.
    pub checkpoint: &'static str,
}

/// How a unit starts, from its checkpoint (see [`Unit::start`]).
#[derive(Debug)]
pub enum Start<S> {
    /// The checkpoint says the run finished: there is nothing to do.
    Finished,
    /// A checkpoint to restore the agent from; then [`Unit::resume`] with its state.
    Resume(Box<Loaded<S>>),
    /// No checkpoint: build a fresh state after [`Unit::create`].
    Fresh,
}

/// Where an experiment's checkpoint state records what the skeleton needs to resume its
/// logs: borrowed from the state's own fields, so its JSON keeps their names.
#[derive(Debug)]
pub struct Marks<'a, const N: usize> {
    /// Each log's length in bytes at the checkpoint, in the order of [`Layout::logs`].
    pub csv_lens: [&'a mut u64; N],
    /// The TensorBoard event file (set once, when the run starts), relative to the unit's
    /// directory (`tb/events.out.tfevents.…`), so the run directory can be moved or resumed
    /// from any working directory. A path recorded by an older version (absolute, or
    /// relative to the working directory it ran in) is read as the file of that name in the
    /// unit's [`Layout::tb_dir`], and rewritten in the relative form.
    pub tb_path: &'a mut String,
    /// The event file's length in bytes at the checkpoint.
    pub tb_len: &'a mut u64,
    /// Whether the checkpoint is the run's last.
    pub finished: &'a mut bool,
    /// Progress so far, in the unit the loop counts (steps, episodes): recorded in the
    /// checkpoint's stamp for `cascade status`.
    pub done: u64,
}

/// An experiment's checkpoint state (its own serde struct), with `N` logs.
pub trait Resumable<const N: usize>: Serialize + DeserializeOwned {
    /// The fields that hold the logs' lengths, the event file and the finished flag.
    fn marks(&mut self) -> Marks<'_, N>;
}

impl<const N: usize> Layout<N> {
    /// The checkpoint's path in `dir`.
    pub fn checkpoint_path(&self, dir: &Path) -> PathBuf {
        dir.join(self.checkpoint)
    }
}

/// One unit's open logs and TensorBoard writer, its checkpoint, and this invocation's
/// progress and stop request.
#[derive(Debug)]
pub struct Unit<const N: usize> {
    /// The CSV logs, in the order of [`Layout::logs`].
    pub logs: [CsvLog; N],
    /// The TensorBoard event file.
    pub tb: EventWriter,
    tb_rel: String,
    dir: PathBuf,
    checkpoint: PathBuf,
    ctl: RunControl,
    stops_counted: u64,
    /// Progress and time at the previous checkpoint of this process (or its start).
    since: (u64, std::time::Instant),
}

impl<const N: usize> Unit<N> {
    /// Read the checkpoint in `dir`, if any, and say how the unit starts. A damaged
    /// checkpoint (its checksum does not match, it is truncated or does not parse:
    /// [`rundir::load`]) is refused before anything in it is used, in one line naming the
    /// unit and the file. A checkpoint stamped with another identity than `ctl.identity` (another unit, other settings,
    /// another version: [`rundir::Identity::mismatch`]) is refused, and so is one whose logs are
    /// shorter than it recorded or whose recorded prefixes have changed (checksums): one line
    /// naming what differs. Nothing is opened yet, so a refusal (here or by the agent) leaves
    /// every file untouched. A checkpoint without a stamp (written before stamps existed) is
    /// accepted unchecked. A finished unit whose run has been lengthened since
    /// ([`rundir::Identity::lengthened_since`]) and is short of its new goal resumes; its
    /// state still says `finished`, so the experiment can tell and tidy what its end wrote.
    pub fn start<S: Resumable<N>>(
        dir: &Path,
        layout: &Layout<N>,
        ctl: &RunControl,
    ) -> Result<Start<S>> {
        let path = layout.checkpoint_path(dir);
        let loaded = rundir::load_checkpoint::<S>(&path).map_err(|e| match e {
            Error::Invalid { path, message } => Error::Invalid {
                path,
                message: match &ctl.identity {
                    Some(id) => format!("unit {}: {message}; not resuming", id.unit),
                    None => format!("{message}; not resuming"),
                },
            },
            e => e,
        })?;
        let Some(mut ck) = loaded else {
            return Ok(Start::Fresh);
        };
        let mut lengthened = false;
        if let Some(stamp) = &ck.stamp {
            stamp.check(dir, &path, ctl.identity.as_ref())?;
            lengthened = ctl
                .identity
                .as_ref()
                .is_some_and(|want| want.lengthened_since(&stamp.identity));
        }
        let marks = ck.state.marks();
        let more = lengthened && ctl.goal.is_some_and(|g| marks.done < g.total);
        Ok(if *marks.finished && !more {
            Start::Finished
        } else {
            Start::Resume(Box::new(ck))
        })
    }

    /// Start a fresh unit in `dir`: create (or overwrite) the logs with their headers and a
    /// new event file.
    pub fn create(dir: &Path, layout: &Layout<N>, ctl: &RunControl) -> Result<Self> {
        let logs = try_array(&layout.logs, |(name, header)| {
            CsvLog::create(&dir.join(name), header)
        })?;
        let tb = EventWriter::create(&dir.join(layout.tb_dir))?;
        Ok(Self::new(logs, tb, dir, layout, ctl))
    }

    /// Resume a unit in `dir` from its checkpoint's `state`: cut the logs and the event file
    /// back to their lengths at the checkpoint and reopen them for appending. Any of them
    /// shorter than its recorded length is an error naming it and both lengths, and then no
    /// file is changed.
    pub fn resume<S: Resumable<N>>(
        dir: &Path,
        layout: &Layout<N>,
        ctl: &RunControl,
        state: &mut S,
    ) -> Result<Self> {
        let marks = state.marks();
        let rel = tb_relative(layout, Path::new(marks.tb_path.as_str()))?;
        // Every file checked before any is cut back, so a refusal leaves them all as they are.
        rundir::real_dir(&dir.join(layout.tb_dir))?;
        for ((name, _), len) in layout.logs.iter().zip(&marks.csv_lens) {
            rundir::check_len(&dir.join(name), **len, "log")?;
        }
        rundir::check_len(&dir.join(&rel), *marks.tb_len, "event file")?;
        let mut lens = marks.csv_lens.iter().map(|len| **len);
        let logs = try_array(&layout.logs, |(name, _)| {
            CsvLog::resume(&dir.join(name), lens.next().expect("N lengths"))
        })?;
        let tb = EventWriter::resume(&dir.join(&rel), *marks.tb_len)?;
        *marks.tb_path = rel;
        let mut unit = Self::new(logs, tb, dir, layout, ctl);
        unit.since.0 = marks.done;
        Ok(unit)
    }

    fn new(
        logs: [CsvLog; N],
        tb: EventWriter,
        dir: &Path,
        layout: &Layout<N>,
        ctl: &RunControl,
    ) -> Self {
        let tb_name = tb.path().file_name().unwrap_or_default();
        let tb_rel = Path::new(layout.tb_dir).join(tb_name);
        Self {
            logs,
            tb,
            tb_rel: tb_rel.to_string_lossy().into_owned(),
            dir: dir.to_owned(),
            checkpoint: layout.checkpoint_path(dir),
            ctl: ctl.clone(),
            stops_counted: 0,
            since: (0, std::time::Instant::now()),
        }
    }

    /// The event file's path as a fresh state records it ([`Marks::tb_path`]): relative to
    /// the unit's directory.
    pub fn tb_path(&self) -> String {
        self.tb_rel.clone()
    }

    /// The checkpoint's path.
    pub fn checkpoint_path(&self) -> &Path {
        &self.checkpoint
    }

    /// Take a checkpoint: flush the logs and the event file, record their lengths and
    /// `finished` in `state`, and write `tensors` with `state` atomically, stamped (with an
    /// identity in the [`RunControl`]) with what it belongs to and each file's length and
    /// checksum. The caller has already put everything else (random streams, counters, the
    /// agent's scalars) in `state`.
    pub fn checkpoint<S: Resumable<N>>(
        &mut self,
        state: &mut S,
        finished: bool,
        tensors: &[(&str, Tensor<'_>)],
    ) -> Result<()> {
        let marks = state.marks();
        *marks.finished = finished;
        let progress = self.ctl.goal.map(|goal| {
            let now = std::time::Instant::now();
            let secs = now.duration_since(self.since.1).as_secs_f64();
            let rate = marks.done.saturating_sub(self.since.0) as f64 / secs.max(1e-9);
            self.since = (marks.done, now);
            Progress {
                done: marks.done,
                total: goal.total,
                counts: goal.counts.into(),
                unix_time: std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_secs()),
                rate,
            }
        });
        let mut files = Vec::with_capacity(N + 1);
        for (log, len) in self.logs.iter_mut().zip(marks.csv_lens) {
            *len = log.flush()?;
            files.push((log.path().to_owned(), *len));
        }
        *marks.tb_len = self.tb.flush()?;
        files.push((self.tb.path().to_owned(), *marks.tb_len));
        let stamp = match &self.ctl.identity {
            None => None,
            Some(identity) => Some(Stamp {
                identity: identity.clone(),
                files: files
                    .into_iter()
                    .map(|(path, len)| {
                        Ok(Covered {
                            file: path
                                .strip_prefix(&self.dir)
                                .unwrap_or(&path)
                                .to_string_lossy()
                                .into_owned(),
                            len,
                            crc32c: rundir::crc32c_prefix(&path, len)?,
                        })
                    })
                    .collect::<Result<_>>()?,
                progress,
            }),
        };
        rundir::save_checkpoint(&self.checkpoint, tensors, state, stamp.as_ref())
    }

    /// The error ending a unit whose numbers stopped being finite (`what`: which, and where),
    /// naming the unit (`<agent>/seed_<seed>`) and the last good checkpoint, which is kept.
    /// Every loop checks its losses with [`non_finite`] and ends so.
    pub fn diverged(&self, what: &str) -> Error {
        let name = |p: Option<&Path>| {
            p.and_then(|p| p.file_name())
                .map_or(String::new(), |n| n.to_string_lossy().into_owned())
        };
        Error::Run(format!(
            "{}/{}: run diverged: {what}; the last good checkpoint {} is kept",
            name(self.dir.parent()),
            name(Some(&self.dir)),
            self.checkpoint.display()
        ))
    }

    /// Whether SIGINT or SIGTERM asked the run to stop ([`interrupt`]): the loop then takes
    /// a checkpoint where it stands (a safe point: where its cadence could have taken one)
    /// and returns. Read it once per iteration, so the checkpoint and the return agree.
    pub fn interrupted(&self) -> bool {
        interrupt::requested().is_some()
    }

    /// Advance the progress bar (if any) by `n` of its units.
    pub fn progress(&self, n: u64) {
        if let Some(p) = &self.ctl.progress {
            p.inc(n);
        }
    }

    /// Count one unit of [`RunControl::stop_after`] done by this invocation (an episode in
    /// the episode-based loops; whatever the caller counts in others) and say whether to stop
    /// now, as if killed: `stop_after` is reached and the run is not `finished`.
    pub fn stop_now(&mut self, finished: bool) -> bool {
        self.stops_counted += 1;
        self.ctl.stop_after.is_some_and(|n| self.stops_counted >= n) && !finished
    }
}

/// The values of `named` that are not finite, as `name value, …`; `None` if all are: the
/// divergence check of every loop ([`Unit::diverged`]).
pub fn non_finite(named: &[(&str, f64)]) -> Option<String> {
    let bad: Vec<String> = named
        .iter()
        .filter(|(_, v)| !v.is_finite())
        .map(|(n, v)| format!("{n} {v}"))
        .collect();
    (!bad.is_empty()).then(|| bad.join(", "))
}

/// Whether counting from `from` to `to` (`from <= to`) reached a multiple of `every`: the
/// cadence of checkpoints and evaluations, for counters that move by one (episodes, updates)
/// or by many (environment steps at an episode's end). `every` must not be 0.
pub fn crossed(every: u64, from: u64, to: u64) -> bool {
    to / every > from / every
}

/// The event file recorded in a checkpoint (`recorded`), as a path relative to the unit's
/// directory: `<tb_dir>/<file name>`, whatever directory an older version recorded it under.
fn tb_relative<const N: usize>(layout: &Layout<N>, recorded: &Path) -> Result<String> {
    let name = recorded
        .file_name()
        .filter(|n| !n.is_empty())
        .ok_or_else(|| {
            Error::Run(format!(
                "checkpoint: tb_path '{}' names no event file",
                recorded.display()
            ))
        })?;
    Ok(Path::new(layout.tb_dir)
        .join(name)
        .to_string_lossy()
        .into_owned())
}

/// `f` over `specs`, stopping at the first error, as an array.
fn try_array<T, U, const N: usize>(
    specs: &[T; N],
    mut f: impl FnMut(&T) -> Result<U>,
) -> Result<[U; N]> {
    let mut out = Vec::with_capacity(N);
    for s in specs {
        out.push(f(s)?);
    }
    Ok(out
        .try_into()
        .unwrap_or_else(|_| unreachable!("one per spec")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[test]
    fn non_finite_names_each_bad_value_and_passes_finite_ones() {
        assert_eq!(non_finite(&[("a", 1.0), ("b", -2.5e30)]), None);
        assert_eq!(
            non_finite(&[("a", 1.0), ("q_loss", f64::NAN), ("v", f64::INFINITY)]).as_deref(),
            Some("q_loss NaN, v inf")
        );
    }

    #[test]
    fn crossed_is_a_multiple_reached() {
        assert!(crossed(5, 4, 5));
        assert!(!crossed(5, 5, 6));
        assert!(crossed(5, 3, 12));
        assert!(!crossed(5, 5, 9));
        assert!(!crossed(5, 0, 0));
        assert!(crossed(1, 0, 1));
    }

    #[derive(Debug, Serialize, Deserialize)]
    struct St {
        n: u64,
        a_len: u64,
        b_len: u64,
        tb_path: String,
        tb_len: u64,
        finished: bool,
    }

    impl Resumable<2> for St {
        fn marks(&mut self) -> Marks<'_, 2> {
            Marks {
                csv_lens: [&mut self.a_len, &mut self.b_len],
                tb_path: &mut self.tb_path,
                tb_len: &mut self.tb_len,
                finished: &mut self.finished,
                done: self.n,
            }
        }
    }

    const LAYOUT: Layout<2> = Layout {
        logs: [("a.csv", &["x"]), ("b.csv", &["y", "z"])],
        tb_dir: "tb",
        checkpoint: "ck.safetensors",
    };

    #[test]
    fn a_short_event_file_is_refused_before_any_log_is_cut() {
        let dir = tempfile::tempdir().unwrap();
        let dir = dir.path();
        let ctl = RunControl::default();
        let mut unit = Unit::create(dir, &LAYOUT, &ctl).unwrap();
        let mut st = St {
            n: 0,
            a_len: 0,
            b_len: 0,
            tb_path: unit.tb_path(),
            tb_len: 0,
            finished: false,
        };
        unit.tb.add_scalar("t", 1.0, 0).unwrap();
        unit.checkpoint(&mut st, false, &[]).unwrap();
        unit.logs[0].row(&[Some(9.0)]).unwrap();
        drop(unit);
        let tb = dir.join(&st.tb_path);
        let short = st.tb_len - 3;
        std::fs::OpenOptions::new()
            .write(true)
            .open(&tb)
            .unwrap()
            .set_len(short)
            .unwrap();
        let a_before = std::fs::read(dir.join("a.csv")).unwrap();
        let Start::Resume(mut ck) = Unit::start::<St>(dir, &LAYOUT, &ctl).unwrap() else {
            panic!("a checkpoint to resume");
        };
        let err = Unit::resume(dir, &LAYOUT, &ctl, &mut ck.state)
            .unwrap_err()
            .to_string();
        assert!(err.contains(&tb.display().to_string()), "{err}");
        assert!(
            err.contains(&format!("is {short} bytes"))
                && err.contains(&format!("the {} bytes", st.tb_len)),
            "{err}"
        );
        assert_eq!(std::fs::read(dir.join("a.csv")).unwrap(), a_before);
        assert_eq!(std::fs::metadata(&tb).unwrap().len(), short);
    }

    #[test]
    fn a_moved_unit_resumes_and_an_old_absolute_tb_path_is_read_under_tb_dir() {
        let tmp = tempfile::tempdir().unwrap();
        let (old, new) = (tmp.path().join("old"), tmp.path().join("new"));
        let ctl = RunControl::default();
        let mut unit = Unit::create(&old, &LAYOUT, &ctl).unwrap();
        let rel = unit.tb_path();
        assert!(
            Path::new(&rel).is_relative() && rel.starts_with("tb"),
            "{rel}"
        );
        // As an older version recorded it: the writer's own (here absolute) path.
        let mut st = St {
            n: 0,
            a_len: 0,
            b_len: 0,
            tb_path: unit.tb.path().display().to_string(),
            tb_len: 0,
            finished: false,
        };
        unit.tb.add_scalar("t", 1.0, 0).unwrap();
        unit.checkpoint(&mut st, false, &[]).unwrap();
        unit.tb.add_scalar("t", 2.0, 1).unwrap();
        drop(unit);
        std::fs::rename(&old, &new).unwrap();
        let Start::Resume(mut ck) = Unit::start::<St>(&new, &LAYOUT, &ctl).unwrap() else {
            panic!("a checkpoint to resume");
        };
        assert!(Path::new(&ck.state.tb_path).is_absolute());
        let unit = Unit::resume(&new, &LAYOUT, &ctl, &mut ck.state).unwrap();
        assert_eq!(ck.state.tb_path, rel);
        assert_eq!(unit.tb.path(), new.join(&rel));
        let scalars = crate::run::tensorboard::read_scalars(&new.join(&rel)).unwrap();
        assert_eq!(scalars.len(), 1);
    }

    #[test]
    fn a_resumed_unit_cuts_its_logs_back_to_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let dir = dir.path();
        let ctl = RunControl {
            stop_after: Some(2),
            ..Default::default()
        };
        assert!(matches!(
            Unit::start::<St>(dir, &LAYOUT, &ctl).unwrap(),
            Start::Fresh
        ));
        let mut unit = Unit::create(dir, &LAYOUT, &ctl).unwrap();
        let mut st = St {
            n: 0,
            a_len: 0,
            b_len: 0,
            tb_path: unit.tb_path(),
            tb_len: 0,
            finished: false,
        };
        let w = [1.5f32];
        unit.logs[0].row(&[Some(1.0)]).unwrap();
        unit.logs[1].row(&[Some(2.0), None]).unwrap();
        unit.tb.add_scalar("t", 1.0, 0).unwrap();
        st.n = 1;
        unit.checkpoint(&mut st, false, &[("w", Tensor::F32(&w))])
            .unwrap();
        assert!(!unit.stop_now(false));
        unit.logs[0].row(&[Some(9.0)]).unwrap();
        assert!(unit.stop_now(false));
        drop(unit);

        let Start::Resume(mut ck) = Unit::start::<St>(dir, &LAYOUT, &ctl).unwrap() else {
            panic!("a checkpoint to resume");
        };
        assert_eq!((ck.state.n, ck.f32s["w"].as_slice()), (1, &w[..]));
        let mut unit = Unit::resume(dir, &LAYOUT, &ctl, &mut ck.state).unwrap();
        let mut st = ck.state;
        unit.logs[0].row(&[Some(3.0)]).unwrap();
        unit.checkpoint(&mut st, true, &[]).unwrap();
        assert!(!unit.stop_now(true));
        assert!(!unit.stop_now(true));
        let a = rundir::read_csv(&dir.join("a.csv")).unwrap();
        assert_eq!(a.rows, vec![vec![Some(1.0)], vec![Some(3.0)]]);
        assert_eq!(rundir::read_csv(&dir.join("b.csv")).unwrap().rows.len(), 1);
        assert_eq!(
            crate::run::tensorboard::read_scalars(&dir.join(&st.tb_path))
                .unwrap()
                .len(),
            1
        );
        assert!(matches!(
            Unit::start::<St>(dir, &LAYOUT, &ctl).unwrap(),
            Start::Finished
        ));
    }
}
