//! The thesis figures that `cascade reproduce` knows, each backed by a config in
//! `experiments/` (embedded in the binary, so `reproduce` works from anywhere).

use crate::error::{Error, Result};
use crate::experiment::config::ExperimentConfig;

/// A reproducible figure.
#[derive(Debug, Clone, Copy)]
pub struct Entry {
    /// The figure's name on the command line (`fig3.2`).
    pub figure: &'static str,
    /// What it shows.
    pub about: &'static str,
    /// The config file under `experiments/`.
    pub file: &'static str,
    /// Its text.
    pub text: &'static str,
}

/// Every figure `cascade reproduce` can make. A figure with several entries (fig5.4, fig5.5,
/// fig5.7, fig5.10: one per environment or setting) runs them one after the other, each in its
/// own run directory with its own figures.
pub const CATALOG: &[Entry] = &[
    Entry {
        figure: "fig3.2",
        about: "grid world: time to (re)learn after goal switches, control vs Benna-Fusi agents (§3.3.1)",
        file: "experiments/fig3_2_gridworld.toml",
        text: include_str!("../../experiments/fig3_2_gridworld.toml"),
    },
    Entry {
        figure: "fig3.3",
        about: "grid world: visible and hidden value functions after a goal switch (same runs as fig3.2)",
        file: "experiments/fig3_2_gridworld.toml",
        text: include_str!("../../experiments/fig3_2_gridworld.toml"),
    },
    Entry {
        figure: "fig3.4",
        about: "deep RL, Cart-Pole ↔ Catcher: time to (re)learn and mean reward per epoch, Benna-Fusi vs controls η = 1e-3…1e-5 (§3.3.2)",
        file: "experiments/fig3_4_cartpole_catcher.toml",
        text: include_str!("../../experiments/fig3_4_cartpole_catcher.toml"),
    },
    Entry {
        figure: "fig3.5",
        about: "online Cart-Pole without replay: moving average of test reward, Benna-Fusi vs controls η = 1e-3…1e-6 (§3.3.3)",
        file: "experiments/fig3_5_online_cartpole.toml",
        text: include_str!("../../experiments/fig3_5_online_cartpole.toml"),
    },
    Entry {
        figure: "fig3.6",
        about: "time to (re)learn Cart-Pole for epoch lengths 2,500…160,000 (§3.7.1; same runs as fig3.7)",
        file: "experiments/fig3_6_epoch_lengths.toml",
        text: include_str!("../../experiments/fig3_6_epoch_lengths.toml"),
    },
    Entry {
        figure: "fig3.7",
        about: "time to (re)learn Catcher for epoch lengths 2,500…160,000 (§3.7.1; same runs as fig3.6)",
        file: "experiments/fig3_6_epoch_lengths.toml",
        text: include_str!("../../experiments/fig3_6_epoch_lengths.toml"),
    },
    Entry {
        figure: "fig3.8",
        about: "three-task rotation Cart-PoleLong → Catcher → Cart-Pole (§3.7.2; caption numbering — the text says Fig 3.9)",
        file: "experiments/fig3_8_three_tasks.toml",
        text: include_str!("../../experiments/fig3_8_three_tasks.toml"),
    },
    Entry {
        figure: "fig3.9",
        about: "Cart-Pole with replay sizes 10…10,000 (control) vs online Benna-Fusi (§3.7.3)",
        file: "experiments/fig3_9_replay_sizes.toml",
        text: include_str!("../../experiments/fig3_9_replay_sizes.toml"),
    },
    Entry {
        figure: "fig3.10",
        about: "online Catcher without replay, Benna-Fusi vs control (§3.7.4; caption numbering — the text says Fig 3.11)",
        file: "experiments/fig3_10_online_catcher.toml",
        text: include_str!("../../experiments/fig3_10_online_catcher.toml"),
    },
    Entry {
        figure: "fig3.11",
        about: "online Cart-Pole controls with minimum ε 0.01 / 0.05 / 0.1 (§3.7.5; caption numbering — the text says Fig 3.12)",
        file: "experiments/fig3_11_min_epsilon.toml",
        text: include_str!("../../experiments/fig3_11_min_epsilon.toml"),
    },
    Entry {
        figure: "fig3.12",
        about: "effective learning rates: Benna-Fusi chain vs online gradient descent (§3.8)",
        file: "experiments/fig3_12_effective_lr.toml",
        text: include_str!("../../experiments/fig3_12_effective_lr.toml"),
    },
    Entry {
        figure: "fig4.2a",
        about: "alternating MuJoCo pairs (HalfCheetah, Walker2d, Humanoid): PC vs fixed-KL, clipped and adaptive-KL PPO (§4.4.1)",
        file: "experiments/fig4_2a_halfcheetah.toml",
        text: include_str!("../../experiments/fig4_2a_halfcheetah.toml"),
    },
    Entry {
        figure: "fig4.2a",
        about: "alternating MuJoCo pairs (HalfCheetah, Walker2d, Humanoid): PC vs fixed-KL, clipped and adaptive-KL PPO (§4.4.1)",
        file: "experiments/fig4_2a_walker2d.toml",
        text: include_str!("../../experiments/fig4_2a_walker2d.toml"),
    },
    Entry {
        figure: "fig4.2a",
        about: "alternating MuJoCo pairs (HalfCheetah, Walker2d, Humanoid): PC vs fixed-KL, clipped and adaptive-KL PPO (§4.4.1)",
        file: "experiments/fig4_2a_humanoid.toml",
        text: include_str!("../../experiments/fig4_2a_humanoid.toml"),
    },
    Entry {
        figure: "fig4.2b",
        about: "single tasks (Walker2d, HalfCheetah, Humanoid): PC vs the PPO baselines (§4.4.1)",
        file: "experiments/fig4_2b_walker2d.toml",
        text: include_str!("../../experiments/fig4_2b_walker2d.toml"),
    },
    Entry {
        figure: "fig4.2b",
        about: "single tasks (Walker2d, HalfCheetah, Humanoid): PC vs the PPO baselines (§4.4.1)",
        file: "experiments/fig4_2b_halfcheetah.toml",
        text: include_str!("../../experiments/fig4_2b_halfcheetah.toml"),
    },
    Entry {
        figure: "fig4.2b",
        about: "single tasks (Walker2d, HalfCheetah, Humanoid): PC vs the PPO baselines (§4.4.1)",
        file: "experiments/fig4_2b_humanoid.toml",
        text: include_str!("../../experiments/fig4_2b_humanoid.toml"),
    },
    Entry {
        figure: "fig4.3",
        about: "RoboSumo Ant-vs-Ant self-play: PC vs fixed-KL, adaptive-KL and clipped PPO; then `cascade tournament` (§4.4.2)",
        file: "experiments/fig4_3_self_play.toml",
        text: include_str!("../../experiments/fig4_3_self_play.toml"),
    },
    Entry {
        figure: "fig4.4a",
        about: "each policy of the PC cascade evaluated on HumanoidSmallLeg during alternating training (§4.4.3)",
        file: "experiments/fig4_4a_humanoid_policies.toml",
        text: include_str!("../../experiments/fig4_4a_humanoid_policies.toml"),
    },
    Entry {
        figure: "fig4.4b",
        about: "cascade length and granularity (N, ω) on the alternating Humanoid pair (§4.4.3)",
        file: "experiments/fig4_4b_humanoid_cascades.toml",
        text: include_str!("../../experiments/fig4_4b_humanoid_cascades.toml"),
    },
    Entry {
        figure: "fig4.5",
        about: "task-switching every 300 k … 9 M steps, PC vs fixed-KL β = 10, Humanoid pair (§4.4.3)",
        file: "experiments/fig4_5_humanoid_schedules.toml",
        text: include_str!("../../experiments/fig4_5_humanoid_schedules.toml"),
    },
    Entry {
        figure: "fig4.6",
        about: "the PPO paper's KL direction D(π_old‖π) for PC and the KL baselines on the three pairs (§4.8.1)",
        file: "experiments/fig4_6_halfcheetah_old_new.toml",
        text: include_str!("../../experiments/fig4_6_halfcheetah_old_new.toml"),
    },
    Entry {
        figure: "fig4.6",
        about: "the PPO paper's KL direction D(π_old‖π) for PC and the KL baselines on the three pairs (§4.8.1)",
        file: "experiments/fig4_6_walker2d_old_new.toml",
        text: include_str!("../../experiments/fig4_6_walker2d_old_new.toml"),
    },
    Entry {
        figure: "fig4.6",
        about: "the PPO paper's KL direction D(π_old‖π) for PC and the KL baselines on the three pairs (§4.8.1)",
        file: "experiments/fig4_6_humanoid_old_new.toml",
        text: include_str!("../../experiments/fig4_6_humanoid_old_new.toml"),
    },
    Entry {
        figure: "fig5.2",
        about: "ages of stored experiences in FIFO, reservoir and MTR buffers after 5 M insertions (§5.3)",
        file: "experiments/fig5_2_replay_ages.toml",
        text: include_str!("../../experiments/fig5_2_replay_ages.toml"),
    },
    Entry {
        figure: "fig5.4",
        about: "fixed gravity −9.81, HalfCheetah-v5: training reward of FIFO, reservoir, half-reservoir-half-FIFO, MTR, MTR-IRM (§5.4)",
        file: "experiments/fig5_4_halfcheetah_fixed.toml",
        text: include_str!("../../experiments/fig5_4_halfcheetah_fixed.toml"),
    },
    Entry {
        figure: "fig5.4",
        about: "fixed gravity −9.81, Ant-v5: training reward of the five agents (§5.4)",
        file: "experiments/fig5_4_ant_fixed.toml",
        text: include_str!("../../experiments/fig5_4_ant_fixed.toml"),
    },
    Entry {
        figure: "fig5.5",
        about: "gravity −7 → −17 linearly over 5 M steps, HalfCheetah-v5: training and mean evaluation reward (§5.4)",
        file: "experiments/fig5_5_halfcheetah_linear.toml",
        text: include_str!("../../experiments/fig5_5_halfcheetah_linear.toml"),
    },
    Entry {
        figure: "fig5.5",
        about: "gravity −7 → −17 linearly over 5 M steps, Ant-v5: training and mean evaluation reward (§5.4)",
        file: "experiments/fig5_5_ant_linear.toml",
        text: include_str!("../../experiments/fig5_5_ant_linear.toml"),
    },
    Entry {
        figure: "fig5.6",
        about: "linear gravity, HalfCheetah-v5: evaluation reward at each gravity per agent (same runs as fig5.5's HalfCheetah)",
        file: "experiments/fig5_5_halfcheetah_linear.toml",
        text: include_str!("../../experiments/fig5_5_halfcheetah_linear.toml"),
    },
    Entry {
        figure: "fig5.7",
        about: "gravity fluctuating as a sine −7 … −17 (3 cycles of 4 M steps), HalfCheetah-v5: training and mean evaluation reward (§5.4)",
        file: "experiments/fig5_7_halfcheetah_fluctuating.toml",
        text: include_str!("../../experiments/fig5_7_halfcheetah_fluctuating.toml"),
    },
    Entry {
        figure: "fig5.7",
        about: "fluctuating gravity, Ant-v5: training and mean evaluation reward (§5.4)",
        file: "experiments/fig5_7_ant_fluctuating.toml",
        text: include_str!("../../experiments/fig5_7_ant_fluctuating.toml"),
    },
    Entry {
        figure: "fig5.8",
        about: "fluctuating gravity, HalfCheetah-v5: evaluation reward at each gravity per agent, FIFO and MTR-IRM among them (same runs as fig5.7's HalfCheetah)",
        file: "experiments/fig5_7_halfcheetah_fluctuating.toml",
        text: include_str!("../../experiments/fig5_7_halfcheetah_fluctuating.toml"),
    },
    Entry {
        figure: "fig5.9",
        about: "fluctuating gravity, HalfCheetah-v5: FIFO / reservoir / MTR without and with weighted importance sampling (§5.8.1, eq. 5.15)",
        file: "experiments/fig5_9_halfcheetah_is.toml",
        text: include_str!("../../experiments/fig5_9_halfcheetah_is.toml"),
    },
    Entry {
        figure: "fig5.10",
        about: "linear gravity, HalfCheetah-v5: agents with ReF-ER vs plain FIFO (§5.8.2, eq. 5.16–5.18; panel a)",
        file: "experiments/fig5_10_halfcheetah_refer_linear.toml",
        text: include_str!("../../experiments/fig5_10_halfcheetah_refer_linear.toml"),
    },
    Entry {
        figure: "fig5.10",
        about: "fixed gravity, HalfCheetah-v5: agents with ReF-ER vs plain FIFO (§5.8.2; panel b)",
        file: "experiments/fig5_10_halfcheetah_refer_fixed.toml",
        text: include_str!("../../experiments/fig5_10_halfcheetah_refer_fixed.toml"),
    },
    Entry {
        figure: "fig5.11",
        about: "fixed gravity, HalfCheetah-v5: reservoir buffer with BRAC value-penalty coefficients 0, 0.01, 0.1, 1 (§5.8.3, eq. 5.19)",
        file: "experiments/fig5_11_halfcheetah_brac.toml",
        text: include_str!("../../experiments/fig5_11_halfcheetah_brac.toml"),
    },
    Entry {
        figure: "fig5.12",
        about: "multitask: gravity uniform in [−17, −7] redrawn every 1000 steps, HalfCheetah-v5, FIFO: training and per-gravity evaluation reward (§5.9)",
        file: "experiments/fig5_12_halfcheetah_multitask.toml",
        text: include_str!("../../experiments/fig5_12_halfcheetah_multitask.toml"),
    },
];

/// The config of `figure` (e.g. `fig3.2`; `fig3_2` and `3.2` are accepted too); the first
/// one for a figure of several runs.
pub fn config_for(figure: &str) -> Result<ExperimentConfig> {
    Ok(configs_for(figure)?.remove(0))
}

/// Every config of `figure`, in catalogue order: one per run the figure needs (a figure of
/// two environments has two entries, e.g. fig5.4's HalfCheetah and Ant).
pub fn configs_for(figure: &str) -> Result<Vec<ExperimentConfig>> {
    let norm = |s: &str| s.trim_start_matches("fig").replace('_', ".");
    let want = norm(figure);
    let entries: Vec<&Entry> = CATALOG.iter().filter(|e| norm(e.figure) == want).collect();
    if entries.is_empty() {
        let mut known: Vec<&str> = CATALOG.iter().map(|e| e.figure).collect();
        known.dedup();
        return Err(Error::config(
            "<command line>",
            "figure",
            format!("unknown figure '{figure}'; known: {}", known.join(", ")),
        ));
    }
    entries
        .iter()
        .map(|e| ExperimentConfig::parse(e.text, e.file))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_catalogued_config_parses() {
        for e in CATALOG {
            config_for(e.figure).unwrap_or_else(|err| panic!("{}: {err}", e.figure));
        }
        assert!(config_for("3_2").is_ok());
        assert_eq!(configs_for("fig5.4").unwrap().len(), 2);
        assert!(config_for("fig9.9").is_err());
    }
}
