//! `mast-sim`: the simulator service and its tools.

use clap::Subcommand;
use mast_bus::main_support::{self, NoFlags, ServiceBinary, Shutdown};
use mast_scene::split::Split;
use mast_sim::service::{self, SimServiceConfig};
use mast_sim::tools;
use std::path::PathBuf;
use std::process::ExitCode;

struct Sim;

#[derive(Subcommand)]
enum Tool {
    /// Write a house as binary glTF (metres, Y up, one node per object named by class).
    ExportScene {
        #[arg(long, default_value = "val")]
        split: Split,
        #[arg(long, default_value_t = 0)]
        house: u32,
        #[arg(long)]
        out: PathBuf,
    },
    /// Render one view: rgb.png, depth.png (16-bit mm), semantic.png, camera.json.
    Render {
        #[arg(long, default_value = "val")]
        split: Split,
        #[arg(long, default_value_t = 0)]
        house: u32,
        /// Agent base position and yaw: X,Y,Z,YAW (metres, radians).
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        #[arg(long, default_value_t = 128)]
        size: u32,
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the first episodes of the schedule: JSON lines, or a Habitat
    /// PointNav v1 dataset (gzipped for a `.gz` name).
    Episodes {
        #[arg(long, default_value = "val")]
        split: Split,
        #[arg(long, default_value_t = 10)]
        count: u32,
        #[arg(long, value_enum, default_value = "jsonl")]
        format: tools::EpisodeFormat,
        /// Also write the houses the episodes play in, as
        /// DIR/{split}/house-{k}.glb (the scene ids of --format habitat).
        #[arg(long, value_name = "DIR")]
        export_scenes: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Check a Habitat PointNav v1 dataset: every episode playable, and its
    /// recorded geodesic distances against this sim's.
    CheckEpisodes {
        /// The dataset (default: sim.episodes_file).
        #[arg(long)]
        file: Option<PathBuf>,
        /// Where its scene ids are resolved (default: sim.scenes_dir).
        #[arg(long)]
        scenes_dir: Option<PathBuf>,
        /// Also write every episode's figures as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Measure rays/s per core and frames/s on 1 and all cores.
    Bench {
        /// Val houses to render in.
        #[arg(long, default_value_t = 4)]
        houses: u32,
        /// Image sizes (square).
        #[arg(long, value_delimiter = ',', default_value = "64,128")]
        sizes: Vec<u32>,
        /// Seconds per measurement.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Measure only the rows whose name contains this (e.g. "raster").
        #[arg(long)]
        only: Option<String>,
        /// Also write the rows as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

impl ServiceBinary for Sim {
    const NAME: &'static str = "mast-sim";
    const ABOUT: &'static str = "Ray-cast indoor simulator running PointNav episodes over Zenoh";
    type Config = SimServiceConfig;
    type Flags = NoFlags;
    type Tools = Tool;
    type Error = service::ServiceError;

    fn check(cfg: &SimServiceConfig) -> Result<(), String> {
        cfg.sim.validate()
    }

    async fn serve(cfg: SimServiceConfig, shutdown: Shutdown) -> Result<(), Self::Error> {
        service::run(cfg, shutdown).await
    }

    fn tool(cfg: SimServiceConfig, tool: Tool) -> Result<(), String> {
        match tool {
            Tool::ExportScene { split, house, out } => {
                tools::export_scene(&cfg.sim, split, house, &out).map_err(|e| e.to_string())
            }
            Tool::Render {
                split,
                house,
                pose,
                size,
                out,
            } => tools::parse_pose(&pose)
                .and_then(|p| tools::render_view(&cfg.sim, split, house, p, size, &out))
                .map_err(|e| e.to_string()),
            Tool::Episodes {
                split,
                count,
                format,
                export_scenes,
                out,
            } => tools::list_episodes(
                &cfg.sim,
                split,
                count,
                format,
                export_scenes.as_deref(),
                &out,
            )
            .map_err(|e| e.to_string()),
            Tool::CheckEpisodes {
                file,
                scenes_dir,
                json,
            } => {
                let mut sim = cfg.sim.clone();
                sim.episodes_file = file.or(sim.episodes_file);
                sim.scenes_dir = scenes_dir.or(sim.scenes_dir);
                tools::check_episodes(&sim)
                .map_err(|e| e.to_string())
                .and_then(|c| {
                    println!(
                        "{} episodes, {} with a recorded geodesic distance, {} moved onto the navigable area",
                        c.episodes, c.recorded, c.snapped
                    );
                    println!(
                        "geodesic distance, this sim vs the file: mean |diff| {:.3} m, max {:.3} m, mean relative {:.2} %",
                        c.mean_abs_diff,
                        c.max_abs_diff,
                        100.0 * c.mean_rel_diff
                    );
                    match json {
                        Some(p) => std::fs::write(&p, serde_json::to_string_pretty(&c).unwrap())
                            .map_err(|e| format!("{}: {e}", p.display())),
                        None => Ok(()),
                    }
                })
            }
            Tool::Bench {
                houses,
                sizes,
                seconds,
                only,
                json,
            } => tools::bench(&cfg.sim, houses, &sizes, seconds, only.as_deref())
                .map_err(|e| e.to_string())
                .and_then(|rows| {
                    tools::print_bench(&rows);
                    match json {
                        Some(p) => std::fs::write(&p, serde_json::to_string_pretty(&rows).unwrap())
                            .map_err(|e| format!("{}: {e}", p.display())),
                        None => Ok(()),
                    }
                }),
        }
    }
}

fn main() -> ExitCode {
    main_support::service_main::<Sim>()
}
