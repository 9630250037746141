//! Our percentile bootstrap (`cl_metrics::bootstrap_mean`, `bootstrap_difference`) against
//! SciPy's `scipy.stats.bootstrap(method="percentile", n_resamples=10000)` on the same
//! series (`tests/golden/bootstrap_scipy.json`, made by `scripts/golden/make_bootstrap.py`).
//!
//! The two use different random generators, so single intervals differ by Monte-Carlo noise
//! of about 1 % of the width (see the script's docstring). Both sides therefore average the
//! endpoints of `reps` independent intervals (SciPy: random states 0..reps; ours: streams
//! keyed by the repetition), and the averages must agree within 1 % of SciPy's width. The
//! test first checks that 1 % is at least 5 standard errors of that difference, so it
//! cannot pass by luck; the largest error seen is printed (`--nocapture`).

use cascade_rl::analysis::cl_metrics::{self, Interval};
use cascade_rl::rng;
use serde::Deserialize;

#[derive(Deserialize)]
struct Golden {
    reps: usize,
    resamples: usize,
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    samples: Vec<Vec<f64>>,
    level: f64,
    low_mean: f64,
    high_mean: f64,
    low_sd: f64,
    high_sd: f64,
}

fn mean_sd(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, v.sqrt())
}

#[test]
fn percentile_intervals_match_scipy_within_one_percent_of_the_width() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/golden/bootstrap_scipy.json"
    );
    let g: Golden = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(g.resamples, 10_000);
    assert!(g.cases.len() >= 10, "the golden file lost its cases");
    let mut worst = 0.0_f64;
    for c in &g.cases {
        let ours: Vec<Interval> = (0..g.reps)
            .map(|rep| {
                let mut r = rng::stream(rep as u64, &format!("scipy/{}/{}", c.name, c.level));
                match c.samples.as_slice() {
                    [x] => cl_metrics::bootstrap_mean(x, g.resamples, c.level, &mut r),
                    [a, b] => cl_metrics::bootstrap_difference(a, b, g.resamples, c.level, &mut r),
                    _ => panic!("{}: one or two samples", c.name),
                }
                .unwrap()
            })
            .collect();
        let (lo, lo_sd) = mean_sd(&ours.iter().map(|i| i.lo).collect::<Vec<_>>());
        let (hi, hi_sd) = mean_sd(&ours.iter().map(|i| i.hi).collect::<Vec<_>>());
        let width = c.high_mean - c.low_mean;
        assert!(width > 0.0, "{}: empty reference interval", c.name);
        let tol = 0.01 * width;
        let reps = g.reps as f64;
        for (what, ours_sd, theirs_sd) in [("low", lo_sd, c.low_sd), ("high", hi_sd, c.high_sd)] {
            let se = ((ours_sd.powi(2) + theirs_sd.powi(2)) / reps).sqrt();
            assert!(
                tol >= 5.0 * se,
                "{} {} at {}: 1 % of the width ({tol}) is under 5 standard errors ({se}); \
                 add repetitions",
                c.name,
                what,
                c.level
            );
        }
        let err = (lo - c.low_mean).abs().max((hi - c.high_mean).abs()) / width;
        println!(
            "{:<26} level {:.2}: ours [{lo:.4}, {hi:.4}], SciPy [{:.4}, {:.4}], error {:.3} % \
             of the width",
            c.name,
            c.level,
            c.low_mean,
            c.high_mean,
            100.0 * err
        );
        worst = worst.max(err);
        assert!(
            err <= 0.01,
            "{} at {}: ours [{lo}, {hi}] vs SciPy [{}, {}]: {:.3} % of the width",
            c.name,
            c.level,
            c.low_mean,
            c.high_mean,
            100.0 * err
        );
    }
    println!(
        "largest error: {:.3} % of the interval width",
        100.0 * worst
    );
}
