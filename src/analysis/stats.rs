//! Summaries over seeds: the mean ± 1 s.d. that the thesis' figures plot.

use serde::{Deserialize, Serialize};

/// Mean and sample standard deviation (n − 1; 0 for a single value) of the values present,
/// with how many were missing (e.g. "never relearnt within the epoch").
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeanSd {
    /// Mean of the values present (`None` if none is).
    pub mean: Option<f64>,
    /// Sample standard deviation of the values present.
    pub sd: Option<f64>,
    /// Number of missing values.
    pub missing: usize,
}

/// [`MeanSd`] of `values`.
pub fn mean_sd(values: &[Option<f64>]) -> MeanSd {
    let present: Vec<f64> = values.iter().flatten().copied().collect();
    let missing = values.len() - present.len();
    if present.is_empty() {
        return MeanSd {
            mean: None,
            sd: None,
            missing,
        };
    }
    let n = present.len() as f64;
    let mean = present.iter().sum::<f64>() / n;
    let sd = if present.len() > 1 {
        (present.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    MeanSd {
        mean: Some(mean),
        sd: Some(sd),
        missing,
    }
}

/// Per-epoch [`MeanSd`] across seeds: `per_seed[seed][epoch]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AcrossSeeds {
    /// Mean per epoch.
    pub mean: Vec<Option<f64>>,
    /// Sample s.d. per epoch.
    pub sd: Vec<Option<f64>>,
    /// Seeds without a value per epoch.
    pub missing: Vec<usize>,
    /// The raw values, seed by seed.
    pub per_seed: Vec<Vec<Option<f64>>>,
}

/// Summarise `per_seed[seed][epoch]` epoch by epoch (ragged rows count as missing).
pub fn across_seeds(per_seed: Vec<Vec<Option<f64>>>) -> AcrossSeeds {
    let n = per_seed.iter().map(Vec::len).max().unwrap_or(0);
    let mut out = AcrossSeeds {
        mean: Vec::with_capacity(n),
        sd: Vec::with_capacity(n),
        missing: Vec::with_capacity(n),
        per_seed: Vec::new(),
    };
    for e in 0..n {
        let col: Vec<Option<f64>> = per_seed
            .iter()
            .map(|s| s.get(e).copied().flatten())
            .collect();
        let m = mean_sd(&col);
        out.mean.push(m.mean);
        out.sd.push(m.sd);
        out.missing.push(m.missing);
    }
    out.per_seed = per_seed;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_sd_and_missing() {
        let m = mean_sd(&[Some(1.0), Some(3.0), None]);
        assert_eq!(m.mean, Some(2.0));
        assert!((m.sd.unwrap() - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(m.missing, 1);
        assert_eq!(mean_sd(&[Some(5.0)]).sd, Some(0.0));
        assert_eq!(mean_sd(&[None]).mean, None);
    }

    #[test]
    fn epochs_are_summarised_column_by_column() {
        let a = across_seeds(vec![vec![Some(1.0), Some(2.0)], vec![Some(3.0)]]);
        assert_eq!(a.mean, [Some(2.0), Some(2.0)]);
        assert_eq!(a.missing, [0, 1]);
    }
}
