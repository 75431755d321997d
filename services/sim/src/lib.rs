//! The simulator service: ray-cast sensors over generated or loaded houses,
//! and Habitat's PointNav v1 task.

mod bvh;
pub mod camera;
pub mod dataset;
pub mod frame;
pub mod navgrid;
pub mod raster;
pub mod routes;
pub mod service;
pub mod simulator;
mod surface;
pub mod task;
pub mod tools;
pub mod world;
