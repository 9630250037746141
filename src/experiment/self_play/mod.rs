//! Chapter 4's competitive self-play (§4.2.2, §4.4.2, §4.7.2; Table 4.1's "Self-play"
//! column): one PPO / policy-consolidation agent controls both Ants of
//! `env::robosumo` (MuJoCo build) and trains only against its current self.
//!
//! - **Envs**: `ppo.num_envs` rings (Table 4.1: 16) stepped side by side (in parallel over
//!   the unit's threads; results do not depend on their number), each episode at most
//!   `robosumo::TRAIN_STEPS` steps. In every ring both players
//!   act with the current π1 (sampled); only player 0's experience enters the rollout
//!   ("Only the experiences from one of the players in each environment was used to update
//!   the agent", §4.7.2). Player 1's action is drawn from the same random stream and not
//!   recorded; the observation normaliser counts player 0's observations only (the ones
//!   trained on) and normalises both players' with the same statistics.
//! - **Reward curriculum** (§4.7.2): `α·r_dense + (1 − α)·r_sparse`, α decayed linearly from
//!   1 to 0 over the first `curriculum_fraction` (0.15) of training. The thesis counts that
//!   fraction in episodes; the length of a run is set in steps, so it is counted here in
//!   steps (`α = max(0, 1 − step / (0.15 · total_steps))`, at the step an experience was
//!   collected; episodes are 500 steps or fewer, so the two readings differ only by how
//!   episode lengths change over the first 15 %). The draw at the step limit is an outcome
//!   with its sparse reward, so it ends the return (no truncation to bootstrap).
//! - **Snapshots** (Fig 4.3's history): π1 (its network, log-std and observation
//!   normaliser) at the start and after every `snapshot_every` updates, each a safetensors
//!   file `snapshots/update_<update>.safetensors` in the unit's directory, stamped with the
//!   unit's identity and checksummed as checkpoints are ([`crate::run::rundir::Role::Snapshot`]);
//!   [`crate::experiment::self_play::tournament`] checks ([`checked_snapshots`]) and plays them.
//! - **Metrics**: `episodes.csv` — every finished episode of player 0 (its score 1 / ½ / 0,
//!   whether both fell, length, curriculum return, α); `updates.csv`, `cascade_kl.csv` and
//!   TensorBoard as the single-agent experiments ([`crate::experiment::policy_consolidation`]).
//! - **Checkpoints**: every network, Adam moment and normaliser, every ring's physics
//!   mid-episode and every random stream, at the first update boundary after every
//!   `checkpoint_every` steps and on SIGINT / SIGTERM: a resumed run continues bit for bit.
//! - **Scale**: `--scale` runs that fraction of `total_steps` (Table 4.1: 600 M), with the
//!   curriculum and the snapshot cadence as configured.

pub mod tournament;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agent::ppo::PpoParams;
use crate::error::{Error, Result};
use crate::experiment::check::Check;
use crate::experiment::kind::{Experiment, Grid, UnitArgs, scaled};
use crate::experiment::ppo_shared::PpoAgentSpec;
use std::any::Any;

/// The `[self_play]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelfPlayConfig {
    /// Steps per run at scale 1, counted in player 0's experiences over all rings
    /// (Table 4.1: 600 M).
    pub total_steps: u64,
    /// Fraction of training over which the curriculum's α falls from 1 to 0 (§4.7.2: 0.15).
    #[serde(default = "default_curriculum")]
    pub curriculum_fraction: f64,
    /// Write a snapshot of π1 after every this many updates (and one at the start).
    pub snapshot_every: u64,
    /// Checkpoint at the first update boundary after every this many steps.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: u64,
    /// Episode step limit in training (RoboSumo's and §4.4.2's 500; smoke tests use fewer).
    #[serde(default = "default_episode_steps")]
    pub episode_steps: u32,
    /// The agents.
    pub agents: Vec<PpoAgentSpec>,
    /// Hyperparameters shared by the agents (Table 4.1's self-play column; the config
    /// states them: the defaults are the single-agent ones).
    #[serde(default)]
    pub ppo: PpoParams,
    /// A line under every figure's title: how a reduced config departs from the thesis'
    /// scale.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub figure_note: Option<String>,
}

/// `curriculum_fraction`'s default (§4.7.2: 0.15).
fn default_curriculum() -> f64 {
    0.15
}

/// `checkpoint_every`'s default.
fn default_checkpoint_every() -> u64 {
    1_000_000
}

/// `episode_steps`' default (RoboSumo's 500).
fn default_episode_steps() -> u32 {
    500
}

impl SelfPlayConfig {
    /// Check every value.
    fn validate_section(&self, c: &Check<'_>) -> Result<()> {
        let s = "self_play";
        c.at_least(&format!("{s}.total_steps"), self.total_steps, 1)?;
        c.ensure(
            self.total_steps <= 1 << 40,
            &format!("{s}.total_steps"),
            "must be at most 2^40",
        )?;
        c.in_range(
            &format!("{s}.curriculum_fraction"),
            self.curriculum_fraction,
            0.0,
            1.0,
        )?;
        c.at_least(&format!("{s}.snapshot_every"), self.snapshot_every, 1)?;
        c.at_least(&format!("{s}.checkpoint_every"), self.checkpoint_every, 1)?;
        c.at_least(
            &format!("{s}.episode_steps"),
            u64::from(self.episode_steps),
            1,
        )?;
        crate::experiment::ppo_shared::check_agents(c, s, &self.ppo, &self.agents)?;
        for (i, a) in self.agents.iter().enumerate() {
            c.ensure(
                a.options.switch_every.is_none(),
                &format!("{s}.agents[{i}].switch_every"),
                "has no meaning in self-play (there are no tasks to switch)",
            )?;
        }
        Ok(())
    }

    /// Fail with one line if this build cannot run self-play (it needs MuJoCo).
    fn check_build(&self) -> Result<()> {
        if cfg!(feature = "mujoco") {
            Ok(())
        } else {
            Err(Error::Run(
                "self-play needs MuJoCo (RoboSumo): build with `--features mujoco` \
                 (scripts/setup_mujoco.sh fetches it)"
                    .into(),
            ))
        }
    }

    /// Steps per run at `scale`.
    pub fn total_steps(&self, scale: f64) -> u64 {
        scaled(self.total_steps, scale)
    }

    /// The curriculum's α at `step` of a run of `total` steps.
    pub fn alpha(&self, step: u64, total: u64) -> f64 {
        let span = self.curriculum_fraction * total as f64;
        if span <= 0.0 {
            0.0
        } else {
            (1.0 - step as f64 / span).max(0.0)
        }
    }
}

/// File names in a unit's run directory.
pub mod files {
    /// One row per finished episode of player 0.
    pub const EPISODES: &str = "episodes.csv";
    /// One row per update.
    pub const UPDATES: &str = "updates.csv";
    /// One row per update and pair of neighbouring policies.
    pub const CASCADE_KL: &str = "cascade_kl.csv";
    /// The checkpoint.
    pub const CHECKPOINT: &str = "checkpoint.safetensors";
    /// TensorBoard event files.
    pub const TB_DIR: &str = "tb";
    /// The snapshots of π1.
    pub const SNAPSHOTS: &str = "snapshots";
}

/// The path of the snapshot taken after `update` updates in the unit directory `dir`.
pub fn snapshot_path(dir: &Path, update: u64) -> std::path::PathBuf {
    dir.join(files::SNAPSHOTS)
        .join(format!("update_{update:07}.safetensors"))
}

/// What a snapshot's metadata holds beside its tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SnapshotMeta {
    /// Updates before it.
    pub update: u64,
    /// Environment steps (player 0's) before it.
    pub step: u64,
    /// Always false (a snapshot is not a run's last checkpoint; `cascade status` reads it so).
    pub finished: bool,
}

/// The snapshots in unit directory `dir`, sorted by update: `(update, path)`.
pub fn snapshots(dir: &Path) -> Result<Vec<(u64, std::path::PathBuf)>> {
    let d = dir.join(files::SNAPSHOTS);
    let mut out = Vec::new();
    for e in std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))? {
        let p = e.map_err(|e| Error::io(&d, e))?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if let Some(u) = name
            .strip_prefix("update_")
            .and_then(|n| n.strip_suffix(".safetensors"))
            .and_then(|n| n.parse::<u64>().ok())
        {
            out.push((u, p));
        }
    }
    out.sort();
    Ok(out)
}

/// The snapshots of the unit in `dir` ([`snapshots`]) as `cascade tournament` may play them:
/// each checked whole ([`crate::run::rundir::read_head`]: its checksum, header and tensors) and against
/// its unit. Refused, in one line naming the file: a damaged snapshot; a checkpoint in place
/// of one; a snapshot of another unit or of other settings than `want`'s (its stamp:
/// [`crate::run::rundir::Identity::foreign`]); one whose update is not the one its name says; and one past the
/// unit's last update, its checkpoint's (which must be there and sound, and belong to the
/// unit too). A snapshot of the format before checksums carries no identity and is accepted
/// as it is (see [`crate::run::rundir`]'s docs for how such a file is told apart).
pub fn checked_snapshots(
    dir: &Path,
    want: &crate::run::rundir::Identity,
) -> Result<Vec<(u64, std::path::PathBuf)>> {
    use crate::run::rundir::{self, Format, Role};
    let refuse = |path: &Path, why: String| Error::Invalid {
        path: path.to_owned(),
        message: format!("{why}; not playing unit {}", want.unit),
    };
    // A damaged file's own one line, with the unit.
    let named = |e: Error| match e {
        Error::Invalid { path, message } => refuse(&path, message),
        e => e,
    };
    let snaps = snapshots(dir)?;
    let ck = dir.join(files::CHECKPOINT);
    let Some(head) = rundir::read_checkpoint_head(&ck).map_err(named)? else {
        return Err(refuse(
            &ck,
            "no checkpoint yet: its snapshots cannot be checked against the unit's last \
             update (resume the unit first)"
                .into(),
        ));
    };
    if let Some(why) = head.stamp.as_ref().and_then(|s| want.foreign(&s.identity)) {
        return Err(refuse(&ck, format!("the checkpoint {why}")));
    }
    let last = head.state["update"].as_u64().ok_or_else(|| {
        refuse(
            &ck,
            "the checkpoint records no update (not self-play's?)".into(),
        )
    })?;
    for (update, path) in &snaps {
        let h = rundir::read_head(path, Role::Snapshot)
            .map_err(named)?
            .ok_or_else(|| refuse(path, "the snapshot vanished while it was read".into()))?;
        let meta: SnapshotMeta = serde_json::from_value(h.state.clone())
            .map_err(|e| refuse(path, format!("snapshot run state: {e}")))?;
        if meta.update != *update {
            return Err(refuse(
                path,
                format!(
                    "holds the snapshot of update {}, not of update {update} as its name says \
                     (renamed, or copied over?)",
                    meta.update
                ),
            ));
        }
        if meta.update > last {
            return Err(refuse(
                path,
                format!(
                    "is of update {}, past the unit's last checkpoint at update {last} (written \
                     after it by a run that was killed? `cascade resume` writes it again)",
                    meta.update
                ),
            ));
        }
        match (h.format, &h.stamp) {
            (Format::Unchecked, _) => {}
            (Format::Checked, None) => {
                return Err(refuse(path, "the snapshot carries no identity".into()));
            }
            (Format::Checked, Some(s)) => {
                if let Some(why) = want.foreign(&s.identity) {
                    return Err(refuse(path, format!("the snapshot {why}")));
                }
            }
        }
    }
    Ok(snaps)
}

/// Per agent: its name, the bin centres, and player 0's return, episode length and draw
/// fraction per bin across seeds.
type Curves = Vec<(String, Vec<f64>, [crate::analysis::stats::AcrossSeeds; 3])>;

/// Every unit's `episodes.csv` under `root` binned by step ([`report`]'s curves), the units
/// not started (`<agent>/seed_<seed>`) and every unit's progress.
fn training_curves(
    cfg: &SelfPlayConfig,
    scale: f64,
    seeds: &[u64],
    root: &Path,
) -> Result<(
    Curves,
    Vec<String>,
    Vec<crate::analysis::partial::UnitProgress>,
)> {
    use crate::analysis::curves::{bin_centres, binned, bins_for, last_step};
    use crate::analysis::partial;
    use crate::analysis::stats;
    use crate::run::rundir::{self, run_dir};

    let total = cfg.total_steps(scale) as f64;
    let mut not_started = Vec::new();
    let mut units = Vec::new();
    // Per agent: (bin centres, return, length, draw fraction) across seeds.
    let mut curves: Curves = Vec::new();
    for a in &cfg.agents {
        let mut per: [Vec<Vec<Option<f64>>>; 3] = Default::default();
        let mut bins = 1;
        for &seed in seeds {
            let dir = run_dir(root, &a.name, seed);
            let unit =
                |logged| partial::step_unit(&dir, &a.name, seed, logged, cfg.total_steps(scale));
            let path = dir.join(files::EPISODES);
            if !path.exists() {
                not_started.push(format!("{}/seed_{seed}", a.name));
                units.push(unit(None)?);
                per.iter_mut().for_each(|p| p.push(Vec::new()));
                continue;
            }
            let rows = rundir::read_columns(&path, &["step", "score", "length", "return"])?;
            // (step, value) of each row with both, for column c of `rows`.
            let col = |c: usize| -> Vec<(f64, f64)> {
                rows.iter().filter_map(|r| Some((r[0]?, r[c]?))).collect()
            };
            let (score, length, ret) = (col(1), col(2), col(3));
            let draws: Vec<(f64, f64)> = score
                .into_iter()
                .map(|(s, v)| (s, f64::from(u8::from(v == 0.5))))
                .collect();
            bins = bins.max(bins_for(draws.len()));
            units.push(unit(Some(last_step(&ret)))?);
            for (k, rows) in [ret, length, draws].iter().enumerate() {
                per[k].push(binned(rows, total));
            }
        }
        let [r, l, d] = per.map(stats::across_seeds);
        curves.push((a.name.clone(), bin_centres(bins, total), [r, l, d]));
    }
    Ok((curves, not_started, units))
}

/// Summarise every unit under `root` (`summary.json`) and draw `training.{png,svg}`: per
/// agent, player 0's curriculum return and episode length over steps (episodes binned by
/// the step they ended at), mean ± s.d. over seeds. Units not started are listed as such
/// (with empty curves); a run not finished gets a `partial` field and its figure says so
/// ([`crate::analysis::partial`]). A non-finite value in a column read here is refused
/// ([`crate::run::rundir::require_finite`]).
pub fn report(cfg: &SelfPlayConfig, scale: f64, seeds: &[u64], root: &Path) -> Result<()> {
    use crate::analysis::partial::{self, Completeness, Counts};
    use crate::analysis::plot::{self, Figure, Panel, Series, scale_note};
    use crate::run::rundir;

    let total = cfg.total_steps(scale) as f64;
    let (curves, not_started, units) = training_curves(cfg, scale, seeds, root)?;
    let partial = Completeness::of(Counts::Steps, units);
    let mut summary = serde_json::json!({
        "scale": scale,
        "total_steps": total,
        "seeds": seeds,
        "units_not_started": not_started,
        "definitions": "per agent and bin of environment steps (player 0's episodes, binned by the step they ended at): the curriculum return, the episode length and the fraction of draws (both out counted as a draw), mean and s.d. over seeds; tournament scores: `cascade tournament`",
        "agents": curves.iter().map(|(n, x, [r, l, d])| serde_json::json!({
            "name": n, "steps": x, "return": r, "length": l, "draw_fraction": d,
        })).collect::<Vec<_>>(),
    });
    if let Some(c) = &partial {
        summary["partial"] = serde_json::to_value(c).expect("serialises");
    }
    rundir::write_json_atomic(&root.join("summary.json"), &summary)?;
    let note = partial::notes(
        partial.as_ref(),
        [
            cfg.figure_note.clone(),
            scale_note(
                scale,
                &format!("{} steps per run", plot::thousands(total as u64)),
            ),
        ],
    );
    let panel = |k: usize, title: &str, y: &str| Panel {
        title: title.into(),
        x_label: "environment steps (player 0)".into(),
        y_label: y.into(),
        series: curves
            .iter()
            .map(|(n, x, c)| {
                partial::drawable(Series {
                    label: n.clone(),
                    x: x.clone(),
                    y: c[k].mean.iter().map(|v| v.unwrap_or(f64::NAN)).collect(),
                    err: Some(c[k].sd.iter().map(|v| v.unwrap_or(f64::NAN)).collect()),
                })
            })
            .collect(),
        log_x: false,
        log_y: false,
    };
    plot::write_line_figure(
        &root.join("training"),
        &Figure {
            title: partial::title(
                partial.as_ref(),
                format!(
                    "RoboSumo self-play training (mean ± s.d., {})",
                    plot::seeds(seeds.len())
                ),
            ),
            note,
            rows: 3,
            cols: 1,
            panels: vec![
                panel(0, "return (α·dense + (1 − α)·sparse)", "return"),
                panel(1, "episode length", "steps"),
                panel(2, "draws", "fraction of episodes"),
            ],
        },
    )
}

#[cfg(feature = "mujoco")]
pub use imp::{load_snapshot, run_one};

#[cfg(not(feature = "mujoco"))]
/// Self-play needs MuJoCo: without the feature every unit is refused.
pub fn run_one(
    cfg: &SelfPlayConfig,
    _scale: f64,
    _spec: &PpoAgentSpec,
    _seed: u64,
    _dir: &Path,
    _ctl: &crate::run::rundir::RunControl,
) -> Result<u64> {
    cfg.check_available().map(|_| 0)
}

#[cfg(feature = "mujoco")]
mod imp {
    use std::path::Path;

    use rayon::prelude::*;
    use serde::{Deserialize, Serialize};

    use super::{SelfPlayConfig, SnapshotMeta, files, snapshot_path};
    use crate::agent::ppo::{Ppo, PpoParams, RunningMeanStd};
    use crate::env::robosumo::{ACT_DIM, OBS_DIM, Outcome, RoboSumo, SumoStep};
    use crate::error::{Error, Result};
    use crate::experiment::ppo_shared::{
        Owned, PpoAgentSpec, agent_tensors, log_update, restore_agent, restore_normalisers,
        update_header,
    };
    use crate::rng::{self, Rng};
    use crate::run::rundir::{self, Loaded, Role, RunControl, Tensor};
    use crate::run::runloop::{self, Layout, Marks, Resumable, Start, Unit};

    /// The update log's header: the update and its step, then the diagnostics.
    const UPDATE_HEADER: [&str; 11] = update_header(&["update", "step"]);

    /// The unit's logs (indices below), event file and checkpoint.
    const LAYOUT: Layout<3> = Layout {
        logs: [
            (
                files::EPISODES,
                &[
                    "episode", "step", "env", "score", "both_out", "length", "return", "alpha",
                ],
            ),
            (files::UPDATES, &UPDATE_HEADER),
            (files::CASCADE_KL, &["update", "step", "k", "kl"]),
        ],
        tb_dir: files::TB_DIR,
        checkpoint: files::CHECKPOINT,
    };
    const EPISODES: usize = 0;
    const UPDATES: usize = 1;
    const CASCADE_KL: usize = 2;

    /// Scalar state of a run, saved in the checkpoint beside the tensors.
    #[derive(Debug, Clone, Serialize, Deserialize)]
    struct RunState {
        step: u64,
        update: u64,
        episode: u64,
        agent_rng: Rng,
        env_rngs: Vec<Rng>,
        env_steps: Vec<u32>,
        ep_len: Vec<u64>,
        adam_t: Vec<u64>,
        episodes_len: u64,
        updates_len: u64,
        cascade_kl_len: u64,
        tb_path: String,
        tb_len: u64,
        finished: bool,
    }

    impl Resumable<3> for RunState {
        fn marks(&mut self) -> Marks<'_, 3> {
            Marks {
                csv_lens: [
                    &mut self.episodes_len,
                    &mut self.updates_len,
                    &mut self.cascade_kl_len,
                ],
                tb_path: &mut self.tb_path,
                tb_len: &mut self.tb_len,
                finished: &mut self.finished,
                done: self.step,
            }
        }
    }

    /// One ring in play: the env, both players' raw observations, player 0's return so far.
    struct Ring {
        env: RoboSumo,
        obs: [Vec<f64>; 2],
        ret: f64,
    }

    /// A RoboSumo player's action bounds.
    fn bounds() -> (Vec<f64>, Vec<f64>) {
        (vec![-1.0; ACT_DIM], vec![1.0; ACT_DIM])
    }

    /// A fresh agent of `params` for a RoboSumo player (actions in [−1, 1]).
    fn new_agent(params: PpoParams, rng: Rng) -> Ppo {
        let (low, high) = bounds();
        Ppo::new(OBS_DIM, &low, &high, params, rng)
    }

    /// Run (or resume) one agent with one seed in `dir`; returns the environment steps
    /// (player 0's) taken by this invocation. `stop_after` counts updates.
    pub fn run_one(
        cfg: &SelfPlayConfig,
        scale: f64,
        spec: &PpoAgentSpec,
        seed: u64,
        dir: &Path,
        ctl: &RunControl,
    ) -> Result<u64> {
        let mut run = SelfPlayRun::new(cfg, scale, spec, seed, dir, ctl)?;
        let Some((mut st, mut unit)) = run.start_or_resume()? else {
            return Ok(0);
        };
        unit.progress(st.step.min(run.total));

        while st.step < run.total {
            let rollout_start = (st.step, std::time::Instant::now());
            run.rollout(&mut st, &mut unit)?;
            run.update_and_log(&mut st, &mut unit, rollout_start)?;

            let finished = st.step >= run.total;
            let interrupted = unit.interrupted();
            let stop = unit.stop_now(finished);
            if finished
                || interrupted
                || stop
                || runloop::crossed(cfg.checkpoint_every, rollout_start.0, st.step)
            {
                run.checkpoint(&mut st, &mut unit, finished)?;
            }
            if interrupted || stop {
                break;
            }
        }
        Ok(run.steps_this_call)
    }

    /// One unit in play: the rings, the agent playing both sides, player 0's normalised
    /// observations and the buffers the loop reuses.
    struct SelfPlayRun<'a> {
        /// The experiment's section.
        cfg: &'a SelfPlayConfig,
        /// The unit's seed.
        seed: u64,
        /// The unit's directory (snapshots go under it).
        dir: &'a Path,
        /// The unit's identity (stamped on snapshots) and stop request.
        ctl: &'a RunControl,
        /// Steps of the run at its scale.
        total: u64,
        /// The number of rings (`ppo.num_envs`).
        n: usize,
        /// The agent.
        agent: Ppo,
        /// The rings.
        rings: Vec<Ring>,
        /// Player 0's normalised observation per ring, normalised when it arrived (with the
        /// statistics of that moment: the checkpoint keeps it as it was).
        obs0: Vec<Vec<f32>>,
        /// Player 1's observation, normalised.
        scratch: Vec<f32>,
        /// Both players' actions per ring.
        actions: Vec<[Vec<f64>; 2]>,
        /// Steps (player 0's) taken by this invocation.
        steps_this_call: u64,
    }

    impl<'a> SelfPlayRun<'a> {
        /// Build the agent for `spec` with `seed` and `ppo.num_envs` rings.
        fn new(
            cfg: &'a SelfPlayConfig,
            scale: f64,
            spec: &PpoAgentSpec,
            seed: u64,
            dir: &'a Path,
            ctl: &'a RunControl,
        ) -> Result<Self> {
            let params = spec.run_params(&cfg.ppo)?;
            let n = params.num_envs;
            let agent = new_agent(params, rng::stream(seed, "agent"));
            let rings = (0..n)
                .map(|_| {
                    Ok(Ring {
                        env: RoboSumo::new(cfg.episode_steps)?,
                        obs: [Vec::new(), Vec::new()],
                        ret: 0.0,
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            Ok(Self {
                cfg,
                seed,
                dir,
                ctl,
                total: cfg.total_steps(scale),
                n,
                agent,
                rings,
                obs0: vec![Vec::with_capacity(OBS_DIM); n],
                scratch: Vec::with_capacity(OBS_DIM),
                actions: vec![[vec![0.0; ACT_DIM], vec![0.0; ACT_DIM]]; n],
                steps_this_call: 0,
            })
        }

        /// Open the unit: resume from its checkpoint ([`Self::restore`]) or start fresh (every
        /// ring seeded on its first reset, snapshot 0 written); `None` if the checkpoint says
        /// it finished.
        fn start_or_resume(&mut self) -> Result<Option<(RunState, Unit<3>)>> {
            let (dir, ctl) = (self.dir, self.ctl);
            Ok(Some(match Unit::start::<RunState>(dir, &LAYOUT, ctl)? {
                Start::Finished => return Ok(None),
                Start::Resume(mut ck) => {
                    self.restore(&ck, &LAYOUT.checkpoint_path(dir))?;
                    let unit = Unit::resume(dir, &LAYOUT, ctl, &mut ck.state)?;
                    (ck.state, unit)
                }
                Start::Fresh => {
                    let unit = Unit::create(dir, &LAYOUT, ctl)?;
                    for (e, r) in self.rings.iter_mut().enumerate() {
                        r.obs = r
                            .env
                            .reset(Some(rng::derive_seed(self.seed, &format!("ring{e}"))));
                        self.agent.normalise_obs(&r.obs[0], true, &mut self.obs0[e]);
                    }
                    write_snapshot(dir, &self.agent, 0, 0, ctl)?;
                    let st = RunState {
                        step: 0,
                        update: 0,
                        episode: 0,
                        agent_rng: self.agent.rng().clone(),
                        env_rngs: Vec::new(),
                        env_steps: Vec::new(),
                        ep_len: vec![0; self.n],
                        adam_t: Vec::new(),
                        episodes_len: 0,
                        updates_len: 0,
                        cascade_kl_len: 0,
                        tb_path: unit.tb_path(),
                        tb_len: 0,
                        finished: false,
                    };
                    (st, unit)
                }
            }))
        }

        /// Restore the agent, its normalisers, player 0's normalised observations and every
        /// ring mid-episode from checkpoint `ck` (at `path`, for errors).
        fn restore(&mut self, ck: &Loaded<RunState>, path: &Path) -> Result<()> {
            let n = self.n;
            let bad = |m: String| Error::Invalid {
                path: path.to_owned(),
                message: m,
            };
            let f64s = |name: &str, len: usize| {
                ck.f64s
                    .get(name)
                    .filter(|v| v.len() == len)
                    .ok_or_else(|| bad(format!("checkpoint lacks {name} of {len} values")))
            };
            let agent = &mut self.agent;
            restore_agent(agent, &ck.f32s, &ck.state.adam_t).map_err(bad)?;
            let rms = (
                &f64s("obs_rms", 2 * OBS_DIM + 1)?[..],
                &f64s("ret_rms", 3)?[..],
            );
            let beta = f64s("beta", 1)?[0];
            let rng = ck.state.agent_rng.clone();
            restore_normalisers(agent, OBS_DIM, rms, f64s("ret", n)?, beta, rng).map_err(bad)?;
            let s = &ck.state;
            if s.env_rngs.len() != n || s.env_steps.len() != n || s.ep_len.len() != n {
                return Err(bad("checkpoint has another number of rings".into()));
            }
            let obs = f64s("obs", n * 2 * OBS_DIM)?;
            let ep_ret = f64s("ep_return", n)?;
            let obs0_n = ck
                .f32s
                .get("obs0_normalised")
                .filter(|v| v.len() == n * OBS_DIM)
                .ok_or_else(|| bad("checkpoint lacks obs0_normalised".into()))?;
            for (o, v) in self.obs0.iter_mut().zip(obs0_n.chunks_exact(OBS_DIM)) {
                o.extend_from_slice(v);
            }
            for (e, r) in self.rings.iter_mut().enumerate() {
                let name = format!("env{e}.physics");
                let phys = ck
                    .f64s
                    .get(&name)
                    .ok_or_else(|| bad(format!("checkpoint lacks {name}")))?;
                r.env.set_physics_state(phys, s.env_steps[e])?;
                r.env.set_rng(s.env_rngs[e].clone());
                let o = &obs[e * 2 * OBS_DIM..(e + 1) * 2 * OBS_DIM];
                r.obs = [o[..OBS_DIM].to_vec(), o[OBS_DIM..].to_vec()];
                r.ret = ep_ret[e];
            }
            Ok(())
        }

        /// Collect a rollout: every ring steps with both players acting by π1 (player 1's
        /// action drawn from the same stream, not recorded); player 0's experience, under the
        /// curriculum's reward (§4.7.2), enters the rollout; one row per finished episode.
        fn rollout(&mut self, st: &mut RunState, unit: &mut Unit<3>) -> Result<()> {
            while !self.agent.rollout_full() {
                let alpha = self.cfg.alpha(st.step, self.total);
                for (e, r) in self.rings.iter().enumerate() {
                    self.actions[e][0].copy_from_slice(self.agent.act(&self.obs0[e]));
                    self.agent
                        .normalise_obs(&r.obs[1], false, &mut self.scratch);
                    self.actions[e][1].copy_from_slice(self.agent.sample(&self.scratch));
                }
                let steps = self.step_rings();
                for (e, (step, r)) in steps.iter().zip(&mut self.rings).enumerate() {
                    st.step += 1;
                    self.steps_this_call += 1;
                    st.ep_len[e] += 1;
                    let reward = step.reward(0, alpha);
                    r.ret += reward;
                    let done = step.done();
                    let rn = self.agent.normalise_reward(e, reward, done);
                    self.agent.observe(rn, done, None);
                    if let Some(outcome) = step.outcome {
                        let row = [
                            st.episode as f64,
                            st.step as f64,
                            e as f64,
                            outcome.score(0),
                            f64::from(u8::from(outcome == Outcome::BothOut)),
                            st.ep_len[e] as f64,
                            r.ret,
                            alpha,
                        ];
                        unit.logs[EPISODES].row(&row.map(Some))?;
                        st.episode += 1;
                        st.ep_len[e] = 0;
                        r.ret = 0.0;
                    }
                    self.agent.normalise_obs(&r.obs[0], true, &mut self.obs0[e]);
                }
            }
            Ok(())
        }

        /// Step every ring with its actions (and, at an episode's end, reset it), each on its
        /// own state, in parallel; the steps. Not `env::VecEnv`, which steps one-player `Env`s:
        /// a ring's step carries both players' observations, the outcome and the curriculum's
        /// two reward terms, which `Env::step` has no place for.
        fn step_rings(&mut self) -> Vec<SumoStep> {
            self.rings
                .par_iter_mut()
                .zip(&self.actions)
                .map(|(r, [a0, a1])| {
                    let mut step = r.env.step([a0, a1]);
                    // The ring keeps the observations (moved, not copied: the caller reads only
                    // the step's rewards and outcome).
                    r.obs = if step.done() {
                        r.env.reset(None)
                    } else {
                        std::mem::take(&mut step.obs)
                    };
                    step
                })
                .collect()
        }

        /// One update of every network, its diagnostics ([`log_update`]) and the curriculum's
        /// α; a snapshot of π1 every `snapshot_every` updates.
        fn update_and_log(
            &mut self,
            st: &mut RunState,
            unit: &mut Unit<3>,
            rollout_start: (u64, std::time::Instant),
        ) -> Result<()> {
            let next: Vec<f32> = self.obs0.concat();
            let stats = self.agent.update(&next);
            st.update += 1;
            let ids = [st.update as f64, st.step as f64];
            log_update(unit, [UPDATES, CASCADE_KL], &ids, &stats, rollout_start)?;
            let s = st.step as i64;
            let alpha = self.cfg.alpha(st.step.min(self.total), self.total);
            unit.tb.add_scalar("charts/alpha", alpha as f32, s)?;
            if st.update.is_multiple_of(self.cfg.snapshot_every) {
                write_snapshot(self.dir, &self.agent, st.update, st.step, self.ctl)?;
            }
            Ok(())
        }

        /// Write the checkpoint ([`state_tensors`] and player 0's normalised observations
        /// beside `st`), `finished` or not; a finished run also gets a last snapshot if its
        /// last update had none.
        fn checkpoint(
            &mut self,
            st: &mut RunState,
            unit: &mut Unit<3>,
            finished: bool,
        ) -> Result<()> {
            if finished && !st.update.is_multiple_of(self.cfg.snapshot_every) {
                write_snapshot(self.dir, &self.agent, st.update, st.step, self.ctl)?;
            }
            let mut tensors = state_tensors(st, &self.agent, &self.rings);
            tensors.push(("obs0_normalised".into(), Owned::F32(self.obs0.concat())));
            let views: Vec<(&str, Tensor<'_>)> = tensors
                .iter()
                .map(|(n, t)| (n.as_str(), t.view()))
                .collect();
            unit.checkpoint(st, finished, &views)
        }
    }

    /// Everything a resumed run needs beside the state's JSON.
    fn state_tensors(st: &mut RunState, agent: &Ppo, rings: &[Ring]) -> Vec<(String, Owned)> {
        let mut out = agent_tensors(agent, &mut st.adam_t);
        let (obs_rms, ret_rms, ret, beta) = agent.normaliser_state();
        out.push(("obs_rms".into(), Owned::F64(obs_rms.to_flat())));
        out.push(("ret_rms".into(), Owned::F64(ret_rms.to_flat())));
        out.push(("ret".into(), Owned::F64(ret.to_vec())));
        out.push(("beta".into(), Owned::F64(vec![beta])));
        let obs: Vec<f64> = rings.iter().flat_map(|r| r.obs.concat()).collect();
        out.push(("obs".into(), Owned::F64(obs)));
        let ep: Vec<f64> = rings.iter().map(|r| r.ret).collect();
        out.push(("ep_return".into(), Owned::F64(ep)));
        st.env_rngs.clear();
        st.env_steps.clear();
        for (e, r) in rings.iter().enumerate() {
            st.env_rngs.push(r.env.rng().clone());
            st.env_steps.push(r.env.steps());
            out.push((format!("env{e}.physics"), Owned::F64(r.env.physics_state())));
        }
        st.agent_rng = agent.rng().clone();
        out
    }

    /// Write π1 (network, log-std, observation normaliser) as snapshot `update`, stamped with
    /// the unit's identity (if `ctl` has one) and checksummed as checkpoints are
    /// ([`rundir::save`]).
    fn write_snapshot(
        dir: &Path,
        agent: &Ppo,
        update: u64,
        step: u64,
        ctl: &RunControl,
    ) -> Result<()> {
        let path = snapshot_path(dir, update);
        let parent = path.parent().expect("snapshot dir");
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        let net = &agent.nets()[0];
        let obs_rms = agent.normaliser_state().0.to_flat();
        let mut tensors = vec![
            ("net0.mlp", Tensor::F32(net.mlp.params())),
            ("net0.log_std", Tensor::F32(&net.log_std)),
            ("obs_rms", Tensor::F64(&obs_rms)),
        ];
        if let Some(v) = &net.value {
            tensors.push(("net0.value", Tensor::F32(v.params())));
        }
        let meta = SnapshotMeta {
            update,
            step,
            finished: false,
        };
        let stamp = ctl.identity.as_ref().map(|identity| rundir::Stamp {
            identity: identity.clone(),
            files: Vec::new(),
            progress: None,
        });
        rundir::save(&path, Role::Snapshot, &tensors, &meta, stamp.as_ref())
    }

    /// A player of snapshot `path` for an agent of `params`: an agent whose π1 is the
    /// snapshot's (the other networks of a cascade are not needed to play), with its
    /// observation normaliser; `rng` drives its action sampling. The file is checked whole
    /// first ([`rundir::load`]); whether it belongs to its unit is [`crate::experiment::self_play::checked_snapshots`]'
    /// concern.
    pub fn load_snapshot(path: &Path, params: &PpoParams, rng: Rng) -> Result<(Ppo, SnapshotMeta)> {
        let ck =
            rundir::load::<SnapshotMeta>(path, Role::Snapshot)?.ok_or_else(|| Error::Invalid {
                path: path.to_owned(),
                message: "no such snapshot".into(),
            })?;
        let bad = |m: String| Error::Invalid {
            path: path.to_owned(),
            message: m,
        };
        // π1 alone: the clipped objective builds one network of the same shape.
        let one = PpoParams {
            objective: crate::agent::ppo::Objective::Clip,
            num_envs: 1,
            ..params.clone()
        };
        let mut agent = new_agent(one, rng);
        let net = &mut agent.nets_mut()[0];
        let get = |name: &str, len: usize| {
            ck.f32s
                .get(name)
                .filter(|v| v.len() == len)
                .ok_or_else(|| bad(format!("snapshot lacks {name} of {len} values")))
        };
        let n = net.mlp.params().len();
        net.mlp.params_mut().copy_from_slice(get("net0.mlp", n)?);
        net.log_std.copy_from_slice(get("net0.log_std", ACT_DIM)?);
        if let Some(v) = &mut net.value {
            let n = v.params().len();
            v.params_mut().copy_from_slice(get("net0.value", n)?);
        }
        let obs_rms = ck
            .f64s
            .get("obs_rms")
            .and_then(|v| RunningMeanStd::from_flat(v, OBS_DIM))
            .ok_or_else(|| bad("snapshot lacks obs_rms".into()))?;
        let ret_rms = RunningMeanStd::new(1);
        agent.set_normaliser_state(obs_rms, ret_rms, &[0.0], 0.0);
        Ok((agent, ck.state))
    }
}

impl Experiment for SelfPlayConfig {
    fn resolve_agents(&mut self) {
        for a in &mut self.agents {
            a.resolve(&self.ppo);
        }
    }

    fn validate(&self, c: &Check<'_>, _scale: f64) -> Result<()> {
        self.validate_section(c)
    }

    fn scaled_lengths(&self) -> Vec<(String, u64)> {
        vec![("self_play.total_steps".into(), self.total_steps)]
    }

    fn check_available(&self) -> Result<()> {
        self.check_build()
    }

    fn grid(&self, scale: f64) -> Option<Grid> {
        let names = self.agents.iter().map(|a| a.name.as_str());
        Some(Grid::uniform(names, self.total_steps(scale), "steps"))
    }

    fn run_unit(&self, u: &UnitArgs<'_>) -> Result<u64> {
        run_one(self, u.scale, &self.agents[u.agent], u.seed, u.dir, u.ctl)
    }

    fn figures(&self, scale: f64, seeds: &[u64], root: &Path) -> Result<()> {
        report(self, scale, seeds, root)
    }

    fn no_metrics(&self, name: &str) -> Option<String> {
        Some(format!(
            "'{name}' is a self-play run: its forgetting is measured against its own past by \
             `cascade tournament`, not by report's tables"
        ))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}
