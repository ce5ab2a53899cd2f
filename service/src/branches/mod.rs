//! Detector branches: Faster R-CNN heads over stem features, one ONNX
//! model each. A branch takes its feature inputs by graph input name and
//! gives `boxes [N, 4]` (x1, y1, x2, y2, pixels of its frame),
//! `scores [N]`, `labels [N]` (int64).

use crate::fuse::BoxDet;
use crate::pipeline::Stage;
use crate::stems::{FeatureMap, StageError, run_error};
use ecofusion_types::manifest::BranchSpec;
use ort::session::{RunOptions, Session, SessionInputValue};
use ort::value::TensorRef;
use std::borrow::Cow;

/// Runs one branch on the features it needs; returns its detections in its
/// own frame. Labels outside 1..=8 and non-finite boxes are dropped (and
/// logged), never passed on.
#[tracing::instrument(name = "branch", level = "debug", skip_all, fields(branch = %spec.branch))]
pub fn run_branch(
    session: &mut Session,
    spec: &BranchSpec,
    features: &FeatureMap,
    ro: &RunOptions,
    terminated: impl Fn() -> bool,
) -> Result<Vec<BoxDet>, StageError> {
    let stage = Stage::Branch(spec.branch);
    let mut inputs: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = Vec::with_capacity(spec.inputs.len());
    for i in &spec.inputs {
        let f = features.get((i.stem, i.sensor)).ok_or_else(|| StageError::Input {
            stage: stage.to_string(),
            message: format!("no features of stem {:?} on {} for input `{}`", i.stem, i.sensor, i.tensor.name),
        })?;
        let t = TensorRef::from_array_view((f.shape.clone(), &f.data[..]))
            .map_err(|e| StageError::Input { stage: stage.to_string(), message: e.to_string() })?;
        inputs.push((Cow::Borrowed(i.tensor.name.as_str()), t.into()));
    }
    let outputs = session.run_with_options(inputs, ro).map_err(|e| run_error(&stage, e, terminated()))?;
    let bad = |m: String| StageError::Ort { stage: stage.to_string(), message: m };
    let name = |k: usize, d: &'static str| spec.outputs.get(k).map_or(d, |t| t.name.as_str());
    let (bn, sn, ln) = (name(0, "boxes"), name(1, "scores"), name(2, "labels"));
    let get = |n: &str| outputs.get(n).ok_or_else(|| bad(format!("output `{n}` missing")));
    let (bs, boxes) = get(bn)?.try_extract_tensor::<f32>().map_err(|e| bad(format!("{bn}: {e}")))?;
    let (_, scores) = get(sn)?.try_extract_tensor::<f32>().map_err(|e| bad(format!("{sn}: {e}")))?;
    let (_, labels) = get(ln)?.try_extract_tensor::<i64>().map_err(|e| bad(format!("{ln}: {e}")))?;
    let n = scores.len();
    if labels.len() != n || boxes.len() != 4 * n || bs.len() != 2 {
        return Err(bad(format!("{} boxes ({bs:?}), {} scores, {} labels", boxes.len() / 4, n, labels.len())));
    }
    let mut out = Vec::with_capacity(n);
    let mut dropped = 0usize;
    for k in 0..n {
        let b = [boxes[4 * k], boxes[4 * k + 1], boxes[4 * k + 2], boxes[4 * k + 3]].map(|v| v as f64);
        let ok = (1..=8).contains(&labels[k])
            && b.iter().all(|v| v.is_finite())
            && b[2] >= b[0]
            && b[3] >= b[1]
            && scores[k].is_finite();
        if ok {
            out.push(BoxDet { bbox: b, score: scores[k] as f64, label: labels[k] as u32 });
        } else {
            dropped += 1;
        }
    }
    if dropped > 0 {
        tracing::warn!(branch = %spec.branch, dropped, "dropped malformed detections (label outside 1..=8 or bad box)");
    }
    Ok(out)
}
