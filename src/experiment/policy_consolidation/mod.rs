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

pub mod figures;
pub mod metrics;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agent::ppo::{Ppo, PpoParams, RunningMeanStd, Truncation};
use crate::analysis::metrics::agents;
use crate::analysis::report::RunMetrics;
use crate::env::{Env, Pendulum, Space, TimeLimit};
use crate::error::{Error, Result};
use crate::experiment::check::Check;
use crate::experiment::kind::{Experiment, Grid, UnitArgs};
use crate::experiment::ppo_shared::{
    Owned, PpoAgentSpec, agent_tensors, check_agents, log_update, restore_agent, update_header,
};
use crate::rng::{self, Rng};
use crate::run::rundir::{RunControl, Tensor};
use crate::run::runloop::{self, Layout, Marks, Resumable, Start, Unit};
use std::any::Any;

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
    fn validate_section(&self, c: &Check<'_>) -> Result<()> {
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
        check_agents(c, s, &self.ppo, &self.agents)?;
        c.ensure(
            self.ppo.num_envs == 1,
            &format!("{s}.ppo.num_envs"),
            "must be 1 in the single-agent experiments (several envs are for self-play)",
        )?;
        for (i, a) in self.agents.iter().enumerate() {
            if let Some(n) = a.options.switch_every {
                c.at_least(&format!("{s}.agents[{i}].switch_every"), n, 1)?;
            }
        }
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
    fn check_envs(&self) -> Result<()> {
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
        agent.options.switch_every.unwrap_or(self.switch_every)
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
    /// One row per update and pair of neighbouring policies.
    pub const CASCADE_KL: &str = "cascade_kl.csv";
    /// The checkpoint.
    pub const CHECKPOINT: &str = "checkpoint.safetensors";
    /// TensorBoard event files.
    pub const TB_DIR: &str = "tb";
}

/// The unit's files: episodes, updates (CleanRL's diagnostics; steps per second, a
/// wall-clock figure, goes to TensorBoard only, so that the CSV files are deterministic),
/// evaluations, and `E_s[D(π_k^old ‖ π_(k+1)^old)]` per update and neighbour pair `k`.
const LAYOUT: Layout<4> = Layout {
    logs: [
        (
            files::EPISODES,
            &["episode", "step", "task", "return", "length"],
        ),
        (files::UPDATES, &UPDATES_HEADER),
        (files::EVALS, &["step", "policy", "return"]),
        (files::CASCADE_KL, &["update", "step", "k", "kl"]),
    ],
    tb_dir: files::TB_DIR,
    checkpoint: files::CHECKPOINT,
};
const EPISODES: usize = 0;
const UPDATES: usize = 1;
const EVALS: usize = 2;
const CASCADE_KL: usize = 3;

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
    episodes_len: u64,
    updates_len: u64,
    evals_len: u64,
    cascade_kl_len: u64,
    tb_path: String,
    tb_len: u64,
    finished: bool,
}

impl Resumable<4> for RunState {
    fn marks(&mut self) -> Marks<'_, 4> {
        Marks {
            csv_lens: [
                &mut self.episodes_len,
                &mut self.updates_len,
                &mut self.evals_len,
                &mut self.cascade_kl_len,
            ],
            tb_path: &mut self.tb_path,
            tb_len: &mut self.tb_len,
            finished: &mut self.finished,
            done: self.step,
        }
    }
}

/// The task (index into `tasks`) of the rollout starting at `step`.
fn task_at(step: u64, switch_every: u64, n_tasks: usize) -> usize {
    ((step / switch_every) % n_tasks as u64) as usize
}

/// Run (or resume) one agent with one seed in `dir`; returns the environment steps taken
/// by this invocation. `stop_after` counts episodes.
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
    let params = spec.run_params(&cfg.ppo)?;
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

    let (mut raw_obs, mut ep_return, mut st, mut unit) =
        match Unit::start::<RunState>(dir, &LAYOUT, ctl)? {
            Start::Finished => return Ok(0),
            Start::Resume(mut ck) => {
                let path = LAYOUT.checkpoint_path(dir);
                let bad = |m: String| Error::Invalid {
                    path: path.clone(),
                    message: m,
                };
                let f64s = |name: &str| {
                    ck.f64s
                        .get(name)
                        .ok_or_else(|| bad(format!("checkpoint lacks {name}")))
                };
                restore_agent(&mut agent, &ck.f32s, &ck.state.adam_t).map_err(bad)?;
                let obs_rms = RunningMeanStd::from_flat(f64s("obs_rms")?, obs_dim)
                    .ok_or_else(|| bad("obs_rms has the wrong size".into()))?;
                let ret_rms = RunningMeanStd::from_flat(f64s("ret_rms")?, 1)
                    .ok_or_else(|| bad("ret_rms has the wrong size".into()))?;
                let [ret, beta, ep_return] = f64s("scalars")?[..] else {
                    return Err(bad("scalars must hold 3 values".into()));
                };
                agent.set_normaliser_state(obs_rms, ret_rms, &[ret], beta);
                agent.set_rng(ck.state.agent_rng.clone());
                eval_rng = ck.state.eval_rng.clone();
                if ck.state.env_rngs.len() != envs.len() || ck.state.env_elapsed.len() != envs.len()
                {
                    return Err(bad("checkpoint has another number of tasks".into()));
                }
                for (k, e) in envs.iter_mut().enumerate() {
                    let phys = f64s(&format!("env{k}.physics"))?;
                    e.restore(ck.state.env_rngs[k].clone(), ck.state.env_elapsed[k], phys)?;
                }
                let raw_obs = f64s("obs")?.clone();
                let unit = Unit::resume(dir, &LAYOUT, ctl, &mut ck.state)?;
                (raw_obs, ep_return, ck.state, unit)
            }
            Start::Fresh => {
                let unit = Unit::create(dir, &LAYOUT, ctl)?;
                // The first task's env, seeded on its first reset (Gymnasium).
                let raw_obs = envs[0].reset(Some(rng::derive_seed(seed, "env0")));
                let mut env_started = vec![false; envs.len()];
                env_started[0] = true;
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
                    env_started,
                    adam_t: Vec::new(),
                    episodes_len: 0,
                    updates_len: 0,
                    evals_len: 0,
                    cascade_kl_len: 0,
                    tb_path: unit.tb_path(),
                    tb_len: 0,
                    finished: false,
                };
                (raw_obs, 0.0, st, unit)
            }
        };
    unit.progress(st.step.min(total));
    let mut obs_n = Vec::with_capacity(obs_dim);
    // A resumed observation was counted before its checkpoint.
    agent.normalise_obs(&raw_obs, st.step == 0, &mut obs_n);
    let (mut final_n, mut scratch) = (Vec::with_capacity(obs_dim), Vec::with_capacity(obs_dim));
    let mut steps_this_call = 0u64;

    while st.step < total {
        // A task switch at a rollout boundary: cut the episode, reset the new task's env.
        let task = task_at(st.step, switch_every, envs.len());
        if task != st.task {
            st.task = task;
            if cfg.reset_normaliser_at_switch {
                agent.reset_normalisers();
            }
            let first = !std::mem::replace(&mut st.env_started[task], true);
            raw_obs =
                envs[task].reset(first.then(|| rng::derive_seed(seed, &format!("env{task}"))));
            ep_return = 0.0;
            st.ep_len = 0;
            agent.normalise_obs(&raw_obs, true, &mut obs_n);
        }

        // Collect a rollout with π1; one row per finished episode.
        let rollout_start = (st.step, std::time::Instant::now());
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
            let r = agent.normalise_reward(0, step.reward, done);
            agent.observe(r, done, bootstrap);
            if done {
                let row = [
                    st.episode as f64,
                    st.step as f64,
                    task as f64,
                    ep_return,
                    st.ep_len as f64,
                ];
                unit.logs[EPISODES].row(&row.map(Some))?;
                st.episode += 1;
                ep_return = 0.0;
                st.ep_len = 0;
                raw_obs = env.reset(None);
                if unit.stop_now(false) {
                    return Ok(steps_this_call);
                }
            } else {
                raw_obs = step.obs;
            }
            agent.normalise_obs(&raw_obs, true, &mut obs_n);
        }

        // One update of every network, then its diagnostics.
        let stats = agent.update(&obs_n);
        st.update += 1;
        let ids = [st.update as f64, st.step as f64, task as f64];
        log_update(
            &mut unit,
            [UPDATES, CASCADE_KL],
            &ids,
            &stats,
            rollout_start,
        )?;
        let s = st.step as i64;

        // Evaluations (Fig 4.4a) and the checkpoint, on their cadences.
        if let (Some(e), Some(env)) = (&cfg.eval, eval_env.as_mut())
            && runloop::crossed(e.every, rollout_start.0, st.step)
        {
            for k in 0..if e.all_policies { n_nets } else { 1 } {
                let sum: f64 = (0..e.episodes)
                    .map(|_| evaluate(&mut agent, k, env.as_mut(), &mut eval_rng, &mut scratch))
                    .sum();
                let ret = sum / e.episodes as f64;
                unit.logs[EVALS].row(&[Some(st.step as f64), Some((k + 1) as f64), Some(ret)])?;
                unit.tb
                    .add_scalar(&format!("eval/policy_{}", k + 1), ret as f32, s)?;
            }
        }
        let finished = st.step >= total;
        // SIGINT / SIGTERM: checkpoint after this update, then return.
        let interrupted = unit.interrupted();
        if finished
            || interrupted
            || runloop::crossed(cfg.checkpoint_every, rollout_start.0, st.step)
        {
            st.eval_rng = eval_rng.clone();
            let tensors = state_tensors(&mut st, &agent, &envs, &raw_obs, ep_return);
            let views: Vec<(&str, Tensor<'_>)> = tensors
                .iter()
                .map(|(n, t)| (n.as_str(), t.view()))
                .collect();
            unit.checkpoint(&mut st, finished, &views)?;
        }
        if interrupted {
            break;
        }
    }
    Ok(steps_this_call)
}

/// The update log's header here: the update, its step and task, then the diagnostics.
const UPDATES_HEADER: [&str; 12] = update_header(&["update", "step", "task"]);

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

/// Everything a resumed run needs that the state's JSON does not hold exactly: every
/// network, log-std and Adam moment, the normalisers and scalars (f64, exact), the current
/// observation and each env's physics; fills the state's Adam step counts and env streams.
fn state_tensors(
    st: &mut RunState,
    agent: &Ppo,
    envs: &[Box<dyn PpoEnv>],
    raw_obs: &[f64],
    ep_return: f64,
) -> Vec<(String, Owned)> {
    let mut out = agent_tensors(agent, &mut st.adam_t);
    let (obs_rms, ret_rms, ret, beta) = agent.normaliser_state();
    out.push(("obs_rms".into(), Owned::F64(obs_rms.to_flat())));
    out.push(("ret_rms".into(), Owned::F64(ret_rms.to_flat())));
    out.push(("scalars".into(), Owned::F64(vec![ret[0], beta, ep_return])));
    out.push(("obs".into(), Owned::F64(raw_obs.to_vec())));
    st.env_rngs.clear();
    st.env_elapsed.clear();
    for (k, e) in envs.iter().enumerate() {
        let (rng, elapsed, physics) = e.snapshot();
        st.env_rngs.push(rng);
        st.env_elapsed.push(elapsed);
        out.push((format!("env{k}.physics"), Owned::F64(physics)));
    }
    st.agent_rng = agent.rng().clone();
    out
}

impl Experiment for PolicyConsolidationConfig {
    fn validate(&self, c: &Check<'_>, _scale: f64) -> Result<()> {
        self.validate_section(c)
    }

    fn scaled_lengths(&self) -> Vec<(String, u64)> {
        vec![("policy_consolidation.total_steps".into(), self.total_steps)]
    }

    fn check_available(&self) -> Result<()> {
        self.check_envs()
    }

    fn grid(&self, scale: f64) -> Option<Grid> {
        let names = self.agents.iter().map(|a| a.name.as_str());
        Some(Grid::uniform(names, self.total_steps(scale), "steps"))
    }

    fn run_unit(&self, u: &UnitArgs<'_>) -> Result<u64> {
        run_one(self, u.scale, &self.agents[u.agent], u.seed, u.dir, u.ctl)
    }

    fn figures(&self, scale: f64, seeds: &[u64], root: &Path) -> Result<()> {
        figures::report(self, scale, seeds, root)
    }

    fn no_metrics(&self, _name: &str) -> Option<String> {
        None
    }

    fn metrics(&self, summary: &serde_json::Value, path: &Path, m: &mut RunMetrics) -> Result<()> {
        metrics::add(&self.tasks, &agents(path, summary)?, m);
        Ok(())
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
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
