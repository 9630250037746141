//! Chapter 4's single-agent experiments (§4.4.1, §4.4.3, §4.8.1; Table 4.1): PPO baselines
//! and the policy-consolidation agent ([`crate::agent::ppo`]) on alternating pairs of
//! MuJoCo tasks or on one task.
//!
//! - **Tasks**: `tasks` lists one env id (single task, Fig 4.2b) or several, alternated
//!   every `switch_every` steps (Fig 4.2a: 1 M steps for 20 M). The agent is told nothing at
//!   a switch — no task id, no signal (§4.4: consolidation without task boundaries). A
//!   switch happens at the first rollout boundary at or after each multiple of
//!   `switch_every` (the author's code ran ⌊1 M / 2048⌋ whole rollouts per task); the
//!   episode in progress is cut there (and not logged) and the new task's env is reset.
//!   `reset_normaliser_at_switch` reproduces the author's code, which built a new
//!   `VecNormalize` for every task; off by default.
//! - **Metrics**: `episodes.csv` — every finished training episode (raw return, on the
//!   current task); `updates.csv` + TensorBoard — CleanRL's per-update diagnostics and the
//!   KL between neighbouring policies (steps per second in TensorBoard only: the CSV files
//!   are bit-identical across runs); `evals.csv` — optional deterministic evaluations of
//!   every policy of the cascade on a fixed env (Fig 4.4a) every `eval.every` steps.
//! - **Scale**: `--scale` runs the first fraction of the steps with the same switching
//!   period (fewer switches), whole rollouts (the last one may pass the total).
//! - **Checkpoints**: at the first update boundary after every `checkpoint_every` steps:
//!   every network, log-std and Adam moment, the normalisers, the env's whole MuJoCo
//!   integration state mid-episode and every random stream, so a resumed run continues bit
//!   for bit.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::config::Check;
use super::rundir::{self, CsvLog, RunControl, Tensor};
use super::tensorboard::EventWriter;
use crate::agent::ppo::{Objective, Ppo, PpoParams, RunningMeanStd, Truncation};
use crate::env::{Env, Pendulum, Space, TimeLimit};
use crate::error::{Error, Result};
use crate::memory::policy::KlDirection;
use crate::nn::Adam;
use crate::rng::{self, Rng};

/// One agent of the grid: a name and what it changes of the shared `[ppo]` parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PpoAgentSpec {
    /// Name (its run directory).
    pub name: String,
    /// The objective.
    pub objective: Objective,
    /// Clip coefficient ε (`clip`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip_range: Option<f32>,
    /// β (fixed-KL; adaptive's initial β; PC's β).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta: Option<f64>,
    /// Direction of each policy's own KL term.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kl_direction: Option<KlDirection>,
    /// PC: N.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_policies: Option<usize>,
    /// PC: ω.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omega: Option<f64>,
    /// PC: ω_(1,2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omega12: Option<f64>,
    /// Switching period replacing the experiment's (Fig 4.5 compares periods).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switch_every: Option<u64>,
}

impl PpoAgentSpec {
    /// The agent's full parameters: `base` with this spec's changes.
    pub fn params(&self, base: &PpoParams) -> PpoParams {
        let mut p = base.clone();
        p.objective = self.objective;
        if let Some(v) = self.clip_range {
            p.clip_range = v;
        }
        if let Some(v) = self.beta {
            p.beta = v;
        }
        if let Some(v) = self.kl_direction {
            p.kl_direction = v;
        }
        if let Some(v) = self.n_policies {
            p.n_policies = v;
        }
        if let Some(v) = self.omega {
            p.omega = v;
        }
        if let Some(v) = self.omega12 {
            p.omega12 = v;
        }
        p
    }
}

/// Evaluations of the cascade's policies on a fixed env (Fig 4.4a).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// The env id evaluated on.
    pub env: String,
    /// Evaluate at the first update boundary after every this many steps.
    pub every: u64,
    /// Deterministic (mean-action) episodes per policy and evaluation.
    #[serde(default = "one")]
    pub episodes: u64,
    /// Evaluate every policy of the cascade (`true`) or the visible one only.
    #[serde(default = "yes")]
    pub all_policies: bool,
}

fn one() -> u64 {
    1
}

fn yes() -> bool {
    true
}

/// The `[policy_consolidation]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConsolidationConfig {
    /// Env ids: one (single task) or several, alternated.
    pub tasks: Vec<String>,
    /// Steps per task before the next one (alternating; Table 4.1: 1 M).
    #[serde(default = "default_switch")]
    pub switch_every: u64,
    /// Steps per run at scale 1 (Table 4.1: 20 M; Humanoid single task 50 M).
    pub total_steps: u64,
    /// Forget the normalisers' statistics at each switch (the author's code; default off).
    #[serde(default)]
    pub reset_normaliser_at_switch: bool,
    /// The agents.
    pub agents: Vec<PpoAgentSpec>,
    /// Hyperparameters shared by the agents (Table 4.1).
    #[serde(default)]
    pub ppo: PpoParams,
    /// Optional evaluations (Fig 4.4a).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval: Option<EvalConfig>,
    /// Checkpoint at the first update boundary after every this many steps.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: u64,
    /// Episode step limit replacing the env's own (smoke tests only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode_steps: Option<u64>,
    /// A line under every figure's title: how a dedicated reduced config departs from the
    /// thesis' scale.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub figure_note: Option<String>,
}

fn default_switch() -> u64 {
    1_000_000
}

fn default_checkpoint_every() -> u64 {
    100_000
}

impl PolicyConsolidationConfig {
    /// Check every value.
    pub fn validate(&self, c: &Check<'_>) -> Result<()> {
        let s = "policy_consolidation";
        c.ensure(
            !self.tasks.is_empty() && self.tasks.len() <= 16,
            &format!("{s}.tasks"),
            "must list 1 to 16 env ids",
        )?;
        for (i, t) in self.tasks.iter().enumerate() {
            check_env_id(c, &format!("{s}.tasks[{i}]"), t)?;
        }
        c.at_least(&format!("{s}.total_steps"), self.total_steps, 1)?;
        c.ensure(
            self.total_steps <= 1 << 40,
            &format!("{s}.total_steps"),
            "must be at most 2^40",
        )?;
        c.at_least(&format!("{s}.switch_every"), self.switch_every, 1)?;
        c.at_least(&format!("{s}.checkpoint_every"), self.checkpoint_every, 1)?;
        c.agent_names(s, self.agents.iter().map(|a| a.name.as_str()))?;
        for (i, a) in self.agents.iter().enumerate() {
            a.params(&self.ppo)
                .check()
                .map_err(|(f, m)| Error::config(c.file, format!("{s}.agents[{i}].{f}"), m))?;
            if let Some(n) = a.switch_every {
                c.at_least(&format!("{s}.agents[{i}].switch_every"), n, 1)?;
            }
        }
        self.ppo
            .check()
            .map_err(|(f, m)| Error::config(c.file, format!("{s}.ppo.{f}"), m))?;
        if let Some(e) = &self.eval {
            check_env_id(c, &format!("{s}.eval.env"), &e.env)?;
            c.at_least(&format!("{s}.eval.every"), e.every, 1)?;
            c.at_least(&format!("{s}.eval.episodes"), e.episodes, 1)?;
        }
        if let Some(n) = self.episode_steps {
            c.at_least(&format!("{s}.episode_steps"), n, 1)?;
        }
        Ok(())
    }

    /// Fail with one line if this build cannot make one of the envs.
    pub fn check_available(&self) -> Result<()> {
        for id in self.tasks.iter().chain(self.eval.iter().map(|e| &e.env)) {
            make_env(id, None)?;
        }
        Ok(())
    }

    /// Steps per run at `scale`.
    pub fn total_steps(&self, scale: f64) -> u64 {
        ((self.total_steps as f64 * scale).round() as u64).max(1)
    }

    /// The switching period of `agent`.
    pub fn switch_every(&self, agent: &PpoAgentSpec) -> u64 {
        agent.switch_every.unwrap_or(self.switch_every)
    }
}

/// Env ids these experiments accept.
const ENV_IDS: [&str; 9] = [
    "Pendulum-v1",
    "HalfCheetah-v5",
    "HalfCheetahBigLeg",
    "Walker2d-v5",
    "Walker2dBigLeg",
    "Humanoid-v5",
    "HumanoidSmallLeg",
    "HumanoidBigLeg",
    "Ant-v5",
];

fn check_env_id(c: &Check<'_>, field: &str, id: &str) -> Result<()> {
    c.ensure(
        ENV_IDS.contains(&id),
        field,
        &format!("unknown env `{id}`, expected one of {}", ENV_IDS.join(", ")),
    )
}

/// An env PPO can drive and a checkpoint can freeze mid-episode.
pub trait PpoEnv: Env<Obs = Vec<f64>, Action = Vec<f64>> + Send {
    /// Everything needed to continue the current episode exactly: random stream, steps into
    /// the episode, physics state.
    fn snapshot(&self) -> (Rng, u64, Vec<f64>);
    /// Restore a [`Self::snapshot`].
    fn restore(&mut self, rng: Rng, elapsed: u64, physics: &[f64]) -> Result<()>;
}

impl PpoEnv for TimeLimit<Pendulum> {
    fn snapshot(&self) -> (Rng, u64, Vec<f64>) {
        let (th, thdot) = self.inner().state();
        (self.inner().rng().clone(), self.elapsed(), vec![th, thdot])
    }
    fn restore(&mut self, rng: Rng, elapsed: u64, physics: &[f64]) -> Result<()> {
        let [th, thdot] = physics else {
            return Err(Error::Run(
                "Pendulum-v1: physics state must have 2 values".into(),
            ));
        };
        self.inner_mut().set_state(*th, *thdot);
        self.inner_mut().set_rng(rng);
        self.set_elapsed(elapsed);
        Ok(())
    }
}

#[cfg(feature = "mujoco")]
impl PpoEnv for TimeLimit<crate::env::mujoco::MujocoEnv> {
    fn snapshot(&self) -> (Rng, u64, Vec<f64>) {
        (
            self.inner().rng().clone(),
            self.elapsed(),
            self.inner().physics_state(),
        )
    }
    fn restore(&mut self, rng: Rng, elapsed: u64, physics: &[f64]) -> Result<()> {
        self.inner_mut().set_physics_state(physics)?;
        self.inner_mut().set_rng(rng);
        self.set_elapsed(elapsed);
        Ok(())
    }
}

/// Make env `id`, limited to `episode_steps` per episode (default: its own limit).
pub fn make_env(id: &str, episode_steps: Option<u64>) -> Result<Box<dyn PpoEnv>> {
    if id == "Pendulum-v1" {
        let e = Pendulum::new(crate::env::pendulum::DEFAULT_GRAVITY);
        return Ok(match episode_steps {
            Some(n) => Box::new(TimeLimit::new(e, n)),
            None => Box::new(e.with_time_limit()),
        });
    }
    make_mujoco(id, episode_steps)
}

#[cfg(feature = "mujoco")]
fn make_mujoco(id: &str, episode_steps: Option<u64>) -> Result<Box<dyn PpoEnv>> {
    let e = crate::env::mujoco::MujocoEnv::make(id)?;
    Ok(Box::new(TimeLimit::new(
        e,
        episode_steps.unwrap_or(crate::env::mujoco::MAX_STEPS),
    )))
}

#[cfg(not(feature = "mujoco"))]
fn make_mujoco(id: &str, _episode_steps: Option<u64>) -> Result<Box<dyn PpoEnv>> {
    Err(Error::Run(format!(
        "{id} needs MuJoCo: run scripts/setup_mujoco.sh, then build with --features mujoco"
    )))
}

fn box_bounds(space: &Space) -> Result<(Vec<f64>, Vec<f64>)> {
    match space {
        Space::Box { low, high } => Ok((low.clone(), high.clone())),
        Space::Discrete(_) => Err(Error::Run("PPO needs box spaces".into())),
    }
}

/// File names in a run directory.
pub mod files {
    /// One row per finished training episode.
    pub const EPISODES: &str = "episodes.csv";
    /// One row per update.
    pub const UPDATES: &str = "updates.csv";
    /// One row per policy and evaluation.
    pub const EVALS: &str = "evals.csv";
    /// The checkpoint.
    pub const CHECKPOINT: &str = "checkpoint.safetensors";
    /// TensorBoard event files.
    pub const TB_DIR: &str = "tb";
}

/// Columns of `episodes.csv`.
pub const EPISODE_COLUMNS: [&str; 5] = ["episode", "step", "task", "return", "length"];
/// Columns of `evals.csv`.
pub const EVAL_COLUMNS: [&str; 3] = ["step", "policy", "return"];
/// The first columns of `updates.csv` (then `kl_1_2` … `kl_(N−1)_N`). Steps per second, a
/// wall-clock figure, goes to TensorBoard only, so that the CSV files are deterministic.
pub const UPDATE_COLUMNS: [&str; 12] = [
    "update",
    "step",
    "task",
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

/// Scalar state of a run, saved in the checkpoint beside the tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunState {
    step: u64,
    update: u64,
    episode: u64,
    task: usize,
    ep_len: u64,
    agent_rng: Rng,
    eval_rng: Rng,
    /// Per task env: random stream, steps into the episode, and whether it has been reset.
    env_rngs: Vec<Rng>,
    env_elapsed: Vec<u64>,
    env_started: Vec<bool>,
    adam_t: Vec<u64>,
    next_eval: u64,
    episodes_len: u64,
    updates_len: u64,
    evals_len: u64,
    tb_path: String,
    tb_len: u64,
    finished: bool,
}

/// The task (index into `tasks`) of the rollout starting at `step`.
fn task_at(step: u64, switch_every: u64, n_tasks: usize) -> usize {
    ((step / switch_every) % n_tasks as u64) as usize
}

/// Run (or resume) one agent with one seed in `dir`; returns the environment steps taken
/// by this invocation.
pub fn run_one(
    cfg: &PolicyConsolidationConfig,
    scale: f64,
    spec: &PpoAgentSpec,
    seed: u64,
    dir: &Path,
    ctl: &RunControl,
) -> Result<u64> {
    let total = cfg.total_steps(scale);
    let switch_every = cfg.switch_every(spec);
    let params = spec.params(&cfg.ppo);
    let mut envs = cfg
        .tasks
        .iter()
        .map(|t| make_env(t, cfg.episode_steps))
        .collect::<Result<Vec<_>>>()?;
    let obs_dim = match envs[0].observation_space() {
        Space::Box { low, .. } => low.len(),
        Space::Discrete(_) => return Err(Error::Run("PPO needs box observations".into())),
    };
    let (low, high) = box_bounds(&envs[0].action_space())?;
    for (t, e) in cfg.tasks.iter().zip(&envs) {
        let same = matches!(e.observation_space(), Space::Box { low: l, .. } if l.len() == obs_dim)
            && box_bounds(&e.action_space())?.0.len() == low.len();
        if !same {
            return Err(Error::Run(format!(
                "{}: task {t} has other observation or action sizes than {}",
                spec.name, cfg.tasks[0]
            )));
        }
    }
    let mut eval_env = cfg
        .eval
        .as_ref()
        .map(|e| make_env(&e.env, cfg.episode_steps))
        .transpose()?;
    let mut agent = Ppo::new(
        obs_dim,
        &low,
        &high,
        params.clone(),
        rng::stream(seed, "agent"),
    );
    let n_nets = agent.nets().len();
    let mut eval_rng = rng::stream(seed, "eval");
    let ck_path = dir.join(files::CHECKPOINT);
    let mut update_columns: Vec<String> = UPDATE_COLUMNS.iter().map(|s| s.to_string()).collect();
    update_columns.extend((1..n_nets).map(|k| format!("kl_{k}_{}", k + 1)));
    let update_header: Vec<&str> = update_columns.iter().map(String::as_str).collect();

    let mut raw_obs: Vec<f64>;
    let mut ep_return: f64;
    let (mut st, mut episodes, mut updates, mut evals, mut tb) =
        match rundir::load_checkpoint::<RunState>(&ck_path)? {
            Some(ck) => {
                let st = ck.state;
                if st.finished {
                    return Ok(0);
                }
                let bad = |m: String| Error::Invalid {
                    path: ck_path.clone(),
                    message: m,
                };
                let f64s = |name: &str| {
                    ck.f64s
                        .get(name)
                        .ok_or_else(|| bad(format!("checkpoint lacks {name}")))
                };
                restore_agent(&mut agent, &ck.f32s, &st.adam_t).map_err(bad)?;
                let obs_rms = RunningMeanStd::from_flat(f64s("obs_rms")?, obs_dim)
                    .ok_or_else(|| bad("obs_rms has the wrong size".into()))?;
                let ret_rms = RunningMeanStd::from_flat(f64s("ret_rms")?, 1)
                    .ok_or_else(|| bad("ret_rms has the wrong size".into()))?;
                let scalars = f64s("scalars")?;
                if scalars.len() != 3 {
                    return Err(bad("scalars must hold 3 values".into()));
                }
                agent.set_normaliser_state(obs_rms, ret_rms, scalars[0], scalars[1]);
                ep_return = scalars[2];
                agent.set_rng(st.agent_rng.clone());
                eval_rng = st.eval_rng.clone();
                for (k, e) in envs.iter_mut().enumerate() {
                    let phys = f64s(&format!("env{k}.physics"))?;
                    e.restore(st.env_rngs[k].clone(), st.env_elapsed[k], phys)?;
                }
                raw_obs = f64s("obs")?.clone();
                let e = CsvLog::resume(&dir.join(files::EPISODES), st.episodes_len)?;
                let u = CsvLog::resume(&dir.join(files::UPDATES), st.updates_len)?;
                let v = CsvLog::resume(&dir.join(files::EVALS), st.evals_len)?;
                let tb = EventWriter::resume(Path::new(&st.tb_path), st.tb_len)?;
                (st, e, u, v, tb)
            }
            None => {
                let e = CsvLog::create(&dir.join(files::EPISODES), &EPISODE_COLUMNS)?;
                let u = CsvLog::create(&dir.join(files::UPDATES), &update_header)?;
                let v = CsvLog::create(&dir.join(files::EVALS), &EVAL_COLUMNS)?;
                let tb = EventWriter::create(&dir.join(files::TB_DIR))?;
                // The first task's env, seeded on its first reset (Gymnasium).
                raw_obs = envs[0].reset(Some(rng::derive_seed(seed, "env0")));
                ep_return = 0.0;
                let mut started = vec![false; envs.len()];
                started[0] = true;
                let st = RunState {
                    step: 0,
                    update: 0,
                    episode: 0,
                    task: 0,
                    ep_len: 0,
                    agent_rng: agent.rng().clone(),
                    eval_rng: eval_rng.clone(),
                    env_rngs: Vec::new(),
                    env_elapsed: Vec::new(),
                    env_started: started,
                    adam_t: Vec::new(),
                    next_eval: cfg.eval.as_ref().map_or(0, |e| e.every),
                    episodes_len: 0,
                    updates_len: 0,
                    evals_len: 0,
                    tb_path: tb.path().display().to_string(),
                    tb_len: 0,
                    finished: false,
                };
                (st, e, u, v, tb)
            }
        };
    if let Some(p) = &ctl.progress {
        p.inc(st.step.min(total));
    }
    let mut obs_n = Vec::with_capacity(obs_dim);
    // A resumed observation was counted before the checkpoint.
    agent.normalise_obs(
        &raw_obs,
        st.step == 0 && st.episode == 0 && st.update == 0,
        &mut obs_n,
    );
    let mut final_n = Vec::with_capacity(obs_dim);
    let mut scratch = Vec::with_capacity(obs_dim);
    let mut next_checkpoint = (st.step / cfg.checkpoint_every + 1) * cfg.checkpoint_every;
    let (mut steps_this_call, mut episodes_this_call) = (0u64, 0u64);

    while st.step < total {
        // A task switch at a rollout boundary: cut the episode, reset the new task's env.
        let task = task_at(st.step, switch_every, envs.len());
        if task != st.task {
            st.task = task;
            if cfg.reset_normaliser_at_switch {
                agent.reset_normalisers();
            }
            let seed_now =
                (!st.env_started[task]).then(|| rng::derive_seed(seed, &format!("env{task}")));
            st.env_started[task] = true;
            raw_obs = envs[task].reset(seed_now);
            ep_return = 0.0;
            st.ep_len = 0;
            agent.normalise_obs(&raw_obs, true, &mut obs_n);
        }
        let rollout_started = std::time::Instant::now();
        let env = &mut envs[task];
        while !agent.rollout_full() {
            let action = agent.act(&obs_n).to_vec();
            let step = env.step(&action);
            st.step += 1;
            steps_this_call += 1;
            st.ep_len += 1;
            ep_return += step.reward;
            let done = step.done();
            let bootstrap =
                (step.truncated && !step.terminated && params.truncation == Truncation::Bootstrap)
                    .then(|| {
                        agent.normalise_obs(&step.obs, false, &mut final_n);
                        agent.value(&final_n)
                    });
            let r = agent.normalise_reward(step.reward, done);
            agent.observe(r, done, bootstrap);
            if done {
                episodes.row(&[
                    Some(st.episode as f64),
                    Some(st.step as f64),
                    Some(task as f64),
                    Some(ep_return),
                    Some(st.ep_len as f64),
                ])?;
                st.episode += 1;
                episodes_this_call += 1;
                ep_return = 0.0;
                st.ep_len = 0;
                raw_obs = env.reset(None);
                if ctl.stop_after.is_some_and(|n| episodes_this_call >= n) {
                    return Ok(steps_this_call);
                }
            } else {
                raw_obs = step.obs;
            }
            agent.normalise_obs(&raw_obs, true, &mut obs_n);
        }
        let stats = agent.update(&obs_n);
        st.update += 1;
        if let Some(p) = &ctl.progress {
            p.inc(params.horizon as u64);
        }
        let sps = params.horizon as f64 / rollout_started.elapsed().as_secs_f64().max(1e-9);
        let mut row: Vec<Option<f64>> = vec![
            Some(st.update as f64),
            Some(st.step as f64),
            Some(task as f64),
            Some(stats.policy_loss),
            Some(stats.value_loss),
            Some(stats.kl_loss),
            Some(stats.entropy),
            Some(stats.approx_kl),
            Some(stats.clip_fraction),
            Some(stats.explained_variance).filter(|v| v.is_finite()),
            Some(stats.beta),
            Some(stats.grad_norm),
        ];
        row.extend(stats.neighbour_kl.iter().map(|&v| Some(v)));
        updates.row(&row)?;
        let s = st.step as i64;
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
            tb.add_scalar(tag, v as f32, s)?;
        }
        for (k, v) in stats.neighbour_kl.iter().enumerate() {
            tb.add_scalar(&format!("cascade/kl_{}_{}", k + 1, k + 2), *v as f32, s)?;
        }
        if let (Some(e), Some(env)) = (&cfg.eval, eval_env.as_mut())
            && st.step >= st.next_eval
        {
            let policies = if e.all_policies { n_nets } else { 1 };
            for k in 0..policies {
                let mut sum = 0.0;
                for _ in 0..e.episodes {
                    sum += evaluate(&mut agent, k, env.as_mut(), &mut eval_rng, &mut scratch);
                }
                let ret = sum / e.episodes as f64;
                evals.row(&[Some(st.step as f64), Some((k + 1) as f64), Some(ret)])?;
                tb.add_scalar(&format!("eval/policy_{}", k + 1), ret as f32, s)?;
            }
            st.next_eval = (st.step / e.every + 1) * e.every;
        }
        let finished = st.step >= total;
        if finished || st.step >= next_checkpoint {
            next_checkpoint = (st.step / cfg.checkpoint_every + 1) * cfg.checkpoint_every;
            st.finished = finished;
            st.episodes_len = episodes.flush()?;
            st.updates_len = updates.flush()?;
            st.evals_len = evals.flush()?;
            st.tb_len = tb.flush()?;
            st.eval_rng = eval_rng.clone();
            save(&ck_path, &mut st, &agent, &envs, &raw_obs, ep_return)?;
        }
    }
    Ok(steps_this_call)
}

/// One deterministic episode of policy `k0` on `env` (reseeded from `rng`); its return.
fn evaluate(
    agent: &mut Ppo,
    k0: usize,
    env: &mut dyn PpoEnv,
    rng: &mut Rng,
    scratch: &mut Vec<f32>,
) -> f64 {
    let mut obs = env.reset(Some(rand::Rng::random(rng)));
    let mut ret = 0.0;
    loop {
        let a = agent.eval_action(k0, &obs, scratch);
        let step = env.step(&a);
        ret += step.reward;
        if step.done() {
            return ret;
        }
        obs = step.obs;
    }
}

fn save(
    path: &Path,
    st: &mut RunState,
    agent: &Ppo,
    envs: &[Box<dyn PpoEnv>],
    raw_obs: &[f64],
    ep_return: f64,
) -> Result<()> {
    let mut named: Vec<(String, &[f32])> = Vec::new();
    st.adam_t.clear();
    for (k, net) in agent.nets().iter().enumerate() {
        named.push((format!("net{k}.mlp"), net.mlp.params()));
        named.push((format!("net{k}.log_std"), &net.log_std));
        named.push((format!("net{k}.adam.m"), &net.adam.m));
        named.push((format!("net{k}.adam.v"), &net.adam.v));
        named.push((format!("net{k}.adam_log_std.m"), &net.adam_log_std.m));
        named.push((format!("net{k}.adam_log_std.v"), &net.adam_log_std.v));
        st.adam_t.push(net.adam.t);
        st.adam_t.push(net.adam_log_std.t);
        if let (Some(v), Some(a)) = (&net.value, &net.adam_value) {
            named.push((format!("net{k}.value"), v.params()));
            named.push((format!("net{k}.adam_value.m"), &a.m));
            named.push((format!("net{k}.adam_value.v"), &a.v));
            st.adam_t.push(a.t);
        }
    }
    let (obs_rms, ret_rms, ret, beta) = agent.normaliser_state();
    let obs_flat = obs_rms.to_flat();
    let ret_flat = ret_rms.to_flat();
    let scalars = [ret, beta, ep_return];
    let snaps: Vec<(Rng, u64, Vec<f64>)> = envs.iter().map(|e| e.snapshot()).collect();
    st.env_rngs = snaps.iter().map(|s| s.0.clone()).collect();
    st.env_elapsed = snaps.iter().map(|s| s.1).collect();
    st.agent_rng = agent.rng().clone();
    let phys_names: Vec<String> = (0..envs.len()).map(|k| format!("env{k}.physics")).collect();
    let mut tensors: Vec<(&str, Tensor<'_>)> = named
        .iter()
        .map(|(n, x)| (n.as_str(), Tensor::F32(x)))
        .collect();
    tensors.push(("obs_rms", Tensor::F64(&obs_flat)));
    tensors.push(("ret_rms", Tensor::F64(&ret_flat)));
    tensors.push(("scalars", Tensor::F64(&scalars)));
    tensors.push(("obs", Tensor::F64(raw_obs)));
    for (n, s) in phys_names.iter().zip(&snaps) {
        tensors.push((n.as_str(), Tensor::F64(&s.2)));
    }
    rundir::save_checkpoint(path, &tensors, st)
}

fn restore_agent(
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tasks_alternate_at_rollout_boundaries() {
        assert_eq!(task_at(0, 1000, 2), 0);
        assert_eq!(task_at(999, 1000, 2), 0);
        assert_eq!(task_at(1000, 1000, 2), 1);
        assert_eq!(task_at(2047, 1000, 2), 0);
        assert_eq!(task_at(5000, 1000, 1), 0);
    }
}
