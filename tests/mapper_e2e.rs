//! Sim and mapper as processes over Zenoh, this test scripting the actions:
//! a map arrives for every observation, in step order, tagged with the
//! observation's header; coverage never decreases within an episode and
//! restarts with the next; malformed observations are dropped and counted
//! while the mapper keeps serving.

mod common;

use common::{free_port, recv, router, Service};
use mast_bus::encoding_of;
use mast_msgs::{encode, Action, ActionMsg, Keys, MapMsg, Observation, Status};
use std::collections::BTreeMap;

const NS: &str = "e2e/mapper";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn maps_follow_observations_and_coverage_grows_then_resets() {
    let port = free_port();
    let session = router(port).await;
    let keys = Keys::new(NS).unwrap();
    let obs_sub = common::subscribe(&session, &keys.obs(0), 256).await;
    let map_sub = common::subscribe(&session, &keys.map(0), 256).await;
    let status_sub = common::subscribe(&session, &keys.status("mapper"), 64).await;
    let sim_args = common::bus_args(
        port,
        NS,
        &[
            "sim.num_envs=1",
            "sim.split=\"val\"",
            "sim.camera.width=64",
            "sim.camera.height=64",
            "sim.action_timeout_ms=300",
        ],
    );
    let _mapper = Service::spawn("mast-mapper", &common::bus_args(port, NS, &[]));
    let _sim = Service::spawn("mast-sim", &sim_args);

    // A scripted episode: look around, walk, stop; then two steps of the next.
    let mut script = vec![Action::TurnLeft; 9];
    script.extend([Action::MoveForward; 4]);
    script.extend([Action::TurnRight; 6]);
    script.push(Action::Stop);
    script.extend([Action::TurnLeft, Action::TurnLeft]);

    let mut maps: Vec<MapMsg> = Vec::new();
    let mut obs: Observation = recv(&obs_sub).await;
    let mut script = script.into_iter();
    loop {
        // The map of this observation (skipping maps of earlier steps' re-sends).
        let map = loop {
            let m: MapMsg = recv(&map_sub).await;
            if m.header == obs.header {
                break m;
            }
            assert!(
                (m.header.episode_id, m.header.step) < (obs.header.episode_id, obs.header.step),
                "map {:?} ahead of observation {:?}",
                m.header,
                obs.header
            );
        };
        assert_eq!(map.episode, obs.episode);
        if let Some(prev) = maps.last() {
            assert!(
                (prev.header.episode_id, prev.header.step)
                    < (map.header.episode_id, map.header.step),
                "maps in step order"
            );
        }
        maps.push(map);
        if obs.done {
            // The next episode's first observation follows without an action.
            obs = recv(&obs_sub).await;
            continue;
        }
        let Some(a) = script.next() else { break };
        let msg = ActionMsg {
            header: obs.header.clone(),
            action: a as u8,
            behaviour: None,
        };
        session.put(keys.action(0), encode(&msg)).await.unwrap();
        obs = loop {
            let o: Observation = recv(&obs_sub).await;
            if o.header != obs.header {
                break o;
            }
        };
    }
    // 21 observations in episode 0 (steps 0..=20), then steps 0..=2 of episode 1.
    let per_episode = |e: u64| {
        maps.iter()
            .filter(|m| m.header.episode_id == e)
            .collect::<Vec<_>>()
    };
    let (first, second) = (per_episode(0), per_episode(1));
    assert_eq!(first.len(), 21);
    assert_eq!(second.len(), 3);
    for (k, m) in first.iter().enumerate() {
        assert_eq!(m.header.step, k as u32, "a map for every step, in order");
    }
    for w in first.windows(2).chain(second.windows(2)) {
        assert!(
            w[1].coverage.revealed >= w[0].coverage.revealed,
            "coverage never decreases"
        );
        assert_eq!(
            w[1].coverage.revealed,
            w[0].coverage.revealed + w[1].coverage.newly_revealed
        );
    }
    assert!(
        first.last().unwrap().coverage.revealed > first[0].coverage.revealed,
        "looking around reveals more"
    );
    assert_eq!(
        second[0].coverage.revealed, second[0].coverage.newly_revealed,
        "coverage restarts with the episode"
    );
    let r2 = 2 * 4u32; // the default radius
    assert_eq!(first[0].semantic.shape, vec![r2, r2]);
    assert!(
        first[0].semantic.to_u64().unwrap().iter().any(|&b| b != 0),
        "something is mapped at step 0"
    );

    // Malformed observations for other envs are dropped and counted; env 0
    // is still served. The mapper hears only envs a live sim holds
    // (mast_bus::feed): these are held by a sim on a host with no mapper.
    let _junk_sim = session
        .liveliness()
        .declare_token(keys.live_sim("junk-host", "feedfacefeedface", 5, 3))
        .await
        .unwrap();
    let mut nan = obs.clone();
    nan.header.env_id = 6;
    let mut depth = nan.depth.to_f32().unwrap();
    depth[10] = f32::NAN;
    nan.depth = mast_msgs::Tensor::from_f32(nan.depth.shape.clone(), &depth);
    let mut bad_class = obs.clone();
    bad_class.header.env_id = 7;
    let mut sem = bad_class.semantic.as_u8().unwrap().to_vec();
    sem[3] = 200;
    bad_class.semantic = mast_msgs::Tensor::from_u8(bad_class.semantic.shape.clone(), sem);
    let mut counters = BTreeMap::new();
    for _ in 0..30 {
        // Put again each time: the first may come before the mapper
        // subscribed to these envs.
        session
            .put(keys.obs(5), b"\x01garbage".to_vec())
            .encoding(encoding_of::<Observation>())
            .await
            .unwrap();
        session.put(keys.obs(6), encode(&nan)).await.unwrap();
        session.put(keys.obs(7), encode(&bad_class)).await.unwrap();
        let st: Status = recv(&status_sub).await;
        counters = st.counters;
        let dropped: u64 = counters
            .iter()
            .filter(|(k, _)| k.starts_with("dropped/"))
            .map(|(_, v)| v)
            .sum();
        if dropped >= 3 {
            break;
        }
    }
    assert!(
        counters.get("dropped/obs/malformed").copied().unwrap_or(0) >= 1,
        "{counters:?}"
    );
    let kinds = counters
        .keys()
        .filter(|k| k.starts_with("dropped/obs/"))
        .count();
    assert!(
        kinds >= 3,
        "NaN depth and unknown class are counted as their own kinds: {counters:?}"
    );

    // Still serving env 0: the next step gets its map.
    let msg = ActionMsg {
        header: obs.header.clone(),
        action: Action::TurnLeft as u8,
        behaviour: None,
    };
    session.put(keys.action(0), encode(&msg)).await.unwrap();
    let after = loop {
        let m: MapMsg = recv(&map_sub).await;
        if m.header.step == obs.header.step + 1 {
            break m;
        }
    };
    assert_eq!(after.header.episode_id, obs.header.episode_id);
}
