//! `cascade report`: refresh each run directory's `summary.json` and figures from its units'
//! metrics files as `cascade plot` does, then tabulate the continual-learning metrics
//! ([`crate::analysis::report`]) of the runs against a reference.

use std::path::{Path, PathBuf};

use crate::analysis::report::{Format, Options, RunMetrics, build, csv, markdown, write};
use crate::analysis::summary::{self, Checked};
use crate::error::{Error, Result};

/// The metrics of a checked run directory, refreshing its `summary.json` (and figures and
/// `report.*`) from the units' metrics files first when it holds them, as `cascade plot`
/// does.
pub fn read(c: &Checked) -> Result<RunMetrics> {
    if c.has_units() {
        super::replot(c.dir())?;
    }
    let mut m = summary::from_summary(c.config(), c.dir())?;
    if !c.has_units() {
        m.notes.insert(
            0,
            "read from summary.json: the directory holds no units' metrics files (its per-seed \
             series are those the metrics files gave when it was plotted)"
                .into(),
        );
    }
    Ok(m)
}

/// `cascade report`: check every run directory and the reference ([`summary::check`]),
/// then read each ([`read`]), build the report,
/// write it into `opts.out` (default: the first run directory) and return the text of
/// `format` to print (for HTML, the page's path).
pub fn run(dirs: &[PathBuf], opts: &Options, format: Format) -> Result<String> {
    let first = dirs.first().ok_or_else(|| {
        Error::config(
            "<command line>",
            "report",
            "expected at least one run directory",
        )
    })?;
    // Refused before any directory is read (and so re-plotted) or written.
    if let Some(out) = &opts.out
        && out.exists()
        && !out.is_dir()
    {
        return Err(Error::Invalid {
            path: out.clone(),
            message: "--out is a file, not a directory: it names the directory to write \
                      report.md, report.csv, report.json (and report.html) into"
                .into(),
        });
    }
    let checked = dirs
        .iter()
        .map(|d| summary::check(d))
        .collect::<Result<Vec<_>>>()?;
    let same = |d: &Path| std::fs::canonicalize(d).unwrap_or_else(|_| d.to_owned());
    for (i, d) in dirs.iter().enumerate() {
        if let Some(e) = dirs[..i].iter().find(|e| same(e) == same(d)) {
            return Err(Error::Invalid {
                path: d.clone(),
                message: format!(
                    "given twice (as '{}' and '{}'): a report compares different run \
                     directories, and a run against itself differs by nothing; give each once",
                    e.display(),
                    d.display()
                ),
            });
        }
    }
    let reference = opts
        .reference
        .clone()
        .or_else(|| summary::configured_reference(checked[0].config(), first))
        .map(|r| summary::check(&r))
        .transpose()?;
    let runs = checked.iter().map(read).collect::<Result<Vec<_>>>()?;
    let reference = reference.as_ref().map(read).transpose()?;
    let r = build(&runs, reference.as_ref())?;
    let out = opts.out.as_deref().unwrap_or(first);
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    write(&r, out, format == Format::Html)?;
    Ok(match format {
        Format::Md => markdown(&r),
        Format::Csv => csv(&r),
        Format::Json => serde_json::to_string_pretty(&r).expect("a report serialises") + "\n",
        Format::Html => format!("{}\n", out.join("report.html").display()),
    })
}
