//! Policy consolidation's continual-learning metrics for `cascade report`.
//!
//! **policy consolidation** (ch. 4): the mean training return over the whole run and per
//!   task (the thesis' average performance), the final training return (last 10 %), and with
//!   evaluations each policy's final evaluation return; the training curve is the
//!   forward-transfer curve. No time to relearn: the training curve is binned at 50 points
//!   over the run, too coarse for times within a task period.
//!
//! A partial run is measured over each agent's horizon only: see [`crate::analysis::summary`].

use crate::analysis::metrics::*;
use crate::analysis::report::{Better, RunMetrics, SettingCurves};
use crate::experiment::policy_consolidation::figures::AgentSummary;

/// Policy consolidation's metrics (see the module docs) over `tasks`, from the summary's agents.
pub fn add(tasks: &[String], agents: &[AgentSummary], m: &mut RunMetrics) {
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
