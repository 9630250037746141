//! `cascade claims`: every qualitative claim of the thesis' figures as a checked statement
//! over run data, and the ledger of where each stands.
//!
//! The claims are data ([`CLAIMS_TOML`], `experiments/claims.toml`, built into the binary):
//! one [`Claim`] per statement of a figure — the thesis' words, the metric (one of `cascade
//! report`'s, [`crate::analysis::report`], or a number of the run's `summary.json`), the
//! agents compared and the direction, the window, the thesis' scale and the decisions the
//! result is known to hinge on.
//!
//! [`evaluate`] finds, under the given directories, every run directory (a `config.toml` with
//! a `summary.json` beside it) whose resolved config is the claim's figure — by **config
//! identity**: the config's kind and the settings the claim names ([`Identity`]), never the
//! folder's name — and evaluates the statement on each:
//! - per comparison, the **effect**: the difference of the means over seeds, signed so that a
//!   positive effect is the claim's direction, with its 95 % percentile bootstrap interval
//!   ([`crate::analysis::cl_metrics::bootstrap_difference`], the seeds of each agent resampled
//!   on their own, as `cascade report` does), and per seed (seeds paired in order) how many
//!   seeds point the claim's way;
//! - the run's **scale**: the smaller of its config's `scale` and its unit length over the
//!   thesis' (times the fraction that ran, for a partial run), and its **seed count**;
//! - the **verdict** ([`Verdict`]): *supported* when every comparison's interval lies above 0,
//!   *refuted* when one lies below 0, *inconclusive* when an interval straddles 0 or fewer
//!   than 3 seeds stand behind it (with exactly 3 seeds the percentile interval of a mean is
//!   within the range of the seeds' values, and the ledger says so), *not run* when no run
//!   directory is the figure's. A run below the thesis' scale says "reduced (x %)" in the
//!   verdict; a partial (unfinished) run is measured over what ran and says "partial".
//!
//! A claim with several matching runs takes its verdict from the one nearest the thesis:
//! at least 3 seeds first, then the larger scale, then more seeds; the others are listed.
//!
//! A **combined claim** (`[[combined]]` in the file, [`Combined`]) is a statement made of
//! other claims — a figure's overall statement over its per-task ones, e.g. Fig 4.2(a)'s
//! "performs better on average than any of the baselines" over its three task pairs. It names
//! its parts by id (`all_of = ["fig4_2a_halfcheetah_pc_best_average", …]`: `[[claim]]`s or other
//! `[[combined]]`s, no cycle; [`check_combined`]) and measures nothing itself: its verdict is
//! [`combine`]d from theirs — *refuted* if any part is refuted, *supported* if every part is
//! supported, *not run* if no part ran, *inconclusive* otherwise. Its label says how many parts
//! ran ("2 of 3 parts run") and the smallest scale behind them ("reduced (down to 25 %)"); in
//! the table its effect column lists its parts' verdicts, its scale column "k of n parts run",
//! its seeds column the fewest–most seeds behind a part, and it stands right after the last
//! of its parts. It counts as one claim among the verdicts.
//!
//! This module only reads run directories (nothing is refreshed or written); the metrics
//! come from `summary.json` through [`crate::analysis::summary::from_summary`].

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::analysis::cl_metrics;
use crate::analysis::report::{self, BOOTSTRAP_SEED, Better, RESAMPLES, RunMetrics, num};
use crate::analysis::summary;
use crate::error::{Error, Result};
use crate::experiment::ExperimentConfig;
use crate::experiment::check::parse_toml;

/// The claims of the thesis' figures (`experiments/claims.toml`), built into the binary.
pub const CLAIMS_TOML: &str = include_str!("../../experiments/claims.toml");

/// The metrics a claim may name: `cascade report`'s identifiers, and `summary` (numbers of
/// the run's `summary.json`, addressed by JSON pointers in `agent` and `than`).
pub const METRICS: &[&str] = &[
    "time_to_first_reward",
    "time_to_good_policy",
    "final_episode_length",
    "mean_episode_length",
    "time_to_relearn",
    "final_test_return",
    "mean_test_return",
    "test_curve_auc",
    "time_to_threshold",
    "final_eval_return",
    "forgetting",
    "eval_auc",
    "final_train_return",
    "mean_train_return",
    "summary",
];

/// Seeds below which no verdict but "inconclusive" is given.
pub const MIN_SEEDS: usize = 3;

/// The whole claims file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ClaimsFile {
    claim: Vec<Claim>,
    #[serde(default)]
    combined: Vec<Combined>,
}

/// Which way a claim points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// `agent` better than each of `than`, in the metric's good direction.
    Better,
    /// `agent` worse than each of `than`.
    Worse,
    /// `agent`'s value larger than each of `than`'s.
    Higher,
    /// `agent`'s value smaller than each of `than`'s.
    Lower,
    /// `agent`'s value above `threshold`.
    Above,
    /// `agent`'s value below `threshold`.
    Below,
    /// `agent`'s value within `range`.
    Within,
}

/// The config a claim's runs have: the section's key (`gridworld`, `deep_q`, …) and settings
/// of the resolved config (dotted paths, defaults included) with the values they must have.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Identity {
    /// The experiment section's key.
    pub kind: String,
    /// Dotted path (e.g. `deep_q.tasks`, `deep_q.env.cart_pole_obs.std`) to the value it must
    /// have.
    #[serde(default)]
    pub settings: BTreeMap<String, toml::Value>,
}

/// The thesis' scale of a figure.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThesisScale {
    /// One unit's length in the thesis, in what the run's grid counts (episodes or steps);
    /// absent for an experiment without a grid (its config's `scale` is the fraction).
    #[serde(default)]
    pub length: Option<u64>,
    /// The thesis' seeds (runs per agent); 0 for a deterministic computation.
    pub seeds: usize,
    /// The thesis' length in words, e.g. "40 epochs × 20,000 episodes".
    pub description: String,
}

/// One qualitative claim of a thesis figure.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Claim {
    /// Unique identifier, e.g. `fig3_2_modified_fastest_first_reward`.
    pub id: String,
    /// The figure, e.g. `3.2` or `4.2(a)`.
    pub figure: String,
    /// The thesis section, e.g. `3.3.1`.
    pub section: String,
    /// The thesis' words (short quote).
    pub quote: String,
    /// The claim as a checked statement, in one line.
    pub statement: String,
    /// One of [`METRICS`].
    pub metric: String,
    /// The metric's column (a setting of `cascade report`'s table); not for `summary`.
    #[serde(default)]
    pub setting: Option<String>,
    /// The window the metric covers (epochs, steps, episodes), in words.
    pub window: String,
    /// The agent the claim is about (for `summary`: a JSON pointer into `summary.json`).
    pub agent: String,
    /// The agents it is compared with (for `summary`: JSON pointers).
    #[serde(default)]
    pub than: Vec<String>,
    /// The direction.
    pub direction: Direction,
    /// For `above` and `below`.
    #[serde(default)]
    pub threshold: Option<f64>,
    /// For `within`: `[low, high]`.
    #[serde(default)]
    pub range: Option<[f64; 2]>,
    /// For `summary`: the run directory's JSON file the pointers address (default
    /// `summary.json`; e.g. `tournament.json`).
    #[serde(default)]
    pub file: Option<String>,
    /// The figure's config.
    pub config: Identity,
    /// The thesis' scale.
    pub thesis: ThesisScale,
    /// The decisions the result is known to hinge on.
    #[serde(default)]
    pub hinges_on: Vec<String>,
}

/// A claim made of other claims (`[[combined]]` in the claims file), e.g. a figure's overall
/// statement over its per-task claims. It measures nothing itself: its verdict is derived from
/// its parts' ([`combine`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Combined {
    /// Unique identifier among every `[[claim]]` and `[[combined]]` of the file.
    pub id: String,
    /// The figure, e.g. `4.2(a)`.
    pub figure: String,
    /// The thesis section, e.g. `4.4.1`.
    pub section: String,
    /// The thesis' words (short quote).
    pub quote: String,
    /// The claim as a checked statement, in one line.
    pub statement: String,
    /// The ids of its parts: `[[claim]]`s or other `[[combined]]`s of the same file (no
    /// cycle), at least one, each once.
    pub all_of: Vec<String>,
    /// Decisions it hinges on beyond its parts' (the ledger lists these and the parts').
    #[serde(default)]
    pub hinges_on: Vec<String>,
}

/// A checked claims file: the measured claims and the combined ones, each in the file's order.
#[derive(Debug, Clone, Default)]
pub struct Claims {
    /// The `[[claim]]` entries.
    pub claims: Vec<Claim>,
    /// The `[[combined]]` entries.
    pub combined: Vec<Combined>,
}

/// A claim's standing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Every comparison's 95 % interval lies on the claim's side of 0, with ≥ 3 seeds (a
    /// combined claim: every part supported).
    Supported,
    /// A comparison's 95 % interval lies on the other side of 0, with ≥ 3 seeds (a combined
    /// claim: a part refuted).
    Refuted,
    /// An interval straddles 0, or fewer than 3 seeds (a combined claim: neither of the
    /// others, e.g. a part inconclusive or some parts run and some not).
    Inconclusive,
    /// No run directory is the figure's (a combined claim: no part ran).
    NotRun,
}

impl Verdict {
    /// The word the ledger prints.
    pub fn word(self) -> &'static str {
        match self {
            Verdict::Supported => "supported",
            Verdict::Refuted => "refuted",
            Verdict::Inconclusive => "inconclusive",
            Verdict::NotRun => "not run",
        }
    }
}

/// One comparison of a claim in one run.
#[derive(Debug, Clone, Serialize)]
pub struct Effect {
    /// What the agent is compared with (an agent, a pointer, or the threshold).
    pub against: String,
    /// Mean over seeds of the claim's agent.
    pub mean: f64,
    /// Mean over seeds of what it is compared with.
    pub other: f64,
    /// The difference, signed so that positive is the claim's direction.
    pub effect: f64,
    /// Its 95 % percentile bootstrap interval (`None`: one value each, a computation).
    pub ci95: Option<[f64; 2]>,
    /// Seeds behind it (the smaller side).
    pub seeds: usize,
    /// Seeds (paired in order) whose own difference points the claim's way, of how many;
    /// `None` when the two sides' seeds differ in number.
    pub seeds_agreeing: Option<[usize; 2]>,
}

/// A claim evaluated on one run directory.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// The run directory, relative to the directory it was found under.
    pub run: String,
    /// The config's name.
    pub name: String,
    /// Seeds behind the verdict (the smallest of the comparisons').
    pub seeds: usize,
    /// The run's length as a fraction of the thesis' (of what ran, for a partial run).
    pub scale: f64,
    /// The partial run's marker, when it is not finished.
    pub partial: Option<String>,
    /// The comparisons.
    pub effects: Vec<Effect>,
    /// The verdict.
    pub verdict: Verdict,
    /// The verdict with its qualifiers ("reduced (12.5 %)", "partial", …).
    pub label: String,
    /// Why the verdict is what it is, and what is missing.
    pub notes: Vec<String>,
}

/// A claim with its evaluations.
#[derive(Debug, Clone, Serialize)]
pub struct ClaimResult {
    /// The claim.
    pub claim: Claim,
    /// Its verdict (that of [`Self::evaluations`]' first).
    pub verdict: Verdict,
    /// The verdict with its qualifiers.
    pub label: String,
    /// Every matching run, nearest the thesis first.
    pub evaluations: Vec<Evaluation>,
}

/// One part of a combined claim, as it stands.
#[derive(Debug, Clone, Serialize)]
pub struct Part {
    /// The part's id.
    pub id: String,
    /// Its verdict.
    pub verdict: Verdict,
    /// Its verdict with its qualifiers.
    pub label: String,
}

/// A combined claim with its parts' standing.
#[derive(Debug, Clone, Serialize)]
pub struct CombinedResult {
    /// The combined claim.
    pub claim: Combined,
    /// Its verdict, derived from its parts' by [`combine`].
    pub verdict: Verdict,
    /// The verdict with its qualifiers ("2 of 3 parts run", "reduced (down to 25 %)", …).
    pub label: String,
    /// Its parts in `all_of`'s order.
    pub parts: Vec<Part>,
    /// How many of its parts were run (their verdict is not *not run*).
    pub parts_run: usize,
    /// The smallest scale among the runs behind its parts (measured parts, directly or
    /// through combined ones); `None` when none ran.
    pub scale: Option<f64>,
    /// The fewest and the most seeds behind a part that ran (computations not counted).
    pub seeds: Option<[usize; 2]>,
    /// The run folders its parts' verdicts come from, each once.
    pub runs: Vec<String>,
    /// Its own decisions it hinges on, then its parts', each once.
    pub hinges_on: Vec<String>,
}

/// The verdict of a combined claim from its parts': *refuted* if any part is refuted,
/// *supported* if every part is supported, *not run* if every part is not run (or there is
/// none), *inconclusive* otherwise (a part inconclusive, or some run and some not).
///
/// ```
/// use cascade_rl::analysis::claims::{Verdict::*, combine};
/// assert_eq!(combine(&[Supported, Supported]), Supported);
/// assert_eq!(combine(&[Supported, Refuted, NotRun]), Refuted);
/// assert_eq!(combine(&[Supported, NotRun]), Inconclusive);
/// assert_eq!(combine(&[NotRun, NotRun]), NotRun);
/// ```
pub fn combine(parts: &[Verdict]) -> Verdict {
    if parts.contains(&Verdict::Refuted) {
        Verdict::Refuted
    } else if parts.iter().all(|&v| v == Verdict::NotRun) {
        Verdict::NotRun
    } else if parts.iter().all(|&v| v == Verdict::Supported) {
        Verdict::Supported
    } else {
        Verdict::Inconclusive
    }
}

/// The ledger: every claim and the counts per verdict.
#[derive(Debug, Clone, Serialize)]
pub struct Ledger {
    /// The directories searched, as given.
    pub dirs: Vec<String>,
    /// Bootstrap resamples per interval.
    pub resamples: usize,
    /// Seed of the bootstrap streams.
    pub bootstrap_seed: u64,
    /// The claims in the file's order.
    pub claims: Vec<ClaimResult>,
    /// The combined claims in the file's order.
    pub combined: Vec<CombinedResult>,
    /// Claims per verdict (`supported`, `refuted`, `inconclusive`, `not run`), the combined
    /// ones included.
    pub counts: BTreeMap<String, usize>,
    /// Run directories that could not be read (path and why).
    pub unreadable: Vec<String>,
}

/// Parse and check a claims file (`file` names it in errors): every field known, ids unique,
/// metrics known, what each direction needs present, and every combined claim's parts known
/// and free of cycles ([`check_combined`]).
///
/// ```
/// let claims = cascade_rl::analysis::claims::parse(
///     cascade_rl::analysis::claims::CLAIMS_TOML,
///     "experiments/claims.toml",
/// )
/// .unwrap();
/// assert!(claims.claims.iter().any(|c| c.figure == "3.2"));
/// assert!(claims.combined.iter().any(|c| c.figure == "4.2(a)"));
/// ```
pub fn parse(text: &str, file: &str) -> Result<Claims> {
    let f: ClaimsFile = parse_toml(text, file)?;
    let mut seen: Vec<&str> = Vec::new();
    for (i, c) in f.claim.iter().enumerate() {
        let field = |name: &str| format!("claim[{i}].{name}");
        let err = |name: &str, msg: String| Err(Error::config(file, field(name), msg));
        if c.id.trim().is_empty() {
            return err("id", "must not be empty".into());
        }
        if seen.contains(&c.id.as_str()) {
            return err("id", format!("'{}' is used twice; ids are unique", c.id));
        }
        seen.push(&c.id);
        if !METRICS.contains(&c.metric.as_str()) {
            return err(
                "metric",
                format!(
                    "unknown '{}': expected one of {}",
                    c.metric,
                    METRICS.join(", ")
                ),
            );
        }
        let summary = c.metric == "summary";
        if !summary && c.setting.is_none() {
            return err(
                "setting",
                "missing: the report table's column the claim is read in, e.g. \"test curve\""
                    .into(),
            );
        }
        if summary {
            for p in std::iter::once(&c.agent).chain(&c.than) {
                if !p.starts_with('/') {
                    return err(
                        "agent",
                        format!(
                            "'{p}': with metric = \"summary\", agent and than are JSON pointers \
                             into summary.json, e.g. \"/replay_ages/mtr_log_log_slope\""
                        ),
                    );
                }
            }
        }
        match c.direction {
            Direction::Better | Direction::Worse if summary => {
                return err(
                    "direction",
                    "a summary number has no good direction: expected higher, lower, above, \
                     below or within"
                        .into(),
                );
            }
            Direction::Better | Direction::Worse | Direction::Higher | Direction::Lower
                if c.than.is_empty() =>
            {
                return err(
                    "than",
                    "missing: the agents the claim's agent is compared with, e.g. [\"control\"]"
                        .into(),
                );
            }
            Direction::Above | Direction::Below if c.threshold.is_none() => {
                return err("threshold", "missing: a number, e.g. 450.0".into());
            }
            Direction::Within => match c.range {
                None => return err("range", "missing: [low, high], e.g. [-0.95, -0.8]".into()),
                Some([lo, hi]) if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) => {
                    return err("range", format!("[{lo}, {hi}]: expected low < high"));
                }
                _ => {}
            },
            _ => {}
        }
        if let Some(file) = &c.file
            && (!summary || file.contains(['/', '\\']) || !file.ends_with(".json"))
        {
            return err(
                "file",
                format!(
                    "'{file}': expected the name of a JSON file in the run directory (e.g. \
                     \"tournament.json\"), with metric = \"summary\""
                ),
            );
        }
        if c.thesis.seeds == 0 && !summary {
            return err(
                "thesis.seeds",
                "0 (a deterministic computation) only for metric = \"summary\"; expected the \
                 thesis' runs per agent, e.g. 3"
                    .into(),
            );
        }
        if c.thesis.length == Some(0) {
            return err("thesis.length", "must be positive".into());
        }
    }
    check_combined(&f.claim, &f.combined, file)?;
    Ok(Claims {
        claims: f.claim,
        combined: f.combined,
    })
}

/// Check the combined claims against the measured ones (`file` names them in errors): ids
/// unique over both tables, and each `all_of` non-empty, each part named once, every part
/// the id of a `[[claim]]` or `[[combined]]`, and no combined claim among its own parts,
/// directly or through others.
pub fn check_combined(claims: &[Claim], combined: &[Combined], file: &str) -> Result<()> {
    let err = |i: usize, name: &str, msg: String| {
        Err(Error::config(file, format!("combined[{i}].{name}"), msg))
    };
    let mut seen: Vec<&str> = claims.iter().map(|c| c.id.as_str()).collect();
    for (i, c) in combined.iter().enumerate() {
        if c.id.trim().is_empty() {
            return err(i, "id", "must not be empty".into());
        }
        if seen.contains(&c.id.as_str()) {
            return err(
                i,
                "id",
                format!(
                    "'{}' is used twice; ids are unique over [[claim]] and [[combined]]",
                    c.id
                ),
            );
        }
        seen.push(&c.id);
    }
    for (i, c) in combined.iter().enumerate() {
        if c.all_of.is_empty() {
            return err(
                i,
                "all_of",
                format!(
                    "'{}' has no parts: expected the ids of the claims it combines, e.g. \
                     [\"fig4_2a_halfcheetah_pc_best_average\"]",
                    c.id
                ),
            );
        }
        for (k, p) in c.all_of.iter().enumerate() {
            if c.all_of[..k].contains(p) {
                return err(i, "all_of", format!("'{}' names '{p}' twice", c.id));
            }
            if p == &c.id {
                return err(
                    i,
                    "all_of",
                    format!(
                        "'{}' names itself: a combined claim cannot be its own part",
                        c.id
                    ),
                );
            }
            if !seen.contains(&p.as_str()) {
                return err(
                    i,
                    "all_of",
                    format!(
                        "'{}' names '{p}', which is the id of no [[claim]] or [[combined]] of \
                         this file",
                        c.id
                    ),
                );
            }
        }
    }
    // A cycle through other combined claims: from each, a search along its combined parts
    // (each reached once, its parent kept) for a way back to it.
    let index = |id: &str| combined.iter().position(|c| c.id == id);
    for (i, c) in combined.iter().enumerate() {
        let mut parent: Vec<Option<usize>> = vec![None; combined.len()];
        let mut todo = vec![i];
        while let Some(at) = todo.pop() {
            for j in combined[at].all_of.iter().filter_map(|p| index(p)) {
                if j == i {
                    let mut chain = vec![i, at];
                    while let Some(up) = parent[*chain.last().expect("not empty")] {
                        chain.push(up);
                    }
                    chain.reverse();
                    let ids: Vec<&str> = chain.iter().map(|&k| combined[k].id.as_str()).collect();
                    return err(
                        i,
                        "all_of",
                        format!(
                            "'{}' contains itself through its parts ({}): a combined claim \
                             cannot be its own part",
                            c.id,
                            ids.join(" → ")
                        ),
                    );
                }
                if parent[j].is_none() {
                    parent[j] = Some(at);
                    todo.push(j);
                }
            }
        }
    }
    Ok(())
}

/// A run directory found under one of the searched directories.
struct Found {
    dir: PathBuf,
    rel: String,
    cfg: ExperimentConfig,
    config: serde_json::Value,
}

/// Every run directory under `root` (itself included): a `config.toml` beside a
/// `summary.json`, in path order.
fn find(root: &Path, out: &mut Vec<Found>, unreadable: &mut Vec<String>) -> Result<()> {
    let mut stack = vec![root.to_owned()];
    let mut dirs = Vec::new();
    while let Some(d) = stack.pop() {
        match (
            d.join(crate::run::rundir::CONFIG_FILE).is_file(),
            d.join("summary.json").is_file(),
        ) {
            (true, true) => dirs.push(d.clone()),
            (true, false) => unreadable.push(format!(
                "{}: a config.toml without summary.json, not evaluated (`cascade plot` of a \
                 copy holding its units' logs makes one)",
                relative(root, &d)
            )),
            _ => {}
        }
        let entries = std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))?;
        for e in entries.flatten() {
            let p = e.path();
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                stack.push(p);
            }
        }
    }
    dirs.sort();
    for d in dirs {
        let rel = relative(root, &d);
        match ExperimentConfig::load_run(&d) {
            Ok(cfg) => {
                let config = serde_json::to_value(&cfg).map_err(|e| Error::Invalid {
                    path: d.clone(),
                    message: format!("config: {e}"),
                })?;
                out.push(Found {
                    dir: d,
                    rel,
                    cfg,
                    config,
                });
            }
            Err(e) => unreadable.push(format!("{rel}: {e}")),
        }
    }
    Ok(())
}

/// `d` relative to `root` (`.` for the root itself).
fn relative(root: &Path, d: &Path) -> String {
    d.strip_prefix(root)
        .ok()
        .map(|p| p.display().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| ".".into())
}

/// The value at dotted `path` of `v` (array elements by index).
fn lookup<'a>(v: &'a serde_json::Value, path: &str) -> Option<&'a serde_json::Value> {
    path.split('.').try_fold(v, |v, k| match v {
        serde_json::Value::Array(a) => a.get(k.parse::<usize>().ok()?),
        _ => v.get(k),
    })
}

/// Whether two JSON values are equal, numbers compared as numbers (TOML's `1` and `1.0`).
fn same(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value as V;
    match (a, b) {
        (V::Number(x), V::Number(y)) => x.as_f64() == y.as_f64(),
        (V::Array(x), V::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y))
        }
        _ => a == b,
    }
}

/// Whether the run's config is the claim's figure: its kind, the claim's settings, and (for a
/// report metric) the claim's agent among its agents.
fn is_figure(c: &Claim, f: &Found) -> bool {
    if f.cfg.key() != c.config.kind {
        return false;
    }
    for (path, want) in &c.config.settings {
        let Ok(want) = serde_json::to_value(want) else {
            return false;
        };
        match lookup(&f.config, path) {
            Some(v) if same(v, &want) => {}
            _ => return false,
        }
    }
    if c.metric == "summary" {
        return true;
    }
    let Some(g) = f.cfg.grid() else {
        return false;
    };
    let has = |name: &str| g.agents.iter().any(|(a, _)| a == name);
    has(&c.agent) && (c.than.is_empty() || c.than.iter().any(|b| has(b)))
}

/// The values of one side of a comparison: one per seed.
fn report_values(m: &RunMetrics, c: &Claim, agent: &str) -> std::result::Result<Vec<f64>, String> {
    let setting = c.setting.as_deref().unwrap_or_default();
    let mv = m
        .metrics
        .iter()
        .find(|x| x.metric == c.metric && x.settings.iter().any(|s| s == setting))
        .ok_or_else(|| {
            let cols: Vec<String> = m
                .metrics
                .iter()
                .filter(|x| x.metric == c.metric)
                .flat_map(|x| x.settings.clone())
                .collect();
            if cols.is_empty() {
                format!("the run has no metric '{}'", c.metric)
            } else {
                format!(
                    "the run's '{}' has no column '{setting}' (it has: {})",
                    c.metric,
                    cols.join("; ")
                )
            }
        })?;
    let s = mv
        .settings
        .iter()
        .position(|x| x == setting)
        .expect("found above");
    let row = mv
        .agents
        .iter()
        .find(|a| a.agent == agent)
        .ok_or_else(|| format!("the run has no agent '{agent}'"))?;
    let v = row.values.get(s).cloned().unwrap_or_default();
    if v.is_empty() {
        return Err(format!("'{agent}' has no value in '{setting}'"));
    }
    Ok(v)
}

/// The numbers at JSON `pointer` of `summary.json`: a number, or an array of numbers (one per
/// seed).
fn summary_values(
    summary: &serde_json::Value,
    file: &str,
    pointer: &str,
) -> std::result::Result<Vec<f64>, String> {
    let v = summary
        .pointer(pointer)
        .ok_or_else(|| format!("{file} has nothing at '{pointer}'"))?;
    let nums = match v {
        serde_json::Value::Array(a) => a.iter().map(|x| x.as_f64()).collect::<Option<Vec<_>>>(),
        x => x.as_f64().map(|x| vec![x]),
    };
    nums.filter(|v| !v.is_empty())
        .ok_or_else(|| format!("{file}'s '{pointer}' is not a number or a list of numbers"))
}

/// The bootstrap interval of `mean(a) − mean(b)` (95 %), from the stream keyed `key`.
fn interval(a: &[f64], b: &[f64], key: &str) -> Result<[f64; 2]> {
    let mut rng = crate::rng::stream(BOOTSTRAP_SEED, key);
    let i = if b.is_empty() {
        cl_metrics::bootstrap_mean(a, RESAMPLES, 0.95, &mut rng)?
    } else {
        cl_metrics::bootstrap_difference(a, b, RESAMPLES, 0.95, &mut rng)?
    };
    Ok([i.lo, i.hi])
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// One comparison: `a` against `b` (values per seed), `sign` +1 when larger `a` is the
/// claim's direction, −1 when smaller is.
fn compare(
    a: &[f64],
    b: &[f64],
    sign: f64,
    against: &str,
    key: &str,
    exact: bool,
) -> Result<Effect> {
    let (x, y) = if sign > 0.0 { (a, b) } else { (b, a) };
    let effect = mean(x) - mean(y);
    let ci95 = if exact {
        None
    } else {
        Some(interval(x, y, key)?)
    };
    let seeds_agreeing =
        (a.len() == b.len()).then(|| [x.iter().zip(y).filter(|(x, y)| x > y).count(), a.len()]);
    Ok(Effect {
        against: against.into(),
        mean: mean(a),
        other: mean(b),
        effect,
        ci95,
        seeds: a.len().min(b.len()),
        seeds_agreeing,
    })
}

/// A comparison with a constant: `a − t` (or `t − a` when `sign` is −1).
fn against_constant(
    a: &[f64],
    t: f64,
    sign: f64,
    what: &str,
    key: &str,
    exact: bool,
) -> Result<Effect> {
    let m = mean(a);
    let ci95 = if exact {
        None
    } else {
        let [lo, hi] = interval(a, &[], key)?;
        Some(if sign > 0.0 {
            [lo - t, hi - t]
        } else {
            [t - hi, t - lo]
        })
    };
    Ok(Effect {
        against: what.into(),
        mean: m,
        other: t,
        effect: sign * (m - t),
        ci95,
        seeds: a.len(),
        seeds_agreeing: Some([a.iter().filter(|&&x| sign * (x - t) > 0.0).count(), a.len()]),
    })
}

/// The run's length as a fraction of the thesis' for `agents` (see the module docs), and how
/// far a partial run got (the smallest of the agents' `done / total`).
fn scale_of(c: &Claim, f: &Found, m: Option<&RunMetrics>, agents: &[&str]) -> f64 {
    let mut frac = f.cfg.scale.min(1.0);
    if let (Some(thesis), Some(g)) = (c.thesis.length, f.cfg.grid()) {
        // The claim's agents' units; for a claim on a summary number (pointers, not agents),
        // every unit of the grid.
        let len = agents
            .iter()
            .filter_map(|a| g.agents.iter().find(|(n, _)| n == a).map(|x| x.1))
            .min()
            .or_else(|| g.agents.iter().map(|x| x.1).min());
        if let Some(len) = len {
            frac = frac.min(len as f64 / thesis as f64);
        }
    }
    if let Some(p) = m.and_then(|m| m.partial.as_ref()) {
        let ran = agents
            .iter()
            .filter_map(|a| p.horizon(a))
            .map(|h| h.done as f64 / h.total.max(1) as f64)
            .fold(1.0, f64::min);
        frac *= ran;
    }
    frac.min(1.0)
}

/// A percentage as the ledger prints it: `12.5 %`, `0.2 %`.
fn percent(x: f64) -> String {
    let p = x * 100.0;
    if p >= 10.0 || p == p.round() {
        format!("{p:.0} %")
    } else if p >= 1.0 {
        format!("{p:.1} %")
    } else {
        format!("{p:.2} %")
    }
}

/// Evaluate claim `c` on run `f`.
fn evaluate_run(c: &Claim, f: &Found) -> Result<Evaluation> {
    let mut notes = Vec::new();
    let exact = c.thesis.seeds == 0;
    let summary_path = f.dir.join(c.file.as_deref().unwrap_or("summary.json"));
    let mut metrics = None;
    // Each side's values per seed, or why they are missing.
    type Side = std::result::Result<Vec<f64>, String>;
    let (a, others): (Side, Vec<(String, Side)>) = if c.metric == "summary" {
        let file = c.file.as_deref().unwrap_or("summary.json");
        match std::fs::read_to_string(&summary_path) {
            Err(e) => (Err(format!("no {file}: {e}")), Vec::new()),
            Ok(text) => {
                let s: serde_json::Value =
                    serde_json::from_str(&text).map_err(|e| Error::Invalid {
                        path: summary_path.clone(),
                        message: e.to_string(),
                    })?;
                (
                    summary_values(&s, file, &c.agent),
                    c.than
                        .iter()
                        .map(|p| (p.clone(), summary_values(&s, file, p)))
                        .collect(),
                )
            }
        }
    } else {
        match summary::from_summary(&f.cfg, &f.dir) {
            Ok(m) => {
                let a = report_values(&m, c, &c.agent);
                let o = c
                    .than
                    .iter()
                    .map(|b| (b.clone(), report_values(&m, c, b)))
                    .collect();
                metrics = Some(m);
                (a, o)
            }
            Err(e) => (Err(format!("no metrics: {e}")), Vec::new()),
        }
    };
    let present: Vec<&str> = std::iter::once(c.agent.as_str())
        .chain(
            others
                .iter()
                .filter(|(_, v)| v.is_ok())
                .map(|(n, _)| n.as_str()),
        )
        .collect();
    let scale = scale_of(c, f, metrics.as_ref(), &present);
    let partial = metrics
        .as_ref()
        .and_then(|m| m.partial.as_ref())
        .map(|p| p.marker.clone());
    let key = |against: &str| format!("claims/{}/{}/{against}", c.id, f.cfg.name);
    let mut effects = Vec::new();
    match &a {
        Err(why) => notes.push(why.clone()),
        Ok(a) => match c.direction {
            Direction::Above | Direction::Below => {
                let t = c.threshold.expect("parse checks it");
                let sign = if c.direction == Direction::Above {
                    1.0
                } else {
                    -1.0
                };
                let what = format!("threshold {}", num(t));
                effects.push(against_constant(
                    a,
                    t,
                    sign,
                    &what,
                    &key("threshold"),
                    exact,
                )?);
            }
            Direction::Within => {
                let [lo, hi] = c.range.expect("parse checks it");
                // Inside the range: above its low end and below its high end.
                effects.push(against_constant(
                    a,
                    lo,
                    1.0,
                    &format!("low end {}", num(lo)),
                    &key("low"),
                    exact,
                )?);
                effects.push(against_constant(
                    a,
                    hi,
                    -1.0,
                    &format!("high end {}", num(hi)),
                    &key("high"),
                    exact,
                )?);
            }
            _ => {
                let better = metrics.as_ref().and_then(|m| {
                    m.metrics
                        .iter()
                        .find(|x| x.metric == c.metric)
                        .map(|x| x.better)
                });
                let sign = match (c.direction, better) {
                    (Direction::Higher, _) => 1.0,
                    (Direction::Lower, _) => -1.0,
                    (Direction::Better, Some(Better::Higher)) => 1.0,
                    (Direction::Better, _) => -1.0,
                    (Direction::Worse, Some(Better::Higher)) => -1.0,
                    (Direction::Worse, _) => 1.0,
                    _ => unreachable!("handled above"),
                };
                for (name, b) in &others {
                    match b {
                        Ok(b) => effects.push(compare(a, b, sign, name, &key(name), exact)?),
                        Err(why) => notes.push(why.clone()),
                    }
                }
            }
        },
    }
    let seeds = effects.iter().map(|e| e.seeds).min().unwrap_or(0);
    let wanted = match c.direction {
        Direction::Above | Direction::Below => 1,
        Direction::Within => 2,
        _ => c.than.len(),
    };
    let verdict = if effects.is_empty() {
        notes.push("nothing to compare: the statement cannot be evaluated on this run".into());
        Verdict::Inconclusive
    } else if exact {
        if effects.iter().all(|e| e.effect > 0.0) {
            Verdict::Supported
        } else {
            Verdict::Refuted
        }
    } else if seeds < MIN_SEEDS {
        notes.push(format!(
            "{seeds} seed{}: fewer than {MIN_SEEDS}, so nothing is ranked",
            if seeds == 1 { "" } else { "s" }
        ));
        Verdict::Inconclusive
    } else {
        let cis: Vec<[f64; 2]> = effects.iter().filter_map(|e| e.ci95).collect();
        if seeds == 3 {
            notes.push(
                "3 seeds: a percentile bootstrap interval of 3 values lies within their range, \
                 so the interval is the seed range at most"
                    .into(),
            );
        }
        if cis.iter().any(|ci| ci[1] < 0.0) {
            Verdict::Refuted
        } else if cis.iter().all(|ci| ci[0] > 0.0) {
            Verdict::Supported
        } else {
            notes.push("a 95 % interval straddles 0".into());
            Verdict::Inconclusive
        }
    };
    let mut label = verdict.word().to_string();
    let mut quals = Vec::new();
    if exact {
        quals.push("a computation, no seeds".to_string());
    } else if !effects.is_empty() && seeds < MIN_SEEDS {
        quals.push(format!("{seeds} seed{}", if seeds == 1 { "" } else { "s" }));
    }
    if scale < 0.999 {
        quals.push(format!("reduced ({})", percent(scale)));
    }
    if partial.is_some() {
        quals.push("partial: over what ran".into());
    }
    if !effects.is_empty() && effects.len() < wanted && verdict != Verdict::Refuted {
        quals.push(format!("{} of {} compared", effects.len(), wanted));
    }
    if !quals.is_empty() {
        label = format!("{label} — {}", quals.join(", "));
    }
    if let Some(m) = &metrics {
        notes.extend(m.notes.iter().filter(|n| n.starts_with("PARTIAL")).cloned());
    }
    Ok(Evaluation {
        run: f.rel.clone(),
        name: f.cfg.name.clone(),
        seeds,
        scale,
        partial,
        effects,
        verdict,
        label,
        notes,
    })
}

/// Evaluate `claims` over the run directories under `dirs` (each searched whole), then the
/// `combined` claims from their parts' verdicts (checked first: [`check_combined`]).
pub fn evaluate(claims: &[Claim], combined: &[Combined], dirs: &[PathBuf]) -> Result<Ledger> {
    check_combined(claims, combined, "<claims>")?;
    let mut found = Vec::new();
    let mut unreadable = Vec::new();
    for d in dirs {
        if !d.is_dir() {
            return Err(Error::Invalid {
                path: d.clone(),
                message: "no such directory (expected a directory holding run directories, \
                          e.g. docs/results)"
                    .into(),
            });
        }
        find(d, &mut found, &mut unreadable)?;
    }
    unreadable.sort();
    let mut results = Vec::new();
    for c in claims {
        let mut evals = Vec::new();
        for f in found.iter().filter(|f| is_figure(c, f)) {
            evals.push(evaluate_run(c, f)?);
        }
        // Nearest the thesis first: ≥ 3 seeds (or a computation), larger scale, more seeds.
        let enough = |e: &Evaluation| c.thesis.seeds == 0 || e.seeds >= MIN_SEEDS;
        evals.sort_by(|x, y| {
            enough(y)
                .cmp(&enough(x))
                .then(y.scale.total_cmp(&x.scale))
                .then(y.seeds.cmp(&x.seeds))
                .then(x.partial.is_some().cmp(&y.partial.is_some()))
                .then(x.run.cmp(&y.run))
        });
        let (verdict, label) = match evals.first() {
            Some(e) => (e.verdict, e.label.clone()),
            None => (Verdict::NotRun, Verdict::NotRun.word().to_string()),
        };
        results.push(ClaimResult {
            claim: c.clone(),
            verdict,
            label,
            evaluations: evals,
        });
    }
    let combined = combine_all(&results, combined);
    let mut counts = BTreeMap::new();
    for v in [
        Verdict::Supported,
        Verdict::Refuted,
        Verdict::Inconclusive,
        Verdict::NotRun,
    ] {
        let n = results.iter().filter(|r| r.verdict == v).count()
            + combined.iter().filter(|r| r.verdict == v).count();
        counts.insert(v.word().to_string(), n);
    }
    Ok(Ledger {
        dirs: dirs.iter().map(|d| d.display().to_string()).collect(),
        resamples: RESAMPLES,
        bootstrap_seed: BOOTSTRAP_SEED,
        claims: results,
        combined,
        counts,
        unreadable,
    })
}

/// Where a claim stands, as a combined claim reads it from its parts.
#[derive(Clone)]
struct Standing {
    verdict: Verdict,
    label: String,
    scale: Option<f64>,
    seeds: Option<[usize; 2]>,
    runs: Vec<String>,
    partial: bool,
    hinges_on: Vec<String>,
}

/// `v`'s items not yet in `into` appended to it, in order.
fn extend_unique(into: &mut Vec<String>, v: &[String]) {
    for x in v {
        if !into.contains(x) {
            into.push(x.clone());
        }
    }
}

/// The combined claims evaluated from the measured claims' `results` (parts checked by
/// [`check_combined`]: known, no cycle), in `combined`'s order.
fn combine_all(results: &[ClaimResult], combined: &[Combined]) -> Vec<CombinedResult> {
    let mut stand: BTreeMap<&str, Standing> = BTreeMap::new();
    for r in results {
        let e = r.evaluations.first();
        stand.insert(
            &r.claim.id,
            Standing {
                verdict: r.verdict,
                label: r.label.clone(),
                scale: e.map(|e| e.scale),
                seeds: e
                    .filter(|e| r.claim.thesis.seeds > 0 && !e.effects.is_empty())
                    .map(|e| [e.seeds, e.seeds]),
                runs: e.map(|e| vec![e.run.clone()]).unwrap_or_default(),
                partial: e.is_some_and(|e| e.partial.is_some()),
                hinges_on: r.claim.hinges_on.clone(),
            },
        );
    }
    let mut out: Vec<Option<CombinedResult>> = vec![None; combined.len()];
    // Each pass evaluates the combined claims whose parts all stand; with no cycle, every
    // pass adds at least one.
    while out.iter().any(Option::is_none) {
        let before = out.iter().filter(|o| o.is_some()).count();
        for (i, c) in combined.iter().enumerate() {
            if out[i].is_some() || !c.all_of.iter().all(|p| stand.contains_key(p.as_str())) {
                continue;
            }
            let parts: Vec<&Standing> = c.all_of.iter().map(|p| &stand[p.as_str()]).collect();
            let verdicts: Vec<Verdict> = parts.iter().map(|p| p.verdict).collect();
            let verdict = combine(&verdicts);
            let ran: Vec<&&Standing> = parts
                .iter()
                .filter(|p| p.verdict != Verdict::NotRun)
                .collect();
            let scale = ran
                .iter()
                .filter_map(|p| p.scale)
                .min_by(|a, b| a.total_cmp(b));
            let seeds = ran
                .iter()
                .filter_map(|p| p.seeds)
                .reduce(|a, b| [a[0].min(b[0]), a[1].max(b[1])]);
            let mut runs = Vec::new();
            let mut hinges_on = c.hinges_on.clone();
            for p in &parts {
                extend_unique(&mut runs, &p.runs);
                extend_unique(&mut hinges_on, &p.hinges_on);
            }
            let partial = ran.iter().any(|p| p.partial);
            let mut quals = Vec::new();
            if verdict != Verdict::NotRun {
                if ran.len() < parts.len() {
                    quals.push(format!("{} of {} parts run", ran.len(), parts.len()));
                }
                if let Some(x) = scale.filter(|&x| x < 0.999) {
                    quals.push(format!("reduced (down to {})", percent(x)));
                }
                if partial {
                    quals.push("a part partial".to_string());
                }
            }
            let mut label = verdict.word().to_string();
            if !quals.is_empty() {
                label = format!("{label} — {}", quals.join(", "));
            }
            let result = CombinedResult {
                claim: c.clone(),
                verdict,
                label: label.clone(),
                parts: c
                    .all_of
                    .iter()
                    .zip(&parts)
                    .map(|(id, p)| Part {
                        id: id.clone(),
                        verdict: p.verdict,
                        label: p.label.clone(),
                    })
                    .collect(),
                parts_run: ran.len(),
                scale,
                seeds,
                runs: runs.clone(),
                hinges_on: hinges_on.clone(),
            };
            stand.insert(
                &c.id,
                Standing {
                    verdict,
                    label,
                    scale,
                    seeds,
                    runs,
                    partial,
                    hinges_on,
                },
            );
            out[i] = Some(result);
        }
        assert!(
            out.iter().filter(|o| o.is_some()).count() > before,
            "check_combined rules out unknown parts and cycles"
        );
    }
    out.into_iter().flatten().collect()
}

/// Output formats of `cascade claims`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// The Markdown ledger (`docs/results/CLAIMS.md`).
    Md,
    /// The [`Ledger`] as JSON.
    Json,
    /// A self-contained HTML page with the ledger's table.
    Html,
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        report::parse_format(
            s,
            &[
                ("md", Format::Md),
                ("json", Format::Json),
                ("html", Format::Html),
            ],
        )
    }
}

/// An effect as the table prints it: `+12,956 [12,110, 13,859]` (positive: the claim's way).
fn effect_text(e: &Effect) -> String {
    let signed = |v: f64| {
        if v > 0.0 {
            format!("+{}", num(v))
        } else {
            num(v)
        }
    };
    match e.ci95 {
        Some([lo, hi]) => format!("{} [{}, {}]", signed(e.effect), num(lo), num(hi)),
        None => signed(e.effect),
    }
}

/// The counts line: `3 supported · 1 refuted · …`.
fn counts_text(l: &Ledger) -> String {
    ["supported", "refuted", "inconclusive", "not run"]
        .iter()
        .map(|k| format!("{} {k}", l.counts.get(*k).copied().unwrap_or(0)))
        .collect::<Vec<_>>()
        .join(" · ")
}

/// How many claims the ledger holds, in words: `66 claims`, `67 claims, 1 of them combining
/// others`.
fn total_text(l: &Ledger) -> String {
    let n = l.claims.len() + l.combined.len();
    match l.combined.len() {
        0 => format!("{n} claims"),
        m => format!("{n} claims, {m} of them combining others"),
    }
}

/// One row of the ledger: a measured claim or a combined one.
#[derive(Clone, Copy)]
enum Row<'a> {
    Measured(&'a ClaimResult),
    Combined(&'a CombinedResult),
}

/// A row's text: what every claim has, and its table cells.
struct Cells<'a> {
    id: &'a str,
    figure: &'a str,
    statement: &'a str,
    quote: &'a str,
    label: &'a str,
    hinges_on: &'a [String],
    effect: String,
    scale: String,
    seeds: String,
    runs: Vec<String>,
}

impl<'a> Row<'a> {
    /// The claim's id.
    fn id(&self) -> &'a str {
        match self {
            Row::Measured(r) => &r.claim.id,
            Row::Combined(r) => &r.claim.id,
        }
    }

    /// The row's text and table cells: effect, scale, seeds, run folders.
    fn cells(&self) -> Cells<'a> {
        match *self {
            Row::Measured(r) => {
                let c = &r.claim;
                let (effect, scale, seeds, runs) = match r.evaluations.first() {
                    None => ("–".into(), "–".into(), "–".into(), Vec::new()),
                    Some(e) => (
                        if e.effects.is_empty() {
                            "–".into()
                        } else {
                            e.effects
                                .iter()
                                .map(|x| format!("vs {}: {}", x.against, effect_text(x)))
                                .collect::<Vec<_>>()
                                .join("; ")
                        },
                        percent(e.scale),
                        if c.thesis.seeds == 0 || e.effects.is_empty() {
                            "–".into()
                        } else {
                            e.seeds.to_string()
                        },
                        vec![e.run.clone()],
                    ),
                };
                Cells {
                    id: &c.id,
                    figure: &c.figure,
                    statement: &c.statement,
                    quote: &c.quote,
                    label: &r.label,
                    hinges_on: &c.hinges_on,
                    effect,
                    scale,
                    seeds,
                    runs,
                }
            }
            Row::Combined(r) => {
                let c = &r.claim;
                Cells {
                    id: &c.id,
                    figure: &c.figure,
                    statement: &c.statement,
                    quote: &c.quote,
                    label: &r.label,
                    hinges_on: &r.hinges_on,
                    effect: r
                        .parts
                        .iter()
                        .map(|p| format!("{}: {}", p.id, p.verdict.word()))
                        .collect::<Vec<_>>()
                        .join("; "),
                    scale: format!(
                        "{} of {} parts run{}",
                        r.parts_run,
                        r.parts.len(),
                        r.scale
                            .map(|x| format!(", down to {}", percent(x)))
                            .unwrap_or_default()
                    ),
                    seeds: match r.seeds {
                        None => "–".into(),
                        Some([lo, hi]) if lo == hi => lo.to_string(),
                        Some([lo, hi]) => format!("{lo}–{hi}"),
                    },
                    runs: r.runs.clone(),
                }
            }
        }
    }
}

/// The ledger's rows: the claims in the file's order, each combined claim right after the
/// last of its parts.
fn rows(l: &Ledger) -> Vec<Row<'_>> {
    let mut rows: Vec<Row> = l.claims.iter().map(Row::Measured).collect();
    let mut placed = vec![false; l.combined.len()];
    while placed.iter().any(|p| !p) {
        let before = placed.iter().filter(|p| **p).count();
        for (i, c) in l.combined.iter().enumerate() {
            if placed[i] {
                continue;
            }
            let at: Option<Vec<usize>> = c
                .claim
                .all_of
                .iter()
                .map(|p| rows.iter().position(|r| r.id() == p))
                .collect();
            if let Some(at) = at {
                let after = at.into_iter().max().map_or(rows.len(), |k| k + 1);
                rows.insert(after, Row::Combined(c));
                placed[i] = true;
            }
        }
        if placed.iter().filter(|p| **p).count() == before {
            // Parts no row has (a ledger not made by `evaluate`): the rest at the end.
            for (i, c) in l.combined.iter().enumerate() {
                if !placed[i] {
                    rows.push(Row::Combined(c));
                    placed[i] = true;
                }
            }
        }
    }
    rows
}

/// The Markdown anchor of a claim's section.
fn anchor(id: &str) -> String {
    id.replace('_', "-").to_lowercase()
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The ledger as Markdown: the counts, one table row per claim, then each claim's details.
pub fn markdown(l: &Ledger) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Claims ledger\n");
    let _ = writeln!(
        s,
        "Generated by `cascade claims {}` from the committed run directories' `summary.json` \
         and `config.toml`, with the claims of `experiments/claims.toml`; do not edit by hand \
         (regenerate: `cascade claims docs/results --format md > docs/results/CLAIMS.md`).\n",
        l.dirs.join(" ")
    );
    let _ = writeln!(s, "**{}** (of {}).\n", counts_text(l), total_text(l));
    let _ = writeln!(
        s,
        "Effect: the difference of the means over seeds, signed so that **positive is the \
         claim's direction**, with its 95 % percentile bootstrap interval ({} resamples of each \
         agent's seeds, seed {}). Verdict: *supported* when every interval lies above 0, \
         *refuted* when one lies below 0, *inconclusive* when one straddles 0 or fewer than {} \
         seeds stand behind it (one seed ranks nothing), *not run* when no run directory's \
         resolved config is the figure's (matched by the config's kind and settings, not the \
         folder's name). Scale: the run's length as a fraction of the thesis' (of what ran, for \
         a partial run); a run below it says \"reduced\" in its verdict. With 3 seeds a \
         percentile interval is at most the range of the seeds' values. A combined claim \
         measures nothing itself: it is *refuted* when a part is, *supported* when every part \
         is, *not run* when no part ran and *inconclusive* otherwise; its effect column lists \
         its parts' verdicts.\n",
        l.resamples, l.bootstrap_seed, MIN_SEEDS
    );
    let _ = writeln!(
        s,
        "| claim | figure | verdict | effect [95 % CI] | scale | seeds | run folder | hinges on |"
    );
    let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    let rows = rows(l);
    for r in &rows {
        let c = r.cells();
        let runs = if c.runs.is_empty() {
            "–".to_string()
        } else {
            c.runs
                .iter()
                .map(|run| format!("[{run}]({run}/)"))
                .collect::<Vec<_>>()
                .join("; ")
        };
        let _ = writeln!(
            s,
            "| [{}](#{}) {} | {} | **{}** | {} | {} | {} | {} | {} |",
            c.id,
            anchor(c.id),
            md_escape(c.statement),
            c.figure,
            md_escape(c.label),
            md_escape(&c.effect),
            c.scale,
            c.seeds,
            runs,
            md_escape(&c.hinges_on.join("; "))
        );
    }
    if !l.unreadable.is_empty() {
        let _ = writeln!(s, "\nRun directories that could not be read:\n");
        for u in &l.unreadable {
            let _ = writeln!(s, "- {}", md_escape(u));
        }
    }
    let _ = writeln!(s, "\n## Claims\n");
    for row in &rows {
        let r = match row {
            Row::Measured(r) => r,
            Row::Combined(r) => {
                combined_details(&mut s, r);
                continue;
            }
        };
        let c = &r.claim;
        md_heading(&mut s, &c.id, &c.figure, &c.section, &c.quote, &c.statement);
        let what = match &c.setting {
            Some(x) => format!("`{}`, column “{}”", c.metric, x),
            None => format!("`{}`", c.metric),
        };
        let _ = writeln!(s, "- metric: {what}; window: {}", md_escape(&c.window));
        let _ = writeln!(
            s,
            "- thesis' scale: {}, {}",
            md_escape(&c.thesis.description),
            if c.thesis.seeds == 0 {
                "a computation (no seeds)".to_string()
            } else {
                format!("{} seeds", c.thesis.seeds)
            }
        );
        if !c.hinges_on.is_empty() {
            let _ = writeln!(s, "- hinges on: {}", md_escape(&c.hinges_on.join("; ")));
        }
        let _ = writeln!(s, "- verdict: **{}**", md_escape(&r.label));
        if r.evaluations.is_empty() {
            let _ = writeln!(
                s,
                "- no run directory has this figure's config (`{}`{})",
                c.config.kind,
                c.config
                    .settings
                    .iter()
                    .map(|(k, v)| format!(", {k} = {v}"))
                    .collect::<String>()
            );
        }
        for e in &r.evaluations {
            let _ = writeln!(
                s,
                "- [{}]({}/) (`{}`): {}; {} seed{}, scale {}",
                e.run,
                e.run,
                e.name,
                md_escape(&e.label),
                e.seeds,
                if e.seeds == 1 { "" } else { "s" },
                percent(e.scale)
            );
            for x in &e.effects {
                let agree = x
                    .seeds_agreeing
                    .map(|[k, n]| format!(", {k} of {n} seeds the claim's way"))
                    .unwrap_or_default();
                let _ = writeln!(
                    s,
                    "  - {} {} vs {} {}: effect {}{}",
                    c.agent,
                    num(x.mean),
                    x.against,
                    num(x.other),
                    effect_text(x),
                    agree
                );
            }
            for n in &e.notes {
                let _ = writeln!(s, "  - {}", md_escape(n));
            }
        }
        let _ = writeln!(s);
    }
    s
}

/// The head of a claim's section of the Markdown ledger: its id, figure, words and statement.
fn md_heading(s: &mut String, id: &str, figure: &str, section: &str, quote: &str, statement: &str) {
    let _ = writeln!(s, "### {id}\n");
    let _ = writeln!(s, "Fig {figure} (§{section}): “{}”\n", md_escape(quote));
    let _ = writeln!(s, "- statement: {}", md_escape(statement));
}

/// A combined claim's section of the Markdown ledger.
fn combined_details(s: &mut String, r: &CombinedResult) {
    let c = &r.claim;
    md_heading(s, &c.id, &c.figure, &c.section, &c.quote, &c.statement);
    let _ = writeln!(
        s,
        "- combines {} claims ({} run): supported when every one is, refuted when one is",
        r.parts.len(),
        r.parts_run
    );
    for p in &r.parts {
        let _ = writeln!(
            s,
            "  - [{}](#{}): {}",
            p.id,
            anchor(&p.id),
            md_escape(&p.label)
        );
    }
    if !r.hinges_on.is_empty() {
        let _ = writeln!(s, "- hinges on: {}", md_escape(&r.hinges_on.join("; ")));
    }
    let _ = writeln!(s, "- verdict: **{}**\n", md_escape(&r.label));
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The ledger as one self-contained HTML page (no external file, script or URL).
pub fn html(l: &Ledger) -> String {
    let mut s = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n<title>Claims \
         ledger</title>\n<style>body{font-family:sans-serif;margin:2em}table{border-collapse:\
         collapse}td,th{border:1px solid #999;padding:3px 8px;vertical-align:top}</style>\
         </head><body>\n<h1>Claims ledger</h1>\n",
    );
    let _ = writeln!(
        s,
        "<p><strong>{}</strong> (of {}). Effect: positive is the claim's direction, \
         [95 % percentile bootstrap interval, {} resamples, seed {}].</p>",
        escape(&counts_text(l)),
        escape(&total_text(l)),
        l.resamples,
        l.bootstrap_seed
    );
    s.push_str(
        "<table>\n<tr><th>claim</th><th>figure</th><th>verdict</th><th>effect [95 % CI]</th>\
         <th>scale</th><th>seeds</th><th>run folder</th><th>hinges on</th></tr>\n",
    );
    for r in rows(l) {
        let c = r.cells();
        let runs = if c.runs.is_empty() {
            "–".to_string()
        } else {
            c.runs.join("; ")
        };
        let _ = writeln!(
            s,
            "<tr><td><b>{}</b><br>{}<br><i>“{}”</i></td><td>{}</td><td><b>{}</b></td><td>{}</td>\
             <td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(c.id),
            escape(c.statement),
            escape(c.quote),
            escape(c.figure),
            escape(c.label),
            escape(&c.effect),
            escape(&c.scale),
            escape(&c.seeds),
            escape(&runs),
            escape(&c.hinges_on.join("; "))
        );
    }
    s.push_str("</table>\n</body></html>\n");
    s
}

/// `cascade claims`: the ledger of `claims` (default: the built-in file) over `dirs` in
/// `format`.
pub fn run(dirs: &[PathBuf], claims_file: Option<&Path>, format: Format) -> Result<String> {
    if dirs.is_empty() {
        return Err(Error::config(
            "<command line>",
            "claims",
            "expected at least one directory of run directories, e.g. docs/results",
        ));
    }
    let claims = match claims_file {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
            parse(&text, &p.display().to_string())?
        }
        None => parse(CLAIMS_TOML, "experiments/claims.toml")?,
    };
    let l = evaluate(&claims.claims, &claims.combined, dirs)?;
    Ok(match format {
        Format::Md => markdown(&l),
        Format::Json => serde_json::to_string_pretty(&l).expect("a ledger serialises") + "\n",
        Format::Html => html(&l),
    })
}
