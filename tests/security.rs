//! The secured bus for real (docs/security.md: mutual TLS over QUIC): `mast certs` makes the
//! identities, a router runs in secure mode (`mast router --certs`), and
//! clients join with and without the right certificates.
//!
//! - `only_clients_with_a_certificate_of_the_bus_ca_connect`: no client
//!   certificate, a certificate of another CA, a plain TCP client: all
//!   refused; a certificate of the bus's CA: admitted.
//! - `rights_follow_the_certificate_not_the_zenoh_id`: a client holding the
//!   policy's certificate, even with the trainer's Zenoh id, cannot put
//!   weights, observations or another service's status; the trainer's weights and the sim's
//!   observations pass; a real `mast-sim` with the sim's certificate
//!   publishes and one with the policy's does not.
//! - `linked_secure_routers_carry_the_bus_between_hosts`: two secured
//!   routers linked as two hosts' routers are (`--certs` with `--connect`):
//!   observations cross one way and weights the other, and a sim's forged
//!   weights are still stopped.
//!
//! That a secured run trains bit for bit as a plain one is in tests/train.rs.

mod common;

use common::{free_port, Service};
use mast_bus::{BusConfig, Mode, TlsConfig};
use mast_msgs::{decode, Keys, Observation};
use std::path::Path;
use std::time::{Duration, Instant};

/// `mast certs --out DIR`, as the command does it.
fn certs(dir: &Path) {
    mast::certs::make(&mast::certs::CertsArgs {
        out: dir.to_path_buf(),
        hosts: vec![],
        days: 1,
        identities: vec![],
    })
    .expect("mast certs");
}

/// A secure router on a free loopback port, and its endpoint.
async fn secure_router(certs: &Path) -> (zenoh::Session, String) {
    let endpoint = format!("quic/127.0.0.1:{}", free_port());
    let router =
        mast::launcher::open_secure_router(&endpoint, &[], certs, &Keys::new("mast").unwrap())
            .await
            .expect("a secure router");
    (router, endpoint)
}

/// A client's bus settings, as a service gets them: `tls` (or none),
/// `zenoh_config` on top, and a 3 s limit on waiting for the router.
fn bus(endpoint: &str, tls: TlsConfig, zenoh_config: Option<&Path>) -> BusConfig {
    BusConfig {
        mode: Mode::Client,
        connect: vec![endpoint.to_string()],
        listen: vec![],
        zenoh_config: zenoh_config.map(Path::to_path_buf),
        connect_timeout_ms: 3000,
        tls,
        ..BusConfig::default()
    }
}

/// The next sample on `sub` (within 10 s), as text.
async fn next_text(sub: &mast_bus::QueuedSubscriber) -> String {
    let s = tokio::time::timeout(Duration::from_secs(10), sub.recv_async())
        .await
        .expect("a sample within 10 s")
        .unwrap();
    String::from_utf8_lossy(&s.payload().to_bytes()).into_owned()
}

async fn put(s: &zenoh::Session, key: String, what: &str) {
    s.put(key, what.as_bytes().to_vec()).await.unwrap()
}

async fn join(bus: &BusConfig) -> Result<zenoh::Session, String> {
    mast_bus::open_session(bus).await.map_err(|e| e.to_string())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_clients_with_a_certificate_of_the_bus_ca_connect() {
    let dir = tempfile::tempdir().unwrap();
    let (ours, theirs) = (dir.path().join("bus"), dir.path().join("other"));
    certs(&ours);
    certs(&theirs);
    let (router, endpoint) = secure_router(&ours).await;

    let admitted = join(&bus(
        &endpoint,
        TlsConfig::from_dir(&ours, "observer"),
        None,
    ))
    .await;
    assert!(
        admitted.is_ok(),
        "an observer of the bus's CA: {admitted:?}"
    );

    // TLS that trusts the router but shows no certificate of its own.
    let no_cert = dir.path().join("no-cert.json5");
    std::fs::write(
        &no_cert,
        format!(
            "{{ transport: {{ link: {{ tls: {{ root_ca_certificate: {:?} }} }} }} }}",
            ours.join("ca.pem").display().to_string()
        ),
    )
    .unwrap();
    let refused = join(&bus(&endpoint, TlsConfig::default(), Some(&no_cert))).await;
    assert!(
        refused.is_err(),
        "a client without a certificate is refused"
    );

    // The trainer's certificate, but signed by another CA.
    let forged = TlsConfig {
        ca: Some(ours.join("ca.pem")),
        certificate: Some(theirs.join("trainer.pem")),
        private_key: Some(theirs.join("trainer-key.pem")),
    };
    let refused = join(&bus(&endpoint, forged, None)).await;
    assert!(refused.is_err(), "a certificate of another CA is refused");

    // A client of the other CA does not trust the router either.
    let refused = join(&bus(
        &endpoint,
        TlsConfig::from_dir(&theirs, "trainer"),
        None,
    ))
    .await;
    assert!(refused.is_err(), "a router of another CA is not trusted");

    // Plain TCP to the TLS port.
    let plain = endpoint.replacen("quic/", "tcp/", 1);
    let refused = join(&bus(&plain, TlsConfig::default(), None)).await;
    assert!(refused.is_err(), "plain TCP is refused");

    // A TLS setting with a plain endpoint is a configuration error, said so.
    let err = join(&bus(&plain, TlsConfig::from_dir(&ours, "sim"), None))
        .await
        .unwrap_err();
    assert!(err.contains("quic/") && err.contains(&plain), "{err}");
    let err = join(&bus(
        &endpoint,
        TlsConfig {
            private_key: None,
            ..TlsConfig::from_dir(&ours, "sim")
        },
        None,
    ))
    .await
    .unwrap_err();
    assert!(err.contains("bus.tls.private_key"), "{err}");

    let _ = admitted.unwrap().close().await;
    let _ = router.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rights_follow_the_certificate_not_the_zenoh_id() {
    let dir = tempfile::tempdir().unwrap();
    let ours = dir.path().join("bus");
    certs(&ours);
    let (router, endpoint) = secure_router(&ours).await;
    let keys = Keys::new("mast").unwrap();

    let as_id = |identity: &str, zid: Option<&str>| {
        let file = zid.map(|z| {
            let f = dir.path().join(format!("{identity}-{z}.json5"));
            std::fs::write(&f, format!("{{ id: {z:?} }}")).unwrap();
            f
        });
        bus(
            &endpoint,
            TlsConfig::from_dir(&ours, identity),
            file.as_deref(),
        )
    };
    let listener = join(&as_id("observer", None)).await.unwrap();
    let subscribe = |key: String| {
        let listener = &listener;
        async move { mast_bus::subscribe(listener, &key, 4096).await.unwrap() }
    };
    let weights = subscribe(keys.weights()).await;
    let obs = subscribe(keys.obs_all()).await;
    let actions = subscribe(keys.action_all()).await;
    let statuses = subscribe(keys.status_all()).await;

    // The policy's certificate with the trainer's old Zenoh id
    // (docker/zenoh/trainer.json5): what an id-based ACL trusted.
    let intruder = join(&as_id("policy", Some("ac1d0072"))).await.unwrap();
    assert_eq!(intruder.zid().to_string(), "ac1d0072");
    let trainer = join(&as_id("trainer", None)).await.unwrap();
    let sim = join(&as_id("sim", None)).await.unwrap();
    let observer = join(&as_id("observer", None)).await.unwrap();

    put(&intruder, keys.weights(), "policy").await;
    put(&intruder, keys.obs(0), "policy").await;
    put(&intruder, keys.status("trainer"), "policy").await;
    put(&observer, keys.weights(), "observer").await;
    put(&observer, keys.status("sim"), "observer").await;
    put(&sim, keys.weights(), "sim").await;
    // What each may put, sent after what it may not: once these arrive, so
    // would have everything each sent before them (one link per client,
    // delivered in order).
    put(&intruder, keys.action(0), "policy").await;
    put(&trainer, keys.weights(), "trainer").await;
    put(&sim, keys.obs(0), "sim").await;
    put(&observer, keys.status("observer"), "observer").await;

    assert_eq!(
        next_text(&actions).await,
        "policy",
        "the policy's own action"
    );
    assert_eq!(
        next_text(&weights).await,
        "trainer",
        "only the trainer's weights"
    );
    assert_eq!(next_text(&obs).await, "sim", "only the sim's observations");
    // Statuses: the policy's forged trainer status and the observer's forged
    // sim status are stopped; a key no service reads (the observer's own
    // status) is open to every certified identity (docs/security.md).
    assert_eq!(
        next_text(&statuses).await,
        "observer",
        "only the unprotected status"
    );
    assert!(statuses.try_recv().is_err(), "no forged status passed");
    for (what, sub) in [("weights", &weights), ("observations", &obs)] {
        assert!(sub.try_recv().is_err(), "nothing more among the {what}");
    }

    // The real sim, by certificate: the sim's passes, the policy's does not.
    // One run (a sim of another run id would refuse to join, protocol.md
    // "Agreement"): the owner holds env 0, the other env 7.
    let sim_args = |first_env: &str, identity: &str| -> Vec<String> {
        let mut a: Vec<String> = [
            "--connect",
            &endpoint,
            "--run-id",
            "tls",
            "--set",
            first_env,
            "--set",
            "sim.num_envs=1",
            "--set",
            "sim.camera.width=16",
            "--set",
            "sim.camera.height=16",
            "--set",
            "sim.action_timeout_ms=200",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        a.extend(TlsConfig::from_dir(&ours, identity).as_set_flags());
        a
    };
    let _owner = Service::spawn("mast-sim", &sim_args("sim.first_env=0", "sim"));
    let _other = Service::spawn("mast-sim", &sim_args("sim.first_env=7", "policy"));
    let start = Instant::now();
    let mut runs = std::collections::BTreeMap::<String, usize>::new();
    while start.elapsed() < Duration::from_secs(60) && runs.get("owner").is_none_or(|&n| n < 5) {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_secs(1), obs.recv_async()).await {
            let o: Observation = decode(&s.payload().to_bytes()).expect("an observation");
            let who = match o.header.env_id {
                0 => "owner".to_string(),
                7 => "intruder".to_string(),
                e => format!("env {e}"),
            };
            *runs.entry(who).or_default() += 1;
        }
    }
    println!("observations by sim: {runs:?}");
    assert!(runs.get("owner").is_some_and(|&n| n >= 5), "{runs:?}");
    assert!(!runs.contains_key("intruder"), "{runs:?}");

    for s in [intruder, trainer, sim, observer, listener, router] {
        let _ = s.close().await;
    }
}

/// Two secured routers, one per "host", the second linked to the first
/// (`mast router --certs … --connect quic/…`), each with its own services:
/// what a service puts on one router reaches a subscriber on the other,
/// and the access control still stops a forged put made on the far side.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn linked_secure_routers_carry_the_bus_between_hosts() {
    let dir = tempfile::tempdir().unwrap();
    let ours = dir.path().join("bus");
    certs(&ours);
    let keys = Keys::new("mast").unwrap();
    let (first, first_endpoint) = secure_router(&ours).await;
    let second_endpoint = format!("quic/127.0.0.1:{}", free_port());
    let second = mast::launcher::open_secure_router(
        &second_endpoint,
        std::slice::from_ref(&first_endpoint),
        &ours,
        &keys,
    )
    .await
    .expect("a secure router linked to the first");

    let on =
        |endpoint: &str, identity: &str| bus(endpoint, TlsConfig::from_dir(&ours, identity), None);
    let trainer = join(&on(&first_endpoint, "trainer")).await.unwrap();
    let trainer_obs = mast_bus::subscribe(&trainer, &keys.obs_all(), 256)
        .await
        .unwrap();
    let policy = join(&on(&second_endpoint, "policy")).await.unwrap();
    let weights = mast_bus::subscribe(&policy, &keys.weights(), 64)
        .await
        .unwrap();
    let policy_obs = mast_bus::subscribe(&policy, &keys.obs_all(), 256)
        .await
        .unwrap();
    let far_sim = join(&on(&second_endpoint, "sim")).await.unwrap();
    let near_sim = join(&on(&first_endpoint, "sim")).await.unwrap();

    // Until the routers have linked and exchanged their subscriptions a
    // put may find nobody: put again each 100 ms until one arrives.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut crossed = None;
    while crossed.is_none() && Instant::now() < deadline {
        put(&far_sim, keys.obs(3), "far").await;
        if let Ok(Ok(s)) =
            tokio::time::timeout(Duration::from_millis(100), trainer_obs.recv_async()).await
        {
            crossed = Some(String::from_utf8_lossy(&s.payload().to_bytes()).into_owned());
        }
    }
    assert_eq!(
        crossed.as_deref(),
        Some("far"),
        "an observation put on the second router reaches the trainer on the first"
    );

    // The other way, with a forgery first: the sim may not put weights.
    // Its observation, sent after on the same links, arrives after
    // anything it sent before.
    put(&near_sim, keys.weights(), "forged by the sim").await;
    put(&near_sim, keys.obs(5), "near").await;
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut near = false;
    while !near && Instant::now() < deadline {
        near = next_text(&policy_obs).await == "near";
    }
    assert!(
        near,
        "the first router's observation reached the second's policy"
    );
    assert!(
        weights.try_recv().is_err(),
        "the sim's weights were stopped"
    );
    put(&trainer, keys.weights(), "trainer").await;
    assert_eq!(
        next_text(&weights).await,
        "trainer",
        "the trainer's weights crossed"
    );

    for s in [near_sim, far_sim, policy, trainer, second, first] {
        let _ = s.close().await;
    }
}
