//! Replay drivers: publish a RADIATE-layout sequence's frames of one sensor
//! at their recorded rate through a [`SensorPublisher`], honouring the
//! clock-gating advisory, or publish the sequence's scene kind as the
//! driving context.
//!
//! A gated sensor stops *measuring*: its frame periods pass without a frame
//! being decoded or published, its status says the motor still runs, and
//! the period is accounted at motor power only (docs/design.md §6). It measures
//! again at the first frame period after the advisory ungates it or its
//! lease runs out.
//!
//! A *muted* driver ([`replay_sensor_muted`], `ecofusion-driver` on SIGUSR1)
//! is the fault of a sensor that goes silent while its driver lives: it keeps
//! its schedule, its advisories and its status, but its frames are lost
//! (counted as `frames_muted`), as with a cable or a sensor that hangs.

use ecofusion_client::{ClientError, ContextPublisher, FrameLoan, SensorPublisher, Transport};
use ecofusion_radiate::{FrameShape, ReadError, Sequence};
use ecofusion_types::{DrivingContext, Sensor, monotonic_ns};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why a replay stopped.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The sequence or a frame could not be read.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The shared-memory bus failed.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The sequence holds no frame of the sensor.
    #[error("{}: no {sensor} frames (expected files in {}/)", dir.display(), sensor.radiate_folder())]
    NoFrames {
        /// The sequence folder.
        dir: PathBuf,
        /// The sensor.
        sensor: Sensor,
    },
    /// A speed that is not a positive finite number.
    #[error("--speed must be a positive number, got {0}")]
    BadSpeed(f64),
}

/// Settings of one sensor's replay.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// Which sensor's frames to publish.
    pub sensor: Sensor,
    /// The sequence folder.
    pub sequence: PathBuf,
    /// Playback speed (1.0 = recorded rate).
    pub speed: f64,
    /// Start again at the first frame after the last.
    pub looping: bool,
    /// Stop after this many frame periods (measured or gated).
    pub max_periods: Option<u64>,
    /// Namespace and iceoryx2 configuration.
    pub transport: Transport,
    /// Keep the driver's frame counts in this counter file (see
    /// [`ecofusion_client::CounterFile`]); they survive `kill -9`.
    pub counters: Option<PathBuf>,
}

/// What a replay did. Its JSON names the counts as the driver's
/// `SensorStatus` does (`frames_sent`, `frames_suppressed`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayReport {
    /// Frame periods passed.
    pub periods: u64,
    /// Frames published.
    #[serde(rename = "frames_sent")]
    pub sent: u64,
    /// Periods gated (nothing measured).
    #[serde(rename = "frames_suppressed")]
    pub suppressed: u64,
    /// Frames skipped because they did not decode or did not fit the
    /// sensor's geometry.
    pub skipped: u64,
    /// Sensor energy, joules.
    pub energy_j: f64,
    /// Times the replay fell more than a period behind and shifted its schedule.
    pub resyncs: u64,
    /// Frames measured while muted, and lost.
    #[serde(rename = "frames_muted", default)]
    pub muted: u64,
}

/// The line `ecofusion-driver --sensor` prints when its replay ends: the
/// sensor and its [`ReplayReport`], one JSON object.
///
/// ```
/// use ecofusion_drivers::replay::{DriverReport, ReplayReport};
/// use ecofusion_types::Sensor;
/// let r = DriverReport { sensor: Sensor::Lidar, replay: ReplayReport { periods: 40, sent: 30, suppressed: 10, ..Default::default() } };
/// let line = serde_json::to_string(&r).unwrap();
/// assert!(line.contains(r#""frames_sent":30"#));
/// assert_eq!(serde_json::from_str::<DriverReport>(&line).unwrap(), r);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DriverReport {
    /// The sensor replayed.
    pub sensor: Sensor,
    /// What the replay did.
    #[serde(flatten)]
    pub replay: ReplayReport,
}

/// The recorded time offsets of a sensor's frames from the first one,
/// scaled by `1 / speed`; the loop period is appended so a looping replay
/// keeps the cadence across the wrap.
fn schedule(times: &[u64], sensor: Sensor, speed: f64) -> (Vec<u64>, u64) {
    let t0 = times.first().copied().unwrap_or(0);
    let offs: Vec<u64> = times.iter().map(|t| (t.saturating_sub(t0) as f64 / speed) as u64).collect();
    // A frame period after the last frame before the first comes again.
    let gap = if times.len() >= 2 {
        times[times.len() - 1].saturating_sub(times[0]) / (times.len() as u64 - 1)
    } else {
        sensor.period_ns()
    };
    let span = offs.last().copied().unwrap_or(0) + (gap as f64 / speed) as u64;
    (offs, span.max(1))
}

/// Replays `cfg.sensor`'s frames until the sequence ends (or forever with
/// `looping`), `stop` is set, or `max_periods` passed.
pub fn replay_sensor(cfg: &ReplayConfig, stop: &AtomicBool) -> Result<ReplayReport, ReplayError> {
    replay_sensor_muted(cfg, stop, &AtomicBool::new(false))
}

/// [`replay_sensor`], losing every frame while `mute` is set.
pub fn replay_sensor_muted(
    cfg: &ReplayConfig,
    stop: &AtomicBool,
    mute: &AtomicBool,
) -> Result<ReplayReport, ReplayError> {
    if !(cfg.speed.is_finite() && cfg.speed > 0.0) {
        return Err(ReplayError::BadSpeed(cfg.speed));
    }
    let span = tracing::info_span!("replay", sensor = cfg.sensor.name(), seq = %cfg.sequence.display());
    let _enter = span.enter();
    let seq = Sequence::open(&cfg.sequence)?;
    let frames = seq.frames(cfg.sensor);
    if frames.is_empty() {
        return Err(ReplayError::NoFrames { dir: cfg.sequence.clone(), sensor: cfg.sensor });
    }
    let times: Vec<u64> = frames.iter().map(|f| f.timestamp_ns).collect();
    let (offsets, loop_span) = schedule(&times, cfg.sensor, cfg.speed);
    let mut publisher = SensorPublisher::new(&cfg.transport, cfg.sensor)?;
    if let Some(path) = &cfg.counters {
        publisher = publisher.with_counters(path)?;
    }
    let max_len = cfg.sensor.geometry().max_payload_bytes();
    // Lidar frames are CSV text: the point count is only known after
    // parsing, and a sample's length is fixed at loan, so points are parsed
    // here and copied once into an exactly sized sample. Images decode
    // straight into the sample.
    let mut scratch = if cfg.sensor == Sensor::Lidar { vec![0u8; max_len] } else { Vec::new() };
    let budget = if cfg.looping && cfg.sensor == Sensor::Lidar { POINT_CACHE_BYTES } else { 0 };
    let mut points = PointCache::new(frames.len(), budget);
    let mut report = ReplayReport::default();
    let mut start = Instant::now();
    let period = Duration::from_nanos((cfg.sensor.period_ns() as f64 / cfg.speed) as u64);
    tracing::info!(frames = frames.len(), speed = cfg.speed, looping = cfg.looping, "replay started");
    let mut k = 0usize;
    let mut lap = 0u64;
    loop {
        if stop.load(Ordering::Relaxed) || cfg.max_periods.is_some_and(|m| report.periods >= m) {
            break;
        }
        if k == frames.len() {
            if !cfg.looping {
                break;
            }
            k = 0;
            lap += 1;
        }
        let mut due = start + Duration::from_nanos(lap * loop_span + offsets[k]);
        // Fallen behind by more than a period (a slow decode, a stalled
        // machine): shift the schedule instead of bursting frames to catch up.
        let now = Instant::now();
        if now > due + period {
            start += now - due;
            due = now;
            report.resyncs += 1;
        }
        // Sleep until the frame time, waking for advisories (and to check `stop`).
        while !stop.load(Ordering::Relaxed) {
            let left = due.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            publisher.wait_advisory(left.min(Duration::from_millis(100)))?;
        }
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let frame = &frames[k];
        let measure = publisher.poll_advisory()?.measure();
        if measure && mute.load(Ordering::Relaxed) {
            report.muted += 1;
        } else if measure {
            match publish_frame(&seq, k, frame, &mut publisher, &mut scratch, &mut points, max_len) {
                Ok(true) => report.sent += 1,
                Ok(false) => {
                    report.skipped += 1;
                    publisher.record_skipped();
                }
                Err(ReplayError::Read(e)) => {
                    tracing::warn!("frame skipped: {e}");
                    report.skipped += 1;
                    publisher.record_skipped();
                }
                Err(e) => return Err(e),
            }
        } else {
            report.suppressed += 1;
        }
        publisher.finish_period(measure)?;
        report.periods += 1;
        k += 1;
    }
    let m = publisher.meter();
    report.energy_j = m.measuring_energy_j() + m.motor_energy_j();
    tracing::info!(sent = report.sent, suppressed = report.suppressed, energy_j = report.energy_j, "replay stopped");
    Ok(report)
}

/// Decodes `frame` (the `k`th of the sequence) into a loaned sample and
/// sends it. `Ok(false)` when the frame does not fit the sensor's declared
/// geometry (logged, not sent).
#[allow(clippy::too_many_arguments)]
fn publish_frame(
    seq: &Sequence,
    k: usize,
    frame: &ecofusion_radiate::FrameRef,
    publisher: &mut SensorPublisher,
    scratch: &mut [u8],
    points: &mut PointCache,
    max_len: usize,
) -> Result<bool, ReplayError> {
    if publisher.sensor() == Sensor::Lidar {
        if points.get(k).is_none() {
            let shape = seq.load_into(frame, scratch)?;
            let FrameShape::Points { count } = shape else {
                return Ok(false);
            };
            let bytes = &scratch[..shape.payload_len()];
            if !points.put(k, bytes, count) {
                return publish_points(publisher, frame, bytes, count);
            }
        }
        return match points.get(k) {
            Some((bytes, count)) => publish_points(publisher, frame, bytes, count),
            None => Ok(false),
        };
    }
    let mut loan = publisher.loan(max_len)?;
    let shape = seq.load_into(frame, loan.payload_mut())?;
    let FrameShape::Image { width, height, stride } = shape else {
        return Ok(false);
    };
    if shape.payload_len() != max_len {
        tracing::warn!(index = frame.index, width, height, "frame does not match the sensor's geometry; not sent");
        return Ok(false);
    }
    let h = loan.header_mut();
    h.width = width;
    h.height = height;
    h.stride = stride;
    let sent = stamp_and_send(loan, frame)?;
    publisher.record_delivery(sent.0, sent.1);
    Ok(true)
}

/// Sends `count` lidar points (`bytes`, already parsed) in an exactly sized sample.
fn publish_points(
    publisher: &mut SensorPublisher,
    frame: &ecofusion_radiate::FrameRef,
    bytes: &[u8],
    count: u32,
) -> Result<bool, ReplayError> {
    if count == 0 {
        tracing::warn!(index = frame.index, "empty lidar frame not sent");
        return Ok(false);
    }
    let mut loan = publisher.loan(bytes.len())?;
    loan.payload_mut().copy_from_slice(bytes);
    loan.header_mut().point_count = count;
    let sent = stamp_and_send(loan, frame)?;
    publisher.record_delivery(sent.0, sent.1);
    Ok(true)
}

/// Stamps `loan` with the recorded frame's time and index and sends it; returns what
/// [`FrameLoan::send_counted`] counts, for the publisher's delivery record.
fn stamp_and_send(mut loan: FrameLoan<'_>, frame: &ecofusion_radiate::FrameRef) -> Result<(u64, usize), ReplayError> {
    let h = loan.header_mut();
    h.source_time_ns = frame.timestamp_ns;
    h.source_index = frame.index;
    Ok(loan.send_counted()?)
}

/// How many bytes of parsed lidar frames a looping replay keeps (a 10 s
/// RADIATE sequence of 56 000-point frames is about 90 MB).
pub const POINT_CACHE_BYTES: usize = 256 << 20;

/// Parsed lidar frames kept for the next laps of a looping replay, up to a
/// byte budget. RADIATE lidar frames are CSV text: parsing a 56 000-point
/// frame costs about 20 ms of a core, more than every other driver's work
/// together, and a looping replay would pay it again every lap. What a
/// lidar sends is the same either way; only the driver's CPU differs.
#[derive(Debug)]
struct PointCache {
    frames: Vec<Option<(Vec<u8>, u32)>>,
    bytes: usize,
    budget: usize,
}

impl PointCache {
    fn new(frames: usize, budget: usize) -> Self {
        PointCache { frames: vec![None; if budget > 0 { frames } else { 0 }], bytes: 0, budget }
    }

    /// The parsed frame `k` and its point count, if kept.
    fn get(&self, k: usize) -> Option<(&[u8], u32)> {
        self.frames.get(k)?.as_ref().map(|(b, c)| (b.as_slice(), *c))
    }

    /// Keeps frame `k` if it fits the budget; whether it was kept.
    fn put(&mut self, k: usize, bytes: &[u8], count: u32) -> bool {
        if k >= self.frames.len() || self.bytes + bytes.len() > self.budget {
            return false;
        }
        self.bytes += bytes.len();
        self.frames[k] = Some((bytes.to_vec(), count));
        true
    }
}

/// Settings of the context driver.
#[derive(Debug, Clone)]
pub struct ContextConfig {
    /// The sequence folder (its `meta.json` names the scene kind).
    pub sequence: PathBuf,
    /// Republish this often (default 1 s) so a late subscriber gets it.
    pub period: Duration,
    /// Stop after this many publications.
    pub max_messages: Option<u64>,
    /// Namespace and iceoryx2 configuration.
    pub transport: Transport,
}

/// Publishes the sequence's scene kind as the driving context until `stop`.
/// Returns how many messages were published.
pub fn publish_context(cfg: &ContextConfig, stop: &AtomicBool) -> Result<u64, ReplayError> {
    let seq = Sequence::open(&cfg.sequence)?;
    let scene = seq.meta().scene;
    let node = cfg.transport.node("driver-context")?;
    let publisher = ContextPublisher::new(&node, &cfg.transport.names(), None)?;
    tracing::info!(scene = scene.name(), seq = %cfg.sequence.display(), "context driver up");
    let mut n = 0u64;
    while !stop.load(Ordering::Relaxed) && cfg.max_messages.is_none_or(|m| n < m) {
        n += 1;
        publisher.publish(&DrivingContext {
            sequence: n,
            time_ns: monotonic_ns(),
            scene: scene as u32,
            reserved: 0,
        })?;
        let until = Instant::now() + cfg.period;
        while !stop.load(Ordering::Relaxed) && Instant::now() < until {
            std::thread::sleep(until.saturating_duration_since(Instant::now()).min(Duration::from_millis(50)));
        }
    }
    Ok(n)
}

static MUTED: AtomicBool = AtomicBool::new(false);

extern "C" fn toggle_mute(_: libc::c_int) {
    // Async-signal-safe: one atomic operation.
    MUTED.fetch_xor(true, Ordering::Relaxed);
}

/// Installs a SIGUSR1 handler that toggles a process-wide mute flag, and
/// returns the flag (for [`replay_sensor_muted`]): how `cargo xtask soak`
/// silences a live driver.
pub fn mute_on_sigusr1() -> &'static AtomicBool {
    // SAFETY: the handler only flips an atomic (async-signal-safe); SIGUSR1
    // is not used otherwise in this process.
    unsafe {
        libc::signal(libc::SIGUSR1, toggle_mute as extern "C" fn(libc::c_int) as libc::sighandler_t);
    }
    &MUTED
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_point_cache_keeps_frames_within_its_budget() {
        let mut c = PointCache::new(3, 10);
        assert!(c.get(0).is_none());
        assert!(c.put(0, &[1, 2, 3, 4, 5, 6], 1));
        assert_eq!(c.get(0), Some((&[1u8, 2, 3, 4, 5, 6][..], 1)));
        assert!(!c.put(1, &[7; 5], 1), "6 + 5 bytes exceed the budget of 10");
        assert!(c.get(1).is_none());
        assert!(c.put(2, &[8; 4], 2));
        assert!(!c.put(3, &[9], 1), "no frame 3");
        let off = PointCache::new(3, 0);
        assert!(off.frames.is_empty() && off.get(0).is_none());
    }

    #[test]
    fn schedule_scales_and_wraps() {
        let t = [1_000_000_000, 1_250_000_000, 1_500_000_000];
        let (o, span) = schedule(&t, Sensor::Radar, 2.0);
        assert_eq!(o, vec![0, 125_000_000, 250_000_000]);
        assert_eq!(span, 375_000_000);
        let (o, span) = schedule(&[5], Sensor::Lidar, 1.0);
        assert_eq!(o, vec![0]);
        assert_eq!(span, 100_000_000);
    }
}
