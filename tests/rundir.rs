//! End-to-end tests of the run directory's reliability: a moved run directory resumed from
//! another working directory, a log shorter than its checkpoint refused, figures written
//! atomically, and two shards of one config started at the same moment.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::{
    TINY_GRIDWORLD as TINY, all_files, assert_refused_in_one_line, metrics_files, ok, run_quiet,
    snapshot, write,
};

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
    let root = common::tiny_gridworld_run(tmp.path(), Some(30));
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
    run_quiet(&cfg, &out);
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
    assert_refused_in_one_line(&res, &["--shard", "empty"]);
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

/// `text` with `from` replaced by `to` (which must occur): a bigger variant of a tiny config.
fn with(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "{from} not in the config");
    text.replacen(from, to, 1)
}

/// Run `cfg_text` to the end once; then again, sending `signal` to the process at several
/// moments and resuming after each stop, until it finishes: the metrics must be those of the
/// uninterrupted run, at least two stops must have been graceful (exit 128 + signal, after a
/// checkpoint at the next safe point, which need not be a cadence checkpoint), and no lock or
/// temporary file may be left behind.
fn signalled_runs_resume_bit_identically(cfg_text: &str, name: &str, signal: i32) {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "cfg.toml", cfg_text);
    let cfg = cfg.to_str().unwrap();
    let (whole, parts) = (tmp.path().join("whole"), tmp.path().join("parts"));
    ok(&["run", cfg, "--out", whole.to_str().unwrap(), "-q"]);
    let root = parts.join(name);
    let root_s = root.to_str().unwrap().to_owned();
    let mut args = vec!["run", cfg, "--out", parts.to_str().unwrap()];
    let (mut graceful, mut delays) = (0, [120u64, 300, 200, 450].iter().cycle());
    for attempt in 0.. {
        assert!(attempt < 60, "never finished");
        let child = Command::new(env!("CARGO_BIN_EXE_cascade"))
            .args(&args)
            .args(["-q", "--threads", "1"])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(*delays.next().unwrap()));
        // SAFETY: kill(2) on our own child's pid (a zombie at worst, not yet reaped).
        unsafe { libc::kill(child.id() as i32, signal) };
        let res = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&res.stderr);
        match res.status.code() {
            Some(0) => break,
            Some(c) if c == 128 + signal => {
                graceful += 1;
                assert_eq!(err.trim().lines().count(), 1, "{err}");
                assert!(
                    err.contains("stopped by SIG") && err.contains("cascade resume"),
                    "{err}"
                );
            }
            // The signal came before the handler was installed: killed, as by SIGKILL.
            None => {}
            Some(c) => panic!("exit {c}: {err}"),
        }
        args = vec!["resume", &root_s];
    }
    assert!(
        graceful >= 2,
        "only {graceful} graceful stops: make the run longer"
    );
    assert_eq!(metrics_files(&root), metrics_files(&whole.join(name)));
    for f in all_files(&root) {
        let n = f.file_name().unwrap().to_string_lossy();
        assert!(!n.ends_with(".tmp") && n != ".lock", "{} left", f.display());
    }
}

#[test]
fn sigterm_and_sigint_then_resume_are_bit_identical_for_every_agent_kind() {
    use common::{TINY_DEEP_Q, TINY_PC, TINY_SAC};
    let grid = with(TINY, "episodes_per_epoch = 40", "episodes_per_epoch = 600");
    let grid = with(&grid, "size = 5", "size = 9");
    signalled_runs_resume_bit_identically(&grid, "tiny", libc::SIGTERM);
    let deep = with(
        TINY_DEEP_Q,
        "episodes_per_epoch = 30",
        "episodes_per_epoch = 300",
    );
    signalled_runs_resume_bit_identically(&deep, "tiny_deep", libc::SIGINT);
    let sac = with(TINY_SAC, "total_steps = 1400", "total_steps = 6000");
    signalled_runs_resume_bit_identically(&sac, "sac_tiny", libc::SIGTERM);
    let pc = with(TINY_PC, "total_steps = 2560", "total_steps = 40960");
    signalled_runs_resume_bit_identically(&pc, "pc_tiny", libc::SIGTERM);
}

/// `resume` of `root` fails with one line containing each of `needles`, and leaves the
/// files of the refused `unit` (relative to `root`) as they were in `files` (the other units
/// run on).
fn refused(root: &Path, unit: &str, files: &[(PathBuf, Vec<u8>)], needles: &[&str]) {
    let res = common::cascade(&["resume", root.to_str().unwrap(), "-q", "--threads", "1"]);
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success(), "resumed: {err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} not in: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    let unit = root.join(unit);
    let mine = |f: &[(PathBuf, Vec<u8>)]| -> Vec<(PathBuf, Vec<u8>)> {
        f.iter()
            .filter(|(p, _)| p.starts_with(&unit))
            .cloned()
            .collect()
    };
    let (before, after) = (mine(files), mine(&snapshot(root)));
    let names = |f: &[(PathBuf, Vec<u8>)]| f.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>();
    assert_eq!(names(&after), names(&before));
    for ((p, a), (_, b)) in after.iter().zip(&before) {
        assert!(a == b, "{} changed", p.display());
    }
}

#[test]
fn a_checkpoint_from_another_unit_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::tiny_gridworld_run(tmp.path(), Some(30));
    fs::copy(
        root.join("benna_fusi/seed_3/checkpoint.safetensors"),
        root.join("control/seed_3/checkpoint.safetensors"),
    )
    .unwrap();
    let files = snapshot(&root);
    refused(
        &root,
        "control/seed_3",
        &files,
        &[
            "control/seed_3/checkpoint.safetensors",
            "belongs to unit 'benna_fusi/seed_3', not 'control/seed_3'",
        ],
    );
}

#[test]
fn an_edited_config_is_refused_naming_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::tiny_gridworld_run(tmp.path(), Some(30));
    let config = root.join("config.toml");
    let text = fs::read_to_string(&config).unwrap();
    fs::write(&config, with(&text, "max_steps = 2000", "max_steps = 1999")).unwrap();
    let files = snapshot(&root);
    refused(
        &root,
        "control/seed_3",
        &files,
        &[
            "gridworld.env.max_steps",
            "was 2000",
            "now says 1999",
            "not resuming",
        ],
    );
    // Adding a seed is not an edit of an existing unit's settings: they resume.
    let (a, b) = (text.find("seeds = [").unwrap(), text.find(']').unwrap() + 1);
    fs::write(
        &config,
        format!("{}seeds = [3, 4, 5]{}", &text[..a], &text[b..]),
    )
    .unwrap();
    ok(&["resume", root.to_str().unwrap(), "-q"]);
}

#[test]
fn an_altered_log_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::tiny_gridworld_run(tmp.path(), Some(30));
    let log = root.join("control/seed_3/episodes.csv");
    let mut bytes = fs::read(&log).unwrap();
    let i = bytes.iter().position(|&b| b == b'\n').unwrap() + 1; // first row's first byte
    bytes[i] = if bytes[i] == b'7' { b'8' } else { b'7' };
    fs::write(&log, bytes).unwrap();
    let files = snapshot(&root);
    refused(
        &root,
        "control/seed_3",
        &files,
        &["episodes.csv", "altered", "not resuming"],
    );
}

#[test]
fn a_unit_in_use_is_refused_naming_the_holder_and_a_stale_lock_is_taken_over() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::tiny_gridworld_run(tmp.path(), Some(30));
    let lock = root.join("control/seed_3/.lock");
    let held = cascade_rl::run::rundir::Lock::acquire(&lock, "test").unwrap();
    let files = snapshot(&root);
    refused(
        &root,
        "control/seed_3",
        &files,
        &[
            "unit control/seed_3 is in use",
            &format!("pid {}", std::process::id()),
        ],
    );
    drop(held);
    assert!(!lock.exists());
    // What a killed holder leaves: the file, with no process holding it.
    fs::write(&lock, "pid 999999 on host gone").unwrap();
    ok(&["resume", root.to_str().unwrap(), "-q"]);
    assert!(!lock.exists());
}

#[test]
fn run_into_a_directory_without_config_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::tiny_gridworld_run(tmp.path(), Some(30));
    fs::remove_file(root.join("config.toml")).unwrap();
    let files = snapshot(&root);
    let cfg = tmp.path().join("tiny.toml");
    for extra in [&[][..], &["--overwrite"][..]] {
        let res = common::cascade(
            &[
                &[
                    "run",
                    cfg.to_str().unwrap(),
                    "--out",
                    root.parent().unwrap().to_str().unwrap(),
                    "-q",
                ][..],
                extra,
            ]
            .concat(),
        );
        let err = String::from_utf8_lossy(&res.stderr);
        assert!(!res.status.success(), "{err}");
        assert!(err.contains("holds no config.toml"), "{err}");
        assert!(snapshot(&root) == files, "a file changed");
    }
}

#[test]
fn status_reports_each_unit_and_the_grid() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::tiny_gridworld_run(tmp.path(), Some(30));
    let held =
        cascade_rl::run::rundir::Lock::acquire(&root.join("control/seed_4/.lock"), "test").unwrap();
    let text = ok(&["status", root.to_str().unwrap()]);
    // 3 agents × 2 seeds of 160 episodes, each stopped after 30 of this invocation.
    assert!(text.contains("tiny: 6 units"), "{text}");
    let line = |unit: &str| {
        text.lines()
            .find(|l| l.starts_with(unit))
            .unwrap_or_else(|| panic!("no {unit} in {text}"))
            .to_string()
    };
    let stopped = line("control/seed_3");
    assert!(
        stopped.contains("/ 160 (") && stopped.contains("stopped"),
        "{stopped}"
    );
    let running = line("control/seed_4");
    assert!(
        running.contains(&format!("running (pid {}", std::process::id())),
        "{running}"
    );
    assert!(text.contains("of 960 episodes"), "{text}");
    // The same as JSON.
    let j: serde_json::Value =
        serde_json::from_str(&ok(&["status", root.to_str().unwrap(), "--json"])).unwrap();
    assert_eq!(j["run"], "tiny");
    assert_eq!(j["counts"], "episodes");
    let units = j["units"].as_array().unwrap();
    assert_eq!(units.len(), 6);
    let unit = |name: &str| units.iter().find(|u| u["unit"] == name).unwrap();
    assert_eq!(unit("control/seed_3")["state"], "stopped");
    assert_eq!(unit("control/seed_3")["total"], 160);
    assert!(unit("control/seed_3")["done"].as_u64().unwrap() < 160);
    assert_eq!(unit("control/seed_4")["state"], "running");
    assert!(
        unit("control/seed_4")["holder"]
            .as_str()
            .unwrap()
            .contains(&format!("pid {}", std::process::id()))
    );
    drop(held);
    ok(&["resume", root.to_str().unwrap(), "-q"]);
    let text = ok(&["status", root.to_str().unwrap()]);
    assert!(
        text.contains("overall: 6 finished, 0 running, 0 stopped, 0 not started; 960 of 960 episodes (100.0 %); done"),
        "{text}"
    );
}

#[test]
fn a_plot_killed_at_any_moment_leaves_no_empty_figure_once_plotted_again() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::tiny_gridworld_run(tmp.path(), None);
    let figures = |root: &Path| -> Vec<PathBuf> {
        all_files(root)
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "png" || e == "svg"))
            .collect()
    };
    let good = metrics_files(&root);
    for delay_ms in [5u64, 15, 30, 60, 100, 150] {
        let child = Command::new(env!("CARGO_BIN_EXE_cascade"))
            .args(["plot", root.to_str().unwrap()])
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        // SAFETY: kill(2) on our own, not yet reaped, child.
        unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
        let _ = child.wait_with_output();
        // Whatever the moment, every figure under its own name is whole (the old or the new;
        // a temporary one may be left by the kill, for the next plot to remove).
        for f in figures(&root)
            .into_iter()
            .filter(|f| !f.to_string_lossy().contains(".tmp"))
        {
            assert!(
                fs::metadata(&f).unwrap().len() > 0,
                "{} is empty",
                f.display()
            );
        }
    }
    ok(&["plot", root.to_str().unwrap()]);
    for f in all_files(&root) {
        let name = f.file_name().unwrap().to_string_lossy();
        assert!(
            !name.ends_with(".tmp") && name != ".lock",
            "{} left",
            f.display()
        );
    }
    assert_eq!(metrics_files(&root), good);
}

#[test]
fn a_later_process_is_refused_at_once_and_never_fails_the_one_running() {
    let tmp = tempfile::tempdir().unwrap();
    // Long enough (seconds) to be caught running; checkpoints rare enough not to be the
    // cost.
    let text = with(
        TINY,
        "episodes_per_epoch = 40",
        "episodes_per_epoch = 60000",
    );
    let text = with(&text, "checkpoint_every = 25", "checkpoint_every = 5000");
    let cfg = write(tmp.path(), "slow.toml", &text);
    let out = tmp.path().join("out");
    let (cfg, out_s) = (cfg.to_str().unwrap(), out.to_str().unwrap());
    let first = Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args(["run", cfg, "--out", out_s, "-q", "--threads", "1"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let root = out.join("tiny");
    let holder = root.join(".run.lock");
    let started = std::time::Instant::now();
    while !holder.exists() || !root.join("control/seed_3/.lock").exists() {
        assert!(
            started.elapsed().as_secs() < 60,
            "the first run never started"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let pid = format!("pid {}", first.id());
    let root_s = root.to_str().unwrap();
    for args in [
        vec!["resume", root_s, "-q"],
        vec!["resume", root_s, "-q", "--shard", "1/2"],
        vec!["run", cfg, "--out", out_s, "-q", "--shard", "0/2"],
        vec!["run", cfg, "--out", out_s, "-q", "--overwrite"],
        vec!["plot", root_s],
    ] {
        let res = common::cascade(&args);
        assert_refused_in_one_line(&res, &["in use by another cascade process", &pid]);
    }
    let res = first.wait_with_output().unwrap();
    assert!(
        res.status.success(),
        "the running process failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert!(!holder.exists(), "the holder's file goes with it");
    // Every unit was computed once, by the first process, to the end.
    let again = tmp.path().join("again");
    run_quiet(Path::new(cfg), &again);
    assert_eq!(metrics_files(&root), metrics_files(&again.join("tiny")));
}
