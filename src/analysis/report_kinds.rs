//! The continual-learning metrics of each experiment kind, from the per-seed series of a run
//! directory's `summary.json` (what `cascade plot` extracts from the units' metrics files),
//! as [`crate::analysis::report::MetricValues`] for [`crate::analysis::report`] to tabulate.
//!
//! [`read`] first refreshes `summary.json` (and the figures) from the units' metrics files
//! exactly as `cascade plot` does, when the directory holds them; a directory without them —
//! the committed `docs/results/*`, which keep only `summary.json` — is read from its
//! `summary.json` alone (whose per-seed series are those the metrics files gave).
//!
//! What each kind reports (per seed, then mean and intervals over seeds):
//! - **grid world** (§3.3.1, Fig 3.2): time to the first reward and to a good policy, in
//!   environment steps, in epoch 0 (learning from scratch) and after the switches (every
//!   later epoch starts with one), per goal and over all; the mean episode length per goal
//!   in its last epoch (final performance) and over all its epochs (area under the curve).
//!   Only the goal being trained is measured, so forgetting and forward transfer are not
//!   defined (said in the report's notes). An epoch with no value (no reward) is left out of
//!   the seed's mean, and counted in the notes.
//! - **deep Q** (§3.3.2–3.3.3, Fig 3.4–3.11): per task, the time to (re)learn in training
//!   episodes on the first visit and on the revisits ("never" counted as the whole epoch, a
//!   lower bound, and counted in the notes); the mean test return of the task's last epoch
//!   and over all its epochs. Learning-curve figures (Fig 3.5, 3.9–3.11): the final return
//!   (mean test return over the last fifth), the area under the moving-average test curve
//!   (its mean over training episodes) and the episodes until the curve first reaches the
//!   task's "learnt" threshold (`deep_q.metrics.threshold`; "never" counted as the run's
//!   length); the curve is the forward-transfer curve.
//! - **continual SAC** (ch. 5, Fig 5.4–5.12): per evaluation gravity (and their mean) the
//!   final evaluation return (the last evaluation), the forgetting `best so far − final`
//!   (gravities are settings without discrete task periods: each gravity's best evaluation
//!   stands for "the end of its training period"), and the area under the evaluation curve
//!   (its mean over the evaluated steps); the final training return (last 10 % of the
//!   steps). No time to relearn: a ramp has no discrete switch.
//! - **policy consolidation** (ch. 4): the mean training return over the whole run and per
//!   task (the thesis' average performance), the final training return (last 10 %), and with
//!   evaluations each policy's final evaluation return; the training curve is the
//!   forward-transfer curve. No time to relearn: the training curve is binned at 50 points
//!   over the run, too coarse for times within a task period.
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

use serde::de::DeserializeOwned;

use crate::analysis::partial::Completeness;
use crate::analysis::plot::thousands;
use crate::analysis::report::{AgentValues, Better, MetricValues, RunMetrics, SettingCurves};
use crate::analysis::stats::AcrossSeeds;
use crate::error::{Error, Result};
use crate::experiment::config::{ExperimentConfig, Kind};
use crate::experiment::deep_q::{DeepQConfig, ReportKind};
use crate::experiment::gridworld::GridworldConfig;
use crate::experiment::{continual_sac, deep_q, gridworld, policy_consolidation};
use crate::run;
use crate::run::rundir::run_dir;

/// Whether `cfg`'s kind has continual-learning metrics (the effective-learning-rate and
/// replay-age experiments have none; self-play's are its tournaments, `cascade tournament`).
pub fn supported(cfg: &ExperimentConfig) -> bool {
    !matches!(
        cfg.kind(),
        Kind::EffectiveLr(_) | Kind::ReplayAges(_) | Kind::SelfPlay(_)
    )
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
    let cfg = run::load_run_config(dir)?;
    if !supported(&cfg) {
        return Err(unsupported(&cfg, dir));
    }
    let has_units = run::grid(&cfg).is_some_and(|g| {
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

/// The metrics of a checked run directory, refreshing its `summary.json` (and figures and
/// `report.*`) from the units' metrics files first when it holds them, as `cascade plot`
/// does.
pub fn read(c: &Checked) -> Result<RunMetrics> {
    if c.has_units {
        run::replot(&c.dir)?;
    }
    let mut m = from_summary(&c.cfg, &c.dir)?;
    if !c.has_units {
        m.notes.insert(
            0,
            "read from summary.json: the directory holds no units' metrics files (its per-seed \
             series are those the metrics files gave when it was plotted)"
                .into(),
        );
    }
    Ok(m)
}

fn unsupported(cfg: &ExperimentConfig, dir: &Path) -> Error {
    let message = if matches!(cfg.kind(), Kind::SelfPlay(_)) {
        format!(
            "'{}' is a self-play run: its forgetting is measured against its own past by \
             `cascade tournament`, not by report's tables",
            cfg.name
        )
    } else {
        format!(
            "'{}' is not a continual-learning experiment (no tasks or settings to report on)",
            cfg.name
        )
    };
    Error::Invalid {
        path: dir.to_owned(),
        message,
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
    match cfg.kind() {
        Kind::Gridworld(g) => gridworld(g, &agents(&path, &summary)?, &mut m),
        Kind::DeepQ(d) => deep_q(d, &agents(&path, &summary)?, &mut m),
        Kind::ContinualSac(_) => continual_sac(&agents(&path, &summary)?, &mut m),
        Kind::PolicyConsolidation(p) => {
            policy_consolidation(&p.tasks, &agents(&path, &summary)?, &mut m)
        }
        Kind::EffectiveLr(_) | Kind::ReplayAges(_) | Kind::SelfPlay(_) => {
            return Err(unsupported(cfg, dir));
        }
    }
    if cfg.seeds.len() == 1 {
        m.notes
            .push("one seed: every interval has zero width (the numbers are that seed's)".into());
    }
    Ok(m)
}

/// The summary's `agents` list.
fn agents<T: DeserializeOwned>(path: &Path, v: &serde_json::Value) -> Result<Vec<T>> {
    let x = v.get("agents").ok_or_else(|| Error::Invalid {
        path: path.to_owned(),
        message: "no 'agents' field".into(),
    })?;
    serde_json::from_value(x.clone()).map_err(|e| Error::Invalid {
        path: path.to_owned(),
        message: format!("agents: {e}"),
    })
}

/// The per-seed series (`per_seed[i]` of seed `m.seeds[i]`) of `agent` that enter the metrics:
/// all of them in a finished run; in a partial one, its included units' only.
fn kept(m: &RunMetrics, agent: &str, per_seed: &[Vec<Option<f64>>]) -> Vec<Vec<Option<f64>>> {
    match &m.partial {
        None => per_seed.to_vec(),
        Some(c) => per_seed
            .iter()
            .zip(&m.seeds)
            .filter(|&(_, &seed)| c.included(agent, seed))
            .map(|(v, _)| v.clone())
            .collect(),
    }
}

/// In a partial run, `agent`'s horizon and length (epochs, episodes or steps); `None` in a
/// finished run.
fn horizon(m: &RunMetrics, agent: &str) -> Option<(u64, u64)> {
    let c = m.partial.as_ref()?;
    Some(c.horizon(agent).map_or((0, 0), |h| (h.done, h.total)))
}

/// In a partial run, which step bins (centres `steps`) lie wholly within `agent`'s horizon
/// (bins of equal width over its length); all of them in a finished run.
fn bins_within(m: &RunMetrics, agent: &str, steps: &[f64]) -> Vec<bool> {
    match horizon(m, agent) {
        None => vec![true; steps.len()],
        Some((h, total)) => {
            let n = steps.len().max(1) as f64;
            (0..steps.len())
                .map(|b| (b as f64 + 1.0) * total as f64 / n <= h as f64 * (1.0 + 1e-12))
                .collect()
        }
    }
}

/// A partial run's note on the agents' step horizons, e.g. `fifo: steps 0–800 of 1,400`;
/// agents with no unit in the metrics yet are left out (the excluded units are named apart).
fn step_horizon_note(m: &RunMetrics, agents: &[&str], what: &str) -> Option<String> {
    let c = m.partial.as_ref()?;
    let each: Vec<String> = agents
        .iter()
        .filter_map(|a| c.horizon(a).filter(|h| !h.seeds.is_empty()).map(|h| (a, h)))
        .map(|(a, h)| {
            format!(
                "{a}: steps 0–{} of {}",
                thousands(h.done),
                thousands(h.total)
            )
        })
        .collect();
    Some(format!(
        "PARTIAL: metrics over the steps every included unit ran ({}); {what}",
        each.join(", ")
    ))
}

/// Per seed, the mean of its values at `points` (absent ones left out and counted in
/// `missing`); a seed with none present gives no value.
fn seed_means(per_seed: &[Vec<Option<f64>>], points: &[usize], missing: &mut usize) -> Vec<f64> {
    per_seed
        .iter()
        .filter_map(|s| {
            let present: Vec<f64> = points
                .iter()
                .filter_map(|&p| s.get(p).copied().flatten())
                .collect();
            *missing += points.len() - present.len();
            (!present.is_empty()).then(|| present.iter().sum::<f64>() / present.len() as f64)
        })
        .collect()
}

fn metric(
    id: &str,
    title: &str,
    definition: &str,
    better: Better,
    settings: &[String],
) -> MetricValues {
    MetricValues {
        metric: id.into(),
        title: title.into(),
        definition: definition.into(),
        better,
        settings: settings.to_vec(),
        agents: Vec::new(),
    }
}

fn row(agent: &str, values: Vec<Vec<f64>>) -> AgentValues {
    AgentValues {
        agent: agent.into(),
        values,
    }
}

fn gridworld(g: &GridworldConfig, agents: &[gridworld::figures::AgentSummary], m: &mut RunMetrics) {
    let goals: Vec<String> = g
        .schedule
        .goals
        .iter()
        .map(|c| {
            serde_json::to_value(c)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default()
        })
        .collect();
    // A partial run: only the epochs every included unit completed (every agent has the
    // same schedule, so one horizon).
    let full = g.schedule.epochs as usize;
    let epochs = match &m.partial {
        None => full,
        Some(c) => c
            .horizons
            .iter()
            .map(|h| h.done as usize)
            .min()
            .unwrap_or(0),
    };
    let goal_of = |e: usize| e % goals.len();
    // Each goal's first epoch (epoch 0 learns from scratch, the next ones start with a switch
    // to a goal not seen yet), its revisits (a switch back: relearning), and all revisits.
    let n = goals.len();
    let mut time_settings: Vec<String> = goals
        .iter()
        .enumerate()
        .map(|(k, g)| format!("first visit: {g} (epoch {k})"))
        .collect();
    time_settings.extend(goals.iter().map(|g| format!("revisits: {g}")));
    time_settings.push(if m.partial.is_some() && epochs <= n {
        format!(
            "all revisits (none in epochs 0–{})",
            epochs.saturating_sub(1)
        )
    } else {
        format!("all revisits (epochs {n}–{})", epochs.saturating_sub(1))
    });
    let time_points: Vec<Vec<usize>> = (0..n)
        .map(|k| if k < epochs { vec![k] } else { vec![] })
        .chain((0..n).map(|k| (n..epochs).filter(|&e| goal_of(e) == k).collect()))
        .chain(std::iter::once((n..epochs).collect()))
        .collect();
    let mut goal_settings: Vec<String> = goals.iter().map(|k| format!("goal {k}")).collect();
    let last_epoch: Vec<Vec<usize>> = (0..goals.len())
        .map(|k| {
            (0..epochs)
                .filter(|&e| goal_of(e) == k)
                .max()
                .into_iter()
                .collect()
        })
        .collect();
    let mut all_epochs: Vec<Vec<usize>> = (0..goals.len())
        .map(|k| (0..epochs).filter(|&e| goal_of(e) == k).collect())
        .collect();
    all_epochs.push((0..epochs).collect());
    let final_settings = goal_settings.clone();
    goal_settings.push("all epochs".into());
    if m.partial.is_some() {
        let finals: Vec<String> = goals
            .iter()
            .zip(&last_epoch)
            .filter_map(|(g, e)| Some(format!("epoch {} for goal {g}", e.first()?)))
            .collect();
        m.notes.push(if epochs == 0 {
            format!(
                "PARTIAL: no epoch was completed by every included unit (of {full}), so no \
                 metric is computed"
            )
        } else {
            format!(
                "PARTIAL: metrics over epochs 0–{} only ({epochs} of {full}), the epochs every \
                 included unit completed; final performance at {}",
                epochs - 1,
                finals.join(", ")
            )
        });
    }
    let mut first = metric(
        "time_to_first_reward",
        "Time to first reward (§3.3)",
        "environment steps from the start of an epoch (every epoch after the first starts \
         with a goal switch) to the first reward; per seed the mean over the column's epochs",
        Better::Lower,
        &time_settings,
    );
    let mut good = metric(
        "time_to_good_policy",
        "Time to a good policy (§3.3)",
        &format!(
            "environment steps from the start of an epoch until the {}-episode mean length \
             drops below {}; per seed the mean over the column's epochs",
            g.metrics.window, g.metrics.good_policy_length
        ),
        Better::Lower,
        &time_settings,
    );
    let mut last = metric(
        "final_episode_length",
        "Final performance: mean episode length in the goal's last epoch",
        "mean episode length (steps) over the last epoch of each goal",
        Better::Lower,
        &final_settings,
    );
    let mut area = metric(
        "mean_episode_length",
        "Area under the curve: mean episode length over the goal's epochs",
        "per seed, the mean over the column's epochs of the epoch's mean episode length (steps)",
        Better::Lower,
        &goal_settings,
    );
    let mut missing = 0;
    for a in agents {
        let pick = |c: &AcrossSeeds, pts: &[Vec<usize>], missing: &mut usize| -> Vec<Vec<f64>> {
            let per_seed = kept(m, &a.name, &c.per_seed);
            pts.iter()
                .map(|p| seed_means(&per_seed, p, missing))
                .collect()
        };
        first.agents.push(row(
            &a.name,
            pick(&a.time_to_first_reward, &time_points, &mut missing),
        ));
        good.agents.push(row(
            &a.name,
            pick(&a.time_to_good_policy, &time_points, &mut missing),
        ));
        let mut ignored = 0;
        last.agents.push(row(
            &a.name,
            pick(&a.mean_length, &last_epoch, &mut ignored),
        ));
        area.agents.push(row(
            &a.name,
            pick(&a.mean_length, &all_epochs, &mut ignored),
        ));
    }
    m.metrics.extend([first, good, last, area]);
    if missing > 0 {
        m.notes.push(format!(
            "{missing} agent-seed-epoch times are missing (criterion never met in the epoch) \
             and left out of their seed's mean"
        ));
    }
    m.notes.push(
        "forgetting and forward transfer are not defined for the grid world: only the goal \
         being trained is measured"
            .into(),
    );
}

fn deep_q(d: &DeepQConfig, agents: &[deep_q::figures::AgentSummary], m: &mut RunMetrics) {
    if d.report.kind == ReportKind::Curve {
        return deep_q_curve(d, agents, m);
    }
    let tasks: Vec<String> = agents
        .first()
        .map(|a| a.tasks.iter().map(|t| t.task.clone()).collect())
        .unwrap_or_default();
    let time_settings: Vec<String> = tasks
        .iter()
        .flat_map(|t| [format!("{t}: first visit"), format!("{t}: revisits")])
        .collect();
    let mut ttl = metric(
        "time_to_relearn",
        "Time to (re)learn (§3.3.2)",
        "training episodes from the start of the task's epoch until the moving average of \
         test returns is above the task's threshold; \"never\" counted as the whole epoch (a \
         lower bound); per seed the first visit, and the mean over the revisits",
        Better::Lower,
        &time_settings,
    );
    let mut fin = metric(
        "final_test_return",
        "Final performance: mean test return in the task's last epoch",
        "mean test-episode return during the last epoch of the task",
        Better::Higher,
        &tasks,
    );
    let mut area = metric(
        "mean_test_return",
        "Area under the curve: mean test return over the task's epochs",
        "per seed, the mean over the task's epochs of the epoch's mean test return",
        Better::Higher,
        &tasks,
    );
    let mut never = 0;
    let mut cut = Vec::new();
    for a in agents {
        let mut times = Vec::new();
        let (mut finals, mut areas) = (Vec::new(), Vec::new());
        let h = horizon(m, &a.name);
        let mut last_epochs = Vec::new();
        for t in &a.tasks {
            // The task's epochs within the agent's horizon (all of them in a finished run).
            let n = match h {
                None => t.epochs.len(),
                Some((h, _)) => t.epochs.iter().take_while(|&&e| e < h).count(),
            };
            if let Some(e) = n.checked_sub(1).map(|k| t.epochs[k]) {
                last_epochs.push(format!("epoch {e} ({})", t.task));
            }
            let censored: Vec<Vec<Option<f64>>> = kept(m, &a.name, &t.time_to_learn.per_seed)
                .iter()
                .map(|s| {
                    s.iter()
                        .take(n)
                        .map(|v| {
                            Some(v.unwrap_or_else(|| {
                                never += 1;
                                a.episodes_per_epoch as f64
                            }))
                        })
                        .collect()
                })
                .collect();
            let mut ignored = 0;
            times.push(seed_means(
                &censored,
                &(0..n.min(1)).collect::<Vec<_>>(),
                &mut ignored,
            ));
            times.push(seed_means(
                &censored,
                &(1..n).collect::<Vec<_>>(),
                &mut ignored,
            ));
            let per = kept(m, &a.name, &t.mean_test_return.per_seed);
            finals.push(seed_means(
                &per,
                &(n.saturating_sub(1)..n).collect::<Vec<_>>(),
                &mut ignored,
            ));
            areas.push(seed_means(&per, &(0..n).collect::<Vec<_>>(), &mut ignored));
            m.curves.push(SettingCurves {
                setting: t.task.clone(),
                agent: a.name.clone(),
                curves: per
                    .iter()
                    .map(|s| {
                        s.iter()
                            .take(n)
                            .enumerate()
                            .filter_map(|(k, v)| Some((k as f64, (*v)?)))
                            .unzip()
                    })
                    .collect(),
            });
        }
        if let Some((h, total)) = h {
            cut.push((
                a.name.clone(),
                if h == 0 {
                    format!("no epoch (of {total})")
                } else {
                    format!(
                        "epochs 0–{} of {total}, final performance at {}",
                        h - 1,
                        last_epochs.join(", ")
                    )
                },
            ));
        }
        ttl.agents.push(row(&a.name, times));
        fin.agents.push(row(&a.name, finals));
        area.agents.push(row(&a.name, areas));
    }
    if !cut.is_empty() {
        // One line for all agents when they were cut alike.
        let each = if cut.len() > 1 && cut.iter().all(|c| c.1 == cut[0].1) {
            format!("every agent: {}", cut[0].1)
        } else {
            cut.iter()
                .map(|(a, t)| format!("{a}: {t}"))
                .collect::<Vec<_>>()
                .join("; ")
        };
        m.notes.push(format!(
            "PARTIAL: metrics over the epochs every included unit of the agent's length \
             completed (\"never\" only within them) — {each}"
        ));
    }
    m.metrics.extend([ttl, fin, area]);
    if never > 0 {
        m.notes.push(format!(
            "{never} agent-seed-epoch times to (re)learn are \"never\", counted as the epoch's \
             length"
        ));
    }
    m.notes.push(
        "forgetting is not defined for these runs: only the task being trained is tested".into(),
    );
}

fn deep_q_curve(d: &DeepQConfig, agents: &[deep_q::figures::AgentSummary], m: &mut RunMetrics) {
    let settings = vec!["test curve".to_string()];
    let threshold = d
        .tasks
        .first()
        .map_or(f64::NAN, |&t| d.metrics.threshold.get(t));
    let mut fin = metric(
        "final_test_return",
        "Final performance: mean test return over the last fifth",
        "mean test-episode return over the last fifth of the run",
        Better::Higher,
        &settings,
    );
    let mut area = metric(
        "test_curve_auc",
        "Area under the curve: mean of the moving-average test curve",
        "mean over training episodes of the moving average of test returns",
        Better::Higher,
        &settings,
    );
    let mut time = metric(
        "time_to_threshold",
        "Time to learn: episodes until the test curve reaches the threshold",
        &format!(
            "training episodes until the moving average of test returns first reaches {threshold} \
             (the first task's threshold); \"never\" counted as the run's length"
        ),
        Better::Lower,
        &settings,
    );
    let mut never = 0;
    let mut cut = Vec::new();
    for a in agents {
        let Some(c) = &a.curve else { continue };
        // A partial run's curves end where every included seed's tests do: "never" is
        // counted as that length (a lower bound), not the run's.
        let length = match horizon(m, &a.name) {
            None => a.total_episodes as f64,
            Some((_, total)) => {
                let end = c.episodes.last().copied().unwrap_or(0.0);
                cut.push(format!(
                    "{}: to training episode {} of {}",
                    a.name,
                    thousands(end as u64),
                    thousands(total)
                ));
                end
            }
        };
        let curves: Vec<(Vec<f64>, Vec<f64>)> = c
            .per_seed
            .iter()
            .map(|s| (c.episodes.clone(), s.clone()))
            .collect();
        let (mut areas, mut times) = (Vec::new(), Vec::new());
        for (x, y) in &curves {
            let Ok(curve) = crate::analysis::cl_metrics::Curve::new(x, y) else {
                continue;
            };
            if x.len() >= 2 {
                areas.push(crate::analysis::cl_metrics::auc(
                    curve,
                    x[0],
                    x[x.len() - 1],
                ));
            }
            times.push(
                crate::analysis::cl_metrics::time_to_threshold(curve, 0.0, 1, threshold)
                    .unwrap_or_else(|| {
                        never += 1;
                        length
                    }),
            );
        }
        fin.agents
            .push(row(&a.name, vec![c.last_fifth_mean.clone()]));
        area.agents.push(row(&a.name, vec![areas]));
        time.agents.push(row(&a.name, vec![times]));
        m.curves.push(SettingCurves {
            setting: settings[0].clone(),
            agent: a.name.clone(),
            curves,
        });
    }
    m.metrics.extend([fin, area, time]);
    if !cut.is_empty() {
        m.notes.push(format!(
            "PARTIAL: the curves are over the test episodes every included seed ran ({}); \
             final performance over their last fifth, and \"never\" counted as their length",
            cut.join("; ")
        ));
    }
    if never > 0 {
        m.notes.push(format!(
            "{never} agent-seed curves never reach the threshold, counted as the run's length"
        ));
    }
}

/// A seed's `(steps, values)` at the points it has among those `within` says.
fn points_within(steps: &[f64], s: &[Option<f64>], within: &[bool]) -> (Vec<f64>, Vec<f64>) {
    steps
        .iter()
        .zip(s)
        .zip(within)
        .filter_map(|((&x, v), &w)| Some((x, w.then_some(*v)??)))
        .unzip()
}

fn continual_sac(agents: &[continual_sac::figures::AgentCurves], m: &mut RunMetrics) {
    let gravities: Vec<f64> = agents
        .first()
        .map(|a| a.eval_by_gravity.iter().map(|g| g.0).collect())
        .unwrap_or_default();
    let mut settings: Vec<String> = gravities.iter().map(|g| format!("g = {g}")).collect();
    if gravities.len() > 1 {
        settings.push("mean over gravities".into());
    }
    let mut fin = metric(
        "final_eval_return",
        "Final performance: last evaluation return",
        "return of the last evaluation episode at each evaluation gravity",
        Better::Higher,
        &settings,
    );
    let mut forget = metric(
        "forgetting",
        "Forgetting: best evaluation so far − final",
        "per evaluation gravity, the best evaluation return of the run minus the last (no \
         discrete tasks: the best stands for the end of the gravity's training period)",
        Better::Lower,
        &settings,
    );
    let mut area = metric(
        "eval_auc",
        "Area under the curve: mean evaluation return over the run",
        "per evaluation gravity, the mean of the piecewise-linear evaluation curve over the \
         evaluated steps",
        Better::Higher,
        &settings,
    );
    let train_setting = vec!["training (current gravity)".to_string()];
    let mut train = metric(
        "final_train_return",
        "Final training return (last 10 % of the steps)",
        "mean return of the training episodes ending in the last 10 % of the run's steps",
        Better::Higher,
        &train_setting,
    );
    for a in agents {
        let (mut f, mut g, mut u) = (Vec::new(), Vec::new(), Vec::new());
        // A partial run: the included seeds' evaluations in the bins within the horizon.
        let within = bins_within(m, &a.name, &a.eval_steps);
        for (gravity, c) in &a.eval_by_gravity {
            let seeds: Vec<(Vec<f64>, Vec<f64>)> = kept(m, &a.name, &c.per_seed)
                .iter()
                .map(|s| points_within(&a.eval_steps, s, &within))
                .filter(|(x, _)| !x.is_empty())
                .collect();
            f.push(seeds.iter().map(|(_, y)| y[y.len() - 1]).collect());
            g.push(
                seeds
                    .iter()
                    .map(|(_, y)| y.iter().copied().fold(f64::MIN, f64::max) - y[y.len() - 1])
                    .collect(),
            );
            u.push(
                seeds
                    .iter()
                    .filter(|(x, _)| x.len() >= 2)
                    .filter_map(|(x, y)| {
                        let c = crate::analysis::cl_metrics::Curve::new(x, y).ok()?;
                        Some(crate::analysis::cl_metrics::auc(c, x[0], x[x.len() - 1]))
                    })
                    .collect(),
            );
            m.curves.push(SettingCurves {
                setting: format!("g = {gravity}"),
                agent: a.name.clone(),
                curves: seeds,
            });
        }
        if gravities.len() > 1 {
            for v in [&mut f, &mut g, &mut u] {
                let mean = across_columns(v);
                v.push(mean);
            }
        }
        fin.agents.push(row(&a.name, f));
        forget.agents.push(row(&a.name, g));
        area.agents.push(row(&a.name, u));
        train.agents.push(row(
            &a.name,
            vec![a.final_train.iter().flatten().copied().collect()],
        ));
    }
    m.metrics.extend([fin, forget, area, train]);
    let names: Vec<&str> = agents.iter().map(|a| a.name.as_str()).collect();
    if let Some(n) = step_horizon_note(
        m,
        &names,
        "final, best and area over the evaluations in the step bins wholly within them, the \
         final training return over their last tenth",
    ) {
        m.notes.push(n);
    }
    m.notes.push(
        "time to relearn is not defined for continual SAC: gravity moves without discrete \
         switches"
            .into(),
    );
}

/// Per seed, the mean over columns (`v[column][seed]`); only when every column has every
/// seed (else empty: not defined).
fn across_columns(v: &[Vec<f64>]) -> Vec<f64> {
    let n = v.first().map_or(0, Vec::len);
    if n == 0 || v.iter().any(|c| c.len() != n) {
        return Vec::new();
    }
    (0..n)
        .map(|s| v.iter().map(|c| c[s]).sum::<f64>() / v.len() as f64)
        .collect()
}

fn policy_consolidation(
    tasks: &[String],
    agents: &[policy_consolidation::figures::AgentSummary],
    m: &mut RunMetrics,
) {
    // Numbered: the same env may be two tasks (e.g. two copies in a test).
    let mut settings: Vec<String> = tasks
        .iter()
        .enumerate()
        .map(|(k, t)| format!("task {}: {t}", k + 1))
        .collect();
    if tasks.len() > 1 {
        settings.push("all".into());
    }
    let mut avg = metric(
        "mean_train_return",
        "Average performance: mean training return",
        "mean return of the training episodes over the whole run, on each task and on all",
        Better::Higher,
        &settings,
    );
    let all = vec!["all".to_string()];
    let mut fin = metric(
        "final_train_return",
        "Final training return (last 10 % of the steps)",
        "mean return of the training episodes ending in the last 10 % of the run's steps",
        Better::Higher,
        &all,
    );
    // Every policy any agent evaluated (a cascade has several, the baselines one).
    let mut policies: Vec<String> = Vec::new();
    for p in agents.iter().flat_map(|a| a.eval.iter().map(|e| &e.0)) {
        if !policies.contains(p) {
            policies.push(p.clone());
        }
    }
    let mut ev = metric(
        "final_eval_return",
        "Final evaluation return per policy",
        "the last evaluation of each policy of the cascade on the evaluation env",
        Better::Higher,
        &policies,
    );
    let present = |v: &[Option<f64>]| v.iter().flatten().copied().collect::<Vec<f64>>();
    for a in agents {
        let mut values: Vec<Vec<f64>> = a.mean_return_per_task.iter().map(|v| present(v)).collect();
        if tasks.len() > 1 {
            values.push(present(&a.mean_return));
        }
        avg.agents.push(row(&a.name, values));
        fin.agents
            .push(row(&a.name, vec![present(&a.final_return)]));
        // A partial run: the included seeds' curves in the bins within the horizon (the
        // means above are over the horizon already).
        let within = bins_within(m, &a.name, &a.eval_steps);
        ev.agents.push(row(
            &a.name,
            policies
                .iter()
                .map(|p| match a.eval.iter().find(|e| &e.0 == p) {
                    None => Vec::new(),
                    Some((_, c)) => kept(m, &a.name, &c.per_seed)
                        .iter()
                        .filter_map(|s| points_within(&a.eval_steps, s, &within).1.last().copied())
                        .collect(),
                })
                .collect(),
        ));
        let within = bins_within(m, &a.name, &a.steps);
        m.curves.push(SettingCurves {
            setting: "training return".into(),
            agent: a.name.clone(),
            curves: kept(m, &a.name, &a.train_return.per_seed)
                .iter()
                .map(|s| points_within(&a.steps, s, &within))
                .filter(|(x, _)| !x.is_empty())
                .collect(),
        });
    }
    m.metrics.extend([avg, fin]);
    let names: Vec<&str> = agents.iter().map(|a| a.name.as_str()).collect();
    if let Some(n) = step_horizon_note(
        m,
        &names,
        "mean returns over them, the final training return over their last tenth, the final \
         evaluation the last in the step bins wholly within them",
    ) {
        m.notes.push(n);
    }
    if !policies.is_empty() {
        m.metrics.push(ev);
    }
    m.notes.push(
        "time to relearn is not computed for chapter 4: the training curve is binned at 50 \
         points over the run, too coarse for times within a task period"
            .into(),
    );
}
