//! A minimal TensorBoard event-file writer for scalars, and a checking reader.
//!
//! TensorBoard reads *event files*: a sequence of TFRecord records, each holding one
//! protobuf-encoded `tensorflow.Event`. This module writes the small subset of the format
//! that scalar curves need, without `protoc` or TensorFlow:
//!
//! * messages (field numbers as in tensorflow's `event.proto` and `summary.proto`):
//!   `Event { double wall_time = 1; int64 step = 2; oneof what { string file_version = 3;
//!   Summary summary = 5; } }`, `Summary { repeated Value value = 1; }`,
//!   `Summary.Value { string tag = 1; oneof value { float simple_value = 2; } }`;
//! * record framing: `u64` little-endian data length, `u32` masked CRC-32C of those eight
//!   bytes, the data, `u32` masked CRC-32C of the data, where the mask of a CRC `c` is
//!   `((c >> 15) | (c << 17)) + 0xa282ead8` (wrapping);
//! * the first record is an `Event` whose `file_version` is `"brain.Event:2"`;
//! * the file is named `events.out.tfevents.<unix-seconds>.<hostname>` (`cascade` when the
//!   host name is unknown), with `.1`, `.2`, … appended if that name is already taken.
//!
//! Every event carries the wall-clock time at which it was written, so event files are **not
//! bit-reproducible** across runs even when the metrics are; the crate's own metrics files,
//! which contain no wall time, are the deterministic record. `scripts/check_tensorboard.py`
//! reads a file with the official `tensorboard` package to confirm compatibility.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, BufWriter, ErrorKind, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use prost::Message as _;

use crate::error::{Error, Result};

/// The `file_version` of the first event in every file.
const FILE_VERSION: &str = "brain.Event:2";

/// Bytes of framing around each record's data: length (8), length CRC (4), data CRC (4).
const FRAMING_BYTES: u64 = 16;

/// `tensorflow.Event`, restricted to the fields this module uses.
#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    wall_time: f64,
    /// Global step.
    #[prost(int64, tag = "2")]
    step: i64,
    /// The payload.
    #[prost(oneof = "EventWhat", tags = "3, 5")]
    what: Option<EventWhat>,
}

/// `tensorflow.Event.what`, restricted to the variants this module uses.
#[derive(Clone, PartialEq, prost::Oneof)]
enum EventWhat {
    /// The file's format version, in the first event only.
    #[prost(string, tag = "3")]
    FileVersion(String),
    /// Summary values.
    #[prost(message, tag = "5")]
    Summary(Summary),
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    /// The values.
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value`, restricted to scalars.
#[derive(Clone, PartialEq, prost::Message)]
struct SummaryValue {
    /// The series name.
    #[prost(string, tag = "1")]
    tag: String,
    /// The value.
    #[prost(oneof = "SummaryValueKind", tags = "2")]
    value: Option<SummaryValueKind>,
}

/// `tensorflow.Summary.Value.value`, restricted to scalars.
#[derive(Clone, PartialEq, prost::Oneof)]
enum SummaryValueKind {
    /// A scalar.
    #[prost(float, tag = "2")]
    SimpleValue(f32),
}

/// The TFRecord checksum: CRC-32C (Castagnoli) of `data`, rotated right by 15 bits and
/// offset by `0xa282ead8`, so that a CRC of data that itself contains CRCs stays well mixed.
fn masked_crc(data: &[u8]) -> u32 {
    mask(crc32c::crc32c(data))
}

/// The TFRecord mask applied to a raw CRC: `((crc >> 15) | (crc << 17)) + 0xa282ead8`
/// (wrapping), i.e. a right rotation by 15 bits and an offset.
fn mask(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Seconds since the Unix epoch, from the system clock.
fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The host name for file names, restricted to `[A-Za-z0-9._-]`, or `cascade`.
fn hostname() -> String {
    let raw = std::env::var("HOSTNAME")
        .ok()
        .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
        .or_else(|| std::env::var("COMPUTERNAME").ok())
        .unwrap_or_default();
    let clean: String = raw
        .trim()
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
        .collect();
    if clean.is_empty() {
        "cascade".to_owned()
    } else {
        clean
    }
}

/// A buffered writer of scalar events to one TensorBoard event file.
///
/// Records are buffered in memory; [`EventWriter::flush`] writes them out and returns the
/// file's length, which a checkpoint stores so that [`EventWriter::resume`] can cut off
/// whatever was written after it. Dropping the writer flushes it, ignoring errors.
#[derive(Debug)]
pub struct EventWriter {
    /// The buffered file.
    out: BufWriter<File>,
    /// The event file.
    path: PathBuf,
    /// Bytes in the file once the buffer is flushed.
    len: u64,
}

impl EventWriter {
    /// Create a new event file in `dir` (created if needed) and write the file_version record.
    ///
    /// The file is named `events.out.tfevents.<unix-seconds>.<hostname>`; if a file of that
    /// name already exists (two writers started in the same second), `.1`, `.2`, … is
    /// appended. The file_version record is flushed before this returns.
    pub fn create(dir: &Path) -> Result<Self> {
        if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        // Never through a link into another directory.
        crate::run::rundir::real_dir(dir)?;
        let wall_time = now();
        let base = format!("events.out.tfevents.{}.{}", wall_time as u64, hostname());
        let mut suffix = 0u32;
        let (file, path) = loop {
            let name = if suffix == 0 {
                base.clone()
            } else {
                format!("{base}.{suffix}")
            };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(file) => break (file, path),
                Err(e) if e.kind() == ErrorKind::AlreadyExists && suffix < 10_000 => suffix += 1,
                Err(e) => return Err(Error::io(path, e)),
            }
        };
        let mut writer = EventWriter {
            out: BufWriter::new(file),
            path,
            len: 0,
        };
        writer.write_event(&Event {
            wall_time,
            step: 0,
            what: Some(EventWhat::FileVersion(FILE_VERSION.to_owned())),
        })?;
        writer.flush()?;
        Ok(writer)
    }

    /// Reopen an existing event file for appending after truncating it to `len` bytes (resume
    /// after a crash: `len` is what [`EventWriter::flush`] returned at the last checkpoint).
    ///
    /// The first `len` bytes are checked to be whole, uncorrupted records starting with the
    /// file_version record; it is an error if they are not, or if the file is shorter than
    /// `len` (data the checkpoint relies on has been lost).
    pub fn resume(path: &Path, len: u64) -> Result<Self> {
        let mut file =
            crate::run::rundir::open_own(path, OpenOptions::new().read(true).write(true))?;
        let actual = file.metadata().map_err(|e| Error::io(path, e))?.len();
        if actual < len {
            return Err(Error::Invalid {
                path: path.to_owned(),
                message: format!(
                    "event file is {actual} bytes, shorter than the {len} bytes recorded at \
                     the checkpoint"
                ),
            });
        }
        let events = read_events(BufReader::new((&file).take(len)), path)?;
        if !matches!(
            events.first(),
            Some(Event {
                what: Some(EventWhat::FileVersion(_)),
                ..
            })
        ) {
            return Err(Error::Invalid {
                path: path.to_owned(),
                message: "not an event file: the first record is not a file_version event"
                    .to_owned(),
            });
        }
        file.set_len(len).map_err(|e| Error::io(path, e))?;
        file.seek(SeekFrom::Start(len))
            .map_err(|e| Error::io(path, e))?;
        Ok(EventWriter {
            out: BufWriter::new(file),
            path: path.to_owned(),
            len,
        })
    }

    /// Append a scalar. `wall_time` is taken from the system clock (this does not affect the
    /// determinism of metrics files, but it makes event files not bit-reproducible).
    pub fn add_scalar(&mut self, tag: &str, value: f32, step: i64) -> Result<()> {
        self.write_event(&Event {
            wall_time: now(),
            step,
            what: Some(EventWhat::Summary(Summary {
                value: vec![SummaryValue {
                    tag: tag.to_owned(),
                    value: Some(SummaryValueKind::SimpleValue(value)),
                }],
            })),
        })
    }

    /// Flush to disk (without fsync) and return the file's length in bytes.
    pub fn flush(&mut self) -> Result<u64> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))?;
        Ok(self.len)
    }

    /// Path of the event file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frame `event` as one TFRecord and append it to the buffer.
    fn write_event(&mut self, event: &Event) -> Result<()> {
        let data = event.encode_to_vec();
        let header = (data.len() as u64).to_le_bytes();
        let mut record = Vec::with_capacity(data.len() + FRAMING_BYTES as usize);
        record.extend_from_slice(&header);
        record.extend_from_slice(&masked_crc(&header).to_le_bytes());
        record.extend_from_slice(&data);
        record.extend_from_slice(&masked_crc(&data).to_le_bytes());
        self.out
            .write_all(&record)
            .map_err(|e| Error::io(&self.path, e))?;
        self.len += record.len() as u64;
        Ok(())
    }
}

/// Fill `buf` from `input`; `Ok(false)` if the input ended before the first byte, an error
/// if it ended part-way.
fn read_exact_or_eof(input: &mut impl Read, buf: &mut [u8], path: &Path, at: u64) -> Result<bool> {
    let mut filled = 0;
    while filled < buf.len() {
        match input.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(Error::io(path, e)),
        }
    }
    if filled == 0 {
        Ok(false)
    } else if filled < buf.len() {
        Err(corrupt(path, at, "truncated record"))
    } else {
        Ok(true)
    }
}

/// The error for a corrupt record starting at byte `at`.
fn corrupt(path: &Path, at: u64, what: &str) -> Error {
    Error::Invalid {
        path: path.to_owned(),
        message: format!("corrupt event file: {what} in the record at byte {at}"),
    }
}

/// Every event in `input`, checking both CRCs of every record.
fn read_events(mut input: impl Read, path: &Path) -> Result<Vec<Event>> {
    let mut events = Vec::new();
    let mut at = 0u64;
    let mut header = [0u8; 12];
    while read_exact_or_eof(&mut input, &mut header, path, at)? {
        let (len_bytes, len_crc) = header.split_at(8);
        if masked_crc(len_bytes).to_le_bytes() != len_crc {
            return Err(corrupt(path, at, "length checksum mismatch"));
        }
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes"));
        // `take` + `read_to_end` allocates as data arrives, not `len` bytes up front.
        let mut data = Vec::new();
        (&mut input)
            .take(len)
            .read_to_end(&mut data)
            .map_err(|e| Error::io(path, e))?;
        let mut data_crc = [0u8; 4];
        if (data.len() as u64) < len || !read_exact_or_eof(&mut input, &mut data_crc, path, at)? {
            return Err(corrupt(path, at, "truncated record"));
        }
        if masked_crc(&data).to_le_bytes() != data_crc {
            return Err(corrupt(path, at, "data checksum mismatch"));
        }
        let event = Event::decode(data.as_slice())
            .map_err(|e| corrupt(path, at, &format!("undecodable event ({e})")))?;
        events.push(event);
        at += len + FRAMING_BYTES;
    }
    Ok(events)
}

/// Read back all scalar `(tag, step, value)` records of an event file, in file order,
/// checking both CRCs of every record; error on corruption (including a truncated last
/// record). Summary values that are not `simple_value` scalars are skipped.
pub fn read_scalars(path: &Path) -> Result<Vec<(String, i64, f32)>> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let events = read_events(BufReader::new(file), path)?;
    let mut scalars = Vec::new();
    for event in events {
        if let Some(EventWhat::Summary(summary)) = event.what {
            for value in summary.value {
                if let Some(SummaryValueKind::SimpleValue(v)) = value.value {
                    scalars.push((value.tag, event.step, v));
                }
            }
        }
    }
    Ok(scalars)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The scalars of the round-trip tests: a few tags, many steps, awkward values.
    fn sample(n: i64) -> Vec<(String, i64, f32)> {
        let mut out = Vec::new();
        for step in 0..n {
            out.push(("reward/episode".to_owned(), step, step as f32 * 0.5 - 3.25));
            out.push(("loss".to_owned(), step, (step as f32).sin()));
        }
        out.push(("edge/negative_step".to_owned(), -7, f32::MIN_POSITIVE));
        out.push(("edge/big".to_owned(), i64::MAX, f32::MAX));
        out.push(("édge/ünïcode".to_owned(), 1 << 40, -0.0));
        out
    }

    fn write_all(writer: &mut EventWriter, scalars: &[(String, i64, f32)]) {
        for (tag, step, value) in scalars {
            writer.add_scalar(tag, *value, *step).unwrap();
        }
    }

    #[test]
    fn crc32c_and_mask_match_known_vectors() {
        // The standard CRC-32C check value.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        // By hand: 0xe3069283 >> 15 = 0x0001c60d (0xe306 << 1, plus bit 15 of 0x9283, which
        // is 1); 0xe3069283 << 17 keeps the low 15 bits 0x1283, giving 0x25060000; their OR
        // is 0x2507c60d; 0x2507c60d + 0xa282ead8 = 0xc78ab0e5 (no overflow past 32 bits).
        assert_eq!(mask(0xe306_9283), 0xc78a_b0e5);
        assert_eq!(masked_crc(b"123456789"), 0xc78a_b0e5);
        // Zero maps to the bare offset.
        assert_eq!(mask(0), 0xa282_ead8);
    }

    #[test]
    fn round_trip_many_scalars() {
        let dir = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(dir.path()).unwrap();
        let name = writer
            .path()
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .to_owned();
        assert!(name.starts_with("events.out.tfevents."), "{name}");
        assert_eq!(writer.path().parent().unwrap(), dir.path());
        let scalars = sample(1000);
        write_all(&mut writer, &scalars);
        let len = writer.flush().unwrap();
        assert_eq!(len, std::fs::metadata(writer.path()).unwrap().len());
        let back = read_scalars(writer.path()).unwrap();
        assert_eq!(back.len(), scalars.len());
        for (a, b) in back.iter().zip(&scalars) {
            assert_eq!((&a.0, a.1), (&b.0, b.1));
            assert_eq!(a.2.to_bits(), b.2.to_bits());
        }
        // The first record is the file_version event.
        let file = File::open(writer.path()).unwrap();
        let events = read_events(BufReader::new(file), writer.path()).unwrap();
        assert_eq!(
            events[0].what,
            Some(EventWhat::FileVersion("brain.Event:2".to_owned()))
        );
        assert_eq!(events.len(), scalars.len() + 1);
        assert!(events.iter().all(|e| e.wall_time > 1.0e9));
    }

    #[test]
    fn create_in_missing_dir_and_same_second_names_differ() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("a/b");
        let w1 = EventWriter::create(&sub).unwrap();
        let w2 = EventWriter::create(&sub).unwrap();
        assert_ne!(w1.path(), w2.path());
        assert!(read_scalars(w1.path()).unwrap().is_empty());
        assert!(read_scalars(w2.path()).unwrap().is_empty());
    }

    #[test]
    fn resume_truncates_to_flushed_length_and_continues() {
        let dir = tempfile::tempdir().unwrap();
        let all = sample(50);
        let (first, rest) = all.split_at(40);
        let (lost, after) = rest.split_at(30);
        let mut writer = EventWriter::create(dir.path()).unwrap();
        write_all(&mut writer, first);
        let checkpoint = writer.flush().unwrap();
        // Written after the checkpoint, then the "crash" (drop flushes them to disk, which is
        // the worst case: they are in the file and must be cut off).
        write_all(&mut writer, lost);
        let path = writer.path().to_owned();
        drop(writer);
        assert!(std::fs::metadata(&path).unwrap().len() > checkpoint);

        let mut writer = EventWriter::resume(&path, checkpoint).unwrap();
        assert_eq!(writer.path(), path);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), checkpoint);
        write_all(&mut writer, after);
        let len = writer.flush().unwrap();
        assert_eq!(len, std::fs::metadata(&path).unwrap().len());

        let back = read_scalars(&path).unwrap();
        let expected: Vec<_> = first.iter().chain(after).cloned().collect();
        assert_eq!(back, expected);
    }

    #[test]
    fn resume_rejects_bad_lengths() {
        let dir = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(dir.path()).unwrap();
        let first = writer.flush().unwrap();
        writer.add_scalar("x", 1.0, 1).unwrap();
        let len = writer.flush().unwrap();
        let path = writer.path().to_owned();
        drop(writer);
        // Longer than the file, mid-record, and before the file_version record.
        for bad in [len + 1, first + 3, 0] {
            let err = EventWriter::resume(&path, bad).unwrap_err();
            assert!(matches!(err, Error::Invalid { .. }), "{bad}: {err}");
        }
        // Failed resumes leave the file alone.
        assert_eq!(std::fs::metadata(&path).unwrap().len(), len);
        assert!(EventWriter::resume(&dir.path().join("missing"), 0).is_err());
    }

    #[test]
    fn flipped_byte_is_detected() {
        let dir = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(dir.path()).unwrap();
        write_all(&mut writer, &sample(3));
        writer.flush().unwrap();
        let path = writer.path().to_owned();
        drop(writer);
        let good = std::fs::read(&path).unwrap();
        // Flip one bit at every position: in a length, a CRC or data, all must be caught.
        for i in 0..good.len() {
            let mut bad = good.clone();
            bad[i] ^= 0x10;
            std::fs::write(&path, &bad).unwrap();
            let err = read_scalars(&path).unwrap_err();
            assert!(
                matches!(&err, Error::Invalid { message, .. } if message.contains("corrupt")),
                "byte {i}: {err}"
            );
        }
        // A truncated last record is corruption too.
        std::fs::write(&path, &good[..good.len() - 1]).unwrap();
        assert!(read_scalars(&path).is_err());
        std::fs::write(&path, &good).unwrap();
        assert_eq!(read_scalars(&path).unwrap().len(), sample(3).len());
    }

    /// Leaves an event file for `scripts/check_tensorboard.py` in `$CASCADE_TB_OUT`:
    /// `CASCADE_TB_OUT=/tmp/tb cargo test --lib tensorboard -- --ignored`.
    #[test]
    #[ignore = "writes outside a temp dir; set CASCADE_TB_OUT"]
    fn write_file_for_tensorboard_check() {
        let Some(dir) = std::env::var_os("CASCADE_TB_OUT") else {
            return;
        };
        let mut writer = EventWriter::create(Path::new(&dir)).unwrap();
        for step in 0..100 {
            writer
                .add_scalar("train/return", step as f32 * 0.25, step)
                .unwrap();
            writer
                .add_scalar("train/loss", 1.0 / (step as f32 + 1.0), step)
                .unwrap();
        }
        writer.flush().unwrap();
        println!("{}", writer.path().display());
    }
}
