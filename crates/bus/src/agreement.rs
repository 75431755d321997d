//! Agreement: a replica joins a running system only when the settings it
//! depends on agree with those of every replica already there
//! (docs/protocol.md, "Agreement"). A sim with another camera size, a
//! mapper with another map size, a policy of another variant or any
//! service of another run id would otherwise join quietly and be fed
//! messages it can only reject, or feed others ones they must reject.
//!
//! Each replica states its settings ([`Settings`]: only the ones it
//! depends on, by name) on a queryable `{ns}/settings/{service}/{host}/{replica}`,
//! and queries every other one's with its own as the query's payload:
//! - the newcomer compares the replies and, on the first setting a reply
//!   states with another value, refuses to start ([`BusError::Disagrees`],
//!   naming the setting, both values and the other replica);
//! - a running replica compares the query's payload with its own settings
//!   and logs a warning naming the refused replica and the setting.
//!
//! The newcomer does this before it claims env ids or announces itself,
//! so a refused replica never takes envs from the others.

use crate::session::BusError;
use mast_msgs::{decode, encode, Keys, Settings, PROTOCOL_VERSION};
use std::collections::BTreeMap;
use std::time::Duration;
use zenoh::Wait;

/// How long a starting replica waits for the others' settings. Replies
/// come as soon as every queryable has answered (a few ms through a
/// router); the bound matters only when one cannot answer.
pub const SETTINGS_WAIT: Duration = Duration::from_secs(2);

/// A replica's side of the agreement while it runs: the queryable that
/// answers other replicas with its settings and warns of those refused.
/// Dropping it undeclares the queryable.
pub struct Agreement {
    _queryable: zenoh::query::Queryable<()>,
}

/// The settings a replica states.
pub fn settings_of(
    service: &str,
    host: &str,
    replica: &str,
    values: BTreeMap<String, String>,
) -> Settings {
    Settings {
        version: PROTOCOL_VERSION,
        service: service.to_string(),
        host: host.to_string(),
        replica: replica.to_string(),
        values,
    }
}

/// Answers settings queries with `own`, and checks `own` against every
/// other replica's: `Err(BusError::Disagrees)` on the first setting that
/// differs.
pub async fn agree(
    session: &zenoh::Session,
    keys: &Keys,
    own: Settings,
) -> Result<Agreement, BusError> {
    let zerr = |e: zenoh::Error| BusError::Zenoh(e.to_string());
    let key = keys.settings(&own.service, &own.host, &own.replica);
    let bytes = encode(&own);
    let answer = own.clone();
    let queryable = session
        .declare_queryable(&key)
        .callback(move |query| {
            if let Some(theirs) = query
                .payload()
                .and_then(|p| decode::<Settings>(&p.to_bytes()).ok())
            {
                if let Some((name, ours, other)) = answer.disagreement(&theirs) {
                    if theirs.replica != answer.replica {
                        tracing::warn!(
                            "refused a {} replica {} on host {}: its {name} is {other}, this {}'s is {ours} (docs/protocol.md, \"Agreement\")",
                            theirs.service,
                            theirs.replica,
                            theirs.host,
                            answer.service
                        );
                    }
                }
            }
            if let Err(e) = query.reply(query.key_expr().clone(), encode(&answer)).wait() {
                tracing::debug!("settings reply: {e}");
            }
        })
        .await
        .map_err(zerr)?;
    let replies = session
        .get(keys.settings_all())
        .payload(bytes)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .target(zenoh::query::QueryTarget::All)
        .timeout(SETTINGS_WAIT)
        .await
        .map_err(zerr)?;
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else {
            continue;
        };
        // Replies that do not decode are not a replica's: a stranger's
        // queryable cannot stop a start.
        let Ok(theirs) = decode::<Settings>(&sample.payload().to_bytes()) else {
            continue;
        };
        if theirs.replica == own.replica {
            continue;
        }
        if let Some((name, ours, other)) = own.disagreement(&theirs) {
            return Err(BusError::Disagrees {
                setting: name.to_string(),
                ours: ours.to_string(),
                theirs: other.to_string(),
                service: theirs.service.clone(),
                replica: theirs.replica.clone(),
                host: theirs.host.clone(),
            });
        }
    }
    Ok(Agreement {
        _queryable: queryable,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(pairs: &[(&str, &str)]) -> BTreeMap<String, String> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    /// Two clients of one router on a loopback port (and the router).
    async fn two_sessions() -> (zenoh::Session, zenoh::Session, zenoh::Session) {
        let (router, ep) = crate::test_bus::router().await;
        (
            crate::test_bus::client(&ep).await,
            crate::test_bus::client(&ep).await,
            router,
        )
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_replica_that_disagrees_is_refused_and_one_that_agrees_joins() {
        let keys = Keys::new("t/agreement").unwrap();
        let (a, b, _router) = two_sessions().await;
        let sim = settings_of(
            "sim",
            "h1",
            "aa",
            values(&[("run_id", "r"), ("camera", "64x64")]),
        );
        let _running = agree(&a, &keys, sim).await.expect("alone, it agrees");
        // The peers' declarations need a moment to cross the link.
        let policy = |camera: &str, replica: &str| {
            settings_of(
                "policy",
                "h2",
                replica,
                values(&[("run_id", "r"), ("camera", camera), ("map", "8x8")]),
            )
        };
        let mut refused = None;
        for _ in 0..50 {
            match agree(&b, &keys, policy("128x128", "bb")).await {
                Err(e) => {
                    refused = Some(e);
                    break;
                }
                Ok(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
        let err = refused.expect("a policy of another image size is refused");
        assert!(
            matches!(&err, BusError::Disagrees { setting, ours, theirs, service, replica, host }
                if setting == "camera" && ours == "128x128" && theirs == "64x64"
                    && service == "sim" && replica == "aa" && host == "h1"),
            "{err}"
        );
        let text = err.to_string();
        assert!(
            text.contains("camera") && text.contains("128x128") && text.contains("64x64"),
            "{text}"
        );
        // One that agrees on what both state joins (the map is the policy's alone).
        let _joined = agree(&b, &keys, policy("64x64", "cc"))
            .await
            .expect("an agreeing policy joins");
        // And a later newcomer meets both: another run id is refused by
        // whichever it asks first.
        let other_run = settings_of(
            "mapper",
            "h3",
            "dd",
            values(&[("run_id", "s"), ("map", "8x8")]),
        );
        let err = agree(&b, &keys, other_run)
            .await
            .err()
            .expect("another run is refused");
        assert!(
            matches!(&err, BusError::Disagrees { setting, .. } if setting == "run_id"),
            "{err}"
        );
        a.close().await.unwrap();
        b.close().await.unwrap();
    }
}
