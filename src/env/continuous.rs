//! The continuous-control environments (Pendulum and the MuJoCo bodies) as one trait object
//! for the agents that drive them, PPO (chapter 4) and SAC (chapter 5): box observations and
//! actions, a gravity knob, and what a checkpoint needs to freeze an episode mid-way.
//!
//! [`make`] is their one factory: it takes a [`registry`] id (the one list of ids) and
//! refuses, with the expected form, an id that is not a continuous-control env or that this
//! build cannot make.

use super::registry::{self, ENVS};
use super::wrappers::Gravity;
use super::{Env, Pendulum, TimeLimit};
use crate::error::{Error, Result};
use crate::rng::Rng;

/// A continuous-control environment inside its time limit.
pub trait ContinuousEnv: Env<Obs = Vec<f64>, Action = Vec<f64>> + Gravity + Send {
    /// The environment's random stream.
    fn rng_state(&self) -> Rng;
    /// Restore the random stream.
    fn set_rng_state(&mut self, rng: Rng);
    /// Everything needed to continue the current episode exactly: random stream, steps into
    /// the episode, physics state.
    fn snapshot(&self) -> (Rng, u64, Vec<f64>);
    /// Restore a [`Self::snapshot`].
    fn restore(&mut self, rng: Rng, elapsed: u64, physics: &[f64]) -> Result<()>;
}

impl ContinuousEnv for TimeLimit<Pendulum> {
    fn rng_state(&self) -> Rng {
        self.inner().rng().clone()
    }
    fn set_rng_state(&mut self, rng: Rng) {
        self.inner_mut().set_rng(rng);
    }
    fn snapshot(&self) -> (Rng, u64, Vec<f64>) {
        let (th, thdot) = self.inner().state();
        (self.inner().rng().clone(), self.elapsed(), vec![th, thdot])
    }
    fn restore(&mut self, rng: Rng, elapsed: u64, physics: &[f64]) -> Result<()> {
        let [th, thdot] = physics else {
            return Err(Error::Run(
                "Pendulum-v1: physics state must have 2 values".into(),
            ));
        };
        self.inner_mut().set_state(*th, *thdot);
        self.inner_mut().set_rng(rng);
        self.set_elapsed(elapsed);
        Ok(())
    }
}

#[cfg(feature = "mujoco")]
impl ContinuousEnv for TimeLimit<super::mujoco::MujocoEnv> {
    fn rng_state(&self) -> Rng {
        self.inner().rng().clone()
    }
    fn set_rng_state(&mut self, rng: Rng) {
        self.inner_mut().set_rng(rng);
    }
    fn snapshot(&self) -> (Rng, u64, Vec<f64>) {
        (
            self.inner().rng().clone(),
            self.elapsed(),
            self.inner().physics_state(),
        )
    }
    fn restore(&mut self, rng: Rng, elapsed: u64, physics: &[f64]) -> Result<()> {
        self.inner_mut().set_physics_state(physics)?;
        self.inner_mut().set_rng(rng);
        self.set_elapsed(elapsed);
        Ok(())
    }
}

/// The ids [`make`] accepts, in the registry's order.
pub fn ids() -> impl Iterator<Item = &'static str> {
    ENVS.iter().filter(|e| e.continuous).map(|e| e.id)
}

/// Refuse an `id` that is not a continuous-control env; the message (the expected form) is
/// for the caller to attach to its field.
pub fn check_id(id: &str) -> std::result::Result<(), String> {
    if ids().any(|known| known == id) {
        return Ok(());
    }
    Err(format!(
        "unknown env `{id}`, expected one of {}",
        ids().collect::<Vec<_>>().join(", ")
    ))
}

/// Make the continuous-control env `id`, limited to `episode_steps` per episode (default:
/// its own limit). An id that is not one, or a MuJoCo body in a build without the `mujoco`
/// feature, is an [`Error::Env`] that says what to do.
pub fn make(id: &str, episode_steps: Option<u64>) -> Result<Box<dyn ContinuousEnv>> {
    check_id(id).map_err(Error::Env)?;
    let info = registry::info_of(id)?;
    let limit = episode_steps.unwrap_or(info.max_steps);
    if id == "Pendulum-v1" {
        return Ok(Box::new(TimeLimit::new(Pendulum::default(), limit)));
    }
    make_mujoco(id, limit)
}

#[cfg(feature = "mujoco")]
fn make_mujoco(id: &str, limit: u64) -> Result<Box<dyn ContinuousEnv>> {
    let e = super::mujoco::MujocoEnv::make(id)?;
    Ok(Box::new(TimeLimit::new(e, limit)))
}

#[cfg(not(feature = "mujoco"))]
fn make_mujoco(id: &str, _limit: u64) -> Result<Box<dyn ContinuousEnv>> {
    Err(registry::needs_mujoco(id))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ids_are_the_registry_continuous_ones() {
        let ids: Vec<&str> = ids().collect();
        assert!(ids.contains(&"Pendulum-v1") && ids.contains(&"HumanoidBigLeg"));
        assert!(!ids.contains(&"CartPole-v1") && !ids.contains(&"RoboSumo-Ant-vs-Ant"));
        let e = check_id("Cartpole").unwrap_err();
        assert!(
            e.contains("unknown env `Cartpole`") && e.contains("Walker2dBigLeg"),
            "{e}"
        );
    }

    #[test]
    fn pendulum_is_made_with_its_limit_or_the_given_one() {
        let mut e = make("Pendulum-v1", None).unwrap();
        e.reset(Some(0));
        let n = (0..1000).take_while(|_| !e.step(&vec![0.0]).done()).count();
        assert_eq!(n + 1, 200);
        let mut e = make("Pendulum-v1", Some(7)).unwrap();
        e.reset(Some(0));
        let n = (0..1000).take_while(|_| !e.step(&vec![0.0]).done()).count();
        assert_eq!(n + 1, 7);
        assert_eq!(e.gravity(), crate::env::pendulum::DEFAULT_GRAVITY);
    }

    #[cfg(not(feature = "mujoco"))]
    #[test]
    fn a_body_without_the_feature_says_how_to_get_it() {
        let e = make("HalfCheetah-v5", None).err().unwrap().to_string();
        assert!(e.contains("--features mujoco"), "{e}");
    }
}
