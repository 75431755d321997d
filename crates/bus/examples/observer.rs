//! A minimal service on the bus, in the shape every mast service has: open
//! a [`Node`], subscribe, count what arrives (and reject what does not
//! decode), and send a status heartbeat, until Ctrl-C.
//!
//! It counts the sim's observations per env and shows up in `mast health
//! observer` like any service:
//!
//! ```sh
//! ./scripts/mast up --agent oracle --config configs/tiny.toml &
//! cargo run --release -p mast-bus --example observer -- --connect tcp/127.0.0.1:7447
//! ```
//!
//! (On a secured bus it needs a certificate of its own and an ACL entry:
//! docs/security.md.)

use clap::Parser;
use mast_bus::{main_support, BusConfig, CommonArgs, Node};
use mast_msgs::{decode, Observation, ServiceState};
use serde::{Deserialize, Serialize};
use std::process::ExitCode;

#[derive(Parser)]
#[command(about = "Counts the sim's observations per env")]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
}

/// Its configuration: the same `[bus]` section and `run_id` as every service.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(default)]
struct ObserverConfig {
    run_id: String,
    bus: BusConfig,
}

async fn observe(
    cfg: ObserverConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), mast_bus::BusError> {
    let mut node = Node::open("observer", &cfg.run_id, &cfg.bus).await?;
    let obs = node.subscribe(&node.keys().obs_all(), 1024).await?;
    let mut heartbeat = node.heartbeat();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            s = obs.recv_async() => {
                let Ok(s) = s else { break };
                match decode::<Observation>(&s.payload().to_bytes()) {
                    Ok(o) => node.count(&format!("env/{}", o.header.env_id), 1),
                    Err(e) => node.reject(&format!("obs/{}", e.kind()), &e),
                }
            }
            _ = heartbeat.tick() => {
                let seen: u64 = node.counters().values().sum();
                let status = node.status(ServiceState::Running, format!("{seen} observations"));
                node.send_status(&status).await?;
            }
        }
    }
    println!("{:?}", node.counters());
    drop(obs);
    node.close().await;
    Ok(())
}

fn main() -> ExitCode {
    mast_bus::init_logging();
    let cli = Cli::parse();
    let cfg: ObserverConfig =
        match main_support::load_config("observer", &cli.common, |_: &ObserverConfig| {
            Ok::<_, String>(())
        }) {
            Ok(c) => c,
            Err(code) => return code,
        };
    main_support::exit(
        "observer",
        mast_bus::serve(|shutdown| observe(cfg, shutdown)),
    )
}
