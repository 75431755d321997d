//! `mast`: train a variant, bring the system up, run a router, run the
//! oracle agent, evaluate agents on held-out episodes, or plot a run.

use clap::{Parser, Subcommand};
use mast::launcher;
use mast_bus::CommonArgs;
use mast_oracle::OracleParams;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "mast",
    version,
    about = "MaAST visual-navigation services over Zenoh"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Start the router and every built service as local processes.
    Up(mast::up::UpArgs),
    /// Record the bus into an MCAP file until Ctrl-C/SIGTERM.
    Record(mast::recorder::RecordArgs),
    /// Publish an MCAP recording back onto the bus (paced, or in lockstep in the sim's place).
    Replay(mast::recorder::ReplayArgs),
    /// Run only the Zenoh router (to start services one by one).
    Router {
        /// Endpoint to listen on [default: tcp/127.0.0.1:7447, or
        /// quic/127.0.0.1:7447 with --certs]; repeatable (a host's router
        /// on loopback for its services and on its address for the other
        /// routers).
        #[arg(long)]
        listen: Vec<String>,
        /// A Zenoh JSON5 file to start from (access control, …); `--listen`
        /// and router mode are applied on top (see docker/zenoh-acl.json5).
        #[arg(long, value_name = "FILE.json5", conflicts_with = "certs")]
        zenoh_config: Option<std::path::PathBuf>,
        /// Another router to link to (repeatable): routers linked so form
        /// one bus across hosts (docs/scaling.md); with --certs a `quic/`
        /// endpoint whose router shows a certificate of the same CA.
        #[arg(long, value_name = "ENDPOINT")]
        connect: Vec<String>,
        /// Secure mode: mutual TLS over QUIC with the `router` identity of this `mast
        /// certs` directory, and access control by certificate (who may
        /// publish what: docs/security.md).
        #[arg(long, value_name = "DIR")]
        certs: Option<std::path::PathBuf>,
        /// Namespace the secure router's access control covers.
        #[arg(long, default_value = mast_msgs::keys::DEFAULT_NAMESPACE, requires = "certs")]
        namespace: String,
    },
    /// Make the secured bus's CA and a key and certificate per service
    /// identity (router, sim, mapper, policy, trainer, recorder, observer).
    Certs(mast::certs::CertsArgs),
    /// Measure what the secured bus costs: observation-action round trips
    /// through a loopback router, plain TCP against mutual TLS over QUIC, p50/p99.
    BenchBus(mast::bench_bus::BenchBusArgs),
    /// Check that a service of a running system is alive (exit 0) or not
    /// (exit 1, with the reason): for container health checks.
    Health {
        /// `sim`, `mapper`, `policy`, `trainer`, `recorder`, `oracle`, or `router`.
        service: String,
        #[command(flatten)]
        common: CommonArgs,
        /// How long to wait for the service's status heartbeat, ms.
        #[arg(long, default_value_t = 5000)]
        timeout_ms: u64,
        /// Only a replica on this host counts (`bus.host`, default the host
        /// name): each container of a scaled service checks its own.
        #[arg(long)]
        this_host: bool,
    },
    /// Run the oracle agent: geodesic shortest path, then STOP.
    Oracle {
        #[command(flatten)]
        common: CommonArgs,
        /// Exit after this many finished episodes.
        #[arg(long)]
        episodes: Option<u64>,
    },
    /// Score agents on held-out episodes: Success, SPL and soft-SPL, mean ± std over seeds.
    Eval(mast::eval::EvalArgs),
    /// Train a variant: sim, mapper, policy and trainer as local processes (the main job).
    Train(mast::train::TrainArgs),
    /// Draw a run's learning curves (success, SPL, reward, the PPO
    /// diagnostics and each branch's gradient norm against env steps, from
    /// RUN_DIR/metrics.jsonl) into a PNG.
    Plot {
        /// A run directory of `mast train` (its --out).
        run_dir: std::path::PathBuf,
        /// The PNG to write [default: RUN_DIR/curves.png].
        #[arg(long, value_name = "FILE.png")]
        out: Option<std::path::PathBuf>,
    },
}

#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
struct AgentConfig {
    run_id: String,
    bus: mast_bus::BusConfig,
    /// The task the oracle plans for: read from the same `[sim.task]` the
    /// sim reads (other `[sim]` keys are the sim's and ignored here).
    sim: OracleSimSection,
}

#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
struct OracleSimSection {
    task: OracleTask,
}

/// The `[sim.task]` keys the oracle's moves depend on (defaults: the sim's).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
struct OracleTask {
    forward_step: f32,
    turn_deg: f32,
    success_distance: f32,
    sliding: bool,
}

impl Default for OracleTask {
    fn default() -> Self {
        let p = OracleParams::default();
        OracleTask {
            forward_step: p.forward_step,
            turn_deg: p.turn_deg,
            success_distance: p.success_distance,
            sliding: p.sliding,
        }
    }
}

impl OracleTask {
    fn params(&self) -> OracleParams {
        let d = OracleParams::default();
        OracleParams {
            forward_step: self.forward_step,
            turn_deg: self.turn_deg,
            // Stop a little inside the success radius (the default margin).
            stop_distance: self.success_distance * d.stop_distance / d.success_distance,
            success_distance: self.success_distance,
            sliding: self.sliding,
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if matches!(&cli.command, Command::Eval(a) if !a.verbose) {
        mast::eval::quiet_logs();
    }
    mast_bus::init_logging_to(mast::console::writer);
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("mast: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = rt.block_on(async {
        match cli.command {
            Command::Up(args) => mast::up::main(args).await,
            Command::Record(args) => mast::recorder::record(&args).await,
            Command::Replay(args) => mast::recorder::replay(&args).await,
            Command::Router {
                listen,
                zenoh_config,
                connect,
                certs,
                namespace,
            } => launcher::router_only(listen, zenoh_config, &connect, certs, &namespace).await,
            Command::Certs(args) => mast::certs::main(&args),
            Command::BenchBus(args) => mast::bench_bus::main(&args).await,
            Command::Oracle { common, episodes } => {
                let cfg: AgentConfig = mast_bus::config::load(&common)?;
                mast_oracle::run(
                    cfg.bus,
                    &cfg.run_id,
                    cfg.sim.task.params(),
                    episodes,
                    mast_bus::shutdown_signal(),
                )
                .await?;
                Ok(())
            }
            Command::Health {
                service,
                common,
                timeout_ms,
                this_host,
            } => {
                let cfg: AgentConfig = mast_bus::config::load(&common)?;
                let timeout = std::time::Duration::from_millis(timeout_ms);
                let host = this_host.then(|| mast_bus::replica::host_name(cfg.bus.host.as_deref()));
                match mast::health::check(&cfg.bus, &cfg.run_id, &service, host.as_deref(), timeout)
                    .await
                {
                    Ok(line) => {
                        println!("{service}: healthy ({line})");
                        Ok(())
                    }
                    Err(e) => Err(anyhow::anyhow!("{service}: unhealthy: {e}")),
                }
            }
            Command::Eval(args) => mast::eval::main(&args).await,
            Command::Train(args) => mast::train::main(&args).await,
            Command::Plot { run_dir, out } => {
                let png = mast::plot::plot_run(&run_dir, out.as_deref())?;
                println!("{}", png.display());
                Ok(())
            }
        }
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mast: {e:#}");
            ExitCode::FAILURE
        }
    }
}
