//! Driving-context scene kinds (RADIATE's sequence types).

use crate::{UnknownCode, UnknownName};
use serde::{Deserialize, Serialize};

/// The eight scene kinds of RADIATE. The discriminant is the wire code.
///
/// ```
/// use ecofusion_types::SceneKind;
/// assert_eq!("fog".parse::<SceneKind>().unwrap(), SceneKind::Fog);
/// assert!(SceneKind::Fog.bad_weather());
/// assert!(!SceneKind::Motorway.bad_weather());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum SceneKind {
    /// Dense urban traffic, parked cars, pedestrians.
    City = 0,
    /// Fog: cameras and lidar lose range.
    Fog = 1,
    /// A junction with crossing traffic.
    Junction = 2,
    /// Multi-lane, fast.
    Motorway = 3,
    /// Night: dark images, glare.
    Night = 4,
    /// Rain: streaks, blur, lidar clutter.
    Rain = 5,
    /// Rural roads: sparse traffic, bicycles.
    Rural = 6,
    /// Snow: flakes, low contrast, lidar clutter.
    Snow = 7,
}

impl SceneKind {
    /// Every scene kind, in wire-code order.
    pub const ALL: [SceneKind; 8] = [
        SceneKind::City,
        SceneKind::Fog,
        SceneKind::Junction,
        SceneKind::Motorway,
        SceneKind::Night,
        SceneKind::Rain,
        SceneKind::Rural,
        SceneKind::Snow,
    ];

    /// The name used in `meta.json`'s `type`, CLI flags and the manifest.
    pub const fn name(self) -> &'static str {
        match self {
            SceneKind::City => "city",
            SceneKind::Fog => "fog",
            SceneKind::Junction => "junction",
            SceneKind::Motorway => "motorway",
            SceneKind::Night => "night",
            SceneKind::Rain => "rain",
            SceneKind::Rural => "rural",
            SceneKind::Snow => "snow",
        }
    }

    /// Whether RADIATE files this kind under bad weather (fog, night, rain,
    /// snow): its training sequences go to `train_good_and_bad_weather`.
    pub const fn bad_weather(self) -> bool {
        matches!(self, SceneKind::Fog | SceneKind::Night | SceneKind::Rain | SceneKind::Snow)
    }
}

impl TryFrom<u32> for SceneKind {
    type Error = UnknownCode;
    fn try_from(code: u32) -> Result<Self, Self::Error> {
        SceneKind::ALL.get(code as usize).copied().ok_or(UnknownCode { kind: "scene", code })
    }
}

impl core::str::FromStr for SceneKind {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        SceneKind::ALL.into_iter().find(|x| x.name() == s).ok_or_else(|| UnknownName {
            kind: "scene kind",
            name: s.to_owned(),
            expected: SceneKind::ALL.map(SceneKind::name).join(", "),
        })
    }
}

impl core::fmt::Display for SceneKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}
