//! `mast record` and `mast replay`: the bus to an MCAP file and back (the
//! work is in `mast-recording`; this is the command line around it), and
//! `mast replay --lockstep --check`, the regression test of a recorded
//! session: the report, its JUnit XML, the Rerun file of the divergence,
//! and the mapper and policy it starts itself with `--start`.

use clap::Args;
use mast_bus::{BusConfig, CommonArgs, Node};
use mast_msgs::Keys;
use mast_msgs::{Header, MapMsg, Observation};
use mast_recording::{Answers, Pace, RecorderConfig, Recording, ReplayOptions};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

/// `mast record`: every message on the bus (or those `--topics` selects)
/// into an MCAP file, until Ctrl-C or SIGTERM.
#[derive(Debug, Clone, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// File to write (overrides `recorder.out`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Key expression to record, repeatable (overrides `recorder.topics`);
    /// default everything under the namespace.
    #[arg(long = "topics", value_name = "PATTERN")]
    pub topics: Vec<String>,
}

/// `mast replay`: a recording back onto the bus.
#[derive(Debug, Clone, Args)]
pub struct ReplayArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The MCAP file.
    pub file: PathBuf,
    /// Key expression to publish, repeatable; default every recorded topic
    /// (or, with --lockstep, the sim's `{ns}/sim/**`).
    #[arg(long = "topics", value_name = "PATTERN")]
    pub topics: Vec<String>,
    /// Speed relative to the recording (2 = twice as fast, inf = no waiting).
    #[arg(long, default_value_t = 1.0, conflicts_with = "lockstep")]
    pub rate: f64,
    /// Stand in for the sim: play each env's observations one step at a
    /// time as the policy answers them.
    #[arg(long)]
    pub lockstep: bool,
    /// Compare every map and action the services publish with the
    /// recorded ones; print a report and exit 1 on any difference.
    #[arg(long, requires = "lockstep")]
    pub check: bool,
    /// --check: how far log-probabilities, values and recurrent states may
    /// differ (maps and actions must be equal).
    #[arg(long, default_value_t = mast_recording::DEFAULT_TOLERANCE, requires = "check")]
    pub tolerance: f32,
    /// --check: write the report as JUnit XML here too.
    #[arg(long, value_name = "FILE", requires = "check")]
    pub junit: Option<PathBuf>,
    /// --check: write a Rerun recording of the first divergence here: the
    /// recorded and the replayed maps and actions of that episode, side by side.
    #[arg(long, value_name = "FILE", requires = "check")]
    pub rrd: Option<PathBuf>,
    /// Start a mapper and a policy for the replay (`mast up --without sim`
    /// on a loopback router of its own) from the configuration the
    /// recording holds; `--config` replaces the recorded file and `--set`s
    /// go on top of the recorded ones.
    #[arg(long, requires = "lockstep")]
    pub start: bool,
    /// --check: stop when no answer has come for this many seconds.
    #[arg(long, value_name = "SECS", default_value_t = 60.0, requires = "check")]
    pub stall_timeout: f64,
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(default)]
struct RecorderServiceConfig {
    run_id: String,
    bus: BusConfig,
    recorder: RecorderConfig,
}

/// Runs `mast record`.
pub async fn record(args: &RecordArgs) -> anyhow::Result<()> {
    let mut cfg: RecorderServiceConfig = mast_bus::config::load(&args.common)?;
    if let Some(out) = &args.out {
        cfg.recorder.out = out.clone();
    }
    if !args.topics.is_empty() {
        cfg.recorder.topics = args.topics.clone();
    }
    cfg.recorder.validate()?;
    let node = Node::open("recorder", &cfg.run_id, &cfg.bus)
        .await?
        .with_heartbeat(Duration::from_millis(cfg.recorder.status_period_ms));
    let about = configuration_metadata(&args.common)?;
    let summary =
        mast_recording::record(&node, &cfg.recorder, &about, mast_bus::shutdown_signal()).await?;
    // record() has undeclared its subscribers.
    node.close().await;
    let secs = summary.elapsed.as_secs_f64().max(1e-9);
    eprintln!(
        "recorded {} messages in {:.1} s into {}: {:.2} MB ({:.2} MB of payload, {:.1}× compression)",
        summary.messages,
        secs,
        summary.path.display(),
        summary.file_bytes as f64 / 1e6,
        summary.payload_bytes as f64 / 1e6,
        summary.payload_bytes as f64 / (summary.file_bytes.max(1)) as f64
    );
    Ok(())
}

/// What `mast record` writes into the file about how the run was
/// configured: the `--config` file's text and the `--set`s, so that
/// `mast replay --start` can start services as the run had them.
fn configuration_metadata(common: &CommonArgs) -> anyhow::Result<BTreeMap<String, String>> {
    let mut about = BTreeMap::new();
    if let Some(path) = &common.config {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("--config {}: {e}", path.display()))?;
        about.insert(CONFIG_FILE.into(), text);
        about.insert(CONFIG_PATH.into(), path.display().to_string());
    }
    if !common.set.is_empty() {
        about.insert(CONFIG_SETS.into(), common.set.join("\n"));
    }
    Ok(about)
}

/// Metadata keys of the run's configuration.
const CONFIG_FILE: &str = "config_file";
const CONFIG_PATH: &str = "config_path";
const CONFIG_SETS: &str = "config_sets";

/// Recorded `--set`s that describe the recording run's own bus, recorder or
/// viewer; a replay has its own.
const NOT_REPLAYED: &[&str] = &["bus.", "recorder.", "telemetry."];

/// A recorded config file without its [`NOT_REPLAYED`] tables (a run
/// description, docs/configuration.md, holds the recording run's own);
/// a text that does not parse is given as it is, for the services to
/// refuse with their message.
fn replayable_config(text: &str) -> String {
    match toml::from_str::<toml::Table>(text) {
        Ok(mut t) => {
            for section in NOT_REPLAYED {
                t.remove(section.trim_end_matches('.'));
            }
            toml::to_string(&t).unwrap_or_else(|_| text.to_string())
        }
        Err(_) => text.to_string(),
    }
}

/// Runs `mast replay`.
pub async fn replay(args: &ReplayArgs) -> anyhow::Result<()> {
    #[derive(Debug, Default, Serialize, Deserialize)]
    #[serde(default)]
    struct ReplayConfig {
        bus: BusConfig,
    }
    let mut cfg: ReplayConfig = mast_bus::config::load(&args.common)?;
    let keys = Keys::new(&cfg.bus.namespace)?;
    anyhow::ensure!(
        args.lockstep || args.rate > 0.0,
        "--rate {}: expected a positive number (inf: as fast as possible)",
        args.rate
    );
    anyhow::ensure!(
        args.tolerance >= 0.0,
        "--tolerance {}: expected a number ≥ 0",
        args.tolerance
    );
    anyhow::ensure!(
        args.stall_timeout > 0.0 && args.stall_timeout.is_finite(),
        "--stall-timeout {}: expected a positive number of seconds",
        args.stall_timeout
    );
    let rec = Recording::open(&args.file)?;
    let pace = if args.lockstep {
        Pace::Lockstep
    } else {
        Pace::Rate(args.rate)
    };
    let mut opts = ReplayOptions::new(keys.clone(), pace);
    opts.topics = args.topics.clone();
    opts.resend_after = Duration::from_secs(1);
    opts.collect = args.check;
    if args.check {
        opts.stall_after = Some(Duration::from_secs_f64(args.stall_timeout));
    }
    let mut services = None;
    if args.start {
        let started = start_services(&rec, args, keys.namespace())?;
        cfg.bus.connect = vec![started.router.clone()];
        cfg.bus.listen.clear();
        // Loading the policy's model can take a while on a busy machine.
        opts.wait_for_subscribers = Duration::from_secs(120);
        services = Some(started);
    }
    let session = mast_bus::open_session(&cfg.bus).await?;
    let stopped = services.as_ref().map(|s| s.exited.clone());
    let shutdown = async move {
        match stopped {
            Some(exited) => tokio::select! {
                _ = mast_bus::shutdown_signal() => {}
                _ = exited.recv_async() => {
                    tracing::error!("the services --start began have stopped; see their output above");
                }
            },
            None => mast_bus::shutdown_signal().await,
        }
    };
    let result = mast_recording::replay(&session, &rec, &opts, shutdown).await;
    mast_bus::close(session).await;
    if let Some(s) = services {
        s.stop();
    }
    let summary = result?;
    if args.lockstep {
        eprintln!(
            "replayed {} messages: {} observations answered ({} as recorded, {} otherwise), {} re-sent{}",
            summary.published,
            summary.answered,
            summary.same_action,
            summary.other_action,
            summary.resent,
            if summary.interrupted { "; interrupted" } else { "" }
        );
    } else {
        eprintln!(
            "replayed {} messages{}",
            summary.published,
            if summary.interrupted {
                "; interrupted"
            } else {
                ""
            }
        );
    }
    if !args.check {
        return Ok(());
    }
    let mut recorded = Answers::recorded(&rec, &keys)?;
    // Only what was played is compared: the envs --topics let through, and
    // of a training session each env up to its last recorded answer.
    recorded
        .order
        .retain(|env, order| match summary.answers.order.get(env) {
            Some(played) => {
                order.truncate(played.len());
                true
            }
            None => false,
        });
    let report = mast_recording::compare(
        &args.file.display().to_string(),
        &recorded,
        &summary.answers,
        args.tolerance,
        summary.unanswered.clone(),
    );
    println!("{report}");
    if let Some(path) = &args.junit {
        std::fs::write(path, report.junit())
            .map_err(|e| anyhow::anyhow!("--junit {}: {e}", path.display()))?;
        eprintln!("wrote the JUnit report to {}", path.display());
    }
    if let Some(path) = &args.rrd {
        match report.first_divergence() {
            Some(d) => {
                write_divergence(path, &rec, &keys, &recorded, &summary.answers, d)?;
                eprintln!(
                    "wrote env {} episode {} (recorded and replayed; the first difference at step {}) to {}",
                    d.header.env_id,
                    d.header.episode_id,
                    d.header.step,
                    path.display()
                );
            }
            None => eprintln!("no divergence: {} not written", path.display()),
        }
    }
    anyhow::ensure!(
        report.passed(),
        "the replay differs from {} (report above)",
        args.file.display()
    );
    Ok(())
}

/// The mapper and policy `--start` runs: a `mast up --without sim` child.
struct Started {
    child_pid: u32,
    router: String,
    /// Receives once the child has exited.
    exited: flume::Receiver<()>,
    waiter: std::thread::JoinHandle<()>,
    /// Holds the recorded configuration file while the child reads it.
    _dir: tempfile::TempDir,
}

impl Started {
    /// SIGTERM, then SIGKILL after 30 s.
    fn stop(self) {
        if self.waiter.is_finished() {
            let _ = self.waiter.join();
            return;
        }
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child_pid as libc::pid_t, libc::SIGTERM);
        }
        if self.exited.recv_timeout(Duration::from_secs(30)).is_err() {
            tracing::warn!("the services did not stop within 30 s of SIGTERM: killing them");
            // SAFETY: as above.
            unsafe {
                libc::kill(self.child_pid as libc::pid_t, libc::SIGKILL);
            }
        }
        let _ = self.waiter.join();
    }
}

/// Starts `mast up --without sim` as the recording's run was configured.
fn start_services(rec: &Recording, args: &ReplayArgs, namespace: &str) -> anyhow::Result<Started> {
    let dir = tempfile::tempdir()?;
    let mut up = std::process::Command::new(std::env::current_exe()?);
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let router = format!("tcp/127.0.0.1:{port}");
    up.args([
        "up",
        "--without",
        "sim",
        "--router",
        &router,
        "--namespace",
        namespace,
    ]);
    let run_id = args
        .common
        .run_id
        .clone()
        .or_else(|| rec.metadata.get("run_id").cloned());
    if let Some(run_id) = &run_id {
        up.args(["--run-id", run_id]);
    }
    match (&args.common.config, rec.metadata.get(CONFIG_FILE)) {
        (Some(path), _) => {
            up.arg("--config").arg(path);
        }
        (None, Some(text)) => {
            let name = rec
                .metadata
                .get(CONFIG_PATH)
                .and_then(|p| std::path::Path::new(p).file_name().map(|n| n.to_owned()))
                .unwrap_or_else(|| "recorded.toml".into());
            let path = dir.path().join(name);
            std::fs::write(&path, replayable_config(text))?;
            up.arg("--config").arg(&path);
        }
        (None, None) => tracing::warn!(
            "{} holds no configuration (recorded without --config, by an older mast or by another tool): starting the services with the defaults; give --config FILE",
            rec.path.display()
        ),
    }
    let recorded_sets = rec
        .metadata
        .get(CONFIG_SETS)
        .map(|s| s.lines().map(str::to_string).collect::<Vec<_>>())
        .unwrap_or_default();
    for set in recorded_sets
        .iter()
        .filter(|s| !NOT_REPLAYED.iter().any(|p| s.trim_start().starts_with(p)))
        .chain(&args.common.set)
    {
        up.args(["--set", set]);
    }
    tracing::info!("starting a mapper and a policy: {up:?}");
    let mut child = up
        .stdin(std::process::Stdio::null())
        .spawn()
        .map_err(|e| anyhow::anyhow!("cannot start `mast up --without sim`: {e}"))?;
    let child_pid = child.id();
    let (tx, exited) = flume::bounded(1);
    let waiter = std::thread::spawn(move || {
        let _ = child.wait();
        let _ = tx.send(());
    });
    Ok(Started {
        child_pid,
        router,
        exited,
        waiter,
        _dir: dir,
    })
}

/// Writes the episode of divergence `d`, as recorded and as replayed, into
/// a Rerun file at `path`, with what differs at `d`'s step.
fn write_divergence(
    path: &std::path::Path,
    rec: &Recording,
    keys: &Keys,
    recorded: &Answers,
    replayed: &Answers,
    d: &mast_recording::check::Divergence,
) -> anyhow::Result<()> {
    use mast_telemetry::entities;
    let h = &d.header;
    let mut logger = mast_telemetry::Telemetry::divergence_file(path, h.env_id)?;
    let in_episode = |x: &Header| x.env_id == h.env_id && x.episode_id == h.episode_id;
    let obs_topic = keys.obs(h.env_id);
    for m in rec.messages.iter().filter(|m| m.topic == obs_topic) {
        if let Ok(obs) = mast_msgs::decode::<Observation>(&m.data) {
            if in_episode(&obs.header) {
                entities::log_observation(&mut logger, &obs, true);
            }
        }
    }
    let steps = recorded.order.get(&h.env_id).into_iter().flatten();
    for step in steps.filter(|x| in_episode(x)) {
        for (who, answers) in [("recorded", recorded), ("replayed", replayed)] {
            let base = format!("{who}/env/{}", step.env_id);
            if let Some(map) = answers
                .maps
                .get(step)
                .and_then(|b| mast_msgs::decode::<MapMsg>(b).ok())
            {
                entities::log_map_under(&mut logger, &base, &map);
            }
            if let Some(a) = answers.actions.get(step) {
                entities::log_action_under(&mut logger, &base, a, None);
            }
        }
    }
    for x in &d.differences {
        entities::log_text(&mut logger, "divergence", h, &x.to_string());
    }
    logger
        .rec
        .flush_with_timeout(Duration::from_secs(30))
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replay_leaves_out_the_recorded_runs_own_bus_recorder_and_viewer() {
        let recorded = "run_id = \"r\"\n[bus]\nnamespace = \"ns\"\n[recorder]\noverwrite = true\n\
                        [telemetry]\nsink = \"save\"\n[mapper]\ncell_size = 0.3\n";
        let kept: toml::Table = toml::from_str(&replayable_config(recorded)).unwrap();
        let want: toml::Table =
            toml::from_str("run_id = \"r\"\n[mapper]\ncell_size = 0.3\n").unwrap();
        assert_eq!(kept, want);
        // Not TOML: given as it is, for the services to refuse.
        assert_eq!(replayable_config("[mapper"), "[mapper");
    }
}
