//! The energy and latency model E(φ) (docs/design.md §6) from one of the pack's
//! energy profiles (`px2`, the paper's Table 2, or `host`, measured by
//! [`profile`]).
//!
//! E(φ) = Σ energies of the stem runs φ needs + Σ energies of φ's branches;
//! a stem run is a (stem, sensor) pair, so the camera stem counts once per
//! camera. The gate is not counted (the paper measured it under 0.005 J).
//! The same sums over latencies give the profiled latency the optimizer
//! checks against the time left.

pub mod profile;

use ecofusion_types::manifest::{Cost, EnergyProfile, Manifest, StemKind};
use ecofusion_types::{Branch, BranchSet, Sensor};

/// One stem applied to one sensor's frame.
pub type StemRun = (StemKind, Sensor);

/// Costs of stems and branches on one platform, and which stem runs each
/// branch needs (from the manifest's branch inputs).
#[derive(Debug, Clone)]
pub struct CostModel {
    profile_name: String,
    stems: Vec<(StemKind, Cost)>,
    branches: [Cost; 7],
    branch_stems: [Vec<StemRun>; 7],
}

/// A profile lacks a figure (cannot happen after `Manifest::validate`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("energy profile `{profile}` has no cost for {what}")]
pub struct MissingCost {
    /// Profile name.
    pub profile: String,
    /// What lacks a cost.
    pub what: String,
}

impl CostModel {
    /// The model for `profile` (named `name`) of `manifest`.
    pub fn new(manifest: &Manifest, name: &str, profile: &EnergyProfile) -> Result<Self, MissingCost> {
        let miss = |what: String| MissingCost { profile: name.into(), what };
        let mut stems = Vec::new();
        for k in StemKind::ALL {
            stems.push((k, *profile.stems.get(&k).ok_or_else(|| miss(format!("stem {k:?}")))?));
        }
        let mut branches = [Cost { latency_ms: 0.0, energy_j: 0.0 }; 7];
        let mut branch_stems: [Vec<StemRun>; 7] = Default::default();
        for b in Branch::ALL {
            branches[b.index()] = *profile.branches.get(&b).ok_or_else(|| miss(format!("branch {b}")))?;
            if let Some(spec) = manifest.branches.get(b.index()) {
                for i in &spec.inputs {
                    let run = (i.stem, i.sensor);
                    if !branch_stems[b.index()].contains(&run) {
                        branch_stems[b.index()].push(run);
                    }
                }
            }
        }
        Ok(CostModel { profile_name: name.into(), stems, branches, branch_stems })
    }

    /// The profile's name.
    pub fn profile_name(&self) -> &str {
        &self.profile_name
    }

    /// Cost of one run of stem `k`.
    pub fn stem_cost(&self, k: StemKind) -> Cost {
        self.stems.iter().find(|(s, _)| *s == k).map(|(_, c)| *c).unwrap_or(Cost { latency_ms: 0.0, energy_j: 0.0 })
    }

    /// Cost of branch `b` (after its stems).
    pub fn branch_cost(&self, b: Branch) -> Cost {
        self.branches[b.index()]
    }

    /// The distinct stem runs `phi`'s branches need, in first-use order.
    pub fn stem_runs(&self, phi: BranchSet) -> Vec<StemRun> {
        let mut v: Vec<StemRun> = Vec::new();
        for b in phi.iter() {
            for r in &self.branch_stems[b.index()] {
                if !v.contains(r) {
                    v.push(*r);
                }
            }
        }
        v
    }

    /// E(φ), joules: φ's stem runs plus its branches.
    pub fn energy_j(&self, phi: BranchSet) -> f64 {
        self.energy_of_run(&self.stem_runs(phi), phi)
    }

    /// Energy of what actually ran: `stems` plus `branches`, joules.
    pub fn energy_of_run(&self, stems: &[StemRun], branches: BranchSet) -> f64 {
        stems.iter().map(|(k, _)| self.stem_cost(*k).energy_j).sum::<f64>()
            + branches.iter().map(|b| self.branches[b.index()].energy_j).sum::<f64>()
            + 0.0 // an empty f64 sum is -0.0
    }

    /// Profiled latency still needed to run φ when the stem runs in `done`
    /// already ran this cycle, milliseconds.
    pub fn remaining_latency_ms(&self, phi: BranchSet, done: &[StemRun]) -> f64 {
        self.stem_runs(phi)
            .iter()
            .filter(|r| !done.contains(r))
            .map(|(k, _)| self.stem_cost(*k).latency_ms)
            .sum::<f64>()
            + phi.iter().map(|b| self.branches[b.index()].latency_ms).sum::<f64>()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use ecofusion_types::manifest::{BranchSpec, FeatureInput, TensorSpec};
    use std::collections::BTreeMap;

    /// The paper's Table 2 per-model figures (docs/design.md §6).
    pub(crate) fn px2() -> EnergyProfile {
        let cam = Cost { latency_ms: 4.9, energy_j: 0.217 };
        let other = Cost { latency_ms: 5.2, energy_j: 0.226 };
        EnergyProfile {
            platform_power_w: 45.4,
            stems: BTreeMap::from([
                (StemKind::Camera, cam),
                (StemKind::Radar, other),
                (StemKind::LidarBev, other),
                (StemKind::LidarForward, other),
            ]),
            branches: Branch::ALL.into_iter().map(|b| (b, Cost { latency_ms: 16.7, energy_j: 0.728 })).collect(),
            source: "test".into(),
        }
    }

    pub(crate) fn branch_inputs(b: Branch) -> Vec<(StemKind, Sensor)> {
        use Sensor::*;
        use StemKind::*;
        match b {
            Branch::Radar => vec![(StemKind::Radar, Sensor::Radar)],
            Branch::CameraLeft => vec![(Camera, CameraLeft)],
            Branch::CameraRight => vec![(Camera, CameraRight)],
            Branch::Lidar => vec![(LidarBev, Lidar)],
            Branch::CameraBoth => vec![(Camera, CameraLeft), (Camera, CameraRight)],
            Branch::CameraLidar => vec![(Camera, CameraRight), (LidarForward, Lidar)],
            Branch::RadarLidar => vec![(StemKind::Radar, Sensor::Radar), (LidarBev, Lidar)],
        }
    }

    pub(crate) fn branch_specs() -> Vec<BranchSpec> {
        Branch::ALL
            .into_iter()
            .map(|b| BranchSpec {
                branch: b,
                file: format!("{b}.onnx"),
                frame: b.frame(),
                inputs: branch_inputs(b)
                    .into_iter()
                    .map(|(stem, sensor)| FeatureInput {
                        stem,
                        sensor,
                        tensor: TensorSpec {
                            name: format!("{sensor}"),
                            dtype: ecofusion_types::manifest::DType::Float32,
                            shape: vec![1, 4, 8, 8],
                        },
                    })
                    .collect(),
                outputs: vec![],
                frame_size: [672, 376],
            })
            .collect()
    }

    fn model() -> CostModel {
        let specs = branch_specs();
        let mut branch_stems: [Vec<StemRun>; 7] = Default::default();
        for (i, s) in specs.iter().enumerate() {
            branch_stems[i] = s.inputs.iter().map(|x| (x.stem, x.sensor)).collect();
        }
        let p = px2();
        let stems = StemKind::ALL.into_iter().map(|k| (k, p.stems[&k])).collect();
        let branches = Branch::ALL.map(|b| p.branches[&b]);
        CostModel { profile_name: "px2".into(), stems, branches, branch_stems }
    }

    #[test]
    fn table2_rows() {
        let m = model();
        let one = |b| BranchSet::EMPTY.with(b);
        // Single camera: 0.217 + 0.728 = 0.945 J (Table 2).
        assert!((m.energy_j(one(Branch::CameraLeft)) - 0.945).abs() < 1e-9);
        assert!((m.energy_j(one(Branch::Radar)) - 0.954).abs() < 1e-9);
        // Late fusion: the four single rows, 3.798 J.
        let late = BranchSet::from_iter([Branch::Radar, Branch::CameraLeft, Branch::CameraRight, Branch::Lidar]);
        assert!((m.energy_j(late) - 3.798).abs() < 1e-9);
        // Shared stems count once: camera_right + camera_both runs two camera stems, two branches.
        let s = BranchSet::from_iter([Branch::CameraRight, Branch::CameraBoth]);
        assert!((m.energy_j(s) - (2.0 * 0.217 + 2.0 * 0.728)).abs() < 1e-9);
        // Latency left when the right camera's stem already ran.
        let l = m.remaining_latency_ms(one(Branch::CameraBoth), &[(StemKind::Camera, Sensor::CameraRight)]);
        assert!((l - (4.9 + 16.7)).abs() < 1e-9);
    }
}
