//! Damaging checkpoints and snapshots on purpose, for the tests that check they are refused:
//! the regions of a file (its length field, run state, stamp, checksum, format marker and
//! each tensor), seeded bit flips and cuts in them, and copies of a run directory to damage.
// Each test crate uses its own subset of these.
#![allow(dead_code)]

use std::fs;
use std::ops::Range;
use std::path::Path;

/// A seeded stream of numbers (SplitMix64), so a failing trial can be replayed.
pub struct Trials(u64);

impl Trials {
    /// The stream of `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// A number in `range` (non-empty).
    pub fn pick(&mut self, range: Range<usize>) -> usize {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        range.start + (z % (range.end - range.start) as u64) as usize
    }
}

/// The end of the JSON string whose contents start at `from` (the index of its closing
/// quote).
fn string_end(bytes: &[u8], from: usize) -> usize {
    let mut i = from;
    while bytes[i] != b'"' {
        i += if bytes[i] == b'\\' { 2 } else { 1 };
    }
    i
}

/// Where the metadata member `key` is in `bytes`: from its key's opening quote to its value's
/// closing quote (`whole`), or its value's contents only.
fn member(bytes: &[u8], key: &str, whole: bool) -> Option<Range<usize>> {
    let pattern = format!("\"{key}\":\"");
    let at = bytes
        .windows(pattern.len())
        .position(|w| w == pattern.as_bytes())?;
    let value = at + pattern.len();
    let end = string_end(bytes, value);
    Some(if whole { at..end + 1 } else { value..end })
}

/// The regions of a checkpoint or snapshot written by this version, by name: `length` (the
/// 8-byte header length), `run state` and `stamp` (their JSON in the header), `checksum` (its
/// key and value), `format marker`, and `tensor <name>` for each non-empty tensor's data.
pub fn regions(bytes: &[u8]) -> Vec<(String, Range<usize>)> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = &bytes[..8 + n];
    let mut out = vec![("length".to_string(), 0..8)];
    for (name, key, whole) in [
        ("run state", "cascade_state", false),
        ("stamp", "cascade_stamp", false),
        ("checksum", "cascade_crc32c", true),
        ("format marker", "cascade_format", true),
    ] {
        if let Some(r) = member(header, key, whole) {
            out.push((name.to_string(), r));
        }
    }
    let json: serde_json::Value = serde_json::from_slice(&header[8..]).unwrap();
    let mut tensors: Vec<(String, Range<usize>)> = json
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(k, v)| {
            let at = |i: usize| 8 + n + v["data_offsets"][i].as_u64().unwrap() as usize;
            (format!("tensor {k}"), at(0)..at(1))
        })
        .filter(|(_, r)| !r.is_empty())
        .collect();
    tensors.sort_by_key(|(_, r)| r.start);
    out.extend(tensors);
    out
}

/// Where the tensors' data starts in `bytes` (after the 8-byte length and the header).
pub fn data_start(bytes: &[u8]) -> usize {
    8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize
}

/// Copy the directory `from` to `to` (which must not exist), recursively.
pub fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            fs::copy(e.path(), target).unwrap();
        }
    }
}

/// Flip bit `bit` (counted from the file's first byte) of the file at `path`.
pub fn flip(path: &Path, bit: usize) {
    let mut bytes = fs::read(path).unwrap();
    bytes[bit / 8] ^= 1 << (bit % 8);
    fs::write(path, bytes).unwrap();
}

/// Cut the file at `path` to its first `len` bytes.
pub fn cut(path: &Path, len: usize) {
    let f = fs::OpenOptions::new().write(true).open(path).unwrap();
    f.set_len(len as u64).unwrap();
}

/// One damage to do to a copy of a file: a flipped bit in a region, or a cut.
#[derive(Debug, Clone)]
pub enum Damage {
    /// Flip this bit (of the whole file); the region's name.
    Flip(usize, String),
    /// Keep this many bytes (inside the tensors' data).
    Cut(usize),
}

impl Damage {
    /// Do it to the file at `path`.
    pub fn apply(&self, path: &Path) {
        match self {
            Damage::Flip(bit, _) => flip(path, *bit),
            Damage::Cut(len) => cut(path, *len),
        }
    }
}

/// `flips` seeded bit flips in each region of `bytes` (a file of this version: the regions
/// named by [`regions`], which must include the length, run state, stamp, checksum and at
/// least one tensor), then `cuts` cuts inside its tensors' data.
pub fn damages(bytes: &[u8], seed: u64, flips: usize, cuts: usize) -> Vec<Damage> {
    let regions = regions(bytes);
    let names: Vec<&str> = regions.iter().map(|(n, _)| n.as_str()).collect();
    for want in ["length", "run state", "stamp", "checksum", "format marker"] {
        assert!(names.contains(&want), "no {want} in {names:?}");
    }
    assert!(
        names.iter().any(|n| n.starts_with("tensor ")),
        "no tensor in {names:?}"
    );
    let mut trials = Trials::new(seed);
    let mut out = Vec::new();
    for (name, r) in &regions {
        for _ in 0..flips {
            out.push(Damage::Flip(
                trials.pick(r.start * 8..r.end * 8),
                name.clone(),
            ));
        }
    }
    for _ in 0..cuts {
        out.push(Damage::Cut(trials.pick(data_start(bytes) + 1..bytes.len())));
    }
    out
}

/// Every file under `root` with its bytes ([`crate::common::snapshot`]).
fn files(root: &Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    crate::common::snapshot(root)
}

/// Assert that every file under `root` is as in `before`, naming the first that is not.
pub fn assert_unchanged(root: &Path, before: &[(std::path::PathBuf, Vec<u8>)], what: &str) {
    let after = files(root);
    let names =
        |f: &[(std::path::PathBuf, Vec<u8>)]| f.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>();
    assert_eq!(
        names(&after),
        names(before),
        "{what}: files appeared or vanished"
    );
    for ((p, a), (_, b)) in after.iter().zip(before) {
        assert!(a == b, "{what}: {} changed", p.display());
    }
}

/// Assert that `out` failed with one line on standard error (no panic) holding each of
/// `needles`; `what` names the damage in the failure message.
pub fn assert_one_line(out: &std::process::Output, needles: &[&str], what: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{what}: accepted\n{err}");
    assert!(!err.contains("panicked"), "{what}: {err}");
    assert!(err.starts_with("error: "), "{what}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{what}: {err}");
    for n in needles {
        assert!(err.contains(n), "{what}: {n:?} not in {err}");
    }
}

/// `cascade resume <root> -q --threads 1 <extra>` refuses, in one line naming `unit` and its
/// checkpoint, as damaged; every file under `root` is left as it was; and `cascade status`
/// (table and `--json`) then shows `unit` as `damaged`, with the reason. `what` names the
/// damage in failure messages.
pub fn resume_refused_and_status_damaged(root: &Path, unit: &str, extra: &[&str], what: &str) {
    let before = files(root);
    let r = crate::common::path(root);
    let out = crate::common::cascade(&[&["resume", r, "-q", "--threads", "1"], extra].concat());
    let file = format!("{unit}/checkpoint.safetensors");
    assert_one_line(
        &out,
        &[
            &file,
            &format!("unit {unit}: damaged checkpoint: "),
            "not resuming",
        ],
        what,
    );
    assert_unchanged(root, &before, what);
    let j: serde_json::Value =
        serde_json::from_str(&crate::common::ok(&["status", r, "--json"])).unwrap();
    let u = j["units"]
        .as_array()
        .unwrap()
        .iter()
        .find(|u| u["unit"] == unit)
        .unwrap();
    assert_eq!(u["state"], "damaged", "{what}: {u}");
    let reason = u["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("damaged checkpoint: "),
        "{what}: {reason}"
    );
    let text = crate::common::ok(&["status", r]);
    let line = text.lines().find(|l| l.starts_with(unit)).unwrap();
    assert!(
        line.contains("damaged") && line.contains(reason),
        "{what}: {line}"
    );
    assert!(text.contains(" damaged, "), "{what}: {text}");
    assert_unchanged(root, &before, what);
}

/// For each of `damages` of the checkpoint of `unit` in the stopped run `root`: a copy of the
/// run under `scratch`, damaged so, refused by `resume` (with `extra` arguments) and shown as
/// damaged ([`resume_refused_and_status_damaged`]). Returns how many were tried.
pub fn each_damage_refused(
    root: &Path,
    unit: &str,
    extra: &[&str],
    scratch: &Path,
    damages: &[Damage],
) -> usize {
    for (k, d) in damages.iter().enumerate() {
        let copy = scratch
            .join(format!("trial_{k}"))
            .join(root.file_name().unwrap());
        copy_dir(root, &copy);
        d.apply(&copy.join(unit).join("checkpoint.safetensors"));
        resume_refused_and_status_damaged(&copy, unit, extra, &format!("{d:?}"));
        fs::remove_dir_all(copy.parent().unwrap()).unwrap();
    }
    damages.len()
}
