//! Evaluation tables on a tiny synthetic case with known answers (the tiny
//! fixture pack's Φ and px2 profile), and `ecofusion eval` end to end on two
//! short simulated sequences with the fixture pack (report keys, figures).

use ecofusion_service::advisory::AdvisoryConfig;
use ecofusion_service::ecofusion::late_fusion;
use ecofusion_service::energy::CostModel;
use ecofusion_service::eval::report::{Row, build_tables};
use ecofusion_service::eval::tables::{
    self, EvalSetup, FrameRecord, MeasuredLatency, Setting, clock_gating, sensor_energy_j,
};
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::fuse::loss::GroundTruth;
use ecofusion_service::gate::GateKind;
use ecofusion_service::optimize::OptimizeParams;
use ecofusion_service::pack::ModelPack;
use ecofusion_types::{Branch, BranchSet, SceneKind, Sensor, SensorSet};
use std::path::PathBuf;

fn tiny_pack() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-pack")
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
    assert_eq!(
        keys(&serde_json::to_value(&bar).unwrap()),
        [
            "attention_floor_energy_ratio",
            "early_map",
            "ecofusion_map",
            "energy_met",
            "energy_ratio",
            "gating_met",
            "gating_savings_pct",
            "late_map",
            "map_met",
            "oracle_energy_ratio",
            "oracle_map"
        ]
    );
}

/// Real processes, real data: two short simulated sequences, the fixture pack.
#[test]
fn ecofusion_eval_end_to_end_on_simulated_sequences() {
    use ecofusion_drivers::sim::{SimConfig, generate};
    let dir = std::env::temp_dir().join(format!("ecofusion-eval-test-{}", std::process::id()));
    let data = dir.join("data");
    for (k, scene) in [SceneKind::City, SceneKind::Fog].into_iter().enumerate() {
        let mut cfg = SimConfig::new(scene, 0.75, 11 + k as u64);
        cfg.threads = 2;
        generate(&cfg, &data.join(&cfg.name)).unwrap();
    }
    // A training sequence the test split leaves out.
    let mut cfg = SimConfig::new(SceneKind::Rain, 0.5, 99);
    cfg.set = "train_good_and_bad_weather".into();
    generate(&cfg, &data.join(&cfg.name)).unwrap();
    let out = dir.join("out");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_ecofusion"))
        .args(["eval", "--data"])
        .arg(&data)
        .arg("--pack")
        .arg(tiny_pack())
        .arg("--out")
        .arg(&out)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    // The file is the typed report: it reads back as `Report` and writes the same JSON.
    let typed: ecofusion_service::eval::Report = serde_json::from_value(report.clone()).unwrap();
    assert_eq!(serde_json::to_value(&typed).unwrap(), report);
    assert!(!typed.per_scene.is_empty() && typed.per_scene.iter().any(|r| r.clock_gating.is_some()));
    assert_eq!(
        keys(&report),
        [
            "bar",
            "command",
            "data",
            "fig4",
            "fig5",
            "figures",
            "format",
            "machine",
            "measured_latency",
            "method",
            "pack",
            "per_scene",
            "table2",
            "table3",
            "table4",
            "version"
        ]
    );
    // per_scene: every Table 2/3 row per scene kind and overall; overall equals the
    // table row, EcoFusion rows carry the clock-gated replay (overall = Table 4's).
    let per_scene = report["per_scene"].as_array().unwrap();
    let n_rows = report["table2"].as_array().unwrap().len() + report["table3"].as_array().unwrap().len();
    assert_eq!(per_scene.len(), n_rows * 3, "two scene kinds and overall per row");
    for r in report["table2"].as_array().unwrap().iter().chain(report["table3"].as_array().unwrap()) {
        let s = per_scene.iter().find(|s| s["row"] == r["name"] && s["scene"] == "overall").unwrap();
        for k in ["map", "avg_loss", "energy_px2_j", "frames", "chosen"] {
            assert_eq!(s["metrics"][k], r[k], "{} {k}", r["name"]);
        }
        assert_eq!(s["clock_gating"].is_null(), r["gate"].is_null(), "{}", r["name"]);
    }
    let gated = &per_scene
        .iter()
        .find(|s| s["row"] == "EcoFusion (attention) λ_E=0.01" && s["scene"] == "overall")
        .unwrap()["clock_gating"];
    let t4 = report["table4"].as_array().unwrap().iter().find(|r| r["scene"] == "overall").unwrap();
    assert_eq!(gated["sensor_j"], t4["ecofusion"]["sensor_j"]);
    assert_eq!(gated["sensor_all_measuring_j"], t4["late"]["sensor_j"]);
    let cycles = t4["cycles"].as_f64().unwrap();
    assert!(
        (gated["energy_px2_j"].as_f64().unwrap() * cycles - t4["ecofusion"]["platform_j"].as_f64().unwrap()).abs()
            < 1e-9
    );
    let fog = per_scene.iter().filter(|s| s["scene"] == "fog").count();
    assert_eq!(fog, n_rows);
    assert_eq!(report["format"], "ecofusion-eval");
    assert_eq!(report["data"]["sequences"].as_array().unwrap().len(), 2, "only the test split");
    assert!(report["data"]["frames"].as_u64().unwrap() >= 4);
    let t2 = report["table2"].as_array().unwrap();
    assert_eq!(t2.len(), 9);
    // The bar is read from the attention row at λ_E 0.01 and the early and late rows.
    let row = |pred: &dyn Fn(&serde_json::Value) -> bool| t2.iter().find(|r| pred(r)).unwrap().clone();
    let eco = row(&|r| r["gate"] == "attention" && r["lambda_e"].as_f64() == Some(0.01));
    let late = row(&|r| r["name"] == "late fusion");
    assert_eq!(report["bar"]["ecofusion_map"], eco["map"]);
    assert_eq!(report["bar"]["early_map"], row(&|r| r["name"] == "early fusion")["map"]);
    let ratio = eco["energy_px2_j"].as_f64().unwrap() / late["energy_px2_j"].as_f64().unwrap();
    assert!((report["bar"]["energy_ratio"].as_f64().unwrap() - ratio).abs() < 1e-12);
    for k in ["Camera", "Radar", "LidarBev", "LidarForward"] {
        assert!(report["measured_latency"]["stems_ms"][k].as_f64().unwrap() > 0.0, "{k}");
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## Table 4"), "{md}");
    assert!(md.contains("ecofusion eval --data"));
    // Figures: written when a font is available (the report lists what was written).
    for f in report["figures"].as_array().unwrap() {
        let p = out.join(f.as_str().unwrap());
        assert!(std::fs::metadata(&p).unwrap().len() > 1000, "{}", p.display());
    }
    // The same command on the same data reproduces every table figure but the host latency.
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_ecofusion"))
        .args(["eval", "--data"])
        .arg(&data)
        .arg("--pack")
        .arg(tiny_pack())
        .arg("--out")
        .arg(dir.join("out2"))
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(st.status.success());
    let again: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("out2/report.json")).unwrap()).unwrap();
    for t in ["table2", "table3"] {
        for (a, b) in report[t].as_array().unwrap().iter().zip(again[t].as_array().unwrap()) {
            for k in ["map", "avg_loss", "energy_px2_j", "latency_px2_ms", "chosen"] {
                assert_eq!(a[k], b[k], "{t} {} {k}", a["name"]);
            }
        }
    }
    assert_eq!(report["table4"], again["table4"]);
    assert!(report["data"]["ground_truth"].as_str().unwrap().contains("sensor truth"), "{}", report["data"]);
    // Real RADIATE has no sensor truth file: eval runs on the annotations alone and says so.
    for k in ["city", "fog"] {
        let d = std::fs::read_dir(&data)
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| p.file_name().unwrap().to_string_lossy().starts_with(k))
            .unwrap();
        std::fs::remove_file(d.join(ecofusion_drivers::radiate::SENSOR_TRUTH_FILE)).unwrap();
    }
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_ecofusion"))
        .args(["eval", "--data"])
        .arg(&data)
        .arg("--pack")
        .arg(tiny_pack())
        .arg("--out")
        .arg(dir.join("out3"))
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let bare: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("out3/report.json")).unwrap()).unwrap();
    assert_eq!(bare["data"]["frames"], report["data"]["frames"], "the same radar frames are scored");
    let source = bare["data"]["ground_truth"].as_str().unwrap();
    assert!(source.contains("no sensor truth"), "{source}");
    let md = std::fs::read_to_string(dir.join("out3/report.md")).unwrap();
    assert!(md.contains("no sensor truth"), "{md}");
    // Sensor truth only adds difficult boxes: the counted boxes are the same.
    assert!(bare["data"]["difficult_boxes"].as_u64() <= report["data"]["difficult_boxes"].as_u64());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_split_is_a_clear_error() {
    let dir = std::env::temp_dir().join(format!("ecofusion-eval-empty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_ecofusion"))
        .args(["eval", "--data"])
        .arg(&dir)
        .arg("--pack")
        .arg(tiny_pack())
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(!st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(err.contains("no sequence whose meta.json set is `test`"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The evaluation's decision and fused detections on a cached frame equal
/// what the service's `EcoFusionPipeline::process` publishes for the same
/// frame (deadline far away in both, so the budget does not bind).
#[test]
fn decisions_and_detections_are_the_services() {
    use ecofusion_drivers::radiate::Sequence;
    use ecofusion_drivers::sim::{SimConfig, generate};
    use ecofusion_service::ecofusion::{EcoFusionConfig, EcoFusionPipeline};
    use ecofusion_service::eval::cache::{FrameBuffers, FrameCache};
    use ecofusion_service::fuse::wbf::WbfParams;
    use ecofusion_service::pipeline::{CycleInput, Pipeline};
    use ecofusion_service::runtime::{ExecutionProvider, Runtime, RuntimeConfig};
    use std::time::{Duration, Instant};

    let dir = std::env::temp_dir().join(format!("ecofusion-eval-same-{}", std::process::id()));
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
    let _ = std::fs::remove_dir_all(&dir);
}
