//! `mast record` and `mast replay`: the bus to an MCAP file and back (the
//! work is in `mast-recording`; this is the command line around it).

use clap::Args;
use mast_bus::{BusConfig, CommonArgs, Node};
use mast_msgs::Keys;
use mast_recording::{Pace, RecorderConfig, Recording, ReplayOptions};
use serde::{Deserialize, Serialize};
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
    let summary = mast_recording::record(&node, &cfg.recorder, mast_bus::shutdown_signal()).await?;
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

/// Runs `mast replay`.
pub async fn replay(args: &ReplayArgs) -> anyhow::Result<()> {
    #[derive(Debug, Default, Serialize, Deserialize)]
    #[serde(default)]
    struct ReplayConfig {
        bus: BusConfig,
    }
    let cfg: ReplayConfig = mast_bus::config::load(&args.common)?;
    let keys = Keys::new(&cfg.bus.namespace)?;
    anyhow::ensure!(
        args.lockstep || args.rate > 0.0,
        "--rate {}: expected a positive number (inf: as fast as possible)",
        args.rate
    );
    let rec = Recording::open(&args.file)?;
    let pace = if args.lockstep {
        Pace::Lockstep
    } else {
        Pace::Rate(args.rate)
    };
    let mut opts = ReplayOptions::new(keys, pace);
    opts.topics = args.topics.clone();
    opts.resend_after = Duration::from_secs(1);
    let session = mast_bus::open_session(&cfg.bus).await?;
    let summary =
        mast_recording::replay(&session, &rec, &opts, mast_bus::shutdown_signal()).await?;
    mast_bus::close(session).await;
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
    Ok(())
}
