//! The geometry holds: every camera box is its object's BEV box projected
//! through the calibration (within 1 px), across files and through the reader,
//! and the rendered object lies inside its box.

use ecofusion_drivers::sim::camera::{CameraRig, render_camera};
use ecofusion_drivers::sim::rng::Rng64;
use ecofusion_drivers::sim::weather::Degradation;
use ecofusion_drivers::sim::world::{Layout, World};
use ecofusion_drivers::sim::{SENSOR_CLOCK_LAG_NS, SimConfig, bev_box, generate};
use ecofusion_radiate::Sequence;
use ecofusion_testkit::ScratchDir;
use ecofusion_types::calib::{self, Camera};
use ecofusion_types::{SceneKind, Sensor};

fn close(a: [f64; 4], b: [f32; 4]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y as f64).abs() <= 1.0)
}

#[test]
fn camera_boxes_are_projected_bev_boxes() {
    let tmp = ScratchDir::new("geometry");
    let mut cfg = SimConfig::new(SceneKind::City, 1.0, 5);
    cfg.sensors = vec![Sensor::CameraLeft, Sensor::CameraRight, Sensor::Radar];
    generate(&cfg, tmp.path()).unwrap();
    let seq = Sequence::open(tmp.path()).unwrap();
    let tracks = seq.tracks().unwrap();
    let mut checked = 0;
    for r in seq.frames(Sensor::Radar) {
        let synced = seq.sync(r.index);
        for s in [Sensor::CameraLeft, Sensor::CameraRight] {
            let c = synced.get(s).unwrap();
            // Only camera frames captured at the radar frame's instant.
            if (c.timestamp_ns + SENSOR_CLOCK_LAG_NS[s.index()]).abs_diff(r.timestamp_ns) > 1000 {
                continue;
            }
            let cam = Camera::from_sensor(s).unwrap();
            for b in seq.camera_boxes(s, c.index).unwrap() {
                let Some(t) = tracks.iter().find(|t| t.id == b.id) else { continue };
                let Some(bev) = t.bboxes[r.index as usize - 1] else { continue };
                let p = calib::bev_box_to_camera(bev.position, bev.rotation, t.class.height_m() as f64, cam).unwrap();
                assert!(
                    close(p, b.bbox),
                    "object {} in {s} frame {}: projected {p:?}, box {:?}",
                    b.id,
                    c.index,
                    b.bbox
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 10, "only {checked} boxes compared");

    // Every camera frame: the box is the projection of the BEV box at that frame's instant.
    let mut all = 0;
    for s in [Sensor::CameraLeft, Sensor::CameraRight] {
        let cam = Camera::from_sensor(s).unwrap();
        for f in seq.frames(s) {
            for o in seq.sensor_truth(s, f.index).unwrap() {
                let p = calib::bev_box_to_camera(o.bev.position, o.bev.rotation, o.class_name.height_m() as f64, cam)
                    .unwrap();
                assert!(close(p, o.bbox.unwrap()));
                all += 1;
            }
        }
    }
    assert!(all > checked);
}

#[test]
fn rendered_objects_lie_inside_their_boxes() {
    let mut rng = Rng64::new(3, 0);
    let world = World::generate(Layout::City, 2.0, &mut rng);
    let fx = Degradation::clear().camera;
    let mut tight = 0;
    for cam in Camera::ALL {
        let rig = CameraRig::new(cam);
        let t = 1.0;
        let parts = world.parts_at(t);
        let f = render_camera(&rig, &world, t, &parts, &fx, &mut Rng64::new(3, 9));
        for (i, a) in world.actors.iter().enumerate() {
            let (visible, silhouette) = f.pixels[i];
            if visible < 30 {
                continue;
            }
            let (c, axis, size) = world.actor_box(i, t);
            let b = bev_box(c, axis, size);
            let bb = calib::bev_box_to_camera(b.position, b.rotation, a.class.height_m() as f64, cam).unwrap();
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            for (p, &id) in f.ids.iter().enumerate() {
                if id == i as u32 + 1 {
                    let (x, y) = (p % 672, p / 672);
                    (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
                }
            }
            let ext = [x0 as f64, y0 as f64, x1 as f64, y1 as f64];
            assert!(
                ext[0] >= bb[0] - 1.0 && ext[1] >= bb[1] - 1.0 && ext[2] <= bb[2] + 1.0 && ext[3] <= bb[3] + 1.0,
                "{cam:?} actor {} ({}): pixels {ext:?} outside box {bb:?}",
                a.id,
                a.class
            );
            let truncated = bb[0] <= 0.5 || bb[2] >= 671.5 || bb[3] >= 375.5;
            if visible == silhouette && !truncated && bb[3] - bb[1] > 20.0 {
                let inter = (ext[2].min(bb[2]) - ext[0].max(bb[0])) * (ext[3].min(bb[3]) - ext[1].max(bb[1]));
                let union = (ext[2] - ext[0]) * (ext[3] - ext[1]) + (bb[2] - bb[0]) * (bb[3] - bb[1]) - inter;
                assert!(inter / union > 0.7, "{cam:?} actor {}: box {bb:?} much larger than pixels {ext:?}", a.id);
                tight += 1;
            }
        }
    }
    assert!(tight >= 2, "only {tight} unoccluded objects checked for tightness");
}
