//! Every Zenoh key expression of the system, in one place.
//!
//! All keys live under a namespace prefix (default `mast`) so that two
//! systems can share one Zenoh network. `{env}` is the environment index as a
//! decimal number.
//!
//! | key | publisher | message |
//! | --- | --- | --- |
//! | `{ns}/sim/{env}/obs` | sim | [`Observation`](crate::Observation) |
//! | `{ns}/sim/{env}/scene` | sim (queryable) | [`SceneInfo`](crate::SceneInfo) |
//! | `{ns}/sim/{env}/episode` | sim | [`EpisodeEnd`](crate::EpisodeEnd) |
//! | `{ns}/mapper/{env}/map` | mapper | [`MapMsg`](crate::MapMsg) |
//! | `{ns}/policy/{env}/action` | policy | [`ActionMsg`](crate::ActionMsg) |
//! | `{ns}/trainer/weights` | trainer | [`WeightsMsg`](crate::WeightsMsg) |
//! | `{ns}/{service}/status` | every service | [`Status`](crate::Status) |
//! | `{ns}/live/{service}/{host}/{replica}` | mapper, policy | liveliness token |
//! | `{ns}/live/sim/{host}/{replica}/{first}/{count}` | sim | liveliness token: env ids `first..first+count` |

/// Default namespace prefix.
pub const DEFAULT_NAMESPACE: &str = "mast";

/// A namespace that cannot prefix key expressions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid namespace `{namespace}`: {reason}")]
pub struct KeyError {
    pub namespace: String,
    pub reason: &'static str,
}

/// Builds the key expressions of one namespace.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    ns: String,
}

impl Default for Keys {
    fn default() -> Self {
        Keys {
            ns: DEFAULT_NAMESPACE.to_string(),
        }
    }
}

impl Keys {
    /// Keys under `namespace` (one or more `/`-separated chunks, no wildcards).
    pub fn new(namespace: &str) -> Result<Self, KeyError> {
        let bad = |reason| KeyError {
            namespace: namespace.to_string(),
            reason,
        };
        if namespace.is_empty() {
            return Err(bad("it is empty"));
        }
        if namespace.starts_with('/') || namespace.ends_with('/') || namespace.contains("//") {
            return Err(bad(
                "it has an empty chunk (leading, trailing or double '/')",
            ));
        }
        if namespace
            .chars()
            .any(|c| matches!(c, '*' | '$' | '?' | '#'))
        {
            return Err(bad("it holds a wildcard or reserved character (* $ ? #)"));
        }
        if namespace
            .chars()
            .any(|c| c.is_whitespace() || c.is_control())
        {
            return Err(bad("it holds whitespace"));
        }
        Ok(Keys {
            ns: namespace.to_string(),
        })
    }

    /// The namespace prefix.
    pub fn namespace(&self) -> &str {
        &self.ns
    }

    /// `{ns}/sim/{env}/obs`: one env's observations.
    pub fn obs(&self, env: u32) -> String {
        format!("{}/sim/{env}/obs", self.ns)
    }

    /// `{ns}/sim/*/obs`: every env's observations.
    pub fn obs_all(&self) -> String {
        format!("{}/sim/*/obs", self.ns)
    }

    /// `{ns}/sim/{env}/scene`: the queryable that answers an env's scene and episode.
    pub fn scene(&self, env: u32) -> String {
        format!("{}/sim/{env}/scene", self.ns)
    }

    /// `{ns}/sim/*/scene`: every env's scene queryable.
    pub fn scene_all(&self) -> String {
        format!("{}/sim/*/scene", self.ns)
    }

    /// `{ns}/sim/{env}/episode`: one env's finished-episode reports.
    pub fn episode_end(&self, env: u32) -> String {
        format!("{}/sim/{env}/episode", self.ns)
    }

    /// `{ns}/sim/*/episode`: every env's finished-episode reports.
    pub fn episode_end_all(&self) -> String {
        format!("{}/sim/*/episode", self.ns)
    }

    /// `{ns}/mapper/{env}/map`: one env's egocentric maps.
    pub fn map(&self, env: u32) -> String {
        format!("{}/mapper/{env}/map", self.ns)
    }

    /// `{ns}/mapper/*/map`: every env's maps.
    pub fn map_all(&self) -> String {
        format!("{}/mapper/*/map", self.ns)
    }

    /// `{ns}/policy/{env}/action`: the action for one env.
    pub fn action(&self, env: u32) -> String {
        format!("{}/policy/{env}/action", self.ns)
    }

    /// `{ns}/policy/*/action`: actions for every env.
    pub fn action_all(&self) -> String {
        format!("{}/policy/*/action", self.ns)
    }

    /// `{ns}/trainer/weights`: new policy weights.
    pub fn weights(&self) -> String {
        format!("{}/trainer/weights", self.ns)
    }

    /// `{ns}/{service}/status`: a service's periodic status.
    pub fn status(&self, service: &str) -> String {
        format!("{}/{service}/status", self.ns)
    }

    /// `{ns}/*/status`: every service's status.
    pub fn status_all(&self) -> String {
        format!("{}/*/status", self.ns)
    }

    /// `{ns}/live/{service}/{host}/{replica}`: the liveliness token a mapper
    /// or policy replica holds while it lives (docs/protocol.md, "Replicas").
    pub fn live(&self, service: &str, host: &str, replica: &str) -> String {
        format!("{}/live/{service}/{host}/{replica}", self.ns)
    }

    /// `{ns}/live/sim/{host}/{replica}/{first}/{count}`: the token of a sim
    /// replica that holds env ids `first..first + count`.
    pub fn live_sim(&self, host: &str, replica: &str, first: u32, count: u32) -> String {
        format!("{}/live/sim/{host}/{replica}/{first}/{count}", self.ns)
    }

    /// `{ns}/settings/{service}/{host}/{replica}`: the queryable where a
    /// replica states the settings others must agree with
    /// (docs/protocol.md, "Agreement").
    pub fn settings(&self, service: &str, host: &str, replica: &str) -> String {
        format!("{}/settings/{service}/{host}/{replica}", self.ns)
    }

    /// `{ns}/run/description`: the queryable where the launcher of a run
    /// (`mast train`, `mast up`) answers with the run's description, the
    /// TOML every service of the run is started with; `--run-from-bus`
    /// takes it from there (docs/configuration.md).
    pub fn run_description(&self) -> String {
        format!("{}/run/description", self.ns)
    }

    /// `{ns}/settings/**`: every replica's settings.
    pub fn settings_all(&self) -> String {
        format!("{}/settings/**", self.ns)
    }

    /// `{ns}/settings/{service}/**`: the settings of `service`'s replicas.
    pub fn settings_of(&self, service: &str) -> String {
        format!("{}/settings/{service}/**", self.ns)
    }

    /// `{ns}/live/{service}/**`: every live replica of `service`.
    pub fn live_all(&self, service: &str) -> String {
        format!("{}/live/{service}/**", self.ns)
    }

    /// The replica a liveliness key names, if `key` is one of [`Keys::live`]
    /// or [`Keys::live_sim`] in this namespace.
    pub fn replica_of(&self, key: &str) -> Option<LiveReplica> {
        let rest = key.strip_prefix(&self.ns)?.strip_prefix("/live/")?;
        let chunks: Vec<&str> = rest.split('/').collect();
        let (service, host, replica) = match chunks[..] {
            [s, h, r] | [s, h, r, _, _] => (s, h, r),
            _ => return None,
        };
        let block = match chunks[..] {
            [_, _, _, first, count] => Some((first.parse().ok()?, count.parse().ok()?)),
            _ => None,
        };
        if (service == "sim") != block.is_some() {
            return None;
        }
        Some(LiveReplica {
            service: service.to_string(),
            host: host.to_string(),
            replica: replica.to_string(),
            block,
        })
    }

    /// The env index in a key of the form `{ns}/{service}/{env}/...`, if the
    /// key has that form.
    pub fn env_of(&self, key: &str) -> Option<u32> {
        let rest = key.strip_prefix(&self.ns)?.strip_prefix('/')?;
        let mut chunks = rest.split('/');
        chunks.next()?;
        chunks.next()?.parse().ok()
    }
}

/// A replica as its liveliness key names it ([`Keys::replica_of`]).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct LiveReplica {
    pub service: String,
    pub host: String,
    pub replica: String,
    /// A sim's env ids: `(first, count)`.
    pub block: Option<(u32, u32)>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_carry_the_namespace() {
        let k = Keys::new("lab/a").unwrap();
        assert_eq!(k.obs(3), "lab/a/sim/3/obs");
        assert_eq!(k.action(0), "lab/a/policy/0/action");
        assert_eq!(k.status("sim"), "lab/a/sim/status");
        assert_eq!(Keys::default().weights(), "mast/trainer/weights");
    }

    #[test]
    fn liveliness_keys_are_parsed_back() {
        let k = Keys::new("lab/a").unwrap();
        let p = k.replica_of(&k.live("policy", "host-1", "00ff")).unwrap();
        assert_eq!(
            (
                p.service.as_str(),
                p.host.as_str(),
                p.replica.as_str(),
                p.block
            ),
            ("policy", "host-1", "00ff", None)
        );
        let s = k.replica_of(&k.live_sim("h", "ab", 8, 4)).unwrap();
        assert_eq!((s.service.as_str(), s.block), ("sim", Some((8, 4))));
        // A sim token without its block, a policy token with one, another
        // namespace, bad numbers: none is a replica.
        assert_eq!(k.replica_of(&k.live("sim", "h", "ab")), None);
        assert_eq!(k.replica_of("lab/a/live/policy/h/r/1/2"), None);
        assert_eq!(k.replica_of("mast/live/policy/h/r"), None);
        assert_eq!(k.replica_of("lab/a/live/sim/h/r/x/2"), None);
    }

    #[test]
    fn env_is_parsed_back() {
        let k = Keys::default();
        assert_eq!(k.env_of(&k.obs(17)), Some(17));
        assert_eq!(k.env_of(&k.action(2)), Some(2));
        assert_eq!(k.env_of("other/sim/1/obs"), None);
        assert_eq!(k.env_of("mast/sim/x/obs"), None);
    }

    #[test]
    fn bad_namespaces_are_refused() {
        for ns in ["", "/mast", "mast/", "a//b", "ma*st", "a b", "$x"] {
            assert!(Keys::new(ns).is_err(), "{ns:?} accepted");
        }
    }
}
