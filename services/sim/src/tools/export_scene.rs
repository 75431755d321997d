//! `mast-sim export-scene`: one house (generated, or from the configured
//! scene file, folder or dataset) written as binary glTF, metres and Y
//! up, one node per object named by its class: the format the sim reads
//! scene files in (`sim.scene_file`, `sim.scenes_dir`).

use super::{load_house, ToolError};
use crate::simulator::{SimConfig, SimError};
use mast_scene::split::Split;
use std::path::Path;

/// `export-scene`: the house as binary glTF.
pub fn export_scene(
    cfg: &SimConfig,
    split: Split,
    house: u32,
    out: &Path,
) -> Result<(), ToolError> {
    let house = load_house(cfg, split, house)?;
    mast_scene::io::export_glb(&house.scene, out).map_err(SimError::from)?;
    eprintln!(
        "wrote {} ({} objects, {})",
        out.display(),
        house.scene.objects.len(),
        house.scene.name
    );
    Ok(())
}
