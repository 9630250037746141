//! RoboSumo self-play end to end at tiny scale (MuJoCo build): both agents train, snapshots
//! are written on their cadence, a stopped run resumes bit-identically, the result does not
//! depend on the thread count, and both tournaments play to a `tournament.json` that is the
//! same at any thread count and whose counts add up.
#![cfg(feature = "mujoco")]

mod common;

use common::{assert_has, metrics_files, ok, path, write};
use std::path::Path;

/// 2 rings × 32 steps = 64 steps per update, 4 updates, snapshots every 2 updates; episodes
/// of at most 40 steps so that several end (draws included) within the run.
const TINY: &str = r#"
name = "sp_tiny"
seeds = [1]

[self_play]
total_steps = 256
snapshot_every = 2
curriculum_fraction = 0.6
checkpoint_every = 1000000
episode_steps = 40

[self_play.ppo]
num_envs = 2
horizon = 32
epochs = 2
minibatches = 4
gamma = 0.995
lr = 1e-4
n_policies = 3
omega12 = 0.25
hidden = [16, 16]
value_net = "separate"

[[self_play.agents]]
name = "pc"
objective = "cascade"
beta = 0.1

[[self_play.agents]]
name = "clip"
objective = "clip"
"#;

#[test]
fn self_play_trains_snapshots_and_resumes_bit_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let (whole, parts, two) = (
        tmp.path().join("whole"),
        tmp.path().join("parts"),
        tmp.path().join("two"),
    );
    ok(&[
        "run",
        path(&cfg),
        "--out",
        path(&whole),
        "-q",
        "--threads",
        "1",
    ]);
    let root = whole.join("sp_tiny");
    assert_has(
        &root,
        &[
            "training.png",
            "training.svg",
            "summary.json",
            "pc/seed_1/episodes.csv",
            "pc/seed_1/updates.csv",
            "pc/seed_1/cascade_kl.csv",
            "pc/seed_1/snapshots/update_0000000.safetensors",
            "pc/seed_1/snapshots/update_0000002.safetensors",
            "pc/seed_1/snapshots/update_0000004.safetensors",
            "clip/seed_1/snapshots/update_0000004.safetensors",
        ],
    );
    let updates = std::fs::read_to_string(root.join("pc/seed_1/updates.csv")).unwrap();
    assert_eq!(updates.lines().count(), 1 + 4, "{updates}");
    let kl = std::fs::read_to_string(root.join("pc/seed_1/cascade_kl.csv")).unwrap();
    assert_eq!(kl.lines().count(), 1 + 4 * 2, "{kl}");
    // Episodes of both rings end (win, loss, draw at 40 steps); α falls from 1 towards 0
    // over the first 60 % of the 256 steps (so checkpoints fall inside the curriculum, where
    // the dense terms count) and is 0 after.
    let eps = std::fs::read_to_string(root.join("pc/seed_1/episodes.csv")).unwrap();
    let rows: Vec<Vec<f64>> = eps
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert!(rows.len() >= 6, "{eps}");
    for r in &rows {
        let (step, env, score, len, alpha) = (r[1], r[2], r[3], r[5], r[7]);
        assert!(env == 0.0 || env == 1.0);
        assert!([0.0, 0.5, 1.0].contains(&score), "{r:?}");
        assert!((1.0..=40.0).contains(&len), "{r:?}");
        let expect = (1.0 - (step - 1.0).max(0.0) / (0.6 * 256.0)).max(0.0);
        assert!((0.0..=1.0).contains(&alpha));
        // α is that of the episode's last step (collected at step − 1 of the 1-based count);
        // rings step in order, so the last step's count is within 2 of the row's.
        assert!(
            (alpha - expect).abs() <= 2.0 / (0.6 * 256.0) + 1e-12,
            "{r:?}"
        );
    }
    assert!(
        rows.iter().any(|r| r[7] == 0.0),
        "some episode after the curriculum"
    );

    // Stopped after each update (`--stop-after` counts updates), resumed: the same files.
    ok(&[
        "run",
        path(&cfg),
        "--out",
        path(&parts),
        "-q",
        "--threads",
        "1",
        "--stop-after",
        "1",
    ]);
    let proot = parts.join("sp_tiny");
    for _ in 0..2 {
        ok(&[
            "resume",
            path(&proot),
            "-q",
            "--threads",
            "1",
            "--stop-after",
            "1",
        ]);
    }
    ok(&["resume", path(&proot), "-q", "--threads", "1"]);
    assert_eq!(metrics_files(&root), metrics_files(&proot));
    let snap =
        |r: &Path| std::fs::read(r.join("pc/seed_1/snapshots/update_0000004.safetensors")).unwrap();
    assert_eq!(snap(&root), snap(&proot));

    // Two threads (the rings step in parallel): the same files.
    ok(&[
        "run",
        path(&cfg),
        "--out",
        path(&two),
        "-q",
        "--threads",
        "2",
    ]);
    assert_eq!(metrics_files(&root), metrics_files(&two.join("sp_tiny")));

    // Both tournaments, on one and on two threads.
    let play = |threads: &str| {
        ok(&[
            "tournament",
            path(&root),
            "--matches",
            "4",
            "--max-steps",
            "60",
            "--threads",
            threads,
        ]);
        std::fs::read_to_string(root.join("tournament.json")).unwrap()
    };
    let one = play("1");
    assert_eq!(one, play("2"));
    assert_has(&root, &["fig4_3.png", "fig4_3.svg"]);
    let t: serde_json::Value = serde_json::from_str(&one).unwrap();
    let history = t["history"].as_array().unwrap();
    assert_eq!(history.len(), 2, "one history curve per unit");
    for c in history {
        let pts = c["points"].as_array().unwrap();
        let updates: Vec<u64> = pts.iter().map(|p| p["update"].as_u64().unwrap()).collect();
        assert_eq!(updates, [0, 2, 4], "every snapshot, the final one included");
    }
    let versus = t["versus"].as_array().unwrap();
    assert_eq!(versus.len(), 1, "pc against clip");
    assert_eq!(versus[0]["who"], "pc/seed_1");
    assert_eq!(versus[0]["opponent"], "clip/seed_1");
    for c in history.iter().chain(versus) {
        for p in c["points"].as_array().unwrap() {
            let n = |k: &str| p[k].as_u64().unwrap();
            assert_eq!(n("wins") + n("draws") + n("losses"), 4, "{p}");
            let score = p["score"].as_f64().unwrap();
            let expect = (n("wins") as f64 + 0.5 * n("draws") as f64) / 4.0;
            assert!((score - expect).abs() < 1e-12, "{p}");
        }
    }
}

#[test]
fn self_play_config_errors_name_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    for (bad, field) in [
        ("minibatches = 4", "minibatches = 5"),
        ("num_envs = 2", "num_envs = 0"),
        ("snapshot_every = 2", "snapshot_every = 0"),
    ] {
        let cfg = write(tmp.path(), "bad.toml", &TINY.replace(bad, field));
        let out = common::cascade(&["run", path(&cfg), "--out", path(tmp.path())]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        let name = field.split(' ').next().unwrap();
        assert!(
            err.contains(&format!("self_play.ppo.{name}"))
                || err.contains(&format!("self_play.{name}")),
            "{err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
}
