//! The per-cycle perception step the service loop calls, as a trait, so the
//! loop (ingest, publish, advisory) knows nothing of models and tests can
//! plug in a pipeline of their own.
//!
//! Data flows one way: ingest hands a [`CycleInput`] of borrowed frame views
//! (the bytes inside the iceoryx2 samples, never copied) to
//! [`Pipeline::process`], which returns a [`CycleOutput`] the loop publishes
//! and feeds to the advisory policy.

pub mod trace;

use ecofusion_types::{BranchSet, Detection, FrameHeader, SceneKind, Sensor, SensorSet};
use std::time::Instant;
pub use trace::{CycleTrace, Monitor, Stage};

/// One sensor frame as the pipeline sees it: the validated header and the
/// payload bytes, borrowed from the shared-memory sample.
#[derive(Debug, Clone, Copy)]
pub struct SensorView<'a> {
    /// The validated header.
    pub header: &'a FrameHeader,
    /// The payload, exactly `header.expected_payload_len()` bytes, pointing
    /// into shared memory.
    pub payload: &'a [u8],
}

/// Everything one cycle may use.
#[derive(Debug, Clone, Copy)]
pub struct CycleInput<'a> {
    /// Service cycle number.
    pub cycle: u64,
    /// When the cycle started.
    pub started: Instant,
    /// When its output must be published.
    pub deadline: Instant,
    /// The newest fresh frame of each measuring sensor, by [`Sensor::index`].
    pub frames: [Option<SensorView<'a>>; 4],
    /// Sensors gated by the advisory in force.
    pub gated: SensorSet,
    /// The driving context, if a context source publishes one.
    pub scene: Option<SceneKind>,
}

impl<'a> CycleInput<'a> {
    /// The frame of `s`, if one is fresh.
    pub fn frame(&self, s: Sensor) -> Option<&SensorView<'a>> {
        self.frames[s.index()].as_ref()
    }
    /// The sensors with a fresh frame this cycle.
    pub fn available(&self) -> SensorSet {
        Sensor::ALL.into_iter().filter(|s| self.frames[s.index()].is_some()).collect()
    }
}

/// What the pipeline decided and detected in one cycle.
#[derive(Debug, Clone, Default)]
pub struct CycleOutput {
    /// Fused detections in the right camera's image.
    pub detections: Vec<Detection>,
    /// Index of the chosen configuration in Φ, if one ran.
    pub configuration: Option<u32>,
    /// The branches run.
    pub branches: BranchSet,
    /// Sensors whose frames were used.
    pub sensors_used: SensorSet,
    /// Sensors the unconstrained optimum (gated sensors treated as
    /// available) would use: the advisory policy ungates these and gates
    /// what stays out of this set for the hold window.
    pub sensors_wanted: SensorSet,
    /// Predicted fusion loss of the chosen configuration.
    pub predicted_loss: Option<f32>,
    /// Energy of the chosen configuration, joules.
    pub energy_j: f32,
    /// Gate code as in `DetectionFrame::gate`.
    pub gate: u32,
    /// What ran, when, what was decided, and the stage that overran the
    /// deadline, if any (the frame is then published flagged late with what
    /// finished).
    pub trace: CycleTrace,
}

impl CycleOutput {
    /// The stage the deadline terminated, if any.
    pub fn overrun_stage(&self) -> Option<Stage> {
        self.trace.overrun
    }
}

/// A per-cycle perception step.
pub trait Pipeline {
    /// The error a cycle can fail with. A failed cycle publishes nothing
    /// invented: the loop logs it, counts it and goes on.
    type Error: std::error::Error + Send + Sync + 'static;

    /// Runs one cycle.
    fn process(&mut self, input: &CycleInput<'_>) -> Result<CycleOutput, Self::Error>;
}
