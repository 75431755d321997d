//! `mast-sim render`: one view from a given pose, written as PNGs (RGB,
//! 16-bit millimetre depth, class ids) with the camera's intrinsics and
//! pose as JSON, so that a view can be checked by eye or compared with
//! another renderer's.

use super::{io_err, load_house, ToolError};
use crate::camera::{self, CameraSpec};
use crate::simulator::SimConfig;
use mast_msgs::Pose;
use mast_scene::split::Split;
use serde::Serialize;
use std::path::Path;

/// Parses `X,Y,Z,YAW` (metres, radians).
pub fn parse_pose(s: &str) -> Result<Pose, ToolError> {
    let v: Result<Vec<f32>, _> = s.split(',').map(|p| p.trim().parse::<f32>()).collect();
    match v {
        Ok(v) if v.len() == 4 && v.iter().all(|x| x.is_finite()) => Ok(Pose {
            position: [v[0], v[1], v[2]],
            yaw: v[3],
        }),
        _ => Err(ToolError::Arg(format!(
            "--pose {s:?}: expected X,Y,Z,YAW (four finite numbers, metres and radians)"
        ))),
    }
}

#[derive(Serialize)]
struct CameraJson {
    width: u32,
    height: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    camera_to_world: [[f32; 4]; 4],
    pose: [f32; 4],
    scene: String,
}

/// `render`: one view as `rgb.png`, `depth.png` (16-bit millimetres of
/// z-depth), `semantic.png` (8-bit class ids) and `camera.json`.
pub fn render_view(
    cfg: &SimConfig,
    split: Split,
    house: u32,
    pose: Pose,
    size: u32,
    out: &Path,
) -> Result<(), ToolError> {
    let house = load_house(cfg, split, house)?;
    let spec = CameraSpec {
        width: size,
        height: size,
        ..cfg.camera.clone()
    };
    spec.validate().map_err(ToolError::Arg)?;
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let frame = camera::render(&house.world, &spec, &pose);
    let mm: Vec<u8> = frame
        .depth
        .iter()
        .flat_map(|d| ((d * 1000.0).round().clamp(0.0, 65535.0) as u16).to_be_bytes())
        .collect();
    for (name, colour, depth, bytes) in [
        (
            "rgb.png",
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            &frame.rgb[..],
        ),
        (
            "depth.png",
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &mm[..],
        ),
        (
            "semantic.png",
            png::ColorType::Grayscale,
            png::BitDepth::Eight,
            &frame.semantic[..],
        ),
    ] {
        write_png(&out.join(name), size, size, colour, depth, bytes)?;
    }
    let info = spec.info();
    let json = CameraJson {
        width: info.width,
        height: info.height,
        fx: info.fx,
        fy: info.fy,
        cx: info.cx,
        cy: info.cy,
        camera_to_world: camera::camera_to_world(&pose, spec.mount_height),
        pose: [
            pose.position[0],
            pose.position[1],
            pose.position[2],
            pose.yaw,
        ],
        scene: house.scene.name.clone(),
    };
    let path = out.join("camera.json");
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&json).expect("plain data serialises"),
    )
    .map_err(io_err(&path))?;
    eprintln!(
        "wrote {}/{{rgb,depth,semantic}}.png and camera.json",
        out.display()
    );
    Ok(())
}

fn write_png(
    path: &Path,
    w: u32,
    h: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), ToolError> {
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(color);
    enc.set_depth(depth);
    let png_err = |e: png::EncodingError| ToolError::Png {
        path: path.display().to_string(),
        msg: e.to_string(),
    };
    let mut writer = enc.write_header().map_err(png_err)?;
    writer.write_image_data(data).map_err(png_err)?;
    writer.finish().map_err(png_err)
}
