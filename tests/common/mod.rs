//! Helpers shared by the end-to-end tests that drive the `cascade` binary.
// Each test crate uses its own subset of these.
#![allow(dead_code)]

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A small grid-world experiment: 5×5 grid, 4 epochs of 40 episodes, 2 seeds.
pub const TINY_GRIDWORLD: &str = r#"
name = "tiny"
seeds = [3, 4]
[gridworld]
checkpoint_every = 25
[gridworld.env]
size = 5
max_steps = 2000
[gridworld.schedule]
epochs = 4
episodes_per_epoch = 40
[gridworld.snapshot]
epoch = 2
fraction = 0.5
[gridworld.metrics]
good_policy_length = 8.0
window = 5
"#;

/// A small deep-Q experiment: two tasks (Cart-Pole, Catcher), a control and a Benna-Fusi agent
/// with small networks, 4 epochs × 30 episodes, 2 seeds.
pub const TINY_DEEP_Q: &str = r#"
name = "tiny_deep"
seeds = [5, 6]
[deep_q]
tasks = ["cart_pole", "catcher"]
epochs = 4
episodes_per_epoch = 30
max_steps = 60
test_every = 5
checkpoint_every = 7
[deep_q.agent]
hidden = [16, 8]
replay_size = 200
batch_size = 16
epsilon_decay = 0.9
[deep_q.metrics]
window = 2
threshold = { cart_pole = 20.0, cart_pole_long = 20.0, catcher = -1.0 }
[[deep_q.agents]]
name = "control"
consolidation = "none"
[[deep_q.agents]]
name = "bf"
consolidation = "benna_fusi"
[deep_q.agents.chain]
n_variables = 6
g12 = 0.001625
[deep_q.report]
kind = "relearn"
figures = ["fig_tiny"]
"#;

/// A small continual-SAC experiment on Pendulum under a sine gravity schedule, 1,400 steps, all five replay kinds, 1 seed.
pub const TINY_SAC: &str = r#"
name = "sac_tiny"
seeds = [5]
[continual_sac]
env = "Pendulum-v1"
total_steps = 1400
log_every = 50
checkpoint_every = 300
append_gravity = true
sac = { hidden = [16, 16], batch_size = 16, learning_starts = 50 }
gravity = { kind = "sine", from = 8.0, to = 12.0, steps = 1400, interval = 100 }
eval = { every_episodes = 2, gravities = [8.0, 12.0] }
[[continual_sac.agents]]
name = "fifo"
replay = { kind = "fifo", capacity = 500 }
[[continual_sac.agents]]
name = "reservoir"
replay = { kind = "reservoir", capacity = 500 }
[[continual_sac.agents]]
name = "half"
replay = { kind = "half_reservoir_fifo", capacity = 500 }
[[continual_sac.agents]]
name = "mtr"
replay = { kind = "mtr", capacity = 500, nb = 5 }
[[continual_sac.agents]]
name = "mtr_irm"
replay = { kind = "mtr", capacity = 500, nb = 5 }
irm = true
"#;

/// A small policy-consolidation experiment, 2,560 steps, every PPO objective, 1 seed: two
/// alternating copies of Pendulum (the default build has no MuJoCo), the switching mechanics
/// without the bodies. Checkpoints every 256 steps fall inside 200-step episodes.
pub const TINY_PC: &str = r#"
name = "pc_tiny"
seeds = [3]
[policy_consolidation]
tasks = ["Pendulum-v1", "Pendulum-v1"]
switch_every = 512
total_steps = 2560
checkpoint_every = 256
reset_normaliser_at_switch = true
[policy_consolidation.ppo]
horizon = 256
minibatches = 4
epochs = 2
hidden = [16, 16]
[policy_consolidation.eval]
env = "Pendulum-v1"
every = 512
[[policy_consolidation.agents]]
name = "pc"
objective = "cascade"
beta = 0.5
n_policies = 3
[[policy_consolidation.agents]]
name = "clip"
objective = "clip"
[[policy_consolidation.agents]]
name = "kl"
objective = "fixed_kl"
beta = 10.0
kl_direction = "old_new"
[[policy_consolidation.agents]]
name = "adaptive"
objective = "adaptive_kl"
"#;

/// [`TINY_GRIDWORLD`] run into `dir/out` (its config written to `dir/tiny.toml`), to the end
/// or stopped after `stop_after` episodes of each unit (so every unit has a checkpoint to
/// resume); the run directory.
pub fn tiny_gridworld_run(dir: &Path, stop_after: Option<u64>) -> PathBuf {
    let cfg = write(dir, "tiny.toml", TINY_GRIDWORLD);
    let out = dir.join("out");
    let stop = stop_after.map(|n| n.to_string());
    let mut args = vec![
        "run",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ];
    if let Some(n) = &stop {
        args.extend(["--stop-after", n]);
    }
    ok(&args);
    out.join("tiny")
}

/// Every file under `root`, recursively, sorted.
pub fn all_files(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// Every file under `root` with its bytes, sorted by path.
pub fn snapshot(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    all_files(root)
        .into_iter()
        .map(|p| {
            let bytes = fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect()
}

/// Run `cascade` with `args`.
pub fn cascade(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args(args)
        .output()
        .expect("cascade runs")
}

/// Run `cascade` with `args`, assert that it succeeded, and return its standard output.
pub fn ok(args: &[&str]) -> String {
    let out = cascade(args);
    assert!(
        out.status.success(),
        "cascade {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// `cascade run <cfg> --out <out> -q`, asserted to succeed; its standard output.
pub fn run_quiet(cfg: &Path, out: &Path) -> String {
    ok(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ])
}

/// Assert that `out` is a refusal: a failed exit, one line on standard error, no panic, and
/// each of `expect` in that line.
pub fn assert_refused_in_one_line(out: &Output, expect: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.starts_with("error: "), "{err}");
    for e in expect {
        assert!(err.contains(e), "{err:?} should mention {e:?}");
    }
}

/// `p` as a command-line argument.
pub fn path(p: &Path) -> &str {
    p.to_str().expect("test paths are UTF-8")
}

/// Write `text` to `dir/name` and return the path.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    fs::write(&p, text).unwrap();
    p
}

/// Assert that each of `files` exists under `dir`.
pub fn assert_has(dir: &Path, files: &[&str]) {
    for f in files {
        assert!(dir.join(f).exists(), "missing {}", dir.join(f).display());
    }
}

/// Every metrics file of a run directory (CSV and JSON) by relative path, sorted; timing
/// files and TensorBoard event files, which carry wall-clock times, excluded.
pub fn metrics_files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let name = p.strip_prefix(root).unwrap().display().to_string();
            if p.is_dir() {
                if p.file_name().unwrap() != "tb" {
                    stack.push(p);
                }
            } else if (name.ends_with(".csv") || name.ends_with(".json"))
                && !p
                    .file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("timing")
            {
                out.push((name, fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// The table of `metric` in a `report.json` value.
pub fn table<'a>(report: &'a serde_json::Value, metric: &str) -> &'a serde_json::Value {
    report["tables"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["metric"] == metric)
        .unwrap_or_else(|| panic!("no {metric} table"))
}

/// The cell of `agent` in `setting` of a report table (`Value::Null`: not defined).
pub fn cell<'a>(t: &'a serde_json::Value, agent: &str, setting: &str) -> &'a serde_json::Value {
    let s = t["settings"]
        .as_array()
        .unwrap()
        .iter()
        .position(|x| x == setting)
        .unwrap_or_else(|| panic!("no setting {setting} in {}", t["settings"]));
    let row = t["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["agent"] == agent)
        .unwrap_or_else(|| panic!("no agent {agent}"));
    &row["cells"][s]
}

/// `text` (a config) with only the agents of `[[<section>.agents]]` named in `keep`.
pub fn with_agents(text: &str, section: &str, keep: &[&str]) -> String {
    let marker = format!("[[{section}.agents]]");
    let mut parts = text.split(marker.as_str());
    let head = parts.next().unwrap().to_string();
    parts
        .filter(|a| keep.iter().any(|k| a.contains(&format!("name = \"{k}\""))))
        .fold(head, |acc, a| acc + &marker + a)
}
