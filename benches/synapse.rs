//! Benna-Fusi chain-update throughput (`BennaFusiChain::step` and
//! `BennaFusiChain::step_scaled`), in parameter-variables per second
//! (`Throughput::Elements(len * N)`), beside a plain memory-bandwidth baseline on buffers of the
//! same total size and float type, so the chain step can be read against the bandwidth bound.
//!
//! Cases:
//! - `deep_f32_100000x30`: a network-sized vector, 100,000 parameters × N = 30 variables, `f32`,
//!   `g12 = 0.001625`, `dt = 64` (the deep agent of thesis §3.3.2);
//! - `tabular_f64_500x3`: the grid-world Q-table, 500 pairs × N = 3 variables, `f64`,
//!   `g12 = 1e-5`, `dt = 1` (Table 3.1), with `step` and `step_scaled` (the modified agent;
//!   `step_scaled` scales inflows only, `step_scaled_all_flows` every flow).
//!
//! Each case has two baselines over the same number of values (`len × N` of the same type):
//! - `bandwidth_1r1w`: `x = x · a + b` over one buffer: every value read once and written once;
//! - `bandwidth_2r1w`: the chain's access pattern without its flows: for each variable k,
//!   `u_k = u_k · a + u_(k+1) · b` (2 reads + 1 write per variable).
//!
//! All values start uniform in [-1, 1] (hidden variables too), so no float turns subnormal
//! during a run (a chain started at zero fills its deep variables with subnormals first, which
//! is two orders of magnitude slower on x86 and not the steady state of a trained agent).
//!
//! Run: `cargo bench --bench synapse -- --warm-up-time 1 --measurement-time 3`
//! (append a filter such as `deep` to run one case).

use std::hint::black_box;

use cascade_rl::memory::{BennaFusiChain, ChainParams, FlowScaling};
use cascade_rl::rng;
use criterion::measurement::WallTime;
use criterion::{BenchmarkGroup, Criterion, Throughput, criterion_group, criterion_main};
use num_traits::Float;
use rand::Rng as _;

/// One chain setting to measure.
struct Case {
    name: &'static str,
    /// Parameters spanned by the chain.
    len: usize,
    /// Variables per parameter `N`.
    n: usize,
    g12: f64,
    dt: f64,
    /// Criterion samples: fewer for the large case, whose step takes milliseconds.
    samples: usize,
}

const DEEP: Case = Case {
    name: "deep_f32_100000x30",
    len: 100_000,
    n: 30,
    g12: 0.001625,
    dt: 64.0,
    samples: 20,
};

const TABULAR: Case = Case {
    name: "tabular_f64_500x3",
    len: 500,
    n: 3,
    g12: 1e-5,
    dt: 1.0,
    samples: 100,
};

/// The modified agent's largest flow scale (`10 · e`, traces at most 1; Table 3.1).
const TRACE_SCALE: f64 = 10.0;

/// `len` values uniform in `[lo, hi)`.
fn uniform<T: Float>(rng: &mut rng::Rng, len: usize, lo: f64, hi: f64) -> Vec<T> {
    (0..len)
        .map(|_| T::from(rng.random_range(lo..hi)).expect("representable"))
        .collect()
}

/// A chain for `case` (with the leak) and its live parameters `u_1`, every variable random.
fn make_chain<T: Float>(case: &Case, max_flow_scale: f64) -> (BennaFusiChain<T>, Vec<T>) {
    let params = ChainParams::new(case.n, case.g12, case.dt, true, max_flow_scale)
        .expect("stable chain setting");
    let mut rng = rng::stream(0, case.name);
    let mut chain = BennaFusiChain::<T>::zeros(params, case.len);
    let hidden = uniform::<T>(&mut rng, (case.n - 1) * case.len, -1.0, 1.0);
    chain.hidden_all_mut().copy_from_slice(&hidden);
    let u1 = uniform(&mut rng, case.len, -1.0, 1.0);
    (chain, u1)
}

/// The two bandwidth baselines over `len × N` values of `T`.
fn baselines<T: Float>(group: &mut BenchmarkGroup<'_, WallTime>, case: &Case) {
    let (len, n) = (case.len, case.n);
    let mut rng = rng::stream(1, case.name);
    let half = T::from(0.5).expect("representable");

    // Every value read once and written once: 1 read + 1 write per value.
    // `x ← x/2 + 1/2` converges to 1, so values stay normal however long it runs.
    let mut buf = uniform::<T>(&mut rng, len * n, -1.0, 1.0);
    group.bench_function("bandwidth_1r1w", |b| {
        b.iter(|| {
            let (a, c) = (black_box(half), black_box(half));
            for x in black_box(&mut buf[..]).iter_mut() {
                *x = *x * a + c;
            }
        })
    });

    // The chain's pattern: for each block k, read blocks k and k+1, write block k:
    // 2 reads + 1 write per value. The extra block below the last plays the leak's u_(N+1);
    // it holds ones (not zeros) so the averages converge to 1 instead of decaying to subnormals.
    let mut buf = uniform::<T>(&mut rng, len * n, -1.0, 1.0);
    buf.resize(len * (n + 1), T::one());
    group.bench_function("bandwidth_2r1w", |b| {
        b.iter(|| {
            let (a, c) = (black_box(half), black_box(half));
            let buf = black_box(&mut buf[..]);
            for k in 0..n {
                let (upper, lower) = buf.split_at_mut((k + 1) * len);
                for (x, y) in upper[k * len..].iter_mut().zip(&lower[..len]) {
                    *x = *x * a + *y * c;
                }
            }
        })
    });
}

fn bench_chain(c: &mut Criterion) {
    // Per parameter-variable, a chain step reads u_k and u_(k+1) and writes u_k (≈ 2 reads +
    // 1 write per variable, the pattern of `bandwidth_2r1w`), plus a len-sized scratch row of
    // carried flows that is read and written in every pass but stays in cache. u_(k+1), read in
    // pass k, is read again as u_k in pass k+1, so when one pass's rows fit in L2 the traffic
    // to the outer caches or memory is nearer 1 read + 1 write per variable (`bandwidth_1r1w`).

    // Deep agent of §3.3.2: f32, 100,000 × 30.
    {
        let case = &DEEP;
        let mut group = c.benchmark_group(format!("chain/{}", case.name));
        group.sample_size(case.samples);
        group.throughput(Throughput::Elements((case.len * case.n) as u64));
        let (mut chain, mut u1) = make_chain::<f32>(case, 1.0);
        group.bench_function("step", |b| b.iter(|| chain.step(black_box(&mut u1))));
        baselines::<f32>(&mut group, case);
        group.finish();
    }

    // Tabular agents of §3.3.1: f64, 500 × 3; the modified agent's flows are scaled per pair.
    {
        let case = &TABULAR;
        let mut group = c.benchmark_group(format!("chain/{}", case.name));
        group.sample_size(case.samples);
        group.throughput(Throughput::Elements((case.len * case.n) as u64));
        let (mut chain, mut u1) = make_chain::<f64>(case, 1.0);
        group.bench_function("step", |b| b.iter(|| chain.step(black_box(&mut u1))));
        // The modified agent passes `10 · e(s, a)`; traces lie in [0, 1].
        let (mut chain, mut u1) = make_chain::<f64>(case, TRACE_SCALE);
        let scale = uniform::<f64>(&mut rng::stream(2, case.name), case.len, 0.0, TRACE_SCALE);
        for (label, which) in [
            ("step_scaled", FlowScaling::Inflow),
            ("step_scaled_all_flows", FlowScaling::AllFlows),
        ] {
            group.bench_function(label, |b| {
                b.iter(|| chain.step_scaled(black_box(&mut u1), black_box(&scale), which))
            });
        }
        baselines::<f64>(&mut group, case);
        group.finish();
    }
}

// No plots: criterion's plotters backend needs system fonts, which headless machines lack.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = bench_chain
}
criterion_main!(benches);
