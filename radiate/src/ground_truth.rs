//! The right-camera ground truth every stage scores against, as RADIATE
//! defines it (`docs/ground-truth.md`): the radar frame's annotations
//! projected into the camera with the SDK's pseudo-3D box and class heights.
//! The simulator's sensor truth, where a sequence has it, only adds
//! `difficult`, which the VOC mAP and the fusion loss ignore both ways.
//!
//! The rules, for one radar frame `n` and the right-camera frame `c` that
//! RADIATE's synchronisation pairs with it:
//! * every object annotated in radar frame `n` whose projection lands in the
//!   image is a box of its class;
//! * it is `difficult` if it is under [`CAMERA_DIFFICULT_HEIGHT_PX`] tall, or
//!   (sensor truth only) its unoccluded share in camera frame `c` is below
//!   [`DIFFICULT_VISIBLE_FRACTION`] (an object the camera truth does not list
//!   at all has no visible pixel, so it is difficult too);
//! * (sensor truth only) every object camera frame `c` sees that the
//!   annotations do not hold (in a nearer vehicle's radar shadow, beyond the
//!   radar's range) is added as a `difficult` box, so detecting it is not a
//!   false positive;
//! * an object hidden only by the weather keeps its counted box: the camera
//!   truth's visible fraction is geometric occlusion, not contrast, so missing
//!   it in fog or at night is that sensor's loss, the paper's premise.
//!
//! The Python side implements the same rules
//! (`models/ecofusion_models/groundtruth.py`); both pass the shared vectors in
//! `models/testvectors/camera_truth.json`.
//!
//! ```
//! use ecofusion_radiate::{AnnotatedObject, ObjectTruth, BevBoxJson, camera_ground_truth};
//! use ecofusion_types::ObjectClass;
//! // A car 20 m ahead of the radar (radar pixels, 0.1736 m/px, centre 576).
//! let car = AnnotatedObject { id: 1, class: ObjectClass::Car, position: [570.0, 430.0, 11.0, 25.0], rotation: 0.0 };
//! // Real RADIATE: no sensor truth, the projection is all there is.
//! let gt = camera_ground_truth(&[car], None);
//! assert_eq!(gt.len(), 1);
//! assert!(!gt[0].difficult);
//! // The simulator says the camera sees only 20 % of it: difficult.
//! let seen = ObjectTruth {
//!     id: 1, class_name: ObjectClass::Car, bev: BevBoxJson { position: car.position, rotation: 0.0 },
//!     bbox: Some(gt[0].bbox), visible_bbox: None, points: None, visible_fraction: 0.2, difficult: true,
//! };
//! assert!(camera_ground_truth(&[car], Some(&[seen]))[0].difficult);
//! ```

use super::{CAMERA_DIFFICULT_HEIGHT_PX, CameraBox, DIFFICULT_VISIBLE_FRACTION, ObjectTruth, ReadError, Sequence};
use ecofusion_types::calib::{Camera, bev_box_to_camera};
use ecofusion_types::{ObjectClass, Sensor};

/// One object as `annotations.json` holds it for one radar frame, at the
/// file's own precision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnnotatedObject {
    /// RADIATE object id.
    pub id: u32,
    /// Class.
    pub class: ObjectClass,
    /// `[x, y, w, h]`, radar pixels.
    pub position: [f64; 4],
    /// Degrees.
    pub rotation: f64,
}

/// Which ground truth a sequence's camera boxes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TruthSource {
    /// The annotations projected, `difficult` by height only (real RADIATE).
    Annotations,
    /// The annotations projected, `difficult` also from the simulator's
    /// sensor truth (occlusion, objects the annotations lack).
    AnnotationsAndSensorTruth,
}

impl TruthSource {
    /// A short phrase for reports: what the ground truth is.
    ///
    /// ```
    /// use ecofusion_radiate::TruthSource;
    /// assert!(TruthSource::Annotations.describe().contains("annotations"));
    /// ```
    pub fn describe(self) -> &'static str {
        match self {
            TruthSource::Annotations => {
                "radar annotations projected into the right camera (RADIATE's definition; no sensor truth, \
                 difficult by box height only)"
            }
            TruthSource::AnnotationsAndSensorTruth => {
                "radar annotations projected into the right camera (RADIATE's definition), difficult from the \
                 simulator's sensor truth"
            }
        }
    }
}

/// The ground truth of one radar frame in the right camera.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraGroundTruth {
    /// The right-camera frame it is scored on (RADIATE's sync of the radar
    /// frame); `None` when the sequence has no right-camera frames.
    pub camera_index: Option<u32>,
    /// The boxes, annotated objects first (annotation order), then the
    /// difficult objects only the camera truth holds.
    pub boxes: Vec<CameraBox>,
    /// Where they came from.
    pub source: TruthSource,
}

/// The right-camera ground truth of one radar frame from its `annotated`
/// objects and, for simulated sequences, the synchronised right-camera
/// frame's sensor truth (module docs give the rules).
pub fn camera_ground_truth(annotated: &[AnnotatedObject], camera_truth: Option<&[ObjectTruth]>) -> Vec<CameraBox> {
    let mut out = Vec::with_capacity(annotated.len());
    for a in annotated {
        let Some(b) = bev_box_to_camera(a.position, a.rotation, a.class.height_m() as f64, Camera::Right) else {
            continue;
        };
        let bbox = b.map(|v| v as f32);
        let short = bbox[3] - bbox[1] < CAMERA_DIFFICULT_HEIGHT_PX;
        let occluded = camera_truth.is_some_and(|objs| {
            objs.iter().find(|o| o.id == a.id).is_none_or(|o| o.visible_fraction < DIFFICULT_VISIBLE_FRACTION)
        });
        out.push(CameraBox { id: a.id, class: a.class, bbox, difficult: short || occluded });
    }
    if let Some(objs) = camera_truth {
        for o in objs {
            if annotated.iter().any(|a| a.id == o.id) {
                continue;
            }
            if let Some(bbox) = o.bbox {
                out.push(CameraBox { id: o.id, class: o.class_name, bbox, difficult: true });
            }
        }
    }
    out
}

impl Sequence {
    /// The objects annotated in radar frame `radar_index` at the file's
    /// precision (entry `radar_index - 1` of each track).
    pub fn annotated_objects(&self, radar_index: u32) -> Result<Vec<AnnotatedObject>, ReadError> {
        let Some(tracks) = self.tracks() else {
            return Err(ReadError::NoAnnotations { path: self.annotations_path.clone() });
        };
        if radar_index == 0 {
            return Err(ReadError::UnknownFrame { sensor: Sensor::Radar, index: 0 });
        }
        let slot = radar_index as usize - 1;
        Ok(tracks
            .iter()
            .filter_map(|t| {
                let b = t.bboxes.get(slot).copied().flatten()?;
                Some(AnnotatedObject { id: t.id, class: t.class, position: b.position, rotation: b.rotation })
            })
            .collect())
    }

    /// Which ground truth [`Sequence::camera_ground_truth`] gives: with the
    /// simulator's sensor truth file or without (real RADIATE).
    pub fn truth_source(&self) -> TruthSource {
        if self.truth.is_some() { TruthSource::AnnotationsAndSensorTruth } else { TruthSource::Annotations }
    }

    /// The right-camera ground truth of radar frame `radar_index`
    /// ([`camera_ground_truth`] on its annotations and, where the sequence
    /// has it, the sensor truth of the right-camera frame synchronised to it).
    /// An error when the sequence has no annotations or no such radar frame.
    pub fn camera_ground_truth(&self, radar_index: u32) -> Result<CameraGroundTruth, ReadError> {
        if self.frame(Sensor::Radar, radar_index).is_none() {
            return Err(ReadError::UnknownFrame { sensor: Sensor::Radar, index: radar_index });
        }
        let annotated = self.annotated_objects(radar_index)?;
        let camera_index = self.sync(radar_index).get(Sensor::CameraRight).map(|f| f.index);
        let source = self.truth_source();
        let truth = match (source, camera_index) {
            // A simulated sequence lists every camera frame it wrote; a frame
            // it does not list has no visible object.
            (TruthSource::AnnotationsAndSensorTruth, Some(c)) => {
                Some(self.sensor_truth(Sensor::CameraRight, c).unwrap_or(&[]))
            }
            _ => None,
        };
        Ok(CameraGroundTruth { camera_index, boxes: camera_ground_truth(&annotated, truth), source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BevBoxJson;
    use serde::Deserialize;

    #[derive(Deserialize)]
    struct File {
        tolerance_px: f64,
        cases: Vec<Case>,
    }

    #[derive(Deserialize)]
    struct Case {
        name: String,
        annotated: Vec<Annot>,
        camera_truth: Option<Vec<Seen>>,
        expected: Vec<Expected>,
    }

    #[derive(Deserialize)]
    struct Annot {
        id: u32,
        class_name: ObjectClass,
        position: [f64; 4],
        rotation: f64,
    }

    #[derive(Deserialize)]
    struct Seen {
        id: u32,
        class_name: ObjectClass,
        bbox: [f32; 4],
        visible_fraction: f32,
    }

    #[derive(Deserialize)]
    struct Expected {
        id: u32,
        label: u32,
        bbox: [f64; 4],
        difficult: bool,
    }

    #[test]
    fn shared_vectors_pass() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/testvectors/camera_truth.json");
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let f: File = serde_json::from_str(&text).unwrap();
        assert!(f.cases.len() >= 6);
        for c in &f.cases {
            let annotated: Vec<AnnotatedObject> = c
                .annotated
                .iter()
                .map(|a| AnnotatedObject { id: a.id, class: a.class_name, position: a.position, rotation: a.rotation })
                .collect();
            let truth: Option<Vec<ObjectTruth>> = c.camera_truth.as_ref().map(|v| {
                v.iter()
                    .map(|s| ObjectTruth {
                        id: s.id,
                        class_name: s.class_name,
                        bev: BevBoxJson { position: [0.0; 4], rotation: 0.0 },
                        bbox: Some(s.bbox),
                        visible_bbox: None,
                        points: None,
                        visible_fraction: s.visible_fraction,
                        difficult: false,
                    })
                    .collect()
            });
            let got = camera_ground_truth(&annotated, truth.as_deref());
            assert_eq!(got.len(), c.expected.len(), "{}: {got:?}", c.name);
            for (g, e) in got.iter().zip(&c.expected) {
                assert_eq!((g.id, g.class.label(), g.difficult), (e.id, e.label, e.difficult), "{}", c.name);
                for k in 0..4 {
                    assert!(
                        (g.bbox[k] as f64 - e.bbox[k]).abs() <= f.tolerance_px,
                        "{}: {g:?} vs {:?}",
                        c.name,
                        e.bbox
                    );
                }
            }
        }
    }
}
