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
