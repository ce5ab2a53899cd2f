//! The Rust VOC mAP (`eval::map`) against an established Python
//! implementation, the PyPI package `mean-average-precision`
//! (`models/ecofusion_models/map_check.py` bridges its conventions), on the
//! same random detections and ground truth: within 1e-6.
//!
//! Runs the models venv's Python; skipped, saying why, only when the venv or
//! the package is absent (`cargo xtask setup` installs both).

use ecofusion_eval::map::{ImageDets, voc_map};
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::fuse::loss::GroundTruth;
use std::path::PathBuf;
use std::process::Command;

/// SplitMix64: deterministic cases without a dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    fn int(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

type Case = Vec<(Vec<BoxDet>, Vec<GroundTruth>)>;

fn case(seed: u64) -> Case {
    let mut r = Rng(seed);
    let mut images = Vec::new();
    for _ in 0..(5 + r.int(20)) {
        let mut gt = Vec::new();
        let mut dets = Vec::new();
        for _ in 0..r.int(7) {
            let (x, y) = (r.range(0.0, 600.0), r.range(0.0, 320.0));
            let (w, h) = (r.range(3.0, 90.0), r.range(3.0, 60.0));
            let label = 1 + r.int(8) as u32;
            let b = [x, y, x + w, y + h];
            gt.push(GroundTruth { bbox: b, label, difficult: r.unit() < 0.15 });
            for _ in 0..r.int(3) {
                // Hits, near misses and duplicates, sometimes of another class.
                let j = |r: &mut Rng, s: f64| r.range(-0.3, 0.3) * s;
                let (x1, y1) = (b[0] + j(&mut r, w), b[1] + j(&mut r, h));
                let (x2, y2) = (b[2] + j(&mut r, w), b[3] + j(&mut r, h));
                let l = if r.unit() < 0.85 { label } else { 1 + r.int(8) as u32 };
                dets.push(BoxDet { bbox: [x1.min(x2), y1.min(y2), x1.max(x2), y1.max(y2)], score: r.unit(), label: l });
            }
        }
        for _ in 0..r.int(4) {
            let (x, y) = (r.range(0.0, 600.0), r.range(0.0, 320.0));
            dets.push(BoxDet {
                bbox: [x, y, x + r.range(3.0, 80.0), y + r.range(3.0, 50.0)],
                score: r.unit(),
                label: 1 + r.int(8) as u32,
            });
        }
        images.push((dets, gt));
    }
    images
}

fn to_json(c: &Case) -> serde_json::Value {
    let images: Vec<serde_json::Value> = c
        .iter()
        .map(|(d, g)| {
            serde_json::json!({
                "detections": {
                    "boxes": d.iter().map(|d| d.bbox).collect::<Vec<_>>(),
                    "scores": d.iter().map(|d| d.score).collect::<Vec<_>>(),
                    "labels": d.iter().map(|d| d.label).collect::<Vec<_>>(),
                },
                "ground_truth": {
                    "boxes": g.iter().map(|g| g.bbox).collect::<Vec<_>>(),
                    "labels": g.iter().map(|g| g.label).collect::<Vec<_>>(),
                    "difficult": g.iter().map(|g| g.difficult).collect::<Vec<_>>(),
                },
            })
        })
        .collect();
    serde_json::json!({ "iou": 0.5, "images": images })
}

#[test]
fn rust_map_matches_mean_average_precision_package() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let models = root.join("models");
    let python = models.join(".venv/bin/python");
    if !python.exists() {
        eprintln!("SKIPPED: no models/.venv (run `cargo xtask setup`): mAP cross-check not run");
        return;
    }
    let probe = Command::new(&python).args(["-c", "import mean_average_precision"]).current_dir(&models).output();
    if !probe.is_ok_and(|o| o.status.success()) {
        eprintln!("SKIPPED: mean-average-precision is not in models/.venv (run `cargo xtask setup`)");
        return;
    }
    let dir = ecofusion_testkit::ScratchDir::new("mapcheck");
    let mut compared = 0;
    for seed in 0..12u64 {
        let c = case(seed);
        let images: Vec<ImageDets<'_>> = c.iter().map(|(d, g)| ImageDets { detections: d, ground_truth: g }).collect();
        let ours = voc_map(&images, 0.5);
        let path = dir.join(format!("case{seed}.json"));
        std::fs::write(&path, serde_json::to_vec(&to_json(&c)).unwrap()).unwrap();
        let out = Command::new(&python)
            .args(["-m", "ecofusion_models.map_check"])
            .arg(&path)
            .current_dir(&models)
            .output()
            .unwrap();
        assert!(out.status.success(), "map_check failed: {}", String::from_utf8_lossy(&out.stderr));
        let theirs: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        match (ours.map, theirs["map"].as_f64()) {
            (Some(a), Some(b)) => assert!((a - b).abs() <= 1e-6, "seed {seed}: Rust {a} vs package {b}"),
            (None, None) => continue,
            other => panic!("seed {seed}: {other:?}"),
        }
        let ap = theirs["ap"].as_object().unwrap();
        assert_eq!(ap.len(), ours.ap.len(), "seed {seed}: classes scored");
        for (label, v) in &ours.ap {
            let b = ap[&label.to_string()].as_f64().unwrap();
            assert!((v - b).abs() <= 1e-6, "seed {seed} class {label}: {v} vs {b}");
        }
        compared += 1;
    }
    assert!(compared >= 10, "only {compared} cases had ground truth");
}
