//! `cascade submit … --slurm`: an experiment's grid as a Slurm job array, one array task per
//! shard, plus a plot job that waits for the whole array (`--dependency=afterok`).
//!
//! `submit` first checks every option and path (below), then makes (or joins) the run
//! directory, exactly as `cascade run` would — a directory holding a run of a *different*
//! config is refused — and writes two ordinary sbatch scripts into `<run>/slurm/`, which a
//! user can read, edit and submit by hand:
//!
//! - `array.sbatch`: task `i` of `n` runs `cascade resume <run> --shard i/n` (one unit per
//!   task by default), so a task resubmitted after preemption or a time limit continues its
//!   units from their checkpoints and skips finished ones — resubmitting the same grid with
//!   `submit` does the same for every task;
//! - `plot.sbatch`: `cascade plot <run>`, submitted with `--dependency=afterok:<array job>`.
//!
//! Preemption and time limits: the array asks Slurm for SIGTERM a while before the limit
//! (`--signal=B:TERM@<grace>`); `cascade` then checkpoints every running unit at its next
//! safe point and exits with 143 ([`crate::run::interrupt`]). With `--requeue` the task also asks
//! Slurm to requeue itself when it was stopped that way.
//!
//! Paths in the scripts are absolute (the run directory must be on a file system the compute
//! nodes share); the `cascade` binary is the one that wrote them.
//!
//! # What may go into the scripts
//!
//! Nothing the user typed reaches a script unchecked: every value is checked against Slurm's
//! own grammar ([`check`]) before the run directory is made or anything is written, and a
//! value that does not fit is refused in one line naming the flag and the expected form.
//!
//! - `--time`: one of sbatch's forms `minutes`, `minutes:seconds`, `hours:minutes:seconds`,
//!   `days-hours`, `days-hours:minutes`, `days-hours:minutes:seconds` (digits only; a field
//!   after the first is below 60, hours after `days-` below 24; at most 24855 days, Slurm's
//!   32-bit count of seconds), or `UNLIMITED` / `INFINITE` (any case). `0` is Slurm's "no
//!   time limit" and is accepted as such.
//! - `--mem`: a whole number with an optional unit `K`, `M` (the default), `G` or `T` (either
//!   case), e.g. `4G` or `500`; `0` is accepted and means, as for Slurm, all the memory of
//!   the node.
//! - `--partition`: one name or a comma-separated list, `--account`: one name; a name is
//!   `[A-Za-z0-9_.-]+`.
//! - `--extra-sbatch`: one long option per flag, `--name` or `--name=value`, the name
//!   `[a-z][a-z0-9-]*`, the value printable ASCII without whitespace, quotes, `\` or `#`
//!   (the characters sbatch's own `#SBATCH` parser treats specially). Options `cascade`
//!   writes itself (`--array`, `--job-name`, `--ntasks`, `--output`, `--open-mode`,
//!   `--signal`, `--wrap`) or has a flag for (`--time`, `--mem`, `--partition`, `--account`,
//!   `--cpus-per-task`, `--requeue`) are refused, as is any abbreviation of one (sbatch, like
//!   getopt, accepts unambiguous abbreviations).
//! - `--shards`: 1 to the grid's units; `--max-parallel`: 1 to 4,000,001 (Slurm's largest
//!   `MaxArraySize`); `--cpus-per-task`: 1 to 1024; `--grace`: 0 to 65535 seconds (the range
//!   of `--signal`'s `@time`), and below the time limit when `--time` sets one.
//! - Any control character (newline, carriage return, tab, NUL, escape, … anything
//!   [`char::is_control`]) in any value, or in the run directory's or the binary's path, is
//!   refused, as is a path that is not UTF-8. The run directory's path may not hold `\`
//!   either: Slurm reads a backslash in `--output` as "do not expand `%A`, `%a`, `%j`".
//!
//! In the shell part of the scripts every path is single-quoted (`'` as `'\''`), so a run
//! directory whose name holds `$(…)`, backticks, quotes, spaces, `;` or `&&` is only a name;
//! so are the `sbatch …` commands `cascade submit --dry-run` prints. The `#SBATCH` lines are
//! comments to the shell and, once control characters are refused, cannot end early; sbatch
//! itself splits them into words with its own rules (quotes group, `\` escapes, an unquoted
//! `#` starts a comment), so the log paths of `--output` are written double-quoted for that
//! parser (`"` as `\"`) with `%` doubled (Slurm's filename patterns), and every other value
//! on those lines is one of the checked forms above, which hold none of those characters.
//! (Checked against Slurm 22.05, `tests/slurm.rs`: a run directory whose name holds all of
//! these, `#` and `%` too, gets its logs in `<run>/slurm/` with `%A`, `%a` and `%j` expanded,
//! and nothing in the name runs.) The config file's path goes into no script (the tasks read
//! `<run>/config.toml`); `cascade submit` refuses control characters in it all the same, so
//! that every message stays one line.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::error::{Error, Result};
use crate::experiment::ExperimentConfig;
use crate::run;

/// What to ask Slurm for (the `sbatch` options of `cascade submit`).
#[derive(Debug, Clone, Default)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (Slurm's format, e.g. `04:00:00`).
    pub time: Option<String>,
    /// `--cpus-per-task` (and `--threads` of each task); default 1: one core per unit.
    pub cpus_per_task: usize,
    /// `--mem` (Slurm's format, e.g. `4G`).
    pub mem: Option<String>,
    /// The array throttle `%K`: at most this many tasks at once.
    pub max_parallel: Option<usize>,
    /// `--account`.
    pub account: Option<String>,
    /// Further `#SBATCH` lines, verbatim (e.g. `--qos=low`).
    pub extra: Vec<String>,
    /// Array tasks (shards); default one per unit.
    pub shards: Option<usize>,
    /// Seconds before the time limit at which Slurm sends SIGTERM.
    pub grace_seconds: u64,
    /// Requeue a task that stopped on SIGTERM (preemption, time limit).
    pub requeue: bool,
    /// Write the scripts, submit nothing.
    pub dry_run: bool,
}

/// One submitted (or, with `dry_run`, prepared) grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Submitted {
    /// The run directory.
    pub root: PathBuf,
    /// The array script.
    pub array_script: PathBuf,
    /// The plot script.
    pub plot_script: PathBuf,
    /// Array tasks.
    pub shards: usize,
    /// The array's and the plot job's ids (`None` with `dry_run`).
    pub job_ids: Option<(String, String)>,
}

/// Make or join `cfg`'s run directory under `out`, write its scripts, and (unless `dry_run`)
/// submit the array and the plot job. Everything is [`check`]ed first: a refused value or
/// path leaves the file system as it was.
pub fn submit(cfg: &ExperimentConfig, out: &Path, opts: &SlurmOptions) -> Result<Submitted> {
    let Plan { root, exe, shards } = plan(cfg, out, opts)?;
    if !opts.dry_run {
        which("sbatch")?;
    }
    run::prepare(cfg, out)?;
    let dir = root.join("slurm");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let array_script = dir.join("array.sbatch");
    let plot_script = dir.join("plot.sbatch");
    crate::run::rundir::write_atomic(
        &array_script,
        array_sbatch(&cfg.name, &exe, &root, shards, opts).as_bytes(),
    )?;
    crate::run::rundir::write_atomic(
        &plot_script,
        plot_sbatch(&cfg.name, &exe, &root, opts).as_bytes(),
    )?;
    let job_ids = if opts.dry_run {
        None
    } else {
        let array = sbatch(&array_script, &[])?;
        let plot = sbatch(&plot_script, &[format!("--dependency=afterok:{array}")])?;
        Some((array, plot))
    };
    Ok(Submitted {
        root,
        array_script,
        plot_script,
        shards,
        job_ids,
    })
}

/// Check `opts`, and the paths that would go into the scripts of `cfg` under `out`, against
/// what Slurm accepts and the scripts can carry (the module docs list the forms), without
/// touching the file system. The error is the first problem, in one line naming its flag
/// (or path) and the expected form.
pub fn check(cfg: &ExperimentConfig, out: &Path, opts: &SlurmOptions) -> Result<()> {
    plan(cfg, out, opts).map(|_| ())
}

/// What [`check`] found: where the scripts go and what they run.
struct Plan {
    /// The run directory, absolute.
    root: PathBuf,
    /// The `cascade` binary the scripts run.
    exe: PathBuf,
    /// Array tasks.
    shards: usize,
}

/// [`check`], keeping what it found.
fn plan(cfg: &ExperimentConfig, out: &Path, opts: &SlurmOptions) -> Result<Plan> {
    check_options(opts)?;
    let units = cfg
        .grid()
        .map(|g| g.agents.len() * cfg.seeds.len())
        .ok_or_else(|| {
            cli(
                "--slurm",
                format!(
                    "'{}' has no agent × seed grid to spread over a job array (run it \
                     locally: it takes seconds)",
                    cfg.name
                ),
            )
        })?;
    let shards = opts.shards.unwrap_or(units);
    if shards == 0 || shards > units {
        return Err(cli(
            "--shards",
            format!("expected 1 to {units} (the grid's units), got {shards}"),
        ));
    }
    // The config's own check allows no more than this; a library caller may not have run it.
    if cfg.name.is_empty() || !cfg.name.chars().all(is_name_char) {
        return Err(Error::config(
            "<config>",
            "name",
            format!(
                "expected letters, digits, '_', '.' and '-' (it names the Slurm jobs), got {:?}",
                cfg.name
            ),
        ));
    }
    let root = out.join(&cfg.name);
    let root = std::path::absolute(&root).map_err(|e| {
        cli(
            "--out",
            format!("{:?}: no absolute path: {e}", root.display()),
        )
    })?;
    let text = script_path("the run directory", &root).map_err(|m| cli("--out", m))?;
    if text.contains('\\') {
        return Err(cli(
            "--out",
            format!(
                "the run directory {text:?} holds a '\\', which Slurm reads in --output as \
                 \"do not expand %A, %a, %j\": choose a path without one"
            ),
        ));
    }
    let exe = std::env::current_exe().map_err(|e| Error::Run(format!("cascade's path: {e}")))?;
    script_path("cascade's own path", &exe)
        .map_err(|m| Error::Run(format!("{m}: the job scripts run cascade by that path")))?;
    Ok(Plan { root, exe, shards })
}

/// A command-line error of `flag`.
fn cli(flag: &str, message: impl Into<String>) -> Error {
    Error::config("<command line>", flag, message)
}

/// A character of a Slurm partition or account name (and of an experiment's name).
fn is_name_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || "_.-".contains(c)
}

/// The sbatch forms of `--time`, for messages.
const TIME_FORMS: &str = "minutes, minutes:seconds, hours:minutes:seconds, days-hours, \
                          days-hours:minutes or days-hours:minutes:seconds (e.g. 90, 04:00:00, \
                          2-12), or UNLIMITED";

/// The largest `MaxArraySize` Slurm allows: no array has more tasks, so no throttle need be
/// larger.
const MAX_ARRAY_SIZE: usize = 4_000_001;

/// The largest `@time` of sbatch's `--signal`, in seconds.
const MAX_SIGNAL_SECONDS: u64 = 65_535;

/// Every value of `opts` against Slurm's grammar and the scripts' limits.
fn check_options(opts: &SlurmOptions) -> Result<()> {
    let texts = [
        ("--partition", &opts.partition),
        ("--time", &opts.time),
        ("--mem", &opts.mem),
        ("--account", &opts.account),
    ];
    let extra = opts.extra.iter().map(|e| ("--extra-sbatch", e));
    for (flag, value) in texts
        .iter()
        .filter_map(|(f, v)| v.as_ref().map(|v| (*f, v)))
        .chain(extra)
    {
        if let Some(c) = value.chars().find(|c| c.is_control()) {
            return Err(cli(flag, control_message(value, c)));
        }
    }
    if let Some(p) = &opts.partition
        && (p.is_empty()
            || !p
                .split(',')
                .all(|n| !n.is_empty() && n.chars().all(is_name_char)))
    {
        return Err(cli(
            "--partition",
            format!(
                "expected a partition name or a comma-separated list of them, of letters, \
                 digits, '_', '.' and '-', got {p:?}"
            ),
        ));
    }
    if let Some(a) = &opts.account
        && (a.is_empty() || !a.chars().all(is_name_char))
    {
        return Err(cli(
            "--account",
            format!("expected an account name of letters, digits, '_', '.' and '-', got {a:?}"),
        ));
    }
    let limit = match &opts.time {
        Some(t) => time_limit(t).map_err(|m| cli("--time", m))?,
        None => None,
    };
    if let Some(m) = &opts.mem {
        mem_mib(m).map_err(|m| cli("--mem", m))?;
    }
    for e in &opts.extra {
        extra_option(e).map_err(|m| cli("--extra-sbatch", m))?;
    }
    if opts.cpus_per_task == 0 || opts.cpus_per_task > 1024 {
        return Err(cli(
            "--cpus-per-task",
            format!("expected 1 to 1024, got {}", opts.cpus_per_task),
        ));
    }
    if let Some(k) = opts.max_parallel
        && !(1..=MAX_ARRAY_SIZE).contains(&k)
    {
        return Err(cli(
            "--max-parallel",
            format!(
                "expected 1 to {MAX_ARRAY_SIZE} (array tasks at once; Slurm's largest \
                 MaxArraySize), got {k}"
            ),
        ));
    }
    if opts.shards == Some(0) {
        return Err(cli(
            "--shards",
            "expected 1 or more array tasks (at most the grid's units), got 0",
        ));
    }
    let grace = opts.grace_seconds;
    if grace > MAX_SIGNAL_SECONDS {
        return Err(cli(
            "--grace",
            format!(
                "expected 0 to {MAX_SIGNAL_SECONDS} seconds (the range of sbatch \
                 --signal=…@seconds), got {grace}"
            ),
        ));
    }
    if let (Some(limit), Some(t)) = (limit, &opts.time)
        && grace >= limit
    {
        return Err(cli(
            "--grace",
            format!(
                "expected fewer seconds than the time limit (--time {t} is {limit} s), got \
                 {grace}: lower --grace or raise --time"
            ),
        ));
    }
    Ok(())
}

/// The one-line message for `value` holding the control character `c`.
fn control_message(value: &str, c: char) -> String {
    format!(
        "{value:?} holds the control character U+{:04X}, which no value written into a job \
         script may hold",
        c as u32
    )
}

/// `path` as UTF-8 text without control characters (it goes into a job script), or the
/// message saying why not; `what` names it.
fn script_path<'a>(what: &str, path: &'a Path) -> std::result::Result<&'a str, String> {
    let text = path.to_str().ok_or_else(|| {
        format!(
            "{what} {:?} is not UTF-8, which a job script cannot name exactly",
            path.display()
        )
    })?;
    if let Some(c) = text.chars().find(|c| c.is_control()) {
        return Err(format!(
            "{what} {text:?} holds the control character U+{:04X}, which no path written into \
             a job script may hold",
            c as u32
        ));
    }
    Ok(text)
}

/// `--time` in seconds, `None` for no limit (`UNLIMITED`, `INFINITE` or `0`), in one of
/// sbatch's forms ([`TIME_FORMS`]); the message says what is wrong.
fn time_limit(text: &str) -> std::result::Result<Option<u64>, String> {
    if text.eq_ignore_ascii_case("UNLIMITED") || text.eq_ignore_ascii_case("INFINITE") {
        return Ok(None);
    }
    let bad = || format!("expected {TIME_FORMS}; got {text:?}");
    // Digits only (no sign, no spaces), and few enough that the sum cannot overflow.
    let number = |f: &str| -> Option<u64> {
        if (1..=9).contains(&f.len()) && f.bytes().all(|b| b.is_ascii_digit()) {
            f.parse().ok()
        } else {
            None
        }
    };
    let (days, rest) = match text.split_once('-') {
        Some((d, rest)) => (Some(number(d).ok_or_else(bad)?), rest),
        None => (None, text),
    };
    let fields = rest
        .split(':')
        .map(number)
        .collect::<Option<Vec<u64>>>()
        .ok_or_else(bad)?;
    let below = |value: u64, bound: u64, what: &str| {
        if value < bound {
            Ok(value)
        } else {
            Err(format!(
                "{what} must be 0 to {} in {text:?}; expected {TIME_FORMS}",
                bound - 1
            ))
        }
    };
    let seconds = match (days, fields.as_slice()) {
        (None, [m]) => m * 60,
        (None, [m, s]) => m * 60 + below(*s, 60, "seconds")?,
        (None, [h, m, s]) => h * 3600 + below(*m, 60, "minutes")? * 60 + below(*s, 60, "seconds")?,
        (Some(d), [h]) => d * 86_400 + below(*h, 24, "hours")? * 3600,
        (Some(d), [h, m]) => {
            d * 86_400 + below(*h, 24, "hours")? * 3600 + below(*m, 60, "minutes")? * 60
        }
        (Some(d), [h, m, s]) => {
            d * 86_400
                + below(*h, 24, "hours")? * 3600
                + below(*m, 60, "minutes")? * 60
                + below(*s, 60, "seconds")?
        }
        _ => return Err(bad()),
    };
    // Slurm counts a time limit's seconds in a signed 32-bit integer.
    if seconds > i32::MAX as u64 {
        return Err(format!(
            "{text:?} is longer than Slurm's longest time limit, 24855-03:14:07; expected \
             {TIME_FORMS}"
        ));
    }
    Ok((seconds > 0).then_some(seconds))
}

/// `--mem` in MiB (`0`: all the node's memory, as for Slurm): a whole number with an optional
/// unit `K`, `M`, `G` or `T` (either case; default `M`); the message says what is wrong.
fn mem_mib(text: &str) -> std::result::Result<u64, String> {
    let expected = || {
        format!(
            "expected a whole number of megabytes with an optional unit K, M, G or T (e.g. \
             4G, 500M, 2048; 0 means all the node's memory), got {text:?}"
        )
    };
    let (digits, unit) = match text.char_indices().last() {
        Some((i, c)) if c.is_ascii_alphabetic() => (&text[..i], Some(c.to_ascii_uppercase())),
        _ => (text, None),
    };
    if digits.is_empty() || digits.len() > 19 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(expected());
    }
    let n: u128 = digits.parse().map_err(|_| expected())?;
    let mib = match unit {
        None | Some('M') => n,
        Some('K') => n.div_ceil(1024),
        Some('G') => n * 1024,
        Some('T') => n * 1024 * 1024,
        Some(_) => return Err(expected()),
    };
    // Slurm keeps the amount in 63 bits (the 64th flags memory per CPU).
    u64::try_from(mib)
        .ok()
        .filter(|m| *m < 1 << 63)
        .ok_or_else(|| {
            format!(
                "{text:?} is more memory than Slurm can count; {}",
                expected()
            )
        })
}

/// Options of `--extra-sbatch` that `cascade` writes itself or has a flag for, with what to
/// do instead.
const RESERVED: &[(&str, &str)] = &[
    (
        "array",
        "cascade writes it (use --shards and --max-parallel)",
    ),
    ("job-name", "cascade writes it (cascade-<name>)"),
    ("ntasks", "cascade writes it (one task per array task)"),
    ("output", "cascade writes it (<run>/slurm/)"),
    ("open-mode", "cascade writes it (append)"),
    ("signal", "cascade writes it (use --grace)"),
    ("wrap", "the script is the job"),
    ("time", "use --time"),
    ("mem", "use --mem"),
    ("partition", "use --partition"),
    ("account", "use --account"),
    ("cpus-per-task", "use --cpus-per-task"),
    ("requeue", "use --requeue"),
];

/// One `--extra-sbatch` value: `--name` or `--name=value`, the name `[a-z][a-z0-9-]*`, the
/// value printable ASCII without whitespace, quotes, `\` or `#`, and not one of (or an
/// abbreviation of) the [`RESERVED`] options; the message says what is wrong.
fn extra_option(text: &str) -> std::result::Result<(), String> {
    let expected = || {
        format!(
            "expected one long sbatch option, --name or --name=value (e.g. --qos=low; one per \
             --extra-sbatch), got {text:?}"
        )
    };
    let body = text.strip_prefix("--").ok_or_else(expected)?;
    let (name, value) = match body.split_once('=') {
        Some((n, v)) => (n, Some(v)),
        None => (body, None),
    };
    let mut chars = name.chars();
    if !chars.next().is_some_and(|c| c.is_ascii_lowercase())
        || !chars.all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
    {
        return Err(expected());
    }
    if let Some(v) = value
        && (v.is_empty()
            || !v
                .chars()
                .all(|c| c.is_ascii_graphic() && !"\"'\\#".contains(c)))
    {
        return Err(format!(
            "the value of {text:?} must be printable ASCII without whitespace, quotes, '\\' \
             or '#' (what sbatch's #SBATCH parser would split or drop), and not empty"
        ));
    }
    if let Some((full, instead)) = RESERVED.iter().find(|(full, _)| full.starts_with(name)) {
        return Err(format!(
            "{text:?} is or abbreviates --{full} (sbatch takes abbreviations): {instead}"
        ));
    }
    Ok(())
}

/// `s` as one shell word: as it is when it holds only safe characters, else single-quoted
/// (for the commands `--list-jobs` prints).
pub fn quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=,:%+@".contains(c))
    {
        s.to_string()
    } else {
        shell_quote(s)
    }
}

/// `s` single-quoted for a POSIX shell, every `'` as `'\''`: one word, nothing in it
/// expanded (for the job scripts and the `sbatch` commands `submit` prints).
pub fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// The `--output` value of a log file `file` (a Slurm filename pattern, e.g.
/// `array_%A_%a.out`) in `<root>/slurm/`, as one word of sbatch's `#SBATCH` parser:
/// double-quoted with `"` escaped, `%` of the root doubled so that only `file`'s patterns
/// expand. `root` holds no `\` and no control character ([`check`]).
fn output_path(root: &Path, file: &str) -> String {
    let root = root.to_string_lossy();
    debug_assert!(!root.contains('\\') && !root.chars().any(char::is_control));
    format!(
        "\"{}/slurm/{file}\"",
        root.replace('%', "%%").replace('"', "\\\"")
    )
}

/// The `#SBATCH` lines both scripts share.
fn common_lines(opts: &SlurmOptions) -> String {
    let mut out = String::new();
    let mut line = |l: String| {
        out.push_str("#SBATCH ");
        out.push_str(&l);
        out.push('\n');
    };
    if let Some(p) = &opts.partition {
        line(format!("--partition={p}"));
    }
    if let Some(a) = &opts.account {
        line(format!("--account={a}"));
    }
    for e in &opts.extra {
        line(e.clone());
    }
    out
}

/// The array script: task `$SLURM_ARRAY_TASK_ID` of `shards` resumes its slice of the grid.
fn array_sbatch(name: &str, exe: &Path, root: &Path, shards: usize, opts: &SlurmOptions) -> String {
    let throttle = opts
        .max_parallel
        .map(|k| format!("%{k}"))
        .unwrap_or_default();
    let mut s = format!(
        "#!/bin/bash\n\
         # cascade-rl: the grid of '{name}' as a job array, one task per shard ({shards} in all).\n\
         # Task i runs `cascade resume <run> --shard i/{shards}`: it continues its units from their\n\
         # checkpoints and skips finished ones, so resubmitting this script resumes the grid.\n\
         # SIGTERM (preemption, or --signal before the time limit) makes each unit checkpoint and\n\
         # the task exit with 143. Edit freely; `cascade submit` rewrites it.\n\
         #SBATCH --job-name=cascade-{name}\n\
         #SBATCH --array=0-{last}{throttle}\n\
         #SBATCH --ntasks=1\n\
         #SBATCH --cpus-per-task={cpus}\n\
         #SBATCH --output={out}\n\
         #SBATCH --open-mode=append\n\
         #SBATCH --signal=B:TERM@{grace}\n",
        last = shards - 1,
        cpus = opts.cpus_per_task,
        out = output_path(root, "array_%A_%a.out"),
        grace = opts.grace_seconds,
    );
    if let Some(t) = &opts.time {
        s.push_str(&format!("#SBATCH --time={t}\n"));
    }
    if let Some(m) = &opts.mem {
        s.push_str(&format!("#SBATCH --mem={m}\n"));
    }
    if opts.requeue {
        s.push_str("#SBATCH --requeue\n");
    }
    s.push_str(&common_lines(opts));
    s.push_str(&format!(
        "\nset -u\n\
         # In the background, so that the batch shell can pass Slurm's signal on.\n\
         {exe} resume {root} --shard \"$SLURM_ARRAY_TASK_ID/{shards}\" \\\n    \
         --threads \"${{SLURM_CPUS_PER_TASK:-{cpus}}}\" --quiet &\n\
         child=$!\n\
         trap 'kill -TERM \"$child\" 2>/dev/null' TERM\n\
         trap 'kill -INT \"$child\" 2>/dev/null' INT\n\
         # `wait` returns early when a trapped signal arrives: wait until the child has ended.\n\
         while true; do\n    \
         wait \"$child\"; status=$?\n    \
         kill -0 \"$child\" 2>/dev/null || break\n\
         done\n",
        exe = shell_quote(&exe.to_string_lossy()),
        root = shell_quote(&root.to_string_lossy()),
        cpus = opts.cpus_per_task,
    ));
    if opts.requeue {
        s.push_str(
            "# Stopped by SIGTERM after checkpointing: back into the queue.\n\
             if [ \"$status\" -eq 143 ]; then\n    \
             scontrol requeue \"${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}\"\n\
             fi\n",
        );
    }
    s.push_str("exit \"$status\"\n");
    s
}

/// The plot script, run once every array task has succeeded.
fn plot_sbatch(name: &str, exe: &Path, root: &Path, opts: &SlurmOptions) -> String {
    let mut s = format!(
        "#!/bin/bash\n\
         # cascade-rl: the figures and summary.json of '{name}', once the array has succeeded\n\
         # (`cascade submit` passes --dependency=afterok:<array job id>).\n\
         #SBATCH --job-name=cascade-{name}-plot\n\
         #SBATCH --ntasks=1\n\
         #SBATCH --cpus-per-task=1\n\
         #SBATCH --output={out}\n",
        out = output_path(root, "plot_%j.out"),
    );
    s.push_str(&common_lines(opts));
    s.push_str(&format!(
        "\nexec {} plot {}\n",
        shell_quote(&exe.to_string_lossy()),
        shell_quote(&root.to_string_lossy())
    ));
    s
}

/// Fail with one line unless `program` is on the `PATH`.
fn which(program: &str) -> Result<PathBuf> {
    std::env::var_os("PATH")
        .iter()
        .flat_map(std::env::split_paths)
        .map(|d| d.join(program))
        .find(|p| p.is_file())
        .ok_or_else(|| {
            Error::Run(format!(
                "{program}: not found on PATH (is this a Slurm login node?); --dry-run writes \
                 the scripts without submitting them"
            ))
        })
}

/// Submit `script` with `extra` options; the job id (`sbatch --parsable`). A rejection is
/// one line with Slurm's own message.
fn sbatch(script: &Path, extra: &[String]) -> Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(extra)
        .arg(script)
        .output()
        .map_err(|e| Error::Run(format!("sbatch: {e}")))?;
    let said = |b: &[u8]| {
        String::from_utf8_lossy(b)
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ")
    };
    if !out.status.success() {
        return Err(Error::Run(format!(
            "sbatch rejected {}: {}",
            script.display(),
            said(&out.stderr)
        )));
    }
    // `--parsable` prints `<id>` or `<id>;<cluster>`.
    let id = said(&out.stdout);
    let id = id.split(';').next().unwrap_or_default().to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(Error::Run(format!(
            "sbatch {}: expected a job id, got '{id}'",
            script.display()
        )));
    }
    Ok(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> SlurmOptions {
        SlurmOptions {
            cpus_per_task: 1,
            grace_seconds: 120,
            ..Default::default()
        }
    }

    #[test]
    fn the_array_script_resumes_one_shard_per_task_and_passes_signals_on() {
        let mut o = opts();
        o.max_parallel = Some(4);
        o.time = Some("01:00:00".into());
        o.partition = Some("short".into());
        o.extra = vec!["--qos=low".into()];
        o.requeue = true;
        let s = array_sbatch(
            "fig3_2",
            Path::new("/opt/cascade"),
            Path::new("/shared/runs/fig3_2"),
            6,
            &o,
        );
        for want in [
            "#SBATCH --array=0-5%4\n",
            "#SBATCH --cpus-per-task=1\n",
            "#SBATCH --signal=B:TERM@120\n",
            "#SBATCH --time=01:00:00\n",
            "#SBATCH --partition=short\n",
            "#SBATCH --qos=low\n",
            "#SBATCH --requeue\n",
            "#SBATCH --output=\"/shared/runs/fig3_2/slurm/array_%A_%a.out\"\n",
            "'/opt/cascade' resume '/shared/runs/fig3_2' --shard \"$SLURM_ARRAY_TASK_ID/6\"",
            "trap 'kill -TERM \"$child\" 2>/dev/null' TERM",
            "scontrol requeue",
        ] {
            assert!(s.contains(want), "{want:?} not in:\n{s}");
        }
        let plain = array_sbatch("x", Path::new("/c"), Path::new("/r"), 1, &opts());
        assert!(
            plain.contains("--array=0-0\n") && !plain.contains("requeue"),
            "{plain}"
        );
        let p = plot_sbatch("x", Path::new("/c"), Path::new("/r x"), &opts());
        assert!(p.contains("exec '/c' plot '/r x'\n"), "{p}");
        assert!(
            p.contains("#SBATCH --output=\"/r x/slurm/plot_%j.out\"\n"),
            "{p}"
        );
    }

    /// The words sbatch makes of what follows `#SBATCH` on a line (`_get_argument` of
    /// Slurm's `src/sbatch/opt.c`): whitespace separates, `'` or `"` quote, `\` escapes the
    /// next character (inside quotes too), an unquoted `#` ends the line.
    fn sbatch_words(line: &str) -> Vec<String> {
        let (mut words, mut word, mut have) = (Vec::new(), String::new(), false);
        let (mut quote, mut escape) = (None, false);
        for c in line.chars() {
            if escape {
                escape = false;
            } else if c == '\\' {
                escape = true;
                have = true;
                continue;
            } else if let Some(q) = quote {
                if c == q {
                    quote = None;
                    continue;
                }
            } else if c == '"' || c == '\'' {
                quote = Some(c);
                have = true;
                continue;
            } else if c == '#' {
                break;
            } else if c.is_whitespace() {
                if have {
                    words.push(std::mem::take(&mut word));
                    have = false;
                }
                continue;
            }
            word.push(c);
            have = true;
        }
        assert!(quote.is_none(), "unmatched quote in {line:?}");
        if have {
            words.push(word);
        }
        words
    }

    #[test]
    fn hostile_paths_stay_one_word_for_the_shell_and_for_sbatch() {
        let root = Path::new("/tmp/a $(touch P1) `touch P2` 'q' \"d\" ;x&&y #c 100%x");
        let exe = Path::new("/opt/it's here/cascade");
        let mut o = opts();
        o.requeue = true;
        for script in [
            array_sbatch("n", exe, root, 2, &o),
            plot_sbatch("n", exe, root, &o),
        ] {
            let mut outputs = 0;
            for line in script.lines() {
                if let Some(rest) = line.strip_prefix("#SBATCH") {
                    let words = sbatch_words(rest);
                    assert_eq!(words.len(), 1, "{line:?} is not one sbatch word: {words:?}");
                    if let Some(path) = words[0].strip_prefix("--output=") {
                        outputs += 1;
                        // Slurm's filename pattern: `%%` is one `%`, the log's own patterns stay.
                        let dir = path.rsplit_once("/slurm/").unwrap().0.replace("%%", "%");
                        assert_eq!(Path::new(&dir), root, "{line}");
                    }
                }
            }
            assert_eq!(outputs, 1, "{script}");
            let quoted_root = "'/tmp/a $(touch P1) `touch P2` '\\''q'\\'' \"d\" ;x&&y #c 100%x'";
            assert!(script.contains(quoted_root), "{script}");
            assert!(script.contains("'/opt/it'\\''s here/cascade'"), "{script}");
        }
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
        assert_eq!(shell_quote(""), "''");
    }

    #[test]
    fn time_limits_take_every_sbatch_form_and_nothing_else() {
        let ok = [
            ("90", Some(5400)),
            ("1:30", Some(90)),
            ("04:00:00", Some(14_400)),
            ("48:00:00", Some(172_800)),
            ("2-12", Some(216_000)),
            ("2-12:30", Some(217_800)),
            ("2-12:30:15", Some(217_815)),
            ("0", None),
            ("00:00:00", None),
            ("UNLIMITED", None),
            ("infinite", None),
            ("24855-03:14:07", Some(i32::MAX as u64)),
        ];
        for (text, want) in ok {
            assert_eq!(time_limit(text), Ok(want), "{text}");
        }
        for text in [
            "",
            "garbage",
            "+5",
            "-1",
            " 5",
            "5 ",
            "1:75:00",
            "1:2:60",
            "90:60",
            "1-24",
            "1-2:60",
            "1-2:3:60",
            "1:2:3:4",
            "1-2-3",
            "1-",
            "-5",
            "1::2",
            "1:",
            "1.5",
            "4h",
            "0x10",
            "1234567890",
            "24855-03:14:08",
            "99999-0",
        ] {
            let err = time_limit(text).expect_err(text);
            assert!(
                err.contains("expected") && err.contains("days-hours"),
                "{err}"
            );
        }
    }

    #[test]
    fn memory_takes_a_whole_number_with_an_optional_unit() {
        for (text, mib) in [
            ("0", 0),
            ("500", 500),
            ("500M", 500),
            ("4G", 4096),
            ("4g", 4096),
            ("1T", 1 << 20),
            ("1024K", 1),
            ("1k", 1),
        ] {
            assert_eq!(mem_mib(text), Ok(mib), "{text}");
        }
        for text in [
            "",
            "lots",
            "G",
            "4GB",
            "4 G",
            " 4G",
            "-1",
            "+4",
            "4.5G",
            "4P",
            "4é",
            "99999999999999999999",
            "9999999999999999T",
        ] {
            let err = mem_mib(text).expect_err(text);
            assert!(err.contains("K, M, G or T"), "{err}");
        }
    }

    #[test]
    fn extra_options_are_single_long_options_that_cascade_does_not_write() {
        for text in [
            "--qos=low",
            "--exclusive",
            "--gres=gpu:1",
            "--mail-user=me@example.org",
            "--mail-type=END,FAIL",
            "--constraint=a&b|c",
            "--nodelist=n[01-04]",
            "--mem-per-cpu=2G",
            "--time-min=10",
            "--no-requeue",
            "--export=ALL,X=1",
        ] {
            assert_eq!(extra_option(text), Ok(()), "{text}");
        }
        for (text, says) in [
            ("qos=low", "--name=value"),
            ("-q low", "--name=value"),
            ("--", "--name=value"),
            ("--Qos=low", "--name=value"),
            ("--qos low", "--name=value"),
            ("--1x", "--name=value"),
            ("--qos=", "printable ASCII"),
            ("--qos=low --mem=1", "printable ASCII"),
            ("--comment=\"a\"", "printable ASCII"),
            ("--comment='a'", "printable ASCII"),
            ("--comment=a\\b", "printable ASCII"),
            ("--comment=a#b", "printable ASCII"),
            ("--comment=é", "printable ASCII"),
            ("--time=1", "use --time"),
            ("--mem=4G", "use --mem"),
            ("--array=0-3", "--shards"),
            ("--arr=0-3", "--array"),
            ("--out=/x", "--output"),
            ("--signal=TERM@5", "--grace"),
            ("--wrap=true", "--wrap"),
            ("--job-name=x", "--job-name"),
            ("--requeue", "use --requeue"),
        ] {
            let err = extra_option(text).expect_err(text);
            assert!(err.contains(says), "{text}: {err}");
        }
    }

    #[test]
    fn every_value_is_checked_and_control_characters_are_named() {
        let refused = |o: SlurmOptions, flag: &str, says: &str| {
            let e = check_options(&o).expect_err(says).to_string();
            assert!(e.contains(flag) && e.contains(says), "{e}");
            assert_eq!(e.lines().count(), 1, "{e}");
        };
        let with = |f: &dyn Fn(&mut SlurmOptions)| {
            let mut o = opts();
            f(&mut o);
            o
        };
        assert!(check_options(&opts()).is_ok());
        for c in ['\n', '\r', '\t', '\0', '\u{1b}', '\u{7f}', '\u{85}'] {
            let v = format!("a{c}b");
            let code = format!("U+{:04X}", c as u32);
            refused(with(&|o| o.time = Some(v.clone())), "--time", &code);
            refused(with(&|o| o.mem = Some(v.clone())), "--mem", &code);
            refused(
                with(&|o| o.partition = Some(v.clone())),
                "--partition",
                &code,
            );
            refused(with(&|o| o.account = Some(v.clone())), "--account", &code);
            refused(
                with(&|o| o.extra = vec!["--qos=low".into(), format!("--qos={v}")]),
                "--extra-sbatch",
                &code,
            );
        }
        refused(
            with(&|o| o.partition = Some("a b".into())),
            "--partition",
            "comma",
        );
        refused(
            with(&|o| o.partition = Some("a,".into())),
            "--partition",
            "comma",
        );
        refused(
            with(&|o| o.partition = Some(String::new())),
            "--partition",
            "comma",
        );
        assert!(check_options(&with(&|o| o.partition = Some("short,long-2".into()))).is_ok());
        refused(
            with(&|o| o.account = Some("a,b".into())),
            "--account",
            "letters",
        );
        refused(
            with(&|o| o.account = Some("$(x)".into())),
            "--account",
            "letters",
        );
        refused(
            with(&|o| o.max_parallel = Some(0)),
            "--max-parallel",
            "1 to",
        );
        refused(
            with(&|o| o.max_parallel = Some(MAX_ARRAY_SIZE + 1)),
            "--max-parallel",
            "1 to",
        );
        refused(with(&|o| o.shards = Some(0)), "--shards", "got 0");
        refused(
            with(&|o| o.cpus_per_task = 0),
            "--cpus-per-task",
            "1 to 1024",
        );
        refused(
            with(&|o| o.grace_seconds = u64::MAX),
            "--grace",
            "0 to 65535",
        );
        refused(with(&|o| o.grace_seconds = 65_536), "--grace", "0 to 65535");
        assert!(check_options(&with(&|o| o.grace_seconds = 65_535)).is_ok());
        let timed = |t: &str, g: u64| {
            with(&|o| {
                o.time = Some(t.into());
                o.grace_seconds = g;
            })
        };
        refused(timed("2", 120), "--grace", "time limit");
        refused(timed("1:00:00", 3600), "--grace", "time limit");
        assert!(check_options(&timed("1:00:00", 3599)).is_ok());
        assert!(check_options(&timed("UNLIMITED", 65_535)).is_ok());
        assert!(check_options(&timed("0", 600)).is_ok());
        refused(timed("garbage", 120), "--time", "days-hours");
    }

    #[test]
    fn paths_with_control_characters_or_not_utf8_are_refused() {
        assert_eq!(script_path("p", Path::new("/a b/'c'")), Ok("/a b/'c'"));
        let e = script_path("the run directory", Path::new("/a\nb")).unwrap_err();
        assert!(e.contains("U+000A") && !e.contains('\n'), "{e}");
        #[cfg(unix)]
        {
            use std::os::unix::ffi::OsStrExt;
            let p = Path::new(std::ffi::OsStr::from_bytes(b"/a\xffb"));
            assert!(script_path("p", p).unwrap_err().contains("UTF-8"));
        }
    }
}
