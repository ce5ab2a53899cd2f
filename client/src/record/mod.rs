//! MCAP recording of a running system, for Foxglove (feature `mcap`).
//!
//! The recorder is one more consumer of the bus: it subscribes to sensor
//! frames, `{ns}/detections`, `{ns}/advisory` and the sensor status topics
//! exactly as any other process does, and nothing it does reaches back into
//! the system. Frame services run with safe overflow, so a slow recorder
//! loses frames (counted as `missed`, from gaps in sequence numbers) but never
//! stalls a driver; and it takes a frame subscriber slot only if one stays
//! free for the service (or the service is already subscribed).
//!
//! Two threads: the bus thread (iceoryx2 ports are `!Send`) waits on one
//! WaitSet for every topic, copies what arrives out of shared memory and hands
//! it to the writer thread through a bounded queue; when the queue, or the
//! share of it frames may take (a few frames, a byte budget), is full the
//! item is dropped and counted, never waited for. Frames are dropped first: the small
//! messages (detections, advisory, status) have room long after images stop
//! fitting. The writer thread encodes (JPEG or PNG for images, JSON for everything)
//! and writes the MCAP file (see `sink`). However the recording ends
//! (`stop` flag, `duration`, a bus error), the file is finished: summary,
//! chunk indexes, footer.
//!
//! ```no_run
//! use ecofusion_client::Transport;
//! use ecofusion_client::record::{RecordConfig, record};
//! use std::sync::atomic::AtomicBool;
//! let mut cfg = RecordConfig::new("drive.mcap");
//! cfg.duration = Some(std::time::Duration::from_secs(5));
//! let report = record(&Transport::from_env(None), &cfg, &AtomicBool::new(false))?;
//! println!("{}", report.to_json());
//! # Ok::<(), ecofusion_client::record::RecordError>(())
//! ```

pub mod foxglove;
mod sink;

use crate::channels::{self, FRAME_MAX_SUBSCRIBERS};
use crate::transport::Ipc;
use crate::{
    AdvisorySubscriber, ClientError, DetectionSubscriber, FrameSubscriber, StatusSubscriber, TraceSubscriber, Transport,
};
use ecofusion_types::trace::TraceFrame;
use ecofusion_types::wire::NO_FRAME;
use ecofusion_types::{ClockGatingAdvisory, DetectionFrame, Encoding, FrameHeader, Sensor, SensorStatus};
use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::service::port_factory::PortFactory as _;
use serde_json::{Value, json};
use sink::{ChannelSpec, Sink};
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::time::{Duration, Instant};

/// What went wrong recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Opening or reading a bus service failed.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The output file could not be created.
    #[error("cannot create {path}: {source}")]
    Io {
        /// The output path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Writing the MCAP file failed.
    #[error("mcap: {0}")]
    Mcap(String),
    /// A frame whose header does not describe its payload (skipped and counted).
    #[error("bad frame: {0}")]
    BadFrame(String),
    /// Encoding a message (PNG, JSON) failed.
    #[error("encode: {0}")]
    Encode(String),
    /// A WaitSet operation or the writer thread failed.
    #[error("recorder: {0}")]
    Internal(String),
}

/// What a recording may hold; `--topics` names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RecordTopic {
    /// Left camera images (`/camera_left/image`).
    CameraLeft,
    /// Right camera images (`/camera_right/image`); the annotations belong to these.
    CameraRight,
    /// Radar images (`/radar/image`).
    Radar,
    /// Lidar point clouds (`/lidar/points`): 20 bytes per point (up to
    /// 2.6 MB a frame), a third more as base64 in JSON, before compression.
    Lidar,
    /// `{ns}/detections`: boxes as `/camera_right/detections` annotations and `/ecofusion/decision`.
    Detections,
    /// `{ns}/trace`: each cycle's stages and decision (`/ecofusion/trace`).
    Trace,
    /// `{ns}/advisory` (`/ecofusion/advisory`).
    Advisory,
    /// Every sensor's status (`/sensor/<s>/status`).
    Status,
}

impl RecordTopic {
    /// Every topic.
    pub const ALL: [RecordTopic; 8] = [
        RecordTopic::CameraLeft,
        RecordTopic::CameraRight,
        RecordTopic::Radar,
        RecordTopic::Lidar,
        RecordTopic::Detections,
        RecordTopic::Trace,
        RecordTopic::Advisory,
        RecordTopic::Status,
    ];
    /// What is recorded unless `--topics` says otherwise (no left camera, no lidar:
    /// they would multiply the file size; name them to add them).
    pub const DEFAULT: [RecordTopic; 6] = [
        RecordTopic::CameraRight,
        RecordTopic::Radar,
        RecordTopic::Detections,
        RecordTopic::Trace,
        RecordTopic::Advisory,
        RecordTopic::Status,
    ];

    /// The `--topics` name.
    pub const fn name(self) -> &'static str {
        match self {
            RecordTopic::CameraLeft => "camera_left",
            RecordTopic::CameraRight => "camera_right",
            RecordTopic::Radar => "radar",
            RecordTopic::Lidar => "lidar",
            RecordTopic::Detections => "detections",
            RecordTopic::Trace => "trace",
            RecordTopic::Advisory => "advisory",
            RecordTopic::Status => "status",
        }
    }

    /// The sensor whose frames this topic records, if it is a frame topic.
    pub const fn sensor(self) -> Option<Sensor> {
        match self {
            RecordTopic::CameraLeft => Some(Sensor::CameraLeft),
            RecordTopic::CameraRight => Some(Sensor::CameraRight),
            RecordTopic::Radar => Some(Sensor::Radar),
            RecordTopic::Lidar => Some(Sensor::Lidar),
            _ => None,
        }
    }
}

impl std::str::FromStr for RecordTopic {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        RecordTopic::ALL.into_iter().find(|t| t.name() == s).ok_or_else(|| {
            let all: Vec<_> = RecordTopic::ALL.iter().map(|t| t.name()).collect();
            format!("unknown topic `{s}` (expected one of {})", all.join(", "))
        })
    }
}

/// MCAP topic of a sensor's frames.
pub fn frame_topic(sensor: Sensor) -> String {
    match sensor {
        Sensor::Lidar => "/lidar/points".into(),
        s => format!("/{}/image", s.name()),
    }
}
/// MCAP topic of the fused boxes (annotations of `/camera_right/image`).
pub const ANNOTATIONS_TOPIC: &str = "/camera_right/detections";
/// MCAP topic of the per-cycle decisions.
pub const DECISION_TOPIC: &str = "/ecofusion/decision";
/// MCAP topic of the advisory.
pub const ADVISORY_TOPIC: &str = "/ecofusion/advisory";
/// MCAP topic of the per-cycle traces.
pub const TRACE_TOPIC: &str = "/ecofusion/trace";
/// MCAP topic of a sensor's status.
pub fn status_topic(sensor: Sensor) -> String {
    format!("/sensor/{}/status", sensor.name())
}

/// How to record.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    /// The MCAP file to write (replaced if it exists).
    pub out: PathBuf,
    /// What to record.
    pub topics: Vec<RecordTopic>,
    /// Stop after this long (else only on the stop flag).
    pub duration: Option<Duration>,
    /// Record every N-th image of each camera and the radar (1: all).
    pub image_every: u32,
    /// How images are compressed (default JPEG at quality 80).
    pub image_format: foxglove::ImageFormat,
    /// Items the writer thread may have queued before new ones are dropped.
    pub queue: usize,
    /// Frames the writer thread may have queued before new frames are dropped.
    pub queue_frames: usize,
    /// Bytes of frames the writer thread may have queued before new frames are dropped.
    pub queue_frame_bytes: usize,
    /// zstd chunk compression.
    pub compress: bool,
    /// Finish the current chunk at least this often (bounds what `kill -9` loses).
    pub flush_every: Duration,
    /// The iceoryx2 node name of the recorder.
    pub node_name: String,
    /// The node name of the service, whose frame subscription the recorder
    /// may join as the last slot (otherwise it keeps that slot free).
    pub service_node_name: String,
}

impl RecordConfig {
    /// The defaults, writing to `out`.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        Self {
            out: out.into(),
            topics: RecordTopic::DEFAULT.to_vec(),
            duration: None,
            image_every: 1,
            image_format: foxglove::ImageFormat::Jpeg(80),
            queue: 1024,
            queue_frames: 8,
            queue_frame_bytes: 16 << 20,
            compress: true,
            flush_every: Duration::from_secs(1),
            node_name: "ecofusion-record".into(),
            service_node_name: "ecofusion-service".into(),
        }
    }

    fn has(&self, t: RecordTopic) -> bool {
        self.topics.contains(&t)
    }
}

/// Per-topic counters of a recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TopicStats {
    /// Messages taken off the bus.
    pub received: u64,
    /// Messages written to the file.
    pub written: u64,
    /// Dropped because the writer was behind (queue full).
    pub dropped: u64,
    /// Frames never seen: gaps in the driver's sequence numbers (overwritten
    /// in shared memory before the recorder took them).
    pub missed: u64,
    /// Frames skipped by `image_every`.
    pub decimated: u64,
    /// Frames whose header did not describe their payload.
    pub malformed: u64,
    /// Bytes of message data written (before chunk compression).
    pub bytes: u64,
    /// Time spent encoding (PNG, base64, JSON), milliseconds.
    pub encode_ms: f64,
}

/// What a recording did.
#[derive(Debug, Clone, Default)]
pub struct RecordReport {
    /// The file written.
    pub out: PathBuf,
    /// Wall time recorded, seconds.
    pub seconds: f64,
    /// Messages in the file.
    pub messages: u64,
    /// File size, bytes.
    pub file_bytes: u64,
    /// Counters by MCAP topic.
    pub topics: BTreeMap<String, TopicStats>,
    /// Frame topics not recorded because no subscriber slot was free for the
    /// recorder (the last one is kept for the service), with the reason.
    pub skipped: BTreeMap<String, String>,
}

impl RecordReport {
    /// The report as one JSON object.
    pub fn to_json(&self) -> Value {
        let topics: serde_json::Map<String, Value> = self
            .topics
            .iter()
            .map(|(k, s)| {
                let avg = if s.written > 0 { s.encode_ms / s.written as f64 } else { 0.0 };
                (
                    k.clone(),
                    json!({
                        "received": s.received, "written": s.written, "dropped": s.dropped, "missed": s.missed,
                        "decimated": s.decimated, "malformed": s.malformed, "bytes": s.bytes,
                        "encode_ms_mean": (avg * 1000.0).round() / 1000.0,
                    }),
                )
            })
            .collect();
        json!({
            "out": self.out.display().to_string(),
            "seconds": (self.seconds * 1000.0).round() / 1000.0,
            "messages": self.messages,
            "file_bytes": self.file_bytes,
            "bytes_per_second": if self.seconds > 0.0 { (self.file_bytes as f64 / self.seconds).round() } else { 0.0 },
            "topics": topics,
            "skipped": self.skipped,
        })
    }
}

/// Frames handed to the writer and not yet written: how many, how many bytes.
#[derive(Debug, Default)]
struct Backlog {
    frames: AtomicUsize,
    bytes: AtomicUsize,
}

impl Backlog {
    fn add(&self, len: usize) {
        self.frames.fetch_add(1, Ordering::Relaxed);
        self.bytes.fetch_add(len, Ordering::Relaxed);
    }
    fn sub(&self, len: usize) {
        self.frames.fetch_sub(1, Ordering::Relaxed);
        self.bytes.fetch_sub(len, Ordering::Relaxed);
    }
}

/// The bus side's counters by topic, and the frame topics it skipped with why.
type BusStats = (BTreeMap<String, TopicStats>, BTreeMap<String, String>);

/// What the bus thread hands to the writer thread.
enum Item {
    Frame {
        sensor: Sensor,
        header: FrameHeader,
        data: Vec<u8>,
    },
    Detections(Box<DetectionFrame>),
    Trace(Box<TraceFrame>),
    Advisory(ClockGatingAdvisory),
    Status(SensorStatus),
    /// Counters of the bus side, written as the file's `ecofusion.recorder` metadata.
    Done(BusStats),
}

enum Source {
    Frames { sensor: Sensor, sub: FrameSubscriber },
    Detections(DetectionSubscriber),
    Trace(TraceSubscriber),
    Advisory(AdvisorySubscriber),
    Status(Sensor, StatusSubscriber),
}

impl Source {
    fn listener(&self) -> &Listener<Ipc> {
        match self {
            Source::Frames { sub, .. } => sub.listener(),
            Source::Detections(s) => s.listener(),
            Source::Trace(s) => s.listener(),
            Source::Advisory(s) => s.listener(),
            Source::Status(_, s) => s.listener(),
        }
    }
}

/// Whether the recorder may subscribe to `sensor`'s frames: `Ok(())` if a
/// slot stays free afterwards or the service already holds its own; else the
/// reason it keeps off.
fn frame_slot(node: &Node<Ipc>, transport: &Transport, sensor: Sensor, service_node: &str) -> Result<(), String> {
    let names = transport.names();
    let svc = channels::open_frames(node, &names.frames(sensor)).map_err(|e| e.to_string())?;
    let cfg = svc.dynamic_config();
    let n = cfg.number_of_subscribers();
    if n + 1 < FRAME_MAX_SUBSCRIBERS {
        return Ok(());
    }
    if n + 1 == FRAME_MAX_SUBSCRIBERS {
        let mut ids = Vec::new();
        cfg.list_subscribers(|d| {
            ids.push(d.node_id);
            CallbackProgression::Continue
        });
        let icfg = transport.iceoryx_config().map_err(|e| e.to_string())?;
        let mut service_subscribed = false;
        let _ = Node::<Ipc>::list(&icfg, |state| {
            if let NodeState::Alive(v) = &state
                && ids.contains(v.id())
                && v.details().as_ref().is_some_and(|d| d.name().as_str() == service_node)
            {
                service_subscribed = true;
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        if service_subscribed {
            return Ok(());
        }
        return Err(format!(
            "{n} of {FRAME_MAX_SUBSCRIBERS} subscriber slots taken and the service is not among them: the last one is left for it"
        ));
    }
    Err(format!("all {FRAME_MAX_SUBSCRIBERS} subscriber slots taken"))
}

fn specs(cfg: &RecordConfig) -> Vec<ChannelSpec> {
    let meta = |pairs: &[(&str, &str)]| -> BTreeMap<String, String> {
        pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
    };
    let mut v = Vec::new();
    for t in &cfg.topics {
        match *t {
            RecordTopic::Detections => {
                v.push(ChannelSpec {
                    topic: ANNOTATIONS_TOPIC.into(),
                    schema: foxglove::IMAGE_ANNOTATIONS,
                    metadata: meta(&[("frame_id", "camera_right"), ("image_topic", "/camera_right/image")]),
                });
                v.push(ChannelSpec { topic: DECISION_TOPIC.into(), schema: foxglove::DECISION, metadata: meta(&[]) });
            }
            RecordTopic::Trace => {
                v.push(ChannelSpec { topic: TRACE_TOPIC.into(), schema: foxglove::TRACE, metadata: meta(&[]) })
            }
            RecordTopic::Advisory => {
                v.push(ChannelSpec { topic: ADVISORY_TOPIC.into(), schema: foxglove::ADVISORY, metadata: meta(&[]) })
            }
            RecordTopic::Status => {
                for s in Sensor::ALL {
                    v.push(ChannelSpec {
                        topic: status_topic(s),
                        schema: foxglove::SENSOR_STATUS,
                        metadata: meta(&[("sensor", s.name())]),
                    });
                }
            }
            t => {
                let s = t.sensor().expect("frame topics name a sensor");
                let schema = if s == Sensor::Lidar { foxglove::POINT_CLOUD } else { foxglove::COMPRESSED_IMAGE };
                v.push(ChannelSpec {
                    topic: frame_topic(s),
                    schema,
                    metadata: meta(&[("frame_id", foxglove::frame_id(s)), ("sensor", s.name())]),
                });
            }
        }
    }
    v.dedup_by(|a, b| a.topic == b.topic);
    v
}

/// Records the system of `transport` into `cfg.out` until `stop` is set or
/// `cfg.duration` has passed, then finishes the file. Returns the counters.
pub fn record(transport: &Transport, cfg: &RecordConfig, stop: &AtomicBool) -> Result<RecordReport, RecordError> {
    let _span = tracing::info_span!("record", out = %cfg.out.display(), ns = transport.namespace()).entered();
    let mut cfg = cfg.clone();
    cfg.topics.sort();
    cfg.topics.dedup();
    cfg.image_every = cfg.image_every.max(1);
    let node = transport.node(&cfg.node_name)?;
    let names = transport.names();
    let mut sources = Vec::new();
    let mut skipped = BTreeMap::new();
    for t in &cfg.topics {
        if let Some(s) = t.sensor() {
            match frame_slot(&node, transport, s, &cfg.service_node_name) {
                Ok(()) => match FrameSubscriber::new(&node, &names.frames(s), &names.frame_events(s)) {
                    Ok(sub) => sources.push(Source::Frames { sensor: s, sub }),
                    Err(e) => {
                        tracing::warn!(sensor = s.name(), "not recording frames: {e}");
                        skipped.insert(frame_topic(s), e.to_string());
                    }
                },
                Err(why) => {
                    tracing::warn!(sensor = s.name(), "not recording frames: {why}");
                    skipped.insert(frame_topic(s), why);
                }
            }
        }
    }
    // Messages after frames: draining in this order keeps a detection behind
    // the camera frame it was computed from.
    if cfg.has(RecordTopic::Detections) {
        sources.push(Source::Detections(DetectionSubscriber::new(&node, &names, None)?));
    }
    if cfg.has(RecordTopic::Trace) {
        sources.push(Source::Trace(TraceSubscriber::new(&node, &names, None)?));
    }
    if cfg.has(RecordTopic::Advisory) {
        sources.push(Source::Advisory(AdvisorySubscriber::new(&node, &names, None)?));
    }
    if cfg.has(RecordTopic::Status) {
        for s in Sensor::ALL {
            sources.push(Source::Status(s, StatusSubscriber::new(&node, &names, Some(s))?));
        }
    }
    let recorded_specs: Vec<ChannelSpec> =
        specs(&cfg).into_iter().filter(|c| !skipped.contains_key(&c.topic)).collect();
    let sink = Sink::create(&cfg.out, &recorded_specs, cfg.compress)?;
    let (tx, rx) = mpsc::sync_channel::<Item>(cfg.queue.max(1));
    let backlog = Arc::new(Backlog::default());
    let writer = {
        let backlog = backlog.clone();
        let flush_every = cfg.flush_every;
        let format = cfg.image_format;
        std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || write_loop(sink, rx, &backlog, flush_every, format))
            .map_err(|e| RecordError::Internal(format!("spawn writer thread: {e}")))?
    };
    tracing::info!(topics = ?cfg.topics.iter().map(|t| t.name()).collect::<Vec<_>>(), "recording");
    let started = Instant::now();
    let mut stats: BTreeMap<String, TopicStats> =
        recorded_specs.iter().map(|c| (c.topic.clone(), TopicStats::default())).collect();
    let bus = bus_loop(&cfg, &sources, &tx, &backlog, &mut stats, stop, started);
    let seconds = started.elapsed().as_secs_f64();
    // Always hand the writer its end, whatever the bus side did.
    let _ = tx.send(Item::Done((stats, skipped.clone())));
    drop(tx);
    let written = writer.join().map_err(|_| RecordError::Internal("writer thread panicked".into()))?;
    let (messages, topics) = written?;
    bus?;
    let file_bytes = std::fs::metadata(&cfg.out).map(|m| m.len()).unwrap_or(0);
    tracing::info!(messages, file_bytes, seconds, "recording finished");
    Ok(RecordReport { out: cfg.out.clone(), seconds, messages, file_bytes, topics, skipped })
}

fn bus_loop(
    cfg: &RecordConfig,
    sources: &[Source],
    tx: &SyncSender<Item>,
    backlog: &Backlog,
    stats: &mut BTreeMap<String, TopicStats>,
    stop: &AtomicBool,
    started: Instant,
) -> Result<(), RecordError> {
    let ws = crate::transport::waitset()?;
    let mut guards = Vec::new();
    for s in sources {
        guards.push(ws.attach_notification(s.listener()).map_err(|e| RecordError::Internal(format!("attach: {e:?}")))?);
    }
    // Frame sources carry mutable bookkeeping: keep it beside them.
    let mut frame_state: Vec<(Option<u64>, u64)> = sources.iter().map(|_| (None, 0)).collect();
    loop {
        for (i, src) in sources.iter().enumerate() {
            if !drain(cfg, src, &mut frame_state[i], tx, backlog, stats)? {
                return Err(RecordError::Internal("the writer thread stopped".into()));
            }
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        let mut wait = Duration::from_millis(100);
        if let Some(d) = cfg.duration {
            let left = d.saturating_sub(started.elapsed());
            if left.is_zero() {
                return Ok(());
            }
            wait = wait.min(left);
        }
        ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, wait)
            .map_err(|e| RecordError::Internal(format!("wait: {e:?}")))?;
    }
}

/// Offers `item` to the writer without blocking; `Ok(false)` once the writer is gone.
fn offer(tx: &SyncSender<Item>, item: Item, st: &mut TopicStats) -> Result<bool, RecordError> {
    match tx.try_send(item) {
        Ok(()) => Ok(true),
        Err(TrySendError::Full(_)) => {
            st.dropped += 1;
            Ok(true)
        }
        Err(TrySendError::Disconnected(_)) => Ok(false),
    }
}

fn stat<'a>(stats: &'a mut BTreeMap<String, TopicStats>, topic: &str) -> &'a mut TopicStats {
    stats.entry(topic.to_owned()).or_default()
}

/// Takes everything queued on `src`; `Ok(false)` once the writer is gone.
fn drain(
    cfg: &RecordConfig,
    src: &Source,
    frame_state: &mut (Option<u64>, u64),
    tx: &SyncSender<Item>,
    backlog: &Backlog,
    stats: &mut BTreeMap<String, TopicStats>,
) -> Result<bool, RecordError> {
    match src {
        Source::Frames { sensor, sub, .. } => {
            let topic = frame_topic(*sensor);
            sub.drain_events()?;
            while let Some(sample) = sub.receive()? {
                let st = stat(stats, &topic);
                st.received += 1;
                let h = *sample.user_header();
                let (last_seq, seen) = frame_state;
                // A restarted driver counts from 1 again: only forward gaps are misses.
                if let Some(last) = *last_seq
                    && h.sequence > last.saturating_add(1)
                {
                    st.missed += h.sequence - last - 1;
                }
                *last_seq = Some(h.sequence);
                *seen += 1;
                let payload = sample.payload();
                let valid = h.sensor().ok() == Some(*sensor)
                    && h.expected_payload_len() == Some(payload.len())
                    && match h.encoding() {
                        Ok(Encoding::PointsXyzir) => *sensor == Sensor::Lidar,
                        Ok(_) => *sensor != Sensor::Lidar && h.width > 0 && h.height > 0,
                        Err(_) => false,
                    };
                if !valid {
                    st.malformed += 1;
                    continue;
                }
                if *sensor != Sensor::Lidar && (*seen - 1) % cfg.image_every as u64 != 0 {
                    st.decimated += 1;
                    continue;
                }
                let len = payload.len();
                if backlog.frames.load(Ordering::Relaxed) >= cfg.queue_frames
                    || backlog.bytes.load(Ordering::Relaxed) + len > cfg.queue_frame_bytes
                {
                    st.dropped += 1;
                    continue;
                }
                let data = payload.to_vec();
                drop(sample);
                backlog.add(len);
                let before = st.dropped;
                if !offer(tx, Item::Frame { sensor: *sensor, header: h, data }, st)? {
                    return Ok(false);
                }
                if st.dropped != before {
                    backlog.sub(len);
                }
            }
        }
        Source::Detections(sub) => {
            sub.drain_events()?;
            while let Some(f) = sub.try_receive()? {
                for topic in [ANNOTATIONS_TOPIC, DECISION_TOPIC] {
                    stat(stats, topic).received += 1;
                }
                let st = stat(stats, DECISION_TOPIC);
                let before = st.dropped;
                if !offer(tx, Item::Detections(Box::new(f)), st)? {
                    return Ok(false);
                }
                let dropped = st.dropped - before;
                stat(stats, ANNOTATIONS_TOPIC).dropped += dropped;
            }
        }
        Source::Trace(sub) => {
            sub.drain_events()?;
            while let Some(t) = sub.try_receive()? {
                let st = stat(stats, TRACE_TOPIC);
                st.received += 1;
                if !offer(tx, Item::Trace(Box::new(t)), st)? {
                    return Ok(false);
                }
            }
        }
        Source::Advisory(sub) => {
            sub.drain_events()?;
            while let Some(a) = sub.try_receive()? {
                let st = stat(stats, ADVISORY_TOPIC);
                st.received += 1;
                if !offer(tx, Item::Advisory(a), st)? {
                    return Ok(false);
                }
            }
        }
        Source::Status(sensor, sub) => {
            sub.drain_events()?;
            while let Some(s) = sub.try_receive()? {
                let st = stat(stats, &status_topic(*sensor));
                st.received += 1;
                if !offer(tx, Item::Status(s), st)? {
                    return Ok(false);
                }
            }
        }
    }
    Ok(true)
}

/// Capture times of the right camera's images written, newest last, to stamp
/// annotations with the image they belong to.
#[derive(Debug, Default)]
struct RecentImages(VecDeque<u64>);

impl RecentImages {
    const KEEP: usize = 64;

    fn push(&mut self, t: u64) {
        if self.0.len() == Self::KEEP {
            self.0.pop_front();
        }
        self.0.push_back(t);
    }

    /// The timestamp the annotations of a detection frame get: the capture
    /// time of the right-camera frame the service used if that image is in
    /// the file; else the newest image in the file (the boxes are in that
    /// camera's pixels whichever branches ran); else the capture time used,
    /// or the publish time when no camera frame was used.
    fn stamp(&self, used: u64, publish: u64) -> u64 {
        if used != NO_FRAME && self.0.contains(&used) {
            return used;
        }
        match self.0.back() {
            Some(&t) => t,
            None if used != NO_FRAME => used,
            None => publish,
        }
    }
}

type WriterResult = Result<(u64, BTreeMap<String, TopicStats>), RecordError>;

fn write_loop(
    mut sink: Sink,
    rx: Receiver<Item>,
    backlog: &Backlog,
    flush_every: Duration,
    format: foxglove::ImageFormat,
) -> WriterResult {
    let mut w: BTreeMap<String, TopicStats> = BTreeMap::new();
    let mut images = RecentImages::default();
    let mut last_flush = Instant::now();
    let mut bus_stats = None;
    let result = (|| -> Result<(), RecordError> {
        loop {
            let item = match rx.recv_timeout(flush_every) {
                Ok(item) => item,
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    sink.flush()?;
                    last_flush = Instant::now();
                    continue;
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
            };
            write_item(&mut sink, item, format, &mut w, &mut images, backlog, &mut bus_stats)?;
            if last_flush.elapsed() >= flush_every {
                sink.flush()?;
                last_flush = Instant::now();
            }
        }
    })();
    // Merge the bus side's counters and write them into the file.
    let (mut stats, skipped) = bus_stats.unwrap_or_default();
    for (k, v) in &w {
        let s: &mut TopicStats = stats.entry(k.clone()).or_default();
        s.written = v.written;
        s.bytes = v.bytes;
        s.encode_ms = v.encode_ms;
        s.malformed += v.malformed;
    }
    let mut meta = BTreeMap::new();
    for (k, s) in &stats {
        meta.insert(
            k.clone(),
            format!(
                "received={} written={} dropped={} missed={} decimated={} malformed={}",
                s.received, s.written, s.dropped, s.missed, s.decimated, s.malformed
            ),
        );
    }
    for (k, why) in &skipped {
        meta.insert(k.clone(), format!("not recorded: {why}"));
    }
    let meta_result = sink.metadata("ecofusion.recorder", meta);
    // Finish even after an error: whatever was written stays readable.
    let finished = sink.finish();
    result?;
    meta_result?;
    Ok((finished?, stats))
}

fn write_item(
    sink: &mut Sink,
    item: Item,
    format: foxglove::ImageFormat,
    w: &mut BTreeMap<String, TopicStats>,
    images: &mut RecentImages,
    backlog: &Backlog,
    bus_stats: &mut Option<BusStats>,
) -> Result<(), RecordError> {
    let mut put = |sink: &mut Sink, topic: &str, log_time: u64, msg: Result<Value, RecordError>, t0: Instant| {
        let st = w.entry(topic.to_owned()).or_default();
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                tracing::debug!(topic, "skipped: {e}");
                st.malformed += 1;
                return Ok(false);
            }
        };
        let bytes = serde_json::to_vec(&msg).map_err(|e| RecordError::Encode(e.to_string()))?;
        st.encode_ms += t0.elapsed().as_secs_f64() * 1e3;
        sink.write(topic, log_time, &bytes)?;
        st.written += 1;
        st.bytes += bytes.len() as u64;
        Ok::<bool, RecordError>(true)
    };
    match item {
        Item::Frame { sensor, header, data } => {
            backlog.sub(data.len());
            let t0 = Instant::now();
            let topic = frame_topic(sensor);
            let fid = foxglove::frame_id(sensor);
            let msg = if sensor == Sensor::Lidar {
                foxglove::point_cloud(fid, &header, &data)
            } else {
                foxglove::encode_image(&header, &data, format)
                    .map(|img| foxglove::compressed_image(fid, header.capture_time_ns, format.name(), &img))
            };
            let wrote = put(sink, &topic, header.capture_time_ns, msg, t0)?;
            if wrote && sensor == Sensor::CameraRight {
                images.push(header.capture_time_ns);
            }
        }
        Item::Detections(f) => {
            let t0 = Instant::now();
            let stamp = images.stamp(f.capture_time_ns[Sensor::CameraRight.index()], f.publish_time_ns);
            put(sink, ANNOTATIONS_TOPIC, f.publish_time_ns, Ok(foxglove::image_annotations(&f, stamp)), t0)?;
            let t0 = Instant::now();
            put(sink, DECISION_TOPIC, f.publish_time_ns, Ok(foxglove::decision(&f)), t0)?;
        }
        Item::Trace(t) => {
            put(sink, TRACE_TOPIC, t.publish_time_ns, Ok(foxglove::trace(&t)), Instant::now())?;
        }
        Item::Advisory(a) => {
            put(sink, ADVISORY_TOPIC, a.issued_ns, Ok(foxglove::advisory(&a)), Instant::now())?;
        }
        Item::Status(s) => {
            let topic = match s.sensor() {
                Ok(sensor) => status_topic(sensor),
                Err(_) => return Ok(()),
            };
            put(sink, &topic, s.time_ns, Ok(foxglove::sensor_status(&s)), Instant::now())?;
        }
        Item::Done(b) => *bus_stats = Some(b),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_parse_and_map_to_channels() {
        assert_eq!("lidar".parse::<RecordTopic>(), Ok(RecordTopic::Lidar));
        assert!("nope".parse::<RecordTopic>().unwrap_err().contains("camera_right"));
        let mut cfg = RecordConfig::new("x.mcap");
        cfg.topics = RecordTopic::ALL.to_vec();
        let s = specs(&cfg);
        let topics: Vec<&str> = s.iter().map(|c| c.topic.as_str()).collect();
        assert!(topics.contains(&"/camera_right/image") && topics.contains(&"/lidar/points"));
        assert!(topics.contains(&ANNOTATIONS_TOPIC) && topics.contains(&"/sensor/radar/status"));
        assert!(topics.contains(&TRACE_TOPIC));
        // frames, detections (annotations and decision), trace, advisory, status
        assert_eq!(s.len(), 4 + 2 + 1 + 1 + 4);
        let ann = s.iter().find(|c| c.topic == ANNOTATIONS_TOPIC).unwrap();
        let img = s.iter().find(|c| c.topic == "/camera_right/image").unwrap();
        assert_eq!(ann.metadata["frame_id"], img.metadata["frame_id"]);
    }

    #[test]
    fn annotations_take_the_stamp_of_an_image_in_the_file() {
        let mut r = RecentImages::default();
        assert_eq!(r.stamp(NO_FRAME, 9), 9);
        assert_eq!(r.stamp(5, 9), 5);
        r.push(3);
        r.push(4);
        assert_eq!(r.stamp(3, 9), 3, "the image used is in the file");
        assert_eq!(r.stamp(5, 9), 4, "not in the file: the newest that is");
        assert_eq!(r.stamp(NO_FRAME, 9), 4);
        for t in 10..100 {
            r.push(t);
        }
        assert_eq!(r.0.len(), RecentImages::KEEP);
    }

    #[test]
    fn a_file_written_by_the_sink_reads_back_complete() {
        let path = std::env::temp_dir().join(format!("ecofusion-sink-{}.mcap", std::process::id()));
        let mut cfg = RecordConfig::new(&path);
        cfg.topics = RecordTopic::ALL.to_vec();
        let mut sink = Sink::create(&path, &specs(&cfg), true).unwrap();
        let h = FrameHeader::image(Sensor::CameraRight, 1, 1_000, 8, 4);
        let png = foxglove::encode_png(&h, &[9; 96]).unwrap();
        let img = serde_json::to_vec(&foxglove::compressed_image("camera_right", 1_000, "png", &png)).unwrap();
        sink.write("/camera_right/image", 1_000, &img).unwrap();
        sink.flush().unwrap();
        let f = DetectionFrame { publish_time_ns: 2_000, ..Default::default() };
        sink.write(DECISION_TOPIC, 2_000, &serde_json::to_vec(&foxglove::decision(&f)).unwrap()).unwrap();
        let t = TraceFrame { cycle: 1, publish_time_ns: 2_500, ..Default::default() };
        sink.write(TRACE_TOPIC, 2_500, &serde_json::to_vec(&foxglove::trace(&t)).unwrap()).unwrap();
        assert!(sink.write("/nope", 1, b"{}").is_err());
        sink.metadata("ecofusion.recorder", BTreeMap::from([("a".into(), "b".into())])).unwrap();
        assert_eq!(sink.finish().unwrap(), 3);
        let buf = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        let summary = mcap::Summary::read(&buf).unwrap().expect("summary");
        assert_eq!(summary.channels.len(), 12);
        assert_eq!(summary.chunk_indexes.len(), 2, "a flush finishes a chunk");
        assert!(summary.schemas.values().all(|s| s.encoding == "jsonschema"));
        assert_eq!(summary.metadata_indexes.len(), 1);
        let msgs: Vec<_> = mcap::MessageStream::new(&buf).unwrap().collect::<Result<_, _>>().unwrap();
        assert_eq!(msgs.len(), 3);
        assert_eq!(msgs[0].channel.schema.as_ref().unwrap().name, foxglove::COMPRESSED_IMAGE);
        assert_eq!(msgs[0].channel.message_encoding, "json");
        let v: Value = serde_json::from_slice(&msgs[1].data).unwrap();
        assert_eq!(v["timestamp"]["nsec"], 2_000);
        assert_eq!(msgs[2].channel.schema.as_ref().unwrap().name, foxglove::TRACE);
        let v: Value = serde_json::from_slice(&msgs[2].data).unwrap();
        assert_eq!(v["cycle"], 1);
    }
}
