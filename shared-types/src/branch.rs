//! The seven detector branches of HydraFusion / EcoFusion.

use crate::{Sensor, SensorSet};
use serde::{Deserialize, Serialize};

vocabulary! {
    /// A detector branch. The discriminant is the branch index used in the
    /// manifest's configurations and the bit in a [`BranchSet`].
    ///
    /// ```
    /// use ecofusion_types::{Branch, BranchFrame, Sensor};
    /// assert_eq!(Branch::RadarLidar.frame(), BranchFrame::Bev);
    /// assert!(Branch::CameraLidar.sensors().contains(Sensor::Lidar));
    /// assert_eq!("camera_both".parse::<Branch>().unwrap().index(), 4);
    /// ```
    pub enum Branch (code "branch", name "branch") {
        /// Radar alone, BEV frame.
        Radar = 0 => "radar",
        /// Left camera alone (its boxes are in the right camera's frame, as
        /// HydraFusion trains it).
        CameraLeft = 1 => "camera_left",
        /// Right camera alone.
        CameraRight = 2 => "camera_right",
        /// Lidar BEV alone.
        Lidar = 3 => "lidar",
        /// Both cameras, early fused.
        CameraBoth = 4 => "camera_both",
        /// Right camera and lidar forward image, early fused.
        CameraLidar = 5 => "camera_lidar",
        /// Radar and lidar BEV, early fused.
        RadarLidar = 6 => "radar_lidar",
    }
}

/// The image frame a branch's boxes are expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BranchFrame {
    /// The right camera's image, pixels.
    CameraRight,
    /// The radar's cartesian bird's-eye view, pixels.
    Bev,
}

impl Branch {
    /// Index in the manifest's branch list and configurations.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The sensors whose frames this branch needs.
    pub const fn sensors(self) -> SensorSet {
        let e = SensorSet::EMPTY;
        match self {
            Branch::Radar => e.with(Sensor::Radar),
            Branch::CameraLeft => e.with(Sensor::CameraLeft),
            Branch::CameraRight => e.with(Sensor::CameraRight),
            Branch::Lidar => e.with(Sensor::Lidar),
            Branch::CameraBoth => e.with(Sensor::CameraLeft).with(Sensor::CameraRight),
            Branch::CameraLidar => e.with(Sensor::CameraRight).with(Sensor::Lidar),
            Branch::RadarLidar => e.with(Sensor::Radar).with(Sensor::Lidar),
        }
    }

    /// The frame its boxes come out in.
    pub const fn frame(self) -> BranchFrame {
        match self {
            Branch::Radar | Branch::Lidar | Branch::RadarLidar => BranchFrame::Bev,
            _ => BranchFrame::CameraRight,
        }
    }
}

/// A configuration φ as a set of branches (bit = branch index), as carried
/// in [`crate::DetectionFrame::branch_mask`].
///
/// ```
/// use ecofusion_types::{Branch, BranchSet, Sensor};
/// let late = BranchSet::from_iter([Branch::Radar, Branch::CameraLeft, Branch::CameraRight, Branch::Lidar]);
/// assert_eq!(late.len(), 4);
/// assert!(late.sensors().contains(Sensor::Radar));
/// assert_eq!(late.to_string(), "radar+camera_left+camera_right+lidar");
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord)]
pub struct BranchSet(u32);

impl BranchSet {
    /// No branch.
    pub const EMPTY: BranchSet = BranchSet(0);

    /// From a wire mask; bits above the seven branches are dropped.
    pub const fn from_bits(bits: u32) -> Self {
        BranchSet(bits & 0b111_1111)
    }
    /// The wire mask.
    pub const fn bits(self) -> u32 {
        self.0
    }
    /// This set plus `b`.
    pub const fn with(self, b: Branch) -> Self {
        BranchSet(self.0 | (1 << b as u32))
    }
    /// Whether `b` is in the set.
    pub const fn contains(self, b: Branch) -> bool {
        self.0 & (1 << b as u32) != 0
    }
    /// Number of branches.
    pub const fn len(self) -> usize {
        self.0.count_ones() as usize
    }
    /// Whether the set is empty.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// The branches in index order.
    pub fn iter(self) -> impl Iterator<Item = Branch> {
        Branch::ALL.into_iter().filter(move |b| self.contains(*b))
    }
    /// Every sensor some branch of the set needs.
    pub fn sensors(self) -> SensorSet {
        self.iter().fold(SensorSet::EMPTY, |s, b| s.union(b.sensors()))
    }
}

impl FromIterator<Branch> for BranchSet {
    fn from_iter<I: IntoIterator<Item = Branch>>(iter: I) -> Self {
        iter.into_iter().fold(BranchSet::EMPTY, BranchSet::with)
    }
}

impl core::fmt::Display for BranchSet {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.is_empty() {
            return f.write_str("none");
        }
        let mut first = true;
        for b in self.iter() {
            if !first {
                f.write_str("+")?;
            }
            f.write_str(b.name())?;
            first = false;
        }
        Ok(())
    }
}
