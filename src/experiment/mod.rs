//! Experiments: configs, runs, metrics, checkpoints and figures.
