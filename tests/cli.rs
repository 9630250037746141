//! End-to-end tests of the `cascade` command line at tiny scale: figures, determinism,
//! resume after a stop or a kill, and clear errors for bad input.

mod common;

use std::fs;
use std::process::Command;

use common::{
    TINY_GRIDWORLD as TINY, assert_has, assert_refused_in_one_line, cascade, metrics_files, ok,
    path, write,
};
use std::time::{Duration, Instant};

#[test]
fn tiny_run_writes_every_output_and_is_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let cfg = cfg.to_str().unwrap();
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    ok(&["run", cfg, "--out", a.to_str().unwrap(), "-q"]);
    ok(&[
        "run",
        cfg,
        "--out",
        b.to_str().unwrap(),
        "-q",
        "--threads",
        "1",
    ]);
    let (ra, rb) = (a.join("tiny"), b.join("tiny"));
    assert_has(
        &ra,
        &[
            "config.toml",
            "summary.json",
            "fig3_2.png",
            "fig3_2.svg",
            "fig3_3.png",
            "fig3_3.svg",
        ],
    );
    let run = ra.join("modified_benna_fusi/seed_3");
    assert_has(
        &run,
        &[
            "episodes.csv",
            "epochs.csv",
            "checkpoint.safetensors",
            "values_snapshot.json",
        ],
    );
    assert!(fs::read_dir(run.join("tb")).unwrap().count() >= 1);
    // Only the first seed takes the Fig 3.3 snapshot, and only agents with a chain.
    assert!(!ra.join("benna_fusi/seed_4/values_snapshot.json").exists());
    assert!(!ra.join("control/seed_3/values_snapshot.json").exists());
    let epochs = fs::read_to_string(run.join("epochs.csv")).unwrap();
    assert_eq!(epochs.lines().count(), 1 + 4);
    let episodes = fs::read_to_string(run.join("episodes.csv")).unwrap();
    assert_eq!(episodes.lines().count(), 1 + 160);
    // Same config and seed, different thread counts: identical metrics, bit for bit.
    let (fa, fb) = (metrics_files(&ra), metrics_files(&rb));
    assert!(
        fa.len() >= 13,
        "{:?}",
        fa.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    assert_eq!(fa, fb);
    // A second `run` into the same directory refuses; `plot` redraws.
    let again = cascade(&["run", cfg, "--out", a.to_str().unwrap(), "-q"]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("cascade resume"));
    fs::remove_file(ra.join("fig3_2.png")).unwrap();
    ok(&["plot", ra.to_str().unwrap()]);
    assert!(ra.join("fig3_2.png").exists());
}

#[test]
fn stopped_run_resumes_to_identical_metrics() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let cfg = cfg.to_str().unwrap();
    let whole = tmp.path().join("whole");
    let parts = tmp.path().join("parts");
    ok(&["run", cfg, "--out", whole.to_str().unwrap(), "-q"]);
    // Stop every run 37 episodes in (12 after the checkpoint at 25), twice, then finish.
    ok(&[
        "run",
        cfg,
        "--out",
        parts.to_str().unwrap(),
        "-q",
        "--stop-after",
        "37",
    ]);
    let root = parts.join("tiny");
    ok(&["resume", root.to_str().unwrap(), "-q", "--stop-after", "37"]);
    ok(&["resume", root.to_str().unwrap(), "-q"]);
    assert_eq!(metrics_files(&whole.join("tiny")), metrics_files(&root));
    // Resuming a finished run changes nothing.
    ok(&["resume", root.to_str().unwrap(), "-q"]);
    assert_eq!(metrics_files(&whole.join("tiny")), metrics_files(&root));
}

#[test]
fn killed_run_resumes_to_identical_metrics() {
    let tmp = tempfile::tempdir().unwrap();
    // Long enough to be killed mid-way: 1 seed, 3 agents, 24 epochs × 400 episodes.
    let text = "name = \"kill\"\nseeds = [11]\nscale = 0.04\n[gridworld]\ncheckpoint_every = 300\n";
    let cfg = write(tmp.path(), "kill.toml", text);
    let cfg = cfg.to_str().unwrap();
    let whole = tmp.path().join("whole");
    let killed = tmp.path().join("killed");
    ok(&["run", cfg, "--out", whole.to_str().unwrap(), "-q"]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args(["run", cfg, "--out", killed.to_str().unwrap(), "-q"])
        .spawn()
        .unwrap();
    let ck = killed.join("kill/control/seed_11/checkpoint.safetensors");
    let t0 = Instant::now();
    while !ck.exists() && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL: no chance to flush or clean up
    child.wait().unwrap();
    let root = killed.join("kill");
    ok(&["resume", root.to_str().unwrap(), "-q"]);
    assert_eq!(metrics_files(&whole.join("kill")), metrics_files(&root));
}

#[test]
fn diverging_gridworld_run_stops_with_a_message() {
    let tmp = tempfile::tempdir().unwrap();
    // Q(λ) with α = 1e300: the first reward puts ~1e300 into the table and the next
    // bootstrapped target overflows it, well inside the first epoch.
    let text = "name = \"nan\"\nseeds = [3]\nscale = 0.01\n[gridworld]\n\
                [gridworld.q_lambda]\nlearning_rate = 1e300\n";
    let cfg = write(tmp.path(), "nan.toml", text);
    let out = cascade(&["run", path(&cfg), "--out", path(tmp.path()), "-q"]);
    assert_refused_in_one_line(&out, &["run diverged: episode "]);
}

#[test]
fn reproduce_makes_each_figure_at_small_scale() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_str().unwrap();
    ok(&[
        "reproduce",
        "fig3.2",
        "--scale",
        "0.002",
        "--seeds",
        "0,1",
        "--out",
        out,
        "-q",
    ]);
    let root = tmp.path().join("fig3_2_gridworld");
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(root.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["episodes_per_epoch"], 20);
    assert_eq!(summary["agents"].as_array().unwrap().len(), 3);
    assert_eq!(
        summary["agents"][0]["time_to_first_reward"]["mean"]
            .as_array()
            .unwrap()
            .len(),
        24
    );
    assert!(root.join("fig3_3.svg").exists());
    let svg = fs::read_to_string(root.join("fig3_2.svg")).unwrap();
    assert!(
        svg.contains("REDUCED SCALE"),
        "a reduced-scale figure must say so"
    );

    ok(&["reproduce", "fig3.12", "--out", out, "-q"]);
    let root = tmp.path().join("fig3_12_effective_lr");
    let s: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(root.join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        s["effective_learning_rates"]["t"].as_array().unwrap().len(),
        100
    );
    assert!(root.join("fig3_12.png").exists());

    let list = ok(&["list"]);
    for f in ["fig3.2", "fig3.3", "fig3.12"] {
        assert!(list.contains(f));
    }
}

/// Runs `cascade run <config>` and asserts a clean one-line failure mentioning each of `expect`.
fn fails_with(config_text: Option<&str>, expect: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    let path = match config_text {
        Some(t) => write(tmp.path(), "bad.toml", t),
        None => tmp.path().join("does_not_exist.toml"),
    };
    let out = cascade(&[
        "run",
        path.to_str().unwrap(),
        "--out",
        tmp.path().to_str().unwrap(),
        "-q",
    ]);
    assert_refused_in_one_line(&out, expect);
}

#[test]
fn bad_input_gets_one_clear_line() {
    let base = "name = \"bad\"\n[gridworld]\n";
    fails_with(
        Some(&format!("{base}[gridworld.q_lambda]\nlamda = 0.5\n")),
        &["gridworld.q_lambda", "unknown field `lamda`"],
    );
    fails_with(
        Some(&format!("{base}[gridworld.q_lambda]\nlambda = \"high\"\n")),
        &["gridworld.q_lambda.lambda", "invalid type"],
    );
    fails_with(
        Some(&format!("{base}[gridworld.q_lambda]\nlambda = 1.5\n")),
        &["gridworld.q_lambda.lambda", "[0, 1]"],
    );
    fails_with(
        Some(&format!(
            "{base}[gridworld.q_lambda]\nlearning_rate = -0.1\n"
        )),
        &["gridworld.q_lambda.learning_rate", "> 0"],
    );
    fails_with(
        Some(&format!(
            "{base}[[gridworld.agents]]\nname = \"m\"\nconsolidation = \"modified\"\ng12 = 0.5\n"
        )),
        &["gridworld.agents[0].g12", "unstable chain"],
    );
    fails_with(
        Some(&format!(
            "{base}[[gridworld.agents]]\nname = \"m\"\nconsolidation = \"fancy\"\n"
        )),
        &["gridworld.agents[0].consolidation", "unknown variant"],
    );
    fails_with(
        Some(&format!(
            "{base}[[gridworld.agents]]\nname = \"m\"\nconsolidation = \"modified\"\n\
             trace_scaling = \"both\"\n"
        )),
        &[
            "gridworld.agents[0].trace_scaling",
            "unknown variant `both`",
            "inflow",
            "all_flows",
        ],
    );
    fails_with(Some("name = \"x\"\n"), &["exactly one experiment section"]);
    fails_with(Some("name = \"x\"\n[gridworld\n"), &["<toml>", "line"]);
    fails_with(None, &["does_not_exist.toml", "No such file"]);

    let out = cascade(&["resume", "/definitely/not/a/run"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("not a run directory"),
        "{err}"
    );
    let out = cascade(&["reproduce", "fig9.9"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown figure"));
    let out = cascade(&["reproduce", "fig3.2", "--scale=-1", "--out", "/tmp/never"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("scale"), "{err}");
}
