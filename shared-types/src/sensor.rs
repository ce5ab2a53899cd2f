//! The sensors of the rig (RADIATE's), their frame geometry, rates and power.

use crate::UnknownCode;
use serde::{Deserialize, Serialize};

vocabulary! {
    /// One physical sensor of the rig. The discriminant is the wire code and the
    /// bit in a [`SensorSet`].
    ///
    /// ```
    /// use ecofusion_types::Sensor;
    /// assert_eq!("lidar".parse::<Sensor>().unwrap(), Sensor::Lidar);
    /// assert_eq!(Sensor::try_from(3).unwrap(), Sensor::Radar);
    /// assert!(!Sensor::CameraLeft.gateable());
    /// ```
    pub enum Sensor (code "sensor", name "sensor") {
        /// ZED stereo, left eye, RGB8 672x376 at 15 Hz.
        CameraLeft = 0 => "camera_left",
        /// ZED stereo, right eye, RGB8 672x376 at 15 Hz. The camera-frame
        /// detections are expressed in this camera's image.
        CameraRight = 1 => "camera_right",
        /// Velodyne HDL-32E, points `x, y, z, intensity, ring` at 10 Hz.
        Lidar = 2 => "lidar",
        /// Navtech CTS350-X, cartesian Gray8 1152x1152 at 4 Hz.
        Radar = 3 => "radar",
    }
}

/// How a frame's payload bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum Encoding {
    /// 3 bytes per pixel, row-major, `stride` bytes per row.
    Rgb8 = 1,
    /// 1 byte per pixel, row-major, `stride` bytes per row.
    Gray8 = 2,
    /// A packed array of [`crate::LidarPoint`] (20 bytes each).
    PointsXyzir = 3,
}

impl Encoding {
    /// Bytes per pixel (images) or per point (point clouds).
    pub const fn bytes_per_element(self) -> usize {
        match self {
            Encoding::Rgb8 => 3,
            Encoding::Gray8 => 1,
            Encoding::PointsXyzir => core::mem::size_of::<crate::LidarPoint>(),
        }
    }
}

impl TryFrom<u32> for Encoding {
    type Error = UnknownCode;
    fn try_from(code: u32) -> Result<Self, Self::Error> {
        match code {
            1 => Ok(Encoding::Rgb8),
            2 => Ok(Encoding::Gray8),
            3 => Ok(Encoding::PointsXyzir),
            _ => Err(UnknownCode { kind: "encoding", code }),
        }
    }
}

/// The declared shape of a sensor's frames: what the service validates every
/// header against, and what sizes the sensor's shared-memory service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SensorGeometry {
    /// A fixed-size image.
    Image {
        /// Pixel encoding.
        encoding: Encoding,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// A point cloud of at most `max_points` points.
    Points {
        /// The most points one frame may carry.
        max_points: u32,
    },
}

impl SensorGeometry {
    /// The largest payload a frame of this sensor may have, in bytes (images
    /// are tightly packed: stride = width x bytes per pixel).
    pub const fn max_payload_bytes(&self) -> usize {
        match *self {
            SensorGeometry::Image { encoding, width, height } => {
                width as usize * height as usize * encoding.bytes_per_element()
            }
            SensorGeometry::Points { max_points } => max_points as usize * Encoding::PointsXyzir.bytes_per_element(),
        }
    }

    /// The payload encoding.
    pub const fn encoding(&self) -> Encoding {
        match *self {
            SensorGeometry::Image { encoding, .. } => encoding,
            SensorGeometry::Points { .. } => Encoding::PointsXyzir,
        }
    }
}

/// Most points one lidar frame may carry. An HDL-32E returns about 70 000
/// points per revolution; this leaves room for clutter.
pub const LIDAR_MAX_POINTS: u32 = 131_072;

impl Sensor {
    /// Index into per-sensor arrays (`[T; 4]`), equal to the wire code.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The RADIATE folder holding this sensor's frames.
    pub const fn radiate_folder(self) -> &'static str {
        match self {
            Sensor::CameraLeft => "zed_left",
            Sensor::CameraRight => "zed_right",
            Sensor::Lidar => "velo_lidar",
            Sensor::Radar => "Navtech_Cartesian",
        }
    }

    /// Declared frame geometry.
    pub const fn geometry(self) -> SensorGeometry {
        match self {
            Sensor::CameraLeft | Sensor::CameraRight => {
                SensorGeometry::Image { encoding: Encoding::Rgb8, width: 672, height: 376 }
            }
            Sensor::Lidar => SensorGeometry::Points { max_points: LIDAR_MAX_POINTS },
            Sensor::Radar => SensorGeometry::Image { encoding: Encoding::Gray8, width: 1152, height: 1152 },
        }
    }

    /// Nominal frame rate in Hz (RADIATE's).
    pub const fn rate_hz(self) -> f64 {
        match self {
            Sensor::CameraLeft | Sensor::CameraRight => 15.0,
            Sensor::Lidar => 10.0,
            Sensor::Radar => 4.0,
        }
    }

    /// Nominal frame period in nanoseconds.
    pub const fn period_ns(self) -> u64 {
        match self {
            Sensor::CameraLeft | Sensor::CameraRight => 66_666_667,
            Sensor::Lidar => 100_000_000,
            Sensor::Radar => 250_000_000,
        }
    }

    /// Power drawn while measuring, excluding the motor, in watts
    /// (docs/design.md §6: Navtech 24 W total with a 2.4 W motor, HDL-32E 12 W with
    /// a 2.4 W motor, ZED 1.9 W for the stereo pair, split evenly per eye).
    pub const fn measuring_power_w(self) -> f64 {
        match self {
            Sensor::CameraLeft | Sensor::CameraRight => 0.95,
            Sensor::Lidar => 9.6,
            Sensor::Radar => 21.6,
        }
    }

    /// Power of the spinning motor in watts (drawn whether or not gated).
    pub const fn motor_power_w(self) -> f64 {
        match self {
            Sensor::CameraLeft | Sensor::CameraRight => 0.0,
            Sensor::Lidar => 2.4,
            Sensor::Radar => 2.4,
        }
    }

    /// Whether the advisory may gate this sensor (cameras are never gated).
    pub const fn gateable(self) -> bool {
        matches!(self, Sensor::Lidar | Sensor::Radar)
    }

    /// Sensor energy of one frame period in joules: (P_meas + P_motor) / f
    /// when measuring, P_motor / f when gated.
    ///
    /// ```
    /// use ecofusion_types::Sensor;
    /// assert!((Sensor::Radar.frame_energy_j(true) - 6.0).abs() < 1e-9);
    /// assert!((Sensor::Radar.frame_energy_j(false) - 0.6).abs() < 1e-9);
    /// ```
    pub fn frame_energy_j(self, measuring: bool) -> f64 {
        let p = if measuring { self.measuring_power_w() + self.motor_power_w() } else { self.motor_power_w() };
        p / self.rate_hz()
    }
}

/// A set of sensors as a bit mask (bit = wire code), as carried on the wire.
///
/// ```
/// use ecofusion_types::{Sensor, SensorSet};
/// let s = SensorSet::EMPTY.with(Sensor::Radar).with(Sensor::Lidar);
/// assert!(s.contains(Sensor::Radar));
/// assert_eq!(s.iter().collect::<Vec<_>>(), vec![Sensor::Lidar, Sensor::Radar]);
/// assert_eq!(SensorSet::from_bits(s.bits()), s);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct SensorSet(u32);

impl SensorSet {
    /// No sensor.
    pub const EMPTY: SensorSet = SensorSet(0);
    /// Every sensor.
    pub const ALL: SensorSet = SensorSet(0b1111);

    /// From a wire mask; bits above the known sensors are dropped.
    pub const fn from_bits(bits: u32) -> Self {
        SensorSet(bits & 0b1111)
    }
    /// The wire mask.
    pub const fn bits(self) -> u32 {
        self.0
    }
    /// This set plus `s`.
    pub const fn with(self, s: Sensor) -> Self {
        SensorSet(self.0 | (1 << s as u32))
    }
    /// This set without `s`.
    pub const fn without(self, s: Sensor) -> Self {
        SensorSet(self.0 & !(1 << s as u32))
    }
    /// Whether `s` is in the set.
    pub const fn contains(self, s: Sensor) -> bool {
        self.0 & (1 << s as u32) != 0
    }
    /// Whether every sensor of `other` is in this set.
    pub const fn is_superset(self, other: SensorSet) -> bool {
        self.0 & other.0 == other.0
    }
    /// Union.
    pub const fn union(self, other: SensorSet) -> Self {
        SensorSet(self.0 | other.0)
    }
    /// Intersection.
    pub const fn intersection(self, other: SensorSet) -> Self {
        SensorSet(self.0 & other.0)
    }
    /// Whether the set is empty.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// The sensors in wire-code order.
    pub fn iter(self) -> impl Iterator<Item = Sensor> {
        Sensor::ALL.into_iter().filter(move |s| self.contains(*s))
    }
}

impl FromIterator<Sensor> for SensorSet {
    fn from_iter<I: IntoIterator<Item = Sensor>>(iter: I) -> Self {
        iter.into_iter().fold(SensorSet::EMPTY, SensorSet::with)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip() {
        for s in Sensor::ALL {
            assert_eq!(Sensor::try_from(s as u32).unwrap(), s);
            assert_eq!(s.name().parse::<Sensor>().unwrap(), s);
        }
        assert!(Sensor::try_from(4).is_err());
        assert!("sonar".parse::<Sensor>().is_err());
    }

    #[test]
    fn payload_sizes() {
        assert_eq!(Sensor::CameraLeft.geometry().max_payload_bytes(), 672 * 376 * 3);
        assert_eq!(Sensor::Lidar.geometry().max_payload_bytes(), 131_072 * 20);
    }

    #[test]
    fn sensor_energy_matches_design() {
        // Lidar: (9.6 + 2.4) W / 10 Hz = 1.2 J measuring, 0.24 J gated.
        assert!((Sensor::Lidar.frame_energy_j(true) - 1.2).abs() < 1e-12);
        assert!((Sensor::Lidar.frame_energy_j(false) - 0.24).abs() < 1e-12);
        // Camera pair: 1.9 W / 15 Hz in total.
        let cams = Sensor::CameraLeft.frame_energy_j(true) + Sensor::CameraRight.frame_energy_j(true);
        assert!((cams - 1.9 / 15.0).abs() < 1e-12);
    }
}
