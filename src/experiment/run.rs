//! Starting, resuming and re-plotting an experiment's run directory.
//!
//! Layout of `<out>/<name>/`:
//! - `config.toml`: the resolved config (with command-line overrides applied);
//! - `<agent>/seed_<seed>/`: one run — `episodes.csv`, `epochs.csv`, `tb/` (TensorBoard),
//!   `checkpoint.safetensors`, and experiment-specific files;
//! - `summary.json`: the numbers every figure plots; `fig*.png` and `fig*.svg`;
//! - `report.{md,csv,json,html}`: the continual-learning metrics ([`super::report`]);
//! - `timing.json`: wall time and throughput of the last invocation (not deterministic, so
//!   kept apart from the metrics); `timing_shard_<i>_of_<n>.json` for a shard;
//! - `.lock` files while a process works on a unit (in its directory) or draws the figures (in
//!   the run directory): [`rundir::Lock`]; `slurm/` with the scripts of `cascade submit`.
//!
//! Each unit's checkpoint is stamped with what it belongs to ([`rundir::Stamp`]) and checked on
//! resume; `cascade status` ([`super::status`]) reads the stamps and locks.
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

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use super::config::{ExperimentConfig, Kind};
use super::gridworld;
use super::gridworld_figures;
use super::rundir::{Goal, Identity, RunControl, run_dir};
use super::{
    continual_sac, continual_sac_figures, deep_q, deep_q_figures, effective_lr, interrupt,
    policy_consolidation, policy_consolidation_figures, replay_ages, report, report_kinds, rundir,
    self_play,
};
use crate::error::{Error, Result};

/// The resolved config's file name inside a run directory.
pub const CONFIG_FILE: &str = "config.toml";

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
    let root = make_root(cfg, out, overwrite, opts.shard.is_some())?;
    execute(cfg, &root, opts)?;
    Ok(root)
}

/// Make `<out>/<name>` with its `config.toml` for a scheduler's jobs to run in (`cascade
/// submit`), or join it if it holds a run of the identical config; a different config is
/// refused. Nothing runs.
pub fn prepare(cfg: &ExperimentConfig, out: &Path) -> Result<PathBuf> {
    make_root(cfg, out, false, true)
}

/// The run directory of `cfg` under `out`, made with its `config.toml` — or joined, where
/// `join` and it holds a run of the identical config (shards; `submit`).
fn make_root(cfg: &ExperimentConfig, out: &Path, overwrite: bool, join: bool) -> Result<PathBuf> {
    check_available(cfg)?;
    let root = out.join(&cfg.name);
    let text = cfg.to_toml()?;
    let config = root.join(CONFIG_FILE);
    if overwrite && config.exists() {
        std::fs::remove_dir_all(&root).map_err(|e| Error::io(&root, e))?;
    } else if holds_anything(&root) && !config.exists() {
        // Units (checkpoints) without the config they ran under: resuming them under this
        // one could mix settings, so nothing is started; and a directory that is not a run
        // directory is never deleted, not even with --overwrite. The contents are looked at
        // first: a shard starting beside this one writes config.toml before any unit, so
        // units seen here mean the config is there too unless it really is missing.
        return Err(Error::Invalid {
            path: root,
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
                path: root,
                message: format!(
                    "already holds {what}: continue it with `cascade resume <dir>` (which \
                     skips finished units and draws the figures), or pass --overwrite to \
                     start again"
                ),
            });
        }
    }
    Ok(root)
}

/// Whether `dir` exists and holds anything but temporary files (a shard starting at the
/// same moment may be writing its `config.toml` through one).
fn holds_anything(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|d| {
        d.flatten()
            .any(|e| !e.file_name().to_string_lossy().ends_with(".tmp"))
    })
}

/// Fail early, before a run directory is made, if this build cannot run `cfg`.
fn check_available(cfg: &ExperimentConfig) -> Result<()> {
    match cfg.kind() {
        Kind::ContinualSac(c) => c.check_available(),
        Kind::PolicyConsolidation(p) => p.check_available(),
        Kind::SelfPlay(p) => p.check_available(),
        _ => Ok(()),
    }
}

/// An experiment's grid of units: its agents with each one's length per seed.
#[derive(Debug, Clone)]
pub struct Grid {
    /// Agent names, in the config's order, with the steps or episodes of one unit.
    pub agents: Vec<(String, u64)>,
    /// What a unit's length counts: `"steps"` or `"episodes"`.
    pub counts: &'static str,
}

/// The grid of `cfg` at its scale; `None` for an experiment without one (computed in the
/// figure step).
pub fn grid(cfg: &ExperimentConfig) -> Option<Grid> {
    let scale = cfg.scale;
    let (agents, counts): (Vec<(String, u64)>, _) = match cfg.kind() {
        Kind::Gridworld(g) => {
            let per = g
                .schedule
                .epochs
                .saturating_mul(g.episodes_per_epoch(scale));
            (
                g.agents.iter().map(|a| (a.name.clone(), per)).collect(),
                "episodes",
            )
        }
        Kind::DeepQ(d) => (
            d.agents
                .iter()
                .map(|a| (a.name.clone(), d.schedule(a, scale).total_episodes))
                .collect(),
            "episodes",
        ),
        Kind::ContinualSac(c) => (
            c.agents
                .iter()
                .map(|a| (a.name.clone(), c.total_steps(scale)))
                .collect(),
            "steps",
        ),
        Kind::PolicyConsolidation(p) => (
            p.agents
                .iter()
                .map(|a| (a.name.clone(), p.total_steps(scale)))
                .collect(),
            "steps",
        ),
        Kind::SelfPlay(p) => (
            p.agents
                .iter()
                .map(|a| (a.name.clone(), p.total_steps(scale)))
                .collect(),
            "steps",
        ),
        Kind::EffectiveLr(_) | Kind::ReplayAges(_) => return None,
    };
    Some(Grid { agents, counts })
}

/// The number of units (agents × seeds) of `cfg`'s grid; `None` for an experiment without
/// one.
fn grid_units(cfg: &ExperimentConfig) -> Option<usize> {
    grid(cfg).map(|g| g.agents.len() * cfg.seeds.len())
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

/// Read the resolved config of a run directory.
pub fn load_run_config(root: &Path) -> Result<ExperimentConfig> {
    let path = root.join(CONFIG_FILE);
    if !path.exists() {
        return Err(Error::Invalid {
            path: root.to_owned(),
            message: format!("not a run directory (no {CONFIG_FILE})"),
        });
    }
    ExperimentConfig::load(&path)
}

/// Continue a run directory from its checkpoints (finished runs are skipped), then report.
pub fn resume(root: &Path, opts: &RunOptions) -> Result<()> {
    let cfg = load_run_config(root)?;
    check_available(&cfg)?;
    check_shard(&cfg, opts)?;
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
    let cfg = load_run_config(root)?;
    let longer = cfg.extended(scale, epochs)?;
    check_available(&longer)?;
    check_shard(&longer, opts)?;
    if longer != cfg {
        rundir::write_atomic(&root.join(CONFIG_FILE), longer.to_toml()?.as_bytes())?;
    }
    execute(&longer, root, opts)
}

/// Redraw the figures, `summary.json` and `report.*` of a run directory from its metrics files.
pub fn replot(root: &Path) -> Result<()> {
    let cfg = load_run_config(root)?;
    report(&cfg, root)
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
    figures(cfg, root)?;
    if report_kinds::supported(cfg) {
        let mut metrics = report_kinds::from_summary(cfg, root)?;
        let reference = match report_kinds::configured_reference(cfg, root) {
            Some(dir) => match report_kinds::check(&dir) {
                // Read as it is: plotting this run does not re-plot another.
                Ok(c) => Some(report_kinds::from_summary(c.config(), &dir)?),
                Err(e) => {
                    metrics
                        .notes
                        .push(format!("no forward transfer: reference: {e}"));
                    None
                }
            },
            None => None,
        };
        report::write(&report::build(&[metrics], reference.as_ref())?, root, true)?;
    }
    Ok(())
}

/// The experiment kind's figures and `summary.json`.
fn figures(cfg: &ExperimentConfig, root: &Path) -> Result<()> {
    match cfg.kind() {
        Kind::Gridworld(g) => gridworld_figures::report(g, cfg.scale, &cfg.seeds, root).map(|_| ()),
        Kind::EffectiveLr(e) => effective_lr::run(e, root),
        Kind::ReplayAges(r) => replay_ages::run(r, cfg.scale, &cfg.seeds, root),
        Kind::DeepQ(d) => deep_q_figures::report(d, cfg.scale, &cfg.seeds, root).map(|_| ()),
        Kind::ContinualSac(c) => continual_sac_figures::report(c, cfg.scale, &cfg.seeds, root),
        Kind::PolicyConsolidation(p) => {
            policy_consolidation_figures::report(p, cfg.scale, &cfg.seeds, root)
        }
        Kind::SelfPlay(p) => self_play::report(p, cfg.scale, &cfg.seeds, root),
    }
}

fn execute(cfg: &ExperimentConfig, root: &Path, opts: &RunOptions) -> Result<()> {
    let started = Instant::now();
    let steps = match grid(cfg) {
        None => 0,
        Some(g) => run_grid(cfg, root, &g, opts, |a, s, dir, ctl| {
            let seed = cfg.seeds[s];
            match cfg.kind() {
                Kind::Gridworld(g) => {
                    gridworld::run_one(g, cfg.scale, &g.agents[a], seed, s == 0, dir, ctl)
                }
                Kind::DeepQ(d) => deep_q::run_one(d, cfg.scale, &d.agents[a], seed, dir, ctl),
                Kind::ContinualSac(c) => {
                    continual_sac::run_one(c, cfg.scale, &c.agents[a], seed, dir, ctl)
                }
                Kind::PolicyConsolidation(p) => {
                    policy_consolidation::run_one(p, cfg.scale, &p.agents[a], seed, dir, ctl)
                }
                Kind::SelfPlay(p) => self_play::run_one(p, cfg.scale, &p.agents[a], seed, dir, ctl),
                Kind::EffectiveLr(_) | Kind::ReplayAges(_) => unreachable!("no grid"),
            }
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
    let growable = cfg.growable_lengths();
    let settings: Vec<serde_json::Value> = (0..agents.len())
        .map(|a| cfg.unit_settings(a))
        .collect::<Result<_>>()?;
    let one = |a: usize, s: usize| -> Result<u64> {
        if interrupt::requested().is_some() {
            return Ok(0);
        }
        let seed = cfg.seeds[s];
        let dir = run_dir(root, &agents[a].0, seed);
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let rel = format!("{}/seed_{seed}", agents[a].0);
        let _lock = rundir::Lock::acquire(&dir.join(LOCK_FILE), &format!("unit {rel}"))?;
        // A checkpoint write cut by a kill: under the unit's lock nobody else writes here.
        rundir::remove_stale_temps(&dir, |_| false);
        let ctl = RunControl {
            stop_after: opts.stop_after,
            progress: Some(progress.clone()),
            identity: Some(Identity {
                unit: rel,
                settings: settings[a].clone(),
                version: env!("CARGO_PKG_VERSION").into(),
                shard: opts.shard.map(|s| s.to_string()),
                growable: growable.clone(),
            }),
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
