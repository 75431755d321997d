//! `mast-fuzz`: runs the fuzzer (see the library docs) over every target, or
//! the ones named, and prints a table of what each decoder did; exits 1 if
//! any input panicked. `scripts/fuzz` runs a million inputs per target, each
//! target in its own process so that its peak memory is its own.

use clap::Parser;
use std::process::ExitCode;
use std::time::Duration;

#[global_allocator]
static ALLOC: mast_fuzz::NamingAllocator = mast_fuzz::NamingAllocator;

#[derive(Parser)]
#[command(
    name = "mast-fuzz",
    about = "Mutation fuzzing of every decoder a peer or a file reaches"
)]
struct Cli {
    /// Targets to run (default: all); `--list` names them.
    #[arg(long = "target", value_name = "NAME")]
    targets: Vec<String>,
    /// Inputs per target.
    #[arg(long, default_value_t = 100_000)]
    inputs: u64,
    /// The run's seed: input I of a run is a function of (seed, I).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A call longer than this (ms) is a hang: the run aborts and names it.
    #[arg(long, default_value_t = 1000)]
    hang_ms: u64,
    /// Address-space limit (MiB): an allocation beyond it fails and names its input.
    #[arg(long, default_value_t = 4096)]
    memory_mb: u64,
    /// Where panicking inputs are saved.
    #[arg(long, default_value = "runs/fuzz-crashes")]
    crashes: std::path::PathBuf,
    /// Write input I (of --seed, for the one --target) to --out and decode it once.
    #[arg(long, value_name = "I", requires = "out")]
    replay: Option<u64>,
    #[arg(long, value_name = "FILE")]
    out: Option<std::path::PathBuf>,
    /// List the targets and exit.
    #[arg(long)]
    list: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let all = match mast_fuzz::targets() {
        Ok(t) => t,
        Err(e) => {
            eprintln!("mast-fuzz: cannot load the seeds: {e}");
            return ExitCode::from(2);
        }
    };
    if cli.list {
        for t in &all {
            println!("{} ({} seeds)", t.name, t.seeds.len());
        }
        return ExitCode::SUCCESS;
    }
    for name in &cli.targets {
        if !all.iter().any(|t| t.name == name) {
            let known: Vec<&str> = all.iter().map(|t| t.name).collect();
            eprintln!(
                "mast-fuzz: --target {name}: unknown (known: {})",
                known.join(", ")
            );
            return ExitCode::from(2);
        }
    }
    let chosen: Vec<&mast_fuzz::Target> = all
        .iter()
        .filter(|t| cli.targets.is_empty() || cli.targets.iter().any(|n| n == t.name))
        .collect();
    if let (Some(i), Some(out)) = (cli.replay, &cli.out) {
        let [t] = chosen[..] else {
            eprintln!("mast-fuzz: --replay needs exactly one --target");
            return ExitCode::from(2);
        };
        let input = t.input(cli.seed, i);
        if let Err(e) = std::fs::write(out, &input) {
            eprintln!("mast-fuzz: {}: {e}", out.display());
            return ExitCode::from(2);
        }
        println!(
            "{}: input {i} of seed {} ({} bytes) in {}",
            t.name,
            cli.seed,
            input.len(),
            out.display()
        );
        let ok = (t.decode)(&input);
        println!("{}: {}", t.name, if ok { "accepted" } else { "refused" });
        return ExitCode::SUCCESS;
    }
    if let Err(e) = mast_fuzz::limit_memory(cli.memory_mb) {
        eprintln!(
            "mast-fuzz: cannot limit memory to {} MiB: {e}",
            cli.memory_mb
        );
    }
    let opts = mast_fuzz::Options {
        inputs: cli.inputs,
        seed: cli.seed,
        hang_limit: Duration::from_millis(cli.hang_ms),
        crash_dir: Some(cli.crashes.clone()),
        progress_every: Some(Duration::from_secs(30)),
    };
    println!("| target | inputs | accepted | refused | panics | slowest ms (input) | inputs/s | peak RSS MiB |");
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    let mut panics = 0;
    for t in chosen {
        let r = mast_fuzz::run(t, &opts);
        panics += r.panics.len();
        println!(
            "| {} | {} | {} | {} | {} | {:.2} ({}) | {:.0} | {} |",
            r.target,
            r.inputs,
            r.accepted,
            r.rejected,
            r.panics.len(),
            r.slowest.as_secs_f64() * 1e3,
            r.slowest_input,
            r.inputs as f64 / r.elapsed.as_secs_f64(),
            mast_fuzz::peak_rss_kb().map_or("?".into(), |k| format!("{:.0}", k as f64 / 1024.0)),
        );
        for (i, msg) in r.panics.iter().take(5) {
            eprintln!("mast-fuzz: {}: input {i} panicked: {msg}", r.target);
        }
    }
    let _ = std::fs::remove_dir_all(mast_fuzz::scratch_dir());
    if panics > 0 {
        eprintln!(
            "mast-fuzz: {panics} panicking inputs, saved in {}",
            cli.crashes.display()
        );
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
