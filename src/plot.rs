//! `mast plot RUN_DIR`: a run's learning curves as one PNG. Reads the
//! trainer's `metrics.jsonl` (one JSON object per PPO update) and draws
//! success, SPL and episode reward (the last 100 training episodes at each
//! update) and the policy loss, value loss and entropy, each against env
//! steps. `mast train` writes `curves.png` into its run directory at the end.
//!
//! Text is drawn with a TrueType font read at run time (`MAST_PLOT_FONT`,
//! else DejaVu Sans or Liberation Sans where Debian, Fedora or Arch put
//! them), so nothing links against a system font library.

use plotters::prelude::*;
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

/// One update's figures; `None` where the line has no finite number.
#[derive(Debug, Clone, PartialEq)]
pub struct UpdateRow {
    pub env_steps: f64,
    pub values: [Option<f64>; PANELS.len()],
}

/// What is drawn, one panel each: (metrics.jsonl key, panel title).
pub const PANELS: [(&str, &str); 6] = [
    ("success", "success (training episodes)"),
    ("spl", "SPL (training episodes)"),
    ("episode_reward", "episode reward"),
    ("policy_loss", "policy loss"),
    ("value_loss", "value loss"),
    ("entropy", "policy entropy"),
];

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
        let values = PANELS.map(|(key, _)| {
            obj.get(key)
                .and_then(serde_json::Value::as_f64)
                .filter(|x| x.is_finite())
        });
        rows.push(UpdateRow { env_steps, values });
    }
    if rows.is_empty() {
        return Err(PlotError::Empty(path.to_path_buf()));
    }
    Ok(rows)
}

/// Width and height of the PNG, pixels.
pub const SIZE: (u32, u32) = (1200, 700);

/// Draws `rows` into an RGB buffer of [`SIZE`], titled `title`.
pub fn draw(rows: &[UpdateRow], title: &str) -> Result<Vec<u8>, PlotError> {
    register_font()?;
    let (w, h) = SIZE;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let err = |e: &dyn std::fmt::Display| PlotError::Draw(e.to_string());
    {
        let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| err(&e))?;
        let x_max = rows.iter().map(|r| r.env_steps).fold(1.0f64, f64::max);
        for (i, (area, (_, caption))) in root
            .split_evenly((2, 3))
            .iter()
            .zip(PANELS.iter())
            .enumerate()
        {
            let points: Vec<(f64, f64)> = rows
                .iter()
                .filter_map(|r| Some((r.env_steps, r.values[i]?)))
                .collect();
            let (lo, hi) = y_range(&points, i < 2);
            let mut chart = ChartBuilder::on(area)
                .caption(*caption, ("sans-serif", 16))
                .margin(10)
                .x_label_area_size(34)
                .y_label_area_size(52)
                .build_cartesian_2d(0f64..x_max, lo..hi)
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .x_desc("env steps")
                .x_labels(5)
                .x_label_formatter(&|x| format!("{x:.0}"))
                .y_labels(5)
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(|e| err(&e))?;
            chart
                .draw_series(LineSeries::new(points, BLUE.stroke_width(2)))
                .map_err(|e| err(&e))?;
        }
        root.present().map_err(|e| err(&e))?;
    }
    Ok(buf)
}

/// The y range of a panel: [0, 1] for rates, else the data's range with a
/// margin (a flat line gets a unit-wide range around it).
fn y_range(points: &[(f64, f64)], rate: bool) -> (f64, f64) {
    if rate {
        return (0.0, 1.0);
    }
    let lo = points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let hi = points.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    if hi - lo < 1e-9 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo - pad, hi + pad)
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
        assert_eq!(rows[0].values[0], Some(0.25));
        assert_eq!(rows[0].values[1], None, "null SPL is no point");
        assert_eq!(rows[1].values[5], Some(1.2));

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
                    "{{\"update\":{u},\"env_steps\":{},\"success\":{x},\"spl\":{},\"episode_reward\":{},\"policy_loss\":-0.01,\"value_loss\":{},\"entropy\":{}}}\n",
                    u * 256,
                    x * 0.7,
                    2.0 * x,
                    1.0 - x,
                    1.38 - 0.5 * x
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
        // Each of the six panels holds pixels of the curve's blue.
        let (w, h) = (SIZE.0 as usize, SIZE.1 as usize);
        let blue = |x: usize, y: usize| {
            let i = (y * w + x) * 3;
            img[i] < 60 && img[i + 1] < 60 && img[i + 2] > 200
        };
        for row in 0..2 {
            for col in 0..3 {
                let (x0, y0) = (col * w / 3, 30 + row * (h - 30) / 2);
                let n = (y0..y0 + (h - 30) / 2)
                    .flat_map(|y| (x0..x0 + w / 3).map(move |x| (x, y)))
                    .filter(|&(x, y)| blue(x, y))
                    .count();
                assert!(n > 100, "panel {row},{col} has a curve ({n} blue pixels)");
            }
        }
    }
}
