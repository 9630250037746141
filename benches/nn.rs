//! Network throughput: one MLP training step (forward + MSE + backward + Adam) at the sizes
//! of design.md's table, the batch-1 forward used for acting, one full SAC update (2×256
//! networks, batch 256), and the machine's matrix-multiply ceiling measured with the same gemm
//! so the SAC update's fraction of it can be read off.
//!
//! Run: `cargo bench --bench nn` (add `-- --warm-up-time 1 --measurement-time 3` for a quick
//! look). The FLOP counts are printed once at the start.

use std::hint::black_box;

use cascade_rl::agent::sac::{BatchRef, Sac, SacParams};
use cascade_rl::nn::{Adam, AdamParams, Mlp, Workspace, mlp};
use cascade_rl::rng;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::Rng as _;

fn random(n: usize, r: &mut rng::Rng) -> Vec<f32> {
    (0..n).map(|_| r.random_range(-1.0..1.0)).collect()
}

/// Multiply-adds of forward + backward (weights and inputs) for an MLP at batch `b`:
/// forward `b·Σ in·out`, backward twice that (∂W and ∂x), so `3 b Σ in·out` MACs = 6 b Σ FLOPs.
fn mlp_train_flops(sizes: &[usize], b: usize) -> f64 {
    6.0 * b as f64 * sizes.windows(2).map(|w| (w[0] * w[1]) as f64).sum::<f64>()
}

fn train_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("mlp_train_step");
    for (sizes, batch) in [
        (vec![17, 256, 256, 6], 256),
        (vec![8, 64, 64, 2], 64),
        (vec![4, 400, 200, 2], 1),
    ] {
        let mut r = rng::stream(0, "bench");
        let mut net = Mlp::new(&sizes, 0, &mut r);
        let mut adam = Adam::new(net.params().len(), AdamParams::default());
        // A pool of different samples, cycled: training on one fixed sample drives the
        // gradients (and Adam's second moments) into subnormal floats, which is not what
        // training looks like and is two orders of magnitude slower.
        let pool = 64;
        let xs = random(pool * batch * sizes[0], &mut r);
        let ts = random(pool * batch * sizes[sizes.len() - 1], &mut r);
        let (nx, nt) = (batch * sizes[0], batch * sizes[sizes.len() - 1]);
        let mut ws = Workspace::default();
        let mut d = vec![0.0f32; nt];
        let mut k = 0;
        g.throughput(Throughput::Elements(1));
        let name = format!(
            "{}_b{batch}",
            sizes
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join("-")
        );
        g.bench_function(name, |bench| {
            bench.iter(|| {
                k = (k + 1) % pool;
                let (x, t) = (&xs[k * nx..(k + 1) * nx], &ts[k * nt..(k + 1) * nt]);
                let y = net.forward(x, batch, 0, &mut ws);
                for ((d, y), t) in d.iter_mut().zip(y).zip(t) {
                    *d = (y - t) / batch as f32;
                }
                net.zero_grad();
                net.backward(&d, 0, &mut ws);
                let (p, gr) = net.params_and_grads();
                adam.step(p, gr);
            })
        });
    }
    g.finish();
}

fn forward_one(c: &mut Criterion) {
    let mut g = c.benchmark_group("mlp_forward_batch1");
    for sizes in [
        vec![17, 256, 256, 6],
        vec![8, 64, 64, 2],
        vec![4, 400, 200, 2],
    ] {
        let mut r = rng::stream(1, "bench");
        let net = Mlp::new(&sizes, 0, &mut r);
        let x = random(sizes[0], &mut r);
        let mut ws = Workspace::default();
        g.throughput(Throughput::Elements(1));
        let name = sizes
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .join("-");
        g.bench_function(name, |b| {
            b.iter(|| black_box(net.forward(&x, 1, 0, &mut ws)[0]))
        });
    }
    g.finish();
}

/// FLOPs of one SAC update at batch 256. With `W` a network's weight count, a forward pass
/// costs `2BW`, a backward pass with weight and input gradients `4BW`, an input-only backward
/// `2BW`. Q1: two forwards (buffer and policy actions), one full backward, one input-only
/// (∂Q1/∂a) = 10BW; Q2: two forwards and a backward = 8BW; V: 6BW; V_target: 2BW; π: 6BW.
fn sac_update_flops(od: usize, ad: usize, h: usize) -> f64 {
    let weights = |sizes: &[usize]| sizes.windows(2).map(|w| (w[0] * w[1]) as f64).sum::<f64>();
    let wq = weights(&[od + ad, h, h, 1]);
    let wv = weights(&[od, h, h, 1]);
    let wp = weights(&[od, h, h, 2 * ad]);
    256.0 * (18.0 * wq + 8.0 * wv + 6.0 * wp)
}

fn sac_update(c: &mut Criterion) {
    let (od, ad) = (17, 6);
    let mut r = rng::stream(2, "bench");
    let n = 256;
    let data = [
        random(n * od, &mut r),
        random(n * ad, &mut r),
        random(n, &mut r),
        random(n * od, &mut r),
        vec![0.0; n],
    ];
    let batch = BatchRef {
        obs: &data[0],
        action: &data[1],
        reward: &data[2],
        next_obs: &data[3],
        terminated: &data[4],
    };
    let mut agent = Sac::new(od, ad, SacParams::default(), rng::stream(3, "sac"));
    let mut g = c.benchmark_group("sac_update");
    g.throughput(Throughput::Elements(1));
    g.bench_function("obs17_act6_2x256_b256", |b| {
        b.iter(|| black_box(agent.update(&batch, &[])))
    });
    // MTR-IRM: the same update plus the penalty over 20 sub-buffer batches of 256 (Table 5.1).
    let sub_obs: Vec<Vec<f32>> = (0..20).map(|_| random(n * od, &mut r)).collect();
    let irm: Vec<(f32, BatchRef<'_>)> = sub_obs
        .iter()
        .map(|o| (1.0 / 20.0, BatchRef { obs: o, ..batch }))
        .collect();
    g.bench_function("obs17_act6_2x256_b256_irm20", |b| {
        b.iter(|| black_box(agent.update(&batch, &irm)))
    });
    g.finish();
}

fn gemm_ceiling(c: &mut Criterion) {
    let m = 256;
    let mut r = rng::stream(4, "bench");
    let a = random(m * m, &mut r);
    let bm = random(m * m, &mut r);
    let mut out = vec![0.0f32; m * m];
    let mut g = c.benchmark_group("gemm_ceiling");
    // Elements = FLOPs, so criterion's "elem/s" is FLOP/s.
    g.throughput(Throughput::Elements(2 * (m * m * m) as u64));
    g.bench_function("sgemm_256", |b| {
        b.iter(|| {
            mlp::gemm_xwt(&a, &bm, &mut out, m, m, m, false);
            black_box(out[0])
        })
    });
    g.finish();
}

fn report_flops(_: &mut Criterion) {
    println!(
        "FLOPs per step: mlp 17-256-256-6 b256 = {:.3e}; SAC update (17/6, 2x256, b256) = {:.3e}",
        mlp_train_flops(&[17, 256, 256, 6], 256),
        sac_update_flops(17, 6, 256)
    );
}

criterion_group!(
    benches,
    report_flops,
    gemm_ceiling,
    train_step,
    forward_one,
    sac_update
);
criterion_main!(benches);
