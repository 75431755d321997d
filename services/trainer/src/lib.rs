//! The trainer: recurrent PPO on what the sim, mapper and policy publish.
//! [`network`] is the policy network in libtorch (autograd, same weights as
//! the ONNX model), [`ppo`] the algorithm, [`collector`] turns bus messages
//! into rollouts, [`learner`] runs the updates on their own thread,
//! [`checkpoint`] saves and restores runs, [`service`] is the bus loop,
//! [`bench`] times updates.

pub mod bench;
pub mod checkpoint;
pub mod collector;
pub mod learner;
pub mod network;
pub mod ppo;
pub mod service;
