//! The simulator's per-sensor ground truth, `annotations/sensor_truth.json`,
//! which RADIATE itself lacks (schema in `docs/simulator.md`), and the
//! `difficult` rule (docs/design.md §7) shared by the simulator and the reader.

use super::annotations::BevBox;
use ecofusion_types::ObjectClass;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Path of the per-sensor truth file inside a sequence.
pub const SENSOR_TRUTH_FILE: &str = "annotations/sensor_truth.json";
/// The `format` value the file carries.
pub const SENSOR_TRUTH_FORMAT: &str = "ecofusion-sensor-truth";
/// The schema version this build writes and reads.
pub const SENSOR_TRUTH_VERSION: u32 = 1;

/// An object whose visible fraction (unoccluded share of its silhouette in
/// that sensor) is below this is `difficult` ("mostly occluded").
pub const DIFFICULT_VISIBLE_FRACTION: f32 = 0.5;
/// An object whose visible fraction is below this (or that has no pixel,
/// point or radar bearing left) is not visible to that sensor and is omitted
/// from that sensor's truth (radar: `[]` in `annotations.json`).
pub const NOT_VISIBLE_FRACTION: f32 = 0.05;
/// Camera boxes lower than this many pixels (at 672x376, so 5 px at the
/// models' 2x-downscaled input) are `difficult`.
pub const CAMERA_DIFFICULT_HEIGHT_PX: f32 = 10.0;
/// Radar boxes with a footprint below this many square radar pixels
/// (0.72 m² at 0.1736 m/px: every single pedestrian) are `difficult`.
pub const RADAR_DIFFICULT_AREA_PX2: f32 = 24.0;
/// Lidar objects hit by fewer points than this are `difficult`.
pub const LIDAR_DIFFICULT_POINTS: u32 = 10;

/// The difficult rule for a camera box `[x1, y1, x2, y2]`.
pub fn camera_difficult(bbox: [f32; 4], visible_fraction: f32) -> bool {
    bbox[3] - bbox[1] < CAMERA_DIFFICULT_HEIGHT_PX || visible_fraction < DIFFICULT_VISIBLE_FRACTION
}

/// The difficult rule for a radar box (`position = [x, y, w, h]`); real
/// RADIATE has no occlusion information, so pass 1.0 there.
pub fn radar_difficult(position: [f32; 4], visible_fraction: f32) -> bool {
    position[2] * position[3] < RADAR_DIFFICULT_AREA_PX2 || visible_fraction < DIFFICULT_VISIBLE_FRACTION
}

/// The difficult rule for a lidar object.
pub fn lidar_difficult(points: u32, visible_fraction: f32) -> bool {
    points < LIDAR_DIFFICULT_POINTS || visible_fraction < DIFFICULT_VISIBLE_FRACTION
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorTruthFile {
    /// Always [`SENSOR_TRUTH_FORMAT`].
    pub format: String,
    /// Schema version, [`SENSOR_TRUTH_VERSION`].
    pub version: u32,
    /// Per RADIATE sensor folder (`Navtech_Cartesian`, `velo_lidar`,
    /// `zed_left`, `zed_right`): one entry per frame written.
    pub sensors: BTreeMap<String, Vec<FrameTruth>>,
}

/// The objects visible in one frame of one sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// Frame index (the file name's `%06d`).
    pub frame: u32,
    /// Visible objects (visible fraction at least [`NOT_VISIBLE_FRACTION`]).
    pub objects: Vec<ObjectTruth>,
}

/// One object as one sensor frame sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectTruth {
    /// RADIATE object id (the track's id in `annotations.json`).
    pub id: u32,
    /// Class.
    pub class_name: ObjectClass,
    /// The object's BEV box at this frame's capture instant, radar pixels
    /// (RADIATE's `position` / `rotation`).
    pub bev: BevBoxJson,
    /// Cameras only: axis-aligned box `[x1, y1, x2, y2]` in this camera's
    /// image, pixels: the pseudo-3D projection of `bev` with the class height
    /// (`ecofusion_types::calib::bev_box_to_camera`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<[f32; 4]>,
    /// Cameras only (simulator, world model 4 on): the axis-aligned extent
    /// `[x1, y1, x2, y2]` of the pixels where this object is front-most, what
    /// a detector that boxes what the camera shows would output. `bbox` is the
    /// ground truth; this one measures how closely an image can reach it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub visible_bbox: Option<[f32; 4]>,
    /// Lidar only: points returned by the object.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points: Option<u32>,
    /// Unoccluded share of the object's silhouette in this sensor (camera:
    /// pixels; lidar: beams; radar: bearings).
    pub visible_fraction: f32,
    /// PASCAL VOC's difficult flag by the rules above.
    pub difficult: bool,
}

/// [`BevBox`] as it appears in JSON.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BevBoxJson {
    /// `[x, y, w, h]`, radar pixels.
    pub position: [f64; 4],
    /// Degrees.
    pub rotation: f64,
}

impl From<BevBox> for BevBoxJson {
    fn from(b: BevBox) -> Self {
        BevBoxJson { position: b.position, rotation: b.rotation }
    }
}

impl From<BevBoxJson> for BevBox {
    fn from(b: BevBoxJson) -> Self {
        BevBox { position: b.position, rotation: b.rotation }
    }
}
