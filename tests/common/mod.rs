//! Helpers shared by the end-to-end tests that drive the `cascade` binary.
// Each test crate uses its own subset of these.
#![allow(dead_code)]

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A small grid-world experiment: 5×5 grid, 4 epochs of 40 episodes, 2 seeds.
pub const TINY_GRIDWORLD: &str = r#"
name = "tiny"
seeds = [3, 4]
[gridworld]
checkpoint_every = 25
[gridworld.env]
size = 5
max_steps = 2000
[gridworld.schedule]
epochs = 4
episodes_per_epoch = 40
[gridworld.snapshot]
epoch = 2
fraction = 0.5
[gridworld.metrics]
good_policy_length = 8.0
window = 5
"#;

/// Run `cascade` with `args`.
pub fn cascade(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args(args)
        .output()
        .expect("cascade runs")
}

/// Run `cascade` with `args`, assert that it succeeded, and return its standard output.
pub fn ok(args: &[&str]) -> String {
    let out = cascade(args);
    assert!(
        out.status.success(),
        "cascade {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Write `text` to `dir/name` and return the path.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    fs::write(&p, text).unwrap();
    p
}

/// Assert that each of `files` exists under `dir`.
pub fn assert_has(dir: &Path, files: &[&str]) {
    for f in files {
        assert!(dir.join(f).exists(), "missing {}", dir.join(f).display());
    }
}

/// Every metrics file of a run directory (CSV and JSON) by relative path, sorted; timing
/// files and TensorBoard event files, which carry wall-clock times, excluded.
pub fn metrics_files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let name = p.strip_prefix(root).unwrap().display().to_string();
            if p.is_dir() {
                if p.file_name().unwrap() != "tb" {
                    stack.push(p);
                }
            } else if (name.ends_with(".csv") || name.ends_with(".json"))
                && !p
                    .file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("timing")
            {
                out.push((name, fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}
