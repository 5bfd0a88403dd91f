//! `recording.mcap`: the run as an MCAP file (opens in Foxglove and any MCAP reader).
//!
//! Three JSON channels with JSON-schema schemas (derived from the message types below,
//! so they cannot drift from what is written), one message per tick on each:
//! `/afsmc/state` (the plant's true state and the reference), `/afsmc/control` (the
//! controller's u and the u the plant applied) and `/afsmc/telemetry` (s, the estimates,
//! the true f and g, the flags). Log and publish times are on the wall clock: the run's
//! start (ns since the UNIX epoch, `start_unix_ns` in the metadata and in report.json)
//! plus the tick time t; after a plant restart (a new epoch, t from 0 again) they carry
//! on from the previous epoch's last tick, so they never go backwards. The message
//! sequence is k. The header's profile is `afsmc`.
//!
//! A run in which the operator changed or commanded something (`afsmc set`, `stop`,
//! `estop`, `resume`, `[[schedule]]`) has a fourth channel, [`OPERATOR_TOPIC`], created
//! with its first event: one JSON message per event at the log time of the tick it took
//! effect at, its sequence the event's number (0, 1, …).

use std::collections::BTreeMap;
use std::io::{BufWriter, Write as _};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use afsmc_config::Config;
use schemars::JsonSchema;
use serde::Serialize;

use afsmc_common::operator::OperatorEvent;

use crate::record::{OperatorEntry, Row};

/// The channels' topics, in the order they are created: one message per tick on each.
pub const TOPICS: [&str; 3] = ["/afsmc/state", "/afsmc/control", "/afsmc/telemetry"];

/// The operator's channel: one message per change or command, created with the first.
pub const OPERATOR_TOPIC: &str = "/operator/events";

/// Why the recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file could not be created.
    #[error("cannot create {path}: {source}")]
    Create {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer failed (I/O while writing, or a record it refused).
    #[error("cannot write the MCAP file {path}: {source}")]
    Mcap {
        path: String,
        #[source]
        source: mcap::McapError,
    },
    /// A message could not be encoded as JSON.
    #[error("cannot encode a message as JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// `/afsmc/state`: the plant's true state and the reference at one tick.
#[derive(Debug, Serialize, JsonSchema)]
#[schemars(title = "afsmc.State")]
struct StateMessage {
    /// Plant epoch: 0, 1, … one per plant process.
    epoch: u64,
    /// Tick index within the epoch.
    k: u64,
    /// Tick time k·T (s).
    t: f64,
    /// True angle (rad).
    x1: f64,
    /// True angular rate (rad/s).
    x2: f64,
    /// Reference angle (rad).
    xd: f64,
    /// Tracking error xd − x1 (rad).
    e: f64,
    /// The cart's true position on its track (m); absent from a plant without a cart.
    #[serde(skip_serializing_if = "Option::is_none")]
    x3: Option<f64>,
    /// The cart's true velocity (m/s); absent from a plant without a cart.
    #[serde(skip_serializing_if = "Option::is_none")]
    x4: Option<f64>,
}

/// `/afsmc/control`: the controller's u and the u the plant applied at one tick.
#[derive(Debug, Serialize, JsonSchema)]
#[schemars(title = "afsmc.Control")]
struct ControlMessage {
    /// Plant epoch: 0, 1, … one per plant process.
    epoch: u64,
    /// Tick index within the epoch.
    k: u64,
    /// Tick time k·T (s).
    t: f64,
    /// The controller's output (N); null if it did not answer.
    #[schemars(required)]
    u: Option<f64>,
    /// The u the plant integrated over the tick (N).
    u_applied: f64,
    /// The controller answered this tick.
    answered: bool,
}

/// `/afsmc/telemetry`: the sliding variable, the estimates, the true f and g, the flags.
/// The controller's fields are null where it did not answer.
#[derive(Debug, Serialize, JsonSchema)]
#[schemars(title = "afsmc.Telemetry")]
struct TelemetryMessage {
    /// Plant epoch: 0, 1, … one per plant process.
    epoch: u64,
    /// Tick index within the epoch.
    k: u64,
    /// Tick time k·T (s).
    t: f64,
    /// Sliding variable s = ė + k1·e (rad/s).
    #[schemars(required)]
    s: Option<f64>,
    /// The estimate f̂ (rad/s²).
    #[schemars(required)]
    f_hat: Option<f64>,
    /// The estimate ĝ (rad/(s²·N)).
    #[schemars(required)]
    g_hat: Option<f64>,
    /// The switching term ĥ (rad/s²).
    #[schemars(required)]
    h_hat: Option<f64>,
    /// The cart's target x3d (m); absent where no outer loop set one.
    #[serde(skip_serializing_if = "Option::is_none")]
    x3d: Option<f64>,
    /// The plant's true f (rad/s²).
    f: f64,
    /// The plant's true g (rad/(s²·N)).
    g: f64,
    /// Status bits of docs/wire.md, plant and controller OR-ed.
    flags: u32,
}

/// A value that JSON can hold: NaN (not sent, not set) is null.
fn finite(v: f64) -> Option<f64> {
    (!v.is_nan()).then_some(v)
}

/// The JSON schema (draft 2020-12) of one message type, derived from its fields.
fn schema_of<T: JsonSchema>() -> serde_json::Value {
    schemars::schema_for!(T).to_value()
}

/// The JSON schemas of the three channels, in [`TOPICS`] order: (schema name, schema).
pub fn schemas() -> [(&'static str, serde_json::Value); 3] {
    [
        ("afsmc.State", schema_of::<StateMessage>()),
        ("afsmc.Control", schema_of::<ControlMessage>()),
        ("afsmc.Telemetry", schema_of::<TelemetryMessage>()),
    ]
}

/// The schema of [`OPERATOR_TOPIC`]: (schema name, schema).
pub fn operator_schema() -> (&'static str, serde_json::Value) {
    ("afsmc.OperatorEvent", schema_of::<OperatorMessage>())
}

/// `/operator/events`: one change or command; k is the tick it took effect at.
#[derive(Debug, Serialize, JsonSchema)]
#[schemars(title = "afsmc.OperatorEvent")]
struct OperatorMessage {
    /// Plant epoch: 0, 1, … one per plant process.
    epoch: u64,
    /// The tick the change or command took effect at.
    k: u64,
    /// Tick time k·T (s).
    t: f64,
    /// set (a key changed), stop, estop or resume.
    kind: &'static str,
    /// The key changed, or the command's name.
    key: String,
    /// The key's value before (a set); null for a command.
    #[schemars(required)]
    old: Option<f64>,
    /// The key's value from this tick on (a set); null for a command.
    #[schemars(required)]
    new: Option<f64>,
    /// Who: "schedule" ([[schedule]] of the configuration) or "pid N (uid U)".
    by: String,
    /// The sender's process id; 0: the schedule.
    by_pid: u32,
    /// The sender's Unix user id.
    by_uid: u32,
    /// The command sent → the tick boundary it took effect at (ns); 0 when scheduled.
    latency_ns: u64,
}

/// Log times in ns since the run's start: t, carried on across plant epochs so they
/// never decrease.
#[derive(Clone, Debug, Default)]
struct LogClock {
    offset: u64,
    previous: Option<(u64, u64)>,
    /// Each epoch's offset, for the operator's events of that epoch.
    offsets: Vec<(u64, u64)>,
}

impl LogClock {
    fn next(&mut self, row: &Row, period_ns: u64) -> u64 {
        let t_ns = (row.t.max(0.0) * 1e9).round() as u64;
        if let Some((epoch, last)) = self.previous {
            if row.epoch != epoch || self.offset + t_ns < last {
                self.offset = (last + period_ns).saturating_sub(t_ns);
            }
        }
        match self.offsets.last_mut() {
            Some((epoch, offset)) if *epoch == row.epoch => *offset = self.offset,
            _ => self.offsets.push((row.epoch, self.offset)),
        }
        let at = self.offset + t_ns;
        self.previous = Some((row.epoch, at));
        at
    }

    /// The log time of tick time `t` of `epoch`: as its rows have, or (an epoch with no
    /// row yet) just after the last row.
    fn at(&self, epoch: u64, t: f64, period_ns: u64) -> u64 {
        let t_ns = (t.max(0.0) * 1e9).round() as u64;
        match self.offsets.iter().rev().find(|(e, _)| *e == epoch) {
            Some((_, offset)) => offset + t_ns,
            None => self.previous.map_or(t_ns, |(_, last)| last + period_ns),
        }
    }
}

#[cfg(test)]
fn log_times(rows: &[Row], period_ns: u64) -> Vec<u64> {
    let mut clock = LogClock::default();
    rows.iter().map(|r| clock.next(r, period_ns)).collect()
}

/// What was written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RecordingSummary {
    /// Messages per channel (every channel has one per row).
    pub messages_per_channel: u64,
}

/// The file under the MCAP writer: counts the bytes that reached it, and once `dead`
/// refuses every write, so that a writer dropped after a failure adds nothing.
struct Tracked {
    file: BufWriter<std::fs::File>,
    shared: Arc<TrackedState>,
}

/// What [`Tracked`] shares with its [`McapStream`] (the MCAP writer owns the file).
#[derive(Debug, Default)]
struct TrackedState {
    position: AtomicU64,
    dead: AtomicBool,
}

impl std::io::Write for Tracked {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.shared.dead.load(Ordering::Relaxed) {
            return Err(std::io::Error::other("the recording was stopped"));
        }
        let n = self.file.write(buf)?;
        self.shared.position.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        if self.shared.dead.load(Ordering::Relaxed) {
            return Err(std::io::Error::other("the recording was stopped"));
        }
        self.file.flush()
    }
}

impl std::io::Seek for Tracked {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        if self.shared.dead.load(Ordering::Relaxed) {
            return Err(std::io::Error::other("the recording was stopped"));
        }
        let at = self.file.seek(pos)?;
        self.shared.position.store(at, Ordering::Relaxed);
        Ok(at)
    }
}

/// `recording.mcap` written as the run goes: chunked (one chunk at least every
/// [`McapStream::flush`]), so a file cut anywhere — a killed launcher, a full disk —
/// reads back up to its last whole chunk.
pub struct McapStream {
    path: std::path::PathBuf,
    writer: Option<mcap::Writer<Tracked>>,
    shared: Arc<TrackedState>,
    channels: [u16; 3],
    /// The operator's channel, once its first event came.
    operator_channel: Option<u16>,
    operator_messages: u64,
    clock: LogClock,
    period_ns: u64,
    start_unix_ns: u64,
    buf: Vec<u8>,
    messages: u64,
    /// The file's length after the last successful flush: whole up to here.
    good_len: u64,
}

impl std::fmt::Debug for McapStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapStream")
            .field("path", &self.path)
            .field("messages", &self.messages)
            .field("good_len", &self.good_len)
            .finish_non_exhaustive()
    }
}

impl McapStream {
    /// Creates the file and writes the header, the schemas, the channels and the run's
    /// configuration as metadata. Log times are `start_unix_ns` + t (the wall clock of
    /// the run's start, so a viewer shows the date of the run).
    pub fn create(
        path: &Path,
        config: &Config,
        start_unix_ns: u64,
    ) -> Result<Self, RecordingError> {
        let mcap_err = |source| RecordingError::Mcap {
            path: path.display().to_string(),
            source,
        };
        let file = std::fs::File::create(path).map_err(|source| RecordingError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let shared = Arc::new(TrackedState::default());
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("afsmc ", env!("CARGO_PKG_VERSION")))
            .compression_threads(0)
            .create(Tracked {
                file: BufWriter::new(file),
                shared: Arc::clone(&shared),
            })
            .map_err(mcap_err)?;

        let mut channels = [0u16; 3];
        for (i, (name, schema)) in schemas().iter().enumerate() {
            let data = serde_json::to_vec(schema)?;
            let schema_id = writer
                .add_schema(name, "jsonschema", &data)
                .map_err(mcap_err)?;
            channels[i] = writer
                .add_channel(schema_id, TOPICS[i], "json", &BTreeMap::new())
                .map_err(mcap_err)?;
        }
        let metadata = mcap::records::Metadata {
            name: "afsmc-run".into(),
            metadata: BTreeMap::from([
                ("profile".to_string(), config.profile.clone()),
                (
                    "scenario".to_string(),
                    config.run.scenario.name().to_string(),
                ),
                (
                    "controller".to_string(),
                    config.controller.kind.name().to_string(),
                ),
                ("mode".to_string(), config.run.mode.name().to_string()),
                ("period_ns".to_string(), config.timing.period_ns.to_string()),
                ("start_unix_ns".to_string(), start_unix_ns.to_string()),
                ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
                ("config.toml".to_string(), config.to_toml()),
            ]),
        };
        writer.write_metadata(&metadata).map_err(mcap_err)?;
        let mut stream = Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            shared,
            channels,
            operator_channel: None,
            operator_messages: 0,
            clock: LogClock::default(),
            period_ns: config.timing.period_ns,
            start_unix_ns,
            buf: Vec::with_capacity(256),
            messages: 0,
            good_len: 0,
        };
        stream.flush()?;
        Ok(stream)
    }

    fn err(&self, source: mcap::McapError) -> RecordingError {
        RecordingError::Mcap {
            path: self.path.display().to_string(),
            source,
        }
    }

    /// Adds one row: a message on each channel.
    pub fn push(&mut self, row: &Row) -> Result<(), RecordingError> {
        let at = self
            .start_unix_ns
            .saturating_add(self.clock.next(row, self.period_ns));
        let c = row.controller;
        let messages: [&dyn erased::Json; 3] = [
            &StateMessage {
                epoch: row.epoch,
                k: row.k,
                t: row.t,
                x1: row.x1,
                x2: row.x2,
                xd: row.xd,
                e: row.e,
                x3: finite(row.x3),
                x4: finite(row.x4),
            },
            &ControlMessage {
                epoch: row.epoch,
                k: row.k,
                t: row.t,
                u: c.map(|c| c.u),
                u_applied: row.u_applied,
                answered: c.is_some(),
            },
            &TelemetryMessage {
                epoch: row.epoch,
                k: row.k,
                t: row.t,
                s: c.map(|c| c.s),
                f_hat: c.map(|c| c.f_hat),
                g_hat: c.map(|c| c.g_hat),
                h_hat: c.map(|c| c.h_hat),
                x3d: c.and_then(|c| finite(c.x3d)),
                f: row.f,
                g: row.g,
                flags: row.flags,
            },
        ];
        for (i, message) in messages.into_iter().enumerate() {
            self.buf.clear();
            message.write_json(&mut self.buf)?;
            // The sequence is k (an MCAP sequence is 32 bits: a 50-day run wraps).
            if !self.write_buf(self.channels[i], row.k as u32, at)? {
                return Ok(());
            }
        }
        self.messages += 1;
        Ok(())
    }

    /// Adds one operator event on [`OPERATOR_TOPIC`] (the channel is created with the
    /// first), at the log time of its tick. Its `epoch` is numbered as the rows'.
    pub fn push_operator(&mut self, event: &OperatorEvent) -> Result<(), RecordingError> {
        let Some(writer) = self.writer.as_mut() else {
            return Ok(());
        };
        let channel = match self.operator_channel {
            Some(c) => c,
            None => {
                let (name, schema) = operator_schema();
                let data = serde_json::to_vec(&schema)?;
                let added = writer.add_schema(name, "jsonschema", &data).and_then(|id| {
                    writer.add_channel(id, OPERATOR_TOPIC, "json", &BTreeMap::new())
                });
                match added {
                    Ok(c) => {
                        self.operator_channel = Some(c);
                        c
                    }
                    Err(e) => return Err(self.fail(e)),
                }
            }
        };
        let e = OperatorEntry::of(event);
        let message = OperatorMessage {
            epoch: e.epoch,
            k: e.tick,
            t: e.t_s,
            kind: e.kind,
            key: e.key,
            old: e.old,
            new: e.new,
            by: e.by,
            by_pid: e.by_pid,
            by_uid: e.by_uid,
            latency_ns: e.latency_ns,
        };
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, &message)?;
        let at = self
            .start_unix_ns
            .saturating_add(self.clock.at(e.epoch, e.t_s, self.period_ns));
        if !self.write_buf(channel, self.operator_messages as u32, at)? {
            return Ok(());
        }
        self.operator_messages += 1;
        Ok(())
    }

    /// Writes the message in `buf` on `channel_id`, logged and published at `at`; false
    /// when there is no writer any more (a failure closed it).
    fn write_buf(
        &mut self,
        channel_id: u16,
        sequence: u32,
        at: u64,
    ) -> Result<bool, RecordingError> {
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: at,
            publish_time: at,
        };
        let Some(writer) = self.writer.as_mut() else {
            return Ok(false);
        };
        if let Err(e) = writer.write_to_known_channel(&header, &self.buf) {
            return Err(self.fail(e));
        }
        Ok(true)
    }

    /// Messages written on [`OPERATOR_TOPIC`].
    pub fn operator_messages(&self) -> u64 {
        self.operator_messages
    }

    /// Ends the current chunk and hands everything to the file.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        let Some(writer) = self.writer.as_mut() else {
            return Ok(());
        };
        match writer.flush() {
            Ok(()) => {
                self.good_len = self.shared.position.load(Ordering::Relaxed);
                Ok(())
            }
            Err(e) => Err(self.fail(e)),
        }
    }

    /// After a failed write: stops the writer (it writes nothing more, not even on drop)
    /// and cuts the file back to the end of its last whole chunk.
    fn fail(&mut self, e: mcap::McapError) -> RecordingError {
        self.shared.dead.store(true, Ordering::Relaxed);
        drop(self.writer.take());
        if let Ok(file) = std::fs::OpenOptions::new().write(true).open(&self.path) {
            let _ = file.set_len(self.good_len);
        }
        self.err(e)
    }

    /// Writes the summary and the footer: the file is complete.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordingError> {
        let Some(mut writer) = self.writer.take() else {
            return Ok(RecordingSummary {
                messages_per_channel: self.messages,
            });
        };
        let finished = writer.finish().map(|_| ());
        if let Err(e) = finished {
            self.writer = Some(writer);
            return Err(self.fail(e));
        }
        let mut inner = writer.into_inner();
        inner
            .flush()
            .map_err(|e| self.err(mcap::McapError::Io(e)))?;
        Ok(RecordingSummary {
            messages_per_channel: self.messages,
        })
    }

    /// Messages written per channel.
    pub fn messages_per_channel(&self) -> u64 {
        self.messages
    }
}

/// The profile in the MCAP header.
pub const PROFILE: &str = "afsmc";

/// Writes `rows` as an MCAP file at `path`, with the run's configuration as metadata and
/// log times `start_unix_ns` + t.
pub fn write_mcap(
    path: &Path,
    config: &Config,
    rows: &[Row],
    start_unix_ns: u64,
) -> Result<RecordingSummary, RecordingError> {
    let mut stream = McapStream::create(path, config, start_unix_ns)?;
    for row in rows {
        stream.push(row)?;
    }
    stream.finish()
}

/// Serialising three different message types through one loop.
mod erased {
    pub trait Json {
        fn write_json(&self, out: &mut Vec<u8>) -> Result<(), serde_json::Error>;
    }
    impl<T: serde::Serialize> Json for T {
        fn write_json(&self, out: &mut Vec<u8>) -> Result<(), serde_json::Error> {
            serde_json::to_writer(out, self)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(epoch: u64, k: u64, t: f64) -> Row {
        Row {
            epoch,
            k,
            t,
            x1: 0.0,
            x2: 0.0,
            xd: 0.0,
            e: 0.0,
            controller: None,
            u_applied: 0.0,
            f: 0.0,
            g: 0.0,
            flags: 0,
            x3: f64::NAN,
            x4: f64::NAN,
        }
    }

    #[test]
    fn log_times_carry_on_across_a_plant_restart() {
        let rows = [
            row(0, 0, 0.0),
            row(0, 1, 0.001),
            row(0, 2, 0.002),
            row(1, 0, 0.0),
            row(1, 1, 0.001),
        ];
        let times = log_times(&rows, 1_000_000);
        assert_eq!(times, vec![0, 1_000_000, 2_000_000, 3_000_000, 4_000_000]);
    }

    #[test]
    fn operator_events_are_a_fourth_channel_at_the_time_of_their_tick() {
        use afsmc_common::operator::{EventKind, KEY_TEXT};
        let dir = std::env::temp_dir().join(format!("afsmc-mcap-operator-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("recording.mcap");
        let config = Config::default();
        let start = 1_765_864_800_000_000_000u64;
        let mut stream = McapStream::create(&path, &config, start).unwrap();
        let event = |epoch, tick: u64, kind: EventKind, key: &str, old, new| {
            OperatorEvent {
                epoch,
                tick,
                t_s: tick as f64 * 1e-3,
                old,
                new,
                latency_ns: 7,
                kind: kind as u32,
                by_pid: 99,
                by_uid: 1000,
                key_len: 0,
                key: [0; KEY_TEXT],
            }
            .with_key(key)
        };
        for k in 0..10 {
            stream.push(&row(0, k, k as f64 * 1e-3)).unwrap();
        }
        stream
            .push_operator(&event(0, 5, EventKind::Set, "controller.k1", 3.0, 4.0))
            .unwrap();
        // A plant restart: epoch 1's t starts again at 0, its log times carry on.
        for k in 0..3 {
            stream.push(&row(1, k, k as f64 * 1e-3)).unwrap();
        }
        stream.flush().unwrap();
        stream
            .push_operator(&event(1, 2, EventKind::Stop, "stop", f64::NAN, f64::NAN))
            .unwrap();
        assert_eq!(stream.operator_messages(), 2);
        stream.finish().unwrap();

        let bytes = std::fs::read(&path).unwrap();
        let ops: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .filter(|m| m.channel.topic == OPERATOR_TOPIC)
            .collect();
        assert_eq!(ops.len(), 2);
        let schema = ops[0].channel.schema.as_ref().unwrap();
        assert_eq!(schema.name, "afsmc.OperatorEvent");
        let set: serde_json::Value = serde_json::from_slice(&ops[0].data).unwrap();
        assert_eq!(set["k"], 5);
        assert_eq!(set["key"], "controller.k1");
        assert_eq!(set["old"], 3.0);
        assert_eq!(set["new"], 4.0);
        assert_eq!(set["by"], "pid 99 (uid 1000)");
        assert_eq!(ops[0].log_time, start + 5_000_000);
        assert_eq!((ops[0].sequence, ops[1].sequence), (0, 1));
        let stop: serde_json::Value = serde_json::from_slice(&ops[1].data).unwrap();
        assert_eq!(stop["kind"], "stop");
        assert_eq!(stop["old"], serde_json::Value::Null);
        // Epoch 1's tick 0 was logged at 10 ms (after epoch 0's tick 9), so tick 2 at 12 ms.
        assert_eq!(ops[1].log_time, start + 12_000_000);
        // Every field the schema names is in the message, and no other.
        let (_, schema) = operator_schema();
        let props = schema["properties"].as_object().unwrap();
        assert_eq!(props.len(), set.as_object().unwrap().len());
        assert!(props.keys().all(|k| set.get(k).is_some()), "{set}");
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().channel_count, 4);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Every field is required but the cart's, which a message leaves out where there is
    /// no cart or no target.
    #[test]
    fn schemas_require_every_field_they_describe() {
        const CART: [&str; 3] = ["x3", "x4", "x3d"];
        for (name, schema) in schemas() {
            let props = schema["properties"].as_object().unwrap();
            let required = schema["required"].as_array().unwrap();
            let optional = props.keys().filter(|k| CART.contains(&k.as_str())).count();
            assert_eq!(props.len(), required.len() + optional, "{name}");
            assert!(
                required
                    .iter()
                    .all(|r| !CART.contains(&r.as_str().unwrap())),
                "{name}"
            );
        }
    }
}
