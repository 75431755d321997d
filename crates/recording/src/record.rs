//! The recorder: subscribes to key expressions and writes every sample it
//! receives into an MCAP file until shut down (SIGINT/SIGTERM finish the
//! file properly). Disk writes run on their own thread, so a slow disk
//! never holds up Zenoh's delivery; what was received is queued, not
//! dropped.

use crate::file::{Incoming, McapSink, SinkOptions};
use crate::{parse_patterns, RecordingError};
use mast_bus::Node;
use mast_msgs::ServiceState;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The `[recorder]` section (`mast record` flags override it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// File to write. Default `recordings/session.mcap`.
    pub out: PathBuf,
    /// Key expressions to record. Default none: everything under the
    /// namespace (`{ns}/**`).
    pub topics: Vec<String>,
    /// A chunk is closed at least this often, ms: what a SIGKILL can cost.
    /// Default 1000.
    pub flush_ms: u64,
    /// A chunk is closed once it holds this much, KiB. Default 1024.
    pub chunk_kib: u64,
    /// zstd compression level, 1–19. Default 3.
    pub zstd_level: u32,
    /// Status heartbeat period on `{ns}/recorder/status`, ms. Default 1000.
    pub status_period_ms: u64,
    /// Replace `out` if it exists. Default false: record into the first
    /// free `NAME.1.mcap`, `NAME.2.mcap`, … next to it instead, so that a
    /// restarted recorder never destroys the recording before it.
    pub overwrite: bool,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            out: PathBuf::from("recordings/session.mcap"),
            topics: Vec::new(),
            flush_ms: 1000,
            chunk_kib: 1024,
            zstd_level: 3,
            status_period_ms: 1000,
            overwrite: false,
        }
    }
}

impl RecorderConfig {
    /// Checks the values that have a range.
    pub fn validate(&self) -> Result<(), RecordingError> {
        if !(1..=19).contains(&self.zstd_level) {
            return Err(RecordingError::Invalid(format!(
                "recorder.zstd_level = {}: expected 1 to 19",
                self.zstd_level
            )));
        }
        if self.chunk_kib == 0 {
            return Err(RecordingError::Invalid(
                "recorder.chunk_kib = 0: expected at least 1".into(),
            ));
        }
        parse_patterns(&self.topics)?;
        Ok(())
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSummary {
    pub path: PathBuf,
    pub messages: u64,
    /// Payload bytes, before compression.
    pub payload_bytes: u64,
    /// Size of the finished file.
    pub file_bytes: u64,
    pub elapsed: Duration,
}

/// `path`, or when a file is there already the first free `STEM.N.EXT`.
pub fn unused_path(path: &Path) -> PathBuf {
    if !path.exists() {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    (1u64..)
        .map(|n| path.with_file_name(format!("{stem}.{n}{ext}")))
        .find(|p| !p.exists())
        .expect("a free name")
}

/// Records what `node`'s bus carries until `shutdown` resolves, then
/// finishes the file. The node's heartbeat (its period is
/// `recorder.status_period_ms` when `mast record` opens it) says how much
/// was received; its run id and namespace go into the file's metadata, with
/// what `about` adds (`mast record`: the configuration the run was started
/// with, which `mast replay --check --start` starts services from).
pub async fn record(
    node: &Node,
    cfg: &RecorderConfig,
    about: &BTreeMap<String, String>,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<RecordSummary, RecordingError> {
    let recorder = Recorder::start(node, cfg, about).await?;
    let mut tick = node.heartbeat();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = tick.tick() => {
                if !recorder.on_tick(node).await? {
                    break;
                }
            }
        }
    }
    recorder.finish().await
}

/// A recording under way: Zenoh's callbacks queue each sample, the
/// `mcap-writer` thread writes them.
struct Recorder {
    out: PathBuf,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    writer: std::thread::JoinHandle<Result<McapSink, RecordingError>>,
    /// Samples received, counted in the callbacks.
    received: Arc<AtomicU64>,
    started: Instant,
}

impl Recorder {
    /// Creates the file (beside an existing one unless `cfg.overwrite`),
    /// starts the writer thread and subscribes to `cfg.topics`.
    async fn start(
        node: &Node,
        cfg: &RecorderConfig,
        about: &BTreeMap<String, String>,
    ) -> Result<Recorder, RecordingError> {
        cfg.validate()?;
        let keys = node.keys();
        let topics = if cfg.topics.is_empty() {
            vec![format!("{}/**", keys.namespace())]
        } else {
            cfg.topics.clone()
        };
        let patterns = without_overlaps(parse_patterns(&topics)?);
        let out = if cfg.overwrite {
            cfg.out.clone()
        } else {
            unused_path(&cfg.out)
        };
        if out != cfg.out {
            tracing::warn!(
                "{} exists (an earlier recording; recorder.overwrite = true replaces it): recording into {}",
                cfg.out.display(),
                out.display()
            );
        }
        let sink = McapSink::create(
            &out,
            SinkOptions {
                chunk_size: cfg.chunk_kib * 1024,
                flush_every: Duration::from_millis(cfg.flush_ms),
                zstd_level: cfg.zstd_level,
                metadata: {
                    let mut m = file_metadata(node, &patterns);
                    m.extend(about.iter().map(|(k, v)| (k.clone(), v.clone())));
                    m
                },
            },
        )?;
        let (tx, rx) = flume::unbounded::<Incoming>();
        let writer = spawn_writer(sink, rx, Duration::from_millis(cfg.flush_ms.max(1)))?;
        let received = Arc::new(AtomicU64::new(0));
        let mut subscribers = Vec::new();
        for p in &patterns {
            let (tx, received) = (tx.clone(), received.clone());
            let sub = node
                .session()
                .declare_subscriber(p.clone())
                .callback(move |sample| {
                    received.fetch_add(1, Ordering::Relaxed);
                    let _ = tx.send(incoming(&sample));
                })
                .await
                .map_err(|e| mast_bus::BusError::Zenoh(format!("subscribe {p}: {e}")))?;
            subscribers.push(sub);
        }
        tracing::info!(
            "recording {} into {}",
            patterns
                .iter()
                .map(|p| p.as_str())
                .collect::<Vec<_>>()
                .join(" "),
            out.display()
        );
        Ok(Recorder {
            out,
            subscribers,
            writer,
            received,
            started: Instant::now(),
        })
    }

    /// The status heartbeat; false once the writer has stopped (only an
    /// error stops it early: [`Recorder::finish`] returns it).
    async fn on_tick(&self, node: &Node) -> Result<bool, RecordingError> {
        if self.writer.is_finished() {
            return Ok(false);
        }
        let n = self.received.load(Ordering::Relaxed);
        let mut status = node.status(
            ServiceState::Running,
            format!("recording: {n} messages into {}", self.out.display()),
        );
        status.counters.insert("received".to_string(), n);
        node.send_status(&status).await?;
        Ok(true)
    }

    /// Stops the callbacks (they hold the queue's senders), lets the writer
    /// drain the queue and finishes the file.
    async fn finish(self) -> Result<RecordSummary, RecordingError> {
        for s in self.subscribers {
            let _ = s.undeclare().await;
        }
        let sink = self
            .writer
            .join()
            .map_err(|_| RecordingError::Invalid("the MCAP writer thread panicked".into()))??;
        let (messages, payload_bytes) = (sink.messages(), sink.payload_bytes());
        sink.finish()?;
        let file_bytes = std::fs::metadata(&self.out).map(|m| m.len()).unwrap_or(0);
        Ok(RecordSummary {
            path: self.out,
            messages,
            payload_bytes,
            file_bytes,
            elapsed: self.started.elapsed(),
        })
    }
}

/// A received sample as the writer takes it, stamped with the time now.
fn incoming(sample: &zenoh::sample::Sample) -> Incoming {
    Incoming {
        topic: sample.key_expr().to_string(),
        encoding: sample.encoding().to_string(),
        payload: sample.payload().to_bytes().into_owned(),
        log_time: now_ns(),
        publish_time: sample
            .timestamp()
            .map(|t| t.get_time().to_duration().as_nanos() as u64),
    }
}

/// What the file says about where it came from.
fn file_metadata(
    node: &Node,
    patterns: &[zenoh::key_expr::OwnedKeyExpr],
) -> BTreeMap<String, String> {
    let topics: Vec<String> = patterns.iter().map(|p| p.to_string()).collect();
    BTreeMap::from([
        ("namespace".into(), node.keys().namespace().to_string()),
        ("run_id".into(), node.run_id().to_string()),
        ("topics".into(), topics.join(" ")),
        ("started_unix_ns".into(), now_ns().to_string()),
        ("mast_version".into(), env!("CARGO_PKG_VERSION").into()),
    ])
}

/// The disk side: writes what the callbacks queue until they are gone.
fn spawn_writer(
    mut sink: McapSink,
    rx: flume::Receiver<Incoming>,
    flush_every: Duration,
) -> Result<std::thread::JoinHandle<Result<McapSink, RecordingError>>, RecordingError> {
    std::thread::Builder::new()
        .name("mcap-writer".into())
        .spawn(move || loop {
            match rx.recv_timeout(flush_every) {
                Ok(m) => sink.write(&m)?,
                // Nothing arrived for a while: close the open chunk so a
                // kill now loses nothing already received.
                Err(flume::RecvTimeoutError::Timeout) => sink.flush()?,
                Err(flume::RecvTimeoutError::Disconnected) => return Ok(sink),
            }
        })
        .map_err(|e| RecordingError::Invalid(format!("cannot start the writer thread: {e}")))
}

/// Drops patterns that another pattern includes, so no sample is recorded twice.
fn without_overlaps(
    patterns: Vec<zenoh::key_expr::OwnedKeyExpr>,
) -> Vec<zenoh::key_expr::OwnedKeyExpr> {
    let mut kept: Vec<zenoh::key_expr::OwnedKeyExpr> = Vec::new();
    for (i, p) in patterns.iter().enumerate() {
        let covered = patterns
            .iter()
            .enumerate()
            .any(|(j, q)| j != i && q.includes(p) && (q != p || j < i));
        if !covered {
            kept.push(p.clone());
        }
    }
    kept
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_existing_recording_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let first = dir.path().join("session.mcap");
        assert_eq!(unused_path(&first), first);
        std::fs::write(&first, b"an earlier recording").unwrap();
        assert_eq!(unused_path(&first), dir.path().join("session.1.mcap"));
        std::fs::write(dir.path().join("session.1.mcap"), b"another").unwrap();
        assert_eq!(unused_path(&first), dir.path().join("session.2.mcap"));
        let bare = dir.path().join("log");
        std::fs::write(&bare, b"x").unwrap();
        assert_eq!(unused_path(&bare), dir.path().join("log.1"));
    }

    #[test]
    fn included_patterns_are_dropped() {
        let p = parse_patterns(&[
            "mast/sim/*/obs".into(),
            "mast/**".into(),
            "other/x".into(),
            "mast/**".into(),
        ])
        .unwrap();
        let kept: Vec<String> = without_overlaps(p).iter().map(|k| k.to_string()).collect();
        assert_eq!(kept, vec!["mast/**".to_string(), "other/x".to_string()]);
    }

    #[test]
    fn bad_settings_are_refused_by_key() {
        let mut c = RecorderConfig {
            zstd_level: 0,
            ..RecorderConfig::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("zstd_level"));
        c.zstd_level = 3;
        c.topics = vec!["a/#".into()];
        assert!(c.validate().unwrap_err().to_string().contains("a/#"));
    }
}
