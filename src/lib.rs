//! The `mast` launcher: brings the services up as local processes around a
//! loopback Zenoh router ([`launcher`]), the oracle agent (the
//! `mast-oracle` crate, run as `mast oracle`) that can stand in for the
//! policy, and the
//! evaluation of agents on held-out episodes ([`eval`]), training
//! ([`train`], the project's main job), and recording the bus to MCAP and
//! replaying it ([`recorder`]), learning curves as PNG ([`plot`]), and the
//! secured bus's certificates ([`certs`]) and what it costs ([`bench_bus`]). Its terminal output, with `mast
//! train`'s progress bar, goes through [`console`].

pub mod bench_bus;
pub mod certs;
pub mod console;
pub mod eval;
pub mod health;
pub mod launcher;
pub mod plan;
pub mod plot;
pub mod recorder;
pub mod run;
pub mod train;
pub mod up;
