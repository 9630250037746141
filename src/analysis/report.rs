//! `cascade report`: continual-learning metrics of one or several run directories as tables
//! (agents as rows, settings as columns, the mean over seeds with bootstrap intervals), with
//! pairwise agent comparisons, rendered as Markdown, CSV, JSON and a self-contained HTML page.
//!
//! Each run directory's metrics come from [`crate::analysis::summary`] (one extractor per
//! experiment kind, over the per-seed series of its `summary.json`); this module only
//! tabulates and renders them:
//! - every cell is the mean over seeds with percentile bootstrap intervals at 90 % and 95 %
//!   ([`cl_metrics::bootstrap_mean`], [`RESAMPLES`] resamples), one seed giving a
//!   zero-width interval that the tables mark "(1 seed)";
//! - every pair of agents, in every setting, gets the difference of their means with its
//!   bootstrap intervals ([`cl_metrics::bootstrap_difference`]) and a verdict: *better* or
//!   *worse* when the 95 % interval excludes 0 (in the metric's good direction), *no clear
//!   difference* otherwise; each setting's ranking by mean is listed too, so a claim like "MTR
//!   best or second best" can be read off and checked;
//! - with a reference run ([`Options::reference`], e.g. the single-task run), a *forward
//!   transfer* table: [`cl_metrics::forward_transfer`] of each seed's area under its
//!   evaluation curve against the reference's mean area, both first mapped to `[0, 1]` by the
//!   lowest and highest evaluation of that setting over every run in the report and the
//!   reference (returns have no natural bounds); the reference agent is the one of the same
//!   name, or the reference's only agent; only the report's seeds are resampled.
//!
//! Determinism: every interval's resamples come from [`crate::rng::stream`] seeded with
//! [`BOOTSTRAP_SEED`] and keyed by the table, setting and agent(s), so the same inputs give
//! the same bytes in every format, whatever the order of the run directories.
//!
//! **Partial runs** ([`crate::analysis::partial`]): a run (or reference) whose `summary.json` says it is
//! not finished is measured over what ran ([`crate::analysis::summary`]), and says so in every
//! format: the Markdown and HTML titles end in "— PARTIAL" and a line per such run gives its
//! marker (each unfinished unit's `done of total`); `report.json` has [`Report::partial`]
//! (every unit's progress and each agent's horizon, as structured fields); `report.csv` has a
//! `partial` row per such run, its marker in the `verdict` column. A report of finished runs
//! has none of these.
//!
//! Refused before anything is read or written: the same run directory given twice (a report
//! compares different runs), and an `--out` that is a file.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::analysis::cl_metrics::{self, Curve, Interval};
use crate::analysis::partial::Completeness;
use crate::error::{Error, Result};
use crate::run::rundir;

/// Bootstrap resamples per interval (Continual World's 10,000).
pub const RESAMPLES: usize = 10_000;
/// The seed of every bootstrap stream.
pub const BOOTSTRAP_SEED: u64 = 16;

/// Which direction of a metric is good.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Better {
    /// Larger values are better (returns, transfer).
    Higher,
    /// Smaller values are better (times, forgetting).
    Lower,
}

/// One metric's raw numbers in one run: per agent and setting, one value per seed.
#[derive(Debug, Clone)]
pub struct MetricValues {
    /// Short identifier (`final_return`, `forgetting`, …); tables of several runs with the
    /// same identifier and settings are merged.
    pub metric: String,
    /// Heading.
    pub title: String,
    /// How it is computed, with its unit.
    pub definition: String,
    /// Its good direction.
    pub better: Better,
    /// Column names.
    pub settings: Vec<String>,
    /// Rows.
    pub agents: Vec<AgentValues>,
}

/// One agent's values of a metric: `values[setting][seed]` (an empty list: not defined).
#[derive(Debug, Clone)]
pub struct AgentValues {
    /// Agent name.
    pub agent: String,
    /// Per setting, the seeds' values.
    pub values: Vec<Vec<f64>>,
}

/// One agent's per-seed evaluation curves in one setting (`(steps, values)` per seed), for
/// areas under the curve and forward transfer.
#[derive(Debug, Clone)]
pub struct SettingCurves {
    /// Setting (a column name of the run's tables).
    pub setting: String,
    /// Agent name.
    pub agent: String,
    /// Per seed.
    pub curves: Vec<(Vec<f64>, Vec<f64>)>,
}

/// Everything one run directory contributes.
#[derive(Debug, Clone)]
pub struct RunMetrics {
    /// The run's name (its config's `name`).
    pub run: String,
    /// Its directory.
    pub dir: PathBuf,
    /// Seeds of the run.
    pub seeds: Vec<u64>,
    /// The tables.
    pub metrics: Vec<MetricValues>,
    /// Evaluation curves (for forward transfer).
    pub curves: Vec<SettingCurves>,
    /// Notes about the data (what was read, what is not defined and why).
    pub notes: Vec<String>,
    /// How far its units got, when it is not finished (from `summary.json`).
    pub partial: Option<Completeness>,
}

/// What `cascade report` was asked.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// The reference run of forward transfer (default: the first run's `reference` key, a
    /// sibling run directory).
    pub reference: Option<PathBuf>,
    /// Where the report files go (default: the first run directory).
    pub out: Option<PathBuf>,
}

/// A cell: mean over seeds with its 90 % and 95 % intervals.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Cell {
    /// Mean over seeds.
    pub mean: f64,
    /// 90 % interval.
    pub ci90: [f64; 2],
    /// 95 % interval.
    pub ci95: [f64; 2],
    /// Seeds behind it (1: the intervals have zero width).
    pub seeds: usize,
}

/// One row of a table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// The agent (prefixed by its run when the report has several).
    pub agent: String,
    /// One cell per setting (`None`: not defined).
    pub cells: Vec<Option<Cell>>,
}

/// `a − b` in one setting with its intervals.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    /// The setting.
    pub setting: String,
    /// First agent.
    pub a: String,
    /// Second agent.
    pub b: String,
    /// `mean(a) − mean(b)` with its intervals.
    pub difference: Cell,
    /// "a better", "a worse" (95 % interval excluding 0, in the good direction), "no clear
    /// difference", or [`UNTESTABLE`] with one seed on either side.
    pub verdict: String,
}

/// One metric's table.
#[derive(Debug, Clone, Serialize)]
pub struct Table {
    /// Identifier.
    pub metric: String,
    /// Heading.
    pub title: String,
    /// Definition.
    pub definition: String,
    /// Good direction.
    pub better: Better,
    /// Columns.
    pub settings: Vec<String>,
    /// Rows.
    pub rows: Vec<Row>,
    /// Per setting, the agents from best to worst by mean.
    pub ranking: Vec<Vec<String>>,
    /// Every pair of agents in every setting.
    pub comparisons: Vec<Comparison>,
}

/// A run of the report that is not finished.
#[derive(Debug, Clone, Serialize)]
pub struct PartialRun {
    /// The run's name.
    pub run: String,
    /// `run` (one of the report's runs) or `reference` (the forward-transfer reference).
    pub role: &'static str,
    /// Its units' progress, horizons and marker.
    #[serde(flatten)]
    pub completeness: Completeness,
}

impl PartialRun {
    /// The header line: `tiny: PARTIAL: control/seed_3 2 of 4 epochs…`.
    pub fn line(&self) -> String {
        let who = match self.role {
            "reference" => format!("reference {}", self.run),
            _ => self.run.clone(),
        };
        format!("{who}: {}", self.completeness.marker)
    }
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Run directories (as given).
    pub runs: Vec<String>,
    /// The forward-transfer reference, if any.
    pub reference: Option<String>,
    /// Bootstrap resamples per interval.
    pub resamples: usize,
    /// Seed of the bootstrap streams.
    pub bootstrap_seed: u64,
    /// The runs (and reference) not finished: measured over what ran (absent when none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub partial: Vec<PartialRun>,
    /// Notes of every run.
    pub notes: Vec<String>,
    /// The tables.
    pub tables: Vec<Table>,
    /// Figures (SVG files) of the run directories, for the HTML page.
    #[serde(skip)]
    pub figures: Vec<PathBuf>,
}

fn interval_cell(i90: Interval, i95: Interval) -> Cell {
    Cell {
        mean: i95.mean,
        ci90: [i90.lo, i90.hi],
        ci95: [i95.lo, i95.hi],
        seeds: i95.seeds,
    }
}

/// The mean of `xs` with both intervals, from the stream keyed `key`.
fn cell(xs: &[f64], key: &str) -> Result<Cell> {
    let mut rng = crate::rng::stream(BOOTSTRAP_SEED, key);
    let i90 = cl_metrics::bootstrap_mean(xs, RESAMPLES, 0.90, &mut rng)?;
    let mut rng = crate::rng::stream(BOOTSTRAP_SEED, key);
    let i95 = cl_metrics::bootstrap_mean(xs, RESAMPLES, 0.95, &mut rng)?;
    Ok(interval_cell(i90, i95))
}

fn difference(a: &[f64], b: &[f64], key: &str) -> Result<Cell> {
    let mut rng = crate::rng::stream(BOOTSTRAP_SEED, key);
    let i90 = cl_metrics::bootstrap_difference(a, b, RESAMPLES, 0.90, &mut rng)?;
    let mut rng = crate::rng::stream(BOOTSTRAP_SEED, key);
    let i95 = cl_metrics::bootstrap_difference(a, b, RESAMPLES, 0.95, &mut rng)?;
    Ok(interval_cell(i90, i95))
}

/// The verdict of a comparison with one seed on either side: its zero-width interval would
/// exclude 0 for any difference at all, so it says nothing.
pub const UNTESTABLE: &str = "not testable (one seed)";

fn verdict(d: &Cell, better: Better, seeds: (usize, usize)) -> &'static str {
    if seeds.0 < 2 || seeds.1 < 2 {
        return UNTESTABLE;
    }
    let [lo, hi] = d.ci95;
    let (up, down) = match better {
        Better::Higher => ("a better", "a worse"),
        Better::Lower => ("a worse", "a better"),
    };
    if lo > 0.0 {
        up
    } else if hi < 0.0 {
        down
    } else {
        "no clear difference"
    }
}

/// Tabulate `metrics` (the rows of one table, each labelled) into a [`Table`].
fn table(first: &MetricValues, rows: &[(String, &AgentValues)]) -> Result<Table> {
    let key = |parts: &[&str]| format!("{}/{}", first.metric, parts.join("/"));
    let mut out_rows = Vec::new();
    for (label, a) in rows {
        let mut cells = Vec::new();
        for (s, setting) in first.settings.iter().enumerate() {
            let xs = a.values.get(s).map(Vec::as_slice).unwrap_or(&[]);
            cells.push(if xs.is_empty() {
                None
            } else {
                Some(
                    cell(xs, &key(&[setting, label])).map_err(|e| {
                        Error::Run(format!("{}, {label}, {setting}: {e}", first.title))
                    })?,
                )
            });
        }
        out_rows.push(Row {
            agent: label.clone(),
            cells,
        });
    }
    let mut ranking = Vec::new();
    let mut comparisons = Vec::new();
    for (s, setting) in first.settings.iter().enumerate() {
        let mut present: Vec<(&str, f64)> = out_rows
            .iter()
            .filter_map(|r| Some((r.agent.as_str(), r.cells[s]?.mean)))
            .collect();
        present.sort_by(|x, y| match first.better {
            Better::Higher => y.1.total_cmp(&x.1),
            Better::Lower => x.1.total_cmp(&y.1),
        });
        ranking.push(present.iter().map(|p| p.0.to_string()).collect());
        for (i, (la, a)) in rows.iter().enumerate() {
            for (lb, b) in &rows[i + 1..] {
                let none = Vec::new();
                let xa = a.values.get(s).unwrap_or(&none);
                let xb = b.values.get(s).unwrap_or(&none);
                if xa.is_empty() || xb.is_empty() {
                    continue;
                }
                let d = difference(xa, xb, &key(&[setting, la, lb]))?;
                comparisons.push(Comparison {
                    setting: setting.clone(),
                    a: la.clone(),
                    b: lb.clone(),
                    verdict: verdict(&d, first.better, (xa.len(), xb.len())).into(),
                    difference: d,
                });
            }
        }
    }
    Ok(Table {
        metric: first.metric.clone(),
        title: first.title.clone(),
        definition: first.definition.clone(),
        better: first.better,
        settings: first.settings.clone(),
        rows: out_rows,
        ranking,
        comparisons,
    })
}

/// Forward transfer of every run's curves against the reference's, as metric values with
/// the index of their run. A setting whose evaluations are all equal (nothing to normalise
/// by) has none.
fn forward_transfer(
    runs: &[RunMetrics],
    reference: &RunMetrics,
) -> Result<Vec<(usize, MetricValues)>> {
    let mut out = Vec::new();
    for (index, run) in runs.iter().enumerate() {
        let settings: Vec<String> = dedup(run.curves.iter().map(|c| c.setting.clone()));
        let mut agents: Vec<AgentValues> = Vec::new();
        for (s, setting) in settings.iter().enumerate() {
            let refs: Vec<&SettingCurves> = reference
                .curves
                .iter()
                .filter(|c| &c.setting == setting)
                .collect();
            let all = run.curves.iter().chain(refs.iter().copied());
            let Some((lo, hi)) = bounds(all.filter(|c| &c.setting == setting)) else {
                continue;
            };
            for c in run.curves.iter().filter(|c| &c.setting == setting) {
                let r = match refs.iter().find(|r| r.agent == c.agent) {
                    Some(r) => *r,
                    None if refs.len() == 1 => refs[0],
                    None => continue,
                };
                let ref_auc = mean(&normalised_aucs(r, lo, hi)?);
                let ft: Vec<f64> = normalised_aucs(c, lo, hi)?
                    .into_iter()
                    .map(|a| cl_metrics::forward_transfer(a, ref_auc))
                    .filter(|v| !v.is_nan())
                    .collect();
                let row = match agents.iter().position(|a| a.agent == c.agent) {
                    Some(i) => &mut agents[i],
                    None => {
                        agents.push(AgentValues {
                            agent: c.agent.clone(),
                            values: vec![Vec::new(); settings.len()],
                        });
                        agents.last_mut().expect("just pushed")
                    }
                };
                row.values[s] = ft;
            }
        }
        if agents.is_empty() {
            continue;
        }
        out.push((
            index,
            MetricValues {
                metric: "forward_transfer".into(),
                title: "Forward transfer against the reference".into(),
                definition: format!(
                    "(AUC − AUC_ref) / (1 − AUC_ref) (Continual World), AUC the mean of the \
                 evaluation curve over its steps, mapped to [0, 1] by the lowest and highest \
                 evaluation of the setting in this report and the reference '{}'; AUC_ref the \
                 reference agent's mean over its seeds",
                    reference.run
                ),
                better: Better::Higher,
                settings,
                agents,
            },
        ));
    }
    Ok(out)
}

fn dedup(it: impl Iterator<Item = String>) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for s in it {
        if !out.contains(&s) {
            out.push(s);
        }
    }
    out
}

/// The lowest and highest evaluation of `curves`; `None` if they are all equal.
fn bounds<'a>(curves: impl Iterator<Item = &'a SettingCurves>) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in curves.flat_map(|c| c.curves.iter().flat_map(|(_, v)| v.iter())) {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    (lo < hi).then_some((lo, hi))
}

fn normalised_aucs(c: &SettingCurves, lo: f64, hi: f64) -> Result<Vec<f64>> {
    c.curves
        .iter()
        .filter(|(s, _)| s.len() >= 2)
        .map(|(s, v)| {
            let curve = Curve::new(s, v)?;
            let a = cl_metrics::auc(curve, s[0], s[s.len() - 1]);
            Ok(cl_metrics::normalise(a, lo, hi))
        })
        .collect()
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// Build the report of `runs` (with forward transfer against `reference`).
pub fn build(runs: &[RunMetrics], reference: Option<&RunMetrics>) -> Result<Report> {
    // A metric without settings (e.g. no evaluation yet) makes no table.
    let mut metrics: Vec<(&RunMetrics, MetricValues)> = runs
        .iter()
        .flat_map(|r| r.metrics.iter().map(move |m| (r, m.clone())))
        .filter(|(_, m)| !m.settings.is_empty())
        .collect();
    if let Some(reference) = reference {
        for (index, m) in forward_transfer(runs, reference)? {
            metrics.push((&runs[index], m));
        }
    }
    let several = runs.len() > 1;
    // Merge the tables of the same metric and settings, in order of first appearance.
    let mut groups: Vec<(String, Vec<String>, Vec<usize>)> = Vec::new();
    for (i, (_, m)) in metrics.iter().enumerate() {
        match groups
            .iter_mut()
            .find(|g| g.0 == m.metric && g.1 == m.settings)
        {
            Some(g) => g.2.push(i),
            None => groups.push((m.metric.clone(), m.settings.clone(), vec![i])),
        }
    }
    let mut tables = Vec::new();
    for (_, _, members) in &groups {
        let first = &metrics[members[0]].1;
        let rows: Vec<(String, &AgentValues)> = members
            .iter()
            .flat_map(|&i| {
                let (run, m) = &metrics[i];
                m.agents.iter().map(move |a| {
                    let label = if several {
                        format!("{}: {}", run.run, a.agent)
                    } else {
                        a.agent.clone()
                    };
                    (label, a)
                })
            })
            .collect();
        tables.push(table(first, &rows)?);
    }
    let mut figures = Vec::new();
    for r in runs {
        figures.extend(svg_files(&r.dir)?);
    }
    let partial = runs
        .iter()
        .map(|r| (r, "run"))
        .chain(reference.map(|r| (r, "reference")))
        .filter_map(|(r, role)| {
            Some(PartialRun {
                run: r.run.clone(),
                role,
                completeness: r.partial.clone()?,
            })
        })
        .collect();
    Ok(Report {
        runs: runs.iter().map(|r| r.run.clone()).collect(),
        reference: reference.map(|r| r.run.clone()),
        resamples: RESAMPLES,
        bootstrap_seed: BOOTSTRAP_SEED,
        partial,
        notes: runs
            .iter()
            .flat_map(|r| r.notes.iter().map(move |n| format!("{}: {n}", r.run)))
            .collect(),
        tables,
        figures,
    })
}

/// The `*.svg` files of a run directory, sorted by name.
fn svg_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "svg") && p.is_file())
        .collect();
    out.sort();
    Ok(out)
}

/// Output formats of `cascade report`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Markdown tables (`report.md`).
    Md,
    /// One CSV row per cell and per comparison (`report.csv`).
    Csv,
    /// The [`Report`] as JSON (`report.json`).
    Json,
    /// A self-contained page with the tables and the figures as inline SVG (`report.html`).
    Html,
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        parse_format(
            s,
            &[
                ("md", Format::Md),
                ("csv", Format::Csv),
                ("json", Format::Json),
                ("html", Format::Html),
            ],
        )
    }
}

/// The output format named `s` among `formats` (its name, its value), or the error a
/// `--format` prints: `expected md, csv, json or html, got 'x'` (the names in `formats`'
/// order). Shared by every command whose output has formats (`cascade report`, `cascade
/// claims`).
///
/// ```
/// use cascade_rl::analysis::report::parse_format;
/// let f = [("md", 1), ("json", 2), ("html", 3)];
/// assert_eq!(parse_format("json", &f), Ok(2));
/// assert_eq!(
///     parse_format("pdf", &f),
///     Err("expected md, json or html, got 'pdf'".to_string())
/// );
/// ```
pub fn parse_format<F: Copy>(s: &str, formats: &[(&str, F)]) -> std::result::Result<F, String> {
    match formats.iter().find(|(name, _)| *name == s) {
        Some(&(_, f)) => Ok(f),
        None => {
            let names: Vec<&str> = formats.iter().map(|(name, _)| *name).collect();
            let list = match names.split_last() {
                Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
                _ => names.concat(),
            };
            Err(format!("expected {list}, got '{s}'"))
        }
    }
}

/// A number as the tables print it: four significant digits, no exponent below 1e6.
pub fn num(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    let decimals = if a == 0.0 || a >= 1000.0 {
        0
    } else {
        (3 - a.log10().floor() as i32).clamp(0, 6) as usize
    };
    format!("{v:.decimals$}")
}

/// A cell as the tables print it; `most` is the table's largest seed count, and a cell with
/// fewer seeds (some had no value) says how many.
fn cell_text(c: &Option<Cell>, most: usize) -> String {
    match c {
        None => "–".into(),
        Some(c) if c.seeds == 1 => format!("{} (1 seed)", num(c.mean)),
        Some(c) => {
            let text = format!("{} [{}, {}]", num(c.mean), num(c.ci95[0]), num(c.ci95[1]));
            if c.seeds < most {
                format!("{text} (n = {})", c.seeds)
            } else {
                text
            }
        }
    }
}

fn better_text(b: Better) -> &'static str {
    match b {
        Better::Higher => "higher is better",
        Better::Lower => "lower is better",
    }
}

/// The report's title: `— PARTIAL` at the end when a run is not finished.
fn title(r: &Report) -> String {
    let title = format!("Continual-learning report: {}", r.runs.join(", "));
    if r.partial.is_empty() {
        title
    } else {
        format!("{title} — PARTIAL")
    }
}

/// The report as Markdown.
pub fn markdown(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# {}\n", title(r));
    for p in &r.partial {
        let _ = writeln!(s, "> {}\n", p.line());
    }
    let _ = writeln!(
        s,
        "Cells: mean over seeds [95 % percentile bootstrap interval, {} resamples of the \
         seeds, seed {}]; the 90 % intervals and every pairwise difference are in \
         `report.json` / `report.csv`. \"(1 seed)\": one seed, so the interval has zero width.",
        r.resamples, r.bootstrap_seed
    );
    if let Some(reference) = &r.reference {
        let _ = writeln!(s, "\nForward-transfer reference: `{reference}`.");
    }
    if !r.notes.is_empty() {
        s.push('\n');
    }
    for n in &r.notes {
        let _ = writeln!(s, "- {n}");
    }
    for t in &r.tables {
        let _ = writeln!(s, "\n## {} ({})\n", t.title, better_text(t.better));
        let _ = writeln!(s, "{}\n", t.definition);
        let _ = writeln!(s, "| agent | {} |", t.settings.join(" | "));
        let _ = writeln!(s, "| --- |{}", " --- |".repeat(t.settings.len()));
        let most = most_seeds(t);
        for row in &t.rows {
            let cells: Vec<String> = row.cells.iter().map(|c| cell_text(c, most)).collect();
            let _ = writeln!(s, "| {} | {} |", row.agent, cells.join(" | "));
        }
        let _ = writeln!(s);
        for line in verdict_lines(t) {
            let _ = writeln!(s, "- {line}");
        }
    }
    s
}

/// The most seeds behind any cell of `t` (cells with fewer say how many).
fn most_seeds(t: &Table) -> usize {
    t.rows
        .iter()
        .flat_map(|r| r.cells.iter().flatten().map(|c| c.seeds))
        .max()
        .unwrap_or(0)
}

/// Per setting with two agents or more: the ranking and the clear differences.
fn verdict_lines(t: &Table) -> Vec<String> {
    let mut lines = Vec::new();
    for (setting, order) in t.settings.iter().zip(&t.ranking) {
        if order.len() < 2 {
            continue;
        }
        let here = || t.comparisons.iter().filter(|c| &c.setting == setting);
        let untestable = here().any(|c| c.verdict == UNTESTABLE);
        let clear: Vec<String> = here()
            .filter(|c| c.verdict == "a better" || c.verdict == "a worse")
            .map(|c| {
                let (w, l) = if c.verdict == "a better" {
                    (&c.a, &c.b)
                } else {
                    (&c.b, &c.a)
                };
                format!("{w} better than {l}")
            })
            .collect();
        let clear = if untestable {
            "not testable with one seed".into()
        } else if clear.is_empty() {
            "none".into()
        } else {
            clear.join(", ")
        };
        lines.push(format!(
            "{setting}: best to worst {}; clear differences (95 % interval of the difference \
             excludes 0): {clear}",
            ranking_text(t, setting, order)
        ));
    }
    lines
}

/// `order` joined by "≻", or "=" between agents of equal means.
fn ranking_text(t: &Table, setting: &str, order: &[String]) -> String {
    let s = t.settings.iter().position(|x| x == setting).unwrap_or(0);
    let mean = |agent: &str| {
        t.rows
            .iter()
            .find(|r| r.agent == agent)
            .and_then(|r| r.cells[s])
            .map(|c| c.mean)
    };
    let mut text = order[0].clone();
    for w in order.windows(2) {
        let sep = if mean(&w[0]) == mean(&w[1]) {
            " = "
        } else {
            " ≻ "
        };
        text.push_str(sep);
        text.push_str(&w[1]);
    }
    text
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The report as CSV: one row per cell (`kind = cell`) and per comparison
/// (`kind = difference`, the agent column `a − b`).
pub fn csv(r: &Report) -> String {
    let mut s = String::from(
        "metric,kind,setting,agent,mean,ci90_lo,ci90_hi,ci95_lo,ci95_hi,seeds,verdict\n",
    );
    for p in &r.partial {
        let _ = writeln!(
            s,
            "partial,{},{},{},,,,,,,{}",
            p.role,
            csv_field(&p.completeness.counts),
            csv_field(&p.run),
            csv_field(&p.completeness.marker)
        );
    }
    let mut line = |metric: &str, kind: &str, setting: &str, agent: &str, c: &Cell, v: &str| {
        let f = [
            csv_field(metric),
            kind.into(),
            csv_field(setting),
            csv_field(agent),
            format!("{}", c.mean),
            format!("{}", c.ci90[0]),
            format!("{}", c.ci90[1]),
            format!("{}", c.ci95[0]),
            format!("{}", c.ci95[1]),
            c.seeds.to_string(),
            csv_field(v),
        ];
        let _ = writeln!(s, "{}", f.join(","));
    };
    for t in &r.tables {
        for row in &t.rows {
            for (setting, c) in t.settings.iter().zip(&row.cells) {
                if let Some(c) = c {
                    line(&t.metric, "cell", setting, &row.agent, c, "");
                }
            }
        }
        for c in &t.comparisons {
            let pair = format!("{} − {}", c.a, c.b);
            line(
                &t.metric,
                "difference",
                &c.setting,
                &pair,
                &c.difference,
                &c.verdict,
            );
        }
    }
    s
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The report as one self-contained HTML page (tables `#table-1`…, figures `#figure-1`…):
/// the Markdown's tables as `<table>`s and every
/// figure of the run directories inlined as SVG (no external file, style sheet, script, font
/// or URL; the SVG namespace attribute, which HTML does not need, is dropped so that the page
/// holds no URL at all).
pub fn html(r: &Report) -> Result<String> {
    let mut s =
        String::from("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n<title>");
    let title = title(r);
    let _ = write!(
        s,
        "{}</title>\n<style>body{{font-family:sans-serif;margin:2em;max-width:1250px}}\
         table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #999;\
         padding:3px 8px;text-align:right}}td:first-child,th:first-child{{text-align:left}}\
         figure{{margin:1em 0}}</style></head><body>\n<h1>{}</h1>\n<p>Cells: mean over seeds \
         [95 % percentile bootstrap interval, {} resamples of the seeds, seed {}]. \
         \"(1 seed)\": one seed, so the interval has zero width.</p>\n",
        escape(&title),
        escape(&title),
        r.resamples,
        r.bootstrap_seed
    );
    for p in &r.partial {
        let _ = writeln!(s, "<p><strong>{}</strong></p>", escape(&p.line()));
    }
    if let Some(reference) = &r.reference {
        let _ = writeln!(
            s,
            "<p>Forward-transfer reference: {}</p>",
            escape(reference)
        );
    }
    if !r.notes.is_empty() {
        s.push_str("<ul>\n");
        for n in &r.notes {
            let _ = writeln!(s, "<li>{}</li>", escape(n));
        }
        s.push_str("</ul>\n");
    }
    for (i, t) in r.tables.iter().enumerate() {
        let _ = writeln!(
            s,
            "<h2 id=\"table-{}\">{} ({})</h2>\n<p>{}</p>\n<table>\n<tr><th>agent</th>{}</tr>",
            i + 1,
            escape(&t.title),
            better_text(t.better),
            escape(&t.definition),
            t.settings
                .iter()
                .map(|x| format!("<th>{}</th>", escape(x)))
                .collect::<String>()
        );
        let most = most_seeds(t);
        for row in &t.rows {
            let _ = writeln!(
                s,
                "<tr><td>{}</td>{}</tr>",
                escape(&row.agent),
                row.cells
                    .iter()
                    .map(|c| format!("<td>{}</td>", escape(&cell_text(c, most))))
                    .collect::<String>()
            );
        }
        s.push_str("</table>\n<ul>\n");
        for line in verdict_lines(t) {
            let _ = writeln!(s, "<li>{}</li>", escape(&line));
        }
        s.push_str("</ul>\n");
    }
    for (i, f) in r.figures.iter().enumerate() {
        let svg = std::fs::read_to_string(f).map_err(|e| Error::io(f, e))?;
        let svg = svg.replacen(" xmlns=\"http://www.w3.org/2000/svg\"", "", 1);
        let name = f.file_name().unwrap_or_default().to_string_lossy();
        let _ = writeln!(
            s,
            "<figure id=\"figure-{}\">\n{}\n<figcaption>{}</figcaption></figure>",
            i + 1,
            svg.trim(),
            escape(&name)
        );
    }
    s.push_str("</body></html>\n");
    Ok(s)
}

/// Write `report.md`, `report.csv` and `report.json` (and `report.html` with
/// `html`) into `dir`.
pub fn write(r: &Report, dir: &Path, html_too: bool) -> Result<()> {
    rundir::write_atomic(&dir.join("report.md"), markdown(r).as_bytes())?;
    rundir::write_atomic(&dir.join("report.csv"), csv(r).as_bytes())?;
    rundir::write_json_atomic(&dir.join("report.json"), r)?;
    if html_too {
        rundir::write_atomic(&dir.join("report.html"), html(r)?.as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metric(better: Better, settings: &[&str], agents: &[(&str, Vec<Vec<f64>>)]) -> MetricValues {
        MetricValues {
            metric: "m".into(),
            title: "M".into(),
            definition: "a test metric".into(),
            better,
            settings: settings.iter().map(|s| s.to_string()).collect(),
            agents: agents
                .iter()
                .map(|(a, v)| AgentValues {
                    agent: a.to_string(),
                    values: v.clone(),
                })
                .collect(),
        }
    }

    fn run(dir: &Path, metrics: Vec<MetricValues>, curves: Vec<SettingCurves>) -> RunMetrics {
        RunMetrics {
            run: "r".into(),
            dir: dir.to_owned(),
            seeds: vec![0, 1, 2],
            metrics,
            curves,
            notes: vec![],
            partial: None,
        }
    }

    #[test]
    fn cells_comparisons_and_rankings_of_hand_made_values() {
        let tmp = tempfile::tempdir().unwrap();
        let m = metric(
            Better::Lower,
            &["s", "t"],
            &[
                ("a", vec![vec![1.0, 2.0, 3.0], vec![5.0]]),
                ("b", vec![vec![10.0, 11.0, 12.0], vec![]]),
            ],
        );
        let r = build(&[run(tmp.path(), vec![m], vec![])], None).unwrap();
        let t = &r.tables[0];
        let a = t.rows[0].cells[0].unwrap();
        assert_eq!((a.mean, a.seeds), (2.0, 3));
        assert!(1.0 <= a.ci95[0] && a.ci95[0] <= a.ci90[0] && a.ci90[1] <= a.ci95[1]);
        assert!(a.ci95[1] <= 3.0 && a.ci95[0] < 2.0 && 2.0 < a.ci95[1]);
        // Not defined: no cell, no comparison.
        assert!(t.rows[1].cells[1].is_none());
        assert_eq!(t.comparisons.len(), 1);
        let c = &t.comparisons[0];
        assert_eq!((c.a.as_str(), c.b.as_str()), ("a", "b"));
        assert_eq!(c.difference.mean, -9.0);
        // Lower is better and the whole interval is below 0: a is better.
        assert!(c.difference.ci95[1] < 0.0);
        assert_eq!(c.verdict, "a better");
        assert_eq!(t.ranking[0], ["a", "b"]);
        let md = markdown(&r);
        assert!(md.contains("| a | 2.000 [") && md.contains("| b | 11.00 ["));
        assert!(md.contains("a better than b"));
        assert!(md.contains("| 5.000 (1 seed) |") && md.contains("| – |"));
        // Same inputs, same bytes.
        let again = build(&[run(tmp.path(), r_metrics(), vec![])], None).unwrap();
        assert_eq!(
            serde_json::to_string(&again).unwrap(),
            serde_json::to_string(&build(&[run(tmp.path(), r_metrics(), vec![])], None).unwrap())
                .unwrap()
        );
    }

    fn r_metrics() -> Vec<MetricValues> {
        vec![metric(
            Better::Higher,
            &["s"],
            &[
                ("a", vec![vec![1.0, 2.0, 4.0]]),
                ("b", vec![vec![0.5, 3.0, 3.5]]),
            ],
        )]
    }

    #[test]
    fn one_seed_gives_zero_width_and_no_verdict() {
        let tmp = tempfile::tempdir().unwrap();
        let m = metric(
            Better::Higher,
            &["s"],
            &[("a", vec![vec![4.0]]), ("b", vec![vec![1.0]])],
        );
        let r = build(&[run(tmp.path(), vec![m], vec![])], None).unwrap();
        let t = &r.tables[0];
        let a = t.rows[0].cells[0].unwrap();
        assert_eq!((a.ci95, a.ci90, a.seeds), ([4.0, 4.0], [4.0, 4.0], 1));
        let d = &t.comparisons[0];
        assert_eq!(d.difference.ci95, [3.0, 3.0]);
        assert_eq!(d.verdict, UNTESTABLE);
        assert!(markdown(&r).contains("not testable with one seed"));
    }

    #[test]
    fn a_nan_is_an_error_naming_the_cell() {
        let tmp = tempfile::tempdir().unwrap();
        let m = metric(Better::Higher, &["s"], &[("a", vec![vec![1.0, f64::NAN]])]);
        let e = build(&[run(tmp.path(), vec![m], vec![])], None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("M, a, s") && e.contains("NaN"), "{e}");
    }

    #[test]
    fn forward_transfer_against_a_hand_made_reference() {
        let tmp = tempfile::tempdir().unwrap();
        let curve = |top: f64| (vec![0.0, 10.0], vec![0.0, top]);
        let mine = SettingCurves {
            setting: "s".into(),
            agent: "a".into(),
            curves: vec![curve(1.0), curve(1.0)],
        };
        let theirs = SettingCurves {
            setting: "s".into(),
            agent: "single".into(),
            curves: vec![curve(0.5)],
        };
        let me = run(tmp.path(), vec![], vec![mine]);
        let reference = run(tmp.path(), vec![], vec![theirs]);
        let r = build(&[me], Some(&reference)).unwrap();
        let t = r
            .tables
            .iter()
            .find(|t| t.metric == "forward_transfer")
            .unwrap();
        // Bounds [0, 1]; AUC 0.5 against the reference's 0.25: (0.5 − 0.25) / 0.75.
        let c = t.rows[0].cells[0].unwrap();
        assert!((c.mean - 1.0 / 3.0).abs() < 1e-12, "{c:?}");
        assert_eq!(r.reference.as_deref(), Some("r"));
    }

    #[test]
    fn html_is_self_contained_and_escaped() {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(
            tmp.path().join("f.svg"),
            "<svg width=\"10\" height=\"10\" xmlns=\"http://www.w3.org/2000/svg\"></svg>",
        )
        .unwrap();
        let mut m = metric(Better::Higher, &["x<y"], &[("a", vec![vec![1.0, 2.0]])]);
        m.title = "A & B".into();
        let r = build(&[run(tmp.path(), vec![m], vec![])], None).unwrap();
        let h = html(&r).unwrap();
        assert!(!h.contains("http"));
        assert!(h.contains("<th>x&lt;y</th>") && h.contains("A &amp; B"));
        assert!(h.contains("<figure id=\"figure-1\">\n<svg width=\"10\" height=\"10\"></svg>"));
        assert_eq!(h.matches("<table>").count(), 1);
        assert_eq!(Format::Html, "html".parse().unwrap());
        assert!("xml".parse::<Format>().is_err());
    }

    #[test]
    fn a_partial_run_is_marked_in_every_format_and_a_finished_one_in_none() {
        use crate::analysis::partial::{Completeness, Counts, UnitProgress, UnitState};
        let tmp = tempfile::tempdir().unwrap();
        let finished = build(&[run(tmp.path(), r_metrics(), vec![])], None).unwrap();
        for text in [
            markdown(&finished),
            csv(&finished),
            html(&finished).unwrap(),
        ] {
            assert!(!text.contains("PARTIAL"), "{text}");
        }
        let json = serde_json::to_string(&finished).unwrap();
        assert!(!json.contains("partial"), "{json}");

        let mut me = run(tmp.path(), r_metrics(), vec![]);
        me.partial = Completeness::of(
            Counts::Epochs,
            vec![UnitProgress {
                unit: "a/seed_0".into(),
                agent: "a".into(),
                seed: 0,
                done: 2,
                total: 4,
                state: UnitState::Partial,
            }],
        );
        let r = build(&[me], None).unwrap();
        let md = markdown(&r);
        assert!(
            md.starts_with(
                "# Continual-learning report: r — PARTIAL\n\n> r: PARTIAL: a/seed_0 2 of 4 epochs\n"
            ),
            "{md}"
        );
        assert!(csv(&r).contains("\npartial,run,epochs,r,,,,,,,PARTIAL: a/seed_0 2 of 4 epochs\n"));
        assert!(
            html(&r)
                .unwrap()
                .contains("<p><strong>r: PARTIAL: a/seed_0 2 of 4 epochs</strong></p>")
        );
        let v = serde_json::to_value(&r).unwrap();
        let p = &v["partial"][0];
        assert_eq!(
            (&p["run"], &p["role"], &p["counts"]),
            (&"r".into(), &"run".into(), &"epochs".into())
        );
        assert_eq!(p["units"][0]["done"], 2);
        assert_eq!(p["horizons"][0]["done"], 2);
    }

    #[test]
    fn numbers_keep_four_significant_digits() {
        assert_eq!(num(4724.687), "4725");
        assert_eq!(num(85.987), "85.99");
        assert_eq!(num(0.012345), "0.01235");
        assert_eq!(num(0.0), "0");
        assert_eq!(num(-2.5), "-2.500");
    }
}
