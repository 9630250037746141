//! Starting, resuming and re-plotting an experiment's run directory.
//!
//! Layout of `<out>/<name>/`:
//! - `config.toml`: the resolved config (with command-line overrides applied);
//! - `<agent>/seed_<seed>/`: one run — `episodes.csv`, `epochs.csv`, `tb/` (TensorBoard),
//!   `checkpoint.safetensors`, and experiment-specific files;
//! - `summary.json`: the numbers every figure plots; `fig*.png` and `fig*.svg`;
//! - `timing.json`: wall time and throughput of the last invocation (not deterministic, so
//!   kept apart from the metrics).

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use super::config::{ExperimentConfig, Kind};
use super::gridworld::{self, RunControl};
use super::gridworld_figures;
use super::{
    continual_sac, continual_sac_figures, deep_q, deep_q_figures, effective_lr, replay_ages, rundir,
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
}

/// Start a fresh experiment in `<out>/<name>`; the directory must not hold a run yet unless
/// `overwrite`.
pub fn start(
    cfg: &ExperimentConfig,
    out: &Path,
    overwrite: bool,
    opts: &RunOptions,
) -> Result<PathBuf> {
    let root = out.join(&cfg.name);
    if root.join(CONFIG_FILE).exists() {
        if !overwrite {
            return Err(Error::Invalid {
                path: root,
                message: "already holds a run: continue it with `cascade resume <dir>`, or \
                          pass --overwrite to start again"
                    .into(),
            });
        }
        std::fs::remove_dir_all(&root).map_err(|e| Error::io(&root, e))?;
    }
    rundir::write_atomic(&root.join(CONFIG_FILE), cfg.to_toml()?.as_bytes())?;
    execute(cfg, &root, opts)?;
    Ok(root)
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
    execute(&cfg, root, opts)
}

/// Redraw the figures and `summary.json` of a run directory from its metrics files.
pub fn replot(root: &Path) -> Result<()> {
    let cfg = load_run_config(root)?;
    report(&cfg, root)
}

fn report(cfg: &ExperimentConfig, root: &Path) -> Result<()> {
    match cfg.kind() {
        Kind::Gridworld(g) => gridworld_figures::report(g, cfg.scale, &cfg.seeds, root).map(|_| ()),
        Kind::EffectiveLr(e) => effective_lr::run(e, root),
        Kind::ReplayAges(r) => replay_ages::run(r, cfg.scale, &cfg.seeds, root),
        Kind::DeepQ(d) => deep_q_figures::report(d, cfg.scale, &cfg.seeds, root).map(|_| ()),
        Kind::ContinualSac(c) => continual_sac_figures::report(c, cfg.scale, &cfg.seeds, root),
    }
}

fn execute(cfg: &ExperimentConfig, root: &Path, opts: &RunOptions) -> Result<()> {
    let started = Instant::now();
    let steps = match cfg.kind() {
        Kind::Gridworld(g) => run_gridworld(cfg, g, root, opts)?,
        Kind::EffectiveLr(_) | Kind::ReplayAges(_) => 0,
        Kind::DeepQ(d) => run_deep_q(cfg, d, root, opts)?,
        Kind::ContinualSac(c) => run_continual_sac(cfg, c, root, opts)?,
    };
    if opts.stop_after.is_none() {
        report(cfg, root)?;
    }
    let wall = started.elapsed().as_secs_f64();
    rundir::write_json_atomic(
        &root.join("timing.json"),
        &serde_json::json!({
            "wall_seconds": wall,
            "env_steps": steps,
            "env_steps_per_second": steps as f64 / wall.max(1e-9),
            "threads": rayon::current_num_threads(),
        }),
    )
}

/// Run `job(agent, seed_index, progress)` for every agent × seed, in parallel over
/// `opts.threads` workers (default: one per core), advancing one progress bar of `total`
/// units; returns the summed environment steps.
fn run_grid(
    cfg: &ExperimentConfig,
    n_agents: usize,
    total: u64,
    opts: &RunOptions,
    job: impl Fn(usize, usize, &ProgressBar) -> Result<u64> + Sync,
) -> Result<u64> {
    let jobs: Vec<(usize, usize)> = (0..n_agents)
        .flat_map(|a| (0..cfg.seeds.len()).map(move |s| (a, s)))
        .collect();
    let progress = progress_bar(opts.quiet, total, &cfg.name);
    let work = || {
        jobs.par_iter()
            .map(|&(a, s)| job(a, s, &progress))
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
    results.into_iter().sum()
}

fn run_gridworld(
    cfg: &ExperimentConfig,
    g: &gridworld::GridworldConfig,
    root: &Path,
    opts: &RunOptions,
) -> Result<u64> {
    let per_run = g.schedule.epochs * g.episodes_per_epoch(cfg.scale);
    let total = per_run * (g.agents.len() * cfg.seeds.len()) as u64;
    run_grid(cfg, g.agents.len(), total, opts, |a, s, progress| {
        let (agent, seed) = (&g.agents[a], cfg.seeds[s]);
        let ctl = RunControl {
            stop_after: opts.stop_after,
            progress: Some(progress.clone()),
        };
        let dir = gridworld_figures::run_dir(root, &agent.name, seed);
        gridworld::run_one(g, cfg.scale, agent, seed, s == 0, &dir, &ctl)
    })
}

fn run_deep_q(
    cfg: &ExperimentConfig,
    d: &deep_q::DeepQConfig,
    root: &Path,
    opts: &RunOptions,
) -> Result<u64> {
    let total: u64 = d
        .agents
        .iter()
        .map(|a| d.schedule(a, cfg.scale).total_episodes * cfg.seeds.len() as u64)
        .sum();
    run_grid(cfg, d.agents.len(), total, opts, |a, s, progress| {
        let (spec, seed) = (&d.agents[a], cfg.seeds[s]);
        let ctl = deep_q::RunControl {
            stop_after: opts.stop_after,
            progress: Some(progress.clone()),
        };
        let dir = deep_q::run_dir(root, &spec.name, seed);
        deep_q::run_one(d, cfg.scale, spec, seed, &dir, &ctl)
    })
}

fn run_continual_sac(
    cfg: &ExperimentConfig,
    c: &continual_sac::ContinualSacConfig,
    root: &Path,
    opts: &RunOptions,
) -> Result<u64> {
    let total = c.total_steps(cfg.scale) * (c.agents.len() * cfg.seeds.len()) as u64;
    run_grid(cfg, c.agents.len(), total, opts, |a, s, progress| {
        let (spec, seed) = (&c.agents[a], cfg.seeds[s]);
        let ctl = continual_sac::RunControl {
            stop_after: opts.stop_after,
            progress: Some(progress.clone()),
        };
        let dir = gridworld_figures::run_dir(root, &spec.name, seed);
        continual_sac::run_one(c, cfg.scale, spec, seed, &dir, &ctl)
    })
}

fn progress_bar(quiet: bool, total: u64, name: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} episodes ({per_sec}, ETA {eta})",
        )
        .expect("valid template"),
    );
    bar.set_prefix(name.to_string());
    bar
}
