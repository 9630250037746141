//! The thesis' experiments, one folder per kind: its config section, run loop, figures and
//! metrics.
//!
//! | module | what |
//! | --- | --- |
//! | [`config`] | TOML experiment files, validation with one-line errors |
//! | [`gridworld`] | §3.3.1: Fig 3.2, Fig 3.3 |
//! | [`effective_lr`] | §3.8: Fig 3.12 |
//! | [`deep_q`] | §3.3.2–3.3.3, §3.7: Fig 3.4–3.11 (soft Q-learning, CartPole / Catcher) |
//! | [`replay_ages`] | §5.3: Fig 5.2 |
//! | [`continual_sac`] | §5.2–5.4: SAC with FIFO / reservoir / MTR / MTR-IRM replay under changing gravity |
//! | [`policy_consolidation`] | §4.4: PPO baselines and policy consolidation on alternating / single MuJoCo tasks |
//! | [`self_play`] | §4.4.2: RoboSumo self-play, the history tournaments of Fig 4.3 |

pub mod config;
pub mod continual_sac;
pub mod deep_q;
pub mod effective_lr;
pub mod gridworld;
pub mod policy_consolidation;
pub mod replay_ages;
pub mod self_play;

pub use config::ExperimentConfig;
