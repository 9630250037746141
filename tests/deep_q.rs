//! End-to-end tests of chapter 3's deep experiments (soft Q-learning on CartPole / Catcher):
//! every figure at a tiny scale, determinism across thread counts, stop/kill + resume equal
//! to an uninterrupted run, divergence that keeps its last good checkpoint, and one-line
//! config errors.

mod common;

use std::fs;
use std::path::Path;
use std::process::Command;

use common::{
    TINY_DEEP_Q as TINY, assert_has, assert_refused_in_one_line, cascade, metrics_files, ok, path,
    run_quiet, write,
};
use std::time::{Duration, Instant};

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn tiny_deep_run_writes_every_output_and_is_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let cfg = cfg.to_str().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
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
    let (ra, rb) = (a.join("tiny_deep"), b.join("tiny_deep"));
    assert_has(
        &ra,
        &[
            "config.toml",
            "summary.json",
            "fig_tiny.png",
            "fig_tiny.svg",
            "timing.json",
        ],
    );
    let run = ra.join("bf/seed_5");
    assert_has(
        &run,
        &[
            "episodes.csv",
            "tests.csv",
            "epochs.csv",
            "checkpoint.safetensors",
        ],
    );
    assert!(fs::read_dir(run.join("tb")).unwrap().count() >= 1);
    let epochs = fs::read_to_string(run.join("epochs.csv")).unwrap();
    assert_eq!(epochs.lines().count(), 1 + 4);
    assert_eq!(
        fs::read_to_string(run.join("episodes.csv"))
            .unwrap()
            .lines()
            .count(),
        1 + 120
    );
    assert_eq!(
        fs::read_to_string(run.join("tests.csv"))
            .unwrap()
            .lines()
            .count(),
        1 + 24
    );
    // Training happened: updates and losses are logged.
    let last = fs::read_to_string(run.join("episodes.csv")).unwrap();
    let last = last.lines().last().unwrap().split(',').collect::<Vec<_>>();
    assert!(last[6].parse::<f64>().unwrap() > 100.0, "{last:?}");
    let s = json(&ra.join("summary.json"));
    assert_eq!(s["agents"].as_array().unwrap().len(), 2);
    assert_eq!(s["agents"][1]["tasks"][1]["task"], "catcher");
    assert_eq!(
        s["agents"][1]["tasks"][1]["epochs"],
        serde_json::json!([1, 3])
    );
    // Same config and seeds, different thread counts: identical metrics, bit for bit.
    let (fa, fb) = (metrics_files(&ra), metrics_files(&rb));
    assert!(
        fa.len() >= 13,
        "{:?}",
        fa.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    assert_eq!(fa, fb);
}

#[test]
fn stopped_and_killed_deep_runs_resume_to_identical_metrics() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let cfg = cfg.to_str().unwrap();
    let whole = tmp.path().join("whole");
    ok(&["run", cfg, "--out", whole.to_str().unwrap(), "-q"]);
    let whole = metrics_files(&whole.join("tiny_deep"));

    // Stop every run 25 episodes in (4 after the checkpoint at 21), twice, then finish.
    let parts = tmp.path().join("parts");
    ok(&[
        "run",
        cfg,
        "--out",
        parts.to_str().unwrap(),
        "-q",
        "--stop-after",
        "25",
    ]);
    let root = parts.join("tiny_deep");
    ok(&["resume", root.to_str().unwrap(), "-q", "--stop-after", "25"]);
    ok(&["resume", root.to_str().unwrap(), "-q"]);
    assert_eq!(whole, metrics_files(&root));
    ok(&["resume", root.to_str().unwrap(), "-q"]);
    assert_eq!(whole, metrics_files(&root));

    // SIGKILL once the first checkpoint exists: no chance to flush or clean up.
    let killed = tmp.path().join("killed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args([
            "run",
            cfg,
            "--out",
            killed.to_str().unwrap(),
            "-q",
            "--threads",
            "1",
        ])
        .spawn()
        .unwrap();
    let ck = killed.join("tiny_deep/control/seed_5/checkpoint.safetensors");
    let t0 = Instant::now();
    while !ck.exists() && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let root = killed.join("tiny_deep");
    ok(&["resume", root.to_str().unwrap(), "-q"]);
    assert_eq!(whole, metrics_files(&root));
}

/// The thesis author's test protocol (`test_episodes = "in_epoch"`): every `test_every`-th
/// episode of an epoch, from its first, is a test episode counted in the epoch; the online
/// agent trains on its steps too; a stopped run resumes to the same metrics.
#[test]
fn in_epoch_tests_are_every_nth_episode_of_the_epoch_and_are_learnt_from() {
    let tmp = tempfile::tempdir().unwrap();
    let column = |file: &Path, k: usize| -> Vec<f64> {
        let text = fs::read_to_string(file).unwrap();
        let cell = |l: &str| l.split(',').nth(k).unwrap().parse().unwrap();
        text.lines().skip(1).map(cell).collect()
    };
    let replay = TINY
        .replace(
            "test_every = 5",
            "test_every = 5\ntest_episodes = \"in_epoch\"",
        )
        .replace("seeds = [5, 6]", "seeds = [5]");
    let online = replay.replace(
        "replay_size = 200\nbatch_size = 16",
        "replay_size = 1\nbatch_size = 1\ntrain_every = \"step\"",
    );
    assert_ne!(online, replay);
    for (k, text) in [replay, online].iter().enumerate() {
        let cfg = write(tmp.path(), &format!("c{k}.toml"), text);
        let whole = tmp.path().join(format!("whole{k}"));
        run_quiet(&cfg, &whole);
        let run = whole.join("tiny_deep/control/seed_5");
        // 4 epochs of 30 episodes: 6 tests (episodes 0, 5, …, 25 of each) and 24 trained.
        let at = column(&run.join("tests.csv"), 3);
        let expect: Vec<f64> = (0..4)
            .flat_map(|_| (0..6).map(|i| 5.0 * i as f64))
            .collect();
        assert_eq!(at, expect);
        let logged = column(&run.join("tests.csv"), 0);
        assert_eq!(logged, (0..24).map(|i| 5.0 * i as f64).collect::<Vec<_>>());
        let trained = column(&run.join("episodes.csv"), 0);
        assert_eq!(trained.len(), 96);
        assert!(
            trained.iter().all(|e| !(*e as u64).is_multiple_of(5)),
            "{trained:?}"
        );
        assert_eq!(column(&run.join("epochs.csv"), 5), [24.0; 4]);
        assert_eq!(column(&run.join("epochs.csv"), 6), [6.0; 4]);
        // The steps of the tests count, and the online agent made one update per step.
        let lengths: f64 = column(&run.join("episodes.csv"), 3).iter().sum();
        let tests: f64 = column(&run.join("tests.csv"), 4).iter().sum();
        let total = *column(&run.join("episodes.csv"), 9).last().unwrap();
        assert_eq!(total, lengths + tests);
        if k == 1 {
            let updates = *column(&run.join("episodes.csv"), 6).last().unwrap();
            assert_eq!(updates, total, "one update per step, tests included");
        }
        // Stopped inside the epoch and resumed: the same metrics.
        let parts = tmp.path().join(format!("parts{k}"));
        ok(&[
            "run",
            path(&cfg),
            "--out",
            path(&parts),
            "-q",
            "--stop-after",
            "26",
        ]);
        let root = parts.join("tiny_deep");
        ok(&["resume", path(&root), "-q"]);
        assert_eq!(
            metrics_files(&whole.join("tiny_deep")),
            metrics_files(&root)
        );
    }
}

/// `cascade extend` lengthens a finished run and equals a run of the longer config from the
/// start, file for file (config.toml too): more epochs, and a larger scale under `scale_mode
/// = "truncate"` where the shorter run stopped mid-epoch (its partial epoch's row is
/// replaced by the whole epoch's).
#[test]
fn extended_deep_runs_equal_longer_runs_from_the_start() {
    let tmp = tempfile::tempdir().unwrap();
    let truncated = |scale: &str| {
        TINY.replace(
            "seeds = [5, 6]",
            &format!("seeds = [5, 6]\nscale = {scale}"),
        )
        .replace(
            "test_every = 5",
            "test_every = 5\nscale_mode = \"truncate\"",
        )
    };
    let cases = [
        // 4 epochs, then 6.
        (
            TINY.to_string(),
            TINY.replace("epochs = 4", "epochs = 6"),
            ["--epochs", "6"],
        ),
        // 48 of 120 episodes (18 into epoch 2 of 30), then 108 (18 into epoch 4).
        (truncated("0.4"), truncated("0.9"), ["--scale", "0.9"]),
    ];
    for (k, (short, long, args)) in cases.iter().enumerate() {
        let whole = tmp.path().join(format!("whole{k}"));
        run_quiet(&write(tmp.path(), &format!("long{k}.toml"), long), &whole);
        let parts = tmp.path().join(format!("parts{k}"));
        run_quiet(&write(tmp.path(), &format!("short{k}.toml"), short), &parts);
        let root = parts.join("tiny_deep");
        let before = metrics_files(&root);
        ok(&[&["extend", root.to_str().unwrap(), "-q"], &args[..]].concat());
        let (whole, after) = (whole.join("tiny_deep"), metrics_files(&root));
        assert_ne!(before, after, "case {k}: nothing was run");
        assert_eq!(metrics_files(&whole), after, "case {k}");
        assert_eq!(
            fs::read_to_string(whole.join("config.toml")).unwrap(),
            fs::read_to_string(root.join("config.toml")).unwrap()
        );
    }
}

/// What cannot be extended gets one clear line, and leaves the run as it was.
#[test]
fn extending_a_run_it_would_change_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(
        tmp.path(),
        "tiny.toml",
        &TINY.replace("epochs = 4", "epochs = 1"),
    );
    run_quiet(&cfg, tmp.path());
    let root = tmp.path().join("tiny_deep");
    let before = metrics_files(&root);
    let refused = |args: &[&str], expect: &[&str]| {
        let out = cascade(&[&["extend", root.to_str().unwrap(), "-q"], args].concat());
        assert_refused_in_one_line(&out, expect);
    };
    // --list-jobs prints the shards' commands and runs nothing (as for `run` and `resume`).
    let jobs = ok(&[
        "extend",
        root.to_str().unwrap(),
        "--epochs",
        "2",
        "--list-jobs",
        "2",
    ]);
    let lines: Vec<&str> = jobs.lines().collect();
    assert_eq!(lines.len(), 3, "{jobs}");
    assert!(lines[1].ends_with("--epochs 2 --shard 1/2"), "{jobs}");
    assert!(lines[2].starts_with("cascade plot "), "{jobs}");
    refused(&[], &["--scale or --epochs"]);
    refused(
        &["--epochs", "0"],
        &["--epochs", "at least the run's 1 epochs"],
    );
    refused(
        &["--scale", "2"],
        &["--scale", "scale_mode = \"epochs\"", "--epochs"],
    );
    assert_eq!(before, metrics_files(&root));
}

/// ε decaying by 0.9004 per episode puts f64 values in the checkpoints' JSON state that a
/// parser without exact float round-trip reads back 1 ulp off (ε after 14 and 21 episodes of
/// an epoch, both resumed from here); stops at several points between checkpoints (every 7
/// episodes) and resumes must still equal an uninterrupted run bit for bit.
#[test]
fn deep_runs_stopped_between_checkpoints_resume_bit_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let text = TINY.replace("epsilon_decay = 0.9", "epsilon_decay = 0.9004");
    let cfg = write(tmp.path(), "tiny.toml", &text);
    let cfg = cfg.to_str().unwrap();
    let whole = tmp.path().join("whole");
    ok(&["run", cfg, "--out", whole.to_str().unwrap(), "-q"]);
    let whole = metrics_files(&whole.join("tiny_deep"));
    let parts = tmp.path().join("parts");
    // Stops at episodes 10, 17 (from the checkpoint at 7), 26 (from 14), 38 (from 21),
    // 41 (from 35): 3, 3, 5, 3 and 6 episodes after the last checkpoint.
    ok(&[
        "run",
        cfg,
        "--out",
        parts.to_str().unwrap(),
        "-q",
        "--stop-after",
        "10",
    ]);
    let root = parts.join("tiny_deep");
    for n in ["10", "12", "17", "6"] {
        ok(&["resume", root.to_str().unwrap(), "-q", "--stop-after", n]);
    }
    ok(&["resume", root.to_str().unwrap(), "-q"]);
    assert_eq!(whole, metrics_files(&root));
}

#[test]
fn diverging_run_stops_with_a_message_and_keeps_its_last_good_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    // Adam moves every weight by about η per update: η = 1e30 overflows the Q-values at the
    // second update. Training starts once 150 experiences are stored (a few episodes in),
    // after several checkpoints.
    let text = TINY
        .replace("seeds = [5, 6]", "seeds = [5]")
        .replace("checkpoint_every = 7", "checkpoint_every = 1")
        .replace(
            "epsilon_decay = 0.9",
            "epsilon_decay = 0.9\nlearning_rate = 1e30\nmin_replay = 150",
        );
    let cfg = write(tmp.path(), "nan.toml", &text);
    let out = cascade(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        tmp.path().to_str().unwrap(),
        "-q",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.starts_with("error: ") && err.contains("diverged"),
        "{err}"
    );
    assert!(err.contains("last good checkpoint"), "{err}");
    let ck = tmp
        .path()
        .join("tiny_deep/control/seed_5/checkpoint.safetensors");
    let loaded = cascade_rl::run::rundir::load_checkpoint::<serde_json::Value>(&ck)
        .unwrap()
        .expect("a checkpoint was kept");
    let episode = loaded.state["episode"].as_u64().unwrap();
    assert!(episode >= 3, "checkpoint at episode {episode}");
    assert_eq!(loaded.state["finished"], false);
    for (name, t) in &loaded.f32s {
        assert!(t.iter().all(|v| v.is_finite()), "{name} is not finite");
    }
}

#[test]
fn bad_deep_config_gets_one_clear_line() {
    let tmp = tempfile::tempdir().unwrap();
    let check = |text: String, expect: &[&str]| {
        let p = write(tmp.path(), "bad.toml", &text);
        let out = cascade(&[
            "run",
            p.to_str().unwrap(),
            "--out",
            tmp.path().to_str().unwrap(),
        ]);
        assert_refused_in_one_line(&out, expect);
    };
    check(
        TINY.replace("hidden = [16, 8]", "hiden = [16, 8]"),
        &["deep_q.agent", "unknown field `hiden`"],
    );
    check(
        TINY.replace("g12 = 0.001625", "g12 = 0.5"),
        &["deep_q.agents[1].chain.g12", "unstable chain"],
    );
    check(
        TINY.replace("replay_size = 200", "replay_size = 8"),
        &["deep_q.agents[0].buffer_size", "batch_size"],
    );
    check(
        TINY.replace("\"catcher\"]", "\"pong\"]"),
        &["deep_q.tasks", "unknown variant"],
    );
    check(
        TINY.replace("figures = [\"fig_tiny\"]", "figures = []"),
        &["deep_q.report.figures"],
    );
    check(
        TINY.replace(
            "[deep_q.agent]",
            "[deep_q.env]\ncart_pole_obs = { mean = [0, 0, 0, 0], std = [0.75, 0.75, 0, 0.3] }\n\
             [deep_q.agent]",
        ),
        &["deep_q.env.cart_pole_obs.std[2]", "> 0"],
    );
    check(
        TINY.replace(
            "[deep_q.agent]",
            "[deep_q.env]\ncatcher_obs = { mean = [0, 0, 0], std = [1, 1, 1, 1] }\n\
             [deep_q.agent]",
        ),
        &["deep_q.env.catcher_obs.mean"],
    );
    check(
        TINY.replace(
            "[deep_q.agent]",
            "[deep_q.env]\ncatcher_lives = 0\n[deep_q.agent]",
        ),
        &["deep_q.env.catcher_lives", "at least 1"],
    );
    check(
        TINY.replace("hidden = [16, 8]", "hidden = [16, 8]\ntruncation = \"cut\""),
        &[
            "deep_q.agent.truncation",
            "unknown variant `cut`",
            "bootstrap",
            "terminal",
        ],
    );
}

/// Every deep figure of chapter 3 through `cascade reproduce` at a tiny scale, one seed.
#[test]
fn reproduce_makes_every_deep_figure_at_small_scale() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_str().unwrap();
    let cases: [(&str, &str, &str, &[&str]); 7] = [
        ("fig3.4", "0.0002", "fig3_4_cartpole_catcher", &["fig3_4"]),
        ("fig3.5", "0.002", "fig3_5_online_cartpole", &["fig3_5"]),
        (
            "fig3.6",
            "0.0004",
            "fig3_6_epoch_lengths",
            &["fig3_6", "fig3_7"],
        ),
        ("fig3.8", "0.0002", "fig3_8_three_tasks", &["fig3_8"]),
        ("fig3.9", "0.002", "fig3_9_replay_sizes", &["fig3_9"]),
        ("fig3.10", "0.001", "fig3_10_online_catcher", &["fig3_10"]),
        ("fig3.11", "0.002", "fig3_11_min_epsilon", &["fig3_11"]),
    ];
    for (fig, scale, dir, stems) in cases {
        ok(&[
            "reproduce",
            fig,
            "--scale",
            scale,
            "--seeds",
            "0",
            "--out",
            out,
            "-q",
        ]);
        let root = tmp.path().join(dir);
        for stem in stems {
            for ext in ["png", "svg"] {
                assert!(
                    root.join(format!("{stem}.{ext}")).exists(),
                    "{fig}: no {stem}.{ext}"
                );
            }
            let svg = fs::read_to_string(root.join(format!("{stem}.svg"))).unwrap();
            assert!(
                svg.contains("REDUCED SCALE"),
                "{fig}: a reduced figure must say so"
            );
        }
        let s = json(&root.join("summary.json"));
        assert!(!s["agents"].as_array().unwrap().is_empty(), "{fig}");
    }
    // fig3.7 is drawn from fig3.6's runs; both are in the catalog.
    let list = ok(&["list"]);
    for f in [
        "fig3.4", "fig3.5", "fig3.6", "fig3.7", "fig3.8", "fig3.9", "fig3.10", "fig3.11",
    ] {
        assert!(list.contains(f), "{f} not listed");
    }
    let s = json(&tmp.path().join("fig3_5_online_cartpole/summary.json"));
    assert_eq!(s["agents"][0]["total_episodes"], 200);
    assert_eq!(s["agents"][0]["curve"]["window"], 1000);
    let s = json(&tmp.path().join("fig3_4_cartpole_catcher/summary.json"));
    assert_eq!(s["agents"][0]["episodes_per_epoch"], 4);
    assert_eq!(
        s["agents"][0]["tasks"][0]["epochs"]
            .as_array()
            .unwrap()
            .len(),
        20
    );
}
