//! The `mast` launcher: brings the services up as local processes around a
//! loopback Zenoh router ([`launcher`]), and the built-in oracle agent
//! ([`oracle`], [`agent`]) that can stand in for the policy.

pub mod agent;
pub mod launcher;
pub mod oracle;
