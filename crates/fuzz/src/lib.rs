//! Bad input by the million: a seeded mutation fuzzer over every decoder a
//! peer or a file reaches (the CBOR messages, MCAP recordings, glTF, GLB and
//! OBJ scenes, TOML configuration and environment values; see
//! [`targets`]).
//!
//! This runs on the stable toolchain, so it is not coverage-guided: each
//! input is a valid seed (from the golden recording, a generated scene, the
//! shipped config) with one to four stacked mutations, byte-level (bit
//! flips, CBOR-significant and boundary values, inserts, deletes,
//! duplications, truncation, splices) or structure-aware (the seed decoded
//! to a CBOR, JSON or TOML tree, a node changed, and encoded again, so that
//! the mutant gets past the parser to the checks behind it). Input `i` of a
//! run depends only on the run's seed and `i`, so any finding replays alone
//! (`mast-fuzz --target T --seed S --replay I`).
//!
//! What is checked per input: no panic (caught and counted, the input
//! saved), no call longer than the hang limit (a watchdog thread aborts the
//! run and names the input), and no allocation that fails under the
//! address-space limit `mast-fuzz` sets (the allocator names the input
//! before the process aborts).

pub mod mutate;
pub mod targets;

use std::alloc::{GlobalAlloc, Layout, System};
use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

pub use targets::{targets, Target};

/// The input being decoded now (for the allocator's and the watchdog's
/// messages), and when its call started (ns since [`epoch`], 0: none).
static CURRENT_INPUT: AtomicU64 = AtomicU64::new(u64::MAX);
static CALL_STARTED_NS: AtomicU64 = AtomicU64::new(0);
static IN_CALL: AtomicBool = AtomicBool::new(false);

fn epoch() -> Instant {
    static EPOCH: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

/// The system allocator, which says which input was being decoded when an
/// allocation fails (the process then aborts, as Rust does on
/// out-of-memory). Install with `#[global_allocator]` in a fuzzing binary.
pub struct NamingAllocator;

unsafe impl GlobalAlloc for NamingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc(layout);
        if p.is_null() {
            report_alloc_failure(layout.size());
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = System.realloc(ptr, layout, new_size);
        if p.is_null() {
            report_alloc_failure(new_size);
        }
        p
    }
}

/// Writes "allocation of N bytes failed on input I" to stderr without
/// allocating.
fn report_alloc_failure(size: usize) {
    let mut buf = [0u8; 128];
    let mut n = 0;
    let mut put = |s: &[u8]| {
        for &b in s {
            if n < buf.len() {
                buf[n] = b;
                n += 1;
            }
        }
    };
    let digits = |mut v: u64, put: &mut dyn FnMut(&[u8])| {
        let mut d = [0u8; 20];
        let mut i = d.len();
        loop {
            i -= 1;
            d[i] = b'0' + (v % 10) as u8;
            v /= 10;
            if v == 0 {
                break;
            }
        }
        put(&d[i..]);
    };
    put(b"\nmast-fuzz: an allocation of ");
    digits(size as u64, &mut put);
    put(b" bytes failed on input ");
    digits(CURRENT_INPUT.load(Ordering::Relaxed), &mut put);
    put(b" (memory limit)\n");
    // SAFETY: write(2) of a stack buffer to stderr.
    unsafe {
        libc::write(2, buf.as_ptr().cast(), n);
    }
}

/// How one target fared.
#[derive(Debug, Clone, Default)]
pub struct Report {
    pub target: String,
    pub inputs: u64,
    /// Inputs the decoder accepted (a mutation that kept the input valid).
    pub accepted: u64,
    /// Inputs it refused with an error.
    pub rejected: u64,
    /// Inputs that panicked: (index, message).
    pub panics: Vec<(u64, String)>,
    /// The slowest call, and its input.
    pub slowest: Duration,
    pub slowest_input: u64,
    /// Wall time of the whole target.
    pub elapsed: Duration,
}

/// How a run goes.
#[derive(Debug, Clone)]
pub struct Options {
    /// Inputs per target.
    pub inputs: u64,
    /// The run's seed: input `i` is a function of (seed, i).
    pub seed: u64,
    /// A call longer than this aborts the run, naming the input.
    pub hang_limit: Duration,
    /// Where panicking inputs are saved (`<target>-<seed>-<index>.bin`).
    pub crash_dir: Option<PathBuf>,
    /// Print a progress line this often (None: quiet).
    pub progress_every: Option<Duration>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            inputs: 10_000,
            seed: 1,
            hang_limit: Duration::from_secs(1),
            crash_dir: None,
            progress_every: None,
        }
    }
}

/// Starts the watchdog thread (once per process): a call running longer
/// than `limit` aborts the process, naming the input and how to replay it.
fn watchdog(limit: Duration, target: Arc<std::sync::Mutex<String>>, seed: u64) {
    static STARTED: AtomicBool = AtomicBool::new(false);
    if STARTED.swap(true, Ordering::SeqCst) {
        return;
    }
    std::thread::spawn(move || loop {
        std::thread::sleep(Duration::from_millis(50));
        if !IN_CALL.load(Ordering::Acquire) {
            continue;
        }
        let started = CALL_STARTED_NS.load(Ordering::Acquire);
        let now = epoch().elapsed().as_nanos() as u64;
        if now.saturating_sub(started) > limit.as_nanos() as u64 && IN_CALL.load(Ordering::Acquire)
        {
            let i = CURRENT_INPUT.load(Ordering::Relaxed);
            let t = target.lock().map(|t| t.clone()).unwrap_or_default();
            eprintln!(
                "\nmast-fuzz: HANG: {t} input {i} has run over {limit:?}; replay with \
                 `mast-fuzz --target {t} --seed {seed} --replay {i}`"
            );
            std::process::abort();
        }
    });
}

/// Fuzzes one target.
pub fn run(target: &Target, opts: &Options) -> Report {
    let name = Arc::new(std::sync::Mutex::new(target.name.to_string()));
    watchdog(opts.hang_limit, name.clone(), opts.seed);
    if let Ok(mut n) = name.lock() {
        *n = target.name.to_string();
    }
    // Panics are counted, not printed: keep the default hook's output off.
    let last_panic = Arc::new(std::sync::Mutex::new(String::new()));
    {
        let last = last_panic.clone();
        std::panic::set_hook(Box::new(move |info| {
            let at = info
                .location()
                .map(|l| format!(" at {}:{}", l.file(), l.line()))
                .unwrap_or_default();
            let msg = info
                .payload()
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| info.payload().downcast_ref::<String>().cloned())
                .unwrap_or_default();
            if let Ok(mut l) = last.lock() {
                *l = format!("{msg}{at}");
            }
        }));
    }
    let start = Instant::now();
    let mut last_progress = Instant::now();
    let mut report = Report {
        target: target.name.to_string(),
        ..Report::default()
    };
    for i in 0..opts.inputs {
        let input = target.input(opts.seed, i);
        CURRENT_INPUT.store(i, Ordering::Relaxed);
        CALL_STARTED_NS.store(epoch().elapsed().as_nanos() as u64, Ordering::Release);
        IN_CALL.store(true, Ordering::Release);
        let t = Instant::now();
        let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| (target.decode)(&input)));
        let took = t.elapsed();
        IN_CALL.store(false, Ordering::Release);
        if took > report.slowest {
            report.slowest = took;
            report.slowest_input = i;
        }
        match outcome {
            Ok(true) => report.accepted += 1,
            Ok(false) => report.rejected += 1,
            Err(_) => {
                let msg = last_panic.lock().map(|m| m.clone()).unwrap_or_default();
                if let Some(dir) = &opts.crash_dir {
                    let _ = std::fs::create_dir_all(dir);
                    let file = dir.join(format!(
                        "{}-{}-{i}.bin",
                        target.name.replace([':', '/'], "_"),
                        opts.seed
                    ));
                    let _ = std::fs::write(file, &input);
                }
                report.panics.push((i, msg));
            }
        }
        report.inputs += 1;
        if let Some(every) = opts.progress_every {
            if last_progress.elapsed() >= every {
                last_progress = Instant::now();
                eprintln!(
                    "mast-fuzz: {}: {}/{} inputs, {} panics, slowest {:.1} ms, {:.0} inputs/s",
                    target.name,
                    i + 1,
                    opts.inputs,
                    report.panics.len(),
                    report.slowest.as_secs_f64() * 1e3,
                    (i + 1) as f64 / start.elapsed().as_secs_f64()
                );
            }
        }
    }
    let _ = std::panic::take_hook();
    report.elapsed = start.elapsed();
    report
}

/// Peak resident memory of this process so far (VmHWM), kB.
pub fn peak_rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// Limits this process's address space to `mb` MiB (RLIMIT_AS), so an
/// input that makes a decoder allocate without bound fails the allocation
/// (and [`NamingAllocator`] names it) instead of swapping the machine.
pub fn limit_memory(mb: u64) -> std::io::Result<()> {
    let lim = libc::rlimit {
        rlim_cur: mb << 20,
        rlim_max: mb << 20,
    };
    // SAFETY: setrlimit with a valid struct.
    if unsafe { libc::setrlimit(libc::RLIMIT_AS, &lim) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// A scratch directory for targets that read files (tmpfs when there is one).
pub fn scratch_dir() -> PathBuf {
    let shm = Path::new("/dev/shm");
    let base = if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    base.join(format!("mast-fuzz-{}", std::process::id()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CI pass: every target, a few thousand inputs each, no panic.
    /// (`scripts/fuzz` runs a million per target.)
    #[test]
    fn a_short_pass_over_every_decoder_finds_no_panic() {
        let opts = Options {
            inputs: 2_000,
            seed: 7,
            ..Options::default()
        };
        let all = targets().expect("the seeds load");
        assert!(all.len() >= 12, "{} targets", all.len());
        let mut failures = Vec::new();
        for t in &all {
            let r = run(t, &opts);
            assert_eq!(r.inputs, opts.inputs);
            // Each target's mutants reach past the parser: some valid, most not.
            assert!(r.rejected > 0, "{}: every mutant accepted?", t.name);
            if !r.panics.is_empty() {
                failures.push(format!(
                    "{}: {:?}",
                    t.name,
                    &r.panics[..r.panics.len().min(3)]
                ));
            }
        }
        assert!(failures.is_empty(), "panics: {failures:#?}");
    }

    #[test]
    fn an_input_depends_only_on_the_seed_and_its_index() {
        let all = targets().unwrap();
        let t = &all[0];
        assert_eq!(t.input(3, 41), t.input(3, 41));
        assert_ne!(t.input(3, 41), t.input(3, 42));
        assert_ne!(t.input(3, 41), t.input(4, 41));
    }
}
