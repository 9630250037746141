//! The bad-input corpus (`tests/corpus/bad_inputs.toml`): every bad config and command line
//! in it is refused with exactly one line on stderr naming the field, flag or path, a non-zero
//! exit status, no panic, and nothing changed: not the shared run directories it is pointed
//! at, not the case's `--out` tree, its own copies of runs, nor a canary directory beside
//! them (symbolic links compared as links, never followed).

mod common;

use std::fs;
use std::os::unix::ffi::OsStringExt;
use std::path::{Path, PathBuf};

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
    /// Steps that set the case up before it runs, each `[op, paths…]` with the placeholders
    /// substituted: `["symlink", target, link]`, `["hardlink", target, link]`,
    /// `["fifo", path]`, `["mkdir", path]`, `["write", path, text]`, `["remove", path]`
    /// (a file, link or whole directory).
    #[serde(default)]
    prepare: Vec<Vec<String>>,
}

/// Carry out one `prepare` step.
fn prepare(step: &[String]) {
    use std::os::unix::fs::symlink;
    match step {
        [op, target, link] if op == "symlink" => symlink(target, link).unwrap(),
        [op, target, link] if op == "hardlink" => fs::hard_link(target, link).unwrap(),
        [op, path] if op == "fifo" => {
            let c = std::ffi::CString::new(path.as_str()).unwrap();
            // SAFETY: mkfifo(3) on a NUL-terminated path.
            assert_eq!(
                unsafe { libc::mkfifo(c.as_ptr(), 0o644) },
                0,
                "mkfifo {path}"
            );
        }
        [op, path] if op == "mkdir" => fs::create_dir_all(path).unwrap(),
        [op, path, text] if op == "write" => fs::write(path, text).unwrap(),
        [op, path] if op == "remove" => {
            let p = Path::new(path);
            if fs::symlink_metadata(p).unwrap().is_dir() {
                fs::remove_dir_all(p).unwrap();
            } else {
                fs::remove_file(p).unwrap();
            }
        }
        other => panic!("unknown prepare step {other:?}"),
    }
}

/// What a tree holds, without following links: each entry's relative path with its kind
/// and bytes (a link: its target), sorted; empty for a missing root.
fn tree(root: &Path) -> Vec<(PathBuf, String, Vec<u8>)> {
    use std::os::unix::fs::{FileTypeExt, MetadataExt};
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = fs::read_dir(&d) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            let m = fs::symlink_metadata(&p).unwrap();
            let rel = p.strip_prefix(root).unwrap().to_path_buf();
            let t = m.file_type();
            let entry = if t.is_symlink() {
                (
                    "link".into(),
                    fs::read_link(&p).unwrap().into_os_string().into_vec(),
                )
            } else if t.is_dir() {
                stack.push(p.clone());
                ("dir".into(), Vec::new())
            } else if t.is_fifo() {
                ("fifo".into(), Vec::new())
            } else {
                (format!("file, {} links", m.nlink()), fs::read(&p).unwrap())
            };
            out.push((rel, entry.0, entry.1));
        }
    }
    out.sort();
    out
}

/// A copy of the run directory `from` at `to` (regular files only, as runs hold).
fn copy_tree(from: &Path, to: &Path) {
    for (p, bytes) in snapshot(from) {
        let dest = to.join(p.strip_prefix(from).unwrap());
        fs::create_dir_all(dest.parent().unwrap()).unwrap();
        fs::write(&dest, bytes).unwrap();
    }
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
    assert!(corpus.case.len() >= 185, "{} cases", corpus.case.len());

    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    fs::create_dir_all(&a).unwrap();
    fs::create_dir_all(&b).unwrap();
    let run = common::tiny_gridworld_run(&a, None);
    let stopped = common::tiny_gridworld_run(&b, Some(20));
    // {deep}: a finished deep Q-learning run (the kind `extend` lengthens).
    let deep = {
        let d = tmp.path().join("d");
        fs::create_dir_all(&d).unwrap();
        let cfg = write(&d, "deep.toml", TINY_DEEP_Q);
        common::run_quiet(&cfg, &d.join("out"));
        d.join("out/tiny_deep")
    };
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
    // {nan}: a copy of {run} with a NaN in a column a figure reads (issue 28).
    let nan = tmp.path().join("nan");
    for (p, bytes) in snapshot(&run) {
        let to = nan.join(p.strip_prefix(&run).unwrap());
        fs::create_dir_all(to.parent().unwrap()).unwrap();
        fs::write(&to, bytes).unwrap();
    }
    let log = nan.join("control/seed_3/epochs.csv");
    let text = fs::read_to_string(&log).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let col = lines[0]
        .split(',')
        .position(|h| h == "mean_length")
        .unwrap();
    let mut fields: Vec<&str> = lines[2].split(',').collect();
    fields[col] = "NaN";
    lines[2] = fields.join(",");
    fs::write(&log, lines.join("\n") + "\n").unwrap();
    let file = write(tmp.path(), "plain.txt", "not a run directory\n");
    let before = (
        snapshot(&run),
        snapshot(&stopped),
        snapshot(&cut),
        snapshot(&deep),
        snapshot(&nan),
    );

    let mut failures = Vec::new();
    for (i, case) in corpus.case.iter().enumerate() {
        let dir = tmp.path().join(format!("case_{i}"));
        fs::create_dir(&dir).unwrap();
        let cfg = config_text(case).map(|t| write(&dir, "case.toml", &t));
        let out = dir.join("out");
        // {canary}: a directory beside the case's --out that nothing may touch; {copy} and
        // {stopcopy}: the case's own copies of {run} and {stopped}, to be altered by
        // `prepare`.
        let canary = dir.join("canary");
        fs::create_dir_all(canary.join("sub")).unwrap();
        fs::write(canary.join("victim.csv"), "step,reward\n1,2\n").unwrap();
        fs::write(canary.join("sub/keep.txt"), "keep\n").unwrap();
        let (copy, stopcopy) = (dir.join("copy/tiny"), dir.join("stopcopy/tiny"));
        let uses = |p: &str| {
            case.args
                .iter()
                .chain(case.prepare.iter().flatten())
                .any(|a| a.contains(p))
        };
        if uses("{copy}") {
            copy_tree(&run, &copy);
        }
        if uses("{stopcopy}") {
            copy_tree(&stopped, &stopcopy);
        }
        let sub = |a: &str| {
            a.replace("{out}", out.to_str().unwrap())
                .replace("{run}", run.to_str().unwrap())
                .replace("{stopped}", stopped.to_str().unwrap())
                .replace("{stopcopy}", stopcopy.to_str().unwrap())
                .replace("{copy}", copy.to_str().unwrap())
                .replace("{cut}", cut.to_str().unwrap())
                .replace("{deep}", deep.to_str().unwrap())
                .replace("{canary}", canary.to_str().unwrap())
                .replace("{nan}", nan.to_str().unwrap())
                .replace("{file}", file.to_str().unwrap())
                .replace("{cfg}", cfg.as_deref().map_or("", |p| p.to_str().unwrap()))
        };
        for step in &case.prepare {
            prepare(&step.iter().map(|a| sub(a)).collect::<Vec<_>>());
        }
        let trees = || [&out, &canary, &dir.join("copy"), &dir.join("stopcopy")].map(|p| tree(p));
        let trees_before = trees();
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
        } else if trees() != trees_before {
            Some("changed files in --out, the canary or its run copies")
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
        (
            snapshot(&run),
            snapshot(&stopped),
            snapshot(&cut),
            snapshot(&deep),
            snapshot(&nan)
        ) == before,
        "a run directory changed"
    );
}
