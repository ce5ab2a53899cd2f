//! The degradations are real: the same world rendered clear and in fog.
//! Fog halves camera contrast on objects beyond 40 m and lidar returns from
//! objects beyond 30 m; radar detections of objects change by under 20%.

use ecofusion_drivers::sim::bev_box;
use ecofusion_drivers::sim::camera::{CameraRig, render_camera};
use ecofusion_drivers::sim::lidar::{LidarRig, render_lidar};
use ecofusion_drivers::sim::radar::render_radar;
use ecofusion_drivers::sim::rng::Rng64;
use ecofusion_drivers::sim::weather::Degradation;
use ecofusion_drivers::sim::world::{Layout, World};
use ecofusion_types::SceneKind;
use ecofusion_types::calib::{self, Camera, GROUND_Z_M};

fn world() -> World {
    World::generate(Layout::Suburban, 4.0, &mut Rng64::new(21, 0))
}

fn range(c: [f64; 2]) -> f64 {
    c[0].hypot(c[1])
}

/// RMS luminance contrast inside a box.
fn box_contrast(rgb: &[u8], b: [f64; 4]) -> f64 {
    let (x0, y0, x1, y1) =
        (b[0] as usize, b[1] as usize, (b[2].ceil() as usize).min(672), (b[3].ceil() as usize).min(376));
    let mut v = Vec::new();
    for y in y0..y1 {
        for x in x0..x1 {
            let i = (y * 672 + x) * 3;
            v.push(0.299 * rgb[i] as f64 + 0.587 * rgb[i + 1] as f64 + 0.114 * rgb[i + 2] as f64);
        }
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
}

#[test]
fn fog_halves_camera_contrast_beyond_40_m() {
    let w = world();
    let rig = CameraRig::new(Camera::Right);
    let (clear, fog) = (Degradation::clear(), Degradation::for_scene(SceneKind::Fog));
    let (mut c_sum, mut f_sum, mut n) = (0.0, 0.0, 0);
    for t in [0.0, 1.5, 3.0] {
        let parts = w.parts_at(t);
        let a = render_camera(&rig, &w, t, &parts, &clear.camera, &mut Rng64::new(1, 1));
        let b = render_camera(&rig, &w, t, &parts, &fog.camera, &mut Rng64::new(1, 1));
        for (i, actor) in w.actors.iter().enumerate() {
            let (c, axis, size) = w.actor_box(i, t);
            if range(c) <= 40.0 || a.pixels[i].0 < 12 {
                continue;
            }
            let bb = bev_box(c, axis, size);
            let Some(bx) =
                calib::bev_box_to_camera(bb.position, bb.rotation, actor.class.height_m() as f64, Camera::Right)
            else {
                continue;
            };
            c_sum += box_contrast(&a.rgb, bx);
            f_sum += box_contrast(&b.rgb, bx);
            n += 1;
        }
    }
    assert!(n >= 5, "only {n} objects beyond 40 m");
    let (c, f) = (c_sum / n as f64, f_sum / n as f64);
    eprintln!("camera contrast beyond 40 m: clear {c:.2}, fog {f:.2} ({n} objects)");
    assert!(f < 0.5 * c, "fog contrast {f:.2} vs clear {c:.2} over {n} objects");
}

#[test]
fn fog_halves_lidar_returns_beyond_30_m() {
    let w = world();
    let rig = LidarRig::new();
    let back = calib::invert_rigid(&calib::radar_to_lidar());
    let (clear, fog) = (Degradation::clear(), Degradation::for_scene(SceneKind::Fog));
    let count = |fx: &ecofusion_drivers::sim::weather::LidarEffects, t: f64| {
        let parts = w.parts_at(t);
        let f = render_lidar(&rig, &w, t, &parts, fx, &mut Rng64::new(2, t.to_bits()));
        let mut n = 0usize;
        for (i, a) in w.actors.iter().enumerate() {
            let (c, axis, size) = w.actor_box(i, t);
            if range(c) <= 30.0 {
                continue;
            }
            for p in &f.points {
                let q = calib::transform_point(&back, [p.x as f64, p.y as f64, p.z as f64]);
                let (dx, dy) = (q[0] - c[0], q[1] - c[1]);
                let (u, v) = (dx * axis[0] + dy * axis[1], -dx * axis[1] + dy * axis[0]);
                let h = q[2] - GROUND_Z_M;
                if u.abs() <= size[0] / 2.0 + 0.1
                    && v.abs() <= size[1] / 2.0 + 0.1
                    && h > 0.05
                    && h < a.class.height_m() as f64 + 0.1
                {
                    n += 1;
                }
            }
        }
        n
    };
    let (mut c, mut f) = (0, 0);
    for t in [0.0, 1.0, 2.0] {
        c += count(&clear.lidar, t);
        f += count(&fog.lidar, t);
    }
    assert!(c >= 100, "only {c} clear returns from objects beyond 30 m");
    eprintln!("lidar returns from objects beyond 30 m: clear {c}, fog {f}");
    assert!((f as f64) < 0.5 * c as f64, "fog {f} vs clear {c} returns");
}

#[test]
fn radar_detections_barely_change_in_fog() {
    let w = world();
    let (clear, fog) = (Degradation::clear(), Degradation::for_scene(SceneKind::Fog));
    let detections = |fx: &ecofusion_drivers::sim::weather::RadarEffects, t: f64, seed: u64| {
        let parts = w.parts_at(t);
        let f = render_radar(&w, t, &parts, fx, &mut Rng64::new(seed, 5));
        let mut n = 0usize;
        for i in 0..w.actors.len() {
            let (c, axis, size) = w.actor_box(i, t);
            if range(c) > 95.0 {
                continue;
            }
            let b = bev_box(c, axis, size);
            let corners = calib::bev_box_corners(b.position, b.rotation);
            let lo = corners.iter().fold([f64::MAX; 2], |m, p| [m[0].min(p[0]), m[1].min(p[1])]);
            let hi = corners.iter().fold([f64::MIN; 2], |m, p| [m[0].max(p[0]), m[1].max(p[1])]);
            let mut peak = 0u8;
            for y in (lo[1] - 2.0).max(0.0) as usize..((hi[1] + 2.0) as usize).min(1151) {
                for x in (lo[0] - 2.0).max(0.0) as usize..((hi[0] + 2.0) as usize).min(1151) {
                    peak = peak.max(f.gray[y * 1152 + x]);
                }
            }
            if peak > 60 {
                n += 1;
            }
        }
        n
    };
    let (mut c, mut f) = (0, 0);
    for (k, t) in [0.0, 1.0, 2.0, 3.0].into_iter().enumerate() {
        c += detections(&clear.radar, t, k as u64);
        f += detections(&fog.radar, t, 100 + k as u64);
    }
    assert!(c >= 20, "only {c} clear radar detections");
    let change = (f as f64 - c as f64).abs() / c as f64;
    eprintln!("radar detections: clear {c}, fog {f}");
    assert!(change < 0.2, "radar detections changed by {:.0}% ({c} clear, {f} fog)", change * 100.0);
}
