//! `{ns}/trace`: what one service cycle did, stage by stage, and why the
//! configurations it did not run were left out.
//!
//! The service publishes one [`TraceFrame`] per cycle beside its
//! [`crate::DetectionFrame`] (same `cycle`), so a monitor in another process
//! (`ecofusion echo trace`, a recorder, a dashboard) sees every stage's start
//! and duration, the decision and the stage the deadline cut short, as a
//! type, not a log line.
//!
//! ```
//! use ecofusion_types::trace::{Excluded, StageKey, StageKind, TraceFrame};
//! use ecofusion_types::{Branch, Sensor};
//! let mut t = TraceFrame { cycle: 9, ..Default::default() };
//! t.push(StageKey::stem(1, Sensor::Radar), 0.0, 2.5).unwrap();
//! t.push(StageKey::branch(Branch::Radar), 2.6, 14.0).unwrap();
//! t.set_excluded(3, Excluded::Gated);
//! assert_eq!(t.stages().len(), 2);
//! assert_eq!(t.stages()[1].key().kind(), Ok(StageKind::Branch));
//! assert_eq!(t.excluded(3), Some(Excluded::Gated));
//! assert_eq!(t.excluded(200), None);
//! ```

use crate::manifest::StemKind;
use crate::{Branch, Sensor, UnknownCode};
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Most stages one [`TraceFrame`] holds: five stems, the gate, the decision,
/// seven branches and the fusion are 15; the rest is room.
pub const MAX_STAGES: usize = 24;

/// Most configurations whose exclusion a [`TraceFrame`] holds (|Φ| is 127).
pub const MAX_CONFIGURATIONS: usize = 128;

vocabulary! {
    /// The kind of a cycle's step (paper Alg. 1).
    ///
    /// ```
    /// use ecofusion_types::trace::StageKind;
    /// assert_eq!(StageKind::try_from(3).unwrap(), StageKind::Branch);
    /// ```
    pub enum StageKind (code "stage kind", name "stage kind") {
        /// A stem on one sensor's frame.
        Stem = 0 => "stem",
        /// The gate's predicted losses.
        Gate = 1 => "gate",
        /// Candidates and φ*.
        Decide = 2 => "decide",
        /// One branch of φ*.
        Branch = 3 => "branch",
        /// Weighted boxes fusion.
        Fuse = 4 => "fuse",
    }
}

vocabulary! {
    /// Why a configuration was or was not a candidate.
    ///
    /// ```
    /// use ecofusion_types::trace::Excluded;
    /// assert_eq!("over_budget".parse::<Excluded>().unwrap().code(), 3);
    /// ```
    pub enum Excluded (code "exclusion", name "exclusion") {
        /// A candidate (Φ*): not excluded.
        Candidate = 0 => "candidate",
        /// Needs a gated sensor.
        Gated = 1 => "gated",
        /// Needs a sensor with no fresh frame.
        Stale = 2 => "stale",
        /// Its profiled latency exceeds the time left.
        OverBudget = 3 => "over_budget",
        /// No finite predicted loss.
        NoPrediction = 4 => "no_prediction",
        /// Feasible, but more than γ above the best.
        OutsideGamma = 5 => "outside_gamma",
    }
}

/// Which stage: its kind and, for stems and branches, what it ran on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct StageKey {
    /// [`StageKind`] code; `u32::MAX` for none.
    pub kind: u32,
    /// Stems: the manifest's stem kind, as its index in
    /// `ecofusion_types::manifest::StemKind::ALL`; else `u32::MAX`.
    pub stem: u32,
    /// Stems: the [`Sensor`] code; branches: the [`Branch`] code; else `u32::MAX`.
    pub subject: u32,
}

impl StageKey {
    /// No stage.
    pub const NONE: StageKey = StageKey { kind: u32::MAX, stem: u32::MAX, subject: u32::MAX };

    /// A stem (by its index in `StemKind::ALL`) on a sensor.
    pub const fn stem(stem_index: u32, sensor: Sensor) -> Self {
        StageKey { kind: StageKind::Stem.code(), stem: stem_index, subject: sensor.code() }
    }
    /// A branch.
    pub const fn branch(b: Branch) -> Self {
        StageKey { kind: StageKind::Branch.code(), stem: u32::MAX, subject: b.code() }
    }
    /// The gate, the decision or the fusion.
    pub const fn step(kind: StageKind) -> Self {
        StageKey { kind: kind.code(), stem: u32::MAX, subject: u32::MAX }
    }
    /// The kind.
    pub fn kind(&self) -> Result<StageKind, UnknownCode> {
        StageKind::try_from(self.kind)
    }
    /// The sensor of a stem.
    pub fn sensor(&self) -> Option<Sensor> {
        (self.kind == StageKind::Stem.code()).then(|| Sensor::try_from(self.subject).ok()).flatten()
    }
    /// The branch of a branch stage.
    pub fn branch_of(&self) -> Option<Branch> {
        (self.kind == StageKind::Branch.code()).then(|| Branch::try_from(self.subject).ok()).flatten()
    }
}

impl Default for StageKey {
    fn default() -> Self {
        StageKey::NONE
    }
}

impl core::fmt::Display for StageKey {
    /// As the service's stages display: `stem Camera@camera_right`, `gate`,
    /// `decide`, `branch radar`, `fuse`; `none` for [`StageKey::NONE`], `?`
    /// for a code this build does not know.
    ///
    /// ```
    /// use ecofusion_types::trace::StageKey;
    /// use ecofusion_types::{Branch, Sensor};
    /// assert_eq!(StageKey::stem(0, Sensor::CameraRight).to_string(), "stem Camera@camera_right");
    /// assert_eq!(StageKey::branch(Branch::RadarLidar).to_string(), "branch radar_lidar");
    /// assert_eq!(StageKey::NONE.to_string(), "none");
    /// ```
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if *self == StageKey::NONE {
            return f.write_str("none");
        }
        match self.kind() {
            Ok(StageKind::Stem) => {
                match StemKind::ALL.get(self.stem as usize) {
                    Some(k) => write!(f, "stem {k:?}@")?,
                    None => f.write_str("stem ?@")?,
                }
                f.write_str(self.sensor().map_or("?", Sensor::name))
            }
            Ok(StageKind::Branch) => write!(f, "branch {}", self.branch_of().map_or("?", Branch::name)),
            Ok(k) => f.write_str(k.name()),
            Err(_) => f.write_str("?"),
        }
    }
}

/// One stage run.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct StageRecord {
    /// Which stage.
    pub key: StageKey,
    /// Start, ms after the cycle's start.
    pub start_ms: f32,
    /// Duration, ms.
    pub ms: f32,
}

impl StageRecord {
    /// Which stage.
    pub fn key(&self) -> StageKey {
        self.key
    }
}

/// Returned by [`TraceFrame::push`] when [`MAX_STAGES`] are recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("trace frame full ({MAX_STAGES} stages)")]
pub struct TraceFrameFull;

/// `{ns}/trace`: one service cycle's stages and decision.
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("ecofusion::TraceFrame")]
pub struct TraceFrame {
    /// Service cycle number (the [`crate::DetectionFrame`] of the same cycle has it too).
    pub cycle: u64,
    /// When the trace was published, `CLOCK_MONOTONIC` ns.
    pub publish_time_ns: u64,
    /// The whole cycle, ms.
    pub total_ms: f32,
    /// Valid entries in `stages`.
    pub num_stages: u32,
    /// The stage the deadline cut short ([`StageKey::NONE`]: none).
    pub overrun: StageKey,
    /// 1 when there was a decision to make (a fresh frame), else 0.
    pub decided: u32,
    /// φ*, an index in the manifest's Φ, or `u32::MAX`.
    pub chosen: u32,
    /// φ', the feasible configuration of lowest loss, or `u32::MAX`.
    pub best: u32,
    /// What would be chosen were no sensor gated, or `u32::MAX`.
    pub wanted: u32,
    /// Configurations in Φ (the valid entries of `excluded`).
    pub num_configurations: u32,
    /// Reserved, zero.
    pub reserved: [u32; 2],
    /// The stages in run order; the first `num_stages` are valid.
    pub stages: [StageRecord; MAX_STAGES],
    /// Per configuration, an [`Excluded`] code (0: a candidate).
    pub excluded: [u8; MAX_CONFIGURATIONS],
}

impl Default for TraceFrame {
    fn default() -> Self {
        let mut t = Self::zeroed();
        t.overrun = StageKey::NONE;
        t.chosen = u32::MAX;
        t.best = u32::MAX;
        t.wanted = u32::MAX;
        t
    }
}

impl TraceFrame {
    /// The recorded stages.
    pub fn stages(&self) -> &[StageRecord] {
        &self.stages[..(self.num_stages as usize).min(MAX_STAGES)]
    }

    /// Appends a stage.
    pub fn push(&mut self, key: StageKey, start_ms: f32, ms: f32) -> Result<(), TraceFrameFull> {
        let n = self.num_stages as usize;
        if n >= MAX_STAGES {
            return Err(TraceFrameFull);
        }
        self.stages[n] = StageRecord { key, start_ms, ms };
        self.num_stages += 1;
        Ok(())
    }

    /// Why configuration `i` was left out (`Candidate`: it was not); `None`
    /// past `num_configurations` or for a code this build does not know.
    pub fn excluded(&self, i: usize) -> Option<Excluded> {
        if i >= (self.num_configurations as usize).min(MAX_CONFIGURATIONS) {
            return None;
        }
        Excluded::try_from(u32::from(self.excluded[i])).ok()
    }

    /// Records configuration `i`'s exclusion (growing `num_configurations`);
    /// ignored past [`MAX_CONFIGURATIONS`].
    pub fn set_excluded(&mut self, i: usize, why: Excluded) {
        if i < MAX_CONFIGURATIONS {
            self.excluded[i] = why.code() as u8;
            self.num_configurations = self.num_configurations.max(i as u32 + 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_fixed_and_padding_free() {
        // Pod already refuses padding; the size is the contract between processes.
        assert_eq!(std::mem::size_of::<StageKey>(), 12);
        assert_eq!(std::mem::size_of::<StageRecord>(), 20);
        assert_eq!(std::mem::size_of::<TraceFrame>(), 16 + 8 + 12 + 28 + 20 * MAX_STAGES + MAX_CONFIGURATIONS);
    }

    #[test]
    fn a_full_frame_refuses_more_and_bad_codes_read_as_none() {
        let mut t = TraceFrame::default();
        for i in 0..MAX_STAGES {
            t.push(StageKey::step(StageKind::Fuse), i as f32, 1.0).unwrap();
        }
        assert_eq!(t.push(StageKey::step(StageKind::Gate), 0.0, 1.0), Err(TraceFrameFull));
        assert_eq!(t.stages().len(), MAX_STAGES);
        t.num_stages = 1000; // a corrupt count never reads past the array
        assert_eq!(t.stages().len(), MAX_STAGES);
        t.set_excluded(0, Excluded::Stale);
        t.excluded[0] = 77;
        assert_eq!(t.excluded(0), None);
        assert!(StageKey { kind: 9, ..StageKey::NONE }.kind().is_err());
        assert_eq!(StageKey::stem(0, Sensor::Lidar).sensor(), Some(Sensor::Lidar));
        assert_eq!(StageKey::branch(Branch::Lidar).branch_of(), Some(Branch::Lidar));
        assert_eq!(StageKey::branch(Branch::Lidar).sensor(), None);
    }
}
