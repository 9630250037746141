//! `cascade`: the command line of cascade-rl. It only parses and dispatches; the work is in
//! the library.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use cascade_rl::Error;
use cascade_rl::analysis::report;
use cascade_rl::experiment::ExperimentConfig;
use cascade_rl::experiment::self_play::tournament;
use cascade_rl::run::catalog;
use cascade_rl::run::interrupt;
use cascade_rl::run::slurm::{self, SlurmOptions};
use cascade_rl::run::status;
use cascade_rl::run::{self, RunOptions};
use clap::{Args, Parser, Subcommand};

/// Continual reinforcement learning with memory at multiple timescales (Kaplanis, 2020).
#[derive(Debug, Parser)]
#[command(name = "cascade", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the experiment described by a TOML config.
    Run {
        /// The config file (see `experiments/`).
        config: PathBuf,
        #[command(flatten)]
        overrides: Overrides,
        #[command(flatten)]
        exec: Exec,
    },
    /// Reproduce a thesis figure at the thesis' scale (or at --scale); a figure of two
    /// environments runs two experiments, one after the other.
    Reproduce {
        /// The figure, e.g. `fig3.2` (`cascade list` shows them all).
        figure: String,
        #[command(flatten)]
        overrides: Overrides,
        #[command(flatten)]
        exec: Exec,
    },
    /// Continue an interrupted run directory from its checkpoints.
    Resume {
        /// The run directory (`<out>/<name>`).
        run_dir: PathBuf,
        #[command(flatten)]
        exec: Exec,
    },
    /// Lengthen a deep Q-learning run directory (a larger --scale under `scale_mode =
    /// "truncate"`, more --epochs) and continue it, finished units too: the result equals a
    /// run of the longer config from the start. E.g. `cascade extend runs/fig3_10_online_catcher
    /// --scale 1.0` after `cascade reproduce fig3.10 --scale 0.5`.
    Extend {
        /// The run directory (`<out>/<name>`).
        run_dir: PathBuf,
        /// The new scale (at least the run's).
        #[arg(long)]
        scale: Option<f64>,
        /// The new number of epochs (at least the run's).
        #[arg(long, value_parser = count)]
        epochs: Option<u64>,
        #[command(flatten)]
        exec: Exec,
    },
    /// Redraw the figures, summary.json and report.{md,csv,json,html} of a run directory.
    Plot {
        /// The run directory (`<out>/<name>`).
        run_dir: PathBuf,
    },
    /// Continual-learning metrics (final performance, forgetting, area under the curve, time
    /// to relearn, forward transfer) of one or several run directories: one table per metric,
    /// agents as rows, settings as columns, mean over seeds [95 % bootstrap interval], with
    /// every pairwise agent difference. Written to report.md, report.csv and report.json in
    /// the first run directory (or --out) and printed in --format; a directory without its
    /// units' metrics files is read from its summary.json.
    Report {
        /// The run directories (`<out>/<name>`), e.g. a figure and its shards' directories.
        #[arg(required = true)]
        run_dirs: Vec<PathBuf>,
        /// A reference run (e.g. the single-task run) for forward transfer.
        #[arg(long)]
        reference: Option<PathBuf>,
        /// What to print: md, csv, json, or html (which also writes a self-contained
        /// report.html with the figures, and prints its path).
        #[arg(long, default_value = "md", value_parser = report_format)]
        format: report::Format,
        /// Directory for the report files (default: the first run directory).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Every qualitative claim of the thesis' figures (experiments/claims.toml) checked
    /// against the run directories found under DIRs, matched to each figure by their
    /// resolved config (kind and settings, not folder names): per claim the effect with its
    /// 95 % bootstrap interval, the run's scale as a fraction of the thesis', the seed count
    /// and a verdict (supported / refuted / inconclusive / not run). Reads only; prints the
    /// ledger. docs/results/CLAIMS.md is `cascade claims docs/results --format md`.
    Claims {
        /// Directories searched (recursively) for run directories, e.g. docs/results.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// What to print: md, json or html.
        #[arg(long, default_value = "md", value_parser = claims_format)]
        format: cascade_rl::analysis::claims::Format,
        /// A claims file instead of the built-in experiments/claims.toml.
        #[arg(long)]
        claims: Option<PathBuf>,
    },
    /// Submit an experiment's grid to a Slurm cluster: a job array of shards (one unit each by
    /// default) into one run directory, and a plot job that waits for the array. Scripts go to
    /// `<run>/slurm/`; resubmitting resumes unfinished units and skips finished ones.
    Submit {
        /// A config file (`….toml`) or a figure (`cascade list`).
        target: String,
        /// Submit to Slurm (the only scheduler supported).
        #[arg(long, required = true)]
        slurm: bool,
        /// `sbatch --partition`: a partition name or a comma-separated list of them, each of
        /// letters, digits, `_`, `.` and `-`.
        #[arg(long)]
        partition: Option<String>,
        /// `sbatch --time`, in one of sbatch's forms: minutes, minutes:seconds,
        /// hours:minutes:seconds, days-hours, days-hours:minutes or days-hours:minutes:seconds
        /// (e.g. 90, 04:00:00, 2-12; fields after the first below 60, hours after `days-`
        /// below 24), or UNLIMITED / INFINITE; 0 is Slurm's "no limit".
        #[arg(long, allow_hyphen_values = true)]
        time: Option<String>,
        /// `sbatch --cpus-per-task`, 1 to 1024, also each task's --threads (default 1: a core
        /// per unit).
        #[arg(long, default_value_t = 1, allow_hyphen_values = true, value_parser = threads)]
        cpus_per_task: usize,
        /// `sbatch --mem`: a whole number with an optional unit K, M (the default), G or T,
        /// e.g. 4G or 500; 0 asks, as in Slurm, for all the memory of the node.
        #[arg(long, allow_hyphen_values = true)]
        mem: Option<String>,
        /// At most this many array tasks at once (the `%K` throttle), 1 to 4000001.
        #[arg(long, allow_hyphen_values = true, value_parser = count)]
        max_parallel: Option<u64>,
        /// `sbatch --account`: an account name of letters, digits, `_`, `.` and `-`.
        #[arg(long)]
        account: Option<String>,
        /// A further `#SBATCH` option (repeatable, one option each): `--name` or
        /// `--name=value`, the name of lowercase letters, digits and `-`, the value printable
        /// ASCII without whitespace, quotes, `\` or `#`; e.g. `--extra-sbatch=--qos=low`.
        /// Options cascade writes or has a flag for (--array, --job-name, --ntasks,
        /// --output, --open-mode, --signal, --wrap, --time, --mem, --partition, --account,
        /// --cpus-per-task, --requeue) and their abbreviations are refused.
        #[arg(long = "extra-sbatch", allow_hyphen_values = true)]
        extra_sbatch: Vec<String>,
        /// Array tasks, 1 to the grid's units (default: one per unit).
        #[arg(long, allow_hyphen_values = true, value_parser = count)]
        shards: Option<u64>,
        /// Seconds before the time limit at which Slurm sends SIGTERM (units checkpoint): 0 to
        /// 65535 (sbatch's --signal), and below --time's limit when it sets one.
        #[arg(long, default_value_t = 120, allow_hyphen_values = true, value_parser = count)]
        grace: u64,
        /// Requeue a task stopped by SIGTERM (preemption, time limit).
        #[arg(long)]
        requeue: bool,
        /// Write the scripts into the run directory, submit nothing.
        #[arg(long)]
        dry_run: bool,
        #[command(flatten)]
        overrides: Overrides,
    },
    /// Where each unit of a run directory stands (steps done of its total, finished /
    /// running / stopped / not started, last checkpoint) and the grid's ETA; however it is
    /// being run (one process, shards, a cluster's job array).
    Status {
        /// The run directory (`<out>/<name>`).
        run_dir: PathBuf,
        /// Print JSON (one object: the run, what units count, one entry per unit) instead of
        /// the table.
        #[arg(long)]
        json: bool,
    },
    /// Play the tournaments of Fig 4.3 on a self-play run directory: each unit's final
    /// policy against its own snapshots, and each policy-consolidation unit against each
    /// baseline at equal points of history; writes `tournament.json` and `fig4_3.{png,svg}`.
    Tournament {
        /// The run directory (`<out>/<name>`) of a `[self_play]` config.
        run_dir: PathBuf,
        /// Matches per pairing, 1 to 10^6 (the thesis: 30).
        #[arg(long, default_value_t = 30, allow_hyphen_values = true, value_parser = ranged::<1, 1_000_000>)]
        matches: u64,
        /// Step limit of a match, 1 to 10^7 (the thesis' test episodes: 5000).
        #[arg(long, default_value_t = 5000, allow_hyphen_values = true, value_parser = ranged::<1, 10_000_000>)]
        max_steps: u64,
        /// Play at most this many snapshots per unit, evenly spaced, the first and the last
        /// included: 2 to 10^6 (default: all).
        #[arg(long, allow_hyphen_values = true, value_parser = ranged::<2, 1_000_000>)]
        max_snapshots: Option<u64>,
        /// Moving-average window of the figure, 1 to 10^4 points (1: no smoothing).
        #[arg(long, default_value_t = 5, allow_hyphen_values = true, value_parser = ranged::<1, 10_000>)]
        smooth: u64,
        /// Worker threads for the matches (results do not depend on it).
        #[arg(long, default_value_t = 1, allow_hyphen_values = true, value_parser = threads)]
        threads: usize,
    },
    /// List the figures `reproduce` knows.
    List,
    /// Inspect the environments: list them, or roll one out as JSON lines.
    #[command(subcommand)]
    Env(EnvCommand),
}

#[derive(Debug, Subcommand)]
enum EnvCommand {
    /// Every environment id with its observation and action spaces and episode limit.
    List,
    /// Roll an environment out, printing one JSON object per reset and per step (obs, reward,
    /// terminated, truncated).
    Rollout {
        /// The env id (`cascade env list` shows them all).
        id: String,
        /// Seed of the first reset and of the random actions.
        #[arg(long, default_value_t = 0, allow_hyphen_values = true, value_parser = count)]
        seed: u64,
        /// Episodes to run, 1 to 10^9.
        #[arg(long, default_value_t = 1, allow_hyphen_values = true, value_parser = ranged::<1, 1_000_000_000>)]
        episodes: u64,
        /// Stop after this many steps in all, 1 to 10^12.
        #[arg(long, allow_hyphen_values = true, value_parser = ranged::<1, 1_000_000_000_000>)]
        max_steps: Option<u64>,
        /// Actions to take, one JSON value per line (an integer or a list of numbers; `-` reads
        /// stdin); the roll-out ends when they run out. Default: uniformly random actions.
        #[arg(long)]
        actions: Option<PathBuf>,
        /// Set the gravity first, in the env's own convention (MuJoCo: z, -9.81).
        #[arg(long, allow_hyphen_values = true, value_parser = finite)]
        gravity: Option<f64>,
    },
}

fn env_command(cmd: &EnvCommand) -> Result<(), Error> {
    use cascade_rl::env::registry::{self, RolloutOptions};
    use std::io::BufRead;
    match cmd {
        EnvCommand::List => {
            print!("{}", registry::list_table());
            Ok(())
        }
        EnvCommand::Rollout {
            id,
            seed,
            episodes,
            max_steps,
            actions,
            gravity,
        } => {
            let mut env = registry::make(id)?;
            let opts = RolloutOptions {
                seed: *seed,
                episodes: *episodes,
                max_steps: *max_steps,
                gravity: *gravity,
            };
            let mut given: Option<Box<dyn Iterator<Item = Result<_, Error>>>> = match actions {
                None => None,
                Some(p) if p.as_os_str() == "-" => Some(Box::new(registry::actions_from_lines(
                    std::io::stdin().lock().lines(),
                    "<stdin>",
                ))),
                Some(p) => {
                    let f = std::fs::File::open(p).map_err(|e| Error::io(p, e))?;
                    Some(Box::new(registry::actions_from_lines(
                        std::io::BufReader::new(f).lines(),
                        &p.display().to_string(),
                    )))
                }
            };
            let mut out = std::io::BufWriter::new(std::io::stdout().lock());
            let given = given
                .as_mut()
                .map(|g| g.as_mut() as &mut dyn Iterator<Item = _>);
            registry::rollout(env.as_mut(), &opts, given, &mut out).map(|_| ())
        }
    }
}

/// `cascade tournament`: play on `threads` workers, print each curve's last score.
fn tournament_command(
    run_dir: &Path,
    opts: tournament::Options,
    threads: usize,
) -> Result<(), Error> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Run(format!("cannot start {threads} threads: {e}")))?;
    let (history, versus) = pool.install(|| tournament::run(run_dir, &opts))?;
    for (what, curves) in [("history", &history), ("versus", &versus)] {
        for c in curves {
            if let Some(p) = c.points.last() {
                println!(
                    "{what}: {} vs {} at update {}: score {:.3} ({} wins, {} draws, {} losses)",
                    c.who, c.opponent, p.update, p.score, p.wins, p.draws, p.losses
                );
            }
        }
    }
    println!("{}", run_dir.join("tournament.json").display());
    Ok(())
}

/// A whole number ≥ 0 (seeds, counts): the message says so for "-1" or "2.5".
fn count(text: &str) -> Result<u64, String> {
    text.trim()
        .parse()
        .map_err(|_| format!("expected a whole number ≥ 0, got '{text}'"))
}

/// A whole number in `LO..=HI` (counts with a documented range): the message names both.
fn ranged<const LO: u64, const HI: u64>(text: &str) -> Result<u64, String> {
    match text.trim().parse::<u64>() {
        Ok(n) if (LO..=HI).contains(&n) => Ok(n),
        _ => Err(format!(
            "expected a whole number in {LO}..={HI}, got '{text}'"
        )),
    }
}

/// `--threads`: 1 to 1024.
fn threads(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(n) if (1..=1024).contains(&n) => Ok(n),
        _ => Err(format!("expected a whole number in 1..=1024, got '{text}'")),
    }
}

/// A finite number (physics values: no NaN or infinity).
fn finite(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("expected a finite number, got '{text}'")),
    }
}

/// `--format` of `cascade report`.
fn report_format(text: &str) -> Result<report::Format, String> {
    text.trim().parse()
}

/// `cascade claims --format`: md, json or html.
fn claims_format(text: &str) -> Result<cascade_rl::analysis::claims::Format, String> {
    text.trim().parse()
}

/// `--scale`: a number in (0, 100].
fn scale(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 100.0 => Ok(v),
        _ => Err(format!(
            "expected a number in (0, 100] (a fraction of the thesis' length), got '{text}'"
        )),
    }
}

#[derive(Debug, Args)]
struct Overrides {
    /// Seeds to run, comma-separated (replaces the config's).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_parser = count)]
    seeds: Option<Vec<u64>>,
    /// Fraction of the thesis' length (e.g. 0.01 for a smoke run); figures say so.
    #[arg(long, allow_hyphen_values = true, value_parser = scale)]
    scale: Option<f64>,
    /// Parent directory of the run directory.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Replace an existing run directory of the same name.
    #[arg(long)]
    overwrite: bool,
}

#[derive(Debug, Args)]
struct Exec {
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
    /// Worker threads, 1 to 1024 (default: one per core).
    #[arg(long, allow_hyphen_values = true, value_parser = threads)]
    threads: Option<usize>,
    /// Stop every run after this many episodes, as if killed (for resume tests).
    #[arg(long, hide = true)]
    stop_after: Option<u64>,
    /// Run only slice i of n of the agent × seed grid (i is 0-based: 0/4 … 3/4): the units
    /// whose agent-major index is i mod n. Shards share the run directory and draw no figures;
    /// when all have finished, `cascade plot <dir>` (or `cascade resume <dir>`, which skips
    /// finished units) makes them.
    #[arg(long, value_name = "i/n", allow_hyphen_values = true)]
    shard: Option<run::Shard>,
    /// Print the n shell commands (one per shard, `--shard 0/n` … `--shard n-1/n`) that
    /// together run this experiment, then the `cascade plot` command; runs nothing.
    #[arg(long, value_name = "n", conflicts_with = "shard")]
    list_jobs: Option<usize>,
}

impl Exec {
    fn options(&self) -> RunOptions {
        RunOptions {
            quiet: self.quiet,
            threads: self.threads,
            stop_after: self.stop_after,
            shard: self.shard,
        }
    }
}

/// The shell commands of `--list-jobs n`: this invocation's arguments without `--list-jobs`,
/// plus `--shard i/n`, then `cascade plot` of each run directory.
fn list_jobs(n: usize, roots: &[PathBuf]) -> Result<(), Error> {
    if n == 0 {
        return Err(Error::config(
            "<command line>",
            "--list-jobs",
            "expected a number of shards ≥ 1",
        ));
    }
    let mut args: Vec<String> = Vec::new();
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        if a == "--list-jobs" {
            it.next();
        } else if !a.starts_with("--list-jobs=") {
            args.push(a);
        }
    }
    let line: Vec<String> = args.iter().map(|a| slurm::quote(a)).collect();
    for i in 0..n {
        println!("cascade {} --shard {i}/{n}", line.join(" "));
    }
    for r in roots {
        println!("cascade plot {}", slurm::quote(&r.display().to_string()));
    }
    Ok(())
}

fn apply(mut cfg: ExperimentConfig, o: &Overrides) -> Result<ExperimentConfig, Error> {
    if let Some(seeds) = &o.seeds {
        cfg.seeds = seeds.clone();
    }
    if let Some(scale) = o.scale {
        cfg.scale = scale;
    }
    cfg.validate("<command line>")?;
    Ok(cfg)
}

/// `cascade submit`: each config of `target` (a TOML file or a figure) as a Slurm array and
/// a plot job. Every config's options and paths are checked before the first run directory
/// is made.
fn submit(target: &str, o: &Overrides, opts: &SlurmOptions) -> Result<(), Error> {
    if let Some(c) = target.chars().find(|c| c.is_control()) {
        return Err(Error::config(
            "<command line>",
            "<TARGET>",
            format!(
                "{target:?} holds the control character U+{:04X}: expected a config file or a \
                 figure",
                c as u32
            ),
        ));
    }
    let path = std::path::Path::new(target);
    let cfgs = if target.ends_with(".toml") || path.exists() {
        vec![ExperimentConfig::load(path)?]
    } else {
        catalog::configs_for(target)?
    };
    let cfgs = cfgs
        .into_iter()
        .map(|c| apply(c, o))
        .collect::<Result<Vec<_>, Error>>()?;
    for cfg in &cfgs {
        slurm::check(cfg, &o.out, opts)?;
    }
    for cfg in &cfgs {
        let s = slurm::submit(cfg, &o.out, opts)?;
        let root = s.root.display();
        match &s.job_ids {
            None => println!(
                "{root}: wrote {} ({} tasks) and {}; submit with `sbatch {}`, then `sbatch \
                 --dependency=afterok:<array job id> {}`",
                s.array_script.display(),
                s.shards,
                s.plot_script.display(),
                slurm::shell_quote(&s.array_script.to_string_lossy()),
                slurm::shell_quote(&s.plot_script.to_string_lossy())
            ),
            Some((array, plot)) => println!(
                "{root}: array job {array} ({} tasks), plot job {plot} after it; watch with \
                 `squeue -j {array},{plot}` or `cascade status {}`",
                s.shards,
                slurm::shell_quote(&s.root.to_string_lossy())
            ),
        }
    }
    Ok(())
}

/// Run each config in turn (a figure may need several runs, e.g. one per environment).
fn start(cfgs: Vec<ExperimentConfig>, o: &Overrides, exec: &Exec) -> Result<(), Error> {
    let cfgs = cfgs
        .into_iter()
        .map(|c| apply(c, o))
        .collect::<Result<Vec<_>, Error>>()?;
    if let Some(n) = exec.list_jobs {
        let roots: Vec<PathBuf> = cfgs.iter().map(|c| o.out.join(&c.name)).collect();
        return list_jobs(n, &roots);
    }
    for cfg in &cfgs {
        let root = run::start(cfg, &o.out, o.overwrite, &exec.options())?;
        match exec.shard {
            Some(s) => println!(
                "{} (shard {s} done; `cascade plot {}` once every shard has finished)",
                root.display(),
                root.display()
            ),
            None => println!("{}", root.display()),
        }
    }
    Ok(())
}

/// A command-line mistake as one line on stderr (clap's message, with its tips folded in),
/// exit status 2; `--help` and `--version` print as clap prints them. A missing command
/// (`cascade` alone, `cascade env`) is one line naming the commands, not the whole help.
fn command_line_error(e: clap::Error) -> ExitCode {
    use clap::CommandFactory;
    use clap::error::ErrorKind;
    match e.kind() {
        ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => e.exit(),
        ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            let root = Cli::command();
            let mut here = &root;
            let mut path = vec![root.get_name().to_string()];
            for a in std::env::args().skip(1) {
                if let Some(sub) = here.find_subcommand(&a) {
                    path.push(sub.get_name().to_string());
                    here = sub;
                }
            }
            let names: Vec<&str> = here
                .get_subcommands()
                .map(|c| c.get_name())
                .filter(|&n| n != "help")
                .collect();
            eprintln!(
                "error: `{}` needs a command: {} (`{} --help` says what each does)",
                path.join(" "),
                names.join(", "),
                path.join(" ")
            );
            return ExitCode::from(2);
        }
        _ => {}
    }
    let text = e.render().to_string();
    // The message is the first paragraph (a missing argument is named on the next line).
    let first: Vec<&str> = text
        .lines()
        .map(str::trim)
        .take_while(|l| !l.is_empty())
        .collect();
    let first = first.join(" ");
    let tips: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("tip:"))
        .collect();
    if tips.is_empty() {
        eprintln!("{first} (see --help)");
    } else {
        eprintln!("{first} ({}; see --help)", tips.join("; "));
    }
    ExitCode::from(2)
}

fn main() -> ExitCode {
    // Output piped into a program that stops reading (`cascade list | head -1`) ends the
    // process quietly, as for other command-line tools, instead of panicking in `println!`.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return command_line_error(e),
    };
    if matches!(
        cli.command,
        Command::Run { .. }
            | Command::Reproduce { .. }
            | Command::Resume { .. }
            | Command::Extend { .. }
    ) {
        interrupt::install();
    }
    let result = match &cli.command {
        Command::Run {
            config,
            overrides,
            exec,
        } => ExperimentConfig::load(config).and_then(|c| start(vec![c], overrides, exec)),
        Command::Reproduce {
            figure,
            overrides,
            exec,
        } => catalog::configs_for(figure).and_then(|c| start(c, overrides, exec)),
        Command::Resume {
            run_dir,
            exec: Exec {
                list_jobs: Some(n), ..
            },
        }
        | Command::Extend {
            run_dir,
            exec: Exec {
                list_jobs: Some(n), ..
            },
            ..
        } => list_jobs(*n, std::slice::from_ref(run_dir)),
        Command::Resume { run_dir, exec } => run::resume(run_dir, &exec.options()).map(|()| {
            println!("{}", run_dir.display());
        }),
        Command::Extend {
            run_dir,
            scale,
            epochs,
            exec,
        } => run::extend(run_dir, *scale, *epochs, &exec.options()).map(|()| {
            println!("{}", run_dir.display());
        }),
        Command::Plot { run_dir } => run::replot(run_dir),
        Command::Report {
            run_dirs,
            reference,
            format,
            out,
        } => {
            let opts = report::Options {
                reference: reference.clone(),
                out: out.clone(),
            };
            cascade_rl::run::report::run(run_dirs, &opts, *format).map(|text| print!("{text}"))
        }
        Command::Claims {
            dirs,
            format,
            claims,
        } => cascade_rl::analysis::claims::run(dirs, claims.as_deref(), *format)
            .map(|text| print!("{text}")),
        Command::Submit {
            target,
            slurm: _,
            partition,
            time,
            cpus_per_task,
            mem,
            max_parallel,
            account,
            extra_sbatch,
            shards,
            grace,
            requeue,
            dry_run,
            overrides,
        } => {
            let opts = SlurmOptions {
                partition: partition.clone(),
                time: time.clone(),
                cpus_per_task: *cpus_per_task,
                mem: mem.clone(),
                max_parallel: max_parallel.map(|k| k as usize),
                account: account.clone(),
                extra: extra_sbatch.clone(),
                shards: shards.map(|n| n as usize),
                grace_seconds: *grace,
                requeue: *requeue,
                dry_run: *dry_run,
            };
            submit(target, overrides, &opts)
        }
        Command::Status { run_dir, json } => status::units(run_dir).map(|(units, counts)| {
            let name = run_dir.file_name().unwrap_or_default().to_string_lossy();
            if *json {
                println!("{:#}", status::json(&name, &units, counts));
                return;
            }
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            print!("{}", status::report(&name, &units, counts, now));
        }),
        Command::Tournament {
            run_dir,
            matches,
            max_steps,
            max_snapshots,
            smooth,
            threads,
        } => tournament_command(
            run_dir,
            tournament::Options {
                matches: *matches,
                // In range by the parsers: at most 10^7 steps, 10^6 snapshots, 10^4 points.
                max_steps: u32::try_from(*max_steps).expect("--max-steps ≤ 10^7"),
                max_snapshots: max_snapshots.map(|k| k as usize),
                smooth: *smooth as usize,
            },
            *threads,
        ),
        Command::Env(cmd) => env_command(cmd),
        Command::List => {
            for e in catalog::CATALOG {
                println!("{:<9} {}  [{}]", e.figure, e.about, e.file);
            }
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(match e {
                Error::Config { .. } => 2,
                // The shell's "killed by signal" status, which schedulers recognise.
                Error::Interrupted { signal, .. } => (128 + signal).clamp(0, 255) as u8,
                _ => 1,
            })
        }
    }
}
