//! The regression test of `mast replay --lockstep --check`: what a replay's
//! mapper and policy answered, compared with what the recording holds.
//!
//! [`Answers`] are the maps and actions of one session, each header once
//! (the first of any re-sends). [`compare`] walks each env's observations in
//! step order and checks every recorded map byte for byte and every
//! recorded action exactly, with its log-probability, value and recurrent
//! state within a tolerance. The [`CheckReport`] says, per topic, how many
//! were compared and how many differ, and per env where it first diverged
//! and what differed there; it prints as text ([`std::fmt::Display`]) and
//! as JUnit XML ([`CheckReport::junit`]) for CI.
//!
//! A topic the recording does not hold at all (a recording limited with
//! `--topics`) is not compared; one it holds is compared at every header,
//! so a map or action the replay left out, or one it added, is a difference.
//! A recording stops with answers in flight, so each env's steps after its
//! last recorded map have no map compared, and those after its last
//! recorded action no action.

use crate::{matches_any, parse_patterns, Recording, RecordingError};
use mast_msgs::{decode, decode_fields, mpcat40, ActionMsg, Header, Keys, MapMsg};
use std::collections::{BTreeMap, HashMap};
use std::fmt;

/// The default tolerance on log-probabilities, values and recurrent states:
/// inference batches are composed by arrival, and a batch of one and a
/// batch of several agree to about 1e-6 (services/policy's tests).
pub const DEFAULT_TOLERANCE: f32 = 1e-4;

/// The maps and actions of a session, each header's first, and each env's
/// observations in step order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Answers {
    /// Map messages (CBOR bytes) by the header of the observation they were built from.
    pub maps: HashMap<Header, Vec<u8>>,
    pub actions: HashMap<Header, ActionMsg>,
    /// Per env, the observations' headers in step order (re-sends removed).
    pub order: BTreeMap<u32, Vec<Header>>,
}

impl Answers {
    /// What `rec` holds under `keys`' namespace. Messages that do not decode
    /// are skipped (a recording keeps whatever reached the bus).
    pub fn recorded(rec: &Recording, keys: &Keys) -> Result<Answers, RecordingError> {
        let obs = parse_patterns(&[keys.obs_all()])?;
        let maps = parse_patterns(&[keys.map_all()])?;
        let actions = parse_patterns(&[keys.action_all()])?;
        let mut out = Answers::default();
        let mut seen = std::collections::HashSet::new();
        for m in &rec.messages {
            if matches_any(&obs, &m.topic) {
                // The header alone: an observation's images are most of it.
                #[derive(serde::Deserialize)]
                struct Headed {
                    header: Header,
                }
                if let Some(Headed { header }) = decode_fields::<Headed>(&m.data) {
                    if seen.insert(header.clone()) {
                        out.order.entry(header.env_id).or_default().push(header);
                    }
                }
            } else if matches_any(&maps, &m.topic) {
                if let Ok(map) = decode::<MapMsg>(&m.data) {
                    out.maps.entry(map.header).or_insert_with(|| m.data.clone());
                }
            } else if matches_any(&actions, &m.topic) {
                if let Ok(a) = decode::<ActionMsg>(&m.data) {
                    out.actions.entry(a.header.clone()).or_insert(a);
                }
            }
        }
        Ok(out)
    }
}

/// How many messages of one topic were compared, and how they came out.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TopicCount {
    /// Headers where the recording or the replay (or both) has one.
    pub compared: usize,
    /// Present in both and different.
    pub differ: usize,
    /// Recorded, but the replay published none.
    pub missing: usize,
    /// Published by the replay where the recording has none.
    pub extra: usize,
}

impl TopicCount {
    pub fn failed(&self) -> usize {
        self.differ + self.missing + self.extra
    }
}

/// One thing that differs at one step.
#[derive(Debug, Clone, PartialEq)]
pub enum Difference {
    MapMissing,
    MapExtra,
    /// The maps' sides differ (`[2r, 2r]`).
    MapShape {
        recorded: Vec<u32>,
        replayed: Vec<u32>,
    },
    /// Cells of the semantic or occupancy map differ: how many, and the
    /// first one in row-major order with both values.
    MapCells {
        layer: MapLayer,
        cells: usize,
        of: usize,
        first: (usize, usize),
        recorded: u64,
        replayed: u64,
    },
    /// The maps' cells agree but another field does (cell size, coverage…).
    MapFields {
        recorded: String,
        replayed: String,
    },
    ActionMissing,
    ActionExtra,
    Action {
        recorded: u8,
        replayed: u8,
    },
    /// One has behaviour info (log-probability, value, state) and the other not.
    Behaviour {
        recorded: bool,
        replayed: bool,
    },
    WeightsVersion {
        recorded: u64,
        replayed: u64,
    },
    LogProb {
        recorded: f32,
        replayed: f32,
    },
    Value {
        recorded: f32,
        replayed: f32,
    },
    /// The recurrent states differ in length, or by more than the
    /// tolerance somewhere (`worst` at element `at`).
    RecurrentState {
        len: (usize, usize),
        worst: f32,
        at: usize,
    },
}

/// Which of a map message's two grids.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapLayer {
    Semantic,
    Occupancy,
}

impl Difference {
    /// Whether this is about the map (else the action).
    pub fn is_map(&self) -> bool {
        matches!(
            self,
            Difference::MapMissing
                | Difference::MapExtra
                | Difference::MapShape { .. }
                | Difference::MapCells { .. }
                | Difference::MapFields { .. }
        )
    }
}

/// The classes whose bits are set in a semantic cell, by name.
fn classes(bits: u64) -> String {
    if bits == 0 {
        return "{}".into();
    }
    let names: Vec<&str> = (0..64u8)
        .filter(|&k| bits & (1u64 << k) != 0)
        .map(|k| mpcat40::class_name(k).unwrap_or("?"))
        .collect();
    format!("{{{}}}", names.join(", "))
}

fn action_name(a: u8) -> String {
    mast_msgs::Action::from_index(a)
        .map(|a| a.name().to_string())
        .unwrap_or_else(|| format!("action {a}"))
}

impl fmt::Display for Difference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use Difference::*;
        match self {
            MapMissing => write!(f, "map: recorded, but none was published"),
            MapExtra => write!(f, "map: published, but the recording has none"),
            MapShape { recorded, replayed } => {
                write!(f, "map: shape {replayed:?}, recorded {recorded:?}")
            }
            MapCells {
                layer,
                cells,
                of,
                first: (row, col),
                recorded,
                replayed,
            } => {
                let (name, rec, rep) = match layer {
                    MapLayer::Semantic => ("semantic", classes(*recorded), classes(*replayed)),
                    MapLayer::Occupancy => (
                        "occupancy",
                        occupancy_name(*recorded),
                        occupancy_name(*replayed),
                    ),
                };
                write!(
                    f,
                    "map: {cells} of {of} {name} cells differ, first at row {row} column {col}: {rep}, recorded {rec}"
                )
            }
            MapFields { recorded, replayed } => {
                write!(f, "map: cells agree but {replayed}, recorded {recorded}")
            }
            ActionMissing => write!(f, "action: recorded, but none was published"),
            ActionExtra => write!(f, "action: published, but the recording has none"),
            Action { recorded, replayed } => write!(
                f,
                "action: {}, recorded {}",
                action_name(*replayed),
                action_name(*recorded)
            ),
            Behaviour { recorded, replayed } => {
                let says = |b: bool| if b { "has" } else { "has no" };
                write!(
                    f,
                    "action: the answer {} behaviour info, the recorded one {}",
                    says(*replayed),
                    says(*recorded)
                )
            }
            WeightsVersion { recorded, replayed } => {
                write!(f, "weights version {replayed}, recorded {recorded}")
            }
            LogProb { recorded, replayed } => write!(
                f,
                "log-probability {replayed}, recorded {recorded} (|Δ| {:.3e})",
                (replayed - recorded).abs()
            ),
            Value { recorded, replayed } => write!(
                f,
                "value {replayed}, recorded {recorded} (|Δ| {:.3e})",
                (replayed - recorded).abs()
            ),
            RecurrentState { len, worst, at } if len.0 != len.1 => write!(
                f,
                "recurrent state of {} values, recorded {} (worst |Δ| {worst:.3e} at {at})",
                len.1, len.0
            ),
            RecurrentState { worst, at, .. } => {
                write!(f, "recurrent state: |Δ| {worst:.3e} at element {at}")
            }
        }
    }
}

fn occupancy_name(v: u64) -> String {
    match v as u8 {
        mast_msgs::occupancy::UNEXPLORED => "unexplored".into(),
        mast_msgs::occupancy::FREE => "free".into(),
        mast_msgs::occupancy::OBSTACLE => "obstacle".into(),
        other => format!("{other}"),
    }
}

/// Where one env first diverged.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    pub header: Header,
    pub differences: Vec<Difference>,
}

/// One env's outcome.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EnvCheck {
    /// Observations walked (each with its map and action, where either has one).
    pub steps: usize,
    /// Steps with at least one difference.
    pub differing_steps: usize,
    pub first: Option<Divergence>,
}

/// What `mast replay --check` found.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    /// The recording's path, as given.
    pub recording: String,
    pub tolerance: f32,
    /// `None` where the recording holds no message of the topic.
    pub maps: Option<TopicCount>,
    pub actions: Option<TopicCount>,
    pub envs: BTreeMap<u32, EnvCheck>,
    /// Observations that expected an answer and were still waiting when
    /// the replay stopped (a service that died or stalled).
    pub unanswered: Vec<Header>,
}

impl CheckReport {
    /// Whether the replay reproduced the recording.
    pub fn passed(&self) -> bool {
        self.failures() == 0 && self.unanswered.is_empty()
    }

    /// Maps and actions that differ, are missing or are extra.
    pub fn failures(&self) -> usize {
        self.maps.map_or(0, |c| c.failed()) + self.actions.map_or(0, |c| c.failed())
    }

    /// The earliest divergence over all envs (by env, the lowest env id
    /// among those whose first difference has the lowest episode and step).
    pub fn first_divergence(&self) -> Option<&Divergence> {
        self.envs
            .values()
            .filter_map(|e| e.first.as_ref())
            .min_by_key(|d| (d.header.episode_id, d.header.step, d.header.env_id))
    }

    /// The report as JUnit XML: one test suite, one test case per env and
    /// topic, failing with the env's first difference in that topic.
    pub fn junit(&self) -> String {
        let mut cases = String::new();
        let mut tests = 0usize;
        let mut failures = 0usize;
        for (env, check) in &self.envs {
            for (topic, present, is_map) in [
                ("map", self.maps.is_some(), true),
                ("action", self.actions.is_some(), false),
            ] {
                if !present {
                    continue;
                }
                tests += 1;
                let name = format!("env {env} {topic}s");
                let failure = check.first.as_ref().and_then(|d| {
                    let mine: Vec<String> = d
                        .differences
                        .iter()
                        .filter(|x| x.is_map() == is_map)
                        .map(|x| x.to_string())
                        .collect();
                    (!mine.is_empty()).then(|| {
                        format!(
                            "episode {} step {}: {}",
                            d.header.episode_id,
                            d.header.step,
                            mine.join("; ")
                        )
                    })
                });
                let unanswered = self
                    .unanswered
                    .iter()
                    .find(|h| h.env_id == *env && !is_map)
                    .map(|h| {
                        format!(
                            "episode {} step {}: no answer before the replay stopped",
                            h.episode_id, h.step
                        )
                    });
                match failure.or(unanswered) {
                    Some(message) => {
                        failures += 1;
                        cases.push_str(&format!(
                            "    <testcase classname=\"mast.replay\" name=\"{}\">\n      <failure message=\"{}\">{}</failure>\n    </testcase>\n",
                            xml_escape(&name),
                            xml_escape(&message),
                            xml_escape(&message)
                        ));
                    }
                    None => cases.push_str(&format!(
                        "    <testcase classname=\"mast.replay\" name=\"{}\"/>\n",
                        xml_escape(&name)
                    )),
                }
            }
        }
        format!(
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<testsuites name=\"mast replay --check\" tests=\"{tests}\" failures=\"{failures}\">\n  <testsuite name=\"{}\" tests=\"{tests}\" failures=\"{failures}\">\n{cases}  </testsuite>\n</testsuites>\n",
            xml_escape(&self.recording)
        )
    }
}

fn xml_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if (c as u32) < 0x20 && !matches!(c, '\n' | '\t' | '\r') => {}
            c => out.push(c),
        }
    }
    out
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "check of {} (floats within {:e})",
            self.recording, self.tolerance
        )?;
        writeln!(
            f,
            "  {:<8} {:>9} {:>7} {:>8} {:>6}",
            "topic", "compared", "differ", "missing", "extra"
        )?;
        for (name, count) in [("map", self.maps), ("action", self.actions)] {
            match count {
                Some(c) => writeln!(
                    f,
                    "  {name:<8} {:>9} {:>7} {:>8} {:>6}",
                    c.compared, c.differ, c.missing, c.extra
                )?,
                None => writeln!(f, "  {name:<8} not in the recording")?,
            }
        }
        for (env, check) in &self.envs {
            match &check.first {
                None => writeln!(f, "  env {env}: as recorded ({} steps)", check.steps)?,
                Some(d) => {
                    writeln!(
                        f,
                        "  env {env}: {} of {} steps differ; first at episode {} step {}:",
                        check.differing_steps, check.steps, d.header.episode_id, d.header.step
                    )?;
                    for x in &d.differences {
                        writeln!(f, "    {x}")?;
                    }
                }
            }
        }
        for h in &self.unanswered {
            writeln!(
                f,
                "  env {}: episode {} step {} was never answered",
                h.env_id, h.episode_id, h.step
            )?;
        }
        if self.passed() {
            write!(f, "PASSED: the replay reproduced the recording")
        } else {
            write!(
                f,
                "FAILED: {} maps and actions differ{}",
                self.failures(),
                if self.unanswered.is_empty() {
                    String::new()
                } else {
                    format!(", {} observations unanswered", self.unanswered.len())
                }
            )
        }
    }
}

/// Compares `replayed` with `recorded` along `recorded.order`.
/// `unanswered` are the observations the replay was still waiting on.
pub fn compare(
    recording: &str,
    recorded: &Answers,
    replayed: &Answers,
    tolerance: f32,
    unanswered: Vec<Header>,
) -> CheckReport {
    let has_maps = !recorded.maps.is_empty();
    let has_actions = !recorded.actions.is_empty();
    let mut maps = TopicCount::default();
    let mut actions = TopicCount::default();
    let mut envs = BTreeMap::new();
    for (&env, order) in &recorded.order {
        let mut check = EnvCheck::default();
        // A recording ends with answers in flight: an env's steps after
        // its last recorded map (action) have no map (action) compared.
        let last = |recorded_here: &dyn Fn(&Header) -> bool| {
            order.iter().rposition(recorded_here).map_or(0, |i| i + 1)
        };
        let end_maps = last(&|h| recorded.maps.contains_key(h));
        let end_actions = last(&|h| recorded.actions.contains_key(h));
        for (i, h) in order[..end_maps.max(end_actions)].iter().enumerate() {
            check.steps += 1;
            let mut found = Vec::new();
            if has_maps && i < end_maps {
                found.extend(compare_one(
                    recorded.maps.get(h),
                    replayed.maps.get(h),
                    &mut maps,
                    [Difference::MapMissing, Difference::MapExtra],
                    |r, l| {
                        if r == l {
                            Vec::new()
                        } else {
                            map_differences(r, l)
                        }
                    },
                ));
            }
            if has_actions && i < end_actions {
                found.extend(compare_one(
                    recorded.actions.get(h),
                    replayed.actions.get(h),
                    &mut actions,
                    [Difference::ActionMissing, Difference::ActionExtra],
                    |r, l| action_differences(r, l, tolerance),
                ));
            }
            if !found.is_empty() {
                check.differing_steps += 1;
                if check.first.is_none() {
                    check.first = Some(Divergence {
                        header: h.clone(),
                        differences: found,
                    });
                }
            }
        }
        envs.insert(env, check);
    }
    CheckReport {
        recording: recording.to_string(),
        tolerance,
        maps: has_maps.then_some(maps),
        actions: has_actions.then_some(actions),
        envs,
        unanswered,
    }
}

/// One topic's message at one step, recorded against replayed, counted
/// into `count`: `absent` are the differences of a missing and of an extra
/// message, `differences` what differs when both are there (none: equal).
fn compare_one<T>(
    recorded: Option<&T>,
    replayed: Option<&T>,
    count: &mut TopicCount,
    absent: [Difference; 2],
    differences: impl FnOnce(&T, &T) -> Vec<Difference>,
) -> Vec<Difference> {
    let [missing, extra] = absent;
    match (recorded, replayed) {
        (None, None) => Vec::new(),
        (Some(_), None) => {
            count.compared += 1;
            count.missing += 1;
            vec![missing]
        }
        (None, Some(_)) => {
            count.compared += 1;
            count.extra += 1;
            vec![extra]
        }
        (Some(r), Some(l)) => {
            count.compared += 1;
            let found = differences(r, l);
            if !found.is_empty() {
                count.differ += 1;
            }
            found
        }
    }
}

/// What differs between two map messages whose bytes differ.
pub fn map_differences(recorded: &[u8], replayed: &[u8]) -> Vec<Difference> {
    let (Ok(r), Ok(l)) = (decode::<MapMsg>(recorded), decode::<MapMsg>(replayed)) else {
        return vec![Difference::MapFields {
            recorded: format!("{} bytes", recorded.len()),
            replayed: format!("{} bytes that do not decode as a map", replayed.len()),
        }];
    };
    if r.semantic.shape != l.semantic.shape {
        return vec![Difference::MapShape {
            recorded: r.semantic.shape.clone(),
            replayed: l.semantic.shape.clone(),
        }];
    }
    let side = r.semantic.shape.first().copied().unwrap_or(0) as usize;
    let mut out = Vec::new();
    let grids = [
        (
            MapLayer::Semantic,
            r.semantic.to_u64().unwrap_or_default(),
            l.semantic.to_u64().unwrap_or_default(),
        ),
        (
            MapLayer::Occupancy,
            r.occupancy
                .as_u8()
                .map(|s| s.iter().map(|&v| v as u64).collect())
                .unwrap_or_default(),
            l.occupancy
                .as_u8()
                .map(|s| s.iter().map(|&v| v as u64).collect())
                .unwrap_or_default(),
        ),
    ];
    for (layer, a, b) in grids {
        let differing: Vec<usize> = (0..a.len().max(b.len()))
            .filter(|&i| a.get(i) != b.get(i))
            .collect();
        if let Some(&i) = differing.first() {
            out.push(Difference::MapCells {
                layer,
                cells: differing.len(),
                of: a.len(),
                first: (i / side.max(1), i % side.max(1)),
                recorded: a.get(i).copied().unwrap_or(0),
                replayed: b.get(i).copied().unwrap_or(0),
            });
        }
    }
    if out.is_empty() {
        let describe = |m: &MapMsg| {
            format!(
                "cell size {} m, coverage {:?}, episode {:?}",
                m.cell_size, m.coverage, m.episode
            )
        };
        out.push(Difference::MapFields {
            recorded: describe(&r),
            replayed: describe(&l),
        });
    }
    out
}

/// What differs between two actions for the same step.
pub fn action_differences(r: &ActionMsg, l: &ActionMsg, tolerance: f32) -> Vec<Difference> {
    let mut out = Vec::new();
    if r.action != l.action {
        out.push(Difference::Action {
            recorded: r.action,
            replayed: l.action,
        });
    }
    match (&r.behaviour, &l.behaviour) {
        (Some(rb), Some(lb)) => {
            if rb.weights_version != lb.weights_version {
                out.push(Difference::WeightsVersion {
                    recorded: rb.weights_version,
                    replayed: lb.weights_version,
                });
            }
            // NaN never compares within tolerance, unless both are NaN.
            let close = |a: f32, b: f32| (a - b).abs() <= tolerance || (a.is_nan() && b.is_nan());
            if !close(rb.log_prob, lb.log_prob) {
                out.push(Difference::LogProb {
                    recorded: rb.log_prob,
                    replayed: lb.log_prob,
                });
            }
            if !close(rb.value, lb.value) {
                out.push(Difference::Value {
                    recorded: rb.value,
                    replayed: lb.value,
                });
            }
            let rs = rb.recurrent_state.to_f32().unwrap_or_default();
            let ls = lb.recurrent_state.to_f32().unwrap_or_default();
            let (mut worst, mut at) = (0.0f32, 0usize);
            for (i, (a, b)) in rs.iter().zip(&ls).enumerate() {
                let d = if close(*a, *b) { 0.0 } else { (a - b).abs() };
                // A NaN against a number is the worst there is.
                let d = if d.is_nan() { f32::INFINITY } else { d };
                if d > worst {
                    (worst, at) = (d, i);
                }
            }
            if rs.len() != ls.len() || worst > 0.0 {
                out.push(Difference::RecurrentState {
                    len: (rs.len(), ls.len()),
                    worst,
                    at,
                });
            }
        }
        (None, None) => {}
        (r, l) => out.push(Difference::Behaviour {
            recorded: r.is_some(),
            replayed: l.is_some(),
        }),
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_msgs::{encode, BehaviourInfo, Coverage, EpisodeRef, Tensor};

    fn header(env: u32, step: u32) -> Header {
        Header {
            version: mast_msgs::PROTOCOL_VERSION,
            run_id: "t".into(),
            env_id: env,
            episode_id: 0,
            step,
        }
    }

    fn map(h: &Header, semantic: Vec<u64>, occupancy: Vec<u8>) -> Vec<u8> {
        let side = (semantic.len() as f64).sqrt() as u32;
        encode(&MapMsg {
            header: h.clone(),
            episode: EpisodeRef {
                split: "train".into(),
                house: 0,
                index: 0,
            },
            cell_size: 0.5,
            semantic: Tensor::from_u64(vec![side, side], &semantic),
            occupancy: Tensor::from_u8(vec![side, side], occupancy),
            coverage: Coverage::default(),
        })
    }

    fn action(h: &Header, a: u8, value: f32, state: Vec<f32>) -> ActionMsg {
        ActionMsg {
            header: h.clone(),
            action: a,
            behaviour: Some(BehaviourInfo {
                weights_version: 0,
                log_prob: -1.0,
                value,
                recurrent_state: Tensor::from_f32(vec![state.len() as u32], &state),
            }),
        }
    }

    /// Two envs of three steps, each with a map and an action.
    fn session() -> Answers {
        let mut s = Answers::default();
        for env in 0..2 {
            for step in 0..3 {
                let h = header(env, step);
                s.maps
                    .insert(h.clone(), map(&h, vec![1 << mpcat40::FLOOR; 4], vec![1; 4]));
                s.actions
                    .insert(h.clone(), action(&h, 1, 0.5, vec![0.0, 0.25]));
                s.order.entry(env).or_default().push(h);
            }
        }
        s
    }

    #[test]
    fn the_same_answers_pass_and_count_every_message() {
        let s = session();
        let report = compare("s.mcap", &s, &s.clone(), DEFAULT_TOLERANCE, vec![]);
        assert!(report.passed(), "{report}");
        assert_eq!(report.maps.unwrap().compared, 6);
        assert_eq!(report.actions.unwrap().compared, 6);
        assert!(report.to_string().contains("PASSED"));
        assert!(report.first_divergence().is_none());
    }

    #[test]
    fn a_changed_cell_is_reported_at_its_first_step_with_row_column_and_classes() {
        let recorded = session();
        let mut replayed = recorded.clone();
        for step in 1..3 {
            let h = header(1, step);
            let mut cells = vec![1u64 << mpcat40::FLOOR; 4];
            cells[3] = 1 << mpcat40::WALL;
            replayed.maps.insert(h.clone(), map(&h, cells, vec![1; 4]));
        }
        let report = compare("s.mcap", &recorded, &replayed, DEFAULT_TOLERANCE, vec![]);
        assert!(!report.passed());
        assert_eq!(report.maps.unwrap().differ, 2);
        assert_eq!(report.actions.unwrap().failed(), 0);
        assert!(report.envs[&0].first.is_none());
        let first = report.envs[&1].first.as_ref().unwrap();
        assert_eq!(first.header, header(1, 1));
        assert_eq!(report.envs[&1].differing_steps, 2);
        assert_eq!(
            first.differences,
            vec![Difference::MapCells {
                layer: MapLayer::Semantic,
                cells: 1,
                of: 4,
                first: (1, 1),
                recorded: 1 << mpcat40::FLOOR,
                replayed: 1 << mpcat40::WALL,
            }]
        );
        let text = report.to_string();
        assert!(
            text.contains("first at episode 0 step 1")
                && text.contains("row 1 column 1: {wall}, recorded {floor}"),
            "{text}"
        );
        assert_eq!(report.first_divergence().unwrap().header, header(1, 1));
    }

    #[test]
    fn floats_within_the_tolerance_pass_and_beyond_it_name_what_moved() {
        let recorded = session();
        let mut near = recorded.clone();
        let h = header(0, 2);
        near.actions
            .insert(h.clone(), action(&h, 1, 0.5 + 5e-5, vec![0.0, 0.25 - 5e-5]));
        assert!(compare("s", &recorded, &near, 1e-4, vec![]).passed());
        let report = compare("s", &recorded, &near, 1e-5, vec![]);
        let d = &report.envs[&0].first.as_ref().unwrap().differences;
        assert!(matches!(d[0], Difference::Value { .. }), "{d:?}");
        assert!(
            matches!(
                d[1],
                Difference::RecurrentState {
                    at: 1,
                    len: (2, 2),
                    ..
                }
            ),
            "{d:?}"
        );
        // Another action, and a NaN value, are always differences.
        let mut other = recorded.clone();
        other
            .actions
            .insert(h.clone(), action(&h, 3, f32::NAN, vec![0.0, 0.25]));
        let report = compare("s", &recorded, &other, 1.0, vec![]);
        let d = &report.envs[&0].first.as_ref().unwrap().differences;
        assert_eq!(
            d[0],
            Difference::Action {
                recorded: 1,
                replayed: 3
            }
        );
        assert!(matches!(d[1], Difference::Value { .. }));
    }

    #[test]
    fn missing_and_extra_answers_and_unanswered_steps_fail() {
        let recorded = session();
        let mut replayed = recorded.clone();
        replayed.maps.remove(&header(0, 0));
        replayed.actions.remove(&header(0, 2));
        let report = compare("s", &recorded, &replayed, 1e-4, vec![header(0, 2)]);
        assert_eq!(report.maps.unwrap().missing, 1);
        assert_eq!(report.actions.unwrap().missing, 1);
        assert_eq!(
            report.envs[&0].first.as_ref().unwrap().differences,
            vec![Difference::MapMissing]
        );
        assert!(report
            .to_string()
            .contains("episode 0 step 2 was never answered"));
        // A topic the recording does not hold is not compared.
        let mut no_maps = recorded.clone();
        no_maps.maps.clear();
        let report = compare("s", &no_maps, &recorded, 1e-4, vec![]);
        assert!(report.passed() && report.maps.is_none(), "{report}");
        assert!(report.to_string().contains("map      not in the recording"));
        // One the recording holds counts an added answer as a difference.
        let mut fewer = recorded.clone();
        fewer.actions.remove(&header(1, 0));
        let report = compare("s", &fewer, &recorded, 1e-4, vec![]);
        assert_eq!(report.actions.unwrap().extra, 1);
    }

    #[test]
    fn steps_after_the_last_recorded_answer_are_not_compared() {
        let mut recorded = session();
        // The recorder stopped before env 0's last step was answered: its
        // map came in, its action did not.
        recorded.actions.remove(&header(0, 2));
        let report = compare("s", &recorded, &session(), 1e-4, vec![]);
        assert!(report.passed(), "{report}");
        assert_eq!(report.envs[&0].steps, 3);
        assert_eq!(report.maps.unwrap().compared, 6);
        assert_eq!(report.actions.unwrap().compared, 5);
        // Neither came in.
        recorded.maps.remove(&header(0, 2));
        let report = compare("s", &recorded, &session(), 1e-4, vec![]);
        assert!(report.passed(), "{report}");
        assert_eq!(report.envs[&0].steps, 2);
        // A gap before the end is still a difference.
        let mut gap = session();
        gap.actions.remove(&header(0, 1));
        let report = compare("s", &gap, &session(), 1e-4, vec![]);
        assert_eq!(report.actions.unwrap().extra, 1, "{report}");
    }

    #[test]
    fn junit_has_a_case_per_env_and_topic_and_a_failure_with_the_first_difference() {
        let recorded = session();
        let mut replayed = recorded.clone();
        let h = header(1, 0);
        replayed
            .actions
            .insert(h.clone(), action(&h, 2, 0.5, vec![0.0, 0.25]));
        let report = compare("a <b>.mcap", &recorded, &replayed, 1e-4, vec![]);
        let xml = report.junit();
        assert!(xml.contains("tests=\"4\" failures=\"1\""), "{xml}");
        assert!(
            xml.contains("<testsuite name=\"a &lt;b&gt;.mcap\""),
            "{xml}"
        );
        assert!(xml.contains("<testcase classname=\"mast.replay\" name=\"env 0 maps\"/>"));
        assert!(
            xml.contains("name=\"env 1 actions\">\n      <failure message=\"episode 0 step 0: action: turn_left, recorded move_forward\""),
            "{xml}"
        );
    }
}
