//! The `main` every service binary shares: the command line (`serve`, the
//! default, and `print-config` beside the service's own tools; the common
//! flags of [`CommonArgs`] and the service's own), the configuration
//! loaded and checked (a bad one exits with code 2, as a usage error
//! does), and the command's outcome as the exit code with the error on
//! stderr. A service says what is its own in a [`ServiceBinary`] and its
//! `main` is `main_support::service_main::<Mapper>()`.
//!
//! A service whose defaults depend on one of its settings loads with
//! [`load_config_with_defaults`] in [`ServiceBinary::load`] (the trainer:
//! its `[ppo]` defaults are its preset's).

use crate::config::{self, CommonArgs};
use serde::{de::DeserializeOwned, Serialize};
use std::process::ExitCode;

/// The exit code of a configuration that does not load or does not pass
/// its check, as for a usage error.
pub const BAD_CONFIG: u8 = 2;

/// Loads `binary`'s configuration from its command line (`--config`,
/// `--set`, the environment: [`config::load`]) and checks it with `check`.
/// On failure it prints `{binary}: invalid config: {error}` (or the load
/// error, which names the file or the setting) and gives the code `main`
/// returns.
pub fn load_config<C, E>(
    binary: &str,
    args: &CommonArgs,
    check: impl FnOnce(&C) -> Result<(), E>,
) -> Result<C, ExitCode>
where
    C: Serialize + DeserializeOwned + Default,
    E: std::fmt::Display,
{
    load_config_with_defaults(binary, args, |_: &C| None, check)
}

/// [`load_config`] for a configuration whose defaults depend on a setting
/// (the trainer's `[ppo]` defaults on `trainer.preset`): it loads over
/// `C::default()`, asks `defaults_for` with that result for other defaults,
/// and when it gives some, loads again over them
/// ([`config::load_with_defaults`]), so that every key the file, the
/// environment or the flags set still wins. Errors are reported as
/// [`load_config`] reports them.
pub fn load_config_with_defaults<C, E>(
    binary: &str,
    args: &CommonArgs,
    defaults_for: impl FnOnce(&C) -> Option<C>,
    check: impl FnOnce(&C) -> Result<(), E>,
) -> Result<C, ExitCode>
where
    C: Serialize + DeserializeOwned + Default,
    E: std::fmt::Display,
{
    let bad = |e: config::ConfigError| {
        eprintln!("{binary}: {e}");
        ExitCode::from(BAD_CONFIG)
    };
    let fetched;
    let args = if args.run_from_bus && args.run_description.is_none() {
        let text = run_description_from_bus(args).map_err(|e| {
            eprintln!("{binary}: --run-from-bus: {e}");
            ExitCode::from(BAD_CONFIG)
        })?;
        fetched = CommonArgs {
            run_description: Some(text),
            ..args.clone()
        };
        &fetched
    } else {
        args
    };
    let mut cfg: C = config::load(args).map_err(bad)?;
    if let Some(defaults) = defaults_for(&cfg) {
        cfg = config::load_with_defaults(args, defaults).map_err(bad)?;
    }
    check(&cfg).map_err(|e| {
        eprintln!("{binary}: invalid config: {e}");
        ExitCode::from(BAD_CONFIG)
    })?;
    Ok(cfg)
}

/// How often `--run-from-bus` asks again while no launcher answers, and
/// after how long it says that it waits.
const ASK_AGAIN: std::time::Duration = std::time::Duration::from_millis(500);
const SAY_IT_WAITS: std::time::Duration = std::time::Duration::from_secs(3);

/// The run's description as its launcher answers on `{ns}/run/description`
/// (the bus as the flags and the environment set it), asked until one
/// answers: a service may start before its launcher, as before its router.
fn run_description_from_bus(args: &CommonArgs) -> Result<String, String> {
    #[derive(Default, Serialize, serde::Deserialize)]
    #[serde(default)]
    struct BusOnly {
        bus: crate::BusConfig,
    }
    let bus = config::load::<BusOnly>(args)
        .map_err(|e| e.to_string())?
        .bus;
    let keys = mast_msgs::Keys::new(&bus.namespace).map_err(|e| format!("bus.namespace: {e}"))?;
    let key = keys.run_description();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start a runtime: {e}"))?;
    runtime.block_on(async {
        let session = crate::open_session(&bus).await.map_err(|e| e.to_string())?;
        let started = std::time::Instant::now();
        let mut said = false;
        let text = loop {
            let replies = session
                .get(&key)
                .timeout(std::time::Duration::from_secs(1))
                .await
                .map_err(|e| e.to_string())?;
            let mut answer = None;
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    answer = Some(
                        String::from_utf8(sample.payload().to_bytes().into_owned())
                            .map_err(|_| format!("the description on {key} is not UTF-8"))?,
                    );
                    break;
                }
            }
            if let Some(text) = answer {
                break text;
            }
            if !said && started.elapsed() >= SAY_IT_WAITS {
                tracing::info!(
                    "waiting for the run's description on {key} (is `mast train` or `mast up` running on this bus?)"
                );
                said = true;
            }
            tokio::time::sleep(ASK_AGAIN).await;
        };
        crate::close(session).await;
        tracing::info!("took the run's description from {key}");
        Ok(text)
    })
}

/// The exit code of a command's outcome: success, or `{binary}: {error}`
/// on stderr and failure.
pub fn exit(binary: &str, result: Result<(), String>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{binary}: {e}");
            ExitCode::FAILURE
        }
    }
}

/// A service binary: its name, its configuration, its own flags and
/// tools, and what serving and each tool do. [`service_main`] is the rest
/// of its `main`: `serve` (the default) and `print-config` beside its
/// tools, the common flags ([`CommonArgs`]), the configuration loaded and
/// checked, and the exit code.
pub trait ServiceBinary {
    /// The binary's name, as `--help` and its errors give it (`mast-mapper`).
    const NAME: &'static str;
    /// `--help`'s one line.
    const ABOUT: &'static str;
    /// Everything the service reads from its configuration.
    type Config: Serialize + DeserializeOwned + Default;
    /// Flags of its own beside the common ones, for every subcommand
    /// ([`NoFlags`] for none).
    type Flags: clap::Args;
    /// Its tools (subcommands beside `serve` and `print-config`).
    type Tools: clap::Subcommand;
    /// What serving fails with.
    type Error: std::fmt::Display;

    /// The configuration in force: by default [`load_config`] with
    /// [`ServiceBinary::check`].
    fn load(common: &CommonArgs) -> Result<Self::Config, ExitCode> {
        load_config(Self::NAME, common, Self::check)
    }

    /// What the configuration must satisfy beyond its types.
    fn check(_cfg: &Self::Config) -> Result<(), String> {
        Ok(())
    }

    /// What its own flags change in the configuration.
    fn apply_flags(_cfg: &mut Self::Config, _flags: Self::Flags) {}

    /// Runs the service until `shutdown` resolves.
    fn serve(
        cfg: Self::Config,
        shutdown: Shutdown,
    ) -> impl std::future::Future<Output = Result<(), Self::Error>>;

    /// Runs one of its tools.
    fn tool(cfg: Self::Config, tool: Self::Tools) -> Result<(), String>;
}

/// What a service's loop stops on: Ctrl-C or SIGTERM ([`crate::shutdown_signal`]).
pub type Shutdown = std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>;

/// No flags beyond the common ones.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct NoFlags {}

#[derive(clap::Parser)]
struct ServiceCli<F: clap::Args, T: clap::Subcommand> {
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    flags: F,
    #[command(subcommand)]
    command: Option<ServiceCommand<T>>,
}

#[derive(clap::Subcommand)]
enum ServiceCommand<T: clap::Subcommand> {
    /// Run the service (the default).
    Serve,
    /// Print the configuration in force (defaults, file, environment,
    /// flags) as TOML.
    PrintConfig,
    #[command(flatten)]
    Tool(T),
}

/// The `main` of service binary `B`.
pub fn service_main<B: ServiceBinary>() -> ExitCode {
    use clap::{CommandFactory, FromArgMatches};
    crate::init_logging();
    let command = ServiceCli::<B::Flags, B::Tools>::command()
        .name(B::NAME)
        .bin_name(B::NAME)
        .about(B::ABOUT)
        .version(env!("CARGO_PKG_VERSION"));
    let cli = ServiceCli::<B::Flags, B::Tools>::from_arg_matches(&command.get_matches())
        .unwrap_or_else(|e| e.exit());
    let mut cfg = match B::load(&cli.common) {
        Ok(c) => c,
        Err(code) => return code,
    };
    B::apply_flags(&mut cfg, cli.flags);
    let result = match cli.command.unwrap_or(ServiceCommand::Serve) {
        ServiceCommand::Serve => crate::serve(|shutdown| B::serve(cfg, shutdown)),
        ServiceCommand::PrintConfig => config::to_toml(&cfg).map(|t| print!("{t}")),
        ServiceCommand::Tool(t) => B::tool(cfg, t),
    };
    exit(B::NAME, result)
}
