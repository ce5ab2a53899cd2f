//! The pipeline on the tiny fixture pack (`service/tests/fixtures/tiny-pack`)
//! with synthetic frames.

use super::*;
use crate::pipeline::Stage;
use ecofusion_types::{SceneKind, Sensor};
use std::time::Duration;

pub(crate) fn tiny_pack() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-pack")
}

pub(crate) use super::synthetic::SyntheticFrames;

/// Small lidar frames keep the unit tests quick.
fn frames(seq: u64) -> SyntheticFrames {
    SyntheticFrames::new(seq, 2000)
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
    let f = frames(1);
    for scene in [SceneKind::Fog, SceneKind::Motorway] {
        let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, Some(scene), Duration::from_secs(5))).unwrap();
        let losses = &p.pack.manifest().gates.knowledge_losses[&scene];
        let want = objective_argmin(&p, losses, |_| true);
        assert_eq!(out.configuration, Some(want as u32), "{scene}");
        assert_eq!(out.branches, p.configs[want], "{scene}: every branch of φ* ran");
        assert_eq!(out.predicted_loss, Some(losses[want]));
        assert!((out.energy_j as f64 - p.energy[want]).abs() < 1e-6, "{scene}: energy of the stems and branches run");
        assert_eq!(out.sensors_used, p.configs[want].sensors());
        assert!(out.overrun_stage().is_none());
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
    let f = frames(2);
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
        let f = frames(3);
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
        let mut f2 = frames(4);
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
    let f = frames(5);
    let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, None, Duration::from_secs(5))).unwrap();
    assert_eq!(out.branches, late_fusion());
    assert_eq!(out.predicted_loss, None, "a forced configuration publishes no predicted loss");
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
    let f = frames(6);
    let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, None, Duration::ZERO)).unwrap();
    assert!(
        matches!(out.overrun_stage(), Some(Stage::Stem(..) | Stage::Branch(_))),
        "a zero budget overruns the first stem or branch: {:?}",
        out.overrun_stage()
    );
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

#[test]
fn the_trace_follows_algorithm_1() {
    let mut p = pipeline(GateKind::Attention);
    let f = frames(7);
    let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, None, Duration::from_secs(5))).unwrap();
    let t = &out.trace;
    let kinds: Vec<&str> = t
        .stages
        .iter()
        .map(|s| match s.stage {
            Stage::Stem(..) => "stem",
            Stage::Gate => "gate",
            Stage::Decide => "decide",
            Stage::Branch(_) => "branch",
            Stage::Fuse => "fuse",
        })
        .collect();
    // The gate's stems, the gate, the decision, then φ*'s branches (their missing stems first), fusion last.
    let gate_at = kinds.iter().position(|k| *k == "gate").expect("a gate stage");
    assert!(kinds[..gate_at].iter().all(|k| *k == "stem") && gate_at == 5, "{kinds:?}");
    assert_eq!(kinds[gate_at + 1], "decide", "{kinds:?}");
    assert_eq!(*kinds.last().unwrap(), "fuse", "{kinds:?}");
    let ran: BranchSet =
        t.stages.iter().filter_map(|s| if let Stage::Branch(b) = s.stage { Some(b) } else { None }).collect();
    assert_eq!(ran, out.branches);
    let d = t.decision.as_ref().expect("a decision");
    assert_eq!(d.chosen.map(|c| c as u32), out.configuration);
    assert!(d.candidates.contains(&(out.configuration.unwrap() as usize)));
    // Spans start in order and lie inside the cycle.
    assert!(t.stages.windows(2).all(|w| w[1].start_ms >= w[0].start_ms));
    let last = t.stages.last().unwrap();
    assert!(t.total_ms >= last.start_ms + last.ms - 1e-9 && t.overrun.is_none());
    // The stems run on lanes, so which starts first is the lanes' choice.
    assert!(t.to_string().starts_with("stem "), "{t}");
    let stems: Vec<String> =
        t.stages.iter().filter(|s| matches!(s.stage, Stage::Stem(..))).map(|s| s.stage.to_string()).collect();
    assert_eq!(stems.len(), 5, "every stem once, for the gate: {stems:?}");
}

#[test]
fn a_cycle_without_frames_runs_nothing_and_wants_every_sensor() {
    for gate in [GateKind::Attention, GateKind::Deep, GateKind::Knowledge] {
        let mut p = pipeline(gate);
        let f = frames(9);
        let out = p
            .process(&f.input(SensorSet::EMPTY, SensorSet::EMPTY, Some(SceneKind::Fog), Duration::from_secs(5)))
            .unwrap();
        assert_eq!(out.configuration, None, "{gate}");
        assert!(out.branches.is_empty() && out.detections.is_empty() && out.sensors_used.is_empty(), "{gate}");
        assert_eq!(out.sensors_wanted, SensorSet::ALL, "{gate}");
        assert!(p.features.runs().is_empty(), "{gate}: no stem ran");
    }
}

#[test]
fn a_cycle_with_no_time_for_any_branch_keeps_every_sensor_wanted() {
    // A cycle that starts with less time left than any configuration's profiled
    // latency chooses nothing, and would choose nothing ungated either: the
    // advisory must not read that as "no sensor needed" and gate the radar and lidar.
    let mut p = pipeline(GateKind::Knowledge);
    let f = frames(10);
    let out = p
        .process(&f.input(SensorSet::ALL, SensorSet::EMPTY, Some(SceneKind::Motorway), Duration::from_micros(200)))
        .unwrap();
    let d = out.trace.decision.as_ref().expect("a decision was made");
    assert_eq!((d.chosen, d.wanted), (None, None), "{:?}", d.excluded);
    assert!(d.excluded.iter().all(|e| *e == Some(optimize::Exclusion::OverBudget)), "{:?}", d.excluded);
    assert_eq!(out.configuration, None);
    assert!(out.branches.is_empty() && out.detections.is_empty());
    assert_eq!(out.sensors_wanted, SensorSet::ALL);
}

#[test]
fn last_branch_boxes_are_each_run_branch_in_its_own_frame() {
    let pack = ModelPack::load(tiny_pack()).unwrap();
    let late = pack.manifest().configuration_sets().iter().position(|&c| c == late_fusion()).unwrap();
    let mut cfg = EcoFusionConfig::new(tiny_pack());
    cfg.gate = GateKind::Fixed;
    cfg.fixed_configuration = Some(late);
    let mut p = EcoFusionPipeline::new(cfg).unwrap();
    let f = frames(3);
    let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, None, Duration::from_secs(5))).unwrap();
    let ran: BranchSet = p.last_branch_boxes().iter().map(|(b, _)| *b).collect();
    assert_eq!(ran, out.branches);
    assert_eq!(ran, late_fusion());
    for (b, boxes) in p.last_branch_boxes() {
        assert_eq!(boxes.len(), 3, "{b}: the fixture's three boxes");
        if b.frame() == ecofusion_types::BranchFrame::Bev {
            // The fixture's first BEV box: a car 15 m ahead, in radar pixels (not projected).
            let cy = 576.0 - 15.0 / 0.173611;
            assert!(((boxes[0].bbox[1] + boxes[0].bbox[3]) / 2.0 - cy).abs() < 0.5, "{b}: {:?}", boxes[0]);
        }
    }
    // A cycle with no fresh frame leaves none.
    p.process(&f.input(SensorSet::EMPTY, SensorSet::EMPTY, None, Duration::from_secs(5))).unwrap();
    assert!(p.last_branch_boxes().is_empty());
}

#[test]
fn branches_on_lanes_give_what_one_after_another_gives() {
    let pack = ModelPack::load(tiny_pack()).unwrap();
    let every = pack.manifest().configuration_sets().iter().position(|&c| c.len() == 7).unwrap();
    let run = |lanes: usize| {
        let mut cfg = EcoFusionConfig::new(tiny_pack());
        cfg.gate = GateKind::Fixed;
        cfg.fixed_configuration = Some(every);
        cfg.branch_lanes = Some(lanes);
        let mut p = EcoFusionPipeline::new(cfg).unwrap();
        let f = frames(4);
        let out = p.process(&f.input(SensorSet::ALL, SensorSet::EMPTY, None, Duration::from_secs(5))).unwrap();
        let boxes: Vec<Branch> = p.last_branch_boxes().iter().map(|(b, _)| *b).collect();
        (out, boxes)
    };
    let (one, one_boxes) = run(1);
    for lanes in [2, 3, 7, 16] {
        let (many, many_boxes) = run(lanes);
        assert_eq!(many.branches.len(), 7, "{lanes} lanes");
        assert_eq!(many.branches, one.branches, "{lanes} lanes");
        assert_eq!(many.detections, one.detections, "{lanes} lanes: the same fused boxes");
        assert_eq!(many_boxes, one_boxes, "{lanes} lanes: per-branch boxes in the configuration's order");
        let t = &many.trace;
        let spans: Vec<Branch> =
            t.stages.iter().filter_map(|s| if let Stage::Branch(b) = s.stage { Some(b) } else { None }).collect();
        assert_eq!(spans.len(), 7, "{lanes} lanes: one span per branch: {t}");
        assert!(
            t.stages.windows(2).all(|w| w[1].start_ms >= w[0].start_ms),
            "{lanes} lanes: spans in start order: {t}"
        );
        assert!(t.overrun.is_none());
    }
}
