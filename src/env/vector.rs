//! Vectorised stepping: `N` copies of an environment stepped together, in parallel threads
//! when that pays (the MuJoCo bodies: tens of microseconds to milliseconds per step), one after
//! another when it does not (the classic-control envs: well under a microsecond).
//!
//! **Auto-reset: same step** (Gymnasium's `AutoresetMode.SAME_STEP`, Stable-Baselines3's
//! convention). When copy `i`'s episode ends on a step, that step still reports the real
//! transition's reward and `terminated` / `truncated` flags, its last observation goes to
//! [`VecStep::final_obs`]`[i]`, the copy is reset at once (continuing its own random stream),
//! and [`VecStep::obs`]`[i]` is the first observation of the new episode — the one the next
//! action is chosen from. Every [`VecEnv::step`] therefore steps every copy once and every
//! returned transition is real (no reset-only steps, unlike the next-step mode); a learner
//! that bootstraps a truncated episode reads its value from `final_obs`.
//!
//! Results do not depend on the thread count: each copy has its own state and random stream,
//! and the results are gathered in copy order.

use rayon::prelude::*;

use super::{Env, Space};

/// What one vectorised step returns, one entry per copy.
#[derive(Debug, Clone, PartialEq)]
pub struct VecStep<O> {
    /// The observation to act on next: the next observation, or, for a copy whose episode just
    /// ended, the first observation of its new episode.
    pub obs: Vec<O>,
    /// The rewards of the transitions.
    pub reward: Vec<f64>,
    /// The transition reached a terminal state.
    pub terminated: Vec<bool>,
    /// The episode was cut short (time limit).
    pub truncated: Vec<bool>,
    /// For a copy whose episode ended on this step, the episode's last observation (the `obs`
    /// of that step before the reset); `None` for the others.
    pub final_obs: Vec<Option<O>>,
}

/// `N` copies of an environment, stepped together with same-step auto-reset (see the module
/// docs).
pub struct VecEnv<E> {
    envs: Vec<E>,
    pool: Option<rayon::ThreadPool>,
}

impl<E: std::fmt::Debug> std::fmt::Debug for VecEnv<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VecEnv")
            .field("envs", &self.envs)
            .field(
                "threads",
                &self.pool.as_ref().map_or(1, |p| p.current_num_threads()),
            )
            .finish()
    }
}

impl<E> VecEnv<E>
where
    E: Env + Send,
    E::Obs: Send,
    E::Action: Sync,
{
    /// Step `envs` together on `threads` worker threads (1: in the calling thread, no pool;
    /// 0: one per core). Panics if `envs` is empty or a thread pool cannot be started.
    pub fn new(envs: Vec<E>, threads: usize) -> Self {
        assert!(!envs.is_empty(), "a vectorised env needs at least one copy");
        let threads = match threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            t => t,
        }
        .min(envs.len());
        let pool = (threads > 1).then(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("vec-env-{i}"))
                .build()
                .expect("start the vectorised env's threads")
        });
        Self { envs, pool }
    }

    /// `n` copies made by `make(i)`.
    pub fn from_fn(n: usize, threads: usize, make: impl FnMut(usize) -> E) -> Self {
        Self::new((0..n).map(make).collect(), threads)
    }

    /// Number of copies.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false: there is at least one copy.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Worker threads (1 when stepping in the calling thread).
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, |p| p.current_num_threads())
    }

    /// The copies (e.g. to read their dynamics knobs).
    pub fn envs(&self) -> &[E] {
        &self.envs
    }

    /// The copies, mutable (e.g. to move every copy's gravity between steps).
    pub fn envs_mut(&mut self) -> &mut [E] {
        &mut self.envs
    }

    /// One copy's observation space.
    pub fn observation_space(&self) -> Space {
        self.envs[0].observation_space()
    }

    /// One copy's action space.
    pub fn action_space(&self) -> Space {
        self.envs[0].action_space()
    }

    /// Reset every copy; with a seed, copy `i` is reset with `seed + i` (as Gymnasium's vector
    /// envs do).
    pub fn reset(&mut self, seed: Option<u64>) -> Vec<E::Obs> {
        let reset = |(i, env): (usize, &mut E)| env.reset(seed.map(|s| s.wrapping_add(i as u64)));
        match &self.pool {
            None => self.envs.iter_mut().enumerate().map(reset).collect(),
            Some(pool) => {
                pool.install(|| self.envs.par_iter_mut().enumerate().map(reset).collect())
            }
        }
    }

    /// Step copy `i` with `actions[i]`, resetting the copies whose episodes end (same-step
    /// auto-reset). Panics unless there is one action per copy.
    pub fn step(&mut self, actions: &[E::Action]) -> VecStep<E::Obs> {
        assert_eq!(
            actions.len(),
            self.envs.len(),
            "one action per copy: {} copies, {} actions",
            self.envs.len(),
            actions.len()
        );
        let step = |(env, action): (&mut E, &E::Action)| {
            let s = env.step(action);
            if s.terminated || s.truncated {
                let first = env.reset(None);
                (first, s.reward, s.terminated, s.truncated, Some(s.obs))
            } else {
                (s.obs, s.reward, false, false, None)
            }
        };
        let results: Vec<_> = match &self.pool {
            None => self.envs.iter_mut().zip(actions).map(step).collect(),
            Some(pool) => pool.install(|| {
                self.envs
                    .par_iter_mut()
                    .zip(actions.par_iter())
                    .map(step)
                    .collect()
            }),
        };
        let n = results.len();
        let mut out = VecStep {
            obs: Vec::with_capacity(n),
            reward: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            final_obs: Vec::with_capacity(n),
        };
        for (obs, reward, terminated, truncated, final_obs) in results {
            out.obs.push(obs);
            out.reward.push(reward);
            out.terminated.push(terminated);
            out.truncated.push(truncated);
            out.final_obs.push(final_obs);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{CartPole, Step, TimeLimit};

    /// Counts up from its reset value; terminates on reaching 3 (reward = the count).
    #[derive(Debug)]
    struct Counter {
        start: u64,
        n: u64,
        resets: u64,
    }

    impl Env for Counter {
        type Obs = u64;
        type Action = u64;
        fn observation_space(&self) -> Space {
            Space::Discrete(4)
        }
        fn action_space(&self) -> Space {
            Space::Discrete(2)
        }
        fn reset(&mut self, seed: Option<u64>) -> u64 {
            if let Some(s) = seed {
                self.start = s % 3;
            }
            self.resets += 1;
            self.n = self.start;
            self.n
        }
        fn step(&mut self, action: &u64) -> Step<u64> {
            self.n += 1 + action;
            Step {
                obs: self.n,
                reward: self.n as f64,
                terminated: self.n >= 3,
                truncated: false,
            }
        }
    }

    fn counters(threads: usize) -> VecEnv<Counter> {
        VecEnv::from_fn(3, threads, |_| Counter {
            start: 0,
            n: 0,
            resets: 0,
        })
    }

    #[test]
    fn same_step_autoreset() {
        for threads in [1, 2] {
            let mut v = counters(threads);
            // Copy i is reset with seed 0 + i: starts 0, 1, 2.
            assert_eq!(v.reset(Some(0)), [0, 1, 2]);
            let s = v.step(&[0, 0, 0]);
            // Copy 2 reached 3: the real reward and flag, then the first obs of a new episode.
            assert_eq!(s.reward, [1.0, 2.0, 3.0]);
            assert_eq!(s.terminated, [false, false, true]);
            assert_eq!(s.final_obs, [None, None, Some(3)]);
            assert_eq!(s.obs, [1, 2, 2]);
            let s = v.step(&[0, 0, 1]);
            assert_eq!(s.obs, [2, 1, 2]);
            assert_eq!(s.final_obs, [None, Some(3), Some(4)]);
            assert_eq!(s.reward, [2.0, 3.0, 4.0]);
            let resets: Vec<u64> = v.envs().iter().map(|e| e.resets).collect();
            assert_eq!(resets, [1, 2, 3]);
        }
    }

    #[test]
    fn truncation_also_resets() {
        let mut v = VecEnv::from_fn(2, 1, |_| {
            TimeLimit::new(
                Counter {
                    start: 0,
                    n: 0,
                    resets: 0,
                },
                1,
            )
        });
        v.reset(Some(0));
        let s = v.step(&[0, 0]);
        assert_eq!(s.truncated, [true, true]);
        assert_eq!(s.terminated, [false, false]);
        assert_eq!(s.final_obs, [Some(1), Some(2)]);
        assert_eq!(s.obs, [0, 1]);
    }

    #[test]
    fn thread_count_does_not_change_results() {
        let run = |threads| {
            let mut v = VecEnv::from_fn(5, threads, |_| CartPole::new().with_time_limit());
            let mut trace = vec![v.reset(Some(11))];
            for t in 0..300usize {
                let actions: Vec<usize> = (0..5).map(|i| (t * 7 + i * 3) % 2).collect();
                let s = v.step(&actions);
                trace.push(s.obs.clone());
                trace.extend(s.final_obs.into_iter().flatten().map(|o| vec![o]));
            }
            (v.threads(), trace)
        };
        let (t1, a) = run(1);
        let (t2, b) = run(2);
        assert_eq!((t1, t2), (1, 2));
        assert_eq!(a, b);
    }

    #[test]
    #[should_panic(expected = "one action per copy")]
    fn wrong_number_of_actions_panics() {
        counters(1).step(&[0]);
    }
}
