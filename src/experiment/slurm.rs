//! `cascade submit … --slurm`: an experiment's grid as a Slurm job array, one array task per
//! shard, plus a plot job that waits for the whole array (`--dependency=afterok`).
//!
//! `submit` first makes (or joins) the run directory, exactly as `cascade run` would — a
//! directory holding a run of a *different* config is refused — and writes two ordinary
//! sbatch scripts into `<run>/slurm/`, which a user can read, edit and submit by hand:
//!
//! - `array.sbatch`: task `i` of `n` runs `cascade resume <run> --shard i/n` (one unit per
//!   task by default), so a task resubmitted after preemption or a time limit continues its
//!   units from their checkpoints and skips finished ones — resubmitting the same grid with
//!   `submit` does the same for every task;
//! - `plot.sbatch`: `cascade plot <run>`, submitted with `--dependency=afterok:<array job>`.
//!
//! Preemption and time limits: the array asks Slurm for SIGTERM a while before the limit
//! (`--signal=B:TERM@<grace>`); `cascade` then checkpoints every running unit at its next
//! safe point and exits with 143 ([`super::interrupt`]). With `--requeue` the task also asks
//! Slurm to requeue itself when it was stopped that way.
//!
//! Paths in the scripts are absolute (the run directory must be on a file system the compute
//! nodes share); the `cascade` binary is the one that wrote them.

use std::path::{Path, PathBuf};
use std::process::Command;

use super::ExperimentConfig;
use super::run;
use crate::error::{Error, Result};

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
/// submit the array and the plot job.
pub fn submit(cfg: &ExperimentConfig, out: &Path, opts: &SlurmOptions) -> Result<Submitted> {
    let units = run::grid(cfg)
        .map(|g| g.agents.len() * cfg.seeds.len())
        .ok_or_else(|| {
            Error::config(
                "<command line>",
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
        return Err(Error::config(
            "<command line>",
            "--shards",
            format!("expected 1 to {units} (the grid's units), got {shards}"),
        ));
    }
    if opts.cpus_per_task == 0 || opts.cpus_per_task > 1024 {
        return Err(Error::config(
            "<command line>",
            "--cpus-per-task",
            format!("expected 1 to 1024, got {}", opts.cpus_per_task),
        ));
    }
    if !opts.dry_run {
        which("sbatch")?;
    }
    let root = run::prepare(cfg, out)?;
    let root = std::path::absolute(&root).map_err(|e| Error::io(&root, e))?;
    let exe = std::env::current_exe().map_err(|e| Error::Run(format!("cascade's path: {e}")))?;
    let dir = root.join("slurm");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let array_script = dir.join("array.sbatch");
    let plot_script = dir.join("plot.sbatch");
    super::rundir::write_atomic(
        &array_script,
        array_sbatch(&cfg.name, &exe, &root, shards, opts).as_bytes(),
    )?;
    super::rundir::write_atomic(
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

/// `s` as one shell word: as it is when it holds only safe characters, else single-quoted
/// (for sbatch scripts and the commands `--list-jobs` prints).
pub fn quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=,:%+@".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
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
    let logs = root.join("slurm");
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
        out = quote(&logs.join("array_%A_%a.out").to_string_lossy()),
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
        exe = quote(&exe.to_string_lossy()),
        root = quote(&root.to_string_lossy()),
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
        out = quote(&root.join("slurm/plot_%j.out").to_string_lossy()),
    );
    s.push_str(&common_lines(opts));
    s.push_str(&format!(
        "\nexec {} plot {}\n",
        quote(&exe.to_string_lossy()),
        quote(&root.to_string_lossy())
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
            "/opt/cascade resume /shared/runs/fig3_2 --shard \"$SLURM_ARRAY_TASK_ID/6\"",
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
        assert!(p.contains("exec /c plot '/r x'\n"), "{p}");
    }
}
