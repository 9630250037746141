//! Learning curves indexed by environment step, as the step-based kinds (continual SAC,
//! policy consolidation, self-play) read them from their episode logs: rows `(step, value)`
//! binned over the run, the last tenth of a run, and a unit's horizon.

/// Step bins per curve.
pub const BINS: usize = 50;

/// Mean of `value` per step bin, for rows `(step, value)`: [`BINS`] bins, or one per row
/// when there are fewer rows (so sparse evaluations do not leave empty bins).
pub fn binned(rows: &[(f64, f64)], total: f64) -> Vec<Option<f64>> {
    let bins = bins_for(rows.len());
    let mut sum = vec![0.0; bins];
    let mut n = vec![0usize; bins];
    for &(step, v) in rows {
        let b = (((step - 1.0).max(0.0) / total) * bins as f64) as usize;
        let b = b.min(bins - 1);
        sum[b] += v;
        n[b] += 1;
    }
    sum.iter()
        .zip(&n)
        .map(|(s, &k)| (k > 0).then(|| s / k as f64))
        .collect()
}

/// Bins for a curve of `rows` rows: [`BINS`], or one per row when there are fewer.
pub fn bins_for(rows: usize) -> usize {
    rows.clamp(1, BINS)
}

/// The centres (in steps) of `bins` equal bins over `total` steps.
pub fn bin_centres(bins: usize, total: f64) -> Vec<f64> {
    (0..bins)
        .map(|b| (b as f64 + 0.5) * total / bins as f64)
        .collect()
}

/// Mean of the values of the rows after 90 % of `total` steps (`None` if there are none).
pub fn last_tenth(rows: &[(f64, f64)], total: f64) -> Option<f64> {
    let tail: Vec<f64> = rows
        .iter()
        .filter(|(s, _)| *s > 0.9 * total)
        .map(|&(_, v)| v)
        .collect();
    (!tail.is_empty()).then(|| tail.iter().sum::<f64>() / tail.len() as f64)
}

/// A seed's `(step, value)` rows up to step `h`.
pub fn up_to(rows: &[(f64, f64)], h: f64) -> Vec<(f64, f64)> {
    rows.iter().filter(|r| r.0 <= h).copied().collect()
}

/// The step of the last of `rows` (`(step, value)`), 0 for none.
pub fn last_step(rows: &[(f64, f64)]) -> u64 {
    rows.iter().map(|r| r.0).fold(0.0, f64::max) as u64
}
