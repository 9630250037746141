//! End-to-end tests of `cascade env`: the list covers every env of the project, roll-outs print
//! one JSON object per line (and nothing else on stdout), given actions are replayed, mistakes
//! are one-line errors, and (feature `mujoco`) the MuJoCo envs roll out too.

use std::io::Write;
use std::process::{Command, Output, Stdio};

fn cascade(args: &[&str], stdin: Option<&str>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cascade runs");
    let mut input = child.stdin.take().expect("stdin");
    if let Some(text) = stdin {
        input.write_all(text.as_bytes()).expect("write stdin");
    }
    drop(input);
    child.wait_with_output().expect("cascade finishes")
}

/// stdout of a successful run, parsed as JSON lines.
fn json_lines(args: &[&str], stdin: Option<&str>) -> Vec<serde_json::Value> {
    let out = cascade(args, stdin);
    assert!(
        out.status.success(),
        "cascade {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .expect("utf-8")
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}")))
        .collect()
}

#[test]
fn list_names_every_env() {
    let out = cascade(&["env", "list"], None);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for id in [
        "GridWorld",
        "CartPole-v1",
        "CartPoleLong",
        "Catcher",
        "Pendulum-v1",
        "HalfCheetah-v5",
        "Ant-v5",
        "Walker2d-v5",
        "Humanoid-v5",
        "HalfCheetahBigLeg",
        "Walker2dBigLeg",
        "HumanoidSmallLeg",
        "HumanoidBigLeg",
        "RoboSumo-Ant-vs-Ant",
    ] {
        assert!(
            text.lines().any(|l| l.starts_with(id)),
            "{id} missing:\n{text}"
        );
    }
    assert!(
        text.contains("Discrete(100)") && text.contains("Box(-2, 2, (1,))"),
        "{text}"
    );
}

#[test]
fn rollouts_of_the_classic_envs() {
    for id in [
        "GridWorld",
        "CartPole-v1",
        "CartPoleLong",
        "Catcher",
        "Pendulum-v1",
    ] {
        let lines = json_lines(
            &["env", "rollout", id, "--seed", "4", "--max-steps", "30"],
            None,
        );
        assert!(lines.len() >= 2, "{id}");
        assert_eq!(lines[0]["step"], 0, "{id}");
        assert!(lines[1]["reward"].is_number() && lines[1]["terminated"].is_boolean());
        // Same seed, same lines.
        let again = json_lines(
            &["env", "rollout", id, "--seed", "4", "--max-steps", "30"],
            None,
        );
        assert_eq!(lines, again, "{id}");
    }
    // CartPole runs one episode to its end by default.
    let lines = json_lines(&["env", "rollout", "CartPole-v1"], None);
    let last = lines.last().unwrap();
    assert!(last["terminated"] == true || last["truncated"] == true);
}

#[test]
fn given_actions_are_replayed() {
    let lines = json_lines(
        &[
            "env",
            "rollout",
            "Pendulum-v1",
            "--actions",
            "-",
            "--gravity",
            "3",
        ],
        Some("[2.0]\n[-2.0]\n[0.5]\n"),
    );
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0]["gravity"], 3.0);
    assert_eq!(lines[3]["action"], serde_json::json!([0.5]));
}

#[test]
fn mistakes_are_one_line_errors() {
    for (args, stdin, expect) in [
        (
            vec!["env", "rollout", "Hopper-v5"],
            None,
            "unknown env `Hopper-v5`",
        ),
        (
            vec!["env", "rollout", "CartPole-v1", "--actions", "-"],
            Some("0\n5\n"),
            "out of range",
        ),
        (
            vec!["env", "rollout", "Pendulum-v1", "--actions", "-"],
            Some("[0.1, 0.2]\n"),
            "does not fit the action space Box(-2, 2, (1,))",
        ),
        (
            vec!["env", "rollout", "Catcher", "--gravity", "3"],
            None,
            "Catcher has no gravity knob",
        ),
        (
            vec![
                "env",
                "rollout",
                "Catcher",
                "--actions",
                "/nonexistent/a.jsonl",
            ],
            None,
            "/nonexistent/a.jsonl",
        ),
    ] {
        let out = cascade(&args, stdin);
        let err = String::from_utf8(out.stderr).unwrap();
        assert!(!out.status.success(), "{args:?}");
        assert!(
            err.starts_with("error: ") && err.contains(expect),
            "{args:?}: {err}"
        );
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    }
}

#[cfg(not(feature = "mujoco"))]
#[test]
fn mujoco_envs_say_how_to_get_them() {
    let out = cascade(&["env", "rollout", "Ant-v5"], None);
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success());
    assert!(err.contains("scripts/setup_mujoco.sh") && err.contains("--features mujoco"));
}

#[cfg(feature = "mujoco")]
#[test]
fn mujoco_rollouts_keep_stdout_clean() {
    // HalfCheetah's model makes MuJoCo warn (the deprecated `settotalmass`): the warning goes
    // to stderr, every stdout line is JSON, and no MUJOCO_LOG.TXT is written.
    let dir = tempfile::tempdir().unwrap();
    for id in ["Humanoid-v5", "HalfCheetahBigLeg", "Ant-v5"] {
        let out = Command::new(env!("CARGO_BIN_EXE_cascade"))
            .args(["env", "rollout", id, "--max-steps", "5", "--gravity", "-7"])
            .current_dir(dir.path())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 6, "{id}");
        assert_eq!(lines[0]["gravity"], -7.0);
        let err = String::from_utf8(out.stderr).unwrap();
        let warned = err.contains("mujoco warning: compiler attribute 'settotalmass'");
        assert_eq!(warned, id == "HalfCheetahBigLeg", "{id}: {err}");
        if id == "Humanoid-v5" {
            assert_eq!(lines[1]["obs"].as_array().unwrap().len(), 348);
        }
    }
    assert!(!dir.path().join("MUJOCO_LOG.TXT").exists());
}

#[cfg(feature = "mujoco")]
#[test]
fn robosumo_rolls_out_as_one_env_of_both_players() {
    let args = ["env", "rollout", "RoboSumo-Ant-vs-Ant", "--seed", "2"];
    let lines = json_lines(&args, None);
    assert_eq!(lines[0]["obs"].as_array().unwrap().len(), 240);
    // One episode, to its outcome: someone out (terminated) or the 500-step draw (truncated).
    let last = lines.last().unwrap();
    assert!(last["terminated"] == true || last["truncated"] == true);
    assert!(lines.len() <= 501);
    // The outcome's sparse reward (±2000, or 0 for both out) dominates the last reward.
    let r = last["reward"].as_f64().unwrap();
    assert!(
        r.abs() > 1000.0 || last["truncated"] == true || r.abs() < 100.0,
        "{r}"
    );
    assert_eq!(json_lines(&args, None), lines);
}
