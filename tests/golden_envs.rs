//! Golden tests: the Rust CartPole, CartPoleLong, Pendulum and Catcher replay trajectories
//! recorded from their references — Gymnasium 1.4.0 (`scripts/golden/make_classic.py`) and
//! PLE's Catcher on pygame 2 (`scripts/golden/make_catcher.py`) — from the same initial
//! states with the same actions, and must match step for step: float32 observations exactly
//! (compared as f32), rewards to 1e-12 (they are in fact bit-equal), and the terminated /
//! truncated flags exactly; for CartPole and Pendulum the f64 state after the last step is
//! also compared bit for bit. The largest differences seen are printed (`--nocapture`).
//!
//! Every float in the files is a string, parsed with `str::parse` (correctly rounded), so the
//! values compared are exactly the ones the references produced.

use cascade_rl::env::{
    CartPole, Catcher, Env, Pendulum, Step, TimeLimit, cart_pole, catcher, pendulum,
};
use serde_json::Value;

/// A golden file, parsed.
fn load(name: &str) -> Value {
    let path = format!("{}/tests/golden/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// A number stored as a string (or, for integers, as a JSON number).
fn num(v: &Value) -> f64 {
    match v {
        Value::String(s) => s.parse().unwrap_or_else(|e| panic!("{s:?}: {e}")),
        Value::Number(n) => {
            let i = n
                .as_i64()
                .unwrap_or_else(|| panic!("{n} is not an integer"));
            i as f64
        }
        other => panic!("expected a number, got {other}"),
    }
}

/// A list of numbers.
fn nums(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(num).collect()
}

/// A float32 value stored as its shortest decimal string.
fn f32_of(v: &Value) -> f32 {
    let s = v.as_str().expect("float32 values are strings");
    s.parse().unwrap_or_else(|e| panic!("{s:?}: {e}"))
}

/// A per-step flag string such as `"0001"`.
fn flags(v: &Value) -> Vec<bool> {
    v.as_str()
        .expect("flag string")
        .bytes()
        .map(|b| b == b'1')
        .collect()
}

/// The dynamics changes of an episode: `(step, parameter, value)`.
fn changes(ep: &Value) -> Vec<(usize, String, f64)> {
    ep["changes"]
        .as_array()
        .expect("changes")
        .iter()
        .map(|c| {
            (
                c["step"].as_u64().expect("step") as usize,
                c["param"].as_str().expect("param").to_owned(),
                num(&c["value"]),
            )
        })
        .collect()
}

/// Largest differences seen, for the report.
#[derive(Default)]
struct MaxDiff {
    obs: f64,
    reward: f64,
    steps: usize,
}

impl MaxDiff {
    fn print(&self, what: &str) {
        eprintln!(
            "{what}: {} steps, largest |Δobs| {:e}, largest |Δreward| {:e}",
            self.steps, self.obs, self.reward
        );
    }
}

/// Compare a float32 observation exactly (as f32); also check ours holds an f32 value.
fn check_f32_obs(ours: &[f64], golden: &Value, diff: &mut MaxDiff, at: &str) {
    let golden = golden.as_array().expect("obs");
    assert_eq!(ours.len(), golden.len(), "{at}: observation length");
    for (i, (&o, g)) in ours.iter().zip(golden).enumerate() {
        let g = f32_of(g);
        assert_eq!(
            f64::from(o as f32),
            o,
            "{at}: obs[{i}] = {o} is not an f32 value"
        );
        diff.obs = diff.obs.max((o - f64::from(g)).abs());
        assert_eq!(o as f32, g, "{at}: obs[{i}]: ours {o}, reference {g}");
    }
}

/// Compare reward and flags of one step.
fn check_step<O>(s: &Step<O>, ep: &Value, t: usize, diff: &mut MaxDiff, at: &str) {
    let reward = num(&ep["reward"][t]);
    let d = (s.reward - reward).abs();
    diff.reward = diff.reward.max(d);
    assert!(
        d <= 1e-12,
        "{at}: reward ours {}, reference {reward}",
        s.reward
    );
    assert_eq!(
        s.terminated,
        flags(&ep["terminated"])[t],
        "{at}: terminated"
    );
    assert_eq!(s.truncated, flags(&ep["truncated"])[t], "{at}: truncated");
    diff.steps += 1;
}

fn replay_cartpole(file: &str, make: fn() -> CartPole) {
    let data = load(file);
    let mut diff = MaxDiff::default();
    let mut truncations = 0;
    for (k, ep) in data["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .enumerate()
    {
        let name = ep["name"].as_str().unwrap_or("?");
        let mut env = make().with_time_limit();
        env.reset(Some(k as u64));
        assert_eq!(
            env.inner().half_length(),
            num(&ep["half_length"]),
            "{file}: half-length"
        );
        let init = nums(&ep["init_state"]);
        let obs0 = env
            .inner_mut()
            .set_state([init[0], init[1], init[2], init[3]]);
        check_f32_obs(
            &obs0,
            &ep["obs0"],
            &mut diff,
            &format!("{file} {name}: obs0"),
        );
        let changes = changes(ep);
        for (t, a) in ep["actions"]
            .as_array()
            .expect("actions")
            .iter()
            .enumerate()
        {
            for (_, param, v) in changes.iter().filter(|c| c.0 == t) {
                let inner = env.inner_mut();
                match param.as_str() {
                    "gravity" => inner.set_gravity(*v),
                    "masspole" => inner.set_mass_pole(*v),
                    "masscart" => inner.set_mass_cart(*v),
                    "force_mag" => inner.set_force_mag(*v),
                    "length" => inner.set_half_length(*v),
                    p => panic!("unknown cart-pole parameter {p}"),
                }
            }
            let at = format!("{file} episode {k} ({name}) step {t}");
            let s = env.step(&(a.as_u64().expect("action") as usize));
            check_f32_obs(&s.obs, &ep["obs"][t], &mut diff, &at);
            check_step(&s, ep, t, &mut diff, &at);
            truncations += usize::from(s.truncated);
        }
        let fin = nums(&ep["final_state"]);
        assert_eq!(
            env.inner().state().to_vec(),
            fin,
            "{file} {name}: final f64 state"
        );
    }
    assert!(
        truncations > 0,
        "{file}: no episode reached the {} step limit",
        cart_pole::MAX_STEPS
    );
    diff.print(file);
}

#[test]
fn cartpole_v1_matches_gymnasium() {
    replay_cartpole("cartpole_v1.json", CartPole::new);
}

#[test]
fn cartpole_long_matches_gymnasium_with_the_pole_doubled() {
    replay_cartpole("cartpole_long.json", CartPole::long);
}

#[test]
fn pendulum_v1_matches_gymnasium() {
    let file = "pendulum_v1.json";
    let data = load(file);
    let mut diff = MaxDiff::default();
    let mut gravities = Vec::new();
    for (k, ep) in data["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .enumerate()
    {
        let name = ep["name"].as_str().unwrap_or("?");
        let g = num(&ep["g"]);
        gravities.push(g);
        let mut env = Pendulum::new(g).with_time_limit();
        env.reset(Some(k as u64));
        let init = nums(&ep["init_state"]);
        let obs0 = env.inner_mut().set_state(init[0], init[1]);
        check_f32_obs(
            &obs0,
            &ep["obs0"],
            &mut diff,
            &format!("{file} {name}: obs0"),
        );
        let changes = changes(ep);
        let actions = nums(&ep["actions"]);
        for (t, &u) in actions.iter().enumerate() {
            for (_, param, v) in changes.iter().filter(|c| c.0 == t) {
                assert_eq!(param, "g", "unknown pendulum parameter");
                env.inner_mut().set_gravity(*v);
                gravities.push(*v);
            }
            let at = format!("{file} episode {k} ({name}) step {t}");
            let s = env.step(&vec![u]);
            check_f32_obs(&s.obs, &ep["obs"][t], &mut diff, &at);
            check_step(&s, ep, t, &mut diff, &at);
        }
        assert_eq!(actions.len() as u64, pendulum::MAX_STEPS);
        let (th, thdot) = env.inner().state();
        assert_eq!(
            vec![th, thdot],
            nums(&ep["final_state"]),
            "{file} {name}: final f64 state"
        );
    }
    for g in [7.0, 10.0, 12.5] {
        assert!(gravities.contains(&g), "no golden episode with g = {g}");
    }
    diff.print(file);
}

#[test]
fn catcher_matches_ple() {
    let file = "catcher.json";
    let data = load(file);
    let mut diff = MaxDiff::default();
    let (mut spawns, mut catches, mut misses, mut one_life) = (0, 0, 0, 0);
    for (k, ep) in data["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .enumerate()
    {
        let name = ep["name"].as_str().unwrap_or("?");
        let mut game = Catcher::new();
        game.set_loss_reward(num(&ep["loss_reward"]));
        let init_lives = ep["init_lives"].as_u64().expect("init_lives") as u32;
        game.set_init_lives(init_lives);
        one_life += usize::from(init_lives == 1);
        let (xs, ys) = game.spawn_positions();
        let mut env = TimeLimit::new(game, catcher::MAX_STEPS);
        env.reset(Some(k as u64));
        let init = nums(&ep["init_state"]);
        env.inner_mut()
            .set_state(init[0] as i64, init[1], init[2] as i64, init[3] as i64);
        let (spawn, lives) = (flags(&ep["spawn"]), ep["lives"].as_str().expect("lives"));
        for (t, a) in ep["actions"]
            .as_array()
            .expect("actions")
            .iter()
            .enumerate()
        {
            let at = format!("{file} episode {k} ({name}) step {t}");
            let s = env.step(&(a.as_u64().expect("action") as usize));
            let golden = nums(&ep["obs"][t]);
            check_step(&s, ep, t, &mut diff, &at);
            let expect_lives = u32::from(lives.as_bytes()[t] - b'0');
            assert_eq!(env.inner().lives(), expect_lives, "{at}: lives");
            // The paddle matches exactly.
            assert_eq!(s.obs[..2], golden[..2], "{at}: paddle");
            diff.obs = diff.obs.max((s.obs[1] - golden[1]).abs());
            if spawn[t] {
                // A new fruit, from PLE's random stream: ours must be a legal spawn, fallen
                // one frame (2 px); then take PLE's, to carry on in step.
                spawns += 1;
                catches += usize::from(s.reward > 0.0);
                misses += usize::from(s.reward < 0.0);
                assert!(
                    xs.contains(&(s.obs[2] as i64)),
                    "{at}: spawn x {}",
                    s.obs[2]
                );
                assert!(
                    ys.contains(&(2 - s.obs[3] as i64)),
                    "{at}: spawn y {}",
                    s.obs[3]
                );
                assert!(xs.contains(&(golden[2] as i64)) && ys.contains(&(2 - golden[3] as i64)));
                env.inner_mut()
                    .set_fruit(golden[2] as i64, golden[3] as i64);
            } else {
                assert_eq!(s.obs[2..], golden[2..], "{at}: fruit");
            }
        }
    }
    assert!(
        catches > 10 && misses > 5 && one_life >= 2,
        "{spawns} spawns, {catches} catches, {misses} misses, {one_life} one-life games"
    );
    eprintln!("{file}: {spawns} fruit spawns ({catches} catches, {misses} misses) replayed");
    diff.print(file);
}
