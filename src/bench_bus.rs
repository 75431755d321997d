//! `mast bench-bus`: what the secured bus costs. Round trips through a
//! router on loopback, plain TCP against mutual TLS over QUIC with access control,
//! measured in one run: a client holding the sim's identity puts an
//! observation-sized payload, a client holding the policy's identity answers
//! each one with an action, and the first client times the answer.
//!
//! Both routers and all four clients live in this process but talk over
//! loopback sockets, so every message crosses two links each way, as
//! between services. Blocks of samples alternate between the two buses so
//! that a change in the machine's load falls on both.

use crate::launcher::{open_router, open_secure_router};
use mast_bus::{BusConfig, Mode, TlsConfig};
use mast_msgs::Keys;
use std::path::Path;
use std::time::{Duration, Instant};

/// `mast bench-bus` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchBusArgs {
    /// Payload sizes, bytes (20 KB is about a 64² RGB-D-semantic
    /// observation, 80 KB a 128² one).
    #[arg(long, value_delimiter = ',', default_value = "20000,80000")]
    pub sizes: Vec<usize>,
    /// Round trips timed per size and bus.
    #[arg(long, default_value_t = 2000)]
    pub samples: usize,
    /// Round trips per block (blocks alternate between the buses).
    #[arg(long, default_value_t = 200)]
    pub block: usize,
}

/// Round trips of one bus: a put and the answer to it.
struct Pair {
    ping: zenoh::Session,
    pong: zenoh::Session,
    answers: mast_bus::QueuedSubscriber,
    obs_key: String,
}

impl Pair {
    async fn open(endpoint: &str, tls: Option<&Path>, keys: &Keys) -> anyhow::Result<Pair> {
        let bus = |identity: &str| BusConfig {
            mode: Mode::Client,
            connect: vec![endpoint.to_string()],
            listen: vec![],
            connect_timeout_ms: 10_000,
            tls: tls
                .map(|d| TlsConfig::from_dir(d, identity))
                .unwrap_or_default(),
            ..BusConfig::default()
        };
        let ping = mast_bus::open_session(&bus("sim")).await?;
        let pong = mast_bus::open_session(&bus("policy")).await?;
        let (obs_key, action_key) = (keys.obs(0), keys.action(0));
        let requests = mast_bus::subscribe(&pong, &obs_key, 16).await?;
        let answers = mast_bus::subscribe(&ping, &action_key, 16).await?;
        let responder = pong.clone();
        tokio::spawn(async move {
            while let Ok(s) = requests.recv_async().await {
                // The action: a few bytes, as the policy sends.
                let seq = s.payload().to_bytes()[..8].to_vec();
                if responder.put(&action_key, seq).await.is_err() {
                    break;
                }
            }
        });
        // Until the answer path is declared end to end.
        let probe = vec![0u8; 8];
        for _ in 0..100 {
            ping.put(&obs_key, probe.clone())
                .await
                .map_err(anyhow::Error::msg)?;
            if tokio::time::timeout(Duration::from_millis(100), answers.recv_async())
                .await
                .is_ok()
            {
                while answers.try_recv().is_ok() {}
                return Ok(Pair {
                    ping,
                    pong,
                    answers,
                    obs_key,
                });
            }
        }
        anyhow::bail!("no answer through the router at {endpoint} within 10 s")
    }

    /// `n` timed round trips of `size`-byte payloads.
    async fn round_trips(&self, size: usize, n: usize, seq: &mut u64) -> anyhow::Result<Vec<f64>> {
        let mut payload = vec![0x5au8; size.max(8)];
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            *seq += 1;
            payload[..8].copy_from_slice(&seq.to_le_bytes());
            let t = Instant::now();
            self.ping
                .put(&self.obs_key, payload.clone())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .map_err(anyhow::Error::msg)?;
            loop {
                let s = tokio::time::timeout(Duration::from_secs(5), self.answers.recv_async())
                    .await
                    .map_err(|_| anyhow::anyhow!("no answer within 5 s"))??;
                if s.payload().to_bytes()[..8] == seq.to_le_bytes() {
                    break;
                }
            }
            out.push(t.elapsed().as_secs_f64() * 1e6);
        }
        Ok(out)
    }

    async fn close(self) {
        let _ = self.ping.close().await;
        let _ = self.pong.close().await;
    }
}

/// The `q` quantile of sorted `v`.
fn quantile(v: &[f64], q: f64) -> f64 {
    let i = ((v.len() as f64 - 1.0) * q).round() as usize;
    v[i.min(v.len() - 1)]
}

/// Runs the benchmark and prints its table.
pub async fn main(a: &BenchBusArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.samples > 0 && a.block > 0,
        "--samples and --block must be positive"
    );
    let keys = Keys::default();
    let certs = tempfile::tempdir()?;
    crate::certs::make(&crate::certs::CertsArgs {
        out: certs.path().to_path_buf(),
        hosts: vec![],
        days: 1,
        identities: vec![],
    })?;
    let port = |l: std::net::TcpListener| l.local_addr().map(|a| a.port());
    let plain_ep = format!(
        "tcp/127.0.0.1:{}",
        port(std::net::TcpListener::bind("127.0.0.1:0")?)?
    );
    let tls_ep = format!(
        "quic/127.0.0.1:{}",
        port(std::net::TcpListener::bind("127.0.0.1:0")?)?
    );
    let plain_router = open_router(&plain_ep).await?;
    let tls_router = open_secure_router(&tls_ep, &[], certs.path(), &keys).await?;
    let plain = Pair::open(&plain_ep, None, &keys).await?;
    let tls = Pair::open(&tls_ep, Some(certs.path()), &keys).await?;
    eprintln!(
        "bench-bus: {} round trips per size and bus, blocks of {}, loopback, sim -> router -> policy -> router -> sim",
        a.samples, a.block
    );
    println!("| payload | bus | p50 µs | p99 µs | mean µs |");
    println!("| ---: | --- | ---: | ---: | ---: |");
    let mut ratios = Vec::new();
    let mut seq = 0u64;
    for &size in &a.sizes {
        // Warm-up: one block each, not counted.
        plain.round_trips(size, a.block, &mut seq).await?;
        tls.round_trips(size, a.block, &mut seq).await?;
        let (mut p, mut t) = (Vec::new(), Vec::new());
        while p.len() < a.samples {
            let n = a.block.min(a.samples - p.len());
            p.extend(plain.round_trips(size, n, &mut seq).await?);
            t.extend(tls.round_trips(size, n, &mut seq).await?);
        }
        let row = |name: &str, v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            println!(
                "| {size} B | {name} | {:.0} | {:.0} | {mean:.0} |",
                quantile(v, 0.5),
                quantile(v, 0.99)
            );
            (quantile(v, 0.5), quantile(v, 0.99))
        };
        let (p50, p99) = row("tcp", &mut p);
        let (t50, t99) = row("quic + mtls + acl", &mut t);
        ratios.push((size, t50 / p50, t99 / p99));
    }
    for (size, r50, r99) in ratios {
        println!("{size} B: secured/plain p50 {r50:.2}×, p99 {r99:.2}×");
    }
    plain.close().await;
    tls.close().await;
    let _ = plain_router.close().await;
    let _ = tls_router.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn quantiles_of_a_sorted_sample() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(super::quantile(&v, 0.5), 51.0);
        assert_eq!(super::quantile(&v, 0.99), 99.0);
        assert_eq!(super::quantile(&v, 0.0), 1.0);
        assert_eq!(super::quantile(&[7.0], 0.99), 7.0);
    }
}
