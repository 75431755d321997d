//! The MaAST policy network, defined once: the paper's variants and presets
//! ([`config`]), the map Transformer's positional index ([`position`]), and
//! the ONNX graph writer ([`network`], on the protobuf subset of [`onnx`]),
//! an independent plain-Rust forward pass for parity checks ([`reference`]),
//! the encoding of observations and maps into inputs ([`features`]), and
//! the branch scales and attention peaks of a set of weights ([`inspect`]).
//! The policy runs the exported model with ONNX Runtime; the trainer fills
//! the same graph with trained weights.

pub mod config;
pub mod features;
pub mod inspect;
pub mod network;
pub mod onnx;
pub mod position;
pub mod reference;

pub use config::{ModelConfig, ModelSettings, Preset, Variant, NO_ACTION};
pub use network::{
    export, param_specs, Exported, ModelError, NamedWeights, ParamSource, SeededInit,
};
pub use position::MapPosition;
/// The network's inputs and outputs, flattened row-major (docs/model.md);
/// the reference pass and the policy's ONNX Runtime batches share them.
pub use reference::{Inputs, Outputs};
