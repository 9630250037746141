//! What the two chapter 4 kinds ([`crate::experiment::policy_consolidation`] and
//! [`crate::experiment::self_play`]) share: an agent's spec over the shared `[ppo]`
//! parameters and its checks, the update log's columns (CleanRL's diagnostics), and the
//! agent's checkpoint tensors.

use serde::{Deserialize, Serialize};

use crate::agent::ppo::{Ppo, PpoParams, RunningMeanStd, UpdateStats};
use crate::error::{Error, Result};
use crate::experiment::agents::AgentEntry;
use crate::experiment::check::Check;
use crate::nn::Adam;
use crate::rng::Rng;
use crate::run::rundir::Tensor;
use crate::run::runloop::{self, Unit};

/// One agent of the grid: a name, its own switching period if any, and what it changes of
/// the shared `[ppo]` parameters (any [`PpoParams`] field; `objective` must be given).
pub type PpoAgentSpec = AgentEntry<PpoOptions>;

/// The ch. 4 experiments' option per agent.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct PpoOptions {
    /// Switching period replacing the experiment's (Fig 4.5 compares periods).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switch_every: Option<u64>,
}

/// Check section `s`'s shared PPO settings `ppo` (first, so a bad one is named where it was
/// written), then its agents' names and each agent's full parameters.
pub fn check_agents(
    c: &Check<'_>,
    s: &str,
    ppo: &PpoParams,
    agents: &[PpoAgentSpec],
) -> Result<()> {
    ppo.check()
        .map_err(|(f, m)| Error::config(c.file, format!("{s}.ppo.{f}"), m))?;
    c.agent_names(s, agents.iter().map(|a| a.name.as_str()))?;
    for (i, a) in agents.iter().enumerate() {
        c.ensure(
            a.sets("objective"),
            &format!("{s}.agents[{i}].objective"),
            "missing: each agent names its objective (clip, fixed_kl, adaptive_kl or cascade)",
        )?;
        a.params(ppo)
            .and_then(|p| p.check())
            .map_err(|(f, m)| Error::config(c.file, format!("{s}.agents[{i}].{f}"), m))?;
    }
    Ok(())
}

/// Log one update — refused, ending the unit, if a loss or the gradient norm is not
/// finite ([`Unit::diverged`]): a row of `logs[0]` (the update file: `ids`, then the diagnostics of
/// [`UpdateStats`]), a row of `logs[1]` per neighbouring pair of policies (the first two
/// of `ids`, `k`, the KL), and the same to TensorBoard with the steps per second since
/// `rollout_start` (step, time); advances the progress bar by the rollout's steps.
pub fn log_update<const N: usize>(
    unit: &mut Unit<N>,
    logs: [usize; 2],
    ids: &[f64],
    stats: &UpdateStats,
    rollout_start: (u64, std::time::Instant),
) -> Result<()> {
    let (update, step) = (ids[0], ids[1]);
    let losses = [
        ("policy_loss", stats.policy_loss),
        ("value_loss", stats.value_loss),
        ("kl_loss", stats.kl_loss),
        ("grad_norm", stats.grad_norm),
    ];
    if let Some(bad) = runloop::non_finite(&losses) {
        return Err(unit.diverged(&format!("update {update} at step {step} ({bad})")));
    }
    let steps = step as u64 - rollout_start.0;
    let sps = steps as f64 / rollout_start.1.elapsed().as_secs_f64().max(1e-9);
    let mut row: Vec<Option<f64>> = ids.iter().map(|&v| Some(v)).collect();
    row.extend([
        Some(stats.policy_loss),
        Some(stats.value_loss),
        Some(stats.kl_loss),
        Some(stats.entropy),
        Some(stats.approx_kl),
        Some(stats.clip_fraction),
        Some(stats.explained_variance).filter(|v| v.is_finite()),
        Some(stats.beta),
        Some(stats.grad_norm),
    ]);
    unit.logs[logs[0]].row(&row)?;
    let s = step as i64;
    for (tag, v) in [
        ("losses/policy_loss", stats.policy_loss),
        ("losses/value_loss", stats.value_loss),
        ("losses/kl_loss", stats.kl_loss),
        ("losses/entropy", stats.entropy),
        ("losses/approx_kl", stats.approx_kl),
        ("losses/clip_fraction", stats.clip_fraction),
        ("losses/explained_variance", stats.explained_variance),
        ("charts/beta", stats.beta),
        ("charts/grad_norm", stats.grad_norm),
        ("charts/steps_per_second", sps),
    ] {
        unit.tb.add_scalar(tag, v as f32, s)?;
    }
    for (k, kl) in stats.neighbour_kl.iter().enumerate() {
        let row = [update, step, (k + 1) as f64, *kl];
        unit.logs[logs[1]].row(&row.map(Some))?;
        unit.tb
            .add_scalar(&format!("cascade/kl_{}_{}", k + 1, k + 2), *kl as f32, s)?;
    }
    unit.progress(steps);
    Ok(())
}

/// The diagnostic columns [`log_update`] writes after the ids.
const UPDATE_COLUMNS: [&str; 9] = [
    "policy_loss",
    "value_loss",
    "kl_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "explained_variance",
    "beta",
    "grad_norm",
];

/// An update log's header: `ids`, then the diagnostic columns [`log_update`] writes after
/// them (`N` must be their total: checked when the constant is built).
pub const fn update_header<const N: usize>(ids: &[&'static str]) -> [&'static str; N] {
    assert!(N == ids.len() + UPDATE_COLUMNS.len());
    let mut h = [""; N];
    let mut i = 0;
    while i < N {
        h[i] = if i < ids.len() {
            ids[i]
        } else {
            UPDATE_COLUMNS[i - ids.len()]
        };
        i += 1;
    }
    h
}

/// A tensor the checkpoint owns (the agent's are copied: a checkpoint is rare).
pub enum Owned {
    /// Single precision (networks, log-stds, Adam moments).
    F32(Vec<f32>),
    /// Double precision (normalisers, scalars, physics).
    F64(Vec<f64>),
}

impl Owned {
    /// The tensor as [`Unit::checkpoint`] takes it.
    pub fn view(&self) -> Tensor<'_> {
        match self {
            Owned::F32(v) => Tensor::F32(v),
            Owned::F64(v) => Tensor::F64(v),
        }
    }
}

/// Every network, log-std and Adam moment of `agent` (f32, exact), named `net{k}.…` as
/// [`restore_agent`] reads them; the Adam step counts go to `adam_t`.
pub fn agent_tensors(agent: &Ppo, adam_t: &mut Vec<u64>) -> Vec<(String, Owned)> {
    let mut out: Vec<(String, Owned)> = Vec::new();
    let mut f32s = |name: String, v: &[f32]| out.push((name, Owned::F32(v.to_vec())));
    adam_t.clear();
    for (k, net) in agent.nets().iter().enumerate() {
        f32s(format!("net{k}.mlp"), net.mlp.params());
        f32s(format!("net{k}.log_std"), &net.log_std);
        f32s(format!("net{k}.adam.m"), &net.adam.m);
        f32s(format!("net{k}.adam.v"), &net.adam.v);
        f32s(format!("net{k}.adam_log_std.m"), &net.adam_log_std.m);
        f32s(format!("net{k}.adam_log_std.v"), &net.adam_log_std.v);
        adam_t.extend([net.adam.t, net.adam_log_std.t]);
        if let (Some(v), Some(a)) = (&net.value, &net.adam_value) {
            f32s(format!("net{k}.value"), v.params());
            f32s(format!("net{k}.adam_value.m"), &a.m);
            f32s(format!("net{k}.adam_value.v"), &a.v);
            adam_t.push(a.t);
        }
    }
    out
}

/// Restore the rest of a PPO agent's state, which every loop checkpoints in its own tensor
/// layout: its observation and return normalisers (`rms`, flat as
/// [`RunningMeanStd::to_flat`] writes them, for `obs_dim` observations), its discounted return
/// per env `ret`, its β and its random stream. `Err` names the misshapen normaliser.
pub fn restore_normalisers(
    agent: &mut Ppo,
    obs_dim: usize,
    (obs_rms, ret_rms): (&[f64], &[f64]),
    ret: &[f64],
    beta: f64,
    rng: Rng,
) -> std::result::Result<(), String> {
    let obs_rms = RunningMeanStd::from_flat(obs_rms, obs_dim)
        .ok_or_else(|| "obs_rms has the wrong size".to_string())?;
    let ret_rms = RunningMeanStd::from_flat(ret_rms, 1)
        .ok_or_else(|| "ret_rms has the wrong size".to_string())?;
    agent.set_normaliser_state(obs_rms, ret_rms, ret, beta);
    agent.set_rng(rng);
    Ok(())
}

/// Restore what [`agent_tensors`] saved; `Err` names what is missing or misshapen.
pub fn restore_agent(
    agent: &mut Ppo,
    f32s: &std::collections::HashMap<String, Vec<f32>>,
    adam_t: &[u64],
) -> std::result::Result<(), String> {
    let mut t = adam_t.iter().copied();
    let mut next_t = || {
        t.next()
            .ok_or_else(|| "checkpoint lacks Adam step counts".to_string())
    };
    let get = |name: &str, len: usize| -> std::result::Result<&Vec<f32>, String> {
        let v = f32s
            .get(name)
            .ok_or_else(|| format!("checkpoint lacks {name}"))?;
        if v.len() != len {
            return Err(format!(
                "checkpoint {name} does not match the config's networks"
            ));
        }
        Ok(v)
    };
    let fill_adam = |a: &mut Adam, prefix: &str, t: u64| -> std::result::Result<(), String> {
        let n = a.m.len();
        a.m.copy_from_slice(get(&format!("{prefix}.m"), n)?);
        a.v.copy_from_slice(get(&format!("{prefix}.v"), n)?);
        a.t = t;
        Ok(())
    };
    for (k, net) in agent.nets_mut().iter_mut().enumerate() {
        let n = net.mlp.params().len();
        net.mlp
            .params_mut()
            .copy_from_slice(get(&format!("net{k}.mlp"), n)?);
        let a = net.log_std.len();
        net.log_std
            .copy_from_slice(get(&format!("net{k}.log_std"), a)?);
        fill_adam(&mut net.adam, &format!("net{k}.adam"), next_t()?)?;
        fill_adam(
            &mut net.adam_log_std,
            &format!("net{k}.adam_log_std"),
            next_t()?,
        )?;
        if let (Some(v), Some(ad)) = (&mut net.value, &mut net.adam_value) {
            let n = v.params().len();
            v.params_mut()
                .copy_from_slice(get(&format!("net{k}.value"), n)?);
            fill_adam(ad, &format!("net{k}.adam_value"), next_t()?)?;
        }
    }
    Ok(())
}
