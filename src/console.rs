//! The launcher's terminal output. Every line the `mast` process writes to
//! stderr (its own log and the services' prefixed lines) goes through
//! [`line`] or [`Writer`], so that a progress bar ([`ProgressBar`], shown by
//! `mast train` on a terminal) stays drawn at the bottom, under them, as
//! cargo's does. With no bar, or when stderr is not a terminal (a log file,
//! CI: indicatif hides the bar), lines go straight to stderr.

use indicatif::ProgressBar;
use std::io::Write;
use std::sync::Mutex;

static BAR: Mutex<Option<ProgressBar>> = Mutex::new(None);

/// Shows `bar` under the lines written from now on (replacing any other).
pub fn show(bar: &ProgressBar) {
    *BAR.lock().unwrap_or_else(|e| e.into_inner()) = Some(bar.clone());
}

/// Removes the bar from the terminal; lines go straight to stderr again.
pub fn clear() {
    if let Some(bar) = BAR.lock().unwrap_or_else(|e| e.into_inner()).take() {
        bar.finish_and_clear();
    }
}

/// Writes `bytes` to stderr, above the bar if one is shown.
fn write_above(bytes: &[u8]) {
    let bar = BAR.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let write = || {
        let mut err = std::io::stderr().lock();
        let _ = err.write_all(bytes);
        let _ = err.flush();
    };
    match bar {
        Some(b) if !b.is_hidden() => b.suspend(write),
        _ => write(),
    }
}

/// Writes one line (a newline is added) to stderr, above the bar.
pub fn line(text: &str) {
    let mut bytes = Vec::with_capacity(text.len() + 1);
    bytes.extend_from_slice(text.as_bytes());
    bytes.push(b'\n');
    write_above(&bytes);
}

/// An [`std::io::Write`] for the log (`tracing`'s formatter writes each
/// event with one `write_all`), drawing above the bar like [`line`].
pub struct Writer;

impl Write for Writer {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        write_above(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The writer [`mast_bus::init_logging_to`] takes.
pub fn writer() -> Writer {
    Writer
}
