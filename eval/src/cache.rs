//! Runs every stem, branch and learned gate once per test frame through the
//! service's own stages ([`StemRunner`], [`run_branch`], [`gate::run_learned`],
//! [`to_camera_right`], [`weighted_boxes_fusion`], [`fusion_loss`]) and keeps
//! what the tables need ([`FrameRecord`]), timing each model on this host.

use super::EvalError;
use super::tables::{FrameRecord, MeasuredLatency, variant_gated};
use ecofusion_radiate::{FrameShape, Sequence, SyncedFrames};
use ecofusion_service::branches::run_branch;
use ecofusion_service::energy::{CostModel, StemRun};
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::fuse::loss::{GroundTruth, fusion_loss};
use ecofusion_service::fuse::project::to_camera_right;
use ecofusion_service::fuse::wbf::{WbfParams, weighted_boxes_fusion};
use ecofusion_service::gate;
use ecofusion_service::pack::{ModelPack, PackSessions};
use ecofusion_service::pipeline::SensorView;
use ecofusion_service::stems::{FeatureMap, StemRunner};
use ecofusion_types::{Branch, BranchSet, FrameHeader, GateKind, MAX_DETECTIONS, Sensor};
use ort::session::RunOptions;
use std::collections::BTreeMap;
use std::time::Instant;

/// Per-model latency samples, ms.
#[derive(Debug, Default)]
pub struct Timings {
    stems: BTreeMap<String, Vec<f64>>,
    branches: BTreeMap<String, Vec<f64>>,
    gates: BTreeMap<String, Vec<f64>>,
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        0.0
    } else if v.len() % 2 == 1 {
        v[v.len() / 2]
    } else {
        0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
    }
}

impl Timings {
    /// Medians (the first sample of each model, its warm-up, left out when there are more).
    pub fn medians(&self) -> MeasuredLatency {
        let m = |t: &BTreeMap<String, Vec<f64>>| {
            t.iter().map(|(k, v)| (k.clone(), median(if v.len() > 1 { &v[1..] } else { v }))).collect()
        };
        MeasuredLatency { stems_ms: m(&self.stems), branches_ms: m(&self.branches), gates_ms: m(&self.gates) }
    }
}

/// The ground truth evaluation scores radar frame `radar_index` of `seq`
/// against, in the right camera frame that RADIATE's sync pairs with it:
/// RADIATE's definition (the frame's annotations projected with the
/// pseudo-3D box; the simulator's sensor truth only adds `difficult`,
/// [`ecofusion_radiate::camera_ground_truth`]), as
/// [`crate::map::voc_map`] takes it. `None` when the sequence has no
/// annotations, no such radar frame or no right-camera frame. The demo's
/// running mAP reads ground truth through this function too.
///
/// ```no_run
/// use ecofusion_radiate::Sequence;
/// use ecofusion_types::Sensor;
/// let seq = Sequence::open("target/demo/drive/00_city".as_ref()).unwrap();
/// let first = seq.frames(Sensor::Radar)[0].index;
/// let gt = ecofusion_eval::cache::camera_ground_truth(&seq, first);
/// assert!(gt.is_some_and(|g| g.iter().all(|b| (1..=8).contains(&b.label))));
/// ```
pub fn camera_ground_truth(seq: &Sequence, radar_index: u32) -> Option<Vec<GroundTruth>> {
    let gt = seq.camera_ground_truth(radar_index).ok()?;
    gt.camera_index?;
    Some(
        gt.boxes
            .iter()
            .map(|b| GroundTruth { bbox: b.bbox.map(|v| v as f64), label: b.class.label(), difficult: b.difficult })
            .collect(),
    )
}

/// One buffer per sensor, each the sensor's largest payload, that frames
/// are decoded into with the header the service would see.
#[derive(Debug)]
pub struct FrameBuffers {
    buffers: [Vec<u8>; 4],
}

impl Default for FrameBuffers {
    fn default() -> Self {
        FrameBuffers { buffers: std::array::from_fn(|i| vec![0u8; Sensor::ALL[i].geometry().max_payload_bytes()]) }
    }
}

/// A decoded frame's header and payload length, by [`Sensor::index`].
pub type LoadedHeaders = [Option<(FrameHeader, usize)>; 4];

impl FrameBuffers {
    /// Decodes the frames of `synced` (from `seq`) and returns their headers
    /// (sequence number the RADIATE index, capture time its timestamp).
    pub fn load(&mut self, seq: &Sequence, synced: &SyncedFrames) -> Result<LoadedHeaders, EvalError> {
        let read = |e: ecofusion_radiate::ReadError| EvalError::Data(e.to_string());
        let mut headers: LoadedHeaders = [None; 4];
        for s in Sensor::ALL {
            if let Some(f) = synced.get(s) {
                let shape = seq.load_into(f, &mut self.buffers[s.index()]).map_err(read)?;
                let mut h = match shape {
                    FrameShape::Image { width, height, stride } => {
                        let mut h = FrameHeader::image(s, f.index as u64, f.timestamp_ns, width, height);
                        h.stride = stride;
                        h
                    }
                    FrameShape::Points { count } => FrameHeader::points(s, f.index as u64, f.timestamp_ns, count),
                };
                h.source_time_ns = f.timestamp_ns;
                h.source_index = f.index;
                headers[s.index()] = Some((h, shape.payload_len()));
            }
        }
        Ok(headers)
    }

    /// The sensor views over `headers` (what ingest hands the pipeline).
    pub fn views<'a>(&'a self, headers: &'a LoadedHeaders) -> [Option<SensorView<'a>>; 4] {
        std::array::from_fn(|i| {
            headers[i].as_ref().map(|(h, len)| SensorView { header: h, payload: &self.buffers[i][..*len] })
        })
    }
}

/// The opened pack and scratch state for caching frames.
pub struct FrameCache<'p> {
    pack: &'p ModelPack,
    sessions: PackSessions,
    stems: StemRunner,
    configs: Vec<BranchSet>,
    costs: CostModel,
    wbf: WbfParams,
    frames: FrameBuffers,
    zeros: Vec<Vec<f32>>,
    /// Latency samples so far.
    pub timings: Timings,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl<'p> FrameCache<'p> {
    /// Sets up caching over `pack` with opened `sessions`.
    pub fn new(
        pack: &'p ModelPack,
        sessions: PackSessions,
        costs: CostModel,
        wbf: WbfParams,
    ) -> Result<Self, EvalError> {
        Ok(FrameCache {
            pack,
            sessions,
            stems: StemRunner::new(pack.manifest()).map_err(|e| EvalError::Pipeline(e.into()))?,
            configs: pack.manifest().configuration_sets(),
            costs,
            wbf,
            frames: FrameBuffers::default(),
            zeros: Vec::new(),
            timings: Timings::default(),
        })
    }

    /// Caches radar frame `radar_index` of `seq`; `None` when the frame has
    /// no right-camera ground truth ([`camera_ground_truth`]).
    #[tracing::instrument(name = "eval_frame", level = "debug", skip_all, fields(seq = %seq.meta().name, radar = radar_index))]
    pub fn frame(&mut self, seq: &Sequence, radar_index: u32) -> Result<Option<FrameRecord>, EvalError> {
        let m = self.pack.manifest();
        let synced = seq.sync(radar_index);
        let Some(ground_truth) = camera_ground_truth(seq, radar_index) else { return Ok(None) };
        let headers = self.frames.load(seq, &synced)?;
        let available = Sensor::ALL.into_iter().filter(|s| headers[s.index()].is_some()).collect();
        let buffers = &self.frames.buffers;
        let ro = RunOptions::new().map_err(|e| EvalError::Data(format!("ONNX Runtime run options: {e}")))?;
        let mut features = FeatureMap::default();
        let mut runs: Vec<StemRun> = self.costs.stem_runs(Branch::ALL.into_iter().collect());
        for spec in [&m.gates.deep, &m.gates.attention] {
            for i in &spec.inputs {
                if !runs.contains(&(i.stem, i.sensor)) {
                    runs.push((i.stem, i.sensor));
                }
            }
        }
        for run in runs {
            let Some((h, len)) = &headers[run.1.index()] else { continue };
            let view = SensorView { header: h, payload: &buffers[run.1.index()][..*len] };
            let t = Instant::now();
            self.stems
                .run(&mut self.sessions, m, run, &view, &ro, || false, &mut features)
                .map_err(|e| EvalError::Pipeline(e.into()))?;
            self.timings.stems.entry(format!("{:?}", run.0)).or_default().push(ms(t));
        }
        // Every branch whose sensors are there, projected into the right camera.
        let mut outputs: Vec<Option<Vec<BoxDet>>> = vec![None; 7];
        for b in Branch::ALL {
            let spec = &m.branches[b.index()];
            if !spec.inputs.iter().all(|i| features.contains((i.stem, i.sensor))) {
                continue;
            }
            let t = Instant::now();
            let dets = run_branch(self.sessions.branch(b), spec, &features, &ro, || false)
                .map_err(|e| EvalError::Pipeline(e.into()))?;
            self.timings.branches.entry(b.name().to_string()).or_default().push(ms(t));
            outputs[b.index()] = Some(to_camera_right(&dets, spec.frame, spec.frame_size));
        }
        // Learned gates on every gated-sensor variant (gated features fed as zeros, as the service).
        let n = self.configs.len();
        let mut learned: [[Vec<f32>; 4]; 2] = Default::default();
        for (g, kind) in [GateKind::Deep, GateKind::Attention].into_iter().enumerate() {
            for (v, slot) in learned[g].iter_mut().enumerate() {
                let gated = variant_gated(v);
                let mut fm = FeatureMap::default();
                for r in features.runs() {
                    if !gated.contains(r.1)
                        && let Some(f) = features.get(r)
                    {
                        fm.insert(r, f.clone());
                    }
                }
                let (Some(session), Some(spec)) = (self.sessions.learned_gate(kind), m.gates.learned(kind)) else {
                    return Err(EvalError::Data(format!("gate {kind} has no ONNX model")));
                };
                let t = Instant::now();
                *slot = gate::run_learned(session, spec, &fm, n, &ro, || false, &mut self.zeros)
                    .map_err(|e| EvalError::Pipeline(e.into()))?;
                if v == 0 {
                    self.timings.gates.entry(kind.name().to_string()).or_default().push(ms(t));
                }
            }
        }
        let image = self.wbf.image_size;
        let mut fused = Vec::with_capacity(n);
        let mut true_loss = Vec::with_capacity(n);
        for c in &self.configs {
            let inputs: Vec<Vec<BoxDet>> = c.iter().map(|b| outputs[b.index()].clone().unwrap_or_default()).collect();
            let f: Vec<BoxDet> = weighted_boxes_fusion(&inputs, None, &self.wbf)
                .map_err(|e| EvalError::Pipeline(e.into()))?
                .into_iter()
                .take(MAX_DETECTIONS)
                .map(|f| f.det)
                .collect();
            let l = fusion_loss(&f, &ground_truth, image).map_err(|e| EvalError::Pipeline(e.into()))?;
            true_loss.push(l.total as f32);
            fused.push(f);
        }
        let empty_loss =
            fusion_loss(&[], &ground_truth, image).map_err(|e| EvalError::Pipeline(e.into()))?.total as f32;
        Ok(Some(FrameRecord {
            sequence: seq.meta().name.clone(),
            scene: seq.meta().scene,
            time_ns: synced.get(Sensor::Radar).map(|f| f.timestamp_ns).unwrap_or(0),
            available,
            ground_truth,
            knowledge: gate::knowledge_losses(m, Some(seq.meta().scene)),
            learned,
            fused,
            true_loss,
            empty_loss,
        }))
    }
}
