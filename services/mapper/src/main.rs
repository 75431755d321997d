//! `mast-mapper`: the mapper service and its benchmark.

use clap::Subcommand;
use mast_bus::main_support::{self, NoFlags, ServiceBinary, Shutdown};
use mast_mapper::service::{self, MapperServiceConfig};
use std::process::ExitCode;

struct Mapper;

#[derive(Subcommand)]
enum Tool {
    /// Time map update + egocentric crop per frame on one thread.
    Bench {
        /// Image sizes (square).
        #[arg(long, value_delimiter = ',', default_value = "64,128")]
        sizes: Vec<u32>,
        /// Frames per size.
        #[arg(long, default_value_t = 2000)]
        frames: usize,
    },
}

impl ServiceBinary for Mapper {
    const NAME: &'static str = "mast-mapper";
    const ABOUT: &'static str = "Egocentric semantic and occupancy maps over Zenoh";
    type Config = MapperServiceConfig;
    type Flags = NoFlags;
    type Tools = Tool;
    type Error = mast_bus::BusError;

    fn check(cfg: &MapperServiceConfig) -> Result<(), String> {
        cfg.mapper.validate()
    }

    async fn serve(cfg: MapperServiceConfig, shutdown: Shutdown) -> Result<(), Self::Error> {
        service::run(cfg, shutdown).await
    }

    fn tool(_cfg: MapperServiceConfig, tool: Tool) -> Result<(), String> {
        let Tool::Bench { sizes, frames } = tool;
        println!("| size | frames | ms/frame | frames/s |");
        println!("| --- | --- | --- | --- |");
        for r in mast_mapper::synthetic::bench(&sizes, frames) {
            println!(
                "| {}² | {} | {:.3} | {:.0} |",
                r.size, r.frames, r.ms_per_frame, r.frames_per_s
            );
        }
        Ok(())
    }
}

fn main() -> ExitCode {
    main_support::service_main::<Mapper>()
}
