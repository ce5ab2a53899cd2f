//! The JSON lines `ecofusion echo` prints: for each [`DetectionFrame`],
//! cycle trace, sensor status, advisory and driving context one type that the echo
//! writes and readers (the demo, scripts in Rust) deserialise, instead of
//! fields picked out of a `serde_json::Value`.
//!
//! ```
//! use ecofusion_service::echo::line::DetectionLine;
//! use ecofusion_types::{Detection, DetectionFrame, Sensor, SensorSet};
//! let mut f = DetectionFrame { cycle: 7, ..Default::default() };
//! f.push(Detection { x1: 1.0, y1: 2.0, x2: 30.0, y2: 40.0, score: 0.5, label: 1, branch_mask: 1, reserved: 0 }).unwrap();
//! f.sensors_used = SensorSet::EMPTY.with(Sensor::Radar).bits();
//! let text = serde_json::to_string(&DetectionLine::from(&f)).unwrap();
//! let back: DetectionLine = serde_json::from_str(&text).unwrap();
//! assert_eq!(back, DetectionLine::from(&f));
//! assert_eq!(back.sensors_used, vec![Sensor::Radar]);
//! assert_eq!(back.detections[0].bbox, [Some(1.0), Some(2.0), Some(30.0), Some(40.0)]);
//! ```

use ecofusion_types::trace::{Excluded, StageKey, TraceFrame};
use ecofusion_types::{
    BranchSet, ClockGatingAdvisory, DetectionFrame, DrivingContext, ObjectClass, SceneKind, Sensor, SensorSet,
    SensorStatus,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Per sensor (by name), a value or `null` where none (the wire's `u64::MAX`).
pub type PerSensor = BTreeMap<Sensor, Option<u64>>;

/// One detection frame as a JSON line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionLine {
    /// Service cycle number.
    pub cycle: u64,
    /// When it was published, `CLOCK_MONOTONIC` ns.
    pub publish_time_ns: u64,
    /// Capture time of each sensor's frame used.
    pub capture_time_ns: PerSensor,
    /// Frame sequence number of each sensor's frame used.
    pub frame_sequence: PerSensor,
    /// Recording time of each sensor's frame used (replay drivers).
    pub source_time_ns: PerSensor,
    /// Index of the chosen configuration in Φ (`null`: none ran).
    pub configuration: Option<u32>,
    /// The branches run, `+`-joined (`none`).
    #[serde(with = "branch_names")]
    pub branches: BranchSet,
    /// Sensors whose frames were used.
    pub sensors_used: Vec<Sensor>,
    /// Sensors gated by the advisory in force.
    pub sensors_gated: Vec<Sensor>,
    /// Sensors with a fresh frame this cycle.
    pub sensors_fresh: Vec<Sensor>,
    /// The driving context (`null`: unknown).
    pub scene: Option<SceneKind>,
    /// Gate code (`DetectionFrame::gate`).
    pub gate: u32,
    /// Predicted loss of the chosen configuration (`null`: none).
    pub predicted_loss: Option<f32>,
    /// Energy of what ran, joules.
    pub energy_j: Option<f32>,
    /// Cycle start to publish, ms.
    pub latency_ms: Option<f32>,
    /// Whether it was published by the deadline with every stage finished.
    pub deadline_met: bool,
    /// The fused boxes.
    pub detections: Vec<BoxLine>,
}

/// One fused box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxLine {
    /// `[x1, y1, x2, y2]`, right-camera pixels (`null` where not finite).
    #[serde(rename = "box")]
    pub bbox: [Option<f32>; 4],
    /// Fused score.
    pub score: Option<f32>,
    /// The class (`null`: a label outside RADIATE's eight).
    pub class: Option<ObjectClass>,
    /// The detector label.
    pub label: u32,
    /// The branches whose boxes it fused.
    #[serde(with = "branch_names")]
    pub branches: BranchSet,
}

fn finite(x: f32) -> Option<f32> {
    x.is_finite().then_some(x)
}

fn per_sensor(a: &[u64; 4]) -> PerSensor {
    Sensor::ALL.iter().map(|s| (*s, Some(a[s.index()]).filter(|&v| v != u64::MAX))).collect()
}

fn sensors(bits: u32) -> Vec<Sensor> {
    SensorSet::from_bits(bits).iter().collect()
}

impl From<&DetectionFrame> for DetectionLine {
    fn from(f: &DetectionFrame) -> Self {
        DetectionLine {
            cycle: f.cycle,
            publish_time_ns: f.publish_time_ns,
            capture_time_ns: per_sensor(&f.capture_time_ns),
            frame_sequence: per_sensor(&f.frame_sequence),
            source_time_ns: per_sensor(&f.source_time_ns),
            configuration: (f.configuration != u32::MAX).then_some(f.configuration),
            branches: f.branches(),
            sensors_used: sensors(f.sensors_used),
            sensors_gated: sensors(f.sensors_gated),
            sensors_fresh: sensors(f.sensors_fresh),
            scene: f.scene(),
            gate: f.gate,
            predicted_loss: finite(f.predicted_loss),
            energy_j: finite(f.energy_j),
            latency_ms: finite(f.latency_ms),
            deadline_met: f.deadline_met != 0,
            detections: f
                .detections()
                .iter()
                .map(|d| BoxLine {
                    bbox: [finite(d.x1), finite(d.y1), finite(d.x2), finite(d.y2)],
                    score: finite(d.score),
                    class: d.class().ok(),
                    label: d.label,
                    branches: d.branches(),
                })
                .collect(),
        }
    }
}

/// A branch set as its `+`-joined names (`none` for the empty set).
mod branch_names {
    use ecofusion_types::{Branch, BranchSet};
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(b: &BranchSet, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(b)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<BranchSet, D::Error> {
        let text = String::deserialize(d)?;
        text.split('+')
            .map(str::trim)
            .filter(|n| !n.is_empty() && *n != "none")
            .map(|n| n.parse::<Branch>().map_err(serde::de::Error::custom))
            .collect()
    }
}

/// The line `ecofusion echo status` prints for each [`SensorStatus`]: what a
/// driver did and spent, as the demo and scripts read it back.
///
/// ```
/// use ecofusion_service::echo::line::StatusLine;
/// use ecofusion_types::{Sensor, SensorStatus};
/// let s = SensorStatus { sensor: Sensor::Lidar as u32, frames_sent: 3, frames_suppressed: 2, measuring: 0, ..Default::default() };
/// let back: StatusLine = serde_json::from_str(&serde_json::to_string(&StatusLine::from(&s)).unwrap()).unwrap();
/// assert_eq!((back.sensor, back.frames_sent, back.measuring), (Some(Sensor::Lidar), 3, false));
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusLine {
    /// The sensor (`null`: a code this build does not know).
    pub sensor: Option<Sensor>,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub time_ns: u64,
    /// Whether it is measuring (not gated).
    pub measuring: bool,
    /// Whether its motor runs.
    pub motor_running: bool,
    /// Frames published since the driver started.
    pub frames_sent: u64,
    /// Frame periods it did not measure in (gated).
    pub frames_suppressed: u64,
    /// Sequence number of the last frame sent.
    pub last_sequence: u64,
    /// Energy spent measuring since start, J.
    pub measuring_energy_j: f64,
    /// Energy spent by the motor since start, J.
    pub motor_energy_j: f64,
    /// Both, J.
    pub energy_j: f64,
}

impl From<&SensorStatus> for StatusLine {
    fn from(s: &SensorStatus) -> Self {
        StatusLine {
            sensor: s.sensor().ok(),
            time_ns: s.time_ns,
            measuring: s.measuring != 0,
            motor_running: s.motor_running != 0,
            frames_sent: s.frames_sent,
            frames_suppressed: s.frames_suppressed,
            last_sequence: s.last_sequence,
            measuring_energy_j: s.measuring_energy_j,
            motor_energy_j: s.motor_energy_j,
            energy_j: s.energy_j(),
        }
    }
}

/// The line `ecofusion echo advisory` prints for each [`ClockGatingAdvisory`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdvisoryLine {
    /// Advisory sequence number.
    pub sequence: u64,
    /// When it was issued, `CLOCK_MONOTONIC` ns.
    pub issued_ns: u64,
    /// How long it holds, ns.
    pub lease_ns: u64,
    /// The sensors asked to stop measuring.
    pub gated: Vec<Sensor>,
    /// Whether this is a probe (gated sensors measure once to refresh the gate's view).
    pub probe: bool,
}

impl From<&ClockGatingAdvisory> for AdvisoryLine {
    fn from(a: &ClockGatingAdvisory) -> Self {
        AdvisoryLine {
            sequence: a.sequence,
            issued_ns: a.issued_ns,
            lease_ns: a.lease_ns,
            gated: a.gated_set().iter().collect(),
            probe: a.probe != 0,
        }
    }
}

/// The line `ecofusion echo context` prints for each [`DrivingContext`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContextLine {
    /// Context sequence number.
    pub sequence: u64,
    /// Publish time, `CLOCK_MONOTONIC` ns.
    pub time_ns: u64,
    /// The scene kind (`null`: a code this build does not know).
    pub scene: Option<SceneKind>,
    /// The scene's wire code, as sent.
    pub scene_code: u32,
}

impl From<&DrivingContext> for ContextLine {
    fn from(c: &DrivingContext) -> Self {
        ContextLine { sequence: c.sequence, time_ns: c.time_ns, scene: c.scene().ok(), scene_code: c.scene }
    }
}

/// The line `ecofusion echo trace` prints for each [`TraceFrame`]: a
/// cycle's stages by name, the decision and the overrun stage.
///
/// ```
/// use ecofusion_service::echo::line::TraceLine;
/// use ecofusion_types::trace::{Excluded, StageKey, StageKind, TraceFrame};
/// use ecofusion_types::Branch;
/// let mut t = TraceFrame { cycle: 3, chosen: 0, decided: 1, ..Default::default() };
/// t.push(StageKey::branch(Branch::Radar), 0.5, 12.0).unwrap();
/// t.set_excluded(0, Excluded::Candidate);
/// t.set_excluded(1, Excluded::Gated);
/// let line = TraceLine::from(&t);
/// assert_eq!(line.stages[0].stage, "branch radar");
/// assert_eq!(line.excluded.get("gated"), Some(&1));
/// let back: TraceLine = serde_json::from_str(&serde_json::to_string(&line).unwrap()).unwrap();
/// assert_eq!(back, line);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceLine {
    /// Service cycle number.
    pub cycle: u64,
    /// When it was published, `CLOCK_MONOTONIC` ns.
    pub publish_time_ns: u64,
    /// The whole cycle, ms (`null` where not finite).
    pub total_ms: Option<f32>,
    /// The stages in run order.
    pub stages: Vec<StageLine>,
    /// The stage the deadline cut short (`null`: none).
    pub overrun: Option<String>,
    /// Whether there was a decision to make.
    pub decided: bool,
    /// φ* (`null`: none).
    pub chosen: Option<u32>,
    /// φ', the feasible configuration of lowest loss (`null`: none).
    pub best: Option<u32>,
    /// What would be chosen were no sensor gated (`null`: none).
    pub wanted: Option<u32>,
    /// How many configurations each reason left out (and `candidate`: how many were candidates).
    pub excluded: BTreeMap<String, u32>,
}

/// One stage of a [`TraceLine`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageLine {
    /// `stem camera@camera_right`, `gate`, `decide`, `branch radar`, `fuse`.
    pub stage: String,
    /// Start, ms after the cycle's start (`null` where not finite).
    pub start_ms: Option<f32>,
    /// Duration, ms (`null` where not finite).
    pub ms: Option<f32>,
}

/// A stage's name (`None`: no stage).
fn stage_label(k: &StageKey) -> Option<String> {
    (*k != StageKey::NONE).then(|| k.to_string())
}

impl From<&TraceFrame> for TraceLine {
    fn from(t: &TraceFrame) -> Self {
        let idx = |v: u32| (v != u32::MAX).then_some(v);
        let mut excluded = BTreeMap::new();
        for i in 0..(t.num_configurations as usize).min(ecofusion_types::trace::MAX_CONFIGURATIONS) {
            let name = t.excluded(i).map_or("unknown", Excluded::name);
            *excluded.entry(name.to_string()).or_insert(0) += 1;
        }
        TraceLine {
            cycle: t.cycle,
            publish_time_ns: t.publish_time_ns,
            total_ms: finite(t.total_ms),
            stages: t
                .stages()
                .iter()
                .map(|s| StageLine { stage: s.key.to_string(), start_ms: finite(s.start_ms), ms: finite(s.ms) })
                .collect(),
            overrun: stage_label(&t.overrun),
            decided: t.decided != 0,
            chosen: idx(t.chosen),
            best: idx(t.best),
            wanted: idx(t.wanted),
            excluded,
        }
    }
}
