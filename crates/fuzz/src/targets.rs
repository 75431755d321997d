//! The decoders under test and their seeds.
//!
//! | target | decoder | seeds |
//! | --- | --- | --- |
//! | `msg:Observation`, `msg:Map`, `msg:Action`, `msg:EpisodeEnd` | `mast_msgs::decode` (CBOR, version, value checks) | messages of tests/data/golden.mcap |
//! | `msg:Status`, `msg:Weights`, `msg:SceneInfo` | the same | messages built here |
//! | `mcap` | `Recording::open` (what `mast replay` reads) | a recording of golden messages |
//! | `glb`, `gltf`, `obj` | `mast_scene::io::load_scene` | a small generated scene, exported |
//! | `config:toml` | `mast_bus::config::load` + the sim's checks | configs/tiny.toml, every default setting |
//! | `config:env` | the same, from one `MAST_…` variable | a few `KEY=VALUE` lines |

use crate::mutate;
use mast_msgs::{
    decode, encode, ActionMsg, DType, EpisodeEnd, EpisodeInfo, EpisodeRef, MapMsg, Message,
    NavGridInfo, ObjectInfo, Observation, Pose, SceneInfo, Status, Tensor, WeightsMsg,
    PROTOCOL_VERSION,
};
use mast_msgs::{ServiceState, Serving, SyncServing};
use rand::RngExt;
use std::path::{Path, PathBuf};

/// How a target's seeds may be decoded for structure-aware mutation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Structure {
    Cbor,
    Json,
    /// A GLB file whose JSON chunk is mutated as JSON.
    Glb,
    Lines,
    None,
}

/// A decoder, its seeds and how to mutate them.
pub struct Target {
    pub name: &'static str,
    pub seeds: Vec<Vec<u8>>,
    pub structure: Structure,
    /// Decodes one input: `true` accepted, `false` refused with an error.
    pub decode: Box<dyn Fn(&[u8]) -> bool>,
}

impl Target {
    /// Input `index` of a run with `seed`: a seed and 1–4 stacked mutations.
    pub fn input(&self, seed: u64, index: u64) -> Vec<u8> {
        let mut rng = mutate::rng_for(seed, index);
        let pick = rng.random_range(0..self.seeds.len());
        let mut data = self.seeds[pick].clone();
        let other = &self.seeds[rng.random_range(0..self.seeds.len())];
        for _ in 0..rng.random_range(1..=4u32) {
            let structured = self.structure != Structure::None && rng.random_bool(0.5);
            if !(structured && self.structured(&mut rng, &mut data)) {
                mutate::bytes(&mut rng, &mut data, other);
            }
        }
        data
    }

    /// A structure-aware mutation, if `data` still parses as its structure.
    fn structured(&self, rng: &mut rand_pcg::Pcg64Mcg, data: &mut Vec<u8>) -> bool {
        match self.structure {
            Structure::Cbor => {
                let Ok(mut v) = ciborium::from_reader::<ciborium::Value, _>(&data[..]) else {
                    return false;
                };
                mutate::cbor(rng, &mut v);
                data.clear();
                ciborium::into_writer(&v, &mut *data).is_ok()
            }
            Structure::Json => {
                let Ok(mut v) = serde_json::from_slice::<serde_json::Value>(data) else {
                    return false;
                };
                mutate::json(rng, &mut v);
                *data = serde_json::to_vec(&v).unwrap_or_default();
                true
            }
            Structure::Glb => {
                let Some((mut json, bin)) = split_glb(data) else {
                    return false;
                };
                mutate::json(rng, &mut json);
                *data = join_glb(&json, &bin);
                true
            }
            Structure::Lines => {
                let Ok(mut text) = String::from_utf8(data.clone()) else {
                    return false;
                };
                mutate::lines(rng, &mut text);
                *data = text.into_bytes();
                true
            }
            Structure::None => false,
        }
    }
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A decoding target for message type `M` with `seeds`.
fn message<M: Message + 'static>(name: &'static str, seeds: Vec<Vec<u8>>) -> Target {
    Target {
        name,
        seeds,
        structure: Structure::Cbor,
        decode: Box::new(|b| decode::<M>(b).is_ok()),
    }
}

/// Every target, with its seeds (read from the repository: the golden
/// recording and configs/tiny.toml).
pub fn targets() -> Result<Vec<Target>, String> {
    let golden = repo().join("tests/data/golden.mcap");
    let rec = mast_recording::Recording::open(&golden).map_err(|e| e.to_string())?;
    let by_schema = |schema: &str| -> Vec<Vec<u8>> {
        rec.messages
            .iter()
            .filter(|m| m.schema.as_deref() == Some(schema))
            .step_by(7)
            .take(12)
            .map(|m| m.data.clone())
            .collect()
    };
    let mut out = vec![
        message::<Observation>("msg:Observation", by_schema("mast.Observation/v1")),
        message::<MapMsg>("msg:Map", by_schema("mast.Map/v1")),
        message::<ActionMsg>("msg:Action", by_schema("mast.Action/v1")),
        message::<EpisodeEnd>("msg:EpisodeEnd", by_schema("mast.EpisodeEnd/v1")),
        message::<Status>("msg:Status", vec![encode(&status())]),
        message::<WeightsMsg>(
            "msg:Weights",
            vec![encode(&weights(false)), encode(&weights(true))],
        ),
        message::<SceneInfo>("msg:SceneInfo", vec![encode(&scene_info())]),
    ];
    for t in &out {
        if t.seeds.is_empty() {
            return Err(format!("{}: no seed in {}", t.name, golden.display()));
        }
        for s in &t.seeds {
            if !(t.decode)(s) {
                return Err(format!("{}: a seed does not decode", t.name));
            }
        }
    }
    let scratch = crate::scratch_dir();
    std::fs::create_dir_all(&scratch).map_err(|e| format!("{}: {e}", scratch.display()))?;

    // A short recording of golden messages, as the recorder writes it.
    let mcap_seed = {
        let path = scratch.join("seed.mcap");
        let mut sink = mast_recording::McapSink::create(&path, Default::default())
            .map_err(|e| e.to_string())?;
        for m in rec.messages.iter().step_by(37).take(24) {
            sink.write(&mast_recording::Incoming {
                topic: m.topic.clone(),
                encoding: m.encoding.clone(),
                payload: m.data.clone(),
                log_time: m.log_time,
                publish_time: Some(m.publish_time),
            })
            .map_err(|e| e.to_string())?;
        }
        sink.finish().map_err(|e| e.to_string())?;
        std::fs::read(&path).map_err(|e| e.to_string())?
    };
    let file_target = |name: &'static str,
                       ext: &'static str,
                       seeds: Vec<Vec<u8>>,
                       structure: Structure,
                       read: fn(&Path) -> bool| {
        let path = scratch.join(format!("input.{ext}"));
        Target {
            name,
            seeds,
            structure,
            decode: Box::new(move |b| std::fs::write(&path, b).is_ok() && read(&path)),
        }
    };
    out.push(file_target(
        "mcap",
        "mcap",
        vec![mcap_seed],
        Structure::None,
        |p| {
            mast_recording::Recording::open(p)
                .map(|r| {
                    // What replay does with each message first: its header.
                    for m in &r.messages {
                        let _ = mast_msgs::decode_fields::<HeaderOnly>(&m.data);
                    }
                    !r.topics().is_empty()
                })
                .unwrap_or(false)
        },
    ));

    let glb = mast_scene::io::export_glb_bytes(&small_scene());
    let (json, bin) = split_glb(&glb).ok_or("the exported GLB does not split")?;
    let load = |p: &Path| mast_scene::io::load_scene(p).is_ok();
    out.push(file_target(
        "glb",
        "glb",
        vec![glb.clone()],
        Structure::Glb,
        load,
    ));
    out.push(file_target(
        "gltf",
        "gltf",
        vec![gltf_with_data_uri(json, &bin)],
        Structure::Json,
        load,
    ));
    out.push(file_target(
        "obj",
        "obj",
        vec![OBJ_SEED.as_bytes().to_vec()],
        Structure::Lines,
        load,
    ));

    let tiny = std::fs::read(repo().join("configs/tiny.toml")).map_err(|e| e.to_string())?;
    let every = mast_bus::config::to_toml(&mast_sim::service::SimServiceConfig::default())?;
    let config_path = scratch.join("config.toml");
    out.push(Target {
        name: "config:toml",
        seeds: vec![tiny, every.into_bytes()],
        structure: Structure::Lines,
        decode: Box::new(move |b| {
            std::fs::write(&config_path, b).is_ok()
                && load_sim_config(Some(config_path.clone()), None)
        }),
    });
    out.push(Target {
        name: "config:env",
        seeds: ENV_SEEDS.iter().map(|s| s.as_bytes().to_vec()).collect(),
        structure: Structure::Lines,
        decode: Box::new(|b| {
            let text = String::from_utf8_lossy(b);
            let Some((key, value)) = text.split_once('=') else {
                return false;
            };
            // What an environment can hold at all: a name without `=` or
            // NUL, a value without NUL.
            let key = key.trim();
            if key.is_empty() || key.contains(['=', '\0']) || value.contains('\0') {
                return false;
            }
            load_sim_config(None, Some((format!("MAST_{key}"), value.to_string())))
        }),
    });
    Ok(out)
}

#[derive(serde::Deserialize)]
struct HeaderOnly {
    #[allow(dead_code)]
    header: mast_msgs::Header,
}

/// The sim's configuration from `file` and one environment variable, then
/// its checks, as `mast-sim` does at start.
fn load_sim_config(file: Option<PathBuf>, env: Option<(String, String)>) -> bool {
    /// Removes the variable however the load ends: a panic that left it
    /// set made every later input of a run fail with it.
    struct Unset(Option<String>);
    impl Drop for Unset {
        fn drop(&mut self) {
            if let Some(k) = &self.0 {
                std::env::remove_var(k);
            }
        }
    }
    let _unset = Unset(env.as_ref().map(|(k, _)| k.clone()));
    if let Some((k, v)) = &env {
        std::env::set_var(k, v);
    }
    let args = mast_bus::CommonArgs {
        config: file,
        ..Default::default()
    };
    mast_bus::config::load::<mast_sim::service::SimServiceConfig>(&args)
        .map(|c| c.sim.validate().is_ok())
        .unwrap_or(false)
}

const ENV_SEEDS: [&str; 6] = [
    "SIM__NUM_ENVS=4",
    "SIM__CAMERA__WIDTH=64",
    "SIM__TASK__MAX_STEPS=100",
    "BUS__CONNECT=[\"tcp/127.0.0.1:7447\"]",
    "BUS__MODE=client",
    "SIM__SPLIT=\"val\"",
];

const OBJ_SEED: &str = "\
# two objects
o floor_0
v 0 0 0
v 4 0 0
v 4 0 4
v 0 0 4
vn 0 1 0
vt 0 0
f 1/1/1 2/1/1 3/1/1
f 1 3 4
o chair_1
v 1 0 1
v 1.5 0 1
v 1.5 0.5 1
v 1 0.5 1.5
usemtl chair
f 5 6 7 8
f -1 -2 -3
";

fn small_scene() -> mast_scene::Scene {
    use mast_msgs::mpcat40::{CHAIR, FLOOR, WALL};
    use mast_scene::SceneObject;
    mast_scene::Scene {
        name: "fuzz".into(),
        objects: vec![
            SceneObject::boxed(FLOOR, [0.0, -0.1, 0.0], [4.0, 0.0, 4.0]),
            SceneObject::boxed(WALL, [0.0, 0.0, 0.0], [4.0, 2.5, 0.1]),
            SceneObject::boxed(CHAIR, [1.0, 0.0, 1.0], [1.5, 0.9, 1.5]).to_mesh(),
        ],
        rooms: vec![],
        textures: Vec::new(),
    }
}

/// GLB = 12-byte header, then a JSON chunk and an optional BIN chunk.
fn split_glb(glb: &[u8]) -> Option<(serde_json::Value, Vec<u8>)> {
    let u32_at = |i: usize| Some(u32::from_le_bytes(glb.get(i..i + 4)?.try_into().ok()?));
    if glb.get(..4)? != b"glTF" {
        return None;
    }
    let json_len = u32_at(12)? as usize;
    let json = serde_json::from_slice(glb.get(20..20 + json_len)?).ok()?;
    let at = 20 + json_len;
    let bin = match u32_at(at) {
        Some(n) => glb.get(at + 8..at + 8 + n as usize)?.to_vec(),
        None => Vec::new(),
    };
    Some((json, bin))
}

fn join_glb(json: &serde_json::Value, bin: &[u8]) -> Vec<u8> {
    let mut j = serde_json::to_vec(json).unwrap_or_default();
    while j.len() % 4 != 0 {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while b.len() % 4 != 0 {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + if b.is_empty() { 0 } else { 8 + b.len() };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    if !b.is_empty() {
        out.extend_from_slice(&(b.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&b);
    }
    out
}

/// The GLB's document as a `.gltf` whose buffer is a `data:` URI.
fn gltf_with_data_uri(mut json: serde_json::Value, bin: &[u8]) -> Vec<u8> {
    const B64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bin.len() * 4 / 3 + 4);
    for c in bin.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(B64[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    if let Some(b) = json["buffers"].get_mut(0) {
        b["uri"] = format!("data:application/octet-stream;base64,{s}").into();
    }
    serde_json::to_vec_pretty(&json).unwrap_or_default()
}

fn status() -> Status {
    let mut s = Status::new(
        "policy",
        "fuzz",
        ServiceState::Running,
        "serving weights version 3".into(),
    );
    s.counters = [("weights_version".to_string(), 3u64), ("steps".into(), 120)]
        .into_iter()
        .collect();
    s.serving = Some(Serving {
        weights_version: 3,
        sync: Some(SyncServing {
            awaiting: true,
            schedules_accepted: 2,
        }),
    });
    s
}

fn weights(sync: bool) -> WeightsMsg {
    let model = b"\x08\x07\x12\x04mast".to_vec();
    WeightsMsg {
        version: PROTOCOL_VERSION,
        run_id: "fuzz".into(),
        weights_version: 3,
        variant: "mast".into(),
        sha256: mast_msgs::sha256_hex(&model),
        model,
        sync: sync.then_some(mast_msgs::SyncSchedule {
            steps: 16,
            publication: 1,
        }),
    }
}

fn scene_info() -> SceneInfo {
    let (w, d) = (4u32, 3u32);
    let cells = (w * d) as usize;
    let navigable: Vec<u8> = (0..cells).map(|i| (i % 3 != 0) as u8).collect();
    let geo: Vec<f32> = (0..cells)
        .map(|i| {
            if i % 5 == 0 {
                f32::INFINITY
            } else {
                i as f32 * 0.1
            }
        })
        .collect();
    let t = Tensor::from_u8(vec![d, w], navigable);
    debug_assert_eq!(t.dtype, DType::U8);
    SceneInfo {
        version: PROTOCOL_VERSION,
        env_id: 1,
        scene_name: "val/house-0".into(),
        episode: EpisodeInfo {
            episode: EpisodeRef {
                split: "val".into(),
                house: 0,
                index: 2,
            },
            episode_id: 5,
            start: Pose {
                position: [1.0, 0.0, 1.0],
                yaw: 0.5,
            },
            goal: [2.0, 0.0, 1.5],
            geodesic_distance: 1.2,
            euclidean_distance: 1.1,
        },
        nav: NavGridInfo {
            origin: [0.0, 0.0],
            cell_size: 0.1,
            width: w,
            depth: d,
            navigable: t,
        },
        objects: vec![ObjectInfo {
            class: 3,
            min: [1.0, 0.0, 1.0],
            max: [1.5, 0.9, 1.5],
        }],
        geodesic_to_goal: Tensor::from_f32(vec![d, w], &geo),
    }
}
