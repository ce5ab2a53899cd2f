//! RADIATE's camera-frame ground truth caps no BEV branch: on simulated
//! sequences of every scene kind, the radar annotations taken as a perfect
//! BEV detector (axis-aligned box, right class, score 1), projected into the
//! right camera as the service projects BEV branches
//! ([`to_camera_right`]), score at least 0.95 mAP@0.5 against
//! [`camera_ground_truth`], eval's ground truth.

use ecofusion_drivers::sim::{SimConfig, generate};
use ecofusion_eval::cache::camera_ground_truth;
use ecofusion_eval::map::{ImageDets, voc_map};
use ecofusion_radiate::Sequence;
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::fuse::project::to_camera_right;
use ecofusion_testkit::ScratchDir;
use ecofusion_types::calib::{RADAR_SIZE_PX, bev_box_corners};
use ecofusion_types::{BranchFrame, SceneKind, Sensor};

/// The axis-aligned radar-pixel box enclosing an annotation's rotated footprint.
fn aabb(position: [f64; 4], rotation: f64) -> [f64; 4] {
    let c = bev_box_corners(position, rotation);
    let xs = c.map(|p| p[0]);
    let ys = c.map(|p| p[1]);
    let min = |v: [f64; 4]| v.into_iter().fold(f64::INFINITY, f64::min);
    let max = |v: [f64; 4]| v.into_iter().fold(f64::NEG_INFINITY, f64::max);
    [min(xs), min(ys), max(xs), max(ys)]
}

#[test]
fn annotations_as_bev_detections_score_at_least_095_in_every_scene_kind() {
    let root = ScratchDir::new("gt-test");
    let mut report = Vec::new();
    for (k, scene) in SceneKind::ALL.into_iter().enumerate() {
        let mut cfg = SimConfig::new(scene, 1.25, 60 + k as u64);
        cfg.sensors = vec![Sensor::CameraRight, Sensor::Radar];
        cfg.threads = 2;
        let dir = root.join(&cfg.name);
        generate(&cfg, &dir).unwrap();
        let seq = Sequence::open(&dir).unwrap();
        let mut frames = Vec::new();
        for r in seq.frames(Sensor::Radar) {
            let dets: Vec<BoxDet> = seq
                .annotated_objects(r.index)
                .unwrap()
                .iter()
                .map(|o| BoxDet { bbox: aabb(o.position, o.rotation), score: 1.0, label: o.class.label() })
                .collect();
            let dets = to_camera_right(&dets, BranchFrame::Bev, [RADAR_SIZE_PX, RADAR_SIZE_PX]);
            let gt = camera_ground_truth(&seq, r.index).expect("a simulated radar frame has ground truth");
            frames.push((dets, gt));
        }
        let images: Vec<ImageDets<'_>> =
            frames.iter().map(|(d, g)| ImageDets { detections: d, ground_truth: g }).collect();
        let counted: usize = frames.iter().map(|(_, g)| g.iter().filter(|b| !b.difficult).count()).sum();
        let map = voc_map(&images, 0.5).map.unwrap_or(0.0);
        report.push(format!("{scene}: {map:.3} over {counted} boxes"));
        assert!(counted > 0, "{scene}: no counted ground truth");
        assert!(map >= 0.95, "{scene}: a perfect BEV detector scores {map:.3} ({report:?})");
    }
    eprintln!("{}", report.join("; "));
}
