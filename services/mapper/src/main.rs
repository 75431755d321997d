//! `mast-mapper`: the mapper service and its benchmark.

use clap::{Parser, Subcommand};
use mast_bus::{main_support, CommonArgs};
use mast_mapper::service::{self, MapperServiceConfig};
use std::process::ExitCode;

const NAME: &str = "mast-mapper";

#[derive(Parser)]
#[command(
    name = "mast-mapper",
    version,
    about = "Egocentric semantic and occupancy maps over Zenoh"
)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Run the service (the default).
    Serve,
    /// Print the configuration in force as TOML.
    PrintConfig,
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

fn main() -> ExitCode {
    mast_bus::init_logging();
    let cli = Cli::parse();
    let cfg: MapperServiceConfig =
        match main_support::load_config(NAME, &cli.common, |c: &MapperServiceConfig| {
            c.mapper.validate()
        }) {
            Ok(c) => c,
            Err(code) => return code,
        };
    let result = match cli.command.unwrap_or(Command::Serve) {
        Command::Serve => mast_bus::serve(|shutdown| service::run(cfg, shutdown)),
        Command::PrintConfig => mast_bus::config::to_toml(&cfg).map(|t| print!("{t}")),
        Command::Bench { sizes, frames } => {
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
    };
    main_support::exit(NAME, result)
}
