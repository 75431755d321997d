//! The lines every service binary's `main` shares: load the configuration
//! from the command line and check it (a bad one exits with code 2, as a
//! usage error does), and turn the command's outcome into an exit code
//! with the error on stderr. A service's `main` then reads:
//!
//! ```ignore
//! let cli = Cli::parse();
//! let cfg: MapperServiceConfig = match main_support::load_config("mast-mapper", &cli.common, |c: &MapperServiceConfig| c.mapper.validate()) {
//!     Ok(c) => c,
//!     Err(code) => return code,
//! };
//! main_support::exit("mast-mapper", match cli.command { … })
//! ```
//!
//! A service whose defaults depend on one of its settings loads with
//! [`load_config_with_defaults`] instead (the trainer: its `[ppo]`
//! defaults are its preset's).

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
