//! The pipeline on the tiny fixture pack (`service/tests/fixtures/tiny-pack`)
//! with synthetic frames.

use super::*;
use crate::pipeline::SensorView;
use ecofusion_types::{FrameHeader, LidarPoint, SceneKind, Sensor};
use std::time::Duration;

pub(crate) fn tiny_pack() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-pack")
}

/// Owned frames of all four sensors.
pub(crate) struct Frames {
    headers: [FrameHeader; 4],
    payloads: [Vec<u8>; 4],
}

impl Frames {
    pub(crate) fn new(seq: u64) -> Self {
        let now = ecofusion_types::monotonic_ns();
        let mut payloads: [Vec<u8>; 4] = Default::default();
        let mut headers = [FrameHeader::default(); 4];
        for s in [Sensor::CameraLeft, Sensor::CameraRight, Sensor::Radar] {
            let (w, h) = match s.geometry() {
                ecofusion_types::SensorGeometry::Image { width, height, .. } => (width, height),
                _ => unreachable!(),
            };
            let h_ = FrameHeader::image(s, seq, now, w, h);
            payloads[s.index()] = (0..h_.expected_payload_len().unwrap()).map(|i| (i * 7 % 251) as u8).collect();
            headers[s.index()] = h_;
        }
        let pts: Vec<LidarPoint> = (0..2000)
            .map(|i| {
                let a = i as f32 * 0.01;
                LidarPoint {
                    x: 10.0 * a.sin(),
                    y: 10.0 * a.cos() + 5.0,
                    z: -1.0 + (i % 5) as f32 * 0.3,
                    intensity: (i % 256) as f32,
                    ring: (i % 32) as u32,
                }
            })
            .collect();
        payloads[Sensor::Lidar.index()] = bytemuck::cast_slice(&pts).to_vec();
        headers[Sensor::Lidar.index()] = FrameHeader::points(Sensor::Lidar, seq, now, pts.len() as u32);
        Frames { headers, payloads }
    }

    pub(crate) fn input(
        &self,
        present: SensorSet,
        gated: SensorSet,
        scene: Option<SceneKind>,
        budget: Duration,
    ) -> CycleInput<'_> {
        let started = Instant::now();
        let mut frames: [Option<SensorView<'_>>; 4] = [None; 4];
        for s in Sensor::ALL {
            if present.contains(s) && !gated.contains(s) {
                frames[s.index()] =
                    Some(SensorView { header: &self.headers[s.index()], payload: &self.payloads[s.index()] });
            }
        }
        CycleInput { cycle: 1, started, deadline: started + budget, frames, gated, scene }
    }
}

fn pipeline(gate: GateKind) -> EcoFusionPipeline {
    let mut cfg = EcoFusionConfig::new(tiny_pack());
    cfg.gate = gate;
    EcoFusionPipeline::new(cfg).expect("tiny pack pipeline (needs ONNX Runtime: cargo xtask setup or ORT_DYLIB_PATH)")
}

fn objective_argmin(p: &EcoFusionPipeline, losses: &[f32], ok: impl Fn(BranchSet) -> bool) -> usize {
    let par = OptimizeParams::default();
    let feas: Vec<usize> = (0..losses.len()).filter(|&i| ok(p.configs[i])).collect();
    let best = feas.iter().copied().min_by(|&a, &b| losses[a].total_cmp(&losses[b])).unwrap();
    feas.into_iter()
        .filter(|&i| losses[i] - losses[best] <= par.gamma as f32)
        .min_by(|&a, &b| {
            let f = |i: usize| (1.0 - par.lambda_e) * losses[i] as f64 + par.lambda_e * p.energy[i];
            f(a).total_cmp(&f(b)).then(losses[a].total_cmp(&losses[b]))
        })
        .unwrap()
}

#[test]
fn knowledge_gate_cycle_follows_the_table_and_fuses() {
    let mut p = pipeline(GateKind::Knowledge);
    let f = Frames::new(1);
    for scene in [SceneKind::Fog, SceneKind::Motorway] {
        let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, Some(scene), Duration::from_secs(5))).unwrap();
        let losses = &p.pack.manifest().gates.knowledge_losses[&scene];
        let want = objective_argmin(&p, losses, |_| true);
        assert_eq!(out.configuration, Some(want as u32), "{scene}");
        assert_eq!(out.branches, p.configs[want], "{scene}: every branch of φ* ran");
        assert_eq!(out.predicted_loss, Some(losses[want]));
        assert!((out.energy_j as f64 - p.energy[want]).abs() < 1e-6, "{scene}: energy of the stems and branches run");
        assert_eq!(out.sensors_used, p.configs[want].sensors());
        assert!(out.overrun_stage.is_none());
        assert!(!out.detections.is_empty(), "{scene}: fixture branches always detect");
        for d in &out.detections {
            assert!(d.x1 >= 0.0 && d.x2 <= 672.0 && d.y2 <= 376.0 && d.x1 < d.x2, "{d:?}");
            assert!(BranchSet::from_bits(d.branch_mask).iter().all(|b| out.branches.contains(b)));
            assert!(d.branch_mask != 0);
        }
    }
}

#[test]
fn gated_and_missing_sensors_are_never_used() {
    let mut p = pipeline(GateKind::Knowledge);
    let f = Frames::new(2);
    let gated = SensorSet::EMPTY.with(Sensor::Lidar);
    let out = p.process(&f.input(SensorSet::ALL, gated, Some(SceneKind::Fog), Duration::from_secs(5))).unwrap();
    assert!(!out.sensors_used.contains(Sensor::Lidar));
    assert!(!out.branches.sensors().contains(Sensor::Lidar));
    let losses = &p.pack.manifest().gates.knowledge_losses[&SceneKind::Fog];
    assert_eq!(out.configuration, Some(objective_argmin(&p, losses, |c| !c.sensors().contains(Sensor::Lidar)) as u32));
    // The unconstrained optimum (lidar treated as available) is what the advisory sees.
    let free = objective_argmin(&p, losses, |_| true);
    assert_eq!(out.sensors_wanted, p.configs[free].sensors());
    // Radar stale (no frame, not gated).
    let out = p
        .process(&f.input(
            SensorSet::ALL.without(Sensor::Radar),
            SensorSet::EMPTY,
            Some(SceneKind::Fog),
            Duration::from_secs(5),
        ))
        .unwrap();
    assert!(!out.branches.sensors().contains(Sensor::Radar));
}

#[test]
fn deep_and_attention_gates_run_on_every_stem() {
    for g in [GateKind::Deep, GateKind::Attention] {
        let mut p = pipeline(g);
        let f = Frames::new(3);
        let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, None, Duration::from_secs(5))).unwrap();
        assert_eq!(p.features().runs().len(), 5, "{g}: all five stem runs feed the gate");
        assert_eq!(out.gate, g.code());
        let c = out.configuration.expect("a configuration") as usize;
        assert!(out.predicted_loss.unwrap().is_finite());
        // Energy counts all five stem runs plus φ's branches.
        let stems: f64 = p.features().runs().iter().map(|r| p.costs.stem_cost(r.0).energy_j).sum();
        let branches: f64 = p.configs[c].iter().map(|b| p.costs.branch_cost(b).energy_j).sum();
        assert!((out.energy_j as f64 - stems - branches).abs() < 1e-5, "{g}");
        // Different frames give different predictions (the gate reads the features).
        let mut f2 = Frames::new(4);
        f2.payloads[Sensor::Radar.index()].iter_mut().for_each(|v| *v = 255);
        let first = p.last_losses().to_vec();
        assert_eq!(first.len(), 127);
        p.process(&f2.input(SensorSet::ALL, SensorSet::EMPTY, None, Duration::from_secs(5))).unwrap();
        assert_ne!(first, p.last_losses(), "{g}: a brighter radar frame changes the predictions");
        // A gated sensor's features are zeros: the prediction changes again, no radar stem runs.
        p.process(&f2.input(SensorSet::ALL, SensorSet::EMPTY.with(Sensor::Radar), None, Duration::from_secs(5)))
            .unwrap();
        assert_eq!(p.features().runs().len(), 4);
    }
}

#[test]
fn fixed_late_fusion_projects_bev_boxes_into_the_camera() {
    let mut cfg = EcoFusionConfig::new(tiny_pack());
    cfg.gate = GateKind::Fixed;
    let probe = EcoFusionPipeline::new(EcoFusionConfig::new(tiny_pack())).unwrap();
    cfg.fixed_configuration = probe.configuration_index(late_fusion());
    drop(probe);
    let mut p = EcoFusionPipeline::new(cfg).unwrap();
    let f = Frames::new(5);
    let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, None, Duration::from_secs(5))).unwrap();
    assert_eq!(out.branches, late_fusion());
    let bev_bits = BranchSet::from_iter([Branch::Radar, Branch::Lidar]).bits();
    assert!(out.detections.iter().any(|d| d.branch_mask & bev_bits != 0), "BEV branches' boxes reach the fused output");
    assert!(out.detections.iter().any(|d| d.branch_mask.count_ones() >= 2), "overlapping boxes fuse across branches");
}

#[test]
fn deadline_passed_flags_the_overrunning_stage() {
    let mut cfg = EcoFusionConfig::new(tiny_pack());
    cfg.gate = GateKind::Fixed;
    cfg.fixed_configuration = Some(126); // all seven branches
    let mut p = EcoFusionPipeline::new(cfg).unwrap();
    let f = Frames::new(6);
    let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, None, Duration::ZERO)).unwrap();
    assert!(out.overrun_stage.is_some(), "a zero budget overruns");
    assert!(out.branches.is_empty());
    assert!(out.detections.is_empty());
    assert_eq!(p.counters().1, 1, "the miss is counted");
    // The knowledge gate with no time left: nothing fits the budget, nothing runs, nothing invented.
    let mut p = pipeline(GateKind::Knowledge);
    let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, Some(SceneKind::City), Duration::ZERO)).unwrap();
    assert_eq!(out.configuration, None);
    assert!(out.detections.is_empty());
}

#[test]
fn bad_configuration_is_rejected() {
    let mut cfg = EcoFusionConfig::new(tiny_pack());
    cfg.optimize.lambda_e = 1.5;
    assert!(EcoFusionPipeline::new(cfg).unwrap_err().to_string().contains("lambda_e"));
    let mut cfg = EcoFusionConfig::new(tiny_pack());
    cfg.gate = GateKind::Fixed;
    assert!(EcoFusionPipeline::new(cfg).unwrap_err().to_string().contains("fixed"));
    let mut cfg = EcoFusionConfig::new(tiny_pack());
    cfg.energy_profile = "host".into();
    let e = EcoFusionPipeline::new(cfg).unwrap_err().to_string();
    assert!(e.contains("ecofusion profile"), "{e}");
}
