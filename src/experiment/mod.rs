//! Experiments: configs, runs, metrics, checkpoints and figures.
//!
//! | module | what |
//! | --- | --- |
//! | [`config`] | TOML experiment files, validation with one-line errors |
//! | [`catalog`] | the thesis figures `cascade reproduce` knows |
//! | [`run`] | start / resume / re-plot a run directory |
//! | [`rundir`] | atomic files, resumable logs, checkpoints |
//! | [`gridworld`], [`gridworld_figures`] | §3.3.1: Fig 3.2, Fig 3.3 |
//! | [`effective_lr`] | §3.8: Fig 3.12 |
//! | [`stats`] | mean ± s.d. over seeds |
//! | [`plot`] | PNG + SVG figures |
//! | [`tensorboard`] | TensorBoard scalar event files |

pub mod catalog;
pub mod config;
pub mod effective_lr;
pub mod gridworld;
pub mod gridworld_figures;
pub mod plot;
pub mod run;
pub mod rundir;
pub mod stats;
pub mod tensorboard;

pub use config::ExperimentConfig;
