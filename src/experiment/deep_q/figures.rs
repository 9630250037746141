//! The figures of chapter 3's deep experiments (Fig 3.4–3.11) from a `deep_q` run directory,
//! and the `summary.json` behind them.
//!
//! - `relearn` (Fig 3.4, 3.8): top row, per task, the time to (re)learn at each of the task's
//!   epochs; bottom row the mean reward per epoch (mean ± 1 s.d. over seeds).
//! - `epoch_lengths` (Fig 3.6, 3.7): one figure per task, one panel per agent group (epoch
//!   length), time to (re)learn per epoch.
//! - `curve` (Fig 3.5, 3.9–3.11): the moving average of test reward against training
//!   episodes, mean ± 1 s.d. over seeds.
//!
//! Times to (re)learn are summarised over seeds by the **median**, with "never relearnt"
//! counted as infinite, so a point is drawn at ∞ (▲) when most runs never relearnt within
//! the epoch; `summary.json` has every run's value and the count that relearnt.
//!
//! A run not finished ([`crate::analysis::partial`]) gets [`DeepQSummary::partial`] and its figures
//! say so: each task's epochs are those some seed completed, each epoch's median is over the
//! seeds that completed it (an epoch a seed never ran is not "never relearnt"), and a unit
//! without logs is not started. The learning curve is over the seeds that have test
//! episodes, up to the test episodes they all ran (as for a finished run).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agent::soft_q::TargetUpdate;
use crate::analysis::partial::{self, Completeness, Counts, UnitState};
use crate::analysis::plot::scale_note;
use crate::analysis::plot::{self, Figure, Panel, Series};
use crate::analysis::stats::{self, AcrossSeeds};
use crate::error::Result;
use crate::experiment::deep_q::{
    self, DeepQConfig, ReportKind, RewardMeasure, ScaleMode, TaskKind, files,
};
use crate::run::rundir;

/// One task's per-epoch results for one agent (the epochs where the task was trained).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TaskSummary {
    /// Task name.
    pub task: String,
    /// The run's epoch numbers (0-based) of this task.
    pub epochs: Vec<u64>,
    /// Time to (re)learn in training episodes, per epoch, over seeds (`None`: never).
    pub time_to_learn: AcrossSeeds,
    /// Median over seeds with "never" as +∞; `None` means the median run never relearnt.
    pub time_to_learn_median: Vec<Option<f64>>,
    /// Seeds that relearnt, per epoch.
    pub relearnt: Vec<usize>,
    /// Mean training return per epoch.
    pub mean_train_return: AcrossSeeds,
    /// Mean test return per epoch.
    pub mean_test_return: AcrossSeeds,
}

/// A learning curve: the trailing moving average of test returns.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Curve {
    /// Test episodes in the moving average.
    pub window: usize,
    /// Training episodes completed at each plotted point.
    pub episodes: Vec<f64>,
    /// Mean over seeds.
    pub mean: Vec<f64>,
    /// Sample s.d. over seeds (0 for one seed).
    pub sd: Vec<f64>,
    /// Each seed's curve at the plotted points.
    pub per_seed: Vec<Vec<f64>>,
    /// Mean test return over the last fifth of the run, per seed.
    pub last_fifth_mean: Vec<f64>,
    /// Fraction of the last fifth's test episodes that lasted the full `max_steps` (for
    /// Cart-Pole: a perfect 500), per seed.
    pub last_fifth_full_length: Vec<f64>,
}

/// One agent's results.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgentSummary {
    /// Agent name.
    pub name: String,
    /// Legend label.
    pub label: String,
    /// Panel group.
    pub group: Option<String>,
    /// Episodes per epoch at this scale.
    pub episodes_per_epoch: u64,
    /// Training episodes of the run.
    pub total_episodes: u64,
    /// Per distinct task.
    pub tasks: Vec<TaskSummary>,
    /// The learning curve (curve reports).
    pub curve: Option<Curve>,
}

/// Everything the figures plot.
#[derive(Debug, Clone, Serialize)]
pub struct DeepQSummary {
    /// Figure files drawn from these numbers.
    pub figures: Vec<String>,
    /// The experiment's scale.
    pub scale: f64,
    /// How the scale shortened it.
    pub scale_mode: ScaleMode,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// The task rotation.
    pub rotation: Vec<String>,
    /// Per agent.
    pub agents: Vec<AgentSummary>,
    /// How far each unit got, when the run is not finished (absent when it is).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub partial: Option<Completeness>,
}

/// Summarise every run under `root`, write `summary.json` and the figures.
pub fn report(cfg: &DeepQConfig, scale: f64, seeds: &[u64], root: &Path) -> Result<DeepQSummary> {
    let is_curve = cfg.report.kind == ReportKind::Curve;
    // A learning curve's progress is in training episodes (its run is often one long
    // epoch); the others' in epochs.
    let counts = if is_curve {
        Counts::Episodes
    } else {
        Counts::Epochs
    };
    let mut agents = Vec::new();
    let mut units = Vec::new();
    for spec in &cfg.agents {
        let (agent, agent_units) = agent_summary(cfg, spec, scale, seeds, root, counts)?;
        agents.push(agent);
        units.extend(agent_units);
    }
    let summary = DeepQSummary {
        figures: cfg.report.figures.clone(),
        scale,
        scale_mode: cfg.scale_mode,
        seeds: seeds.to_vec(),
        rotation: cfg.tasks.iter().map(|t| t.name().to_string()).collect(),
        agents,
        partial: Completeness::of(counts, units),
    };
    rundir::write_json_atomic(&root.join("summary.json"), &summary)?;
    match cfg.report.kind {
        ReportKind::Relearn => plot_relearn(cfg, &summary, root)?,
        ReportKind::EpochLengths => plot_epoch_lengths(cfg, &summary, root)?,
        ReportKind::Curve => plot_curve(cfg, &summary, root)?,
    }
    Ok(summary)
}

/// One agent's summary over `seeds`, with each unit's progress.
fn agent_summary(
    cfg: &DeepQConfig,
    spec: &deep_q::DeepAgentSpec,
    scale: f64,
    seeds: &[u64],
    root: &Path,
    counts: Counts,
) -> Result<(AgentSummary, Vec<partial::UnitProgress>)> {
    let distinct = cfg.distinct_tasks();
    // The distinct task of epoch `e` (the rotation's, as the run loop trains it).
    let task_of = |e: u64| {
        let kind = cfg.tasks[(e % cfg.tasks.len() as u64) as usize];
        distinct.iter().position(|&d| d == kind).expect("distinct")
    };
    let is_curve = cfg.report.kind == ReportKind::Curve;
    let sched = cfg.schedule(spec, scale);
    let mut runs = Vec::new();
    let mut tests = Vec::new();
    let mut agent_units = Vec::new();
    for &seed in seeds {
        let dir = rundir::run_dir(root, &spec.name, seed);
        // A unit without its epochs log has not started: no epochs.
        let epochs = if dir.join(files::EPOCHS).exists() {
            let r = deep_q::read_epochs(&dir)?;
            let n = r.task.len() as u64;
            runs.push(r);
            Some(n)
        } else {
            runs.push(deep_q::EpochSeries::default());
            None
        };
        let (logged, total) = if is_curve {
            let t = if dir.join(files::TESTS).exists() {
                deep_q::read_tests(&dir)?
            } else {
                Vec::new()
            };
            let last = t.last().map(|t| t.episode as u64);
            tests.push(t);
            (last.or(epochs.map(|_| 0)), sched.total_episodes)
        } else {
            (epochs, sched.epochs)
        };
        agent_units.push(partial::unit(
            &dir,
            &spec.name,
            seed,
            counts,
            logged,
            Some(&dir.join(files::EPISODES)),
            total,
        )?);
    }
    // The epochs some seed completed (all of them, in a finished run).
    let ran = runs.iter().map(|r| r.task.len() as u64).max().unwrap_or(0);
    let mut tasks = Vec::new();
    for (ti, &t) in distinct.iter().enumerate() {
        let epochs: Vec<u64> = (0..ran).filter(|&e| task_of(e) == ti).collect();
        tasks.push(task_summary(t, epochs, &runs));
    }
    let curve = if is_curve {
        // An unfinished unit without test episodes yet has no curve to give (it would cut
        // every seed's curve to nothing): the curve is over the included units.
        let tests: Vec<Vec<deep_q::TestEpisode>> = tests
            .into_iter()
            .zip(&agent_units)
            .filter(|(_, u)| u.state == UnitState::Finished || u.included())
            .map(|(t, _)| t)
            .collect();
        Some(curve(
            &tests,
            cfg.curve_window(),
            cfg.metrics.curve_points,
            cfg.max_steps as f64,
        ))
    } else {
        None
    };
    let agent = AgentSummary {
        name: spec.name.clone(),
        label: spec.label().to_string(),
        group: spec.options.group.clone(),
        episodes_per_epoch: sched.episodes_per_epoch,
        total_episodes: sched.total_episodes,
        tasks,
        curve,
    };
    Ok((agent, agent_units))
}

/// Task `t`'s series over its `epochs`, across the seeds' `runs`.
fn task_summary(t: TaskKind, epochs: Vec<u64>, runs: &[deep_q::EpochSeries]) -> TaskSummary {
    let pick = |f: fn(&deep_q::EpochSeries) -> &Vec<Option<f64>>| -> Vec<Vec<Option<f64>>> {
        runs.iter()
            .map(|r| {
                epochs
                    .iter()
                    .map(|&e| f(r).get(e as usize).copied().flatten())
                    .collect()
            })
            .collect()
    };
    let ttl = pick(|r| &r.time_to_learn);
    let n_ep = epochs.len();
    // Over the seeds that completed the epoch: a seed that never ran an epoch did not
    // fail to relearn in it.
    let median = (0..n_ep)
        .map(|k| {
            let ran: Vec<Option<f64>> = ttl
                .iter()
                .zip(runs)
                .filter(|(_, r)| r.task.len() as u64 > epochs[k])
                .map(|(s, _)| s[k])
                .collect();
            median_with_never(&ran)
        })
        .collect();
    let relearnt = (0..n_ep)
        .map(|e| ttl.iter().filter(|s| s[e].is_some()).count())
        .collect();
    let mean_train_return = stats::across_seeds(pick(|r| &r.mean_train_return));
    let mean_test_return = stats::across_seeds(pick(|r| &r.mean_test_return));
    TaskSummary {
        task: t.name().to_string(),
        epochs,
        time_to_learn: stats::across_seeds(ttl),
        time_to_learn_median: median,
        relearnt,
        mean_train_return,
        mean_test_return,
    }
}

/// The median with `None` ("never") as +∞; `None` if the median is +∞.
pub fn median_with_never(values: &[Option<f64>]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v: Vec<f64> = values.iter().map(|x| x.unwrap_or(f64::INFINITY)).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let m = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    m.is_finite().then_some(m)
}

/// Trailing moving averages (window `w`, partial at the start) of each seed's test returns,
/// sampled at about `points` test indices shared by every seed.
fn curve(tests: &[Vec<deep_q::TestEpisode>], w: usize, points: usize, max_steps: f64) -> Curve {
    let n = tests.iter().map(Vec::len).min().unwrap_or(0);
    let ma: Vec<Vec<f64>> = tests
        .iter()
        .map(|t| {
            let mut out = Vec::with_capacity(n);
            let mut sum = 0.0;
            for i in 0..n {
                sum += t[i].ret;
                if i >= w {
                    sum -= t[i - w].ret;
                }
                out.push(sum / (i + 1).min(w) as f64);
            }
            out
        })
        .collect();
    let idx: Vec<usize> = if n == 0 {
        vec![]
    } else if n <= points {
        (0..n).collect()
    } else {
        let mut v: Vec<usize> = (0..points)
            .map(|j| ((j as f64 + 1.0) * n as f64 / points as f64).ceil() as usize - 1)
            .collect();
        v.dedup();
        v
    };
    let mut c = Curve {
        window: w,
        episodes: idx.iter().map(|&i| tests[0][i].episode).collect(),
        mean: Vec::new(),
        sd: Vec::new(),
        per_seed: ma
            .iter()
            .map(|m| idx.iter().map(|&i| m[i]).collect())
            .collect(),
        last_fifth_mean: Vec::new(),
        last_fifth_full_length: Vec::new(),
    };
    for j in 0..idx.len() {
        let col: Vec<Option<f64>> = c.per_seed.iter().map(|s| Some(s[j])).collect();
        let m = stats::mean_sd(&col);
        c.mean.push(m.mean.unwrap_or(f64::NAN));
        c.sd.push(m.sd.unwrap_or(0.0));
    }
    for t in tests {
        let tail = &t[(n - n / 5).min(n)..n];
        let k = tail.len().max(1) as f64;
        c.last_fifth_mean
            .push(tail.iter().map(|x| x.ret).sum::<f64>() / k);
        c.last_fifth_full_length
            .push(tail.iter().filter(|x| x.length >= max_steps).count() as f64 / k);
    }
    c
}

fn title(cfg: &DeepQConfig, s: &DeepQSummary, stem: &str, what: &str) -> String {
    let fig = stem
        .split('_')
        .take(2)
        .collect::<Vec<_>>()
        .join(".")
        .replace("fig", "Fig ");
    let title = if cfg.report.title.is_empty() {
        format!("{fig}: {what}")
    } else {
        format!("{fig}: {}", cfg.report.title)
    };
    partial::title(s.partial.as_ref(), title)
}

/// The note line: a partial run's marker, and the reduced scale.
fn note(cfg: &DeepQConfig, s: &DeepQSummary) -> Option<String> {
    partial::note(s.partial.as_ref(), scale_note_of(cfg, s))
}

fn scale_note_of(cfg: &DeepQConfig, s: &DeepQSummary) -> Option<String> {
    let what = match cfg.scale_mode {
        ScaleMode::Epochs => format!(
            "{} episodes/epoch instead of {} ({} rescaled per epoch)",
            s.agents
                .first()
                .map(|a| a.episodes_per_epoch)
                .unwrap_or_default(),
            cfg.episodes_per_epoch,
            if cfg.agent.target_update == TargetUpdate::Episode {
                "ε decay and per-episode τ"
            } else {
                "ε decay"
            }
        ),
        ScaleMode::Truncate => format!(
            "first {} of {} episodes of the thesis' run",
            s.agents
                .first()
                .map(|a| a.total_episodes)
                .unwrap_or_default(),
            cfg.episodes_per_epoch * cfg.epochs
        ),
    };
    scale_note(s.scale, &what)
}

fn relearn_series(label: &str, t: &TaskSummary, n_tasks: usize) -> Series {
    Series {
        label: label.to_string(),
        x: t.epochs
            .iter()
            .map(|&e| (e / n_tasks as u64) as f64)
            .collect(),
        y: t.time_to_learn_median
            .iter()
            .map(|v| v.unwrap_or(f64::INFINITY))
            .collect(),
        err: None,
    }
}

/// Fig 3.4's two rows of panels (time to relearn, mean reward per epoch), a column per task
/// trained so far: a run shorter than one rotation of its tasks draws only those it reached,
/// and each panel only the agents that trained on its task.
fn plot_relearn(cfg: &DeepQConfig, s: &DeepQSummary, root: &Path) -> Result<()> {
    let trained = |a: &&AgentSummary, ti: usize| !a.tasks[ti].epochs.is_empty();
    let distinct: Vec<(usize, TaskKind)> = (cfg.distinct_tasks().into_iter().enumerate())
        .filter(|&(ti, _)| s.agents.iter().any(|a| trained(&a, ti)))
        .collect();
    let n_rot = cfg.tasks.len();
    let mut panels = Vec::new();
    for &(ti, t) in &distinct {
        panels.push(Panel {
            title: format!(
                "{}: time to (re)learn (median of {} runs; > {} over {} tests)",
                t.title(),
                s.seeds.len(),
                cfg.metrics.threshold.get(t),
                cfg.metrics.window
            ),
            x_label: format!("epoch # of {}", t.title()),
            y_label: "training episodes".into(),
            series: s
                .agents
                .iter()
                .filter(|a| trained(a, ti))
                .map(|a| relearn_series(&a.label, &a.tasks[ti], n_rot))
                .collect(),
            log_x: false,
            log_y: false,
        });
    }
    for &(ti, t) in &distinct {
        let (what, pick): (&str, fn(&TaskSummary) -> &AcrossSeeds) =
            match cfg.metrics.reward_measure {
                RewardMeasure::Train => ("training", |t| &t.mean_train_return),
                RewardMeasure::Test => ("test", |t| &t.mean_test_return),
            };
        panels.push(Panel {
            title: format!("{}: mean {what} reward per episode", t.title()),
            x_label: format!("epoch # of {}", t.title()),
            y_label: "reward per episode".into(),
            series: s
                .agents
                .iter()
                .filter(|a| trained(a, ti))
                .map(|a| {
                    let task = &a.tasks[ti];
                    let v = pick(task);
                    let nan = |x: &Option<f64>| x.unwrap_or(f64::NAN);
                    Series {
                        label: a.label.clone(),
                        x: task
                            .epochs
                            .iter()
                            .map(|&e| (e / n_rot as u64) as f64)
                            .collect(),
                        y: v.mean.iter().map(nan).collect(),
                        err: Some(v.sd.iter().map(nan).collect()),
                    }
                })
                .collect(),
            log_x: false,
            log_y: false,
        });
    }
    let stem = &cfg.report.figures[0];
    let fig = Figure {
        title: title(
            cfg,
            s,
            stem,
            &format!(
                "time to (re)learn and mean reward per epoch, {}",
                plot::seeds(s.seeds.len())
            ),
        ),
        note: note(cfg, s),
        rows: 2,
        cols: distinct.len(),
        panels,
    };
    plot::write_line_figure(&root.join(stem), &fig)
}

fn plot_epoch_lengths(cfg: &DeepQConfig, s: &DeepQSummary, root: &Path) -> Result<()> {
    let distinct = cfg.distinct_tasks();
    let n_rot = cfg.tasks.len();
    let mut groups: Vec<&str> = Vec::new();
    for a in &s.agents {
        let g = a.group.as_deref().unwrap_or("");
        if !groups.contains(&g) {
            groups.push(g);
        }
    }
    let cols = groups.len().min(3);
    let rows = groups.len().div_ceil(cols);
    for (ti, t) in distinct.iter().enumerate() {
        let panels = groups
            .iter()
            .map(|g| {
                let members: Vec<&AgentSummary> = s
                    .agents
                    .iter()
                    .filter(|a| a.group.as_deref().unwrap_or("") == *g)
                    .collect();
                let epe = members.first().map(|a| a.episodes_per_epoch).unwrap_or(0);
                Panel {
                    title: format!("{g}: {epe} episodes per epoch"),
                    x_label: format!("epoch # of {}", t.title()),
                    y_label: "time to (re)learn (episodes)".into(),
                    series: members
                        .iter()
                        .map(|a| partial::drawable(relearn_series(&a.label, &a.tasks[ti], n_rot)))
                        .collect(),
                    log_x: false,
                    log_y: false,
                }
            })
            .collect();
        let stem = &cfg.report.figures[ti];
        let fig = Figure {
            title: title(
                cfg,
                s,
                stem,
                &format!(
                    "time to (re)learn {} for different epoch lengths (median of {} runs)",
                    t.title(),
                    s.seeds.len()
                ),
            ),
            note: note(cfg, s),
            rows,
            cols,
            panels,
        };
        plot::write_line_figure(&root.join(stem), &fig)?;
    }
    Ok(())
}

fn plot_curve(cfg: &DeepQConfig, s: &DeepQSummary, root: &Path) -> Result<()> {
    let task = cfg.tasks[0];
    let series = s
        .agents
        .iter()
        .filter_map(|a| {
            let c = a.curve.as_ref()?;
            Some(partial::drawable(Series {
                label: a.label.clone(),
                x: c.episodes.clone(),
                y: c.mean.clone(),
                err: (s.seeds.len() > 1).then(|| c.sd.clone()),
            }))
        })
        .collect();
    let stem = &cfg.report.figures[0];
    let window = cfg.curve_window();
    let fig = Figure {
        title: title(
            cfg,
            s,
            stem,
            &format!(
                "{}: {window}-test-episode moving average of reward (mean ± 1 s.d., {})",
                task.title(),
                plot::seeds(s.seeds.len())
            ),
        ),
        note: note(cfg, s),
        rows: 1,
        cols: 1,
        panels: vec![Panel {
            title: format!(
                "{}: {window}-test-episode moving average of reward",
                task.title()
            ),
            x_label: "training episode".into(),
            y_label: "reward per episode".into(),
            series,
            log_x: false,
            log_y: false,
        }],
    };
    plot::write_line_figure(&root.join(stem), &fig)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_counts_never_as_infinite() {
        assert_eq!(median_with_never(&[Some(1.0), None, Some(3.0)]), Some(3.0));
        assert_eq!(median_with_never(&[Some(1.0), None, None]), None);
        assert_eq!(median_with_never(&[Some(1.0), Some(2.0)]), Some(1.5));
        assert_eq!(median_with_never(&[Some(1.0), None]), None);
    }

    #[test]
    fn moving_average_is_trailing_and_partial_at_the_start() {
        let t: Vec<deep_q::TestEpisode> = (0..6)
            .map(|i| deep_q::TestEpisode {
                episode: (10 * (i + 1)) as f64,
                length: if i == 5 { 500.0 } else { 9.0 },
                ret: i as f64,
            })
            .collect();
        let c = curve(&[t.clone(), t], 3, 100, 500.0);
        assert_eq!(c.episodes, [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]);
        assert_eq!(c.mean, [0.0, 0.5, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(c.sd, [0.0; 6]);
        assert_eq!(c.last_fifth_mean, [5.0, 5.0]);
        assert_eq!(c.last_fifth_full_length, [1.0, 1.0]);
    }
}
