//! A TensorBoard event file writer for scalars, so a run folder opens in TensorBoard.
//!
//! The format is TFRecord framing around `Event` protocol buffers: each record is the
//! payload length (u64 LE), the masked CRC-32C of those 8 bytes, the payload, and the masked
//! CRC-32C of the payload. The payload is hand-encoded protobuf: `Event { wall_time = 1
//! (double), step = 2 (int64), file_version = 3 (string), summary = 5 { value = 1 { tag = 1,
//! simple_value = 2 (float) } } }`. Only these few fields are needed, so a protobuf dependency
//! would not earn its place.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), bitwise per byte via a table.
pub fn crc32c(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, slot) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0x82F6_3B78 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
            *slot = c;
        }
        t
    });
    let mut crc = !0u32;
    for &b in data {
        crc = table[((crc ^ b as u32) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// TFRecord's masking of a CRC.
fn masked(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn length_delimited(field: u32, bytes: &[u8], out: &mut Vec<u8>) {
    varint(((field << 3) | 2) as u64, out);
    varint(bytes.len() as u64, out);
    out.extend_from_slice(bytes);
}

/// One `Event` payload.
fn event(
    wall_time: f64,
    step: i64,
    file_version: Option<&str>,
    scalars: &[(&str, f32)],
) -> Vec<u8> {
    let mut out = Vec::new();
    out.push(0x09); // field 1, fixed64
    out.extend_from_slice(&wall_time.to_le_bytes());
    out.push(0x10); // field 2, varint
    varint(step as u64, &mut out);
    if let Some(v) = file_version {
        length_delimited(3, v.as_bytes(), &mut out);
    }
    if !scalars.is_empty() {
        let mut summary = Vec::new();
        for (tag, value) in scalars {
            let mut v = Vec::new();
            length_delimited(1, tag.as_bytes(), &mut v);
            v.push(0x15); // field 2, fixed32
            v.extend_from_slice(&value.to_le_bytes());
            length_delimited(1, &v, &mut summary);
        }
        length_delimited(5, &summary, &mut out);
    }
    out
}

/// A TFRecord around `payload`.
fn record(payload: &[u8]) -> Vec<u8> {
    let len = (payload.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(payload.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked(crc32c(&len)).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked(crc32c(payload)).to_le_bytes());
    out
}

/// Appends scalar events to one event file.
pub struct EventWriter {
    path: PathBuf,
    file: File,
}

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.<unix seconds>.isorl` with its version record.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        let path = dir.join(format!("events.out.tfevents.{}.isorl", now() as u64));
        let mut file = File::create(&path)?;
        file.write_all(&record(&event(now(), 0, Some("brain.Event:2"), &[])))?;
        file.flush()?;
        Ok(Self { path, file })
    }

    /// Opens an existing event file for appending (a resumed run).
    pub fn append(path: &Path) -> std::io::Result<Self> {
        let file = OpenOptions::new().append(true).open(path)?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes scalars (non-finite values skipped) at `step`, flushed.
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> std::io::Result<()> {
        let finite: Vec<(&str, f32)> = values
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(k, v)| (*k, *v as f32))
            .collect();
        self.file
            .write_all(&record(&event(now(), step as i64, None, &finite)))?;
        self.file.flush()
    }
}

/// Reads back the `(step, tag, value)` scalars of an event file (tests and tools).
pub fn read_scalars(bytes: &[u8]) -> Result<Vec<(i64, String, f32)>, String> {
    fn read_varint(b: &[u8], at: &mut usize) -> Result<u64, String> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = *b.get(*at).ok_or("varint past the end")?;
            *at += 1;
            v |= ((byte & 0x7f) as u64) << shift;
            if byte & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err("varint too long".into())
    }
    /// (field, wire type, value or slice) of each field.
    fn fields(b: &[u8]) -> Result<Vec<(u32, &[u8], u64)>, String> {
        let mut at = 0;
        let mut out = vec![];
        while at < b.len() {
            let key = read_varint(b, &mut at)?;
            let (field, wire) = ((key >> 3) as u32, key & 7);
            match wire {
                0 => {
                    let v = read_varint(b, &mut at)?;
                    out.push((field, &b[0..0], v));
                }
                1 => {
                    out.push((field, b.get(at..at + 8).ok_or("fixed64 past the end")?, 0));
                    at += 8;
                }
                2 => {
                    let n = read_varint(b, &mut at)? as usize;
                    out.push((field, b.get(at..at + n).ok_or("bytes past the end")?, 0));
                    at += n;
                }
                5 => {
                    out.push((field, b.get(at..at + 4).ok_or("fixed32 past the end")?, 0));
                    at += 4;
                }
                w => return Err(format!("wire type {w}")),
            }
        }
        Ok(out)
    }
    let mut at = 0;
    let mut out = vec![];
    while at < bytes.len() {
        let head = bytes.get(at..at + 12).ok_or("truncated record header")?;
        let len = u64::from_le_bytes(head[..8].try_into().unwrap()) as usize;
        if u32::from_le_bytes(head[8..12].try_into().unwrap()) != masked(crc32c(&head[..8])) {
            return Err(format!("bad length CRC at byte {at}"));
        }
        let payload = bytes
            .get(at + 12..at + 12 + len)
            .ok_or("truncated record")?;
        let crc = bytes
            .get(at + 12 + len..at + 16 + len)
            .ok_or("truncated record CRC")?;
        if u32::from_le_bytes(crc.try_into().unwrap()) != masked(crc32c(payload)) {
            return Err(format!("bad payload CRC at byte {at}"));
        }
        at += 16 + len;
        let mut step = 0i64;
        for (field, data, v) in fields(payload)? {
            match field {
                2 => step = v as i64,
                5 => {
                    for (_, value, _) in fields(data)? {
                        let mut tag = String::new();
                        let mut x = f32::NAN;
                        for (f, d, _) in fields(value)? {
                            match f {
                                1 => tag = String::from_utf8_lossy(d).into_owned(),
                                2 => {
                                    x = f32::from_le_bytes(d.try_into().map_err(|_| "float size")?)
                                }
                                _ => {}
                            }
                        }
                        out.push((step, tag, x));
                    }
                }
                _ => {}
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_values() {
        // RFC 3720 §B.4 and the common "123456789" check value.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xffu8; 32]), 0x62A8_AB43);
    }

    #[test]
    fn written_scalars_read_back_with_valid_framing() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.scalars(100, &[("train/return", 12.5), ("skip", f64::NAN)])
            .unwrap();
        w.scalars(300, &[("train/return", 20.0), ("loss", 0.25)])
            .unwrap();
        let bytes = std::fs::read(w.path()).unwrap();
        let got = read_scalars(&bytes).unwrap();
        assert_eq!(
            got,
            vec![
                (100, "train/return".to_string(), 12.5),
                (300, "train/return".to_string(), 20.0),
                (300, "loss".to_string(), 0.25)
            ]
        );
        assert!(w
            .path()
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .contains("tfevents"));
        let mut broken = bytes.clone();
        let n = broken.len();
        broken[n - 6] ^= 1;
        assert!(read_scalars(&broken).unwrap_err().contains("CRC"));
    }
}
