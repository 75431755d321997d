//! The simulator service: ray-cast sensors over generated or loaded houses,
//! and Habitat's PointNav v1 task.

pub mod world;
pub mod camera;
pub mod navgrid;
