//! Bad input on every topic of a running system: the sim, the mapper, the
//! policy and the trainer (MaAST, so that every one of them reads maps or
//! observations) run, and a foreign publisher puts, on each topic they
//! read, bytes that are not CBOR, a message of a foreign protocol version,
//! and a well-formed message with a non-finite value: a policy gone wrong
//! (an action index 9, a NaN log-probability), a sim sending a NaN pose, a
//! weights message from the future. Each receiver rejects and counts every
//! kind (`dropped/<topic>/<kind>` in its status), none of them stops, and
//! the run goes on: the sim keeps stepping and the trainer keeps taking
//! transitions.

mod common;

use common::{free_port, router, Service};
use mast_msgs::{
    decode, encode, ActionMsg, BehaviourInfo, Header, Keys, MapMsg, Observation, Status,
    Tensor as Wire, WeightsMsg, PROTOCOL_VERSION,
};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

const NS: &str = "e2e/bad";
const FOREIGN_VERSION: u16 = PROTOCOL_VERSION + 41;

/// Every bad message, by key.
fn bad_messages(keys: &Keys, obs: &Observation, map: &MapMsg) -> Vec<(String, Vec<u8>)> {
    let garbage = b"\xff\x00 not CBOR at all".to_vec();
    let mut out = Vec::new();
    for key in [keys.obs(0), keys.map(0), keys.action(0), keys.weights()] {
        out.push((key, garbage.clone()));
    }
    // Observations: a foreign version, a NaN pose.
    let mut o = obs.clone();
    o.header.version = FOREIGN_VERSION;
    out.push((keys.obs(0), encode(&o)));
    let mut o = obs.clone();
    o.pose.yaw = f32::NAN;
    out.push((keys.obs(0), encode(&o)));
    // Maps: a foreign version, a cell size of NaN.
    let mut m = map.clone();
    m.header.version = FOREIGN_VERSION;
    out.push((keys.map(0), encode(&m)));
    let mut m = map.clone();
    m.cell_size = f32::NAN;
    out.push((keys.map(0), encode(&m)));
    // Actions of a policy gone wrong: index 9, a NaN log-probability, a
    // foreign version; all for the observation the sim waits on.
    let h = Header::new(
        &obs.header.run_id,
        0,
        obs.header.episode_id,
        obs.header.step,
    );
    let action = |action: u8, log_prob: f32, version: u16| {
        let mut header = h.clone();
        header.version = version;
        ActionMsg {
            header,
            action,
            behaviour: Some(BehaviourInfo {
                weights_version: 0,
                log_prob,
                value: 0.0,
                recurrent_state: Wire::from_f32(vec![1, 2], &[0.0, 0.0]),
            }),
        }
    };
    for a in [
        action(9, -1.0, PROTOCOL_VERSION),
        action(1, f32::NAN, PROTOCOL_VERSION),
        action(1, -1.0, FOREIGN_VERSION),
    ] {
        out.push((keys.action(0), encode(&a)));
    }
    // Weights from a protocol version to come.
    let model = b"not a model".to_vec();
    out.push((
        keys.weights(),
        encode(&WeightsMsg {
            version: FOREIGN_VERSION,
            run_id: obs.header.run_id.clone(),
            weights_version: 99,
            variant: "mast".into(),
            sha256: mast_msgs::sha256_hex(&model),
            model,
            sync: None,
        }),
    ));
    out
}

/// What each service must have counted.
const EXPECTED: &[(&str, &[&str])] = &[
    (
        "sim",
        &[
            "dropped/action/malformed",
            "dropped/action/version",
            "dropped/action/invalid",
        ],
    ),
    (
        "mapper",
        &[
            "dropped/obs/malformed",
            "dropped/obs/version",
            "dropped/obs/invalid",
        ],
    ),
    (
        "policy",
        &[
            "dropped/obs/malformed",
            "dropped/obs/version",
            "dropped/obs/invalid",
            "dropped/map/malformed",
            "dropped/map/version",
            "dropped/map/invalid",
            "dropped/weights/malformed",
            "dropped/weights/version",
        ],
    ),
    (
        "trainer",
        &[
            "dropped/obs/malformed",
            "dropped/obs/version",
            "dropped/obs/invalid",
            "dropped/map/malformed",
            "dropped/map/version",
            "dropped/map/invalid",
            "dropped/action/malformed",
            "dropped/action/version",
            "dropped/action/invalid",
        ],
    ),
];

fn missing(latest: &BTreeMap<String, BTreeMap<String, u64>>) -> Vec<String> {
    let mut out = Vec::new();
    for (service, kinds) in EXPECTED {
        for kind in *kinds {
            if latest
                .get(*service)
                .and_then(|c| c.get(*kind))
                .is_none_or(|&n| n == 0)
            {
                out.push(format!("{service}: {kind}"));
            }
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_receiver_rejects_counts_and_survives_bad_messages() {
    let port = free_port();
    let session = router(port).await;
    let keys = Keys::new(NS).unwrap();
    let obs_sub = common::subscribe(&session, &keys.obs(0), 256).await;
    let map_sub = common::subscribe(&session, &keys.map(0), 256).await;
    let status_sub = common::subscribe(&session, &keys.status_all(), 1024).await;

    let dir = tempfile::tempdir().unwrap();
    let connect = format!("tcp/127.0.0.1:{port}");
    let mut settings: Vec<String> = [
        "sim.num_envs=2",
        "sim.camera.width=64",
        "sim.camera.height=64",
        "sim.action_timeout_ms=500",
        "mapper.radius=4",
        "trainer.envs=2",
        "trainer.total_steps=1000000",
        "ppo.rollout_length=16",
    ]
    .map(String::from)
    .to_vec();
    settings.push(format!(
        "trainer.out_dir={:?}",
        dir.path().display().to_string()
    ));
    let args = common::tiny_task_args(&connect, NS, &settings);
    let mut services: Vec<(&str, Service)> =
        ["mast-mapper", "mast-policy", "mast-trainer", "mast-sim"]
            .into_iter()
            .map(|b| (b, Service::spawn(b, &args)))
            .collect();

    // A real observation and map to make the bad ones from.
    let obs: Observation = common::recv(&obs_sub).await;
    let map: MapMsg = common::recv(&map_sub).await;
    let bad = bad_messages(&keys, &obs, &map);

    // Put them (again every second, for services that subscribed late)
    // until every receiver has counted every kind.
    let mut latest: BTreeMap<String, BTreeMap<String, u64>> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(90);
    let mut rounds = 0;
    while !missing(&latest).is_empty() {
        assert!(
            Instant::now() < deadline,
            "not counted within 90 s: {:?}\nstatuses: {latest:?}",
            missing(&latest)
        );
        for (key, bytes) in &bad {
            session.put(key, bytes.clone()).await.unwrap();
        }
        rounds += 1;
        let until = Instant::now() + Duration::from_secs(1);
        while let Ok(Ok(s)) = tokio::time::timeout_at(until.into(), status_sub.recv_async()).await {
            if let Ok(st) = decode::<Status>(&s.payload().to_bytes()) {
                latest.insert(st.service.clone(), st.counters);
            }
        }
    }
    println!(
        "{} bad messages × {rounds} rounds, all counted: {:?}",
        bad.len(),
        latest
            .iter()
            .map(|(s, c)| (
                s,
                c.iter().filter(|(k, _)| k.starts_with("dropped/")).count()
            ))
            .collect::<Vec<_>>()
    );

    // Nobody stopped, and the run goes on.
    for (name, s) in services.iter_mut() {
        assert!(
            s.child.try_wait().unwrap().is_none(),
            "{name} still runs after the bad messages"
        );
    }
    // A counter is in a status once it is non-zero: on a loaded machine
    // the trainer may not have joined a transition yet when the bad
    // messages are all counted.
    let counter = |latest: &BTreeMap<String, BTreeMap<String, u64>>, service: &str, name: &str| {
        latest
            .get(service)
            .and_then(|c| c.get(name))
            .copied()
            .unwrap_or(0)
    };
    let (steps, transitions) = (
        counter(&latest, "sim", "steps"),
        counter(&latest, "trainer", "transitions"),
    );
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        let s = tokio::time::timeout(Duration::from_secs(10), status_sub.recv_async())
            .await
            .expect("statuses keep coming")
            .unwrap();
        if let Ok(st) = decode::<Status>(&s.payload().to_bytes()) {
            latest.insert(st.service.clone(), st.counters);
        }
        if counter(&latest, "sim", "steps") >= steps + 20
            && counter(&latest, "trainer", "transitions") >= transitions + 20
        {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the run did not go on: {latest:?}"
        );
    }
    drop(services);
}
