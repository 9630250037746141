//! The thesis figures that `cascade reproduce` knows, each backed by a config in
//! `experiments/` (embedded in the binary, so `reproduce` works from anywhere).

use super::config::ExperimentConfig;
use crate::error::{Error, Result};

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

/// Every figure `cascade reproduce` can make.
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
        figure: "fig5.2",
        about: "ages of stored experiences in FIFO, reservoir and MTR buffers after 5 M insertions (§5.3)",
        file: "experiments/fig5_2_replay_ages.toml",
        text: include_str!("../../experiments/fig5_2_replay_ages.toml"),
    },
];

/// The config of `figure` (e.g. `fig3.2`; `fig3_2` and `3.2` are accepted too).
pub fn config_for(figure: &str) -> Result<ExperimentConfig> {
    let norm = |s: &str| s.trim_start_matches("fig").replace('_', ".");
    let want = norm(figure);
    let entry = CATALOG
        .iter()
        .find(|e| norm(e.figure) == want)
        .ok_or_else(|| {
            let known: Vec<&str> = CATALOG.iter().map(|e| e.figure).collect();
            Error::config(
                "<command line>",
                "figure",
                format!("unknown figure '{figure}'; known: {}", known.join(", ")),
            )
        })?;
    ExperimentConfig::parse(entry.text, entry.file)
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
        assert!(config_for("fig9.9").is_err());
    }
}
