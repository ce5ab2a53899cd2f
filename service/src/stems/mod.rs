//! Stems: ResNet-18 `conv1..layer1` per sensor, run straight on the
//! shared-memory payload.
//!
//! Camera and radar frames go to ONNX Runtime as a `TensorRef` over the
//! sample's bytes (`uint8 [1, H, W, C]`, no copy; a frame whose row stride has
//! padding is compacted into a scratch buffer first). Lidar frames are
//! rasterised once per frame ([`crate::raster`]) into the BEV and forward
//! images the two lidar stems take. Features are copied out of the run's
//! output into a [`FeatureMap`] (outputs borrow the session).

use crate::pack::PackSessions;
use crate::pipeline::{SensorView, Stage};
use crate::raster::Rasterizer;
use ecofusion_types::Sensor;
use ecofusion_types::manifest::{Manifest, StemKind, TensorSpec};
use ort::session::{RunOptions, Session};
use ort::value::TensorRef;
use std::fmt::Display;

/// A stem applied to a sensor's frame.
pub use crate::energy::StemRun;

/// A stage of a cycle failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StageError {
    /// The cycle's deadline terminated the run.
    #[error("{stage}: terminated at the deadline")]
    Terminated {
        /// The stage (`stem camera@camera_left`, `branch radar`, `gate deep`).
        stage: String,
    },
    /// ONNX Runtime failed.
    #[error("{stage}: {message}")]
    Ort {
        /// The stage.
        stage: String,
        /// ONNX Runtime's message.
        message: String,
    },
    /// The input does not fit the model.
    #[error("{stage}: {message}")]
    Input {
        /// The stage.
        stage: String,
        /// What does not fit.
        message: String,
    },
}

impl StageError {
    /// The stage that failed.
    pub fn stage(&self) -> &str {
        match self {
            StageError::Terminated { stage } | StageError::Ort { stage, .. } | StageError::Input { stage, .. } => stage,
        }
    }
}

/// Maps an ort run error to [`StageError`], as terminated when the watchdog fired.
///
/// Stage names reach the error as `&dyn Display` (a [`Stage`] value, say) and
/// are formatted only here, on the failure path: a cycle that succeeds
/// allocates no label.
pub(crate) fn run_error(stage: &dyn Display, e: ort::Error, terminated: bool) -> StageError {
    if terminated {
        StageError::Terminated { stage: stage.to_string() }
    } else {
        StageError::Ort { stage: stage.to_string(), message: e.to_string() }
    }
}

/// One stem's output, `float32` NCHW.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Feature {
    /// Shape.
    pub shape: Vec<usize>,
    /// Data, row-major.
    pub data: Vec<f32>,
}

/// The features computed in a cycle, by stem run.
#[derive(Debug, Clone, Default)]
pub struct FeatureMap {
    entries: Vec<(StemRun, Feature)>,
}

impl FeatureMap {
    /// The features of `run`, if computed.
    pub fn get(&self, run: StemRun) -> Option<&Feature> {
        self.entries.iter().find(|(r, _)| *r == run).map(|(_, f)| f)
    }
    /// The stem runs computed, in order.
    pub fn runs(&self) -> Vec<StemRun> {
        self.entries.iter().map(|(r, _)| *r).collect()
    }
    /// Whether `run` was computed.
    pub fn contains(&self, run: StemRun) -> bool {
        self.get(run).is_some()
    }
    /// Forgets everything.
    pub fn clear(&mut self) {
        self.entries.clear();
    }
    /// Stores features of `run`, replacing earlier ones.
    pub fn insert(&mut self, run: StemRun, f: Feature) {
        match self.entries.iter_mut().find(|(r, _)| *r == run) {
            Some(e) => e.1 = f,
            None => self.entries.push((run, f)),
        }
    }
}

/// Runs stems on frames; owns the lidar rasteriser (camera and radar stems
/// need no state: [`frame_stem`]).
#[derive(Debug)]
pub struct StemRunner {
    raster: Rasterizer,
    /// (sequence, capture time) of the lidar frame currently rasterised.
    rastered: Option<(u64, u64)>,
}

fn image_dims(spec: &TensorSpec, stage: &dyn Display) -> Result<[usize; 4], StageError> {
    let bad = || StageError::Input {
        stage: stage.to_string(),
        message: format!("stem input shape {:?} is not [1, H, W, C]", spec.shape),
    };
    if spec.shape.len() != 4 || spec.shape.iter().any(|&d| d <= 0) || spec.shape[0] != 1 {
        return Err(bad());
    }
    Ok([1, spec.shape[1] as usize, spec.shape[2] as usize, spec.shape[3] as usize])
}

fn extract(
    stage: &dyn Display,
    outputs: &ort::session::SessionOutputs<'_>,
    out: &mut Feature,
) -> Result<(), StageError> {
    let v = &outputs[0];
    let (shape, data) = v
        .try_extract_tensor::<f32>()
        .map_err(|e| StageError::Ort { stage: stage.to_string(), message: format!("features: {e}") })?;
    out.shape = shape.iter().map(|&d| d.max(0) as usize).collect();
    out.data.clear();
    out.data.extend_from_slice(data);
    Ok(())
}

fn run_u8(
    stage: &dyn Display,
    session: &mut Session,
    dims: [usize; 4],
    bytes: &[u8],
    ro: &RunOptions,
    terminated: impl Fn() -> bool,
) -> Result<Feature, StageError> {
    let t = TensorRef::from_array_view((dims, bytes))
        .map_err(|e| StageError::Input { stage: stage.to_string(), message: e.to_string() })?;
    let outputs = session.run_with_options(ort::inputs![t], ro).map_err(|e| run_error(stage, e, terminated()))?;
    let mut f = Feature::default();
    extract(stage, &outputs, &mut f)?;
    Ok(f)
}

/// Runs a stem on an already built `uint8 [1, H, W, C]` image (parity
/// checks, tools): `bytes` must hold exactly the stem's input.
pub fn run_image(
    session: &mut Session,
    spec: &ecofusion_types::manifest::StemSpec,
    bytes: &[u8],
) -> Result<Feature, StageError> {
    let stage = format!("stem {:?}", spec.kind);
    let dims = image_dims(&spec.input, &stage)?;
    if bytes.len() != dims.iter().product::<usize>() {
        return Err(StageError::Input {
            stage: stage.to_string(),
            message: format!("{} bytes for input shape {:?}", bytes.len(), spec.input.shape),
        });
    }
    let ro = RunOptions::new().map_err(|e| StageError::Ort { stage: stage.to_string(), message: e.to_string() })?;
    run_u8(&stage, session, dims, bytes, &ro, || false)
}

/// Runs camera or radar stem run `run` on the frame bytes of `view` with
/// the stem's own `session`: ONNX Runtime reads the shared-memory bytes in
/// place unless the rows are padded (then they are packed into a copy).
/// `terminated` says whether the watchdog fired (to tell a termination from a
/// failure).
pub fn frame_stem(
    session: &mut Session,
    manifest: &Manifest,
    run: StemRun,
    view: &SensorView<'_>,
    ro: &RunOptions,
    terminated: impl Fn() -> bool,
) -> Result<Feature, StageError> {
    let (kind, sensor) = run;
    let stage = Stage::Stem(kind, sensor);
    let (spec, dims) = stem_spec(manifest, run, &stage)?;
    if !matches!(kind, StemKind::Camera | StemKind::Radar) {
        return Err(StageError::Input {
            stage: stage.to_string(),
            message: format!("{:?} is not a frame stem", spec.kind),
        });
    }
    let h = view.header;
    let c = dims[3];
    if h.width as usize != dims[2] || h.height as usize != dims[1] {
        return Err(StageError::Input {
            stage: stage.to_string(),
            message: format!("frame {}x{} but the stem takes {}x{}", h.width, h.height, dims[2], dims[1]),
        });
    }
    let row = dims[2] * c;
    let stride = h.stride as usize;
    if stride < row || view.payload.len() < stride * dims[1] {
        return Err(StageError::Input {
            stage: stage.to_string(),
            message: format!(
                "stride {stride} / payload {} too small for {c}-channel rows of {row} bytes",
                view.payload.len()
            ),
        });
    }
    if stride == row {
        // Zero copy: ONNX Runtime reads the shared-memory bytes.
        run_u8(&stage, session, dims, &view.payload[..row * dims[1]], ro, &terminated)
    } else {
        let mut packed = Vec::with_capacity(row * dims[1]);
        for r in 0..dims[1] {
            packed.extend_from_slice(&view.payload[r * stride..r * stride + row]);
        }
        run_u8(&stage, session, dims, &packed, ro, &terminated)
    }
}

fn stem_spec<'m>(
    manifest: &'m Manifest,
    run: StemRun,
    stage: &dyn Display,
) -> Result<(&'m ecofusion_types::manifest::StemSpec, [usize; 4]), StageError> {
    let spec = manifest.stem(run.0).ok_or_else(|| StageError::Input {
        stage: stage.to_string(),
        message: "no such stem in the manifest".into(),
    })?;
    Ok((spec, image_dims(&spec.input, stage)?))
}

impl StemRunner {
    /// A runner for `manifest`'s stems.
    pub fn new(manifest: &Manifest) -> Result<Self, crate::raster::RasterError> {
        Ok(StemRunner { raster: Rasterizer::new(&manifest.lidar_raster)?, rastered: None })
    }

    /// Runs stem run `run` on `view` and stores its features in `out`.
    /// `terminated` says whether the watchdog fired (to tell a termination
    /// from a failure).
    #[allow(clippy::too_many_arguments)]
    #[tracing::instrument(name = "stem", level = "debug", skip_all, fields(stem = ?run.0, sensor = %run.1))]
    pub fn run(
        &mut self,
        sessions: &mut PackSessions,
        manifest: &Manifest,
        run: StemRun,
        view: &SensorView<'_>,
        ro: &RunOptions,
        terminated: impl Fn() -> bool,
        out: &mut FeatureMap,
    ) -> Result<(), StageError> {
        let session = sessions.stems.get_mut(&run.0).ok_or_else(|| StageError::Input {
            stage: Stage::Stem(run.0, run.1).to_string(),
            message: "stem not opened".into(),
        })?;
        let feature = self.run_on(session, manifest, run, view, ro, terminated)?;
        out.insert(run, feature);
        Ok(())
    }

    /// Runs stem run `run` on `view` with the stem's `session` and returns
    /// its features: [`frame_stem`] for camera and radar, the rasteriser then
    /// the stem for lidar (a lidar frame is rasterised once for both of its stems).
    pub fn run_on(
        &mut self,
        session: &mut Session,
        manifest: &Manifest,
        run: StemRun,
        view: &SensorView<'_>,
        ro: &RunOptions,
        terminated: impl Fn() -> bool,
    ) -> Result<Feature, StageError> {
        let (kind, sensor) = run;
        if matches!(kind, StemKind::Camera | StemKind::Radar) {
            return frame_stem(session, manifest, run, view, ro, terminated);
        }
        let stage = Stage::Stem(kind, sensor);
        let (spec, dims) = stem_spec(manifest, run, &stage)?;
        if sensor != Sensor::Lidar {
            return Err(StageError::Input {
                stage: stage.to_string(),
                message: "lidar stems serve the lidar only".into(),
            });
        }
        let key = (view.header.sequence, view.header.capture_time_ns);
        if self.rastered != Some(key) {
            self.rastered = None;
            self.raster
                .rasterize(view.payload)
                .map_err(|e| StageError::Input { stage: stage.to_string(), message: e.to_string() })?;
            self.rastered = Some(key);
        }
        let (img, [w, h]) = if kind == StemKind::LidarBev {
            (self.raster.bev(), self.raster.params().bev_size_px)
        } else {
            (self.raster.forward(), self.raster.params().forward_size_px)
        };
        if dims[1] != h as usize || dims[2] != w as usize || dims[3] != 1 {
            return Err(StageError::Input {
                stage: stage.to_string(),
                message: format!("raster {w}x{h}x1 but the stem takes {:?}", spec.input.shape),
            });
        }
        run_u8(&stage, session, dims, img, ro, &terminated)
    }
}
