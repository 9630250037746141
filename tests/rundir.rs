//! End-to-end tests of the run directory's reliability: a moved run directory resumed from
//! another working directory, a log shorter than its checkpoint refused, figures written
//! atomically, and two shards of one config started at the same moment.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::{TINY_GRIDWORLD as TINY, metrics_files, ok, write};

fn cascade_in(cwd: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cascade"))
        .current_dir(cwd)
        .args(args)
        .output()
        .expect("cascade runs")
}

fn ok_in(cwd: &Path, args: &[&str]) {
    let out = cascade_in(cwd, args);
    assert!(
        out.status.success(),
        "cascade {args:?} in {} failed:\n{}",
        cwd.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every file under `root`, recursively.
fn all_files(root: &Path) -> Vec<PathBuf> {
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

#[test]
fn a_moved_run_directory_resumes_from_any_working_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let cfg = cfg.to_str().unwrap();
    let whole = tmp.path().join("whole");
    ok(&["run", cfg, "--out", whole.to_str().unwrap(), "-q"]);
    let whole = metrics_files(&whole.join("tiny"));

    // Started with a relative --out from one working directory...
    let start_cwd = tmp.path().join("start");
    fs::create_dir(&start_cwd).unwrap();
    ok_in(
        &start_cwd,
        &["run", cfg, "--out", "rel", "-q", "--stop-after", "37"],
    );
    // ...moved elsewhere, resumed by absolute path from another directory...
    let moved = tmp.path().join("moved");
    fs::rename(start_cwd.join("rel/tiny"), &moved).unwrap();
    let other = tmp.path().join("other");
    fs::create_dir(&other).unwrap();
    ok_in(
        &other,
        &[
            "resume",
            moved.to_str().unwrap(),
            "-q",
            "--stop-after",
            "37",
        ],
    );
    // ...moved again and finished by a relative path from its parent.
    let again = tmp.path().join("again");
    fs::rename(&moved, &again).unwrap();
    ok_in(tmp.path(), &["resume", "again", "-q"]);
    assert_eq!(metrics_files(&again), whole);
}

#[test]
fn a_log_shorter_than_its_checkpoint_is_refused_and_nothing_changes() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let out = tmp.path().join("out");
    ok(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
        "--stop-after",
        "30",
        "--threads",
        "1",
    ]);
    let root = out.join("tiny");
    let log = root.join("control/seed_3/episodes.csv");
    let header = fs::read_to_string(&log).unwrap();
    let header = header.lines().next().unwrap();
    fs::write(&log, format!("{header}\n")).unwrap();
    let before: Vec<_> = all_files(&root)
        .into_iter()
        .map(|p| (fs::read(&p).unwrap(), p))
        .collect();
    let res = cascade_in(tmp.path(), &["resume", root.to_str().unwrap(), "-q"]);
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    let line = err.trim();
    assert_eq!(line.lines().count(), 1, "{err}");
    assert!(line.contains("control/seed_3/episodes.csv"), "{err}");
    assert!(
        line.contains(&format!("is {} bytes", header.len() + 1))
            && line.contains("shorter than the"),
        "{err}"
    );
    // The refused unit is untouched (the others may have run on: only check this one's files).
    for (bytes, p) in before {
        if p.starts_with(root.join("control/seed_3")) {
            assert_eq!(fs::read(&p).unwrap(), bytes, "{} changed", p.display());
        }
    }
}

#[test]
fn plot_leaves_no_temporary_file_and_no_empty_figure() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let out = tmp.path().join("out");
    ok(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    let root = out.join("tiny");
    ok(&["plot", root.to_str().unwrap()]);
    let files = all_files(&root);
    let figures: Vec<_> = files
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "png" || e == "svg"))
        .collect();
    assert!(figures.len() >= 4, "{figures:?}");
    for f in figures {
        assert!(
            fs::metadata(f).unwrap().len() > 0,
            "{} is empty",
            f.display()
        );
    }
    for f in &files {
        let name = f.file_name().unwrap().to_string_lossy();
        assert!(!name.contains(".tmp"), "{} left behind", f.display());
    }
    assert!(fs::metadata(root.join("summary.json")).unwrap().len() > 0);
}

#[test]
fn two_shards_started_at_once_both_run_and_equal_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let cfg = cfg.to_str().unwrap();
    let whole = tmp.path().join("whole");
    ok(&["run", cfg, "--out", whole.to_str().unwrap(), "-q"]);
    let whole = metrics_files(&whole.join("tiny"));
    // Several rounds: the race (both shards creating config.toml) is a matter of timing.
    for round in 0..6 {
        let out = tmp.path().join(format!("sharded_{round}"));
        let out = out.to_str().unwrap();
        let children: Vec<_> = ["0/2", "1/2"]
            .iter()
            .map(|shard| {
                Command::new(env!("CARGO_BIN_EXE_cascade"))
                    .args(["run", cfg, "--out", out, "-q", "--shard", shard])
                    .args(["--threads", "1"])
                    .stderr(std::process::Stdio::piped())
                    .spawn()
                    .unwrap()
            })
            .collect();
        for child in children {
            let res = child.wait_with_output().unwrap();
            assert!(
                res.status.success(),
                "round {round}: {}",
                String::from_utf8_lossy(&res.stderr)
            );
        }
        let root = Path::new(out).join("tiny");
        let names: Vec<_> = all_files(&root)
            .into_iter()
            .filter(|p| p.file_name().unwrap().to_string_lossy().contains(".tmp"))
            .collect();
        assert!(names.is_empty(), "{names:?}");
        if round == 0 {
            ok(&["plot", root.to_str().unwrap()]);
            assert_eq!(metrics_files(&root), whole);
        }
    }
}

#[test]
fn threads_out_of_range_and_an_empty_shard_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY);
    let cfg = cfg.to_str().unwrap();
    let out = tmp.path().join("out");
    let out = out.to_str().unwrap();
    for bad in ["0", "1025", "100000"] {
        let res = cascade_in(
            tmp.path(),
            &["run", cfg, "--out", out, "-q", "--threads", bad],
        );
        assert!(!res.status.success(), "--threads {bad}");
        let err = String::from_utf8_lossy(&res.stderr);
        assert!(
            err.contains("--threads") && err.contains("1..=1024"),
            "{err}"
        );
    }
    // 3 agents × 2 seeds = 6 units: shard 6/7 owns none.
    let res = cascade_in(
        tmp.path(),
        &["run", cfg, "--out", out, "-q", "--shard", "6/7"],
    );
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("--shard") && err.contains("empty"), "{err}");
    assert!(!Path::new(out).exists(), "nothing written");
    ok_in(
        tmp.path(),
        &[
            "run",
            cfg,
            "--out",
            out,
            "-q",
            "--shard",
            "5/7",
            "--threads",
            "1024",
        ],
    );
}
