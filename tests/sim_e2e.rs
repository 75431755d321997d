//! End to end over Zenoh: `mast-sim` in its own process, this test as the
//! agent. It decodes observations, drives an episode to success along the
//! geodesic field from the sim's scene queryable, and checks the step
//! sequence, the reward terms, STOP, SPL, that bad actions are dropped
//! without harm, and a clean exit on SIGTERM.

mod common;

use common::{free_port, recv, router, Service, Sub};
use mast_oracle::{OracleGuide, OracleParams};

use mast_msgs::{
    decode, encode, Action, ActionMsg, EpisodeEnd, Header, Keys, Observation, SceneInfo, Status,
};
use std::time::Duration;

const NS: &str = "e2e/sim";
const RUN: &str = "run-e2e";

async fn next_obs(sub: &Sub) -> Observation {
    recv(sub).await
}

async fn send(session: &zenoh::Session, keys: &Keys, env: u32, bytes: Vec<u8>) {
    session.put(keys.action(env), bytes).await.expect("put");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_drives_an_episode_to_success_over_zenoh() {
    let port = free_port();
    let session = router(port).await;
    let keys = Keys::new(NS).unwrap();
    let obs_sub = common::subscribe(&session, &keys.obs(0), 256).await;
    let end_sub = common::subscribe(&session, &keys.episode_end(0), 16).await;
    let status_sub = common::subscribe(&session, &keys.status("sim"), 64).await;
    let mut args = common::bus_args(
        port,
        NS,
        &[
            "sim.num_envs=1",
            "sim.split=\"val\"",
            "sim.camera.width=64",
            "sim.camera.height=48",
            "sim.action_timeout_ms=500",
        ],
    );
    args.extend(["--run-id".into(), RUN.into()]);
    let mut sim = Service::spawn("mast-sim", &args);

    // Step 0 of episode 0 (re-sent until we answer: a late subscriber still gets it).
    let first = next_obs(&obs_sub).await;
    assert_eq!(
        (
            first.header.run_id.as_str(),
            first.header.env_id,
            first.header.episode_id,
            first.header.step
        ),
        (RUN, 0, 0, 0)
    );
    assert_eq!(first.rgb.shape, vec![48, 64, 3]);
    assert_eq!(first.depth.shape, vec![48, 64, 1]);
    assert_eq!(first.reward, Default::default());
    assert!(!first.done && first.metrics.is_none());
    let depth = first.depth.to_f32().unwrap();
    assert!(depth.iter().all(|d| (0.0..=10.0).contains(d)));
    assert!(first.semantic.as_u8().unwrap().iter().all(|&c| c <= 41));

    // The scene queryable answers with this episode's field.
    let replies = session
        .get(keys.scene(0))
        .timeout(Duration::from_secs(20))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("a scene reply");
    let info: SceneInfo = decode(&reply.result().expect("ok reply").payload().to_bytes()).unwrap();
    assert_eq!(info.episode.episode_id, 0);
    assert_eq!(info.episode.episode.split, "val");
    let l = info.episode.geodesic_distance;
    assert!((1.0..=30.0).contains(&l));
    let guide = OracleGuide::new(&info, OracleParams::default()).unwrap();

    // Garbage, a foreign run, a wrong step and a bad index are dropped.
    send(&session, &keys, 0, b"\x00not cbor".to_vec()).await;
    let mut foreign = ActionMsg {
        header: Header::new("other-run", 0, 0, 0),
        action: 1,
        behaviour: None,
    };
    send(&session, &keys, 0, encode(&foreign)).await;
    foreign.header = Header::new(RUN, 0, 0, 7);
    send(&session, &keys, 0, encode(&foreign)).await;
    foreign.header = Header::new(RUN, 0, 0, 0);
    foreign.action = 9;
    send(&session, &keys, 0, encode(&foreign)).await;

    // Drive: one action per observation, following the geodesic field.
    let mut obs = first;
    let mut progress = 0.0f32;
    let mut steps = 0u32;
    let final_obs = loop {
        let a = guide.act(obs.pose.position[0], obs.pose.position[2], obs.pose.yaw);
        let msg = ActionMsg {
            header: obs.header.clone(),
            action: a as u8,
            behaviour: None,
        };
        send(&session, &keys, 0, encode(&msg)).await;
        // Skip re-sent copies of the observation we just answered.
        let next = loop {
            let o = next_obs(&obs_sub).await;
            if o.header != obs.header {
                break o;
            }
        };
        steps += 1;
        assert_eq!(next.header.episode_id, 0);
        assert_eq!(
            next.header.step,
            obs.header.step + 1,
            "steps advance one at a time"
        );
        assert!((next.reward.slack + 0.01).abs() < 1e-6);
        if a == Action::TurnLeft || a == Action::TurnRight {
            assert_eq!(next.pose.position, obs.pose.position, "turns do not move");
        }
        progress += next.reward.progress;
        obs = next;
        if obs.done {
            break obs.clone();
        }
        assert!(
            steps < 500,
            "the oracle should arrive well within 500 steps"
        );
    };
    let m = final_obs.metrics.expect("metrics on the final observation");
    assert!(m.success, "{m:?}");
    assert_eq!(final_obs.reward.success, 2.5);
    assert_eq!(m.steps, steps);
    // SPL = l / max(l, p): near 1 for a shortest path walked in 0.25 m steps and 10° turns.
    assert!(m.spl > 0.9 && m.spl <= 1.0, "{m:?}");
    assert!((m.spl - l / l.max(m.path_length)).abs() < 1e-5);
    // Progress terms add up to the distance covered.
    assert!(
        (progress - (l - m.distance_to_goal)).abs() < 0.02,
        "{progress} vs {l} - {}",
        m.distance_to_goal
    );

    // The next episode starts at step 0; its report came on the small topic.
    let next = next_obs(&obs_sub).await;
    assert_eq!((next.header.episode_id, next.header.step), (1, 0));
    let end = tokio::time::timeout(Duration::from_secs(10), end_sub.recv_async())
        .await
        .unwrap()
        .unwrap();
    let end: EpisodeEnd = decode(&end.payload().to_bytes()).unwrap();
    assert_eq!(end.metrics, m);

    // The status heartbeat counted every bad action by kind.
    let mut seen = std::collections::BTreeMap::new();
    for _ in 0..20 {
        let s = tokio::time::timeout(Duration::from_secs(10), status_sub.recv_async())
            .await
            .unwrap()
            .unwrap();
        let st: Status = decode(&s.payload().to_bytes()).unwrap();
        seen = st.counters;
        if seen.get("steps").copied().unwrap_or(0) >= steps as u64
            && seen.contains_key("dropped/action/invalid")
        {
            break;
        }
    }
    for kind in [
        "dropped/action/malformed",
        "dropped/action/foreign-run",
        "dropped/action/stale",
        "dropped/action/invalid",
    ] {
        assert!(
            seen.get(kind).copied().unwrap_or(0) >= 1,
            "{kind} not counted: {seen:?}"
        );
    }

    let status = sim
        .terminate(Duration::from_secs(10))
        .expect("sim exits on SIGTERM");
    assert!(status.success(), "sim exited with {status}");
}
