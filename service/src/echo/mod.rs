//! `ecofusion echo`: prints each message of a topic as one JSON line, as
//! `ros2 topic echo` does, for people and scripts watching a running system.
//! A detection line is a type ([`line::DetectionLine`]) readers deserialise.

pub mod line;

use ecofusion_client::{
    AdvisorySubscriber, ClientError, ContextSubscriber, DetectionSubscriber, FrameSubscriber, Ipc, StatusSubscriber,
    TraceSubscriber, Transport,
};
use ecofusion_types::trace::TraceFrame;
use ecofusion_types::{
    ClockGatingAdvisory, DetectionFrame, DrivingContext, FrameHeader, Sensor, SensorSet, SensorStatus,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use serde_json::{Value, json};
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What to echo.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EchoTopic {
    /// `{ns}/detections`.
    Detections,
    /// `{ns}/trace`: each cycle's stages and decision.
    Trace,
    /// `{ns}/advisory`.
    Advisory,
    /// `{ns}/context`.
    Context,
    /// Every (or the chosen) sensor's status.
    Status,
    /// Every (or the chosen) sensor's frame headers.
    Frames,
}

impl std::str::FromStr for EchoTopic {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "detections" => EchoTopic::Detections,
            "trace" => EchoTopic::Trace,
            "advisory" => EchoTopic::Advisory,
            "context" => EchoTopic::Context,
            "status" => EchoTopic::Status,
            "frames" => EchoTopic::Frames,
            _ => {
                return Err(format!(
                    "unknown topic `{s}` (expected detections, trace, advisory, context, status, frames)"
                ));
            }
        })
    }
}

/// Limits of an echo run.
#[derive(Debug, Clone, Copy, Default)]
pub struct EchoLimits {
    /// Stop after this many messages.
    pub count: Option<u64>,
    /// Stop after this long.
    pub duration: Option<Duration>,
}

/// Why echo stopped early.
#[derive(Debug, thiserror::Error)]
pub enum EchoError {
    /// Opening or reading a service failed.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// Writing the output failed (e.g. a closed pipe).
    #[error("writing output: {0}")]
    Io(#[from] std::io::Error),
    /// A WaitSet operation failed.
    #[error("waitset: {0}")]
    WaitSet(String),
}

enum Source {
    Detections(DetectionSubscriber),
    Trace(TraceSubscriber),
    Advisory(AdvisorySubscriber),
    Context(ContextSubscriber),
    Status(StatusSubscriber),
    Frames(Sensor, FrameSubscriber),
}

impl Source {
    fn listener(&self) -> &Listener<Ipc> {
        match self {
            Source::Detections(s) => s.listener(),
            Source::Trace(s) => s.listener(),
            Source::Advisory(s) => s.listener(),
            Source::Context(s) => s.listener(),
            Source::Status(s) => s.listener(),
            Source::Frames(_, s) => s.listener(),
        }
    }

    /// Writes every queued message; returns how many.
    fn drain(&self, out: &mut dyn Write, budget: u64) -> Result<u64, EchoError> {
        let mut n = 0;
        macro_rules! each {
            ($sub:expr, $conv:expr) => {{
                $sub.drain_events()?;
                while n < budget {
                    match $sub.try_receive()? {
                        Some(m) => {
                            writeln!(out, "{}", $conv(&m))?;
                            n += 1;
                        }
                        None => break,
                    }
                }
            }};
        }
        match self {
            Source::Detections(s) => each!(s, detection_line),
            Source::Trace(s) => each!(s, trace_line),
            Source::Advisory(s) => each!(s, advisory_json),
            Source::Context(s) => each!(s, context_json),
            Source::Status(s) => each!(s, status_json),
            Source::Frames(sensor, s) => {
                s.drain_events()?;
                while n < budget {
                    match s.receive()? {
                        Some(sample) => {
                            writeln!(out, "{}", frame_json(*sensor, sample.user_header(), sample.payload().len()))?;
                            n += 1;
                        }
                        None => break,
                    }
                }
            }
        }
        out.flush()?;
        Ok(n)
    }
}

/// Subscribes to `topic` (for status and frames: the sensors in `sensors`)
/// and writes one JSON line per message to `out` until `stop` is set or a
/// limit is reached. Returns the number of messages written.
pub fn echo(
    transport: &Transport,
    topic: EchoTopic,
    sensors: SensorSet,
    out: &mut dyn Write,
    stop: &AtomicBool,
    limits: EchoLimits,
) -> Result<u64, EchoError> {
    let node = transport.node("ecofusion-echo")?;
    let names = transport.names();
    let mut sources = Vec::new();
    match topic {
        EchoTopic::Detections => sources.push(Source::Detections(DetectionSubscriber::new(&node, &names, None)?)),
        EchoTopic::Trace => sources.push(Source::Trace(TraceSubscriber::new(&node, &names, None)?)),
        EchoTopic::Advisory => sources.push(Source::Advisory(AdvisorySubscriber::new(&node, &names, None)?)),
        EchoTopic::Context => sources.push(Source::Context(ContextSubscriber::new(&node, &names, None)?)),
        EchoTopic::Status => {
            for s in sensors.iter() {
                sources.push(Source::Status(StatusSubscriber::new(&node, &names, Some(s))?));
            }
        }
        EchoTopic::Frames => {
            for s in sensors.iter() {
                sources.push(Source::Frames(s, FrameSubscriber::new(&node, &names.frames(s), &names.frame_events(s))?));
            }
        }
    }
    let ws = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| EchoError::WaitSet(format!("{e:?}")))?;
    let mut guards = Vec::new();
    for s in &sources {
        guards.push(ws.attach_notification(s.listener()).map_err(|e| EchoError::WaitSet(format!("{e:?}")))?);
    }
    let started = Instant::now();
    let mut written = 0u64;
    let budget = |w: u64| limits.count.map(|c| c.saturating_sub(w)).unwrap_or(u64::MAX);
    loop {
        for s in &sources {
            written += s.drain(out, budget(written))?;
        }
        if budget(written) == 0 || stop.load(Ordering::Relaxed) {
            break;
        }
        let mut wait = Duration::from_millis(200);
        if let Some(d) = limits.duration {
            let left = d.saturating_sub(started.elapsed());
            if left.is_zero() {
                break;
            }
            wait = wait.min(left);
        }
        ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, wait)
            .map_err(|e| EchoError::WaitSet(format!("{e:?}")))?;
    }
    Ok(written)
}

/// A detection frame as JSON ([`line::DetectionLine`]: sensor arrays keyed
/// by sensor name, what is unknown or not finite as null).
pub fn detection_json(f: &DetectionFrame) -> Value {
    serde_json::to_value(line::DetectionLine::from(f)).unwrap_or(Value::Null)
}

/// The line `ecofusion echo detections` prints: [`line::DetectionLine`] as
/// compact JSON, floats as their shortest `f32` text.
pub fn detection_line(f: &DetectionFrame) -> String {
    serde_json::to_string(&line::DetectionLine::from(f)).unwrap_or_default()
}

/// The line `ecofusion echo trace` prints: [`line::TraceLine`] as compact JSON.
pub fn trace_line(t: &TraceFrame) -> String {
    serde_json::to_string(&line::TraceLine::from(t)).unwrap_or_default()
}

/// An advisory as JSON ([`line::AdvisoryLine`]).
pub fn advisory_json(a: &ClockGatingAdvisory) -> Value {
    serde_json::to_value(line::AdvisoryLine::from(a)).unwrap_or(Value::Null)
}

/// A driving context as JSON ([`line::ContextLine`]).
pub fn context_json(c: &DrivingContext) -> Value {
    serde_json::to_value(line::ContextLine::from(c)).unwrap_or(Value::Null)
}

/// A sensor status as JSON ([`line::StatusLine`]).
pub fn status_json(s: &SensorStatus) -> Value {
    serde_json::to_value(line::StatusLine::from(s)).unwrap_or(Value::Null)
}

/// A frame header (and payload length) as JSON, with the service's sensor.
pub fn frame_json(service_sensor: Sensor, h: &FrameHeader, payload_len: usize) -> Value {
    json!({
        "service": service_sensor.name(),
        "sensor": h.sensor().map(|s| s.name()).ok(),
        "sequence": h.sequence,
        "capture_time_ns": h.capture_time_ns,
        "source_time_ns": h.source_time_ns,
        "source_index": if h.source_index == u32::MAX { Value::Null } else { json!(h.source_index) },
        "encoding": h.encoding,
        "width": h.width,
        "height": h.height,
        "stride": h.stride,
        "point_count": h.point_count,
        "payload_len": payload_len,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ecofusion_types::Detection;

    #[test]
    fn json_shapes() {
        let mut f = DetectionFrame { cycle: 3, ..Default::default() };
        f.push(Detection { x1: 1.0, y1: 2.0, x2: 3.0, y2: 4.0, score: 0.5, label: 1, branch_mask: 1, reserved: 0 })
            .unwrap();
        f.sensors_fresh = SensorSet::EMPTY.with(Sensor::CameraRight).bits();
        let j = detection_json(&f);
        assert_eq!(j["cycle"], 3);
        assert_eq!(j["sensors_fresh"], json!(["camera_right"]));
        assert_eq!(j["detections"][0]["class"], "car");
        assert_eq!(j["detections"][0]["branches"], "radar");
        assert!(j["predicted_loss"].is_null());
        assert!(j["capture_time_ns"]["radar"].is_null());
        let a = ClockGatingAdvisory { gated: SensorSet::EMPTY.with(Sensor::Radar).bits(), ..Default::default() };
        assert_eq!(advisory_json(&a)["gated"][0], "radar");
        let h = FrameHeader::points(Sensor::Lidar, 4, 5, 6);
        assert_eq!(frame_json(Sensor::Lidar, &h, 120)["point_count"], 6);
        assert!("nope".parse::<EchoTopic>().is_err());
    }
}
