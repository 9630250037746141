//! Experiments: configs, runs, metrics, checkpoints and figures.
//!
//! | module | what |
//! | --- | --- |
//! | [`config`] | TOML experiment files, validation with one-line errors |
//! | [`catalog`] | the thesis figures `cascade reproduce` knows |
//! | [`run`] | start / resume / re-plot a run directory |
//! | [`rundir`] | atomic files, resumable logs, checkpoints |
//! | [`interrupt`] | SIGINT / SIGTERM: checkpoint at the next safe point, then stop |
//! | [`runloop`] | the skeleton each experiment's `run_one` shares: open or resume a unit's logs, checkpoint cadence, progress, stop |
//! | [`gridworld`], [`gridworld_figures`] | §3.3.1: Fig 3.2, Fig 3.3 |
//! | [`effective_lr`] | §3.8: Fig 3.12 |
//! | [`deep_q`], [`deep_q_figures`] | §3.3.2–3.3.3, §3.7: Fig 3.4–3.11 (soft Q-learning, CartPole / Catcher) |
//! | [`replay_ages`] | §5.3: Fig 5.2 |
//! | [`continual_sac`], [`continual_sac_figures`] | §5.2–5.4: SAC with FIFO / reservoir / MTR / MTR-IRM replay under changing gravity |
//! | [`policy_consolidation`], [`policy_consolidation_figures`] | §4.4: PPO baselines and policy consolidation on alternating / single MuJoCo tasks |
//! | [`self_play`], [`tournament`] | §4.4.2: RoboSumo self-play, the history tournaments of Fig 4.3 |
//! | [`status`] | `cascade status`: each unit's progress and state, the grid's ETA |
//! | [`slurm`] | `cascade submit --slurm`: a grid as a job array plus a plot job |
//! | [`stats`] | mean ± s.d. over seeds |
//! | [`cl_metrics`] | continual-learning metrics over evaluation curves, bootstrap intervals over seeds |
//! | [`partial`] | how far each unit of an unfinished run got; what its figures and reports measure |
//! | [`report`], [`report_kinds`] | `cascade report`: the metrics' tables (Markdown, CSV, JSON, HTML), per experiment kind |
//! | [`plot`] | PNG + SVG figures, the reduced-scale note |
//! | [`curves`] | step-indexed learning curves: binning, last tenth, horizons |
//! | [`tensorboard`] | TensorBoard scalar event files |

pub mod catalog;
pub mod cl_metrics;
pub mod config;
pub mod continual_sac;
pub mod continual_sac_figures;
pub mod curves;
pub mod deep_q;
pub mod deep_q_figures;
pub mod effective_lr;
pub mod gridworld;
pub mod gridworld_figures;
pub mod interrupt;
pub mod partial;
pub mod plot;
pub mod policy_consolidation;
pub mod policy_consolidation_figures;
pub mod replay_ages;
pub mod report;
pub mod report_kinds;
pub mod run;
pub mod rundir;
pub mod runloop;
pub mod self_play;
pub mod slurm;
pub mod stats;
pub mod status;
pub mod tensorboard;
pub mod tournament;

pub use config::ExperimentConfig;
