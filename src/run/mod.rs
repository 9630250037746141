//! Starting, resuming and re-plotting an experiment's run directory.
//!
//! Layout of `<out>/<name>/`:
//! - `config.toml`: the resolved config (with command-line overrides applied);
//! - `<agent>/seed_<seed>/`: one run — `episodes.csv`, `epochs.csv`, `tb/` (TensorBoard),
//!   `checkpoint.safetensors`, and experiment-specific files;
//! - `summary.json`: the numbers every figure plots; `fig*.png` and `fig*.svg`;
//! - `report.{md,csv,json,html}`: the continual-learning metrics ([`crate::analysis::report`]);
//! - `timing.json`: wall time and throughput of the last invocation (not deterministic, so
//!   kept apart from the metrics); `timing_shard_<i>_of_<n>.json` for a shard;
//! - `.lock` files while a process works on a unit (in its directory) or draws the figures (in
//!   the run directory): [`rundir::Lock`]; `slurm/` with the scripts of `cascade submit`.
//!
//! Each unit's checkpoint is stamped with what it belongs to ([`rundir::Stamp`]), checksummed
//! over every byte ([`rundir`]'s docs) and checked on resume; `cascade status`
//! ([`crate::run::status`]) reads the stamps and locks, and shows a unit whose checkpoint fails the
//! check as `damaged`.
//!
//! ## Shards
//! With `--shard i/n` ([`Shard`], `i` 0-based) an invocation runs only the units (one agent ×
//! one seed) whose index in the agent-major grid is `i` modulo `n`, into the same layout;
//! shards may run at the same time on different machines sharing the directory, or one
//! after another. A shard joins a directory already holding a run of the identical config
//! (any other `run` into an existing run directory refuses); `config.toml` appears whole or
//! not at all ([`rundir::create_new_atomic`]), so shards started at the same moment agree on
//! who created it and never read half of it. A shard that owns no unit is an error. A shard does not draw the
//! figures: once every shard has finished, `cascade plot <dir>` does (or
//! `cascade resume <dir>`, which skips the finished units, runs any a shard left unfinished,
//! then plots).
//!
//! | module | what |
//! | --- | --- |
//! | [`catalog`] | the thesis figures `cascade reproduce` knows |
//! | [`rundir`] | atomic files, resumable logs, checkpoints |
//! | [`report`] | `cascade report`: refresh each run's summary, then tabulate |
//! | [`interrupt`] | SIGINT / SIGTERM: checkpoint at the next safe point, then stop |
//! | [`runloop`] | the skeleton each experiment's unit loop shares: open or resume a unit's logs, checkpoint cadence, progress, stop |
//! | [`status`] | `cascade status`: each unit's progress and state, the grid's ETA |
//! | [`slurm`] | `cascade submit --slurm`: a grid as a job array plus a plot job |
//! | [`tensorboard`] | TensorBoard scalar event files |

pub mod catalog;
pub mod interrupt;
pub mod report;
pub mod rundir;
pub mod runloop;
pub mod slurm;
pub mod status;
pub mod tensorboard;

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::analysis::{report as tables, summary};
use crate::error::{Error, Result};
use crate::experiment::ExperimentConfig;
pub use crate::experiment::kind::Grid;
use crate::experiment::kind::UnitArgs;
use crate::run::rundir::{Goal, Identity, RunControl, run_dir};

pub use rundir::CONFIG_FILE;

/// How to execute (not part of the results).
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// No progress bar.
    pub quiet: bool,
    /// Worker threads for parallel runs (default: one per core).
    pub threads: Option<usize>,
    /// Stop each run after this many episodes, as if killed (resume tests).
    pub stop_after: Option<u64>,
    /// Run only this slice of the agent × seed grid (no figures).
    pub shard: Option<Shard>,
}

/// One of `count` slices of an experiment's agent × seed grid: the units whose index
/// (agent-major: agent 0's seeds, then agent 1's, …) is `index` modulo `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 0-based slice index, `< count`.
    pub index: usize,
    /// Number of slices, ≥ 1.
    pub count: usize,
}

impl Shard {
    /// Whether grid unit `unit` belongs to this shard.
    pub fn owns(&self, unit: usize) -> bool {
        unit % self.count == self.index
    }
}

impl std::str::FromStr for Shard {
    type Err = String;

    /// `"i/n"` with `0 ≤ i < n`.
    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let bad = || format!("--shard: expected i/n with 0 ≤ i < n, got '{text}'");
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Start an experiment in `<out>/<name>`. A directory already holding a run is an error
/// unless `overwrite` (which starts again) — except for a shard (`opts.shard`) and a run of
/// the identical config, which is joined: that is how shards share one directory.
pub fn start(
    cfg: &ExperimentConfig,
    out: &Path,
    overwrite: bool,
    opts: &RunOptions,
) -> Result<PathBuf> {
    check_shard(cfg, opts)?;
    if overwrite && opts.shard.is_some() {
        return Err(Error::config(
            "<command line>",
            "--overwrite",
            "cannot be combined with --shard (it would delete the other shards' units): \
             start the run again without --shard, or resume it",
        ));
    }
    let (root, _hold) = make_root(cfg, out, overwrite, opts.shard.is_some())?;
    execute(cfg, &root, opts)?;
    Ok(root)
}

/// Make `<out>/<name>` with its `config.toml` for a scheduler's jobs to run in (`cascade
/// submit`), or join it if it holds a run of the identical config; a different config is
/// refused. Nothing runs.
pub fn prepare(cfg: &ExperimentConfig, out: &Path) -> Result<PathBuf> {
    make_root(cfg, out, false, true).map(|(root, _)| root)
}

/// The run directory of `cfg` under `out`, made with its `config.toml` — or joined, where
/// `join` and it holds a run of the identical config (shards; `submit`) — with this
/// process's hold on it ([`rundir::RunLock`]: shared where `join`). The run directory is
/// always the single component `<name>` strictly inside `out` ([`crate::experiment::config::is_run_name`])
/// and a real directory, never a link; if a check fails, a directory this call made is
/// removed again, so a refused command leaves `out` as it was.
fn make_root(
    cfg: &ExperimentConfig,
    out: &Path,
    overwrite: bool,
    join: bool,
) -> Result<(PathBuf, rundir::RunLock)> {
    cfg.experiment().check_available()?;
    if !crate::experiment::config::is_run_name(&cfg.name) {
        return Err(Error::config(
            "<config>",
            "name",
            format!("{:?} cannot name a run directory inside --out", cfg.name),
        ));
    }
    let root = out.join(&cfg.name);
    let text = cfg.to_toml()?;
    let made_out = std::fs::symlink_metadata(out).is_err();
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let made = std::fs::symlink_metadata(&root).is_err();
    let held = rundir::real_dir(&root)
        .and_then(|()| rundir::RunLock::acquire(&root, join, "run"))
        .and_then(|hold| join_or_create(cfg, &root, &text, overwrite, join).map(|()| hold));
    match held {
        Ok(hold) => Ok((root, hold)),
        Err(e) => {
            // Only if still empty: nothing but what this call made is removed.
            if made {
                let _ = std::fs::remove_dir(&root);
            }
            if made_out {
                let _ = std::fs::remove_dir(out);
            }
            Err(e)
        }
    }
}

/// Write `text` as the run directory's `config.toml`, after clearing the directory where
/// `overwrite` (only a run directory of this experiment: its `config.toml` parses as a
/// config named like `cfg`), or join a run of the identical config where `join`.
fn join_or_create(
    cfg: &ExperimentConfig,
    root: &Path,
    text: &str,
    overwrite: bool,
    join: bool,
) -> Result<()> {
    let config = root.join(CONFIG_FILE);
    if overwrite && config.exists() {
        match ExperimentConfig::load(&config) {
            Ok(old) if old.name == cfg.name => clear_run_dir(root)?,
            Ok(old) => {
                return Err(Error::Invalid {
                    path: root.to_owned(),
                    message: format!(
                        "holds a run named '{}', not '{}': --overwrite deletes only a run \
                         directory of the same experiment; move it away or choose another --out",
                        old.name, cfg.name
                    ),
                });
            }
            Err(e) => {
                return Err(Error::Invalid {
                    path: root.to_owned(),
                    message: format!(
                        "holds a {CONFIG_FILE} that is not a run's config ({e}): --overwrite \
                         deletes only a run directory; move it away or choose another --out"
                    ),
                });
            }
        }
    } else if holds_anything(root) && !config.exists() {
        // Units (checkpoints) without the config they ran under: resuming them under this
        // one could mix settings, so nothing is started; and a directory that is not a run
        // directory is never deleted, not even with --overwrite. The contents are looked at
        // first: a shard starting beside this one writes config.toml before any unit, so
        // units seen here mean the config is there too unless it really is missing.
        return Err(Error::Invalid {
            path: root.to_owned(),
            message: format!(
                "exists but holds no {CONFIG_FILE} (not a run directory, or one whose config \
                 was removed): move it away or choose another --out"
            ),
        });
    }
    // Created whole or not at all, so a shard started at the same moment as another never
    // reads a half-written config (nor fails on the other's temporary file); whoever comes
    // second compares.
    if !rundir::create_new_atomic(&config, text.as_bytes())? {
        let existing = std::fs::read_to_string(&config).map_err(|e| Error::io(&config, e))?;
        let same = existing == text;
        if !(same && join) {
            let what = if same {
                "a run"
            } else {
                "a run of a different config"
            };
            return Err(Error::Invalid {
                path: root.to_owned(),
                message: format!(
                    "already holds {what}: continue it with `cascade resume <dir>` (which \
                     skips finished units and draws the figures), or pass --overwrite to \
                     start again"
                ),
            });
        }
    }
    Ok(())
}

/// Delete everything in the run directory `root` but the lock file this process holds:
/// entries are removed as they are (a link is removed, never followed), so nothing outside
/// `root` is touched.
fn clear_run_dir(root: &Path) -> Result<()> {
    for e in std::fs::read_dir(root).map_err(|e| Error::io(root, e))? {
        let e = e.map_err(|e| Error::io(root, e))?;
        if e.file_name() == rundir::RUN_LOCK_FILE {
            continue;
        }
        let path = e.path();
        let real_dir = e.file_type().map_err(|e| Error::io(&path, e))?.is_dir();
        if real_dir {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        }
        .map_err(|e| Error::io(&path, e))?;
    }
    Ok(())
}

/// Whether `dir` exists and holds anything but temporary files (a shard starting at the
/// same moment may be writing its `config.toml` through one) and lock files (this
/// process's own, [`rundir::RUN_LOCK_FILE`]).
fn holds_anything(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|d| {
        d.flatten().any(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            !name.ends_with(".tmp") && name != rundir::RUN_LOCK_FILE && name != LOCK_FILE
        })
    })
}

/// The number of units (agents × seeds) of `cfg`'s grid; `None` for an experiment without
/// one.
fn grid_units(cfg: &ExperimentConfig) -> Option<usize> {
    cfg.grid().map(|g| g.agents.len() * cfg.seeds.len())
}

/// A shard that owns no unit of the grid (`--shard 3/5` of a 2-unit grid) is an error, before
/// anything is written.
fn check_shard(cfg: &ExperimentConfig, opts: &RunOptions) -> Result<()> {
    let (Some(shard), Some(units)) = (opts.shard, grid_units(cfg)) else {
        return Ok(());
    };
    if !(0..units).any(|k| shard.owns(k)) {
        return Err(Error::config(
            "<command line>",
            "--shard",
            format!(
                "shard {shard} is empty: '{}' has {units} unit(s) (agents × seeds), so use \
                 at most {units} shard(s)",
                cfg.name
            ),
        ));
    }
    Ok(())
}

/// Continue a run directory from its checkpoints (finished runs are skipped), then report.
pub fn resume(root: &Path, opts: &RunOptions) -> Result<()> {
    let cfg = ExperimentConfig::load_run(root)?;
    cfg.experiment().check_available()?;
    check_shard(&cfg, opts)?;
    let _hold = rundir::RunLock::acquire(root, opts.shard.is_some(), "resume")?;
    execute(&cfg, root, opts)
}

/// Lengthen a run directory's experiment ([`ExperimentConfig::extended`]: a larger `scale`
/// or more `epochs`, where the run so far is the beginning of the longer one) and continue
/// it: `config.toml` is rewritten with the new length, then every unit resumes from its
/// checkpoint — the finished ones too — as [`resume`] does. The result equals a run of the
/// longer config from the start, except that a unit which had stopped mid-epoch keeps, in its
/// TensorBoard file only, that partial epoch's scalars. Shards may each call this with the
/// same length (both write the same `config.toml`, atomically); a unit still running
/// under the shorter config finishes it and is lengthened by the next `resume`.
pub fn extend(
    root: &Path,
    scale: Option<f64>,
    epochs: Option<u64>,
    opts: &RunOptions,
) -> Result<()> {
    let cfg = ExperimentConfig::load_run(root)?;
    let longer = cfg.extended(scale, epochs)?;
    // Everything a run of the longer config checks, before config.toml is rewritten.
    longer.validate("<command line>")?;
    longer.experiment().check_available()?;
    check_shard(&longer, opts)?;
    let _hold = rundir::RunLock::acquire(root, opts.shard.is_some(), "extend")?;
    if longer != cfg {
        rundir::write_atomic(&root.join(CONFIG_FILE), longer.to_toml()?.as_bytes())?;
    }
    execute(&longer, root, opts)
}

/// Redraw the figures, `summary.json` and `report.*` of a run directory from its metrics files.
/// A run not finished is drawn and reported as PARTIAL, measured over what ran
/// ([`crate::analysis::partial`]); a log holding a non-finite number in a column they read is refused
/// ([`rundir::require_finite`]) before anything is written.
pub fn replot(root: &Path) -> Result<()> {
    let cfg = ExperimentConfig::load_run(root)?;
    // A directory whose units hold no logs (not started, or a copy of the figures and
    // summary.json only) has nothing to redraw: drawing it would replace its summary with an
    // empty one.
    if let Some(g) = cfg.grid() {
        let logged = g.agents.iter().any(|(agent, _)| {
            cfg.seeds
                .iter()
                .any(|&seed| unit_has_logs(&run_dir(root, agent, seed)))
        });
        if !logged {
            return Err(Error::Invalid {
                path: root.to_owned(),
                message: "no unit of this run has logged anything (not started yet, or a copy \
                          without the units' logs): nothing to redraw, and summary.json is left \
                          as it is; `cascade report` reads it"
                    .into(),
            });
        }
    }
    let _hold = rundir::RunLock::acquire(root, true, "plot")?;
    report(&cfg, root)
}

/// Whether the unit directory `dir` holds a CSV log with at least one row.
fn unit_has_logs(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|d| {
        d.flatten().any(|e| {
            let p = e.path();
            p.extension().is_some_and(|x| x == "csv") && crate::analysis::partial::has_rows(&p)
        })
    })
}

/// Draw the figures under the run directory's lock, so two invocations never write the same
/// figure at once.
fn report(cfg: &ExperimentConfig, root: &Path) -> Result<()> {
    let _lock = rundir::Lock::acquire(&root.join(LOCK_FILE), "the run directory's figures")?;
    // A plot killed mid-write left temporary figures: this process is now their only writer.
    // (config.toml's and the shards' timing files' belong to `run` invocations, maybe live.)
    rundir::remove_stale_temps(root, |name| {
        name == CONFIG_FILE || name.starts_with("timing")
    });
    cfg.experiment().figures(cfg.scale, &cfg.seeds, root)?;
    if summary::supported(cfg) {
        let mut metrics = summary::from_summary(cfg, root)?;
        let reference = match summary::configured_reference(cfg, root) {
            Some(dir) => match summary::check(&dir) {
                // Read as it is: plotting this run does not re-plot another.
                Ok(c) => Some(summary::from_summary(c.config(), &dir)?),
                Err(e) => {
                    metrics
                        .notes
                        .push(format!("no forward transfer: reference: {e}"));
                    None
                }
            },
            None => None,
        };
        tables::write(&tables::build(&[metrics], reference.as_ref())?, root, true)?;
    }
    Ok(())
}

fn execute(cfg: &ExperimentConfig, root: &Path, opts: &RunOptions) -> Result<()> {
    let started = Instant::now();
    let steps = match cfg.grid() {
        None => 0,
        Some(g) => run_grid(cfg, root, &g, opts, |agent, seed_index, dir, ctl| {
            cfg.experiment().run_unit(&UnitArgs {
                scale: cfg.scale,
                agent,
                seed: cfg.seeds[seed_index],
                seed_index,
                dir,
                ctl,
            })
        })?,
    };
    if opts.stop_after.is_none() && opts.shard.is_none() {
        report(cfg, root)?;
    }
    let wall = started.elapsed().as_secs_f64();
    let timing = match opts.shard {
        Some(s) => format!("timing_shard_{}_of_{}.json", s.index, s.count),
        None => "timing.json".into(),
    };
    rundir::write_json_atomic(
        &root.join(timing),
        &serde_json::json!({
            "wall_seconds": wall,
            "env_steps": steps,
            "env_steps_per_second": steps as f64 / wall.max(1e-9),
            "threads": opts.threads.unwrap_or_else(rayon::current_num_threads),
        }),
    )
}

/// Run `job(agent, seed_index, dir, ctl)` for every agent × seed of `grid` (of `opts.shard`
/// only, if set), in parallel over `opts.threads` workers (default: one per core), advancing
/// one progress bar over the units run; returns
/// the summed environment steps. Each unit runs in its directory `<root>/<agent>/seed_<s>`
/// under an exclusive [`rundir::Lock`] held for the unit's life, with a [`RunControl`] that
/// carries its [`Identity`] (so a foreign or outdated checkpoint is refused). After SIGINT /
/// SIGTERM no further unit starts, and the grid ends with [`Error::Interrupted`] once the
/// running ones have checkpointed.
fn run_grid(
    cfg: &ExperimentConfig,
    root: &Path,
    grid: &Grid,
    opts: &RunOptions,
    job: impl Fn(usize, usize, &Path, &RunControl) -> Result<u64> + Sync,
) -> Result<u64> {
    let agents = &grid.agents;
    let jobs: Vec<(usize, usize)> = (0..agents.len())
        .flat_map(|a| (0..cfg.seeds.len()).map(move |s| (a, s)))
        .enumerate()
        .filter(|(k, _)| opts.shard.is_none_or(|s| s.owns(*k)))
        .map(|(_, j)| j)
        .collect();
    let total = jobs
        .iter()
        .map(|&(a, _)| agents[a].1)
        .fold(0, u64::saturating_add);
    let name = match opts.shard {
        Some(s) => format!("{} [shard {s}]", cfg.name),
        None => cfg.name.clone(),
    };
    let progress = progress_bar(opts.quiet, total, &name, grid.counts);
    let identities: Vec<Vec<Identity>> = (0..agents.len())
        .map(|a| {
            cfg.seeds
                .iter()
                .map(|&seed| {
                    Ok(Identity {
                        shard: opts.shard.map(|s| s.to_string()),
                        ..cfg.unit_identity(a, seed)?
                    })
                })
                .collect::<Result<Vec<_>>>()
        })
        .collect::<Result<_>>()?;
    let identity = |a: usize, s: usize| identities[a][s].clone();
    // Every unit this process was given is checked before any runs, so a refusal leaves the
    // whole run directory as it was.
    for &(a, s) in &jobs {
        preflight(root, &agents[a].0, cfg.seeds[s], &identity(a, s))?;
    }
    let one = |a: usize, s: usize| -> Result<u64> {
        if interrupt::requested().is_some() {
            return Ok(0);
        }
        let seed = cfg.seeds[s];
        let dir = run_dir(root, &agents[a].0, seed);
        // Real directories, never links out of the run.
        rundir::real_dir(&root.join(&agents[a].0))?;
        rundir::real_dir(&dir)?;
        let rel = format!("{}/seed_{seed}", agents[a].0);
        let _lock = rundir::Lock::acquire(&dir.join(LOCK_FILE), &format!("unit {rel}"))?;
        // A checkpoint write cut by a kill: under the unit's lock nobody else writes here.
        rundir::remove_stale_temps(&dir, |_| false);
        let ctl = RunControl {
            stop_after: opts.stop_after,
            progress: Some(progress.clone()),
            identity: Some(identity(a, s)),
            goal: Some(Goal {
                total: agents[a].1,
                counts: grid.counts,
            }),
        };
        job(a, s, &dir, &ctl)
    };
    let work = || {
        jobs.par_iter()
            .map(|&(a, s)| one(a, s))
            .collect::<Vec<Result<u64>>>()
    };
    let results = match opts.threads {
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| Error::Run(format!("thread pool: {e}")))?
            .install(work),
        None => work(),
    };
    progress.finish_and_clear();
    let steps = results.into_iter().sum::<Result<u64>>()?;
    match interrupt::requested() {
        Some(signal) => Err(Error::Interrupted {
            signal,
            root: root.to_owned(),
        }),
        None => Ok(steps),
    }
}

/// The lock file of a unit's directory, and of a run directory while its figures are drawn.
pub const LOCK_FILE: &str = ".lock";

/// The checkpoint's file name in a unit's directory (every kind's).
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";

/// Check unit `<agent>/seed_<seed>` of `root` without changing anything, as far as it exists:
/// its directories are real directories (no link out of the run), every file in it is a
/// regular file of its own ([`rundir::check_own_file`]: no link, no shared hard link, no
/// FIFO), and its checkpoint belongs to `want` and covers its logs as they are (lengths and
/// CRC-32C). The same checks the unit makes when it starts, made for every unit first.
fn preflight(root: &Path, agent: &str, seed: u64, want: &Identity) -> Result<()> {
    let dir = run_dir(root, agent, seed);
    for d in [root.join(agent), dir.clone()] {
        match std::fs::symlink_metadata(&d) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(Error::io(&d, e)),
            Ok(m) if !m.file_type().is_dir() => return rundir::real_dir(&d),
            Ok(_) => {}
        }
    }
    if let Some(holder) = rundir::Lock::holder(&dir.join(LOCK_FILE)) {
        return Err(Error::Invalid {
            path: dir.join(LOCK_FILE),
            message: format!(
                "unit {agent}/seed_{seed} is in use by another cascade process ({holder}); wait \
                 for it to end or stop it"
            ),
        });
    }
    let mut stack = vec![dir.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))? {
            let p = e.map_err(|e| Error::io(&d, e))?.path();
            match std::fs::symlink_metadata(&p) {
                Ok(m) if m.file_type().is_dir() => stack.push(p),
                _ => rundir::check_own_file(&p)?,
            }
        }
    }
    let path = dir.join(CHECKPOINT_FILE);
    let head = rundir::read_checkpoint_head(&path).map_err(|e| match e {
        Error::Invalid { path, message } => Error::Invalid {
            path,
            message: format!("unit {}: {message}; not resuming", want.unit),
        },
        e => e,
    })?;
    let Some(stamp) = head.and_then(|h| h.stamp) else {
        return Ok(());
    };
    stamp.check(&dir, &path, Some(want))
}

fn progress_bar(quiet: bool, total: u64, name: &str, unit: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{prefix}} [{{elapsed_precise}}] {{wide_bar}} {{pos}}/{{len}} {unit} ({{per_sec}}, ETA {{eta}})"
        ))
        .expect("valid template"),
    );
    bar.set_prefix(name.to_string());
    bar
}
