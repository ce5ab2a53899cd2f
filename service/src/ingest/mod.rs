//! Frames from shared memory: validation against the header, payload and the
//! sensor's declared geometry, drop counting, and the newest fresh frame of
//! each sensor kept *in its sample* so the pipeline reads it in place.

use ecofusion_client::{ClientError, FrameSample, FrameSubscriber, Ipc};
use ecofusion_types::{Encoding, FrameHeader, Sensor, SensorGeometry, ServiceNames};
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::node::Node;
use std::collections::BTreeMap;

/// Why a frame was dropped. Serialised as its [`name`](DropReason::name).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The header's sensor code names no sensor.
    UnknownSensor,
    /// The header names a different sensor than the service it came on.
    WrongSensor,
    /// The encoding code is unknown or not the sensor's.
    WrongEncoding,
    /// Width, height or stride zero, or not the sensor's declared geometry.
    BadDimensions,
    /// A point cloud with no points or more than the sensor's maximum.
    BadPointCount,
    /// The payload length differs from what the header implies.
    LengthMismatch,
    /// The sequence number did not increase (same publisher).
    SequenceBackwards,
}

const _: () = assert!(DropReason::ALL.len() == ecofusion_types::counters::DROP_REASONS);

impl DropReason {
    /// Every reason, in counter order.
    pub const ALL: [DropReason; 7] = [
        DropReason::UnknownSensor,
        DropReason::WrongSensor,
        DropReason::WrongEncoding,
        DropReason::BadDimensions,
        DropReason::BadPointCount,
        DropReason::LengthMismatch,
        DropReason::SequenceBackwards,
    ];

    /// Short snake_case name, for logs and reports.
    pub const fn name(self) -> &'static str {
        match self {
            DropReason::UnknownSensor => "unknown_sensor",
            DropReason::WrongSensor => "wrong_sensor",
            DropReason::WrongEncoding => "wrong_encoding",
            DropReason::BadDimensions => "bad_dimensions",
            DropReason::BadPointCount => "bad_point_count",
            DropReason::LengthMismatch => "length_mismatch",
            DropReason::SequenceBackwards => "sequence_backwards",
        }
    }

    const fn index(self) -> usize {
        self as usize
    }
}

/// Checks a frame's header against its payload length and the geometry of
/// the sensor whose service it arrived on. Sequence order is checked
/// separately (it needs the publisher's history).
///
/// ```
/// use ecofusion_service::ingest::{validate, DropReason};
/// use ecofusion_types::{FrameHeader, Sensor};
/// let ok = FrameHeader::image(Sensor::Radar, 1, 0, 1152, 1152);
/// assert_eq!(validate(Sensor::Radar, &ok, 1152 * 1152), Ok(()));
/// assert_eq!(validate(Sensor::Radar, &ok, 1152 * 1151), Err(DropReason::LengthMismatch));
/// let zero = FrameHeader::image(Sensor::Radar, 1, 0, 0, 1152);
/// assert_eq!(validate(Sensor::Radar, &zero, 0), Err(DropReason::BadDimensions));
/// ```
pub fn validate(sensor: Sensor, h: &FrameHeader, payload_len: usize) -> Result<(), DropReason> {
    let claimed = Sensor::try_from(h.sensor).map_err(|_| DropReason::UnknownSensor)?;
    if claimed != sensor {
        return Err(DropReason::WrongSensor);
    }
    let geometry = sensor.geometry();
    let encoding = Encoding::try_from(h.encoding).map_err(|_| DropReason::WrongEncoding)?;
    if encoding != geometry.encoding() {
        return Err(DropReason::WrongEncoding);
    }
    match geometry {
        SensorGeometry::Image { encoding, width, height } => {
            let row = width as usize * encoding.bytes_per_element();
            if h.width != width || h.height != height || h.stride as usize != row || h.point_count != 0 {
                return Err(DropReason::BadDimensions);
            }
        }
        SensorGeometry::Points { max_points } => {
            if h.width != 0 || h.height != 0 || h.stride != 0 {
                return Err(DropReason::BadDimensions);
            }
            if h.point_count == 0 || h.point_count > max_points {
                return Err(DropReason::BadPointCount);
            }
        }
    }
    match h.expected_payload_len() {
        Some(n) if n == payload_len => Ok(()),
        _ => Err(DropReason::LengthMismatch),
    }
}

/// Per-sensor, per-reason drop counters plus accepted-frame counts.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FrameCounters {
    accepted: [u64; 4],
    dropped: [[u64; DropReason::ALL.len()]; 4],
    /// Frames replaced by a newer one before any cycle used them.
    superseded: [u64; 4],
    /// Accepted frames a cycle used (each frame once).
    used: [u64; 4],
    /// Accepted frames released unused when they grew too old.
    expired: [u64; 4],
    /// Frames missing from a publisher's sequence (overwritten in the queue).
    overflowed: [u64; 4],
}

impl FrameCounters {
    /// Frames of `s` accepted.
    pub fn accepted(&self, s: Sensor) -> u64 {
        self.accepted[s.index()]
    }
    /// Frames of `s` dropped for `r`.
    pub fn dropped(&self, s: Sensor, r: DropReason) -> u64 {
        self.dropped[s.index()][r.index()]
    }
    /// Frames of `s` dropped for any reason.
    pub fn dropped_total(&self, s: Sensor) -> u64 {
        self.dropped[s.index()].iter().sum()
    }
    /// Frames dropped, all sensors, all reasons.
    pub fn dropped_all(&self) -> u64 {
        Sensor::ALL.iter().map(|s| self.dropped_total(*s)).sum()
    }
    /// Accepted frames of `s` that a newer one replaced before a cycle ran.
    pub fn superseded(&self, s: Sensor) -> u64 {
        self.superseded[s.index()]
    }
    /// Accepted frames of `s` that a cycle used.
    pub fn used(&self, s: Sensor) -> u64 {
        self.used[s.index()]
    }
    /// Accepted frames of `s` released unused because they grew too old.
    pub fn expired(&self, s: Sensor) -> u64 {
        self.expired[s.index()]
    }
    /// Frames of `s` a publisher sent that never arrived here: the gaps in
    /// its sequence numbers (overwritten in a full queue, safe overflow).
    pub fn overflowed(&self, s: Sensor) -> u64 {
        self.overflowed[s.index()]
    }
    /// Frames of `s` taken out of shared memory (accepted or dropped).
    pub fn received(&self, s: Sensor) -> u64 {
        self.accepted(s) + self.dropped_total(s)
    }
    /// The counts of every sensor, for reports: by sensor, by reason.
    ///
    /// ```
    /// use ecofusion_service::ingest::{DropReason, FrameCounters};
    /// use ecofusion_types::Sensor;
    /// let s = FrameCounters::default().by_sensor();
    /// assert_eq!(s[&Sensor::Radar].accepted, 0);
    /// assert_eq!(s[&Sensor::Radar].dropped[&DropReason::LengthMismatch], 0);
    /// ```
    pub fn by_sensor(&self) -> BTreeMap<Sensor, SensorFrames> {
        Sensor::ALL
            .into_iter()
            .map(|s| {
                let frames = SensorFrames {
                    accepted: self.accepted(s),
                    used: self.used(s),
                    superseded: self.superseded(s),
                    expired: self.expired(s),
                    overflowed: self.overflowed(s),
                    dropped: DropReason::ALL.into_iter().map(|r| (r, self.dropped(s, r))).collect(),
                };
                (s, frames)
            })
            .collect()
    }
}

/// One sensor's frame counts in a report ([`FrameCounters::by_sensor`]).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SensorFrames {
    /// Frames accepted.
    pub accepted: u64,
    /// Accepted frames a cycle used.
    pub used: u64,
    /// Accepted frames a newer one replaced before a cycle used them.
    pub superseded: u64,
    /// Accepted frames released unused because they grew too old.
    pub expired: u64,
    /// Gaps in publishers' sequences (overwritten in a full queue).
    pub overflowed: u64,
    /// Frames dropped, by reason.
    pub dropped: BTreeMap<DropReason, u64>,
}

/// The newest accepted frame of one sensor, still in its sample.
#[derive(Debug)]
pub struct HeldFrame {
    sample: FrameSample,
    used: bool,
}

impl HeldFrame {
    /// The validated header.
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }
    /// The payload, in shared memory.
    pub fn payload(&self) -> &[u8] {
        self.sample.payload()
    }
}

/// Mutable ingest state: the held frames, sequence tracking and counters.
/// Kept apart from the subscribers so the WaitSet can borrow their listeners
/// while this state changes.
#[derive(Debug, Default)]
pub struct IngestState {
    held: [Option<HeldFrame>; 4],
    /// Last accepted sequence per publisher, per sensor (publishers of a
    /// sensor are few: its driver, a restarted one, a test peer).
    last: [Vec<PublisherSeen>; 4],
    counters: FrameCounters,
}

/// What the ingest remembers of one publisher of one sensor.
#[derive(Debug, Clone, Copy)]
struct PublisherSeen {
    origin: UniquePublisherId,
    max_seen: u64,
    accepted: Option<u64>,
}

/// Publishers remembered per sensor; the oldest is forgotten beyond this.
const PUBLISHERS_KEPT: usize = 8;

impl IngestState {
    /// Validates `sample` (from `sensor`'s service) and keeps it as the
    /// sensor's newest frame, or drops and counts it.
    pub fn offer(&mut self, sensor: Sensor, sample: FrameSample) -> Result<(), DropReason> {
        let i = sensor.index();
        let h = *sample.user_header();
        let origin = sample.origin();
        // Per publisher: the highest sequence seen (any frame) finds the gaps
        // of overwritten frames; the last accepted one orders the frames.
        let k = match self.last[i].iter().position(|p| p.origin == origin) {
            Some(k) => {
                let p = &mut self.last[i][k];
                if h.sequence > p.max_seen {
                    self.counters.overflowed[i] += h.sequence - p.max_seen - 1;
                    p.max_seen = h.sequence;
                }
                k
            }
            None => {
                if self.last[i].len() == PUBLISHERS_KEPT {
                    self.last[i].remove(0);
                }
                self.last[i].push(PublisherSeen { origin, max_seen: h.sequence, accepted: None });
                self.last[i].len() - 1
            }
        };
        let r = validate(sensor, &h, sample.payload().len()).and_then(|()| match self.last[i][k].accepted {
            Some(seq) if h.sequence <= seq => Err(DropReason::SequenceBackwards),
            _ => Ok(()),
        });
        match r {
            Ok(()) => {
                self.last[i][k].accepted = Some(h.sequence);
                self.counters.accepted[i] += 1;
                if let Some(old) = self.held[i].replace(HeldFrame { sample, used: false })
                    && !old.used
                {
                    self.counters.superseded[i] += 1;
                }
                Ok(())
            }
            Err(reason) => {
                self.counters.dropped[i][reason.index()] += 1;
                tracing::warn!(
                    sensor = sensor.name(),
                    reason = reason.name(),
                    sequence = h.sequence,
                    sensor_code = h.sensor,
                    encoding = h.encoding,
                    width = h.width,
                    height = h.height,
                    stride = h.stride,
                    points = h.point_count,
                    payload_len = sample.payload().len(),
                    "frame dropped"
                );
                Err(reason)
            }
        }
    }

    /// The held frame of `s` if its capture time is within `max_age_ns` of
    /// `now_ns` (and not more than `max_age_ns` in the future).
    pub fn fresh(&self, s: Sensor, now_ns: u64, max_age_ns: u64) -> Option<&HeldFrame> {
        self.held[s.index()].as_ref().filter(|f| {
            let t = f.header().capture_time_ns;
            now_ns.saturating_sub(t) <= max_age_ns && t.saturating_sub(now_ns) <= max_age_ns
        })
    }

    /// Marks the held frame of `s` as used by a cycle.
    pub fn mark_used(&mut self, s: Sensor) {
        if let Some(f) = self.held[s.index()].as_mut()
            && !f.used
        {
            f.used = true;
            self.counters.used[s.index()] += 1;
        }
    }

    /// Accepted frames of `s` held now that no cycle has used yet (0 or 1).
    pub fn held_unused(&self, s: Sensor) -> u64 {
        self.held[s.index()].as_ref().is_some_and(|f| !f.used) as u64
    }

    /// Releases held frames older than `max_age_ns[s]`, so a dead or gated
    /// driver's last sample goes back to its publisher.
    pub fn release_stale(&mut self, now_ns: u64, max_age_ns: [u64; 4]) {
        for s in Sensor::ALL {
            let stale = self.held[s.index()]
                .as_ref()
                .is_some_and(|f| now_ns.saturating_sub(f.header().capture_time_ns) > max_age_ns[s.index()]);
            if stale
                && let Some(f) = self.held[s.index()].take()
                && !f.used
            {
                self.counters.expired[s.index()] += 1;
            }
        }
    }

    /// The counters.
    pub fn counters(&self) -> &FrameCounters {
        &self.counters
    }
}

/// The frame subscribers of every sensor.
#[derive(Debug)]
pub struct FrameInputs {
    subs: Vec<(Sensor, FrameSubscriber)>,
}

impl FrameInputs {
    /// Subscribes to every sensor's frames under `names`.
    pub fn new(node: &Node<Ipc>, names: &ServiceNames) -> Result<Self, ClientError> {
        let mut subs = Vec::with_capacity(4);
        for s in Sensor::ALL {
            subs.push((s, FrameSubscriber::new(node, &names.frames(s), &names.frame_events(s))?));
        }
        Ok(Self { subs })
    }

    /// The subscribers, with their sensors.
    pub fn subscribers(&self) -> impl Iterator<Item = (Sensor, &FrameSubscriber)> {
        self.subs.iter().map(|(s, f)| (*s, f))
    }

    /// Drains every sensor's events and queued samples into `state`.
    /// Returns how many samples arrived.
    pub fn poll(&self, state: &mut IngestState) -> Result<usize, ClientError> {
        let mut n = 0;
        for (s, sub) in &self.subs {
            sub.drain_events()?;
            while let Some(sample) = sub.receive()? {
                n += 1;
                let _ = state.offer(*s, sample);
            }
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_cases() {
        let cam = FrameHeader::image(Sensor::CameraLeft, 1, 0, 672, 376);
        assert_eq!(validate(Sensor::CameraLeft, &cam, 672 * 376 * 3), Ok(()));
        assert_eq!(validate(Sensor::CameraRight, &cam, 672 * 376 * 3), Err(DropReason::WrongSensor));
        let mut unknown = cam;
        unknown.sensor = 9;
        assert_eq!(validate(Sensor::CameraLeft, &unknown, 672 * 376 * 3), Err(DropReason::UnknownSensor));
        let mut enc = cam;
        enc.encoding = 2;
        assert_eq!(validate(Sensor::CameraLeft, &enc, 672 * 376), Err(DropReason::WrongEncoding));
        let big = FrameHeader::image(Sensor::CameraLeft, 1, 0, 100_000, 376);
        assert_eq!(validate(Sensor::CameraLeft, &big, 0), Err(DropReason::BadDimensions));
        let mut stride = cam;
        stride.stride += 4;
        assert_eq!(validate(Sensor::CameraLeft, &stride, (672 * 3 + 4) * 376), Err(DropReason::BadDimensions));
        let pts = FrameHeader::points(Sensor::Lidar, 1, 0, 1000);
        assert_eq!(validate(Sensor::Lidar, &pts, 20_000), Ok(()));
        assert_eq!(validate(Sensor::Lidar, &pts, 19_999), Err(DropReason::LengthMismatch));
        let none = FrameHeader::points(Sensor::Lidar, 1, 0, 0);
        assert_eq!(validate(Sensor::Lidar, &none, 0), Err(DropReason::BadPointCount));
        let many = FrameHeader::points(Sensor::Lidar, 1, 0, u32::MAX);
        assert_eq!(validate(Sensor::Lidar, &many, 0), Err(DropReason::BadPointCount));
        let mut overflow = FrameHeader::image(Sensor::Radar, 1, 0, 1152, 1152);
        overflow.stride = u32::MAX;
        assert_eq!(validate(Sensor::Radar, &overflow, 0), Err(DropReason::BadDimensions));
    }
}
