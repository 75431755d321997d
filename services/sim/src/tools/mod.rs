//! The `mast-sim` tools, one file per subcommand besides `serve` and
//! `print-config`: `export-scene` ([`export_scene`]), `render`
//! ([`render_view`]), `episodes` ([`list_episodes`]), `check-episodes`
//! ([`check_episodes`]) and `bench` ([`bench`]). What they share is here:
//! the error they report ([`ToolError`]) and how they get the houses of
//! a split ([`load_house`]).

mod bench;
mod check_episodes;
mod episodes;
mod export_scene;
mod render;

#[cfg(test)]
pub(crate) use bench::with_bench_texture;
pub use bench::{bench, print_bench, BenchRow};
pub use check_episodes::{check_episodes, DatasetCheck, EpisodeCheck};
pub use episodes::{list_episodes, EpisodeFormat};
pub use export_scene::export_scene;
pub use render::{parse_pose, render_view};

use crate::simulator::{House, HouseSource, SimConfig, SimError};
use mast_scene::split::Split;
use std::path::Path;
use std::sync::Arc;

/// A tool that failed; the message names the file or argument.
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: PNG encoding failed: {msg}")]
    Png { path: String, msg: String },
    #[error("{0}")]
    Arg(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ToolError + '_ {
    move |source| ToolError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The houses and episodes of `cfg` with its split set to `split`.
fn source_of(cfg: &SimConfig, split: Split) -> Result<HouseSource, ToolError> {
    let cfg = SimConfig {
        split,
        ..cfg.clone()
    };
    Ok(HouseSource::new(&cfg)?)
}

/// Builds house `house` of `split` (or of the configured scene file, scenes
/// folder or dataset).
pub fn load_house(cfg: &SimConfig, split: Split, house: u32) -> Result<Arc<House>, ToolError> {
    Ok(source_of(cfg, split)?.house(house)?)
}
