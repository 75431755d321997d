//! `mast up` and `mast router`: a Zenoh router on loopback and the services
//! as child processes connected to it, their logs streamed with a
//! `[service]` prefix, all stopped together on Ctrl-C or SIGTERM.
//! [`start`] brings such a system up for callers that drive it themselves
//! (`mast eval` brings one up per agent and seed).

use crate::run::RunDescription;
use mast_bus::config::DEFAULT_ROUTER_ENDPOINT;
use mast_bus::{BusConfig, BusError, Mode, QueuedSubscriber, TlsConfig};
use mast_msgs::{decode, EpisodeEnd, Keys};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};

/// The services `mast up` knows, in start order; each is the binary
/// `mast-<name>` next to the `mast` executable.
pub const SERVICES: [&str; 4] = ["sim", "mapper", "policy", "trainer"];

/// The services [`UpOptions::workers`] replicates.
const REPLICATED: [&str; 3] = ["sim", "mapper", "policy"];

/// How long children get to exit after SIGTERM before they are killed.
const GRACE: Duration = Duration::from_secs(5);

/// What `mast up` starts.
#[derive(Debug, Clone)]
pub struct UpOptions {
    /// Endpoint the router listens on; services connect here.
    pub router: String,
    /// Services not to start (another implementation will take their place).
    pub without: Vec<String>,
    /// An agent (`oracle`) that takes the policy's place: the policy service
    /// is not started.
    pub agent: Option<String>,
    /// Stop everything after this many finished episodes.
    pub episodes: Option<u64>,
    /// Every setting of the run: written to [`UpOptions::run_file`] and
    /// passed to every child as its `--config` (with the launcher's
    /// telemetry and recording settings agreed on top).
    pub run: RunDescription,
    /// Where the run's description is written; default a temporary file
    /// that lives as long as the [`System`].
    pub run_file: Option<PathBuf>,
    /// Namespace (for the launcher's own subscriptions).
    pub namespace: String,
    /// Record the session into this MCAP file: `mast record` starts first
    /// and the services only once it is subscribed.
    pub record: Option<PathBuf>,
    /// Key expressions the recording is limited to (default everything).
    pub record_topics: Vec<String>,
    /// Where the services' Rerun telemetry goes (default: their config).
    pub telemetry: Option<TelemetryTarget>,
    /// A secured bus: the `mast certs` directory. The router runs in secure
    /// mode (`router` must then be a `quic/` endpoint) and each child gets
    /// its own identity's certificate: the oracle the policy's, the
    /// recorder its own.
    pub certs: Option<PathBuf>,
    /// Replicas of the sim, the mapper and the policy to start (`mast train
    /// --workers`); they share the work by themselves (docs/protocol.md,
    /// "Replicas"). 1 for one of each.
    pub workers: u32,
}

impl UpOptions {
    /// `--set bus.tls.*` flags for a child holding `identity`, if the bus is secured.
    fn tls_args(&self, identity: &str) -> Vec<String> {
        self.certs
            .as_ref()
            .map(|dir| TlsConfig::from_dir(dir, identity).as_set_flags())
            .unwrap_or_default()
    }
}

/// Telemetry for every service of a system, set by the launcher.
#[derive(Debug, Clone, PartialEq)]
pub enum TelemetryTarget {
    /// Start the Rerun viewer and stream to it.
    Viewer,
    /// Save one `.rrd` per service into this directory.
    Save(PathBuf),
}

/// The Rerun viewer executable: `MAST_RERUN`, else `.venv/bin/rerun` (what
/// `scripts/python-env` installs), else `rerun` on PATH.
pub fn rerun_viewer() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("MAST_RERUN") {
        return Some(PathBuf::from(p));
    }
    let venv = PathBuf::from(".venv/bin/rerun");
    if venv.is_file() {
        return Some(venv);
    }
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join("rerun"))
            .find(|p| p.is_file())
    })
}

/// The port the viewer `--viewer` starts listens on (Rerun's default, and
/// `telemetry.url`'s default).
const RERUN_PORT: u16 = 9876;

/// Starts the Rerun viewer on [`RERUN_PORT`] unless one already listens
/// there. The viewer is not one of the system's processes: it stays open
/// when the run ends, so the recording can still be looked at, and is
/// closed by the user.
fn start_viewer(viewer: &Path) -> anyhow::Result<()> {
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], RERUN_PORT));
    if std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(300)).is_ok() {
        eprintln!("viewer: one already listens on port {RERUN_PORT}; streaming to it");
        return Ok(());
    }
    let child = std::process::Command::new(viewer)
        .arg("--port")
        .arg(RERUN_PORT.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| anyhow::anyhow!("viewer: cannot start {}: {e}", viewer.display()))?;
    eprintln!(
        "viewer: started {} (pid {}) on port {RERUN_PORT}; it stays open after the run",
        viewer.display(),
        child.id()
    );
    // Services connecting before the viewer listens are buffered by the SDK
    // and flushed once it does, so there is nothing to wait for here.
    Ok(())
}

/// How long `start` waits for the recorder to report that it records.
const RECORDER_READY: Duration = Duration::from_secs(20);

/// A directory's `mast-<name>` binary, if built.
pub fn service_binary(dir: &Path, name: &str) -> Option<PathBuf> {
    let p = dir.join(format!("mast-{name}{}", std::env::consts::EXE_SUFFIX));
    p.is_file().then_some(p)
}

/// The settings that make the sim and the mapper serve what the policy's
/// start model reads, to be agreed over the user's: the camera's size is
/// the model's image size, the mapper's `radius` half its map side. Asked
/// of the policy itself (`mast-policy --config RUN interface` with the
/// run's description), so a model file, a preset and `[model]` count as
/// they will in the run; a policy that cannot say (a missing model file, a
/// bad config) stops `mast up` before anything starts, with its message.
pub fn settings_for_the_policys_model(
    dir: &Path,
    run: &RunDescription,
) -> anyhow::Result<Vec<String>> {
    let policy = service_binary(dir, "policy").ok_or_else(|| {
        anyhow::anyhow!(
            "no mast-policy binary next to {} (build the workspace: ./scripts/mast builds it)",
            dir.display()
        )
    })?;
    let out = run.ask(&policy, "interface")?;
    anyhow::ensure!(
        out.status.success(),
        "the policy cannot serve this run: {}",
        String::from_utf8_lossy(&out.stderr).trim()
    );
    #[derive(serde::Deserialize)]
    struct Interface {
        image_size: u32,
        map_side: Option<u32>,
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let i: Interface = mast_bus::config::from_toml(&text)
        .map_err(|e| anyhow::anyhow!("{} interface printed {text:?}: {e}", policy.display()))?;
    let mut sets = vec![
        format!("sim.camera.width={}", i.image_size),
        format!("sim.camera.height={}", i.image_size),
    ];
    if let Some(side) = i.map_side {
        sets.push(format!("mapper.radius={}", side / 2));
    }
    Ok(sets)
}

/// The router's Zenoh session.
pub async fn open_router(listen: &str) -> Result<zenoh::Session, BusError> {
    open_router_with(listen, None).await
}

/// The router's Zenoh session, starting from a Zenoh JSON5 file (access
/// control, …) when given; router mode and `listen` are applied on top.
pub async fn open_router_with(
    listen: &str,
    zenoh_config: Option<PathBuf>,
) -> Result<zenoh::Session, BusError> {
    open_linked_router(&[listen.to_string()], &[], zenoh_config).await
}

/// A router on `listen` that also links to the routers at `connect`
/// (one bus across hosts: each host's services join their own router,
/// and the routers route between each other).
pub async fn open_linked_router(
    listen: &[String],
    connect: &[String],
    zenoh_config: Option<PathBuf>,
) -> Result<zenoh::Session, BusError> {
    let bus = BusConfig {
        mode: Mode::Router,
        listen: listen.to_vec(),
        connect: connect.to_vec(),
        zenoh_config,
        ..BusConfig::default()
    };
    mast_bus::open_session(&bus).await
}

struct Running {
    name: String,
    child: Child,
    /// How it was started, to start it again ([`System::respawn`]).
    spec: ChildSpec,
}

/// A child that has exited ([`System::reap`]), which
/// [`System::respawn`] can start again.
#[derive(Debug)]
pub struct Exited {
    pub name: String,
    pub status: std::process::ExitStatus,
    spec: ChildSpec,
}

/// A child's program, arguments and extra environment: what
/// [`System::respawn`] starts again.
#[derive(Debug, Clone)]
struct ChildSpec {
    program: PathBuf,
    args: Vec<std::ffi::OsString>,
    env: Vec<(String, String)>,
}

impl ChildSpec {
    fn new(program: &Path) -> ChildSpec {
        ChildSpec {
            program: program.to_path_buf(),
            args: Vec::new(),
            env: Vec::new(),
        }
    }
    fn arg(mut self, a: impl AsRef<std::ffi::OsStr>) -> ChildSpec {
        self.args.push(a.as_ref().to_os_string());
        self
    }
    fn args<I: IntoIterator<Item = S>, S: AsRef<std::ffi::OsStr>>(mut self, a: I) -> ChildSpec {
        self.args
            .extend(a.into_iter().map(|x| x.as_ref().to_os_string()));
        self
    }
    fn env(mut self, k: &str, v: &str) -> ChildSpec {
        self.env.push((k.to_string(), v.to_string()));
        self
    }
    fn command(&self, extra: &[String]) -> Command {
        let mut cmd = Command::from(crate::run::child_command(&self.program));
        cmd.args(&self.args).args(extra);
        for (k, v) in &self.env {
            cmd.env(k, v);
        }
        cmd
    }
}

/// The directory `mast up` finds service binaries in: the one holding the
/// running `mast` executable.
pub fn service_dir() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()
        .map_err(|e| anyhow::anyhow!("cannot find the mast executable: {e}"))?;
    Ok(exe.parent().unwrap_or(Path::new(".")).to_path_buf())
}

/// A system brought up by [`start`]: the router, the children connected to
/// it, and a subscription to every finished episode of the namespace
/// (declared before any child started, so none is missed). Children are
/// killed if this is dropped without [`System::stop`].
pub struct System {
    router: zenoh::Session,
    running: Vec<Running>,
    episodes: QueuedSubscriber,
    /// Set: the children's output is no longer streamed.
    mute: Arc<AtomicBool>,
    /// When [`return_free_memory`] last ran (from [`System::reap`]).
    trimmed: std::time::Instant,
    /// The temporary directory of the run's description, when
    /// [`UpOptions::run_file`] named none: the children read it at
    /// start, a respawned one again.
    _run_dir: Option<tempfile::TempDir>,
    /// Answers `{ns}/run/description` until the system stops.
    _description: tokio::task::JoinHandle<()>,
}

/// Answers every query on the run's description key with `text` (for
/// services started with `--run-from-bus`), from the router's session,
/// until the session closes.
async fn answer_run_description(
    router: &zenoh::Session,
    keys: &Keys,
    text: String,
) -> Result<tokio::task::JoinHandle<()>, BusError> {
    let queryable = router
        .declare_queryable(keys.run_description())
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))?;
    Ok(tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let _ = query.reply(query.key_expr().clone(), text.clone()).await;
        }
    }))
}

/// How often [`System::reap`] hands freed heap memory back to the OS.
const TRIM_EVERY: Duration = Duration::from_secs(60);

/// Hands the heap memory this process has freed back to the OS. The
/// router runs here: each service that connects makes it allocate
/// buffers for the session, freed when the session closes, but glibc
/// keeps freed pages in its per-thread arenas. Measured with heaptrack
/// under `mast train --respawn` and a SIGKILL a minute: the live heap
/// stayed at 1.2 MB through every respawn while the resident size
/// climbed from 24.8 to 28.3 MiB in steps at the respawns
/// (docs/soak.md). A no-op where the allocator is not glibc's.
fn return_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only walks the allocator's own free lists.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Starts the router and the services `opts` asks for (see [`UpOptions`]).
pub async fn start(opts: &UpOptions) -> anyhow::Result<System> {
    let exe = std::env::current_exe()?;
    let dir = service_dir()?;
    for w in &opts.without {
        anyhow::ensure!(
            SERVICES.contains(&w.as_str()),
            "--without {w}: unknown service (known: {})",
            SERVICES.join(", ")
        );
    }
    if let Some(agent) = &opts.agent {
        anyhow::ensure!(
            agent == "oracle",
            "--agent {agent}: unknown agent (known: oracle)"
        );
    }
    let keys = Keys::new(&opts.namespace)?;
    let router = match &opts.certs {
        Some(dir) => {
            anyhow::ensure!(
                opts.router.starts_with("quic/"),
                "--certs: the router endpoint {} must be quic/ (e.g. {DEFAULT_SECURE_ROUTER_ENDPOINT})",
                opts.router
            );
            let r = open_secure_router(&opts.router, &[], dir, &keys).await?;
            tracing::info!(
                "router listening on {}: mutual TLS (QUIC) with {}",
                opts.router,
                dir.display()
            );
            r
        }
        None => {
            let r = open_router(&opts.router).await?;
            tracing::info!("router listening on {}", opts.router);
            r
        }
    };
    let episodes = mast_bus::subscribe(&router, &keys.episode_end_all(), 1024).await?;

    let mute = Arc::new(AtomicBool::new(false));
    let mut running = Vec::new();
    // One Rerun recording for the whole system: every child logs under the
    // same recording id.
    let recording_id = format!(
        "{}-{}",
        opts.run.run_id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0)
    );
    let mut run = opts.run.clone();
    match &opts.telemetry {
        None => {}
        Some(TelemetryTarget::Viewer) => {
            let viewer = rerun_viewer().ok_or_else(|| {
                anyhow::anyhow!(
                    "--viewer: the Rerun viewer is not installed; ./scripts/python-env installs it \
                     into .venv (pip install rerun-sdk==0.36.3), or set MAST_RERUN to its path"
                )
            })?;
            start_viewer(&viewer)?;
            run.agree(&["telemetry.sink=\"connect\"".into()])?;
        }
        Some(TelemetryTarget::Save(dir)) => {
            run.agree(&[
                "telemetry.sink=\"save\"".into(),
                format!(
                    "telemetry.save_dir={}",
                    toml::Value::String(dir.display().to_string())
                ),
            ])?;
        }
    }
    if opts.record.is_some() {
        // --record names this run's file: replace an older one there (a
        // recorder started on its own picks a free name instead).
        run.agree(&["recorder.overwrite=true".into()])?;
    }
    let (run_dir, run_file) = match &opts.run_file {
        Some(f) => {
            run.write(f)?;
            (None, f.clone())
        }
        None => {
            let (d, f) = run.write_temporary()?;
            (Some(d), f)
        }
    };
    tracing::info!(
        "every service reads the run's description {}; a service started by hand gets it with --run-from-bus",
        run_file.display()
    );
    let description = answer_run_description(&router, &keys, run.to_toml()).await?;
    let child_args = vec!["--config".to_string(), run_file.display().to_string()];
    if let Some(out) = &opts.record {
        // The recorder's first status comes after its subscriptions are
        // declared; Zenoh gives them to each service as it connects.
        let ready = mast_bus::subscribe(&router, &keys.status("recorder"), 16).await?;
        let mut spec = ChildSpec::new(&exe)
            .arg("record")
            .arg("--connect")
            .arg(&opts.router)
            .arg("--out")
            .arg(out)
            .args(&child_args)
            .args(opts.tls_args("recorder"));
        for t in &opts.record_topics {
            spec = spec.arg("--topics").arg(t);
        }
        running.push(spawn("recorder", spec, &[], &mute)?);
        match tokio::time::timeout(RECORDER_READY, ready.recv_async()).await {
            Ok(Ok(_)) => tracing::info!("recorder: recording into {}", out.display()),
            _ => {
                stop_all(&mut running).await;
                anyhow::bail!(
                    "the recorder did not report within {RECORDER_READY:?}; see its output above"
                );
            }
        }
    }
    for name in SERVICES {
        if opts.without.iter().any(|w| w == name) {
            tracing::info!(
                "{name}: left out (--without {name}); connect another implementation to {}",
                opts.router
            );
            continue;
        }
        if let (true, Some(agent)) = (name == "policy", &opts.agent) {
            tracing::info!("policy: replaced by the {agent} agent (--agent {agent})");
            continue;
        }
        let Some(bin) = service_binary(&dir, name) else {
            tracing::info!(
                "{name}: no mast-{name} binary in {} yet, skipped",
                dir.display()
            );
            continue;
        };
        let spec = ChildSpec::new(&bin)
            .env(mast_telemetry::RECORDING_ID_ENV, &recording_id)
            .arg("--connect")
            .arg(&opts.router)
            .args(&child_args)
            .args(opts.tls_args(name));
        // Replicas share one name: their CPU adds up under it.
        let copies = if REPLICATED.contains(&name) {
            opts.workers.max(1)
        } else {
            1
        };
        for _ in 0..copies {
            running.push(spawn(name, spec.clone(), &[], &mute)?);
        }
    }
    if opts.agent.is_some() {
        let spec = ChildSpec::new(&exe)
            .env(mast_telemetry::RECORDING_ID_ENV, &recording_id)
            .arg("oracle")
            .arg("--connect")
            .arg(&opts.router)
            .args(&child_args)
            .args(opts.tls_args("policy"));
        running.push(spawn("oracle", spec, &[], &mute)?);
    }
    anyhow::ensure!(
        !running.is_empty(),
        "nothing to start: no service binary next to {}",
        exe.display()
    );
    Ok(System {
        router,
        running,
        episodes,
        mute,
        trimmed: std::time::Instant::now(),
        _run_dir: run_dir,
        _description: description,
    })
}

impl System {
    /// The router's session, for further subscriptions on the system's bus.
    pub fn router(&self) -> &zenoh::Session {
        &self.router
    }

    /// Every finished episode ([`EpisodeEnd`] samples), in arrival order.
    pub fn episodes(&self) -> &QueuedSubscriber {
        &self.episodes
    }

    /// Forgets the children that have exited and returns them. Called
    /// a few times a second by the loops that supervise the children
    /// (`mast up`, `mast train`), it also hands the router's freed memory
    /// back to the OS once every [`TRIM_EVERY`] ([`return_free_memory`]),
    /// so the sessions of respawned services do not ratchet it up.
    pub fn reap(&mut self) -> Vec<Exited> {
        if self.trimmed.elapsed() >= TRIM_EVERY {
            return_free_memory();
            self.trimmed = std::time::Instant::now();
        }
        let mut gone = Vec::new();
        self.running.retain_mut(|r| match r.child.try_wait() {
            Ok(Some(status)) => {
                gone.push(Exited {
                    name: r.name.clone(),
                    status,
                    spec: r.spec.clone(),
                });
                false
            }
            _ => true,
        });
        gone
    }

    /// The pids of the running children, by name.
    pub fn pids(&self) -> Vec<(String, u32)> {
        self.running
            .iter()
            .filter_map(|r| Some((r.name.clone(), r.child.id()?)))
            .collect()
    }

    /// Starts again a child that [`System::reap`] reported gone, as it was
    /// started the first time, with `extra` arguments after the others
    /// (the trainer's `--set trainer.resume=…`). Its CPU time starts over.
    pub fn respawn(&mut self, gone: &Exited, extra: &[String]) -> anyhow::Result<u32> {
        let r = spawn(&gone.name, gone.spec.clone(), extra, &self.mute)?;
        let pid = r.child.id().unwrap_or(0);
        self.running.push(r);
        Ok(pid)
    }

    /// CPU time (user + system) each running child has used so far, by
    /// name and pid, and the launcher's own (the router runs in it) as
    /// `"launcher"`. Read from /proc; empty where there is none.
    pub fn cpu_times(&self) -> Vec<(String, u32, Duration)> {
        let mut out: Vec<(String, u32, Duration)> = self
            .pids()
            .into_iter()
            .filter_map(|(name, pid)| Some((name, pid, process_cpu(pid)?)))
            .collect();
        if let Some(t) = process_cpu(std::process::id()) {
            out.push(("launcher".into(), std::process::id(), t));
        }
        out
    }

    /// Stops every child (SIGTERM, then a kill after a grace period) and
    /// closes the router.
    pub async fn stop(mut self) {
        stop_all(&mut self.running).await;
        let _ = self.router.close().await;
    }

    /// [`System::stop`], without streaming what the children print while
    /// they shut down: for callers done with the system, to whom the
    /// services' teardown races (Zenoh reporting data for key expressions a
    /// closing peer already undeclared, a query the stopping sim no longer
    /// answers) are noise.
    pub async fn stop_quietly(self) {
        self.mute.store(true, Ordering::Relaxed);
        self.stop().await;
    }
}

/// Runs `mast up` until Ctrl-C/SIGTERM, the episode budget, or every child exits.
pub async fn up(opts: UpOptions) -> anyhow::Result<()> {
    let mut system = start(&opts).await?;
    let shutdown = mast_bus::shutdown_signal();
    tokio::pin!(shutdown);
    let (mut done, mut successes, mut spl) = (0u64, 0u64, 0.0f64);
    let mut check = tokio::time::interval(Duration::from_millis(200));
    loop {
        tokio::select! {
            _ = &mut shutdown => {
                tracing::info!("stopping ({} services)", system.running.len());
                break;
            }
            s = system.episodes.recv_async() => {
                let Ok(sample) = s else { break };
                let Ok(end) = decode::<EpisodeEnd>(&sample.payload().to_bytes()) else { continue };
                done += 1;
                successes += end.metrics.success as u64;
                spl += end.metrics.spl as f64;
                if opts.episodes.is_some_and(|n| done >= n) {
                    tracing::info!("{done} episodes finished: stopping");
                    break;
                }
            }
            _ = check.tick() => {
                // A service that ends well (an agent at its episode budget)
                // leaves the others running; one that fails (refused,
                // crashed, killed) would leave the loop waiting forever.
                let mut failed = None;
                for gone in system.reap() {
                    if gone.status.success() {
                        tracing::info!("{} exited ({}); the others keep running", gone.name, gone.status);
                    } else if failed.is_none() {
                        failed = Some(gone);
                    }
                }
                if let Some(gone) = failed {
                    system.stop().await;
                    anyhow::bail!(
                        "{} exited ({}), so the control loop cannot go on: mast up stops (the {} log lines above say why)",
                        gone.name,
                        gone.status,
                        gone.name
                    );
                }
                if system.running.is_empty() {
                    tracing::info!("every service has exited");
                    break;
                }
            }
        }
    }
    system.stop().await;
    if done > 0 {
        println!(
            "episodes: {done}  success: {:.3}  SPL: {:.3}",
            successes as f64 / done as f64,
            spl / done as f64
        );
    }
    Ok(())
}

fn spawn(
    name: &str,
    spec: ChildSpec,
    extra: &[String],
    mute: &Arc<AtomicBool>,
) -> anyhow::Result<Running> {
    let mut cmd = spec.command(extra);
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .stdin(Stdio::null())
        .kill_on_drop(true);
    let mut child = cmd.spawn().map_err(|e| {
        anyhow::anyhow!("{name}: cannot start {:?}: {e}", cmd.as_std().get_program())
    })?;
    tracing::info!("{name}: started (pid {})", child.id().unwrap_or(0));
    let prefix = format!("[{name}]");
    if let Some(out) = child.stdout.take() {
        tokio::spawn(stream(prefix.clone(), BufReader::new(out), mute.clone()));
    }
    if let Some(err) = child.stderr.take() {
        tokio::spawn(stream(prefix, BufReader::new(err), mute.clone()));
    }
    Ok(Running {
        name: name.to_string(),
        child,
        spec,
    })
}

/// Copies a child's output to stderr, each line prefixed, until it ends;
/// lines read once `mute` is set are dropped (still read, so the child
/// never blocks on a full pipe).
async fn stream<R: tokio::io::AsyncRead + Unpin>(
    prefix: String,
    reader: BufReader<R>,
    mute: Arc<AtomicBool>,
) {
    let mut lines = reader.lines();
    while let Ok(Some(line)) = lines.next_line().await {
        if !mute.load(Ordering::Relaxed) {
            crate::console::line(&format!("{prefix} {line}"));
        }
    }
}

/// Stops every child: the services first, then the recorder, so that the
/// recording holds what the services publish as they stop (their last
/// status heartbeats, with the final counters).
async fn stop_all(running: &mut [Running]) {
    let (mut recorder, mut services): (Vec<&mut Running>, Vec<&mut Running>) =
        running.iter_mut().partition(|r| r.name == "recorder");
    stop_group(&mut services).await;
    stop_group(&mut recorder).await;
}

/// SIGTERM to each of `group`, then a kill for those still there after
/// [`GRACE`].
async fn stop_group(group: &mut [&mut Running]) {
    for r in group.iter() {
        if let Some(pid) = r.child.id() {
            // SAFETY: kill(2) with a pid we spawned and still own.
            unsafe {
                libc::kill(pid as libc::pid_t, libc::SIGTERM);
            }
        }
    }
    for r in group.iter_mut() {
        match tokio::time::timeout(GRACE, r.child.wait()).await {
            Ok(_) => tracing::info!("{}: stopped", r.name),
            Err(_) => {
                tracing::warn!("{}: no exit {GRACE:?} after SIGTERM, killing", r.name);
                let _ = r.child.kill().await;
            }
        }
    }
}

/// `mast router`: only the router, for running single services by hand.
pub async fn router_only(
    listen: Vec<String>,
    zenoh_config: Option<PathBuf>,
    connect: &[String],
    certs: Option<PathBuf>,
    namespace: &str,
) -> anyhow::Result<()> {
    let all = if listen.is_empty() {
        vec![router_endpoint(None, certs.is_some())]
    } else {
        listen
    };
    anyhow::ensure!(
        certs.is_none() || all.len() == 1,
        "a secure router (--certs) listens on one endpoint; got --listen {}",
        all.join(" --listen ")
    );
    let listen = all[0].clone();
    let session = match &certs {
        Some(dir) => {
            let s = open_secure_router(&listen, connect, dir, &Keys::new(namespace)?).await?;
            let linked = if connect.is_empty() {
                String::new()
            } else {
                format!(", linked to {}", connect.join(", "))
            };
            tracing::info!(
                "router listening on {listen}{linked}: mutual TLS (QUIC) with {}, access control by certificate \
                 for namespace {namespace}; Ctrl-C to stop",
                dir.display()
            );
            s
        }
        None => {
            let s = open_linked_router(&all, connect, zenoh_config).await?;
            let on = all.join(", ");
            if connect.is_empty() {
                tracing::info!("router listening on {on}; Ctrl-C to stop");
            } else {
                tracing::info!(
                    "router listening on {on}, linked to {}; Ctrl-C to stop",
                    connect.join(", ")
                );
            }
            s
        }
    };
    mast_bus::shutdown_signal().await;
    let _ = session.close().await;
    Ok(())
}

/// The router endpoint: `given`, else loopback port 7447, `tls/` on a
/// secured bus (QUIC: `quic/`) and `tcp/` otherwise.
pub fn router_endpoint(given: Option<&str>, secure: bool) -> String {
    match (given, secure) {
        (Some(e), _) => e.to_string(),
        (None, true) => DEFAULT_SECURE_ROUTER_ENDPOINT.to_string(),
        (None, false) => DEFAULT_ROUTER_ENDPOINT.to_string(),
    }
}

/// Where a secure router listens by default.
pub const DEFAULT_SECURE_ROUTER_ENDPOINT: &str = "quic/127.0.0.1:7447";

/// A secure router's session: mutual TLS over QUIC on `listen` with the `router`
/// identity of the `mast certs` directory `certs`, linked to the routers at
/// `connect` (each must show a certificate of the same CA for its address:
/// `mast certs --host ADDRESS`), and access control by certificate common
/// name for the namespace of `keys` ([`mast_bus::acl`]).
pub async fn open_secure_router(
    listen: &str,
    connect: &[String],
    certs: &Path,
    keys: &Keys,
) -> Result<zenoh::Session, BusError> {
    let cfg = mast_bus::acl::secure_router_config(&[listen.to_string()], connect, certs, keys)?;
    zenoh::open(cfg).await.map_err(|e| BusError::Open {
        mode: "router",
        connect: connect.to_vec(),
        listen: vec![listen.to_string()],
        reason: e.to_string(),
    })
}

/// User + system CPU time of process `pid`, from `/proc/PID/stat` (fields
/// 14 and 15, in clock ticks); `None` where /proc does not have it.
pub fn process_cpu(pid: u32) -> Option<Duration> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    parse_proc_stat_cpu(&stat, clock_ticks_per_second())
}

fn clock_ticks_per_second() -> u64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as u64
    } else {
        100
    }
}

/// utime + stime of one `/proc/PID/stat` line. The command name (field 2)
/// is in parentheses and may hold spaces, so fields count from the last `)`.
fn parse_proc_stat_cpu(stat: &str, ticks_per_second: u64) -> Option<Duration> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace();
    // After ")": field 3 (state) is the first; utime is field 14.
    let utime: u64 = fields.nth(11)?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some(Duration::from_secs_f64(
        (utime + stime) as f64 / ticks_per_second as f64,
    ))
}

#[cfg(test)]
mod cpu_tests {
    use super::*;

    #[test]
    fn proc_stat_cpu_counts_user_and_system_ticks() {
        let line =
            "4242 (mast sim) S 1 4242 4242 0 -1 4194304 900 0 0 0 250 50 0 0 20 0 9 0 1234 0 0";
        assert_eq!(parse_proc_stat_cpu(line, 100), Some(Duration::from_secs(3)));
        assert_eq!(parse_proc_stat_cpu("4242 (x) S 1", 100), None);
        assert_eq!(parse_proc_stat_cpu("garbage", 100), None);
        // This process has used some CPU by now.
        assert!(process_cpu(std::process::id()).is_some());
    }
}
