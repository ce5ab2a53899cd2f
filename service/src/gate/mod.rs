//! Gates: the predicted fusion loss L(φ) of every configuration
//! (docs/design.md §5 step 3).
//!
//! * knowledge: the manifest's `knowledge_losses` row of the scene kind (a
//!   scene the table lacks, or no context at all, gets the mean over the
//!   rows it has);
//! * deep, attention: ONNX models on every stem's features (a gated or stale
//!   sensor's features fed as zeros, as the gates were trained);
//! * loss-based: the true loss of each configuration, supplied by the
//!   evaluation harness (it needs ground truth);
//! * fixed: one configuration forced (baselines, benches).
//!
//! ```
//! use ecofusion_service::gate::GateKind;
//! assert_eq!("attention".parse::<GateKind>().unwrap(), GateKind::Attention);
//! assert_eq!(GateKind::LossBased.code(), 3);
//! ```

use crate::stems::{FeatureMap, StageError, run_error};
use ecofusion_types::SceneKind;
use ecofusion_types::manifest::{GateModelSpec, Manifest};
use ort::session::{RunOptions, Session, SessionInputValue};
use ort::value::TensorRef;
use std::borrow::Cow;

/// A learned gate's stage name (`gate <file>`), formatted only when an error needs it.
struct GateStage<'a>(&'a str);

impl std::fmt::Display for GateStage<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "gate {}", self.0)
    }
}

/// Which gate predicts the losses (the wire vocabulary, re-exported).
pub use ecofusion_types::GateKind;

/// The knowledge gate's predicted losses for `scene`.
pub fn knowledge_losses(m: &Manifest, scene: Option<SceneKind>) -> Vec<f32> {
    let n = m.configurations.len();
    if let Some(row) = scene.and_then(|s| m.gates.knowledge_losses.get(&s)) {
        return row.clone();
    }
    let rows: Vec<&Vec<f32>> = m.gates.knowledge_losses.values().collect();
    if rows.is_empty() {
        return vec![f32::NAN; n];
    }
    (0..n).map(|i| rows.iter().map(|r| r[i]).sum::<f32>() / rows.len() as f32).collect()
}

/// Runs a learned gate on `features`; missing features are zeros.
#[tracing::instrument(name = "gate", level = "debug", skip_all, fields(file = %spec.file))]
pub fn run_learned(
    session: &mut Session,
    spec: &GateModelSpec,
    features: &FeatureMap,
    n_configs: usize,
    ro: &RunOptions,
    terminated: impl Fn() -> bool,
    zeros: &mut Vec<Vec<f32>>,
) -> Result<Vec<f32>, StageError> {
    let stage = GateStage(&spec.file);
    zeros.resize(spec.inputs.len(), Vec::new());
    let mut shapes: Vec<Vec<usize>> = Vec::with_capacity(spec.inputs.len());
    for (k, i) in spec.inputs.iter().enumerate() {
        if features.get((i.stem, i.sensor)).is_none() {
            if i.tensor.shape.iter().any(|&d| d < 0) {
                return Err(StageError::Input {
                    stage: stage.to_string(),
                    message: format!(
                        "input `{}` has a dynamic shape {:?}: cannot feed zeros",
                        i.tensor.name, i.tensor.shape
                    ),
                });
            }
            let shape: Vec<usize> = i.tensor.shape.iter().map(|&d| d as usize).collect();
            let len: usize = shape.iter().product();
            zeros[k].clear();
            zeros[k].resize(len, 0.0);
            shapes.push(shape);
        } else {
            shapes.push(Vec::new());
        }
    }
    let mut inputs: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = Vec::with_capacity(spec.inputs.len());
    for (k, i) in spec.inputs.iter().enumerate() {
        let t = match features.get((i.stem, i.sensor)) {
            Some(f) => TensorRef::from_array_view((f.shape.clone(), &f.data[..])),
            None => TensorRef::from_array_view((shapes[k].clone(), &zeros[k][..])),
        }
        .map_err(|e| StageError::Input { stage: stage.to_string(), message: e.to_string() })?;
        inputs.push((Cow::Borrowed(i.tensor.name.as_str()), t.into()));
    }
    let outputs = session.run_with_options(inputs, ro).map_err(|e| run_error(&stage, e, terminated()))?;
    let (_, losses) = outputs[0]
        .try_extract_tensor::<f32>()
        .map_err(|e| StageError::Ort { stage: stage.to_string(), message: e.to_string() })?;
    if losses.len() != n_configs {
        return Err(StageError::Ort {
            stage: stage.to_string(),
            message: format!("{} losses for |Φ| = {n_configs}", losses.len()),
        });
    }
    Ok(losses.to_vec())
}
