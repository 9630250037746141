//! The self-play tournaments of Fig 4.3 (§4.4.2), played between the snapshots a self-play
//! run directory holds ([`crate::experiment::self_play`]):
//! - **(a) history**: each unit's final policy (its last snapshot: the final one once the unit
//!   has finished, the latest so far while it runs) against each of its own snapshots;
//! - **(b) versus baselines**: each policy-consolidation unit against each baseline unit at
//!   equal points of history (snapshots after the same number of updates).
//!
//! A pairing is `matches` matches (the thesis: 30) on a ring of at most `max_steps` steps
//! (§4.4.2's test episodes: 5000), scored 1 for a win, ½ for a draw (or both out), 0 for a
//! loss; the pairing's score is the mean. Both players sample their actions, as in
//! training; the first player takes side 0 in even matches and side 1 in odd ones, so
//! neither has the start's side to itself. Match `i` of a pairing is seeded from the
//! pairing's names and `i`, so the tournament is the same at any thread count.
//!
//! Every snapshot is checked before any match is played
//! ([`self_play::checked_snapshots`]): a damaged one, a checkpoint in its place, one of
//! another unit (copied in) and one past its unit's last checkpoint are refused in one line
//! naming the file.
//!
//! `max_snapshots` plays at most that many snapshots per unit (evenly spaced over its
//! history, the first and the last always included) to bound a tournament's cost; it is
//! recorded in `tournament.json` beside the scores. The figure plots the scores with a
//! moving average over `smooth` points, as the thesis' Fig 4.3 does.

use std::path::Path;

use serde::Serialize;

use crate::agent::ppo::{Objective, PpoParams};
use crate::analysis::plot::scale_note;
use crate::analysis::plot::{self, Figure, Panel, Series};
use crate::error::{Error, Result};
use crate::experiment::ExperimentConfig;
use crate::experiment::kind::Experiment;
use crate::experiment::self_play::{self, SelfPlayConfig};

use crate::run::rundir::{self, run_dir};

/// How a tournament is played.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Options {
    /// Matches per pairing (30).
    pub matches: u64,
    /// Step limit of a match (5000).
    pub max_steps: u32,
    /// At most this many snapshots per unit (evenly spaced; `None`: all).
    pub max_snapshots: Option<usize>,
    /// Moving-average window of the figure, in points (1: none).
    pub smooth: usize,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            matches: 30,
            // §4.4.2's test episodes (`robosumo::TEST_STEPS`).
            max_steps: 5000,
            max_snapshots: None,
            smooth: 5,
        }
    }
}

/// One pairing's result at one point of history.
#[derive(Debug, Clone, Serialize)]
pub struct Point {
    /// The snapshot's update (the opponent's, in (a); both players', in (b)).
    pub update: u64,
    /// Its environment steps.
    pub step: u64,
    /// The first player's mean score.
    pub score: f64,
    /// Wins, draws (both out included) and losses of the first player.
    pub wins: u64,
    /// Draws.
    pub draws: u64,
    /// Losses.
    pub losses: u64,
}

/// A curve of pairings: `who` against `opponent` over history.
#[derive(Debug, Clone, Serialize)]
pub struct Curve {
    /// The first player (`agent/seed_s`).
    pub who: String,
    /// The opponent (`agent/seed_s`; in (a) the same unit's past).
    pub opponent: String,
    /// Scores by point of history.
    pub points: Vec<Point>,
}

impl Curve {
    /// The step of the latest snapshot played (none for an empty curve): for (a), how far
    /// the unit had trained.
    fn latest_step(&self) -> Option<u64> {
        self.points.iter().map(|p| p.step).max()
    }
}

/// A snapshot: the updates before it and its file.
type Snapshot = (u64, std::path::PathBuf);

/// Snapshots of every unit of `sp` (the self-play section of `cfg`) under `root` that has
/// any: `(agent index, seed, snapshots)`, each checked whole and against its unit
/// ([`self_play::checked_snapshots`]) before any is played.
fn units(
    cfg: &ExperimentConfig,
    sp: &SelfPlayConfig,
    root: &Path,
) -> Result<Vec<(usize, u64, Vec<Snapshot>)>> {
    let mut out = Vec::new();
    for (a, spec) in sp.agents.iter().enumerate() {
        for &seed in &cfg.seeds {
            let dir = run_dir(root, &spec.name, seed);
            if dir.join(self_play::files::SNAPSHOTS).is_dir() {
                let want = cfg.unit_identity(a, seed)?;
                let snaps = self_play::checked_snapshots(&dir, &want)?;
                if !snaps.is_empty() {
                    out.push((a, seed, snaps));
                }
            }
        }
    }
    Ok(out)
}

/// At most `k` of `n` indices, evenly spaced, the first and the last included.
fn spaced(n: usize, k: Option<usize>) -> Vec<usize> {
    match k {
        Some(k) if k < n => {
            let k = k.max(2);
            let mut v: Vec<usize> = (0..k)
                .map(|i| (i as f64 * (n - 1) as f64 / (k - 1) as f64).round() as usize)
                .collect();
            v.dedup();
            v
        }
        _ => (0..n).collect(),
    }
}

/// `x` smoothed by a trailing moving average over `w` points (fewer at the start).
pub fn moving_average(x: &[f64], w: usize) -> Vec<f64> {
    let w = w.max(1);
    (0..x.len())
        .map(|i| {
            let s = &x[i + 1 - (i + 1).min(w)..=i];
            s.iter().sum::<f64>() / s.len() as f64
        })
        .collect()
}

/// Play both tournaments on the run directory `root`, write `tournament.json` and the
/// figure `fig4_3.{png,svg}` there; returns the two sets of curves.
pub fn run(root: &Path, opts: &Options) -> Result<(Vec<Curve>, Vec<Curve>)> {
    let cfg = ExperimentConfig::load_run(root)?;
    let Some(sp) = cfg.section::<SelfPlayConfig>() else {
        return Err(Error::Invalid {
            path: root.to_owned(),
            message: "not a self-play run directory (its config has no [self_play] section)".into(),
        });
    };
    sp.check_available()?;
    if opts.matches == 0 {
        return Err(Error::config(
            "<command line>",
            "--matches",
            "must be at least 1",
        ));
    }
    let units = units(&cfg, sp, root)?;
    if units.is_empty() {
        return Err(Error::Invalid {
            path: root.to_owned(),
            message: "no unit has snapshots yet: run or resume the experiment first".into(),
        });
    }
    let name = |a: usize, seed: u64| format!("{}/seed_{seed}", sp.agents[a].name);
    let all: Vec<PpoParams> = sp
        .agents
        .iter()
        .map(|a| a.run_params(&sp.ppo))
        .collect::<Result<_>>()?;
    let params = |a: usize| &all[a];

    // (a) Each unit's final policy against its past.
    let mut history = Vec::new();
    for (a, seed, snaps) in &units {
        let last = snaps.last().expect("non-empty");
        let picks = spaced(snaps.len(), opts.max_snapshots);
        let mut points = Vec::new();
        for &j in &picks {
            let (u, path) = &snaps[j];
            let key = format!("history {} final vs {u}", name(*a, *seed));
            points.push(imp::pairing(
                (&last.1, params(*a)),
                (path, params(*a)),
                &key,
                opts,
            )?);
        }
        history.push(Curve {
            who: name(*a, *seed),
            opponent: name(*a, *seed),
            points,
        });
    }

    // (b) Policy consolidation against each baseline at equal points of history.
    let is_pc = |a: usize| params(a).objective == Objective::Cascade;
    let mut versus = Vec::new();
    for (a, seed, snaps) in units.iter().filter(|u| is_pc(u.0)) {
        for (b, bseed, bsnaps) in units.iter().filter(|u| !is_pc(u.0)) {
            let common: Vec<(&Snapshot, &Snapshot)> = snaps
                .iter()
                .filter_map(|s| bsnaps.iter().find(|t| t.0 == s.0).map(|t| (s, t)))
                .collect();
            let mut points = Vec::new();
            for j in spaced(common.len(), opts.max_snapshots) {
                let (s, t) = common[j];
                let key = format!(
                    "versus {} vs {} at {}",
                    name(*a, *seed),
                    name(*b, *bseed),
                    s.0
                );
                points.push(imp::pairing(
                    (&s.1, params(*a)),
                    (&t.1, params(*b)),
                    &key,
                    opts,
                )?);
            }
            versus.push(Curve {
                who: name(*a, *seed),
                opponent: name(*b, *bseed),
                points,
            });
        }
    }

    let finished: Vec<String> = history
        .iter()
        .filter(|c| c.latest_step() >= Some(sp.total_steps(cfg.scale)))
        .map(|c| c.who.clone())
        .collect();
    rundir::write_json_atomic(
        &root.join("tournament.json"),
        &serde_json::json!({
            "options": opts,
            "units_finished": finished,
            "scale": cfg.scale,
            "definitions": "score: mean over the pairing's matches of 1 (win), 0.5 (draw or both out), 0 (loss) for the first player; history: each unit's final snapshot (first player) against its own snapshots; versus: each policy-consolidation unit (first player) against each baseline unit, snapshots after the same number of updates",
            "history": history,
            "versus": versus,
        }),
    )?;
    figure(root, sp, cfg.scale, opts, &history, &versus)?;
    Ok((history, versus))
}

fn figure(
    root: &Path,
    sp: &SelfPlayConfig,
    scale: f64,
    opts: &Options,
    history: &[Curve],
    versus: &[Curve],
) -> Result<()> {
    let series = |label: String, c: &Curve| {
        let y: Vec<f64> = c.points.iter().map(|p| p.score).collect();
        Series {
            label,
            x: c.points.iter().map(|p| p.step as f64).collect(),
            y: moving_average(&y, opts.smooth),
            err: None,
        }
    };
    let how = format!(
        "{} matches a point, ≤ {} steps, moving average of {}",
        opts.matches, opts.max_steps, opts.smooth
    );
    // A unit still training is played at its latest snapshot: the figure says how far.
    let total = sp.total_steps(scale);
    let reached = history
        .iter()
        .filter_map(Curve::latest_step)
        .min()
        .filter(|&s| s < total)
        .map(|s| {
            format!(
                "IN PROGRESS: latest snapshots at {} of {} steps",
                plot::thousands(s),
                plot::thousands(total)
            )
        });
    let note = [
        sp.figure_note.clone(),
        scale_note(scale, &format!("{} steps per run", plot::thousands(total))),
        reached,
    ]
    .into_iter()
    .flatten()
    .reduce(|a, b| format!("{a} · {b}"));
    plot::write_line_figure(
        &root.join("fig4_3"),
        &Figure {
            title: "RoboSumo self-play tournaments (score: win 1, draw ½, loss 0)".into(),
            note,
            rows: 2,
            cols: 1,
            panels: vec![
                Panel {
                    title: format!("(a) final agent against its past selves · {how}"),
                    x_label: "opponent's environment steps".into(),
                    y_label: "score".into(),
                    series: history.iter().map(|c| series(c.who.clone(), c)).collect(),
                    log_x: false,
                    log_y: false,
                },
                Panel {
                    title: format!(
                        "(b) policy consolidation against the baselines at equal history \
                         (mean ± s.d. over PC runs) · {how}"
                    ),
                    x_label: "environment steps of both".into(),
                    y_label: "score".into(),
                    series: versus_by_baseline(versus, opts.smooth),
                    log_x: false,
                    log_y: false,
                },
            ],
        },
    )
}

/// Panel (b)'s series: one per baseline agent, the mean ± s.d. over the policy-consolidation
/// units (and the baseline's seeds) of the scores at each point of history, smoothed as the
/// other panel (Fig 4.3b's error bars: s.d. across the PC runs).
fn versus_by_baseline(versus: &[Curve], smooth: usize) -> Vec<Series> {
    let agent = |unit: &str| unit.split('/').next().unwrap_or(unit).to_string();
    let mut baselines: Vec<String> = versus.iter().map(|c| agent(&c.opponent)).collect();
    baselines.sort();
    baselines.dedup();
    baselines
        .into_iter()
        .map(|b| {
            let curves: Vec<&Curve> = versus.iter().filter(|c| agent(&c.opponent) == b).collect();
            let mut steps: Vec<u64> = curves
                .iter()
                .flat_map(|c| c.points.iter().map(|p| p.step))
                .collect();
            steps.sort_unstable();
            steps.dedup();
            let at = |s: u64| -> Vec<Option<f64>> {
                curves
                    .iter()
                    .map(|c| c.points.iter().find(|p| p.step == s).map(|p| p.score))
                    .collect()
            };
            let ms: Vec<crate::analysis::stats::MeanSd> = steps
                .iter()
                .map(|&s| crate::analysis::stats::mean_sd(&at(s)))
                .collect();
            let mean: Vec<f64> = ms.iter().map(|m| m.mean.unwrap_or(f64::NAN)).collect();
            Series {
                label: format!("PC vs {b}"),
                x: steps.iter().map(|&s| s as f64).collect(),
                y: moving_average(&mean, smooth),
                err: Some(ms.iter().map(|m| m.sd.unwrap_or(0.0)).collect()),
            }
        })
        .collect()
}

#[cfg(feature = "mujoco")]
mod imp {
    use std::path::Path;

    use rayon::prelude::*;

    use super::{Options, Point};
    use crate::agent::ppo::{Ppo, PpoParams};
    use crate::env::robosumo::{Outcome, RoboSumo};
    use crate::error::Result;
    use crate::experiment::self_play::load_snapshot;
    use crate::rng;

    /// One match: `players[0]` on side 0; the outcome.
    pub(super) fn play(players: [&mut Ppo; 2], seed: u64, max_steps: u32) -> Result<Outcome> {
        let mut env = RoboSumo::new(max_steps)?;
        let mut obs = env.reset(Some(seed));
        let mut scratch = Vec::new();
        let [p0, p1] = players;
        loop {
            p0.normalise_obs(&obs[0], false, &mut scratch);
            let a0 = p0.sample(&scratch).to_vec();
            p1.normalise_obs(&obs[1], false, &mut scratch);
            let a1 = p1.sample(&scratch).to_vec();
            let step = env.step([&a0, &a1]);
            if let Some(o) = step.outcome {
                return Ok(o);
            }
            obs = step.obs;
        }
    }

    /// Play `opts.matches` matches of snapshot `a` against snapshot `b`; `key` seeds them.
    pub(super) fn pairing(
        a: (&Path, &PpoParams),
        b: (&Path, &PpoParams),
        key: &str,
        opts: &Options,
    ) -> Result<Point> {
        // Each match reseeds both players' streams.
        let (pa, _) = load_snapshot(a.0, a.1, rng::stream(0, key))?;
        let (pb, meta_b) = load_snapshot(b.0, b.1, rng::stream(1, key))?;
        let scores = (0..opts.matches)
            .into_par_iter()
            .map(|i| {
                let seed = rng::derive_seed(i, key);
                let (mut x, mut y) = (pa.clone(), pb.clone());
                x.set_rng(rng::stream(seed, "first"));
                y.set_rng(rng::stream(seed, "second"));
                let side = (i % 2) as usize;
                let players = if side == 0 {
                    [&mut x, &mut y]
                } else {
                    [&mut y, &mut x]
                };
                play(players, seed, opts.max_steps).map(|o| o.score(side))
            })
            .collect::<Result<Vec<f64>>>()?;
        let count = |v: f64| scores.iter().filter(|&&s| s == v).count() as u64;
        Ok(Point {
            update: meta_b.update,
            step: meta_b.step,
            score: scores.iter().sum::<f64>() / scores.len() as f64,
            wins: count(1.0),
            draws: count(0.5),
            losses: count(0.0),
        })
    }
}

#[cfg(not(feature = "mujoco"))]
mod imp {
    use std::path::Path;

    use super::{Options, Point};
    use crate::agent::ppo::PpoParams;
    use crate::error::{Error, Result};

    pub(super) fn pairing(
        _a: (&Path, &PpoParams),
        _b: (&Path, &PpoParams),
        _key: &str,
        _opts: &Options,
    ) -> Result<Point> {
        Err(Error::Run(
            "tournaments need MuJoCo: build with `--features mujoco`".into(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaced_keeps_ends_and_count() {
        assert_eq!(spaced(5, None), vec![0, 1, 2, 3, 4]);
        assert_eq!(spaced(5, Some(9)), vec![0, 1, 2, 3, 4]);
        assert_eq!(spaced(11, Some(3)), vec![0, 5, 10]);
        assert_eq!(spaced(10, Some(4)), vec![0, 3, 6, 9]);
        assert_eq!(spaced(3, Some(1)), vec![0, 2]);
    }

    #[test]
    fn versus_panel_averages_over_pc_units_per_baseline() {
        let point = |step, score| Point {
            update: step,
            step,
            score,
            wins: 0,
            draws: 0,
            losses: 0,
        };
        let curve = |who: &str, opp: &str, scores: [f64; 2]| Curve {
            who: who.into(),
            opponent: opp.into(),
            points: vec![point(0, scores[0]), point(10, scores[1])],
        };
        let v = [
            curve("pc/seed_0", "clip/seed_0", [0.2, 1.0]),
            curve("pc/seed_1", "clip/seed_0", [0.4, 0.5]),
            curve("pc/seed_0", "kl/seed_0", [0.5, 0.5]),
        ];
        let s = versus_by_baseline(&v, 1);
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].label, "PC vs clip");
        assert_eq!(s[0].x, vec![0.0, 10.0]);
        assert!((s[0].y[0] - 0.3).abs() < 1e-12 && (s[0].y[1] - 0.75).abs() < 1e-12);
        let sd = s[0].err.as_ref().unwrap();
        assert!((sd[0] - 0.02f64.sqrt()).abs() < 1e-12, "{sd:?}");
        assert_eq!(s[1].label, "PC vs kl");
        assert_eq!(s[1].err.as_ref().unwrap(), &vec![0.0, 0.0]);
    }

    #[test]
    fn moving_average_is_trailing() {
        let m = moving_average(&[1.0, 0.0, 1.0, 1.0], 2);
        assert_eq!(m, vec![1.0, 0.5, 0.5, 1.0]);
        assert_eq!(moving_average(&[3.0, 5.0], 1), vec![3.0, 5.0]);
    }
}
