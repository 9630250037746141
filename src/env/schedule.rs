//! What changes over time: the schedules that make a task non-stationary.

/// Switches between `n_tasks` tasks every `episodes_per_epoch` episodes, in rotation
/// (§3.3.1: the grid world's goal alternates between two corners every 10,000 episodes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TaskSwitch {
    /// Episodes per epoch (one task per epoch).
    pub episodes_per_epoch: u64,
    /// Number of tasks in the rotation.
    pub n_tasks: usize,
}

impl TaskSwitch {
    /// The epoch that global episode `episode` (0-based) belongs to.
    pub fn epoch(&self, episode: u64) -> u64 {
        episode / self.episodes_per_epoch
    }

    /// The task active during global episode `episode`.
    pub fn task(&self, episode: u64) -> usize {
        (self.epoch(episode) % self.n_tasks as u64) as usize
    }

    /// The task active during `epoch`.
    pub fn task_of_epoch(&self, epoch: u64) -> usize {
        (epoch % self.n_tasks as u64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotates_every_epoch() {
        let s = TaskSwitch {
            episodes_per_epoch: 3,
            n_tasks: 2,
        };
        let tasks: Vec<usize> = (0..9).map(|e| s.task(e)).collect();
        assert_eq!(tasks, [0, 0, 0, 1, 1, 1, 0, 0, 0]);
        assert_eq!(s.epoch(8), 2);
    }
}

/// How a dynamics parameter (gravity, §5.4) moves over training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScheduleKind {
    /// Constant at `from`.
    Fixed,
    /// From `from` to `to` linearly over `steps`, then held at `to`.
    Linear,
    /// Between `from` and `to` as a sine with period `steps`, starting at `from`:
    /// `from + (to − from) · (1 − cos(2π t / steps)) / 2`. Fig 5.3(c): `steps` = 4 M over a
    /// 12 M-step run gives the thesis' 3 full cycles.
    Sine,
    /// Uniformly random in `[from, to)`, redrawn every `interval` steps (the multitask
    /// setting of §5.9 / Fig 5.12). Draw `k` (steps `k·interval … (k+1)·interval − 1`) comes
    /// from its own generator, seeded by the run seed and `k`
    /// ([`ValueSchedule::value_at_seeded`]), so the value at any step is a pure function of
    /// `(seed, step)`: nothing to checkpoint, and a resumed run sees the same gravities.
    Uniform,
}

/// A value that changes with the environment step, updated every `interval` steps
/// (Fig 5.3: fixed −9.81; linear −7 → −17 over 5 M steps; sine between −7 and −17 with
/// period 4 M; updated every 1000 steps). Values are in the convention of the environment's
/// own gravity setter.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValueSchedule {
    /// The shape.
    pub kind: ScheduleKind,
    /// Start value (the constant, for `fixed`).
    pub from: f64,
    /// End value (`linear`) or the other extreme (`sine`); unused for `fixed`.
    #[serde(default)]
    pub to: f64,
    /// Ramp length (`linear`) or period (`sine`) in environment steps.
    #[serde(default = "default_schedule_steps")]
    pub steps: u64,
    /// The value is recomputed every `interval` steps and held in between (Table 5.1: 1000).
    #[serde(default = "default_interval")]
    pub interval: u64,
}

fn default_schedule_steps() -> u64 {
    1
}

fn default_interval() -> u64 {
    1000
}

impl ValueSchedule {
    /// A constant.
    pub fn fixed(value: f64) -> Self {
        Self {
            kind: ScheduleKind::Fixed,
            from: value,
            to: value,
            steps: 1,
            interval: 1,
        }
    }

    /// The value in force at environment step `t` (0-based); `uniform` draws with seed 0
    /// (runs use [`ValueSchedule::value_at_seeded`]).
    pub fn value_at(&self, t: u64) -> f64 {
        self.value_at_seeded(t, 0)
    }

    /// The value in force at environment step `t` of the run seeded with `seed` (only
    /// `uniform` depends on the seed).
    pub fn value_at_seeded(&self, t: u64, seed: u64) -> f64 {
        let block = t / self.interval.max(1);
        let t = block * self.interval.max(1);
        let steps = self.steps.max(1) as f64;
        match self.kind {
            ScheduleKind::Fixed => self.from,
            ScheduleKind::Linear => {
                let f = (t as f64 / steps).min(1.0);
                self.from + (self.to - self.from) * f
            }
            ScheduleKind::Sine => {
                let phase = 2.0 * std::f64::consts::PI * t as f64 / steps;
                self.from + (self.to - self.from) * 0.5 * (1.0 - phase.cos())
            }
            ScheduleKind::Uniform => {
                use rand::Rng as _;
                let base = crate::rng::derive_seed(seed, "gravity");
                let u: f64 = crate::rng::stream(base.wrapping_add(block), "uniform").random();
                self.from + (self.to - self.from) * u
            }
        }
    }
}

#[cfg(test)]
mod value_tests {
    use super::*;

    #[test]
    fn thesis_gravity_settings() {
        let lin = ValueSchedule {
            kind: ScheduleKind::Linear,
            from: -7.0,
            to: -17.0,
            steps: 5_000_000,
            interval: 1000,
        };
        assert_eq!(lin.value_at(0), -7.0);
        assert_eq!(lin.value_at(2_500_999), -12.0);
        assert_eq!(lin.value_at(5_000_000), -17.0);
        assert_eq!(lin.value_at(9_000_000), -17.0);
        let sine = ValueSchedule {
            kind: ScheduleKind::Sine,
            steps: 4_000_000,
            ..lin
        };
        assert_eq!(sine.value_at(0), -7.0);
        assert!((sine.value_at(2_000_000) + 17.0).abs() < 1e-12);
        assert!((sine.value_at(4_000_000) + 7.0).abs() < 1e-12);
        assert_eq!(sine.value_at(1_000_500), sine.value_at(1_000_000));
        assert_eq!(ValueSchedule::fixed(-9.81).value_at(123), -9.81);
        // Fig 5.3(c): 3 full cycles of 4 M steps over 12 M steps, back at −7 at each cycle's
        // end and at −17 at each middle.
        for c in 0..3u64 {
            assert!((sine.value_at(c * 4_000_000) + 7.0).abs() < 1e-12);
            assert!((sine.value_at(c * 4_000_000 + 2_000_000) + 17.0).abs() < 1e-12);
        }
        assert!((sine.value_at(12_000_000) + 7.0).abs() < 1e-12);
    }

    #[test]
    fn uniform_is_in_range_held_per_interval_and_a_function_of_seed_and_step() {
        let u = ValueSchedule {
            kind: ScheduleKind::Uniform,
            from: -17.0,
            to: -7.0,
            steps: 1,
            interval: 1000,
        };
        let draws: Vec<f64> = (0..2000).map(|k| u.value_at_seeded(k * 1000, 3)).collect();
        assert!(draws.iter().all(|g| (-17.0..-7.0).contains(g)));
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        assert!((mean + 12.0).abs() < 0.3, "mean {mean}");
        assert_eq!(u.value_at_seeded(5_999, 3), u.value_at_seeded(5_000, 3));
        assert_ne!(u.value_at_seeded(6_000, 3), u.value_at_seeded(5_999, 3));
        assert_ne!(u.value_at_seeded(5_000, 4), u.value_at_seeded(5_000, 3));
    }
}
