//! One PPO / policy-consolidation update (the part of the chapter-4 loop that is not the
//! environment) at Table 4.1's HalfCheetah sizes: observation 17, action 6, 64-64 ReLU
//! networks, a separate value network, horizon 2048, 32 minibatches of 64, 10 epochs. The
//! rollout is synthetic (Gaussian observations and rewards), filled once and cloned into each
//! measured update, so the timing is the update alone.
//!
//! Cases: `clip` (plain PPO: π1 and V), `cascade8` (the PC agent, N = 8 policies and V: what
//! issue 29's "PC within 0.6× of PPO" is about, with the environment's share added back from
//! `bench/ppo_vs_sb3.py`). Run: `cargo bench --bench ppo` (add
//! `-- --warm-up-time 1 --measurement-time 5` for a quick look).

use std::hint::black_box;

use cascade_rl::agent::ppo::{Objective, Ppo, PpoParams, ValueNet};
use cascade_rl::rng;
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use rand_distr::{Distribution, StandardNormal};

const OBS: usize = 17;
const ACT: usize = 6;

/// An agent with a full rollout of synthetic steps (and the next observation).
fn filled(objective: Objective) -> (Ppo, Vec<f32>) {
    let mut params = PpoParams {
        objective,
        value_net: ValueNet::Separate,
        ..PpoParams::default()
    };
    if objective == Objective::Cascade {
        params.cascade.beta = 0.5;
    }
    let mut agent = Ppo::new(
        OBS,
        &[-1.0; ACT],
        &[1.0; ACT],
        params,
        rng::stream(0, "bench_ppo_agent"),
    );
    let mut r = rng::stream(0, "bench_ppo_data");
    let mut obs = vec![0.0f32; OBS];
    let mut gauss = |o: &mut [f32]| {
        for v in o.iter_mut() {
            *v = StandardNormal.sample(&mut r);
        }
    };
    let mut step = 0;
    while !agent.rollout_full() {
        gauss(&mut obs);
        agent.act(&obs);
        step += 1;
        agent.observe(f64::from(obs[0]), step % 1000 == 0, None);
    }
    gauss(&mut obs);
    (agent, obs)
}

fn update(c: &mut Criterion) {
    let mut g = c.benchmark_group("ppo_update");
    g.sample_size(10);
    for (name, objective) in [("clip", Objective::Clip), ("cascade8", Objective::Cascade)] {
        let (agent, next) = filled(objective);
        g.bench_function(name, |b| {
            b.iter_batched(
                || agent.clone(),
                |mut a| black_box(a.update(&next)),
                BatchSize::LargeInput,
            )
        });
    }
    g.finish();
}

criterion_group!(benches, update);
criterion_main!(benches);
