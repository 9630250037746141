//! Golden tests (feature `mujoco`): the Rust HalfCheetah-v5, Ant-v5, Walker2d-v5,
//! Humanoid-v5 and the four body variants replay trajectories recorded from Gymnasium 1.4.0 on
//! MuJoCo 3.17.0 (`scripts/golden/make_mujoco.py`), from the same start states with the same
//! actions and gravity changes. Observations and rewards must agree to 1e-9 and the flags
//! exactly; `qpos`/`qvel` after the last step must be bit-equal. The largest differences seen
//! are printed (`cargo test --features mujoco --test golden_mujoco -- --nocapture`).
//!
//! Every float in the files is a string, parsed with `str::parse` (correctly rounded), so the
//! values compared are exactly the ones the reference produced.

#![cfg(feature = "mujoco")]

use cascade_rl::env::mujoco::{Body, MujocoEnv, Variant};
use cascade_rl::env::wrappers::Gravity;
use cascade_rl::env::{Env, TimeLimit};
use serde_json::Value;

/// Tolerance on observations and rewards.
const TOL: f64 = 1e-9;

fn load(name: &str) -> Value {
    let path = format!("{}/tests/golden/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn num(v: &Value) -> f64 {
    let s = v.as_str().expect("floats are strings");
    s.parse().unwrap_or_else(|e| panic!("{s:?}: {e}"))
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(num).collect()
}

fn flags(v: &Value) -> Vec<bool> {
    v.as_str()
        .expect("flags")
        .bytes()
        .map(|b| b == b'1')
        .collect()
}

/// Largest differences seen in one file.
#[derive(Default)]
struct MaxDiff {
    obs: f64,
    reward: f64,
    steps: usize,
    obs_compared: usize,
}

/// Compare two vectors to [`TOL`]; NaN must meet NaN.
fn compare(ours: &[f64], golden: &[f64], at: &str) -> f64 {
    assert_eq!(ours.len(), golden.len(), "{at}: length");
    let mut worst = 0.0f64;
    for (i, (&o, &g)) in ours.iter().zip(golden).enumerate() {
        if o.is_nan() && g.is_nan() {
            continue;
        }
        let d = (o - g).abs();
        assert!(d <= TOL, "{at}[{i}]: ours {o:e}, reference {g:e}");
        worst = worst.max(d);
    }
    worst
}

fn replay(file: &str, make: impl Fn() -> MujocoEnv) {
    let data = load(file);
    assert_eq!(data["gymnasium"], "1.4.0", "{file}: generator's Gymnasium");
    assert_eq!(data["mujoco"], "3.17.0", "{file}: generator's MuJoCo");
    let mut diff = MaxDiff::default();
    for ep in data["episodes"].as_array().expect("episodes") {
        let name = ep["name"].as_str().unwrap_or("?");
        let mut env: TimeLimit<MujocoEnv> = make().with_time_limit();
        env.reset(Some(ep["seed"].as_u64().expect("seed")));
        let obs0 = env
            .inner_mut()
            .reset_to(&nums(&ep["init_qpos"]), &nums(&ep["init_qvel"]));
        diff.obs = diff.obs.max(compare(
            &obs0,
            &nums(&ep["obs0"]),
            &format!("{file} {name} obs0"),
        ));
        let changes: Vec<(usize, f64)> = (ep["changes"].as_array().expect("changes").iter())
            .map(|c| {
                assert_eq!(c["param"], "gravity");
                (c["step"].as_u64().expect("step") as usize, num(&c["value"]))
            })
            .collect();
        let obs_steps: Vec<usize> = (ep["obs_steps"].as_array().expect("obs_steps").iter())
            .map(|v| v.as_u64().expect("step") as usize)
            .collect();
        let mut golden_obs = ep["obs"].as_array().expect("obs").iter();
        let (term, trunc) = (flags(&ep["terminated"]), flags(&ep["truncated"]));
        for (t, action) in ep["actions"]
            .as_array()
            .expect("actions")
            .iter()
            .enumerate()
        {
            for &(_, g) in changes.iter().filter(|c| c.0 == t) {
                env.inner_mut().set_gravity(g);
            }
            let at = format!("{file} {name:?} step {t}");
            let s = env.step(&nums(action));
            let reward = num(&ep["reward"][t]);
            let d = (s.reward - reward).abs();
            assert!(
                d <= TOL,
                "{at}: reward ours {}, reference {reward}",
                s.reward
            );
            diff.reward = diff.reward.max(d);
            assert_eq!(s.terminated, term[t], "{at}: terminated");
            assert_eq!(s.truncated, trunc[t], "{at}: truncated");
            if obs_steps.contains(&t) {
                let g = nums(golden_obs.next().expect("an observation for this step"));
                diff.obs = diff.obs.max(compare(&s.obs, &g, &format!("{at} obs")));
                diff.obs_compared += 1;
            }
            diff.steps += 1;
        }
        assert!(
            golden_obs.next().is_none(),
            "{file} {name}: unused observations"
        );
        let (qpos, qvel) = (nums(&ep["final_qpos"]), nums(&ep["final_qvel"]));
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(env.inner().qpos()),
            bits(&qpos),
            "{file} {name}: final qpos"
        );
        assert_eq!(
            bits(env.inner().qvel()),
            bits(&qvel),
            "{file} {name}: final qvel"
        );
    }
    eprintln!(
        "{file}: {} steps, {} observations compared, largest |Δobs| {:e}, largest |Δreward| {:e}, \
         final qpos/qvel bit-equal",
        diff.steps, diff.obs_compared, diff.obs, diff.reward
    );
}

fn body(b: Body) {
    replay(&format!("mujoco_{}.json", b.id()), || {
        MujocoEnv::new(b).expect("MuJoCo env")
    });
}

fn variant(v: Variant) {
    let file = format!("mujoco_{}.json", v.id());
    let data = load(&file);
    assert_eq!(data["base"], v.body().id(), "{file}: base env");
    assert_eq!(data["model"], v.body().model_file(), "{file}: model");
    let geoms: Vec<&str> = (data["geoms"].as_array().expect("geoms").iter())
        .map(|g| g.as_str().expect("geom"))
        .collect();
    assert_eq!(geoms, v.geoms(), "{file}: geoms");
    assert_eq!(num(&data["size_scale"]), v.scale(), "{file}: scale");
    replay(&file, || MujocoEnv::variant(v).expect("MuJoCo variant"));
}

#[test]
fn half_cheetah_v5() {
    body(Body::HalfCheetah);
}

#[test]
fn ant_v5() {
    body(Body::Ant);
}

#[test]
fn walker2d_v5() {
    body(Body::Walker2d);
}

#[test]
fn humanoid_v5() {
    body(Body::Humanoid);
}

#[test]
fn half_cheetah_big_leg() {
    variant(Variant::HalfCheetahBigLeg);
}

#[test]
fn walker2d_big_leg() {
    variant(Variant::Walker2dBigLeg);
}

#[test]
fn humanoid_small_leg() {
    variant(Variant::HumanoidSmallLeg);
}

#[test]
fn humanoid_big_leg() {
    variant(Variant::HumanoidBigLeg);
}
