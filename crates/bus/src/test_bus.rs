//! A loopback bus for this crate's tests: a Zenoh router on a free port of
//! 127.0.0.1 and clients connected to it, multicast scouting off so that
//! tests running side by side never find each other's routers.

use crate::config::{BusConfig, Mode};

/// A router on a free loopback port, and its endpoint.
pub(crate) async fn router() -> (zenoh::Session, String) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let router = crate::open_session(&BusConfig {
        mode: Mode::Router,
        listen: vec![ep.clone()],
        connect: vec![],
        multicast_scouting: false,
        ..BusConfig::default()
    })
    .await
    .unwrap();
    (router, ep)
}

/// A client of the router at `ep`.
pub(crate) async fn client(ep: &str) -> zenoh::Session {
    crate::open_session(&BusConfig {
        connect: vec![ep.to_string()],
        multicast_scouting: false,
        ..BusConfig::default()
    })
    .await
    .unwrap()
}
