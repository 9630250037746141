//! Environment throughput: steps per second of a single CartPole-v1, Catcher and Pendulum-v1,
//! each inside its standard `TimeLimit` (500, 500 and 200 steps), driven by uniformly random
//! actions from a fixed random stream (Pendulum: torques uniform in `[-2, 2)`).
//!
//! One iteration runs a fixed 10,000 steps, carrying the episode over from the previous
//! iteration and resetting whenever an episode ends (resets are part of the cost, as in
//! training). Throughput is `Throughput::Elements(10_000)`: steps/s. Drawing the random action
//! is included; it is a small part of the cost.
//!
//! Run: `cargo bench --bench envs -- --warm-up-time 1 --measurement-time 3`
//! (append a filter such as `catcher` to run one environment).

use cascade_rl::env::{CartPole, Catcher, Env, Pendulum, TimeLimit};
use cascade_rl::rng::{self, Rng};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::Rng as _;

/// Environment steps per benchmark iteration.
const STEPS_PER_ITER: u64 = 10_000;

/// An environment in the middle of an episode, with its action source.
struct Runner<E: Env> {
    env: E,
    rng: Rng,
    act: fn(&mut Rng) -> E::Action,
}

impl<E: Env> Runner<E> {
    fn new(mut env: E, act: fn(&mut Rng) -> E::Action) -> Self {
        env.reset(Some(0));
        Self {
            env,
            rng: rng::stream(0, "bench_actions"),
            act,
        }
    }

    /// `n` steps across episode boundaries; returns the number of episodes finished.
    fn run(&mut self, n: u64) -> u64 {
        let mut episodes = 0;
        for _ in 0..n {
            let a = (self.act)(&mut self.rng);
            let s = self.env.step(&a);
            std::hint::black_box(&s.obs);
            if s.done() {
                self.env.reset(None);
                episodes += 1;
            }
        }
        episodes
    }
}

fn coin(rng: &mut Rng) -> usize {
    rng.random_range(0..2)
}

fn torque(rng: &mut Rng) -> Vec<f64> {
    vec![rng.random_range(-2.0..2.0)]
}

fn bench_envs(c: &mut Criterion) {
    let mut group = c.benchmark_group("env_steps");
    group.throughput(Throughput::Elements(STEPS_PER_ITER));
    let mut cart_pole: Runner<TimeLimit<CartPole>> =
        Runner::new(CartPole::new().with_time_limit(), coin);
    group.bench_function("cart_pole", |b| {
        b.iter(|| std::hint::black_box(cart_pole.run(STEPS_PER_ITER)))
    });
    let mut catcher: Runner<TimeLimit<Catcher>> =
        Runner::new(Catcher::new().with_time_limit(), coin);
    group.bench_function("catcher", |b| {
        b.iter(|| std::hint::black_box(catcher.run(STEPS_PER_ITER)))
    });
    let mut pendulum: Runner<TimeLimit<Pendulum>> =
        Runner::new(Pendulum::default().with_time_limit(), torque);
    group.bench_function("pendulum", |b| {
        b.iter(|| std::hint::black_box(pendulum.run(STEPS_PER_ITER)))
    });
    group.finish();
}

// No plots: criterion's plotters backend needs system fonts, which headless machines lack.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = bench_envs
}
criterion_main!(benches);
