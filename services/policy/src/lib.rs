//! The policy service: MaAST inference with ONNX Runtime, batched over the
//! envs that are ready, with weights hot-swapped while it serves.
//! [`runtime`] wraps ONNX Runtime (inputs are encoded by
//! `mast_model::features`), [`agent`] chooses actions (learned or baseline), [`service`] is
//! the bus loop, [`bench`] measures inference.

pub mod agent;
pub mod bench;
pub mod runtime;
pub mod service;
