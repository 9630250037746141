//! The run directory and its files: atomic writes, append-only metric logs that can be cut
//! back to a checkpoint, and checkpoints (safetensors with the run state as JSON metadata and
//! a checksum over the whole file).
//!
//! Crash safety: every file other than an append-only log is written to a temporary name
//! ([`temp_sibling`]) and renamed over the old one, so a reader sees the old or the new file, never half of one. A
//! checkpoint records how long each log was when it was taken; on resume the logs are
//! truncated back to those lengths, so rows written after the last checkpoint (which the
//! resumed run writes again) are not duplicated.
//!
//! # Checkpoints and snapshots: format and checksum
//! A checkpoint (and a self-play snapshot, [`Role`]) is a safetensors file, so other tools
//! read it: 8 bytes of header length (little-endian), the JSON header (sorted, padded with
//! spaces to 8 bytes), then the tensors' data. The header's `__metadata__` holds
//! `cascade_state` (the run state as JSON), `cascade_stamp` (the [`Stamp`], if any),
//! `cascade_format` (the format marker: `checkpoint/2` or `snapshot/2`) and
//! `cascade_crc32c`: the CRC-32C of **every byte of the file** — the length, the whole
//! header, every tensor byte — computed with those 8 hex digits replaced by `00000000`
//! ([`save`]). Everything is checked before anything in the file is used ([`load`],
//! [`read_head`]): the checksum, the header, that the tensors fill the rest of the file
//! exactly (a truncated file is refused), and the marker's role (a checkpoint is no snapshot,
//! nor the reverse). A file that fails is *damaged*: `cascade resume` refuses it in one line
//! naming the unit and the file, `cascade status` shows the unit as `damaged` with the
//! reason, `cascade tournament` refuses the snapshot.
//!
//! **Why one flipped bit is always caught.** The checksum is found by its bytes,
//! `"cascade_crc32c":"` (inside a JSON string every `"` is escaped, so those bytes occur only
//! where the member is) followed by 8 digits and `"`, compared as text (so a flip from `a` to
//! `A` is no match). A flip outside those 8 digits changes one bit of what the CRC covers,
//! and a CRC detects every single-bit error; a flip inside them changes the recorded value.
//! A flip in the checksum's key (or its quotes) hides the checksum — but leaves the format
//! marker `"cascade_format":"`, a separate member, intact, and a file with the marker and no
//! checksum is damaged. A flip in the length field is a flip in a byte the CRC covers too;
//! the header it declares then either still holds the whole JSON object (and both members:
//! the CRC does not match) or ends before the object's closing brace (and does not parse).
//!
//! **Old files.** Checkpoints and snapshots written before checksums (format 1, e.g. in the
//! committed run archives) still resume and play: a file is read as format 1
//! ([`Format::Unchecked`], nothing in it can be verified) only if its header holds neither
//! the checksum's nor the marker's bytes, no other `cascade_` key than the state and the
//! stamp, and parses. By the argument above no single flip turns a file of format 2 into one
//! that looks so; a format-1 file altered after it was written cannot be detected.

use std::collections::HashMap;
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use safetensors::tensor::Dtype;
use serde::Serialize;
use serde::de::DeserializeOwned;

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
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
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
    /// [`crate::experiment::ExperimentConfig::growable_lengths`]): a checkpoint stamped with
    /// a smaller number there belongs to this unit, and a finished one resumes (`cascade
    /// extend`). Not written into checkpoints.
    #[serde(skip)]
    pub growable: Vec<String>,
    /// How a checkpoint's settings are brought to this version's fields before they are
    /// compared ([`crate::experiment::ExperimentConfig::upgrade_unit_settings`]); `None`:
    /// compared as written. Not written into checkpoints.
    #[serde(skip)]
    pub upgrade: Option<fn(&serde_json::Value) -> serde_json::Value>,
}

/// Equal when they name the same unit, settings, version, shard and growable settings;
/// [`Identity::upgrade`] says how a checkpoint is read, not what it is, and is not compared.
impl PartialEq for Identity {
    fn eq(&self, other: &Self) -> bool {
        (
            &self.unit,
            &self.settings,
            &self.version,
            &self.shard,
            &self.growable,
        ) == (
            &other.unit,
            &other.settings,
            &other.version,
            &other.shard,
            &other.growable,
        )
    }
}

impl Identity {
    /// Why a checkpoint stamped `then` does not belong to `self`, in one line; `None` if it
    /// does.
    pub fn mismatch(&self, then: &Identity) -> Option<String> {
        if let Some(why) = self.other_unit(then) {
            return Some(why);
        }
        if then.version != self.version {
            return Some(format!(
                "was written by cascade-rl {}, this is {} (a run is bit-identical only within \
                 one version: resume it with {})",
                then.version, self.version, then.version
            ));
        }
        self.other_settings(then)
    }

    /// Why a file stamped `then` is not of this unit under these settings, in one line;
    /// `None` if it is. The version is not compared: a self-play snapshot is played by any
    /// version (only resuming needs the one that wrote it).
    pub fn foreign(&self, then: &Identity) -> Option<String> {
        self.other_unit(then).or_else(|| self.other_settings(then))
    }

    /// Why `then` names another unit than `self`; `None` if it names this one.
    fn other_unit(&self, then: &Identity) -> Option<String> {
        (then.unit != self.unit).then(|| {
            format!(
                "belongs to unit '{}', not '{}' (copied from another unit's directory?)",
                then.unit, self.unit
            )
        })
    }

    /// The first setting in which `then` differs from `self` ([`Self::comparable`]), as a
    /// reason; `None` if none does.
    fn other_settings(&self, then: &Identity) -> Option<String> {
        first_difference(&self.comparable(then), &self.settings, "").map(|(at, was, now)| {
            format!(
                "was taken under other settings: `{at}` was {was}, the config now says {now} \
                 (config.toml edited? put it back, or start a new run)"
            )
        })
    }

    /// `then`'s settings as this identity compares them: upgraded to this version's fields
    /// ([`Self::upgrade`]), and each growable setting that is
    /// smaller there taken from `self` (the run was lengthened since).
    fn comparable(&self, then: &Identity) -> serde_json::Value {
        let mut was = self.upgraded(then);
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
        let was = self.upgraded(then);
        self.growth(&was).iter().any(|&(_, old, new)| old < new)
    }

    /// `then`'s settings brought to this version's fields ([`Self::upgrade`]).
    fn upgraded(&self, then: &Identity) -> serde_json::Value {
        self.upgrade
            .map_or_else(|| then.settings.clone(), |up| up(&then.settings))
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

impl Stamp {
    /// Check that the checkpoint at `checkpoint` stamped `self` belongs to `want` (if given)
    /// and covers the logs of the unit directory `dir` as they are now: each at least as
    /// long as recorded, with the recorded CRC-32C over that prefix. The error names the
    /// checkpoint or the log, in one line.
    pub fn check(&self, dir: &Path, checkpoint: &Path, want: Option<&Identity>) -> Result<()> {
        let refuse = |message: String| Error::Invalid {
            path: checkpoint.to_owned(),
            message: format!("{message}; not resuming"),
        };
        if let Some(why) = want.and_then(|w| w.mismatch(&self.identity)) {
            return Err(refuse(why));
        }
        for c in &self.files {
            let file = dir.join(&c.file);
            check_len(&file, c.len, "log")?;
            let crc = crc32c_prefix(&file, c.len)?;
            if crc != c.crc32c {
                return Err(refuse(format!(
                    "{}: its first {} bytes are not those the checkpoint covers (CRC-32C \
                     {crc:08x}, recorded {:08x}): the log was altered",
                    c.file, c.len, c.crc32c
                )));
            }
        }
        Ok(())
    }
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
    let mut f = open_own(path, OpenOptions::new().read(true))?;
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
            let mut file = open_own(
                path,
                OpenOptions::new()
                    .read(true)
                    .write(true)
                    .create(true)
                    .truncate(false),
            )?;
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

/// A process's hold on a whole run directory, for as long as it works on it: exclusive for a
/// plain `run`, `resume` or `extend`, shared between `--shard` processes (which may work on
/// one run directory together, on one machine or several) and `plot` (which draws what the
/// logs hold so far). A process that cannot
/// get it is refused at once, before it has changed anything, naming the holder's pid and
/// host — so a later process never takes units an earlier one is about to run, and the
/// earlier one never fails because of it.
///
/// It is an `flock` on the run directory itself (no file is made for it, so a refused
/// command leaves the directory as it was), and an exclusive holder also holds a [`Lock`]
/// on `<run>/.run.lock` that names it. Shared holders are named by the unit locks they hold
/// at that moment. Where the file system has no `flock` for directories (some network file
/// systems), the hold is skipped and only the unit locks protect the run.
#[derive(Debug)]
pub struct RunLock {
    _dir: Option<File>,
    _holder: Option<Lock>,
}

/// The file naming an exclusive [`RunLock`]'s holder, in the run directory.
pub const RUN_LOCK_FILE: &str = ".run.lock";

/// The resolved config's file name inside a run directory.
pub const CONFIG_FILE: &str = "config.toml";

impl RunLock {
    /// Take the run directory `root` (which must exist): shared if `shared` (a `--shard`
    /// process), otherwise exclusive; `what` says what for (e.g. "resume").
    pub fn acquire(root: &Path, shared: bool, what: &str) -> Result<Self> {
        use std::os::unix::io::AsRawFd;
        let dir = File::open(root).map_err(|e| Error::io(root, e))?;
        let mode = if shared { libc::LOCK_SH } else { libc::LOCK_EX };
        // SAFETY: flock(2) on a descriptor this function owns.
        if unsafe { libc::flock(dir.as_raw_fd(), mode | libc::LOCK_NB) } != 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::WouldBlock {
                // No directory locks here (e.g. some network file systems).
                return Ok(Self {
                    _dir: None,
                    _holder: None,
                });
            }
            let holders = Self::holders(root);
            let how = if shared {
                "`--shard` and `plot` processes share a run only with each other"
            } else {
                "one plain run/resume/extend at a time; `--shard i/n` processes share a run \
                 with each other"
            };
            return Err(Error::Invalid {
                path: root.to_owned(),
                message: format!(
                    "is in use by another cascade process ({holders}), so this {what} was \
                     refused before touching anything ({how}); wait for it to end, stop it, or \
                     see `cascade status`"
                ),
            });
        }
        let holder = if shared {
            None
        } else {
            Some(Lock::acquire(
                &root.join(RUN_LOCK_FILE),
                "the run directory",
            )?)
        };
        Ok(Self {
            _dir: Some(dir),
            _holder: holder,
        })
    }

    /// Who holds `root`: the exclusive holder's lock file, else the processes holding its
    /// units' locks (shards), else "holder unknown".
    fn holders(root: &Path) -> String {
        if let Some(h) = Lock::holder(&root.join(RUN_LOCK_FILE)) {
            return h;
        }
        let mut found: Vec<String> = Vec::new();
        let units = fs::read_dir(root)
            .into_iter()
            .flatten()
            .flatten()
            .flat_map(|agent| fs::read_dir(agent.path()).into_iter().flatten().flatten());
        for unit in units {
            if let Some(h) = Lock::holder(&unit.path().join(".lock"))
                && !found.contains(&h)
            {
                found.push(h);
            }
        }
        match found.len() {
            0 => "holder unknown: a `--shard` or `plot` process between units".into(),
            _ => format!("shards: {}", found.join(", ")),
        }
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

/// Refuse `path` unless it is absent or a regular file of the run's own: not a symbolic link
/// (which would make the run write, truncate or append to a file elsewhere — another unit's
/// log, or one outside the run directory), not a hard link shared with another name, not a
/// directory, FIFO or device. The error names the file and says what it is.
pub fn check_own_file(path: &Path) -> Result<()> {
    use std::os::unix::fs::{FileTypeExt, MetadataExt};
    let m = match fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(Error::io(path, e)),
    };
    let t = m.file_type();
    let what = if t.is_symlink() {
        "is a symbolic link".to_string()
    } else if t.is_dir() {
        "is a directory".to_string()
    } else if t.is_fifo() || t.is_socket() || t.is_block_device() || t.is_char_device() {
        "is not a regular file (a FIFO, socket or device)".to_string()
    } else if m.nlink() > 1 {
        format!(
            "has {} hard links (it is shared with another file)",
            m.nlink()
        )
    } else {
        return Ok(());
    };
    Err(Error::Invalid {
        path: path.to_owned(),
        message: format!(
            "{what}: a run writes only regular files of its own inside its directory; \
             replace it with the file itself (or move it away)"
        ),
    })
}

/// Make sure `dir` is a real directory (creating it, but not its parent, if it is missing):
/// a symbolic link or a file in its place is refused, naming it, so a run never writes
/// through a link into another directory.
pub fn real_dir(dir: &Path) -> Result<()> {
    match fs::symlink_metadata(dir) {
        Ok(m) if m.file_type().is_dir() => Ok(()),
        Ok(m) => Err(Error::Invalid {
            path: dir.to_owned(),
            message: format!(
                "{}: a run's directories must be real directories inside it; move it away",
                if m.file_type().is_symlink() {
                    "is a symbolic link"
                } else {
                    "is not a directory"
                }
            ),
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => match fs::create_dir(dir) {
            Ok(()) => Ok(()),
            // Made at the same moment by another shard.
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => real_dir(dir),
            Err(e) => Err(Error::io(dir, e)),
        },
        Err(e) => Err(Error::io(dir, e)),
    }
}

/// Open `path` with `opts` without following a symbolic link in its last component
/// (`O_NOFOLLOW`), then check that what was opened is a regular file with one name: the
/// race-free form of [`check_own_file`] for files a run writes.
pub fn open_own(path: &Path, opts: &mut OpenOptions) -> Result<File> {
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
    check_own_file(path)?;
    let f = opts
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .map_err(|e| {
            if e.raw_os_error() == Some(libc::ELOOP) {
                Error::Invalid {
                    path: path.to_owned(),
                    message: "is a symbolic link: a run writes only regular files of its own \
                              inside its directory"
                        .into(),
                }
            } else {
                Error::io(path, e)
            }
        })?;
    let m = f.metadata().map_err(|e| Error::io(path, e))?;
    if !m.is_file() || m.nlink() > 1 {
        return Err(Error::Invalid {
            path: path.to_owned(),
            message: "is not a regular file of the run's own (a device, FIFO or hard link); \
                      replace it with the file itself"
                .into(),
        });
    }
    Ok(f)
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
        let f = open_own(
            path,
            OpenOptions::new().write(true).create(true).truncate(true),
        )?;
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
        let f = open_own(path, OpenOptions::new().write(true))?;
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
    check_own_file(path)?;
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

/// Refuse a non-finite value (`NaN`, `inf`) in any of `columns` of `t`, the table read from
/// `path`: the first one is an error naming the file, its line and the column.
///
/// The run loops never write one into a column that a figure or metric reads: a value that
/// is not there (a time the criterion never met, a statistic without updates, an undefined
/// explained variance) is an empty field, which reads back as missing; a run that diverges
/// stops with an error before logging. So a non-finite number in such a column means the
/// log was damaged or edited, and the figures and metrics made from it would change without
/// a word (a NaN dropped from a mean, an AUC moved): nothing is drawn from it.
pub fn require_finite(path: &Path, t: &Table, columns: &[usize]) -> Result<()> {
    for (i, row) in t.rows.iter().enumerate() {
        for &c in columns {
            if let Some(Some(v)) = row.get(c)
                && !v.is_finite()
            {
                let name = t.header.get(c).map_or("?", String::as_str);
                return Err(Error::Invalid {
                    path: path.to_owned(),
                    message: format!(
                        "line {}, column '{name}': {v} is not a value a run writes (a missing \
                         value is an empty field), so the log is damaged and nothing is drawn \
                         from it: restore the file, or rerun the unit",
                        i + 2
                    ),
                });
            }
        }
    }
    Ok(())
}

/// The columns `names` of the CSV at `path` (a [`CsvLog`]), by header name: each row's values
/// in the order of `names`. A name the header lacks is an error naming the file, the column
/// and the header; a non-finite value in any of these columns is refused as by
/// [`require_finite`].
pub fn read_columns(path: &Path, names: &[&str]) -> Result<Vec<Vec<Option<f64>>>> {
    let t = read_csv(path)?;
    let cols = names
        .iter()
        .map(|&name| {
            t.header
                .iter()
                .position(|h| h == name)
                .ok_or_else(|| Error::Invalid {
                    path: path.to_owned(),
                    message: format!(
                        "no column '{name}' (the header is '{}'): this log was not written by \
                         this version of cascade",
                        t.header.join(",")
                    ),
                })
        })
        .collect::<Result<Vec<_>>>()?;
    require_finite(path, &t, &cols)?;
    Ok(t.rows
        .iter()
        .map(|r| cols.iter().map(|&c| r[c]).collect())
        .collect())
}

/// A tensor to store in a checkpoint.
#[derive(Debug, Clone, Copy)]
pub enum Tensor<'a> {
    /// 32-bit floats (network weights, Adam moments).
    F32(&'a [f32]),
    /// 64-bit floats (Q-tables).
    F64(&'a [f64]),
}

/// What a cascade safetensors file is for. A file of [`Format::Checked`] names it in its
/// format marker, so neither can stand in for the other.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A unit's checkpoint (`checkpoint.safetensors`), resumed from.
    Checkpoint,
    /// A self-play snapshot of π1 (`snapshots/update_<n>.safetensors`), played by
    /// `cascade tournament`.
    Snapshot,
}

impl Role {
    /// The value of the format marker ([`FORMAT_KEY`]) a file of this role carries.
    fn marker(self) -> &'static str {
        match self {
            Role::Checkpoint => "checkpoint/2",
            Role::Snapshot => "snapshot/2",
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Role::Checkpoint => "checkpoint",
            Role::Snapshot => "snapshot",
        })
    }
}

/// How a file that was read back had been written (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Format 1, written by a version before checksums: neither a checksum nor the format
    /// marker anywhere in its header. Accepted unchecked (nothing can tell whether it was
    /// altered).
    Unchecked,
    /// Format 2: the format marker and a CRC-32C over every byte of the file, which matched.
    Checked,
}

/// The metadata key holding the run state.
const STATE_KEY: &str = "cascade_state";
/// The metadata key holding the [`Stamp`].
const STAMP_KEY: &str = "cascade_stamp";
/// The metadata key of the format marker ([`Role::marker`]), which every file of format 2
/// carries beside its checksum.
const FORMAT_KEY: &str = "cascade_format";
/// The metadata key of the file's CRC-32C: 8 lowercase hexadecimal digits.
const CRC_KEY: &str = "cascade_crc32c";
/// What the checksum's 8 digits are replaced with while it is computed.
const CRC_PLACEHOLDER: &[u8; 8] = b"00000000";
/// The largest header safetensors reads.
const MAX_HEADER: u64 = 100_000_000;

/// `"<key>":"` as it appears in a header: a metadata member's key and the quote that opens
/// its value. Inside a JSON string every `"` is escaped, so these bytes occur only where
/// such a member is (the run state and the stamp are JSON inside strings: escaped).
fn member(key: &str) -> Vec<u8> {
    format!("\"{key}\":\"").into_bytes()
}

/// Where `needle` occurs in `hay`.
fn occurrences(hay: &[u8], needle: &[u8]) -> Vec<usize> {
    hay.windows(needle.len())
        .enumerate()
        .filter(|(_, w)| *w == needle)
        .map(|(i, _)| i)
        .collect()
}

/// Write a checkpoint atomically: named tensors plus `state` (and the `stamp`, if any) as
/// JSON in the metadata, with the format marker and the file's checksum ([`save`]).
pub fn save_checkpoint(
    path: &Path,
    tensors: &[(&str, Tensor<'_>)],
    state: &impl Serialize,
    stamp: Option<&Stamp>,
) -> Result<()> {
    save(path, Role::Checkpoint, tensors, state, stamp)
}

/// Write a file of `role` atomically: a safetensors file whose metadata holds `state` (and
/// the `stamp`, if any) as JSON, the format marker of `role` and the CRC-32C of the whole
/// file (see the module docs). The same tensors and state give the same bytes.
pub fn save(
    path: &Path,
    role: Role,
    tensors: &[(&str, Tensor<'_>)],
    state: &impl Serialize,
    stamp: Option<&Stamp>,
) -> Result<()> {
    write_atomic(path, &encode(role, tensors, state, stamp)?)
}

/// The bytes of a file of `role` ([`save`]). Metadata keys and tensor entries are in a fixed
/// order (the header is a sorted JSON map); the tensors' data is laid out as safetensors lays
/// it out (the 64-bit ones first, each group by name).
fn encode(
    role: Role,
    tensors: &[(&str, Tensor<'_>)],
    state: &impl Serialize,
    stamp: Option<&Stamp>,
) -> Result<Vec<u8>> {
    use serde_json::{Map, Value};
    fn json(v: &impl Serialize) -> Result<String> {
        serde_json::to_string(v).map_err(|e| Error::Run(format!("checkpoint state: {e}")))
    }
    let placeholder = std::str::from_utf8(CRC_PLACEHOLDER).expect("ASCII");
    let mut meta = Map::new();
    meta.insert(STATE_KEY.into(), json(state)?.into());
    if let Some(stamp) = stamp {
        meta.insert(STAMP_KEY.into(), json(stamp)?.into());
    }
    meta.insert(FORMAT_KEY.into(), role.marker().into());
    meta.insert(CRC_KEY.into(), placeholder.into());
    let mut order: Vec<&(&str, Tensor<'_>)> = tensors.iter().collect();
    order.sort_by_key(|(name, t)| (matches!(t, Tensor::F32(_)), *name));
    let mut header = Map::new();
    header.insert("__metadata__".into(), Value::Object(meta));
    let mut offset = 0usize;
    for (name, t) in &order {
        let (dtype, len, size) = match t {
            Tensor::F32(x) => ("F32", x.len(), 4),
            Tensor::F64(x) => ("F64", x.len(), 8),
        };
        let end = offset + len * size;
        let info =
            serde_json::json!({ "dtype": dtype, "shape": [len], "data_offsets": [offset, end] });
        if header.insert(name.to_string(), info).is_some() {
            return Err(Error::Run(format!(
                "{role} tensor {name:?}: the name is taken"
            )));
        }
        offset = end;
    }
    let mut head = serde_json::to_vec(&Value::Object(header))
        .map_err(|e| Error::Run(format!("{role} header: {e}")))?;
    // safetensors aligns the tensors' data to 8 bytes with spaces after the header.
    head.resize(head.len().next_multiple_of(8), b' ');
    let pattern = member(CRC_KEY);
    let [at] = occurrences(&head, &pattern)[..] else {
        return Err(Error::Run(format!(
            "{role} header: the checksum's key occurs more than once"
        )));
    };
    let value = 8 + at + pattern.len();
    let mut out = Vec::with_capacity(8 + head.len() + offset);
    out.extend((head.len() as u64).to_le_bytes());
    out.extend(&head);
    for (_, t) in &order {
        match t {
            Tensor::F32(x) => x.iter().for_each(|v| out.extend(v.to_le_bytes())),
            Tensor::F64(x) => x.iter().for_each(|v| out.extend(v.to_le_bytes())),
        }
    }
    debug_assert_eq!(&out[value..value + 8], CRC_PLACEHOLDER);
    let crc = crc32c::crc32c(&out);
    out[value..value + 8].copy_from_slice(format!("{crc:08x}").as_bytes());
    Ok(out)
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
    /// Whether it carried a checksum (which matched) or was written before checksums.
    pub format: Format,
}

/// What `cascade status` reads of a checkpoint: its header (after checking the whole file),
/// not its tensors.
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
    /// The run state, as JSON.
    pub state: serde_json::Value,
    /// Whether it carried a checksum (which matched) or was written before checksums.
    pub format: Format,
}

/// A file whose bytes passed [`read_checked`]: how it was written, its header and where its
/// tensors' data starts.
struct Checked {
    format: Format,
    meta: safetensors::tensor::Metadata,
    data_start: usize,
}

impl Checked {
    /// The metadata entry `key`, if any.
    fn get(&self, key: &str) -> Option<&String> {
        self.meta.metadata().as_ref().and_then(|m| m.get(key))
    }

    /// The run state as `S` and the stamp, if any; a `role` file without a run state, or
    /// with one or a stamp that does not parse, is an error at `path`.
    fn state_and_stamp<S: DeserializeOwned>(
        &self,
        path: &Path,
        role: Role,
    ) -> Result<(S, Option<Stamp>)> {
        let bad = |message: String| Error::Invalid {
            path: path.to_owned(),
            message,
        };
        let text = self
            .get(STATE_KEY)
            .ok_or_else(|| bad(format!("{role} has no run state")))?;
        let state =
            serde_json::from_str(text).map_err(|e| bad(format!("{role} run state: {e}")))?;
        let stamp = match self.get(STAMP_KEY) {
            None => None,
            Some(text) => {
                Some(serde_json::from_str(text).map_err(|e| bad(format!("{role} stamp: {e}")))?)
            }
        };
        Ok((state, stamp))
    }
}

/// A damaged file of `role` at `path`: one line saying why.
fn damaged(path: &Path, role: Role, why: impl std::fmt::Display) -> Error {
    Error::Invalid {
        path: path.to_owned(),
        message: format!("damaged {role}: {why}"),
    }
}

/// Read the file of `role` at `path` and check it before anything in it is used (see the
/// module docs): the checksum over every byte of a file of format 2 (or that the file is
/// recognisably of format 1), the header, that the tensors fill the rest of the file
/// exactly, and the role. The whole file is read; its bytes are returned if `keep` (empty
/// otherwise). `Ok(None)` if there is no file at `path`.
fn read_checked(path: &Path, role: Role, keep: bool) -> Result<Option<(Checked, Vec<u8>)>> {
    use std::io::Read;
    let bad = |why: String| damaged(path, role, why);
    if keep {
        return match fs::read(path) {
            Ok(bytes) => Ok(Some((check_bytes(&bytes, role).map_err(bad)?, bytes))),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(Error::io(path, e)),
        };
    }
    let mut f = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(path, e)),
    };
    let io = |e| Error::io(path, e);
    let file_len = f.metadata().map_err(io)?.len();
    let mut head = Vec::new();
    (&mut f).take(8).read_to_end(&mut head).map_err(io)?;
    let n = declared_header(&head, file_len).map_err(bad)?;
    (&mut f).take(n as u64).read_to_end(&mut head).map_err(io)?;
    if head.len() != 8 + n {
        return Err(bad("it ends inside its header (truncated)".into()));
    }
    let (mut crc, value_at) = crc_of_head(&head).map_err(bad)?;
    // The rest, streamed through the checksum.
    let mut buf = vec![0u8; 1 << 20];
    let mut rest_len = 0u64;
    loop {
        let k = f.read(&mut buf).map_err(io)?;
        if k == 0 {
            break;
        }
        crc = crc32c::crc32c_append(crc, &buf[..k]);
        rest_len += k as u64;
    }
    let checked = check(&head, value_at, crc, rest_len, role).map_err(bad)?;
    Ok(Some((checked, Vec::new())))
}

/// [`read_checked`]'s checks of a whole file in memory; the reason if it fails them.
fn check_bytes(bytes: &[u8], role: Role) -> std::result::Result<Checked, String> {
    let n = declared_header(bytes, bytes.len() as u64)?;
    let (head, rest) = bytes.split_at(8 + n);
    let (crc, value_at) = crc_of_head(head)?;
    let crc = crc32c::crc32c_append(crc, rest);
    check(head, value_at, crc, rest.len() as u64, role)
}

/// The header length that a file of `file_len` bytes beginning with `start` declares in its
/// first 8 bytes; the reason if the file is too short for them or for that header.
fn declared_header(start: &[u8], file_len: u64) -> std::result::Result<usize, String> {
    let Some(prefix) = start.get(..8) else {
        return Err(format!(
            "{file_len} bytes, too short for the 8-byte length of a header (truncated)"
        ));
    };
    let n = u64::from_le_bytes(prefix.try_into().expect("8 bytes"));
    if n > MAX_HEADER.min(file_len - 8) {
        return Err(format!(
            "its header length field says {n} bytes, but {} follow it (truncated, or the \
             field was altered)",
            file_len - 8
        ));
    }
    Ok(n as usize)
}

/// The CRC-32C of a file's first bytes `head` (the 8-byte length and the header), with the
/// checksum's value replaced by [`CRC_PLACEHOLDER`], and where that value is in `head`
/// (`None`: the header has no checksum). A header with more than one, or one that is not 8
/// digits in quotes, is damaged: the reason.
fn crc_of_head(head: &[u8]) -> std::result::Result<(u32, Option<usize>), String> {
    let pattern = member(CRC_KEY);
    let found = occurrences(&head[8..], &pattern);
    let at = match found[..] {
        [] => return Ok((crc32c::crc32c(head), None)),
        [i] => 8 + i + pattern.len(),
        _ => return Err(format!("its header holds {} checksums", found.len())),
    };
    if head.get(at + 8) != Some(&b'"') {
        return Err("its checksum is cut off or not 8 digits".into());
    }
    let crc = crc32c::crc32c(&head[..at]);
    let crc = crc32c::crc32c_append(crc, CRC_PLACEHOLDER);
    Ok((crc32c::crc32c_append(crc, &head[at + 8..]), Some(at)))
}

/// The rest of [`read_checked`]'s checks, once the whole file has been through the checksum:
/// `head` is its first bytes (length and header), `value_at` where its checksum's value is
/// in them, `crc` the checksum computed, `rest_len` the bytes after the header. The reason
/// if the file is damaged or not of `role`.
fn check(
    head: &[u8],
    value_at: Option<usize>,
    crc: u32,
    rest_len: u64,
    role: Role,
) -> std::result::Result<Checked, String> {
    let header = &head[8..];
    let recorded = value_at.map(|at| &head[at..at + 8]);
    let format = match recorded {
        Some(have) => {
            let want = format!("{crc:08x}");
            if have != want.as_bytes() {
                return Err(format!(
                    "its CRC-32C is {want}, but it records {}: the file was altered or \
                     corrupted after it was written",
                    have.escape_ascii()
                ));
            }
            Format::Checked
        }
        None if !occurrences(header, &member(FORMAT_KEY)).is_empty() => {
            return Err(
                "it has no checksum, though its format marker says it was written with one \
                 (the checksum's key was altered)"
                    .into(),
            );
        }
        None => Format::Unchecked,
    };
    let meta: safetensors::tensor::Metadata = serde_json::from_slice(header)
        .map_err(|e| format!("its header is not a safetensors header: {e}"))?;
    let data_len = meta.data_len() as u64;
    if rest_len < data_len {
        return Err(format!(
            "truncated: its tensors take {data_len} bytes after the header, {rest_len} are there"
        ));
    }
    if rest_len > data_len {
        return Err(format!(
            "{} bytes follow its tensors' data",
            rest_len - data_len
        ));
    }
    let keys = meta.metadata().clone().unwrap_or_default();
    match format {
        Format::Checked => {
            if keys.get(CRC_KEY).map(String::as_bytes) != recorded {
                return Err("its checksum is not in its metadata".into());
            }
            let marker = keys.get(FORMAT_KEY).map(String::as_str);
            if marker != Some(role.marker()) {
                let other = [Role::Checkpoint, Role::Snapshot]
                    .into_iter()
                    .find(|r| marker == Some(r.marker()));
                return Err(match other {
                    Some(r) => format!("it is a {r}, not a {role} (put in place of one?)"),
                    None => format!(
                        "its format marker is {:?}, not one this version reads (written by a \
                         newer cascade-rl?)",
                        marker.unwrap_or("absent")
                    ),
                });
            }
        }
        Format::Unchecked => {
            if let Some(k) = keys.keys().find(|k| {
                k.starts_with("cascade_") && ![STATE_KEY, STAMP_KEY].contains(&k.as_str())
            }) {
                return Err(format!(
                    "it has no checksum, yet holds {k:?}, which only checksummed files carry"
                ));
            }
            if role == Role::Snapshot && keys.contains_key(STAMP_KEY) {
                return Err(format!(
                    "it carries a checkpoint's stamp: a checkpoint, not a {role} (put in place \
                     of one?)"
                ));
            }
        }
    }
    Ok(Checked {
        format,
        meta,
        data_start: head.len(),
    })
}

/// Check the checkpoint at `path` whole and read its header (8 bytes of length, then the JSON
/// header with the metadata), not keeping its tensors ([`read_head`]); `Ok(None)` if there
/// is none.
pub fn read_checkpoint_head(path: &Path) -> Result<Option<Head>> {
    read_head(path, Role::Checkpoint)
}

/// Check the file of `role` at `path` whole (every byte through its checksum, or that it is
/// recognisably of the format before checksums; see the module docs) and read its run state
/// and stamp, without keeping its tensors; `Ok(None)` if there is none. A damaged file is an
/// error at `path` whose message starts `damaged <role>:` and says why, in one line.
pub fn read_head(path: &Path, role: Role) -> Result<Option<Head>> {
    let Some((checked, _)) = read_checked(path, role, false)? else {
        return Ok(None);
    };
    let (state, stamp) = checked.state_and_stamp::<serde_json::Value>(path, role)?;
    let modified = fs::metadata(path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_secs());
    Ok(Some(Head {
        finished: state["finished"].as_bool().unwrap_or(false),
        done: state["step"].as_u64().or(state["episode"].as_u64()),
        stamp,
        modified,
        state,
        format: checked.format,
    }))
}

/// Read a checkpoint written by [`save_checkpoint`] ([`load`]); `Ok(None)` if there is none at
/// `path`.
pub fn load_checkpoint<S: DeserializeOwned>(path: &Path) -> Result<Option<Loaded<S>>> {
    load(path, Role::Checkpoint)
}

/// Read a file of `role` written by [`save`], checked whole before anything in it is used
/// (as [`read_head`] checks it); `Ok(None)` if there is none at `path`.
pub fn load<S: DeserializeOwned>(path: &Path, role: Role) -> Result<Option<Loaded<S>>> {
    let Some((checked, bytes)) = read_checked(path, role, true)? else {
        return Ok(None);
    };
    let (state, stamp) = checked.state_and_stamp(path, role)?;
    let (mut f64s, mut f32s) = (HashMap::new(), HashMap::new());
    for (name, info) in checked.meta.tensors() {
        let (s, e) = info.data_offsets;
        let data = &bytes[checked.data_start + s..checked.data_start + e];
        match info.dtype {
            Dtype::F64 => {
                let v = data
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                    .collect();
                f64s.insert(name, v);
            }
            Dtype::F32 => {
                let v = data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                    .collect();
                f32s.insert(name, v);
            }
            d => {
                return Err(Error::Invalid {
                    path: path.to_owned(),
                    message: format!("{role} tensor {name:?} has unsupported dtype {d:?}"),
                });
            }
        }
    }
    Ok(Some(Loaded {
        f64s,
        f32s,
        state,
        stamp,
        format: checked.format,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::ExperimentConfig;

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
        assert_eq!(l.format, Format::Checked);
        assert!(!dir.path().join("ck.safetensors.tmp").exists());
        // Still a safetensors file for other tools, with the metadata they show.
        let bytes = fs::read(&p).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(st.tensor("b").unwrap().dtype(), Dtype::F32);
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let meta = meta.metadata().clone().unwrap();
        assert_eq!(meta[FORMAT_KEY], "checkpoint/2");
        assert_eq!(meta[STATE_KEY], "42");
        assert_eq!(meta[CRC_KEY].len(), 8);
    }

    /// A small checkpoint with a stamp and two tensors, as bytes.
    fn small_checkpoint(role: Role) -> Vec<u8> {
        let stamp = Stamp {
            identity: identity(serde_json::json!({"a": {"lr": 3e-4}, "note": "a \"quoted\" word"})),
            files: vec![Covered {
                file: "episodes.csv".into(),
                len: 30,
                crc32c: 0xdead_beef,
            }],
            progress: None,
        };
        let state = serde_json::json!({"episode": 30, "finished": false, "eps": 0.1});
        encode(
            role,
            &[
                ("q", Tensor::F64(&[1.5, -2.0, 5.3e-308])),
                ("w", Tensor::F32(&[0.25, 1.0])),
            ],
            &state,
            Some(&stamp),
        )
        .unwrap()
    }

    /// Whether `load` and `read_head` both refuse the file at `p`, in one line naming it.
    fn refused(p: &Path, role: Role) -> Option<String> {
        let a = load::<serde_json::Value>(p, role).err()?.to_string();
        let b = read_head(p, role).err()?.to_string();
        assert_eq!(a, b);
        assert!(
            !a.contains('\n') && a.starts_with(&p.display().to_string()),
            "{a}"
        );
        Some(a)
    }

    #[test]
    fn the_same_checkpoint_gives_the_same_bytes() {
        assert_eq!(
            small_checkpoint(Role::Checkpoint),
            small_checkpoint(Role::Checkpoint)
        );
        assert_ne!(
            small_checkpoint(Role::Checkpoint),
            small_checkpoint(Role::Snapshot)
        );
    }

    #[test]
    fn every_single_bit_flip_and_every_truncation_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("ck.safetensors");
        for role in [Role::Checkpoint, Role::Snapshot] {
            let good = small_checkpoint(role);
            fs::write(&p, &good).unwrap();
            assert!(refused(&p, role).is_none(), "the file itself is sound");
            assert!(check_bytes(&good, role).is_ok());
            let mut reasons = std::collections::BTreeSet::new();
            for bit in 0..good.len() * 8 {
                let mut bad = good.clone();
                bad[bit / 8] ^= 1 << (bit % 8);
                let why = check_bytes(&bad, role)
                    .err()
                    .unwrap_or_else(|| panic!("bit {bit} (byte {}) flipped: accepted", bit / 8));
                reasons.insert(why.split(':').next().unwrap().to_string());
                // Every 41st through the file, as `resume` and `status` read it.
                if bit % 41 == 0 {
                    fs::write(&p, &bad).unwrap();
                    let line = refused(&p, role).expect("refused");
                    assert!(line.contains(&format!("damaged {role}: {why}")), "{line}");
                }
            }
            // Flips in the checksum's key make it look absent; the marker says it is not.
            assert!(
                reasons.iter().any(|r| r.starts_with("it has no checksum")),
                "{reasons:?}"
            );
            assert!(reasons.iter().any(|r| r.starts_with("its CRC-32C is")));
            for len in 0..good.len() {
                assert!(check_bytes(&good[..len], role).is_err(), "cut at {len}");
            }
            fs::write(&p, &good[..good.len() - 1]).unwrap();
            assert!(refused(&p, role).is_some());
            let mut longer = good.clone();
            longer.push(0);
            fs::write(&p, &longer).unwrap();
            assert!(refused(&p, role).is_some());
        }
    }

    #[test]
    fn a_checkpoint_is_no_snapshot_and_a_snapshot_no_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.safetensors");
        fs::write(&p, small_checkpoint(Role::Checkpoint)).unwrap();
        let why = refused(&p, Role::Snapshot).unwrap();
        assert!(why.contains("it is a checkpoint, not a snapshot"), "{why}");
        fs::write(&p, small_checkpoint(Role::Snapshot)).unwrap();
        let why = refused(&p, Role::Checkpoint).unwrap();
        assert!(why.contains("it is a snapshot, not a checkpoint"), "{why}");
    }

    /// A file as versions before checksums wrote it (safetensors' own writer, the state and
    /// the stamp in the metadata), with `extra` metadata.
    fn old_format(stamp: bool, extra: &[(&str, &str)]) -> Vec<u8> {
        let q = [1.5f64, -2.0];
        let bytes: Vec<u8> = q.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = safetensors::tensor::TensorView::new(Dtype::F64, vec![2], &bytes).unwrap();
        let mut meta = HashMap::from([(STATE_KEY.to_string(), r#"{"episode":30}"#.to_string())]);
        if stamp {
            let s = Stamp {
                identity: identity(serde_json::json!({})),
                files: Vec::new(),
                progress: None,
            };
            meta.insert(STAMP_KEY.into(), serde_json::to_string(&s).unwrap());
        }
        for (k, v) in extra {
            meta.insert(k.to_string(), v.to_string());
        }
        safetensors::serialize([("q", view)], Some(meta)).unwrap()
    }

    #[test]
    fn a_checkpoint_of_the_format_before_checksums_is_read_only_when_recognisably_old() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("ck.safetensors");
        fs::write(&p, old_format(true, &[])).unwrap();
        let l = load_checkpoint::<serde_json::Value>(&p).unwrap().unwrap();
        assert_eq!(l.format, Format::Unchecked);
        assert_eq!(l.state["episode"], 30);
        assert_eq!(l.f64s["q"], [1.5, -2.0]);
        assert!(l.stamp.is_some());
        let h = read_checkpoint_head(&p).unwrap().unwrap();
        assert_eq!((h.format, h.done), (Format::Unchecked, Some(30)));
        // A snapshot of then had no stamp; one with a stamp is a checkpoint.
        let why = refused(&p, Role::Snapshot).unwrap();
        assert!(why.contains("a checkpoint, not a snapshot"), "{why}");
        fs::write(&p, old_format(false, &[])).unwrap();
        assert!(refused(&p, Role::Snapshot).is_none());
        // Cut inside its tensors: refused, old or not.
        let old = old_format(true, &[]);
        fs::write(&p, &old[..old.len() - 3]).unwrap();
        let why = refused(&p, Role::Checkpoint).unwrap();
        assert!(why.contains("truncated"), "{why}");
        // What only the checksummed format writes, without a checksum: damaged.
        for extra in [
            (FORMAT_KEY, "checkpoint/2"),
            ("cascade_crc32b", "0badf00d"),
            ("cascade_other", "x"),
        ] {
            fs::write(&p, old_format(true, &[extra])).unwrap();
            let why = refused(&p, Role::Checkpoint).unwrap();
            assert!(
                why.contains("damaged checkpoint: it has no checksum"),
                "{why}"
            );
        }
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
            upgrade: Some(crate::experiment::ExperimentConfig::upgrade_unit_settings),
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
        deep.agents[0].options.label = Some("a new legend".into());
        deep.agents[0].options.group = Some("a new panel".into());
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
    fn a_non_finite_value_in_a_read_column_is_refused_naming_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.csv");
        fs::write(&p, "a,b,c\n1,,2\n3,NaN,inf\n").unwrap();
        let t = read_csv(&p).unwrap();
        // An empty field is missing, not damaged; an unread column is not checked.
        assert!(require_finite(&p, &t, &[0]).is_ok());
        let err = require_finite(&p, &t, &[0, 2]).unwrap_err().to_string();
        assert!(err.contains("line 3, column 'c': inf"), "{err}");
        let err = require_finite(&p, &t, &[1, 2]).unwrap_err().to_string();
        assert!(
            err.contains("m.csv: line 3, column 'b': NaN") && !err.contains('\n'),
            "{err}"
        );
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
