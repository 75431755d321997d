//! The message types. Field docs give units and frames; `docs/protocol.md`
//! explains the topics they travel on.
//!
//! Frames: the world is metres, **Y up**. An agent's yaw is a rotation about
//! +Y in radians; yaw 0 faces −Z and a positive yaw turns left
//! (counter-clockwise seen from above), as in Habitat.

use crate::{DType, InvalidMessage, Message, Tensor, PROTOCOL_VERSION};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Identifies which step of which episode of which env a message is about.
/// Every message of the control loop carries one; consumers join and
/// de-duplicate on it, never on arrival time.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Header {
    /// Protocol version ([`PROTOCOL_VERSION`]).
    pub version: u16,
    /// The run this belongs to (set by the launcher or config).
    pub run_id: String,
    /// Environment index, `0..num_envs`.
    pub env_id: u32,
    /// Per-env episode counter: 0 for the env's first episode, then 1, 2, …
    pub episode_id: u64,
    /// Actions taken so far in this episode (0 on the first observation).
    pub step: u32,
}

impl Header {
    pub fn new(run_id: &str, env_id: u32, episode_id: u64, step: u32) -> Self {
        Header {
            version: PROTOCOL_VERSION,
            run_id: run_id.to_string(),
            env_id,
            episode_id,
            step,
        }
    }
}

/// The discrete actions of PointNav v1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[repr(u8)]
pub enum Action {
    /// End the episode (success if the goal is within the success distance).
    Stop = 0,
    /// Move 0.25 m along the heading (sliding along walls).
    MoveForward = 1,
    /// Rotate 10° counter-clockwise (seen from above).
    TurnLeft = 2,
    /// Rotate 10° clockwise.
    TurnRight = 3,
}

impl Action {
    /// All actions in index order (the order of the policy's logits).
    pub const ALL: [Action; 4] = [
        Action::Stop,
        Action::MoveForward,
        Action::TurnLeft,
        Action::TurnRight,
    ];

    /// The action with index `i`.
    pub fn from_index(i: u8) -> Option<Action> {
        Action::ALL.get(i as usize).copied()
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Action::Stop => "stop",
            Action::MoveForward => "move_forward",
            Action::TurnLeft => "turn_left",
            Action::TurnRight => "turn_right",
        }
    }
}

/// An agent's base pose: a point on the floor and a heading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Pose {
    /// World position of the agent's base (on the floor), metres.
    pub position: [f32; 3],
    /// Heading about +Y, radians in (−π, π]; 0 faces −Z, positive is left.
    pub yaw: f32,
}

/// Pinhole intrinsics and mounting of the camera that made an observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CameraInfo {
    pub width: u32,
    pub height: u32,
    /// Focal lengths and principal point, pixels. Pixel centres are at
    /// integer + 0.5; `u = fx * x/z + cx` in OpenCV camera axes
    /// (x right, y down, z forward).
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// Height of the optical centre above the agent's base, metres.
    pub mount_height: f32,
    /// Depth is clipped to this range, metres.
    pub max_depth: f32,
}

/// The goal in the agent's frame (Habitat's PointGoal with GPS+compass).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PolarGoal {
    /// Euclidean distance from the agent's base to the goal on the floor plane, metres.
    pub distance: f32,
    /// Bearing of the goal, radians in (−π, π]: 0 straight ahead, positive to the left.
    pub angle: f32,
}

/// The reward terms of the last transition, published separately so each
/// trainer variant composes its own reward. All zero on step 0.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RewardTerms {
    /// Decrease of the geodesic distance to the goal over the last action, metres.
    pub progress: f32,
    /// The constant per-step term (−0.01).
    pub slack: f32,
    /// The success bonus (2.5 on a successful STOP, else 0).
    pub success: f32,
    /// The collision term (−0.01 × 0.01 when the last move collided, else 0).
    pub collision: f32,
}

impl RewardTerms {
    /// The PointNav reward: the sum of all terms.
    pub fn total(&self) -> f32 {
        self.progress + self.slack + self.success + self.collision
    }
}

/// Dataset position of an episode: episodes are a pure function of these.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeRef {
    /// `train`, `val` or `test`, or `file` for a scene loaded from a file.
    pub split: String,
    /// House index within the split.
    pub house: u32,
    /// Episode index within the house.
    pub index: u32,
}

/// Habitat's episode measures, sent on the last observation of an episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeMetrics {
    /// STOP was called within the success distance of the goal.
    pub success: bool,
    /// Success weighted by (normalised inverse) path length.
    pub spl: f32,
    /// `max(0, 1 − d_T/d_0) · l / max(l, p)`.
    pub soft_spl: f32,
    /// Geodesic distance from the final position to the goal, metres.
    pub distance_to_goal: f32,
    /// Geodesic start-to-goal distance `l`, metres.
    pub geodesic_distance: f32,
    /// Length `p` of the path actually walked, metres.
    pub path_length: f32,
    /// Actions taken.
    pub steps: u32,
    /// Moves that collided.
    pub collisions: u32,
}

/// One env's observation at one step: the sim's output, the mapper's,
/// policy's and trainer's input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Observation {
    pub header: Header,
    pub episode: EpisodeRef,
    /// `[H, W, 3]` u8 sRGB.
    pub rgb: Tensor,
    /// `[H, W, 1]` f32 z-depth along the optical axis, metres, in
    /// `[0, max_depth]` (`max_depth` where nothing is hit within range).
    pub depth: Tensor,
    /// `[H, W, 1]` u8 mpcat40 class per pixel.
    pub semantic: Tensor,
    pub camera: CameraInfo,
    /// The agent's pose in the world.
    pub pose: Pose,
    /// The goal relative to the agent.
    pub goal: PolarGoal,
    /// Reward terms of the transition that led here.
    pub reward: RewardTerms,
    /// The last move was blocked (in part or fully) by an obstacle.
    pub collided: bool,
    /// The episode ended with this observation; it expects no action and
    /// the next episode's step-0 observation follows.
    pub done: bool,
    /// Measures of the finished episode, present iff `done`.
    pub metrics: Option<EpisodeMetrics>,
}

impl Message for Observation {
    const NAME: &'static str = "mast.Observation";
    fn version(&self) -> u16 {
        self.header.version
    }
    fn validate(&self) -> Result<(), InvalidMessage> {
        let c = &self.camera;
        if c.width == 0 || c.height == 0 || c.width > 4096 || c.height > 4096 {
            return Err(InvalidMessage::new(
                "camera",
                format!("image size {}x{} outside 1..=4096", c.width, c.height),
            ));
        }
        let finite = [c.fx, c.fy, c.cx, c.cy, c.mount_height, c.max_depth];
        if finite.iter().any(|v| !v.is_finite()) || c.fx <= 0.0 || c.fy <= 0.0 {
            return Err(InvalidMessage::new(
                "camera",
                "non-finite or non-positive intrinsics",
            ));
        }
        self.rgb
            .check_image("rgb", c.height, c.width, 3, DType::U8)?;
        self.depth
            .check_image("depth", c.height, c.width, 1, DType::F32)?;
        self.semantic
            .check_image("semantic", c.height, c.width, 1, DType::U8)?;
        let p = &self.pose;
        if p.position.iter().chain([&p.yaw]).any(|v| !v.is_finite()) {
            return Err(InvalidMessage::new("pose", "non-finite value"));
        }
        if !self.goal.distance.is_finite() || !self.goal.angle.is_finite() {
            return Err(InvalidMessage::new("goal", "non-finite value"));
        }
        if self.done != self.metrics.is_some() {
            return Err(InvalidMessage::new("metrics", "present iff done"));
        }
        Ok(())
    }
}

/// Sent once per finished episode on `{ns}/sim/{env}/episode`: a small
/// message for loggers, evaluators and launchers that do not want images.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeEnd {
    /// Header of the episode's final observation.
    pub header: Header,
    pub episode: EpisodeRef,
    pub metrics: EpisodeMetrics,
}

impl Message for EpisodeEnd {
    const NAME: &'static str = "mast.EpisodeEnd";
    fn version(&self) -> u16 {
        self.header.version
    }
}

/// Occupancy map cell values.
pub mod occupancy {
    /// Not observed yet.
    pub const UNEXPLORED: u8 = 0;
    /// Observed floor (traversable).
    pub const FREE: u8 = 1;
    /// Observed obstacle.
    pub const OBSTACLE: u8 = 2;
}

/// How much of the episode's map has been revealed.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Coverage {
    /// Map cells observed so far in this episode (allocentric, any kind).
    pub revealed: u32,
    /// Cells this observation revealed for the first time (the exploration
    /// reward's input).
    pub newly_revealed: u32,
    /// `revealed` × cell area, m².
    pub revealed_area: f32,
}

/// The egocentric maps of one observation, on `{ns}/mapper/{env}/map`.
/// Cell `(i, j)` of a `2r × 2r` map: row `i` grows **backwards** from the
/// agent (row 0 is farthest ahead), column `j` grows to the agent's right;
/// the agent sits at the centre, between rows and columns `r − 1` and `r`,
/// heading up (towards row 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct MapMsg {
    /// The header of the observation the maps were built from.
    pub header: Header,
    pub episode: EpisodeRef,
    /// Side of a map cell, metres.
    pub cell_size: f32,
    /// `[2r, 2r]` u64: bit `k` set when mpcat40 class `k` was seen in the cell.
    pub semantic: Tensor,
    /// `[2r, 2r]` u8: [`occupancy`] values.
    pub occupancy: Tensor,
    pub coverage: Coverage,
}

impl Message for MapMsg {
    const NAME: &'static str = "mast.Map";
    fn version(&self) -> u16 {
        self.header.version
    }
    fn validate(&self) -> Result<(), InvalidMessage> {
        let s = &self.semantic.shape;
        if s.len() != 2 || s[0] != s[1] || s[0] == 0 || s[0] % 2 != 0 {
            return Err(InvalidMessage::new(
                "semantic",
                format!("shape {s:?} is not [2r, 2r]"),
            ));
        }
        if self.semantic.dtype != DType::U64 || self.semantic.check().is_err() {
            return Err(InvalidMessage::new(
                "semantic",
                "expected u64 data of its shape",
            ));
        }
        if self.occupancy.shape != *s
            || self.occupancy.dtype != DType::U8
            || self.occupancy.check().is_err()
        {
            return Err(InvalidMessage::new(
                "occupancy",
                "expected u8 data of the semantic map's shape",
            ));
        }
        if !(self.cell_size > 0.0 && self.cell_size.is_finite()) {
            return Err(InvalidMessage::new("cell_size", "must be positive"));
        }
        Ok(())
    }
}

/// What the policy that chose an action knew, so the trainer can do correct
/// PPO on samples from a policy swapped mid-rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct BehaviourInfo {
    /// Version of the weights that produced the action.
    pub weights_version: u64,
    /// log π(action | observation) under those weights.
    pub log_prob: f32,
    /// The critic's value estimate.
    pub value: f32,
    /// The recurrent state the policy started this step from (f32 tensor).
    pub recurrent_state: Tensor,
}

/// The action for one env at one step; `header` repeats the observation's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ActionMsg {
    pub header: Header,
    /// Index into [`Action::ALL`].
    pub action: u8,
    /// Present when a learned policy chose the action.
    pub behaviour: Option<BehaviourInfo>,
}

impl ActionMsg {
    /// The decoded action (always `Some` for a validated message).
    pub fn action(&self) -> Option<Action> {
        Action::from_index(self.action)
    }
}

impl Message for ActionMsg {
    const NAME: &'static str = "mast.Action";
    fn version(&self) -> u16 {
        self.header.version
    }
    fn validate(&self) -> Result<(), InvalidMessage> {
        if Action::from_index(self.action).is_none() {
            return Err(InvalidMessage::new(
                "action",
                format!("{} is not an action index (0..=3)", self.action),
            ));
        }
        if let Some(b) = &self.behaviour {
            if !b.log_prob.is_finite() || !b.value.is_finite() {
                return Err(InvalidMessage::new(
                    "behaviour",
                    "non-finite log_prob or value",
                ));
            }
            b.recurrent_state
                .check()
                .map_err(|e| InvalidMessage::new("behaviour.recurrent_state", e.to_string()))?;
        }
        Ok(())
    }
}

/// Lower-case hex SHA-256 of `bytes`: the checksum a [`WeightsMsg`]
/// carries, computed by the trainer and checked by the policy.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// New policy weights on `{ns}/trainer/weights`: a whole ONNX model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct WeightsMsg {
    pub version: u16,
    pub run_id: String,
    /// Version of these weights (actions name it); increases with updates.
    pub weights_version: u64,
    /// The variant the model implements (`mast`, `rgbd`, …).
    pub variant: String,
    /// The ONNX model bytes.
    #[serde(with = "serde_bytes")]
    #[schemars(schema_with = "crate::byte_string_schema")]
    pub model: Vec<u8>,
    /// SHA-256 of `model`, lower-case hex.
    pub sha256: String,
    /// Set by a trainer in synchronous mode (`trainer.sync`): how long this
    /// model serves. Absent: applied on arrival, for as long as it is the
    /// newest (asynchronous mode).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sync: Option<SyncSchedule>,
}

/// When a model of the synchronous mode serves: for `steps` actions of
/// every env (the trainer's rollout length), after which a policy in sync
/// mode holds that env until the next version arrives. Every action of a
/// rollout then comes from one model, and a run does not depend on timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SyncSchedule {
    /// Actions per env with this model.
    pub steps: u32,
    /// Which trainer start published it. A republished model keeps it (the
    /// policy does not serve it again); a restarted trainer takes another,
    /// so the policy serves its model a fresh `steps` per env and the
    /// restarted trainer gets a whole rollout.
    pub publication: u64,
}

impl Message for WeightsMsg {
    const NAME: &'static str = "mast.Weights";
    fn version(&self) -> u16 {
        self.version
    }
    fn validate(&self) -> Result<(), InvalidMessage> {
        if self.model.is_empty() {
            return Err(InvalidMessage::new("model", "empty"));
        }
        if self.sha256.len() != 64 || !self.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(InvalidMessage::new("sha256", "expected 64 hex digits"));
        }
        if self.sync.is_some_and(|s| s.steps == 0) {
            return Err(InvalidMessage::new("sync.steps", "must be positive"));
        }
        Ok(())
    }
}

/// A service's periodic heartbeat on `{ns}/{service}/status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Status {
    pub version: u16,
    /// Service name (`sim`, `mapper`, …).
    pub service: String,
    pub run_id: String,
    pub state: ServiceState,
    /// One human-readable line (what a waiting service waits for, what the
    /// trainer is doing).
    pub detail: String,
    /// Monotonic counters (steps, episodes, dropped messages by kind, …),
    /// for people and dashboards: no service acts on another's counters.
    pub counters: BTreeMap<String, u64>,
    /// The policy's side of the weights handshake; null in every other
    /// service's heartbeat (and absent from those sent before it existed).
    #[serde(default)]
    pub serving: Option<Serving>,
    /// The host the replica runs on (`bus.host`); empty from a tool that is
    /// not a replica (and in heartbeats sent before it existed).
    #[serde(default)]
    pub host: String,
    /// The replica's random id (docs/protocol.md, "Replicas"); empty as
    /// `host`.
    #[serde(default)]
    pub replica: String,
}

impl Status {
    /// A heartbeat of this protocol version, without counters.
    pub fn new(service: &str, run_id: &str, state: ServiceState, detail: String) -> Status {
        Status {
            version: PROTOCOL_VERSION,
            service: service.to_string(),
            run_id: run_id.to_string(),
            state,
            detail,
            counters: BTreeMap::new(),
            serving: None,
            host: String::new(),
            replica: String::new(),
        }
    }
}

/// What a service is doing (`Status.state`; lower case on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ServiceState {
    /// Up, not yet doing its work (loading a model, building a scene).
    Starting,
    /// Doing its work.
    Running,
    /// Up, and waiting for another service's messages (`detail` says which).
    Waiting,
    /// Shutting down: its last heartbeat.
    Stopping,
}

impl ServiceState {
    /// The wire name: `starting`, `running`, `waiting` or `stopping`.
    pub fn as_str(self) -> &'static str {
        match self {
            ServiceState::Starting => "starting",
            ServiceState::Running => "running",
            ServiceState::Waiting => "waiting",
            ServiceState::Stopping => "stopping",
        }
    }
}

impl std::fmt::Display for ServiceState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which model a policy serves (`Status.serving`): what the trainer reads
/// to republish a model the policy missed, and in the synchronous mode to
/// see that every env waits for the next one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Serving {
    /// Version of the model serving (0: the policy's own start model).
    pub weights_version: u64,
    /// The synchronous mode's state; `None` in the asynchronous mode.
    pub sync: Option<SyncServing>,
}

/// A synchronous policy's handshake state (docs/policy.md, `sync`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SyncServing {
    /// Every env served so far has had the serving model's schedule (or
    /// no model came yet): the policy waits for the next version.
    pub awaiting: bool,
    /// Models accepted with a schedule since the policy started.
    pub schedules_accepted: u64,
}

impl Message for Status {
    const NAME: &'static str = "mast.Status";
    fn version(&self) -> u16 {
        self.version
    }
}

/// Which mapper and policy replica a sim gave an env to: the attachment of
/// every observation sample of a sim that routes (docs/protocol.md,
/// "Replicas"). A replica maps or answers an observation only when the
/// attachment names it, or when there is no attachment (a sim, replay or
/// tool that does not route: every receiver serves it, as with one replica
/// of each). A field is `None` while the sim knows no live replica of that
/// service; the observation is published again when it gets one.
///
/// It travels beside the payload, not in it, so that observations stay
/// bit-identical whichever replicas serve them.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Route {
    pub version: u16,
    /// The mapper replica that maps this env's observations.
    pub mapper: Option<String>,
    /// The policy replica that answers them.
    pub policy: Option<String>,
}

impl Message for Route {
    const NAME: &'static str = "mast.Route";
    fn version(&self) -> u16 {
        self.version
    }
}

/// What a replica depends on that the rest of a running system must agree
/// with: the reply of `{ns}/settings/{service}/{host}/{replica}`, and the
/// payload of the query a starting replica sends there (docs/protocol.md,
/// "Agreement"). `values` maps a setting's name to its value as text; a
/// replica states only the settings it depends on, and two replicas
/// disagree when a name both state has two values.
///
/// | name | value | stated by |
/// |---|---|---|
/// | `run_id` | the run id | every service |
/// | `camera` | `WxH`, pixels | the sim (its camera), a learned policy and the trainer (their model's input) |
/// | `map` | `SxS`, cells | the mapper (`2 · mapper.radius`), a policy and a trainer whose model reads a map |
/// | `variant` | `mast`, `rgbd`, … | a learned policy, the trainer |
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Settings {
    pub version: u16,
    pub service: String,
    pub host: String,
    pub replica: String,
    pub values: BTreeMap<String, String>,
}

impl Message for Settings {
    const NAME: &'static str = "mast.Settings";
    fn version(&self) -> u16 {
        self.version
    }
}

impl Settings {
    /// The run id (every service states it).
    pub const RUN_ID: &'static str = "run_id";
    /// The camera's (or a model's input) size, [`Settings::size`].
    pub const CAMERA: &'static str = "camera";
    /// The egocentric map's size in cells, [`Settings::size`].
    pub const MAP: &'static str = "map";
    /// The model variant (`mast`, `rgbd`, …).
    pub const VARIANT: &'static str = "variant";

    /// A size as the settings state it: `WxH`.
    pub fn size(width: impl std::fmt::Display, height: impl std::fmt::Display) -> String {
        format!("{width}x{height}")
    }

    /// The first setting `self` and `other` both state with different
    /// values: `(name, ours, theirs)`.
    pub fn disagreement<'a>(&'a self, other: &'a Settings) -> Option<(&'a str, &'a str, &'a str)> {
        self.values.iter().find_map(|(name, ours)| {
            let theirs = other.values.get(name)?;
            (theirs != ours).then_some((name.as_str(), ours.as_str(), theirs.as_str()))
        })
    }
}

/// The navigation grid of a scene: which floor cells the agent's centre may
/// occupy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct NavGridInfo {
    /// World `[x, z]` of the corner of cell (0, 0).
    pub origin: [f32; 2],
    /// Cell side, metres.
    pub cell_size: f32,
    /// Cells along x.
    pub width: u32,
    /// Cells along z.
    pub depth: u32,
    /// `[depth, width]` u8: 1 navigable, 0 not. Row `i` is z, column `j` is x.
    pub navigable: Tensor,
}

/// One object of a scene, by bounding box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ObjectInfo {
    pub class: u8,
    pub min: [f32; 3],
    pub max: [f32; 3],
}

/// The episode an env is running.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeInfo {
    pub episode: EpisodeRef,
    pub episode_id: u64,
    pub start: Pose,
    /// Goal position on the floor, world metres.
    pub goal: [f32; 3],
    /// Geodesic start-goal distance, metres.
    pub geodesic_distance: f32,
    /// Euclidean start-goal distance, metres.
    pub euclidean_distance: f32,
}

/// Reply of the `{ns}/sim/{env}/scene` queryable: the env's scene and current
/// episode, for oracles, tests and viewers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SceneInfo {
    pub version: u16,
    pub env_id: u32,
    pub scene_name: String,
    pub episode: EpisodeInfo,
    pub nav: NavGridInfo,
    pub objects: Vec<ObjectInfo>,
    /// Geodesic distance to the current goal per navigation cell, `[depth,
    /// width]` f32 metres, `+inf` where the goal is unreachable.
    pub geodesic_to_goal: Tensor,
}

impl Message for SceneInfo {
    const NAME: &'static str = "mast.SceneInfo";
    fn version(&self) -> u16 {
        self.version
    }
    fn validate(&self) -> Result<(), InvalidMessage> {
        let shape = [self.nav.depth, self.nav.width];
        if self.nav.navigable.shape != shape || self.nav.navigable.dtype != DType::U8 {
            return Err(InvalidMessage::new(
                "nav.navigable",
                "shape or dtype mismatch",
            ));
        }
        if self.geodesic_to_goal.shape != shape || self.geodesic_to_goal.dtype != DType::F32 {
            return Err(InvalidMessage::new(
                "geodesic_to_goal",
                "shape or dtype mismatch",
            ));
        }
        self.nav
            .navigable
            .check()
            .and_then(|_| self.geodesic_to_goal.check())
            .map_err(|e| InvalidMessage::new("nav", e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_weights_checksum_is_lower_case_hex_sha256() {
        // FIPS 180-2's "abc" test vector.
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(sha256_hex(b"").len(), 64);
    }
    use crate::{decode, encode, DecodeError};

    #[test]
    fn a_status_names_its_state_and_only_the_policy_says_what_it_serves() {
        let mut s = Status::new("policy", "r", ServiceState::Waiting, "no model yet".into());
        s.serving = Some(Serving {
            weights_version: 3,
            sync: Some(SyncServing {
                awaiting: true,
                schedules_accepted: 2,
            }),
        });
        assert_eq!(decode::<Status>(&encode(&s)).unwrap(), s);
        // On the wire: the state's lower-case name, as the docs say.
        let v = crate::decode_value(&encode(&s)).unwrap();
        let field = |v: &ciborium::Value, k: &str| {
            v.as_map()
                .unwrap()
                .iter()
                .find(|(key, _)| key.as_text() == Some(k))
                .map(|(_, v)| v.clone())
        };
        assert_eq!(field(&v, "state").unwrap().as_text(), Some("waiting"));
        // Another service's heartbeat has `serving: null`.
        let sim = Status::new("sim", "r", ServiceState::Running, String::new());
        let serving = field(&crate::decode_value(&encode(&sim)).unwrap(), "serving");
        assert!(serving.as_ref().is_some_and(|v| v.is_null()), "{serving:?}");
        // A state outside the four is a malformed status.
        #[derive(Serialize)]
        struct Foreign<'a> {
            version: u16,
            service: &'a str,
            run_id: &'a str,
            state: &'a str,
            detail: &'a str,
            counters: BTreeMap<String, u64>,
        }
        let mut bytes = Vec::new();
        ciborium::into_writer(
            &Foreign {
                version: PROTOCOL_VERSION,
                service: "trainer",
                run_id: "r",
                state: "updating",
                detail: "",
                counters: BTreeMap::new(),
            },
            &mut bytes,
        )
        .unwrap();
        let err = decode::<Status>(&bytes).unwrap_err().to_string();
        assert!(err.contains("updating"), "{err}");
        // The same heartbeat with a state of the four decodes: one sent
        // before `serving` existed (the field absent) is still a status.
        bytes.clear();
        ciborium::into_writer(
            &Foreign {
                version: PROTOCOL_VERSION,
                service: "trainer",
                run_id: "r",
                state: "running",
                detail: "",
                counters: BTreeMap::new(),
            },
            &mut bytes,
        )
        .unwrap();
        assert_eq!(decode::<Status>(&bytes).unwrap().serving, None);
        // ... and says no host or replica.
        let old = decode::<Status>(&bytes).unwrap();
        assert_eq!((old.host.as_str(), old.replica.as_str()), ("", ""));
    }

    #[test]
    fn settings_disagree_only_on_a_setting_both_state() {
        let of = |pairs: &[(&str, &str)]| Settings {
            version: PROTOCOL_VERSION,
            values: pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            ..Settings::default()
        };
        let sim = of(&[("run_id", "r"), ("camera", "64x64")]);
        let mapper = of(&[("run_id", "r"), ("map", "8x8")]);
        let policy = of(&[("run_id", "r"), ("camera", "64x64"), ("map", "16x16")]);
        assert_eq!(sim.disagreement(&mapper), None);
        assert_eq!(sim.disagreement(&policy), None);
        assert_eq!(mapper.disagreement(&policy), Some(("map", "8x8", "16x16")));
        assert_eq!(policy.disagreement(&mapper), Some(("map", "16x16", "8x8")));
        let other_run = of(&[("run_id", "s")]);
        assert_eq!(other_run.disagreement(&sim), Some(("run_id", "s", "r")));
        assert_eq!(decode::<Settings>(&encode(&policy)).unwrap(), policy);
    }

    fn observation(w: u32, h: u32) -> Observation {
        let n = (w * h) as usize;
        Observation {
            header: Header::new("run", 2, 7, 11),
            episode: EpisodeRef {
                split: "val".into(),
                house: 3,
                index: 4,
            },
            rgb: Tensor::from_u8(vec![h, w, 3], vec![7; n * 3]),
            depth: Tensor::from_f32(vec![h, w, 1], &vec![1.5; n]),
            semantic: Tensor::from_u8(vec![h, w, 1], vec![2; n]),
            camera: CameraInfo {
                width: w,
                height: h,
                fx: w as f32 / 2.0,
                fy: w as f32 / 2.0,
                cx: w as f32 / 2.0,
                cy: h as f32 / 2.0,
                mount_height: 1.25,
                max_depth: 10.0,
            },
            pose: Pose {
                position: [1.0, 0.0, 2.0],
                yaw: 0.5,
            },
            goal: PolarGoal {
                distance: 3.0,
                angle: -0.2,
            },
            reward: RewardTerms {
                progress: 0.25,
                slack: -0.01,
                success: 0.0,
                collision: 0.0,
            },
            collided: false,
            done: false,
            metrics: None,
        }
    }

    #[test]
    fn observation_round_trips_and_images_are_byte_strings() {
        let obs = observation(4, 3);
        let bytes = encode(&obs);
        assert_eq!(decode::<Observation>(&bytes).unwrap(), obs);
        // Images are CBOR byte strings (major type 2), not arrays of numbers.
        let v = crate::decode_value(&bytes).unwrap();
        let map = v.as_map().unwrap();
        let rgb = &map
            .iter()
            .find(|(k, _)| k.as_text() == Some("rgb"))
            .unwrap()
            .1;
        let data = &rgb
            .as_map()
            .unwrap()
            .iter()
            .find(|(k, _)| k.as_text() == Some("data"))
            .unwrap()
            .1;
        assert_eq!(data.as_bytes().unwrap().len(), 4 * 3 * 3);
    }

    #[test]
    fn wrong_shapes_nan_and_versions_are_rejected() {
        let mut bad = observation(4, 3);
        bad.depth = Tensor::from_f32(vec![3, 4, 1], &[0.0; 11]);
        assert!(matches!(
            decode::<Observation>(&encode(&bad)),
            Err(DecodeError::Invalid(ref e, _)) if e.field == "depth"
        ));
        let mut bad = observation(4, 3);
        bad.pose.yaw = f32::NAN;
        assert!(matches!(
            decode::<Observation>(&encode(&bad)),
            Err(DecodeError::Invalid(..))
        ));
        let mut bad = observation(4, 3);
        bad.done = true;
        assert!(matches!(
            decode::<Observation>(&encode(&bad)),
            Err(DecodeError::Invalid(..))
        ));
        let mut old = observation(4, 3);
        old.header.version = 0;
        let err = decode::<Observation>(&encode(&old)).unwrap_err();
        assert_eq!(err.kind(), "version");
        let err = decode::<Observation>(b"\xff\x00garbage").unwrap_err();
        assert_eq!(err.kind(), "malformed");
        // An action is not an observation.
        let act = ActionMsg {
            header: Header::new("run", 0, 0, 0),
            action: 1,
            behaviour: None,
        };
        assert_eq!(
            decode::<Observation>(&encode(&act)).unwrap_err().kind(),
            "malformed"
        );
    }

    #[test]
    fn actions_validate_their_index() {
        let mut a = ActionMsg {
            header: Header::new("run", 0, 0, 0),
            action: 3,
            behaviour: Some(BehaviourInfo {
                weights_version: 1,
                log_prob: -1.2,
                value: 0.3,
                recurrent_state: Tensor::from_f32(vec![4], &[0.0; 4]),
            }),
        };
        assert_eq!(
            decode::<ActionMsg>(&encode(&a)).unwrap().action(),
            Some(Action::TurnRight)
        );
        a.action = 4;
        assert_eq!(
            decode::<ActionMsg>(&encode(&a)).unwrap_err().kind(),
            "invalid"
        );
    }

    #[test]
    fn schema_ids_name_the_version() {
        assert_eq!(Observation::schema_id(), "mast.Observation/v1");
        assert_eq!(ActionMsg::schema_id(), "mast.Action/v1");
    }
}
