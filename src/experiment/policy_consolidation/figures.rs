//! Figures and `summary.json` of a chapter-4 run directory: the training return on the
//! current task over environment steps, per agent, mean ± s.d. over seeds as the thesis'
//! Fig 4.2, 4.4b, 4.5 and 4.6 plot (episodes binned by the step they ended at); with
//! evaluations (Fig 4.4a), each policy of the cascade on the evaluation env.
//!
//! The summary gives per agent and seed the mean training return over the whole run (the
//! "average performance" the thesis' "performs better on average" speaks of), over its last
//! tenth, and per task, with the agents ranked by the whole-run mean. Units not started yet
//! (e.g. a shard still queued) are listed as such and drawn without their curves, so a run
//! in progress can be plotted.
//!
//! A run not finished ([`crate::analysis::partial`]) gets a `partial` field in `summary.json` and its
//! figures say so; the curves show every step that ran, while the per-seed means (whole run,
//! last tenth, per task) are over the agent's horizon (the steps every included unit ran),
//! so that the table and ranking compare the same training.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::analysis::curves::{bin_centres, binned, bins_for, last_step, last_tenth};
use crate::analysis::partial::{self, Completeness, Counts};
use crate::analysis::plot::{self, Figure, Panel, Series, scale_note};
use crate::analysis::stats::{self, AcrossSeeds, MeanSd};
use crate::error::Result;
use crate::experiment::policy_consolidation::{PolicyConsolidationConfig, files};
use crate::run::rundir::{self, run_dir};

/// One agent's numbers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgentSummary {
    /// Agent name.
    pub name: String,
    /// Bin centres (environment steps).
    pub steps: Vec<f64>,
    /// Training episode return per bin, across seeds.
    pub train_return: AcrossSeeds,
    /// Mean training return over the whole run, per seed.
    pub mean_return: Vec<Option<f64>>,
    /// Mean training return over the last tenth of the run, per seed.
    pub final_return: Vec<Option<f64>>,
    /// Mean training return on each task, per seed: `[task][seed]`.
    pub mean_return_per_task: Vec<Vec<Option<f64>>>,
    /// Evaluation curves per policy (`π1`, `π2`, …), if the run evaluated.
    pub eval: Vec<(String, AcrossSeeds)>,
    /// Bin centres of the evaluation curves.
    pub eval_steps: Vec<f64>,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Per agent and seed, the training rows `(step, task, return)` (`None`: not started).
type Rows = Option<Vec<(f64, f64, f64)>>;

/// The per-seed means of `rows` (all within `total` steps): whole run, last tenth of `total`
/// steps, and per task (of `n_tasks`).
fn seed_means(rows: &[(f64, f64, f64)], total: f64, n_tasks: usize) -> SeedMeans {
    let sr: Vec<(f64, f64)> = rows.iter().map(|r| (r.0, r.2)).collect();
    SeedMeans {
        whole: mean(&sr.iter().map(|r| r.1).collect::<Vec<_>>()),
        last_tenth: last_tenth(&sr, total),
        per_task: (0..n_tasks)
            .map(|t| {
                let r: Vec<f64> = rows
                    .iter()
                    .filter(|r| r.1 as usize == t)
                    .map(|r| r.2)
                    .collect();
                mean(&r)
            })
            .collect(),
    }
}

/// One seed's mean training returns.
struct SeedMeans {
    whole: Option<f64>,
    last_tenth: Option<f64>,
    per_task: Vec<Option<f64>>,
}

impl AgentSummary {
    /// Set seed `s`'s means.
    fn set_means(&mut self, s: usize, m: SeedMeans) {
        self.mean_return[s] = m.whole;
        self.final_return[s] = m.last_tenth;
        for (v, x) in self.mean_return_per_task.iter_mut().zip(m.per_task) {
            v[s] = x;
        }
    }
}

/// Summarise every run under `root` and draw the figures.
pub fn report(
    cfg: &PolicyConsolidationConfig,
    scale: f64,
    seeds: &[u64],
    root: &Path,
) -> Result<()> {
    let (mut agents, mut not_started, mut units, mut raw) = (vec![], vec![], vec![], vec![]);
    for a in &cfg.agents {
        let (summary, agent_raw) = agent_summary(cfg, scale, &a.name, seeds, root, &mut units)?;
        for (&seed, r) in seeds.iter().zip(&agent_raw) {
            if r.is_none() {
                not_started.push(format!("{}/seed_{seed}", a.name));
            }
        }
        agents.push(summary);
        raw.push(agent_raw);
    }
    let partial = Completeness::of(Counts::Steps, units);
    if let Some(c) = &partial {
        // The per-seed means over the agent's horizon, of its included seeds only.
        for (a, agent_raw) in agents.iter_mut().zip(&raw) {
            let h = c.horizon(&a.name).map_or(0, |h| h.done) as f64;
            for (s, (&seed, r)) in seeds.iter().zip(agent_raw).enumerate() {
                let rows: Vec<(f64, f64, f64)> = match r {
                    Some(rows) if c.included(&a.name, seed) => {
                        rows.iter().filter(|r| r.0 <= h).copied().collect()
                    }
                    _ => Vec::new(),
                };
                a.set_means(s, seed_means(&rows, h, cfg.tasks.len()));
            }
        }
    }
    write_summary(
        cfg,
        scale,
        seeds,
        root,
        &agents,
        not_started,
        partial.as_ref(),
    )?;
    draw(cfg, scale, seeds, root, &agents, partial.as_ref())
}

/// One agent's curves and per-seed means over `seeds` (each unit's progress pushed onto
/// `units`), with its raw training rows per seed.
fn agent_summary(
    cfg: &PolicyConsolidationConfig,
    scale: f64,
    name: &str,
    seeds: &[u64],
    root: &Path,
    units: &mut Vec<partial::UnitProgress>,
) -> Result<(AgentSummary, Vec<Rows>)> {
    let total = cfg.total_steps(scale) as f64;
    let mut agent_raw = Vec::new();
    let mut curves = Vec::new();
    let mut summary = AgentSummary {
        name: name.to_string(),
        steps: Vec::new(),
        train_return: AcrossSeeds::default(),
        mean_return: vec![None; seeds.len()],
        final_return: vec![None; seeds.len()],
        mean_return_per_task: vec![vec![None; seeds.len()]; cfg.tasks.len()],
        eval: Vec::new(),
        eval_steps: Vec::new(),
    };
    let mut evals: Vec<(usize, Vec<Vec<Option<f64>>>)> = Vec::new();
    let (mut bins, mut eval_bins) = (1, 1);
    for (s, &seed) in seeds.iter().enumerate() {
        // Every policy's curves so far: one per seed before this one.
        for (_, c) in evals.iter_mut() {
            c.resize(curves.len(), Vec::new());
        }
        let dir = run_dir(root, name, seed);
        let unit = |logged| partial::step_unit(&dir, name, seed, logged, cfg.total_steps(scale));
        // A unit not started yet (another shard's, still queued) has no episodes: its
        // curves are missing, and the summary names it.
        if !dir.join(files::EPISODES).exists() {
            units.push(unit(None)?);
            agent_raw.push(None);
            curves.push(Vec::new());
            continue;
        }
        let ep_path = dir.join(files::EPISODES);
        let rows: Vec<(f64, f64, f64)> =
            rundir::read_columns(&ep_path, &["step", "task", "return"])?
                .iter()
                .filter_map(|r| Some((r[0]?, r[1]?, r[2]?)))
                .collect();
        let sr: Vec<(f64, f64)> = rows.iter().map(|r| (r.0, r.2)).collect();
        bins = bins.max(bins_for(sr.len()));
        curves.push(binned(&sr, total));
        summary.set_means(s, seed_means(&rows, total, cfg.tasks.len()));
        units.push(unit(Some(last_step(&sr)))?);
        agent_raw.push(Some(rows));
        if cfg.eval.is_some() {
            for (k, rows) in eval_rows(&dir.join(files::EVALS))? {
                eval_bins = eval_bins.max(bins_for(rows.len()));
                match evals.iter_mut().find(|(p, _)| *p == k) {
                    Some((_, c)) => c.push(binned(&rows, total)),
                    // Seeds before this one had no evaluation of policy k (not started,
                    // or stopped before it): empty curves, one per seed.
                    None => {
                        let mut c = vec![Vec::new(); curves.len() - 1];
                        c.push(binned(&rows, total));
                        evals.push((k, c));
                    }
                }
            }
        }
    }
    // A policy a seed has not evaluated (not started, or stopped before): an empty curve.
    for (_, c) in evals.iter_mut() {
        c.resize(seeds.len(), Vec::new());
    }
    summary.steps = bin_centres(bins, total);
    summary.train_return = stats::across_seeds(curves);
    summary.eval = evals
        .into_iter()
        .map(|(k, c)| (format!("π{k}"), stats::across_seeds(c)))
        .collect();
    summary.eval_steps = bin_centres(eval_bins, total);
    Ok((summary, agent_raw))
}

/// One policy's evaluations: its number `k` (1-based) and `(step, return)` rows.
type PolicyEvals = (usize, Vec<(f64, f64)>);

/// A unit's evaluation log, per policy in order.
fn eval_rows(path: &Path) -> Result<Vec<PolicyEvals>> {
    let erows: Vec<(f64, usize, f64)> = rundir::read_columns(path, &["step", "policy", "return"])?
        .iter()
        .filter_map(|r| Some((r[0]?, r[1]? as usize, r[2]?)))
        .collect();
    let n_pol = erows.iter().map(|r| r.1).max().unwrap_or(0);
    Ok((1..=n_pol)
        .map(|k| {
            let rows = erows
                .iter()
                .filter(|r| r.1 == k)
                .map(|r| (r.0, r.2))
                .collect();
            (k, rows)
        })
        .collect())
}

/// `summary.json`: the table of per-seed means (mean ± s.d.), the ranking by the whole-run
/// mean, and every agent's curves.
fn write_summary(
    cfg: &PolicyConsolidationConfig,
    scale: f64,
    seeds: &[u64],
    root: &Path,
    agents: &[AgentSummary],
    not_started: Vec<String>,
    partial: Option<&Completeness>,
) -> Result<()> {
    let total = cfg.total_steps(scale) as f64;
    let table: Vec<serde_json::Value> = agents
        .iter()
        .map(|a| {
            let per_task: Vec<MeanSd> = a
                .mean_return_per_task
                .iter()
                .map(|v| stats::mean_sd(v))
                .collect();
            serde_json::json!({
                "agent": a.name,
                "mean_return": stats::mean_sd(&a.mean_return),
                "final_return": stats::mean_sd(&a.final_return),
                "mean_return_per_task": per_task,
            })
        })
        .collect();
    let mut ranking: Vec<(String, f64)> = agents
        .iter()
        .filter_map(|a| Some((a.name.clone(), stats::mean_sd(&a.mean_return).mean?)))
        .collect();
    ranking.sort_by(|x, y| y.1.total_cmp(&x.1));
    let mut summary = serde_json::json!({
        "scale": scale,
        "total_steps": total,
        "tasks": cfg.tasks,
        "switch_every": cfg.switch_every,
        "seeds": seeds,
        "units_not_started": not_started,
        "definitions": "mean_return: mean training-episode return over the whole run; final_return: over episodes ending in the last 10 % of the steps; per seed, then mean ± s.d. over seeds",
        "table": table,
        "ranking_mean_return": ranking.iter().map(|r| &r.0).collect::<Vec<_>>(),
        "agents": agents,
    });
    if let Some(c) = partial {
        summary["partial"] = serde_json::to_value(c).expect("serialises");
    }
    rundir::write_json_atomic(&root.join("summary.json"), &summary)
}

/// The training-reward figure, and with evaluations the cascade's policies' figure.
fn draw(
    cfg: &PolicyConsolidationConfig,
    scale: f64,
    seeds: &[u64],
    root: &Path,
    agents: &[AgentSummary],
    partial: Option<&Completeness>,
) -> Result<()> {
    let total = cfg.total_steps(scale) as f64;
    let series = |name: &str, steps: &[f64], c: &AcrossSeeds| Series {
        label: name.to_string(),
        x: steps.to_vec(),
        y: c.mean.iter().map(|v| v.unwrap_or(f64::NAN)).collect(),
        err: Some(c.sd.iter().map(|v| v.unwrap_or(f64::NAN)).collect()),
    };
    let note = partial::notes(
        partial,
        [
            cfg.figure_note.clone(),
            scale_note(scale, &format!("{} steps per run", total as u64)),
        ],
    );
    let tasks = cfg.tasks.join(" ↔ ");
    let setting = if cfg.tasks.len() > 1 {
        format!("{tasks}, switching every {} steps", cfg.switch_every)
    } else {
        tasks.clone()
    };
    plot::write_line_figure(
        &root.join("reward"),
        &Figure {
            title: partial::title(
                partial,
                format!(
                    "Training reward on the current task (mean ± s.d., {})",
                    plot::seeds(seeds.len())
                ),
            ),
            note: note.clone(),
            rows: 1,
            cols: 1,
            panels: vec![Panel {
                title: setting.clone(),
                x_label: "environment steps".into(),
                y_label: "reward".into(),
                series: agents
                    .iter()
                    .map(|a| partial::drawable(series(&a.name, &a.steps, &a.train_return)))
                    .collect(),
                log_x: false,
                log_y: false,
            }],
        },
    )?;
    let with_eval: Vec<&AgentSummary> = agents.iter().filter(|a| !a.eval.is_empty()).collect();
    if let (Some(e), false) = (&cfg.eval, with_eval.is_empty()) {
        plot::write_line_figure(
            &root.join("eval_policies"),
            &Figure {
                title: partial::title(
                    partial,
                    format!(
                        "Policies of the cascade evaluated on {} (deterministic, mean ± s.d., {})",
                        e.env,
                        plot::seeds(seeds.len())
                    ),
                ),
                note,
                rows: with_eval.len(),
                cols: 1,
                panels: with_eval
                    .iter()
                    .map(|a| Panel {
                        title: a.name.clone(),
                        x_label: "environment steps".into(),
                        y_label: "reward".into(),
                        series: a
                            .eval
                            .iter()
                            .map(|(k, c)| series(k, &a.eval_steps, c))
                            .collect(),
                        log_x: false,
                        log_y: false,
                    })
                    .collect(),
            },
        )?;
    }
    Ok(())
}
