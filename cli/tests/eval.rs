//! `ecofusion eval` end to end on two short simulated sequences with the
//! service's tiny fixture pack (report keys, figures), and its errors.

use ecofusion_testkit::ScratchDir;
use ecofusion_types::SceneKind;
use std::path::{Path, PathBuf};

fn tiny_pack() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../service/tests/fixtures/tiny-pack")
}

fn keys(v: &serde_json::Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
    k.sort();
    k
}

/// `ecofusion eval --data DATA --pack <tiny pack> --out OUT`, which must
/// succeed; its `report.json`.
fn eval(data: &Path, out: &Path) -> serde_json::Value {
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_ecofusion"))
        .args(["eval", "--data"])
        .arg(data)
        .arg("--pack")
        .arg(tiny_pack())
        .arg("--out")
        .arg(out)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap()
}

/// Real processes, real data: two short simulated sequences, the fixture pack.
#[test]
fn ecofusion_eval_end_to_end_on_simulated_sequences() {
    use ecofusion_drivers::sim::{SimConfig, generate};
    let dir = ScratchDir::new("eval-test");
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
    let report = eval(&data, &out);
    // The file is the typed report: it reads back as `Report` and writes the same JSON.
    let typed: ecofusion_eval::Report = serde_json::from_value(report.clone()).unwrap();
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
    let again = eval(&data, &dir.join("out2"));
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
        std::fs::remove_file(d.join(ecofusion_radiate::SENSOR_TRUTH_FILE)).unwrap();
    }
    let bare = eval(&data, &dir.join("out3"));
    assert_eq!(bare["data"]["frames"], report["data"]["frames"], "the same radar frames are scored");
    let source = bare["data"]["ground_truth"].as_str().unwrap();
    assert!(source.contains("no sensor truth"), "{source}");
    let md = std::fs::read_to_string(dir.join("out3/report.md")).unwrap();
    assert!(md.contains("no sensor truth"), "{md}");
    // Sensor truth only adds difficult boxes: the counted boxes are the same.
    assert!(bare["data"]["difficult_boxes"].as_u64() <= report["data"]["difficult_boxes"].as_u64());
}

#[test]
fn missing_split_is_a_clear_error() {
    let dir = ScratchDir::new("eval-empty");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_ecofusion"))
        .args(["eval", "--data"])
        .arg(dir.path())
        .arg("--pack")
        .arg(tiny_pack())
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(!st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(err.contains("no sequence whose meta.json set is `test`"), "{err}");
}
