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
