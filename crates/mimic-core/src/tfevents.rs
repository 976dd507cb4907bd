//! TensorBoard event files (`events.out.tfevents.*`), written by hand: TFRecord framing (a
//! little-endian u64 length, its masked CRC-32C, the bytes, their masked CRC-32C) around
//! `Event` protobufs (wall time, step, a `Summary` of scalar values, or a `SessionLog`). Only
//! the fields TensorBoard's scalar dashboard reads are written.
//!
//! A resumed run writes a `SessionLog` START at the step it resumes from plus one: TensorBoard
//! then drops the points an interrupted run logged after its last checkpoint, so the curve is
//! one line, not two overlapping ones.

use std::io::Write;
use std::path::{Path, PathBuf};

/// CRC-32C (Castagnoli), as TFRecord uses it.
pub fn crc32c(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 { 0x82F6_3B78 ^ (c >> 1) } else { c >> 1 };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    let mut c = !0u32;
    for &b in bytes {
        c = TABLE[((c ^ u32::from(b)) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

fn masked(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord: the framing around `data`.
pub fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend(len);
    out.extend(masked(crc32c(&len)).to_le_bytes());
    out.extend(data);
    out.extend(masked(crc32c(data)).to_le_bytes());
    out
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field `number` holding `bytes`.
fn field(out: &mut Vec<u8>, number: u64, bytes: &[u8]) {
    varint(out, number << 3 | 2);
    varint(out, bytes.len() as u64);
    out.extend(bytes);
}

/// An `Event` with its wall time and step, then `rest` (its other fields, encoded).
fn event(wall_time: f64, step: i64, rest: &[u8]) -> Vec<u8> {
    let mut e = vec![0x09];
    e.extend(wall_time.to_le_bytes());
    e.push(0x10);
    varint(&mut e, step as u64);
    e.extend(rest);
    e
}

/// An `Event` holding a `Summary` of scalar values (`tag`, value).
pub fn scalars_event(wall_time: f64, step: i64, values: &[(&str, f32)]) -> Vec<u8> {
    let mut summary = Vec::new();
    for (tag, v) in values {
        let mut value = Vec::new();
        field(&mut value, 1, tag.as_bytes());
        value.push(0x15);
        value.extend(v.to_le_bytes());
        field(&mut summary, 1, &value);
    }
    let mut rest = Vec::new();
    field(&mut rest, 5, &summary);
    event(wall_time, step, &rest)
}

/// The first `Event` of a file: its format version.
pub fn version_event(wall_time: f64) -> Vec<u8> {
    let mut rest = Vec::new();
    field(&mut rest, 3, b"brain.Event:2");
    event(wall_time, 0, &rest)
}

/// A `SessionLog` START at `step`: TensorBoard drops what was logged at `step` and after.
pub fn restart_event(wall_time: f64, step: i64) -> Vec<u8> {
    let mut rest = Vec::new();
    // Event.session_log (7) { status: START (1) }
    field(&mut rest, 7, &[0x08, 0x01]);
    event(wall_time, step, &rest)
}

fn now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// An event file being written. A write that fails (a full disk) turns the log off with one
/// warning: TensorBoard output never fails a run.
#[derive(Debug)]
pub struct EventLog {
    path: PathBuf,
    file: Option<std::fs::File>,
}

impl EventLog {
    /// Starts a new event file in `dir` (created if needed); `resumed_at`: the step a resumed
    /// run continues from (its later points from before are dropped by TensorBoard).
    pub fn create(dir: &Path, resumed_at: Option<u64>) -> Self {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").map(|h| h.trim().to_string()).unwrap_or_else(|_| "host".into());
        // TensorBoard reads a folder's files in name order: a later file gets a later time in
        // its name even within one second of the last (a kill and an immediate resume).
        let latest = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .filter_map(|e| e.ok()?.file_name().to_str()?.strip_prefix("events.out.tfevents.")?.split('.').next()?.parse::<u64>().ok())
            .max();
        let secs = (now() as u64).max(latest.map_or(0, |l| l + 1));
        let path = dir.join(format!("events.out.tfevents.{secs}.{host}.{}.0", std::process::id()));
        let mut log = Self { path, file: None };
        match std::fs::create_dir_all(dir).and_then(|()| std::fs::OpenOptions::new().create(true).append(true).open(&log.path)) {
            Ok(f) => log.file = Some(f),
            Err(e) => {
                tracing::warn!("TensorBoard log off: cannot create {}: {}", log.path.display(), crate::text::io_reason(&e));
                return log;
            }
        }
        log.write(&version_event(now()));
        if let Some(step) = resumed_at {
            log.write(&restart_event(now(), step as i64 + 1));
        }
        log
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write(&mut self, event: &[u8]) {
        let Some(f) = self.file.as_mut() else { return };
        // A test's stand-in for a full disk (`MIMIC_FAULT=tensorboard.write:enospc`).
        if let Err(e) = crate::fsutil::fault("tensorboard.write").and_then(|()| f.write_all(&record(event))).and_then(|()| f.flush()) {
            tracing::warn!("TensorBoard log off: cannot write {}: {}", self.path.display(), crate::text::io_reason(&e));
            self.file = None;
        }
    }

    /// Logs every number of a `metrics.jsonl` row (other than its `step`) as a scalar of that
    /// name at the row's step.
    pub fn row(&mut self, row: &serde_json::Value) {
        let (Some(step), Some(fields)) = (row.get("step").and_then(serde_json::Value::as_u64), row.as_object()) else { return };
        let values: Vec<(&str, f32)> = fields.iter().filter(|(k, _)| k.as_str() != "step").filter_map(|(k, v)| Some((k.as_str(), v.as_f64()? as f32))).collect();
        if !values.is_empty() {
            self.write(&scalars_event(now(), step as i64, &values));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_and_the_record_framing_match_the_format() {
        // The standard CRC-32C check value, and an empty record's length CRC.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        let r = record(b"");
        assert_eq!(r.len(), 16);
        assert_eq!(&r[..8], &0u64.to_le_bytes());
        assert_eq!(u32::from_le_bytes(r[8..12].try_into().unwrap()), masked(crc32c(&0u64.to_le_bytes())));
    }

    #[test]
    fn a_restart_is_a_session_log_start() {
        let e = restart_event(0.0, 21);
        assert_eq!(&e[9..], &[0x10, 21, 0x3a, 2, 0x08, 0x01]);
    }

    #[test]
    fn a_scalar_event_encodes_step_tag_and_value() {
        let e = scalars_event(1.5, 300, &[("loss", 0.25)]);
        // wall_time (double), step (varint 300 = ac 02), summary { value { tag, simple_value } }
        assert_eq!(&e[..9], &[0x09, 0, 0, 0, 0, 0, 0, 0xf8, 0x3f]);
        assert_eq!(&e[9..12], &[0x10, 0xac, 0x02]);
        let value = [&[0x0a, 4][..], b"loss", &[0x15], &0.25f32.to_le_bytes()].concat();
        let summary = [&[0x0a, value.len() as u8][..], &value].concat();
        assert_eq!(&e[12..], [&[0x2a, summary.len() as u8][..], &summary].concat().as_slice());
    }
}
