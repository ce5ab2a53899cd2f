//! Weighted boxes fusion, a port of `ensemble_boxes.weighted_boxes_fusion`
//! (v1.0.9, `conf_type = "avg"`, `allows_overflow = False`) with the
//! parameters docs/design.md §5 fixes, wrapped as `models/ecofusion_models/fusion.py`
//! wraps it: pixel boxes divided by the image size, fused, multiplied back.
//!
//! Quirks reproduced: the skip threshold applies to the unweighted score;
//! boxes are clipped to [0, 1] after swapping reversed corners and dropped at
//! zero area; a box joins the cluster whose fused box has the highest IoU
//! with it only if that IoU is strictly above `iou_thr`; a cluster of two or
//! more has its fused box computed in float32 (numpy's `np.zeros(8, float32)`
//! accumulator); ties in score keep the reverse index order numpy's
//! `argsort()[::-1]` gives on small arrays.
//!
//! ```
//! use ecofusion_service::fuse::{BoxDet, wbf::{WbfParams, weighted_boxes_fusion}};
//! let a = vec![BoxDet { bbox: [0.0, 0.0, 100.0, 100.0], score: 0.8, label: 1 }];
//! let b = vec![BoxDet { bbox: [10.0, 0.0, 110.0, 100.0], score: 0.6, label: 1 }];
//! let f = weighted_boxes_fusion(&[a, b], None, &WbfParams::default()).unwrap();
//! assert_eq!(f.len(), 1);
//! assert!((f[0].det.score - 0.7).abs() < 1e-6);
//! assert_eq!(f[0].sources, 0b11);
//! ```

// Index loops mirror the reference implementations line by line.
#![allow(clippy::needless_range_loop)]

use super::{BoxDet, FuseError, check_boxes};

/// WBF parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WbfParams {
    /// A box joins a cluster only if IoU is strictly above this.
    pub iou_thr: f64,
    /// Boxes with (unweighted) score below this are dropped.
    pub skip_box_thr: f64,
    /// Image size (width, height) in pixels used to normalise.
    pub image_size: [f64; 2],
}

impl Default for WbfParams {
    /// docs/design.md §5: iou_thr 0.4, skip_box_thr 0.01, the right camera's 672x376.
    fn default() -> Self {
        use ecofusion_types::calib::{CAMERA_HEIGHT, CAMERA_WIDTH};
        Self { iou_thr: 0.4, skip_box_thr: 0.01, image_size: [CAMERA_WIDTH as f64, CAMERA_HEIGHT as f64] }
    }
}

/// One fused box and which inputs contributed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fused {
    /// The fused detection, pixels.
    pub det: BoxDet,
    /// Bit `t` set when input list `t` contributed a box.
    pub sources: u32,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    label: u32,
    score: f64, // weighted
    weight: f64,
    model: usize,
    b: [f64; 4],
}

/// Fuses the detections of `inputs` (one list per branch, all in the same
/// frame, pixels). `weights` default to 1 per input. Output sorted by
/// descending score.
pub fn weighted_boxes_fusion(
    inputs: &[Vec<BoxDet>],
    weights: Option<&[f64]>,
    p: &WbfParams,
) -> Result<Vec<Fused>, FuseError> {
    let [w, h] = p.image_size;
    if !(w > 0.0 && h > 0.0) {
        return Err(FuseError::Parameters(format!("image_size {:?}: must be positive", p.image_size)));
    }
    let ones = vec![1.0; inputs.len()];
    let weights = match weights {
        Some(ws) if ws.len() != inputs.len() => {
            return Err(FuseError::Parameters(format!("{} weights for {} branches", ws.len(), inputs.len())));
        }
        Some(ws) => ws,
        None => &ones[..],
    };
    for (t, d) in inputs.iter().enumerate() {
        check_boxes(d, &format!("branch {t} boxes"))?;
    }
    let n_models = inputs.len();
    let wsum: f64 = weights.iter().sum();
    // prefilter_boxes: per label in order of first appearance.
    let mut labels: Vec<u32> = Vec::new();
    let mut per_label: Vec<Vec<Entry>> = Vec::new();
    for (t, dets) in inputs.iter().enumerate() {
        for d in dets {
            if d.score < p.skip_box_thr {
                continue;
            }
            let mut b = [d.bbox[0] / w, d.bbox[1] / h, d.bbox[2] / w, d.bbox[3] / h];
            if b[2] < b[0] {
                b.swap(0, 2);
            }
            if b[3] < b[1] {
                b.swap(1, 3);
            }
            for v in &mut b {
                *v = v.clamp(0.0, 1.0);
            }
            if (b[2] - b[0]) * (b[3] - b[1]) == 0.0 {
                continue;
            }
            let e = Entry { label: d.label, score: d.score * weights[t], weight: weights[t], model: t, b };
            match labels.iter().position(|&l| l == d.label) {
                Some(i) => per_label[i].push(e),
                None => {
                    labels.push(d.label);
                    per_label.push(vec![e]);
                }
            }
        }
    }
    let mut overall: Vec<Fused> = Vec::new();
    for mut boxes in per_label {
        sort_desc(&mut boxes, |e| e.score);
        let mut clusters: Vec<Vec<Entry>> = Vec::new();
        let mut fused: Vec<Entry> = Vec::new();
        for e in boxes {
            let mut best: Option<usize> = None;
            let mut best_iou = f64::NEG_INFINITY;
            for (i, f) in fused.iter().enumerate() {
                let v = if f.label == e.label { raw_iou(f.b, e.b) } else { -1.0 };
                if v > best_iou {
                    best_iou = v;
                    best = Some(i);
                }
            }
            match best {
                Some(i) if best_iou > p.iou_thr => {
                    clusters[i].push(e);
                    fused[i] = weighted_box(&clusters[i]);
                }
                _ => {
                    clusters.push(vec![e]);
                    fused.push(e);
                }
            }
        }
        for (f, c) in fused.iter().zip(&clusters) {
            let score = f.score * (n_models.min(c.len()) as f64) / wsum;
            let sources = c.iter().fold(0u32, |m, e| m | (1u32 << e.model.min(31)));
            overall.push(Fused {
                det: BoxDet { bbox: [f.b[0] * w, f.b[1] * h, f.b[2] * w, f.b[3] * h], score, label: f.label },
                sources,
            });
        }
    }
    sort_desc(&mut overall, |f| f.det.score);
    Ok(overall)
}

/// numpy's `a[a.argsort()[::-1]]` for small arrays: ascending stable, then reversed.
fn sort_desc<T>(v: &mut [T], key: impl Fn(&T) -> f64) {
    v.sort_by(|a, b| key(a).total_cmp(&key(b)));
    v.reverse();
}

/// `bb_iou_array` of ensemble_boxes (no guard for an empty union: boxes
/// reaching it have positive area).
fn raw_iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let ix = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let iy = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = ix * iy;
    inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)
}

/// `get_weighted_box` with its float32 accumulator.
fn weighted_box(c: &[Entry]) -> Entry {
    let mut acc = [0f32; 4];
    let mut conf = 0f64;
    let mut w = 0f64;
    for e in c {
        for k in 0..4 {
            acc[k] = (acc[k] as f64 + e.score * e.b[k]) as f32;
        }
        conf += e.score;
        w += e.weight;
    }
    let mut b = [0f64; 4];
    for k in 0..4 {
        b[k] = ((acc[k] as f64) / conf) as f32 as f64;
    }
    Entry {
        label: c[0].label,
        score: (conf / c.len() as f64) as f32 as f64,
        weight: w as f32 as f64,
        model: usize::MAX,
        b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testvectors::Dets;
    use serde::Deserialize;

    #[derive(Deserialize)]
    struct Expected {
        boxes: Vec<[f64; 4]>,
        boxes_normalised: Vec<[f64; 4]>,
        scores: Vec<f64>,
        labels: Vec<f64>,
    }
    #[derive(Deserialize)]
    struct Case {
        name: String,
        weights: Option<Vec<f64>>,
        branches: Vec<Dets>,
        expected: Expected,
    }
    #[derive(Deserialize)]
    struct Params {
        iou_thr: f64,
        skip_box_thr: f64,
        image_size: [f64; 2],
    }
    #[derive(Deserialize)]
    struct File {
        parameters: Params,
        cases: Vec<Case>,
    }

    #[test]
    fn matches_ensemble_boxes_vectors() {
        let f: File = serde_json::from_value(crate::testvectors::load("wbf.json")).unwrap();
        let p = WbfParams {
            iou_thr: f.parameters.iou_thr,
            skip_box_thr: f.parameters.skip_box_thr,
            image_size: f.parameters.image_size,
        };
        assert!(f.cases.len() >= 10);
        for c in &f.cases {
            let inputs: Vec<Vec<BoxDet>> = c.branches.iter().map(Dets::to_box_dets).collect();
            let out = weighted_boxes_fusion(&inputs, c.weights.as_deref(), &p).unwrap();
            assert_eq!(out.len(), c.expected.scores.len(), "case {}: box count", c.name);
            for (i, o) in out.iter().enumerate() {
                assert_eq!(o.det.label as f64, c.expected.labels[i], "case {} box {i}: label", c.name);
                assert!((o.det.score - c.expected.scores[i]).abs() <= 1e-5, "case {} box {i}: score", c.name);
                let n = c.expected.boxes_normalised[i];
                let b = o.det.bbox;
                let bn =
                    [b[0] / p.image_size[0], b[1] / p.image_size[1], b[2] / p.image_size[0], b[3] / p.image_size[1]];
                for k in 0..4 {
                    assert!((bn[k] - n[k]).abs() <= 1e-5, "case {} box {i} coord {k}: {bn:?} vs {n:?}", c.name);
                    assert!((b[k] - c.expected.boxes[i][k]).abs() <= 1e-2, "case {} box {i} px", c.name);
                }
            }
        }
    }

    #[test]
    fn rejects_bad_input() {
        let bad = vec![BoxDet { bbox: [5.0, 0.0, 1.0, 1.0], score: 0.5, label: 1 }];
        let e = weighted_boxes_fusion(&[bad], None, &WbfParams::default()).unwrap_err();
        assert!(e.to_string().contains("branch 0 boxes[0]"), "{e}");
        assert!(weighted_boxes_fusion(&[vec![]], Some(&[1.0, 2.0]), &WbfParams::default()).is_err());
    }
}
