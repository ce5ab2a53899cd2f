//! Mean average precision, PASCAL VOC style, at one IoU threshold.
//!
//! * Per class, detections of all images are ranked by descending score
//!   (ties: earlier image, then earlier detection). Each is matched to the
//!   ground truth of its image and class with the highest IoU (continuous,
//!   no +1 pixel, as [`ecofusion_service::fuse::iou`]). IoU ≥ the threshold and that box
//!   not yet taken: true positive; taken already, or IoU below: false
//!   positive; best match *difficult*: ignored (neither), as VOC does.
//! * AP is the **all-point** interpolated area under the precision-recall
//!   curve (VOC2010 and later): the precision envelope integrated over every
//!   recall step. It is chosen over VOC2007's 11-point sampling because the
//!   test split is small (a few hundred frames), where 11 samples of the
//!   curve are coarse and jumpy; it is also what the trainer reports
//!   (`models/ecofusion_models/evaluate.py`), so the figures compare.
//! * mAP is the mean over the classes that have at least one non-difficult
//!   ground-truth box (a class absent from the data has no AP).
//!
//! ```
//! use ecofusion_eval::map::{voc_map, ImageDets};
//! use ecofusion_service::fuse::{BoxDet, loss::GroundTruth};
//! let gt = vec![GroundTruth { bbox: [0.0, 0.0, 10.0, 10.0], label: 1, difficult: false }];
//! let hit = vec![BoxDet { bbox: [0.0, 0.0, 10.0, 9.0], score: 0.9, label: 1 }];
//! let m = voc_map(&[ImageDets { detections: &hit, ground_truth: &gt }], 0.5);
//! assert_eq!(m.map, Some(1.0));
//! ```

use ecofusion_service::fuse::loss::GroundTruth;
use ecofusion_service::fuse::{BoxDet, iou};
use serde::Serialize;
use std::collections::BTreeMap;

/// One image's detections and ground truth, in the same frame.
#[derive(Debug, Clone, Copy)]
pub struct ImageDets<'a> {
    /// Detections.
    pub detections: &'a [BoxDet],
    /// Ground truth.
    pub ground_truth: &'a [GroundTruth],
}

/// The result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapResult {
    /// Mean AP over classes with ground truth; `None` when no class has any.
    pub map: Option<f64>,
    /// AP per class label (only classes with non-difficult ground truth).
    pub ap: BTreeMap<u32, f64>,
    /// Non-difficult ground-truth boxes per class label.
    pub n_gt: BTreeMap<u32, usize>,
}

/// All-point interpolated AP of a precision-recall curve (VOC2010+).
pub fn average_precision(recall: &[f64], precision: &[f64]) -> f64 {
    let mut mrec = Vec::with_capacity(recall.len() + 2);
    let mut mpre = Vec::with_capacity(precision.len() + 2);
    mrec.push(0.0);
    mrec.extend_from_slice(recall);
    mrec.push(1.0);
    mpre.push(0.0);
    mpre.extend_from_slice(precision);
    mpre.push(0.0);
    for i in (0..mpre.len() - 1).rev() {
        mpre[i] = mpre[i].max(mpre[i + 1]);
    }
    (0..mrec.len() - 1).filter(|&i| mrec[i + 1] != mrec[i]).map(|i| (mrec[i + 1] - mrec[i]) * mpre[i + 1]).sum()
}

/// VOC mAP of `images` at IoU threshold `iou_thr`.
pub fn voc_map(images: &[ImageDets<'_>], iou_thr: f64) -> MapResult {
    let mut labels: Vec<u32> = images.iter().flat_map(|im| im.ground_truth.iter().map(|g| g.label)).collect();
    labels.sort_unstable();
    labels.dedup();
    let mut ap = BTreeMap::new();
    let mut n_gt_by = BTreeMap::new();
    for &c in &labels {
        let n_gt: usize =
            images.iter().map(|im| im.ground_truth.iter().filter(|g| g.label == c && !g.difficult).count()).sum();
        if n_gt == 0 {
            continue;
        }
        n_gt_by.insert(c, n_gt);
        // (score, image, detection)
        let mut entries: Vec<(f64, usize, usize)> = Vec::new();
        for (i, im) in images.iter().enumerate() {
            for (j, d) in im.detections.iter().enumerate() {
                if d.label == c {
                    entries.push((d.score, i, j));
                }
            }
        }
        entries.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let gts: Vec<Vec<&GroundTruth>> =
            images.iter().map(|im| im.ground_truth.iter().filter(|g| g.label == c).collect()).collect();
        let mut taken: Vec<Vec<bool>> = gts.iter().map(|g| vec![false; g.len()]).collect();
        let (mut tp, mut fp) = (0.0f64, 0.0f64);
        let mut recall = Vec::with_capacity(entries.len());
        let mut precision = Vec::with_capacity(entries.len());
        for &(_, i, j) in &entries {
            let d = &images[i].detections[j];
            let mut best: Option<(usize, f64)> = None;
            for (k, g) in gts[i].iter().enumerate() {
                let v = iou(d.bbox, g.bbox);
                if best.is_none_or(|(_, b)| v > b) {
                    best = Some((k, v));
                }
            }
            match best {
                Some((k, v)) if v >= iou_thr => {
                    if gts[i][k].difficult {
                        continue;
                    }
                    if taken[i][k] {
                        fp += 1.0;
                    } else {
                        taken[i][k] = true;
                        tp += 1.0;
                    }
                }
                _ => fp += 1.0,
            }
            recall.push(tp / n_gt as f64);
            precision.push(tp / (tp + fp).max(f64::EPSILON));
        }
        ap.insert(c, average_precision(&recall, &precision));
    }
    let map = if ap.is_empty() { None } else { Some(ap.values().sum::<f64>() / ap.len() as f64) };
    MapResult { map, ap, n_gt: n_gt_by }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gt(b: [f64; 4], label: u32, difficult: bool) -> GroundTruth {
        GroundTruth { bbox: b, label, difficult }
    }
    fn det(b: [f64; 4], score: f64, label: u32) -> BoxDet {
        BoxDet { bbox: b, score, label }
    }

    #[test]
    fn hand_computed_two_images() {
        // Class 1: 3 gt; ranked dets: TP (0.9), FP (0.8), TP (0.7), FP duplicate (0.6).
        // Recall 1/3, 1/3, 2/3, 2/3; precision 1, 1/2, 2/3, 1/2.
        // Envelope: 1 on [0,1/3], 2/3 on (1/3, 2/3] -> AP = 1/3 + 2/9 = 5/9.
        let g0 = vec![gt([0.0, 0.0, 10.0, 10.0], 1, false), gt([20.0, 0.0, 30.0, 10.0], 1, false)];
        let g1 = vec![gt([0.0, 0.0, 10.0, 10.0], 1, false)];
        let d0 = vec![det([0.0, 0.0, 10.0, 10.0], 0.9, 1), det([50.0, 50.0, 60.0, 60.0], 0.8, 1)];
        let d1 = vec![det([0.0, 0.0, 10.0, 10.0], 0.7, 1), det([0.5, 0.0, 10.0, 10.0], 0.6, 1)];
        let m = voc_map(
            &[ImageDets { detections: &d0, ground_truth: &g0 }, ImageDets { detections: &d1, ground_truth: &g1 }],
            0.5,
        );
        assert!((m.map.unwrap() - 5.0 / 9.0).abs() < 1e-12, "{m:?}");
        assert_eq!(m.n_gt[&1], 3);
    }

    #[test]
    fn difficult_matches_are_ignored_and_not_counted() {
        let g = vec![gt([0.0, 0.0, 10.0, 10.0], 1, false), gt([30.0, 0.0, 40.0, 10.0], 1, true)];
        // A detection on the difficult box is neither TP nor FP: AP stays 1.
        let d = vec![det([30.0, 0.0, 40.0, 10.0], 0.95, 1), det([0.0, 0.0, 10.0, 10.0], 0.5, 1)];
        let m = voc_map(&[ImageDets { detections: &d, ground_truth: &g }], 0.5);
        assert_eq!(m.map, Some(1.0));
        assert_eq!(m.n_gt[&1], 1);
    }

    #[test]
    fn classes_without_ground_truth_are_left_out_and_wrong_class_is_fp() {
        let g = vec![gt([0.0, 0.0, 10.0, 10.0], 2, false)];
        let d = vec![det([0.0, 0.0, 10.0, 10.0], 0.9, 1), det([0.0, 0.0, 10.0, 10.0], 0.4, 2)];
        let m = voc_map(&[ImageDets { detections: &d, ground_truth: &g }], 0.5);
        assert_eq!(m.ap.len(), 1);
        assert_eq!(m.map, Some(1.0));
        let none = voc_map(&[ImageDets { detections: &d, ground_truth: &[] }], 0.5);
        assert_eq!(none.map, None);
        // No detections at all: AP 0.
        let zero = voc_map(&[ImageDets { detections: &[], ground_truth: &g }], 0.5);
        assert_eq!(zero.map, Some(0.0));
    }

    #[test]
    fn iou_threshold_is_inclusive() {
        // IoU exactly 0.5: [0,10]x[0,10] vs [0,5]x[0,10].
        let g = vec![gt([0.0, 0.0, 10.0, 10.0], 1, false)];
        let d = vec![det([0.0, 0.0, 5.0, 10.0], 0.9, 1)];
        assert_eq!(voc_map(&[ImageDets { detections: &d, ground_truth: &g }], 0.5).map, Some(1.0));
        assert_eq!(voc_map(&[ImageDets { detections: &d, ground_truth: &g }], 0.51).map, Some(0.0));
    }
}
