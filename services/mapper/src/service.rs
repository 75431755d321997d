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
use mast_bus::events::{self, Flow, Inputs, Service};
use mast_bus::feed::LiveChange;
use mast_bus::replica::routed_to;
use mast_bus::{BusConfig, BusError, EnvFeed, FeedTopic, Node, Routed};
use mast_msgs::{decode, encode, MapMsg, Observation, ServiceState, Settings};
use mast_telemetry::{entities, Telemetry, TelemetryConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Duration;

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
    let telemetry = Telemetry::start("mapper", &cfg.run_id, &cfg.telemetry)
        .map_err(|e| BusError::Service(e.to_string()))?;
    let mut node = Node::open("mapper", &cfg.run_id, &cfg.bus)
        .await?
        .with_heartbeat(Duration::from_millis(cfg.status_period_ms));
    let side = 2 * cfg.mapper.radius;
    node.agree([(Settings::MAP.to_string(), Settings::size(side, side))].into())
        .await?;
    // Subscribed first (to the envs sims may route here), then announced:
    // sims route envs here from now on.
    let feed = EnvFeed::open(&node, Routed::Mapper, &[FeedTopic::observations(INBOX)]).await?;
    let inputs = Inputs::new()
        .with(feed.receiver(0).clone(), Input::Observation)
        .with(feed.changes().clone(), Input::Replica);
    node.announce().await?;
    let tick = node.heartbeat();
    tracing::info!(
        "mapping {} into {}x{} maps of {} m cells",
        node.keys().obs_all(),
        2 * cfg.mapper.radius,
        2 * cfg.mapper.radius,
        cfg.mapper.cell_size
    );
    let mut mapper = Mapper {
        input: mast_bus::IdleWatch::new(format!("observations on {}", node.keys().obs_all())),
        cfg: cfg.mapper,
        node,
        telemetry,
        envs: BTreeMap::new(),
        last: BTreeMap::new(),
        feed,
    };
    events::run(&mut mapper, inputs, tick, shutdown).await?;
    tracing::info!("stopping after {} maps", mapper.node.counter("maps"));
    mapper.telemetry.close();
    drop(mapper.feed);
    mapper.node.close().await;
    Ok(())
}

/// What the mapper hears.
enum Input {
    /// A sim's observation.
    Observation(zenoh::sample::Sample),
    /// A replica appearing or going (which envs may be routed here).
    Replica(LiveChange),
}

impl Service for Mapper {
    type Input = Input;
    type Error = BusError;

    async fn on_inputs(&mut self, inputs: Vec<Input>) -> Result<Flow, BusError> {
        for input in inputs {
            match input {
                Input::Observation(sample) => self.on_observation(sample).await?,
                Input::Replica(change) => self.feed.on_change(change).await?,
            }
        }
        self.feed.apply().await?;
        Ok(Flow::Go)
    }

    async fn on_heartbeat(&mut self) -> Result<Flow, BusError> {
        self.on_tick().await?;
        self.feed.apply().await?;
        Ok(Flow::Go)
    }
}

/// The mapper's state between events: one [`EnvMapper`] per env.
struct Mapper {
    cfg: MapperConfig,
    node: Node,
    telemetry: Telemetry,
    envs: BTreeMap<u32, EnvMapper>,
    /// Each env's latest map, for re-sending on a repeated observation.
    last: BTreeMap<u32, (mast_msgs::Header, Vec<u8>)>,
    input: mast_bus::IdleWatch,
    /// The envs subscribed to.
    feed: EnvFeed,
}

impl Mapper {
    /// Applies an observation to its env's map and publishes the map (or,
    /// for a repeat of the latest, the same map again).
    async fn on_observation(&mut self, sample: zenoh::sample::Sample) -> Result<(), BusError> {
        let node = &mut self.node;
        let key = sample.key_expr().to_string();
        let routed_env = node.keys().env_of(&key);
        match routed_to(sample.attachment(), Routed::Mapper, node.replica()) {
            Ok(here) if sample.attachment().is_some() => {
                if let Some(e) = routed_env {
                    self.feed.served(e, here);
                }
                if !here {
                    // Another mapper replica maps this env (or none yet).
                    node.count("routed-elsewhere", 1);
                    return Ok(());
                }
            }
            Ok(_) => {}
            Err(e) => {
                node.reject("obs/route-malformed", &format!("{key}: {e}"));
                return Ok(());
            }
        }
        let obs: Observation = match decode(&sample.payload().to_bytes()) {
            Ok(o) => o,
            Err(e) => {
                node.reject(&format!("obs/{}", e.kind()), &format!("{key}: {e}"));
                return Ok(());
            }
        };
        self.input.seen();
        let env = obs.header.env_id;
        if node.keys().env_of(&key) != Some(env) {
            node.reject("obs/key-mismatch", &format!("{key} carries env {env}"));
            return Ok(());
        }
        let map_key = node.keys().map(env);
        let cfg = &self.cfg;
        let mapper = self
            .envs
            .entry(env)
            .or_insert_with(|| EnvMapper::new(cfg.clone()));
        let map: MapMsg = match tokio::task::block_in_place(|| mapper.update(&obs)) {
            Ok(Some(m)) => m,
            Ok(None) => {
                node.count("repeats", 1);
                if let Some((_, bytes)) = self.last.get(&env).filter(|(h, _)| *h == obs.header) {
                    node.put_encoded::<MapMsg>(&map_key, bytes.clone()).await?;
                    node.count("republished", 1);
                }
                return Ok(());
            }
            Err(e) => {
                let h = &obs.header;
                node.reject(
                    &format!("obs/{}", e.kind()),
                    &format!("env {env} episode {} step {}: {e}", h.episode_id, h.step),
                );
                return Ok(());
            }
        };
        if self.telemetry.wants_env(env) {
            let m = map.clone();
            self.telemetry.log(move |l| entities::log_map(l, &m));
        }
        let bytes = encode(&map);
        node.put_encoded::<MapMsg>(&map_key, bytes.clone()).await?;
        self.last.insert(env, (map.header, bytes));
        node.count("maps", 1);
        Ok(())
    }

    /// The status heartbeat.
    async fn on_tick(&mut self) -> Result<(), BusError> {
        let maps = self.node.counter("maps");
        let waiting = self.input.check();
        let state = if maps == 0 || waiting {
            ServiceState::Waiting
        } else {
            ServiceState::Running
        };
        let detail = format!(
            "{maps} maps ({:.1}/s) for {} envs",
            self.node.per_second(maps),
            self.envs.len()
        );
        let mut status = self.node.status(state, detail);
        self.telemetry.count_into(&mut status.counters);
        self.node.send_status(&status).await
    }
}
