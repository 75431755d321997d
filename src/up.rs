//! `mast up`: the router and every built service as local processes, the
//! control loop without the trainer (`mast train` adds it): the sim, the
//! mapper and the learned policy, or a built-in agent in the policy's
//! place; until Ctrl-C, an episode budget, or a service the run needs
//! failing for good.

use crate::launcher::{self, UpOptions};
use crate::run::RunDescription;

/// `mast up` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct UpArgs {
    /// Leave a service out so another implementation can take its place (repeatable).
    #[arg(long)]
    pub without: Vec<String>,
    /// Run a built-in agent in the policy's place (the policy is not started): `oracle`.
    #[arg(long)]
    pub agent: Option<String>,
    /// Stop after this many finished episodes and print Success/SPL.
    #[arg(long)]
    pub episodes: Option<u64>,
    /// Endpoint the router listens on [default: tcp/127.0.0.1:7447, or
    /// quic/127.0.0.1:7447 with --certs].
    #[arg(long)]
    pub router: Option<String>,
    /// A secured bus: mutual TLS and access control by certificate, with
    /// the identities of this `mast certs` directory (docs/security.md).
    #[arg(long, value_name = "DIR")]
    pub certs: Option<std::path::PathBuf>,
    /// Configuration file passed to every service.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Run id stamped on every message.
    #[arg(long, default_value = "run-0")]
    pub run_id: String,
    /// Key-expression namespace.
    #[arg(long, default_value = "mast")]
    pub namespace: String,
    /// A setting for every service, `KEY=VALUE` as a service's `--set`
    /// takes it (repeatable); it goes into the run's description.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Record the session into this MCAP file (a `mast record` started
    /// before the services, so it misses nothing).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<std::path::PathBuf>,
    /// What --record records, repeatable; default everything.
    #[arg(long = "record-topics", value_name = "PATTERN", requires = "record")]
    pub record_topics: Vec<String>,
    /// Watch live: start the Rerun viewer (rerun-sdk) and stream every service to it.
    #[arg(long, conflicts_with = "rrd")]
    pub viewer: bool,
    /// Save the services' Rerun telemetry, one `.rrd` each, into this directory.
    #[arg(long, value_name = "DIR")]
    pub rrd: Option<std::path::PathBuf>,
}

/// Runs `mast up` (see the module doc).
pub async fn main(a: UpArgs) -> anyhow::Result<()> {
    let UpArgs {
        without,
        agent,
        episodes,
        router,
        config,
        run_id,
        namespace,
        set,
        record,
        record_topics,
        viewer,
        rrd,
        certs,
    } = a;
    if let Some(c) = &config {
        anyhow::ensure!(c.exists(), "--config {}: no such file", c.display());
    }
    let mut run = RunDescription::resolve(config.as_deref(), &set, &run_id, &namespace)?;
    // The camera and the map follow the learned policy's model,
    // as in `mast train`.
    if agent.is_none() && !without.iter().any(|w| w == "policy") {
        let dir = launcher::service_dir()?;
        run.agree(&launcher::settings_for_the_policys_model(&dir, &run)?)?;
    }
    // `mast up` runs the control loop; `mast train` adds the trainer.
    let mut without = without;
    if !without.iter().any(|w| w == "trainer") {
        without.push("trainer".into());
    }
    launcher::up(UpOptions {
        router: launcher::router_endpoint(router.as_deref(), certs.is_some()),
        certs,
        without,
        agent,
        episodes,
        run,
        run_file: None,
        namespace,
        record,
        record_topics,
        telemetry: crate::train::telemetry_target(viewer, rrd.as_ref()),
        workers: 1,
    })
    .await
}
