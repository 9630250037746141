//! Ages of the experiences held by FIFO, reservoir and MTR buffers (§5.3, Fig 5.2).
//!
//! Each buffer of `N = 1 M` ([`crate::memory::replay`]) receives 5 M transitions; the age of a
//! stored transition is the number of insertions made since it arrived, itself included
//! (`inserted − step`, from 1 for the newest to 5 M for the first), and the figure shows
//! their histograms. For MTR only the cascade is shown, not the overflow (caption of
//! Fig 5.2). What to expect: a FIFO holds ages `1..=N`, one of each; a reservoir a uniform
//! sample of all history, density `N/T` per unit age; the MTR cascade a density that falls
//! as `1/t` (eq. 5.9). After 5 M insertions the cascade is not yet full (eq. 5.10: ≈ 7 M),
//! so its oldest sub-buffers are still filling and its tail is cut short of eq. 5.9's.
//!
//! The thesis' caption does not state the axes (and the figure's image is not part of the
//! text we reproduce from), so the figure has two rows: plain histograms with linear axes
//! (top), and densities per unit age in log-spaced bins on log–log axes (bottom), where a
//! power law is a straight line, with each buffer's expected density beside it.
//!
//! The buffers are the real ones, storing only what the ages need: transitions with empty
//! observations and actions (a reward and a terminated word per slot, plus the insertion
//! step).
//!
//! `scale` shrinks the insertions and the capacity together (both × scale, so the
//! histograms keep their shape in units of `N`); `nb` and `beta_mtr` stay. Each seed gives
//! one set of three buffers; the figure plots the mean over seeds (± 1 s.d. with several).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::analysis::plot::{self, Figure, Panel, Series, thousands};
use crate::analysis::stats::{AcrossSeeds, across_seeds};
use crate::error::Result;
use crate::experiment::check::Check;
use crate::experiment::kind::{Experiment, Grid};
use crate::memory::replay::{
    self, Dims, Fifo, Mtr, ReplayBuffer, Reservoir, Transition, expected_age_at_end,
    expected_fill_insertions, retention_probability,
};
use crate::rng;
use crate::run::rundir;
use std::any::Any;

/// The `[replay_ages]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayAgesConfig {
    /// Transitions pushed into each buffer (Fig 5.2: 5 M).
    pub insertions: u64,
    /// `N`, every buffer's capacity (Fig 5.2: 1 M).
    pub capacity: usize,
    /// MTR sub-buffers `nb` (Table 5.1: 20).
    pub nb: usize,
    /// MTR `beta_mtr` (Table 5.1: 0.85).
    pub beta_mtr: f64,
    /// Equal-width age bins of the linear histograms.
    pub bins: usize,
    /// Log-spaced age bins of the log–log densities (fewer where bins would be narrower than
    /// one insertion).
    pub log_bins: usize,
}

impl Default for ReplayAgesConfig {
    fn default() -> Self {
        Self {
            insertions: 5_000_000,
            capacity: replay::DEFAULT_CAPACITY,
            nb: replay::DEFAULT_NB,
            beta_mtr: replay::DEFAULT_BETA_MTR,
            bins: 50,
            log_bins: 60,
        }
    }
}

impl ReplayAgesConfig {
    /// Check every value, at the run's `scale`.
    fn validate_section(&self, c: &Check<'_>, scale: f64) -> Result<()> {
        c.at_least("replay_ages.nb", self.nb as u64, 1)?;
        c.in_range("replay_ages.beta_mtr", self.beta_mtr, 0.0, 1.0)?;
        c.at_least("replay_ages.bins", self.bins as u64, 1)?;
        c.at_least("replay_ages.log_bins", self.log_bins as u64, 1)?;
        c.ensure(
            self.capacity <= u32::MAX as usize,
            "replay_ages.capacity",
            &format!("must be at most {}, got {}", u32::MAX, self.capacity),
        )?;
        let (insertions, capacity) = self.scaled(scale);
        c.ensure(
            capacity >= self.nb,
            "replay_ages.capacity",
            &format!(
                "must be at least nb = {} at scale {scale} (it becomes {capacity})",
                self.nb
            ),
        )?;
        c.at_least("replay_ages.insertions", insertions, 1)
    }

    /// Insertions and capacity at `scale` (both rounded, the capacity to at least 1).
    pub fn scaled(&self, scale: f64) -> (u64, usize) {
        let insertions = (self.insertions as f64 * scale).round() as u64;
        let capacity = ((self.capacity as f64 * scale).round() as usize).max(1);
        (insertions, capacity)
    }
}

/// One buffer's age histograms, over seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AgeHistograms {
    /// Which buffer (`fifo`, `reservoir`, `mtr_cascade`).
    pub buffer: String,
    /// Transitions counted, per seed.
    pub stored: Vec<usize>,
    /// Mean age, per seed.
    pub mean_age: Vec<f64>,
    /// Oldest age, per seed.
    pub max_age: Vec<u64>,
    /// Edges of the equal-width bins (`bins + 1` values, ages in `(edge_i, edge_(i+1)]`).
    pub linear_edges: Vec<f64>,
    /// Transitions per equal-width bin.
    pub linear_counts: AcrossSeeds,
    /// The expected transitions per equal-width bin (same laws as `expected_density`).
    pub expected_counts: Vec<f64>,
    /// Integer edges of the log-spaced bins (ages in `[edge_i, edge_(i+1))`).
    pub log_edges: Vec<u64>,
    /// Transitions per unit age in each log-spaced bin (count / bin width).
    pub log_density: AcrossSeeds,
    /// The expected density per log-spaced bin: 1 up to `N` (FIFO), `N / T` (reservoir),
    /// eq. 5.9 (MTR cascade, once full).
    pub expected_density: Vec<f64>,
}

/// The numbers behind Fig 5.2.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayAges {
    /// Insertions per buffer, at this scale.
    pub insertions: u64,
    /// `N`, at this scale.
    pub capacity: usize,
    /// Eq. 5.10: the expected insertions before the MTR cascade is full.
    pub expected_fill_insertions: f64,
    /// Per seed, the MTR occupancy: sub-buffers `0..nb`, then the overflow.
    pub mtr_occupancy: Vec<Vec<usize>>,
    /// Per seed, the fitted log–log slope of the cascade's age density over bins with ages
    /// between `3A` (`A = N/nb · beta/(1 − beta)`, where eq. 5.9's `1/t` regime begins) and
    /// the end of the last full sub-buffer (`t̂_k`, eq. 5.7); `None` with fewer than 3 bins.
    pub mtr_log_log_slope: Vec<Option<f64>>,
    /// FIFO, reservoir and MTR cascade.
    pub buffers: Vec<AgeHistograms>,
}

/// Ages of one buffer's contents for one seed, after `insertions`.
fn ages_of(b: &impl ReplayBuffer, slots: impl Iterator<Item = u32>) -> Vec<u64> {
    let now = b.inserted();
    slots.map(|s| now - b.storage().step(s)).collect()
}

fn push_bare(b: &mut impl ReplayBuffer, rng: &mut rng::Rng) {
    b.push(
        &Transition {
            obs: &[],
            action: &[],
            reward: 0.0,
            next_obs: &[],
            terminated: false,
            mean: &[],
            log_std: &[],
        },
        rng,
    );
}

/// Integer log-spaced edges from 1 to `t + 1` (at most `bins` bins, none empty of integers).
fn log_edges(t: u64, bins: usize) -> Vec<u64> {
    let top = (t + 1) as f64;
    let mut e: Vec<u64> = (0..=bins)
        .map(|i| top.powf(i as f64 / bins as f64).round() as u64)
        .collect();
    e[0] = 1;
    e[bins] = t + 1;
    e.dedup();
    e
}

/// The geometric middle of log bin `[a, b)`.
fn log_mid(a: u64, b: u64) -> f64 {
    ((a as f64) * (b as f64 - 1.0).max(a as f64)).sqrt()
}

struct SeedAges {
    fifo: Vec<u64>,
    reservoir: Vec<u64>,
    cascade: Vec<u64>,
    occupancy: Vec<usize>,
    full_subs: usize,
}

fn one_seed(cfg: &ReplayAgesConfig, insertions: u64, capacity: usize, seed: u64) -> SeedAges {
    let dims = Dims::without_behaviour(0, 0);
    let build = "settings checked by validate()";
    let mut fifo = Fifo::new(dims, capacity).expect(build);
    let mut reservoir = Reservoir::new(dims, capacity).expect(build);
    let mut mtr = Mtr::new(dims, capacity, cfg.nb, cfg.beta_mtr).expect(build);
    let mut r = rng::stream(seed, "replay_ages/fifo");
    (0..insertions).for_each(|_| push_bare(&mut fifo, &mut r));
    let mut r = rng::stream(seed, "replay_ages/reservoir");
    (0..insertions).for_each(|_| push_bare(&mut reservoir, &mut r));
    let mut r = rng::stream(seed, "replay_ages/mtr");
    (0..insertions).for_each(|_| push_bare(&mut mtr, &mut r));
    let mut fifo_slots = vec![];
    fifo.for_each_slot(&mut |s| fifo_slots.push(s));
    let mut res_slots = vec![];
    reservoir.for_each_slot(&mut |s| res_slots.push(s));
    let cascade = (0..mtr.nb()).flat_map(|i| mtr.sub_buffer(i).iter());
    SeedAges {
        fifo: ages_of(&fifo, fifo_slots.into_iter()),
        reservoir: ages_of(&reservoir, res_slots.into_iter()),
        cascade: ages_of(&mtr, cascade),
        occupancy: mtr.occupancy(),
        full_subs: (0..mtr.nb())
            .take_while(|&i| {
                let s = mtr.sub_buffer(i);
                s.len() == s.capacity()
            })
            .count(),
    }
}

/// The expected density of ages at `t`, and the expected number of ages in `(lo, hi]`.
trait Law {
    fn density(&self, t: f64) -> f64;
    fn count(&self, lo: f64, hi: f64) -> f64;
}

/// FIFO: one of each age up to `N`.
struct FifoLaw(f64);

impl Law for FifoLaw {
    fn density(&self, t: f64) -> f64 {
        if t <= self.0 { 1.0 } else { 0.0 }
    }
    fn count(&self, lo: f64, hi: f64) -> f64 {
        (hi.min(self.0) - lo).max(0.0)
    }
}

/// Reservoir: `N/T` of each age.
struct UniformLaw(f64);

impl Law for UniformLaw {
    fn density(&self, _t: f64) -> f64 {
        self.0
    }
    fn count(&self, lo: f64, hi: f64) -> f64 {
        self.0 * (hi - lo)
    }
}

/// MTR cascade: eq. 5.9, `1 / (t/A + 1)` with `A = N/nb · beta/(1 − beta)`.
struct RetentionLaw {
    capacity: usize,
    nb: usize,
    beta: f64,
}

impl Law for RetentionLaw {
    fn density(&self, t: f64) -> f64 {
        retention_probability(t, self.capacity, self.nb, self.beta)
    }
    fn count(&self, lo: f64, hi: f64) -> f64 {
        if self.beta >= 1.0 {
            return hi - lo;
        }
        let a = (self.capacity / self.nb) as f64 * self.beta / (1.0 - self.beta);
        if a == 0.0 {
            return 0.0;
        }
        // ∫ dt / (t/A + 1) = A · ln(t/A + 1).
        a * ((hi / a + 1.0) / (lo / a + 1.0)).ln()
    }
}

/// Histograms of `per_seed` ages, beside what `law` expects.
fn histograms(
    name: &str,
    per_seed: &[&[u64]],
    insertions: u64,
    bins: usize,
    edges: &[u64],
    law: &dyn Law,
) -> AgeHistograms {
    let t = insertions.max(1);
    let linear_edges: Vec<f64> = (0..=bins)
        .map(|i| t as f64 * i as f64 / bins as f64)
        .collect();
    let linear: Vec<Vec<Option<f64>>> = per_seed
        .iter()
        .map(|ages| {
            let mut c = vec![0.0; bins];
            for &a in *ages {
                // Ages 1..=T; bin i holds (i·T/bins, (i+1)·T/bins].
                let i = ((a - 1) as u128 * bins as u128 / t as u128) as usize;
                c[i.min(bins - 1)] += 1.0;
            }
            c.into_iter().map(Some).collect()
        })
        .collect();
    let log: Vec<Vec<Option<f64>>> = per_seed
        .iter()
        .map(|ages| {
            let mut c = vec![0.0; edges.len() - 1];
            for &a in *ages {
                let i = edges.partition_point(|&e| e <= a) - 1;
                c[i] += 1.0;
            }
            c.iter()
                .zip(edges.windows(2))
                .map(|(n, w)| Some(n / (w[1] - w[0]) as f64))
                .collect()
        })
        .collect();
    AgeHistograms {
        buffer: name.into(),
        stored: per_seed.iter().map(|a| a.len()).collect(),
        mean_age: per_seed
            .iter()
            .map(|a| a.iter().sum::<u64>() as f64 / a.len().max(1) as f64)
            .collect(),
        max_age: per_seed
            .iter()
            .map(|a| a.iter().copied().max().unwrap_or(0))
            .collect(),
        expected_counts: linear_edges
            .windows(2)
            .map(|w| law.count(w[0], w[1]))
            .collect(),
        linear_edges,
        linear_counts: across_seeds(linear),
        log_edges: edges.to_vec(),
        log_density: across_seeds(log),
        expected_density: edges
            .windows(2)
            .map(|w| law.density(log_mid(w[0], w[1])))
            .collect(),
    }
}

/// Least-squares slope of log density against log age over log bins with ages in `[lo, hi]`.
fn log_log_slope(edges: &[u64], density: &[Option<f64>], lo: f64, hi: f64) -> Option<f64> {
    let pts: Vec<(f64, f64)> = edges
        .windows(2)
        .zip(density)
        .filter_map(|(w, d)| {
            let t = log_mid(w[0], w[1]);
            let d = (*d)?;
            (w[0] as f64 >= lo && w[1] as f64 <= hi && d > 0.0).then(|| (t.ln(), d.ln()))
        })
        .collect();
    if pts.len() < 3 {
        return None;
    }
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    Some(sxy / sxx)
}

/// Fill the buffers for every seed and compute the histograms.
pub fn compute(cfg: &ReplayAgesConfig, scale: f64, seeds: &[u64]) -> ReplayAges {
    let (insertions, capacity) = cfg.scaled(scale);
    let runs: Vec<SeedAges> = seeds
        .iter()
        .map(|&s| one_seed(cfg, insertions, capacity, s))
        .collect();
    let edges = log_edges(insertions.max(1), cfg.log_bins);
    let n = capacity as f64;
    let retention = RetentionLaw {
        capacity,
        nb: cfg.nb,
        beta: cfg.beta_mtr,
    };
    let pick = |f: fn(&SeedAges) -> &[u64]| runs.iter().map(f).collect::<Vec<_>>();
    let (t, b) = (insertions, cfg.bins);
    let buffers = vec![
        histograms("fifo", &pick(|r| &r.fifo), t, b, &edges, &FifoLaw(n)),
        histograms(
            "reservoir",
            &pick(|r| &r.reservoir),
            t,
            b,
            &edges,
            &UniformLaw(n / t.max(1) as f64),
        ),
        histograms(
            "mtr_cascade",
            &pick(|r| &r.cascade),
            t,
            b,
            &edges,
            &retention,
        ),
    ];
    let a = (capacity / cfg.nb) as f64 * cfg.beta_mtr / (1.0 - cfg.beta_mtr).max(1e-12);
    let mtr_log_log_slope = runs
        .iter()
        .zip(&buffers[2].log_density.per_seed)
        .map(|(r, d)| {
            let hi = expected_age_at_end(r.full_subs, capacity, cfg.nb, cfg.beta_mtr);
            log_log_slope(&edges, d, 3.0 * a, hi)
        })
        .collect();
    ReplayAges {
        insertions,
        capacity,
        expected_fill_insertions: expected_fill_insertions(capacity, cfg.nb, cfg.beta_mtr),
        mtr_occupancy: runs.iter().map(|r| r.occupancy.clone()).collect(),
        mtr_log_log_slope,
        buffers,
    }
}

/// Compute, write `summary.json` and draw `fig5_2.{png,svg}` in `root`.
pub fn run(cfg: &ReplayAgesConfig, scale: f64, seeds: &[u64], root: &Path) -> Result<()> {
    let r = compute(cfg, scale, seeds);
    rundir::write_json_atomic(
        &root.join("summary.json"),
        &serde_json::json!({
            "figure": "fig5.2",
            "config": cfg,
            "scale": scale,
            "seeds": seeds,
            "replay_ages": &r,
        }),
    )?;
    let several = seeds.len() > 1;
    let series = |label: &str, x: &[f64], s: &AcrossSeeds| Series {
        label: label.into(),
        x: x.to_vec(),
        y: s.mean.iter().map(|v| v.unwrap_or(f64::NAN)).collect(),
        err: several.then(|| s.sd.iter().map(|v| v.unwrap_or(f64::NAN)).collect()),
    };
    let titles = ["(a) FIFO", "(b) Reservoir", "(c) MTR (cascade only)"];
    let expected_labels = [
        "expected: one of each age up to N".to_string(),
        format!(
            "expected: N/T = {:.3} of each age",
            r.capacity as f64 / r.insertions as f64
        ),
        "eq. 5.9 (full cascade)".to_string(),
    ];
    let mut panels = vec![];
    for ((h, title), expected) in r.buffers.iter().zip(titles).zip(&expected_labels) {
        let x: Vec<f64> = h
            .linear_edges
            .windows(2)
            .map(|w| (w[0] + w[1]) / 2.0)
            .collect();
        panels.push(Panel {
            title: title.into(),
            x_label: "age (insertions since stored)".into(),
            y_label: "experiences per bin".into(),
            series: vec![
                series("histogram", &x, &h.linear_counts),
                Series {
                    label: expected.clone(),
                    x: x.clone(),
                    y: h.expected_counts.clone(),
                    err: None,
                },
            ],
            log_x: false,
            log_y: false,
        });
    }
    for ((h, title), expected) in r.buffers.iter().zip(titles).zip(expected_labels) {
        let x: Vec<f64> = h
            .log_edges
            .windows(2)
            .map(|w| log_mid(w[0], w[1]))
            .collect();
        panels.push(Panel {
            title: format!("{title}, log–log"),
            x_label: "age (insertions since stored)".into(),
            y_label: "experiences per unit age".into(),
            series: vec![
                series("density", &x, &h.log_density),
                Series {
                    label: expected,
                    x: x.clone(),
                    y: h.expected_density.clone(),
                    err: None,
                },
            ],
            log_x: true,
            log_y: true,
        });
    }
    let mut note = format!(
        "N = {}, nb = {}, beta_mtr = {}; MTR cascade expected full after {} insertions \
         (eq. 5.10); {} seed{}",
        thousands(r.capacity as u64),
        cfg.nb,
        cfg.beta_mtr,
        thousands(r.expected_fill_insertions.round() as u64),
        seeds.len(),
        if several { "s, mean ± 1 s.d." } else { "" }
    );
    if scale < 1.0 {
        note = format!("reduced scale {scale}: insertions and N × {scale}; {note}");
    }
    let fig = Figure {
        title: format!(
            "Fig 5.2: ages of stored experiences after {} insertions",
            thousands(r.insertions)
        ),
        note: Some(note),
        rows: 2,
        cols: 3,
        panels,
    };
    plot::write_line_figure(&root.join("fig5_2"), &fig)
}

impl Experiment for ReplayAgesConfig {
    fn validate(&self, c: &Check<'_>, scale: f64) -> Result<()> {
        self.validate_section(c, scale)
    }

    fn scaled_lengths(&self) -> Vec<(String, u64)> {
        vec![
            ("replay_ages.capacity".into(), self.capacity as u64),
            ("replay_ages.insertions".into(), self.insertions),
        ]
    }

    fn grid(&self, _scale: f64) -> Option<Grid> {
        None
    }

    fn figures(&self, scale: f64, seeds: &[u64], root: &Path) -> Result<()> {
        run(self, scale, seeds, root)
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ages_have_the_shapes_of_fig_5_2() {
        // 1/100 of the thesis: N = 10,000, 50,000 insertions.
        let cfg = ReplayAgesConfig::default();
        let r = compute(&cfg, 0.01, &[0]);
        assert_eq!((r.insertions, r.capacity), (50_000, 10_000));
        let [fifo, res, mtr] = &r.buffers[..] else {
            panic!("three buffers")
        };
        // FIFO: exactly ages 1..=N.
        assert_eq!(fifo.stored, vec![10_000]);
        assert_eq!(fifo.max_age, vec![10_000]);
        assert!((fifo.mean_age[0] - 5_000.5).abs() < 1e-9);
        // Reservoir: uniform over all history, mean age ≈ T/2.
        assert_eq!(res.stored, vec![10_000]);
        assert!((res.mean_age[0] / 25_000.0 - 1.0).abs() < 0.03);
        // MTR cascade: young on average, a long tail, and the overflow excluded.
        let occ = &r.mtr_occupancy[0];
        assert_eq!(mtr.stored[0], occ[..cfg.nb].iter().sum::<usize>());
        assert_eq!(mtr.stored[0] + occ[cfg.nb], 10_000);
        assert!(mtr.mean_age[0] < res.mean_age[0] && mtr.max_age[0] > 20_000);
        // Densities integrate back to the counts.
        for h in &r.buffers {
            let total: f64 = h
                .log_edges
                .windows(2)
                .zip(&h.log_density.mean)
                .map(|(w, d)| d.unwrap() * (w[1] - w[0]) as f64)
                .sum();
            assert!((total - h.stored[0] as f64).abs() < 1e-6, "{}", h.buffer);
            let linear: f64 = h.linear_counts.mean.iter().map(|c| c.unwrap()).sum();
            assert_eq!(linear, h.stored[0] as f64);
        }
        // The expected counts add up to what FIFO and reservoir hold, and come near what the
        // young cascade holds (eq. 5.9 describes a full one).
        let expected: Vec<f64> = r
            .buffers
            .iter()
            .map(|h| h.expected_counts.iter().sum())
            .collect();
        assert!((expected[0] - 10_000.0).abs() < 1e-6 && (expected[1] - 10_000.0).abs() < 1e-6);
        assert!((expected[2] / mtr.stored[0] as f64 - 1.0).abs() < 0.2);
        assert_eq!(thousands(5_000_000), "5,000,000");
        assert_eq!(thousands(999), "999");
        // The 1/t law of eq. 5.9, where it applies.
        let s = r.mtr_log_log_slope[0].expect("enough bins");
        assert!((-1.2..-0.6).contains(&s), "slope {s}");
    }

    #[test]
    fn scale_shrinks_insertions_and_capacity_together() {
        let cfg = ReplayAgesConfig::default();
        assert_eq!(cfg.scaled(1.0), (5_000_000, 1_000_000));
        assert_eq!(cfg.scaled(0.001), (5_000, 1_000));
        let check = Check { file: "t.toml" };
        assert!(cfg.validate(&check, 0.001).is_ok());
        assert!(cfg.validate(&check, 1e-6).is_err()); // N = 1 < nb = 20
    }
}
