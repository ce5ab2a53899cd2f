//! The model-pack manifest (`models/pack/manifest.json`, docs/design.md §4): the
//! only contract between training (Python, which writes it) and serving
//! (Rust, which reads it and checks every ONNX file against it).
//!
//! ```
//! use ecofusion_types::manifest::DType;
//! assert_eq!(serde_json::from_str::<DType>("\"uint8\"").unwrap(), DType::Uint8);
//! ```

use crate::{Branch, BranchFrame, BranchSet, GateKind, ObjectClass, SceneKind, Sensor};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The manifest format this crate reads.
pub const FORMAT_VERSION: u32 = 1;

/// The whole manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Must equal [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Human-readable pack name.
    pub name: String,
    /// Class of each label, label = position + 1 (0 is background).
    pub classes: Vec<ObjectClass>,
    /// The stems (camera, radar, lidar_bev, lidar_forward).
    pub stems: Vec<StemSpec>,
    /// The seven branches, in [`Branch`] index order.
    pub branches: Vec<BranchSpec>,
    /// The learned and table gates.
    pub gates: GateSpecs,
    /// Φ: each configuration as branch indices.
    pub configurations: Vec<Vec<usize>>,
    /// Energy profiles by platform name (`px2`, `host`, ...).
    pub energy: BTreeMap<String, EnergyProfile>,
    /// Sensor extrinsics and intrinsics of the rig the pack was trained for.
    pub calibration: Calibration,
    /// How lidar points become the lidar stems' input images.
    pub lidar_raster: LidarRaster,
    /// Where the pack came from and how good it was at export.
    pub provenance: Provenance,
}

/// Element type of a tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DType {
    /// `uint8`.
    Uint8,
    /// `float32`.
    Float32,
    /// `int64`.
    Int64,
}

/// Name, element type and shape of one model input or output. A negative
/// dimension is dynamic (any size).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorSpec {
    /// Graph input/output name.
    pub name: String,
    /// Element type.
    pub dtype: DType,
    /// Shape; `-1` marks a dynamic dimension.
    pub shape: Vec<i64>,
}

/// The stems a pack has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StemKind {
    /// ResNet-18 conv1..layer1 on an RGB8 camera image; serves both cameras.
    Camera,
    /// The same topology on the Gray8 radar image.
    Radar,
    /// On the lidar rasterised into the radar's BEV grid.
    LidarBev,
    /// On the lidar rasterised into the right camera's image.
    LidarForward,
}

impl StemKind {
    /// Every stem kind.
    pub const ALL: [StemKind; 4] = [StemKind::Camera, StemKind::Radar, StemKind::LidarBev, StemKind::LidarForward];
}

/// One stem model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StemSpec {
    /// Which stem.
    pub kind: StemKind,
    /// ONNX file, relative to the pack folder.
    pub file: String,
    /// Sensors it serves.
    pub sensors: Vec<Sensor>,
    /// `uint8` NHWC input at the sensor's (or raster's) native resolution.
    pub input: TensorSpec,
    /// `float32` NCHW features.
    pub output: TensorSpec,
}

/// One stem output a branch or gate consumes: a stem applied to a sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureInput {
    /// The stem that produced the features.
    pub stem: StemKind,
    /// The sensor whose frame the stem ran on.
    pub sensor: Sensor,
    /// The graph input it feeds.
    pub tensor: TensorSpec,
}

/// One detector branch model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BranchSpec {
    /// Which branch.
    pub branch: Branch,
    /// ONNX file, relative to the pack folder.
    pub file: String,
    /// The frame its boxes are in.
    pub frame: BranchFrame,
    /// Feature inputs, in graph input order.
    pub inputs: Vec<FeatureInput>,
    /// `boxes [N,4]` float32 pixels (x1, y1, x2, y2), `scores [N]` float32,
    /// `labels [N]` int64, in that order.
    pub outputs: Vec<TensorSpec>,
    /// Image size (width, height) of the branch frame in pixels.
    pub frame_size: [u32; 2],
}

/// A learned gate model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateModelSpec {
    /// ONNX file, relative to the pack folder.
    pub file: String,
    /// Every stem's features, in graph input order. A gated sensor's
    /// features are fed as zeros (the gates are trained with sensor dropout).
    pub inputs: Vec<FeatureInput>,
    /// `float32 [1, |Φ|]`: predicted fusion loss per configuration.
    pub output: TensorSpec,
}

impl GateModelSpec {
    /// The stem runs the gate reads, each once, in input order: what a
    /// learned gate runs before it decides.
    ///
    /// ```
    /// use ecofusion_types::Sensor;
    /// use ecofusion_types::manifest::{DType, FeatureInput, GateModelSpec, StemKind, TensorSpec};
    /// let t = |name: &str| TensorSpec { name: name.into(), dtype: DType::Float32, shape: vec![1, 12, 24, 24] };
    /// let input = |stem, sensor, name| FeatureInput { stem, sensor, tensor: t(name) };
    /// let g = GateModelSpec {
    ///     file: "gate_attention.onnx".into(),
    ///     inputs: vec![
    ///         input(StemKind::Camera, Sensor::CameraRight, "camera_right"),
    ///         input(StemKind::Radar, Sensor::Radar, "radar"),
    ///         input(StemKind::Radar, Sensor::Radar, "radar_again"),
    ///     ],
    ///     output: t("losses"),
    /// };
    /// assert_eq!(g.stem_runs(), vec![(StemKind::Camera, Sensor::CameraRight), (StemKind::Radar, Sensor::Radar)]);
    /// ```
    pub fn stem_runs(&self) -> Vec<(StemKind, Sensor)> {
        let mut runs = Vec::with_capacity(self.inputs.len());
        for i in &self.inputs {
            if !runs.contains(&(i.stem, i.sensor)) {
                runs.push((i.stem, i.sensor));
            }
        }
        runs
    }
}

/// The gates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateSpecs {
    /// Deep gate: three conv layers and one linear layer.
    pub deep: GateModelSpec,
    /// Attention gate: the deep gate plus a self-attention layer.
    pub attention: GateModelSpec,
    /// Knowledge gate: scene kind to configuration index in Φ.
    pub knowledge: BTreeMap<SceneKind, usize>,
    /// Mean validation fusion loss per scene kind and configuration index,
    /// from which `knowledge` was derived; the knowledge gate reports these
    /// as its predicted losses.
    pub knowledge_losses: BTreeMap<SceneKind, Vec<f32>>,
}

impl GateSpecs {
    /// The ONNX gate of `kind` (deep or attention); `None` for a gate
    /// without a model of its own (knowledge, loss-based, fixed).
    ///
    /// ```
    /// use ecofusion_types::GateKind;
    /// use ecofusion_types::manifest::{DType, GateModelSpec, GateSpecs, TensorSpec};
    /// let output = TensorSpec { name: "losses".into(), dtype: DType::Float32, shape: vec![1, 127] };
    /// let spec = |file: &str| GateModelSpec { file: file.into(), inputs: vec![], output: output.clone() };
    /// let g = GateSpecs {
    ///     deep: spec("gate_deep.onnx"),
    ///     attention: spec("gate_attention.onnx"),
    ///     knowledge: Default::default(),
    ///     knowledge_losses: Default::default(),
    /// };
    /// assert_eq!(g.learned(GateKind::Attention).unwrap().file, "gate_attention.onnx");
    /// assert!(g.learned(GateKind::Knowledge).is_none());
    /// ```
    pub fn learned(&self, kind: GateKind) -> Option<&GateModelSpec> {
        match kind {
            GateKind::Deep => Some(&self.deep),
            GateKind::Attention => Some(&self.attention),
            GateKind::Knowledge | GateKind::LossBased | GateKind::Fixed => None,
        }
    }
}

/// Latency and energy of one model on one platform.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cost {
    /// Median latency, milliseconds.
    pub latency_ms: f64,
    /// Energy per run, joules.
    pub energy_j: f64,
}

/// Per-model costs on one platform.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnergyProfile {
    /// Platform power under load used to turn latency into energy, watts.
    pub platform_power_w: f64,
    /// Per stem kind.
    pub stems: BTreeMap<StemKind, Cost>,
    /// Per branch.
    pub branches: BTreeMap<Branch, Cost>,
    /// Where the figures come from (paper table, `ecofusion profile` run).
    pub source: String,
}

/// Extrinsics of one sensor relative to the radar (RADIATE convention).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Extrinsics {
    /// Translation, metres.
    pub translation: [f64; 3],
    /// Rotation, degrees (x, y, z).
    pub rotation_deg: [f64; 3],
}

/// Pinhole intrinsics with two radial distortion terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Radial k1.
    pub k1: f64,
    /// Radial k2.
    pub k2: f64,
}

/// The radar's cartesian image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RadarGrid {
    /// Metres per pixel.
    pub m_per_px: f64,
    /// Radar position in the image, px (x, y).
    pub centre_px: [f64; 2],
    /// Image size, px (width, height).
    pub size_px: [u32; 2],
}

/// The rig's calibration (RADIATE `default-calib.yaml`, docs/design.md §8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Radar image geometry.
    pub radar: RadarGrid,
    /// Lidar pose.
    pub lidar: Extrinsics,
    /// Left camera pose.
    pub camera_left: Extrinsics,
    /// Right camera pose.
    pub camera_right: Extrinsics,
    /// Left camera intrinsics.
    pub camera_left_intrinsics: Intrinsics,
    /// Right camera intrinsics.
    pub camera_right_intrinsics: Intrinsics,
    /// Stereo baseline term TX as the SDK gives it (px x fx units).
    pub stereo_tx: f64,
}

/// Parameters of the lidar rasterisation; the algorithm itself is the
/// shared function tested against `models/testvectors/lidar_raster.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LidarRaster {
    /// BEV image width and height, px (the radar grid's).
    pub bev_size_px: [u32; 2],
    /// BEV cell size, metres (100/576 as the SDK draws it).
    pub bev_cell_m: f64,
    /// Points with z at or below this (lidar frame, metres) are ground and dropped.
    pub ground_z_m: f64,
    /// Forward image width and height, px (the right camera's).
    pub forward_size_px: [u32; 2],
    /// Range mapped to the darkest forward-image value, metres.
    pub forward_max_range_m: f64,
}

/// Where the pack came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// Dataset description (path, set, sequence count).
    pub dataset: String,
    /// The command that rebuilt this pack.
    pub command: String,
    /// Git commit of the training code.
    pub commit: String,
    /// Training profile (`smoke`, `full`).
    pub profile: String,
    /// Metrics at export (mAP per branch, gate correlation, ...). Free-form on
    /// purpose (`serde_json::Value`): the training pipeline adds metrics as it
    /// grows, the service never reads them, and `ecofusion eval` copies them
    /// into its report as they are.
    pub metrics: BTreeMap<String, serde_json::Value>,
    /// When the learned gates were retrained on this pack's own stems and
    /// branches after training (`python -m ecofusion_models.cli regate`): the
    /// command, its commit, the feature keys the gates read and what it
    /// measured. Free-form, as `metrics`; absent for a pack as training wrote it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub regate: Option<serde_json::Value>,
}

/// A structural inconsistency in a manifest.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ManifestError {
    /// The format version is not [`FORMAT_VERSION`].
    #[error("manifest format_version {found}, this build reads {FORMAT_VERSION}")]
    Version {
        /// The version found.
        found: u32,
    },
    /// `classes` is not RADIATE's eight in label order.
    #[error("manifest classes must be the eight RADIATE classes in label order, found {0:?}")]
    Classes(Vec<ObjectClass>),
    /// A stem kind is missing or repeated.
    #[error("manifest stems: {0}")]
    Stems(String),
    /// `branches` is not the seven branches in index order.
    #[error("manifest branch #{index} is `{found}`, expected `{expected}`")]
    BranchOrder {
        /// Position in the list.
        index: usize,
        /// The branch found there.
        found: String,
        /// The branch expected there.
        expected: String,
    },
    /// Fewer than seven branches.
    #[error("manifest lists {0} branches, expected 7")]
    BranchCount(usize),
    /// A configuration is empty or names an unknown or repeated branch.
    #[error("configuration #{index} {branches:?} is invalid: {why}")]
    Configuration {
        /// Position in Φ.
        index: usize,
        /// Its branch indices.
        branches: Vec<usize>,
        /// What is wrong.
        why: &'static str,
    },
    /// The knowledge table names a configuration index outside Φ.
    #[error("knowledge gate maps `{scene}` to configuration {index}, but Φ has {len}")]
    Knowledge {
        /// Scene kind.
        scene: SceneKind,
        /// The index it names.
        index: usize,
        /// |Φ|.
        len: usize,
    },
    /// A knowledge-loss row does not have |Φ| entries.
    #[error("knowledge_losses for `{scene}` has {found} entries, Φ has {len}")]
    KnowledgeLosses {
        /// Scene kind.
        scene: SceneKind,
        /// Entries found.
        found: usize,
        /// |Φ|.
        len: usize,
    },
    /// An energy profile lacks a stem or branch.
    #[error("energy profile `{profile}` has no cost for {what}")]
    Energy {
        /// Profile name.
        profile: String,
        /// The stem or branch without a cost.
        what: String,
    },
}

impl Manifest {
    /// Φ as branch sets, in manifest order.
    pub fn configuration_sets(&self) -> Vec<BranchSet> {
        self.configurations.iter().map(|c| c.iter().filter_map(|&i| Branch::ALL.get(i).copied()).collect()).collect()
    }

    /// The stem of `kind`, if present.
    pub fn stem(&self, kind: StemKind) -> Option<&StemSpec> {
        self.stems.iter().find(|s| s.kind == kind)
    }

    /// Checks the manifest's internal consistency (not the ONNX files: the
    /// service checks those against it when it loads them). Reports the first
    /// problem found.
    ///
    /// ```
    /// # use ecofusion_types::manifest::*;
    /// // `validate` is what `ecofusion serve` runs before loading any model.
    /// fn check(m: &Manifest) -> Result<(), ManifestError> { m.validate() }
    /// ```
    pub fn validate(&self) -> Result<(), ManifestError> {
        if self.format_version != FORMAT_VERSION {
            return Err(ManifestError::Version { found: self.format_version });
        }
        if self.classes != ObjectClass::ALL {
            return Err(ManifestError::Classes(self.classes.clone()));
        }
        for kind in StemKind::ALL {
            let n = self.stems.iter().filter(|s| s.kind == kind).count();
            if n != 1 {
                return Err(ManifestError::Stems(format!("{kind:?} appears {n} times, expected once")));
            }
        }
        if self.branches.len() != Branch::ALL.len() {
            return Err(ManifestError::BranchCount(self.branches.len()));
        }
        for (index, (spec, expected)) in self.branches.iter().zip(Branch::ALL).enumerate() {
            if spec.branch != expected {
                return Err(ManifestError::BranchOrder {
                    index,
                    found: spec.branch.name().into(),
                    expected: expected.name().into(),
                });
            }
        }
        for (index, c) in self.configurations.iter().enumerate() {
            let why = if c.is_empty() {
                Some("empty")
            } else if c.iter().any(|&b| b >= Branch::ALL.len()) {
                Some("branch index out of range")
            } else if (1..c.len()).any(|i| c[..i].contains(&c[i])) {
                Some("repeated branch")
            } else {
                None
            };
            if let Some(why) = why {
                return Err(ManifestError::Configuration { index, branches: c.clone(), why });
            }
        }
        let len = self.configurations.len();
        for (&scene, &index) in &self.gates.knowledge {
            if index >= len {
                return Err(ManifestError::Knowledge { scene, index, len });
            }
        }
        for (&scene, row) in &self.gates.knowledge_losses {
            if row.len() != len {
                return Err(ManifestError::KnowledgeLosses { scene, found: row.len(), len });
            }
        }
        for (name, profile) in &self.energy {
            for kind in StemKind::ALL {
                if !profile.stems.contains_key(&kind) {
                    return Err(ManifestError::Energy { profile: name.clone(), what: format!("stem {kind:?}") });
                }
            }
            for b in Branch::ALL {
                if !profile.branches.contains_key(&b) {
                    return Err(ManifestError::Energy { profile: name.clone(), what: format!("branch {b}") });
                }
            }
        }
        Ok(())
    }
}
