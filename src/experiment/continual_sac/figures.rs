//! Figures and `summary.json` of a continual-SAC run directory: training return and mean
//! evaluation return over environment steps (mean ± standard error over seeds, as the
//! thesis' Fig 5.4–5.12 plot; episodes binned by the step they ended at), evaluation return
//! per gravity (Fig 5.6, 5.8, 5.12b), and a table of final rewards per agent with the agents
//! ranked by each, so the thesis' ranking claims (§5.4) can be checked.
//!
//! "Final" is the mean over the episodes (or evaluations) that ended in the last tenth of the
//! run's steps, per seed; the table gives its mean ± s.d. and ± s.e. over seeds.
//!
//! A run not finished ([`crate::analysis::partial`]) gets a `partial` field in `summary.json` and its
//! figures say so; the curves show every step that ran (each bin the mean over the seeds
//! that reached it), while "final" is the last tenth of the agent's horizon (the steps every
//! included unit ran), so that the table and rankings compare the same training; a unit
//! without logs is not started (no curve, no final value).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::analysis::curves::{bin_centres, binned, bins_for, last_step, last_tenth, up_to};
use crate::analysis::partial::{self, Completeness, Counts};
use crate::analysis::plot::{self, Figure, Panel, Series, scale_note};
use crate::analysis::stats::{self, AcrossSeeds};
use crate::error::Result;
use crate::experiment::continual_sac::{ContinualSacConfig, files};
use crate::run::rundir::{self, run_dir};

/// One agent's curves.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgentCurves {
    /// Agent name.
    pub name: String,
    /// Bin centres (environment steps) of the training curve.
    pub steps: Vec<f64>,
    /// Bin centres of the evaluation curves.
    pub eval_steps: Vec<f64>,
    /// Training episode return per bin.
    pub train_return: AcrossSeeds,
    /// Evaluation return averaged over the evaluation gravities, per bin.
    pub eval_return: AcrossSeeds,
    /// Evaluation return per gravity: `(gravity, curve)`.
    pub eval_by_gravity: Vec<(f64, AcrossSeeds)>,
    /// Mean training return over the last tenth of the run, per seed.
    pub final_train: Vec<Option<f64>>,
    /// Mean evaluation return over the last tenth of the run, per seed.
    pub final_eval: Vec<Option<f64>>,
}

/// Standard error of the mean of the values present (`sd / √n`; `None` if none is).
fn std_error(values: &[Option<f64>]) -> Option<f64> {
    let m = stats::mean_sd(values);
    let n = (values.len() - m.missing) as f64;
    m.sd.map(|sd| sd / n.sqrt())
}

/// Per-bin standard error of a curve across seeds (NaN where no seed has a value).
fn curve_std_error(c: &AcrossSeeds) -> Vec<f64> {
    c.sd.iter()
        .zip(&c.missing)
        .map(|(sd, &missing)| {
            let n = (c.per_seed.len() - missing) as f64;
            sd.map(|sd| sd / n.sqrt()).unwrap_or(f64::NAN)
        })
        .collect()
}

/// Per agent and seed, the training rows and evaluation means (`None`: not started).
type Raw = Option<(Vec<(f64, f64)>, Vec<(f64, f64)>)>;

/// Summarise every run under `root` and draw the figures.
pub fn report(cfg: &ContinualSacConfig, scale: f64, seeds: &[u64], root: &Path) -> Result<()> {
    let (mut agents, mut units, mut raw) = (vec![], vec![], vec![]);
    for a in &cfg.agents {
        let (curves, agent_raw) = agent_curves(cfg, scale, &a.name, seeds, root, &mut units)?;
        agents.push(curves);
        raw.push(agent_raw);
    }
    let partial = Completeness::of(Counts::Steps, units);
    if let Some(c) = &partial {
        // "Final" over the last tenth of the agent's horizon, of its included seeds only.
        for (a, agent_raw) in agents.iter_mut().zip(&raw) {
            let h = c.horizon(&a.name).map_or(0, |h| h.done) as f64;
            for (s, (&seed, r)) in seeds.iter().zip(agent_raw).enumerate() {
                let (t, e) = match r {
                    Some((t, e)) if c.included(&a.name, seed) => {
                        (last_tenth(&up_to(t, h), h), last_tenth(&up_to(e, h), h))
                    }
                    _ => (None, None),
                };
                a.final_train[s] = t;
                a.final_eval[s] = e;
            }
        }
    }
    write_summary(cfg, scale, seeds, root, &agents, partial.as_ref())?;
    draw(cfg, scale, seeds, root, &agents, partial.as_ref())
}

/// One agent's curves over `seeds` (each unit's progress pushed onto `units`), with its raw
/// training rows and evaluation means per seed.
fn agent_curves(
    cfg: &ContinualSacConfig,
    scale: f64,
    name: &str,
    seeds: &[u64],
    root: &Path,
    units: &mut Vec<partial::UnitProgress>,
) -> Result<(AgentCurves, Vec<Raw>)> {
    let total = cfg.total_steps(scale) as f64;
    let (mut train, mut eval, mut final_train, mut final_eval) = (vec![], vec![], vec![], vec![]);
    let mut per_g: Vec<(f64, Vec<Vec<Option<f64>>>)> = Vec::new();
    let (mut train_bins, mut eval_bins) = (1, 1);
    let mut agent_raw = Vec::new();
    for &seed in seeds {
        let dir = run_dir(root, name, seed);
        let ep_path = dir.join(files::EPISODES);
        let unit = |logged| partial::step_unit(&dir, name, seed, logged, cfg.total_steps(scale));
        // A unit without its episodes log has not started: no curve, no final value.
        if !ep_path.exists() {
            units.push(unit(None)?);
            train.push(Vec::new());
            eval.push(Vec::new());
            final_train.push(None);
            final_eval.push(None);
            for (_, curves) in per_g.iter_mut() {
                curves.push(Vec::new());
            }
            agent_raw.push(None);
            continue;
        }
        let rows: Vec<(f64, f64)> = rundir::read_columns(&ep_path, &["step", "return"])?
            .iter()
            .filter_map(|r| Some((r[0]?, r[1]?)))
            .collect();
        train_bins = train_bins.max(bins_for(rows.len()));
        train.push(binned(&rows, total));
        final_train.push(last_tenth(&rows, total));
        let erows: Vec<(f64, f64, f64)> =
            rundir::read_columns(&dir.join(files::EVALS), &["step", "gravity", "return"])?
                .iter()
                .filter_map(|r| Some((r[0]?, r[1]?, r[2]?)))
                .collect();
        for &(_, g, _) in &erows {
            if !per_g.iter().any(|(pg, _)| *pg == g) {
                // Seeds before this one had no evaluation at `g` (not started, or stopped
                // before it): empty curves, so that every curve has one per seed.
                per_g.push((g, vec![Vec::new(); train.len() - 1]));
            }
        }
        let means = mean_per_step(&erows);
        eval_bins = eval_bins.max(bins_for(means.len()));
        eval.push(binned(&means, total));
        final_eval.push(last_tenth(&means, total));
        for (g, curves) in per_g.iter_mut() {
            let rows: Vec<(f64, f64)> = erows
                .iter()
                .filter(|r| r.1 == *g)
                .map(|r| (r.0, r.2))
                .collect();
            curves.push(binned(&rows, total));
        }
        units.push(unit(Some(last_step(&rows)))?);
        agent_raw.push(Some((rows, means)));
    }
    let curves = AgentCurves {
        name: name.to_string(),
        steps: bin_centres(train_bins, total),
        eval_steps: bin_centres(eval_bins, total),
        train_return: stats::across_seeds(train),
        eval_return: stats::across_seeds(eval),
        eval_by_gravity: per_g
            .into_iter()
            .map(|(g, c)| (g, stats::across_seeds(c)))
            .collect(),
        final_train,
        final_eval,
    };
    Ok((curves, agent_raw))
}

/// The mean return over gravities per evaluation point (`(step, gravity, return)` rows
/// sharing a step, in order): `(step, mean)`.
fn mean_per_step(erows: &[(f64, f64, f64)]) -> Vec<(f64, f64)> {
    let mut by_step: Vec<(f64, f64, usize)> = Vec::new();
    for &(step, _, ret) in erows {
        match by_step.last_mut() {
            Some(last) if last.0 == step => {
                last.1 += ret;
                last.2 += 1;
            }
            _ => by_step.push((step, ret, 1)),
        }
    }
    by_step.iter().map(|&(s, r, k)| (s, r / k as f64)).collect()
}

/// `summary.json`: the final returns (mean ± s.d. and s.e.), the rankings by them, and every
/// agent's curves.
fn write_summary(
    cfg: &ContinualSacConfig,
    scale: f64,
    seeds: &[u64],
    root: &Path,
    agents: &[AgentCurves],
    partial: Option<&Completeness>,
) -> Result<()> {
    let table: Vec<_> = agents
        .iter()
        .map(|a| {
            serde_json::json!({
                "agent": a.name,
                "final_train_return": stats::mean_sd(&a.final_train),
                "final_train_return_se": std_error(&a.final_train),
                "final_eval_return": stats::mean_sd(&a.final_eval),
                "final_eval_return_se": std_error(&a.final_eval),
            })
        })
        .collect();
    let ranking = |pick: &dyn Fn(&AgentCurves) -> &[Option<f64>]| {
        let mut r: Vec<(String, f64)> = agents
            .iter()
            .filter_map(|a| Some((a.name.clone(), stats::mean_sd(pick(a)).mean?)))
            .collect();
        r.sort_by(|x, y| y.1.total_cmp(&x.1));
        r.into_iter().map(|(n, _)| n).collect::<Vec<_>>()
    };
    let mut summary = serde_json::json!({
        "scale": scale,
        "total_steps": cfg.total_steps(scale) as f64,
        "seeds": seeds,
        "final_definition": "mean over the episodes / evaluations ending in the last 10 % of the run's steps, per seed",
        "final_rewards": table,
        "ranking_final_train": ranking(&|a| &a.final_train),
        "ranking_final_eval": ranking(&|a| &a.final_eval),
        "agents": agents,
    });
    if let Some(c) = partial {
        summary["partial"] = serde_json::to_value(c).expect("serialises");
    }
    rundir::write_json_atomic(&root.join("summary.json"), &summary)
}

/// The returns figure, and with several evaluation gravities the per-gravity figure.
fn draw(
    cfg: &ContinualSacConfig,
    scale: f64,
    seeds: &[u64],
    root: &Path,
    agents: &[AgentCurves],
    partial: Option<&Completeness>,
) -> Result<()> {
    let total = cfg.total_steps(scale) as f64;
    let series = |name: &str, steps: &[f64], c: &AcrossSeeds| {
        partial::drawable(Series {
            label: name.to_string(),
            x: steps.to_vec(),
            y: c.mean.iter().map(|v| v.unwrap_or(f64::NAN)).collect(),
            err: Some(curve_std_error(c)),
        })
    };
    let panel = |title: &str, pick: &dyn Fn(&AgentCurves) -> (&[f64], &AcrossSeeds)| Panel {
        title: title.into(),
        x_label: "environment steps".into(),
        y_label: "return".into(),
        series: agents
            .iter()
            .map(|a| {
                let (steps, curve) = pick(a);
                series(&a.name, steps, curve)
            })
            .collect(),
        log_x: false,
        log_y: false,
    };
    let note = partial::notes(
        partial,
        [
            cfg.figure_note.clone(),
            scale_note(scale, &format!("{} steps per run", total as u64)),
        ],
    );
    plot::write_line_figure(
        &root.join("returns"),
        &Figure {
            title: partial::title(
                partial,
                format!(
                    "SAC on {}: training and evaluation return (mean ± s.e., {})",
                    &cfg.env,
                    plot::seeds(seeds.len())
                ),
            ),
            note: note.clone(),
            rows: 2,
            cols: 1,
            panels: vec![
                panel("training episode return", &|a| (&a.steps, &a.train_return)),
                panel("evaluation return (mean over evaluation gravities)", &|a| {
                    (&a.eval_steps, &a.eval_return)
                }),
            ],
        },
    )?;
    let n_g = agents.first().map(|a| a.eval_by_gravity.len()).unwrap_or(0);
    if n_g > 1 {
        let panels = agents
            .iter()
            .map(|a| Panel {
                title: format!("{}: evaluation return per gravity", a.name),
                x_label: "environment steps".into(),
                y_label: "return".into(),
                series: a
                    .eval_by_gravity
                    .iter()
                    .map(|(g, c)| series(&format!("g = {g}"), &a.eval_steps, c))
                    .collect(),
                log_x: false,
                log_y: false,
            })
            .collect::<Vec<_>>();
        plot::write_line_figure(
            &root.join("eval_by_gravity"),
            &Figure {
                title: partial::title(
                    partial,
                    format!(
                        "SAC on {}: evaluation return at each gravity (mean ± s.e., {})",
                        &cfg.env,
                        plot::seeds(seeds.len())
                    ),
                ),
                note,
                rows: panels.len(),
                cols: 1,
                panels,
            },
        )?;
    }
    Ok(())
}
