//! The policy service: MaAST inference with ONNX Runtime, batched over the
//! envs that are ready, with weights hot-swapped while it serves.
//! [`runtime`] wraps ONNX Runtime.

pub mod runtime;
