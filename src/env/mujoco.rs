//! Real MuJoCo bodies (feature `mujoco`): Gymnasium 1.4.0's HalfCheetah-v5, Ant-v5,
//! Walker2d-v5 and Humanoid-v5, rule for rule, on MuJoCo 3.17.0 itself (through `mujoco-rs`),
//! and the thesis' body variants.
//!
//! **Setup.** `scripts/setup_mujoco.sh` fetches the pinned `mujoco` and `gymnasium` wheels
//! from PyPI and unpacks the library, headers and MJCF models into `.mujoco/` (git-ignored);
//! `build.rs` refuses to build the feature without it, naming that command. The models are
//! compiled into the binary (`include_str!`), the library is found through the run path, and
//! the first model load checks that the library is version 3.17.0 (otherwise an
//! [`Error::Env`] names the setup command). MuJoCo's messages go to stderr, each distinct one
//! once (its default handler would print to stdout and write `MUJOCO_LOG.TXT`).
//!
//! **What is the same as Gymnasium's v5 envs** (checked step for step against Gymnasium by
//! `tests/golden_mujoco.rs`; the physics matches bit for bit):
//! - Models: Gymnasium's own MJCF files (`half_cheetah.xml`, `ant.xml`, `walker2d_v5.xml`,
//!   `humanoid.xml`); frame skip 5 / 5 / 4 / 5, so `dt` = timestep × frame skip =
//!   0.05 / 0.05 / 0.008 / 0.015 s.
//! - Step: `ctrl ← action` (unclipped: MuJoCo clamps it to the control range inside the
//!   step, the control cost sees the raw action), `mj_step` × frame skip, then
//!   `mj_rnePostConstraint` (which fills `cfrc_ext` for the observations).
//! - Observations (`Box(-∞, ∞)`, f64), with the default options (`exclude_current_positions`,
//!   all `include_*` on):
//!   HalfCheetah 17 = `qpos[1:]`, `qvel`; Walker2d 17 = `qpos[1:]`, `clip(qvel, -10, 10)`;
//!   Ant 105 = `qpos[2:]`, `qvel`, `clip(cfrc_ext[1:], -1, 1)`;
//!   Humanoid 348 = `qpos[2:]`, `qvel`, `cinert[1:]`, `cvel[1:]`, `qfrc_actuator[6:]`,
//!   `cfrc_ext[1:]`.
//! - Rewards, with `v` the x velocity over the step (of `qpos[0]`; Ant: the torso's `xpos`;
//!   Humanoid: the mass centre `Σ m_b xipos_b / Σ m_b`), `u` the action:
//!   HalfCheetah `v − 0.1 Σu²`; Walker2d `(v + 1·healthy) − 0.001 Σu²`;
//!   Ant `(v + 1·healthy) − (0.5 Σu² + 5·10⁻⁴ Σ clip(cfrc_ext, −1, 1)²)`;
//!   Humanoid `(1.25 v + 5·healthy) − (0.1 Σctrl² + min(5·10⁻⁷ Σ cfrc_ext², 10))`.
//!   Sums run in numpy's pairwise order and the mass centre in `einsum`'s, so rewards are
//!   bit-equal too.
//! - Healthy (else `terminated`): Walker2d `0.8 < z < 2` and `−1 < angle < 1`; Ant all of
//!   qpos/qvel finite and `0.2 ≤ z ≤ 1`; Humanoid `1 < z < 2`; HalfCheetah never terminates.
//!   Stepping after termination keeps simulating, as Gymnasium does.
//! - Truncation at 1000 steps through [`TimeLimit`] ([`MujocoEnv::with_time_limit`]), as
//!   `gymnasium.make` does.
//! - Reset: `mj_resetData`, then `qpos = qpos0 + U(−s, s)` and `qvel = s·N(0, 1)`
//!   (HalfCheetah, Ant, `s` = 0.1) or `qvel = U(−s, s)` (Walker2d `s` = 0.005, Humanoid
//!   `s` = 0.01), then `mj_forward` (no `mj_rnePostConstraint`: the first observation's contact
//!   forces are zero, as in Gymnasium).
//!
//! **What differs.** The reset noise comes from this environment's own random stream
//! (`rng::stream(seed, <id>)`), not numpy's, so the same seed gives a different start from
//! Gymnasium's (the distributions are the same); the golden tests start from Gymnasium's
//! state with [`MujocoEnv::reset_to`]. Arithmetic is f64 throughout, which is what Gymnasium
//! does for a float64 action; handed a float32 array, Gymnasium computes the control cost in
//! float32 (NEP 50), which we do not model.
//!
//! **Variants** (ch. 4, Figs 4.3–4.5; gym-extensions' `ModifiedSizeEnvFactory`): every
//! number of the `size` attribute of the named geoms is multiplied by the scale in the MJCF
//! text before it is compiled — [`Variant::HalfCheetahBigLeg`] (`fshin`, `bshin` × 1.25),
//! [`Variant::Walker2dBigLeg`] (`leg_geom`, `leg_left_geom` × 1.25),
//! [`Variant::HumanoidSmallLeg`] / [`Variant::HumanoidBigLeg`] (`right_shin1`, `left_shin1`
//! × 0.75 / 1.25). For a capsule given by `fromto` (Humanoid's shins) that is the radius only;
//! for the others radius and half-length. Everything else is the v5 env on the edited model.
//! HalfCheetah's model sets `settotalmass="14"`, so its variant keeps the total mass at 14 and
//! redistributes it (MuJoCo warns once that the attribute is deprecated), as it did for
//! gym-extensions on the same file.
//!
//! **Not the thesis' exact envs.** Chapter 4 ran gym's `-v2` bodies (mujoco-py) and the
//! variants built on them (`HalfCheetahBigLeg-v0`, …); chapter 5 ran Roboschool's bodies
//! (`RoboschoolAnt`, `RoboschoolHalfCheetah`), and Roboschool no longer exists. Both are
//! replaced here by Gymnasium's v5 MuJoCo bodies of the same names.
//!
//! **Knob**: gravity, the z component of `model.opt.gravity` (−9.81 by default, the
//! convention of Fig 5.3's schedules), settable between steps ([`Gravity`]); wrap in
//! [`super::wrappers::AppendGravity`] to append it to the observation (§5.4).

use std::collections::HashSet;
use std::sync::{Mutex, OnceLock};

use mujoco_rs::prelude::{MjData, MjModel};

/// `mjSTATE_INTEGRATION`: every field `mj_step` reads.
pub(crate) const INTEGRATION_STATE: u32 = mujoco_rs::mujoco_c::mjtState::mjSTATE_INTEGRATION as u32;
use rand::Rng as _;
use rand_distr::StandardNormal;

use super::wrappers::Gravity;
use super::{Env, Space, Step, TimeLimit};
use crate::error::{Error, Result};
use crate::rng::Rng;

/// Gymnasium's step limit for the MuJoCo v5 envs.
pub const MAX_STEPS: u64 = 1000;
/// The MuJoCo version the crate is built against (mujoco-rs binds exactly one).
pub const MUJOCO_VERSION: &str = env!("CASCADE_MUJOCO_VERSION");
/// The command that sets MuJoCo up.
pub const SETUP_COMMAND: &str = "scripts/setup_mujoco.sh";

/// One of the four bodies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Body {
    /// HalfCheetah-v5: a planar cat, 6 actuated joints, never falls.
    HalfCheetah,
    /// Ant-v5: a four-legged torso, 8 actuated joints.
    Ant,
    /// Walker2d-v5: a planar biped, 6 actuated joints.
    Walker2d,
    /// Humanoid-v5: a 3-D humanoid, 17 actuated joints.
    Humanoid,
}

impl Body {
    /// All four.
    pub const ALL: [Body; 4] = [Body::HalfCheetah, Body::Ant, Body::Walker2d, Body::Humanoid];

    /// Gymnasium's id.
    pub fn id(self) -> &'static str {
        match self {
            Body::HalfCheetah => "HalfCheetah-v5",
            Body::Ant => "Ant-v5",
            Body::Walker2d => "Walker2d-v5",
            Body::Humanoid => "Humanoid-v5",
        }
    }

    /// Physics steps per environment step.
    pub fn frame_skip(self) -> u32 {
        match self {
            Body::Walker2d => 4,
            _ => 5,
        }
    }

    /// Gymnasium's model file name.
    pub fn model_file(self) -> &'static str {
        match self {
            Body::HalfCheetah => "half_cheetah.xml",
            Body::Ant => "ant.xml",
            Body::Walker2d => "walker2d_v5.xml",
            Body::Humanoid => "humanoid.xml",
        }
    }

    /// The MJCF text of Gymnasium's model (compiled into the binary).
    pub fn model_xml(self) -> &'static str {
        match self {
            Body::HalfCheetah => {
                include_str!(concat!(env!("CASCADE_MUJOCO_ASSETS"), "/half_cheetah.xml"))
            }
            Body::Ant => include_str!(concat!(env!("CASCADE_MUJOCO_ASSETS"), "/ant.xml")),
            Body::Walker2d => {
                include_str!(concat!(env!("CASCADE_MUJOCO_ASSETS"), "/walker2d_v5.xml"))
            }
            Body::Humanoid => {
                include_str!(concat!(env!("CASCADE_MUJOCO_ASSETS"), "/humanoid.xml"))
            }
        }
    }

    /// Scale of the reset noise.
    pub fn reset_noise_scale(self) -> f64 {
        match self {
            Body::HalfCheetah | Body::Ant => 0.1,
            Body::Walker2d => 0.005,
            Body::Humanoid => 0.01,
        }
    }

    /// Leading `qpos` entries left out of the observation (the x, or x and y, position).
    fn skipped_qpos(self) -> usize {
        match self {
            Body::HalfCheetah | Body::Walker2d => 1,
            Body::Ant | Body::Humanoid => 2,
        }
    }

    /// Name of the reset-noise random stream.
    fn stream(self) -> &'static str {
        match self {
            Body::HalfCheetah => "half_cheetah",
            Body::Ant => "ant",
            Body::Walker2d => "walker2d",
            Body::Humanoid => "humanoid",
        }
    }
}

/// The thesis' body variants: a v5 body with some geoms' `size` scaled (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Variant {
    /// HalfCheetah with `fshin`, `bshin` × 1.25.
    HalfCheetahBigLeg,
    /// Walker2d with `leg_geom`, `leg_left_geom` × 1.25.
    Walker2dBigLeg,
    /// Humanoid with `right_shin1`, `left_shin1` × 0.75.
    HumanoidSmallLeg,
    /// Humanoid with `right_shin1`, `left_shin1` × 1.25.
    HumanoidBigLeg,
}

impl Variant {
    /// All four.
    pub const ALL: [Variant; 4] = [
        Variant::HalfCheetahBigLeg,
        Variant::Walker2dBigLeg,
        Variant::HumanoidSmallLeg,
        Variant::HumanoidBigLeg,
    ];

    /// The id (gym-extensions' name without its `-v0`).
    pub fn id(self) -> &'static str {
        match self {
            Variant::HalfCheetahBigLeg => "HalfCheetahBigLeg",
            Variant::Walker2dBigLeg => "Walker2dBigLeg",
            Variant::HumanoidSmallLeg => "HumanoidSmallLeg",
            Variant::HumanoidBigLeg => "HumanoidBigLeg",
        }
    }

    /// The body it modifies.
    pub fn body(self) -> Body {
        match self {
            Variant::HalfCheetahBigLeg => Body::HalfCheetah,
            Variant::Walker2dBigLeg => Body::Walker2d,
            Variant::HumanoidSmallLeg | Variant::HumanoidBigLeg => Body::Humanoid,
        }
    }

    /// The geoms whose `size` is scaled.
    pub fn geoms(self) -> &'static [&'static str] {
        match self {
            Variant::HalfCheetahBigLeg => &["fshin", "bshin"],
            Variant::Walker2dBigLeg => &["leg_geom", "leg_left_geom"],
            Variant::HumanoidSmallLeg | Variant::HumanoidBigLeg => &["right_shin1", "left_shin1"],
        }
    }

    /// The factor.
    pub fn scale(self) -> f64 {
        match self {
            Variant::HumanoidSmallLeg => 0.75,
            _ => 1.25,
        }
    }
}

/// Checks the linked library once and routes MuJoCo's messages to stderr.
pub(crate) fn init() -> Result<()> {
    static INIT: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    INIT.get_or_init(|| {
        let linked = mujoco_rs::mujoco_version();
        if linked != MUJOCO_VERSION {
            return Err(format!(
                "the MuJoCo library found is version {linked}, cascade-rl is built for \
                 {MUJOCO_VERSION}: run `{SETUP_COMMAND}` and build again"
            ));
        }
        // SAFETY: this runs once, before this crate makes any model, and every MuJoCo call of
        // the crate goes through `init` first; the handler is thread-safe and does not panic.
        unsafe { mujoco_rs::logging::set_log_handler(log_handler) };
        Ok(())
    })
    .clone()
    .map_err(Error::Env)
}

/// MuJoCo's warnings and errors go to stderr, each distinct message once per process.
fn log_handler(msg: &mujoco_rs::wrappers::mj_logging::MjLogMessage) {
    use mujoco_rs::wrappers::mj_logging::MjtLogLevel;
    use std::io::Write as _;
    static SEEN: Mutex<Option<HashSet<String>>> = Mutex::new(None);
    let level = match msg.level() {
        MjtLogLevel::mjLOG_WARNING => "warning",
        MjtLogLevel::mjLOG_ERROR => "error",
        _ => return,
    };
    let text = match msg.body() {
        Some(body) if !body.is_empty() => format!("{}: {body}", msg.subject()),
        _ => msg.subject().to_owned(),
    };
    let Ok(mut seen) = SEEN.lock() else { return };
    if seen.get_or_insert_with(HashSet::new).insert(text.clone()) {
        let _ = writeln!(std::io::stderr(), "mujoco {level}: {}", text.trim_end());
    }
}

/// Multiplies every number of the `size` attribute of each geom named in `geoms` by `scale`
/// (gym-extensions' `ModifiedSizeEnvFactory` edit). Each name must name exactly one geom
/// that has a `size`.
pub fn scale_geom_sizes(xml: &str, geoms: &[&str], scale: f64) -> Result<String> {
    let mut out = String::with_capacity(xml.len() + 64);
    let mut found = vec![0usize; geoms.len()];
    let mut rest = xml;
    while let Some(at) = rest.find('<') {
        let (before, from) = rest.split_at(at);
        out.push_str(before);
        if from.starts_with("<!--") {
            // A comment (Gymnasium's files comment out some geoms): copied as it is.
            let end = from
                .find("-->")
                .ok_or_else(|| Error::Env("model XML: unterminated comment".into()))?;
            out.push_str(&from[..end + 3]);
            rest = &from[end + 3..];
            continue;
        }
        let end = tag_end(from).ok_or_else(|| Error::Env("model XML: unterminated tag".into()))?;
        let (tag, after) = from.split_at(end);
        rest = after;
        let is_geom = tag
            .strip_prefix("<geom")
            .is_some_and(|t| t.starts_with(|c: char| c.is_whitespace() || c == '/' || c == '>'));
        let attrs = if is_geom { attributes(tag) } else { Vec::new() };
        let name = attrs.iter().find(|a| a.0 == "name").map(|a| a.1);
        let Some(k) = name.and_then(|n| geoms.iter().position(|g| *g == n)) else {
            out.push_str(tag);
            continue;
        };
        found[k] += 1;
        let Some(&(_, size, start, len)) = attrs.iter().find(|a| a.0 == "size") else {
            return Err(Error::Env(format!(
                "model XML: geom `{}` has no size attribute",
                geoms[k]
            )));
        };
        let mut scaled = Vec::new();
        for v in size.split_whitespace() {
            let x: f64 = v.parse().map_err(|_| {
                Error::Env(format!("model XML: geom `{}`: bad size {size:?}", geoms[k]))
            })?;
            // Shortest round-trip text, so MuJoCo reads back exactly x · scale (as it reads
            // Python's str() of the same double).
            scaled.push(format!("{:?}", x * scale));
        }
        out.push_str(&tag[..start]);
        out.push_str(&scaled.join(" "));
        out.push_str(&tag[start + len..]);
    }
    out.push_str(rest);
    if let Some(k) = found.iter().position(|&n| n != 1) {
        return Err(Error::Env(format!(
            "model XML: {} geoms named `{}`, expected one",
            found[k], geoms[k]
        )));
    }
    Ok(out)
}

/// Length of the tag starting at `s[0] == '<'`, up to and including its `>` (quotes respected).
fn tag_end(s: &str) -> Option<usize> {
    let mut quote = None;
    for (i, c) in s.char_indices() {
        match (quote, c) {
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, '>') => return Some(i + 1),
            _ => {}
        }
    }
    None
}

/// The `name="value"` attributes of a tag: (name, value, byte offset of the value, its length).
fn attributes(tag: &str) -> Vec<(&str, &str, usize, usize)> {
    let mut attrs = Vec::new();
    let bytes = tag.as_bytes();
    let mut i = 0;
    while let Some(eq) = tag[i..].find('=') {
        let eq = i + eq;
        let name = tag[..eq].trim_end();
        let name_start = name
            .rfind(|c: char| c.is_whitespace() || c == '<')
            .map_or(0, |p| p + 1);
        let name = &name[name_start..];
        let mut j = eq + 1;
        while j < bytes.len() && (bytes[j] as char).is_whitespace() {
            j += 1;
        }
        let Some(&q) = bytes.get(j).filter(|&&b| b == b'"' || b == b'\'') else {
            break;
        };
        let start = j + 1;
        let Some(len) = tag[start..].find(q as char) else {
            break;
        };
        attrs.push((name, &tag[start..start + len], start, len));
        i = start + len + 1;
    }
    attrs
}

/// A MuJoCo body with Gymnasium v5's observations, rewards and termination (see the module
/// docs). Not limited in time by itself: [`MujocoEnv::with_time_limit`] adds the 1000 steps.
pub struct MujocoEnv {
    body: Body,
    id: &'static str,
    data: MjData<Box<MjModel>>,
    frame_skip: u32,
    dt: f64,
    init_qpos: Vec<f64>,
    init_qvel: Vec<f64>,
    /// Body masses and their numpy-order sum (Humanoid's mass centre).
    body_mass: Vec<f64>,
    total_mass: f64,
    /// Control range as the reference's float32 action space states it.
    action_low: Vec<f64>,
    action_high: Vec<f64>,
    obs_len: usize,
    rng: Rng,
}

impl std::fmt::Debug for MujocoEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MujocoEnv")
            .field("id", &self.id)
            .field("gravity", &self.gravity())
            .field("qpos", &self.qpos())
            .field("qvel", &self.qvel())
            .finish_non_exhaustive()
    }
}

impl MujocoEnv {
    /// `body` as Gymnasium's v5 env (call [`Env::reset`] before stepping).
    pub fn new(body: Body) -> Result<Self> {
        Self::from_xml(body, body.id(), body.model_xml())
    }

    /// One of the thesis' variants.
    pub fn variant(variant: Variant) -> Result<Self> {
        let body = variant.body();
        let xml = scale_geom_sizes(body.model_xml(), variant.geoms(), variant.scale())?;
        Self::from_xml(body, variant.id(), &xml)
    }

    /// The env with id `id`: a body's Gymnasium id (`"Walker2d-v5"`) or a variant's
    /// (`"Walker2dBigLeg"`).
    pub fn make(id: &str) -> Result<Self> {
        if let Some(body) = Body::ALL.into_iter().find(|b| b.id() == id) {
            return Self::new(body);
        }
        if let Some(v) = Variant::ALL.into_iter().find(|v| v.id() == id) {
            return Self::variant(v);
        }
        Err(Error::Env(format!("unknown MuJoCo env `{id}`")))
    }

    /// `body`'s rules on a model of your own (e.g. another edit of `body.model_xml()`), which
    /// must have the same joints and actuators as Gymnasium's.
    pub fn from_xml(body: Body, id: &'static str, xml: &str) -> Result<Self> {
        init()?;
        let model = MjModel::from_xml_string(xml)
            .map_err(|e| Error::Env(format!("{id}: the model does not compile: {e}")))?;
        let model = Box::new(model);
        let data = MjData::new(model);
        let m = data.model();
        let init_qpos = data.qpos().to_vec();
        let init_qvel = data.qvel().to_vec();
        let body_mass = m.body_mass().to_vec();
        let total_mass = pairwise_sum(body_mass.len(), |i| body_mass[i]);
        let (action_low, action_high) = m
            .actuator_ctrlrange()
            .iter()
            .map(|r| (f64::from(r[0] as f32), f64::from(r[1] as f32)))
            .unzip();
        let frame_skip = body.frame_skip();
        let dt = m.opt().timestep * f64::from(frame_skip);
        let (nq, nv, nbody) = (init_qpos.len(), init_qvel.len(), body_mass.len());
        let skipped = body.skipped_qpos();
        let obs_len = match body {
            Body::HalfCheetah | Body::Walker2d => nq - skipped + nv,
            Body::Ant => nq - skipped + nv + 6 * (nbody - 1),
            Body::Humanoid => nq - skipped + nv + (10 + 6 + 6) * (nbody - 1) + (nv - 6),
        };
        Ok(Self {
            body,
            id,
            data,
            frame_skip,
            dt,
            init_qpos,
            init_qvel,
            body_mass,
            total_mass,
            action_low,
            action_high,
            obs_len,
            rng: crate::rng::stream(0, body.stream()),
        })
    }

    /// This environment inside Gymnasium's [`TimeLimit`] of [`MAX_STEPS`] steps.
    pub fn with_time_limit(self) -> TimeLimit<Self> {
        TimeLimit::new(self, MAX_STEPS)
    }

    /// The id (`"HalfCheetah-v5"`, `"HumanoidBigLeg"`, …).
    pub fn id(&self) -> &'static str {
        self.id
    }

    /// The body whose rules this env follows.
    pub fn body(&self) -> Body {
        self.body
    }

    /// Seconds of simulated time per step: timestep × frame skip.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Physics steps per environment step.
    pub fn frame_skip(&self) -> u32 {
        self.frame_skip
    }

    /// Joint positions.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Joint velocities.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// The MuJoCo model and data, for inspection.
    pub fn mj_data(&self) -> &MjData<Box<MjModel>> {
        &self.data
    }

    /// Gymnasium's `MujocoEnv.set_state`: overwrite `qpos` and `qvel` and run `mj_forward`;
    /// returns the observation. Panics if a length is wrong.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Vec<f64> {
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.obs()
    }

    /// A reset whose noise has already been drawn: `mj_resetData`, then [`Self::set_state`]
    /// (what Gymnasium's `reset` does after drawing `qpos`, `qvel`). The golden tests start
    /// from Gymnasium's reset state this way.
    pub fn reset_to(&mut self, qpos: &[f64], qvel: &[f64]) -> Vec<f64> {
        // mj_resetData leaves the model, and so the gravity, as it is.
        self.data.reset();
        self.set_state(qpos, qvel)
    }

    /// MuJoCo's whole integration state (`mj_getState` with `mjSTATE_INTEGRATION`: time,
    /// positions, velocities, activations, warm-start accelerations, …), so that a restored
    /// env continues bit for bit (checkpoints taken mid-episode).
    pub fn physics_state(&self) -> Vec<f64> {
        self.data.state(INTEGRATION_STATE).to_vec()
    }

    /// Restore what [`Self::physics_state`] returned; an error if its length does not fit
    /// this model.
    pub fn set_physics_state(&mut self, state: &[f64]) -> Result<()> {
        self.data
            .set_state(state, INTEGRATION_STATE)
            .map_err(|e| Error::Env(format!("{}: physics state does not fit: {e:?}", self.id)))
    }

    /// The random stream (for checkpoints).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replace the random stream (checkpoint restore).
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }

    /// The current observation.
    pub fn obs(&self) -> Vec<f64> {
        let d = &self.data;
        let mut obs = Vec::with_capacity(self.obs_len);
        obs.extend_from_slice(&d.qpos()[self.body.skipped_qpos()..]);
        match self.body {
            Body::HalfCheetah => obs.extend_from_slice(d.qvel()),
            Body::Walker2d => obs.extend(d.qvel().iter().map(|&v| clip(v, -10.0, 10.0))),
            Body::Ant => {
                obs.extend_from_slice(d.qvel());
                let f = d.cfrc_ext();
                obs.extend(f[1..].iter().flatten().map(|&v| clip(v, -1.0, 1.0)));
            }
            Body::Humanoid => {
                obs.extend_from_slice(d.qvel());
                obs.extend(d.cinert()[1..].iter().flatten());
                obs.extend(d.cvel()[1..].iter().flatten());
                obs.extend_from_slice(&d.qfrc_actuator()[6..]);
                obs.extend(d.cfrc_ext()[1..].iter().flatten());
            }
        }
        debug_assert_eq!(obs.len(), self.obs_len);
        obs
    }

    /// The x (and y) position whose change over a step is rewarded.
    fn xy_position(&self) -> [f64; 2] {
        let d = &self.data;
        match self.body {
            Body::HalfCheetah | Body::Walker2d => [d.qpos()[0], 0.0],
            Body::Ant => {
                let p = d.xpos()[1];
                [p[0], p[1]]
            }
            Body::Humanoid => {
                // np.einsum("b,bj->j", body_mass, xipos): a plain running sum over bodies.
                let mut num = [0.0f64; 2];
                for (m, p) in self.body_mass.iter().zip(d.xipos()) {
                    num[0] += m * p[0];
                    num[1] += m * p[1];
                }
                [num[0] / self.total_mass, num[1] / self.total_mass]
            }
        }
    }

    fn is_healthy(&self) -> bool {
        let q = self.data.qpos();
        match self.body {
            Body::HalfCheetah => true,
            Body::Walker2d => {
                let (z, angle) = (q[1], q[2]);
                0.8 < z && z < 2.0 && -1.0 < angle && angle < 1.0
            }
            Body::Ant => {
                let finite = q.iter().chain(self.data.qvel()).all(|v| v.is_finite());
                finite && 0.2 <= q[2] && q[2] <= 1.0
            }
            Body::Humanoid => 1.0 < q[2] && q[2] < 2.0,
        }
    }

    /// The reward of the step just taken, from the x velocity and the action.
    fn reward(&self, x_velocity: f64, action: &[f64]) -> f64 {
        let healthy = if self.is_healthy() { 1.0 } else { 0.0 };
        let square_sum = |xs: &[f64]| pairwise_sum(xs.len(), |i| xs[i] * xs[i]);
        match self.body {
            Body::HalfCheetah => 1.0 * x_velocity - 0.1 * square_sum(action),
            Body::Walker2d => (1.0 * x_velocity + healthy * 1.0) - 0.001 * square_sum(action),
            Body::Ant => {
                let f = self.data.cfrc_ext().as_flattened();
                let contact = pairwise_sum(f.len(), |i| {
                    let c = clip(f[i], -1.0, 1.0);
                    c * c
                });
                (x_velocity + healthy * 1.0) - (0.5 * square_sum(action) + 0.0005 * contact)
            }
            Body::Humanoid => {
                let f = self.data.cfrc_ext().as_flattened();
                let contact = 5e-7 * pairwise_sum(f.len(), |i| f[i] * f[i]);
                let contact = clip(contact, f64::NEG_INFINITY, 10.0);
                let ctrl = 0.1 * square_sum(self.data.ctrl());
                (1.25 * x_velocity + healthy * 5.0) - (ctrl + contact)
            }
        }
    }
}

impl Gravity for MujocoEnv {
    /// The z component of the model's gravity (−9.81 by default).
    fn gravity(&self) -> f64 {
        self.data.model_opt().gravity[2]
    }

    /// Set the z component of the model's gravity; takes effect from the next physics step.
    fn set_gravity(&mut self, g: f64) {
        self.data.model_opt_mut().gravity[2] = g;
    }
}

impl Env for MujocoEnv {
    type Obs = Vec<f64>;
    type Action = Vec<f64>;

    /// `Box(-∞, ∞)` of 17 / 105 / 17 / 348 numbers.
    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![f64::NEG_INFINITY; self.obs_len],
            high: vec![f64::INFINITY; self.obs_len],
        }
    }

    /// The actuators' control range as float32 values (`[-1, 1]`; Humanoid `[-0.4, 0.4]`).
    fn action_space(&self) -> Space {
        Space::Box {
            low: self.action_low.clone(),
            high: self.action_high.clone(),
        }
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f64> {
        if let Some(seed) = seed {
            self.rng = crate::rng::stream(seed, self.body.stream());
        }
        let s = self.body.reset_noise_scale();
        let qpos: Vec<f64> = self
            .init_qpos
            .iter()
            .map(|&q| q + self.rng.random_range(-s..s))
            .collect();
        let qvel: Vec<f64> = match self.body {
            Body::HalfCheetah | Body::Ant => (self.init_qvel.iter())
                .map(|&v| v + s * self.rng.sample::<f64, _>(StandardNormal))
                .collect(),
            Body::Walker2d | Body::Humanoid => (self.init_qvel.iter())
                .map(|&v| v + self.rng.random_range(-s..s))
                .collect(),
        };
        self.reset_to(&qpos, &qvel)
    }

    /// Panics if the action does not have one number per actuator.
    fn step(&mut self, action: &Vec<f64>) -> Step<Vec<f64>> {
        assert_eq!(
            action.len(),
            self.action_low.len(),
            "{} action must have {} elements, got {}",
            self.id,
            self.action_low.len(),
            action.len()
        );
        let before = self.xy_position();
        self.data.ctrl_mut().copy_from_slice(action);
        for _ in 0..self.frame_skip {
            self.data.step();
        }
        self.data.rne_post_constraint();
        let after = self.xy_position();
        let x_velocity = (after[0] - before[0]) / self.dt;
        let reward = self.reward(x_velocity, action);
        Step {
            obs: self.obs(),
            reward,
            terminated: !self.is_healthy(),
            truncated: false,
        }
    }
}

/// `np.clip` for one value: NaN stays NaN.
pub(crate) fn clip(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

/// numpy's pairwise summation (`np.sum` of a contiguous float64 array, `pairwise_sum` in
/// numpy's `loops_utils.h`) of `term(0), …, term(n − 1)`: below 8 terms a running sum from
/// −0.0; up to 128 eight running sums combined as a tree, then the remainder one by one;
/// above that, split in halves (at a multiple of 8). Checked against numpy 2.4 on random
/// arrays of the sizes used here (6, 8, 14, 17, 84 terms).
pub fn pairwise_sum(n: usize, term: impl Fn(usize) -> f64 + Copy) -> f64 {
    pairwise(0, n, term)
}

fn pairwise(at: usize, n: usize, a: impl Fn(usize) -> f64 + Copy) -> f64 {
    if n < 8 {
        (at..at + n).fold(-0.0, |s, i| s + a(i))
    } else if n <= 128 {
        let mut r: [f64; 8] = std::array::from_fn(|j| a(at + j));
        let mut i = 8;
        while i < n - n % 8 {
            for (j, r) in r.iter_mut().enumerate() {
                *r += a(at + i + j);
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for i in i..n {
            res += a(at + i);
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise(at, n2, a) + pairwise(at + n2, n - n2, a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairwise_sum_orders() {
        // Below 8 terms: left to right.
        let sum = |xs: &[f64]| pairwise_sum(xs.len(), |i| xs[i]);
        assert_eq!(sum(&[1e16, 1.0, -1e16, 1.0]), 1.0);
        // 8 terms: ((a0+a1)+(a2+a3)) + ((a4+a5)+(a6+a7)); the 9th is added last.
        let xs = [1e16, 1.0, 1.0, 1.0, -1e16, 1.0, 1.0, 1.0, 1.0];
        let tree = ((1e16 + 1.0) + (1.0 + 1.0)) + ((-1e16 + 1.0) + (1.0 + 1.0));
        assert_eq!(sum(&xs), tree + 1.0);
        assert_eq!(sum(&[0.5; 200]), 100.0);
        assert!(sum(&[-0.0]).is_sign_negative());
    }

    #[test]
    fn clip_keeps_nan() {
        assert!(clip(f64::NAN, -1.0, 1.0).is_nan());
        assert_eq!(clip(3.0, -1.0, 1.0), 1.0);
        assert_eq!(clip(-3.0, -1.0, 1.0), -1.0);
        assert_eq!(clip(0.25, f64::NEG_INFINITY, 10.0), 0.25);
    }

    #[test]
    fn spaces_and_steps_of_every_body() {
        for (b, obs, act, hi) in [
            (Body::HalfCheetah, 17, 6, 1.0),
            (Body::Ant, 105, 8, 1.0),
            (Body::Walker2d, 17, 6, 1.0),
            (Body::Humanoid, 348, 17, f64::from(0.4f32)),
        ] {
            let mut env = MujocoEnv::new(b).unwrap();
            assert_eq!(env.id(), b.id());
            let Space::Box { low, high } = env.action_space() else {
                panic!()
            };
            assert_eq!((low.len(), high[0], low[0]), (act, hi, -hi));
            let Space::Box { low, .. } = env.observation_space() else {
                panic!()
            };
            assert_eq!(low.len(), obs);
            assert_eq!(env.reset(Some(1)).len(), obs);
            assert_eq!(env.step(&vec![0.0; act]).obs.len(), obs);
            assert_eq!(
                env.dt(),
                env.mj_data().model_opt().timestep * f64::from(b.frame_skip())
            );
        }
    }

    #[test]
    fn reset_noise_is_seeded_and_within_its_scale() {
        let mut env = MujocoEnv::new(Body::Walker2d).unwrap();
        let first = env.reset(Some(9));
        let (qpos0, s) = (env.init_qpos.clone(), Body::Walker2d.reset_noise_scale());
        for _ in 0..50 {
            env.reset(None);
            assert!(
                env.qpos()
                    .iter()
                    .zip(&qpos0)
                    .all(|(q, q0)| (q - q0).abs() < s)
            );
            assert!(env.qvel().iter().all(|v| v.abs() < s));
        }
        assert_eq!(env.reset(Some(9)), first);
        assert_ne!(env.reset(Some(10)), first);
        // HalfCheetah's velocity noise is Gaussian: some draws exceed the uniform scale.
        let mut env = MujocoEnv::new(Body::HalfCheetah).unwrap();
        env.reset(Some(0));
        let big = (0..20)
            .map(|_| {
                env.reset(None);
                env.qvel().iter().filter(|v| v.abs() > 0.1).count()
            })
            .sum::<usize>();
        assert!(big > 0);
    }

    #[test]
    fn gravity_is_a_knob_between_steps_and_survives_resets() {
        use crate::env::wrappers::AppendGravity;
        let mut env = AppendGravity::new(MujocoEnv::new(Body::HalfCheetah).unwrap());
        assert_eq!(env.gravity(), -9.81);
        let obs = env.reset(Some(0));
        assert_eq!((obs.len(), obs[17]), (18, -9.81));
        env.set_gravity(-3.0);
        let s = env.step(&vec![0.0; 6]);
        assert_eq!(s.obs[17], -3.0);
        assert_eq!(env.reset(None)[17], -3.0);
        // Lower gravity, slower fall: the torso's z velocity after a step from rest.
        let fall = |g: f64| {
            let mut e = MujocoEnv::new(Body::HalfCheetah).unwrap();
            e.set_gravity(g);
            let (q, v) = (e.init_qpos.clone(), e.init_qvel.clone());
            e.reset_to(&q, &v);
            e.step(&vec![0.0; 6]);
            e.qvel()[1]
        };
        assert!(fall(-9.81) < fall(-3.0) && fall(-3.0) < 0.0);
    }

    #[test]
    fn variants_change_the_named_geoms_only() {
        let size = |env: &MujocoEnv, name: &str| {
            let m = env.mj_data().model();
            let id = m
                .name_to_id(mujoco_rs::prelude::MjtObjBase::mjOBJ_GEOM, name)
                .unwrap();
            m.geom_size()[id]
        };
        for v in Variant::ALL {
            let base = MujocoEnv::new(v.body()).unwrap();
            let var = MujocoEnv::variant(v).unwrap();
            assert_eq!(var.id(), v.id());
            for g in v.geoms() {
                let (b, s) = (size(&base, g), size(&var, g));
                assert_eq!(s[0], b[0] * v.scale(), "{} {g}", v.id());
            }
            assert_ne!(base.body_mass, var.body_mass, "{}", v.id());
            assert_eq!(base.init_qpos.len(), var.init_qpos.len());
        }
        // Humanoid's shins are fromto capsules: only the radius is given, and scaled.
        let xml = scale_geom_sizes(Body::Humanoid.model_xml(), &["left_shin1"], 0.75).unwrap();
        assert!(xml.contains(r#"name="left_shin1" size="0.036750000000000005""#));
    }

    #[test]
    fn terminates_when_unhealthy_and_keeps_simulating() {
        let mut env = MujocoEnv::new(Body::Walker2d).unwrap().with_time_limit();
        env.reset(Some(0));
        let mut t = 0;
        while !env.step(&vec![1.0, -1.0, 1.0, -1.0, 1.0, -1.0]).terminated {
            t += 1;
            assert!(t < 1000, "a walker driven like this falls");
        }
        let z = env.inner().qpos()[1];
        env.step(&vec![0.0; 6]);
        assert_ne!(env.inner().qpos()[1], z);
    }

    #[test]
    #[should_panic(expected = "HalfCheetah-v5 action must have 6 elements, got 2")]
    fn wrong_action_length_panics() {
        let mut env = MujocoEnv::new(Body::HalfCheetah).unwrap();
        env.reset(Some(0));
        env.step(&vec![0.0; 2]);
    }

    #[test]
    fn vectorised_walkers_do_not_depend_on_the_thread_count() {
        use crate::env::VecEnv;
        let run = |threads| {
            let mut v = VecEnv::from_fn(3, threads, |_| {
                MujocoEnv::new(Body::Walker2d).unwrap().with_time_limit()
            });
            let mut trace = v.reset(Some(4));
            let mut ends = 0;
            for t in 0..120 {
                let a = |i: usize| vec![((t * 3 + i) % 5) as f64 * 0.5 - 1.0; 6];
                let s = v.step(&[a(0), a(1), a(2)]);
                ends += s.final_obs.iter().flatten().count();
                trace.extend(s.obs);
            }
            assert!(
                ends > 0,
                "random walkers fall: episodes end and are auto-reset"
            );
            (v.threads(), trace)
        };
        let (t1, a) = run(1);
        let (t2, b) = run(2);
        assert_eq!((t1, t2), (1, 2));
        assert_eq!(a, b);
    }

    #[test]
    fn the_linked_library_is_the_pinned_version() {
        init().unwrap();
        assert_eq!(mujoco_rs::mujoco_version(), "3.17.0");
        assert!(MujocoEnv::make("Hopper-v5").is_err());
    }

    #[test]
    fn geom_sizes_are_scaled_in_the_text() {
        let xml = r#"<mujoco><body><geom name="a" size="0.046 .106" type="capsule"/>
            <geom type='sphere' size='0.1' name='b'/><geom name="c" size="1"/></body></mujoco>"#;
        let out = scale_geom_sizes(xml, &["a", "b"], 1.25).unwrap();
        // The numbers Python's str(x * 1.25) gives for the same doubles.
        let a = r#"<geom name="a" size="0.057499999999999996 0.1325" type="capsule"/>"#;
        assert!(out.contains(a), "{out}");
        assert!(
            out.contains("<geom type='sphere' size='0.125' name='b'/>"),
            "{out}"
        );
        assert!(out.contains(r#"<geom name="c" size="1"/>"#), "{out}");
        let missing = scale_geom_sizes(xml, &["zz"], 1.25).unwrap_err();
        assert!(
            missing.to_string().contains("0 geoms named `zz`"),
            "{missing}"
        );
    }
}
