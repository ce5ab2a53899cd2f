//! Types every EcoFusion process agrees on.
//!
//! * [`wire`]: the `#[repr(C)]` messages that travel through iceoryx2 shared
//!   memory ([`FrameHeader`], [`DetectionFrame`], [`ClockGatingAdvisory`],
//!   [`DrivingContext`], [`SensorStatus`]).
//! * [`sensor`], [`scene`], [`class`], [`branch`]: the closed vocabularies of
//!   the rig and the model pack, with their fixed numeric codes.
//! * [`names`]: the service names under a namespace.
//! * [`calib`]: RADIATE's default calibration (radar pixels, sensor-to-camera
//!   transforms, distorted pinhole projection, BEV box to camera box).
//! * [`manifest`]: the model-pack contract between training (Python) and
//!   serving (Rust).
//!
//! Nothing here performs I/O.
//!
//! ```
//! use ecofusion_types::{Sensor, ServiceNames};
//! let names = ServiceNames::new("ecofusion");
//! assert_eq!(names.frames(Sensor::Radar), "ecofusion/sensor/radar/frames");
//! assert_eq!(Sensor::Radar.geometry().max_payload_bytes(), 1152 * 1152);
//! ```

#[macro_use]
mod vocab;
pub mod branch;
pub mod calib;
pub mod class;
pub mod counters;
pub mod gate;
pub mod manifest;
pub mod names;
pub mod scene;
pub mod sensor;
pub mod trace;
pub mod wire;

pub use branch::{Branch, BranchFrame, BranchSet};
pub use class::ObjectClass;
pub use gate::GateKind;
pub use names::ServiceNames;
pub use scene::SceneKind;
pub use sensor::{Encoding, Sensor, SensorGeometry, SensorSet};
pub use wire::{
    ClockGatingAdvisory, Detection, DetectionFrame, DrivingContext, FrameHeader, LidarPoint, MAX_DETECTIONS,
    SensorStatus,
};

/// A numeric code on the wire that names no known value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {kind} code {code}")]
pub struct UnknownCode {
    /// Which vocabulary was being decoded (`"sensor"`, `"scene"`, ...).
    pub kind: &'static str,
    /// The code that did not decode.
    pub code: u32,
}

/// A name (CLI argument, JSON field, folder) that names no known value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {kind} `{name}` (expected one of: {expected})")]
pub struct UnknownName {
    /// Which vocabulary was being parsed.
    pub kind: &'static str,
    /// The name that did not parse.
    pub name: String,
    /// The accepted names, comma separated.
    pub expected: String,
}

/// Reads `CLOCK_MONOTONIC` in nanoseconds: the clock every capture time,
/// advisory issue time and lease on the wire is expressed in. It is shared by
/// all processes of one machine, so times from different processes compare.
///
/// ```
/// let a = ecofusion_types::monotonic_ns();
/// let b = ecofusion_types::monotonic_ns();
/// assert!(b >= a);
/// ```
pub fn monotonic_ns() -> u64 {
    // `Instant` is CLOCK_MONOTONIC on Linux but does not expose the raw value,
    // which other processes need to compare against.
    let mut ts = Timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `clock_gettime` only writes into the struct we pass; with a valid
    // clock id and pointer it cannot fail.
    unsafe { clock_gettime(CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

const CLOCK_MONOTONIC: i32 = 1;

unsafe extern "C" {
    fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
}
