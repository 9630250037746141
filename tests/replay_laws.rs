//! The laws of the replay buffers (thesis §5.3), checked statistically with fixed seeds:
//! capacity is never exceeded; a reservoir holds a uniform sample of history; the MTR cascade
//! fills after the number of insertions of eq. 5.10 and retains a transition of age `t` with
//! the probability of eq. 5.9 (falling as `1/t`); sampling draws from each part in proportion
//! to its size.

use cascade_rl::memory::replay::{
    Batch, Dims, Fifo, HalfReservoirFifo, Mtr, ReplayBuffer, ReplayConfig, ReplayKind, Reservoir,
    Transition, expected_age_at_end, expected_fill_insertions, retention_probability,
};
use cascade_rl::rng::{self, Rng};

/// Transitions with nothing but a reward and a step: all the laws need.
const BARE: Dims = Dims {
    obs: 0,
    action: 0,
    behaviour: false,
};

fn push(b: &mut impl ReplayBuffer, rng: &mut Rng) {
    let t = Transition {
        obs: &[],
        action: &[],
        reward: 0.0,
        next_obs: &[],
        terminated: false,
        mean: &[],
        log_std: &[],
    };
    b.push(&t, rng);
}

/// Insertion steps of every stored transition.
fn steps(b: &impl ReplayBuffer) -> Vec<u64> {
    let mut out = Vec::with_capacity(b.len());
    b.for_each_slot(&mut |s| out.push(b.storage().step(s)));
    out
}

/// Pearson's chi-square of `values` in `0..range` against the uniform law, in `bins` bins.
fn chi_square_uniform(values: &[u64], range: u64, bins: usize) -> f64 {
    let mut counts = vec![0usize; bins];
    for &v in values {
        counts[(v as u128 * bins as u128 / range as u128) as usize] += 1;
    }
    let expected = values.len() as f64 / bins as f64;
    counts
        .iter()
        .map(|&c| (c as f64 - expected).powi(2) / expected)
        .sum()
}

/// Least-squares slope of `y` against `x`.
fn slope(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
    sxy / sxx
}

#[test]
fn no_buffer_ever_exceeds_its_capacity() {
    let mut rng = rng::stream(0, "laws_capacity");
    // nb = 3 does not divide 7, nor nb = 20 divide 1,010: the overflow keeps the remainder.
    for capacity in [2, 7, 100, 1_010] {
        for kind in [
            ReplayKind::Fifo,
            ReplayKind::Reservoir,
            ReplayKind::HalfReservoirFifo,
            ReplayKind::Mtr,
        ] {
            let nb = if capacity < 20 { capacity.min(3) } else { 20 };
            let mut b = ReplayConfig {
                kind,
                capacity,
                nb,
                beta_mtr: 0.85,
            }
            .build(BARE)
            .unwrap();
            for i in 1..=20 * capacity as u64 {
                push(&mut b, &mut rng);
                assert!(b.len() <= capacity, "{kind} N = {capacity}");
                match kind {
                    // These fill to N and stay there.
                    ReplayKind::Fifo | ReplayKind::Reservoir | ReplayKind::Mtr => {
                        assert_eq!(b.len() as u64, i.min(capacity as u64), "{kind}")
                    }
                    ReplayKind::HalfReservoirFifo => {}
                }
            }
            // Every stored transition is a distinct one.
            let mut s = steps(&b);
            s.sort_unstable();
            s.dedup();
            assert_eq!(s.len(), b.len(), "{kind}");
        }
    }
    let mut h = HalfReservoirFifo::new(BARE, 101).unwrap();
    for _ in 0..5000 {
        push(&mut h, &mut rng);
        assert!(h.fifo_len() <= 50 && h.reservoir_len() <= 51);
    }
    assert_eq!((h.fifo_len(), h.reservoir_len()), (50, 51));
}

#[test]
fn reservoir_holds_a_uniform_sample_of_history() {
    // 10 seeds × N = 1,000 after T = 20,000 insertions: 10,000 insertion steps that should be
    // uniform on 0..T. Chi-square in 20 bins has 19 degrees of freedom; 45 is its 99.93 %
    // quantile. The same test rejects a FIFO's contents (the last 1,000) by a mile, and the
    // half-reservoir-half-FIFO's too (half of it is recent), so it has power.
    let (n, t, seeds) = (1_000usize, 20_000u64, 10u64);
    let mut reservoir_steps = vec![];
    let mut half_steps = vec![];
    let mut half_reservoir_steps = vec![];
    let mut fifo_steps = vec![];
    for seed in 0..seeds {
        let mut rng = rng::stream(seed, "laws_reservoir");
        let mut r = Reservoir::new(BARE, n).unwrap();
        let mut h = HalfReservoirFifo::new(BARE, 2 * n).unwrap();
        let mut f = Fifo::new(BARE, n).unwrap();
        for _ in 0..t {
            push(&mut r, &mut rng);
            push(&mut h, &mut rng);
            push(&mut f, &mut rng);
        }
        reservoir_steps.extend(steps(&r));
        half_steps.extend(steps(&h));
        fifo_steps.extend(steps(&f));
        // The reservoir half alone: slots n..2n.
        let mut res = vec![];
        h.for_each_slot(&mut |s| {
            if s as usize >= n {
                res.push(h.storage().step(s))
            }
        });
        assert_eq!(res.len(), n);
        half_reservoir_steps.extend(res);
    }
    let chi = chi_square_uniform(&reservoir_steps, t, 20);
    assert!(chi < 45.0, "reservoir chi-square {chi:.1}");
    let chi = chi_square_uniform(&half_reservoir_steps, t, 20);
    assert!(chi < 45.0, "reservoir half chi-square {chi:.1}");
    let chi = chi_square_uniform(&fifo_steps, t, 20);
    assert!(chi > 1e4, "FIFO chi-square {chi:.1}");
    let chi = chi_square_uniform(&half_steps, t, 20);
    assert!(chi > 1e3, "half-reservoir-half-FIFO chi-square {chi:.1}");
    // Kolmogorov-Smirnov on the raw steps: D·√n below 1.95 (α = 0.001).
    reservoir_steps.sort_unstable();
    let m = reservoir_steps.len() as f64;
    let d = reservoir_steps
        .iter()
        .enumerate()
        .map(|(i, &s)| {
            let f = (s as f64 + 0.5) / t as f64;
            (f - i as f64 / m).abs().max(((i + 1) as f64 / m - f).abs())
        })
        .fold(0.0, f64::max);
    assert!(d * m.sqrt() < 1.95, "KS statistic {:.3}", d * m.sqrt());
}

#[test]
fn mtr_fills_after_the_insertions_of_eq_5_10() {
    // At the thesis' scale eq. 5.10 gives ≈ 7 M (checked exactly in the module's tests);
    // simulate at N = 2,000, nb = 20 (sub-buffers of 100), where it gives ≈ 14,053.
    let (n, nb, beta) = (2_000, 20, 0.85);
    let expected = expected_fill_insertions(n, nb, beta);
    assert!((expected - 14_053.4).abs() < 0.1, "{expected}");
    assert!((expected_fill_insertions(1_000_000, 20, 0.85) / 7e6 - 1.0).abs() < 0.01);
    let seeds = 16;
    let mut total = 0.0;
    for seed in 0..seeds {
        let mut rng = rng::stream(seed, "laws_fill");
        let mut m = Mtr::new(BARE, n, nb, beta).unwrap();
        let mut i = 0u64;
        while !m.cascade_is_full() {
            push(&mut m, &mut rng);
            i += 1;
            // Until full, the overflow tops the database up to N.
            assert_eq!(m.len() as u64, i.min(n as u64));
        }
        assert_eq!(m.overflow().len(), 0);
        // One run's fill time has a s.d. of about 3 % here.
        assert!((i as f64 / expected - 1.0).abs() < 0.15, "seed {seed}: {i}");
        total += i as f64;
    }
    let mean = total / seeds as f64;
    // The mean of 16 has a s.d. of about 0.7 %.
    assert!(
        (mean / expected - 1.0).abs() < 0.03,
        "mean fill {mean:.0} vs eq. 5.10 {expected:.0}"
    );
}

#[test]
fn mtr_retention_falls_as_one_over_t() {
    // N = 20,000, nb = 20 (sub-buffers of 1,000), beta_mtr = 0.85: full after ≈ 140 k
    // insertions. The density of ages in a full cascade is exactly the probability that a
    // transition of that age is still there; eq. 5.9 approximates it by
    // 1 / (t / A + 1), A = N/nb · beta/(1 − beta) ≈ 5,667, so it falls as 1/t for t ≫ A.
    let (n, nb, beta) = (20_000, 20, 0.85);
    let mut rng = rng::stream(0, "laws_retention");
    let mut m = Mtr::new(BARE, n, nb, beta).unwrap();
    for _ in 0..300_000 {
        push(&mut m, &mut rng);
    }
    assert!(m.cascade_is_full());
    // Log-spaced age bins from t̂_1 to t̂_19 (eq. 5.7), averaged over 60 snapshots.
    let (lo, hi) = (
        expected_age_at_end(1, n, nb, beta),
        expected_age_at_end(19, n, nb, beta),
    );
    let bins = 24;
    let edges: Vec<f64> = (0..=bins)
        .map(|i| lo * (hi / lo).powf(i as f64 / bins as f64))
        .collect();
    let mut counts = vec![0.0; bins];
    let snapshots = 60;
    for _ in 0..snapshots {
        for _ in 0..2_000 {
            push(&mut m, &mut rng);
        }
        let now = m.inserted();
        for i in 0..m.nb() {
            for slot in m.sub_buffer(i).iter() {
                let age = (now - m.storage().step(slot)) as f64;
                if let Some(b) = edges.windows(2).position(|w| (w[0]..w[1]).contains(&age)) {
                    counts[b] += 1.0;
                }
            }
        }
    }
    let (mut log_t, mut log_t_a, mut log_d) = (vec![], vec![], vec![]);
    let a = (n / nb) as f64 * beta / (1.0 - beta);
    for b in 0..bins {
        let width = edges[b + 1] - edges[b];
        let density = counts[b] / (width * snapshots as f64);
        let t = (edges[b] * edges[b + 1]).sqrt();
        let predicted = retention_probability(t, n, nb, beta);
        let ratio = density / predicted;
        // Within sub-buffer k the density is about beta^(k-1), while eq. 5.9 there runs
        // from beta^(k-1) down to beta^k: the ratio lies between 1 and 1/beta ≈ 1.18.
        assert!(
            (0.9..1.25).contains(&ratio),
            "age {t:.0}: density {density:.4}, eq. 5.9 {predicted:.4}"
        );
        log_t.push(t.ln());
        log_t_a.push((t / a + 1.0).ln());
        log_d.push(density.ln());
    }
    // Against t/A + 1 (eq. 5.9's form), the log-log slope is -1.
    let s = slope(&log_t_a, &log_d);
    assert!((-1.12..-0.88).contains(&s), "slope vs t/A + 1: {s:.3}");
    // Against t alone, over ages beyond 3A where the power law has set in: about -0.9.
    let far: Vec<usize> = (0..bins).filter(|&b| log_t[b] > (3.0 * a).ln()).collect();
    let s = slope(
        &far.iter().map(|&b| log_t[b]).collect::<Vec<_>>(),
        &far.iter().map(|&b| log_d[b]).collect::<Vec<_>>(),
    );
    assert!((-1.1..-0.75).contains(&s), "slope vs t beyond 3A: {s:.3}");
}

#[test]
fn sampling_draws_from_each_part_in_proportion_to_its_size() {
    let mut rng = rng::stream(0, "laws_sampling");
    // A young MTR database: full sub-buffers 0.., a partly filled one, and a large overflow.
    let mut m = Mtr::new(BARE, 2_000, 20, 0.85).unwrap();
    for _ in 0..3_000 {
        push(&mut m, &mut rng);
    }
    let mut part_of = vec![usize::MAX; m.capacity()];
    for i in 0..m.nb() {
        m.sub_buffer(i).iter().for_each(|s| part_of[s as usize] = i);
    }
    m.overflow()
        .iter()
        .for_each(|s| part_of[s as usize] = m.nb());
    let sizes = m.occupancy();
    assert!(sizes[m.nb()] > 500 && sizes[1] > 0, "{sizes:?}");
    let total = m.len() as f64;
    let batch = 256;
    let rounds = 2_000;
    let mut counts = vec![0usize; m.nb() + 1];
    let mut per_slot = vec![0usize; m.capacity()];
    let mut out = Batch::new(BARE, batch);
    for _ in 0..rounds {
        m.sample(batch, &mut rng, &mut out);
        let mut this = vec![0usize; m.nb() + 1];
        for &s in out.slots() {
            this[part_of[s as usize]] += 1;
            per_slot[s as usize] += 1;
        }
        // Each part gets ⌊B·|D_i|/|D|⌋ or ⌈B·|D_i|/|D|⌉ draws.
        for (p, &c) in this.iter().enumerate() {
            let quota = batch as f64 * sizes[p] as f64 / total;
            assert!(
                c as f64 >= quota.floor() && c as f64 <= quota.ceil(),
                "part {p}"
            );
            counts[p] += c;
        }
    }
    for (p, &c) in counts.iter().enumerate() {
        let share = c as f64 / (rounds * batch) as f64;
        assert!((share - sizes[p] as f64 / total).abs() < 1e-3, "part {p}");
    }
    // Within parts, draws are uniform: chi-square over the 2,000 slots (1,999 d.o.f.,
    // s.d. ≈ 63) stays within 5 s.d. of its mean.
    let expected = (rounds * batch) as f64 / total;
    let chi: f64 = per_slot
        .iter()
        .map(|&c| (c as f64 - expected).powi(2) / expected)
        .sum();
    assert!(chi < 1999.0 + 5.0 * 63.2, "chi-square {chi:.0}");

    // The half-reservoir-half-FIFO buffer, while its halves differ in size.
    let mut h = HalfReservoirFifo::new(BARE, 1_000).unwrap();
    for _ in 0..700 {
        push(&mut h, &mut rng);
    }
    let (f, r) = (h.fifo_len(), h.reservoir_len());
    assert!(f < 500 && r < 500 && f != r);
    let mut fifo_draws = 0;
    for _ in 0..rounds {
        h.sample(batch, &mut rng, &mut out);
        let c = out.slots().iter().filter(|&&s| s < 500).count();
        let quota = batch as f64 * f as f64 / (f + r) as f64;
        assert!(c as f64 >= quota.floor() && c as f64 <= quota.ceil());
        fifo_draws += c;
    }
    let share = fifo_draws as f64 / (rounds * batch) as f64;
    assert!((share - f as f64 / (f + r) as f64).abs() < 1e-3);
}
