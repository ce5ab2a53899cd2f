//! What the camera shows of an object fills its annotated box: for every
//! class, the pixel box of a fully visible object overlaps the projection of
//! its annotation (the right camera's ground truth) at IoU 0.5 or more, so a
//! camera detector that boxes what it sees can score. Before world model 4 a
//! group of pedestrians' drawn footprint was about twice as wide as its
//! members (IoU median 0.44 to 0.49, three in four under 0.5) and a bicycle
//! seen from behind showed only its rider (median 0.56 on rural roads).

use ecofusion_drivers::sim::camera::{CameraRig, render_camera, visible_extents};
use ecofusion_drivers::sim::rng::Rng64;
use ecofusion_drivers::sim::weather::Degradation;
use ecofusion_drivers::sim::world::{Layout, World};
use ecofusion_drivers::sim::{bev_box, world_time_ns};
use ecofusion_types::calib::{self, Camera};
use ecofusion_types::{ObjectClass, SceneKind, Sensor};
use std::collections::BTreeMap;

fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let i = w * h;
    i / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - i)
}

#[test]
fn a_fully_visible_object_fills_its_annotated_camera_box() {
    let rig = CameraRig::new(Camera::Right);
    let fx = Degradation::for_scene(SceneKind::City).camera;
    let mut by_class: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for layout in [Layout::City, Layout::Junction, Layout::Rural, Layout::Suburban, Layout::Motorway] {
        for seed in [11u64, 12] {
            let world = World::generate(layout, 6.0, &mut Rng64::new(seed, 0));
            for k in (0..90).step_by(9) {
                let t = world_time_ns(Sensor::CameraRight, k) as f64 * 1e-9;
                let parts = world.parts_at(t);
                let f = render_camera(&rig, &world, t, &parts, &fx, &mut Rng64::for_frame(seed, 0, k as u32));
                let ext = visible_extents(&f, world.actors.len());
                for (i, a) in world.actors.iter().enumerate() {
                    let (visible, silhouette) = f.pixels[i];
                    if silhouette == 0 || (visible as f64) < 0.95 * silhouette as f64 {
                        continue;
                    }
                    let (c, axis, size) = world.actor_box(i, t);
                    let bev = bev_box(c, axis, size);
                    let Some(b) =
                        calib::bev_box_to_camera(bev.position, bev.rotation, a.class.height_m() as f64, Camera::Right)
                    else {
                        continue;
                    };
                    // Counted boxes only (RADIATE's difficult rule: under 10 px tall).
                    if b[3] - b[1] < 10.0 || b[0] < 0.0 || b[2] > calib::CAMERA_WIDTH as f64 {
                        continue;
                    }
                    by_class.entry(format!("{:?}", a.class)).or_default().push(iou(b, ext[i]));
                }
            }
        }
    }
    for class in ObjectClass::ALL {
        let name = format!("{class:?}");
        let seen: Vec<&String> = by_class.keys().collect();
        let Some(v) = by_class.get(&name).cloned() else {
            panic!("no fully visible {name} in the sample (seen: {seen:?})")
        };
        let mut v = v;
        assert!(v.len() >= 8, "{name}: only {} fully visible boxes", v.len());
        v.sort_by(f64::total_cmp);
        let median = v[v.len() / 2];
        let under = v.iter().filter(|&&q| q < 0.5).count() as f64 / v.len() as f64;
        println!("{name:20} n {:4} median IoU {median:.2} under 0.5 {:.0} %", v.len(), 100.0 * under);
        assert!(median >= 0.6, "{name}: median IoU {median:.2} between the visible box and the annotated one");
        assert!(under <= 0.1, "{name}: {:.0} % of fully visible boxes under IoU 0.5", 100.0 * under);
    }
}
