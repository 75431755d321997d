//! The system as containers (compose.yaml, docker/), and the router's access
//! control (docker/zenoh-acl.json5).
//!
//! - `compose_up_swap_policy_for_oracle`: builds the images from this build's
//!   binaries with docker/build (no registry), brings up router, sim,
//!   mapper, policy and recorder under a project name of its own, watches
//!   the sim's episodes from the host through the router's published port,
//!   swaps the policy for the oracle (`stop policy`, `up -d oracle`), checks
//!   that episodes go on and now succeed (mean SPL > 0.9), reads the
//!   recorder's file, and tears everything down (`down -v`), on failure too.
//!   `#[ignore]`d: `scripts/test` runs these tests (`--ignored`) when
//!   `MAST_SYSTEM_TESTS=1`, which `.ci/run` sets wherever Docker is
//!   present, and then a missing compose tool or base image fails them.
//! - `compose_kill_and_restart_each_service`: the whole system up (trainer
//!   and recorder included), then the policy, the mapper, the sim, the
//!   trainer and the recorder each killed inside their container: the
//!   restart policies bring them back, the others say they wait, the run
//!   goes on, the trainer resumes from its last checkpoint and the
//!   recorder's killed file keeps what it wrote. Ignored like the above.
//! - `compose_scaled_replicas_share_the_envs_and_survive_a_kill_of_each`:
//!   `up -d --scale sim=3 --scale mapper=3 --scale policy=3` with
//!   compose.yaml as it is: 6 env ids from 3 sims, each observation
//!   answered once, the trainer learning from all 6, and one replica of
//!   each killed in turn with every env going on. Ignored like the above.
//! - `compose_secured_bus_trains_and_refuses_intruders`: the system under
//!   docker/compose.tls.yaml (mutual TLS, access control by certificate,
//!   docs/security.md) trains, and intruders from the host are refused.
//!   Ignored like the above.
//! - `acl_only_the_sim_publishes_observations_and_the_trainer_weights`: a
//!   router loading docker/zenoh-acl.json5, a sim with the sim's Zenoh id and
//!   an intruding second sim without it (both the real binary), and sessions
//!   standing in for the trainer and a foreign publisher: only the owners'
//!   observations and weights get through, everything else does.

mod common;

use common::{binary, free_port, Service};
use mast_bus::config::Mode;
use mast_bus::{BusConfig, TlsConfig};
use mast_msgs::{decode, EpisodeEnd, Keys, Observation, Status};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Whether `cmd args` runs and exits 0.
fn works(cmd: &str, args: &[&str]) -> bool {
    Command::new(cmd)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The compose tool: `docker compose` (the plugin) or `docker-compose`, or
/// why the test cannot run.
fn compose_tool() -> Result<Vec<String>, String> {
    if !works("docker", &["info"]) {
        return Err("no docker (or its daemon is not reachable: `docker info` fails)".into());
    }
    let tool = if works("docker", &["compose", "version"]) {
        vec!["docker".to_string(), "compose".to_string()]
    } else if works("docker-compose", &["version"]) {
        vec!["docker-compose".to_string()]
    } else {
        return Err("neither `docker compose` nor `docker-compose` is installed".into());
    };
    // docker/build's base: MAST_BASE, debian:bookworm-slim if present, else
    // mast-base:bookworm, which docker/base-image makes with debootstrap.
    let has = |image: &str| works("docker", &["image", "inspect", image]);
    let can_debootstrap = works("sh", &["-c", "command -v debootstrap && [ $(id -u) = 0 ]"]);
    if std::env::var_os("MAST_BASE").is_none()
        && !has("debian:bookworm-slim")
        && !has("mast-base:bookworm")
        && !can_debootstrap
    {
        return Err(
            "no base image: set MAST_BASE (e.g. debian:bookworm-slim), pull \
                    debian:bookworm-slim, or run docker/base-image (debootstrap, root)"
                .into(),
        );
    }
    Ok(tool)
}

/// A compose project, taken down with its volumes when dropped.
struct Project {
    tool: Vec<String>,
    name: String,
    env: Vec<(String, String)>,
    /// Compose files applied over compose.yaml (`-f`), in order.
    overlays: Vec<PathBuf>,
}

/// A multi-threaded runtime for a test's bus clients.
fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

impl Project {
    /// The host port that the router's 7447 (`"tcp"` or `"udp"`) is
    /// published on.
    fn router_port(&self, protocol: &str) -> String {
        let at = self.stdout(&["port", "--protocol", protocol, "router", "7447"]);
        at.rsplit(':').next().expect("HOST:PORT").to_string()
    }

    /// A project of a fresh name with these environment settings and overlays.
    fn new(tool: Vec<String>, env: &[(&str, String)], overlays: Vec<PathBuf>) -> Project {
        Project {
            tool,
            name: project_name(),
            env: env
                .iter()
                .map(|(k, v)| (k.to_string(), v.clone()))
                .collect(),
            overlays,
        }
    }

    fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(&self.tool[0]);
        c.args(&self.tool[1..])
            .arg("-f")
            .arg(repo().join("compose.yaml"));
        for o in &self.overlays {
            c.arg("-f").arg(o);
        }
        c.args(["-p", &self.name])
            .args(args)
            .envs(self.env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::null());
        c
    }

    /// Runs `compose args`, panicking with its output unless it succeeds.
    fn run(&self, args: &[&str]) -> Output {
        let out = self
            .command(args)
            .output()
            .unwrap_or_else(|e| panic!("cannot run {:?}: {e}", self.tool));
        assert!(
            out.status.success(),
            "compose {args:?} failed: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }

    fn stdout(&self, args: &[&str]) -> String {
        String::from_utf8_lossy(&self.run(args).stdout)
            .trim()
            .to_string()
    }
}

impl Drop for Project {
    fn drop(&mut self) {
        if std::thread::panicking() {
            if let Ok(out) = self
                .command(&["logs", "--no-color", "--tail", "40"])
                .output()
            {
                eprintln!(
                    "--- compose logs (last 40 lines per service) ---\n{}",
                    String::from_utf8_lossy(&out.stdout)
                );
            }
        }
        let _ = self
            .command(&["down", "-v", "--remove-orphans", "--timeout", "10"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
    }
}

/// A Zenoh client of the router at `endpoint`, as the services join it.
async fn client(endpoint: &str, zenoh_config: Option<PathBuf>) -> zenoh::Session {
    client_with(endpoint, zenoh_config, TlsConfig::default()).await
}

/// [`client`] with `[bus.tls]` settings.
async fn client_with(
    endpoint: &str,
    zenoh_config: Option<PathBuf>,
    tls: TlsConfig,
) -> zenoh::Session {
    let bus = BusConfig {
        mode: Mode::Client,
        connect: vec![endpoint.to_string()],
        listen: vec![],
        zenoh_config,
        tls,
        ..BusConfig::default()
    };
    mast_bus::open_session(&bus)
        .await
        .expect("a client session")
}

/// Episodes that end on `sub` within `limit`, until `want` of them pass `keep`.
async fn collect(
    sub: &common::Sub,
    want: usize,
    limit: Duration,
    mut keep: impl FnMut(&EpisodeEnd) -> bool,
) -> Vec<EpisodeEnd> {
    let start = Instant::now();
    let mut kept = Vec::new();
    while kept.len() < want {
        let left = limit.saturating_sub(start.elapsed());
        let sample = tokio::time::timeout(left, sub.recv_async())
            .await
            .unwrap_or_else(|_| {
                panic!(
                    "{} of {want} episodes within {} s",
                    kept.len(),
                    limit.as_secs()
                )
            })
            .expect("subscriber open");
        let end: EpisodeEnd = decode(&sample.payload().to_bytes()).expect("a valid EpisodeEnd");
        if keep(&end) {
            kept.push(end);
        }
    }
    kept
}

fn summary(eps: &[EpisodeEnd]) -> (f32, f32) {
    let n = eps.len().max(1) as f32;
    let success = eps.iter().filter(|e| e.metrics.success).count() as f32 / n;
    let spl = eps.iter().map(|e| e.metrics.spl).sum::<f32>() / n;
    (success, spl)
}

/// The task of the test: configs/tiny.toml's one house, short goals and 30°
/// turns (the oracle reads `[sim.task]` from the same mounted file), with
/// longer episodes; 2 envs of 64 px (set by compose.yaml's variables).
const TASK: &str = r#"
[sim]
houses = 1
action_timeout_ms = 1000

[sim.task]
min_geodesic = 0.5
max_geodesic = 1.5
min_ratio = 1.0
max_steps = 100
turn_deg = 30.0
"#;

/// The compose tests share images and the engine: one at a time.
static ENGINE: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The compose tool and the engine's lock; a missing Docker, compose tool
/// or base image fails the test with the reason. The tests are `#[ignore]`d
/// because they need all three: `scripts/test` runs them (`--ignored`) when
/// `MAST_SYSTEM_TESTS=1`, which `.ci/run` sets wherever Docker is present,
/// so a green CI there has run them.
fn compose_or_fail(test: &str) -> (Vec<String>, std::sync::MutexGuard<'static, ()>) {
    match compose_tool() {
        Ok(t) => (t, ENGINE.lock().unwrap_or_else(|e| e.into_inner())),
        Err(why) => panic!("{test} cannot run: {why}"),
    }
}

/// Builds the images from the binaries next to this test (docker/stage
/// copies them); with `trainer` also mast-trainer:local.
fn build_images(trainer: bool) {
    let bin_dir = binary("mast").parent().unwrap().to_path_buf();
    let mut cmd = Command::new(repo().join("docker/build"));
    if !trainer {
        cmd.arg("--no-trainer");
    }
    let build = cmd
        .env("MAST_BIN_DIR", &bin_dir)
        .env(
            "CARGO_TARGET_DIR",
            bin_dir.parent().expect("the target directory"),
        )
        .output()
        .expect("docker/build runs");
    assert!(
        build.status.success(),
        "docker/build failed:\n{}{}",
        String::from_utf8_lossy(&build.stdout),
        String::from_utf8_lossy(&build.stderr)
    );
    println!("{}", String::from_utf8_lossy(&build.stdout).trim());
}

/// A compose project name of this test run's own.
fn project_name() -> String {
    format!(
        "mast-test-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_millis()
            % 1_000_000
    )
}

/// The container id of `service`.
fn container(project: &Project, service: &str) -> String {
    project.stdout(&["ps", "-a", "-q", service])
}

/// `docker inspect --format FORMAT id`.
fn inspect(id: &str, format: &str) -> String {
    let out = Command::new("docker")
        .args(["inspect", "--format", format, id])
        .output()
        .expect("docker inspect runs");
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// The container ids of `service`, one per replica.
fn containers(project: &Project, service: &str) -> Vec<String> {
    container(project, service)
        .lines()
        .map(|l| l.trim().to_string())
        .filter(|l| !l.is_empty())
        .collect()
}

/// Waits (up to 90 s) until every container of each of `services` is healthy.
fn wait_healthy(project: &Project, services: &[&str]) {
    let deadline = Instant::now() + Duration::from_secs(90);
    for service in services {
        for id in containers(project, service) {
            wait_container_healthy(project, service, &id, deadline);
        }
    }
}

fn wait_container_healthy(project: &Project, service: &str, id: &str, deadline: Instant) {
    loop {
        let state = inspect(id, "{{.State.Health.Status}}");
        if state == "healthy" {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{service} ({id}) is {state:?}, not healthy: {}",
            project.stdout(&["logs", "--tail", "20", service])
        );
        std::thread::sleep(Duration::from_millis(500));
    }
}

#[test]
#[ignore = "needs Docker, a compose tool and a base image: scripts/test runs it with MAST_SYSTEM_TESTS=1"]
fn compose_up_swap_policy_for_oracle() {
    let (tool, _engine) = compose_or_fail("compose_up_swap_policy_for_oracle");
    let t0 = Instant::now();

    build_images(false);
    println!("images built in {:.1} s", t0.elapsed().as_secs_f32());

    let config = mounted_config(TASK);

    let env = [
        ("MAST_CONFIG_DIR", config.path().display().to_string()),
        ("MAST_CONFIG_FILE", "test.toml".to_string()),
        ("MAST_ENVS", "2".into()),
        ("MAST_IMAGE_SIZE", "64".into()),
        ("MAST_RUN_ID", "compose-test".into()),
        // A free host port for the router: the test watches through it.
        ("MAST_ROUTER_PUBLISH", "127.0.0.1:".into()),
        ("COMPOSE_PROFILES", "oracle".into()),
    ];
    let project = Project::new(tool, &env, vec![]);

    let t_up = Instant::now();
    project.run(&["up", "-d", "router", "sim", "mapper", "policy", "recorder"]);
    let up_s = t_up.elapsed().as_secs_f32();
    let port = project.router_port("tcp");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    println!("compose up: {up_s:.1} s; router published on {endpoint}");

    let rt = runtime();
    let keys = Keys::new("mast").unwrap();
    let session = rt.block_on(client(&endpoint, None));
    let episodes = rt
        .block_on(mast_bus::subscribe(&session, &keys.episode_end_all(), 4096))
        .unwrap();

    // The policy's seeded start model acts: episodes end (rarely well).
    let t_policy = Instant::now();
    let before = rt.block_on(collect(&episodes, 6, Duration::from_secs(120), |_| true));
    let (success, spl) = summary(&before);
    println!(
        "policy: {} episodes in {:.1} s, success {success:.2}, SPL {spl:.3}",
        before.len(),
        t_policy.elapsed().as_secs_f32()
    );

    // Their health checks (`mast health NAME` in each container) pass.
    wait_healthy(&project, &["sim", "mapper", "policy", "recorder"]);
    println!("sim, mapper, policy, recorder: healthy");

    // The swap. Episodes the policy had started end under the oracle: per
    // env, the first episode that ends after the policy stopped is skipped.
    let t_swap = Instant::now();
    project.run(&["stop", "policy"]);
    while episodes.try_recv().is_ok() {}
    project.run(&["up", "-d", "oracle"]);
    let swap_s = t_swap.elapsed().as_secs_f32();
    let ps = project.stdout(&["ps", "--services", "--filter", "status=running"]);
    assert!(
        ps.lines().any(|l| l == "oracle") && !ps.lines().any(|l| l == "policy"),
        "after the swap the oracle runs and the policy does not: {ps}"
    );
    let mut skipped = std::collections::BTreeSet::new();
    let after = rt.block_on(collect(&episodes, 10, Duration::from_secs(180), |e| {
        !skipped.insert(e.header.env_id)
    }));
    let (success, spl) = summary(&after);
    println!(
        "oracle: {} episodes in {:.1} s after the swap (stop + up took {swap_s:.1} s), success {success:.2}, SPL {spl:.3}",
        after.len(),
        t_swap.elapsed().as_secs_f32()
    );
    let envs: std::collections::BTreeSet<u32> = after.iter().map(|e| e.header.env_id).collect();
    assert_eq!(envs.len(), 2, "both envs go on after the swap: {envs:?}");
    assert!(
        spl > 0.9,
        "the oracle's mean SPL {spl} > 0.9 over {} episodes",
        after.len()
    );
    // The oracle's health check (its status heartbeat) passes too.
    wait_healthy(&project, &["oracle"]);
    rt.block_on(async {
        drop(episodes);
        let _ = session.close().await;
    });

    // The recorder's file: stop it (SIGTERM: it finishes the file), copy
    // it out of its volume, and find the episodes in it.
    project.run(&["stop", "recorder"]);
    let id = project.stdout(&["ps", "-a", "-q", "recorder"]);
    let out = tempfile::tempdir().unwrap();
    let copied = Command::new("docker")
        .args([
            "cp",
            &format!("{id}:/data/recordings"),
            &out.path().display().to_string(),
        ])
        .status()
        .expect("docker cp runs");
    assert!(copied.success(), "docker cp of the recordings");
    let files: Vec<PathBuf> = std::fs::read_dir(out.path().join("recordings"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "one recording: {files:?}");
    let rec = mast_recording::Recording::open(&files[0]).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        rec.truncated.is_none(),
        "the recording is complete: {:?}",
        rec.truncated
    );
    let recorded = rec
        .messages
        .iter()
        .filter(|m| m.topic.ends_with("/episode"))
        .count();
    assert!(
        recorded >= before.len() + after.len(),
        "the recording holds the episodes seen ({recorded} recorded)"
    );
    println!(
        "recorder: {} messages, {recorded} episode ends in {}",
        rec.messages.len(),
        files[0].file_name().unwrap().to_string_lossy()
    );

    let t_down = Instant::now();
    drop(project);
    println!(
        "compose down -v: {:.1} s; whole test {:.1} s",
        t_down.elapsed().as_secs_f32(),
        t0.elapsed().as_secs_f32()
    );
}

/// Kills the service's process inside its container (SIGKILL to
/// everything but the container's init: a crash, not `docker stop`), then
/// waits (up to 60 s) until the restart policy has it running again.
fn crash_and_wait_for_restart(project: &Project, service: &str) {
    crash_container_and_wait_for_restart(&container(project, service), service);
}

/// [`crash_and_wait_for_restart`] for one container, `id`, of `service`.
fn crash_container_and_wait_for_restart(id: &str, service: &str) {
    let restarts = inspect(id, "{{.RestartCount}}");
    let status = Command::new("docker")
        .args(["exec", id, "bash", "-c", "kill -9 -1"])
        .status()
        .expect("docker exec runs");
    // The exec'd shell may die with the rest (exit 137): either is fine.
    assert!(status.code().is_some(), "docker exec ran");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let (count, running) = (
            inspect(id, "{{.RestartCount}}"),
            inspect(id, "{{.State.Running}}"),
        );
        if count != restarts && running == "true" {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "{service} was not restarted (restart count {count}, running {running})"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Observation headers seen by a host client, in arrival order.
type Seen = std::sync::Arc<std::sync::Mutex<Vec<mast_msgs::Header>>>;

/// Waits (up to 120 s) until `n` new steps were taken after the first
/// `from` observations: distinct observations past an episode's first
/// step, less the one per env that a waiting sim re-sends.
fn steps_after(rt: &tokio::runtime::Runtime, seen: &Seen, from: usize, n: usize, what: &str) {
    let progress = || {
        seen.lock().unwrap()[from..]
            .iter()
            .filter(|h| h.step > 0)
            .collect::<std::collections::HashSet<_>>()
            .len()
            .saturating_sub(2)
    };
    rt.block_on(common::wait_for_progress(
        what,
        Duration::from_secs(120),
        n,
        progress,
    ));
}

/// The trainer's status counters, once they pass `ok` (within 180 s).
fn trainer_counters(
    rt: &tokio::runtime::Runtime,
    sub: &common::Sub,
    what: &str,
    ok: impl Fn(&std::collections::BTreeMap<String, u64>) -> bool,
) -> std::collections::BTreeMap<String, u64> {
    rt.block_on(common::trainer_counters(
        sub,
        what,
        Duration::from_secs(180),
        ok,
    ))
}

/// Kill and restart under compose: the whole system (router, sim, mapper,
/// MaAST policy, trainer, recorder) runs; the policy, the mapper, the sim,
/// the trainer and the recorder are each killed inside their container and
/// brought back by their restart policy. While one is down the others say
/// they wait; after each restart the run goes on; the trainer resumes from
/// its last checkpoint (its volume); the recorder starts a new file and the
/// killed one keeps what it had written.
#[test]
#[ignore = "needs Docker, a compose tool and a base image: scripts/test runs it with MAST_SYSTEM_TESTS=1"]
fn compose_kill_and_restart_each_service() {
    let (tool, _engine) = compose_or_fail("compose_kill_and_restart_each_service");
    let t0 = Instant::now();
    build_images(true);
    println!("images built in {:.1} s", t0.elapsed().as_secs_f32());
    let config = mounted_config(&format!("{TASK}\n[ppo]\nrollout_length = 16\n"));
    let env = [
        ("MAST_CONFIG_DIR", config.path().display().to_string()),
        ("MAST_CONFIG_FILE", "test.toml".to_string()),
        ("MAST_ENVS", "2".into()),
        ("MAST_STEPS", "1000000".into()),
        ("MAST_RUN_ID", "compose-faults".into()),
        ("MAST_ROUTER_PUBLISH", "127.0.0.1:".into()),
    ];
    let project = Project::new(tool, &env, vec![]);
    project.run(&["up", "-d"]);
    let endpoint = format!("tcp/127.0.0.1:{}", project.router_port("tcp"));

    let rt = runtime();
    let keys = Keys::new("mast").unwrap();
    let session = rt.block_on(client(&endpoint, None));
    let trainer_status = rt
        .block_on(mast_bus::subscribe(&session, &keys.status("trainer"), 1024))
        .unwrap();
    let recorder_status = rt
        .block_on(mast_bus::subscribe(
            &session,
            &keys.status("recorder"),
            1024,
        ))
        .unwrap();
    let seen: Seen = Default::default();
    {
        let obs = rt
            .block_on(mast_bus::subscribe(&session, &keys.obs_all(), 8192))
            .unwrap();
        let seen = seen.clone();
        rt.spawn(async move {
            while let Ok(s) = obs.recv_async().await {
                if let Ok(o) = decode::<Observation>(&s.payload().to_bytes()) {
                    seen.lock().unwrap().push(o.header);
                }
            }
        });
    }
    wait_healthy(
        &project,
        &["sim", "mapper", "policy", "trainer", "recorder"],
    );
    trainer_counters(&rt, &trainer_status, "two updates", |c| c["updates"] >= 2);
    println!(
        "up, healthy, two updates: {:.1} s",
        t0.elapsed().as_secs_f32()
    );
    let logs = |service: &str| project.stdout(&["logs", "--no-color", service]);

    // The policy: the sim re-sends and waits, then goes on.
    for victim in ["policy", "mapper", "sim"] {
        let t = Instant::now();
        let from = seen.lock().unwrap().len();
        crash_and_wait_for_restart(&project, victim);
        steps_after(
            &rt,
            &seen,
            from,
            20,
            &format!("after the {victim}'s restart"),
        );
        println!(
            "{victim}: killed, restarted, 20 steps on in {:.1} s",
            t.elapsed().as_secs_f32()
        );
    }
    // The sim saw the policy's replica go and its restart come, and sent
    // the pending observations to the new one at once (docs/protocol.md,
    // "Replicas"), instead of waiting for its re-send timeout.
    let sim_log = logs("sim");
    assert!(
        sim_log.contains("policy replica") && sim_log.contains("left"),
        "the sim said the policy left"
    );
    assert!(
        sim_log.matches("policy replica").count() >= 3,
        "the sim said the policy left and its restart joined"
    );
    // A crashed sim is back within a second or two; one that stays away
    // longer (stopped here for 5 s) is waited for, and said so.
    project.run(&["stop", "sim"]);
    std::thread::sleep(Duration::from_secs(5));
    let from = seen.lock().unwrap().len();
    project.run(&["start", "sim"]);
    steps_after(
        &rt,
        &seen,
        from,
        20,
        "after the sim was stopped and started",
    );
    for service in ["mapper", "policy"] {
        let text = logs(service);
        let waiting = text.find("; waiting (is it down or restarting?)");
        assert!(
            waiting.is_some() && text[waiting.unwrap()..].contains(" again; going on"),
            "{service} said it waited for the sim, then went on:\n{text}"
        );
    }

    // The trainer: back from its last checkpoint, and training on.
    let t = Instant::now();
    while trainer_status.try_recv().is_ok() {}
    let before = trainer_counters(&rt, &trainer_status, "the trainer", |_| true)["updates"];
    crash_and_wait_for_restart(&project, "trainer");
    // The new process says where it resumed from (it may take a while to
    // load libtorch on a busy machine); statuses after that are its own.
    let deadline = Instant::now() + Duration::from_secs(120);
    while !logs("trainer")
        .contains("resumed from /data/checkpoints/compose-faults/checkpoints/update-")
    {
        assert!(
            Instant::now() < deadline,
            "the restarted trainer says it resumed from its checkpoint:\n{}",
            logs("trainer")
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    // Killed at `before` or just after the next update's checkpoint.
    let text = logs("trainer");
    let at: u64 = text
        .rsplit("resumed from ")
        .next()
        .and_then(|t| t.split("checkpoints/update-").nth(1))
        .and_then(|t| t.get(..6))
        .and_then(|n| n.parse().ok())
        .expect("the update it resumed from");
    // Updates take well under a second here, so the killed trainer may have
    // made more since the status read before the kill; what must hold is
    // that the new one resumed from the killed one's newest checkpoint: the
    // last one it logged, or the next (written, then killed before its log
    // line).
    let killed_run = text.rsplit_once("resumed from ").map_or("", |(old, _)| old);
    let last_logged = killed_run
        .match_indices("/checkpoints/update-")
        .filter_map(|(i, m)| killed_run.get(i + m.len()..i + m.len() + 6))
        .filter_map(|n| n.parse::<u64>().ok())
        .max()
        .unwrap_or(0);
    assert!(
        at >= before && (last_logged..=last_logged + 1).contains(&at),
        "the restarted trainer resumed from update {at} (status before the kill: {before}, last checkpoint logged: {last_logged})"
    );
    while trainer_status.try_recv().is_ok() {}
    let resumed = trainer_counters(&rt, &trainer_status, "the restarted trainer", |_| true);
    assert!(resumed["updates"] >= at, "{resumed:?}");
    trainer_counters(&rt, &trainer_status, "an update after the restart", |c| {
        c["updates"] > at
    });
    println!(
        "trainer: killed at update {before}, resumed at {at}, updating again in {:.1} s",
        t.elapsed().as_secs_f32()
    );

    // The recorder: a new file; the killed one keeps what it wrote.
    crash_and_wait_for_restart(&project, "recorder");
    // The container runs before the new recorder has subscribed; its first
    // status comes after (the steps below must fall in its file).
    while recorder_status.try_recv().is_ok() {}
    rt.block_on(async {
        tokio::time::timeout(Duration::from_secs(60), recorder_status.recv_async())
            .await
            .expect("the restarted recorder reports within 60 s")
            .expect("subscriber open")
    });
    let from = seen.lock().unwrap().len();
    steps_after(&rt, &seen, from, 20, "after the recorder's restart");
    project.run(&["stop", "recorder"]);
    let out = tempfile::tempdir().unwrap();
    let copied = Command::new("docker")
        .args([
            "cp",
            &format!("{}:/data/recordings", container(&project, "recorder")),
            &out.path().display().to_string(),
        ])
        .status()
        .expect("docker cp runs");
    assert!(copied.success(), "docker cp of the recordings");
    let files: Vec<PathBuf> = std::fs::read_dir(out.path().join("recordings"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert_eq!(files.len(), 2, "one recording per start: {files:?}");
    // The killed one ends early (no summary, no footer); the stopped one
    // is complete.
    let (mut killed, mut stopped): (Vec<_>, Vec<_>) = files
        .iter()
        .map(|f| mast_recording::Recording::open(f).unwrap_or_else(|e| panic!("{e}")))
        .partition(|r| r.truncated.is_some());
    assert_eq!(
        (killed.len(), stopped.len()),
        (1, 1),
        "one killed and one finished recording: {files:?}"
    );
    let (killed, stopped) = (killed.remove(0), stopped.remove(0));
    let obs_in = |r: &mast_recording::Recording| {
        r.messages
            .iter()
            .filter(|m| m.topic.ends_with("/obs"))
            .count()
    };
    // The killed recorder's file holds the run up to its last chunk: at
    // least every restart above.
    assert!(
        obs_in(&killed) >= 80,
        "the killed recorder's file keeps its observations ({})",
        obs_in(&killed)
    );
    assert!(
        obs_in(&stopped) >= 20,
        "the new file records ({})",
        obs_in(&stopped)
    );
    println!(
        "recorder: {} observations in the killed recorder's file ({}), {} in the next; whole test {:.1} s",
        obs_in(&killed),
        killed.truncated.as_deref().unwrap_or("complete"),
        obs_in(&stopped),
        t0.elapsed().as_secs_f32()
    );
    rt.block_on(async {
        drop(trainer_status);
        let _ = session.close().await;
    });
}

/// Replicas under compose, with compose.yaml as it is: `up -d --scale
/// sim=3 --scale mapper=3 --scale policy=3` (plus the trainer and the
/// recorder). Every container is healthy by its own heartbeat (`mast
/// health --this-host`); the three sims hold env ids 0..6, disjoint; more
/// than one mapper and policy serve; the trainer learns from all 6 envs.
/// Then one container of the policy, the mapper and the sim is killed in
/// turn: every env goes on (the restarted sim takes the freed ids), no
/// observation is answered twice at any time, and training goes on.
#[test]
#[ignore = "needs Docker, a compose tool and a base image: scripts/test runs it with MAST_SYSTEM_TESTS=1"]
fn compose_scaled_replicas_share_the_envs_and_survive_a_kill_of_each() {
    let (tool, _engine) =
        compose_or_fail("compose_scaled_replicas_share_the_envs_and_survive_a_kill_of_each");
    let t0 = Instant::now();
    build_images(true);
    let config = mounted_config(&format!("{TASK}\n[ppo]\nrollout_length = 16\n"));
    let env = [
        ("MAST_CONFIG_DIR", config.path().display().to_string()),
        ("MAST_CONFIG_FILE", "test.toml".to_string()),
        ("MAST_ENVS", "2".into()),
        ("MAST_STEPS", "1000000".into()),
        ("MAST_RUN_ID", "compose-scale".into()),
        ("MAST_ROUTER_PUBLISH", "127.0.0.1:".into()),
    ];
    let project = Project::new(tool, &env, vec![]);
    project.run(&[
        "up", "-d", "--scale", "sim=3", "--scale", "mapper=3", "--scale", "policy=3",
    ]);
    let endpoint = format!("tcp/127.0.0.1:{}", project.router_port("tcp"));
    let rt = runtime();
    let keys = Keys::new("mast").unwrap();
    let session = rt.block_on(client(&endpoint, None));
    let trainer_status = rt
        .block_on(mast_bus::subscribe(&session, &keys.status("trainer"), 1024))
        .unwrap();
    let (seen, _subs) = rt.block_on(common::watch::watch(&session, &keys));
    for service in ["sim", "mapper", "policy"] {
        assert_eq!(
            containers(&project, service).len(),
            3,
            "three {service} containers"
        );
    }
    wait_healthy(
        &project,
        &["sim", "mapper", "policy", "trainer", "recorder"],
    );
    let all: Vec<u32> = (0..6).collect();
    rt.block_on(common::watch::all_advance(
        &seen,
        &all,
        20,
        "six envs from three sims",
    ));
    {
        let s = seen.lock().unwrap();
        assert_eq!(
            s.per_env.keys().copied().collect::<Vec<_>>(),
            all,
            "three sims of 2 envs hold ids 0..6, disjoint"
        );
        s.check_once();
        println!(
            "up, healthy, 6 envs in {:.1} s; serving: mappers {:?}, policies {:?}",
            t0.elapsed().as_secs_f32(),
            s.mappers,
            s.policies
        );
        assert!(
            s.mappers.len() >= 2,
            "the mappers share the envs: {:?}",
            s.mappers
        );
        assert!(
            s.policies.len() >= 2,
            "the policies share the envs: {:?}",
            s.policies
        );
    }
    // rollout_length 16: an update of all 6 envs learns 96 steps. Updates
    // from before every env was in may hold fewer; two updates after all
    // six ran 20 steps, all are in.
    while trainer_status.try_recv().is_ok() {}
    let u = trainer_counters(&rt, &trainer_status, "the trainer", |_| true)
        .get("updates")
        .copied()
        .unwrap_or(0);
    let c0 = trainer_counters(&rt, &trainer_status, "two updates", |c| {
        c.get("updates").is_some_and(|&n| n >= u + 2)
    });
    let c1 = trainer_counters(&rt, &trainer_status, "two more", |c| {
        c["updates"] >= c0["updates"] + 2
    });
    assert_eq!(
        c1["env_steps"] - c0["env_steps"],
        96 * (c1["updates"] - c0["updates"]),
        "updates hold all 6 envs: {c0:?} then {c1:?}"
    );

    for victim in ["policy", "mapper", "sim"] {
        let t = Instant::now();
        let id = containers(&project, victim).remove(0);
        crash_container_and_wait_for_restart(&id, victim);
        if victim == "sim" {
            // The restarted sim numbers its episodes from 0 again, so its
            // headers repeat the killed one's: check, then count afresh.
            let mut s = seen.lock().unwrap();
            s.check_once();
            s.reset();
        }
        rt.block_on(common::watch::all_advance(
            &seen,
            &all,
            20,
            &format!("every env after a {victim} was killed"),
        ));
        seen.lock().unwrap().check_once();
        wait_container_healthy(
            &project,
            victim,
            &id,
            Instant::now() + Duration::from_secs(90),
        );
        println!(
            "{victim} {id}: killed, restarted, every env 20 steps on in {:.1} s",
            t.elapsed().as_secs_f32()
        );
    }
    assert_eq!(
        seen.lock()
            .unwrap()
            .per_env
            .keys()
            .copied()
            .collect::<Vec<_>>(),
        all,
        "the restarted sim took the freed ids, no new ones"
    );
    while trainer_status.try_recv().is_ok() {}
    let before = trainer_counters(&rt, &trainer_status, "the trainer", |_| true)["updates"];
    trainer_counters(&rt, &trainer_status, "updates after the kills", |c| {
        c["updates"] >= before + 2
    });
    println!("whole test {:.1} s", t0.elapsed().as_secs_f32());
    rt.block_on(async {
        drop(trainer_status);
        let _ = session.close().await;
    });
}

/// The whole system secured (docker/compose.tls.yaml over compose.yaml):
/// every service joins the QUIC-only router (mutual TLS) with its own identity, the
/// health checks pass, the trainer's weights reach the policy and updates
/// go on; from the host, a client without a certificate cannot connect and
/// one with the policy's certificate cannot put weights.
#[test]
#[ignore = "needs Docker, a compose tool and a base image: scripts/test runs it with MAST_SYSTEM_TESTS=1"]
fn compose_secured_bus_trains_and_refuses_intruders() {
    let (tool, _engine) = compose_or_fail("compose_secured_bus_trains_and_refuses_intruders");
    let t0 = Instant::now();
    build_images(true);
    let config = mounted_config(&format!("{TASK}\n[ppo]\nrollout_length = 16\n"));
    let certs = tempfile::tempdir().unwrap();
    mast::certs::make(&mast::certs::CertsArgs {
        out: certs.path().to_path_buf(),
        hosts: vec![],
        days: 1,
        identities: vec![],
    })
    .expect("mast certs");
    // The containers run as uid 10001: give them the (throw-away) files.
    set_mode(certs.path(), 0o755);
    for f in std::fs::read_dir(certs.path()).unwrap().flatten() {
        set_mode(&f.path(), 0o644);
    }
    let env = [
        ("MAST_CONFIG_DIR", config.path().display().to_string()),
        ("MAST_CONFIG_FILE", "test.toml".to_string()),
        ("MAST_CERTS_DIR", certs.path().display().to_string()),
        ("MAST_ENVS", "2".into()),
        ("MAST_STEPS", "1000000".into()),
        ("MAST_RUN_ID", "compose-tls".into()),
        ("MAST_ROUTER_PUBLISH", "127.0.0.1:".into()),
    ];
    let project = Project::new(tool, &env, vec![repo().join("docker/compose.tls.yaml")]);
    project.run(&["up", "-d"]);
    // The secured router takes QUIC (UDP); compose.yaml's TCP port stays
    // published but nothing inside answers on it.
    let endpoint = format!("quic/127.0.0.1:{}", project.router_port("udp"));
    let port = project.router_port("tcp");

    let rt = runtime();
    let keys = Keys::new("mast").unwrap();
    let observer = rt.block_on(client_with(
        &endpoint,
        None,
        TlsConfig::from_dir(certs.path(), "observer"),
    ));
    let trainer_status = rt
        .block_on(mast_bus::subscribe(
            &observer,
            &keys.status("trainer"),
            1024,
        ))
        .unwrap();
    let policy_status = rt
        .block_on(mast_bus::subscribe(&observer, &keys.status("policy"), 1024))
        .unwrap();
    let weights = rt
        .block_on(mast_bus::subscribe(&observer, &keys.weights(), 64))
        .unwrap();
    // Only the intruder's env: a subscriber to every action would fill
    // with the system's own (hundreds a second) and drop the one looked for.
    let intruder_actions = rt
        .block_on(mast_bus::subscribe(&observer, &keys.action(99), 16))
        .unwrap();
    wait_healthy(
        &project,
        &["sim", "mapper", "policy", "trainer", "recorder"],
    );
    let c = trainer_counters(&rt, &trainer_status, "two updates", |c| c["updates"] >= 2);
    println!(
        "secured: up, healthy, {} updates in {:.1} s",
        c["updates"],
        t0.elapsed().as_secs_f32()
    );
    let served = rt.block_on(async {
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Ok(Ok(s)) = tokio::time::timeout(left, policy_status.recv_async()).await else {
                panic!("the policy reports no weights from the trainer within 120 s");
            };
            if let Ok(st) = decode::<Status>(&s.payload().to_bytes()) {
                let v = st.counters.get("weights_version").copied().unwrap_or(0);
                if v >= 1 {
                    return v;
                }
            }
        }
    });
    println!("secured: the policy serves the trainer's weights version {served}");

    // From the host: no certificate, no link.
    let no_cert = rt.block_on(mast_bus::open_session(&BusConfig {
        mode: Mode::Client,
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        listen: vec![],
        connect_timeout_ms: 3000,
        ..BusConfig::default()
    }));
    assert!(no_cert.is_err(), "a plain client is refused");
    // The policy's certificate puts forged weights, then an action of its
    // own: the action arrives, the weights do not.
    let intruder = rt.block_on(client_with(
        &endpoint,
        None,
        TlsConfig::from_dir(certs.path(), "policy"),
    ));
    rt.block_on(async {
        while weights.try_recv().is_ok() {}
        intruder
            .put(keys.weights(), b"forged".to_vec())
            .await
            .unwrap();
        intruder
            .put(keys.action(99), b"intruder".to_vec())
            .await
            .unwrap();
        let s = tokio::time::timeout(Duration::from_secs(30), intruder_actions.recv_async())
            .await
            .expect("the intruder's own action arrives")
            .unwrap();
        assert_eq!(s.payload().to_bytes().as_ref(), b"intruder");
        while let Ok(w) = weights.try_recv() {
            assert_ne!(
                w.payload().to_bytes().as_ref(),
                b"forged",
                "forged weights passed the router"
            );
        }
        let _ = intruder.close().await;
        drop((trainer_status, policy_status, weights, intruder_actions));
        let _ = observer.close().await;
    });
    println!(
        "secured: plain client refused, forged weights stopped; whole test {:.1} s",
        t0.elapsed().as_secs_f32()
    );
}

/// A directory holding `test.toml` = `toml`, for compose to mount
/// read-only as /etc/mast (readable by the containers' non-root user).
fn mounted_config(toml: &str) -> tempfile::TempDir {
    let config = tempfile::tempdir().expect("a temporary directory");
    std::fs::write(config.path().join("test.toml"), toml).unwrap();
    set_mode(config.path(), 0o755);
    set_mode(&config.path().join("test.toml"), 0o644);
    config
}

fn set_mode(path: &Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acl_only_the_sim_publishes_observations_and_the_trainer_weights() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let docker = repo().join("docker");
    // The router as `mast router` opens it, plus the ACL file.
    let router = mast::launcher::open_router_with(&endpoint, Some(docker.join("zenoh-acl.json5")))
        .await
        .expect("a router with docker/zenoh-acl.json5");
    let keys = Keys::new("mast").unwrap();
    let listener = client(&endpoint, None).await;
    let obs = mast_bus::subscribe(&listener, &keys.obs_all(), 4096)
        .await
        .unwrap();
    let status = mast_bus::subscribe(&listener, &keys.status("sim"), 256)
        .await
        .unwrap();
    let weights = mast_bus::subscribe(&listener, &keys.weights(), 64)
        .await
        .unwrap();

    // One run (a sim of another run id would refuse to join, protocol.md
    // "Agreement"); the owner holds env 0, the intruder env 7.
    let sim_args = |first_env: &str, zid_file: Option<&Path>| {
        let mut a: Vec<String> = [
            "--mode",
            "client",
            "--connect",
            &endpoint,
            "--run-id",
            "acl",
            "--set",
            "bus.listen=[]",
            "--set",
            first_env,
            "--set",
            "sim.num_envs=1",
            "--set",
            "sim.camera.width=16",
            "--set",
            "sim.camera.height=16",
            "--set",
            "sim.action_timeout_ms=200",
            "--set",
            "sim.status_period_ms=200",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if let Some(f) = zid_file {
            a.extend([
                "--set".into(),
                format!("bus.zenoh_config={:?}", f.display().to_string()),
            ]);
        }
        a
    };
    let _sim = Service::spawn(
        "mast-sim",
        &sim_args("sim.first_env=0", Some(&docker.join("zenoh/sim.json5"))),
    );
    let _intruder = Service::spawn("mast-sim", &sim_args("sim.first_env=7", None));
    let who = |env: u32| match env {
        0 => "owner".to_string(),
        7 => "intruder".to_string(),
        e => format!("env {e}"),
    };

    // The trainer (its Zenoh id) and a foreign publisher.
    let trainer = client(&endpoint, Some(docker.join("zenoh/trainer.json5"))).await;
    let foreign = client(&endpoint, None).await;
    assert_eq!(
        trainer.zid().to_string(),
        "ac1d0072",
        "docker/zenoh/trainer.json5's id"
    );

    // Both sims run: their statuses pass (status is not protected) ...
    let start = Instant::now();
    let mut status_from = std::collections::BTreeSet::new();
    let mut obs_runs = std::collections::BTreeMap::<String, usize>::new();
    while start.elapsed() < Duration::from_secs(30)
        && !(status_from.len() == 2 && obs_runs.get("owner").is_some_and(|&n| n >= 3))
    {
        tokio::select! {
            s = status.recv_async() => {
                let s: Status = decode(&s.unwrap().payload().to_bytes()).unwrap();
                status_from.insert(s.replica);
            }
            o = obs.recv_async() => {
                let o: Observation = decode(&o.unwrap().payload().to_bytes()).unwrap();
                *obs_runs.entry(who(o.header.env_id)).or_default() += 1;
            }
        }
    }
    assert_eq!(
        status_from.len(),
        2,
        "both sims reach the router: statuses of replicas {status_from:?}"
    );
    for (who, s) in [("trainer", &trainer), ("foreign", &foreign)] {
        s.put(keys.weights(), who.as_bytes().to_vec())
            .await
            .unwrap();
        s.put(keys.status("probe"), who.as_bytes().to_vec())
            .await
            .unwrap();
        s.put(keys.obs(5), who.as_bytes().to_vec()).await.unwrap();
    }
    // ... and observations keep coming for a while: none of the intruder's.
    let until = Instant::now() + Duration::from_secs(2);
    while let Ok(Ok(o)) = tokio::time::timeout_at(until.into(), obs.recv_async()).await {
        match decode::<Observation>(&o.payload().to_bytes()) {
            Ok(o) => *obs_runs.entry(who(o.header.env_id)).or_default() += 1,
            Err(_) => {
                *obs_runs
                    .entry(String::from_utf8_lossy(&o.payload().to_bytes()).into())
                    .or_default() += 1
            }
        }
    }
    let mut from: Vec<String> = Vec::new();
    while let Ok(w) = weights.try_recv() {
        from.push(String::from_utf8_lossy(&w.payload().to_bytes()).into());
    }
    println!("observations by sim/publisher: {obs_runs:?}; weights from {from:?}");
    assert!(
        obs_runs.get("owner").is_some_and(|&n| n >= 3),
        "the sim's observations pass: {obs_runs:?}"
    );
    assert!(
        !obs_runs.contains_key("intruder"),
        "a sim without the sim's id is refused: {obs_runs:?}"
    );
    assert!(
        !obs_runs.contains_key("trainer") && !obs_runs.contains_key("foreign"),
        "{obs_runs:?}"
    );
    assert_eq!(
        from,
        vec!["trainer".to_string()],
        "only the trainer's weights pass"
    );

    for s in [listener, trainer, foreign, router] {
        let _ = s.close().await;
    }
}
