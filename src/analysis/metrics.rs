//! The helpers the experiment kinds' continual-learning metrics are made with: the
//! per-seed series of a run's `summary.json`, the units a partial run includes, and the
//! rows of [`crate::analysis::report`]'s tables.

use std::path::Path;

use serde::de::DeserializeOwned;

use crate::analysis::plot::thousands;
use crate::analysis::report::{AgentValues, Better, MetricValues, RunMetrics};
use crate::error::{Error, Result};

/// The summary's `agents` list.
pub fn agents<T: DeserializeOwned>(path: &Path, v: &serde_json::Value) -> Result<Vec<T>> {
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
pub fn kept(m: &RunMetrics, agent: &str, per_seed: &[Vec<Option<f64>>]) -> Vec<Vec<Option<f64>>> {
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
pub fn horizon(m: &RunMetrics, agent: &str) -> Option<(u64, u64)> {
    let c = m.partial.as_ref()?;
    Some(c.horizon(agent).map_or((0, 0), |h| (h.done, h.total)))
}

/// In a partial run, which step bins (centres `steps`) lie wholly within `agent`'s horizon
/// (bins of equal width over its length); all of them in a finished run.
pub fn bins_within(m: &RunMetrics, agent: &str, steps: &[f64]) -> Vec<bool> {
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
pub fn step_horizon_note(m: &RunMetrics, agents: &[&str], what: &str) -> Option<String> {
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
pub fn seed_means(
    per_seed: &[Vec<Option<f64>>],
    points: &[usize],
    missing: &mut usize,
) -> Vec<f64> {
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

/// An empty metric (rows are pushed after): its id, title, definition, which direction is
/// better and the settings (columns) it is measured in.
pub fn metric(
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

/// One agent's row of a metric: its values per setting, each a list over seeds.
pub fn row(agent: &str, values: Vec<Vec<f64>>) -> AgentValues {
    AgentValues {
        agent: agent.into(),
        values,
    }
}

/// A seed's `(steps, values)` at the points it has among those `within` says.
pub fn points_within(steps: &[f64], s: &[Option<f64>], within: &[bool]) -> (Vec<f64>, Vec<f64>) {
    steps
        .iter()
        .zip(s)
        .zip(within)
        .filter_map(|((&x, v), &w)| Some((x, w.then_some(*v)??)))
        .unzip()
}

/// Per seed, the mean over columns (`v[column][seed]`); only when every column has every
/// seed (else empty: not defined).
pub fn across_columns(v: &[Vec<f64>]) -> Vec<f64> {
    let n = v.first().map_or(0, Vec::len);
    if n == 0 || v.iter().any(|c| c.len() != n) {
        return Vec::new();
    }
    (0..n)
        .map(|s| v.iter().map(|c| c[s]).sum::<f64>() / v.len() as f64)
        .collect()
}
