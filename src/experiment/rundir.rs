//! The run directory and its files: atomic writes, append-only metric logs that can be cut
//! back to a checkpoint, and checkpoints (safetensors with the run state as JSON metadata).
//!
//! Crash safety: every file other than an append-only log is written to a temporary name
//! ([`temp_sibling`]) and renamed over the old one, so a reader sees the old or the new file, never half of one. A
//! checkpoint records how long each log was when it was taken; on resume the logs are
//! truncated back to those lengths, so rows written after the last checkpoint (which the
//! resumed run writes again) are not duplicated.

use std::collections::HashMap;
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::config::ExperimentConfig;
use crate::error::{Error, Result};

/// The directory of one agent's run with one seed: `<root>/<agent>/seed_<seed>`.
pub fn run_dir(root: &Path, agent: &str, seed: u64) -> PathBuf {
    root.join(agent).join(format!("seed_{seed}"))
}

/// Options of one run (one agent, one seed) that are not part of its config.
#[derive(Debug, Clone, Default)]
pub struct RunControl {
    /// Stop (as if killed) after this many episodes of this invocation, without a final
    /// checkpoint. For resume tests.
    pub stop_after: Option<u64>,
    /// Progress bar, advanced by the experiment's unit (episodes or environment steps).
    pub progress: Option<indicatif::ProgressBar>,
    /// What this unit's checkpoints belong to; a checkpoint of another identity is refused.
    /// `None` (library use, tests) checks nothing.
    pub identity: Option<Identity>,
    /// The unit's length, for the progress its checkpoints record (`cascade status`).
    pub goal: Option<Goal>,
}

/// How long a unit runs, in the unit its loop counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Goal {
    /// Steps or episodes in all.
    pub total: u64,
    /// What is counted: `"steps"` or `"episodes"`.
    pub counts: &'static str,
}

/// What a checkpoint belongs to, written into it and checked on resume: the unit, the
/// settings it runs under and the crate version that wrote it.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Identity {
    /// The unit's directory relative to the run directory, `<agent>/seed_<seed>`: a checkpoint
    /// copied in from another unit's directory names a different one.
    pub unit: String,
    /// Every setting the unit's numbers depend on: the resolved config without the run's name,
    /// its seed list and the other agents' entries (so adding seeds or agents to a grid leaves
    /// the existing units resumable, while editing anything this unit reads does not).
    pub settings: serde_json::Value,
    /// `cascade-rl`'s version; a run is bit-identical only within one.
    pub version: String,
    /// The shard that wrote the checkpoint (`i/n`), for the record only: a unit a shard
    /// left unfinished may be resumed by any invocation.
    pub shard: Option<String>,
    /// The settings that only lengthen the run (JSON pointers into `settings`,
    /// [`ExperimentConfig::growable_lengths`]): a checkpoint stamped with a smaller number
    /// there belongs to this unit, and a finished one resumes (`cascade extend`). Not
    /// written into checkpoints.
    #[serde(skip)]
    pub growable: Vec<String>,
}

impl Identity {
    /// Why a checkpoint stamped `then` does not belong to `self`, in one line; `None` if it
    /// does.
    pub fn mismatch(&self, then: &Identity) -> Option<String> {
        if then.unit != self.unit {
            return Some(format!(
                "belongs to unit '{}', not '{}' (copied from another unit's directory?)",
                then.unit, self.unit
            ));
        }
        if then.version != self.version {
            return Some(format!(
                "was written by cascade-rl {}, this is {} (a run is bit-identical only within \
                 one version: resume it with {})",
                then.version, self.version, then.version
            ));
        }
        first_difference(&self.comparable(then), &self.settings, "").map(|(at, was, now)| {
            format!(
                "was taken under other settings: `{at}` was {was}, the config now says {now} \
                 (config.toml edited? put it back, or start a new run)"
            )
        })
    }

    /// `then`'s settings as this identity compares them: upgraded to this version's fields
    /// ([`ExperimentConfig::upgrade_unit_settings`]), and each growable setting that is
    /// smaller there taken from `self` (the run was lengthened since).
    fn comparable(&self, then: &Identity) -> serde_json::Value {
        let mut was = ExperimentConfig::upgrade_unit_settings(&then.settings);
        for (at, old, new) in self.growth(&was) {
            if old <= new
                && let (Some(v), Some(now)) = (was.pointer_mut(at), self.settings.pointer(at))
            {
                *v = now.clone();
            }
        }
        was
    }

    /// Whether `then` (which [`Self::mismatch`] accepts) was stamped with a smaller value of
    /// a growable setting: its unit has been lengthened since.
    pub fn lengthened_since(&self, then: &Identity) -> bool {
        let was = ExperimentConfig::upgrade_unit_settings(&then.settings);
        self.growth(&was).iter().any(|&(_, old, new)| old < new)
    }

    /// Each growable setting that is a number both in `was` and now: its path, then and now.
    fn growth(&self, was: &serde_json::Value) -> Vec<(&str, f64, f64)> {
        let number = |v: &serde_json::Value, at: &str| v.pointer(at).and_then(|v| v.as_f64());
        self.growable
            .iter()
            .filter_map(|at| Some((at.as_str(), number(was, at)?, number(&self.settings, at)?)))
            .collect()
    }
}

/// The first dotted path at which two JSON values differ, with both sides as text
/// (`absent` where one has no such key).
fn first_difference(
    a: &serde_json::Value,
    b: &serde_json::Value,
    at: &str,
) -> Option<(String, String, String)> {
    use serde_json::Value;
    let join = |k: &str| {
        if at.is_empty() {
            k.to_string()
        } else {
            format!("{at}.{k}")
        }
    };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().find_map(|k| match (x.get(k), y.get(k)) {
                (Some(u), Some(v)) => first_difference(u, v, &join(k)),
                (u, v) => {
                    let show = |w: Option<&Value>| w.map_or("absent".into(), |w| w.to_string());
                    Some((join(k), show(u), show(v)))
                }
            })
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (u, v))| first_difference(u, v, &format!("{at}[{i}]"))),
        _ if a == b => None,
        _ => Some((at.to_string(), a.to_string(), b.to_string())),
    }
}

/// A checkpoint's identity and the prefixes of the unit's append-only files it covers.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Stamp {
    /// What the checkpoint belongs to.
    pub identity: Identity,
    /// Each append-only file (path relative to the unit's directory) with its length and
    /// CRC-32C at the checkpoint.
    pub files: Vec<Covered>,
    /// Progress at the checkpoint, for `cascade status` (not checked on resume).
    #[serde(default)]
    pub progress: Option<Progress>,
}

/// A unit's progress as a checkpoint records it.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Progress {
    /// Steps or episodes done.
    pub done: u64,
    /// Steps or episodes in all.
    pub total: u64,
    /// What is counted: `steps` or `episodes`.
    pub counts: String,
    /// When the checkpoint was taken, seconds since the Unix epoch.
    pub unix_time: u64,
    /// Steps or episodes per second of wall time since the previous checkpoint of the same
    /// process (or its start).
    pub rate: f64,
}

/// One append-only file's prefix as a checkpoint recorded it.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Covered {
    /// Relative to the unit's directory.
    pub file: String,
    /// Bytes.
    pub len: u64,
    /// CRC-32C of those bytes.
    pub crc32c: u32,
}

/// CRC-32C of the first `len` bytes of `path` (read in blocks; the file may be longer).
pub fn crc32c_prefix(path: &Path, len: u64) -> Result<u32> {
    use std::io::Read;
    let mut f = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut buf = vec![0u8; 1 << 20];
    let (mut crc, mut left) = (0u32, len);
    while left > 0 {
        let want = buf.len().min(usize::try_from(left).unwrap_or(usize::MAX));
        let n = f.read(&mut buf[..want]).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            return Err(Error::Invalid {
                path: path.to_owned(),
                message: format!("shorter than the {len} bytes recorded at the checkpoint"),
            });
        }
        crc = crc32c::crc32c_append(crc, &buf[..n]);
        left -= n as u64;
    }
    Ok(crc)
}

/// An exclusive advisory lock (`flock`) on a lock file, held until dropped (or the process
/// ends, however it ends: the kernel releases it, so a dead process never leaves a lock
/// that blocks — its stale file is simply taken over). The file holds the holder's pid and
/// host for the message a second process gets, and is removed on drop.
#[derive(Debug)]
pub struct Lock {
    path: PathBuf,
    _file: File,
}

impl Lock {
    /// Take the lock at `path` (a file in an existing directory) for `what` (e.g. "unit
    /// pc/seed_0"), or fail at once, naming the holder.
    pub fn acquire(path: &Path, what: &str) -> Result<Self> {
        use std::os::unix::fs::MetadataExt;
        use std::os::unix::io::AsRawFd;
        loop {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(path)
                .map_err(|e| Error::io(path, e))?;
            // SAFETY: flock(2) on a descriptor this function owns.
            if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
                let e = std::io::Error::last_os_error();
                if e.kind() != std::io::ErrorKind::WouldBlock {
                    return Err(Error::io(path, e));
                }
                let holder = fs::read_to_string(path).unwrap_or_default();
                return Err(Error::Invalid {
                    path: path.to_owned(),
                    message: format!(
                        "{what} is in use by another cascade process ({}); wait for it to end \
                         or stop it",
                        match holder.trim() {
                            "" => "holder unknown",
                            h => h,
                        }
                    ),
                });
            }
            // A holder that released the lock removed the file first: if ours is no longer
            // the file at `path`, take the lock again on the one that is.
            let ours = file.metadata().map_err(|e| Error::io(path, e))?.ino();
            if fs::metadata(path).map(|m| m.ino()).ok() != Some(ours) {
                continue;
            }
            file.set_len(0).map_err(|e| Error::io(path, e))?;
            write!(file, "pid {} on {}", std::process::id(), hostname())
                .map_err(|e| Error::io(path, e))?;
            return Ok(Self {
                path: path.to_owned(),
                _file: file,
            });
        }
    }
}

impl Lock {
    /// Who holds the lock at `path` (`pid N on host H`), if anyone does: a probe that takes
    /// the lock for an instant if it is free, and neither creates nor removes the file.
    pub fn holder(path: &Path) -> Option<String> {
        use std::os::unix::io::AsRawFd;
        let file = File::open(path).ok()?;
        // SAFETY: flock(2) on a descriptor this function owns; closing it releases it.
        let free = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) } == 0;
        if free {
            return None;
        }
        let text = fs::read_to_string(path).unwrap_or_default();
        Some(match text.trim() {
            "" => "holder unknown".into(),
            h => h.to_string(),
        })
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        // Removed while still held; the lock goes when the file is closed, just after.
        let _ = fs::remove_file(&self.path);
    }
}

/// This machine's host name (for lock messages); `unknown host` if it cannot be read.
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname(2) writes at most `buf.len()` bytes into `buf`.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    match std::str::from_utf8(&buf[..end]) {
        Ok(h) if ok && !h.is_empty() => format!("host {h}"),
        _ => "unknown host".into(),
    }
}

/// A temporary name next to `path`, unique to this process and call:
/// `<name>.<pid>-<n>.tmp`, so concurrent writers of one file (shards of one run directory)
/// never share a temporary file.
pub fn temp_sibling(path: &Path) -> PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".{}-{n}.tmp", std::process::id()));
    PathBuf::from(tmp)
}

/// Remove the temporary files ([`temp_sibling`]) in `dir` that a killed writer left behind,
/// for the final names `keep` does not protect: the caller holds the lock that makes it the
/// only writer of the others (a unit's lock for its directory, the plot lock for figures).
/// Returns how many it removed.
pub fn remove_stale_temps(dir: &Path, keep: impl Fn(&str) -> bool) -> usize {
    let Ok(entries) = fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        // `<final name>.<pid>-<n>.tmp`, or `….tmp.png` for a figure (the PNG encoder goes by
        // the extension).
        let Some(stem) = name
            .strip_suffix(".tmp")
            .or_else(|| name.strip_suffix(".tmp.png"))
        else {
            continue;
        };
        let Some((final_name, tag)) = stem.rsplit_once('.') else {
            continue;
        };
        let ours = tag
            .split_once('-')
            .is_some_and(|(pid, n)| pid.parse::<u32>().is_ok() && n.parse::<u64>().is_ok());
        if ours && !keep(final_name) && fs::remove_file(e.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// Write `bytes` to a fresh temporary file next to `path` and sync it; the temporary file is
/// removed again if that fails.
fn write_temp(path: &Path, bytes: &[u8]) -> Result<PathBuf> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let tmp = temp_sibling(path);
    let written = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    match written {
        Ok(()) => Ok(tmp),
        Err(e) => {
            let _ = fs::remove_file(&tmp);
            Err(Error::io(&tmp, e))
        }
    }
}

/// Move the finished temporary file `tmp` over `path` (atomic on one file system); the
/// temporary file is removed if that fails.
pub fn rename_over(tmp: &Path, path: &Path) -> Result<()> {
    fs::rename(tmp, path).map_err(|e| {
        let _ = fs::remove_file(tmp);
        Error::io(path, e)
    })
}

/// Write `bytes` to `path` atomically (temporary file, then rename): a reader sees the old
/// file or the new one, never part of one, and no temporary file is left behind.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = write_temp(path, bytes)?;
    rename_over(&tmp, path)
}

/// Create `path` holding `bytes` only if it does not exist yet, atomically: the complete file
/// appears under its name at once (a hard link to a finished temporary file), so a concurrent
/// reader never sees part of it. `Ok(false)` if `path` already exists (left unchanged).
pub fn create_new_atomic(path: &Path, bytes: &[u8]) -> Result<bool> {
    let tmp = write_temp(path, bytes)?;
    let linked = fs::hard_link(&tmp, path);
    let _ = fs::remove_file(&tmp);
    match linked {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
        Err(e) => Err(Error::io(path, e)),
    }
}

/// Serialise `value` as pretty JSON and write it atomically.
pub fn write_json_atomic(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| Error::Run(format!("{}: cannot serialise: {e}", path.display())))?;
    write_atomic(path, text.as_bytes())
}

/// An append-only CSV log with a header line.
#[derive(Debug)]
pub struct CsvLog {
    path: PathBuf,
    out: BufWriter<File>,
    line: String,
}

impl CsvLog {
    /// Create (or overwrite) the log with its header.
    pub fn create(path: &Path, header: &[&str]) -> Result<Self> {
        if let Some(dir) = path.parent() {
            fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        let f = File::create(path).map_err(|e| Error::io(path, e))?;
        let mut log = Self {
            path: path.to_owned(),
            out: BufWriter::new(f),
            line: String::new(),
        };
        let header = header.join(",");
        writeln!(log.out, "{header}").map_err(|e| Error::io(path, e))?;
        Ok(log)
    }

    /// Reopen the log for appending after truncating it to `len` bytes (a checkpoint's
    /// record of its length). A log shorter than `len` has lost rows the checkpoint relies
    /// on: that is an error naming the file and both lengths, and the file is left as it is.
    pub fn resume(path: &Path, len: u64) -> Result<Self> {
        let f = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        check_len(path, len, "log")?;
        f.set_len(len).map_err(|e| Error::io(path, e))?;
        let mut f = f;
        use std::io::Seek;
        f.seek(std::io::SeekFrom::End(0))
            .map_err(|e| Error::io(path, e))?;
        Ok(Self {
            path: path.to_owned(),
            out: BufWriter::new(f),
            line: String::new(),
        })
    }

    /// Append one row of numbers; `None` is written as an empty field.
    pub fn row(&mut self, fields: &[Option<f64>]) -> Result<()> {
        use std::fmt::Write as _;
        self.line.clear();
        for (i, v) in fields.iter().enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            if let Some(v) = v {
                // `{}` on f64 prints the shortest string that reads back to the same value.
                let _ = write!(self.line, "{v}");
            }
        }
        self.line.push('\n');
        self.out
            .write_all(self.line.as_bytes())
            .map_err(|e| Error::io(&self.path, e))
    }

    /// The log's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flush and return the file's length in bytes.
    pub fn flush(&mut self) -> Result<u64> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))?;
        self.out
            .get_ref()
            .metadata()
            .map(|m| m.len())
            .map_err(|e| Error::io(&self.path, e))
    }
}

/// Check that the append-only file at `path` (a `what`: "log", "event file") is at least the
/// `len` bytes a checkpoint recorded: shorter means data the checkpoint relies on was lost,
/// an error naming the file and both lengths (resume never pads).
pub fn check_len(path: &Path, len: u64, what: &str) -> Result<()> {
    let actual = fs::metadata(path).map_err(|e| Error::io(path, e))?.len();
    if actual < len {
        return Err(Error::Invalid {
            path: path.to_owned(),
            message: format!(
                "{what} is {actual} bytes, shorter than the {len} bytes recorded at the \
                 checkpoint (data was lost; not resuming)"
            ),
        });
    }
    Ok(())
}

/// The length of the first `len` bytes of the CSV log at `path` without their last row: the
/// length to resume it at to drop that row (a lengthened unit's partial last epoch). An
/// error if those bytes hold no row after the header, or do not end a line.
pub fn len_before_last_row(path: &Path, len: u64) -> Result<u64> {
    check_len(path, len, "log")?;
    let bytes = fs::read(path).map_err(|e| Error::io(path, e))?;
    let kept = &bytes[..len as usize];
    let bad = |message: &str| Error::Invalid {
        path: path.to_owned(),
        message: format!("{message} in its first {len} bytes; not resuming"),
    };
    let body = kept
        .strip_suffix(b"\n")
        .ok_or_else(|| bad("no complete last row"))?;
    let start = body.iter().rposition(|&b| b == b'\n').map(|i| i + 1);
    match start {
        Some(i) => Ok(i as u64),
        None => Err(bad("no row after the header")),
    }
}

/// A numeric table read back from a [`CsvLog`]: column names and rows (empty fields `None`).
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Column names.
    pub header: Vec<String>,
    /// Rows of values.
    pub rows: Vec<Vec<Option<f64>>>,
}

/// Read a CSV written by [`CsvLog`].
pub fn read_csv(path: &Path) -> Result<Table> {
    let text = fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let bad = |message: String| Error::Invalid {
        path: path.to_owned(),
        message,
    };
    // A log gets whole lines (each row is one write into a line-sized buffer), so a file
    // that does not end in a newline was cut: its last row cannot be trusted.
    if !text.is_empty() && !text.ends_with('\n') {
        return Err(bad(format!(
            "line {}: the last row is cut off mid-line (the file was truncated or is being \
             written); `cascade resume` cuts a log back to its last checkpoint",
            text.lines().count()
        )));
    }
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .ok_or_else(|| Error::Invalid {
            path: path.to_owned(),
            message: "empty CSV file".into(),
        })?
        .split(',')
        .map(str::to_owned)
        .collect();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let row = line
            .split(',')
            .map(|f| {
                if f.is_empty() {
                    Ok(None)
                } else {
                    f.parse().map(Some)
                }
            })
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| bad(format!("line {}: {e}", i + 2)))?;
        if row.len() != header.len() {
            return Err(bad(format!(
                "line {}: {} fields, the header has {}",
                i + 2,
                row.len(),
                header.len()
            )));
        }
        rows.push(row);
    }
    Ok(Table { header, rows })
}

/// A tensor to store in a checkpoint.
#[derive(Debug, Clone, Copy)]
pub enum Tensor<'a> {
    /// 32-bit floats (network weights, Adam moments).
    F32(&'a [f32]),
    /// 64-bit floats (Q-tables).
    F64(&'a [f64]),
}

/// The metadata key holding the run state.
const STATE_KEY: &str = "cascade_state";
/// The metadata key holding the [`Stamp`].
const STAMP_KEY: &str = "cascade_stamp";

/// Write a checkpoint atomically: named tensors plus `state` (and the `stamp`, if any) as
/// JSON in the metadata.
pub fn save_checkpoint(
    path: &Path,
    tensors: &[(&str, Tensor<'_>)],
    state: &impl Serialize,
    stamp: Option<&Stamp>,
) -> Result<()> {
    fn json(v: &impl Serialize) -> Result<String> {
        serde_json::to_string(v).map_err(|e| Error::Run(format!("checkpoint state: {e}")))
    }
    let state = json(state)?;
    let bytes: Vec<(String, Vec<u8>, Dtype, usize)> = tensors
        .iter()
        .map(|(name, t)| match t {
            Tensor::F32(x) => (
                name.to_string(),
                x.iter().flat_map(|v| v.to_le_bytes()).collect(),
                Dtype::F32,
                x.len(),
            ),
            Tensor::F64(x) => (
                name.to_string(),
                x.iter().flat_map(|v| v.to_le_bytes()).collect(),
                Dtype::F64,
                x.len(),
            ),
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(name, b, dtype, n)| {
            TensorView::new(*dtype, vec![*n], b)
                .map(|v| (name.clone(), v))
                .map_err(|e| Error::Run(format!("checkpoint tensor {name}: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut meta = HashMap::from([(STATE_KEY.to_string(), state)]);
    if let Some(stamp) = stamp {
        meta.insert(STAMP_KEY.to_string(), json(stamp)?);
    }
    let out = safetensors::serialize(views, Some(meta))
        .map_err(|e| Error::Run(format!("checkpoint: {e}")))?;
    write_atomic(path, &out)
}

/// A checkpoint read back: the tensors by name and the run state.
#[derive(Debug)]
pub struct Loaded<S> {
    /// 64-bit tensors.
    pub f64s: HashMap<String, Vec<f64>>,
    /// 32-bit tensors.
    pub f32s: HashMap<String, Vec<f32>>,
    /// The run state.
    pub state: S,
    /// What the checkpoint belongs to; `None` in a checkpoint of a version before stamps
    /// (accepted unchecked).
    pub stamp: Option<Stamp>,
}

/// What `cascade status` reads of a checkpoint: its header only, not its tensors.
#[derive(Debug, Clone)]
pub struct Head {
    /// Whether it is the unit's final checkpoint.
    pub finished: bool,
    /// The run state's `step` or `episode` (progress for checkpoints without a stamp).
    pub done: Option<u64>,
    /// Its stamp, if it has one.
    pub stamp: Option<Stamp>,
    /// The file's modification time, seconds since the Unix epoch.
    pub modified: Option<u64>,
}

/// Read the header of the checkpoint at `path` (8 bytes of length, then the JSON header with
/// the metadata) without its tensors; `Ok(None)` if there is none.
pub fn read_checkpoint_head(path: &Path) -> Result<Option<Head>> {
    use std::io::Read;
    let mut f = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(path, e)),
    };
    let bad = |message: String| Error::Invalid {
        path: path.to_owned(),
        message,
    };
    let mut len = [0u8; 8];
    f.read_exact(&mut len)
        .map_err(|e| bad(format!("not a checkpoint: {e}")))?;
    let len = u64::from_le_bytes(len);
    let file_len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    if len > file_len.saturating_sub(8) {
        return Err(bad(
            "not a checkpoint: its header is longer than the file".into()
        ));
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header)
        .map_err(|e| bad(format!("not a checkpoint: {e}")))?;
    let header: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| bad(format!("not a checkpoint: {e}")))?;
    let meta = &header["__metadata__"];
    let state: serde_json::Value = meta[STATE_KEY]
        .as_str()
        .and_then(|t| serde_json::from_str(t).ok())
        .ok_or_else(|| bad("checkpoint has no run state".into()))?;
    let stamp = match meta[STAMP_KEY].as_str() {
        None => None,
        Some(t) => {
            Some(serde_json::from_str(t).map_err(|e| bad(format!("checkpoint stamp: {e}")))?)
        }
    };
    let modified = f
        .metadata()
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_secs());
    Ok(Some(Head {
        finished: state["finished"].as_bool().unwrap_or(false),
        done: state["step"].as_u64().or(state["episode"].as_u64()),
        stamp,
        modified,
    }))
}

/// Read a checkpoint written by [`save_checkpoint`]; `Ok(None)` if there is none at `path`.
pub fn load_checkpoint<S: DeserializeOwned>(path: &Path) -> Result<Option<Loaded<S>>> {
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(path, e)),
    };
    let bad = |message: String| Error::Invalid {
        path: path.to_owned(),
        message,
    };
    let (_, meta) =
        SafeTensors::read_metadata(&bytes).map_err(|e| bad(format!("not a checkpoint: {e}")))?;
    let state_json = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get(STATE_KEY))
        .ok_or_else(|| bad("checkpoint has no run state".into()))?;
    let state =
        serde_json::from_str(state_json).map_err(|e| bad(format!("checkpoint run state: {e}")))?;
    let stamp = match meta.metadata().as_ref().and_then(|m| m.get(STAMP_KEY)) {
        None => None,
        Some(text) => {
            Some(serde_json::from_str(text).map_err(|e| bad(format!("checkpoint stamp: {e}")))?)
        }
    };
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(format!("not a checkpoint: {e}")))?;
    let (mut f64s, mut f32s) = (HashMap::new(), HashMap::new());
    for (name, view) in st.tensors() {
        match view.dtype() {
            Dtype::F64 => {
                let v = view
                    .data()
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                    .collect();
                f64s.insert(name, v);
            }
            Dtype::F32 => {
                let v = view
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                    .collect();
                f32s.insert(name, v);
            }
            d => return Err(bad(format!("tensor {name} has unsupported dtype {d:?}"))),
        }
    }
    Ok(Some(Loaded {
        f64s,
        f32s,
        state,
        stamp,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoint_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("ck.safetensors");
        assert!(load_checkpoint::<u32>(&p).unwrap().is_none());
        let a = [1.5f64, -2.0, f64::MIN_POSITIVE];
        let b = [0.25f32; 3];
        save_checkpoint(
            &p,
            &[("a", Tensor::F64(&a)), ("b", Tensor::F32(&b))],
            &42u32,
            None,
        )
        .unwrap();
        let l: Loaded<u32> = load_checkpoint(&p).unwrap().unwrap();
        assert_eq!(l.state, 42);
        assert_eq!(l.f64s["a"], a);
        assert_eq!(l.f32s["b"], b);
        assert!(!dir.path().join("ck.safetensors.tmp").exists());
    }

    #[test]
    fn csv_resume_truncates_to_checkpointed_length() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.csv");
        let mut log = CsvLog::create(&p, &["a", "b"]).unwrap();
        log.row(&[Some(1.0), None]).unwrap();
        let len = log.flush().unwrap();
        log.row(&[Some(2.0), Some(0.1)]).unwrap();
        log.flush().unwrap();
        drop(log);
        let mut log = CsvLog::resume(&p, len).unwrap();
        log.row(&[Some(3.0), Some(1e-300)]).unwrap();
        log.flush().unwrap();
        let t = read_csv(&p).unwrap();
        assert_eq!(t.header, ["a", "b"]);
        assert_eq!(
            t.rows,
            vec![vec![Some(1.0), None], vec![Some(3.0), Some(1e-300)]]
        );
    }

    #[test]
    fn a_log_shorter_than_its_checkpoint_is_an_error_not_padding() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.csv");
        let mut log = CsvLog::create(&p, &["a"]).unwrap();
        log.row(&[Some(1.0)]).unwrap();
        let len = log.flush().unwrap();
        drop(log);
        let before = fs::read(&p).unwrap();
        let err = CsvLog::resume(&p, len + 7).unwrap_err().to_string();
        assert!(err.contains("m.csv"), "{err}");
        assert!(
            err.contains(&format!("{len} bytes")) && err.contains(&format!("{} bytes", len + 7)),
            "{err}"
        );
        assert!(!err.contains('\n'), "{err}");
        assert_eq!(fs::read(&p).unwrap(), before, "the log is left as it was");
    }

    #[test]
    fn checkpoint_state_f64s_round_trip_bit_for_bit() {
        let mut values = vec![
            0.1 + 0.2,
            1e-300,
            5e-324,
            f64::MIN_POSITIVE,
            f64::MAX,
            -0.0,
            1.0 / 3.0,
            f64::from_bits(0x000F_FFFF_FFFF_FFFF), // the largest subnormal
            f64::from_bits(0x4340_0000_0000_0001), // 2^53 + 2
        ];
        // ε of an ε-greedy schedule, decayed step by step as deep-Q does.
        let mut eps = 1.0f64;
        for _ in 0..20_000 {
            eps = (eps * 0.9995).max(0.01);
            values.push(eps);
            values.push(1.0 - eps * 0.99);
        }
        // Finite values from arbitrary bit patterns.
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        while values.len() < 60_000 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let v = f64::from_bits(x);
            if v.is_finite() {
                values.push(v);
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("ck.safetensors");
        save_checkpoint(&p, &[], &values, None).unwrap();
        let back: Vec<f64> = load_checkpoint(&p).unwrap().unwrap().state;
        assert_eq!(back.len(), values.len());
        for (a, b) in values.iter().zip(&back) {
            assert_eq!(a.to_bits(), b.to_bits(), "{a:e} read back as {b:e}");
        }
    }

    fn identity(settings: serde_json::Value) -> Identity {
        Identity {
            unit: "pc/seed_0".into(),
            settings,
            version: "1.2.3".into(),
            shard: None,
            growable: Vec::new(),
        }
    }

    #[test]
    fn identity_mismatch_names_the_unit_the_version_or_the_first_differing_setting() {
        let now = identity(serde_json::json!({"a": {"lr": 3e-4, "n": [1, 2]}, "scale": 1.0}));
        assert_eq!(now.mismatch(&now), None);
        let shard = Identity {
            shard: Some("1/3".into()),
            ..now.clone()
        };
        assert_eq!(
            now.mismatch(&shard),
            None,
            "the shard is for the record only"
        );
        let other = Identity {
            unit: "clip/seed_0".into(),
            ..now.clone()
        };
        assert!(
            now.mismatch(&other)
                .unwrap()
                .contains("'clip/seed_0', not 'pc/seed_0'")
        );
        let old = Identity {
            version: "1.2.2".into(),
            ..now.clone()
        };
        assert!(
            now.mismatch(&old)
                .unwrap()
                .contains("cascade-rl 1.2.2, this is 1.2.3")
        );
        let edited = identity(serde_json::json!({"a": {"lr": 1e-4, "n": [1, 2]}, "scale": 1.0}));
        let why = now.mismatch(&edited).unwrap();
        assert!(
            why.contains("`a.lr` was 0.0001, the config now says 0.0003"),
            "{why}"
        );
        let added =
            identity(serde_json::json!({"a": {"lr": 3e-4, "n": [1, 3]}, "scale": 1.0, "x": 1}));
        let why = now.mismatch(&added).unwrap();
        assert!(
            why.contains("`a.n[1]` was 3, the config now says 2"),
            "{why}"
        );
        let fewer = identity(serde_json::json!({"a": {"lr": 3e-4, "n": [1, 2]}}));
        let why = now.mismatch(&fewer).unwrap();
        assert!(
            why.contains("`scale` was absent, the config now says 1.0"),
            "{why}"
        );
    }

    #[test]
    fn a_lengthened_run_a_field_added_since_or_a_figure_edit_is_no_mismatch() {
        let cfg = ExperimentConfig::parse(
            r#"
name = "x"
scale = 0.5
[deep_q]
tasks = ["catcher"]
scale_mode = "truncate"
[[deep_q.agents]]
name = "control"
consolidation = "none"
[deep_q.report]
kind = "curve"
figures = ["f"]
"#,
            "x.toml",
        )
        .unwrap();
        let at = |scale: f64, title: &str| {
            let mut c = cfg.clone();
            c.scale = scale;
            c.deep_q.as_mut().unwrap().report.title = title.into();
            Identity {
                growable: c.growable_lengths(),
                ..identity(c.unit_settings(0).unwrap())
            }
        };
        let (half, whole) = (at(0.5, ""), at(1.0, "the whole run"));
        assert_eq!(whole.mismatch(&half), None, "a longer run, a new title");
        let mut relabelled = cfg.clone();
        let deep = relabelled.deep_q.as_mut().unwrap();
        deep.agents[0].label = Some("a new legend".into());
        deep.agents[0].group = Some("a new panel".into());
        deep.report.kind = crate::experiment::deep_q::ReportKind::Relearn;
        deep.report.figures = vec!["g".into()];
        assert_eq!(
            cfg.unit_settings(0).unwrap(),
            relabelled.unit_settings(0).unwrap(),
            "a figure-only change"
        );
        assert!(whole.lengthened_since(&half));
        assert!(!half.lengthened_since(&half));
        let why = half.mismatch(&whole).unwrap();
        assert!(
            why.contains("`scale` was 1.0, the config now says 0.5"),
            "{why}"
        );
        // A checkpoint written before `deep_q.agent.target_update` existed.
        let mut old = half.clone();
        let agent = old.settings.pointer_mut("/deep_q/agent").unwrap();
        assert!(
            agent
                .as_object_mut()
                .unwrap()
                .remove("target_update")
                .is_some()
        );
        assert_eq!(half.mismatch(&old), None, "the new field holds its default");
        // A checkpoint written when the figure's table and the legend label were settings.
        let mut older = old.clone();
        let deep = older.settings.pointer_mut("/deep_q").unwrap();
        deep.as_object_mut().unwrap().insert(
            "report".into(),
            serde_json::json!({ "kind": "curve", "figures": ["f"] }),
        );
        let agent = older.settings.pointer_mut("/deep_q/agents/0").unwrap();
        agent
            .as_object_mut()
            .unwrap()
            .insert("label".into(), "control".into());
        assert_eq!(
            half.mismatch(&older),
            None,
            "figure-only settings are dropped"
        );
        *old.settings.pointer_mut("/deep_q/agent/tau").unwrap() = 0.5.into();
        let why = half.mismatch(&old).unwrap();
        assert!(why.contains("`deep_q.agent.tau` was 0.5"), "{why}");
    }

    #[test]
    fn a_lock_is_exclusive_until_dropped_and_a_stale_file_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(".lock");
        fs::write(&p, "pid 1 on host gone").unwrap();
        let held = Lock::acquire(&p, "unit x").unwrap();
        let me = format!("pid {} on ", std::process::id());
        assert!(fs::read_to_string(&p).unwrap().starts_with(&me));
        // flock conflicts between two open files, even within one process.
        let err = Lock::acquire(&p, "unit x").unwrap_err().to_string();
        assert!(
            err.contains("unit x is in use") && err.contains(&me),
            "{err}"
        );
        drop(held);
        assert!(!p.exists());
        drop(Lock::acquire(&p, "unit x").unwrap());
    }

    #[test]
    fn crc32c_prefix_covers_exactly_the_prefix() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        fs::write(&p, b"hello, world").unwrap();
        assert_eq!(crc32c_prefix(&p, 5).unwrap(), crc32c::crc32c(b"hello"));
        assert_eq!(crc32c_prefix(&p, 0).unwrap(), 0);
        assert!(crc32c_prefix(&p, 13).is_err());
    }

    #[test]
    fn a_row_cut_mid_line_or_short_of_fields_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.csv");
        fs::write(&p, "a,b\n1,2\n3,4\n").unwrap();
        assert_eq!(read_csv(&p).unwrap().rows.len(), 2);
        fs::write(&p, "a,b\n1,2\n3,4").unwrap();
        let err = read_csv(&p).unwrap_err().to_string();
        assert!(
            err.contains("line 3") && err.contains("cut off mid-line"),
            "{err}"
        );
        fs::write(&p, "a,b\n1,2\n3\n").unwrap();
        let err = read_csv(&p).unwrap_err().to_string();
        assert!(err.contains("line 3: 1 fields, the header has 2"), "{err}");
    }

    #[test]
    fn stale_temporaries_are_removed_except_the_protected_and_foreign_ones() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for name in [
            "fig3_2.png.41-0.tmp.png",
            "summary.json.41-3.tmp",
            "config.toml.7-0.tmp",
            "notes.tmp",
            "summary.json",
        ] {
            fs::write(d.join(name), b"x").unwrap();
        }
        assert_eq!(remove_stale_temps(d, |n| n == "config.toml"), 2);
        let mut left: Vec<String> = fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, ["config.toml.7-0.tmp", "notes.tmp", "summary.json"]);
    }
}
