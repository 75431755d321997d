//! The policy service: MaAST inference with ONNX Runtime, batched over the
//! envs that are ready, with weights hot-swapped while it serves.
//! [`runtime`] wraps ONNX Runtime, [`features`] turns messages into network
//! inputs, [`agent`] chooses actions (learned or baseline), [`service`] is
//! the bus loop, [`bench`] measures inference.

pub mod agent;
pub mod bench;
pub mod features;
pub mod runtime;
pub mod service;
