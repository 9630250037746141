//! Chapter 4 end to end at tiny scale: every objective runs, tasks alternate, a stopped or
//! killed run resumes bit-identically (checkpoints fall mid-episode), config errors name the
//! field; with MuJoCo, every chapter-4 figure config runs.

mod common;

use common::{
    TINY_PC as TINY, assert_has, assert_refused_in_one_line, cascade, metrics_files, ok, path,
    write,
};
use std::process::Command;
use std::time::Duration;

#[test]
fn every_objective_runs_and_a_stopped_run_resumes_bit_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let (whole, parts) = (tmp.path().join("whole"), tmp.path().join("parts"));
    ok(&["run", path(&cfg), "--out", path(&whole), "-q"]);
    let root = whole.join("pc_tiny");
    assert_has(
        &root,
        &[
            "reward.png",
            "reward.svg",
            "eval_policies.png",
            "summary.json",
            "pc/seed_3/updates.csv",
        ],
    );
    // The cascade logs its neighbours' KLs; the evaluations cover all three policies.
    let updates = std::fs::read_to_string(root.join("pc/seed_3/updates.csv")).unwrap();
    assert_eq!(updates.lines().count(), 1 + 10);
    let kls = std::fs::read_to_string(root.join("pc/seed_3/cascade_kl.csv")).unwrap();
    assert_eq!(kls.lines().count(), 1 + 10 * 2, "{kls}");
    let evals = std::fs::read_to_string(root.join("pc/seed_3/evals.csv")).unwrap();
    assert_eq!(evals.lines().count(), 1 + 5 * 3, "{evals}");
    let tasks: Vec<&str> = updates
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap())
        .collect();
    assert_eq!(tasks, ["0", "0", "1", "1", "0", "0", "1", "1", "0", "0"]);

    ok(&[
        "run",
        path(&cfg),
        "--out",
        path(&parts),
        "-q",
        "--stop-after",
        "3",
    ]);
    let proot = parts.join("pc_tiny");
    ok(&["resume", path(&proot), "-q", "--stop-after", "4"]);
    ok(&["resume", path(&proot), "-q"]);
    assert_eq!(metrics_files(&root), metrics_files(&proot));
}

#[test]
fn a_killed_run_resumes_to_the_same_metrics() {
    let tmp = tempfile::tempdir().unwrap();
    let text = TINY.replace("total_steps = 2560", "total_steps = 25600");
    let cfg = write(tmp.path(), "tiny.toml", &text);
    let (whole, killed) = (tmp.path().join("whole"), tmp.path().join("killed"));
    ok(&[
        "run",
        path(&cfg),
        "--out",
        path(&whole),
        "-q",
        "--threads",
        "1",
    ]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args([
            "run",
            path(&cfg),
            "--out",
            path(&killed),
            "-q",
            "--threads",
            "1",
        ])
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(700));
    child.kill().unwrap();
    child.wait().unwrap();
    ok(&["resume", path(&killed.join("pc_tiny")), "-q"]);
    assert_eq!(
        metrics_files(&whole.join("pc_tiny")),
        metrics_files(&killed.join("pc_tiny"))
    );
}

#[test]
fn config_errors_name_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    for (from, to, field) in [
        (
            "minibatches = 4",
            "minibatches = 5",
            "policy_consolidation.ppo.minibatches",
        ),
        (
            "n_policies = 3",
            "n_policies = 0",
            "policy_consolidation.agents[0].n_policies",
        ),
        (
            "objective = \"clip\"",
            "objective = \"clipped\"",
            "objective",
        ),
        (
            "tasks = [\"Pendulum-v1\", \"Pendulum-v1\"]",
            "tasks = [\"Pendulum-v9\"]",
            "policy_consolidation.tasks[0]",
        ),
        (
            "switch_every = 512",
            "switch_every = 0",
            "policy_consolidation.switch_every",
        ),
        ("hidden = [16, 16]", "hidden = [16, 0]", "hidden"),
    ] {
        let cfg = write(tmp.path(), "bad.toml", &TINY.replace(from, to));
        let out = cascade(&["run", path(&cfg), "--out", path(tmp.path())]);
        assert_refused_in_one_line(&out, &[field]);
    }
}

#[cfg(not(feature = "mujoco"))]
#[test]
fn mujoco_tasks_without_the_feature_are_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let out = cascade(&[
        "reproduce",
        "fig4.2a",
        "--out",
        path(tmp.path()),
        "--scale",
        "0.0001",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("--features mujoco"), "{err}");
    assert!(
        std::fs::read_dir(tmp.path()).unwrap().next().is_none(),
        "no run directory is made"
    );
}

/// Every chapter-4 figure at a tiny scale (one rollout per agent, one seed).
#[cfg(feature = "mujoco")]
#[test]
fn every_chapter_4_figure_runs_at_tiny_scale() {
    let tmp = tempfile::tempdir().unwrap();
    for fig in [
        "fig4.2a", "fig4.2b", "fig4.4a", "fig4.4b", "fig4.5", "fig4.6",
    ] {
        ok(&[
            "reproduce",
            fig,
            "--out",
            path(tmp.path()),
            "--scale",
            "0.0001",
            "--seeds",
            "0",
            "-q",
        ]);
    }
}

/// A HalfCheetah pair stopped mid-episode resumes bit-identically: MuJoCo's integration
/// state is in the checkpoint.
#[cfg(feature = "mujoco")]
#[test]
fn a_mujoco_run_stopped_mid_episode_resumes_bit_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let text = r#"
name = "hc_tiny"
seeds = [0]
[policy_consolidation]
tasks = ["HalfCheetah-v5", "HalfCheetahBigLeg"]
switch_every = 1536
total_steps = 4608
checkpoint_every = 700
[policy_consolidation.ppo]
horizon = 512
minibatches = 8
epochs = 2
[[policy_consolidation.agents]]
name = "pc"
objective = "cascade"
n_policies = 2
"#;
    let cfg = write(tmp.path(), "hc.toml", text);
    let (whole, parts) = (tmp.path().join("whole"), tmp.path().join("parts"));
    ok(&["run", path(&cfg), "--out", path(&whole), "-q"]);
    ok(&[
        "run",
        path(&cfg),
        "--out",
        path(&parts),
        "-q",
        "--stop-after",
        "2",
    ]);
    ok(&["resume", path(&parts.join("hc_tiny")), "-q"]);
    assert_eq!(
        metrics_files(&whole.join("hc_tiny")),
        metrics_files(&parts.join("hc_tiny"))
    );
}
