//! Throughput of the deep agents of chapter 3 (soft Q-learning, §3.3.2–3.3.3):
//! - `act`: one environment step of the acting loop — batch-1 forward of the Q network,
//!   the soft-policy draw (ε = 0) and a CartPole-v1 step (reset when an episode ends);
//! - `update`: single-sample updates (forward of `s` and of `s'` through the target network,
//!   soft value, loss head, backward, Adam on the shared and task parameters, soft target
//!   update), 64 per iteration as at the end of an episode (throughput in updates);
//! - `chain_step`: one Euler step of the 30-variable Benna-Fusi chain over the network's
//!   shared parameters;
//! - `online_step`: the online agent of §3.3.3 (100-50 net): act + env step + one update
//!   (+ one chain step for Benna-Fusi) per environment step.
//!
//! Run: `cargo bench --bench soft_q` (add `-- --warm-up-time 1 --measurement-time 3` for a
//! quick look). `bench/compare_pytorch.py` runs this bench and the same loops in PyTorch and
//! prints the ratios.

use std::hint::black_box;

use cascade_rl::agent::soft_q::{ChainSpec, Consolidation, SoftQ, SoftQParams, TargetUpdate};
use cascade_rl::env::{CartPole, Env};
use cascade_rl::memory::{BennaFusiChain, ChainParams};
use cascade_rl::rng;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

/// The thesis' multi-task agent (400-200) with its replay filled from a random policy.
fn filled_agent(consolidation: Consolidation) -> SoftQ {
    filled_agent_with(consolidation, TargetUpdate::Update)
}

/// [`filled_agent`] with the target network moved per `target_update`.
fn filled_agent_with(consolidation: Consolidation, target_update: TargetUpdate) -> SoftQ {
    let mut agent = SoftQ::new(
        4,
        2,
        2,
        SoftQParams {
            target_update,
            ..SoftQParams::default()
        },
        consolidation,
        rng::stream(0, "bench"),
    )
    .expect("valid agent");
    let mut env = CartPole::new().with_time_limit();
    let mut obs = env.reset(Some(1));
    for i in 0..2000 {
        let a = i % 2;
        let st = env.step(&a);
        agent
            .observe(&obs, a, st.reward, &st.obs, st.terminated, st.truncated)
            .expect("finite");
        obs = if st.done() { env.reset(None) } else { st.obs };
    }
    agent
}

fn bf(g12: f64) -> Consolidation {
    Consolidation::BennaFusi(ChainSpec {
        g12,
        ..ChainSpec::default()
    })
}

fn act(c: &mut Criterion) {
    let mut g = c.benchmark_group("soft_q_act");
    g.throughput(Throughput::Elements(1));
    let mut agent = filled_agent(Consolidation::None);
    // ε = 0: every step draws from the soft policy.
    agent.set_epsilon(0.0);
    let mut env = CartPole::new().with_time_limit();
    let mut obs = env.reset(Some(2));
    g.bench_function("cartpole_400-200", |b| {
        b.iter(|| {
            let a = agent.act(&obs);
            let st = env.step(&a);
            obs = if st.done() { env.reset(None) } else { st.obs };
            black_box(a)
        })
    });
    g.finish();
}

fn update(c: &mut Criterion) {
    let mut g = c.benchmark_group("soft_q_update");
    g.throughput(Throughput::Elements(64));
    for (name, cons) in [
        ("control_400-200", Consolidation::None),
        ("benna_fusi_400-200", bf(0.001625)),
    ] {
        let mut agent = filled_agent(cons);
        // Past Adam's first ~17,000 steps (bias correction of the second moment = 1 in f32),
        // where a long run spends nearly all of its updates.
        for _ in 0..(20_000 / 64) {
            agent.train().expect("finite");
        }
        g.bench_function(name, |b| {
            b.iter(|| black_box(agent.train().expect("finite")))
        });
    }
    // The thesis author's schedule (the multi-task figure configs): the target moves once per
    // episode, so an episode's end is 64 updates and one soft update.
    for (name, cons) in [
        ("control_400-200_target_per_episode", Consolidation::None),
        ("benna_fusi_400-200_target_per_episode", bf(0.001625)),
    ] {
        let mut agent = filled_agent_with(cons, TargetUpdate::Episode);
        for _ in 0..(20_000 / 64) {
            agent.end_episode().expect("finite");
        }
        g.bench_function(name, |b| {
            b.iter(|| black_box(agent.end_episode().expect("finite")))
        });
    }
    g.finish();
}

fn chain_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("bf_chain_step");
    g.throughput(Throughput::Elements(1));
    for (name, len, g12, dt) in [
        (
            "30var_400-200_82000params",
            4 * 400 + 400 * 200 + 200 * 2,
            0.001625,
            64.0,
        ),
        (
            "30var_100-50_5500params",
            4 * 100 + 100 * 50 + 50 * 2,
            0.01,
            1.0,
        ),
    ] {
        let p = ChainParams::new(30, g12, dt, true, 1.0).expect("stable");
        let mut chain = BennaFusiChain::<f32>::zeros(p, len);
        let mut r = rng::stream(3, "bench");
        chain.init_normal(&mut r, |_| 1e-3);
        let mut u1 = vec![0.01f32; len];
        g.bench_function(name, |b| b.iter(|| chain.step(black_box(&mut u1))));
    }
    g.finish();
}

fn online_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("soft_q_online_step");
    g.throughput(Throughput::Elements(1));
    for (name, cons) in [
        ("control_100-50", Consolidation::None),
        ("benna_fusi_100-50", bf(0.01)),
    ] {
        let mut agent = SoftQ::new(
            4,
            2,
            1,
            SoftQParams::online(),
            cons,
            rng::stream(4, "bench"),
        )
        .expect("valid");
        let mut env = CartPole::new().with_time_limit();
        let mut obs = env.reset(Some(5));
        g.bench_function(name, |b| {
            b.iter(|| {
                let a = agent.act(&obs);
                let st = env.step(&a);
                agent
                    .observe(&obs, a, st.reward, &st.obs, st.terminated, st.truncated)
                    .expect("finite");
                obs = if st.done() {
                    agent.end_episode().expect("finite");
                    env.reset(None)
                } else {
                    st.obs
                };
            })
        });
    }
    g.finish();
}

criterion_group!(benches, act, update, chain_step, online_step);
criterion_main!(benches);
