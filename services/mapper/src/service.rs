//! `mast-mapper` on the bus: one [`EnvMapper`] per env, fed by the sim's
//! observations, publishing each observation's egocentric maps on
//! `{ns}/mapper/{env}/map` with the observation's header.
//!
//! Observations are applied in step order per env; a late one is ignored,
//! a malformed one is dropped and counted by kind. A repeat of the latest
//! observation (the sim re-sends while it waits for an action) is not
//! applied again, but its map is published again, byte-identical, so a
//! service that subscribed late still gets it.

use crate::map::{EnvMapper, MapperConfig};
use mast_bus::{encoding_of, BusConfig, BusError, Rejects};
use mast_msgs::ServiceState;
use mast_msgs::{decode, encode, Keys, MapMsg, Observation, Status};
use mast_telemetry::{entities, Telemetry, TelemetryConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Everything `mast-mapper` reads from its configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MapperServiceConfig {
    /// Stamped on the status heartbeat. Default `run-0`.
    pub run_id: String,
    pub bus: BusConfig,
    pub mapper: MapperConfig,
    /// Status heartbeat period, ms. Default 1000.
    pub status_period_ms: u64,
    /// Rerun logging (off by default).
    pub telemetry: TelemetryConfig,
}

impl Default for MapperServiceConfig {
    fn default() -> Self {
        MapperServiceConfig {
            run_id: "run-0".into(),
            bus: BusConfig::default(),
            mapper: MapperConfig::default(),
            status_period_ms: 1000,
            telemetry: TelemetryConfig::default(),
        }
    }
}

/// Observations wait here; a flood beyond this is dropped and counted.
const INBOX: usize = 4096;

/// Runs the mapper until `shutdown` resolves.
pub async fn run(
    cfg: MapperServiceConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), BusError> {
    cfg.mapper.validate().map_err(BusError::Service)?;
    let keys = Keys::new(&cfg.bus.namespace)
        .map_err(|e| BusError::Service(format!("bus.namespace: {e}")))?;
    let telemetry = Telemetry::start("mapper", &cfg.run_id, &cfg.telemetry)
        .map_err(|e| BusError::Service(e.to_string()))?;
    let session = mast_bus::open_session(&cfg.bus).await?;
    let zerr = |e: zenoh::Error| BusError::Zenoh(e.to_string());
    let obs_sub = mast_bus::subscribe(&session, &keys.obs_all(), INBOX).await?;
    let rejects = Rejects::new();
    let mut envs: BTreeMap<u32, EnvMapper> = BTreeMap::new();
    // Each env's latest map, for re-sending on a repeated observation.
    let mut last: BTreeMap<u32, (mast_msgs::Header, Vec<u8>)> = BTreeMap::new();
    let mut counters: BTreeMap<String, u64> = BTreeMap::new();
    let mut tick = tokio::time::interval(Duration::from_millis(cfg.status_period_ms.max(50)));
    let status_key = keys.status("mapper");
    let started = Instant::now();
    let mut input = mast_bus::IdleWatch::new(format!("observations on {}", keys.obs_all()));
    tracing::info!(
        "mapping {} into {}x{} maps of {} m cells",
        keys.obs_all(),
        2 * cfg.mapper.radius,
        2 * cfg.mapper.radius,
        cfg.mapper.cell_size
    );
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            s = obs_sub.recv_async() => {
                let Ok(sample) = s else { break };
                let key = sample.key_expr().to_string();
                let obs: Observation = match decode(&sample.payload().to_bytes()) {
                    Ok(o) => o,
                    Err(e) => {
                        rejects.reject(&format!("obs/{}", e.kind()), &format!("{key}: {e}"));
                        continue;
                    }
                };
                input.seen();
                if keys.env_of(&key) != Some(obs.header.env_id) {
                    rejects.reject("obs/key-mismatch", &format!("{key} carries env {}", obs.header.env_id));
                    continue;
                }
                let env = obs.header.env_id;
                let mapper = envs.entry(env).or_insert_with(|| EnvMapper::new(cfg.mapper.clone()));
                let map: MapMsg = match tokio::task::block_in_place(|| mapper.update(&obs)) {
                    Ok(Some(m)) => m,
                    Ok(None) => {
                        *counters.entry("repeats".into()).or_default() += 1;
                        if let Some((_, bytes)) = last.get(&env).filter(|(h, _)| *h == obs.header) {
                            session
                                .put(keys.map(env), bytes.clone())
                                .encoding(encoding_of::<MapMsg>())
                                .congestion_control(zenoh::qos::CongestionControl::Block)
                                .await
                                .map_err(zerr)?;
                            *counters.entry("republished".into()).or_default() += 1;
                        }
                        continue;
                    }
                    Err(e) => {
                        rejects.reject(&format!("obs/{}", e.kind()), &format!("env {env} episode {} step {}: {e}", obs.header.episode_id, obs.header.step));
                        continue;
                    }
                };
                if telemetry.wants_env(env) {
                    let m = map.clone();
                    telemetry.log(move |l| entities::log_map(l, &m));
                }
                let bytes = encode(&map);
                session
                    .put(keys.map(env), bytes.clone())
                    .encoding(encoding_of::<MapMsg>())
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .await
                    .map_err(zerr)?;
                last.insert(env, (map.header, bytes));
                *counters.entry("maps".into()).or_default() += 1;
            }
            _ = tick.tick() => {
                let maps = counters.get("maps").copied().unwrap_or(0);
                let waiting = input.check();
                let mut all = counters.clone();
                for (k, v) in rejects.snapshot() {
                    all.insert(format!("dropped/{k}"), v);
                }
                if telemetry.enabled() {
                    all.insert("telemetry/dropped".into(), telemetry.dropped());
                }
                let state = if maps == 0 || waiting { ServiceState::Waiting } else { ServiceState::Running };
                let detail = format!(
                    "{maps} maps ({:.1}/s) for {} envs",
                    maps as f64 / started.elapsed().as_secs_f64().max(1e-9),
                    envs.len()
                );
                let mut status = Status::new("mapper", &cfg.run_id, state, detail);
                status.counters = all;
                mast_bus::publish(&session, &status_key, &status).await?;
            }
        }
    }
    tracing::info!(
        "stopping after {} maps",
        counters.get("maps").copied().unwrap_or(0)
    );
    telemetry.close();
    drop(obs_sub);
    mast_bus::close(session).await;
    Ok(())
}
