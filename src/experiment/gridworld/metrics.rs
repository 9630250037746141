//! The grid world's continual-learning metrics for `cascade report`.
//!
//! **grid world** (§3.3.1, Fig 3.2): time to the first reward and to a good policy, in
//!   environment steps, in epoch 0 (learning from scratch) and after the switches (every
//!   later epoch starts with one), per goal and over all; the mean episode length per goal
//!   in its last epoch (final performance) and over all its epochs (area under the curve).
//!   Only the goal being trained is measured, so forgetting and forward transfer are not
//!   defined (said in the report's notes). An epoch with no value (no reward) is left out of
//!   the seed's mean, and counted in the notes.
//!
//! A partial run is measured over each agent's horizon only: see [`crate::analysis::summary`].

use crate::analysis::metrics::*;
use crate::analysis::report::{Better, RunMetrics};
use crate::analysis::stats::AcrossSeeds;
use crate::experiment::gridworld::GridworldConfig;
use crate::experiment::gridworld::figures::AgentSummary;

/// The grid world's metrics (see the module docs), from the summary's agents.
pub fn add(g: &GridworldConfig, agents: &[AgentSummary], m: &mut RunMetrics) {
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
    let Columns {
        time_settings,
        time_points,
        goal_settings,
        final_settings,
        last_epoch,
        all_epochs,
    } = columns(&goals, epochs, m.partial.is_some());
    if m.partial.is_some() {
        m.notes
            .push(partial_note(&goals, &last_epoch, epochs, full));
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

/// The columns of the grid world's tables over the first `epochs` epochs: the time metrics'
/// settings and each one's epochs, and the per-goal settings with each goal's last epoch and
/// all its epochs.
struct Columns {
    time_settings: Vec<String>,
    time_points: Vec<Vec<usize>>,
    goal_settings: Vec<String>,
    final_settings: Vec<String>,
    last_epoch: Vec<Vec<usize>>,
    all_epochs: Vec<Vec<usize>>,
}

/// The [`Columns`] for `goals` visited in turn over `epochs` epochs (`partial`: of an
/// unfinished run, whose revisits may not have started).
fn columns(goals: &[String], epochs: usize, partial: bool) -> Columns {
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
    time_settings.push(if partial && epochs <= n {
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
    Columns {
        time_settings,
        time_points,
        goal_settings,
        final_settings,
        last_epoch,
        all_epochs,
    }
}

/// A partial run's note: the epochs measured and where final performance was taken.
fn partial_note(goals: &[String], last_epoch: &[Vec<usize>], epochs: usize, full: usize) -> String {
    let finals: Vec<String> = goals
        .iter()
        .zip(last_epoch)
        .filter_map(|(g, e)| Some(format!("epoch {} for goal {g}", e.first()?)))
        .collect();
    if epochs == 0 {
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
    }
}
