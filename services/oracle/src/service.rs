//! `mast oracle`: the oracle agent as a service on the bus. It takes the
//! policy's place: subscribes to observations, asks the sim's scene
//! queryable for each new episode's geodesic field, and publishes one action
//! per observation. Like the other services it publishes a status
//! heartbeat (`{ns}/oracle/status`, once a second: what `mast health
//! oracle` waits for) and says when the observations stop and come back.

use crate::guide::{OracleGuide, OracleParams};
use mast_bus::events::{self, Flow, Inputs, Service};
use mast_bus::{BusConfig, BusError, IdleWatch, Node};
use mast_msgs::{decode, ActionMsg, Header, Keys, Observation, SceneInfo, ServiceState};
use std::collections::{BTreeMap, HashSet};
use std::time::Duration;

/// Period of the status heartbeat.
const STATUS_PERIOD: Duration = Duration::from_secs(1);

/// Runs the oracle until `shutdown` resolves (or `max_episodes` finish).
/// `run_id` names the run in its status (the sim's run is whatever it
/// answers: actions carry the observation's run id).
pub async fn run(
    bus: BusConfig,
    run_id: &str,
    params: OracleParams,
    max_episodes: Option<u64>,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), BusError> {
    let mut node = Node::open("oracle", run_id, &bus)
        .await?
        .with_heartbeat(STATUS_PERIOD);
    // Present from the first heartbeat on, at 0.
    node.count("actions", 0);
    node.count("episodes", 0);
    let obs_sub = node.subscribe(&node.keys().obs_all(), 4096).await?;
    let tick = node.heartbeat();
    tracing::info!(
        "oracle waiting for observations on {}",
        node.keys().obs_all()
    );
    let mut oracle = OracleService {
        input: IdleWatch::new(format!("observations on {}", node.keys().obs_all())),
        node,
        params,
        max_episodes,
        guides: BTreeMap::new(),
        answered: HashSet::new(),
    };
    let inputs = Inputs::new().with((*obs_sub).clone(), |s| s);
    events::run(&mut oracle, inputs, tick, shutdown).await?;
    drop(obs_sub);
    oracle.node.close().await;
    Ok(())
}

impl Service for OracleService {
    /// A sim's observation: the oracle hears nothing else.
    type Input = zenoh::sample::Sample;
    type Error = BusError;

    async fn on_inputs(&mut self, inputs: Vec<zenoh::sample::Sample>) -> Result<Flow, BusError> {
        for s in inputs {
            if self.on_observation(&s).await? == Flow::Stop {
                return Ok(Flow::Stop);
            }
        }
        Ok(Flow::Go)
    }

    async fn on_heartbeat(&mut self) -> Result<Flow, BusError> {
        self.on_tick().await
    }
}

/// The oracle's state between events.
struct OracleService {
    node: Node,
    params: OracleParams,
    /// Stop once this many episodes have finished.
    max_episodes: Option<u64>,
    /// Each env's guide for its current episode.
    guides: BTreeMap<u32, OracleGuide>,
    /// (env, episode, step) already answered: a re-sent observation gets
    /// no second action.
    answered: HashSet<(u32, u64, u32)>,
    input: IdleWatch,
}

impl OracleService {
    /// Answers an observation with the guide's action (fetching the guide
    /// for a new episode first); a finished episode is counted.
    async fn on_observation(&mut self, sample: &zenoh::sample::Sample) -> Result<Flow, BusError> {
        self.input.seen();
        let obs: Observation = match decode(&sample.payload().to_bytes()) {
            Ok(o) => o,
            Err(e) => {
                self.node.reject(&format!("obs/{}", e.kind()), &e);
                return Ok(Flow::Go);
            }
        };
        let h = obs.header;
        if obs.done {
            self.node.count("episodes", 1);
            let finished = self.node.counter("episodes");
            if self.max_episodes.is_some_and(|n| finished >= n) {
                tracing::info!("oracle: {finished} episodes done");
                return Ok(Flow::Stop);
            }
            return Ok(Flow::Go);
        }
        if !self.answered.insert((h.env_id, h.episode_id, h.step)) {
            return Ok(Flow::Go);
        }
        if self
            .guides
            .get(&h.env_id)
            .is_none_or(|g| g.episode_id != h.episode_id)
        {
            let keys = self.node.keys();
            match fetch_guide(
                self.node.session(),
                keys,
                h.env_id,
                h.episode_id,
                &self.params,
            )
            .await
            {
                Ok(g) => {
                    self.guides.insert(h.env_id, g);
                }
                Err(e) => {
                    self.node.reject("scene/unavailable", &e);
                    // Answered once the scene is there, when it comes again.
                    self.answered.remove(&(h.env_id, h.episode_id, h.step));
                    return Ok(Flow::Go);
                }
            }
        }
        let action =
            self.guides[&h.env_id].act(obs.pose.position[0], obs.pose.position[2], obs.pose.yaw);
        let msg = ActionMsg {
            header: Header::new(&h.run_id, h.env_id, h.episode_id, h.step),
            action: action as u8,
            behaviour: None,
        };
        self.node
            .put(&self.node.keys().action(h.env_id), &msg)
            .await?;
        self.node.count("actions", 1);
        // Forget answered steps of old episodes.
        self.answered
            .retain(|&(e, ep, _)| e != h.env_id || ep == h.episode_id);
        Ok(Flow::Go)
    }

    /// The status heartbeat.
    async fn on_tick(&mut self) -> Result<Flow, BusError> {
        let state = if self.input.check() {
            ServiceState::Waiting
        } else {
            ServiceState::Running
        };
        let detail = format!(
            "{} actions, {} episodes",
            self.node.counter("actions"),
            self.node.counter("episodes")
        );
        self.node
            .send_status(&self.node.status(state, detail))
            .await?;
        Ok(Flow::Go)
    }
}

async fn fetch_guide(
    session: &zenoh::Session,
    keys: &Keys,
    env: u32,
    episode_id: u64,
    params: &OracleParams,
) -> Result<OracleGuide, String> {
    let replies = session
        .get(keys.scene(env))
        .timeout(Duration::from_secs(10))
        .await
        .map_err(|e| e.to_string())?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| format!("no reply from {}", keys.scene(env)))?;
    let sample = reply
        .result()
        .map_err(|e| format!("scene query for env {env} failed: {e:?}"))?;
    let info: SceneInfo = decode(&sample.payload().to_bytes()).map_err(|e| e.to_string())?;
    if info.episode.episode_id != episode_id {
        return Err(format!(
            "env {env}: the sim is on episode {}, the observation was for {episode_id}",
            info.episode.episode_id
        ));
    }
    OracleGuide::new(&info, params.clone()).map_err(|e| e.to_string())
}
