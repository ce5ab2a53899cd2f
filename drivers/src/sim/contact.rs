//! The contact sheet: one frame of every sensor for every scene kind in one
//! PNG (rows: scene kinds; columns: left camera, right camera, radar and lidar
//! BEV of the central ±50 m), with the ground-truth boxes drawn on.

use super::camera::{self, CameraRig};
use super::lidar::{self, LidarRig};
use super::radar;
use super::rng::Rng64;
use super::weather::Degradation;
use super::world::{Layout, World};
use super::{SimError, bev_box, write_png_with};
use ecofusion_radiate::{FrameShape, Sequence};
use ecofusion_types::calib::{self, Camera, GROUND_Z_M, RADAR_CENTRE_PX, RADAR_M_PER_PX};
use ecofusion_types::{LidarPoint, SceneKind, Sensor};
use std::path::Path;

const CAM_W: usize = 336;
const CAM_H: usize = 188;
const BEV: usize = 192;
const GAP: usize = 4;
const HEADER: usize = 20;
const ROW: usize = BEV + GAP;
const SHEET_W: usize = 2 * CAM_W + 2 * BEV + 5 * GAP;

/// One scene's frames.
struct Tiles {
    kind: SceneKind,
    cams: [Vec<u8>; 2],
    cam_boxes: [Vec<[f32; 4]>; 2],
    radar: Vec<u8>,
    radar_boxes: Vec<([f64; 4], f64)>,
    points: Vec<LidarPoint>,
}

/// Renders fresh one-frame scenes of every kind (world time 2 s) and writes the sheet.
pub fn contact_sheet_fresh(out: &Path, seed: u64) -> Result<(), SimError> {
    let rigs = [CameraRig::new(Camera::Left), CameraRig::new(Camera::Right)];
    let lrig = LidarRig::new();
    let mut tiles = Vec::new();
    for kind in SceneKind::ALL {
        let mut wrng = Rng64::new(seed.wrapping_add(kind as u64), 0);
        let world = World::generate(Layout::for_scene(kind), 4.0, &mut wrng);
        let deg = Degradation::for_scene(kind);
        let t = 2.0;
        let parts = world.parts_at(t);
        let mut cams: [Vec<u8>; 2] = Default::default();
        let mut cam_boxes: [Vec<[f32; 4]>; 2] = Default::default();
        for (c, rig) in rigs.iter().enumerate() {
            let mut rng = Rng64::for_frame(seed, c as u32, 0);
            let f = camera::render_camera(rig, &world, t, &parts, &deg.camera, &mut rng);
            for (i, a) in world.actors.iter().enumerate() {
                if f.pixels[i].0 == 0 {
                    continue;
                }
                let (ctr, axis, size) = world.actor_box(i, t);
                let b = bev_box(ctr, axis, size);
                if let Some(bb) =
                    calib::bev_box_to_camera(b.position, b.rotation, a.class.height_m() as f64, rig.camera)
                {
                    cam_boxes[c].push(bb.map(|v| v as f32));
                }
            }
            cams[c] = f.rgb;
        }
        let mut rng = Rng64::for_frame(seed, Sensor::Radar as u32, 0);
        let rf = radar::render_radar(&world, t, &parts, &deg.radar, &mut rng);
        let radar_boxes = (0..world.actors.len())
            .filter(|&i| rf.visible[i] > 0.05)
            .map(|i| {
                let (c, a, s) = world.actor_box(i, t);
                let b = bev_box(c, a, s);
                (b.position, b.rotation)
            })
            .collect();
        let mut rng = Rng64::for_frame(seed, Sensor::Lidar as u32, 0);
        let lf = lidar::render_lidar(&lrig, &world, t, &parts, &deg.lidar, &mut rng);
        tiles.push(Tiles { kind, cams, cam_boxes, radar: rf.gray, radar_boxes, points: lf.points });
    }
    compose(out, &tiles)
}

/// Writes the sheet from a dataset folder: for each scene kind, the first
/// sequence (by name) whose `meta.json` type is that kind, its middle radar
/// frame and the frames synchronised with it.
pub fn contact_sheet_from_data(data: &Path, out: &Path) -> Result<(), SimError> {
    let mut dirs: Vec<_> = std::fs::read_dir(data)
        .map_err(|e| SimError::Io { path: data.to_owned(), source: e })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    let mut tiles = Vec::new();
    for kind in SceneKind::ALL {
        let mut found = None;
        for d in &dirs {
            if let Ok(seq) = Sequence::open(d)
                && seq.meta().scene == kind
                && !seq.frames(Sensor::Radar).is_empty()
            {
                found = Some(seq);
                break;
            }
        }
        let Some(seq) = found else {
            return Err(SimError::Config(format!("no `{kind}` sequence with radar frames in {}", data.display())));
        };
        let radar_frames = seq.frames(Sensor::Radar);
        let rf = &radar_frames[radar_frames.len() / 2];
        let sync = seq.sync(rf.index);
        let mut radar = vec![0u8; 1152 * 1152];
        seq.load_into(rf, &mut radar)?;
        let radar_boxes = seq
            .radar_objects(rf.index)
            .unwrap_or_default()
            .iter()
            .map(|o| (o.position.map(|v| v as f64), o.rotation_deg as f64))
            .collect();
        let mut cams: [Vec<u8>; 2] = Default::default();
        let mut cam_boxes: [Vec<[f32; 4]>; 2] = Default::default();
        for (c, s) in [Sensor::CameraLeft, Sensor::CameraRight].into_iter().enumerate() {
            let mut buf = vec![0u8; 672 * 376 * 3];
            if let Some(f) = sync.get(s) {
                seq.load_into(f, &mut buf)?;
                cam_boxes[c] = seq.camera_boxes(s, f.index).unwrap_or(&[]).iter().map(|b| b.bbox).collect();
            }
            cams[c] = buf;
        }
        let mut points = Vec::new();
        if let Some(f) = sync.get(Sensor::Lidar) {
            let mut buf = vec![0u8; Sensor::Lidar.geometry().max_payload_bytes()];
            if let FrameShape::Points { count } = seq.load_into(f, &mut buf)? {
                points = bytemuck::cast_slice::<u8, LidarPoint>(&buf[..count as usize * 20]).to_vec();
            }
        }
        tiles.push(Tiles { kind, cams, cam_boxes, radar, radar_boxes, points });
    }
    compose(out, &tiles)
}

fn put(sheet: &mut [u8], x: usize, y: usize, c: [u8; 3]) {
    if x < SHEET_W && y * SHEET_W * 3 < sheet.len() {
        let i = (y * SHEET_W + x) * 3;
        sheet[i..i + 3].copy_from_slice(&c);
    }
}

fn rect(sheet: &mut [u8], ox: usize, oy: usize, w: usize, h: usize, b: [f64; 4], c: [u8; 3]) {
    let x0 = (b[0].max(0.0) as usize).min(w - 1);
    let y0 = (b[1].max(0.0) as usize).min(h - 1);
    let x1 = (b[2].max(0.0) as usize).min(w - 1);
    let y1 = (b[3].max(0.0) as usize).min(h - 1);
    for x in x0..=x1 {
        put(sheet, ox + x, oy + y0, c);
        put(sheet, ox + x, oy + y1, c);
    }
    for y in y0..=y1 {
        put(sheet, ox + x0, oy + y, c);
        put(sheet, ox + x1, oy + y, c);
    }
}

fn line(sheet: &mut [u8], ox: usize, oy: usize, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
    let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
    for k in 0..=n {
        let f = k as f64 / n as f64;
        let (x, y) = (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]));
        if (0.0..BEV as f64).contains(&x) && (0.0..BEV as f64).contains(&y) {
            put(sheet, ox + x as usize, oy + y as usize, c);
        }
    }
}

fn compose(out: &Path, tiles: &[Tiles]) -> Result<(), SimError> {
    let height = HEADER + tiles.len() * ROW;
    let mut sheet = vec![24u8; SHEET_W * height * 3];
    let cols = [GAP, 2 * GAP + CAM_W, 3 * GAP + 2 * CAM_W, 4 * GAP + 2 * CAM_W + BEV];
    for (label, &x) in ["camera left", "camera right", "radar", "lidar"].iter().zip(&cols) {
        text(&mut sheet, x + 2, 5, label, [230, 230, 230]);
    }
    // Radar / lidar tiles show ±50 m around the sensor.
    let half_m = 50.0;
    let scale = BEV as f64 / (2.0 * half_m / RADAR_M_PER_PX); // tile px per radar px
    for (r, t) in tiles.iter().enumerate() {
        let oy = HEADER + r * ROW;
        for (c, &ox) in cols.iter().enumerate().take(2) {
            for y in 0..CAM_H {
                for x in 0..CAM_W {
                    let mut s = [0u32; 3];
                    for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        let i = ((2 * y + dy) * 672 + 2 * x + dx) * 3;
                        for (k, sk) in s.iter_mut().enumerate() {
                            *sk += t.cams[c][i + k] as u32;
                        }
                    }
                    put(&mut sheet, ox + x, oy + y, s.map(|v| (v / 4) as u8));
                }
            }
            for b in &t.cam_boxes[c] {
                rect(&mut sheet, ox, oy, CAM_W, CAM_H, b.map(|v| v as f64 / 2.0), [60, 255, 60]);
            }
        }
        // Radar: max-pool the central window.
        let ox = cols[2];
        let lo = RADAR_CENTRE_PX - half_m / RADAR_M_PER_PX;
        for y in 0..BEV {
            for x in 0..BEV {
                let sx0 = (lo + x as f64 / scale) as usize;
                let sy0 = (lo + y as f64 / scale) as usize;
                let sx1 = ((lo + (x + 1) as f64 / scale) as usize).max(sx0 + 1);
                let sy1 = ((lo + (y + 1) as f64 / scale) as usize).max(sy0 + 1);
                let mut m = 0u8;
                for yy in sy0..sy1.min(1152) {
                    for xx in sx0..sx1.min(1152) {
                        m = m.max(t.radar[yy * 1152 + xx]);
                    }
                }
                put(&mut sheet, ox + x, oy + y, [m, m, m]);
            }
        }
        for &(pos, rot) in &t.radar_boxes {
            let c = calib::bev_box_corners(pos, rot).map(|p| [(p[0] - lo) * scale, (p[1] - lo) * scale]);
            for i in 0..4 {
                line(&mut sheet, ox, oy, c[i], c[(i + 1) % 4], [255, 80, 60]);
            }
        }
        // Lidar BEV as the SDK draws it, coloured by height; ground dimmed.
        let ox = cols[3];
        for p in &t.points {
            let px = (p.x as f64 / RADAR_M_PER_PX + RADAR_CENTRE_PX - lo) * scale;
            let py = (RADAR_CENTRE_PX - p.y as f64 / RADAR_M_PER_PX - lo) * scale;
            if !(0.0..BEV as f64).contains(&px) || !(0.0..BEV as f64).contains(&py) {
                continue;
            }
            let h = (p.z as f64 - GROUND_Z_M).clamp(-0.5, 4.0);
            let c = if h < 0.25 {
                [70, 70, 80]
            } else {
                let f = (h / 3.0).min(1.0);
                [(255.0 * f) as u8, (255.0 * (1.0 - (f - 0.5).abs() * 2.0)) as u8, (255.0 * (1.0 - f)) as u8]
            };
            put(&mut sheet, ox + px as usize, oy + py as usize, c);
        }
        text(&mut sheet, cols[0] + 4, oy + 4, t.kind.name(), [255, 255, 255]);
    }
    write_png_with(out, SHEET_W as u32, height as u32, 3, &sheet, png::Compression::High)
}

/// Labels in the shared 5x7 font ([`crate::font`]) at twice its size, each
/// font pixel with a one-pixel dark shadow for legibility on bright images.
fn text(sheet: &mut [u8], x: usize, y: usize, s: &str, c: [u8; 3]) {
    for (gx, gy) in crate::font::text_cells(s) {
        put(sheet, x + gx * 2 + 2, y + gy * 2 + 2, [0, 0, 0]);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            put(sheet, x + gx * 2 + dx, y + gy * 2 + dy, c);
        }
    }
}
