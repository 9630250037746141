//! Grid-world Q(λ) throughput: environment steps per second of the act → step → update loop,
//! for the three agents of thesis §3.3.1 — the control (`Consolidation::None`), the Benna-Fusi
//! agent (N = 3, g12 = 1e-5) and the modified Benna-Fusi agent (as Benna-Fusi, flows scaled by
//! 10 · e(s, a)) — with `QLambdaParams::default()` (Table 3.1) on the 10×10 `GridWorld`
//! (goal upper right, pick-up reward 10) in a `TimeLimit` of 20,000 steps.
//!
//! Each agent is first trained for 200 episodes so that episodes have realistic lengths (the
//! mean length of the last 100 is printed to stderr). One iteration then runs a fixed 10,000
//! environment steps, carrying the episode over from the previous iteration, resetting the
//! environment and calling `end_episode` whenever an episode ends; the agent keeps learning
//! throughout, as in the experiments. Throughput is `Throughput::Elements(10_000)`: steps/s.
//!
//! Run: `cargo bench --bench gridworld -- --warm-up-time 1 --measurement-time 3`
//! (append a filter such as `modified` to run one agent).

use cascade_rl::agent::{Consolidation, QLambda, QLambdaParams};
use cascade_rl::env::{Corner, Env, GridWorld, TimeLimit};
use cascade_rl::memory::FlowScaling;
use cascade_rl::rng;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

/// Environment steps per benchmark iteration.
const STEPS_PER_ITER: u64 = 10_000;
/// Training episodes before measuring.
const WARM_UP_EPISODES: u64 = 200;
/// Side of the grid and the step limit of Table 3.1.
const GRID_SIZE: usize = 10;
const MAX_STEPS: u64 = 20_000;
const PICKUP_REWARD: f64 = 10.0;

/// An agent in the middle of an episode.
struct Runner {
    agent: QLambda,
    env: TimeLimit<GridWorld>,
    /// The current observation.
    s: usize,
}

impl Runner {
    fn new(consolidation: Consolidation) -> Self {
        let seed = 0;
        let mut env = TimeLimit::new(
            GridWorld::new(GRID_SIZE, Corner::UpperRight, PICKUP_REWARD),
            MAX_STEPS,
        );
        let agent = QLambda::new(
            QLambdaParams::default(),
            consolidation,
            env.inner().n_states(),
            cascade_rl::env::grid_world::N_ACTIONS,
            rng::stream(seed, "agent"),
        )
        .expect("Table 3.1 chain settings are stable");
        let s = env.reset(Some(rng::derive_seed(seed, "env")));
        Self { agent, env, s }
    }

    /// One act → step → update; returns whether the episode ended (and a new one began).
    #[inline]
    fn step(&mut self) -> bool {
        let a = self.agent.act(self.s);
        let step = self.env.step(&a);
        self.agent
            .update(self.s, a, step.reward, step.obs, step.terminated);
        if step.done() {
            self.agent.end_episode();
            self.s = self.env.reset(None);
            true
        } else {
            self.s = step.obs;
            false
        }
    }

    /// Train for `episodes` whole episodes; returns the mean length of the last 100.
    fn warm_up(&mut self, episodes: u64) -> f64 {
        let mut lengths = Vec::new();
        let mut length = 0u64;
        while (lengths.len() as u64) < episodes {
            length += 1;
            if self.step() {
                lengths.push(length);
                length = 0;
            }
        }
        let tail = &lengths[lengths.len().saturating_sub(100)..];
        tail.iter().sum::<u64>() as f64 / tail.len() as f64
    }

    /// `n` environment steps, across episode boundaries; returns the episodes finished.
    fn run(&mut self, n: u64) -> u64 {
        (0..n).map(|_| u64::from(self.step())).sum()
    }
}

fn bench_agents(c: &mut Criterion) {
    let agents = [
        ("control", Consolidation::None),
        (
            "benna_fusi",
            Consolidation::BennaFusi {
                n_variables: 3,
                g12: 1e-5,
            },
        ),
        (
            "modified",
            Consolidation::Modified {
                n_variables: 3,
                g12: 1e-5,
                trace_scale: 10.0,
                scaling: FlowScaling::Inflow,
            },
        ),
    ];
    let mut group = c.benchmark_group("gridworld_q_lambda");
    // An iteration takes milliseconds; 20 samples fit a few seconds of measurement.
    group.sample_size(20);
    group.throughput(Throughput::Elements(STEPS_PER_ITER));
    for (name, consolidation) in agents {
        // Skip the warm-up of agents the command-line filter leaves out (it costs seconds).
        let mut runner: Option<Runner> = None;
        group.bench_function(name, |b| {
            let runner = runner.get_or_insert_with(|| {
                let mut r = Runner::new(consolidation);
                let mean = r.warm_up(WARM_UP_EPISODES);
                eprintln!(
                    "{name}: mean episode length over warm-up episodes \
                     {}..{WARM_UP_EPISODES}: {mean:.1} steps",
                    WARM_UP_EPISODES.saturating_sub(100) + 1
                );
                r
            });
            b.iter(|| std::hint::black_box(runner.run(STEPS_PER_ITER)))
        });
    }
    group.finish();
}

// No plots: criterion's plotters backend needs system fonts, which headless machines lack.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = bench_agents
}
criterion_main!(benches);
