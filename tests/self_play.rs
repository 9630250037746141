//! RoboSumo self-play end to end at tiny scale (MuJoCo build): both agents train, snapshots
//! are written on their cadence, a stopped run resumes bit-identically, the result does not
//! depend on the thread count, and both tournaments play to a `tournament.json` that is the
//! same at any thread count and whose counts add up. A damaged checkpoint is refused by
//! `resume` and shown damaged by `status`; a damaged snapshot, one of another unit, a
//! checkpoint in a snapshot's place and a snapshot past its unit's last checkpoint are
//! refused by `tournament`, each in one line naming the file, leaving every file as it was.
#![cfg(feature = "mujoco")]

mod common;
mod integrity;

use cascade_rl::run::rundir::{self, Format, Role};
use common::{assert_has, metrics_files, ok, path, write};
use std::fs;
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

/// `cascade tournament` of `root` (one match of 10 steps a pairing) refuses in one line
/// holding each of `needles`, and leaves every file under `root` as it was.
fn tournament_refused(root: &Path, needles: &[&str], what: &str) {
    let before = common::snapshot(root);
    let out = common::cascade(&[
        "tournament",
        path(root),
        "--matches",
        "1",
        "--max-steps",
        "10",
        "--threads",
        "1",
    ]);
    integrity::assert_one_line(&out, needles, what);
    integrity::assert_unchanged(root, &before, what);
}

#[test]
fn damaged_self_play_checkpoints_and_snapshots_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let out = tmp.path().join("run");
    // Both units stopped after 2 of their 4 updates: checkpoints and snapshots 0 and 2.
    ok(&[
        "run",
        path(&cfg),
        "--out",
        path(&out),
        "-q",
        "--threads",
        "1",
        "--stop-after",
        "2",
    ]);
    let root = out.join("sp_tiny");
    let pc = root.join("pc/seed_1");
    let snap_rel = "pc/seed_1/snapshots/update_0000002.safetensors";
    // A snapshot carries its unit's identity and the checksum.
    let head = rundir::read_head(&root.join(snap_rel), Role::Snapshot)
        .unwrap()
        .unwrap();
    assert_eq!(head.format, Format::Checked);
    let identity = head.stamp.unwrap().identity;
    assert_eq!(identity.unit, "pc/seed_1");
    assert_eq!(identity.version, env!("CARGO_PKG_VERSION"));
    assert_eq!(identity.settings["self_play"]["snapshot_every"], 2);
    let scratch = tmp.path().join("trials");

    // The checkpoint: seeded flips in every region and cuts in its tensors. Only pc's unit
    // resumes (`--shard 0/2`), so clip's files stay as they are too.
    let good = fs::read(pc.join("checkpoint.safetensors")).unwrap();
    let damages = integrity::damages(&good, 5, 3, 3);
    let n =
        integrity::each_damage_refused(&root, "pc/seed_1", &["--shard", "0/2"], &scratch, &damages);
    eprintln!("pc/seed_1: {n} damaged checkpoints refused");

    // The snapshots: each case on a fresh copy of the run.
    let mut k = 0;
    let mut case = |what: &str, damage: &dyn Fn(&Path), needles: &[&str]| {
        k += 1;
        let copy = scratch.join(format!("case_{k}")).join("sp_tiny");
        integrity::copy_dir(&root, &copy);
        damage(&copy);
        tournament_refused(&copy, needles, what);
        fs::remove_dir_all(copy.parent().unwrap()).unwrap();
    };
    let snap = fs::read(root.join(snap_rel)).unwrap();
    for d in integrity::damages(&snap, 6, 3, 3) {
        case(
            &format!("{d:?}"),
            &|r| d.apply(&r.join(snap_rel)),
            &[snap_rel, "damaged snapshot: ", "not playing unit pc/seed_1"],
        );
    }
    case(
        "a snapshot of another unit",
        &|r| {
            let from = r.join("clip/seed_1/snapshots/update_0000002.safetensors");
            fs::copy(from, r.join(snap_rel)).unwrap();
        },
        &[snap_rel, "belongs to unit 'clip/seed_1', not 'pc/seed_1'"],
    );
    case(
        "the checkpoint in place of a snapshot",
        &|r| {
            fs::copy(r.join("pc/seed_1/checkpoint.safetensors"), r.join(snap_rel)).unwrap();
        },
        &[snap_rel, "it is a checkpoint, not a snapshot"],
    );
    case(
        "a snapshot renamed",
        &|r| {
            let from = r.join("pc/seed_1/snapshots/update_0000000.safetensors");
            fs::copy(from, r.join(snap_rel)).unwrap();
        },
        &[snap_rel, "not of update 2 as its name says"],
    );
    case(
        "a damaged checkpoint",
        &|r| integrity::flip(&r.join("pc/seed_1/checkpoint.safetensors"), 8 * 40),
        &["pc/seed_1/checkpoint.safetensors", "damaged checkpoint: "],
    );
    // Past the last update: the snapshot of update 4, from a copy resumed to the end.
    let ahead = scratch.join("ahead").join("sp_tiny");
    integrity::copy_dir(&root, &ahead);
    ok(&["resume", path(&ahead), "-q", "--threads", "1"]);
    let late = "pc/seed_1/snapshots/update_0000004.safetensors";
    case(
        "a snapshot past the unit's last checkpoint",
        &|r| {
            fs::copy(ahead.join(late), r.join(late)).unwrap();
        },
        &[late, "past the unit's last checkpoint at update 2"],
    );

    eprintln!("pc/seed_1: {k} altered snapshot directories refused by the tournament");

    // Unaltered, the stopped run plays (its snapshots 0 and 2).
    ok(&[
        "tournament",
        path(&root),
        "--matches",
        "1",
        "--max-steps",
        "10",
        "--threads",
        "1",
    ]);
    let t: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(root.join("tournament.json")).unwrap()).unwrap();
    let updates: Vec<u64> = t["history"][0]["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["update"].as_u64().unwrap())
        .collect();
    assert_eq!(updates, [0, 2]);
}
