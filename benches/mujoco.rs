//! MuJoCo throughput (feature `mujoco`): environment steps per second of each body, against
//! raw physics, and vectorised.
//!
//! Per body, each iteration runs a fixed 1000 environment steps (`Throughput::Elements`:
//! steps/s), driven by 1000 uniformly random actions drawn once before timing:
//! - `raw/<body>`: the physics alone — `ctrl ← action`, then `mj_step` × frame skip on the
//!   same compiled model, from the same start state every iteration;
//! - `env/<body>`: `MujocoEnv::step` over the very same trajectory (same model, start state
//!   and actions, termination ignored, so the physics is bit for bit the same work): the
//!   difference to `raw` is the env's overhead (copying the action, `mj_rnePostConstraint`,
//!   the observation, reward and health check);
//! - `episodes/<body>`: training-like — the env in its 1000-step `TimeLimit`, reset whenever an
//!   episode ends (Walker2d and Humanoid fall within a few dozen random steps, so resets are
//!   part of the cost);
//! - `vec/<body>/<n>x<threads>t`: a `VecEnv` of `n` such copies (same-step auto-reset) on
//!   1 or 2 threads; throughput counts the steps of all copies.
//!
//! - `robosumo/episodes` and `robosumo/vec/<n>x<threads>t`: the two-player RoboSumo ring
//!   (both players stepped per env step, random actions, an episode reset when someone is
//!   out or at the 500-step limit), alone and as a `VecEnv` of `n` copies on 1 or 2 threads.
//!
//! Run: `cargo bench --features mujoco --bench mujoco -- --warm-up-time 1 --measurement-time 3`
//! (append a filter such as `Humanoid` or `raw/` to run a part).

use cascade_rl::env::mujoco::{Body, MujocoEnv};
use cascade_rl::env::{Env, TimeLimit, VecEnv};
use cascade_rl::rng;
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use mujoco_rs::prelude::MjData;
use rand::Rng as _;

/// Environment steps per iteration.
const STEPS: usize = 1000;

/// `STEPS` random actions in the env's action range.
fn actions(env: &MujocoEnv, n: usize) -> Vec<Vec<f64>> {
    let cascade_rl::env::Space::Box { low, high } = env.action_space() else {
        unreachable!("MuJoCo actions are boxes")
    };
    let mut rng = rng::stream(0, "bench_actions");
    (0..n)
        .map(|_| {
            (low.iter().zip(&high))
                .map(|(&l, &h)| rng.random_range(l..h))
                .collect()
        })
        .collect()
}

fn single(c: &mut Criterion) {
    for body in Body::ALL {
        let mut g = c.benchmark_group("mujoco");
        g.throughput(Throughput::Elements(STEPS as u64));
        let mut env = MujocoEnv::new(body).expect("MuJoCo env");
        env.reset(Some(0));
        let (qpos, qvel) = (env.qpos().to_vec(), env.qvel().to_vec());
        let acts = actions(&env, STEPS);

        // Raw physics on a second copy of the same model.
        let model = Box::new(env.mj_data().model().clone());
        let mut data = MjData::new(model);
        let skip = body.frame_skip();
        g.bench_function(BenchmarkId::new("raw", body.id()), |b| {
            b.iter(|| {
                data.reset();
                data.qpos_mut().copy_from_slice(&qpos);
                data.qvel_mut().copy_from_slice(&qvel);
                data.forward();
                for a in &acts {
                    data.ctrl_mut().copy_from_slice(a);
                    for _ in 0..skip {
                        data.step();
                    }
                }
                data.qpos()[0]
            })
        });

        g.bench_function(BenchmarkId::new("env", body.id()), |b| {
            b.iter(|| {
                env.reset_to(&qpos, &qvel);
                let mut r = 0.0;
                for a in &acts {
                    r += env.step(a).reward;
                }
                r
            })
        });

        let mut limited = MujocoEnv::new(body).expect("MuJoCo env").with_time_limit();
        limited.reset(Some(0));
        g.bench_function(BenchmarkId::new("episodes", body.id()), |b| {
            b.iter(|| {
                let mut r = 0.0;
                for a in &acts {
                    let s = limited.step(a);
                    r += s.reward;
                    if s.terminated || s.truncated {
                        limited.reset(None);
                    }
                }
                r
            })
        });
        g.finish();
    }
}

fn vectorised(c: &mut Criterion) {
    const COPIES: usize = 8;
    for body in Body::ALL {
        let mut g = c.benchmark_group("mujoco/vec");
        g.throughput(Throughput::Elements((STEPS * COPIES) as u64));
        g.sample_size(10);
        let acts = actions(&MujocoEnv::new(body).expect("MuJoCo env"), STEPS * COPIES);
        for threads in [1, 2] {
            let mut v: VecEnv<TimeLimit<MujocoEnv>> = VecEnv::from_fn(COPIES, threads, |_| {
                MujocoEnv::new(body).expect("MuJoCo env").with_time_limit()
            });
            v.reset(Some(0));
            let id = format!("{}/{COPIES}x{threads}t", body.id());
            g.bench_function(id, |b| {
                b.iter(|| {
                    let mut r = 0.0;
                    for batch in acts.chunks(COPIES) {
                        r += v.step(batch).reward.iter().sum::<f64>();
                    }
                    r
                })
            });
        }
        g.finish();
    }
}

fn robosumo(c: &mut Criterion) {
    use cascade_rl::env::robosumo::{ACT_DIM, JointView, RoboSumo, TRAIN_STEPS};
    const COPIES: usize = 8;
    let make = || JointView(RoboSumo::new(TRAIN_STEPS).expect("the RoboSumo scene"));
    let mut r = rng::stream(0, "bench_actions");
    let acts: Vec<Vec<f64>> = (0..STEPS * COPIES)
        .map(|_| {
            (0..2 * ACT_DIM)
                .map(|_| r.random_range(-1.0..1.0))
                .collect()
        })
        .collect();
    let mut g = c.benchmark_group("robosumo");
    g.sample_size(10);
    g.throughput(Throughput::Elements(STEPS as u64));
    let mut env = make();
    env.reset(Some(0));
    g.bench_function("episodes", |b| {
        b.iter(|| {
            let mut total = 0.0;
            for a in &acts[..STEPS] {
                let st = env.step(a);
                total += st.reward;
                if st.done() {
                    env.reset(None);
                }
            }
            total
        })
    });
    g.throughput(Throughput::Elements((STEPS * COPIES) as u64));
    for threads in [1, 2] {
        let mut v: VecEnv<JointView> = VecEnv::from_fn(COPIES, threads, |_| make());
        v.reset(Some(0));
        g.bench_function(format!("vec/{COPIES}x{threads}t"), |b| {
            b.iter(|| {
                let mut r = 0.0;
                for batch in acts.chunks(COPIES) {
                    r += v.step(batch).reward.iter().sum::<f64>();
                }
                r
            })
        });
    }
    g.finish();
}

/// The whole self-play loop of §4.7.2 (`experiment::self_play::run_one`): 16 rings, both
/// players acting with the policy-consolidation agent (8 networks, Table 4.1's self-play
/// column), rollouts of 16 × 256 steps then 6 epochs over them in one minibatch of 4096 (the
/// size of Table 4.1's 32 minibatches of 16 × 8192), from a fresh unit to its first update. Per
/// step this is the full-scale mix of stepping and learning; elements are player 0's steps.
/// Threads: the rings step in parallel (the rest is sequential).
fn self_play_loop(c: &mut Criterion) {
    use cascade_rl::agent::ppo::PpoParams;
    use cascade_rl::experiment::ppo_shared::PpoAgentSpec;
    use cascade_rl::experiment::self_play::{SelfPlayConfig, run_one};
    use cascade_rl::memory::policy::CascadeParams;
    use cascade_rl::run::rundir::RunControl;
    const ROLLOUT: u64 = 16 * 256;
    let cfg = SelfPlayConfig {
        total_steps: ROLLOUT,
        curriculum_fraction: 0.15,
        snapshot_every: 1000,
        checkpoint_every: 1 << 40,
        episode_steps: 500,
        agents: vec![],
        ppo: PpoParams {
            num_envs: 16,
            horizon: 256,
            epochs: 6,
            minibatches: 1,
            gamma: 0.995,
            learning_rate: 1e-4,
            cascade: CascadeParams {
                omega12: 0.25,
                beta: 0.1,
                ..CascadeParams::default()
            },
            ..PpoParams::default()
        },
        figure_note: None,
    };
    let spec = |objective: &str, name: &str| -> PpoAgentSpec {
        toml::from_str(&format!("name = \"{name}\"\nobjective = \"{objective}\"")).expect("spec")
    };
    let mut g = c.benchmark_group("self_play_loop");
    g.sample_size(10);
    g.throughput(Throughput::Elements(ROLLOUT));
    for (objective, name) in [("cascade", "pc"), ("clip", "clip")] {
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("threads");
            g.bench_function(format!("{name}/16x256/{threads}t"), |b| {
                b.iter(|| {
                    let dir = tempfile::tempdir().expect("temp dir");
                    let spec = spec(objective, name);
                    pool.install(|| {
                        run_one(&cfg, 1.0, &spec, 0, dir.path(), &RunControl::default())
                    })
                    .expect("self-play run")
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, single, vectorised, robosumo, self_play_loop);
criterion_main!(benches);
