//! Fusion of branch outputs (docs/design.md §5 step 6) and the fusion loss:
//!
//! * [`wbf`]: weighted boxes fusion, equal to `ensemble_boxes` 1.0.9 (tested
//!   against `models/testvectors/wbf.json`);
//! * [`loss`]: the fusion loss (tested against `fusion_loss.json`), which the
//!   loss-based gate and evaluation use;
//! * [`project`]: branch outputs into the `camera_right` frame, BEV boxes by
//!   the pseudo-3D projection of [`ecofusion_types::calib`].

pub mod loss;
pub mod project;
pub mod wbf;

/// One detection: a box (x1, y1, x2, y2, pixels of some frame), score, label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxDet {
    /// x1, y1, x2, y2.
    pub bbox: [f64; 4],
    /// Confidence.
    pub score: f64,
    /// Class label (1..=8).
    pub label: u32,
}

/// Malformed input to fusion or the loss.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FuseError {
    /// A coordinate or score is not finite, or a box is reversed.
    #[error("{what}[{index}]: {why}")]
    BadBox {
        /// Which list.
        what: String,
        /// Position in it.
        index: usize,
        /// What is wrong.
        why: String,
    },
    /// Image size or weights do not fit.
    #[error("{0}")]
    Parameters(String),
}

pub(crate) fn check_boxes(dets: &[BoxDet], what: &str) -> Result<(), FuseError> {
    for (index, d) in dets.iter().enumerate() {
        let b = d.bbox;
        let why = if b.iter().any(|v| !v.is_finite()) {
            Some(format!("non-finite coordinate {b:?}"))
        } else if b[2] < b[0] || b[3] < b[1] {
            Some(format!("x2 < x1 or y2 < y1 in {b:?}"))
        } else if !d.score.is_finite() {
            Some(format!("score {} not finite", d.score))
        } else {
            None
        };
        if let Some(why) = why {
            return Err(FuseError::BadBox { what: what.into(), index, why });
        }
    }
    Ok(())
}

/// IoU of two x1, y1, x2, y2 boxes (continuous, no +1 pixel); 0 when the
/// union is empty.
///
/// ```
/// use ecofusion_service::fuse::iou;
/// assert!((iou([0.0, 0.0, 2.0, 2.0], [1.0, 0.0, 3.0, 2.0]) - 1.0 / 3.0).abs() < 1e-12);
/// ```
pub fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let ix = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let iy = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = ix * iy;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}
