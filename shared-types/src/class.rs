//! Object classes (RADIATE's eight), labels 1..=8 (0 is background).

use crate::{UnknownCode, UnknownName};
use serde::{Deserialize, Serialize};

/// An object class. The discriminant is the detector label.
///
/// ```
/// use ecofusion_types::ObjectClass;
/// assert_eq!(ObjectClass::try_from(1).unwrap(), ObjectClass::Car);
/// assert_eq!("group_of_pedestrians".parse::<ObjectClass>().unwrap().label(), 8);
/// assert_eq!(ObjectClass::Bus.height_m(), 3.0);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum ObjectClass {
    /// Passenger car.
    Car = 1,
    /// Van.
    Van = 2,
    /// Truck.
    Truck = 3,
    /// Bus.
    Bus = 4,
    /// Motorbike with rider.
    Motorbike = 5,
    /// Bicycle with rider.
    Bicycle = 6,
    /// A single pedestrian.
    Pedestrian = 7,
    /// A group of pedestrians annotated as one object.
    GroupOfPedestrians = 8,
}

impl ObjectClass {
    /// Every class, in label order.
    pub const ALL: [ObjectClass; 8] = [
        ObjectClass::Car,
        ObjectClass::Van,
        ObjectClass::Truck,
        ObjectClass::Bus,
        ObjectClass::Motorbike,
        ObjectClass::Bicycle,
        ObjectClass::Pedestrian,
        ObjectClass::GroupOfPedestrians,
    ];

    /// RADIATE's `class_name`.
    pub const fn name(self) -> &'static str {
        match self {
            ObjectClass::Car => "car",
            ObjectClass::Van => "van",
            ObjectClass::Truck => "truck",
            ObjectClass::Bus => "bus",
            ObjectClass::Motorbike => "motorbike",
            ObjectClass::Bicycle => "bicycle",
            ObjectClass::Pedestrian => "pedestrian",
            ObjectClass::GroupOfPedestrians => "group_of_pedestrians",
        }
    }

    /// Detector label (1..=8).
    pub const fn label(self) -> u32 {
        self as u32
    }

    /// Assumed object height in metres for the pseudo-3D BEV-to-camera
    /// projection (HydraFusion's values, docs/design.md §5).
    pub const fn height_m(self) -> f32 {
        match self {
            ObjectClass::Car => 1.5,
            ObjectClass::Van => 2.0,
            ObjectClass::Truck => 2.5,
            ObjectClass::Bus => 3.0,
            ObjectClass::Motorbike => 1.5,
            ObjectClass::Bicycle => 1.5,
            ObjectClass::Pedestrian => 1.8,
            ObjectClass::GroupOfPedestrians => 1.8,
        }
    }
}

impl TryFrom<u32> for ObjectClass {
    type Error = UnknownCode;
    fn try_from(label: u32) -> Result<Self, Self::Error> {
        if (1..=8).contains(&label) {
            Ok(ObjectClass::ALL[label as usize - 1])
        } else {
            Err(UnknownCode { kind: "class label", code: label })
        }
    }
}

impl core::str::FromStr for ObjectClass {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ObjectClass::ALL.into_iter().find(|x| x.name() == s).ok_or_else(|| UnknownName {
            kind: "class",
            name: s.to_owned(),
            expected: ObjectClass::ALL.map(ObjectClass::name).join(", "),
        })
    }
}

impl core::fmt::Display for ObjectClass {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}
