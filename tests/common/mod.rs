//! Helpers shared by the end-to-end tests: service binaries, free loopback
//! ports, a router session, and a child process that is stopped on drop.

#![allow(dead_code)]

pub mod watch;

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A service binary built next to the test executable's target directory.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let dir = exe.parent().and_then(|d| d.parent()).expect("target dir");
    let path = dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.is_file(),
        "{} is missing: build the workspace first (cargo build --release --workspace)",
        path.display()
    );
    path
}

/// The Python interpreter of the project's venv: `MAST_PYTHON` (set by
/// scripts/test), else `.venv/bin/python`, where scripts/python-env
/// installs the reference MCAP reader, the Rerun SDK and eclipse-zenoh.
pub fn python() -> PathBuf {
    let p = std::env::var_os("MAST_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"));
    assert!(
        p.is_file(),
        "{} is missing: run ./scripts/python-env (scripts/test does)",
        p.display()
    );
    p
}

/// Service flags for a run on the tiny task (configs/tiny.toml) joined to
/// the router at `connect` under `namespace`, with `--set` for each of
/// `settings`.
pub fn tiny_task_args(connect: &str, namespace: &str, settings: &[String]) -> Vec<String> {
    let mut args = connect_args(connect, namespace, settings);
    args.extend([
        "--config".into(),
        format!("{}/configs/tiny.toml", env!("CARGO_MANIFEST_DIR")),
    ]);
    args
}

/// `--connect connect --namespace namespace`, then `--set` for each of
/// `settings`.
fn connect_args(connect: &str, namespace: &str, settings: &[impl AsRef<str>]) -> Vec<String> {
    let mut args: Vec<String> = vec![
        "--connect".into(),
        connect.into(),
        "--namespace".into(),
        namespace.into(),
    ];
    for s in settings {
        args.extend(["--set".to_string(), s.as_ref().to_string()]);
    }
    args
}

/// Service flags joining the router on loopback `port` under
/// `namespace`, with `--set` for each of `settings`.
#[allow(dead_code)]
pub fn bus_args(port: u16, namespace: &str, settings: &[&str]) -> Vec<String> {
    connect_args(&format!("tcp/127.0.0.1:{port}"), namespace, settings)
}

/// The ERROR lines of a run's output (a service's log line, or Zenoh's):
/// a normal run and its shutdown must print none.
#[allow(dead_code)]
pub fn error_lines(output: &str) -> Vec<&str> {
    output.lines().filter(|l| l.contains(" ERROR ")).collect()
}

/// A loopback TCP port that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// A router session listening on `tcp/127.0.0.1:{port}`.
pub async fn router(port: u16) -> zenoh::Session {
    mast::launcher::open_router(&format!("tcp/127.0.0.1:{port}"))
        .await
        .expect("router session")
}

/// A subscriber that queues samples.
pub type Sub = mast_bus::QueuedSubscriber;

/// Subscribes `session` to `key` with a queue of `capacity` samples.
#[allow(dead_code)]
pub async fn subscribe(session: &zenoh::Session, key: &str, capacity: usize) -> Sub {
    mast_bus::subscribe(session, key, capacity)
        .await
        .unwrap_or_else(|e| panic!("subscribe {key}: {e}"))
}

/// The next message on `sub` (within 60 s), checked to carry `M`'s encoding
/// and decoded.
pub async fn recv<M: mast_msgs::Message>(sub: &Sub) -> M {
    let sample = tokio::time::timeout(Duration::from_secs(60), sub.recv_async())
        .await
        .unwrap_or_else(|_| panic!("a {} within 60 s", M::NAME))
        .expect("subscriber open");
    assert_eq!(
        sample.encoding().to_string(),
        mast_bus::encoding_of::<M>().to_string(),
        "messages say they are CBOR with their schema"
    );
    mast_msgs::decode(&sample.payload().to_bytes()).expect("a valid message")
}

/// Waits (up to `limit`: a liveness guard, never a timing assertion) until
/// `progress()` reaches `n`, polling every 100 ms; panics with `what` and
/// the progress made.
#[allow(dead_code)]
pub async fn wait_for_progress(
    what: &str,
    limit: Duration,
    n: usize,
    progress: impl Fn() -> usize,
) {
    let deadline = Instant::now() + limit;
    loop {
        let got = progress();
        if got >= n {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{what}: the run did not go on ({got} of {n} within {limit:?})"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The counters of the first trainer status on `sub` (within `limit`)
/// that pass `ok`; statuses that do not decode are passed over.
#[allow(dead_code)]
pub async fn trainer_counters(
    sub: &Sub,
    what: &str,
    limit: Duration,
    ok: impl Fn(&std::collections::BTreeMap<String, u64>) -> bool,
) -> std::collections::BTreeMap<String, u64> {
    let deadline = Instant::now() + limit;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(s)) = tokio::time::timeout(left, sub.recv_async()).await else {
            panic!("{what}: no such trainer status within {limit:?}");
        };
        if let Ok(st) = mast_msgs::decode::<mast_msgs::Status>(&s.payload().to_bytes()) {
            if ok(&st.counters) {
                return st.counters;
            }
        }
    }
}

/// A child process, SIGTERMed (then killed) when dropped.
pub struct Service {
    pub child: Child,
}

impl Service {
    pub fn spawn(bin: &str, args: &[String]) -> Service {
        let child = Command::new(binary(bin))
            .args(args)
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {bin}: {e}"));
        Service { child }
    }

    /// Starts `bin` with its stderr (the log) into the file `log` and its
    /// stdout discarded.
    pub fn spawn_logged(bin: &str, args: &[String], log: &std::path::Path) -> Service {
        let stderr = std::fs::File::create(log)
            .unwrap_or_else(|e| panic!("cannot create {}: {e}", log.display()));
        let child = Command::new(binary(bin))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {bin}: {e}"));
        Service { child }
    }

    /// Whether the process is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// SIGKILL, and the exit reaped.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Sends SIGTERM and waits (up to `limit`) for the exit status.
    pub fn terminate(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        // SAFETY: kill(2) on our own child.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let start = Instant::now();
        while start.elapsed() < limit {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.terminate(Duration::from_secs(5));
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
