//! The oracle agent: the reference `mast eval` scores against and the
//! agent `mast up --agent oracle` (or compose's `oracle` service) puts in
//! the policy's place. [`guide`] turns an episode's geodesic field (asked
//! of the sim's scene queryable) into shortest-path actions; [`service`]
//! is the agent on the bus, an `events::Service` like the other services.
//! It runs as `mast oracle` (the launcher's binary, so it comes with every
//! install and image that has `mast`: docs/architecture.md says why).

pub mod guide;
pub mod service;

pub use guide::{OracleGuide, OracleParams};
pub use service::run;
