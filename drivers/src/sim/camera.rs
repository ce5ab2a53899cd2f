//! ZED camera rendering: a ray per pixel through RADIATE's calibration
//! (distortion included), flat-shaded cuboids over a textured ground plane,
//! then the scene kind's camera degradations.

use super::rng::Rng64;
use super::weather::CameraEffects;
use super::world::{Ground, Part, Surface, World, floor_i64, wrap};
use ecofusion_types::ObjectClass;
use ecofusion_types::calib::{self, CAMERA_HEIGHT, CAMERA_WIDTH, Camera, GROUND_Z_M};

const W: usize = CAMERA_WIDTH as usize;
const H: usize = CAMERA_HEIGHT as usize;

/// Precomputed rays of one camera: origin and per-pixel direction in the
/// radar frame (scaled so the camera-frame z component is 1).
#[derive(Debug, Clone)]
pub struct CameraRig {
    /// Which eye.
    pub camera: Camera,
    /// Camera centre in the radar frame.
    pub origin: [f64; 3],
    dirs: Vec<[f32; 3]>,
    norms: Vec<f32>,
    to_camera: calib::Mat4,
}

impl CameraRig {
    /// Builds the rays of `camera` from RADIATE's default calibration.
    pub fn new(camera: Camera) -> Self {
        let m = calib::radar_to_camera(camera);
        let inv = calib::invert_rigid(&m);
        let origin = calib::transform_point(&inv, [0.0, 0.0, 0.0]);
        let intr = camera.intrinsics();
        let mut dirs = Vec::with_capacity(W * H);
        let mut norms = Vec::with_capacity(W * H);
        for v in 0..H {
            for u in 0..W {
                let [x, y] = calib::unproject(&intr, [u as f64 + 0.5, v as f64 + 0.5]);
                let d = [0, 1, 2].map(|i| inv[i][0] * x + inv[i][1] * y + inv[i][2]);
                norms.push((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() as f32);
                dirs.push(d.map(|c| c as f32));
            }
        }
        CameraRig { camera, origin, dirs, norms, to_camera: m }
    }

    /// Projects a radar-frame point to (distorted) pixel coordinates and its
    /// camera depth.
    pub fn project(&self, p: [f64; 3]) -> Option<([f64; 2], f64)> {
        let c = calib::transform_point(&self.to_camera, p);
        calib::project(&self.camera.intrinsics(), c).map(|px| (px, c[2]))
    }
}

/// One rendered camera frame.
#[derive(Debug, Clone)]
pub struct CameraFrame {
    /// RGB8, 672x376, tightly packed.
    pub rgb: Vec<u8>,
    /// Per pixel: actor index + 1 of the front-most actor, 0 for none.
    pub ids: Vec<u32>,
    /// Per actor: (front-most pixels, silhouette pixels inside the image).
    pub pixels: Vec<(u32, u32)>,
}

/// Per actor: the extent `[x1, y1, x2, y2]` of the pixels of `frame` where it
/// is front-most (pixel edges, so one pixel spans 1 x 1); all zeros for an
/// actor with no such pixel.
///
/// ```
/// # use ecofusion_drivers::sim::camera::{visible_extents, CameraFrame};
/// let (w, h) = (672, 376);
/// let mut ids = vec![0u32; w * h];
/// ids[10 * w + 20] = 1;
/// ids[12 * w + 25] = 1;
/// let f = CameraFrame { rgb: vec![0; w * h * 3], ids, pixels: vec![(2, 2), (0, 0)] };
/// assert_eq!(visible_extents(&f, 2), vec![[20.0, 10.0, 26.0, 13.0], [0.0; 4]]);
/// ```
pub fn visible_extents(frame: &CameraFrame, actors: usize) -> Vec<[f64; 4]> {
    let mut ext = vec![[f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY]; actors];
    for (p, &id) in frame.ids.iter().enumerate() {
        let Some(e) = (id as usize).checked_sub(1).and_then(|i| ext.get_mut(i)) else { continue };
        let (u, v) = ((p % W) as f64, (p / W) as f64);
        *e = [e[0].min(u), e[1].min(v), e[2].max(u + 1.0), e[3].max(v + 1.0)];
    }
    ext.into_iter().map(|e| if e[0] <= e[2] { e } else { [0.0; 4] }).collect()
}

fn is_vehicle(c: ObjectClass) -> bool {
    matches!(c, ObjectClass::Car | ObjectClass::Van | ObjectClass::Truck | ObjectClass::Bus | ObjectClass::Motorbike)
}

fn mix3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

/// Cheap deterministic texture noise in [0, 1) from a world cell.
fn hash2(x: i64, y: i64) -> f32 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 32;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

struct Light<'a> {
    fx: &'a CameraEffects,
    world: &'a World,
    ego: [f64; 2],
}

impl Light<'_> {
    /// Light falling on a radar-frame point with a surface normal.
    fn at(&self, p: [f64; 3], n: [f64; 3]) -> f32 {
        const SUN: [f64; 3] = [0.35, -0.3, 0.89];
        let lambert = (n[0] * SUN[0] + n[1] * SUN[1] + n[2] * SUN[2]).max(0.0) as f32;
        let mut l = self.fx.daylight * (0.5 + 0.5 * lambert);
        if self.fx.ego_headlights <= 0.0 && self.fx.street_lamps <= 0.0 {
            return l;
        }
        if self.fx.ego_headlights > 0.0 {
            let dy = p[1] - 1.4;
            if dy > 0.3 {
                // atan(q) ≈ q / (1 + 0.28 q²) (within 0.005 rad): a smooth cone edge needs no more.
                let q = p[0].abs() / dy;
                let ang = q / (1.0 + 0.28 * q * q);
                if ang >= 0.5 {
                    return self.lamps(p, l);
                }
                let cone = ((0.5 - ang) / 0.25).clamp(0.0, 1.0) as f32;
                let dist2 = (p[0] * p[0] + dy * dy + (p[2] + 1.0).powi(2)) as f32;
                // Surfaces facing the ego (normal towards -y) catch more.
                let facing = (0.35 + 0.65 * (-n[1]).max(n[2] * 0.6)).clamp(0.2, 1.0) as f32;
                l += self.fx.ego_headlights * cone * (120.0 / dist2.max(1.0)).min(1.0) * facing;
            }
        }
        self.lamps(p, l)
    }

    /// Adds the street-lamp pools (negligible beyond 20 m from a lamp).
    fn lamps(&self, p: [f64; 3], mut l: f32) -> f32 {
        if self.fx.street_lamps > 0.0 && self.world.road.lamp_spacing > 0.0 {
            let wy = p[1] + self.ego[1];
            let s = self.world.road.lamp_spacing;
            let ly = (wy / s).round() * s;
            let wx = p[0] + self.ego[0];
            let lx = if wx >= 0.0 { self.world.road.lamp_x } else { -self.world.road.lamp_x };
            let d2 = ((wx - lx).powi(2) + (wy - ly).powi(2)) as f32;
            if d2 < 400.0 {
                l += self.fx.street_lamps * (-d2 / (2.0 * 30.0)).exp();
            }
        }
        l
    }
}

fn ground_albedo(g: Ground, wx: f64, wy: f64, fx: &CameraEffects) -> [f32; 3] {
    let n = hash2(floor_i64(wx * 3.0), floor_i64(wy * 3.0)) - 0.5;
    let base = match g {
        Ground::Asphalt => [0.23 + 0.03 * n, 0.23 + 0.03 * n, 0.24 + 0.03 * n],
        Ground::Paint => [0.82, 0.82, 0.8],
        Ground::Sidewalk => [0.45 + 0.04 * n, 0.44 + 0.04 * n, 0.42 + 0.04 * n],
        Ground::Grass => [0.16 + 0.04 * n, 0.3 + 0.05 * n, 0.1 + 0.03 * n],
    };
    let cover = match g {
        Ground::Asphalt => fx.snow_cover * 0.35,
        Ground::Paint => 0.0,
        _ => fx.snow_cover,
    };
    mix3(base, [0.9, 0.91, 0.93], cover)
}

/// Renders one camera frame of `world` at world time `t` (ego at
/// `world.ego_position(t)`), `parts` being `world.parts_at(t)`.
pub fn render_camera(
    rig: &CameraRig,
    world: &World,
    t: f64,
    parts: &[Part],
    fx: &CameraEffects,
    rng: &mut Rng64,
) -> CameraFrame {
    let ego = world.ego_position(t);
    let light = Light { fx, world, ego };
    let o = rig.origin;
    let mut col = vec![[0f32; 3]; W * H];
    let mut emit = vec![[0f32; 3]; W * H];
    let mut depth = vec![f32::INFINITY; W * H]; // along-ray parameter t
    let mut ids = vec![0u32; W * H];

    // Ground and sky.
    for p in 0..W * H {
        let d = rig.dirs[p];
        if d[2] < -1e-5 {
            let tt = (GROUND_Z_M - o[2]) / d[2] as f64;
            let gx = o[0] + tt * d[0] as f64;
            let gy = o[1] + tt * d[1] as f64;
            if tt * (rig.norms[p] as f64) < 600.0 {
                let (wx, wy) = (gx + ego[0], gy + ego[1]);
                let g = world.road.ground(wx, wy);
                let a = ground_albedo(g, wx, wy, fx);
                let l = light.at([gx, gy, GROUND_Z_M], [0.0, 0.0, 1.0]);
                col[p] = a.map(|c| c * l);
                depth[p] = tt as f32;
                continue;
            }
        }
        // Sky: brighter towards the horizon.
        let elev = (d[2] / rig.norms[p]).clamp(-0.2, 1.0);
        col[p] = fx.sky.map(|c| c * (1.0 - 0.35 * elev.max(0.0)));
    }

    // Cuboids, with a z-buffer; silhouettes counted per actor.
    let mut pixels = vec![(0u32, 0u32); world.actors.len()];
    let mut stamp = vec![0u32; W * H];
    // Nearest first, so scenery hidden behind nearer surfaces can skip its ray
    // tests (actors always test: their silhouettes are counted).
    let reach = |p: &Part| {
        let dz = (p.z[0] - o[2]).max(o[2] - p.z[1]).max(0.0);
        let dxy = ((p.centre[0] - o[0]).hypot(p.centre[1] - o[1]) - p.half[0].hypot(p.half[1])).max(0.0);
        dxy.hypot(dz) as f32
    };
    let mut order: Vec<(f32, usize)> = parts.iter().enumerate().map(|(i, p)| (reach(p), i)).collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for &(near, pi) in &order {
        let part = &parts[pi];
        let Some(b) = calib::cuboid_to_camera(&part.cuboid(), rig.camera) else { continue };
        let (u0, v0) = ((b[0].floor() as usize).min(W), (b[1].floor() as usize).min(H));
        let (u1, v1) = ((b[2].ceil() as usize).min(W), (b[3].ceil() as usize).min(H));
        let owner_tag = part.owner.map_or(u32::MAX, |i| i + 1);
        let scenery = part.owner.is_none();
        let class = part.owner.map(|i| world.actors[i as usize].class);
        let lamps = fx.vehicle_lamps && class.is_some_and(is_vehicle) && part.surface == Surface::Body;
        for v in v0..v1 {
            for u in u0..u1 {
                let p = v * W + u;
                if scenery && depth[p] * rig.norms[p] < near {
                    continue;
                }
                let d = rig.dirs[p];
                let Some((tt, face)) = part.intersect(o, [d[0] as f64, d[1] as f64, d[2] as f64]) else { continue };
                if let Some(i) = part.owner
                    && stamp[p] != owner_tag
                {
                    stamp[p] = owner_tag;
                    pixels[i as usize].1 += 1;
                }
                if tt as f32 >= depth[p] {
                    continue;
                }
                depth[p] = tt as f32;
                ids[p] = part.owner.map_or(0, |i| i + 1);
                let hit = [o[0] + tt * d[0] as f64, o[1] + tt * d[1] as f64, o[2] + tt * d[2] as f64];
                let [ax, ay] = part.axis;
                let n = match face {
                    0 => [ax, ay, 0.0],
                    1 => [-ax, -ay, 0.0],
                    2 => [-ay, ax, 0.0],
                    3 => [ay, -ax, 0.0],
                    4 => [0.0, 0.0, 1.0],
                    _ => [0.0, 0.0, -1.0],
                };
                let mut albedo = part.color;
                if face == 4 && fx.snow_cover > 0.0 {
                    albedo = mix3(albedo, [0.92, 0.93, 0.95], fx.snow_cover);
                }
                if part.surface == Surface::Facade && face < 4 {
                    // Windows: a grid of darker panes.
                    let along = if face < 2 { -hit[0] * ay + hit[1] * ax } else { hit[0] * ax + hit[1] * ay };
                    let up = hit[2] - part.z[0];
                    if up > 1.0 && (wrap(along, 3.0) < 1.6) && (wrap(up, 3.0) < 1.7) {
                        albedo = [0.12, 0.14, 0.18];
                    }
                }
                let l = light.at(hit, n);
                col[p] = albedo.map(|c| c * l);
                emit[p] = [0.0; 3];
                if lamps && face < 2 {
                    // Head- and tail-lamps near the outer corners of the front / rear face.
                    let rel = [hit[0] - part.centre[0], hit[1] - part.centre[1]];
                    let across = (-rel[0] * ay + rel[1] * ax).abs() / part.half[1];
                    let up = (hit[2] - part.z[0]) / (part.z[1] - part.z[0]);
                    if (0.55..0.92).contains(&across) && (0.35..0.75).contains(&up) {
                        emit[p] = if face == 0 { [1.6, 1.5, 1.2] } else { [0.9, 0.05, 0.03] };
                    }
                }
            }
        }
    }
    for &id in &ids {
        if id > 0 {
            pixels[id as usize - 1].0 += 1;
        }
    }

    // Glare around lit lamps facing the camera.
    if fx.glare > 0.0 && fx.vehicle_lamps {
        for (i, a) in world.actors.iter().enumerate() {
            if !is_vehicle(a.class) || pixels[i].0 == 0 {
                continue;
            }
            let (c, axis, size) = world.actor_box(i, t);
            let to_cam = [o[0] - c[0], o[1] - c[1]];
            let facing = to_cam[0] * axis[0] + to_cam[1] * axis[1];
            let front = facing > 0.0;
            let sgn = if front { 1.0 } else { -1.0 };
            let (hl, hw) = (size[0] / 2.0 + 0.05, size[1] / 2.0);
            let z = GROUND_Z_M + 0.45 * a.class.height_m() as f64 * 0.6;
            for side in [-0.75, 0.75] {
                let lp = [
                    c[0] + sgn * hl * axis[0] - side * hw * axis[1],
                    c[1] + sgn * hl * axis[1] + side * hw * axis[0],
                    z,
                ];
                let Some(([u, v], zc)) = rig.project(lp) else { continue };
                if !(0.0..W as f64).contains(&u) || !(0.0..H as f64).contains(&v) {
                    continue;
                }
                // Only lamps not hidden behind something nearer.
                let p = v as usize * W + u as usize;
                let dist = (zc * rig.norms[p] as f64) as f32;
                if depth[p] * rig.norms[p] < dist - 1.0 && ids[p] != i as u32 + 1 {
                    continue;
                }
                let strength = fx.glare * if front { 1.0 } else { 0.25 };
                let tint = if front { [1.0, 0.95, 0.8] } else { [1.0, 0.1, 0.05] };
                let radius = (260.0 / dist.max(1.0)).clamp(3.0, 40.0);
                let mut add = |x: i64, y: i64, g: f32| {
                    if x >= 0 && y >= 0 && x < W as i64 && y < H as i64 {
                        let q = y as usize * W + x as usize;
                        for k in 0..3 {
                            emit[q][k] += strength * g * tint[k] * 0.5;
                        }
                    }
                };
                // A round halo (negligible beyond 2.5 radii) ...
                let r = (radius * 2.5) as i64;
                let inv_r2 = 1.0 / (radius * radius);
                for dv in -r..=r {
                    for du in -r..=r {
                        let dd2 = (du * du + dv * dv) as f32 * inv_r2;
                        if dd2 < 6.25 {
                            add(u as i64 + du, v as i64 + dv, (-dd2).exp());
                        }
                    }
                }
                // ... plus a thin horizontal streak.
                let reach = (9.0 * radius) as i64;
                for dv in -4..=4i64 {
                    let gv = 0.25 * (-(dv as f32 / 2.0).powi(2)).exp();
                    for du in -reach..=reach {
                        add(u as i64 + du, v as i64 + dv, gv * (-(du as f32 / (3.0 * radius)).abs()).exp());
                    }
                }
            }
        }
    }

    // Atmosphere: attenuate with distance towards the airlight.
    let beta = fx.extinction_per_m;
    for p in 0..W * H {
        if depth[p].is_finite() {
            let dist = depth[p] * rig.norms[p];
            let keep = (-beta * dist).exp();
            col[p] = mix3(fx.airlight, col[p], keep);
            // Lamps are attenuated too, but glow through fog.
            if emit[p] != [0.0; 3] {
                let k2 = (-beta * dist * 0.6).exp();
                for k in 0..3 {
                    col[p][k] += emit[p][k] * k2;
                }
            }
        } else {
            for k in 0..3 {
                col[p][k] += emit[p][k];
            }
        }
    }

    // Rain streaks (before the blur, which smears them).
    for _ in 0..fx.rain_streaks {
        let x0 = rng.unit() * W as f64;
        let y0 = rng.unit() * H as f64;
        let len = 8.0 + 22.0 * rng.unit();
        let (dx, dy) = (0.18, 1.0);
        let steps = len as usize;
        let a = fx.streak_alpha * (0.5 + 0.5 * rng.unit_f32());
        for s in 0..steps {
            let x = (x0 + dx * s as f64) as usize;
            let y = (y0 + dy * s as f64) as usize;
            if x < W && y < H {
                let p = y * W + x;
                col[p] = mix3(col[p], [0.85, 0.86, 0.9], a * (1.0 - s as f32 / steps as f32 * 0.5));
            }
        }
    }
    if fx.blur_radius > 0 {
        box_blur(&mut col, fx.blur_radius);
    }
    // Snow flakes (near the lens, after the blur).
    for _ in 0..fx.snow_flakes {
        let x0 = rng.unit() * W as f64;
        let y0 = rng.unit() * H as f64;
        let r = 0.6 + 2.2 * rng.unit().powi(3);
        let a = 0.6 + 0.4 * rng.unit_f32();
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                let (x, y) = (x0 as i64 + dx, y0 as i64 + dy);
                if x < 0 || y < 0 || x >= W as i64 || y >= H as i64 {
                    continue;
                }
                let dd = ((dx * dx + dy * dy) as f64).sqrt();
                if dd <= r {
                    let p = y as usize * W + x as usize;
                    col[p] = mix3(col[p], [0.95, 0.96, 0.98], a * (1.0 - (dd / (r + 0.5)) as f32));
                }
            }
        }
    }

    // Contrast loss, sensor noise, quantisation.
    let mut rgb = vec![0u8; W * H * 3];
    for p in 0..W * H {
        for k in 0..3 {
            let mut c = col[p][k];
            c += (0.5 - c) * fx.contrast_loss;
            let bits = rng.bits();
            let tri = ((bits & 0xFFFF) as f32 + (bits >> 16) as f32) / 65536.0 - 1.0;
            c += fx.noise_sigma * 2.449 * tri;
            rgb[p * 3 + k] = (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
        }
    }
    CameraFrame { rgb, ids, pixels }
}

/// Separable box blur of radius `r` (clamped at the edges).
fn box_blur(img: &mut [[f32; 3]], r: usize) {
    let mut tmp = vec![[0f32; 3]; img.len()];
    let n = (2 * r + 1) as f32;
    for y in 0..H {
        for x in 0..W {
            let mut s = [0f32; 3];
            for dx in 0..=2 * r {
                let xx = (x + dx).saturating_sub(r).min(W - 1);
                let c = img[y * W + xx];
                s = [s[0] + c[0], s[1] + c[1], s[2] + c[2]];
            }
            tmp[y * W + x] = s.map(|v| v / n);
        }
    }
    for y in 0..H {
        for x in 0..W {
            let mut s = [0f32; 3];
            for dy in 0..=2 * r {
                let yy = (y + dy).saturating_sub(r).min(H - 1);
                let c = tmp[yy * W + x];
                s = [s[0] + c[0], s[1] + c[1], s[2] + c[2]];
            }
            img[y * W + x] = s.map(|v| v / n);
        }
    }
}
