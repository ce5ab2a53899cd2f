//! Evaluation tables on a tiny synthetic case with known answers (the tiny
//! fixture pack's Φ and px2 profile), and the decisions eval replays against
//! the service's own cycle. `ecofusion eval` end to end is tested with the
//! binary (`cli/tests/eval.rs`).

use ecofusion_eval::report::{Row, build_tables};
use ecofusion_eval::tables::{self, EvalSetup, FrameRecord, MeasuredLatency, Setting, clock_gating, sensor_energy_j};
use ecofusion_service::advisory::AdvisoryConfig;
use ecofusion_service::ecofusion::late_fusion;
use ecofusion_service::energy::CostModel;
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::fuse::loss::GroundTruth;
use ecofusion_service::gate::GateKind;
use ecofusion_service::optimize::OptimizeParams;
use ecofusion_service::pack::ModelPack;
use ecofusion_types::{Branch, BranchSet, SceneKind, Sensor, SensorSet};
use std::path::PathBuf;

fn tiny_pack() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../service/tests/fixtures/tiny-pack")
}

fn setup() -> EvalSetup {
    let pack = ModelPack::load(tiny_pack()).unwrap();
    let m = pack.manifest();
    let px2 = CostModel::new(m, "px2", pack.energy_profile("px2").unwrap()).unwrap();
    let gate_stems = [&m.gates.deep, &m.gates.attention].map(|g| {
        let mut v = Vec::new();
        for i in &g.inputs {
            if !v.contains(&(i.stem, i.sensor)) {
                v.push((i.stem, i.sensor));
            }
        }
        v
    });
    EvalSetup {
        configurations: m.configuration_sets(),
        px2,
        host: None,
        measured: MeasuredLatency::default(),
        deadline_ms: 100.0,
        gate_stems,
    }
}

fn idx(s: &EvalSetup, set: BranchSet) -> usize {
    s.configurations.iter().position(|&c| c == set).unwrap()
}

const GT_BOX: [f64; 4] = [100.0, 100.0, 160.0, 150.0];

/// A frame whose only good configuration is {camera_right} (perfect box,
/// true loss 0.1); late fusion detects nothing (loss 0.5); everything else
/// loss 3. Learned gates predict `learned_best` lowest.
fn frame(s: &EvalSetup, seq: &str, scene: SceneKind, t_ns: u64, learned_best: usize) -> FrameRecord {
    let n = s.configurations.len();
    let cr = idx(s, BranchSet::EMPTY.with(Branch::CameraRight));
    let late = idx(s, late_fusion());
    let mut fused = vec![Vec::new(); n];
    fused[cr] = vec![BoxDet { bbox: GT_BOX, score: 0.9, label: 1 }];
    let mut true_loss = vec![3.0f32; n];
    true_loss[cr] = 0.1;
    true_loss[late] = 0.5;
    let mut learned_row = vec![2.0f32; n];
    learned_row[learned_best] = 0.2;
    FrameRecord {
        sequence: seq.into(),
        scene,
        time_ns: t_ns,
        available: SensorSet::ALL,
        ground_truth: vec![GroundTruth { bbox: GT_BOX, label: 1, difficult: false }],
        knowledge: true_loss.clone(),
        learned: std::array::from_fn(|_| std::array::from_fn(|_| learned_row.clone())),
        fused,
        true_loss,
        empty_loss: 3.0,
    }
}

#[test]
fn fixed_and_gated_settings_have_the_known_metrics() {
    let s = setup();
    let cr = idx(&s, BranchSet::EMPTY.with(Branch::CameraRight));
    let late = idx(&s, late_fusion());
    let frames: Vec<FrameRecord> = (0..2).map(|k| frame(&s, "a", SceneKind::City, k * 250_000_000, late)).collect();
    let all: Vec<&FrameRecord> = frames.iter().collect();

    let m = tables::evaluate(&s, &all, Setting::Fixed(cr));
    assert_eq!(m.map, Some(1.0));
    assert!((m.avg_loss - 0.1).abs() < 1e-6);
    assert!((m.energy_px2_j - 0.945).abs() < 1e-9, "camera stem 0.217 + branch 0.728");
    assert!((m.latency_px2_ms - 21.6).abs() < 1e-9);

    let m = tables::evaluate(&s, &all, Setting::Fixed(late));
    assert_eq!(m.map, Some(0.0));
    assert!((m.energy_px2_j - 3.798).abs() < 1e-9, "the paper's late-fusion energy");

    // The loss-based gate picks the true optimum and runs only its stems.
    let lb = Setting::Gate(GateKind::LossBased, OptimizeParams { gamma: 0.5, lambda_e: 0.0 });
    let m = tables::evaluate(&s, &all, lb);
    assert_eq!(m.chosen.get("camera_right"), Some(&2), "{:?}", m.chosen);
    assert!((m.energy_px2_j - 0.945).abs() < 1e-9);

    // The attention gate (predicting late fusion best) first runs all five gate stems.
    let att = Setting::Gate(GateKind::Attention, OptimizeParams { gamma: 0.5, lambda_e: 0.01 });
    let m = tables::evaluate(&s, &all, att);
    assert_eq!(m.chosen.len(), 1);
    assert_eq!(m.chosen.values().sum::<usize>(), 2);
    let stems = 2.0 * 0.217 + 3.0 * 0.226;
    assert!((m.energy_px2_j - (stems + 4.0 * 0.728)).abs() < 1e-9, "{}", m.energy_px2_j);
    assert!((m.avg_loss - 0.5).abs() < 1e-6);
}

#[test]
fn the_deadline_excludes_what_does_not_fit_as_in_the_service() {
    let s = setup();
    let every = idx(&s, Branch::ALL.into_iter().collect());
    let frames = [frame(&s, "a", SceneKind::Fog, 0, every)];
    let all: Vec<&FrameRecord> = frames.iter().collect();
    // Seven branches after the gate's stems: 25.4 + 7 x 16.7 = 142.3 ms > 100 ms.
    let r = tables::decide(
        &s,
        all[0],
        Setting::Gate(GateKind::Deep, OptimizeParams { gamma: 0.0, lambda_e: 0.0 }),
        SensorSet::EMPTY,
    );
    assert_ne!(r.chosen, Some(every));
    // γ = 0 and the only prediction below 2.0 infeasible: every other configuration ties at 2.0,
    // the lowest index wins.
    assert_eq!(r.chosen, Some(0));
    // A gated lidar: the deep gate's variant without lidar features is used and no lidar stem runs.
    let gated = SensorSet::EMPTY.with(Sensor::Lidar);
    let r = tables::decide(&s, all[0], Setting::Gate(GateKind::Deep, OptimizeParams::default()), gated);
    assert!(r.stems.iter().all(|(_, sensor)| *sensor != Sensor::Lidar), "{:?}", r.stems);
    assert!(!s.configurations[r.chosen.unwrap()].sensors().contains(Sensor::Lidar));
}

#[test]
fn clock_gating_replays_the_advisory_with_known_savings() {
    let s = setup();
    let late = idx(&s, late_fusion());
    // 12 cycles at the radar's 4 Hz; the true optimum needs only the right camera.
    let frames: Vec<FrameRecord> = (0..12).map(|k| frame(&s, "a", SceneKind::Rural, k * 250_000_000, late)).collect();
    let lb = Setting::Gate(GateKind::LossBased, OptimizeParams { gamma: 0.5, lambda_e: 0.01 });
    let no_probe = AdvisoryConfig { probe_period: std::time::Duration::ZERO, ..Default::default() };
    let rows = clock_gating(&s, &frames, lb, late, no_probe);
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0].scene, "rural");
    assert_eq!(rows[1].scene, "overall");
    // Unwanted since t = 0; gated by the advisory of t = 1.0 s, so from the cycle at 1.25 s: 7 of 12.
    let r = &rows[1];
    assert!((r.radar_gated_fraction - 7.0 / 12.0).abs() < 1e-12, "{r:?}");
    assert!((r.lidar_gated_fraction - 7.0 / 12.0).abs() < 1e-12);
    let on = sensor_energy_j(SensorSet::EMPTY, 0.25);
    let off = sensor_energy_j(SensorSet::EMPTY.with(Sensor::Radar).with(Sensor::Lidar), 0.25);
    assert!((on - 0.25 * (24.0 + 12.0 + 1.9)).abs() < 1e-9, "{on}");
    assert!((off - 0.25 * (2.4 + 2.4 + 1.9)).abs() < 1e-9, "{off}");
    let late_j = 12.0 * (on + 3.798);
    let eco_j = 5.0 * (on + 0.945) + 7.0 * (off + 0.945);
    assert!((r.late.combined_j - late_j).abs() < 1e-9);
    assert!((r.ecofusion.combined_j - eco_j).abs() < 1e-9);
    assert!((r.savings_pct - 100.0 * (1.0 - eco_j / late_j)).abs() < 1e-9, "{}", r.savings_pct);
    // The default probe (every 2 s for 300 ms) keeps every sensor measuring around t = 2 s: 5 of 12.
    let rows = clock_gating(&s, &frames, lb, late, AdvisoryConfig::default());
    assert!((rows[1].radar_gated_fraction - 5.0 / 12.0).abs() < 1e-12, "{:?}", rows[1]);
}

fn keys(v: &serde_json::Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
    k.sort();
    k
}

#[test]
fn tables_have_the_papers_rows_and_stable_keys() {
    let s = setup();
    let late = idx(&s, late_fusion());
    let mut frames: Vec<FrameRecord> = (0..4).map(|k| frame(&s, "a", SceneKind::City, k * 250_000_000, late)).collect();
    frames.extend((0..4).map(|k| frame(&s, "b", SceneKind::Snow, k * 250_000_000, late)));
    let (t2, t3, t4, fig4, fig5, bar) = build_tables(&s, &frames, 0.5).unwrap();
    let names: Vec<&str> = t2.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "camera_left",
            "camera_right",
            "lidar",
            "radar",
            "early fusion",
            "late fusion",
            "EcoFusion (attention) λ_E=0",
            "EcoFusion (attention) λ_E=0.01",
            "EcoFusion (attention) λ_E=0.05"
        ]
    );
    assert_eq!(t2[4].sensors, "C_L+C_R+L");
    assert_eq!(t2[5].sensors, "C_L+C_R+L+R");
    assert_eq!(t3.len(), 12);
    assert_eq!(t4.iter().map(|r| r.scene.as_str()).collect::<Vec<_>>(), ["city", "snow", "overall"]);
    assert_eq!(fig4.len(), 4 * 12);
    assert_eq!(fig5.len(), 2 * 4);
    // Attention predicts late fusion: its mAP (0) is not above early's (0) and late's (0), energy above late's.
    assert!(bar.map_met);
    assert!(!bar.energy_met);
    let row: &Row = &t2[0];
    assert_eq!(
        keys(&serde_json::to_value(row).unwrap()),
        [
            "chosen",
            "configuration",
            "energy_host_j",
            "energy_px2_j",
            "frames",
            "gamma",
            "gate",
            "lambda_e",
            "latency_host_ms",
            "latency_px2_ms",
            "map",
            "name",
            "sensors",
            "avg_loss"
        ]
        .iter()
        .map(|s| s.to_string())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect::<Vec<_>>()
    );
    assert_eq!(
        keys(&serde_json::to_value(&t4[0]).unwrap()),
        [
            "avg_loss",
            "cycles",
            "ecofusion",
            "late",
            "lidar_gated_fraction",
            "radar_gated_fraction",
            "savings_pct",
            "scene"
        ]
    );
    // Attention gate stems 2 x 0.217 + 3 x 0.226 J, plus one camera branch 0.728 J, of late's 3.798 J.
    assert!((bar.attention_floor_energy_ratio - (1.112 + 0.728) / 3.798).abs() < 1e-9);
    // The fixture's gates read all five stem runs, and the report names them.
    assert_eq!(bar.attention_gate_stems.len(), 5, "{:?}", bar.attention_gate_stems);
    assert!(bar.attention_gate_stems.contains(&"Camera on camera_left".to_string()), "{:?}", bar.attention_gate_stems);
    assert_eq!(
        keys(&serde_json::to_value(&bar).unwrap()),
        [
            "attention_floor_energy_ratio",
            "attention_gate_stems",
            "early_map",
            "ecofusion_map",
            "energy_met",
            "energy_ratio",
            "expected_oracle_energy_ratio",
            "expected_oracle_map",
            "gating_met",
            "gating_savings_pct",
            "late_map",
            "map_met",
            "oracle_energy_ratio",
            "oracle_map"
        ]
    );
}

/// The evaluation's decision and fused detections on a cached frame equal
/// what the service's `EcoFusionPipeline::process` publishes for the same
/// frame (deadline far away in both, so the budget does not bind).
#[test]
fn decisions_and_detections_are_the_services() {
    use ecofusion_drivers::sim::{SimConfig, generate};
    use ecofusion_eval::cache::{FrameBuffers, FrameCache};
    use ecofusion_radiate::Sequence;
    use ecofusion_service::ecofusion::{EcoFusionConfig, EcoFusionPipeline};
    use ecofusion_service::fuse::wbf::WbfParams;
    use ecofusion_service::pipeline::{CycleInput, Pipeline};
    use ecofusion_service::runtime::{ExecutionProvider, Runtime, RuntimeConfig};
    use std::time::{Duration, Instant};

    let dir = ecofusion_testkit::ScratchDir::new("eval-same");
    let cfg = SimConfig::new(SceneKind::City, 0.5, 5);
    generate(&cfg, &dir.join(&cfg.name)).unwrap();
    let seq = Sequence::open(&dir.join(&cfg.name)).unwrap();
    let pack = ModelPack::load(tiny_pack()).unwrap();
    let rt = Runtime::get_or_init(RuntimeConfig { execution_provider: ExecutionProvider::Cpu, intra_threads: None })
        .unwrap();
    let mut s = setup();
    s.deadline_ms = 1e9;
    let mut cache = FrameCache::new(&pack, pack.open(rt).unwrap(), s.px2.clone(), WbfParams::default()).unwrap();
    let radar = seq.frames(Sensor::Radar)[0].index;
    let rec = cache.frame(&seq, radar).unwrap().expect("the simulator writes camera truth");
    let mut buffers = FrameBuffers::default();
    let headers = buffers.load(&seq, &seq.sync(radar)).unwrap();
    let (mut compared, mut boxes) = (0, 0);
    for gate in [GateKind::Knowledge, GateKind::Deep, GateKind::Attention] {
        for lambda_e in [0.0, 0.01, 0.5] {
            let params = OptimizeParams { gamma: 0.5, lambda_e };
            let mut c = EcoFusionConfig::new(tiny_pack());
            c.gate = gate;
            c.optimize = params;
            let mut p = EcoFusionPipeline::new(c).unwrap();
            let now = Instant::now();
            let input = CycleInput {
                cycle: 1,
                started: now,
                deadline: now + Duration::from_secs(600),
                frames: buffers.views(&headers),
                gated: SensorSet::EMPTY,
                scene: Some(SceneKind::City),
            };
            let out = p.process(&input).unwrap();
            let r = tables::decide(&s, &rec, Setting::Gate(gate, params), SensorSet::EMPTY);
            assert_eq!(out.configuration.map(|c| c as usize), r.chosen, "{gate} λ_E {lambda_e}");
            assert!(
                (out.energy_j as f64 - r.energy_px2_j).abs() < 1e-5,
                "{gate}: {} vs {}",
                out.energy_j,
                r.energy_px2_j
            );
            assert_eq!(out.sensors_wanted, r.wanted, "{gate}");
            let fused = &rec.fused[r.chosen.unwrap()];
            assert_eq!(out.detections.len(), fused.len(), "{gate}");
            for (a, b) in out.detections.iter().zip(fused) {
                let got = [a.x1, a.y1, a.x2, a.y2].map(|v| v as f64);
                for k in 0..4 {
                    assert!((got[k] - b.bbox[k]).abs() < 1e-3, "{gate}: {got:?} vs {:?}", b.bbox);
                }
                assert!((a.score as f64 - b.score).abs() < 1e-5);
                assert_eq!(a.label, b.label);
            }
            compared += 1;
            boxes += fused.len();
        }
    }
    assert_eq!(compared, 9);
    assert!(boxes > 0, "the fixture branches detect something");
}

/// The expected-loss oracle decides on each frame's losses averaged over its
/// sequence's neighbours: with no neighbours it is the loss-based gate, and with them
/// one frame's lucky draw no longer decides.
#[test]
fn the_expected_loss_oracle_decides_on_the_context_not_the_draw() {
    let s = setup();
    let cr = idx(&s, BranchSet::EMPTY.with(Branch::CameraRight));
    let late = idx(&s, late_fusion());
    let params = OptimizeParams { gamma: 0.5, lambda_e: 0.0 };
    let mut frames: Vec<FrameRecord> = (0..2).map(|k| frame(&s, "a", SceneKind::City, k * 250_000_000, late)).collect();
    // The second frame's draw: the right camera found nothing, late fusion did well.
    frames[1].true_loss[cr] = 3.0;
    frames[1].true_loss[late] = 0.2;
    let all: Vec<&FrameRecord> = frames.iter().collect();

    let lb = tables::evaluate(&s, &all, Setting::Gate(GateKind::LossBased, params));
    assert_eq!(tables::evaluate_expected_oracle(&s, &all, 0, params), lb);
    assert_eq!(lb.chosen.get("camera_right"), Some(&1), "{:?}", lb.chosen);

    // Over ±1 frame: camera_right (0.1 + 3.0) / 2 = 1.55, late fusion (0.5 + 0.2) / 2 = 0.35.
    let m = tables::evaluate_expected_oracle(&s, &all, 1, params);
    assert_eq!(m.chosen.get(&s.configurations[late].to_string()), Some(&2), "{:?}", m.chosen);
    // Scored on the true losses of what it chose, not the averages.
    assert!((m.avg_loss - (0.5 + 0.2) / 2.0).abs() < 1e-6, "{}", m.avg_loss);

    // Another sequence's frames never enter the average.
    frames[1].sequence = "b".into();
    let all: Vec<&FrameRecord> = frames.iter().collect();
    assert_eq!(tables::expected_losses(&all, 1)[0][cr], 0.1);
}

/// The report committed under `docs/eval/`, typed and as raw JSON.
fn committed_report() -> (ecofusion_eval::Report, serde_json::Value) {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/eval/report.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    (serde_json::from_str(&text).unwrap(), serde_json::from_str(&text).unwrap())
}

/// The report committed under `docs/eval/` is the typed [`ecofusion_eval::Report`]:
/// it reads back and writes the same JSON, every key typed.
#[test]
fn the_committed_report_reads_back_typed() {
    let (typed, raw) = committed_report();
    assert_eq!(serde_json::to_value(&typed).unwrap(), raw);
    assert!(typed.data.frames > 0 && !typed.data.sequences.is_empty(), "docs/eval/report.json lists no frames");
}

#[test]
fn report_md_lists_every_method_item() {
    let (typed, raw) = committed_report();
    let json_keys: Vec<&str> = raw["method"].as_object().unwrap().keys().map(String::as_str).collect();
    let item_keys: Vec<&str> = typed.method.items().iter().map(|(k, _)| *k).collect();
    // serde_json's map (no `preserve_order`) keeps its keys sorted, as items() does.
    assert_eq!(item_keys, json_keys);
}
