"""Reference percentile-bootstrap intervals from SciPy, for tests/bootstrap_scipy.rs.

Writes tests/golden/bootstrap_scipy.json: fixed per-seed series (the kind of numbers a
report bootstraps: 3 to 20 seeds, symmetric and skewed) and, for each, SciPy's
`scipy.stats.bootstrap(..., method="percentile", n_resamples=10000)` interval of the mean
(one sample) or of the difference of means (two samples resampled independently, as
`cl_metrics::bootstrap_difference` does) at 90 % and 95 %.

Run from the repository root:

    python3 -m venv /tmp/scipyvenv && /tmp/scipyvenv/bin/pip install scipy numpy
    /tmp/scipyvenv/bin/python scripts/golden/make_bootstrap.py

Why repetitions. SciPy's and our resamples come from different random generators, so one
interval of each differs by Monte-Carlo noise alone: with 10,000 resamples the 2.5 % quantile
of a roughly normal bootstrap distribution has a standard error of about 0.027 sigma, 0.7 % of
the 95 % interval's width (3.92 sigma), so two independent endpoints differ by about 1 % of
the width, and a 1 % tolerance on single intervals would test nothing but luck. Each
reference endpoint is therefore the mean over REPS independent SciPy intervals (random states
0 .. REPS-1), with its Monte-Carlo standard error; the Rust test averages REPS intervals of its
own and requires agreement within 1 % of the width, after checking that the tolerance is at
least 5 standard errors of the difference (so a pass is not luck, and a systematic error of
1 % of the width -- a wrong level, resampling the wrong thing, a biased resampler -- fails).
With 3 or 5 seeds the bootstrap distribution of the mean is discrete, and its 2.5 % / 97.5 %
quantiles often sit on one of its atoms, so SciPy's endpoint varies little or not at all
between random states (a standard deviation of 0 in the file): there the comparison is exact.
"""

import json

import numpy as np
from scipy import stats

REPS = 100
RESAMPLES = 10_000
LEVELS = [0.90, 0.95]


def series():
    rng = np.random.default_rng(2021)
    return {
        "three_seeds": [[4046.2, 3930.5, 4589.1]],
        "five_seeds": [list(rng.normal(3500.0, 400.0, 5))],
        "ten_seeds_normal": [list(rng.normal(0.3, 0.1, 10))],
        "twenty_seeds_skewed": [list(rng.lognormal(8.0, 0.6, 20))],
        "difference_ten_vs_eight": [
            list(rng.normal(5000.0, 300.0, 10)),
            list(rng.normal(4600.0, 500.0, 8)),
        ],
        "difference_three_vs_three": [[14816.0, 13532.0, 15767.0], [2574.0, 1906.0, 3408.0]],
    }


def statistic(*samples, axis=-1):
    if len(samples) == 1:
        return np.mean(samples[0], axis=axis)
    return np.mean(samples[0], axis=axis) - np.mean(samples[1], axis=axis)


def main():
    cases = []
    for name, samples in series().items():
        samples = [[float(x) for x in s] for s in samples]
        for level in LEVELS:
            lo, hi = [], []
            for rep in range(REPS):
                r = stats.bootstrap(
                    tuple(np.array(s) for s in samples),
                    statistic,
                    n_resamples=RESAMPLES,
                    confidence_level=level,
                    method="percentile",
                    paired=False,
                    vectorized=True,
                    rng=np.random.default_rng(rep),
                )
                lo.append(r.confidence_interval.low)
                hi.append(r.confidence_interval.high)
            lo, hi = np.array(lo), np.array(hi)
            cases.append(
                {
                    "name": name,
                    "samples": samples,
                    "level": level,
                    "low_mean": float(lo.mean()),
                    "high_mean": float(hi.mean()),
                    # Standard deviation of one SciPy endpoint over the repetitions.
                    "low_sd": float(lo.std(ddof=1)),
                    "high_sd": float(hi.std(ddof=1)),
                }
            )
    out = {
        "scipy": __import__("scipy").__version__,
        "numpy": np.__version__,
        "reps": REPS,
        "resamples": RESAMPLES,
        "cases": cases,
    }
    with open("tests/golden/bootstrap_scipy.json", "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
