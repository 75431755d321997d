//! `mast plot RUN_DIR`: a run's learning curves as one PNG. Reads the
//! trainer's `metrics.jsonl` (one JSON object per PPO update) and draws,
//! against env steps, one panel per figure of [`PANELS`]: success, SPL and
//! episode reward (the last 100 training episodes at each update), entropy,
//! the policy and value losses, approximate KL, clip fraction, explained
//! variance, the total gradient norm, and the gradient norm of each branch
//! of the network (log scale, one line per branch). `mast train` writes
//! `curves.png` into its run directory at the end.
//!
//! A run of thousands of updates is averaged into at most one point per
//! pixel column ([`downsample`]), each panel's y range leaves out rare
//! spikes ([`y_window`]) and values beyond it are drawn at its edge
//! ([`clamp`]), so every line stays inside its panel; a line is drawn
//! segment by segment, which keeps it whole however jagged it is
//! (plotters fills a wide polyline as one polygon, and a jagged one comes
//! out in dots and needles). A key a metrics file lacks (older runs have no
//! branch norms) leaves its panel empty, saying so.
//!
//! Text is drawn with a TrueType font read at run time (`MAST_PLOT_FONT`,
//! else DejaVu Sans or Liberation Sans where Debian, Fedora or Arch put
//! them), so nothing links against a system font library.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// Why a plot could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{}: no such file (a run directory holds the trainer's metrics.jsonl once its first update is done)", .0.display())]
    Missing(PathBuf),
    #[error("{}: {why}", .path.display())]
    Read { path: PathBuf, why: std::io::Error },
    #[error("{}: empty: no update has finished yet", .0.display())]
    Empty(PathBuf),
    #[error("{}:{line}: {why}", .path.display())]
    BadLine {
        path: PathBuf,
        line: usize,
        why: String,
    },
    #[error("no TrueType font found (looked at {looked}); install one (Debian: fonts-dejavu-core) or set MAST_PLOT_FONT=FILE.ttf")]
    NoFont { looked: String },
    #[error("drawing: {0}")]
    Draw(String),
    #[error("{}: cannot write the PNG: {why}", .path.display())]
    Write { path: PathBuf, why: String },
}

/// One update's figures: the finite numbers of the line, by key (a key
/// that is missing, null or not a number has no entry).
#[derive(Debug, Clone, PartialEq)]
pub struct UpdateRow {
    pub env_steps: f64,
    pub values: BTreeMap<&'static str, f64>,
}

impl UpdateRow {
    /// The figure of `key`, if the line has one.
    pub fn get(&self, key: &str) -> Option<f64> {
        self.values.get(key).copied()
    }
}

/// How a panel's y axis is scaled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// A rate: always [0, 1].
    Rate,
    /// Linear, over the data's range without its rare spikes.
    Linear,
    /// Base-10 logarithmic, likewise, over at most [`LOG_DECADES`]
    /// decades; values ≤ 0 are drawn at the bottom, a decade below the
    /// smallest positive one.
    Log,
}

/// One line: its metrics.jsonl key, legend label and colour.
#[derive(Debug, Clone, Copy)]
pub struct Series {
    pub key: &'static str,
    pub label: &'static str,
    pub color: RGBColor,
}

/// One panel: its title, y scale and lines (a legend where there are
/// several).
#[derive(Debug, Clone, Copy)]
pub struct Panel {
    pub title: &'static str,
    pub scale: Scale,
    pub series: &'static [Series],
}

const fn one(key: &'static str) -> [Series; 1] {
    [Series {
        key,
        label: key,
        color: BLUE,
    }]
}

/// The branch norms: the trainer's `grad_norm_<group>` (its
/// `ppo::ParamGroup`), `other` holding any parameter no branch names.
const BRANCHES: [Series; 6] = [
    Series {
        key: "grad_norm_visual",
        label: "visual",
        color: BLUE,
    },
    Series {
        key: "grad_norm_map",
        label: "map",
        color: RGBColor(230, 120, 0),
    },
    Series {
        key: "grad_norm_fusion",
        label: "fusion",
        color: RGBColor(0, 150, 60),
    },
    Series {
        key: "grad_norm_recurrent",
        label: "recurrent",
        color: RGBColor(210, 30, 30),
    },
    Series {
        key: "grad_norm_heads",
        label: "heads",
        color: RGBColor(140, 50, 190),
    },
    Series {
        key: "grad_norm_other",
        label: "other",
        color: RGBColor(110, 110, 110),
    },
];

/// What is drawn, in reading order: three rows of four panels, the last
/// (the branch norms) two panels wide.
pub const PANELS: [Panel; 11] = [
    Panel {
        title: "success (training episodes)",
        scale: Scale::Rate,
        series: &one("success"),
    },
    Panel {
        title: "SPL (training episodes)",
        scale: Scale::Rate,
        series: &one("spl"),
    },
    Panel {
        title: "episode reward",
        scale: Scale::Linear,
        series: &one("episode_reward"),
    },
    Panel {
        title: "policy entropy",
        scale: Scale::Linear,
        series: &one("entropy"),
    },
    Panel {
        title: "policy loss",
        scale: Scale::Linear,
        series: &one("policy_loss"),
    },
    Panel {
        title: "value loss",
        scale: Scale::Linear,
        series: &one("value_loss"),
    },
    Panel {
        title: "approximate KL",
        scale: Scale::Linear,
        series: &one("approx_kl"),
    },
    Panel {
        title: "clip fraction",
        scale: Scale::Linear,
        series: &one("clip_fraction"),
    },
    Panel {
        title: "explained variance",
        scale: Scale::Linear,
        series: &one("explained_variance"),
    },
    Panel {
        title: "gradient norm before clipping",
        scale: Scale::Log,
        series: &one("grad_norm"),
    },
    Panel {
        title: "gradient norm by branch, before clipping",
        scale: Scale::Log,
        series: &BRANCHES,
    },
];

/// Every key some panel draws.
fn keys() -> impl Iterator<Item = &'static str> {
    PANELS.iter().flat_map(|p| p.series.iter().map(|s| s.key))
}

/// Reads `metrics.jsonl`: every line must be a JSON object with a numeric
/// `env_steps`. A line that is not (a truncated last line included) is an
/// error naming the file and the line.
pub fn read_metrics(path: &Path) -> Result<Vec<UpdateRow>, PlotError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(PlotError::Missing(path.to_path_buf()))
        }
        Err(why) => {
            return Err(PlotError::Read {
                path: path.to_path_buf(),
                why,
            })
        }
    };
    let complete = text.ends_with('\n');
    let lines: Vec<&str> = text.lines().collect();
    let mut rows = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |why: String| PlotError::BadLine {
            path: path.to_path_buf(),
            line: i + 1,
            why,
        };
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| {
            if i + 1 == lines.len() && !complete {
                bad(format!(
                    "truncated: the last line ends mid-object ({e}); was the trainer stopped while writing?"
                ))
            } else {
                bad(format!("not JSON: {e}"))
            }
        })?;
        let obj = v
            .as_object()
            .ok_or_else(|| bad("not a JSON object".into()))?;
        let env_steps = obj
            .get("env_steps")
            .and_then(serde_json::Value::as_f64)
            .ok_or_else(|| bad("no numeric \"env_steps\"".into()))?;
        let values = keys()
            .filter_map(|key| {
                let x = obj.get(key)?.as_f64().filter(|x| x.is_finite())?;
                Some((key, x))
            })
            .collect();
        rows.push(UpdateRow { env_steps, values });
    }
    if rows.is_empty() {
        return Err(PlotError::Empty(path.to_path_buf()));
    }
    Ok(rows)
}

/// Width and height of the PNG, pixels.
pub const SIZE: (u32, u32) = (1600, 1000);

/// Most points a line is drawn with (fewer where its panel has fewer
/// pixel columns).
pub const MAX_POINTS: usize = 1000;

/// Most decades a log panel spans.
pub const LOG_DECADES: f64 = 6.0;

/// Share of the range added above and below it, so that a line at the
/// range's edge (a rate stuck at 0, a value clamped) is drawn clear of the
/// axis.
const PAD: f64 = 0.06;

const MARGIN: u32 = 10;
/// Right of a panel, room for the last x label.
const MARGIN_RIGHT: u32 = 28;
const Y_LABELS: u32 = 56;

/// Draws `rows` into an RGB buffer of [`SIZE`], titled `title`.
pub fn draw(rows: &[UpdateRow], title: &str) -> Result<Vec<u8>, PlotError> {
    Ok(draw_panels(rows, title)?.0)
}

/// [`draw`], also returning each panel's plotting area in pixels (x, y).
fn draw_panels(
    rows: &[UpdateRow],
    title: &str,
) -> Result<(Vec<u8>, Vec<(Range<i32>, Range<i32>)>), PlotError> {
    register_font()?;
    let (w, h) = SIZE;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let mut rects = Vec::with_capacity(PANELS.len());
    {
        let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let root = root.titled(title, ("sans-serif", 22)).map_err(draw_err)?;
        let x_max = rows.iter().map(|r| r.env_steps).fold(1.0f64, f64::max);
        for (area, panel) in panel_areas(&root).iter().zip(&PANELS) {
            rects.push(draw_panel(area, panel, rows, x_max)?);
        }
        root.present().map_err(draw_err)?;
    }
    Ok((buf, rects))
}

fn draw_err(e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// The areas of [`PANELS`]: rows of four, the last panel two wide.
fn panel_areas<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>) -> Vec<DrawingArea<DB, Shift>> {
    let rows = root.split_evenly((3, 1));
    let mut areas = Vec::with_capacity(PANELS.len());
    for row in &rows[..2] {
        areas.extend(row.split_evenly((1, 4)));
    }
    let half = rows[2].dim_in_pixel().0 as i32 / 2;
    let (left, wide) = rows[2].split_horizontally(half);
    areas.extend(left.split_evenly((1, 2)));
    areas.push(wide);
    areas
}

/// One panel into `area`; returns its plotting area in pixels.
fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    panel: &Panel,
    rows: &[UpdateRow],
    x_max: f64,
) -> Result<(Range<i32>, Range<i32>), PlotError> {
    let columns = (area
        .dim_in_pixel()
        .0
        .saturating_sub(Y_LABELS + MARGIN + MARGIN_RIGHT) as usize)
        .max(2);
    let lines: Vec<(Series, Vec<(f64, f64)>)> = panel
        .series
        .iter()
        .map(|s| {
            let points: Vec<(f64, f64)> = rows
                .iter()
                .filter_map(|r| Some((r.env_steps, r.get(s.key)?)))
                .collect();
            let points: Vec<(f64, f64)> = downsample(&points, columns.min(MAX_POINTS))
                .into_iter()
                .map(|(x, y)| (x, to_axis(y, panel.scale)))
                .collect();
            (*s, points)
        })
        .filter(|(_, points)| !points.is_empty())
        .collect();
    let all: Vec<f64> = lines
        .iter()
        .flat_map(|(_, p)| p.iter().map(|&(_, y)| y))
        .collect();
    let window = y_window(&all, panel.scale);
    let (lo, hi) = chart_range(window);
    let mut chart = ChartBuilder::on(area)
        .caption(panel.title, ("sans-serif", 16))
        .margin(MARGIN)
        .margin_right(MARGIN_RIGHT)
        .x_label_area_size(34)
        .y_label_area_size(Y_LABELS)
        .build_cartesian_2d(0f64..x_max, lo..hi)
        .map_err(draw_err)?;
    let log = panel.scale == Scale::Log;
    let y_format = |y: &f64| {
        if log {
            tick(10f64.powf(*y), 2)
        } else if y.abs() < 1e-9 * (hi - lo) {
            "0".into() // a tick at zero, off by rounding
        } else {
            tick(*y, 3)
        }
    };
    chart
        .configure_mesh()
        .x_desc("env steps")
        .x_labels(5)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_labels(if lines.is_empty() { 0 } else { 5 })
        .y_label_formatter(&y_format)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(draw_err)?;
    for (s, points) in &lines {
        let style = s.color.stroke_width(2);
        let points: Vec<(f64, f64)> = points
            .iter()
            .map(|&(x, y)| (x.clamp(0.0, x_max), clamp(y, window)))
            .collect();
        let anno = if points.len() == 1 {
            chart.draw_series(std::iter::once(Circle::new(points[0], 2, style.filled())))
        } else {
            // Segment by segment: a wide polyline is filled as one polygon,
            // which a jagged line folds over itself.
            chart.draw_series(
                points
                    .windows(2)
                    .map(|w| PathElement::new(vec![w[0], w[1]], style)),
            )
        }
        .map_err(draw_err)?;
        if panel.series.len() > 1 {
            let color = s.color;
            anno.label(s.label).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
        }
    }
    if panel.series.len() > 1 && !lines.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK.mix(0.4))
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(draw_err)?;
    }
    let rect = chart.plotting_area().get_pixel_range();
    if lines.is_empty() {
        let (w, h) = area.dim_in_pixel();
        let note = "not in this metrics.jsonl";
        area.draw_text(
            note,
            &("sans-serif", 14).into_font().color(&BLACK.mix(0.6)),
            (w as i32 / 2 - 75, h as i32 / 2),
        )
        .map_err(draw_err)?;
    }
    Ok(rect)
}

/// `y` on the panel's axis: `log10 y` on a log axis (−∞ for `y ≤ 0`).
fn to_axis(y: f64, scale: Scale) -> f64 {
    match scale {
        Scale::Log if y > 0.0 => y.log10(),
        Scale::Log => f64::NEG_INFINITY,
        Scale::Rate | Scale::Linear => y,
    }
}

/// The `q` quantile of sorted `v` (linear between order statistics).
fn quantile(v: &[f64], q: f64) -> f64 {
    let at = q * (v.len() - 1) as f64;
    let (i, frac) = (at.floor() as usize, at.fract());
    match v.get(i + 1) {
        Some(next) => v[i] + frac * (next - v[i]),
        None => v[i],
    }
}

/// The window a panel's values are drawn in, on its axis (log10 on a log
/// axis, where −∞ stands for values ≤ 0): [0, 1] for a rate; else the
/// 1% to 99% quantiles of the finite values widened by half their
/// distance each way, but no wider than the data, so a trend is seen
/// whole and a spike rare enough (a value loss of 50 among values of 0.1)
/// is cut at the edge. Where those quantiles meet (a line flat but for a
/// few spikes) the spikes set the window. A log window reaches a decade
/// lower where there are values ≤ 0, so that they are drawn apart from
/// the smallest positive ones, and spans at most [`LOG_DECADES`], from
/// the top.
pub fn y_window(values: &[f64], scale: Scale) -> (f64, f64) {
    if scale == Scale::Rate {
        return (0.0, 1.0);
    }
    let zeros = values.contains(&f64::NEG_INFINITY);
    let mut v: Vec<f64> = values.iter().copied().filter(|y| y.is_finite()).collect();
    if v.is_empty() {
        return if zeros { (-1.0, 0.0) } else { (0.0, 1.0) };
    }
    v.sort_by(f64::total_cmp);
    let (min, max) = (v[0], v[v.len() - 1]);
    let (q_lo, q_hi) = (quantile(&v, 0.01), quantile(&v, 0.99));
    let reach = 0.5 * (q_hi - q_lo);
    let (mut lo, hi) = if reach > 0.0 {
        ((q_lo - reach).max(min), (q_hi + reach).min(max))
    } else {
        (min, max)
    };
    if scale == Scale::Log {
        if zeros {
            lo -= 1.0;
        }
        lo = lo.max(hi - LOG_DECADES);
    }
    (lo, hi)
}

/// The axis range of a panel whose values lie in `window`: padded by
/// [`PAD`] each way; a flat window gets half a unit (a decade on a log
/// axis) each way, so the line runs through the middle.
pub fn chart_range((lo, hi): (f64, f64)) -> (f64, f64) {
    let span = hi - lo;
    if span <= 1e-12 * lo.abs().max(hi.abs()).max(1.0) {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo - PAD * span, hi + PAD * span)
    }
}

/// `y` moved into `window` (−∞ to its bottom).
pub fn clamp(y: f64, (lo, hi): (f64, f64)) -> f64 {
    y.max(lo).min(hi)
}

/// `points` averaged, x and y, over consecutive runs of equal length into
/// at most `max` points (the last run may be shorter); as they are when
/// there are no more than `max`.
pub fn downsample(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max.max(1) {
        return points.to_vec();
    }
    let run = points.len().div_ceil(max.max(1));
    points
        .chunks(run)
        .map(|c| {
            let n = c.len() as f64;
            let (sx, sy) = c.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
            (sx / n, sy / n)
        })
        .collect()
}

/// A tick label: up to `digits` significant digits; written as `1e-4`
/// below 0.001 and from 10 000.
fn tick(y: f64, digits: i32) -> String {
    let a = y.abs();
    if a == 0.0 {
        return "0".into();
    }
    if !(1e-3..1e4).contains(&a) {
        return format!("{y:.0e}");
    }
    let decimals = (digits - 1 - a.log10().floor() as i32).clamp(0, 5) as usize;
    let s = format!("{y:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Writes an RGB buffer of [`SIZE`] as a PNG.
pub fn write_png(path: &Path, rgb: &[u8]) -> Result<(), PlotError> {
    let werr = |e: &dyn std::fmt::Display| PlotError::Write {
        path: path.to_path_buf(),
        why: e.to_string(),
    };
    let file = std::fs::File::create(path).map_err(|e| werr(&e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), SIZE.0, SIZE.1);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(|e| werr(&e))?;
    writer.write_image_data(rgb).map_err(|e| werr(&e))?;
    writer.finish().map_err(|e| werr(&e))
}

/// `mast plot`: `RUN_DIR/metrics.jsonl` into `out` (default
/// `RUN_DIR/curves.png`); returns the PNG's path.
pub fn plot_run(run_dir: &Path, out: Option<&Path>) -> Result<PathBuf, PlotError> {
    let metrics = run_dir.join("metrics.jsonl");
    let rows = read_metrics(&metrics)?;
    let out = out
        .map(Path::to_path_buf)
        .unwrap_or_else(|| run_dir.join("curves.png"));
    let last = rows.last().expect("read_metrics returns at least one row");
    let title = format!(
        "{} — {} updates, {} env steps",
        run_dir.display(),
        rows.len(),
        last.env_steps
    );
    let rgb = draw(&rows, &title)?;
    write_png(&out, &rgb)?;
    Ok(out)
}

/// Font files tried in order after `MAST_PLOT_FONT`.
const FONT_PATHS: [&str; 5] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation-sans/LiberationSans-Regular.ttf",
];

/// Registers the first readable font as plotters' "sans-serif", once.
fn register_font() -> Result<(), PlotError> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    let result = DONE.get_or_init(|| {
        let mut candidates: Vec<PathBuf> = Vec::new();
        if let Some(p) = std::env::var_os("MAST_PLOT_FONT") {
            candidates.push(PathBuf::from(p));
        }
        candidates.extend(FONT_PATHS.iter().map(PathBuf::from));
        for path in &candidates {
            let Ok(bytes) = std::fs::read(path) else {
                continue;
            };
            // plotters keeps the font for the process: leak it once.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                return Ok(());
            }
        }
        Err(candidates
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "))
    });
    result
        .clone()
        .map_err(|looked| PlotError::NoFont { looked })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, text: &str) -> PathBuf {
        let p = dir.join("metrics.jsonl");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn metrics_lines_become_rows_and_bad_files_name_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            dir.path(),
            "{\"update\":1,\"env_steps\":256,\"success\":0.25,\"spl\":null,\"entropy\":1.3}\n\
             {\"update\":2,\"env_steps\":512,\"success\":0.5,\"spl\":0.4,\"entropy\":1.2}\n",
        );
        let rows = read_metrics(&p).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].env_steps, 512.0);
        assert_eq!(rows[0].get("success"), Some(0.25));
        assert_eq!(rows[0].get("spl"), None, "null SPL is no point");
        assert_eq!(rows[1].get("entropy"), Some(1.2));

        let err = read_metrics(&dir.path().join("absent.jsonl")).unwrap_err();
        assert!(matches!(err, PlotError::Missing(_)), "{err}");
        assert!(
            err.to_string().contains("absent.jsonl: no such file"),
            "{err}"
        );

        let p = write(dir.path(), "");
        let err = read_metrics(&p).unwrap_err().to_string();
        assert!(
            err.ends_with("metrics.jsonl: empty: no update has finished yet"),
            "{err}"
        );

        for (text, want) in [
            (
                "{\"env_steps\":256}\n{\"env_steps\":51",
                "metrics.jsonl:2: truncated",
            ),
            (
                "{\"env_steps\":256}\n[1, 2]\n{\"env_steps\":3}\n",
                "metrics.jsonl:2: not a JSON object",
            ),
            (
                "{\"update\":1}\n",
                "metrics.jsonl:1: no numeric \"env_steps\"",
            ),
            ("{\"env_steps\":1}\nnot json\n", "metrics.jsonl:2: not JSON"),
        ] {
            let p = write(dir.path(), text);
            let err = read_metrics(&p).unwrap_err().to_string();
            assert!(err.contains(want), "{text:?}: {err}");
        }
    }

    #[test]
    fn branch_norms_are_read_where_written_and_absent_where_not() {
        let dir = tempfile::tempdir().unwrap();
        // An rgbd run (no map, no fusion: null) after a line of a trainer
        // that wrote no branch norms at all.
        let p = write(
            dir.path(),
            "{\"env_steps\":128,\"grad_norm\":0.9,\"approx_kl\":0.002}\n\
             {\"env_steps\":256,\"grad_norm\":0.5,\"clip_fraction\":0.1,\"explained_variance\":-0.5,\
              \"grad_norm_visual\":0.3,\"grad_norm_map\":null,\"grad_norm_fusion\":null,\
              \"grad_norm_recurrent\":0.4,\"grad_norm_heads\":0.0,\"grad_norm_other\":null}\n",
        );
        let rows = read_metrics(&p).unwrap();
        let branches = |r: &UpdateRow| BRANCHES.map(|s| r.get(s.key));
        assert_eq!(branches(&rows[0]), [None; 6]);
        assert_eq!(
            branches(&rows[1]),
            [Some(0.3), None, None, Some(0.4), Some(0.0), None]
        );
        assert_eq!(rows[0].get("grad_norm"), Some(0.9));
        assert_eq!(rows[0].get("approx_kl"), Some(0.002));
        assert_eq!(rows[1].get("clip_fraction"), Some(0.1));
        assert_eq!(rows[1].get("explained_variance"), Some(-0.5));
        // Every learning diagnostic has a panel.
        for key in [
            "entropy",
            "approx_kl",
            "clip_fraction",
            "explained_variance",
            "grad_norm",
            "grad_norm_visual",
            "grad_norm_map",
            "grad_norm_fusion",
            "grad_norm_recurrent",
            "grad_norm_heads",
        ] {
            assert!(keys().any(|k| k == key), "{key} is drawn");
        }
    }

    #[test]
    fn windows_leave_out_rare_spikes_but_keep_trends_and_flat_lines() {
        // A rate is [0, 1] whatever the values.
        assert_eq!(y_window(&[0.0, 0.0], Scale::Rate), (0.0, 1.0));
        // A trend: the window is the data's range.
        let trend: Vec<f64> = (0..=100).map(f64::from).collect();
        assert_eq!(y_window(&trend, Scale::Linear), (0.0, 100.0));
        // Values in [0, 1) and two spikes of 1000: cut at the 99% quantile
        // (0.99) widened by half the 1%..99% distance (0.98 / 2).
        let mut spiky: Vec<f64> = (0..1000).map(|i| f64::from(i) / 1000.0).collect();
        spiky[10] = 1000.0;
        spiky[500] = 1000.0;
        let (lo, hi) = y_window(&spiky, Scale::Linear);
        assert_eq!(lo, 0.0);
        assert!((hi - 1.481).abs() < 0.01, "{hi}");
        // Flat but for a few spikes: the spikes set the window.
        let mut flat = vec![0.0; 1000];
        flat[3] = 0.5;
        assert_eq!(y_window(&flat, Scale::Linear), (0.0, 0.5));
        // Non-finite values are left out.
        assert_eq!(y_window(&[f64::NAN, -1.0, 0.0], Scale::Linear), (-1.0, 0.0));
        // Values ≤ 0 get a decade below the smallest positive one.
        assert_eq!(
            y_window(&[f64::NEG_INFINITY, -1.0, -1.0], Scale::Log),
            (-2.0, -1.0)
        );
        assert_eq!(y_window(&[f64::NEG_INFINITY], Scale::Log), (-1.0, 0.0));
        // At most six decades on a log axis, from the top.
        assert_eq!(y_window(&[-12.0, -11.0, 0.5], Scale::Log), (-5.5, 0.5));
        assert_eq!(y_window(&[], Scale::Linear), (0.0, 1.0));

        // Padding keeps a line at the window's edge off the axis; a flat
        // line runs through the middle of a unit range.
        assert_eq!(chart_range((0.0, 1.0)), (-PAD, 1.0 + PAD));
        assert_eq!(chart_range((0.25, 0.25)), (-0.25, 0.75));
        assert_eq!(chart_range((0.0, 0.0)), (-0.5, 0.5));

        assert_eq!(clamp(1000.0, (0.0, 1.5)), 1.5);
        assert_eq!(clamp(-3.0, (0.0, 1.5)), 0.0);
        assert_eq!(clamp(f64::NEG_INFINITY, (-5.5, 0.5)), -5.5);
        assert_eq!(clamp(0.7, (0.0, 1.5)), 0.7);
        assert_eq!(to_axis(100.0, Scale::Log), 2.0);
        assert_eq!(to_axis(0.0, Scale::Log), f64::NEG_INFINITY);
        assert_eq!(to_axis(-2.0, Scale::Linear), -2.0);
    }

    #[test]
    fn long_lines_are_averaged_into_at_most_max_points() {
        let points: Vec<(f64, f64)> = (0..2500)
            .map(|i| (f64::from(i), f64::from(i % 2)))
            .collect();
        let d = downsample(&points, 1000);
        // Runs of 3: 834 points, the last of one point.
        assert_eq!(d.len(), 834);
        assert_eq!(d[0], (1.0, 1.0 / 3.0));
        assert_eq!(d[1], (4.0, 2.0 / 3.0));
        assert_eq!(d[833], (2499.0, 1.0));
        assert_eq!(downsample(&points[..1000], 1000), points[..1000].to_vec());
        assert_eq!(downsample(&[], 10), vec![]);
    }

    #[test]
    fn ticks_are_short() {
        for (y, want) in [
            (0.0, "0"),
            (0.3000000000000001, "0.3"),
            (1.35, "1.35"),
            (150.0, "150"),
            (0.0025, "0.0025"),
            (0.0005, "5e-4"),
            (100000.0, "1e5"),
            (-0.5, "-0.5"),
        ] {
            assert_eq!(tick(y, 3), want, "{y}");
        }
        // Log axes' ticks at half decades.
        assert_eq!(tick(10f64.powf(0.5), 2), "3.2");
        assert_eq!(tick(10f64.powf(-1.0), 2), "0.1");
        assert_eq!(tick(10f64.powf(-4.0), 2), "1e-4");
    }

    /// The decoded PNG's pixel at (x, y).
    fn pixel(img: &[u8], x: usize, y: usize) -> [u8; 3] {
        let i = (y * SIZE.0 as usize + x) * 3;
        [img[i], img[i + 1], img[i + 2]]
    }

    fn render(text: &str) -> (Vec<u8>, Vec<(Range<i32>, Range<i32>)>) {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), text);
        let rows = read_metrics(&p).unwrap();
        draw_panels(&rows, "test").unwrap()
    }

    #[test]
    fn a_run_becomes_a_png_with_a_curve_in_each_panel() {
        if register_font().is_err() {
            eprintln!("skipped: no TrueType font on this machine");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let text: String = (1..=20)
            .map(|u| {
                let x = u as f64 / 20.0;
                format!(
                    "{{\"update\":{u},\"env_steps\":{},\"success\":{x},\"spl\":{},\"episode_reward\":{},\"policy_loss\":-0.01,\"value_loss\":{},\"entropy\":{},\
                     \"approx_kl\":{},\"clip_fraction\":{},\"explained_variance\":{},\"grad_norm\":{},\
                     \"grad_norm_visual\":{},\"grad_norm_recurrent\":{},\"grad_norm_heads\":{}}}\n",
                    u * 256,
                    x * 0.7,
                    2.0 * x,
                    1.0 - x,
                    1.38 - 0.5 * x,
                    0.01 * x,
                    0.2 * x,
                    x - 0.5,
                    1.0 + x,
                    0.5 * x,
                    0.8,
                    0.1 * x,
                )
            })
            .collect();
        write(dir.path(), &text);
        let out = plot_run(dir.path(), None).unwrap();
        assert_eq!(out, dir.path().join("curves.png"));
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut img = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut img).unwrap();
        assert_eq!((info.width, info.height), SIZE);
        let (_, rects) = render(&text);
        assert_eq!(rects.len(), PANELS.len());
        // Each panel holds pixels of its lines' colours.
        for (panel, (xs, ys)) in PANELS.iter().zip(&rects) {
            let mut colours: Vec<[u8; 3]> = Vec::new();
            for y in ys.clone() {
                for x in xs.clone() {
                    let p = pixel(&img, x as usize, y as usize);
                    if panel
                        .series
                        .iter()
                        .any(|s| p == [s.color.0, s.color.1, s.color.2])
                    {
                        colours.push(p);
                    }
                }
            }
            for s in panel.series.iter().filter(|s| {
                !["grad_norm_map", "grad_norm_fusion", "grad_norm_other"].contains(&s.key)
            }) {
                let n = colours
                    .iter()
                    .filter(|&&p| p == [s.color.0, s.color.1, s.color.2])
                    .count();
                assert!(n > 100, "{}: {} drawn ({n} pixels)", panel.title, s.key);
            }
        }
    }

    #[test]
    fn long_spiky_runs_stay_inside_their_panels_in_unbroken_lines() {
        if register_font().is_err() {
            eprintln!("skipped: no TrueType font on this machine");
            return;
        }
        // 1500 updates: jagged entropy with nulls, spikes a thousand times
        // the rest, a success rate stuck at 0 and a branch whose norm is 0.
        let text: String = (1..=1500u32)
            .map(|u| {
                let jag = if u % 2 == 0 { 1.0 } else { -1.0 };
                let spike = if u % 97 == 0 { 1000.0 } else { 1.0 };
                let entropy = if u % 7 == 0 {
                    "null".to_string()
                } else {
                    format!("{}", 1.3 - f64::from(u) / 3000.0 + 0.05 * jag)
                };
                format!(
                    "{{\"env_steps\":{},\"success\":0,\"spl\":0,\"episode_reward\":{},\"policy_loss\":{},\"value_loss\":{},\
                     \"entropy\":{entropy},\"approx_kl\":{},\"clip_fraction\":{},\"explained_variance\":{},\"grad_norm\":{},\
                     \"grad_norm_visual\":{},\"grad_norm_map\":{},\"grad_norm_fusion\":0.0,\"grad_norm_recurrent\":{},\
                     \"grad_norm_heads\":{}}}\n",
                    u * 128,
                    0.1 * jag * spike,
                    0.01 * jag,
                    0.05 * spike,
                    0.003 * spike,
                    0.1 + 0.05 * jag,
                    if u < 20 { -50.0 } else { 0.5 + 0.1 * jag },
                    0.5 * spike,
                    0.2 * spike,
                    0.05 + 0.02 * jag,
                    0.3 * spike,
                    0.01 * spike,
                )
            })
            .collect();
        let (img, rects) = render(&text);
        let (w, h) = (SIZE.0 as usize, SIZE.1 as usize);
        // Coloured pixels (lines, legend swatches) lie only in plotting
        // areas, give or take the line's width.
        let inside = |x: usize, y: usize| {
            rects.iter().any(|(xs, ys)| {
                (xs.start - 2..xs.end + 2).contains(&(x as i32))
                    && (ys.start - 2..ys.end + 2).contains(&(y as i32))
            })
        };
        let coloured = |p: [u8; 3]| p.iter().max().unwrap() - p.iter().min().unwrap() > 80;
        for y in 0..h {
            for x in 0..w {
                assert!(
                    inside(x, y) || !coloured(pixel(&img, x, y)),
                    "a line outside every panel at ({x}, {y})"
                );
            }
        }
        let blue_columns = |i: usize| -> Vec<bool> {
            let (xs, ys) = &rects[i];
            xs.clone()
                .map(|x| {
                    ys.clone()
                        .any(|y| pixel(&img, x as usize, y as usize) == [0, 0, 255])
                })
                .collect()
        };
        // The entropy line is unbroken from its first column to its last.
        let entropy = PANELS
            .iter()
            .position(|p| p.title == "policy entropy")
            .unwrap();
        let cols = blue_columns(entropy);
        let first = cols.iter().position(|&b| b).unwrap();
        let last = cols.iter().rposition(|&b| b).unwrap();
        assert!(last - first > 250, "{first}..{last}");
        assert!(
            cols[first..=last].iter().all(|&b| b),
            "gaps in the entropy line"
        );
        // Success stuck at 0: a line across the panel, just above the axis.
        let (xs, ys) = &rects[0];
        let rows_with_line: Vec<i32> = ys
            .clone()
            .filter(|&y| {
                xs.clone()
                    .filter(|&x| pixel(&img, x as usize, y as usize) == [0, 0, 255])
                    .count()
                    > (xs.len() * 9 / 10)
            })
            .collect();
        assert!(!rows_with_line.is_empty(), "a flat success line");
        assert!(
            rows_with_line
                .iter()
                .all(|&y| y < ys.end - 5 && y > ys.end - 30),
            "{rows_with_line:?} in {ys:?}"
        );
        // The fusion branch, 0 throughout, is a line along the bottom of
        // its log panel, below the smallest other (heads, 0.01).
        let (xs, ys) = &rects[PANELS.len() - 1];
        let green = BRANCHES[2].color;
        let bottom = ys.end - 25..ys.end - 3;
        let columns = xs
            .clone()
            .filter(|&x| {
                bottom
                    .clone()
                    .any(|y| pixel(&img, x as usize, y as usize) == [green.0, green.1, green.2])
            })
            .count();
        assert!(
            columns > xs.len() * 9 / 10,
            "fusion line in {columns} columns"
        );
        let purple = BRANCHES[4].color;
        let heads_low = xs
            .clone()
            .flat_map(|x| bottom.clone().map(move |y| (x, y)))
            .filter(|&(x, y)| pixel(&img, x as usize, y as usize) == [purple.0, purple.1, purple.2])
            .count();
        assert_eq!(heads_low, 0, "heads drawn apart from fusion's zeros");
    }
}
