//! The fusion loss (docs/design.md §5; exact rules as
//! `models/ecofusion_models/fusion.py::fusion_loss`, tested against
//! `models/testvectors/fusion_loss.json`).
//!
//! Detections are visited by descending score (ties: lower index first), each
//! matched class-agnostically to the unmatched ground truth of highest IoU
//! (ties: lower index) if IoU ≥ 0.5. Classification: −ln(s) per matched pair
//! of the right class, −ln(0.05) per ground truth unmatched or matched with
//! the wrong class, −ln(1 − s) per unmatched detection, s clamped to
//! [1e-6, 1 − 1e-6]. Regression: smooth-L1 (β = 1/9) over the four
//! coordinates divided by (w, h, w, h), per matched pair. Difficult ground
//! truth matches but contributes nothing and is not counted.
//!
//! ```
//! use ecofusion_service::fuse::{BoxDet, loss::{fusion_loss, GroundTruth}};
//! let det = [BoxDet { bbox: [10.0, 10.0, 50.0, 50.0], score: 0.9, label: 1 }];
//! let gt = [GroundTruth { bbox: [10.0, 10.0, 50.0, 50.0], label: 1, difficult: false }];
//! let l = fusion_loss(&det, &gt, [672.0, 376.0]).unwrap();
//! assert!((l.total - 0.1054).abs() < 1e-4);
//! ```

// Index loops mirror the reference implementations line by line.
#![allow(clippy::needless_range_loop)]

use super::{BoxDet, FuseError, check_boxes, iou};

/// A detection matches a ground-truth box at IoU at least this.
pub const MATCH_IOU: f64 = 0.5;
/// The score a missed ground truth is charged as.
pub const MISS_SCORE: f64 = 0.05;
/// Smooth-L1 β on normalised coordinates.
pub const SMOOTH_L1_BETA: f64 = 1.0 / 9.0;
/// Scores are clamped to [SCORE_EPS, 1 − SCORE_EPS] before logarithms.
pub const SCORE_EPS: f64 = 1e-6;

/// One ground-truth box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruth {
    /// x1, y1, x2, y2, pixels.
    pub bbox: [f64; 4],
    /// Class label.
    pub label: u32,
    /// PASCAL VOC difficult flag.
    pub difficult: bool,
}

/// The loss and its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct LossBreakdown {
    /// (classification + regression) / max(1, n_gt).
    pub total: f64,
    /// Sum of classification terms.
    pub classification: f64,
    /// Sum of regression terms.
    pub regression: f64,
    /// Non-difficult ground-truth boxes.
    pub n_gt: usize,
    /// (detection, ground truth, IoU) in matching order.
    pub matches: Vec<(usize, usize, f64)>,
}

/// Smooth-L1 with β.
pub fn smooth_l1(d: f64, beta: f64) -> f64 {
    let a = d.abs();
    if a < beta { 0.5 * a * a / beta } else { a - 0.5 * beta }
}

fn clamp(s: f64) -> f64 {
    s.clamp(SCORE_EPS, 1.0 - SCORE_EPS)
}

/// The fusion loss of `dets` against `gt` in an image of `image_size` (w, h).
pub fn fusion_loss(dets: &[BoxDet], gt: &[GroundTruth], image_size: [f64; 2]) -> Result<LossBreakdown, FuseError> {
    let [w, h] = image_size;
    if !(w > 0.0 && h > 0.0) {
        return Err(FuseError::Parameters(format!("image_size {image_size:?}: must be positive")));
    }
    let gt_as_det: Vec<BoxDet> = gt.iter().map(|g| BoxDet { bbox: g.bbox, score: 1.0, label: g.label }).collect();
    check_boxes(&gt_as_det, "gt_boxes")?;
    check_boxes(dets, "detections.boxes")?;
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score)); // stable: ties keep lower index first
    let m = gt.len();
    let mut taken = vec![false; m];
    let mut det_match = vec![usize::MAX; dets.len()];
    let mut matches = Vec::new();
    if m > 0 {
        for &i in &order {
            let mut best = 0usize;
            let mut best_v = f64::NEG_INFINITY;
            for j in 0..m {
                let v = if taken[j] { -1.0 } else { iou(dets[i].bbox, gt[j].bbox) };
                if v > best_v {
                    best_v = v;
                    best = j;
                }
            }
            if best_v >= MATCH_IOU {
                taken[best] = true;
                det_match[i] = best;
                matches.push((i, best, best_v));
            }
        }
    }
    let miss = -MISS_SCORE.ln();
    let scale = [w, h, w, h];
    let (mut cls, mut reg) = (0.0, 0.0);
    for (i, d) in dets.iter().enumerate() {
        let s = clamp(d.score);
        let j = det_match[i];
        if j == usize::MAX {
            cls += -(1.0 - s).ln();
        } else if !gt[j].difficult {
            cls += if d.label == gt[j].label { -s.ln() } else { miss };
            for k in 0..4 {
                reg += smooth_l1((d.bbox[k] - gt[j].bbox[k]) / scale[k], SMOOTH_L1_BETA);
            }
        }
    }
    for j in 0..m {
        if !taken[j] && !gt[j].difficult {
            cls += miss;
        }
    }
    let n_gt = gt.iter().filter(|g| !g.difficult).count();
    Ok(LossBreakdown { total: (cls + reg) / n_gt.max(1) as f64, classification: cls, regression: reg, n_gt, matches })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testvectors::Dets;
    use serde::Deserialize;

    #[derive(Deserialize)]
    struct Gt {
        boxes: Vec<[f64; 4]>,
        labels: Vec<f64>,
        difficult: Option<Vec<bool>>,
    }
    #[derive(Deserialize)]
    struct Expected {
        total: f64,
        classification: f64,
        regression: f64,
        n_gt: usize,
        matches: Vec<[usize; 2]>,
    }
    #[derive(Deserialize)]
    struct Case {
        name: String,
        detections: Dets,
        ground_truth: Gt,
        expected: Expected,
    }
    #[derive(Deserialize)]
    struct Params {
        image_size: [f64; 2],
    }
    #[derive(Deserialize)]
    struct File {
        parameters: Params,
        cases: Vec<Case>,
    }

    #[test]
    fn matches_python_vectors() {
        let f: File = serde_json::from_value(crate::testvectors::load("fusion_loss.json")).unwrap();
        assert!(f.cases.len() >= 10);
        for c in &f.cases {
            let dets = c.detections.to_box_dets();
            let gt: Vec<GroundTruth> = c
                .ground_truth
                .boxes
                .iter()
                .zip(&c.ground_truth.labels)
                .enumerate()
                .map(|(j, (b, &l))| GroundTruth {
                    bbox: *b,
                    label: l as u32,
                    difficult: c.ground_truth.difficult.as_ref().is_some_and(|d| d[j]),
                })
                .collect();
            let l = fusion_loss(&dets, &gt, f.parameters.image_size).unwrap();
            let e = &c.expected;
            assert!((l.total - e.total).abs() <= 1e-6, "{}: total {} vs {}", c.name, l.total, e.total);
            assert!((l.classification - e.classification).abs() <= 1e-6, "{}: cls", c.name);
            assert!((l.regression - e.regression).abs() <= 1e-6, "{}: reg", c.name);
            assert_eq!(l.n_gt, e.n_gt, "{}", c.name);
            let got: Vec<[usize; 2]> = l.matches.iter().map(|&(i, j, _)| [i, j]).collect();
            assert_eq!(got, e.matches, "{}: matches", c.name);
        }
    }
}
