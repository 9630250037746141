//! The thesis' experiments, one folder per kind: its config section, run loop, figures and
//! metrics.
//!
//! | module | what |
//! | --- | --- |
//! | [`kind`] | [`Experiment`]: what every kind provides to the run machinery and the reports |
//! | [`config`] | TOML experiment files: the fields every file has, and one section of a kind |
//! | [`check`] | value checks and TOML parsing with one-line errors naming the field |
//! | [`gridworld`] | §3.3.1: Fig 3.2, Fig 3.3 |
//! | [`effective_lr`] | §3.8: Fig 3.12 |
//! | [`deep_q`] | §3.3.2–3.3.3, §3.7: Fig 3.4–3.11 (soft Q-learning, CartPole / Catcher) |
//! | [`replay_ages`] | §5.3: Fig 5.2 |
//! | [`continual_sac`] | §5.2–5.4: SAC with FIFO / reservoir / MTR / MTR-IRM replay under changing gravity |
//! | [`policy_consolidation`] | §4.4: PPO baselines and policy consolidation on alternating / single MuJoCo tasks |
//! | [`agents`] | an agent of a comparison: name, options, hyperparameters merged over the shared table |
//! | [`ppo_shared`] | what the two ch. 4 kinds share: PPO agent specs, the update log, checkpoint tensors |
//! | [`self_play`] | §4.4.2: RoboSumo self-play, the history tournaments of Fig 4.3 |

pub mod agents;
#[cfg(test)]
pub mod bandit;
pub mod check;
pub mod config;
pub mod continual_sac;
pub mod deep_q;
pub mod effective_lr;
pub mod gridworld;
pub mod kind;
pub mod policy_consolidation;
pub mod ppo_shared;
pub mod replay_ages;
pub mod self_play;

pub use config::ExperimentConfig;
pub use kind::Experiment;

/// The one registry of experiment kinds: each entry is a config section's key, the section's
/// type (an [`Experiment`]) and its doc, in the order error messages list them. A new kind is
/// a folder beside the others and one entry here. `for_each_kind!(m)` calls the macro `m`
/// with the list; [`config`] builds [`ExperimentConfig`] and its dispatch from it.
macro_rules! for_each_kind {
    ($m:ident) => {
        $m! {
            /// Tabular Q(λ) in the grid world (§3.3.1, Fig 3.2–3.3).
            gridworld: $crate::experiment::gridworld::GridworldConfig,
            /// Effective learning rates of the Benna-Fusi chain versus OGD (§3.8, Fig 3.12).
            effective_lr: $crate::experiment::effective_lr::EffectiveLrConfig,
            /// Ages of stored experiences in FIFO, reservoir and MTR buffers (§5.3, Fig 5.2).
            replay_ages: $crate::experiment::replay_ages::ReplayAgesConfig,
            /// Soft Q-learning agents on CartPole / Catcher (§3.3.2–3.3.3, §3.7, Fig 3.4–3.11).
            deep_q: $crate::experiment::deep_q::DeepQConfig,
            /// SAC with a replay database under changing gravity (§5.2–5.4, Fig 5.4–5.8).
            continual_sac: $crate::experiment::continual_sac::ContinualSacConfig,
            /// PPO and policy consolidation on alternating or single MuJoCo tasks (§4.4.1, Fig
            /// 4.2, 4.4–4.6).
            policy_consolidation: $crate::experiment::policy_consolidation::PolicyConsolidationConfig,
            /// PPO and policy consolidation in RoboSumo self-play (§4.4.2, Fig 4.3).
            self_play: $crate::experiment::self_play::SelfPlayConfig,
            /// A toy two-armed bandit, for the tests only.
            #[cfg(test)]
            bandit: $crate::experiment::bandit::BanditConfig,
        }
    };
}
pub(crate) use for_each_kind;
