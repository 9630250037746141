//! Replay-buffer throughput and memory at the thesis' size (`N = 1e6`, Table 5.1), for the
//! four buffers of `cascade_rl::memory::replay`.
//!
//! Transitions are Ant-sized: action 8 (with the behaviour policy's mean and log-std, 8 each),
//! observation 27 (Roboschool's Ant, the thesis' environment) and 105 (Gymnasium's Ant-v5
//! with contact forces). Each buffer is first filled with `N` transitions (so every buffer is
//! full; MTR's cascade is then still filling, with the rest in its overflow), then measured:
//!
//! - `insert`: 1,024 pushes per iteration; throughput counts pushed transitions. A reservoir
//!   discards most arrivals once the history is much longer than `N` (it keeps each with
//!   probability `N / t`), so its figure rises as the measurement goes on;
//! - `sample`: one batch of 256 (Table 5.1); throughput counts sampled transitions;
//! - `step`: what SAC does per environment step (training frequency 1, Table 5.1): one push
//!   and one batch of 256; throughput counts 257 transitions (pushed + sampled).
//!
//! Beside them, `baseline/random_row_copy` copies 256 rows of the same width from random
//! places in a slab of `N` rows into one contiguous buffer: the plain memory cost of a batch
//! (each random row costs a few cache-line and TLB misses), against which `sample` reads. The
//! buffers' slabs ask Linux for transparent huge pages (`madvise`), the baseline's plain `Vec`
//! does not, so where THP is in `madvise` mode the buffers save the TLB misses and can beat it.
//!
//! Goal: ≥ 10 M transitions/s. Before the measurements, the bench prints each buffer's memory
//! (`ReplayBuffer::heap_bytes`, every allocation) against the raw transition bytes
//! (`Dims::raw_bytes() × N`: the fields at their natural widths); goal ≤ 1.1×.
//!
//! Run: `cargo bench --bench replay -- --warm-up-time 1 --measurement-time 3`
//! (append a filter such as `obs27/mtr` to run one case).

use std::hint::black_box;

use cascade_rl::memory::replay::{
    AnyReplay, Batch, DEFAULT_BATCH_SIZE, DEFAULT_CAPACITY, Dims, Fifo, ReplayBuffer, ReplayConfig,
    ReplayKind, Transition,
};
use cascade_rl::rng;
use criterion::{Criterion, Throughput};
use rand::Rng as _;

const KINDS: [ReplayKind; 4] = [
    ReplayKind::Fifo,
    ReplayKind::Reservoir,
    ReplayKind::HalfReservoirFifo,
    ReplayKind::Mtr,
];

/// Observation sizes: Roboschool's Ant (the thesis) and Gymnasium's Ant-v5.
const OBS_DIMS: [usize; 2] = [27, 105];
const ACTION_DIM: usize = 8;
/// Distinct pre-generated transitions cycled through by the pushes (so that generating
/// random data is not measured).
const POOL: usize = 4096;
const INSERTS_PER_ITER: usize = 1024;

/// `POOL` random transitions' fields, one flat vector per field.
struct Pool {
    dims: Dims,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    mean: Vec<f32>,
    log_std: Vec<f32>,
}

impl Pool {
    fn new(dims: Dims) -> Self {
        let mut r = rng::stream(0, "replay_bench_pool");
        let mut v = |n: usize| (0..n).map(|_| r.random_range(-1.0f32..1.0)).collect();
        Self {
            dims,
            obs: v(POOL * dims.obs),
            next_obs: v(POOL * dims.obs),
            action: v(POOL * dims.action),
            reward: v(POOL),
            mean: v(POOL * dims.action),
            log_std: v(POOL * dims.action),
        }
    }

    fn get(&self, i: usize) -> Transition<'_> {
        let i = i % POOL;
        let (o, a) = (self.dims.obs, self.dims.action);
        Transition {
            obs: &self.obs[i * o..(i + 1) * o],
            action: &self.action[i * a..(i + 1) * a],
            reward: self.reward[i],
            next_obs: &self.next_obs[i * o..(i + 1) * o],
            terminated: i.is_multiple_of(1000),
            mean: &self.mean[i * a..(i + 1) * a],
            log_std: &self.log_std[i * a..(i + 1) * a],
        }
    }
}

/// A buffer filled on first use, so that a filter that skips its benchmarks skips the fill.
enum Lazy {
    Empty(Box<AnyReplay>),
    Filled(Box<AnyReplay>),
}

impl Lazy {
    fn get(&mut self, pool: &Pool, rng: &mut rng::Rng) -> &mut AnyReplay {
        if let Lazy::Empty(b) = self {
            let b = std::mem::replace(b, Box::new(AnyReplay::Fifo(tiny())));
            *self = Lazy::Filled(Box::new(fill(*b, pool, rng)));
        }
        match self {
            Lazy::Filled(b) => b,
            Lazy::Empty(_) => unreachable!("filled above"),
        }
    }
}

/// A placeholder buffer.
fn tiny() -> Fifo {
    Fifo::new(Dims::new(1, 1), 1).expect("valid setting")
}

/// `b` after pushing `N` transitions.
fn fill(mut b: AnyReplay, pool: &Pool, rng: &mut rng::Rng) -> AnyReplay {
    for i in 0..b.capacity() {
        b.push(&pool.get(i), rng);
    }
    b
}

fn report_memory(b: &AnyReplay, obs: usize) {
    let raw = b.dims().raw_bytes() * b.capacity();
    println!(
        "memory obs{obs}/{:<19} N = {}: {:>7.1} MB vs raw {:>7.1} MB ({} B/transition) = \
         {:.4}x",
        b.kind(),
        b.capacity(),
        b.heap_bytes() as f64 / 1e6,
        raw as f64 / 1e6,
        b.dims().raw_bytes(),
        b.heap_bytes() as f64 / raw as f64,
    );
}

/// `baseline/random_row_copy`: 256 random rows of `words` `f32` out of `N` rows.
fn bench_baseline(c: &mut Criterion, obs: usize, words: usize) {
    let n = DEFAULT_CAPACITY;
    let mut slab: Option<Vec<f32>> = None;
    let mut rows = vec![0.0f32; DEFAULT_BATCH_SIZE * words];
    let mut idx = vec![0usize; DEFAULT_BATCH_SIZE];
    let mut rng = rng::stream(2, "replay_bench_baseline");
    let mut group = c.benchmark_group(format!("replay/obs{obs}/baseline"));
    group.throughput(Throughput::Elements(DEFAULT_BATCH_SIZE as u64));
    group.bench_function("random_row_copy", |b| {
        // Allocated (and every page touched) on first use only.
        let slab = slab.get_or_insert_with(|| (0..n * words).map(|i| i as f32).collect());
        b.iter(|| {
            for j in idx.iter_mut() {
                *j = rng.random_range(0..n);
            }
            for (k, &j) in idx.iter().enumerate() {
                rows[k * words..(k + 1) * words].copy_from_slice(&slab[j * words..(j + 1) * words]);
            }
            black_box(rows[0]);
        })
    });
    group.finish();
}

fn bench_replay(c: &mut Criterion) {
    for obs in OBS_DIMS {
        let dims = Dims::new(obs, ACTION_DIM);
        // A stored record: obs, next obs, action, reward, terminated, mean, log-std.
        bench_baseline(c, obs, 2 * obs + 3 * ACTION_DIM + 2);
        let pool = Pool::new(dims);
        for kind in KINDS {
            let mut rng = rng::stream(1, "replay_bench");
            let cfg = ReplayConfig {
                kind,
                ..ReplayConfig::default()
            };
            // Memory is allocated up front (`heap_bytes` does not grow as the buffer fills).
            let empty = cfg.build(dims).expect("valid setting");
            report_memory(&empty, obs);
            // Filled on first use, so a filter that skips this buffer skips the fill too.
            let mut state = Lazy::Empty(Box::new(empty));
            let mut batch = Batch::new(dims, DEFAULT_BATCH_SIZE);
            let mut group = c.benchmark_group(format!("replay/obs{obs}/{kind}"));

            group.throughput(Throughput::Elements(INSERTS_PER_ITER as u64));
            let mut next = 0usize;
            group.bench_function("insert", |b| {
                let buffer = state.get(&pool, &mut rng);
                b.iter(|| {
                    for _ in 0..INSERTS_PER_ITER {
                        buffer.push(&pool.get(next), &mut rng);
                        next += 1;
                    }
                })
            });

            group.throughput(Throughput::Elements(DEFAULT_BATCH_SIZE as u64));
            group.bench_function("sample", |b| {
                let buffer = state.get(&pool, &mut rng);
                b.iter(|| {
                    buffer.sample(DEFAULT_BATCH_SIZE, &mut rng, &mut batch);
                    black_box(batch.reward()[0]);
                })
            });

            group.throughput(Throughput::Elements(DEFAULT_BATCH_SIZE as u64 + 1));
            group.bench_function("step", |b| {
                let buffer = state.get(&pool, &mut rng);
                b.iter(|| {
                    buffer.push(&pool.get(next), &mut rng);
                    next += 1;
                    buffer.sample(DEFAULT_BATCH_SIZE, &mut rng, &mut batch);
                    black_box(batch.reward()[0]);
                })
            });
            group.finish();
        }
    }
}

fn main() {
    // No plots: criterion's plotters backend needs system fonts, which headless machines lack.
    let mut c = Criterion::default().without_plots().configure_from_args();
    bench_replay(&mut c);
    c.final_summary();
}
