//! The paper's tables and figures from cached per-frame outputs.
//!
//! Every setting (a fixed configuration, or a gate with λ_E and γ) is
//! evaluated by re-running only the service's own decision and fusion on the
//! cached branch outputs: [`ecofusion_service::optimize::decide`] on the same
//! [`Problem`] the pipeline builds (losses from the gate, E(φ) from the
//! decision profile, profiled latency still needed, gated and available
//! sensors, time left), then the cached WBF result of the chosen
//! configuration. Energy counts what the service counts: the stems that ran
//! (a learned gate first runs every available stem) plus φ*'s branches.

use ecofusion_service::advisory::{AdvisoryConfig, AdvisoryPolicy};
use ecofusion_service::energy::{CostModel, StemRun};
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::fuse::loss::GroundTruth;
use ecofusion_service::gate::GateKind;
use ecofusion_service::optimize::{self, OptimizeParams, Problem};
use ecofusion_types::{BranchSet, SceneKind, Sensor, SensorSet};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use super::map::{ImageDets, voc_map};

/// Index of a gated-sensor combination in [`FrameRecord::learned`]: bit 0
/// radar gated, bit 1 lidar gated.
pub fn gated_variant(gated: SensorSet) -> usize {
    (gated.contains(Sensor::Radar) as usize) | ((gated.contains(Sensor::Lidar) as usize) << 1)
}

/// The gated set of variant `v` (inverse of [`gated_variant`]).
pub fn variant_gated(v: usize) -> SensorSet {
    let mut s = SensorSet::EMPTY;
    if v & 1 == 1 {
        s = s.with(Sensor::Radar);
    }
    if v & 2 == 2 {
        s = s.with(Sensor::Lidar);
    }
    s
}

/// Everything evaluation keeps of one test frame (one radar frame and the
/// frames synchronised with it).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    /// Sequence folder name.
    pub sequence: String,
    /// Scene kind.
    pub scene: SceneKind,
    /// Radar frame time, ns (orders the cycles of a sequence).
    pub time_ns: u64,
    /// Sensors with a frame.
    pub available: SensorSet,
    /// Right-camera ground truth.
    pub ground_truth: Vec<GroundTruth>,
    /// Knowledge gate's predicted losses (the scene's row).
    pub knowledge: Vec<f32>,
    /// Deep and attention gates' predicted losses, per gated variant
    /// ([`gated_variant`]): the features of gated sensors fed as zeros.
    pub learned: [[Vec<f32>; 4]; 2],
    /// Fused detections of every configuration (right camera), by index in Φ.
    pub fused: Vec<Vec<BoxDet>>,
    /// True fusion loss of every configuration.
    pub true_loss: Vec<f32>,
    /// Fusion loss of publishing nothing.
    pub empty_loss: f32,
}

impl FrameRecord {
    /// The predicted losses of `gate` with `gated` sensors.
    pub fn losses(&self, gate: GateKind, gated: SensorSet) -> Vec<f32> {
        match gate {
            GateKind::Knowledge => self.knowledge.clone(),
            GateKind::Deep => self.learned[0][gated_variant(gated)].clone(),
            GateKind::Attention => self.learned[1][gated_variant(gated)].clone(),
            GateKind::LossBased | GateKind::Fixed => self.true_loss.clone(),
        }
    }
}

/// Host latencies measured during the run (median per model, ms).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MeasuredLatency {
    /// Per stem kind.
    pub stems_ms: BTreeMap<String, f64>,
    /// Per branch.
    pub branches_ms: BTreeMap<String, f64>,
    /// Per learned gate.
    pub gates_ms: BTreeMap<String, f64>,
}

/// Φ, its cost models and the deadline: what a decision needs besides the frame.
#[derive(Debug, Clone)]
pub struct EvalSetup {
    /// Φ.
    pub configurations: Vec<BranchSet>,
    /// Decision and reported energy profile (`px2`).
    pub px2: CostModel,
    /// The pack's `host` profile, if it has one.
    pub host: Option<CostModel>,
    /// Host latencies measured in this run.
    pub measured: MeasuredLatency,
    /// Cycle deadline, ms (the optimizer's time budget on the profile).
    pub deadline_ms: f64,
    /// The stem runs the deep and attention gates take (their manifest inputs).
    pub gate_stems: [Vec<StemRun>; 2],
}

/// What one setting is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setting {
    /// A configuration forced (baselines).
    Fixed(usize),
    /// EcoFusion with a gate and γ, λ_E.
    Gate(GateKind, OptimizeParams),
}

/// One cycle's decision and costs.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleResult {
    /// φ*, if any.
    pub chosen: Option<usize>,
    /// Sensors the unconstrained optimum wants (for the advisory).
    pub wanted: SensorSet,
    /// Stem runs executed.
    pub stems: Vec<StemRun>,
    /// Compute energy on px2, J.
    pub energy_px2_j: f64,
    /// Compute energy on the host profile, J.
    pub energy_host_j: Option<f64>,
    /// Profiled px2 latency, ms.
    pub latency_px2_ms: f64,
    /// Latency from this run's host measurements, ms.
    pub latency_host_ms: f64,
}

fn measured_ms(setup: &EvalSetup, stems: &[StemRun], branches: BranchSet, gate: Option<GateKind>) -> f64 {
    let m = &setup.measured;
    stems.iter().map(|(k, _)| m.stems_ms.get(&format!("{k:?}")).copied().unwrap_or(0.0)).sum::<f64>()
        + branches.iter().map(|b| m.branches_ms.get(b.name()).copied().unwrap_or(0.0)).sum::<f64>()
        + gate.and_then(|g| m.gates_ms.get(g.name()).copied()).unwrap_or(0.0)
}

fn latency_of(c: &CostModel, stems: &[StemRun], branches: BranchSet) -> f64 {
    stems.iter().map(|(k, _)| c.stem_cost(*k).latency_ms).sum::<f64>()
        + branches.iter().map(|b| c.branch_cost(b).latency_ms).sum::<f64>()
}

/// Decides one cycle of `setting` on `frame` with `gated` sensors, as the service does.
pub fn decide(setup: &EvalSetup, frame: &FrameRecord, setting: Setting, gated: SensorSet) -> CycleResult {
    match setting {
        Setting::Fixed(_) => decide_with(setup, frame, setting, &[], gated),
        Setting::Gate(g, _) => decide_with(setup, frame, setting, &frame.losses(g, gated), gated),
    }
}

/// [`decide`] with the gate's predicted losses given (`losses`, by index in Φ) instead
/// of read from the frame: how [`evaluate_expected_oracle`] decides on expected losses.
/// A fixed configuration ignores them.
fn decide_with(
    setup: &EvalSetup,
    frame: &FrameRecord,
    setting: Setting,
    losses: &[f32],
    gated: SensorSet,
) -> CycleResult {
    let n = setup.configurations.len();
    let available = frame.available.iter().filter(|s| !gated.contains(*s)).collect::<SensorSet>();
    let (chosen, wanted, mut stems, gate) = match setting {
        Setting::Fixed(c) => (Some(c), setup.configurations[c].sensors(), Vec::new(), None),
        Setting::Gate(g, params) => {
            // A learned gate first runs every available stem (its inputs).
            let done: Vec<StemRun> = match g {
                GateKind::Deep => setup.gate_stems[0].iter().copied().filter(|r| available.contains(r.1)).collect(),
                GateKind::Attention => {
                    setup.gate_stems[1].iter().copied().filter(|r| available.contains(r.1)).collect()
                }
                _ => Vec::new(),
            };
            let latency: Vec<f64> =
                setup.configurations.iter().map(|&c| setup.px2.remaining_latency_ms(c, &done)).collect();
            let energy: Vec<f64> = setup.configurations.iter().map(|&c| setup.px2.energy_j(c)).collect();
            let spent = latency_of(&setup.px2, &done, BranchSet::EMPTY);
            let problem = Problem {
                losses,
                energy_j: &energy,
                latency_ms: &latency,
                configurations: &setup.configurations,
                gated,
                available,
                time_left_ms: setup.deadline_ms - spent,
            };
            // As the service: `wanted` (the choice were nothing gated) is what the advisory
            // keeps measuring. Its losses are the gate's on the gated input.
            let d = optimize::decide(&problem, &params);
            // No choice even ungated: every sensor stays wanted, as in the service.
            let wanted = d.wanted.map(|c| setup.configurations[c].sensors()).unwrap_or(SensorSet::ALL);
            (d.chosen, wanted, done, Some(g))
        }
    };
    debug_assert!(chosen.is_none_or(|c| c < n));
    let branches = chosen.map(|c| setup.configurations[c]).unwrap_or(BranchSet::EMPTY);
    for r in setup.px2.stem_runs(branches) {
        if !stems.contains(&r) {
            stems.push(r);
        }
    }
    CycleResult {
        chosen,
        wanted,
        energy_px2_j: setup.px2.energy_of_run(&stems, branches),
        energy_host_j: setup.host.as_ref().map(|h| h.energy_of_run(&stems, branches)),
        latency_px2_ms: latency_of(&setup.px2, &stems, branches),
        latency_host_ms: measured_ms(setup, &stems, branches, gate.filter(|g| g.needs_features())),
        stems,
    }
}

/// Metrics of one setting over a set of frames.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// mAP@0.5, right camera, VOC all-point; `null` without ground truth.
    pub map: Option<f64>,
    /// Mean fusion loss per frame.
    pub avg_loss: f64,
    /// Mean compute energy per frame, px2 profile, J.
    pub energy_px2_j: f64,
    /// Mean compute energy per frame, host profile, J (`null`: the pack has no host profile).
    pub energy_host_j: Option<f64>,
    /// Mean profiled latency per frame, px2, ms.
    pub latency_px2_ms: f64,
    /// Mean latency per frame from this run's host measurements, ms.
    pub latency_host_ms: f64,
    /// Frames.
    pub frames: usize,
    /// How often each configuration was chosen (its branches, e.g. `radar+lidar`).
    pub chosen: BTreeMap<String, usize>,
}

/// Evaluates `setting` over `frames` (no clock gating).
pub fn evaluate(setup: &EvalSetup, frames: &[&FrameRecord], setting: Setting) -> Metrics {
    let results: Vec<CycleResult> = frames.iter().map(|f| decide(setup, f, setting, SensorSet::EMPTY)).collect();
    metrics(setup, frames, &results)
}

/// Each frame's *expected* loss of every configuration: its true loss averaged over
/// the frames at most `k` places before and after it in the same sequence (by radar
/// time; fewer at a sequence's ends). `k` 0 gives the true losses.
///
/// A frame's true loss is one draw of what a configuration scores in its context
/// (which objects each branch happened to find). A gate sees the context, not the
/// draw, so the loss-based gate on these losses is what a gate that predicted each
/// context's expected loss perfectly would reach: the ceiling of any deployable gate,
/// where the loss-based gate on the true losses (the per-frame oracle) is not.
///
/// ```
/// # use ecofusion_eval::tables::{expected_losses, FrameRecord};
/// # use ecofusion_types::{SceneKind, SensorSet};
/// let frame = |seq: &str, t: u64, loss: f32| FrameRecord {
///     sequence: seq.into(), scene: SceneKind::Fog, time_ns: t, available: SensorSet::EMPTY,
///     ground_truth: vec![], knowledge: vec![], learned: Default::default(), fused: vec![vec![]],
///     true_loss: vec![loss], empty_loss: 3.0,
/// };
/// let frames = [frame("a", 0, 0.0), frame("a", 1, 3.0), frame("a", 2, 6.0), frame("b", 0, 9.0)];
/// let refs: Vec<&FrameRecord> = frames.iter().collect();
/// assert_eq!(expected_losses(&refs, 1), vec![vec![1.5], vec![3.0], vec![4.5], vec![9.0]]);
/// ```
pub fn expected_losses(frames: &[&FrameRecord], k: usize) -> Vec<Vec<f32>> {
    let mut by_seq: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, f) in frames.iter().enumerate() {
        by_seq.entry(f.sequence.as_str()).or_default().push(i);
    }
    let mut out: Vec<Vec<f32>> = vec![Vec::new(); frames.len()];
    for idx in by_seq.values_mut() {
        idx.sort_by_key(|&i| frames[i].time_ns);
        for (pos, &i) in idx.iter().enumerate() {
            let window = &idx[pos.saturating_sub(k)..(pos + k + 1).min(idx.len())];
            let mut sum = vec![0f64; frames[i].true_loss.len()];
            for &j in window {
                for (s, &v) in sum.iter_mut().zip(&frames[j].true_loss) {
                    *s += v as f64;
                }
            }
            out[i] = sum.iter().map(|&s| (s / window.len() as f64) as f32).collect();
        }
    }
    out
}

/// The loss-based gate with `params` on each frame's expected losses over ±`k` frames
/// ([`expected_losses`]): the best a gate that sees only the context can do with these
/// branches. Scored on the true detections and losses, no clock gating.
pub fn evaluate_expected_oracle(
    setup: &EvalSetup,
    frames: &[&FrameRecord],
    k: usize,
    params: OptimizeParams,
) -> Metrics {
    let expected = expected_losses(frames, k);
    let setting = Setting::Gate(GateKind::LossBased, params);
    let results: Vec<CycleResult> =
        frames.iter().zip(&expected).map(|(f, l)| decide_with(setup, f, setting, l, SensorSet::EMPTY)).collect();
    metrics(setup, frames, &results)
}

fn metrics(setup: &EvalSetup, frames: &[&FrameRecord], results: &[CycleResult]) -> Metrics {
    let n = frames.len().max(1) as f64;
    let empty: Vec<BoxDet> = Vec::new();
    let images: Vec<ImageDets<'_>> = frames
        .iter()
        .zip(results)
        .map(|(f, r)| ImageDets {
            detections: r.chosen.map(|c| &f.fused[c]).unwrap_or(&empty),
            ground_truth: &f.ground_truth,
        })
        .collect();
    let mut chosen = BTreeMap::new();
    for r in results {
        let name = r.chosen.map(|c| setup.configurations[c].to_string()).unwrap_or_else(|| "none".into());
        *chosen.entry(name).or_insert(0) += 1;
    }
    Metrics {
        map: voc_map(&images, 0.5).map,
        avg_loss: frames
            .iter()
            .zip(results)
            .map(|(f, r)| r.chosen.map(|c| f.true_loss[c]).unwrap_or(f.empty_loss) as f64)
            .sum::<f64>()
            / n,
        energy_px2_j: results.iter().map(|r| r.energy_px2_j).sum::<f64>() / n,
        energy_host_j: setup.host.as_ref().map(|_| results.iter().filter_map(|r| r.energy_host_j).sum::<f64>() / n),
        latency_px2_ms: results.iter().map(|r| r.latency_px2_ms).sum::<f64>() / n,
        latency_host_ms: results.iter().map(|r| r.latency_host_ms).sum::<f64>() / n,
        frames: frames.len(),
        chosen,
    }
}

/// Sensor, platform and combined energy of a replay, J (sums over cycles).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EnergySplit {
    /// Sensor energy, J.
    pub sensor_j: f64,
    /// Platform (compute, px2 profile) energy, J.
    pub platform_j: f64,
    /// Sum, J.
    pub combined_j: f64,
}

/// One scene kind's row of Table 4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GatingRow {
    /// Scene kind, or `overall`.
    pub scene: String,
    /// Cycles (radar frames).
    pub cycles: usize,
    /// Late fusion, every sensor measuring.
    pub late: EnergySplit,
    /// EcoFusion with the advisory replayed.
    pub ecofusion: EnergySplit,
    /// 100 · (1 − EcoFusion combined / late combined).
    pub savings_pct: f64,
    /// Fraction of cycles the radar was gated.
    pub radar_gated_fraction: f64,
    /// Fraction of cycles the lidar was gated.
    pub lidar_gated_fraction: f64,
    /// EcoFusion's mean fusion loss under gating.
    pub avg_loss: f64,
}

/// Sensor energy of one cycle of length `dt_s` with `gated` sensors, J.
pub fn sensor_energy_j(gated: SensorSet, dt_s: f64) -> f64 {
    Sensor::ALL
        .into_iter()
        .map(|s| {
            let p = if gated.contains(s) { s.motor_power_w() } else { s.measuring_power_w() + s.motor_power_w() };
            p * dt_s
        })
        .sum()
}

/// The advisory policy of the service replayed over each sequence's cycles
/// (one per radar frame, at the radar's timestamps, sequences in name
/// order): each frame with the sensors gated at its cycle and the decision
/// of `setting` under that gating.
pub fn replay_gated<'f>(
    setup: &EvalSetup,
    frames: &'f [FrameRecord],
    setting: Setting,
    advisory: AdvisoryConfig,
) -> Vec<(&'f FrameRecord, SensorSet, CycleResult)> {
    let mut by_seq: BTreeMap<&str, Vec<&FrameRecord>> = BTreeMap::new();
    for f in frames {
        by_seq.entry(f.sequence.as_str()).or_default().push(f);
    }
    let mut out = Vec::with_capacity(frames.len());
    for (_, mut seq) in by_seq {
        seq.sort_by_key(|f| f.time_ns);
        let t0 = seq[0].time_ns;
        let mut policy = AdvisoryPolicy::new(advisory, 0);
        for f in seq {
            let now = f.time_ns - t0;
            let gated = policy.gated_at(now);
            let r = decide(setup, f, setting, gated);
            policy.observe(now, r.wanted);
            out.push((f, gated, r));
        }
    }
    out
}

/// A setting's figures with clock gating replayed ([`replay_gated`]): what
/// a live run of the service over the same frames comes closest to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GatedMetrics {
    /// mAP, energy and choices of the decisions made under gating.
    #[serde(flatten)]
    pub metrics: Metrics,
    /// Sensor energy with the advisory honoured, J (summed over the cycles).
    pub sensor_j: f64,
    /// Sensor energy with every sensor measuring, J.
    pub sensor_all_measuring_j: f64,
    /// Fraction of cycles the radar was gated.
    pub radar_gated_fraction: f64,
    /// Fraction of cycles the lidar was gated.
    pub lidar_gated_fraction: f64,
}

/// [`GatedMetrics`] of `setting` per scene kind and `overall`.
pub fn gated_metrics(
    setup: &EvalSetup,
    frames: &[FrameRecord],
    setting: Setting,
    advisory: AdvisoryConfig,
) -> BTreeMap<String, GatedMetrics> {
    let dt = Sensor::Radar.period_ns() as f64 * 1e-9;
    // key -> (frames, decisions, [sensor J gated, all measuring], [radar, lidar gated cycles])
    type Acc<'f> = (Vec<&'f FrameRecord>, Vec<CycleResult>, [f64; 2], [usize; 2]);
    let mut by_key: BTreeMap<String, Acc<'_>> = BTreeMap::new();
    for (f, gated, r) in replay_gated(setup, frames, setting, advisory) {
        for key in [f.scene.name().to_string(), "overall".to_string()] {
            let e = by_key.entry(key).or_default();
            e.0.push(f);
            e.1.push(r.clone());
            e.2[0] += sensor_energy_j(gated, dt);
            e.2[1] += sensor_energy_j(SensorSet::EMPTY, dt);
            e.3[0] += gated.contains(Sensor::Radar) as usize;
            e.3[1] += gated.contains(Sensor::Lidar) as usize;
        }
    }
    by_key
        .into_iter()
        .map(|(k, (fs, rs, e, g))| {
            let n = fs.len().max(1) as f64;
            let m = GatedMetrics {
                metrics: metrics(setup, &fs, &rs),
                sensor_j: e[0],
                sensor_all_measuring_j: e[1],
                radar_gated_fraction: g[0] as f64 / n,
                lidar_gated_fraction: g[1] as f64 / n,
            };
            (k, m)
        })
        .collect()
}

/// Table 4: per scene kind, replays the advisory policy of the service over
/// each sequence's cycles (one cycle per radar frame, at the radar's
/// timestamps) with `setting`, against late fusion with every sensor on.
/// A cycle lasts one radar period (0.25 s) of sensor energy.
pub fn clock_gating(
    setup: &EvalSetup,
    frames: &[FrameRecord],
    setting: Setting,
    late: usize,
    advisory: AdvisoryConfig,
) -> Vec<GatingRow> {
    let dt = Sensor::Radar.period_ns() as f64 * 1e-9;
    // scene -> (cycles, late, eco, radar gated, lidar gated, loss sum)
    let mut acc: BTreeMap<String, (usize, EnergySplit, EnergySplit, usize, usize, f64)> = BTreeMap::new();
    for (f, gated, r) in replay_gated(setup, frames, setting, advisory) {
        let l = decide(setup, f, Setting::Fixed(late), SensorSet::EMPTY);
        for key in [f.scene.name().to_string(), "overall".to_string()] {
            let e = acc.entry(key).or_insert_with(|| (0, EnergySplit::default(), EnergySplit::default(), 0, 0, 0.0));
            e.0 += 1;
            e.1.sensor_j += sensor_energy_j(SensorSet::EMPTY, dt);
            e.1.platform_j += l.energy_px2_j;
            e.2.sensor_j += sensor_energy_j(gated, dt);
            e.2.platform_j += r.energy_px2_j;
            e.3 += gated.contains(Sensor::Radar) as usize;
            e.4 += gated.contains(Sensor::Lidar) as usize;
            e.5 += r.chosen.map(|c| f.true_loss[c]).unwrap_or(f.empty_loss) as f64;
        }
    }
    let mut rows: Vec<GatingRow> = acc
        .into_iter()
        .map(|(scene, (cycles, mut late, mut eco, rg, lg, loss))| {
            late.combined_j = late.sensor_j + late.platform_j;
            eco.combined_j = eco.sensor_j + eco.platform_j;
            let c = cycles.max(1) as f64;
            GatingRow {
                scene,
                cycles,
                savings_pct: if late.combined_j > 0.0 { 100.0 * (1.0 - eco.combined_j / late.combined_j) } else { 0.0 },
                late,
                ecofusion: eco,
                radar_gated_fraction: rg as f64 / c,
                lidar_gated_fraction: lg as f64 / c,
                avg_loss: loss / c,
            }
        })
        .collect();
    // Scenes first (alphabetical), overall last.
    rows.sort_by_key(|r| (r.scene == "overall", r.scene.clone()));
    rows
}
