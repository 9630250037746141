//! RoboSumo Ant-vs-Ant (feature `mujoco`): the scene and rules of `src/env/robosumo.rs`
//! against the Python MuJoCo 3.17.0 bindings (`scripts/golden/make_robosumo.py`: the same
//! MJCF, the same start states and actions, RoboSumo's observation and dense terms computed
//! with numpy), and the win / loss / draw / both-out rules on bodies placed by hand.

#![cfg(feature = "mujoco")]

use cascade_rl::env::robosumo::{
    self, ACT_DIM, DRAW, FALL_Z, OBS_DIM, Outcome, RING_EDGE, RoboSumo, START_RADIUS, START_Z,
    TRAIN_STEPS, WIN,
};
use serde_json::Value;

fn load() -> Value {
    let path = format!(
        "{}/tests/golden/robosumo_ant_vs_ant.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn nums(v: &Value) -> Vec<f64> {
    let parse = |x: &Value| {
        x.as_str()
            .expect("floats are strings")
            .parse::<f64>()
            .unwrap()
    };
    v.as_array().expect("array").iter().map(parse).collect()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn scene_steps_bit_for_bit_like_the_python_bindings() {
    let golden = load();
    assert_eq!(golden["mujoco"], "3.17.0");
    // A limit beyond the recorded steps: the golden run ignores the rules' episode end.
    let mut env = RoboSumo::new(10_000).unwrap();
    for ep in golden["episodes"].as_array().unwrap() {
        let obs0 = env.reset_to(&nums(&ep["init_qpos"]), &nums(&ep["init_qvel"]));
        for p in 0..2 {
            assert_eq!(bits(&obs0[p]), bits(&nums(&ep["obs0"][p])), "start obs {p}");
        }
        let mut stored_obs = ep["obs"].as_array().unwrap().iter();
        for (t, a) in ep["actions"].as_array().unwrap().iter().enumerate() {
            let a = nums(a);
            let st = env.step([&a[..ACT_DIM], &a[ACT_DIM..]]);
            let torso = nums(&ep["torso"][t]);
            let ours: Vec<f64> = (0..2).flat_map(|p| env.torso(p)).collect();
            assert_eq!(
                bits(&ours),
                bits(&torso),
                "seed {} step {t}: torsos",
                ep["seed"]
            );
            for p in 0..2 {
                let sh = nums(&ep["shaping"][t][p]);
                let s = st.shaping[p];
                assert_eq!(
                    bits(&[s.ctrl, s.move_to_opponent, s.push_out]),
                    bits(&sh),
                    "seed {} step {t} player {p}: shaping",
                    ep["seed"]
                );
            }
            if (t + 1) % 10 == 0 {
                let o = stored_obs.next().expect("an observation every 10 steps");
                for p in 0..2 {
                    assert_eq!(st.obs[p].len(), OBS_DIM);
                    assert_eq!(bits(&st.obs[p]), bits(&nums(&o[p])), "step {t} obs {p}");
                }
            }
        }
        assert_eq!(bits(env.mj_data().qpos()), bits(&nums(&ep["final_qpos"])));
        assert_eq!(bits(env.mj_data().qvel()), bits(&nums(&ep["final_qvel"])));
    }
}

/// A state with player 0's torso at `p0` and player 1's at `p1` (everything else at the
/// model's rest pose, upright, at rest).
fn placed(env: &mut RoboSumo, p0: [f64; 3], p1: [f64; 3]) {
    env.reset(Some(0));
    let mut qpos = env.mj_data().qpos().to_vec();
    qpos.iter_mut().for_each(|q| *q = 0.0);
    for (p, xyz) in [p0, p1].into_iter().enumerate() {
        qpos[p * 15..p * 15 + 3].copy_from_slice(&xyz);
        qpos[p * 15 + 3] = 1.0; // identity quaternion
    }
    let qvel = vec![0.0; env.mj_data().qvel().len()];
    env.reset_to(&qpos, &qvel);
}

const ZERO: [f64; ACT_DIM] = [0.0; ACT_DIM];

#[test]
fn a_player_pushed_past_the_edge_loses() {
    let mut env = RoboSumo::new(TRAIN_STEPS).unwrap();
    // Player 1 beyond x = 2.1 (over the floor, falling): out at once.
    placed(&mut env, [0.0, 0.0, 1.25], [2.5, 0.0, 1.25]);
    assert!(env.is_out(1) && !env.is_out(0));
    let st = env.step([&ZERO, &ZERO]);
    assert_eq!(st.outcome, Some(Outcome::Win(0)));
    assert_eq!(st.outcome.unwrap().sparse(0), WIN);
    assert_eq!(st.outcome.unwrap().sparse(1), -WIN);
    assert_eq!(st.outcome.unwrap().score(0), 1.0);
    assert_eq!(st.outcome.unwrap().score(1), 0.0);
    // The edge is `max(|x|, |y|) ≥ 2.1`: on y too, and exactly at 2.1.
    placed(&mut env, [0.0, -RING_EDGE, 1.25], [0.0, 0.0, 1.25]);
    assert!(env.is_out(0) && !env.is_out(1));
    let st = env.step([&ZERO, &ZERO]);
    assert_eq!(st.outcome, Some(Outcome::Win(1)));
}

#[test]
fn a_player_that_falls_off_the_tatami_loses() {
    let mut env = RoboSumo::new(TRAIN_STEPS).unwrap();
    // Player 0 inside the ring's x/y bounds but low (below the tatami's top at 0.5): a fall.
    placed(&mut env, [1.0, 1.0, FALL_Z - 0.01], [-1.0, 0.0, 1.25]);
    assert!(env.is_out(0));
    placed(&mut env, [1.0, 1.0, FALL_Z + 0.01], [-1.0, 0.0, 1.25]);
    assert!(!env.is_out(0));
    // Placed beside the tatami (x = −2.4, beyond its half-size 2.3) at z = 0.4, below its
    // top: out by both rules; the step's outcome is the other player's win.
    placed(&mut env, [0.0, 0.0, 1.25], [-2.4, 0.0, 0.4]);
    assert!(env.is_out(1));
    let st = env.step([&ZERO, &ZERO]);
    assert_eq!(st.outcome, Some(Outcome::Win(0)));
}

#[test]
fn both_out_on_one_step_is_both_out() {
    let mut env = RoboSumo::new(TRAIN_STEPS).unwrap();
    placed(&mut env, [2.5, 0.0, 1.25], [-2.5, 0.0, 1.25]);
    let st = env.step([&ZERO, &ZERO]);
    assert_eq!(st.outcome, Some(Outcome::BothOut));
    // Each collects its loss and its win (RoboSumo's additive rule).
    assert_eq!(st.outcome.unwrap().sparse(0), 0.0);
    assert_eq!(st.outcome.unwrap().score(1), 0.5);
}

#[test]
fn nobody_out_by_the_limit_is_a_draw() {
    let limit = 20;
    let mut env = RoboSumo::new(limit).unwrap();
    placed(&mut env, [1.0, 0.0, 1.25], [-1.0, 0.0, 1.25]);
    for t in 1..=limit {
        let st = env.step([&ZERO, &ZERO]);
        assert!(!env.is_out(0) && !env.is_out(1));
        if t < limit {
            assert_eq!(st.outcome, None, "step {t}");
        } else {
            assert_eq!(st.outcome, Some(Outcome::Draw));
            assert_eq!(st.outcome.unwrap().sparse(0), DRAW);
            assert_eq!(st.outcome.unwrap().sparse(1), DRAW);
            // The curriculum at α = 0 is the sparse reward, at α = 1 the dense one.
            assert_eq!(st.reward(0, 0.0), DRAW);
            assert_eq!(st.reward(0, 1.0), st.shaping[0].total());
        }
    }
}

#[test]
fn shaping_terms_match_hand_computed_values() {
    // Player at (0, 0) moving to (0.1, 0) in dt = 0.05 (v = (2, 0)); opponent after the step
    // at (1, 1): d = (1, 1)/√2, v·d = √2, move = 0.1√2; push = −10·exp(−√2); action all 0.5:
    // ctrl = −0.1·8·0.25 = −0.2.
    let s = robosumo::shaping(&[0.5; 8], [0.0, 0.0], [0.1, 0.0], [1.0, 1.0], 0.05);
    assert!((s.ctrl + 0.2).abs() < 1e-15);
    assert!((s.move_to_opponent - 0.1 * 2f64.sqrt()).abs() < 1e-12);
    assert!((s.push_out + 10.0 * (-(2f64.sqrt())).exp()).abs() < 1e-12);
    // Moving away from the opponent earns nothing (the max with 0).
    let away = robosumo::shaping(&[0.0; 8], [0.0, 0.0], [-0.1, 0.0], [1.0, 0.0], 0.05);
    assert_eq!(away.move_to_opponent, 0.0);
    assert_eq!(away.ctrl, 0.0);
    assert!((away.push_out + 10.0 * (-1f64).exp()).abs() < 1e-12);
}

#[test]
fn start_positions_are_opposite_on_the_circle_with_noise() {
    let mut env = RoboSumo::new(TRAIN_STEPS).unwrap();
    let (mut angles, n) = (Vec::new(), 400);
    for i in 0..n {
        let obs = env.reset(Some(i));
        assert_eq!(obs[0].len(), OBS_DIM);
        let (a, b) = (env.torso(0), env.torso(1));
        for p in [a, b] {
            let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
            // Radius 1.15 moved by at most 0.1 in x and y; height 1.25 ± 0.1.
            assert!(
                (r - START_RADIUS).abs() <= 0.1 * 2f64.sqrt() + 1e-12,
                "r {r}"
            );
            assert!((p[2] - START_Z).abs() <= 0.1, "z {}", p[2]);
        }
        // Opposite: the midpoint is within the noise of the centre.
        assert!(((a[0] + b[0]) / 2.0).abs() <= 0.1 && ((a[1] + b[1]) / 2.0).abs() <= 0.1);
        // Player 1's observation sees player 0's torso position as the opponent's.
        assert_eq!(&obs[1][107..110], &a[..]);
        angles.push(a[1].atan2(a[0]));
    }
    // The start angle is uniform: each quadrant gets about a quarter of 400 starts.
    for q in 0..4 {
        let lo = -std::f64::consts::PI + q as f64 * std::f64::consts::FRAC_PI_2;
        let k = angles
            .iter()
            .filter(|&&x| x >= lo && x < lo + std::f64::consts::FRAC_PI_2)
            .count();
        assert!((70..=130).contains(&k), "quadrant {q}: {k} of {n}");
    }
    // Same seed, same start; another seed, another.
    let a = env.reset(Some(7));
    assert_eq!(a, env.reset(Some(7)));
    assert_ne!(a, env.reset(Some(8)));
}

#[test]
fn physics_state_restores_bit_for_bit() {
    let mut env = RoboSumo::new(TRAIN_STEPS).unwrap();
    env.reset(Some(3));
    let act = [0.3; ACT_DIM];
    for _ in 0..10 {
        env.step([&act, &ZERO]);
    }
    let (state, steps, rng) = (env.physics_state(), env.steps(), env.rng().clone());
    let run = |env: &mut RoboSumo| (0..20).map(|_| env.step([&ZERO, &act])).collect::<Vec<_>>();
    let first = run(&mut env);
    let mut other = RoboSumo::new(TRAIN_STEPS).unwrap();
    other.reset(Some(99));
    other.set_physics_state(&state, steps).unwrap();
    other.set_rng(rng);
    assert_eq!(run(&mut other), first);
}
