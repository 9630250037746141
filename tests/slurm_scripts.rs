//! The job scripts of `cascade submit --slurm --dry-run`, without Slurm (issue 28): a run
//! directory whose name is hostile to a shell (`$(…)`, backticks, quotes, spaces, `;`, `&&`,
//! `#`, `%`) is only a name in the generated `array.sbatch` and `plot.sbatch`, which bash runs
//! here as Slurm would, to a finished run; and every value Slurm would reject, or that could
//! break out of a script (a control character in a value or a path), is refused in one line
//! before anything is written.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{TINY_GRIDWORLD, assert_refused_in_one_line, cascade, ok, path, write};

/// Every path under `root` (files and directories) whose name starts with `PWNED`.
fn pwned(root: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("PWNED"))
            {
                found.push(p.clone());
            }
            if p.is_dir() && !p.is_symlink() {
                stack.push(p);
            }
        }
    }
    found
}

/// `bash script` in `cwd` with the environment Slurm gives array task `task` of `count`.
fn bash(script: &Path, cwd: &Path, task: usize, count: usize) -> Output {
    Command::new("bash")
        .arg(script)
        .current_dir(cwd)
        .env("SLURM_ARRAY_TASK_ID", task.to_string())
        .env("SLURM_ARRAY_TASK_COUNT", count.to_string())
        .env("SLURM_ARRAY_TASK_MIN", "0")
        .env("SLURM_ARRAY_TASK_MAX", (count - 1).to_string())
        .env("SLURM_ARRAY_JOB_ID", "1000")
        .env("SLURM_JOB_ID", (1001 + task).to_string())
        .env("SLURM_CPUS_PER_TASK", "1")
        .output()
        .expect("bash runs")
}

/// The units of a run directory (`<agent>/seed_<s>`) that have finished, sorted (from
/// `cascade status --json`).
fn finished(root: &Path) -> Vec<String> {
    let json = ok(&["status", path(root), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let mut out: Vec<String> = v["units"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|u| u["state"] == "finished")
        .map(|u| u["unit"].as_str().unwrap().to_string())
        .collect();
    out.sort();
    out
}

#[test]
fn a_run_directory_named_like_a_shell_attack_is_only_a_name_in_the_scripts() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY_GRIDWORLD);
    let out = tmp.path().join(
        "runs $(touch PWNED1) `touch PWNED2` 'single' \"double\" ; touch PWNED3 && touch \
         PWNED4 #c 100%a",
    );
    let said = ok(&[
        "submit",
        path(&cfg),
        "--slurm",
        "--dry-run",
        "--out",
        path(&out),
        "--shards",
        "2",
        "--time",
        "1:00:00",
        "--mem",
        "1G",
        "--partition",
        "debug,long",
        "--account",
        "my_lab.2",
        "--extra-sbatch=--qos=low",
        "--extra-sbatch=--mail-type=END,FAIL",
        "--max-parallel",
        "1",
        "--grace",
        "300",
        "--requeue",
    ]);
    let root = out.join("tiny");
    let (array, plot) = (
        root.join("slurm/array.sbatch"),
        root.join("slurm/plot.sbatch"),
    );
    assert!(array.is_file() && plot.is_file(), "{said}");

    // The printed `sbatch …` commands, run by bash against a stand-in `sbatch` that records
    // its arguments, name the scripts exactly.
    let work = tmp.path().join("work");
    let bin = work.join("bin");
    fs::create_dir_all(&bin).unwrap();
    let fake = write(
        &bin,
        "sbatch",
        "#!/bin/bash\nprintf '%s\\n' \"$@\" >> \"$SBATCH_ARGS\"\n",
    );
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        fs::set_permissions(&fake, fs::Permissions::from_mode(0o755)).unwrap();
    }
    // "…; submit with `<command>`, then `<command>`" (the paths hold backticks themselves).
    let (_, hint) = said.trim_end().split_once("submit with `").expect(&said);
    let (first, second) = hint.split_once("`, then `").expect(&said);
    let commands = [first, second.strip_suffix('`').expect(&said)];
    let args = work.join("sbatch_args");
    let path_var = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap());
    for c in &commands {
        let c = c.replace("<array job id>", "1000");
        let res = Command::new("bash")
            .args(["-c", &c])
            .current_dir(&work)
            .env("PATH", &path_var)
            .env("SBATCH_ARGS", &args)
            .output()
            .unwrap();
        assert!(res.status.success(), "{c}: {res:?}");
    }
    let recorded = fs::read_to_string(&args).unwrap();
    let want = format!(
        "{}\n--dependency=afterok:1000\n{}\n",
        array.display(),
        plot.display()
    );
    assert_eq!(recorded, want);

    // The array's two tasks and the plot job, as Slurm runs them: bash, in some other
    // working directory.
    let res = bash(&array, &work, 0, 2);
    assert!(res.status.success(), "task 0: {res:?}");
    assert_eq!(
        finished(&root),
        [
            "benna_fusi/seed_3",
            "control/seed_3",
            "modified_benna_fusi/seed_3"
        ]
        .map(String::from),
        "task 0 runs shard 0/2: every agent's seed 3"
    );
    let res = bash(&array, &work, 1, 2);
    assert!(res.status.success(), "task 1: {res:?}");
    assert_eq!(finished(&root).len(), 6);
    let res = Command::new("bash")
        .arg(&plot)
        .current_dir(&work)
        .env("SLURM_JOB_ID", "1003")
        .output()
        .unwrap();
    assert!(res.status.success(), "plot: {res:?}");
    assert!(
        root.join("summary.json").is_file(),
        "the plot job did not run"
    );

    let found = pwned(tmp.path());
    assert!(found.is_empty(), "injected: {found:?}");
    // Nothing landed beside the run directory's parent either (a `touch` relative to a
    // parent of the temporary directory).
    let parent = tmp.path().parent().unwrap();
    for n in ["PWNED1", "PWNED2", "PWNED3", "PWNED4"] {
        assert!(!parent.join(n).exists(), "{n} in {}", parent.display());
    }
}

#[test]
fn values_slurm_would_reject_or_that_break_out_are_refused_and_nothing_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "tiny.toml", TINY_GRIDWORLD);
    let out = tmp.path().join("out");
    let submit = |extra: &[&str], out: &Path| -> Output {
        let mut args = vec![
            "submit",
            path(&cfg),
            "--slurm",
            "--dry-run",
            "--out",
            path(out),
        ];
        args.extend_from_slice(extra);
        cascade(&args)
    };
    let cases: &[(&[&str], &[&str])] = &[
        (&["--time", "1:00:00\ntouch PWNED"], &["--time", "U+000A"]),
        (&["--time", "1:00:00\r"], &["--time", "U+000D"]),
        (&["--time", "1:00\t"], &["--time", "U+0009"]),
        (&["--account", "lab\ntouch PWNED"], &["--account", "U+000A"]),
        (&["--account", "lab\u{1b}[31m"], &["--account", "U+001B"]),
        (
            &["--extra-sbatch", "--qos=low\ntouch PWNED"],
            &["--extra-sbatch", "U+000A"],
        ),
        (
            &["--partition", "debug\ntouch PWNED"],
            &["--partition", "U+000A"],
        ),
        (&["--mem", "4G\ntouch PWNED"], &["--mem", "U+000A"]),
        (
            &["--time", "garbage"],
            &["--time", "days-hours:minutes:seconds"],
        ),
        (
            &["--time", "1:75:00"],
            &["--time", "minutes must be 0 to 59"],
        ),
        (&["--time", "1-24"], &["--time", "hours must be 0 to 23"]),
        (&["--time", "-1"], &["--time", "expected"]),
        (&["--mem", "-1"], &["--mem", "K, M, G or T"]),
        (&["--mem", "lots"], &["--mem", "K, M, G or T"]),
        (&["--mem", "4 G"], &["--mem", "K, M, G or T"]),
        (
            &["--max-parallel", "0"],
            &["--max-parallel", "expected 1 to"],
        ),
        (
            &["--grace", "18446744073709551615"],
            &["--grace", "0 to 65535"],
        ),
        (&["--grace", "65536"], &["--grace", "0 to 65535"]),
        (
            &["--time", "1:00:00", "--grace", "3600"],
            &["--grace", "time limit"],
        ),
        (
            &["--time", "1", "--grace", "120"],
            &["--grace", "time limit"],
        ),
        (&["--shards", "0"], &["--shards", "expected 1"]),
        (&["--shards", "7"], &["--shards", "expected 1 to 6"]),
        (&["--partition", "a b"], &["--partition", "partition name"]),
        (
            &["--account", "$(touch PWNED)"],
            &["--account", "account name"],
        ),
        (
            &["--extra-sbatch", "-q low"],
            &["--extra-sbatch", "--name=value"],
        ),
        (
            &["--extra-sbatch", "--comment=a b"],
            &["--extra-sbatch", "whitespace"],
        ),
        (
            &["--extra-sbatch", "--array=0-99"],
            &["--extra-sbatch", "--array"],
        ),
        (
            &["--extra-sbatch", "--out=/tmp/x"],
            &["--extra-sbatch", "--output"],
        ),
        (&["--cpus-per-task", "0"], &["--cpus-per-task"]),
    ];
    for (extra, expect) in cases {
        let res = submit(extra, &out);
        assert_refused_in_one_line(&res, expect);
        assert!(!out.exists(), "{extra:?} wrote {}", out.display());
    }

    // Paths: a control character in --out, in the working directory a relative --out is
    // taken from, in the config's path; a backslash (Slurm's "no %A/%a expansion").
    let nl = tmp.path().join("out\ntouch PWNED");
    assert_refused_in_one_line(&submit(&[], &nl), &["--out", "U+000A"]);
    assert!(!nl.exists());
    let bs = tmp.path().join("out\\x");
    assert_refused_in_one_line(&submit(&[], &bs), &["--out", "'\\'"]);
    assert!(!bs.exists());
    let cwd = tmp.path().join("w\u{1b}x");
    fs::create_dir(&cwd).unwrap();
    let res = Command::new(env!("CARGO_BIN_EXE_cascade"))
        .current_dir(&cwd)
        .args(["submit", path(&cfg), "--slurm", "--dry-run", "--out", "rel"])
        .output()
        .unwrap();
    assert_refused_in_one_line(&res, &["--out", "U+001B"]);
    assert!(!cwd.join("rel").exists());
    let odd = write(tmp.path(), "odd\n.toml", TINY_GRIDWORLD);
    let res = cascade(&[
        "submit",
        path(&odd),
        "--slurm",
        "--dry-run",
        "--out",
        path(&out),
    ]);
    assert_refused_in_one_line(&res, &["<TARGET>", "U+000A"]);
    assert!(!out.exists());

    // An existing run directory is left byte for byte as it was.
    ok(&[
        "submit",
        path(&cfg),
        "--slurm",
        "--dry-run",
        "--out",
        path(&out),
    ]);
    let before = common::snapshot(&out);
    for (extra, expect) in cases {
        assert_refused_in_one_line(&submit(extra, &out), expect);
    }
    assert_eq!(common::snapshot(&out), before);
    assert!(pwned(tmp.path()).is_empty());
}
