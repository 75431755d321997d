//! Configuration, in one documented place for every service.
//!
//! A service's settings are one serde struct (its own section plus the shared
//! `[bus]` section and `run_id`), filled in this order, later sources winning:
//!
//! 1. built-in defaults (the struct's `Default`, or others given to
//!    [`load_with_defaults`]);
//! 2. a TOML file: `--config FILE` or `MAST_CONFIG=FILE`;
//! 3. environment variables `MAST_<SECTION>__<KEY>`, e.g. `MAST_BUS__MODE=client`,
//!    `MAST_SIM__NUM_ENVS=4` (values parse as TOML: `MAST_BUS__CONNECT='["tcp/h:7447"]'`);
//! 4. command-line flags: the common ones below and `--set section.key=value`.
//!
//! A missing file, a type error or an unknown key stops start-up with a
//! message naming the key and the source it came from. One file can hold
//! every service's section, so a service accepts the others' ([`SECTIONS`])
//! and refuses any other top-level key of the file or of `--set`, naming
//! the closest known one: a misspelt section would otherwise change nothing
//! and say nothing. (The environment is not checked: `MAST_PYTHON` and the
//! like are not settings.)

use clap::Args;
use figment::providers::{Env, Format, Serialized, Toml};
use figment::Figment;
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use std::path::PathBuf;

/// Zenoh's roles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Talks to other peers directly and through routers.
    Peer,
    /// Talks only through one router (the default).
    Client,
    /// Routes for others (the launcher and compose run one).
    Router,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// Default rendezvous endpoint: the router that `mast up` (or `mast router`) runs.
pub const DEFAULT_ROUTER_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Listen endpoint of a peer whose `listen` is empty: any free loopback
/// port, so that peers introduced by a router's gossip can link to each
/// other.
pub const DEFAULT_PEER_LISTEN: &str = "tcp/127.0.0.1:0";

/// The `[bus]` section: how a service joins Zenoh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// Zenoh mode. Default `client`: every message goes through the
    /// router, so what one subscriber receives every other one receives
    /// too, even from a publisher killed mid-send, and the router's access
    /// control sees all traffic (see docs/configuration.md, "Topology").
    pub mode: Mode,
    /// Endpoints to listen on. Default `[]` (a client listens nowhere); a
    /// peer with none listens on [`DEFAULT_PEER_LISTEN`].
    pub listen: Vec<String>,
    /// Endpoints to connect to. Default `["tcp/127.0.0.1:7447"]`, the
    /// launcher's router on loopback.
    pub connect: Vec<String>,
    /// Prefix of every key expression, so two systems can share a network.
    /// Default `mast`.
    pub namespace: String,
    /// Multicast scouting. Default off: CI and containers lack multicast, and
    /// explicit endpoints make the topology reproducible.
    pub multicast_scouting: bool,
    /// A Zenoh JSON5 config file to start from (access control, TLS, …);
    /// the keys above are applied on top. Default none.
    pub zenoh_config: Option<PathBuf>,
    /// How long a client waits at start for one of its `connect` endpoints,
    /// in ms, retrying with back-off; -1 waits for ever (the default, so
    /// services may start before their router). Zenoh's
    /// `connect/timeout_ms` in `zenoh_config` wins over it.
    pub connect_timeout_ms: i64,
    /// The longest wait, in ms, between attempts to link a `connect`
    /// endpoint again after its link was lost (Zenoh's
    /// `connect/retry/period_max_ms`, whose own default is 4000; applied
    /// over `zenoh_config`). Default 1000: a router mesh is linked again
    /// within about a second of a healed partition or a restarted router
    /// (docs/scaling.md, "Network faults").
    pub reconnect_max_ms: u64,
    /// Mutual TLS (`[bus.tls]`): this service's certificate and key and the
    /// CA that signs every identity on the bus. Default off (plain TCP).
    /// See docs/security.md.
    pub tls: TlsConfig,
    /// The host this service says it runs on, as replicas tell each other
    /// (a sim gives its envs to mappers and policies of its own host
    /// first, docs/protocol.md "Replicas"). Default: the machine's host
    /// name. Set it where several emulated hosts share one (network
    /// namespaces) or one host has many names (containers).
    pub host: Option<String>,
}

/// The `[bus.tls]` table: files made by `mast certs`, all three or none.
///
/// With them the session speaks mutual TLS over Zenoh's QUIC transport
/// only (`quic/` endpoints), shows its certificate to the router and accepts only a
/// router whose certificate the CA signed for the endpoint's host name. The
/// router tells services apart by the certificate's common name, which is
/// the service identity (`sim`, `trainer`, …) its access control grants
/// rights to.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TlsConfig {
    /// The bus CA's certificate, PEM (`ca.pem` of `mast certs`).
    pub ca: Option<PathBuf>,
    /// This service's certificate, PEM (`<identity>.pem`).
    pub certificate: Option<PathBuf>,
    /// This service's private key, PEM (`<identity>-key.pem`); keep it
    /// readable by the service alone.
    pub private_key: Option<PathBuf>,
}

impl TlsConfig {
    /// The three files, when TLS is on; `Ok(None)` when it is off; an error
    /// naming what is missing when only some are set.
    pub fn files(&self) -> Result<Option<TlsFiles<'_>>, String> {
        match (&self.ca, &self.certificate, &self.private_key) {
            (None, None, None) => Ok(None),
            (Some(ca), Some(certificate), Some(private_key)) => Ok(Some(TlsFiles {
                ca,
                certificate,
                private_key,
            })),
            _ => {
                let missing: Vec<&str> = [
                    ("bus.tls.ca", self.ca.is_none()),
                    ("bus.tls.certificate", self.certificate.is_none()),
                    ("bus.tls.private_key", self.private_key.is_none()),
                ]
                .into_iter()
                .filter_map(|(k, m)| m.then_some(k))
                .collect();
                Err(format!(
                    "TLS needs bus.tls.ca, bus.tls.certificate and bus.tls.private_key \
                     together; {} not set",
                    missing.join(" and ")
                ))
            }
        }
    }

    /// The files `mast certs --out DIR` made for `identity`.
    pub fn from_dir(dir: &std::path::Path, identity: &str) -> Self {
        TlsConfig {
            ca: Some(dir.join("ca.pem")),
            certificate: Some(dir.join(format!("{identity}.pem"))),
            private_key: Some(dir.join(format!("{identity}-key.pem"))),
        }
    }

    /// `--set` flags that give a child process these settings.
    pub fn as_set_flags(&self) -> Vec<String> {
        let mut flags = Vec::new();
        for (key, path) in [
            ("ca", &self.ca),
            ("certificate", &self.certificate),
            ("private_key", &self.private_key),
        ] {
            if let Some(p) = path {
                flags.push("--set".to_string());
                // A TOML string: quoted and escaped.
                flags.push(format!(
                    "bus.tls.{key}={}",
                    toml::Value::String(p.display().to_string())
                ));
            }
        }
        flags
    }
}

/// The files of an enabled [`TlsConfig`].
#[derive(Debug, Clone, Copy)]
pub struct TlsFiles<'a> {
    pub ca: &'a std::path::Path,
    pub certificate: &'a std::path::Path,
    pub private_key: &'a std::path::Path,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            mode: Mode::Client,
            listen: Vec::new(),
            connect: vec![DEFAULT_ROUTER_ENDPOINT.to_string()],
            namespace: mast_msgs::keys::DEFAULT_NAMESPACE.to_string(),
            multicast_scouting: false,
            zenoh_config: None,
            connect_timeout_ms: -1,
            reconnect_max_ms: 1000,
            tls: TlsConfig::default(),
            host: None,
        }
    }
}

/// Flags every service binary accepts.
#[derive(Debug, Clone, Default, Args)]
pub struct CommonArgs {
    /// TOML configuration file (sections `[bus]`, `[sim]`, …).
    #[arg(long, env = "MAST_CONFIG", global = true)]
    pub config: Option<PathBuf>,
    /// Zenoh mode (overrides `bus.mode`).
    #[arg(long, value_enum, global = true)]
    pub mode: Option<Mode>,
    /// Endpoint to listen on, repeatable (replaces `bus.listen`).
    #[arg(long, global = true)]
    pub listen: Vec<String>,
    /// Endpoint to connect to, repeatable (replaces `bus.connect`).
    #[arg(long, global = true)]
    pub connect: Vec<String>,
    /// Key-expression namespace (overrides `bus.namespace`).
    #[arg(long, global = true)]
    pub namespace: Option<String>,
    /// Run id stamped on every message (overrides `run_id`).
    #[arg(long, global = true)]
    pub run_id: Option<String>,
    /// Any setting as `section.key=value` (value parsed as TOML), repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE", global = true)]
    pub set: Vec<String>,
    /// Take the run's description from its launcher on the bus
    /// (`{ns}/run/description`) in place of `--config`, waiting for it as
    /// for the router: a service started by hand joins a `mast train` or
    /// `mast up` run with the settings the launcher's children have
    /// (docs/configuration.md, "One description of a run").
    #[arg(long, global = true, conflicts_with = "config")]
    pub run_from_bus: bool,
    /// The run description's text once fetched (`--run-from-bus`,
    /// [`crate::main_support`]): it is the file layer when set.
    #[arg(skip)]
    pub run_description: Option<String>,
}

/// Every top-level key a service of the project reads (`print-config`
/// lists each one's; tests/config.rs checks they are all here).
pub const SECTIONS: &[&str] = &[
    "run_id",
    "status_period_ms",
    "bus",
    "telemetry",
    "sim",
    "mapper",
    "policy",
    "model",
    "trainer",
    "ppo",
    "recorder",
];

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config file {0} does not exist")]
    MissingFile(PathBuf),
    #[error("--set {0:?}: expected KEY=VALUE, e.g. --set sim.num_envs=4")]
    BadOverride(String),
    #[error("{origin}: unknown section `{name}`{}; the sections are {}", .closest.as_ref().map(|c| format!(" (did you mean `{c}`?)")).unwrap_or_default(), .known.join(", "))]
    UnknownSection {
        name: String,
        /// Where it came from: the file, or `--set KEY=VALUE`.
        origin: String,
        closest: Option<String>,
        known: Vec<String>,
    },
    #[error("configuration: {0}")]
    Invalid(String),
}

impl From<figment::Error> for ConfigError {
    fn from(e: figment::Error) -> Self {
        // figment's message names the key path and the source (file, env var
        // or flag) of the bad value; keep every error of the chain.
        let all: Vec<String> = e.into_iter().map(|e| e.to_string()).collect();
        ConfigError::Invalid(all.join("; "))
    }
}

/// Loads a service configuration `T` from defaults, file, environment and
/// flags (see the module docs for the order); the defaults are `T::default()`.
pub fn load<T>(args: &CommonArgs) -> Result<T, ConfigError>
where
    T: Serialize + DeserializeOwned + Default,
{
    load_with_defaults(args, T::default())
}

/// [`load`] over other built-in defaults: every key the file, the
/// environment or the flags leave unset takes its value from `defaults`
/// (the trainer's `[ppo]` section takes its preset's, docs/trainer.md).
pub fn load_with_defaults<T>(args: &CommonArgs, defaults: T) -> Result<T, ConfigError>
where
    T: Serialize + DeserializeOwned,
{
    let known = known_sections(&defaults);
    let fig = Figment::from(Serialized::defaults(defaults)).merge(layers(
        args,
        &known,
        Env::prefixed("MAST_").ignore(&["config"]).split("__"),
    )?);
    extract(&fig)
}

/// What `args` set, before any service's defaults: the file, the
/// `MAST_<SECTION>__<KEY>` environment ([`is_setting_variable`]) and the
/// flags, merged as [`load`] merges them into one TOML table, each
/// top-level key checked against [`SECTIONS`].
///
/// A launcher writes it (with its own settings on top, [`set`]) as the
/// run's description, the one file every service it starts reads
/// (docs/configuration.md, "One description of a run").
pub fn merged_settings(args: &CommonArgs) -> Result<toml::Table, ConfigError> {
    let known = sections();
    let env = Env::prefixed("MAST_")
        .ignore(&["config"])
        .filter(|k| is_setting_variable(&format!("MAST_{k}")))
        .split("__");
    extract(&Figment::from(layers(args, &known, env)?))
}

/// Whether an environment variable is a setting ([`load`] reads it):
/// `MAST_<SECTION>__<KEY>` for a section of [`SECTIONS`], or
/// `MAST_RUN_ID` / `MAST_STATUS_PERIOD_MS`; not `MAST_CONFIG`, nor the
/// tools' own `MAST_PYTHON` and the like.
pub fn is_setting_variable(name: &str) -> bool {
    let Some(rest) = name
        .get(..5)
        .filter(|p| p.eq_ignore_ascii_case("MAST_"))
        .and_then(|_| name.get(5..))
    else {
        return false;
    };
    let rest = rest.to_ascii_lowercase();
    let top = rest.split("__").next().unwrap_or_default();
    let sectioned = rest.contains("__");
    SECTIONS
        .iter()
        .any(|s| *s == top && (sectioned || matches!(*s, "run_id" | "status_period_ms")))
}

/// Sets one `KEY=VALUE` (as `--set` takes it: a dotted key, the value
/// parsed as TOML) in `table`, over what it holds; with `only_if_absent`,
/// a key already there is kept. The top-level key is checked against
/// [`SECTIONS`].
pub fn set(table: &mut toml::Table, kv: &str, only_if_absent: bool) -> Result<(), ConfigError> {
    let (key, value) = parse_setting(kv, &sections())?;
    let path: Vec<&str> = key.split('.').collect();
    let mut at = table;
    for (i, part) in path.iter().enumerate() {
        if i + 1 == path.len() {
            if !(only_if_absent && at.contains_key(*part)) {
                at.insert(part.to_string(), value);
            }
            return Ok(());
        }
        let next = at
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        at = match next {
            toml::Value::Table(t) => t,
            other => {
                return Err(ConfigError::Invalid(format!(
                    "--set {kv}: `{}` is {other}, not a table",
                    path[..=i].join(".")
                )))
            }
        };
    }
    Ok(())
}

/// The file, the environment and the flags of `args` over nothing, each
/// top-level key of the file and of `--set` checked against `known`.
fn layers(args: &CommonArgs, known: &[String], env: Env) -> Result<Figment, ConfigError> {
    let mut fig = Figment::new();
    if let Some(text) = &args.run_description {
        if let Ok(table) = toml::from_str::<toml::Table>(text) {
            for name in table.keys() {
                check_section(name, "the run description from the bus", known)?;
            }
        }
        fig = fig.merge(Toml::string(text));
    } else if let Some(path) = &args.config {
        if !path.exists() {
            return Err(ConfigError::MissingFile(path.clone()));
        }
        // A file that does not parse is left to figment, whose message
        // names the line.
        if let Ok(table) = std::fs::read_to_string(path)
            .map_err(|_| ())
            .and_then(|t| toml::from_str::<toml::Table>(&t).map_err(|_| ()))
        {
            for name in table.keys() {
                check_section(name, &path.display().to_string(), known)?;
            }
        }
        fig = fig.merge(Toml::file_exact(path));
    }
    check_environment(std::env::vars_os())?;
    fig = fig.merge(env);
    for kv in &args.set {
        let (key, value) = parse_setting(kv, known)?;
        fig = fig.merge(Serialized::global(key, value));
    }
    if let Some(mode) = args.mode {
        fig = fig.merge(Serialized::global("bus.mode", mode));
    }
    if !args.listen.is_empty() {
        fig = fig.merge(Serialized::global("bus.listen", &args.listen));
    }
    if !args.connect.is_empty() {
        fig = fig.merge(Serialized::global("bus.connect", &args.connect));
    }
    if let Some(ns) = &args.namespace {
        fig = fig.merge(Serialized::global("bus.namespace", ns));
    }
    if let Some(run) = &args.run_id {
        fig = fig.merge(Serialized::global("run_id", run));
    }
    Ok(fig)
}

/// A `--set` flag's dotted key and TOML value, its section checked
/// against `known`.
fn parse_setting<'a>(kv: &'a str, known: &[String]) -> Result<(&'a str, toml::Value), ConfigError> {
    let (key, value) = kv
        .split_once('=')
        .filter(|(k, _)| !k.trim().is_empty())
        .ok_or_else(|| ConfigError::BadOverride(kv.to_string()))?;
    let section = key.trim().split('.').next().unwrap_or_default();
    check_section(section, &format!("--set {kv}"), known)?;
    Ok((key.trim(), parse_toml_value(value.trim())))
}

/// `fig` as `T`, with a safety net over figment's parsers (one panic is
/// known and checked for in [`check_environment`]): a panic there is a
/// bad setting, not a crash.
fn extract<T: DeserializeOwned>(fig: &Figment) -> Result<T, ConfigError> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| fig.extract::<T>())) {
        Ok(r) => Ok(r?),
        Err(panic) => Err(ConfigError::Invalid(format!(
            "the configuration library failed on a setting: {}",
            panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("(no message)")
        ))),
    }
}

/// [`SECTIONS`], owned, as [`check_section`] takes them.
fn sections() -> Vec<String> {
    SECTIONS.iter().map(|s| s.to_string()).collect()
}

/// [`SECTIONS`] and the top-level keys of the service's own configuration
/// (an example or a tool may have sections of its own).
fn known_sections<T: Serialize>(defaults: &T) -> Vec<String> {
    let own: Vec<String> = match serde_json::to_value(defaults) {
        Ok(serde_json::Value::Object(m)) => m.keys().cloned().collect(),
        _ => Vec::new(),
    };
    let mut all = sections();
    for k in own {
        if !all.contains(&k) {
            all.push(k);
        }
    }
    all
}

/// Refuses a top-level key no service reads, naming the closest known one
/// when it is a likely misspelling (at most a third of its letters off).
fn check_section(name: &str, origin: &str, known: &[String]) -> Result<(), ConfigError> {
    if known.iter().any(|k| k == name) {
        return Ok(());
    }
    let closest = known
        .iter()
        .map(|k| (strsim::damerau_levenshtein(name, k), k))
        .min()
        .filter(|(d, k)| *d * 3 <= k.len().max(name.len()))
        .map(|(_, k)| k.clone());
    Err(ConfigError::UnknownSection {
        name: name.to_string(),
        origin: origin.to_string(),
        closest,
        known: known.to_vec(),
    })
}

/// Refuses `MAST_…` values that figment 0.10.19 cannot read: in a quoted
/// value it takes a backslash's character index for a byte index
/// (figment src/value/escape.rs), so a backslash after a non-ASCII
/// character panics or garbles the value (found by fuzzing: crates/fuzz).
fn check_environment(
    vars: impl Iterator<Item = (std::ffi::OsString, std::ffi::OsString)>,
) -> Result<(), ConfigError> {
    for (key, value) in vars {
        // figment matches the prefix without regard to case.
        let ours = |k: &&str| k.get(..5).is_some_and(|p| p.eq_ignore_ascii_case("MAST_"));
        let Some(key) = key.to_str().filter(ours) else {
            continue;
        };
        let Some(value) = value.to_str() else {
            return Err(ConfigError::Invalid(format!(
                "environment variable {key} is not valid UTF-8"
            )));
        };
        if let Some(first) = value.find(|c: char| !c.is_ascii()) {
            if value[first..].contains('\\') {
                return Err(ConfigError::Invalid(format!(
                    "environment variable {key}: a backslash after a non-ASCII character, \
                     which the configuration library misreads; set this value in the config file \
                     or with --set instead"
                )));
            }
        }
    }
    Ok(())
}

/// A configuration as TOML, for `print-config`: settings are f32, so each
/// float is printed as its shortest f32 spelling (0.1, not
/// 0.10000000149011612).
pub fn to_toml<T: Serialize>(cfg: &T) -> Result<String, String> {
    fn shortest(v: toml::Value) -> toml::Value {
        match v {
            toml::Value::Float(f) => {
                toml::Value::Float((f as f32).to_string().parse().unwrap_or(f))
            }
            toml::Value::Table(t) => {
                toml::Value::Table(t.into_iter().map(|(k, v)| (k, shortest(v))).collect())
            }
            toml::Value::Array(a) => toml::Value::Array(a.into_iter().map(shortest).collect()),
            other => other,
        }
    }
    toml::Value::try_from(cfg)
        .and_then(|v| toml::to_string_pretty(&shortest(v)))
        .map_err(|e| e.to_string())
}

/// Reads back what [`to_toml`] printed (another service's `print-config`)
/// as `T`, or the parser's message, which names the line and the key.
pub fn from_toml<T: DeserializeOwned>(text: &str) -> Result<T, String> {
    toml::from_str(text).map_err(|e| e.to_string())
}

/// A `--set` value as TOML (`4`, `true`, `[1, 2]`, `"x"`), else a bare string.
fn parse_toml_value(s: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {s}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(s.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(default)]
    struct TestConfig {
        run_id: String,
        bus: BusConfig,
        demo: Demo,
    }

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Demo {
        num_envs: u32,
        name: String,
    }

    impl Default for Demo {
        fn default() -> Self {
            Demo {
                num_envs: 1,
                name: "a".into(),
            }
        }
    }

    #[test]
    fn misspelt_sections_are_refused_with_the_closest_name_and_others_sections_pass() {
        let set = |kv: &[&str]| CommonArgs {
            set: kv.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        };
        // Another service's section, and the service's own: accepted.
        load::<TestConfig>(&set(&["mapper.radius=8", "demo.num_envs=3"])).unwrap();
        let err = load::<TestConfig>(&set(&["mappr.radius=8"]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown section `mappr`"), "{err}");
        assert!(err.contains("did you mean `mapper`?"), "{err}");
        assert!(err.contains("--set mappr.radius=8"), "{err}");
        let err = load::<TestConfig>(&set(&["dmeo.name=x"]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("did you mean `demo`?"), "{err}");
        // Nothing close: no guess, but the list.
        let err = load::<TestConfig>(&set(&["zzzzzz.a=1"]))
            .unwrap_err()
            .to_string();
        assert!(!err.contains("did you mean"), "{err}");
        assert!(err.contains("sim, mapper"), "{err}");

        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("run.toml");
        std::fs::write(&file, "[sim]\nnum_envs = 2\n\n[polcy]\nseed = 1\n").unwrap();
        let args = CommonArgs {
            config: Some(file.clone()),
            ..Default::default()
        };
        let err = load::<TestConfig>(&args).unwrap_err().to_string();
        assert!(err.contains(&file.display().to_string()), "{err}");
        assert!(err.contains("did you mean `policy`?"), "{err}");
    }

    impl Default for TestConfig {
        fn default() -> Self {
            TestConfig {
                run_id: "r".into(),
                bus: BusConfig::default(),
                demo: Demo::default(),
            }
        }
    }

    #[test]
    fn a_printed_config_reads_back_whole_or_in_part() {
        let mut cfg = TestConfig::default();
        cfg.demo.num_envs = 6;
        let text = to_toml(&cfg).unwrap();
        assert_eq!(from_toml::<TestConfig>(&text).unwrap(), cfg);
        // A reader of one key ignores the others.
        #[derive(Debug, Deserialize)]
        struct Only {
            demo: OnlyDemo,
        }
        #[derive(Debug, Deserialize)]
        struct OnlyDemo {
            num_envs: u32,
        }
        assert_eq!(from_toml::<Only>(&text).unwrap().demo.num_envs, 6);
        let err = from_toml::<Only>("[demo]\nname = \"x\"\n").unwrap_err();
        assert!(err.contains("num_envs"), "{err}");
        assert!(from_toml::<Only>("demo = [").is_err());
    }

    // Environment variables are process-wide; one test covers every layer
    // so no two tests race on them.
    #[test]
    fn environment_values_figment_misreads_are_refused_by_name() {
        let vars = |pairs: &[(&str, &str)]| {
            pairs
                .iter()
                .map(|(k, v)| (k.into(), v.into()))
                .collect::<Vec<(std::ffi::OsString, std::ffi::OsString)>>()
                .into_iter()
        };
        // Found by fuzzing: figment panicked on this one.
        let bad = vars(&[("MAST_BUS__CONNECT", "[\"\u{de}\\ x\"]")]);
        let err = check_environment(bad).unwrap_err().to_string();
        assert!(
            err.contains("MAST_BUS__CONNECT") && err.contains("backslash"),
            "{err}"
        );
        let bad = vars(&[("mast_sim__scene_file", "\"/data/caf\u{e9}\\n\"")]);
        assert!(check_environment(bad).is_err());
        // Backslashes alone, non-ASCII alone, and other variables are fine.
        let fine = vars(&[
            ("MAST_SIM__SCENE_FILE", "\"C:\\scenes\\caf\u{e9}.glb\""),
            ("MAST_RUN_ID", "caf\u{e9}"),
            ("OTHER", "\u{e9}\\"),
        ]);
        // A backslash before the non-ASCII character is read correctly.
        check_environment(fine).unwrap();
        // (load() refusing such a variable is checked in the test below,
        // which owns the process's MAST_ variables.)
    }

    #[test]
    fn layers_apply_in_documented_order_and_errors_name_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("m.toml");
        std::fs::write(
            &file,
            "run_id = \"file\"\n[bus]\nmode = \"peer\"\n[demo]\nnum_envs = 2\nname = \"file\"\n[sim]\nx = 1\n",
        )
        .unwrap();
        let mut args = CommonArgs {
            config: Some(file.clone()),
            ..Default::default()
        };
        let c: TestConfig = load(&args).unwrap();
        assert_eq!(
            (c.run_id.as_str(), c.bus.mode, c.demo.num_envs),
            ("file", Mode::Peer, 2)
        );
        assert_eq!(c.bus.connect, vec![DEFAULT_ROUTER_ENDPOINT.to_string()]);

        std::env::set_var("MAST_DEMO__NUM_ENVS", "3");
        std::env::set_var("MAST_DEMO__NAME", "env");
        let c: TestConfig = load(&args).unwrap();
        assert_eq!((c.demo.num_envs, c.demo.name.as_str()), (3, "env"));

        args.set = vec!["demo.num_envs=4".into()];
        args.mode = Some(Mode::Router);
        args.connect = vec!["tcp/127.0.0.1:9".into()];
        args.run_id = Some("flag".into());
        let c: TestConfig = load(&args).unwrap();
        assert_eq!(c.demo.num_envs, 4);
        assert_eq!(c.demo.name, "env");
        assert_eq!(c.bus.mode, Mode::Router);
        assert_eq!(c.bus.connect, vec!["tcp/127.0.0.1:9".to_string()]);
        assert_eq!(c.run_id, "flag");

        std::env::set_var("MAST_DEMO__NUM_ENVS", "many");
        args.set.clear();
        let err = load::<TestConfig>(&args).unwrap_err().to_string();
        assert!(
            err.to_lowercase().contains("num_envs") && err.contains("MAST_"),
            "{err}"
        );
        std::env::remove_var("MAST_DEMO__NUM_ENVS");
        std::env::remove_var("MAST_DEMO__NAME");

        // A value figment would panic on is an error that names it.
        std::env::set_var("MAST_BUS__CONNECT", "[\"\u{de};\\ x\"]");
        let r = load::<TestConfig>(&args);
        std::env::remove_var("MAST_BUS__CONNECT");
        let err = r.unwrap_err().to_string();
        assert!(err.contains("MAST_BUS__CONNECT"), "{err}");

        // Other defaults fill only what no layer sets: the file and the
        // flags still win over them.
        std::fs::write(&file, "[demo]\nname = \"file\"\n").unwrap();
        let mut defaults = TestConfig::default();
        defaults.demo.num_envs = 7;
        defaults.demo.name = "defaults".into();
        defaults.bus.namespace = "other".into();
        let c = load_with_defaults(&args, defaults.clone()).unwrap();
        assert_eq!(
            (
                c.demo.num_envs,
                c.demo.name.as_str(),
                c.bus.namespace.as_str()
            ),
            (7, "file", "other")
        );
        assert_eq!((c.run_id.as_str(), c.bus.mode), ("flag", Mode::Router));
        args.set = vec!["demo.num_envs=5".into()];
        let c = load_with_defaults(&args, defaults).unwrap();
        assert_eq!(c.demo.num_envs, 5);
        // load() is load_with_defaults over T::default().
        let c: TestConfig = load(&args).unwrap();
        assert_eq!(
            (
                c.demo.num_envs,
                c.demo.name.as_str(),
                c.bus.namespace.as_str()
            ),
            (5, "file", mast_msgs::keys::DEFAULT_NAMESPACE)
        );
        args.set.clear();

        std::fs::write(&file, "[demo]\nnum_env = 2\n").unwrap();
        let err = load::<TestConfig>(&args).unwrap_err().to_string();
        assert!(err.contains("num_env"), "{err}");

        args.config = Some(dir.path().join("absent.toml"));
        assert!(matches!(
            load::<TestConfig>(&args),
            Err(ConfigError::MissingFile(_))
        ));

        args.config = None;
        args.set = vec!["novalue".into()];
        assert!(matches!(
            load::<TestConfig>(&args),
            Err(ConfigError::BadOverride(_))
        ));
    }

    #[test]
    fn merged_settings_hold_what_the_file_and_the_flags_set_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("user.toml");
        std::fs::write(&file, "[sim]\nnum_envs = 2\nsplit = \"val\"\n").unwrap();
        let args = CommonArgs {
            config: Some(file),
            set: vec!["sim.num_envs=3".into(), "mapper.radius=8".into()],
            run_id: Some("r1".into()),
            ..Default::default()
        };
        let t = merged_settings(&args).unwrap();
        let back: toml::Table = toml::from_str(
            "run_id = \"r1\"\n[sim]\nnum_envs = 3\nsplit = \"val\"\n[mapper]\nradius = 8\n",
        )
        .unwrap();
        assert_eq!(t, back);
        // A misspelt section is refused here as a service refuses it.
        let bad = CommonArgs {
            set: vec!["mappr.radius=8".into()],
            ..Default::default()
        };
        let err = merged_settings(&bad).unwrap_err().to_string();
        assert!(err.contains("did you mean `mapper`?"), "{err}");
    }

    #[test]
    fn set_writes_a_dotted_key_over_or_under_what_the_table_holds() {
        let mut t: toml::Table = toml::from_str("[sim]\nnum_envs = 2\n").unwrap();
        set(&mut t, "sim.num_envs=4", true).unwrap();
        set(&mut t, "sim.camera.width=64", true).unwrap();
        set(&mut t, "policy.variant=\"mast\"", false).unwrap();
        assert_eq!(t["sim"]["num_envs"].as_integer(), Some(2));
        assert_eq!(t["sim"]["camera"]["width"].as_integer(), Some(64));
        assert_eq!(t["policy"]["variant"].as_str(), Some("mast"));
        set(&mut t, "sim.num_envs=4", false).unwrap();
        assert_eq!(t["sim"]["num_envs"].as_integer(), Some(4));
        // Through a value that is not a table, or a key no service reads.
        let err = set(&mut t, "sim.num_envs.x=1", false)
            .unwrap_err()
            .to_string();
        assert!(err.contains("`sim.num_envs` is 4, not a table"), "{err}");
        assert!(set(&mut t, "simm.a=1", false).is_err());
        assert!(set(&mut t, "no-equals-sign", false).is_err());
    }

    #[test]
    fn setting_variables_are_those_of_a_section() {
        for v in ["MAST_SIM__NUM_ENVS", "mast_bus__mode", "MAST_RUN_ID"] {
            assert!(is_setting_variable(v), "{v}");
        }
        for v in [
            "MAST_PYTHON",
            "MAST_CONFIG",
            "MAST_SIMS__A",
            "MAST_SIM",
            "PATH",
            "MAST",
        ] {
            assert!(!is_setting_variable(v), "{v}");
        }
    }
}
