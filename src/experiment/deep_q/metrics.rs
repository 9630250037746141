//! Deep Q-learning's continual-learning metrics for `cascade report`.
//!
//! **deep Q** (§3.3.2–3.3.3, Fig 3.4–3.11): per task, the time to (re)learn in training
//!   episodes on the first visit and on the revisits ("never" counted as the whole epoch, a
//!   lower bound, and counted in the notes); the mean test return of the task's last epoch
//!   and over all its epochs. Learning-curve figures (Fig 3.5, 3.9–3.11): the final return
//!   (mean test return over the last fifth), the area under the moving-average test curve
//!   (its mean over training episodes) and the episodes until the curve first reaches the
//!   task's "learnt" threshold (`deep_q.metrics.threshold`; "never" counted as the run's
//!   length); the curve is the forward-transfer curve.
//!
//! A partial run is measured over each agent's horizon only: see [`crate::analysis::summary`].

use crate::analysis::metrics::*;
use crate::analysis::plot::thousands;
use crate::analysis::report::{Better, RunMetrics, SettingCurves};
use crate::experiment::deep_q::figures::{AgentSummary, TaskSummary};
use crate::experiment::deep_q::{DeepQConfig, ReportKind};

/// Deep Q-learning's metrics (see the module docs), from the summary's agents.
pub fn add(d: &DeepQConfig, agents: &[AgentSummary], m: &mut RunMetrics) {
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
            let v = task_values(m, &a.name, a.episodes_per_epoch, t, h, &mut never);
            last_epochs.extend(v.last_epoch);
            times.extend(v.times);
            finals.push(v.last);
            areas.push(v.area);
            m.curves.push(v.curve);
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
        m.notes.push(partial_note(&cut));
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

fn deep_q_curve(d: &DeepQConfig, agents: &[AgentSummary], m: &mut RunMetrics) {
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

/// One task's values for an agent, per seed: the time to learn on the first visit and the
/// mean over the revisits, the final and mean test return, the test curve, and (in a partial
/// run) which epoch was the last.
struct TaskValues {
    times: [Vec<f64>; 2],
    last: Vec<f64>,
    area: Vec<f64>,
    curve: SettingCurves,
    last_epoch: Option<String>,
}

/// [`TaskValues`] of task `t` of agent `agent` within its horizon `h` (`None`: finished);
/// each "never" reached is counted in `never` and stands for the whole epoch.
fn task_values(
    m: &RunMetrics,
    agent: &str,
    episodes_per_epoch: u64,
    t: &TaskSummary,
    h: Option<(u64, u64)>,
    never: &mut usize,
) -> TaskValues {
    // The task's epochs within the agent's horizon (all of them in a finished run).
    let n = match h {
        None => t.epochs.len(),
        Some((h, _)) => t.epochs.iter().take_while(|&&e| e < h).count(),
    };
    let last_epoch = n
        .checked_sub(1)
        .map(|k| format!("epoch {} ({})", t.epochs[k], t.task));
    let censored: Vec<Vec<Option<f64>>> = kept(m, agent, &t.time_to_learn.per_seed)
        .iter()
        .map(|s| {
            s.iter()
                .take(n)
                .map(|v| {
                    Some(v.unwrap_or_else(|| {
                        *never += 1;
                        episodes_per_epoch as f64
                    }))
                })
                .collect()
        })
        .collect();
    let mut ignored = 0;
    let times = [
        seed_means(&censored, &(0..n.min(1)).collect::<Vec<_>>(), &mut ignored),
        seed_means(&censored, &(1..n).collect::<Vec<_>>(), &mut ignored),
    ];
    let per = kept(m, agent, &t.mean_test_return.per_seed);
    let last = seed_means(
        &per,
        &(n.saturating_sub(1)..n).collect::<Vec<_>>(),
        &mut ignored,
    );
    let area = seed_means(&per, &(0..n).collect::<Vec<_>>(), &mut ignored);
    let curve = SettingCurves {
        setting: t.task.clone(),
        agent: agent.to_string(),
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
    };
    TaskValues {
        times,
        last,
        area,
        curve,
        last_epoch,
    }
}

/// A partial run's note on how far each agent's metrics reach (`cut`: agent, text); one line
/// for all agents when they were cut alike.
fn partial_note(cut: &[(String, String)]) -> String {
    let each = if cut.len() > 1 && cut.iter().all(|c| c.1 == cut[0].1) {
        format!("every agent: {}", cut[0].1)
    } else {
        cut.iter()
            .map(|(a, t)| format!("{a}: {t}"))
            .collect::<Vec<_>>()
            .join("; ")
    };
    format!(
        "PARTIAL: metrics over the epochs every included unit of the agent's length completed \
         (\"never\" only within them) — {each}"
    )
}
