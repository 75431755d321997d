//! Replicas: several sims, mappers and policies started with identical
//! settings on one bus share the work with no per-replica configuration
//! (docs/protocol.md, "Replicas"). Everything here stands on Zenoh's
//! liveliness tokens: a token lives exactly as long as its session (and
//! the links to it), so a replica that dies or is cut off disappears from
//! every view by itself.
//!
//! - Every replica has a random [`ReplicaId`] and a host name
//!   ([`host_name`], `bus.host`), and holds a token naming both while it
//!   lives: `{ns}/live/{service}/{host}/{replica}`.
//! - A sim's token also names the env ids it holds,
//!   `{ns}/live/sim/{host}/{replica}/{first}/{count}`. It takes them with
//!   [`claim_envs`]: the lowest free block, checked again after a settling
//!   time so that two sims starting at the same moment still end disjoint
//!   (on an overlap the larger replica id yields and claims again).
//! - Each sim gives each of its envs to one live mapper and one live policy
//!   replica, preferring its own host, and says which in the
//!   [`Route`] attached to every observation; [`routed_to`] is the
//!   receiver's side of that.

use crate::session::BusError;
use mast_msgs::{decode, encode, Keys, LiveReplica, Route, PROTOCOL_VERSION};
use std::hash::{BuildHasher, Hasher};
use std::time::Duration;
use zenoh::liveliness::LivelinessToken;

/// A replica's identity on the bus: 16 lower-case hex digits, drawn at
/// start from the OS's randomness (identity, not data: it never changes
/// what a run computes).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ReplicaId(pub String);

impl ReplicaId {
    /// A fresh random id.
    pub fn random() -> ReplicaId {
        // RandomState is seeded from the OS's randomness once per process;
        // the time and pid make two ids of one process differ too.
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u128(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos()),
        );
        h.write_u32(std::process::id());
        ReplicaId(format!("{:016x}", h.finish()))
    }
}

impl std::fmt::Display for ReplicaId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The host a replica says it runs on: `configured` (`bus.host`) if set,
/// else the machine's host name, else `localhost`; characters a key
/// expression chunk cannot hold become `-`.
pub fn host_name(configured: Option<&str>) -> String {
    let raw = match configured {
        Some(h) if !h.trim().is_empty() => h.trim().to_string(),
        _ => std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .or_else(|| std::env::var("HOSTNAME").ok())
            .unwrap_or_else(|| "localhost".into()),
    };
    raw.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '-'
            }
        })
        .collect()
}

/// A block of env ids, `first..first + count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvBlock {
    pub first: u32,
    pub count: u32,
}

impl EnvBlock {
    pub fn end(&self) -> u32 {
        self.first + self.count
    }

    pub fn overlaps(&self, other: &EnvBlock) -> bool {
        self.first < other.end() && other.first < self.end()
    }
}

/// The highest env id a block may reach: it keeps the sim's per-block
/// episode shift (docs/sim.md) inside a `u32` episode index.
pub const MAX_ENV_ID: u32 = 16_384;

/// The live sims a liveliness query finds: (replica, block).
pub async fn live_sims(
    session: &zenoh::Session,
    keys: &Keys,
) -> Result<Vec<(LiveReplica, EnvBlock)>, BusError> {
    Ok(live_replicas(session, keys, "sim")
        .await?
        .into_iter()
        .filter_map(|r| {
            let (first, count) = r.block?;
            Some((r, EnvBlock { first, count }))
        })
        .collect())
}

/// The live replicas of `service` a liveliness query finds.
pub async fn live_replicas(
    session: &zenoh::Session,
    keys: &Keys,
    service: &str,
) -> Result<Vec<LiveReplica>, BusError> {
    let zerr = |e: zenoh::Error| BusError::Zenoh(e.to_string());
    let replies = session
        .liveliness()
        .get(keys.live_all(service))
        .timeout(Duration::from_secs(3))
        .await
        .map_err(zerr)?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            if let Some(r) = keys.replica_of(sample.key_expr().as_str()) {
                out.push(r);
            }
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

/// The lowest block of `count` ids that overlaps none of `taken`.
pub fn lowest_free_block(taken: &[EnvBlock], count: u32) -> Option<EnvBlock> {
    let mut first = 0u32;
    loop {
        let candidate = EnvBlock { first, count };
        if candidate.end() > MAX_ENV_ID {
            return None;
        }
        match taken
            .iter()
            .filter(|b| b.overlaps(&candidate))
            .map(EnvBlock::end)
            .max()
        {
            None => return Some(candidate),
            Some(end) => first = end,
        }
    }
}

/// Claims `count` env ids for sim replica `me` on `host` and returns them
/// with the token that holds them (drop it to give them back).
///
/// The lowest free block is taken, then looked at again after `settle`:
/// if another sim's block overlaps it, the replica with the larger id
/// gives its block back and claims again. `settle` must exceed the time a
/// token takes to reach every other sim (a few ms on a LAN; docs/sim.md).
pub async fn claim_envs(
    session: &zenoh::Session,
    keys: &Keys,
    host: &str,
    me: &ReplicaId,
    count: u32,
    settle: Duration,
) -> Result<(EnvBlock, LivelinessToken), BusError> {
    let zerr = |e: zenoh::Error| BusError::Zenoh(e.to_string());
    for attempt in 0..32u32 {
        let others: Vec<EnvBlock> = live_sims(session, keys)
            .await?
            .into_iter()
            .filter(|(r, _)| r.replica != me.0)
            .map(|(_, b)| b)
            .collect();
        let block = lowest_free_block(&others, count).ok_or_else(|| {
            BusError::Service(format!(
                "no block of {count} free env ids below {MAX_ENV_ID} (sim.num_envs)"
            ))
        })?;
        let token = session
            .liveliness()
            .declare_token(keys.live_sim(host, &me.0, block.first, count))
            .await
            .map_err(zerr)?;
        tokio::time::sleep(settle).await;
        let rival = live_sims(session, keys)
            .await?
            .into_iter()
            .find(|(r, b)| r.replica != me.0 && b.overlaps(&block) && r.replica < me.0);
        match rival {
            None => return Ok((block, token)),
            Some((r, b)) => {
                tracing::info!(
                    "env ids {}..{} also claimed by sim replica {} on {} (ids {}..{}); it has the smaller id, claiming again (attempt {})",
                    block.first,
                    block.end(),
                    r.replica,
                    r.host,
                    b.first,
                    b.end(),
                    attempt + 1
                );
                token.undeclare().await.map_err(zerr)?;
            }
        }
    }
    Err(BusError::Service(
        "could not claim env ids after 32 attempts: other sims keep taking the same ones".into(),
    ))
}

/// The receiving side of a [`Route`]: which service reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Routed {
    Mapper,
    Policy,
}

/// Whether replica `me` of `service` should serve an observation sample
/// with this attachment: yes when there is none (a sim that does not
/// route), else when the route names `me`. A malformed attachment is an
/// error (count it; serve nothing).
pub fn routed_to(
    attachment: Option<&zenoh::bytes::ZBytes>,
    service: Routed,
    me: &ReplicaId,
) -> Result<bool, mast_msgs::DecodeError> {
    let Some(bytes) = attachment else {
        return Ok(true);
    };
    let route: Route = decode(&bytes.to_bytes())?;
    let named = match service {
        Routed::Mapper => route.mapper,
        Routed::Policy => route.policy,
    };
    Ok(named.as_deref() == Some(me.0.as_str()))
}

/// A [`Route`] encoded for an attachment.
pub fn route_attachment(mapper: Option<&ReplicaId>, policy: Option<&ReplicaId>) -> Vec<u8> {
    encode(&Route {
        version: PROTOCOL_VERSION,
        mapper: mapper.map(|r| r.0.clone()),
        policy: policy.map(|r| r.0.clone()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(first: u32, count: u32) -> EnvBlock {
        EnvBlock { first, count }
    }

    #[test]
    fn the_lowest_free_block_fills_gaps_that_fit() {
        assert_eq!(lowest_free_block(&[], 4), Some(b(0, 4)));
        assert_eq!(lowest_free_block(&[b(0, 4)], 4), Some(b(4, 4)));
        // A gap of 2 does not hold 4; one of 4 does.
        assert_eq!(lowest_free_block(&[b(2, 4), b(8, 4)], 4), Some(b(12, 4)));
        assert_eq!(lowest_free_block(&[b(4, 4), b(12, 1)], 4), Some(b(0, 4)));
        assert_eq!(lowest_free_block(&[b(0, 2), b(6, 2)], 4), Some(b(2, 4)));
        assert_eq!(lowest_free_block(&[], MAX_ENV_ID + 1), None);
        assert!(b(0, 4).overlaps(&b(3, 1)) && !b(0, 4).overlaps(&b(4, 4)));
    }

    #[test]
    fn a_route_names_its_replicas_and_no_attachment_means_everyone() {
        let (m, p) = (ReplicaId("aa".into()), ReplicaId("bb".into()));
        let att = zenoh::bytes::ZBytes::from(route_attachment(Some(&m), Some(&p)));
        assert!(routed_to(Some(&att), Routed::Mapper, &m).unwrap());
        assert!(!routed_to(Some(&att), Routed::Policy, &m).unwrap());
        assert!(routed_to(Some(&att), Routed::Policy, &p).unwrap());
        let none = zenoh::bytes::ZBytes::from(route_attachment(None, None));
        assert!(!routed_to(Some(&none), Routed::Policy, &p).unwrap());
        assert!(routed_to(None, Routed::Policy, &p).unwrap());
        let junk = zenoh::bytes::ZBytes::from(vec![0xff, 0x00]);
        assert!(routed_to(Some(&junk), Routed::Policy, &p).is_err());
    }

    /// A router on a free loopback port and `n` clients of it.
    async fn bus(n: usize) -> (zenoh::Session, Vec<zenoh::Session>) {
        let (router, ep) = crate::test_bus::router().await;
        let mut clients = Vec::new();
        for _ in 0..n {
            clients.push(crate::test_bus::client(&ep).await);
        }
        (router, clients)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn sims_claiming_at_the_same_moment_end_disjoint_and_a_freed_block_is_reused() {
        let (_router, clients) = bus(4).await;
        let keys = Keys::new("t/claim").unwrap();
        let ids: Vec<ReplicaId> = (0..3).map(|_| ReplicaId::random()).collect();
        let settle = Duration::from_millis(300);
        let claims = tokio::join!(
            claim_envs(&clients[0], &keys, "h", &ids[0], 4, settle),
            claim_envs(&clients[1], &keys, "h", &ids[1], 4, settle),
            claim_envs(&clients[2], &keys, "h", &ids[2], 2, settle),
        );
        let (a, ta) = claims.0.unwrap();
        let (b, _tb) = claims.1.unwrap();
        let (c, _tc) = claims.2.unwrap();
        for (x, y) in [(a, b), (a, c), (b, c)] {
            assert!(!x.overlaps(&y), "{x:?} and {y:?} overlap");
        }
        let mut firsts = [a.first, b.first, c.first];
        firsts.sort();
        assert_eq!(firsts[0], 0, "the lowest ids are taken");
        assert!(firsts[2] <= 8, "blocks are packed: {firsts:?}");
        // Every claim is visible to a fourth session.
        let live = live_sims(&clients[3], &keys).await.unwrap();
        assert_eq!(live.len(), 3, "{live:?}");
        // a's block is given back; once the bus says so (the router takes
        // the undeclaration a moment after it is sent; a liveness guard,
        // not a timing assertion), a newcomer of the same size takes it.
        ta.undeclare().await.unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        while live_sims(&clients[3], &keys).await.unwrap().len() != 2 {
            assert!(std::time::Instant::now() < deadline, "a's token never went");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let (d, _td) = claim_envs(&clients[3], &keys, "h", &ReplicaId::random(), 4, settle)
            .await
            .unwrap();
        // The lowest free block as the bus shows it now: a's, or lower
        // where a claim that yielded left a gap.
        assert_eq!(Some(d), lowest_free_block(&[b, c], 4), "{a:?} {b:?} {c:?}");
    }

    #[test]
    fn host_names_fit_in_a_key_chunk_and_ids_differ() {
        assert_eq!(host_name(Some("worker 1/a*")), "worker-1-a-");
        assert!(!host_name(None).is_empty());
        let (a, b) = (ReplicaId::random(), ReplicaId::random());
        assert_eq!(a.0.len(), 16);
        assert_ne!(a, b);
    }
}
