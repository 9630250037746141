//! Continual-learning metrics over evaluation curves, and bootstrap confidence intervals
//! over seeds (issue 16): pure functions, the numbers `cascade report` tabulates.
//!
//! A *curve* is a task's (or setting's) evaluation `p(t)` at increasing steps `t`, as a run's
//! metrics files hold it. Between evaluations the curve is read as piecewise linear (for
//! areas) or as the last evaluation so far (for values at a time). Definitions:
//! - *final performance*: `p(end)`, the last evaluation;
//! - *forgetting* of a task trained until `t_k`: `F = p(t_k) − p(end)` (Continual World,
//!   Wołczyk et al. 2021; positive = forgotten);
//! - *area under the curve* over `[a, b]`: `(1 / (b − a)) ∫ p`, the trapezoid rule on the
//!   evaluations inside plus the interpolated end points;
//! - *forward transfer* against a reference run's area: `FT = (AUC − AUC_ref) /
//!   (1 − AUC_ref)` (Continual World's definition, which assumes performance in [0, 1]:
//!   returns are first mapped there with [`normalise`] and bounds the report states);
//! - *time to (re)learn* after a switch at `t_s`: the steps from `t_s` to the first
//!   evaluation after it at which the moving average of the last `window` evaluations since
//!   `t_s` reaches a threshold (§3.3's time to the first reward, generalised).
//!
//! Over seeds: the mean with a percentile bootstrap interval (seeds resampled with
//! replacement, the mean of each resample, the interval between the `(1 − level)/2` and
//! `(1 + level)/2` quantiles of those means with numpy's linear interpolation — what
//! `scipy.stats.bootstrap(method="percentile")` computes); for two agents the difference of
//! means with the interval of independently resampled differences. With one seed every
//! resample is that seed, so the interval has zero width: [`Interval::seeds`] says how many
//! there were. A NaN or an empty series is an error naming what was missing.

use rand::Rng as _;

use crate::error::{Error, Result};
use crate::rng::Rng;

/// One evaluation curve: `values[i]` measured at `steps[i]` (increasing).
#[derive(Debug, Clone, Copy)]
pub struct Curve<'a> {
    /// Steps of the evaluations, increasing.
    pub steps: &'a [f64],
    /// The evaluations.
    pub values: &'a [f64],
}

impl<'a> Curve<'a> {
    /// A curve, checked: equal lengths, at least one point, increasing steps, no NaN.
    pub fn new(steps: &'a [f64], values: &'a [f64]) -> Result<Self> {
        let bad = |m: String| Err(Error::Run(format!("evaluation curve: {m}")));
        if steps.len() != values.len() {
            return bad(format!("{} steps but {} values", steps.len(), values.len()));
        }
        if steps.is_empty() {
            return bad("no evaluations".into());
        }
        if let Some(i) = values.iter().position(|v| v.is_nan()) {
            return bad(format!("the evaluation at step {} is NaN", steps[i]));
        }
        if let Some(w) = steps.windows(2).position(|w| w[1] <= w[0]) {
            return bad(format!("steps not increasing at {}", steps[w + 1]));
        }
        Ok(Self { steps, values })
    }

    /// The last evaluation at or before `t` (`None` before the first).
    pub fn at(&self, t: f64) -> Option<f64> {
        let k = self.steps.partition_point(|&s| s <= t);
        (k > 0).then(|| self.values[k - 1])
    }

    /// The last evaluation.
    pub fn last(&self) -> f64 {
        *self.values.last().expect("a curve has a point")
    }

    /// The piecewise-linear value at `t` inside the curve's span (clamped outside it).
    fn interpolate(&self, t: f64) -> f64 {
        let k = self.steps.partition_point(|&s| s <= t);
        if k == 0 {
            return self.values[0];
        }
        if k == self.steps.len() {
            return self.last();
        }
        let (s0, s1) = (self.steps[k - 1], self.steps[k]);
        let (v0, v1) = (self.values[k - 1], self.values[k]);
        v0 + (v1 - v0) * (t - s0) / (s1 - s0)
    }
}

/// Forgetting `p(t_k) − p(end)` of a task trained until `trained_until`; `None` if the
/// curve has no evaluation by then.
pub fn forgetting(curve: Curve<'_>, trained_until: f64) -> Option<f64> {
    curve.at(trained_until).map(|p| p - curve.last())
}

/// The mean of the piecewise-linear curve over `[a, b]` (`a < b`).
pub fn auc(curve: Curve<'_>, a: f64, b: f64) -> f64 {
    assert!(a < b, "auc over an empty span");
    let mut pts = vec![(a, curve.interpolate(a))];
    pts.extend(
        curve
            .steps
            .iter()
            .zip(curve.values)
            .filter(|(s, _)| **s > a && **s < b)
            .map(|(&s, &v)| (s, v)),
    );
    pts.push((b, curve.interpolate(b)));
    let area: f64 = pts
        .windows(2)
        .map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0))
        .sum();
    area / (b - a)
}

/// Map `v` from `[lo, hi]` to `[0, 1]` (not clamped).
pub fn normalise(v: f64, lo: f64, hi: f64) -> f64 {
    (v - lo) / (hi - lo)
}

/// Forward transfer `(auc − auc_ref) / (1 − auc_ref)` on normalised areas; NaN when the
/// reference is already perfect (`auc_ref = 1`).
pub fn forward_transfer(auc: f64, auc_ref: f64) -> f64 {
    if auc_ref == 1.0 {
        return f64::NAN;
    }
    (auc - auc_ref) / (1.0 - auc_ref)
}

/// Steps from `switch` until the moving average of the last `window` evaluations after it
/// first reaches `threshold`; `None` if it never does.
pub fn time_to_threshold(
    curve: Curve<'_>,
    switch: f64,
    window: usize,
    threshold: f64,
) -> Option<f64> {
    assert!(window >= 1, "a moving average needs a window of at least 1");
    let start = curve.steps.partition_point(|&s| s <= switch);
    let (steps, values) = (&curve.steps[start..], &curve.values[start..]);
    for i in 0..values.len() {
        // Summed afresh per window (a running sum's rounding would move the crossing).
        let n = (i + 1).min(window);
        let avg = values[i + 1 - n..=i].iter().sum::<f64>() / n as f64;
        if avg >= threshold {
            return Some(steps[i] - switch);
        }
    }
    None
}

/// A mean over seeds with its bootstrap interval.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Interval {
    /// The mean of the samples.
    pub mean: f64,
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
    /// Coverage (0.9, 0.95).
    pub level: f64,
    /// Samples (seeds) behind it; with one the interval has zero width.
    pub seeds: usize,
}

/// numpy's `percentile` with linear interpolation, `q` in [0, 1], of sorted `xs`.
fn quantile(xs: &[f64], q: f64) -> f64 {
    let pos = q * (xs.len() - 1) as f64;
    let (i, frac) = (pos.floor() as usize, pos - pos.floor());
    if i + 1 >= xs.len() {
        return xs[xs.len() - 1];
    }
    xs[i] + (xs[i + 1] - xs[i]) * frac
}

fn check_samples(xs: &[f64], what: &str) -> Result<()> {
    if xs.is_empty() {
        return Err(Error::Run(format!("{what}: no seeds")));
    }
    if xs.iter().any(|x| x.is_nan()) {
        return Err(Error::Run(format!("{what}: a seed's value is NaN")));
    }
    Ok(())
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

fn resample_mean(xs: &[f64], rng: &mut Rng) -> f64 {
    (0..xs.len())
        .map(|_| xs[rng.random_range(0..xs.len())])
        .sum::<f64>()
        / xs.len() as f64
}

fn percentile_interval(mut stats: Vec<f64>, centre: f64, level: f64, seeds: usize) -> Interval {
    stats.sort_by(f64::total_cmp);
    let alpha = (1.0 - level) / 2.0;
    Interval {
        mean: centre,
        lo: quantile(&stats, alpha),
        hi: quantile(&stats, 1.0 - alpha),
        level,
        seeds,
    }
}

/// The mean of `xs` (one value per seed) with a percentile bootstrap interval at `level`
/// from `resamples` resamples.
pub fn bootstrap_mean(xs: &[f64], resamples: usize, level: f64, rng: &mut Rng) -> Result<Interval> {
    check_samples(xs, "bootstrap")?;
    let stats = (0..resamples).map(|_| resample_mean(xs, rng)).collect();
    Ok(percentile_interval(stats, mean(xs), level, xs.len()))
}

/// `mean(a) − mean(b)` with a percentile bootstrap interval, each group resampled on its own.
pub fn bootstrap_difference(
    a: &[f64],
    b: &[f64],
    resamples: usize,
    level: f64,
    rng: &mut Rng,
) -> Result<Interval> {
    check_samples(a, "bootstrap, first agent")?;
    check_samples(b, "bootstrap, second agent")?;
    let stats = (0..resamples)
        .map(|_| resample_mean(a, rng) - resample_mean(b, rng))
        .collect();
    Ok(percentile_interval(
        stats,
        mean(a) - mean(b),
        level,
        a.len().min(b.len()),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Learns linearly to 1 by step 100 (evaluated every 10), then forgets 40 % by 200.
    fn learn_then_forget() -> (Vec<f64>, Vec<f64>) {
        let steps: Vec<f64> = (0..=20).map(|i| f64::from(i) * 10.0).collect();
        let values = steps
            .iter()
            .map(|&s| {
                if s <= 100.0 {
                    s / 100.0
                } else {
                    1.0 - 0.4 * (s - 100.0) / 100.0
                }
            })
            .collect();
        (steps, values)
    }

    #[test]
    fn a_curve_that_forgets_forty_percent() {
        let (s, v) = learn_then_forget();
        let c = Curve::new(&s, &v).unwrap();
        assert!((forgetting(c, 100.0).unwrap() - 0.4).abs() < 1e-12);
        assert!((c.last() - 0.6).abs() < 1e-12);
        // Area: the ramp's triangle (0.5 over 100 steps) plus the trapezoid (0.8 over 100).
        assert!((auc(c, 0.0, 200.0) - (50.0 + 80.0) / 200.0).abs() < 1e-12);
        assert!((auc(c, 0.0, 100.0) - 0.5).abs() < 1e-12);
        // Interpolated end points: the mean over [5, 15] of a line is its midpoint 0.1.
        assert!((auc(c, 5.0, 15.0) - 0.1).abs() < 1e-12);
        // Reaching 0.5 after a "switch" at 0: the evaluation at 50 (window 1); with a window
        // of 3 the average of 0.4, 0.5, 0.6 first reaches 0.5 at step 60.
        assert_eq!(time_to_threshold(c, 0.0, 1, 0.5), Some(50.0));
        assert_eq!(time_to_threshold(c, 0.0, 3, 0.5), Some(60.0));
        assert_eq!(time_to_threshold(c, 0.0, 1, 1.5), None);
        // Counted from the switch: after a switch at 105 the curve is already at 0.98.
        assert_eq!(time_to_threshold(c, 105.0, 1, 0.9), Some(5.0));
        assert_eq!(forgetting(c, -1.0), None);
    }

    #[test]
    fn a_missing_evaluation_reads_the_last_one_and_areas_bridge_the_gap() {
        // The learn-then-forget curve without its evaluations at 40, 50 and 60.
        let (s, v) = learn_then_forget();
        let keep: Vec<usize> = (0..s.len()).filter(|&i| !(4..=6).contains(&i)).collect();
        let s: Vec<f64> = keep.iter().map(|&i| s[i]).collect();
        let v: Vec<f64> = keep.iter().map(|&i| v[i]).collect();
        let c = Curve::new(&s, &v).unwrap();
        // At 55 the last evaluation so far is the one at 30.
        assert_eq!(c.at(55.0), Some(0.3));
        assert!((forgetting(c, 55.0).unwrap() - (0.3 - 0.6)).abs() < 1e-12);
        // The ramp is linear, so bridging 30 → 70 with a line loses nothing.
        assert!((auc(c, 0.0, 200.0) - 130.0 / 200.0).abs() < 1e-12);
        // The threshold 0.5 is first seen at 70, the first evaluation after the gap.
        assert_eq!(time_to_threshold(c, 0.0, 1, 0.5), Some(70.0));
    }

    #[test]
    fn forward_transfer_and_normalisation() {
        assert!((forward_transfer(0.75, 0.5) - 0.5).abs() < 1e-12);
        assert!((forward_transfer(0.25, 0.5) + 0.5).abs() < 1e-12);
        assert!(forward_transfer(0.9, 1.0).is_nan());
        assert_eq!(normalise(250.0, 0.0, 500.0), 0.5);
    }

    #[test]
    fn bad_curves_are_errors_naming_the_problem() {
        let e = |s: &[f64], v: &[f64]| Curve::new(s, v).unwrap_err().to_string();
        assert!(e(&[], &[]).contains("no evaluations"));
        assert!(e(&[1.0, 2.0], &[0.0]).contains("2 steps but 1 values"));
        assert!(e(&[1.0, 2.0], &[0.0, f64::NAN]).contains("step 2 is NaN"));
        assert!(e(&[1.0, 1.0], &[0.0, 0.0]).contains("not increasing"));
    }

    #[test]
    fn bootstrap_of_one_seed_has_zero_width_and_nan_is_an_error() {
        let mut rng = crate::rng::stream(0, "t");
        let i = bootstrap_mean(&[3.0], 1000, 0.95, &mut rng).unwrap();
        assert_eq!((i.mean, i.lo, i.hi, i.seeds), (3.0, 3.0, 3.0, 1));
        assert!(bootstrap_mean(&[1.0, f64::NAN], 10, 0.9, &mut rng).is_err());
        assert!(bootstrap_mean(&[], 10, 0.9, &mut rng).is_err());
    }

    #[test]
    fn bootstrap_interval_covers_the_mean_and_narrows_with_level() {
        let mut rng = crate::rng::stream(1, "t");
        let xs = [1.0, 2.0, 3.0, 4.0, 10.0];
        let i95 = bootstrap_mean(&xs, 10_000, 0.95, &mut rng).unwrap();
        let i90 = bootstrap_mean(&xs, 10_000, 0.90, &mut rng).unwrap();
        assert_eq!(i95.mean, 4.0);
        assert!(i95.lo < 4.0 && 4.0 < i95.hi);
        assert!(i95.hi - i95.lo > i90.hi - i90.lo);
        // Resample means lie in [min, max] of the data.
        assert!(i95.lo >= 1.0 && i95.hi <= 10.0);
        // A difference of two identical groups is centred on 0.
        let d = bootstrap_difference(&xs, &xs, 10_000, 0.95, &mut rng).unwrap();
        assert_eq!(d.mean, 0.0);
        assert!(d.lo < 0.0 && 0.0 < d.hi);
    }

    #[test]
    fn quantiles_interpolate_as_numpy() {
        let xs = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&xs, 0.0), 1.0);
        assert_eq!(quantile(&xs, 1.0), 4.0);
        // np.percentile([1, 2, 3, 4], 25) = 1.75
        assert_eq!(quantile(&xs, 0.25), 1.75);
    }
}
