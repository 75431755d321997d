//! The `mast` launcher: brings the services up as local processes around a
//! loopback Zenoh router ([`launcher`]), the built-in oracle agent
//! ([`oracle`], [`agent`]) that can stand in for the policy, and the
//! evaluation of agents on held-out episodes ([`eval`]), and training
//! ([`train`], the project's main job).

pub mod agent;
pub mod eval;
pub mod launcher;
pub mod oracle;
pub mod train;
