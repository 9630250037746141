//! Fig 3.2 and Fig 3.3 from a grid-world run directory, and the `summary.json` behind them.
//!
//! A run not finished (some unit stopped, or not started) gets [`GridworldSummary::partial`]
//! and its figures say so ([`crate::analysis::partial`]): each epoch is plotted over the seeds that
//! completed it, and a unit without `epochs.csv` is not started (no series).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::analysis::partial::{self, Completeness, Counts};
use crate::analysis::plot::{self, Figure, HeatMap, Panel, Series, scale_note};
use crate::analysis::stats::{self, AcrossSeeds};
use crate::error::{Error, Result};
use crate::experiment::gridworld::{self, GridworldConfig, ValueSnapshot, files};
use crate::run::rundir::{self, run_dir};

/// One agent's per-epoch results across seeds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgentSummary {
    /// Agent name.
    pub name: String,
    /// Time to first reward (steps), per epoch.
    pub time_to_first_reward: AcrossSeeds,
    /// Time until the moving-average episode length drops below the threshold (steps).
    pub time_to_good_policy: AcrossSeeds,
    /// Mean episode length per epoch.
    pub mean_length: AcrossSeeds,
}

/// Everything Fig 3.2 plots.
#[derive(Debug, Clone, Serialize)]
pub struct GridworldSummary {
    /// Figures drawn from these numbers.
    pub figures: [&'static str; 2],
    /// The experiment's scale.
    pub scale: f64,
    /// Episodes per epoch at that scale.
    pub episodes_per_epoch: u64,
    /// Epochs.
    pub epochs: u64,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Per agent.
    pub agents: Vec<AgentSummary>,
    /// How far each unit got, when the run is not finished (absent when it is).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub partial: Option<Completeness>,
}

/// Summarise every run under `root`, write `summary.json`, `fig3_2.{png,svg}` and, when
/// snapshots exist, `fig3_3.{png,svg}`.
pub fn report(
    cfg: &GridworldConfig,
    scale: f64,
    seeds: &[u64],
    root: &Path,
) -> Result<GridworldSummary> {
    let mut agents = Vec::new();
    let mut units = Vec::new();
    for a in &cfg.agents {
        let mut first = Vec::new();
        let mut good = Vec::new();
        let mut length = Vec::new();
        for &seed in seeds {
            let dir = run_dir(root, &a.name, seed);
            // A unit without its epochs log has not started: no epochs.
            let logged = if dir.join(files::EPOCHS).exists() {
                let e = gridworld::read_epochs(&dir)?;
                let n = e.mean_length.len() as u64;
                first.push(e.time_to_first_reward);
                good.push(e.time_to_good_policy);
                length.push(e.mean_length);
                Some(n)
            } else {
                first.push(Vec::new());
                good.push(Vec::new());
                length.push(Vec::new());
                None
            };
            units.push(partial::unit(
                &dir,
                &a.name,
                seed,
                Counts::Epochs,
                logged,
                Some(&dir.join(files::EPISODES)),
                cfg.schedule.epochs,
            )?);
        }
        agents.push(AgentSummary {
            name: a.name.clone(),
            time_to_first_reward: stats::across_seeds(first),
            time_to_good_policy: stats::across_seeds(good),
            mean_length: stats::across_seeds(length),
        });
    }
    let summary = GridworldSummary {
        figures: ["fig3.2", "fig3.3"],
        scale,
        episodes_per_epoch: cfg.episodes_per_epoch(scale),
        epochs: cfg.schedule.epochs,
        seeds: seeds.to_vec(),
        agents,
        partial: Completeness::of(Counts::Epochs, units),
    };
    rundir::write_json_atomic(&root.join("summary.json"), &summary)?;
    plot_fig3_2(cfg, &summary, root)?;
    plot_fig3_3(cfg, scale, seeds[0], root, summary.partial.as_ref())?;
    Ok(summary)
}

fn series(label: &str, a: &AcrossSeeds) -> Series {
    let nan = |v: &Option<f64>| v.unwrap_or(f64::NAN);
    Series {
        label: label.to_string(),
        x: (0..a.mean.len()).map(|e| e as f64).collect(),
        y: a.mean.iter().map(nan).collect(),
        err: Some(a.sd.iter().map(nan).collect()),
    }
}

fn plot_fig3_2(cfg: &GridworldConfig, s: &GridworldSummary, root: &Path) -> Result<()> {
    let panel = |title: &str, y_label: &str, pick: fn(&AgentSummary) -> &AcrossSeeds| Panel {
        title: title.into(),
        x_label: "epoch number".into(),
        y_label: y_label.into(),
        series: s
            .agents
            .iter()
            .map(|a| partial::drawable(series(&a.name, pick(a))))
            .collect(),
        log_x: false,
        log_y: false,
    };
    let fig = Figure {
        title: partial::title(
            s.partial.as_ref(),
            format!(
                "Fig 3.2: grid world, goal switched every {} episodes (mean ± 1 s.d., {})",
                s.episodes_per_epoch,
                plot::seeds(s.seeds.len())
            ),
        ),
        note: partial::note(
            s.partial.as_ref(),
            scale_note(
                s.scale,
                &format!(
                    "{} episodes/epoch instead of {}",
                    s.episodes_per_epoch, cfg.schedule.episodes_per_epoch
                ),
            ),
        ),
        rows: 2,
        cols: 1,
        panels: vec![
            panel("Time to first reward", "time steps", |a| {
                &a.time_to_first_reward
            }),
            panel(
                &format!(
                    "Time until the {}-episode mean length < {}",
                    cfg.metrics.window, cfg.metrics.good_policy_length
                ),
                "time steps",
                |a| &a.time_to_good_policy,
            ),
        ],
    };
    plot::write_line_figure(&root.join("fig3_2"), &fig)
}

fn plot_fig3_3(
    cfg: &GridworldConfig,
    scale: f64,
    seed: u64,
    root: &Path,
    partial: Option<&Completeness>,
) -> Result<()> {
    let mut maps = Vec::new();
    let mut rows = 0;
    let mut cols = 0;
    let mut when = String::new();
    for a in &cfg.agents {
        let path = run_dir(root, &a.name, seed).join(files::SNAPSHOT);
        if !path.exists() {
            continue;
        }
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let snap: ValueSnapshot = serde_json::from_str(&text).map_err(|e| Error::Invalid {
            path: path.clone(),
            message: e.to_string(),
        })?;
        when = format!(
            "epoch {}, after episode {} (goal {:?})",
            snap.epoch, snap.episode, snap.goal
        );
        rows += 1;
        cols = cols.max(snap.values.len());
        for (k, v) in snap.values.iter().enumerate() {
            maps.push(HeatMap {
                title: format!("{}: V{}", a.name, k + 1),
                values: v.chunks(snap.size).map(<[f64]>::to_vec).collect(),
            });
        }
    }
    if maps.is_empty() {
        return Ok(());
    }
    plot::write_heatmaps(
        &root.join("fig3_3"),
        &partial::title(
            partial,
            format!("Fig 3.3: visible (V1) and hidden (V2, V3) values, seed {seed}, {when}"),
        ),
        partial::note(partial, scale_note(scale, "shorter epochs")).as_deref(),
        rows,
        cols,
        &maps,
    )
}
