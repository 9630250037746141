//! The bad-input corpus (`tests/corpus/bad_inputs.toml`): every bad config and command line
//! in it is refused with exactly one line on stderr naming the field, flag or path, a non-zero
//! exit status, no panic, and no file changed in the existing run directories it is pointed at.

mod common;

use std::fs;
use std::path::Path;

use common::{TINY_DEEP_Q, TINY_GRIDWORLD, TINY_PC, TINY_SAC, cascade, snapshot, write};

const EFFECTIVE_LR: &str = r#"
name = "elr"
[effective_lr]
horizon = 100
"#;

/// One `[[case]]` of the corpus.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    args: Vec<String>,
    #[serde(default)]
    base: Option<String>,
    #[serde(default)]
    set: toml::Table,
    #[serde(default)]
    text: Option<String>,
    expect: String,
}

#[derive(Debug, serde::Deserialize)]
struct Corpus {
    case: Vec<Case>,
}

/// `key` (dotted, with `[i]` indices: `a.b[0].c`) of `table` set to `value`.
fn set(table: &mut toml::Table, key: &str, value: toml::Value) {
    let mut parts: Vec<(&str, Option<usize>)> = Vec::new();
    for part in key.split('.') {
        match part.split_once('[') {
            Some((name, idx)) => {
                let i = idx.trim_end_matches(']').parse().expect("an index");
                parts.push((name, Some(i)));
            }
            None => parts.push((part, None)),
        }
    }
    let (last, inner) = parts.split_last().expect("a key");
    let mut here = table;
    for (name, idx) in inner {
        let v = here
            .entry(name.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let v = match idx {
            Some(i) => &mut v.as_array_mut().expect("an array")[*i],
            None => v,
        };
        here = v.as_table_mut().expect("a table");
    }
    match last.1 {
        Some(i) => here[last.0].as_array_mut().expect("an array")[i] = value,
        None => {
            here.insert(last.0.to_string(), value);
        }
    }
}

/// The case's config file text.
fn config_text(case: &Case) -> Option<String> {
    if let Some(t) = &case.text {
        return Some(t.clone());
    }
    let base = match case.base.as_deref()? {
        "gridworld" => TINY_GRIDWORLD,
        "deep_q" => TINY_DEEP_Q,
        "sac" => TINY_SAC,
        "pc" => TINY_PC,
        "effective_lr" => EFFECTIVE_LR,
        other => panic!("unknown base {other}"),
    };
    let mut table: toml::Table = base.parse().unwrap();
    for (k, v) in &case.set {
        set(&mut table, k, v.clone());
    }
    Some(toml::to_string(&table).unwrap())
}

#[test]
fn every_bad_input_of_the_corpus_is_one_clear_line_and_changes_nothing() {
    let text = fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus/bad_inputs.toml"),
    )
    .unwrap();
    let corpus: Corpus = toml::from_str(&text).unwrap();
    assert!(corpus.case.len() >= 60, "{} cases", corpus.case.len());

    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    fs::create_dir_all(&a).unwrap();
    fs::create_dir_all(&b).unwrap();
    let run = common::tiny_gridworld_run(&a, None);
    let stopped = common::tiny_gridworld_run(&b, Some(20));
    // {cut}: a copy of {run} whose first log lost its last byte (a row cut mid-line).
    let cut = tmp.path().join("cut");
    for (p, bytes) in snapshot(&run) {
        let to = cut.join(p.strip_prefix(&run).unwrap());
        fs::create_dir_all(to.parent().unwrap()).unwrap();
        fs::write(&to, bytes).unwrap();
    }
    let log = cut.join("control/seed_3/epochs.csv");
    let bytes = fs::read(&log).unwrap();
    fs::write(&log, &bytes[..bytes.len() - 1]).unwrap();
    let file = write(tmp.path(), "plain.txt", "not a run directory\n");
    let before = (snapshot(&run), snapshot(&stopped), snapshot(&cut));

    let mut failures = Vec::new();
    for (i, case) in corpus.case.iter().enumerate() {
        let dir = tmp.path().join(format!("case_{i}"));
        fs::create_dir(&dir).unwrap();
        let cfg = config_text(case).map(|t| write(&dir, "case.toml", &t));
        let out = dir.join("out");
        let sub = |a: &str| {
            a.replace("{out}", out.to_str().unwrap())
                .replace("{run}", run.to_str().unwrap())
                .replace("{stopped}", stopped.to_str().unwrap())
                .replace("{cut}", cut.to_str().unwrap())
                .replace("{file}", file.to_str().unwrap())
                .replace("{cfg}", cfg.as_deref().map_or("", |p| p.to_str().unwrap()))
        };
        let args: Vec<String> = case.args.iter().map(|a| sub(a)).collect();
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let res = cascade(&args);
        let err = String::from_utf8_lossy(&res.stderr);
        let line = err.trim();
        let problem = if res.status.success() {
            Some("exit status 0")
        } else if res.status.code().is_none() {
            Some("killed by a signal")
        } else if line.lines().count() != 1 {
            Some("not one line")
        } else if !line.contains(&case.expect) {
            Some("does not name what it should")
        } else if line.contains("panicked") || line.contains("backtrace") {
            Some("a panic")
        } else {
            None
        };
        if let Some(p) = problem {
            failures.push(format!(
                "case {i} {:?} (expect {:?}): {p}: {line}",
                case.args, case.expect
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        corpus.case.len(),
        failures.join("\n")
    );
    assert!(
        (snapshot(&run), snapshot(&stopped), snapshot(&cut)) == before,
        "a run directory changed"
    );
}
