//! Live inspection with Rerun: every service logs through this crate, with
//! the same application id (`mast`) and a shared recording id, so a viewer
//! shows all of them as ONE recording.
//!
//! - [`TelemetryConfig`] (the `[telemetry]` section) picks the sink: off (the
//!   default), spawn a viewer, connect to a running one over gRPC, or save
//!   `.rrd` files (one per service, `{save_dir}/{service}.rrd`; the viewer
//!   merges files with one recording id into one recording).
//! - [`Telemetry`] owns a logging thread. Services hand it jobs with
//!   [`Telemetry::log`]; a job that finds the queue full is dropped and
//!   counted, so logging never blocks the control loop, whatever the viewer
//!   does. Converting messages into Rerun archetypes runs on that thread.
//! - [`entities`] holds what is logged where (the entity tree below) and
//!   [`blueprint`] the default layout.
//!
//! | entity | archetype | logged by |
//! | --- | --- | --- |
//! | `env/{e}/world/house` | Boxes3D (class-coloured objects) | sim, per episode |
//! | `env/{e}/world/agent`, `…/agent/heading`, `…/path`, `…/goal` | Points3D, Arrows3D, LineStrips3D, Points3D | sim |
//! | `env/{e}/camera/rgb`, `…/depth`, `…/semantic` | Image, DepthImage, SegmentationImage | sim |
//! | `env/{e}/episode/success`, `…/spl` | Scalars | sim |
//! | `env/{e}/map/semantic`, `…/occupancy` | SegmentationImage | mapper |
//! | `env/{e}/policy/probabilities`, `…/value`, `…/action` | BarChart, Scalars, TextLog | policy |
//! | `env/{e}/map/attention`, `env/{e}/camera/attention` | Image (heat, RGBA) | policy (Transformer variants) |
//! | `trainer/...` | Scalars | trainer |
//!
//! Timelines: `sim_step` = `episode · 1000 + step` (monotone per env, and
//! the same in every service, computed from the message header), `step`,
//! `episode`, `update` (trainer), and Rerun's own log time.

pub mod blueprint;
pub mod entities;

use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

pub use rerun::RecordingStream;

/// The application id every service logs under.
pub const APPLICATION_ID: &str = "mast";

/// Environment variable that overrides `telemetry.recording_id` (the
/// launcher sets it for its children).
pub const RECORDING_ID_ENV: &str = "MAST_RECORDING_ID";

/// Where telemetry goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sink {
    /// Nothing is logged (the default).
    Off,
    /// Start a viewer (`rerun` on PATH) unless one listens on the port, and stream to it.
    Spawn,
    /// Stream to a running viewer at `telemetry.url`.
    Connect,
    /// Write `{save_dir}/{service}.rrd`.
    Save,
}

/// The `[telemetry]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryConfig {
    /// `off`, `spawn`, `connect` or `save`. Default `off`.
    pub sink: Sink,
    /// Viewer address for `connect` (and `spawn`). Default
    /// `rerun+http://127.0.0.1:9876/proxy`, the viewer's default.
    pub url: String,
    /// Directory of the `.rrd` files for `save`. Default `runs/rerun`.
    pub save_dir: PathBuf,
    /// Recording id shared by all services; default empty: the run id
    /// (`MAST_RECORDING_ID` overrides both).
    pub recording_id: String,
    /// Envs whose data is logged: `0..envs`. Default 1.
    pub envs: u32,
    /// Camera images (and attention overlays) every this many steps. Default 1.
    pub image_every: u32,
    /// Jobs waiting for the logging thread before new ones are dropped. Default 64.
    pub queue: usize,
    /// Make the default layout ([`blueprint`]) the active one when a
    /// service starts. Default true. The viewer (web and native, Rerun
    /// 0.36) does not switch a recording it already shows to a layout
    /// that is only a default, and every stream announces its recording
    /// before its layout, so without this the views come in the viewer's
    /// automatic grid. `false` keeps a layout of your own across service
    /// restarts; the default one is then a "reset to default" away.
    pub activate_layout: bool,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        TelemetryConfig {
            sink: Sink::Off,
            url: "rerun+http://127.0.0.1:9876/proxy".into(),
            save_dir: PathBuf::from("runs/rerun"),
            recording_id: String::new(),
            envs: 1,
            image_every: 1,
            queue: 64,
            activate_layout: true,
        }
    }
}

/// Telemetry that could not start.
#[derive(Debug, thiserror::Error)]
pub enum TelemetryError {
    #[error("telemetry.{key}: {reason}")]
    Config { key: &'static str, reason: String },
    #[error("cannot start the Rerun {sink:?} sink: {reason}")]
    Sink { sink: Sink, reason: String },
}

/// The recording id: `MAST_RECORDING_ID` when set and not empty, else
/// `telemetry.recording_id` when not empty, else the run id.
fn recording_id(from_env: Option<&str>, configured: &str, run_id: &str) -> String {
    match from_env.filter(|s| !s.is_empty()) {
        Some(id) => id.to_string(),
        None if !configured.is_empty() => configured.to_string(),
        None => run_id.to_string(),
    }
}

/// What a logging job gets: the stream and per-env state kept across jobs.
pub struct Logger {
    pub rec: RecordingStream,
    pub state: entities::State,
}

type Job = Box<dyn FnOnce(&mut Logger) + Send>;

/// A service's handle on the logging thread (cheap to clone).
#[derive(Clone)]
pub struct Telemetry {
    inner: Option<Arc<Inner>>,
    envs: u32,
    image_every: u32,
}

struct Inner {
    tx: flume::Sender<Job>,
    dropped: AtomicU64,
    /// Signalled by the logging thread when it has flushed and ended.
    finished: flume::Receiver<()>,
}

/// How long closing waits for the sink to take what was logged. An absent
/// viewer never takes it (the SDK buffers and retries), so closing gives
/// up after this and the process exits without it.
const FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

impl Telemetry {
    /// Telemetry that logs nothing.
    pub fn off() -> Telemetry {
        Telemetry {
            inner: None,
            envs: 0,
            image_every: 1,
        }
    }

    /// Starts the sink `cfg` asks for, for `service`. `Sink::Off` gives
    /// [`Telemetry::off`].
    pub fn start(
        service: &str,
        run_id: &str,
        cfg: &TelemetryConfig,
    ) -> Result<Telemetry, TelemetryError> {
        if cfg.queue == 0 {
            return Err(TelemetryError::Config {
                key: "queue",
                reason: "0: expected at least 1".into(),
            });
        }
        if cfg.image_every == 0 {
            return Err(TelemetryError::Config {
                key: "image_every",
                reason: "0: expected at least 1".into(),
            });
        }
        if cfg.sink == Sink::Off {
            return Ok(Telemetry::off());
        }
        let recording_id = recording_id(
            std::env::var(RECORDING_ID_ENV).ok().as_deref(),
            &cfg.recording_id,
            run_id,
        );
        // Every service sends the same layout; the viewer keeps one.
        let layout = blueprint::default_blueprint(0);
        let builder =
            rerun::RecordingStreamBuilder::new(APPLICATION_ID).recording_id(recording_id.clone());
        let builder = if cfg.activate_layout {
            builder.with_blueprint(layout)
        } else {
            builder.with_default_blueprint(layout)
        };
        let sink_err = |e: rerun::RecordingStreamError| TelemetryError::Sink {
            sink: cfg.sink,
            reason: e.to_string(),
        };
        let rec = match cfg.sink {
            Sink::Off => unreachable!("handled above"),
            Sink::Spawn => {
                let port = cfg
                    .url
                    .rsplit(':')
                    .next()
                    .and_then(|p| p.split('/').next())
                    .and_then(|p| p.parse().ok())
                    .unwrap_or(rerun::DEFAULT_SERVER_PORT);
                builder
                    .spawn_opts(&rerun::SpawnOptions {
                        port,
                        ..Default::default()
                    })
                    .map_err(sink_err)?
            }
            Sink::Connect => builder
                .connect_grpc_opts(cfg.url.clone())
                .map_err(sink_err)?,
            Sink::Save => {
                std::fs::create_dir_all(&cfg.save_dir).map_err(|e| TelemetryError::Config {
                    key: "save_dir",
                    reason: format!("{}: {e}", cfg.save_dir.display()),
                })?;
                let path = cfg.save_dir.join(format!("{service}.rrd"));
                builder.save(&path).map_err(sink_err)?
            }
        };
        tracing::info!(
            "telemetry: {:?} sink, recording {recording_id} ({})",
            cfg.sink,
            match cfg.sink {
                Sink::Save => cfg
                    .save_dir
                    .join(format!("{service}.rrd"))
                    .display()
                    .to_string(),
                _ => cfg.url.clone(),
            }
        );
        let (tx, rx) = flume::bounded::<Job>(cfg.queue);
        let (finished_tx, finished) = flume::bounded::<()>(1);
        std::thread::Builder::new()
            .name("rerun-logger".into())
            .spawn(move || {
                let mut logger = Logger {
                    rec,
                    state: entities::State::default(),
                };
                entities::log_classes(&logger.rec);
                for job in rx.iter() {
                    job(&mut logger);
                }
                match logger.rec.flush_with_timeout(FLUSH_TIMEOUT) {
                    Ok(()) => drop(logger),
                    Err(e) => {
                        tracing::warn!("telemetry: the sink did not take everything: {e}");
                        // Dropping the stream would wait for the sink
                        // without a limit (Rerun 0.36): leave it to the exit.
                        std::mem::forget(logger);
                    }
                }
                let _ = finished_tx.send(());
            })
            .map_err(|e| TelemetryError::Sink {
                sink: cfg.sink,
                reason: format!("cannot start the logging thread: {e}"),
            })?;
        Ok(Telemetry {
            inner: Some(Arc::new(Inner {
                tx,
                dropped: AtomicU64::new(0),
                finished,
            })),
            envs: cfg.envs,
            image_every: cfg.image_every,
        })
    }

    /// A logger of its own writing `path` (no logging thread), laid out by
    /// [`blueprint::divergence_blueprint`]: what `mast replay --check --rrd`
    /// writes about where a replay left its recording.
    pub fn divergence_file(path: &std::path::Path, env: u32) -> Result<Logger, TelemetryError> {
        let rec = rerun::RecordingStreamBuilder::new(APPLICATION_ID)
            .with_blueprint(blueprint::divergence_blueprint(env))
            .save(path)
            .map_err(|e| TelemetryError::Sink {
                sink: Sink::Save,
                reason: format!("{}: {e}", path.display()),
            })?;
        entities::log_classes(&rec);
        Ok(Logger {
            rec,
            state: entities::State::default(),
        })
    }

    /// Whether anything is logged at all.
    pub fn enabled(&self) -> bool {
        self.inner.is_some()
    }

    /// How many envs are logged (`0..envs`; 0 when off).
    pub fn envs(&self) -> u32 {
        if self.enabled() {
            self.envs
        } else {
            0
        }
    }

    /// Whether env `env`'s data is logged.
    pub fn wants_env(&self, env: u32) -> bool {
        self.enabled() && env < self.envs
    }

    /// Whether this step's images are logged (`image_every`).
    pub fn wants_images(&self, header: &mast_msgs::Header) -> bool {
        self.wants_env(header.env_id) && header.step % self.image_every == 0
    }

    /// Queues a job for the logging thread; drops (and counts) it when the
    /// queue is full. Never blocks.
    pub fn log(&self, job: impl FnOnce(&mut Logger) + Send + 'static) {
        if let Some(inner) = &self.inner {
            if inner.tx.try_send(Box::new(job)).is_err() {
                inner.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Jobs dropped because the logging thread was behind.
    pub fn dropped(&self) -> u64 {
        self.inner
            .as_ref()
            .map(|i| i.dropped.load(Ordering::Relaxed))
            .unwrap_or(0)
    }

    /// Adds `telemetry/dropped` ([`Telemetry::dropped`]) to a status's
    /// counters when anything is logged; leaves them alone when off.
    pub fn count_into(&self, counters: &mut std::collections::BTreeMap<String, u64>) {
        if self.enabled() {
            counters.insert("telemetry/dropped".into(), self.dropped());
        }
    }

    /// Waits for the queued jobs and flushes the sink (at shutdown; a
    /// `.rrd` is complete after this). Later jobs are dropped.
    pub fn close(&self) {
        if let Some(inner) = &self.inner {
            let dropped = inner.dropped.load(Ordering::Relaxed);
            if dropped > 0 {
                tracing::info!(
                    "telemetry: {dropped} logging jobs were dropped because the logging thread \
                     was behind (raise telemetry.queue or telemetry.image_every to change that)"
                );
            }
            // A flush job, after the jobs queued before it. The queue may be
            // full (a stalled sink): then it is not waited for either.
            let (done_tx, done_rx) = flume::bounded::<()>(1);
            if inner
                .tx
                .send_timeout(
                    Box::new(move |l: &mut Logger| {
                        if let Err(e) = l.rec.flush_with_timeout(FLUSH_TIMEOUT) {
                            tracing::warn!("telemetry: the sink did not take everything: {e}");
                        }
                        let _ = done_tx.send(());
                    }),
                    FLUSH_TIMEOUT,
                )
                .is_ok()
            {
                let _ = done_rx.recv_timeout(2 * FLUSH_TIMEOUT);
            }
        }
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        // Without a sender the thread drains the queue, flushes and ends;
        // it is waited for a bounded time, then left to the process exit.
        let (tx, _) = flume::bounded(1);
        drop(std::mem::replace(&mut self.tx, tx));
        if self.finished.recv_timeout(2 * FLUSH_TIMEOUT).is_err() {
            tracing::warn!(
                "telemetry: the logging thread is still waiting for its sink; not waiting longer"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_settings_are_refused_by_name() {
        for (key, cfg) in [
            (
                "queue",
                TelemetryConfig {
                    queue: 0,
                    ..TelemetryConfig::default()
                },
            ),
            (
                "image_every",
                TelemetryConfig {
                    image_every: 0,
                    ..TelemetryConfig::default()
                },
            ),
        ] {
            let e = Telemetry::start("test", "run", &cfg)
                .err()
                .expect("refused");
            assert!(
                e.to_string().starts_with(&format!("telemetry.{key}: ")),
                "{e}"
            );
        }
        // A save directory that cannot be made (a file is in the way).
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("file");
        std::fs::write(&file, b"x").unwrap();
        let cfg = TelemetryConfig {
            sink: Sink::Save,
            save_dir: file.join("rrd"),
            ..TelemetryConfig::default()
        };
        let e = Telemetry::start("test", "run", &cfg)
            .err()
            .expect("refused");
        assert!(e.to_string().starts_with("telemetry.save_dir: "), "{e}");
    }

    #[test]
    fn off_logs_nothing_and_runs_no_job() {
        let t = Telemetry::start("test", "run", &TelemetryConfig::default()).unwrap();
        assert!(!t.enabled() && !t.wants_env(0) && t.envs() == 0);
        let ran = Arc::new(AtomicU64::new(0));
        let r = ran.clone();
        t.log(move |_| {
            r.fetch_add(1, Ordering::Relaxed);
        });
        t.close();
        assert_eq!(ran.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn a_stalled_logging_thread_drops_jobs_instead_of_blocking() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = TelemetryConfig {
            sink: Sink::Save,
            save_dir: tmp.path().to_path_buf(),
            queue: 2,
            envs: 2,
            ..TelemetryConfig::default()
        };
        let t = Telemetry::start("stall", "run", &cfg).unwrap();
        assert!(t.wants_env(1) && !t.wants_env(2));
        // The first job holds the logging thread until released.
        let (release_tx, release_rx) = flume::bounded::<()>(1);
        let (started_tx, started_rx) = flume::bounded::<()>(1);
        t.log(move |_| {
            started_tx.send(()).unwrap();
            release_rx.recv().unwrap();
        });
        started_rx.recv().unwrap();
        // Two fit in the queue; the other eight are dropped, and `log`
        // returns each time (this test would hang otherwise).
        let ran = Arc::new(AtomicU64::new(0));
        for _ in 0..10 {
            let r = ran.clone();
            t.log(move |_| {
                r.fetch_add(1, Ordering::Relaxed);
            });
        }
        assert_eq!(t.dropped(), 8);
        release_tx.send(()).unwrap();
        t.close();
        assert_eq!(ran.load(Ordering::Relaxed), 2, "the queued jobs ran");
        let rrd = tmp.path().join("stall.rrd");
        assert!(
            std::fs::metadata(&rrd).unwrap().len() > 0,
            "{rrd:?} written"
        );
    }

    #[test]
    fn an_absent_viewer_neither_blocks_logging_nor_closing() {
        // Nothing listens on this port: the SDK buffers and retries.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .unwrap()
            .port();
        let cfg = TelemetryConfig {
            sink: Sink::Connect,
            url: format!("rerun+http://127.0.0.1:{port}/proxy"),
            queue: 4,
            ..TelemetryConfig::default()
        };
        let t = Telemetry::start("absent", "run", &cfg).unwrap();
        let ran = Arc::new(AtomicU64::new(0));
        // 8 MB of images per job: far more than the SDK buffers, so the
        // logging thread ends up stuck and later jobs are dropped.
        for _ in 0..200 {
            let r = ran.clone();
            t.log(move |l| {
                let img = rerun::Image::from_rgb24(vec![7u8; 1600 * 1600 * 3], [1600, 1600]);
                let _ = l.rec.log("env/0/camera/rgb", &img);
                r.fetch_add(1, Ordering::Relaxed);
            });
        }
        let logged = ran.load(Ordering::Relaxed);
        // Each job ran, is running (1), waits in the queue (4) or was dropped.
        let dropped = t.dropped();
        assert!(
            logged + dropped + 5 >= 200,
            "ran {logged}, dropped {dropped}"
        );
        // Closing and dropping return (this test would hang otherwise).
        t.close();
        drop(t);
    }

    #[test]
    fn the_recording_id_comes_from_the_environment_then_config_then_run() {
        // Only the resolution is tested here (the environment is process
        // wide); tests/telemetry.rs checks the launcher's shared id.
        assert_eq!(recording_id(Some("env-id"), "cfg-id", "run"), "env-id");
        assert_eq!(recording_id(Some(""), "cfg-id", "run"), "cfg-id");
        assert_eq!(recording_id(None, "", "run"), "run");
    }
}
