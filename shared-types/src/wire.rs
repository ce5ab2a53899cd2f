//! Messages that travel through iceoryx2 shared memory (docs/design.md §3).
//!
//! Every type is `#[repr(C)]`, has no padding, is bytemuck [`Pod`] and
//! iceoryx2 `ZeroCopySend` with an explicit, stable `type_name`, so any
//! binary built from this crate agrees on the layout. Enumerations travel as
//! `u32` codes; the accessors decode them and return an error for unknown
//! codes instead of trusting the sender.

use crate::{Branch, BranchSet, Encoding, ObjectClass, SceneKind, Sensor, SensorSet, UnknownCode};
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Sentinel for "no frame of this sensor was used" in per-sensor arrays.
pub const NO_FRAME: u64 = u64::MAX;

/// The user header of every `{ns}/sensor/{sensor}/frames` sample; the payload
/// is the frame's raw bytes (`[u8]`).
///
/// ```
/// use ecofusion_types::{Encoding, FrameHeader, Sensor};
/// let h = FrameHeader::image(Sensor::Radar, 7, 1_000, 1152, 1152);
/// assert_eq!(h.sensor().unwrap(), Sensor::Radar);
/// assert_eq!(h.encoding().unwrap(), Encoding::Gray8);
/// assert_eq!(h.expected_payload_len(), Some(1152 * 1152));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("ecofusion::FrameHeader")]
pub struct FrameHeader {
    /// Per-sensor sequence number, strictly increasing while a driver runs.
    pub sequence: u64,
    /// Capture time, `CLOCK_MONOTONIC` nanoseconds.
    pub capture_time_ns: u64,
    /// Recording time of the source frame (RADIATE timestamp file), Unix
    /// nanoseconds; 0 for a live sensor. Lets evaluation find ground truth.
    pub source_time_ns: u64,
    /// [`Sensor`] wire code.
    pub sensor: u32,
    /// [`Encoding`] wire code.
    pub encoding: u32,
    /// Image width in pixels; 0 for point clouds.
    pub width: u32,
    /// Image height in pixels; 0 for point clouds.
    pub height: u32,
    /// Bytes per image row; 0 for point clouds.
    pub stride: u32,
    /// Number of points; 0 for images.
    pub point_count: u32,
    /// Index of the source frame in its recording (RADIATE's `%06d`), or
    /// `u32::MAX` for a live sensor.
    pub source_index: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl FrameHeader {
    /// A header for a tightly packed image of `sensor`'s encoding.
    pub fn image(sensor: Sensor, sequence: u64, capture_time_ns: u64, width: u32, height: u32) -> Self {
        let encoding = sensor.geometry().encoding();
        FrameHeader {
            sequence,
            capture_time_ns,
            source_time_ns: 0,
            sensor: sensor as u32,
            encoding: encoding as u32,
            width,
            height,
            stride: width * encoding.bytes_per_element() as u32,
            point_count: 0,
            source_index: u32::MAX,
            reserved: 0,
        }
    }

    /// A header for a point cloud of `point_count` points.
    pub fn points(sensor: Sensor, sequence: u64, capture_time_ns: u64, point_count: u32) -> Self {
        FrameHeader {
            sequence,
            capture_time_ns,
            source_time_ns: 0,
            sensor: sensor as u32,
            encoding: Encoding::PointsXyzir as u32,
            width: 0,
            height: 0,
            stride: 0,
            point_count,
            source_index: u32::MAX,
            reserved: 0,
        }
    }

    /// The sensor, if the code is known.
    pub fn sensor(&self) -> Result<Sensor, UnknownCode> {
        Sensor::try_from(self.sensor)
    }

    /// The encoding, if the code is known.
    pub fn encoding(&self) -> Result<Encoding, UnknownCode> {
        Encoding::try_from(self.encoding)
    }

    /// The payload length this header implies (`stride * height` for images,
    /// `point_count * 20` for points), or `None` for an unknown encoding or an
    /// overflow. Does not check the sensor's geometry.
    pub fn expected_payload_len(&self) -> Option<usize> {
        match self.encoding().ok()? {
            Encoding::Rgb8 | Encoding::Gray8 => (self.stride as usize).checked_mul(self.height as usize),
            Encoding::PointsXyzir => (self.point_count as usize).checked_mul(Encoding::PointsXyzir.bytes_per_element()),
        }
    }
}

/// One lidar return on the wire (RADIATE's `x,y,z,intensity,ring` CSV row).
/// Coordinates in metres in the lidar frame, RADIATE's convention (the
/// same as the radar frame in `calib`): `x` right, `y` forward, `z` up.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("ecofusion::LidarPoint")]
pub struct LidarPoint {
    /// Right, metres.
    pub x: f32,
    /// Forward, metres.
    pub y: f32,
    /// Up, metres.
    pub z: f32,
    /// Return intensity as the sensor reports it (0..=255 for the HDL-32E).
    pub intensity: f32,
    /// Laser ring, 0..32.
    pub ring: u32,
}

/// The most boxes one [`DetectionFrame`] carries.
pub const MAX_DETECTIONS: usize = 128;

/// One fused detection in the right camera's image (pixels).
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("ecofusion::Detection")]
pub struct Detection {
    /// Left edge.
    pub x1: f32,
    /// Top edge.
    pub y1: f32,
    /// Right edge.
    pub x2: f32,
    /// Bottom edge.
    pub y2: f32,
    /// Fused confidence in [0, 1].
    pub score: f32,
    /// [`ObjectClass`] label (1..=8).
    pub label: u32,
    /// [`BranchSet`] bits of the branches whose boxes were fused into this one.
    pub branch_mask: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl Detection {
    /// The class, if the label is known.
    pub fn class(&self) -> Result<ObjectClass, UnknownCode> {
        ObjectClass::try_from(self.label)
    }
    /// The contributing branches.
    pub fn branches(&self) -> BranchSet {
        BranchSet::from_bits(self.branch_mask)
    }
}

/// `{ns}/detections`: one service cycle's fused output and its decision.
///
/// ```
/// use ecofusion_types::{Detection, DetectionFrame};
/// let mut f = DetectionFrame::default();
/// f.push(Detection { x1: 1.0, y1: 2.0, x2: 3.0, y2: 4.0, score: 0.9, label: 1, ..Default::default() }).unwrap();
/// assert_eq!(f.detections().len(), 1);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("ecofusion::DetectionFrame")]
pub struct DetectionFrame {
    /// Service cycle number.
    pub cycle: u64,
    /// When the frame was published, `CLOCK_MONOTONIC` ns.
    pub publish_time_ns: u64,
    /// Capture time of each sensor's frame used, by [`Sensor::index`];
    /// [`NO_FRAME`] where none was used.
    pub capture_time_ns: [u64; 4],
    /// Sequence number of each sensor's frame used; [`NO_FRAME`] where none.
    pub frame_sequence: [u64; 4],
    /// Recording time (`FrameHeader::source_time_ns`) of each frame used.
    pub source_time_ns: [u64; 4],
    /// Index of the chosen configuration in the manifest's Φ, or `u32::MAX`.
    pub configuration: u32,
    /// [`BranchSet`] bits of the branches run.
    pub branch_mask: u32,
    /// [`SensorSet`] bits of the sensors whose frames were used.
    pub sensors_used: u32,
    /// [`SensorSet`] bits of the sensors gated during this cycle.
    pub sensors_gated: u32,
    /// [`SceneKind`] code of the driving context, or `u32::MAX` if unknown.
    pub scene: u32,
    /// Gate code: 0 knowledge, 1 deep, 2 attention, 3 loss-based, 4 fixed.
    pub gate: u32,
    /// Predicted fusion loss of the chosen configuration (NaN if none).
    pub predicted_loss: f32,
    /// Energy of the chosen configuration from the active profile, joules.
    pub energy_j: f32,
    /// Time from cycle start to publish, milliseconds.
    pub latency_ms: f32,
    /// 1 when the deadline was met, 0 when some stage overran.
    pub deadline_met: u32,
    /// Number of valid entries in `detections`.
    pub num_detections: u32,
    /// [`SensorSet`] bits of the sensors whose fresh frame the cycle was
    /// offered (measuring, frame not older than its period plus the slack):
    /// the sensors its decision could use. A sensor neither offered nor
    /// gated had no fresh frame (stale or missing); 0 also in frames of
    /// services from before this field (it was reserved, zero).
    pub sensors_fresh: u32,
    /// The fused boxes; the first `num_detections` are valid.
    pub detections: [Detection; MAX_DETECTIONS],
}

impl Default for DetectionFrame {
    fn default() -> Self {
        let mut f = Self::zeroed();
        f.capture_time_ns = [NO_FRAME; 4];
        f.frame_sequence = [NO_FRAME; 4];
        f.configuration = u32::MAX;
        f.scene = u32::MAX;
        f.predicted_loss = f32::NAN;
        f
    }
}

/// Returned by [`DetectionFrame::push`] when the frame is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("detection frame full ({MAX_DETECTIONS} boxes)")]
pub struct DetectionFrameFull;

impl DetectionFrame {
    /// The valid detections.
    pub fn detections(&self) -> &[Detection] {
        &self.detections[..(self.num_detections as usize).min(MAX_DETECTIONS)]
    }
    /// Appends a detection, or fails when [`MAX_DETECTIONS`] are stored.
    pub fn push(&mut self, d: Detection) -> Result<(), DetectionFrameFull> {
        let n = self.num_detections as usize;
        if n >= MAX_DETECTIONS {
            return Err(DetectionFrameFull);
        }
        self.detections[n] = d;
        self.num_detections += 1;
        Ok(())
    }
    /// The branches run.
    pub fn branches(&self) -> BranchSet {
        BranchSet::from_bits(self.branch_mask)
    }
    /// The sensors gated during the cycle.
    pub fn gated(&self) -> SensorSet {
        SensorSet::from_bits(self.sensors_gated)
    }
    /// The sensors whose fresh frame the cycle was offered.
    pub fn fresh(&self) -> SensorSet {
        SensorSet::from_bits(self.sensors_fresh)
    }
    /// The driving context, if known.
    pub fn scene(&self) -> Option<SceneKind> {
        SceneKind::try_from(self.scene).ok()
    }
    /// Whether the branch set includes `b`.
    pub fn ran(&self, b: Branch) -> bool {
        self.branches().contains(b)
    }
}

/// `{ns}/advisory`: which sensors should stop measuring, and for how long
/// the advice holds.
///
/// A driver measures when its sensor is not in `gated`, or when the lease
/// has run out (`now >= issued_ns + lease_ns`): a silent or stuck service
/// can never keep a sensor off.
///
/// ```
/// use ecofusion_types::{ClockGatingAdvisory, Sensor, SensorSet};
/// let a = ClockGatingAdvisory { sequence: 1, issued_ns: 1_000, lease_ns: 500, gated: SensorSet::EMPTY.with(Sensor::Radar).bits(), ..Default::default() };
/// assert!(!a.should_measure(Sensor::Radar, 1_200));
/// assert!(a.should_measure(Sensor::Radar, 1_500));
/// assert!(a.should_measure(Sensor::Lidar, 1_200));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("ecofusion::ClockGatingAdvisory")]
pub struct ClockGatingAdvisory {
    /// Increases with each advisory the service publishes.
    pub sequence: u64,
    /// Issue time, `CLOCK_MONOTONIC` ns.
    pub issued_ns: u64,
    /// How long the advice holds after `issued_ns`, ns.
    pub lease_ns: u64,
    /// [`SensorSet`] bits of the sensors asked to stop measuring.
    pub gated: u32,
    /// 1 while this advisory is a probe (every sensor measuring so the gates
    /// see the context change), else 0.
    pub probe: u32,
}

impl ClockGatingAdvisory {
    /// The gated sensors.
    pub fn gated_set(&self) -> SensorSet {
        SensorSet::from_bits(self.gated)
    }
    /// When the lease runs out, `CLOCK_MONOTONIC` ns.
    pub fn expires_ns(&self) -> u64 {
        self.issued_ns.saturating_add(self.lease_ns)
    }
    /// Whether `sensor` should measure at time `now_ns`. Cameras always do.
    pub fn should_measure(&self, sensor: Sensor, now_ns: u64) -> bool {
        !sensor.gateable() || !self.gated_set().contains(sensor) || now_ns >= self.expires_ns()
    }
}

/// `{ns}/context`: the driving context from an external source (weather
/// service, map, clock): the knowledge gate's input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("ecofusion::DrivingContext")]
pub struct DrivingContext {
    /// Increases with each update.
    pub sequence: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub time_ns: u64,
    /// [`SceneKind`] code.
    pub scene: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl DrivingContext {
    /// The scene kind, if the code is known.
    pub fn scene(&self) -> Result<SceneKind, UnknownCode> {
        SceneKind::try_from(self.scene)
    }
}

/// `{ns}/sensor/{sensor}/status`: what a driver is doing and what it spent.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("ecofusion::SensorStatus")]
pub struct SensorStatus {
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub time_ns: u64,
    /// Frames published since the driver started.
    pub frames_sent: u64,
    /// Frame periods in which the sensor did not measure (gated).
    pub frames_suppressed: u64,
    /// Sequence number of the last frame sent.
    pub last_sequence: u64,
    /// Energy spent measuring since start, joules.
    pub measuring_energy_j: f64,
    /// Energy spent by the motor since start, joules.
    pub motor_energy_j: f64,
    /// [`Sensor`] wire code.
    pub sensor: u32,
    /// 1 while measuring, 0 while gated.
    pub measuring: u32,
    /// 1 while the motor runs (always, for spinning sensors that are up).
    pub motor_running: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

impl SensorStatus {
    /// The sensor, if the code is known.
    pub fn sensor(&self) -> Result<Sensor, UnknownCode> {
        Sensor::try_from(self.sensor)
    }
    /// Total sensor energy since start, joules.
    pub fn energy_j(&self) -> f64 {
        self.measuring_energy_j + self.motor_energy_j
    }
}

// Layouts are part of the wire contract: a change here breaks every peer.
const _: () = assert!(core::mem::size_of::<FrameHeader>() == 56);
const _: () = assert!(core::mem::size_of::<LidarPoint>() == 20);
const _: () = assert!(core::mem::size_of::<Detection>() == 32);
const _: () = assert!(core::mem::size_of::<DetectionFrame>() == 16 + 3 * 32 + 48 + MAX_DETECTIONS * 32);
const _: () = assert!(core::mem::size_of::<ClockGatingAdvisory>() == 32);
const _: () = assert!(core::mem::size_of::<DrivingContext>() == 24);
const _: () = assert!(core::mem::size_of::<SensorStatus>() == 64);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_payload_len() {
        let h = FrameHeader::points(Sensor::Lidar, 1, 2, 1000);
        assert_eq!(h.expected_payload_len(), Some(20_000));
        let mut bad = h;
        bad.encoding = 99;
        assert_eq!(bad.expected_payload_len(), None);
        assert!(bad.encoding().is_err());
    }

    #[test]
    fn detection_frame_caps() {
        let mut f = DetectionFrame::default();
        for _ in 0..MAX_DETECTIONS {
            f.push(Detection::default()).unwrap();
        }
        assert_eq!(f.push(Detection::default()), Err(DetectionFrameFull));
        f.num_detections = 1000; // a hostile sender cannot make us read past the array
        assert_eq!(f.detections().len(), MAX_DETECTIONS);
    }

    #[test]
    fn lease_expiry() {
        let a = ClockGatingAdvisory {
            issued_ns: u64::MAX - 1,
            lease_ns: 10,
            gated: SensorSet::ALL.bits(),
            ..Default::default()
        };
        assert_eq!(a.expires_ns(), u64::MAX);
        assert!(a.should_measure(Sensor::CameraLeft, 0));
        assert!(!a.should_measure(Sensor::Lidar, u64::MAX - 1));
    }
}
