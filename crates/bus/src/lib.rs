//! What every service shares to sit on the bus. A service opens one
//! [`Node`] (its session, keys, typed publishing, counters, reject counts
//! and status heartbeat), runs its loop with [`events::run`] (its inputs,
//! heartbeat and shutdown as the events of its [`events::Service`]) and
//! its `main` is [`main_support::service_main`].
//! Beneath them: the layered configuration ([`config`]), opening a Zenoh
//! session from it ([`session`]), who may publish what on a secured bus
//! ([`acl`]), typed publishing with the right encoding ([`publish`]),
//! counting and logging bad input once per kind ([`Rejects`]), saying when
//! an input went silent ([`IdleWatch`]), replicas sharing the work
//! ([`replica`]) once they agree on their settings ([`agreement`]), each
//! hearing only the envs that may be routed to it ([`feed`]), and log
//! set-up ([`init_logging`]).

pub mod acl;
pub mod agreement;
pub mod config;
pub mod events;
pub mod feed;
pub mod idle;
pub mod main_support;
pub mod node;
pub mod rejects;
pub mod replica;
pub mod session;
#[cfg(test)]
mod test_bus;

pub use config::{BusConfig, CommonArgs, ConfigError, Mode, TlsConfig};
pub use feed::{EnvFeed, FeedTopic};
pub use idle::IdleWatch;
pub use node::Node;
pub use rejects::Rejects;
pub use replica::{EnvBlock, ReplicaId, Routed};
pub use session::{
    close, encoding_of, open_session, publish, subscribe, BusError, QueuedSubscriber, CLOSE_GRACE,
};

/// Resolves on Ctrl-C (SIGINT) or SIGTERM (what `docker stop` and `mast up`
/// send), whichever comes first.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Runs a service's bus loop on a multi-threaded Tokio runtime until it
/// returns; the loop gets [`shutdown_signal`] to stop on. What every
/// service binary's `serve` does.
pub fn serve<Fut, E>(
    service: impl FnOnce(std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>) -> Fut,
) -> Result<(), String>
where
    Fut: std::future::Future<Output = Result<(), E>>,
    E: std::fmt::Display,
{
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    rt.block_on(service(Box::pin(shutdown_signal())))
        .map_err(|e| e.to_string())
}

/// Sets up `tracing` output for a service: `RUST_LOG` (default `info`, with
/// Zenoh's own chatter at `warn`) to stderr.
pub fn init_logging() {
    init_logging_to(std::io::stderr);
}

/// [`init_logging`] with another writer for the formatted lines (the
/// launcher's, which keeps its progress bar drawn under them). Colours
/// follow whether stderr is a terminal.
pub fn init_logging_to<W>(writer: W)
where
    W: for<'w> tracing_subscriber::fmt::MakeWriter<'w> + Send + Sync + 'static,
{
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn,zenoh_transport=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(writer)
        .try_init();
}
