//! `cascade submit --slurm` against a real one-node Slurm cluster (`scripts/setup_slurm.sh`,
//! which `scripts/test.sh` runs first and then sets `CASCADE_SLURM_TEST=1`): a sharded grid
//! submitted as a job array plus a plot job ends with the metrics and summary of a local run,
//! bit for bit; a task sent SIGTERM mid-run checkpoints and exits, and the resubmitted grid
//! still matches; the errors are one line each; a run directory named like a shell attack is
//! only a name to sbatch, Slurm and bash.
//!
//! Without `CASCADE_SLURM_TEST` (a plain `cargo test` on a machine without the test cluster)
//! each test says so and returns; with it, a cluster that is not up is a failure.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{TINY_GRIDWORLD, cascade, metrics_files, ok, path, write};

/// The test cluster's config, if the tests are to use it.
fn cluster() -> Option<PathBuf> {
    if std::env::var_os("CASCADE_SLURM_TEST").is_none() {
        eprintln!("CASCADE_SLURM_TEST is not set: no Slurm test cluster, test not run");
        return None;
    }
    let conf = std::env::var_os("SLURM_CONF")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/tmp/cascade-slurm/slurm.conf"));
    let out = Command::new("sinfo")
        .env("SLURM_CONF", &conf)
        .args(["-h", "-o", "%t"])
        .output()
        .expect("sinfo runs (scripts/setup_slurm.sh installs Slurm)");
    let state = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && !state.trim().is_empty(),
        "the test cluster is not up (scripts/setup_slurm.sh): {state} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(conf)
}

/// `cascade` with `args` and the cluster's `SLURM_CONF`.
fn cascade_slurm(conf: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cascade"))
        .env("SLURM_CONF", conf)
        .args(args)
        .output()
        .expect("cascade runs")
}

/// The array and plot job ids printed by a successful `submit`.
fn submit(conf: &Path, args: &[&str]) -> (String, String) {
    let out = cascade_slurm(conf, args);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "submit {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let id = |after: &str| {
        let rest = &text[text.find(after).unwrap_or_else(|| panic!("{text}")) + after.len()..];
        rest.split_whitespace().next().unwrap().to_string()
    };
    (id("array job "), id("plot job "))
}

/// Wait until none of `jobs` is in the queue (with a generous limit).
fn wait_for(conf: &Path, jobs: &[&str]) {
    let start = Instant::now();
    loop {
        let out = Command::new("squeue")
            .env("SLURM_CONF", conf)
            .args(["-h", "-o", "%i %T", "-j", &jobs.join(",")])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        if text.trim().is_empty() {
            return;
        }
        assert!(
            start.elapsed() < Duration::from_secs(900),
            "jobs still queued after 15 min: {text}"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
}

#[test]
fn a_figure_submitted_as_four_shards_equals_a_local_run() {
    let Some(conf) = cluster() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let (local, cluster) = (tmp.path().join("local"), tmp.path().join("cluster"));
    ok(&[
        "reproduce",
        "fig3.2",
        "--scale",
        "0.01",
        "--out",
        path(&local),
        "-q",
    ]);
    let (array, plot) = submit(
        &conf,
        &[
            "submit",
            "fig3.2",
            "--slurm",
            "--scale",
            "0.01",
            "--shards",
            "4",
            "--out",
            path(&cluster),
        ],
    );
    wait_for(&conf, &[&array, &plot]);
    let root = cluster.join("fig3_2_gridworld");
    assert!(
        root.join("summary.json").exists(),
        "the plot job did not run"
    );
    assert!(root.join("slurm/array.sbatch").exists());
    assert_eq!(
        metrics_files(&root),
        metrics_files(&local.join("fig3_2_gridworld"))
    );
}

#[cfg(feature = "mujoco")]
#[test]
fn a_chapter_5_figure_submitted_at_tiny_scale_equals_a_local_run() {
    let Some(conf) = cluster() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let (local, cluster) = (tmp.path().join("local"), tmp.path().join("cluster"));
    let cfg =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/fig5_4_halfcheetah_reduced.toml");
    let common = ["--scale", "0.005", "--seeds", "0"];
    ok(&[
        &["run", path(&cfg), "--out", path(&local), "-q"][..],
        &common,
    ]
    .concat());
    let (array, plot) = submit(
        &conf,
        &[
            &["submit", path(&cfg), "--slurm", "--out", path(&cluster)][..],
            &common,
        ]
        .concat(),
    );
    wait_for(&conf, &[&array, &plot]);
    let root = cluster.join("fig5_4_halfcheetah_reduced");
    assert!(
        root.join("summary.json").exists(),
        "the plot job did not run"
    );
    assert_eq!(
        metrics_files(&root),
        metrics_files(&local.join("fig5_4_halfcheetah_reduced"))
    );
}

#[test]
fn a_task_sent_sigterm_checkpoints_and_the_resubmitted_grid_equals_an_uninterrupted_run() {
    let Some(conf) = cluster() else { return };
    let tmp = tempfile::tempdir().unwrap();
    // Long enough units (seconds each) for the signal to land mid-run.
    let text = TINY_GRIDWORLD
        .replace("episodes_per_epoch = 40", "episodes_per_epoch = 4000")
        .replace("size = 5", "size = 9");
    let cfg = write(tmp.path(), "tiny.toml", &text);
    let (local, cluster) = (tmp.path().join("local"), tmp.path().join("cluster"));
    ok(&["run", path(&cfg), "--out", path(&local), "-q"]);
    let args = [
        "submit",
        path(&cfg),
        "--slurm",
        "--out",
        path(&cluster),
        "--max-parallel",
        "1",
    ];
    let (array, plot) = submit(&conf, &args);
    let root = cluster.join("tiny");
    // Wait for task 0 to have taken a checkpoint, then send it SIGTERM through Slurm.
    let start = Instant::now();
    while !root.join("control/seed_3/checkpoint.safetensors").exists() {
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "task 0 never started"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let task = format!("{array}_0");
    // scancel's exit status is not 0 here even when the signal is delivered (Slurm 22.05,
    // an array task): what counts is the task's log, checked next.
    let _ = Command::new("scancel")
        .env("SLURM_CONF", &conf)
        .args(["--signal=TERM", "--batch", &task])
        .output()
        .unwrap();
    // The task ends (143); the array then fails, and the plot job can never run.
    let start = Instant::now();
    loop {
        let log = std::fs::read_to_string(root.join(format!("slurm/array_{array}_0.out")))
            .unwrap_or_default();
        if log.contains("stopped by SIGTERM") {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "task 0 did not stop on SIGTERM: {log}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = Command::new("scancel")
        .env("SLURM_CONF", &conf)
        .arg(&plot)
        .status();
    wait_for(&conf, &[&array, &plot]);
    let status = ok(&["status", path(&root)]);
    assert!(
        status.contains("stopped") && !status.contains("6 finished"),
        "{status}"
    );
    // Resubmitted: finished units are skipped, the stopped one resumes from its checkpoint.
    let (array, plot) = submit(&conf, &args);
    wait_for(&conf, &[&array, &plot]);
    assert!(
        root.join("summary.json").exists(),
        "the plot job did not run"
    );
    assert_eq!(metrics_files(&root), metrics_files(&local.join("tiny")));
    assert!(ok(&["status", path(&root)]).contains("6 finished"));
}

#[test]
fn submission_errors_are_one_line() {
    let Some(conf) = cluster() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY_GRIDWORLD);
    let out = tmp.path().join("out");
    let one_line = |res: &std::process::Output, needle: &str| {
        let err = String::from_utf8_lossy(&res.stderr);
        assert!(!res.status.success(), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{needle:?} not in {err}");
    };
    // No sbatch on the PATH.
    let res = Command::new(env!("CARGO_BIN_EXE_cascade"))
        .env("PATH", "/nonexistent")
        .args(["submit", path(&cfg), "--slurm", "--out", path(&out)])
        .output()
        .unwrap();
    one_line(&res, "sbatch: not found on PATH");
    // Slurm's own rejection, passed through.
    let res = cascade_slurm(
        &conf,
        &[
            "submit",
            path(&cfg),
            "--slurm",
            "--out",
            path(&out),
            "--partition",
            "nosuch",
        ],
    );
    one_line(&res, "sbatch rejected");
    one_line(&res, "nosuch");
    // A run directory of a different config.
    let other = write(
        tmp.path(),
        "other.toml",
        &TINY_GRIDWORLD.replace("max_steps = 2000", "max_steps = 1999"),
    );
    let res = cascade_slurm(
        &conf,
        &["submit", path(&other), "--slurm", "--out", path(&out)],
    );
    one_line(&res, "different config");
    // --dry-run writes the scripts and submits nothing.
    let res = cascade(&[
        "submit",
        path(&cfg),
        "--slurm",
        "--dry-run",
        "--out",
        path(&out),
    ]);
    assert!(res.status.success());
    assert!(out.join("tiny/slurm/array.sbatch").exists());
}

#[test]
fn a_grid_under_a_run_directory_named_like_a_shell_attack_runs_and_nothing_is_injected() {
    let Some(conf) = cluster() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY_GRIDWORLD);
    let local = tmp.path().join("local");
    ok(&["run", path(&cfg), "--out", path(&local), "-q"]);
    // Every character sbatch's #SBATCH parser or Slurm's filename patterns treat specially,
    // and the shell's: the logs must still land in <run>/slurm/ under their expanded names.
    let out = tmp
        .path()
        .join("runs $(touch PWNED1) `touch PWNED2` 'q' \"d\" ;x&&y #c 100%a");
    let (array, plot) = submit(
        &conf,
        &[
            "submit",
            path(&cfg),
            "--slurm",
            "--out",
            path(&out),
            "--shards",
            "2",
            "--time",
            "10:00",
            "--mem",
            "0",
            "--extra-sbatch=--comment=issue-28",
        ],
    );
    wait_for(&conf, &[&array, &plot]);
    let root = out.join("tiny");
    assert!(
        root.join("summary.json").exists(),
        "the plot job did not run"
    );
    for log in [
        format!("array_{array}_0.out"),
        format!("array_{array}_1.out"),
        format!("plot_{plot}.out"),
    ] {
        assert!(root.join("slurm").join(&log).is_file(), "no {log}");
    }
    assert_eq!(metrics_files(&root), metrics_files(&local.join("tiny")));
    // The tasks' working directory is sbatch's: this test's (the package root).
    let mut stack = vec![
        tmp.path().to_path_buf(),
        std::env::temp_dir(),
        std::env::current_dir().unwrap(),
    ];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            assert!(!name.starts_with("PWNED"), "injected: {}", p.display());
            if p.is_dir() && p.starts_with(tmp.path()) {
                stack.push(p);
            }
        }
    }
}
