//! Continual SAC's continual-learning metrics for `cascade report`.
//!
//! **continual SAC** (ch. 5, Fig 5.4–5.12): per evaluation gravity (and their mean) the
//!   final evaluation return (the last evaluation), the forgetting `best so far − final`
//!   (gravities are settings without discrete task periods: each gravity's best evaluation
//!   stands for "the end of its training period"), and the area under the evaluation curve
//!   (its mean over the evaluated steps); the final training return (last 10 % of the
//!   steps). No time to relearn: a ramp has no discrete switch.
//!
//! A partial run is measured over each agent's horizon only: see [`crate::analysis::summary`].

use crate::analysis::metrics::*;
use crate::analysis::report::{Better, RunMetrics, SettingCurves};
use crate::experiment::continual_sac::figures::AgentCurves;

/// Continual SAC's metrics (see the module docs), from the summary's per-agent curves.
pub fn add(agents: &[AgentCurves], m: &mut RunMetrics) {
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
