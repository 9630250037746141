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
        figure: "fig3.12",
        about: "effective learning rates: Benna-Fusi chain vs online gradient descent (§3.8)",
        file: "experiments/fig3_12_effective_lr.toml",
        text: include_str!("../../experiments/fig3_12_effective_lr.toml"),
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
