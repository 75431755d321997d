//! `mast oracle`: the oracle agent as a service on the bus. It takes the
//! policy's place: subscribes to observations, asks the sim's scene
//! queryable for each new episode's geodesic field, and publishes one action
//! per observation. Like the other services it publishes a status
//! heartbeat (`{ns}/oracle/status`, once a second: what `mast health
//! oracle` waits for) and says when the observations stop and come back.

use crate::oracle::{OracleGuide, OracleParams};
use mast_bus::{BusConfig, BusError, Node};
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
    let keys = node.keys().clone();
    let obs_sub = node.subscribe(&keys.obs_all(), 4096).await?;
    let mut guides: BTreeMap<u32, OracleGuide> = BTreeMap::new();
    let mut answered: HashSet<(u32, u64, u32)> = HashSet::new();
    let mut input = mast_bus::IdleWatch::new(format!("observations on {}", keys.obs_all()));
    let mut tick = node.heartbeat();
    tracing::info!("oracle waiting for observations on {}", keys.obs_all());
    tokio::pin!(shutdown);
    loop {
        let sample = tokio::select! {
            _ = &mut shutdown => break,
            s = obs_sub.recv_async() => match s { Ok(s) => s, Err(_) => break },
            _ = tick.tick() => {
                let waiting = input.check();
                let state = if waiting { ServiceState::Waiting } else { ServiceState::Running };
                let detail = format!("{} actions, {} episodes", node.counter("actions"), node.counter("episodes"));
                node.send_status(&node.status(state, detail)).await?;
                continue;
            }
        };
        input.seen();
        let obs: Observation = match decode(&sample.payload().to_bytes()) {
            Ok(o) => o,
            Err(e) => {
                node.reject(&format!("obs/{}", e.kind()), &e);
                continue;
            }
        };
        let h = obs.header.clone();
        if obs.done {
            node.count("episodes", 1);
            let finished = node.counter("episodes");
            if max_episodes.is_some_and(|n| finished >= n) {
                tracing::info!("oracle: {finished} episodes done");
                break;
            }
            continue;
        }
        // Re-sent observations are answered once.
        if !answered.insert((h.env_id, h.episode_id, h.step)) {
            continue;
        }
        if guides
            .get(&h.env_id)
            .is_none_or(|g| g.episode_id != h.episode_id)
        {
            match fetch_guide(node.session(), &keys, h.env_id, h.episode_id, &params).await {
                Ok(g) => {
                    guides.insert(h.env_id, g);
                }
                Err(e) => {
                    node.reject("scene/unavailable", &e);
                    answered.remove(&(h.env_id, h.episode_id, h.step));
                    continue;
                }
            }
        }
        let guide = &guides[&h.env_id];
        let action = guide.act(obs.pose.position[0], obs.pose.position[2], obs.pose.yaw);
        let msg = ActionMsg {
            header: Header::new(&h.run_id, h.env_id, h.episode_id, h.step),
            action: action as u8,
            behaviour: None,
        };
        node.put(&keys.action(h.env_id), &msg).await?;
        node.count("actions", 1);
        // Forget answered steps of old episodes.
        answered.retain(|&(e, ep, _)| e != h.env_id || ep == h.episode_id);
    }
    drop(obs_sub);
    node.close().await;
    Ok(())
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
