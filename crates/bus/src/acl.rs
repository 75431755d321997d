//! Who may publish what on a secured bus: the service identities, the keys
//! each one may put, and the Zenoh access-control config the secure router
//! (`mast router --certs DIR`) enforces with them.
//!
//! An identity is the common name of a certificate that the bus's CA signed
//! (`mast certs` makes one per identity). The router checks every message
//! that arrives on a client's link against the rights of the link's
//! certificate; what it sends out is not filtered. Every identity may
//! subscribe and query anything; putting on a key of the table below, or
//! answering queries on one, is for its owner alone. The table is
//! docs/security.md's "Who may publish what".

use crate::config::{BusConfig, Mode, TlsConfig};
use crate::session::{zenoh_config, BusError};
use mast_msgs::Keys;
use serde_json::{json, Value};
use std::path::Path;

/// A service identity: a certificate common name and what it may publish.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    /// The certificate's common name (`sim`, `trainer`, …).
    pub name: &'static str,
    /// Who holds it.
    pub holder: &'static str,
}

/// Every identity `mast certs` makes a certificate for.
pub const IDENTITIES: [Identity; 7] = [
    Identity {
        name: "router",
        holder: "the Zenoh router (`mast router`); relays everything, so it may put anything",
    },
    Identity {
        name: "sim",
        holder: "the simulator (and `mast replay` in the sim's place)",
    },
    Identity {
        name: "mapper",
        holder: "the mapper",
    },
    Identity {
        name: "policy",
        holder: "the policy, or an agent in its place (`mast oracle`)",
    },
    Identity {
        name: "trainer",
        holder: "the trainer",
    },
    Identity {
        name: "recorder",
        holder: "the MCAP recorder (`mast record`)",
    },
    Identity {
        name: "observer",
        holder: "tools that only read: `mast health`, dashboards, scripts",
    },
];

/// What one identity may do beyond reading.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Rights {
    /// Key expressions it may put on.
    pub put: Vec<String>,
    /// Key expressions it may declare queryables on and reply from: a
    /// replica's settings are among them (a stranger answering for a sim
    /// could refuse every newcomer, docs/protocol.md, "Agreement").
    pub answer: Vec<String>,
    /// Key expressions it may declare liveliness tokens on: a replica's
    /// token makes sims route envs to it (docs/protocol.md, "Replicas"),
    /// so a stranger's token could take envs it cannot serve.
    pub announce: Vec<String>,
}

/// The rights of `identity` in namespace `keys`; `None` for a name that is
/// not in [`IDENTITIES`].
pub fn rights(identity: &str, keys: &Keys) -> Option<Rights> {
    let ns = keys.namespace();
    let r = match identity {
        // A router relays what other routers received from their clients,
        // so its links carry every kind of message.
        "router" => Rights {
            put: vec![format!("{ns}/**")],
            answer: vec![format!("{ns}/**")],
            announce: vec![format!("{ns}/**")],
        },
        "sim" => Rights {
            put: vec![keys.obs_all(), keys.episode_end_all(), keys.status("sim")],
            answer: vec![keys.scene_all(), keys.settings_of("sim")],
            announce: vec![keys.live_all("sim")],
        },
        "mapper" => Rights {
            put: vec![keys.map_all(), keys.status("mapper")],
            answer: vec![keys.settings_of("mapper")],
            announce: vec![keys.live_all("mapper")],
        },
        "policy" => Rights {
            put: vec![
                keys.action_all(),
                keys.status("policy"),
                keys.status("oracle"),
            ],
            answer: vec![keys.settings_of("policy")],
            announce: vec![keys.live_all("policy")],
        },
        "trainer" => Rights {
            put: vec![keys.weights(), keys.status("trainer")],
            answer: vec![keys.settings_of("trainer")],
            announce: vec![],
        },
        "recorder" => Rights {
            put: vec![keys.status("recorder")],
            answer: vec![],
            announce: vec![],
        },
        "observer" => Rights::default(),
        _ => return None,
    };
    Some(r)
}

/// Zenoh's `access_control` section for a secure router of namespace
/// `keys`: each key of [`rights`] is denied to every identity but its
/// owner(s); everything else passes.
///
/// Deny rules under a default of "allow", as docker/zenoh-acl.json5 has
/// always had, rather than allow rules under a default of "deny": the one
/// default-deny run tried (over zenoh's TLS-over-TCP link, since dropped
/// as unsound, docs/security.md) lost an action at the router and stalled,
/// and it was not tried again. What "allow" leaves open is putting on keys
/// that no service reads (every key a service subscribes to is in the
/// table), which docs/security.md says.
pub fn access_control(keys: &Keys) -> Value {
    // What some identity other than the router owns.
    let mut protected_put: Vec<String> = Vec::new();
    let mut protected_answer: Vec<String> = Vec::new();
    let mut protected_announce: Vec<String> = Vec::new();
    for identity in IDENTITIES.iter().filter(|i| i.name != "router") {
        let r = rights(identity.name, keys).expect("every identity has rights");
        protected_put.extend(r.put);
        protected_answer.extend(r.answer);
        protected_announce.extend(r.announce);
    }
    // The run's description is the launcher's, whose process holds the
    // router: a stranger answering there could hand every service
    // started with --run-from-bus its own settings.
    protected_answer.push(keys.run_description());
    // The rules a holder of `identity` is subject to: every protected key
    // it does not own. (Within one subject a matching deny wins; across the
    // subjects a link matches, one that allows is enough, so the wildcard
    // subject denies everything protected and each identity's own subject
    // denies all but its keys.)
    let mut rules: Vec<Value> = Vec::new();
    let rules_of = |identity: Option<&str>, rules: &mut Vec<Value>| -> Vec<String> {
        let own = identity.and_then(|i| rights(i, keys)).unwrap_or_default();
        let not_owned = |protected: &[String], owned: &[String]| -> Vec<String> {
            protected
                .iter()
                .filter(|k| !owned.iter().any(|o| includes(o, k)))
                .cloned()
                .collect()
        };
        let put = not_owned(&protected_put, &own.put);
        let answer = not_owned(&protected_answer, &own.answer);
        let announce = not_owned(&protected_announce, &own.announce);
        let name = identity.unwrap_or("others");
        let mut ids = Vec::new();
        if !put.is_empty() {
            rules.push(json!({
                "id": format!("{name}-may-not-put"),
                "permission": "deny",
                "flows": ["ingress"],
                "messages": ["put", "delete"],
                "key_exprs": put,
            }));
            ids.push(format!("{name}-may-not-put"));
        }
        if !answer.is_empty() {
            rules.push(json!({
                "id": format!("{name}-may-not-answer"),
                "permission": "deny",
                "flows": ["ingress"],
                "messages": ["declare_queryable", "reply"],
                "key_exprs": answer,
            }));
            ids.push(format!("{name}-may-not-answer"));
        }
        if !announce.is_empty() {
            rules.push(json!({
                "id": format!("{name}-may-not-announce"),
                "permission": "deny",
                "flows": ["ingress"],
                "messages": ["liveliness_token"],
                "key_exprs": announce,
            }));
            ids.push(format!("{name}-may-not-announce"));
        }
        ids
    };
    let mut subjects = vec![json!({ "id": "certified" })];
    let mut policies = vec![json!({
        "id": "certified-links",
        "subjects": ["certified"],
        "rules": rules_of(None, &mut rules),
    })];
    for identity in IDENTITIES {
        if identity.name == "observer" {
            // No rights beyond reading: the wildcard subject's rules apply.
            continue;
        }
        subjects.push(json!({ "id": identity.name, "cert_common_names": [identity.name] }));
        let own = rules_of(Some(identity.name), &mut rules);
        // An identity that owns everything (the router) gets a rule that
        // allows all it relays: samples, and the queryables, replies and
        // liveliness tokens of the services behind another router (the
        // wildcard subject's denials would otherwise stop those on a link
        // between routers).
        let own = if own.is_empty() {
            rules.push(json!({
                "id": format!("{}-relays", identity.name),
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put", "delete", "declare_queryable", "reply", "liveliness_token"],
                "key_exprs": [format!("{}/**", keys.namespace())],
            }));
            vec![format!("{}-relays", identity.name)]
        } else {
            own
        };
        policies.push(json!({
            "id": format!("{}-publishes", identity.name),
            "subjects": [identity.name],
            "rules": own,
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "allow",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// Whether key expression `owned` covers every key `protected` matches
/// (`mast/**` covers `mast/sim/*/obs`): ownership is by inclusion, not by
/// spelling, or the router, which owns `NS/**`, would be denied every
/// protected key on the links between routers.
fn includes(owned: &str, protected: &str) -> bool {
    match (
        zenoh::key_expr::KeyExpr::new(owned),
        zenoh::key_expr::KeyExpr::new(protected),
    ) {
        (Ok(o), Ok(p)) => o.includes(&p),
        _ => owned == protected,
    }
}

/// The Zenoh config of a secure router: mutual TLS over QUIC on `listen`
/// (`quic/` endpoints) with the `router` identity of `certs` (a `mast certs`
/// directory), and [`access_control`] for namespace `keys`.
pub fn secure_router_config(
    listen: &[String],
    connect: &[String],
    certs: &Path,
    keys: &Keys,
) -> Result<zenoh::Config, BusError> {
    let bus = BusConfig {
        mode: Mode::Router,
        listen: listen.to_vec(),
        connect: connect.to_vec(),
        tls: TlsConfig::from_dir(certs, "router"),
        ..BusConfig::default()
    };
    let mut cfg = zenoh_config(&bus)?;
    cfg.insert_json5("access_control", &access_control(keys).to_string())
        .map_err(|e| BusError::Config(format!("access_control: {e}")))?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_owner_may_put_on_a_protected_key() {
        let keys = Keys::default();
        let may_put = |who: &str, key: &str| {
            rights(who, &keys).unwrap().put.iter().any(|ke| {
                zenoh::key_expr::KeyExpr::new(ke.as_str())
                    .unwrap()
                    .includes(&zenoh::key_expr::KeyExpr::new(key).unwrap())
            })
        };
        for (key, owners) in [
            ("mast/trainer/weights", &["router", "trainer"][..]),
            ("mast/sim/3/obs", &["router", "sim"]),
            ("mast/sim/0/episode", &["router", "sim"]),
            ("mast/mapper/1/map", &["router", "mapper"]),
            ("mast/policy/2/action", &["router", "policy"]),
            ("mast/oracle/status", &["router", "policy"]),
            ("mast/recorder/status", &["router", "recorder"]),
            ("other/trainer/weights", &[]),
        ] {
            let holders: Vec<&str> = IDENTITIES
                .iter()
                .map(|i| i.name)
                .filter(|n| may_put(n, key))
                .collect();
            assert_eq!(holders, owners, "{key}");
        }
        assert_eq!(rights("intruder", &keys), None);
        // Replica tokens: each service announces its own kind only.
        for (key, owners) in [
            ("mast/live/sim/h/r/0/4", &["router", "sim"][..]),
            ("mast/live/policy/h/r", &["router", "policy"]),
            ("mast/live/mapper/h/r", &["router", "mapper"]),
        ] {
            let holders: Vec<&str> = IDENTITIES
                .iter()
                .map(|i| i.name)
                .filter(|n| {
                    rights(n, &keys).unwrap().announce.iter().any(|ke| {
                        zenoh::key_expr::KeyExpr::new(ke.as_str())
                            .unwrap()
                            .includes(&zenoh::key_expr::KeyExpr::new(key).unwrap())
                    })
                })
                .collect();
            assert_eq!(holders, owners, "{key}");
        }
    }

    #[test]
    fn a_router_link_relays_every_protected_key() {
        // The links between routers carry every service's messages: the
        // router's subject denies nothing and allows all it relays.
        let acl = access_control(&Keys::new("lab/a").unwrap());
        let rules = acl["rules"].as_array().unwrap();
        let policy = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["subjects"] == json!(["router"]))
            .unwrap();
        assert_eq!(policy["rules"], json!(["router-relays"]));
        assert!(!rules
            .iter()
            .any(|r| r["id"].as_str().unwrap().starts_with("router-may-not")));
        let relays = rules.iter().find(|r| r["id"] == "router-relays").unwrap();
        assert_eq!(relays["permission"], "allow");
        assert_eq!(relays["key_exprs"], json!(["lab/a/**"]));
        // Only the router (the launcher's process) answers with the run's
        // description: every other subject denies it.
        for p in acl["policies"].as_array().unwrap() {
            if p["subjects"] == json!(["router"]) {
                continue;
            }
            let denied = p["rules"].as_array().unwrap().iter().any(|id| {
                rules.iter().any(|r| {
                    r["id"] == *id
                        && r["messages"] == json!(["declare_queryable", "reply"])
                        && r["key_exprs"]
                            .as_array()
                            .unwrap()
                            .contains(&json!("lab/a/run/description"))
                })
            });
            assert!(denied, "{} may answer the run description", p["id"]);
        }
        // Ownership is by inclusion: the sim owns each env's observations.
        assert!(includes("lab/a/sim/*/obs", "lab/a/sim/*/obs"));
        assert!(includes("lab/a/**", "lab/a/sim/*/obs"));
        assert!(!includes("lab/a/sim/*/obs", "lab/a/trainer/weights"));
    }

    #[test]
    fn the_router_config_accepts_the_acl() {
        let mut cfg = zenoh::Config::default();
        let acl = access_control(&Keys::new("lab/a").unwrap());
        cfg.insert_json5("access_control", &acl.to_string())
            .expect("zenoh parses the generated access_control section");
        let back: Value = serde_json::from_str(&cfg.get_json("access_control").unwrap()).unwrap();
        assert_eq!(back["default_permission"], "allow");
        let trainer = back["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["id"] == "trainer")
            .unwrap();
        assert_eq!(trainer["cert_common_names"], json!(["trainer"]));
        // The trainer's own rules deny the sim's keys but not its weights.
        let rules = back["rules"].as_array().unwrap();
        let trainer_denies = rules
            .iter()
            .find(|r| r["id"] == "trainer-may-not-put")
            .unwrap()["key_exprs"]
            .to_string();
        assert!(
            trainer_denies.contains("lab/a/sim/*/obs"),
            "{trainer_denies}"
        );
        assert!(
            !trainer_denies.contains("lab/a/trainer/weights"),
            "{trainer_denies}"
        );
        let others = rules
            .iter()
            .find(|r| r["id"] == "others-may-not-put")
            .unwrap()["key_exprs"]
            .to_string();
        assert!(others.contains("lab/a/trainer/weights"), "{others}");
        // The observer may read but has no subject of its own.
        assert!(!back["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s["id"] == "observer"));
    }
}
