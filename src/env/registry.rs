//! Every environment of the project by id, with its spaces, behind one object-safe interface
//! ([`DynEnv`]), and the roll-out that `cascade env rollout` prints as JSON lines.
//!
//! Ids, each made as the thesis (or `gymnasium.make`) uses it, time limit included:
//!
//! | id | env | limit |
//! | --- | --- | --- |
//! | `GridWorld` | 10×10 grid world, goal upper right, pick-up reward 10 (§3.3.1) | 20,000 |
//! | `CartPole-v1` | Gymnasium's CartPole-v1 (§3.3.2) | 500 |
//! | `CartPoleLong` | CartPole with the pole doubled (§3.7.2) | 500 |
//! | `Catcher` | PLE's Catcher, 64×64 (§3.3.2) | 500 |
//! | `Pendulum-v1` | Gymnasium's Pendulum-v1 | 200 |
//! | `HalfCheetah-v5`, `Ant-v5`, `Walker2d-v5`, `Humanoid-v5` | MuJoCo (feature `mujoco`) | 1000 |
//! | `HalfCheetahBigLeg`, `Walker2dBigLeg`, `HumanoidSmallLeg`, `HumanoidBigLeg` | the same, legs scaled | 1000 |
//! | `RoboSumo-Ant-vs-Ant` | two ants on a sumo ring (§4.4.2), both players as one env (`robosumo::JointView`, feature `mujoco`) | 500 |
//!
//! Observations and actions cross [`DynEnv`] as [`Value`]s: an integer for a `Discrete`
//! space, a list of numbers for a `Box`. An action of the wrong kind or length, or a discrete
//! action out of range, is an [`Error::Env`]; a `Box` action outside its bounds is passed on
//! (the envs clip or clamp it as their references do).

use std::fmt;
use std::io::Write;

use rand::Rng as _;
use serde::Serialize;

use super::wrappers::Gravity;
use super::{CartPole, Catcher, Corner, Env, GridWorld, Pendulum, Space, Step, TimeLimit};
use crate::error::{Error, Result};
use crate::rng::Rng;

/// What the registry knows of an env without making it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvInfo {
    /// The id.
    pub id: &'static str,
    /// One line: what it is, and where the thesis uses it.
    pub about: &'static str,
    /// Steps per episode before truncation.
    pub max_steps: u64,
    /// Needs the `mujoco` feature.
    pub mujoco: bool,
    /// A continuous-control env (box observations and actions, a gravity knob, checkpoints
    /// mid-episode): made by [`super::continuous::make`] for PPO and SAC.
    pub continuous: bool,
}

const fn info(
    id: &'static str,
    about: &'static str,
    max_steps: u64,
    mujoco: bool,
    continuous: bool,
) -> EnvInfo {
    EnvInfo {
        id,
        about,
        max_steps,
        mujoco,
        continuous,
    }
}

/// Every env of the project, in the order `cascade env list` prints them.
pub const ENVS: &[EnvInfo] = &[
    info(
        "GridWorld",
        "10x10 grid world, goal upper right (§3.3.1)",
        20_000,
        false,
        false,
    ),
    info(
        "CartPole-v1",
        "Gymnasium CartPole-v1 (§3.3.2)",
        500,
        false,
        false,
    ),
    info(
        "CartPoleLong",
        "CartPole-v1 with the pole doubled (§3.7.2)",
        500,
        false,
        false,
    ),
    info(
        "Catcher",
        "PLE Catcher, 64x64, 3 lives (§3.3.2)",
        500,
        false,
        false,
    ),
    info("Pendulum-v1", "Gymnasium Pendulum-v1", 200, false, true),
    info(
        "HalfCheetah-v5",
        "Gymnasium HalfCheetah-v5 on MuJoCo 3.17.0",
        1000,
        true,
        true,
    ),
    info(
        "Ant-v5",
        "Gymnasium Ant-v5 on MuJoCo 3.17.0",
        1000,
        true,
        true,
    ),
    info(
        "Walker2d-v5",
        "Gymnasium Walker2d-v5 on MuJoCo 3.17.0",
        1000,
        true,
        true,
    ),
    info(
        "Humanoid-v5",
        "Gymnasium Humanoid-v5 on MuJoCo 3.17.0",
        1000,
        true,
        true,
    ),
    info(
        "HalfCheetahBigLeg",
        "HalfCheetah-v5, shins x1.25 (gym-extensions)",
        1000,
        true,
        true,
    ),
    info(
        "Walker2dBigLeg",
        "Walker2d-v5, legs x1.25 (gym-extensions)",
        1000,
        true,
        true,
    ),
    info(
        "HumanoidSmallLeg",
        "Humanoid-v5, shins x0.75 (gym-extensions)",
        1000,
        true,
        true,
    ),
    info(
        "HumanoidBigLeg",
        "Humanoid-v5, shins x1.25 (gym-extensions)",
        1000,
        true,
        true,
    ),
    info(
        "RoboSumo-Ant-vs-Ant",
        "two ants on a sumo ring (§4.4.2); both players as one env",
        500,
        true,
        false,
    ),
];

/// The registry's entry for `id`.
pub fn info_of(id: &str) -> Result<&'static EnvInfo> {
    ENVS.iter().find(|e| e.id == id).ok_or_else(|| {
        let ids: Vec<&str> = ENVS.iter().map(|e| e.id).collect();
        Error::Env(format!(
            "unknown env `{id}`, expected one of {}",
            ids.join(", ")
        ))
    })
}

/// Whether this build has the MuJoCo envs.
pub const HAS_MUJOCO: bool = cfg!(feature = "mujoco");

/// An observation or action: an integer (`Discrete`) or a list of numbers (`Box`).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Value {
    /// An element of `Discrete(n)`.
    Discrete(usize),
    /// An element of a `Box`.
    Box(Vec<f64>),
}

impl Value {
    /// A value from JSON: a non-negative integer or a list of numbers.
    pub fn from_json(v: &serde_json::Value) -> Result<Self> {
        match v {
            serde_json::Value::Number(n) => n
                .as_u64()
                .map(|k| Value::Discrete(k as usize))
                .ok_or_else(|| Error::Env(format!("{n} is not a discrete action (0, 1, ...)"))),
            serde_json::Value::Array(xs) => xs
                .iter()
                .map(|x| {
                    x.as_f64()
                        .ok_or_else(|| Error::Env(format!("{x} is not a number")))
                })
                .collect::<Result<Vec<f64>>>()
                .map(Value::Box),
            other => Err(Error::Env(format!(
                "{other} is not an action: expected an integer or a list of numbers"
            ))),
        }
    }
}

/// An observation type that crosses [`DynEnv`] as a [`Value`].
pub trait IntoValue {
    /// The value.
    fn into_value(self) -> Value;
}

impl IntoValue for usize {
    fn into_value(self) -> Value {
        Value::Discrete(self)
    }
}

impl IntoValue for Vec<f64> {
    fn into_value(self) -> Value {
        Value::Box(self)
    }
}

/// An action type that can be read from a [`Value`], checked against the action space.
pub trait FromValue: Sized {
    /// The action, or an error naming what is wrong.
    fn from_value(v: &Value, space: &Space) -> Result<Self>;
}

impl FromValue for usize {
    fn from_value(v: &Value, space: &Space) -> Result<Self> {
        match (v, space) {
            (Value::Discrete(k), Space::Discrete(n)) if k < n => Ok(*k),
            (Value::Discrete(k), Space::Discrete(n)) => Err(Error::Env(format!(
                "action {k} is out of range: the action space is Discrete({n})"
            ))),
            (v, s) => Err(Error::Env(format!(
                "action {} does not fit the action space {s}",
                json(v)
            ))),
        }
    }
}

impl FromValue for Vec<f64> {
    fn from_value(v: &Value, space: &Space) -> Result<Self> {
        match (v, space) {
            (Value::Box(xs), Space::Box { low, .. }) if xs.len() == low.len() => Ok(xs.clone()),
            (v, s) => Err(Error::Env(format!(
                "action {} does not fit the action space {s}",
                json(v)
            ))),
        }
    }
}

fn json(v: &Value) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// Any environment of the project, with values instead of typed observations and actions.
pub trait DynEnv: Send {
    /// The id it was made from.
    fn id(&self) -> &str;
    /// The observation space.
    fn observation_space(&self) -> Space;
    /// The action space.
    fn action_space(&self) -> Space;
    /// Start an episode (see [`Env::reset`]).
    fn reset(&mut self, seed: Option<u64>) -> Value;
    /// Take one action, checked against the action space first.
    fn step(&mut self, action: &Value) -> Result<Step<Value>>;
    /// The gravity, in the env's own convention, if it has that knob.
    fn gravity(&self) -> Option<f64>;
    /// Change the gravity (from the next step on); an error for an env without that knob.
    fn set_gravity(&mut self, g: f64) -> Result<()>;
}

impl fmt::Debug for dyn DynEnv {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("DynEnv")
            .field("id", &self.id())
            .finish_non_exhaustive()
    }
}

/// Reads and writes a typed env's gravity.
type GravityKnob<E> = (fn(&E) -> f64, fn(&mut E, f64));

/// A typed env behind [`DynEnv`].
struct Erased<E> {
    id: &'static str,
    env: E,
    gravity: Option<GravityKnob<E>>,
}

impl<E> DynEnv for Erased<E>
where
    E: Env + Send,
    E::Obs: IntoValue,
    E::Action: FromValue,
{
    fn id(&self) -> &str {
        self.id
    }

    fn observation_space(&self) -> Space {
        self.env.observation_space()
    }

    fn action_space(&self) -> Space {
        self.env.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Value {
        self.env.reset(seed).into_value()
    }

    fn step(&mut self, action: &Value) -> Result<Step<Value>> {
        let action = E::Action::from_value(action, &self.env.action_space())?;
        let s = self.env.step(&action);
        Ok(Step {
            obs: s.obs.into_value(),
            reward: s.reward,
            terminated: s.terminated,
            truncated: s.truncated,
        })
    }

    fn gravity(&self) -> Option<f64> {
        self.gravity.map(|(get, _)| get(&self.env))
    }

    fn set_gravity(&mut self, g: f64) -> Result<()> {
        match self.gravity {
            Some((_, set)) => {
                check_gravity(self.id, g).map_err(|m| Error::Env(format!("{}: {m}", self.id)))?;
                set(&mut self.env, g);
                Ok(())
            }
            None => Err(Error::Env(format!("{} has no gravity knob", self.id))),
        }
    }
}

fn erased<E>(id: &'static str, env: E) -> Box<dyn DynEnv>
where
    E: Env + Send + 'static,
    E::Obs: IntoValue,
    E::Action: FromValue,
{
    Box::new(Erased {
        id,
        env,
        gravity: None,
    })
}

fn with_gravity<E>(id: &'static str, env: E) -> Box<dyn DynEnv>
where
    E: Env + Gravity + Send + 'static,
    E::Obs: IntoValue,
    E::Action: FromValue,
{
    Box::new(Erased {
        id,
        env,
        gravity: Some((|e: &E| e.gravity(), |e: &mut E, g| e.set_gravity(g))),
    })
}

/// The largest gravity magnitude accepted, m/s² (Jupiter's is ≈ 25; the thesis goes to 17).
pub const MAX_GRAVITY: f64 = 1000.0;

/// MuJoCo's default gravity (the z component, m/s²).
pub const MUJOCO_DEFAULT_GRAVITY: f64 = -9.81;

/// The env's own gravity in its convention: a magnitude for CartPole
/// ([`super::cart_pole::GRAVITY`]) and Pendulum ([`super::pendulum::DEFAULT_GRAVITY`]), the z
/// component for the MuJoCo bodies
/// ([`MUJOCO_DEFAULT_GRAVITY`]); `None` for the grid world and Catcher, which have none.
pub fn default_gravity(id: &str) -> Option<f64> {
    match id {
        "CartPole-v1" | "CartPoleLong" => Some(super::cart_pole::GRAVITY),
        "Pendulum-v1" => Some(super::pendulum::DEFAULT_GRAVITY),
        "GridWorld" | "Catcher" => None,
        _ => Some(MUJOCO_DEFAULT_GRAVITY),
    }
}

/// Check a gravity `g` for env `id` in that env's own convention: Cart-Pole and Pendulum take
/// the magnitude, pointing down (> 0, e.g. 9.8), the MuJoCo bodies the z component of the
/// gravity vector (< 0, e.g. −9.81); at most [`MAX_GRAVITY`] in size. The error (the
/// expected form) is for the caller to attach to its field or flag. Ids without a gravity
/// knob pass: using the knob on them is refused where it is used.
pub fn check_gravity(id: &str, g: f64) -> std::result::Result<(), String> {
    let Some(default) = default_gravity(id) else {
        return Ok(());
    };
    let down_positive = default > 0.0;
    let ok =
        g.is_finite() && g.abs() <= MAX_GRAVITY && if down_positive { g > 0.0 } else { g < 0.0 };
    if ok {
        return Ok(());
    }
    let form = if down_positive {
        "a magnitude > 0"
    } else {
        "the z component, < 0"
    };
    Err(format!(
        "{id}'s gravity is {form} in its convention (default {default}), at most \
         {MAX_GRAVITY} in size; got {g}"
    ))
}

/// Make the env `id`, with its time limit (call [`DynEnv::reset`] before stepping).
pub fn make(id: &str) -> Result<Box<dyn DynEnv>> {
    let info = info_of(id)?;
    let id = info.id;
    Ok(match id {
        "GridWorld" => erased(
            id,
            TimeLimit::new(GridWorld::new(10, Corner::UpperRight, 10.0), info.max_steps),
        ),
        "CartPole-v1" => with_gravity(id, CartPole::new().with_time_limit()),
        "CartPoleLong" => with_gravity(id, CartPole::long().with_time_limit()),
        "Catcher" => erased(id, Catcher::new().with_time_limit()),
        "Pendulum-v1" => with_gravity(id, Pendulum::default().with_time_limit()),
        _ => return make_mujoco(id),
    })
}

#[cfg(feature = "mujoco")]
fn make_mujoco(id: &'static str) -> Result<Box<dyn DynEnv>> {
    if id == super::robosumo::ID {
        let env = super::robosumo::RoboSumo::new(super::robosumo::TRAIN_STEPS)?;
        return Ok(erased(id, super::robosumo::JointView(env)));
    }
    let env = super::mujoco::MujocoEnv::make(id)?;
    Ok(with_gravity(id, env.with_time_limit()))
}

#[cfg(not(feature = "mujoco"))]
fn make_mujoco(id: &'static str) -> Result<Box<dyn DynEnv>> {
    Err(needs_mujoco(id))
}

/// The error for a MuJoCo env `id` in a build without the `mujoco` feature: what to do.
pub fn needs_mujoco(id: &str) -> Error {
    Error::Env(format!(
        "{id} needs MuJoCo: run `scripts/setup_mujoco.sh`, then build with `--features mujoco` \
         (e.g. `cargo run --release --features mujoco -- env rollout {id}`)"
    ))
}

/// A uniformly random element of `space` (an unbounded `Box` dimension: standard normal, as
/// Gymnasium samples it).
pub fn sample(space: &Space, rng: &mut Rng) -> Value {
    match space {
        Space::Discrete(n) => Value::Discrete(rng.random_range(0..*n)),
        Space::Box { low, high } => Value::Box(
            low.iter()
                .zip(high)
                .map(|(&lo, &hi)| {
                    if lo.is_finite() && hi.is_finite() {
                        if lo < hi {
                            rng.random_range(lo..hi)
                        } else {
                            lo
                        }
                    } else {
                        rng.sample::<f64, _>(rand_distr::StandardNormal)
                    }
                })
                .collect(),
        ),
    }
}

/// How `cascade env rollout` runs.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutOptions {
    /// Seed of the first reset and of the random actions.
    pub seed: u64,
    /// Episodes to run.
    pub episodes: u64,
    /// Stop after this many steps in all, whatever the episodes.
    pub max_steps: Option<u64>,
    /// Set the gravity before the first reset.
    pub gravity: Option<f64>,
}

impl Default for RolloutOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            episodes: 1,
            max_steps: None,
            gravity: None,
        }
    }
}

#[derive(Serialize)]
struct ResetLine<'a> {
    episode: u64,
    step: u64,
    obs: &'a Value,
    #[serde(skip_serializing_if = "Option::is_none")]
    gravity: Option<f64>,
}

#[derive(Serialize)]
struct StepLine<'a> {
    episode: u64,
    step: u64,
    action: &'a Value,
    obs: &'a Value,
    reward: f64,
    terminated: bool,
    truncated: bool,
}

/// Roll `env` out and write one JSON object per line to `out`: at each reset
/// `{"episode", "step": 0, "obs"[, "gravity"]}`, then for each step
/// `{"episode", "step", "action", "obs", "reward", "terminated", "truncated"}`. Actions come
/// from `actions` while it lasts (the roll-out ends when it runs out), else uniformly at random
/// from the action space (stream `rng::stream(seed, "rollout_actions")`). The first reset is
/// seeded with `seed`, later ones continue the env's stream. Returns the steps taken.
pub fn rollout(
    env: &mut dyn DynEnv,
    opts: &RolloutOptions,
    actions: Option<&mut dyn Iterator<Item = Result<Value>>>,
    out: &mut dyn Write,
) -> Result<u64> {
    let steps = rollout_lines(env, opts, actions, out);
    out.flush().map_err(|e| Error::io("<stdout>", e))?;
    steps
}

fn rollout_lines(
    env: &mut dyn DynEnv,
    opts: &RolloutOptions,
    mut actions: Option<&mut dyn Iterator<Item = Result<Value>>>,
    out: &mut dyn Write,
) -> Result<u64> {
    let io = |e| Error::io("<stdout>", e);
    if let Some(g) = opts.gravity {
        env.set_gravity(g)?;
    }
    let space = env.action_space();
    let mut rng = crate::rng::stream(opts.seed, "rollout_actions");
    let mut total = 0;
    for episode in 0..opts.episodes {
        let obs = env.reset((episode == 0).then_some(opts.seed));
        let line = ResetLine {
            episode,
            step: 0,
            obs: &obs,
            gravity: env.gravity(),
        };
        writeln!(out, "{}", to_json(&line)?).map_err(io)?;
        let mut t = 0;
        loop {
            if opts.max_steps.is_some_and(|m| total >= m) {
                return Ok(total);
            }
            let action = match actions.as_mut() {
                Some(it) => match it.next() {
                    Some(a) => a?,
                    None => return Ok(total),
                },
                None => sample(&space, &mut rng),
            };
            let s = env.step(&action)?;
            t += 1;
            total += 1;
            let line = StepLine {
                episode,
                step: t,
                action: &action,
                obs: &s.obs,
                reward: s.reward,
                terminated: s.terminated,
                truncated: s.truncated,
            };
            writeln!(out, "{}", to_json(&line)?).map_err(io)?;
            if s.terminated || s.truncated {
                break;
            }
        }
    }
    Ok(total)
}

fn to_json(v: &impl Serialize) -> Result<String> {
    serde_json::to_string(v).map_err(|e| Error::Env(format!("JSON: {e}")))
}

/// Actions read from JSON lines (blank lines skipped); errors name the line.
pub fn actions_from_lines<I>(lines: I, source: &str) -> impl Iterator<Item = Result<Value>> + use<I>
where
    I: Iterator<Item = std::io::Result<String>>,
{
    let source = source.to_owned();
    lines.enumerate().filter_map(move |(i, line)| match line {
        Err(e) => Some(Err(Error::io(&source, e))),
        Ok(l) if l.trim().is_empty() => None,
        Ok(l) => Some(
            serde_json::from_str::<serde_json::Value>(&l)
                .map_err(|e| Error::Env(e.to_string()))
                .and_then(|v| Value::from_json(&v))
                .map_err(|e| Error::Env(format!("{source}: line {}: {e}", i + 1))),
        ),
    })
}

/// One row of `cascade env list`: id, spaces (or why they are unknown), limit, about.
pub fn list_rows() -> Vec<[String; 5]> {
    ENVS.iter()
        .map(|e| {
            let (obs, act) = if e.mujoco && !HAS_MUJOCO {
                let n = "(needs --features mujoco)".to_owned();
                (n.clone(), n)
            } else {
                match make(e.id) {
                    Ok(env) => (
                        env.observation_space().to_string(),
                        env.action_space().to_string(),
                    ),
                    Err(err) => (format!("({err})"), String::new()),
                }
            };
            [
                e.id.to_owned(),
                obs,
                act,
                e.max_steps.to_string(),
                e.about.to_owned(),
            ]
        })
        .collect()
}

/// `cascade env list`'s table: the rows of [`list_rows`] under a header, in aligned columns.
pub fn list_table() -> String {
    let head = ["id", "observation", "action", "limit", "about"].map(String::from);
    let rows = list_rows();
    let mut w = [0; 4];
    for r in std::iter::once(&head).chain(&rows) {
        for (k, w) in w.iter_mut().enumerate() {
            *w = (*w).max(r[k].chars().count());
        }
    }
    let mut out = String::new();
    for r in std::iter::once(&head).chain(&rows) {
        let line = format!(
            "{:<w0$}  {:<w1$}  {:<w2$}  {:>w3$}  {}",
            r[0],
            r[1],
            r[2],
            r[3],
            r[4],
            w0 = w[0],
            w1 = w[1],
            w2 = w[2],
            w3 = w[3]
        );
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

/// Gymnasium-like: `Discrete(2)`, `Box(-1, 1, (6,))` for equal bounds, else
/// `Box([lows], [highs])`. Bounds that are float32 values print as float32.
impl fmt::Display for Space {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Space::Discrete(n) => write!(f, "Discrete({n})"),
            Space::Box { low, high } => {
                let same = |v: &[f64]| v.windows(2).all(|w| w[0].to_bits() == w[1].to_bits());
                if !low.is_empty() && same(low) && same(high) {
                    write!(
                        f,
                        "Box({}, {}, ({},))",
                        num(low[0]),
                        num(high[0]),
                        low.len()
                    )
                } else {
                    let list = |v: &[f64]| v.iter().map(|&x| num(x)).collect::<Vec<_>>().join(", ");
                    write!(f, "Box([{}], [{}])", list(low), list(high))
                }
            }
        }
    }
}

fn num(x: f64) -> String {
    if x.is_infinite() {
        if x > 0.0 { "inf" } else { "-inf" }.to_owned()
    } else if f64::from(x as f32) == x {
        format!("{}", x as f32)
    } else {
        format!("{x}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_classic_env_is_made_and_steps() {
        for e in ENVS.iter().filter(|e| !e.mujoco) {
            let mut env = make(e.id).unwrap();
            assert_eq!(env.id(), e.id);
            let obs = env.reset(Some(3));
            let mut rng = crate::rng::stream(0, "test");
            let s = env.step(&sample(&env.action_space(), &mut rng)).unwrap();
            assert_eq!(
                std::mem::discriminant(&obs),
                std::mem::discriminant(&s.obs),
                "{}",
                e.id
            );
        }
    }

    #[test]
    fn bad_actions_are_errors_not_panics() {
        let mut env = make("CartPole-v1").unwrap();
        env.reset(Some(0));
        let e = env.step(&Value::Discrete(2)).unwrap_err();
        assert!(e.to_string().contains("out of range"), "{e}");
        let e = env.step(&Value::Box(vec![0.0])).unwrap_err();
        assert!(e.to_string().contains("Discrete(2)"), "{e}");
        let mut env = make("Pendulum-v1").unwrap();
        env.reset(Some(0));
        let e = env.step(&Value::Box(vec![0.0, 1.0])).unwrap_err();
        assert!(e.to_string().contains("Box(-2, 2, (1,))"), "{e}");
        assert!(
            make("Nope")
                .unwrap_err()
                .to_string()
                .contains("CartPole-v1")
        );
        assert!(make("Catcher").unwrap().set_gravity(1.0).is_err());
    }

    #[test]
    fn spaces_print_like_gymnasium() {
        assert_eq!(Space::Discrete(5).to_string(), "Discrete(5)");
        let env = make("CartPole-v1").unwrap();
        assert_eq!(
            env.observation_space().to_string(),
            "Box([-4.8, -inf, -0.41887903, -inf], [4.8, inf, 0.41887903, inf])"
        );
    }

    #[test]
    fn rollout_prints_json_lines() {
        let mut env = make("Pendulum-v1").unwrap();
        let opts = RolloutOptions {
            seed: 5,
            episodes: 2,
            max_steps: Some(250),
            gravity: Some(7.0),
        };
        let mut out = Vec::new();
        assert_eq!(rollout(env.as_mut(), &opts, None, &mut out).unwrap(), 250);
        let lines: Vec<serde_json::Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        // Reset, 200 steps (truncated), reset, 50 steps.
        assert_eq!(lines.len(), 1 + 200 + 1 + 50);
        assert_eq!(lines[0]["gravity"], 7.0);
        assert_eq!(lines[200]["truncated"], true);
        assert_eq!(lines[201]["episode"], 1);
        assert_eq!(lines[201]["step"], 0);
        assert_eq!(lines[1]["obs"].as_array().unwrap().len(), 3);
        // Given actions: the roll-out ends with them.
        let text = "[0.5]\n\n[-1.5]\n";
        let mut given = actions_from_lines(text.lines().map(|l| Ok(l.to_owned())), "<test>");
        let mut out = Vec::new();
        let n = rollout(
            env.as_mut(),
            &RolloutOptions::default(),
            Some(&mut given),
            &mut out,
        );
        assert_eq!(n.unwrap(), 2);
        assert!(
            String::from_utf8(out)
                .unwrap()
                .contains(r#""action":[-1.5]"#)
        );
        let mut bad =
            actions_from_lines(["[1]", "7x"].into_iter().map(|l| Ok(l.into())), "a.jsonl");
        let e = rollout(
            env.as_mut(),
            &RolloutOptions::default(),
            Some(&mut bad),
            &mut Vec::new(),
        );
        assert!(e.unwrap_err().to_string().starts_with("a.jsonl: line 2:"));
    }

    #[test]
    fn mujoco_ids_are_listed() {
        let rows = list_rows();
        assert_eq!(rows.len(), ENVS.len());
        let ant = rows.iter().find(|r| r[0] == "Ant-v5").unwrap();
        if HAS_MUJOCO {
            assert_eq!(ant[1], "Box(-inf, inf, (105,))");
            assert_eq!(ant[2], "Box(-1, 1, (8,))");
        } else {
            assert!(ant[1].contains("--features mujoco"));
            let e = make("Ant-v5").err().unwrap().to_string();
            assert!(e.contains("scripts/setup_mujoco.sh"), "{e}");
        }
    }
}
