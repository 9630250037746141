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

use crate::agent::ppo::{Ppo, PpoParams, Truncation};
use crate::analysis::metrics::agents;
use crate::analysis::report::RunMetrics;
use crate::env::Space;
use crate::env::continuous::{self, ContinuousEnv};
use crate::error::{Error, Result};
use crate::experiment::check::Check;
use crate::experiment::kind::{Experiment, Grid, UnitArgs, scaled};
use crate::experiment::ppo_shared::{
    Owned, PpoAgentSpec, agent_tensors, check_agents, log_update, restore_agent,
    restore_normalisers, update_header,
};
use crate::rng::{self, Rng};
use crate::run::rundir::{Loaded, RunControl, Tensor};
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

/// `eval.episodes`' default.
fn one() -> u64 {
    1
}

/// `eval.all_policies`' default.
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

/// `switch_every`'s default (Table 4.1: 1 M steps).
fn default_switch() -> u64 {
    1_000_000
}

/// `checkpoint_every`'s default.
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
            c.continuous_env(&format!("{s}.tasks[{i}]"), t)?;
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
            c.continuous_env(&format!("{s}.eval.env"), &e.env)?;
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
            continuous::make(id, None)?;
        }
        Ok(())
    }

    /// Steps per run at `scale`.
    pub fn total_steps(&self, scale: f64) -> u64 {
        scaled(self.total_steps, scale)
    }

    /// The switching period of `agent`.
    pub fn switch_every(&self, agent: &PpoAgentSpec) -> u64 {
        agent.options.switch_every.unwrap_or(self.switch_every)
    }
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
    let mut run = PcRun::new(cfg, scale, spec, seed)?;
    let Some((mut st, mut unit)) = run.start_or_resume(dir, ctl)? else {
        return Ok(0);
    };
    unit.progress(st.step.min(run.total));
    // A resumed observation was counted before its checkpoint.
    run.agent
        .normalise_obs(&run.raw_obs, st.step == 0, &mut run.obs_n);

    while st.step < run.total {
        // A task switch at a rollout boundary: cut the episode, reset the new task's env.
        let task = task_at(st.step, run.switch_every, run.envs.len());
        if task != st.task {
            run.switch_task(&mut st, task);
        }
        let rollout_start = (st.step, std::time::Instant::now());
        if run.rollout(&mut st, &mut unit, task)? {
            return Ok(run.steps_this_call);
        }
        run.update_and_log(&mut st, &mut unit, task, rollout_start)?;

        // Evaluations (Fig 4.4a) and the checkpoint, on their cadences.
        run.evaluate_and_log(&st, &mut unit, rollout_start.0)?;
        let finished = st.step >= run.total;
        // SIGINT / SIGTERM: checkpoint after this update, then return.
        let interrupted = unit.interrupted();
        if finished
            || interrupted
            || runloop::crossed(cfg.checkpoint_every, rollout_start.0, st.step)
        {
            run.checkpoint(&mut st, &mut unit, finished)?;
        }
        if interrupted {
            break;
        }
    }
    Ok(run.steps_this_call)
}

/// One unit in play: one env per task, the optional evaluation env, the agent, the
/// current episode and the buffers the loop reuses.
struct PcRun<'a> {
    /// The experiment's section.
    cfg: &'a PolicyConsolidationConfig,
    /// The unit's seed.
    seed: u64,
    /// Environment steps of the run at its scale.
    total: u64,
    /// The agent's switching period.
    switch_every: u64,
    /// The agent's hyperparameters.
    params: PpoParams,
    /// One env per task.
    envs: Vec<Box<dyn ContinuousEnv>>,
    /// The observation's length.
    obs_dim: usize,
    /// The evaluation env (Fig 4.4a), if any.
    eval_env: Option<Box<dyn ContinuousEnv>>,
    /// The agent.
    agent: Ppo,
    /// The number of policies of the cascade.
    n_nets: usize,
    /// The evaluation episodes' seeds.
    eval_rng: Rng,
    /// The current raw observation.
    raw_obs: Vec<f64>,
    /// The current episode's raw return so far.
    ep_return: f64,
    /// The current observation, normalised.
    obs_n: Vec<f32>,
    /// A truncated episode's final observation, normalised (to bootstrap from).
    final_n: Vec<f32>,
    /// The evaluations' scratch observation.
    scratch: Vec<f32>,
    /// Environment steps taken by this invocation.
    steps_this_call: u64,
}

impl<'a> PcRun<'a> {
    /// Build every task's env (all of the same observation and action sizes), the
    /// evaluation env and the agent for `spec` with `seed`.
    fn new(
        cfg: &'a PolicyConsolidationConfig,
        scale: f64,
        spec: &PpoAgentSpec,
        seed: u64,
    ) -> Result<Self> {
        let params = spec.run_params(&cfg.ppo)?;
        let envs = cfg
            .tasks
            .iter()
            .map(|t| continuous::make(t, cfg.episode_steps))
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
        let eval_env = cfg
            .eval
            .as_ref()
            .map(|e| continuous::make(&e.env, cfg.episode_steps))
            .transpose()?;
        let agent = Ppo::new(
            obs_dim,
            &low,
            &high,
            params.clone(),
            rng::stream(seed, "agent"),
        );
        Ok(Self {
            cfg,
            seed,
            total: cfg.total_steps(scale),
            switch_every: cfg.switch_every(spec),
            params,
            envs,
            obs_dim,
            eval_env,
            n_nets: agent.nets().len(),
            agent,
            eval_rng: rng::stream(seed, "eval"),
            raw_obs: Vec::new(),
            ep_return: 0.0,
            obs_n: Vec::with_capacity(obs_dim),
            final_n: Vec::with_capacity(obs_dim),
            scratch: Vec::with_capacity(obs_dim),
            steps_this_call: 0,
        })
    }

    /// Open the unit in `dir`: resume from its checkpoint ([`Self::restore`]) or start
    /// fresh (the first task's env seeded on its first reset, as Gymnasium); `None` if the
    /// checkpoint says it finished.
    fn start_or_resume(
        &mut self,
        dir: &Path,
        ctl: &RunControl,
    ) -> Result<Option<(RunState, Unit<4>)>> {
        Ok(Some(match Unit::start::<RunState>(dir, &LAYOUT, ctl)? {
            Start::Finished => return Ok(None),
            Start::Resume(mut ck) => {
                self.restore(&ck, &LAYOUT.checkpoint_path(dir))?;
                let unit = Unit::resume(dir, &LAYOUT, ctl, &mut ck.state)?;
                (ck.state, unit)
            }
            Start::Fresh => {
                let unit = Unit::create(dir, &LAYOUT, ctl)?;
                self.raw_obs = self.envs[0].reset(Some(rng::derive_seed(self.seed, "env0")));
                let mut env_started = vec![false; self.envs.len()];
                env_started[0] = true;
                let st = RunState {
                    step: 0,
                    update: 0,
                    episode: 0,
                    task: 0,
                    ep_len: 0,
                    agent_rng: self.agent.rng().clone(),
                    eval_rng: self.eval_rng.clone(),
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
                (st, unit)
            }
        }))
    }

    /// Restore the agent, its normalisers, the evaluation stream, every env mid-episode and
    /// the current observation and return from checkpoint `ck` (at `path`, for errors).
    fn restore(&mut self, ck: &Loaded<RunState>, path: &Path) -> Result<()> {
        let bad = |m: String| Error::Invalid {
            path: path.to_owned(),
            message: m,
        };
        let f64s = |name: &str| {
            ck.f64s
                .get(name)
                .ok_or_else(|| bad(format!("checkpoint lacks {name}")))
        };
        let agent = &mut self.agent;
        restore_agent(agent, &ck.f32s, &ck.state.adam_t).map_err(bad)?;
        let rms = (&f64s("obs_rms")?[..], &f64s("ret_rms")?[..]);
        let [ret, beta, ep_return] = f64s("scalars")?[..] else {
            return Err(bad("scalars must hold 3 values".into()));
        };
        let rng = ck.state.agent_rng.clone();
        restore_normalisers(agent, self.obs_dim, rms, &[ret], beta, rng).map_err(bad)?;
        self.eval_rng = ck.state.eval_rng.clone();
        let n = self.envs.len();
        if ck.state.env_rngs.len() != n || ck.state.env_elapsed.len() != n {
            return Err(bad("checkpoint has another number of tasks".into()));
        }
        for (k, e) in self.envs.iter_mut().enumerate() {
            let phys = f64s(&format!("env{k}.physics"))?;
            e.restore(ck.state.env_rngs[k].clone(), ck.state.env_elapsed[k], phys)?;
        }
        self.raw_obs = f64s("obs")?.clone();
        self.ep_return = ep_return;
        Ok(())
    }

    /// Switch to `task` (its env reset, seeded on its first reset; optionally the
    /// normalisers forgotten); the episode in progress is cut and not logged.
    fn switch_task(&mut self, st: &mut RunState, task: usize) {
        st.task = task;
        if self.cfg.reset_normaliser_at_switch {
            self.agent.reset_normalisers();
        }
        let first = !std::mem::replace(&mut st.env_started[task], true);
        let seed = self.seed;
        self.raw_obs =
            self.envs[task].reset(first.then(|| rng::derive_seed(seed, &format!("env{task}"))));
        self.ep_return = 0.0;
        st.ep_len = 0;
        self.agent
            .normalise_obs(&self.raw_obs, true, &mut self.obs_n);
    }

    /// Collect a rollout with π1 on `task`'s env; one row per finished episode. Whether
    /// `stop_after` asks to stop at an episode's end (then without a checkpoint, as if
    /// killed).
    fn rollout(&mut self, st: &mut RunState, unit: &mut Unit<4>, task: usize) -> Result<bool> {
        let env = &mut self.envs[task];
        while !self.agent.rollout_full() {
            let action = self.agent.act(&self.obs_n).to_vec();
            let step = env.step(&action);
            st.step += 1;
            self.steps_this_call += 1;
            st.ep_len += 1;
            self.ep_return += step.reward;
            let done = step.done();
            let bootstrap = (step.truncated
                && !step.terminated
                && self.params.truncation == Truncation::Bootstrap)
                .then(|| {
                    self.agent
                        .normalise_obs(&step.obs, false, &mut self.final_n);
                    self.agent.value(&self.final_n)
                });
            let r = self.agent.normalise_reward(0, step.reward, done);
            self.agent.observe(r, done, bootstrap);
            if done {
                let row = [
                    st.episode as f64,
                    st.step as f64,
                    task as f64,
                    self.ep_return,
                    st.ep_len as f64,
                ];
                unit.logs[EPISODES].row(&row.map(Some))?;
                st.episode += 1;
                self.ep_return = 0.0;
                st.ep_len = 0;
                self.raw_obs = env.reset(None);
                if unit.stop_now(false) {
                    return Ok(true);
                }
            } else {
                self.raw_obs = step.obs;
            }
            self.agent
                .normalise_obs(&self.raw_obs, true, &mut self.obs_n);
        }
        Ok(false)
    }

    /// One update of every network, then its diagnostics ([`log_update`]).
    fn update_and_log(
        &mut self,
        st: &mut RunState,
        unit: &mut Unit<4>,
        task: usize,
        rollout_start: (u64, std::time::Instant),
    ) -> Result<()> {
        let stats = self.agent.update(&self.obs_n);
        st.update += 1;
        let ids = [st.update as f64, st.step as f64, task as f64];
        log_update(unit, [UPDATES, CASCADE_KL], &ids, &stats, rollout_start)
    }

    /// If the rollout from step `from` crossed a multiple of `eval.every`: evaluate every
    /// policy of the cascade (or π1 alone) on the evaluation env (Fig 4.4a), one row and a
    /// scalar each.
    fn evaluate_and_log(&mut self, st: &RunState, unit: &mut Unit<4>, from: u64) -> Result<()> {
        let s = st.step as i64;
        if let (Some(e), Some(env)) = (&self.cfg.eval, self.eval_env.as_mut())
            && runloop::crossed(e.every, from, st.step)
        {
            for k in 0..if e.all_policies { self.n_nets } else { 1 } {
                let sum: f64 = (0..e.episodes)
                    .map(|_| {
                        let agent = &mut self.agent;
                        evaluate(
                            agent,
                            k,
                            env.as_mut(),
                            &mut self.eval_rng,
                            &mut self.scratch,
                        )
                    })
                    .sum();
                let ret = sum / e.episodes as f64;
                unit.logs[EVALS].row(&[Some(st.step as f64), Some((k + 1) as f64), Some(ret)])?;
                unit.tb
                    .add_scalar(&format!("eval/policy_{}", k + 1), ret as f32, s)?;
            }
        }
        Ok(())
    }

    /// Write the checkpoint ([`state_tensors`] beside `st`), `finished` or not.
    fn checkpoint(&mut self, st: &mut RunState, unit: &mut Unit<4>, finished: bool) -> Result<()> {
        st.eval_rng = self.eval_rng.clone();
        let tensors = state_tensors(st, &self.agent, &self.envs, &self.raw_obs, self.ep_return);
        let views: Vec<(&str, Tensor<'_>)> = tensors
            .iter()
            .map(|(n, t)| (n.as_str(), t.view()))
            .collect();
        unit.checkpoint(st, finished, &views)
    }
}

/// The update log's header here: the update, its step and task, then the diagnostics.
const UPDATES_HEADER: [&str; 12] = update_header(&["update", "step", "task"]);

/// One deterministic episode of policy `k0` on `env` (reseeded from `rng`); its return.
fn evaluate(
    agent: &mut Ppo,
    k0: usize,
    env: &mut dyn ContinuousEnv,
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
    envs: &[Box<dyn ContinuousEnv>],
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
    fn resolve_agents(&mut self) {
        for a in &mut self.agents {
            a.resolve(&self.ppo);
        }
    }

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
