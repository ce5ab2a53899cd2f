//! iceoryx2 service names under a namespace (docs/design.md §3).

use crate::Sensor;

/// The default namespace.
pub const DEFAULT_NAMESPACE: &str = "ecofusion";

/// Builds every service name of one EcoFusion system.
///
/// ```
/// use ecofusion_types::{Sensor, ServiceNames};
/// let n = ServiceNames::new("test42");
/// assert_eq!(n.detections(), "test42/detections");
/// assert_eq!(n.frame_events(Sensor::Lidar), "test42/sensor/lidar/frames/event");
/// assert_eq!(n.status(Sensor::Radar), "test42/sensor/radar/status");
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    ns: String,
}

impl ServiceNames {
    /// Names under namespace `ns`.
    pub fn new(ns: impl Into<String>) -> Self {
        Self { ns: ns.into() }
    }
    /// The namespace.
    pub fn namespace(&self) -> &str {
        &self.ns
    }
    /// `{ns}/sensor/{sensor}/frames`: `[u8]` payload with a `FrameHeader`.
    pub fn frames(&self, s: Sensor) -> String {
        format!("{}/sensor/{}/frames", self.ns, s.name())
    }
    /// The event service paired with a sensor's frames, notified after each send.
    pub fn frame_events(&self, s: Sensor) -> String {
        format!("{}/sensor/{}/frames/event", self.ns, s.name())
    }
    /// `{ns}/sensor/{sensor}/status`: `SensorStatus`.
    pub fn status(&self, s: Sensor) -> String {
        format!("{}/sensor/{}/status", self.ns, s.name())
    }
    /// `{ns}/detections`: `DetectionFrame`.
    pub fn detections(&self) -> String {
        format!("{}/detections", self.ns)
    }
    /// The event service paired with detections.
    pub fn detection_events(&self) -> String {
        format!("{}/detections/event", self.ns)
    }
    /// `{ns}/trace`: `TraceFrame`, one per service cycle.
    pub fn trace(&self) -> String {
        format!("{}/trace", self.ns)
    }
    /// The event service paired with the trace.
    pub fn trace_events(&self) -> String {
        format!("{}/trace/event", self.ns)
    }
    /// `{ns}/advisory`: `ClockGatingAdvisory`, history 1.
    pub fn advisory(&self) -> String {
        format!("{}/advisory", self.ns)
    }
    /// The event service paired with the advisory.
    pub fn advisory_events(&self) -> String {
        format!("{}/advisory/event", self.ns)
    }
    /// `{ns}/context`: `DrivingContext`, history 1.
    pub fn context(&self) -> String {
        format!("{}/context", self.ns)
    }
    /// The event service paired with the context.
    pub fn context_events(&self) -> String {
        format!("{}/context/event", self.ns)
    }
}

impl Default for ServiceNames {
    fn default() -> Self {
        Self::new(DEFAULT_NAMESPACE)
    }
}
