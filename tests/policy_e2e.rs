//! Sim, mapper and policy as processes over Zenoh: episodes run under the
//! learned (seeded) MaAST policy; new weights published mid-episode show up
//! as a new version in the actions with no step lost or repeated; a corrupt
//! model and a bad checksum are rejected while the old model keeps serving.

mod common;

use common::{free_port, recv, router, Service};
use mast_bus::encoding_of;
use mast_model::{export, ModelConfig, Preset, SeededInit, Variant};
use mast_msgs::{decode, encode, ActionMsg, Keys, Status, WeightsMsg, PROTOCOL_VERSION};
use mast_policy::service::sha256_hex;
use std::time::Duration;

const NS: &str = "e2e/policy";

async fn next_action(sub: &common::Sub) -> ActionMsg {
    recv(sub).await
}

fn weights(version: u64, model: Vec<u8>, sha256: String) -> WeightsMsg {
    WeightsMsg {
        version: PROTOCOL_VERSION,
        run_id: "run-0".into(),
        weights_version: version,
        variant: "mast".into(),
        model,
        sha256,
        sync: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn episodes_run_and_weights_swap_without_losing_a_step() {
    let port = free_port();
    let session = router(port).await;
    let keys = Keys::new(NS).unwrap();
    let actions = common::subscribe(&session, &keys.action(0), 4096).await;
    let status = common::subscribe(&session, &keys.status("policy"), 64).await;
    let base = common::bus_args(port, NS, &[]);
    let sim = common::bus_args(
        port,
        NS,
        &[
            "sim.num_envs=1",
            "sim.split=\"val\"",
            "sim.camera.width=64",
            "sim.camera.height=64",
            "sim.task.max_steps=25",
            "sim.action_timeout_ms=500",
        ],
    );
    let _mapper = Service::spawn("mast-mapper", &base);
    let mut policy_args = base.clone();
    policy_args.extend(["--set".into(), "policy.init_seed=1".into()]);
    let _policy = Service::spawn("mast-policy", &policy_args);
    let _sim = Service::spawn("mast-sim", &sim);

    let cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
    let new_model = export(&cfg, &mut SeededInit::new(2)).unwrap().bytes;
    let mut seen: Vec<(u64, u32, u64)> = Vec::new(); // (episode, step, weights version)
    let mut published = false;
    let mut corrupted = false;
    while seen.len() < 160 {
        let a = next_action(&actions).await;
        let b = a
            .behaviour
            .as_ref()
            .expect("a learned policy reports its behaviour");
        assert!(b.log_prob <= 0.0 && b.log_prob.is_finite() && b.value.is_finite());
        assert_eq!(b.recurrent_state.elements(), cfg.hidden as usize);
        if a.header.step == 0 {
            assert!(
                b.recurrent_state
                    .to_f32()
                    .unwrap()
                    .iter()
                    .all(|&x| x == 0.0),
                "the GRU state resets at episode start"
            );
        }
        seen.push((a.header.episode_id, a.header.step, b.weights_version));
        // Mid-episode (after step 2 of an episode, past the first): publish version 7.
        if !published && a.header.episode_id >= 1 && a.header.step == 2 {
            let sum = sha256_hex(&new_model);
            session
                .put(keys.weights(), encode(&weights(7, new_model.clone(), sum)))
                .encoding(encoding_of::<WeightsMsg>())
                .await
                .unwrap();
            published = true;
        }
        // Once 7 serves: a truncated model (checksum right) and a wrong checksum.
        if published && !corrupted && b.weights_version == 7 {
            let half = new_model[..new_model.len() / 2].to_vec();
            let sum = sha256_hex(&half);
            session
                .put(keys.weights(), encode(&weights(8, half, sum)))
                .await
                .unwrap();
            session
                .put(
                    keys.weights(),
                    encode(&weights(9, new_model.clone(), "0".repeat(64))),
                )
                .await
                .unwrap();
            corrupted = true;
        }
    }
    // Every episode's steps run 0, 1, 2, … with no gap and no repeat.
    let episodes: std::collections::BTreeSet<u64> = seen.iter().map(|s| s.0).collect();
    assert!(episodes.len() >= 4, "a few episodes ran: {episodes:?}");
    for e in &episodes {
        let steps: Vec<u32> = seen.iter().filter(|s| s.0 == *e).map(|s| s.1).collect();
        let expected: Vec<u32> = (0..steps.len() as u32).collect();
        assert!(steps.len() <= 25, "episode {e} ends by the 25-step limit");
        assert_eq!(steps, expected, "episode {e}");
    }
    // Versions: 0 until the swap, then 7 for good (8 and 9 were refused).
    let first7 = seen
        .iter()
        .position(|s| s.2 == 7)
        .expect("the new weights took over");
    assert!(seen[..first7].iter().all(|s| s.2 == 0));
    assert!(
        seen[first7..].iter().all(|s| s.2 == 7),
        "a rejected model never served"
    );
    assert!(seen[first7].0 >= 1);
    // The status topic names the version and counts the rejections.
    let mut counters = Default::default();
    for _ in 0..20 {
        let s = tokio::time::timeout(Duration::from_secs(10), status.recv_async())
            .await
            .unwrap()
            .unwrap();
        let st: Status = decode(&s.payload().to_bytes()).unwrap();
        counters = st.counters;
        if counters
            .get("dropped/weights/rejected")
            .copied()
            .unwrap_or(0)
            >= 2
        {
            break;
        }
    }
    assert_eq!(counters.get("weights_version"), Some(&7), "{counters:?}");
    assert!(
        counters
            .get("dropped/weights/rejected")
            .copied()
            .unwrap_or(0)
            >= 2,
        "{counters:?}"
    );
}
