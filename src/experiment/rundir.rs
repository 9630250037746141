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
    let mut lines = text.lines();
    let header = lines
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
            .map_err(|e| Error::Invalid {
                path: path.to_owned(),
                message: format!("line {}: {e}", i + 2),
            })?;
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

/// Write a checkpoint atomically: named tensors plus `state` as JSON in the metadata.
pub fn save_checkpoint(
    path: &Path,
    tensors: &[(&str, Tensor<'_>)],
    state: &impl Serialize,
) -> Result<()> {
    let state =
        serde_json::to_string(state).map_err(|e| Error::Run(format!("checkpoint state: {e}")))?;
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
    let meta = HashMap::from([(STATE_KEY.to_string(), state)]);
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
    Ok(Some(Loaded { f64s, f32s, state }))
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
        save_checkpoint(&p, &[], &values).unwrap();
        let back: Vec<f64> = load_checkpoint(&p).unwrap().unwrap().state;
        assert_eq!(back.len(), values.len());
        for (a, b) in values.iter().zip(&back) {
            assert_eq!(a.to_bits(), b.to_bits(), "{a:e} read back as {b:e}");
        }
    }
}
