//! MCAP logging of training curves: one file per run segment (`logs/seg-NNNN.mcap`), one
//! channel per topic, JSON messages (`json` message encoding) with a JSON Schema (`jsonschema`
//! schema encoding) inferred from the topic's first message, so Foxglove and the `mcap`
//! libraries can read and plot them.
//!
//! Each message is the logged value's JSON object plus a `step` field; its log time is the wall
//! clock (nanoseconds since the Unix epoch) and its sequence the step. Chunks are small
//! (64 KiB) and uncompressed (no zstd threads); [`Logger::flush`] closes the current chunk, so
//! after a crash everything up to the last flush is recoverable (readers' skip-end-magic
//! options). Appending to an existing MCAP file is unsupported, hence [`next_segment`].

use anyhow::{Context, bail};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The first unused `dir/seg-NNNN.mcap` (the directory is created).
pub fn next_segment(dir: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for n in 0..10_000 {
        let p = dir.join(format!("seg-{n:04}.mcap"));
        if !p.exists() {
            return Ok(p);
        }
    }
    bail!("{}: no free segment name", dir.display())
}

/// The `dir/seg-NNNN.mcap` files, by name.
pub fn segments(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| Some(e.ok()?.path()))
        .filter(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
            name.is_some_and(|n| n.starts_with("seg-") && n.ends_with(".mcap"))
        })
        .collect();
    paths.sort();
    Ok(paths)
}

/// An MCAP file being written.
pub struct Logger {
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    path: PathBuf,
}

/// A JSON Schema for values shaped like `v` (object properties typed from `v`).
pub fn schema_of(v: &serde_json::Value) -> serde_json::Value {
    use serde_json::{Value, json};
    match v {
        Value::Object(m) => {
            let props: serde_json::Map<String, Value> =
                m.iter().map(|(k, x)| (k.clone(), schema_of(x))).collect();
            json!({"type": "object", "properties": props})
        }
        Value::Array(a) => match a.first() {
            Some(x) => json!({"type": "array", "items": schema_of(x)}),
            None => json!({"type": "array"}),
        },
        Value::Number(_) => json!({"type": "number"}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Null => json!({}),
    }
}

impl Logger {
    /// Creates (truncates) `path`.
    pub fn new(path: &Path) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(64 * 1024))
            .profile("")
            .library("wingman-trainer")
            .create(BufWriter::new(file))
            .with_context(|| format!("starting MCAP file {}", path.display()))?;
        Ok(Self {
            writer,
            channels: HashMap::new(),
            path: path.to_path_buf(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Logs `value` (which must serialise to a JSON object) on `topic` at `step`.
    pub fn log(&mut self, topic: &str, step: u64, value: &impl Serialize) -> anyhow::Result<()> {
        let mut v = serde_json::to_value(value)?;
        let obj = v
            .as_object_mut()
            .with_context(|| format!("MCAP topic {topic}: the value must be a JSON object"))?;
        obj.insert("step".into(), step.into());
        let channel_id = match self.channels.get(topic) {
            Some(&id) => id,
            None => {
                let schema = serde_json::to_vec(&schema_of(&v))?;
                let schema_id = self.writer.add_schema(topic, "jsonschema", &schema)?;
                let id = self
                    .writer
                    .add_channel(schema_id, topic, "json", &BTreeMap::new())?;
                self.channels.insert(topic.to_string(), id);
                id
            }
        };
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let data = serde_json::to_vec(&v)?;
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: step as u32,
                log_time: now,
                publish_time: now,
            },
            &data,
        )?;
        Ok(())
    }

    /// Closes the current chunk and flushes the file (call at checkpoints).
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.writer.flush()?;
        Ok(())
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.writer.finish()?;
        Ok(())
    }
}

/// Reads every message of an MCAP file back as `(topic, JSON value)` (tests and tools). A file
/// cut short yields the messages before the damaged tail, with a warning naming the file; a
/// file with nothing readable is an error.
pub fn read_all(path: &Path) -> anyhow::Result<Vec<(String, serde_json::Value)>> {
    let seg = read_segment(path)?;
    match seg.error {
        Some(e) if seg.messages.is_empty() => bail!("{}: {e}", path.display()),
        Some(e) => {
            tracing::warn!(
                "{}: {e}; kept the {} messages before it",
                path.display(),
                seg.messages.len()
            );
            Ok(seg.messages)
        }
        None => Ok(seg.messages),
    }
}

/// A segment's messages. A read cut short (a crash mid-chunk, a file that is not MCAP) keeps
/// the messages before the cut and says why in `error`.
#[derive(Debug, Default)]
pub struct Segment {
    pub messages: Vec<(String, serde_json::Value)>,
    pub error: Option<String>,
}

/// Reads one MCAP segment, tolerating a truncated end (a killed run's last segment ends
/// mid-chunk; everything up to the logger's last flush is there).
pub fn read_segment(path: &Path) -> anyhow::Result<Segment> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut seg = Segment::default();
    if bytes.is_empty() {
        seg.error = Some("empty file".into());
        return Ok(seg);
    }
    let mut bad_json = 0usize;
    match mcap::MessageStream::new(&bytes) {
        Err(e) => seg.error = Some(e.to_string()),
        Ok(stream) => {
            for m in stream {
                match m {
                    Err(e) => {
                        seg.error = Some(e.to_string());
                        break;
                    }
                    Ok(m) => match serde_json::from_slice(&m.data) {
                        Ok(v) => seg.messages.push((m.channel.topic.clone(), v)),
                        Err(_) => bad_json += 1,
                    },
                }
            }
        }
    }
    if bad_json > 0 {
        let e = format!("{bad_json} message(s) not JSON, ignored");
        seg.error = Some(seg.error.map_or(e.clone(), |x| format!("{x}; {e}")));
    }
    Ok(seg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Losses {
        total: f32,
        parts: [f32; 2],
    }

    #[test]
    fn writes_segments_that_read_back() {
        let dir = std::env::temp_dir().join(format!("wingman-mcaplog-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let p0 = next_segment(&dir).unwrap();
        assert!(p0.ends_with("seg-0000.mcap"));
        let mut log = Logger::new(&p0).unwrap();
        for step in 0..5u64 {
            let l = Losses {
                total: step as f32 * 0.5,
                parts: [1.0, step as f32],
            };
            log.log("losses/train", step, &l).unwrap();
            if step == 2 {
                log.flush().unwrap();
            }
        }
        log.log("eval/cosine", 4, &serde_json::json!({"matched": 0.9}))
            .unwrap();
        assert!(
            log.log("bad", 0, &3.0f32).is_err(),
            "non-objects are refused"
        );
        log.finish().unwrap();
        let p1 = next_segment(&dir).unwrap();
        assert!(p1.ends_with("seg-0001.mcap"));
        assert_eq!(segments(&dir).unwrap(), std::slice::from_ref(&p0));
        let msgs = read_all(&p0).unwrap();
        assert_eq!(msgs.len(), 6);
        let train: Vec<_> = msgs.iter().filter(|(t, _)| t == "losses/train").collect();
        assert_eq!(train.len(), 5);
        assert_eq!(train[3].1["step"], 3);
        assert_eq!(train[3].1["total"], 1.5);
        assert_eq!(train[4].1["parts"][1], 4.0);
        assert_eq!(msgs[5].0, "eval/cosine");
        assert!(read_segment(&p0).unwrap().error.is_none(), "complete");
        // Cut short (as by kill -9): the flushed messages survive, the tail is reported.
        let bytes = std::fs::read(&p0).unwrap();
        let cut = dir.join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() - 40]).unwrap();
        let seg = read_segment(&cut).unwrap();
        assert!(seg.error.is_some());
        assert!(seg.messages.len() >= 3, "{} messages", seg.messages.len());
        assert_eq!(read_all(&cut).unwrap().len(), seg.messages.len());
        std::fs::write(&cut, b"not an mcap file").unwrap();
        assert!(read_all(&cut).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
