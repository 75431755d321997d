//! The mapper service: egocentric semantic and occupancy maps built from the
//! sim's depth and semantic images (paper §III-A, following exp4nav).
//! [`map`] is the map building itself, [`predicted`] its predicted-semantics
//! mode, [`synthetic`] the analytic room of the benchmark, [`service`] the
//! bus loop.

pub mod map;
pub mod predicted;
pub mod service;
pub mod synthetic;
