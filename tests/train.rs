//! `mast train` for real: every service as a local process, PPO updates
//! over the bus, models hot-swapped into the policy, checkpoints resumed;
//! and the learning check: on the tiny task (configs/tiny.toml) a trained
//! agent succeeds clearly more often than the random baseline, scored by
//! `mast eval` on held-out episodes.

mod common;

use std::path::Path;
use std::process::{Command, Output};

fn mast(args: &[&str]) -> Output {
    for s in ["mast-sim", "mast-mapper", "mast-policy", "mast-trainer"] {
        common::binary(s);
    }
    Command::new(env!("CARGO_BIN_EXE_mast"))
        .args(args)
        .output()
        .expect("mast runs")
}

fn metrics(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .expect("metrics.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect()
}

fn router() -> String {
    format!("tcp/127.0.0.1:{}", common::free_port())
}

#[test]
fn train_updates_publishes_checkpoints_and_resumes() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("run");
    let d = dir.to_str().unwrap();
    let r = router();
    // MaAST (map input, exploration reward: the mapper runs), 2 envs × 16
    // steps per update, 3 updates.
    let base = [
        "train",
        "--variant",
        "mast",
        "--envs",
        "2",
        "--config",
        "configs/tiny.toml",
        "--set",
        "ppo.rollout_length=16",
        // The schedule under test below (the cpu preset's default is constant).
        "--set",
        "ppo.lr_decay=true",
        "--namespace",
        "e2e/train",
        "--out",
        d,
        "--router",
        &r,
    ];
    let o = mast(&[&base[..], &["--steps", "96"]].concat());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "mast train failed: {stderr}");
    assert!(stderr.contains("[mapper] "), "map variants run the mapper");
    // A clean run and shutdown: no ERROR line from any service.
    assert_eq!(common::error_lines(&stderr), Vec::<&str>::new(), "{stderr}");
    let m = metrics(&dir);
    assert_eq!(m.len(), 3, "{m:?}");
    for (i, line) in m.iter().enumerate() {
        assert_eq!(line["update"], i as u64 + 1);
        assert_eq!(line["env_steps"], 32 * (i as u64 + 1));
        for k in ["policy_loss", "value_loss", "entropy", "learning_rate"] {
            assert!(line[k].as_f64().is_some_and(f64::is_finite), "{k}: {line}");
        }
    }
    // The linear decay reaches 0 at the budget: 3 updates, lr ∝ 1, 2/3, 1/3.
    let lr0 = m[0]["learning_rate"].as_f64().unwrap();
    assert!((m[2]["learning_rate"].as_f64().unwrap() - lr0 / 3.0).abs() < 1e-12);
    // The policy swapped in every published version.
    assert!(stderr.contains("now serving weights version 3"), "{stderr}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let ckpts = dir.join("checkpoints");
    let latest = std::fs::read_to_string(ckpts.join("latest")).unwrap();
    assert_eq!(latest.trim(), "update-000003");
    let model = ckpts.join("update-000003/model.onnx");
    assert!(stdout.contains(&model.display().to_string()), "{stdout}");
    // The learning curves, drawn at the end (where a font is installed).
    let curves = dir.join("curves.png");
    assert!(
        stdout.contains(&format!("curves: {}", curves.display()))
            || stdout.contains("curves: none (no TrueType font"),
        "{stdout}"
    );
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ckpts.join("update-000003/state.json")).unwrap())
            .unwrap();
    assert_eq!(state["updates"], 3);
    assert_eq!(state["env_steps"], 96);
    // The trained model is a valid MaAST model and not the initial one.
    let session = mast_policy::runtime::PolicySession::new(&std::fs::read(&model).unwrap(), 1)
        .expect("ort loads the trained model");
    assert_eq!(session.interface.map, Some((42, 8)));
    let initial = mast_model::export(
        &mast_model::ModelConfig::preset(mast_model::Variant::Mast, mast_model::Preset::Cpu),
        &mut mast_model::SeededInit::new(0),
    )
    .unwrap()
    .bytes;
    assert_ne!(std::fs::read(&model).unwrap(), initial);

    // Resume with a larger budget: one more update, counters carried on.
    let o = mast(&[&base[..], &["--steps", "128", "--resume", d]].concat());
    assert!(
        o.status.success(),
        "resume failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let m = metrics(&dir);
    assert_eq!(m.len(), 4);
    assert_eq!(m[3]["update"], 4);
    assert_eq!(m[3]["env_steps"], 128);
    assert_eq!(
        std::fs::read_to_string(ckpts.join("latest"))
            .unwrap()
            .trim(),
        "update-000004"
    );
}

/// The pid of `mast train`'s child running `exe` (`mast-sim`, …), if any.
fn child_running(parent: u32, exe: &str) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: u32 = e.file_name().to_str()?.parse().ok()?;
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        let ppid: u32 = stat[stat.rfind(')')? + 2..]
            .split_whitespace()
            .nth(1)?
            .parse()
            .ok()?;
        let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
        let argv0 = cmd.split(|&b| b == 0).next()?;
        (ppid == parent && String::from_utf8_lossy(argv0).ends_with(exe)).then_some(pid)
    })
}

/// `mast train --respawn`: the sim and then the trainer are SIGKILLed
/// mid-run; each is started again (the trainer from the run's newest
/// checkpoint) and the run spends its whole budget.
#[test]
fn respawn_restarts_killed_services_and_the_run_finishes() {
    for s in ["mast-sim", "mast-policy", "mast-trainer"] {
        common::binary(s);
    }
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("run");
    let r = router();
    let train = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args([
            "train",
            "--variant",
            "rgbd",
            "--envs",
            "2",
            "--steps",
            "1600",
        ])
        .args([
            "--config",
            "configs/tiny.toml",
            "--set",
            "ppo.rollout_length=16",
        ])
        .args(["--namespace", "e2e/respawn", "--router", &r, "--respawn"])
        .arg("--out")
        .arg(&dir)
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("mast runs");
    let updates = |dir: &Path| {
        std::fs::read_to_string(dir.join("metrics.jsonl"))
            .map(|s| s.lines().count())
            .unwrap_or(0)
    };
    let kill_after = |update: usize, exe: &str| {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
        while updates(&dir) < update {
            assert!(std::time::Instant::now() < deadline, "no update {update}");
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        let pid = child_running(train.id(), exe).unwrap_or_else(|| panic!("no {exe} running"));
        // SAFETY: kill(2) of a pid of this test's child's child.
        unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
    };
    kill_after(2, "mast-sim");
    kill_after(6, "mast-trainer");
    let o = train.wait_with_output().expect("mast train ends");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("sim exited (signal: 9 (SIGKILL)); respawned it"),
        "{stderr}"
    );
    assert!(
        stderr.contains("trainer exited (signal: 9 (SIGKILL)); respawned it (pid")
            && stderr.contains("resuming from its newest checkpoint"),
        "{stderr}"
    );
    assert!(stderr.contains("resumed from"), "{stderr}");
    // 1600 steps of 2 envs × 16: 50 updates, the last at the budget; the
    // resumed trainer numbers on from its checkpoint.
    let m = metrics(&dir);
    let last = m.last().expect("updates");
    assert_eq!(last["update"], 50, "{m:?}");
    assert_eq!(last["env_steps"], 1600, "{m:?}");
}

/// `mast train --sync`: every model serves exactly one rollout, so a run
/// does not depend on timing. Two MaAST runs with the same seeds (sim,
/// mapper, policy, trainer as separate processes each time) must train the
/// same weights, bit for bit, and have the same losses at every update.
/// The second runs on a secured bus (`--certs`: mutual TLS over QUIC, access control
/// by certificate), so this also shows that securing the bus changes
/// nothing the learner sees.
#[test]
fn synchronous_training_runs_reproduce_bit_for_bit_on_a_plain_and_a_secured_bus() {
    let out = tempfile::tempdir().unwrap();
    let certs = out.path().join("certs");
    let made = mast(&["certs", "--out", certs.to_str().unwrap()]);
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let run = |name: &str, certs: Option<&Path>| {
        let dir = out.path().join(name);
        let router = match certs {
            Some(_) => format!("quic/127.0.0.1:{}", common::free_port()),
            None => router(),
        };
        let mut secured = Vec::new();
        if let Some(c) = certs {
            secured = vec!["--certs".to_string(), c.display().to_string()];
        }
        let secured: Vec<&str> = secured.iter().map(String::as_str).collect();
        let o = mast(
            &[
                &[
                    "train",
                    "--sync",
                    "--variant",
                    "mast",
                    "--envs",
                    "2",
                    "--steps",
                    "96",
                    "--config",
                    "configs/tiny.toml",
                    "--set",
                    "ppo.rollout_length=16",
                    "--set",
                    "trainer.keep_models_every=1",
                    "--namespace",
                    &format!("e2e/sync-{name}"),
                    "--out",
                    dir.to_str().unwrap(),
                    "--router",
                    &router,
                ][..],
                &secured,
            ]
            .concat(),
        );
        let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "mast train --sync failed: {stderr}");
        if certs.is_some() {
            assert!(
                stderr.contains("mutual TLS"),
                "the router is secured: {stderr}"
            );
        }
        assert!(stderr.contains("synchronous weights"), "{stderr}");
        let models: Vec<Vec<u8>> = (1..=3)
            .map(|u| {
                std::fs::read(dir.join(format!("models/update-{u:06}.onnx")))
                    .expect("a model per update")
            })
            .collect();
        (metrics(&dir), models)
    };
    let (m1, models1) = run("a", None);
    let (m2, models2) = run("b", Some(&certs));
    assert_eq!(m1.len(), 3);
    assert_eq!(m2.len(), 3);
    for (a, b) in m1.iter().zip(&m2) {
        for k in [
            "policy_loss",
            "value_loss",
            "entropy",
            "approx_kl",
            "clip_fraction",
            "grad_norm",
            "explained_variance",
        ] {
            assert_eq!(
                a[k], b[k],
                "update {}: {k} differs between the runs",
                a["update"]
            );
        }
    }
    for (u, (a, b)) in models1.iter().zip(&models2).enumerate() {
        assert!(
            a == b,
            "the models of update {} differ between the runs",
            u + 1
        );
    }
    assert_ne!(models1[0], models1[2], "the weights did change");
}

#[test]
fn bad_train_arguments_stop_before_anything_starts() {
    let o = mast(&["train", "--variant", "maast"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("rgbd-occ-att"));
    let o = mast(&[
        "train",
        "--resume",
        "/nonexistent/run",
        "--router",
        &router(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume /nonexistent/run"));
    let o = mast(&["train", "--steps", "0", "--router", &router()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--steps must be positive"));
    let o = mast(&["train", "--sync", "--workers", "2", "--router", &router()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--sync takes one worker group"));
}

/// `mast train --workers 2`: two sims of 2 envs claim disjoint ids, two
/// policies share them, and the trainer learns from all 4 envs per update.
#[test]
fn worker_groups_share_the_envs_and_the_trainer_learns_from_all() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("run");
    let d = dir.to_str().unwrap();
    let r = router();
    let o = mast(&[
        "train",
        "--variant",
        "rgbd",
        "--envs",
        "2",
        "--workers",
        "2",
        "--steps",
        "640",
        "--config",
        "configs/tiny.toml",
        "--namespace",
        "e2e/train-workers",
        "--out",
        d,
        "--router",
        &r,
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("on 4 envs (2 worker groups of 2)"), "{err}");
    let m = metrics(&dir);
    let steps: Vec<u64> = m.iter().map(|l| l["env_steps"].as_u64().unwrap()).collect();
    // T = 32 (configs/tiny.toml): an update of all 4 envs learns 128 steps.
    let last = steps.len() - 1;
    assert!(last >= 1, "{steps:?}");
    assert_eq!(steps[last] - steps[last - 1], 128, "{steps:?}");
    assert!(steps[last] >= 640, "{steps:?}");
    // Two sims and two policies ran: the CPU line counts them under one name.
    assert!(err.contains("CPU-ms per env step: sim"), "{err}");
}

/// `mast train` bounds the policy's lead by the rollout length the trainer
/// binary prints for the run's settings: its preset's default, under the
/// config file's and the `--set`s'; a configuration the trainer refuses
/// stops the run with the trainer's message. And the paper preset is the
/// paper's PPO, as `mast-trainer print-config` shows it.
#[test]
fn the_launcher_reads_the_rollout_length_the_trainer_will_use() {
    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        train: mast::train::TrainArgs,
    }
    let args = |extra: &[&str]| {
        <Cli as clap::Parser>::parse_from(std::iter::once("train").chain(extra.iter().copied()))
            .train
    };
    let trainer = common::binary("mast-trainer");
    let run = |extra: &[&str]| mast::train::run_description(&args(extra), &[]).unwrap();
    let length = |extra: &[&str]| mast::train::trainer_rollout_length(&trainer, &run(extra));
    assert_eq!(length(&[]).unwrap(), 64, "the cpu preset's default");
    assert_eq!(length(&["--preset", "paper"]).unwrap(), 256);
    let paper_32 = ["--preset", "paper", "--set", "ppo.rollout_length=32"];
    assert_eq!(length(&paper_32).unwrap(), 32);
    let tiny = ["--preset", "paper", "--config", "configs/tiny.toml"];
    assert_eq!(length(&tiny).unwrap(), 32, "the file's [ppo] wins");
    let err = length(&["--set", "ppo.minibatches=3"])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("refuses") && err.contains("ppo.minibatches (3)"),
        "{err}"
    );
    let err = length(&["--set", "ppo.rollout_lenght=8"])
        .unwrap_err()
        .to_string();
    assert!(err.contains("rollout_lenght"), "{err}");
    let err =
        mast::train::trainer_rollout_length(Path::new("/nonexistent/mast-trainer"), &run(&[]))
            .unwrap_err()
            .to_string();
    assert!(
        err.contains("cannot run /nonexistent/mast-trainer"),
        "{err}"
    );

    let print = |set: &[&str]| {
        let o = Command::new(&trainer)
            .args(set.iter().flat_map(|s| ["--set", s]))
            .arg("print-config")
            .output()
            .expect("mast-trainer runs");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        let ppo = text.split("\n[ppo]\n").nth(1).expect("a [ppo] section");
        let ppo = ppo.split("\n[").next().unwrap_or_default().to_string();
        ppo.lines().map(str::to_string).collect::<Vec<_>>()
    };
    let paper = print(&["trainer.preset=\"paper\""]);
    for want in [
        "rollout_length = 256",
        "epochs = 4",
        "learning_rate = 0.0001",
        "lr_decay = true",
    ] {
        assert!(
            paper.iter().any(|l| l == want),
            "{want} missing from {paper:?}"
        );
    }
    let three = print(&["trainer.preset=\"paper\"", "ppo.epochs=3"]);
    assert!(three.iter().any(|l| l == "epochs = 3"), "{three:?}");
    assert!(three.iter().any(|l| l == "lr_decay = true"), "{three:?}");
    let cpu = print(&[]);
    assert!(cpu.iter().any(|l| l == "epochs = 2"), "{cpu:?}");
    assert!(cpu.iter().any(|l| l == "lr_decay = false"), "{cpu:?}");
}

/// The learning check, in CI: rgbd on the tiny task for 24 000 env steps
/// (about two minutes on 2 cores), then the `mast eval` line that `mast
/// train` printed, scoring the final model against the random agent on the
/// same held-out episodes. Asserts on success, never on time.
#[test]
fn the_trained_agent_beats_the_random_baseline_on_the_tiny_task() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("run");
    let d = dir.to_str().unwrap();
    let o = mast(&[
        "train",
        "--variant",
        "rgbd",
        "--steps",
        "24000",
        "--envs",
        "4",
        "--config",
        "configs/tiny.toml",
        "--namespace",
        "e2e/learn",
        "--out",
        d,
        "--router",
        &router(),
    ]);
    assert!(
        o.status.success(),
        "training failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let model = dir.join("checkpoints/update-000188/model.onnx");
    assert!(
        model.is_file(),
        "24000 / (4 envs × configs/tiny.toml's 32 steps) → 188 updates (the last one rounds up)"
    );
    // Scored by the command `mast train` printed, run as printed (plus the
    // rows, episodes and output file of this check) in a shell.
    let stdout = String::from_utf8_lossy(&o.stdout);
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("evaluate: "))
        .unwrap_or_else(|| panic!("an evaluate: line in {stdout}"));
    let json = out.path().join("eval.json");
    let o = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "{line} --agents model,random --episodes 40 --seeds 1 --envs 4 --json '{}'",
            json.display()
        ))
        .output()
        .expect("sh runs");
    assert!(
        o.status.success(),
        "the printed evaluate line failed: {line}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let success = |agent: &str| -> f64 {
        v["rows"]
            .as_array()
            .and_then(|rows| rows.iter().find(|r| r["agent"] == agent))
            .and_then(|r| r["success"]["mean"].as_f64())
            .unwrap_or_else(|| panic!("no {agent} row in {v}"))
    };
    // The tiny task's episodes, not the full task's: goals 0.5–1.5 m away.
    for run in v["rows"][0]["runs"].as_array().unwrap() {
        for e in run["episodes"].as_array().unwrap() {
            let g = e["geodesic_distance"].as_f64().unwrap();
            assert!((0.5..=1.5 + 1e-3).contains(&g), "a tiny-task episode: {e}");
        }
    }
    let (trained, random) = (success("model"), success("random"));
    eprintln!("tiny task, 40 val episodes: trained success {trained:.2}, random {random:.2}");
    assert!(
        trained >= random + 0.25,
        "trained {trained:.2} is not clearly above random {random:.2}"
    );
}

/// `scripts/experiment` (sweeps, throughput rounds, the ablation) reads
/// what a real `mast train` prints: one throughput run of 256 steps leaves
/// one row with its env steps and every service's CPU per env step, and a
/// second call finds it done and trains nothing.
#[test]
fn the_experiment_runner_records_a_real_runs_figures_and_goes_on_where_it_stopped() {
    for s in ["mast-sim", "mast-mapper", "mast-policy", "mast-trainer"] {
        common::binary(s);
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = tempfile::tempdir().unwrap();
    let extra = format!("--router {} --envs 2", router());
    let label = format!("main={}", env!("CARGO_BIN_EXE_mast"));
    let throughput = || {
        Command::new("python3")
            .arg(repo.join("scripts/experiment"))
            .args([
                "throughput",
                out.path().to_str().unwrap(),
                "256",
                "rgbd",
                "1",
            ])
            .arg(&label)
            .env("THROUGHPUT_ARGS", &extra)
            .output()
            .expect("python3 runs")
    };
    let o = throughput();
    let stderr = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "the runner failed: {stderr}");
    let rows = || -> Vec<serde_json::Value> {
        std::fs::read_to_string(out.path().join("results.jsonl"))
            .expect("results.jsonl")
            .lines()
            .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
            .collect()
    };
    let r = rows();
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!(r[0]["label"], "main");
    assert_eq!(r[0]["variant"], "rgbd");
    assert!(r[0]["env_steps"].as_u64().unwrap() >= 256, "{}", r[0]);
    for service in ["sim", "policy", "trainer", "launcher"] {
        let ms = r[0][format!("ms_{service}")].as_f64();
        assert!(
            ms.is_some_and(|ms| ms > 0.0),
            "{service}'s CPU per step: {}",
            r[0]
        );
    }
    let busy = r[0]["cores_busy"].as_f64().unwrap();
    assert!(busy > 0.0 && busy <= 1.0, "{}", r[0]);
    let o = throughput();
    assert!(o.status.success());
    assert!(
        !String::from_utf8_lossy(&o.stderr).contains("round 1, rgbd, main"),
        "a done run ran again: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(rows().len(), 1);
}

/// The runner's own tests, against a stand-in `mast`: the order of a plan,
/// resumption after a stop (a torn last row included), failed runs, the
/// rows of older results.tsv files.
#[test]
fn the_experiment_runners_unit_tests_pass() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new("python3")
        .args(["-m", "unittest", "discover", "-s"])
        .arg(repo.join("scripts/experiment"))
        .args(["-p", "test_*.py"])
        .output()
        .expect("python3 runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}
