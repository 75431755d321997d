//! MCAP files of bus samples: [`McapSink`] writes them, [`Recording`] reads
//! them back (see the crate docs for the layout).

use crate::RecordingError;
use mast_msgs::{Header, MESSAGE_ENCODING, SCHEMA_ENCODING};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The name of the MCAP metadata record a recorder writes
/// ([`SinkOptions::metadata`]).
pub const METADATA_NAME: &str = "mast";

/// Channel metadata key holding the sample's full Zenoh encoding.
pub const ENCODING_KEY: &str = "zenoh.encoding";

/// One bus sample on its way into a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Incoming {
    /// The key expression it was published on.
    pub topic: String,
    /// The sample's Zenoh encoding, e.g. `application/cbor;mast.Observation/v1`.
    pub encoding: String,
    pub payload: Vec<u8>,
    /// Receive time, ns since the Unix epoch.
    pub log_time: u64,
    /// Zenoh timestamp of the sample, ns since the Unix epoch, if it had one.
    pub publish_time: Option<u64>,
}

/// How a sink writes.
#[derive(Debug, Clone, PartialEq)]
pub struct SinkOptions {
    /// A chunk is closed once it holds this many (uncompressed) bytes.
    pub chunk_size: u64,
    /// ...and at least this often, so a killed recorder loses at most this
    /// much. Zero closes a chunk after every message.
    pub flush_every: Duration,
    /// zstd level (1 fast … 19 small).
    pub zstd_level: u32,
    /// Written as an MCAP metadata record named `mast` (what was recorded,
    /// by which version).
    pub metadata: BTreeMap<String, String>,
}

impl Default for SinkOptions {
    fn default() -> Self {
        SinkOptions {
            chunk_size: 1 << 20,
            flush_every: Duration::from_secs(1),
            zstd_level: 3,
            metadata: BTreeMap::new(),
        }
    }
}

/// Writes bus samples into an MCAP file. [`McapSink::finish`] (or dropping
/// the sink) writes the summary; a killed process leaves a file without one,
/// whose complete chunks [`Recording::open`] still reads.
pub struct McapSink {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// Schema id (`mast.Observation/v1`) → MCAP schema id (0: none known).
    schemas: HashMap<String, u16>,
    /// (topic, encoding) → MCAP channel id.
    channels: HashMap<(String, String), u16>,
    known: HashMap<String, String>,
    flush_every: Duration,
    last_flush: Instant,
    messages: u64,
    bytes: u64,
}

impl McapSink {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path, opts: SinkOptions) -> Result<McapSink, RecordingError> {
        let io = |source| RecordingError::Io {
            path: path.display().to_string(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(path).map_err(io)?;
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(format!("mast-recording {}", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(opts.zstd_level)
            .chunk_size(Some(opts.chunk_size))
            // The writer keeps one chunk index per chunk until the file is
            // finished, and with message indexes each holds a map over the
            // chunk's channels: about 2 KiB a chunk here, one chunk a
            // second (`flush_every`), a recorder that grew by 7 MiB an
            // hour. Without them a chunk index is about 100 bytes. Readers
            // lose nothing they use: `Recording::open` reads linearly, and
            // other MCAP readers scan a chunk whose index names no channels.
            .emit_message_indexes(false)
            .create(BufWriter::new(file))
            .map_err(|e| mcap_err(path, e))?;
        if !opts.metadata.is_empty() {
            writer
                .write_metadata(&mcap::records::Metadata {
                    name: METADATA_NAME.into(),
                    metadata: opts.metadata.clone(),
                })
                .map_err(|e| mcap_err(path, e))?;
        }
        Ok(McapSink {
            path: path.to_path_buf(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            known: mast_msgs::wire_schemas().into_iter().collect(),
            flush_every: opts.flush_every,
            last_flush: Instant::now(),
            messages: 0,
            bytes: 0,
        })
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Payload bytes written so far (before compression).
    pub fn payload_bytes(&self) -> u64 {
        self.bytes
    }

    /// Writes one sample, adding its schema and channel on first sight.
    pub fn write(&mut self, m: &Incoming) -> Result<(), RecordingError> {
        let channel = self.channel(&m.topic, &m.encoding)?;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: step_of(&m.payload).unwrap_or(0),
            log_time: m.log_time,
            publish_time: m.publish_time.unwrap_or(m.log_time),
        };
        self.writer
            .write_to_known_channel(&header, &m.payload)
            .map_err(|e| mcap_err(&self.path, e))?;
        self.messages += 1;
        self.bytes += m.payload.len() as u64;
        if self.last_flush.elapsed() >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the open chunk and pushes everything to the OS, so it survives
    /// the process.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        self.writer.flush().map_err(|e| mcap_err(&self.path, e))?;
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Writes the summary and footer and closes the file.
    pub fn finish(mut self) -> Result<(), RecordingError> {
        self.writer.finish().map_err(|e| mcap_err(&self.path, e))?;
        Ok(())
    }

    fn channel(&mut self, topic: &str, encoding: &str) -> Result<u16, RecordingError> {
        if let Some(&id) = self
            .channels
            .get(&(topic.to_string(), encoding.to_string()))
        {
            return Ok(id);
        }
        let (message_encoding, schema_id) = split_encoding(encoding);
        let schema = match schema_id {
            Some(sid) => match self.schemas.get(sid) {
                Some(&id) => id,
                None => {
                    let id = match self.known.get(sid) {
                        Some(json) => self
                            .writer
                            .add_schema(sid, SCHEMA_ENCODING, json.as_bytes())
                            .map_err(|e| mcap_err(&self.path, e))?,
                        None => 0,
                    };
                    self.schemas.insert(sid.to_string(), id);
                    id
                }
            },
            None => 0,
        };
        let metadata = BTreeMap::from([(ENCODING_KEY.to_string(), encoding.to_string())]);
        let id = self
            .writer
            .add_channel(schema, topic, message_encoding, &metadata)
            .map_err(|e| mcap_err(&self.path, e))?;
        self.channels
            .insert((topic.to_string(), encoding.to_string()), id);
        Ok(id)
    }
}

/// `application/cbor;mast.Observation/v1` → (`cbor`, `Some("mast.Observation/v1")`).
/// Encodings other than CBOR keep their own name as the MCAP message encoding.
fn split_encoding(encoding: &str) -> (&str, Option<&str>) {
    let (mime, schema) = match encoding.split_once(';') {
        Some((m, s)) => (m, Some(s).filter(|s| !s.is_empty())),
        None => (encoding, None),
    };
    let name = if mime == "application/cbor" {
        MESSAGE_ENCODING
    } else if mime.is_empty() {
        "application/octet-stream"
    } else {
        mime
    };
    (name, schema)
}

/// The sim step in a control-loop message's header, if it has one.
fn step_of(payload: &[u8]) -> Option<u32> {
    #[derive(serde::Deserialize)]
    struct WithHeader {
        header: Header,
    }
    mast_msgs::decode_fields::<WithHeader>(payload).map(|w| w.header.step)
}

fn mcap_err(path: &Path, e: mcap::McapError) -> RecordingError {
    RecordingError::Mcap {
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}

/// One message of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    pub topic: String,
    /// The Zenoh encoding to publish it with (from the channel metadata, or
    /// rebuilt from the MCAP encodings for files other tools wrote).
    pub encoding: String,
    /// The schema name, if the channel had a schema.
    pub schema: Option<String>,
    pub log_time: u64,
    pub publish_time: u64,
    pub sequence: u32,
    pub data: Vec<u8>,
}

/// A recording read into memory, in file order (the order received).
#[derive(Debug, Clone)]
pub struct Recording {
    pub path: PathBuf,
    pub messages: Vec<RecordedMessage>,
    /// Set when the file ends early (a recorder that was killed): what the
    /// reader met after the last complete message.
    pub truncated: Option<String>,
    /// The file's `mast` metadata record ([`SinkOptions::metadata`]; empty
    /// in a file written by another tool).
    pub metadata: BTreeMap<String, String>,
}

impl Recording {
    /// Reads every message of `path`. A truncated tail is not an error: the
    /// messages before it are kept and [`Recording::truncated`] says why it
    /// stopped.
    pub fn open(path: &Path) -> Result<Recording, RecordingError> {
        let bytes = std::fs::read(path).map_err(|source| RecordingError::Io {
            path: path.display().to_string(),
            source,
        })?;
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(RecordingError::NotMcap {
                path: path.display().to_string(),
            });
        }
        // A chunk that claims an impossible uncompressed size would make the
        // mcap reader reserve that much memory and abort the process: read
        // only up to it, and say why the rest was left.
        let (readable, mut truncated) = match implausible_chunk(&bytes) {
            Some((at, why)) => (&bytes[..at], Some(why)),
            None => (&bytes[..], None),
        };
        let mut messages = Vec::new();
        let mut metadata = BTreeMap::new();
        if let Err(e) = read_messages(readable, &mut messages, &mut metadata) {
            // Cut at a bad chunk, the reader's error about the cut end says
            // less than why it was cut.
            truncated.get_or_insert(e);
        }
        Ok(Recording {
            path: path.to_path_buf(),
            messages,
            truncated,
            metadata,
        })
    }

    /// Message count per topic.
    pub fn topics(&self) -> BTreeMap<String, usize> {
        let mut out = BTreeMap::new();
        for m in &self.messages {
            *out.entry(m.topic.clone()).or_default() += 1;
        }
        out
    }
}

/// Checks that every length-prefixed field of a Schema or Channel record
/// fits in the record. The mcap crate allocates what a string's length
/// prefix claims before it reads the string, so a corrupt prefix (found by
/// fuzzing: 4 290 670 190 bytes in a channel's topic) allocated gigabytes
/// for a record of a few dozen bytes.
fn check_field_lengths(opcode: u8, record: &[u8]) -> Result<(), String> {
    use mcap::records::op;
    let mut f = Fields {
        bytes: record,
        at: 0,
    };
    let what = |field: &str| format!("a record (opcode {opcode:#04x}) whose {field}");
    match opcode {
        op::SCHEMA => {
            f.take(2).ok_or_else(|| what("id is cut short"))?;
            for field in ["name", "encoding", "data"] {
                f.prefixed()
                    .ok_or_else(|| what(&format!("{field} runs past its end")))?;
            }
        }
        op::CHANNEL | op::METADATA => {
            if opcode == op::CHANNEL {
                f.take(4).ok_or_else(|| what("ids are cut short"))?;
                for field in ["topic", "message encoding"] {
                    f.prefixed()
                        .ok_or_else(|| what(&format!("{field} runs past its end")))?;
                }
            } else {
                f.prefixed().ok_or_else(|| what("name runs past its end"))?;
            }
            let map = f
                .prefixed()
                .ok_or_else(|| what("metadata runs past its end"))?;
            let mut m = Fields { bytes: map, at: 0 };
            while m.at < map.len() {
                for field in ["metadata key", "metadata value"] {
                    m.prefixed()
                        .ok_or_else(|| what(&format!("{field} runs past the metadata")))?;
                }
            }
        }
        _ => {}
    }
    Ok(())
}

/// A cursor over an MCAP record's fields.
struct Fields<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Fields<'a> {
    /// The next `n` bytes, if there are that many.
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len())?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Some(out)
    }

    /// A field of a `u32` length and that many bytes.
    fn prefixed(&mut self) -> Option<&'a [u8]> {
        let n = u32::from_le_bytes(self.take(4)?.try_into().ok()?);
        self.take(n as usize)
    }
}

/// Every message of an MCAP file, in file order, into `out`; on an error
/// the messages before it are kept and the error is returned.
///
/// mcap's own `MessageStream` does not bound the length of a record inside
/// a chunk, so a corrupt length (found by fuzzing) made it reserve, say,
/// 10^17 bytes and abort the process. This reads with its sans-io reader
/// and a record length limit of the file's size times 256 (no record of a
/// chunk compresses better than that), capped at [`MAX_CHUNK_BYTES`].
fn read_messages(
    bytes: &[u8],
    out: &mut Vec<RecordedMessage>,
    metadata: &mut BTreeMap<String, String>,
) -> Result<(), String> {
    use mcap::records::Record;
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let limit = (bytes.len() as u64)
        .saturating_mul(256)
        .min(MAX_CHUNK_BYTES) as usize;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_record_length_limit(limit),
    );
    let mut rest = bytes;
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, (String, String, Option<String>, Option<String>)> =
        HashMap::new();
    let mut past_data_end = false;
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| e.to_string())? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { data, opcode } => {
                if past_data_end {
                    // The summary repeats schemas and channels.
                    continue;
                }
                // Only what a replay needs is parsed, and only once its
                // length-prefixed fields fit in the record.
                use mcap::records::op;
                if ![
                    op::SCHEMA,
                    op::CHANNEL,
                    op::MESSAGE,
                    op::METADATA,
                    op::DATA_END,
                ]
                .contains(&opcode)
                {
                    continue;
                }
                check_field_lengths(opcode, data)?;
                match mcap::parse_record(opcode, data).map_err(|e| e.to_string())? {
                    Record::Schema { header, .. } => {
                        schemas.insert(header.id, header.name);
                    }
                    Record::Channel(ch) => {
                        let schema =
                            match ch.schema_id {
                                0 => None,
                                id => Some(schemas.get(&id).cloned().ok_or(format!(
                                    "channel {} names unknown schema {id}",
                                    ch.id
                                ))?),
                            };
                        let encoding = ch.metadata.get(ENCODING_KEY).cloned();
                        channels.insert(ch.id, (ch.topic, ch.message_encoding, schema, encoding));
                    }
                    Record::Message { header, data } => {
                        let (topic, message_encoding, schema, encoding) =
                            channels.get(&header.channel_id).ok_or(format!(
                                "a message on unknown channel {}",
                                header.channel_id
                            ))?;
                        let encoding = encoding.clone().unwrap_or_else(|| {
                            let mime = if message_encoding == MESSAGE_ENCODING {
                                "application/cbor"
                            } else {
                                message_encoding.as_str()
                            };
                            match schema {
                                Some(s) => format!("{mime};{s}"),
                                None => mime.to_string(),
                            }
                        });
                        out.push(RecordedMessage {
                            topic: topic.clone(),
                            encoding,
                            schema: schema.clone(),
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            sequence: header.sequence,
                            data: data.into_owned(),
                        });
                    }
                    Record::Metadata(m) if m.name == METADATA_NAME => metadata.extend(m.metadata),
                    Record::DataEnd(_) => past_data_end = true,
                    _ => {}
                }
            }
        }
    }
    Ok(())
}

/// The largest uncompressed chunk [`Recording::open`] accepts: 1 GiB (the
/// recorder writes chunks of 1 MiB, `SinkOptions::chunk_size`).
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// The byte offset of the first top-level MCAP record that is a Chunk
/// claiming more than [`MAX_CHUNK_BYTES`] uncompressed, or more than 255
/// times its compressed size plus 1 MiB (beyond what zstd or lz4 reach on
/// real data), and why; `None` when every chunk is plausible. Records are
/// walked by their length prefixes (opcode u8, length u64 LE); a length
/// past the end of the file ends the walk (the reader reports the cut).
fn implausible_chunk(bytes: &[u8]) -> Option<(usize, String)> {
    const CHUNK: u8 = 0x06;
    let u64_at = |i: usize| -> Option<u64> {
        Some(u64::from_le_bytes(bytes.get(i..i + 8)?.try_into().ok()?))
    };
    let mut at = mcap::MAGIC.len();
    while at + 9 <= bytes.len() {
        let opcode = bytes[at];
        let len = u64_at(at + 1)?;
        let content = at + 9;
        if opcode == CHUNK {
            // message_start_time u64, message_end_time u64,
            // uncompressed_size u64, uncompressed_crc u32, compression
            // (u32 length + bytes), records (u64 length + bytes).
            let uncompressed = u64_at(content + 16)?;
            let compression_len =
                u32::from_le_bytes(bytes.get(content + 28..content + 32)?.try_into().ok()?)
                    as usize;
            let compressed = u64_at(content + 32 + compression_len).unwrap_or(len);
            let limit = MAX_CHUNK_BYTES.min(compressed.saturating_mul(255).saturating_add(1 << 20));
            if uncompressed > limit {
                return Some((
                    at,
                    format!(
                        "the chunk at byte {at} claims {uncompressed} bytes uncompressed from \
                         {compressed} compressed (at most {limit} accepted); the rest is not read"
                    ),
                ));
            }
        }
        let next = (content as u64).checked_add(len)?;
        if next > bytes.len() as u64 {
            return None;
        }
        at = next as usize;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_msgs::{encode, ActionMsg, Message, ServiceState, Status};

    fn action(env: u32, step: u32) -> Incoming {
        let msg = ActionMsg {
            header: Header::new("r", env, 0, step),
            action: 1,
            behaviour: None,
        };
        Incoming {
            topic: format!("mast/policy/{env}/action"),
            encoding: format!("application/cbor;{}", ActionMsg::schema_id()),
            payload: encode(&msg),
            log_time: 1_000 + step as u64,
            publish_time: None,
        }
    }

    #[test]
    fn messages_round_trip_with_schemas_channels_and_steps() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let mut sink = McapSink::create(&path, SinkOptions::default()).unwrap();
        for step in 0..5 {
            sink.write(&action(0, step)).unwrap();
            sink.write(&action(1, step)).unwrap();
        }
        let status = Status::new("sim", "r", ServiceState::Running, String::new());
        let foreign = Incoming {
            topic: "mast/other".into(),
            encoding: "text/plain".into(),
            payload: b"hello".to_vec(),
            log_time: 9,
            publish_time: Some(7),
        };
        sink.write(&Incoming {
            topic: "mast/sim/status".into(),
            encoding: format!("application/cbor;{}", Status::schema_id()),
            payload: encode(&status),
            log_time: 2_000,
            publish_time: None,
        })
        .unwrap();
        sink.write(&foreign).unwrap();
        assert_eq!(sink.messages(), 12);
        sink.finish().unwrap();

        let rec = Recording::open(&path).unwrap();
        assert!(rec.truncated.is_none(), "{:?}", rec.truncated);
        assert_eq!(rec.messages.len(), 12);
        let topics = rec.topics();
        assert_eq!(topics["mast/policy/0/action"], 5);
        assert_eq!(topics["mast/policy/1/action"], 5);
        let a = &rec.messages[6];
        assert_eq!(a.topic, "mast/policy/0/action");
        assert_eq!(a.sequence, 3, "the sequence is the header's step");
        assert_eq!(a.log_time, 1_003);
        assert_eq!(a.publish_time, 1_003);
        assert_eq!(a.schema.as_deref(), Some("mast.Action/v1"));
        assert_eq!(a.encoding, "application/cbor;mast.Action/v1");
        assert_eq!(a.data, action(0, 3).payload);
        let f = rec.messages.last().unwrap();
        assert_eq!(
            (f.schema.as_deref(), f.encoding.as_str()),
            (None, "text/plain")
        );
        assert_eq!((f.publish_time, f.data.as_slice()), (7, &b"hello"[..]));
    }

    /// The writer's memory grows by a chunk index per chunk for as long as
    /// it records; without message indexes each stays small, whatever the
    /// number of channels (docs/recording.md, "What a recorder holds").
    #[test]
    fn chunk_indexes_carry_no_per_channel_maps() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let mut sink = McapSink::create(&path, SinkOptions::default()).unwrap();
        // Four chunks of 30 channels each.
        for step in 0..4 {
            for env in 0..30 {
                sink.write(&action(env, step)).unwrap();
            }
            sink.flush().unwrap();
        }
        sink.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        assert_eq!(summary.channels.len(), 30);
        assert_eq!(summary.chunk_indexes.len(), 4);
        for c in &summary.chunk_indexes {
            assert!(c.message_index_offsets.is_empty(), "{c:?}");
        }
        let rec = Recording::open(&path).unwrap();
        assert_eq!(rec.messages.len(), 120);
        assert_eq!(rec.topics()["mast/policy/29/action"], 4);
    }

    /// A sink at `path` holding actions 0..steps of env 0, each in a chunk
    /// of its own (closed at once), not yet finished.
    fn chunk_per_message(path: &Path, steps: u32) -> McapSink {
        let opts = SinkOptions {
            flush_every: Duration::ZERO,
            ..SinkOptions::default()
        };
        let mut sink = McapSink::create(path, opts).unwrap();
        for step in 0..steps {
            sink.write(&action(0, step)).unwrap();
        }
        sink
    }

    /// Found by `mast-fuzz` (target `mcap`): a chunk header claiming an
    /// impossible uncompressed size made the mcap reader reserve it and
    /// abort the process. Now the messages before it are read and the
    /// recording says where and why it stopped.
    #[test]
    fn a_chunk_claiming_an_impossible_size_ends_the_recording_instead_of_the_process() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        chunk_per_message(&path, 6).finish().unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        // The chunks, by walking the records: opcode 0x06.
        let mut chunks = Vec::new();
        let mut at = mcap::MAGIC.len();
        while at + 9 <= bytes.len() {
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            if bytes[at] == 0x06 {
                chunks.push(at);
            }
            at += 9 + len;
        }
        assert!(chunks.len() >= 4, "one chunk per message: {chunks:?}");
        let third = chunks[2];
        // uncompressed_size: 16 bytes into the chunk's content.
        let field = third + 9 + 16;
        bytes[field..field + 8].copy_from_slice(&0x1414_1414_1414_1414u64.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let rec = Recording::open(&path).unwrap();
        assert_eq!(rec.messages.len(), 2, "the two chunks before it");
        let why = rec.truncated.expect("the cut is reported");
        assert!(
            why.contains(&format!("byte {third}")) && why.contains("uncompressed"),
            "{why}"
        );
    }

    /// Found by `mast-fuzz` (target `mcap`, seed 7, input 57): inside a
    /// valid chunk, a record whose length field says about 1.4 × 10^17
    /// bytes; mcap's `MessageStream` reserved that and aborted the process.
    #[test]
    fn a_record_claiming_an_impossible_length_ends_the_recording_instead_of_the_process() {
        let file =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/fuzz-record-length.mcap");
        let rec = Recording::open(&file).unwrap();
        let why = rec.truncated.expect("the bad record is reported");
        assert!(why.to_lowercase().contains("record"), "{why}");
    }

    /// Found by fuzzing (`mast-fuzz --target mcap --seed 1 --replay
    /// 18440`): a channel whose topic claims 4 290 670 190 bytes, which the
    /// mcap crate allocated before reading.
    #[test]
    fn a_field_longer_than_its_record_is_refused_before_anything_is_allocated() {
        let file =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/fuzz-string-length.mcap");
        let why = match Recording::open(&file) {
            Ok(rec) => rec.truncated.expect("the bad record is reported"),
            Err(e) => e.to_string(),
        };
        assert!(why.contains("runs past its end"), "{why}");
        // A channel record: ids, then a topic of 5 bytes claiming 2^32 − 1.
        let mut channel = vec![1, 0, 0, 0];
        channel.extend(u32::MAX.to_le_bytes());
        channel.extend(b"mast/");
        let err = check_field_lengths(mcap::records::op::CHANNEL, &channel).unwrap_err();
        assert!(err.contains("topic runs past its end"), "{err}");
        // The same with the right lengths passes.
        let mut channel = vec![1, 0, 0, 0];
        for field in [&b"mast/x"[..], b"cbor"] {
            channel.extend((field.len() as u32).to_le_bytes());
            channel.extend(field);
        }
        let entry: Vec<u8> = [&b"k"[..], b"v"]
            .iter()
            .flat_map(|f| {
                (f.len() as u32)
                    .to_le_bytes()
                    .into_iter()
                    .chain(f.iter().copied())
            })
            .collect();
        channel.extend((entry.len() as u32).to_le_bytes());
        channel.extend(&entry);
        check_field_lengths(mcap::records::op::CHANNEL, &channel).unwrap();
        // A metadata value cut short inside the map is refused too.
        let n = channel.len();
        channel[n - 5] = 9;
        let err = check_field_lengths(mcap::records::op::CHANNEL, &channel).unwrap_err();
        assert!(
            err.contains("metadata value runs past the metadata"),
            "{err}"
        );
    }

    #[test]
    fn a_file_cut_anywhere_reads_up_to_its_last_complete_chunk() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let sink = chunk_per_message(&path, 20);
        // Never finished, as if the process were killed: no summary, no footer.
        std::mem::forget(sink);
        let full = std::fs::read(&path).unwrap();
        let rec = Recording::open(&path).unwrap();
        assert_eq!(rec.messages.len(), 20);
        assert!(rec.truncated.is_some(), "no footer must be reported");
        // Cut the file at every length: the messages read are a prefix of
        // what was written and never fewer than the chunks that fit.
        let mut last = 0;
        for cut in (8..full.len()).step_by(7) {
            std::fs::write(&path, &full[..cut]).unwrap();
            let rec = Recording::open(&path).unwrap();
            let n = rec.messages.len();
            assert!(n >= last && n <= 20, "cut {cut}: {n} after {last}");
            for (i, m) in rec.messages.iter().enumerate() {
                assert_eq!(m.sequence, i as u32);
            }
            last = n;
        }
        assert!(
            last >= 19,
            "a cut in the final chunk keeps the others ({last})"
        );
    }

    #[test]
    fn files_that_are_not_mcap_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.mcap");
        std::fs::write(&path, b"not an mcap file at all").unwrap();
        let err = Recording::open(&path).unwrap_err().to_string();
        assert!(
            err.contains("x.mcap") && err.contains("not an MCAP"),
            "{err}"
        );
        let err = Recording::open(&dir.path().join("absent.mcap"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("absent.mcap"), "{err}");
    }

    #[test]
    fn encodings_split_into_mcap_fields() {
        assert_eq!(
            split_encoding("application/cbor;mast.Map/v1"),
            ("cbor", Some("mast.Map/v1"))
        );
        assert_eq!(split_encoding("application/cbor"), ("cbor", None));
        assert_eq!(split_encoding("text/plain"), ("text/plain", None));
        assert_eq!(split_encoding(""), ("application/octet-stream", None));
    }
}
