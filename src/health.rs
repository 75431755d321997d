//! `mast health SERVICE`: whether a service of a running system is alive,
//! for container health checks and scripts. It joins the bus like any
//! service (same `[bus]` settings, so a container's `MAST_BUS__*` apply)
//! and waits for the service's status heartbeat (`{ns}/{service}/status`,
//! published every `status_period_ms`, 1 s by default). Healthy: a status
//! arrives within the timeout, for this run id when one is set, in a state
//! other than `stopping`, and with `--this-host` from a replica on this
//! host (`bus.host`, default the host name): where several replicas of a
//! service run, as under `docker compose --scale`, each container then
//! checks its own. `router` is healthy when a client session to it opens.

use mast_bus::config::Mode;
use mast_bus::BusConfig;
use mast_msgs::{decode, Keys, Status};
use std::time::Duration;

/// Why a service is not healthy.
#[derive(Debug, thiserror::Error)]
pub enum Unhealthy {
    #[error("cannot join the bus: {0}")]
    Bus(String),
    #[error("no status from {service}{on} on {key} within {waited:.1} s")]
    Silent {
        service: String,
        /// ` on host H` with `--this-host`, else empty.
        on: String,
        key: String,
        waited: f32,
    },
    #[error("{service} is stopping: {detail}")]
    Stopping { service: String, detail: String },
}

/// Checks `service` and returns its status line (`state: detail`).
/// `run_id` empty accepts any run; `host` set accepts only a replica on
/// that host.
pub async fn check(
    bus: &BusConfig,
    run_id: &str,
    service: &str,
    host: Option<&str>,
    timeout: Duration,
) -> Result<String, Unhealthy> {
    let started = std::time::Instant::now();
    // A client of the router: a passing observer, and one that cannot
    // open without a router (a peer would open alone and prove nothing).
    let bus = BusConfig {
        mode: Mode::Client,
        listen: Vec::new(),
        // Zenoh's connect retries block the opening task: bound them in
        // Zenoh itself, not only by the timeout around it.
        connect_timeout_ms: timeout.as_millis().max(1) as i64,
        ..bus.clone()
    };
    let bus = &bus;
    // Joining retries with back-off while the router is away: bounded here.
    let session = tokio::time::timeout(timeout, mast_bus::open_session(bus))
        .await
        .map_err(|_| Unhealthy::Bus(format!("no router within {:.1} s", timeout.as_secs_f32())))?
        .map_err(|e| Unhealthy::Bus(e.to_string()))?;
    if service == "router" {
        let _ = session.close().await;
        return Ok("running: a session to the router opened".into());
    }
    let keys =
        Keys::new(&bus.namespace).map_err(|e| Unhealthy::Bus(format!("bus.namespace: {e}")))?;
    let key = keys.status(service);
    let sub = mast_bus::subscribe(&session, &key, 16)
        .await
        .map_err(|e| Unhealthy::Bus(e.to_string()))?;
    let result = loop {
        let left = timeout.saturating_sub(started.elapsed());
        let Ok(Ok(sample)) = tokio::time::timeout(left, sub.recv_async()).await else {
            break Err(Unhealthy::Silent {
                service: service.to_string(),
                on: host.map_or(String::new(), |h| format!(" on host {h}")),
                key,
                waited: started.elapsed().as_secs_f32(),
            });
        };
        // Statuses of other runs, or that do not decode, are not this service's.
        let Ok(st) = decode::<Status>(&sample.payload().to_bytes()) else {
            continue;
        };
        if !run_id.is_empty() && st.run_id != run_id {
            continue;
        }
        if host.is_some_and(|h| st.host != h) {
            continue;
        }
        break if st.state == mast_msgs::ServiceState::Stopping {
            Err(Unhealthy::Stopping {
                service: service.to_string(),
                detail: st.detail,
            })
        } else {
            Ok(format!("{}: {}", st.state, st.detail))
        };
    };
    let _ = session.close().await;
    result
}
