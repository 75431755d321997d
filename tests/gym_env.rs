//! The Gymnasium environment (`python/mast_gym`) against the real
//! services: `python/tests/gym_checks.py` runs each check in the project's
//! venv (`common::python()`, with gymnasium from scripts/python-env) with
//! the package on `PYTHONPATH` and this build's binaries as
//! `MAST_BIN_DIR`. Each env it makes starts its own router and sim (and
//! mapper) on free loopback ports, with configs/tiny.toml and a 64×64
//! camera; the join check starts `mast up --without policy` and joins it.
//!
//! The checks run one at a time (a lock): each brings processes up and
//! down, and on 2 cores running them side by side only makes each slower.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A liveness guard for one check, never a performance bound.
const LIMIT: Duration = Duration::from_secs(300);

/// Runs `gym_checks.py NAME` and panics with its output unless it passes.
fn gym_check(name: &str) {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    for bin in ["mast-sim", "mast-mapper"] {
        common::binary(bin);
    }
    let bin_dir: PathBuf = Path::new(env!("CARGO_BIN_EXE_mast"))
        .parent()
        .expect("the binaries' directory")
        .to_path_buf();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let logs = tempfile::tempdir().unwrap();
    let out_path = logs.path().join("output");
    // Output into a file: a child polled with try_wait must never block on
    // a full pipe.
    let out = std::fs::File::create(&out_path).unwrap();
    let mut child = common::Service {
        child: Command::new(common::python())
            .arg(repo.join("python/tests/gym_checks.py"))
            .arg(name)
            .current_dir(repo)
            .env("PYTHONPATH", repo.join("python"))
            .env("MAST_BIN_DIR", &bin_dir)
            .env("PYTHONUNBUFFERED", "1")
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .expect("the venv's Python starts"),
    };
    let deadline = Instant::now() + LIMIT;
    let status = loop {
        if let Some(status) = child.child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            // SIGTERM first: the checks' services stop with it (their
            // parent-death signal), then the drop kills what is left.
            child.terminate(Duration::from_secs(10));
            let out = std::fs::read_to_string(&out_path).unwrap_or_default();
            panic!("gym check {name} did not finish within {LIMIT:?}:\n{out}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = std::fs::read_to_string(&out_path).unwrap_or_default();
    assert!(
        status.success() && out.lines().any(|l| l.starts_with(&format!("ok {name}"))),
        "gym check {name} failed ({status}):\n{out}"
    );
}

/// Binary missing, no router answering, a sim that exits at start, and
/// actions outside Discrete(4): each a clear Python exception.
#[test]
fn bad_input_raises_clear_errors() {
    gym_check("errors");
}

/// `gymnasium.utils.env_checker.check_env` passes on `mast/PointNav-v1`.
#[test]
fn gymnasiums_env_checker_passes() {
    gym_check("check_env");
}

/// The same seed and actions give identical observations and rewards, in
/// the same env and in a new one; another seed starts elsewhere.
#[test]
fn a_seeded_episode_reproduces() {
    gym_check("seeded_episode_reproduces");
}

/// The vector env steps every env of one sim, autoresets each on the
/// next step after its end (Gymnasium's next-step mode), and its
/// sub-env `i` starts as a single env seeded `seed + i` does.
#[test]
fn the_vector_env_steps_all_envs_and_autoresets() {
    gym_check("vector_env");
}

/// The goal follower on the tiny task succeeds on some episodes, and the
/// final step's info carries the sim's metrics.
#[test]
fn the_final_steps_info_carries_the_metrics() {
    gym_check("goal_follower_metrics");
}

/// The Python env's reward is the sum of every term the message carries
/// (RewardTerms::total's order), so a new term counts without a change.
#[test]
fn the_reward_sums_every_term_the_sim_sends() {
    gym_check("reward_sums_every_term");
}

/// With `maps=True` the mapper's egocentric maps join the observation.
#[test]
fn maps_join_the_observation() {
    gym_check("maps");
}

/// `connect=` joins a running system's sim and mapper (`mast up
/// --without policy`) instead of starting one.
#[test]
fn it_joins_a_running_system() {
    gym_check("join_running_system");
}
