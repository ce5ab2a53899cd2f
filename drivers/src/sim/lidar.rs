//! Velodyne HDL-32E rendering: 32 rings × 1800 azimuth steps ray-cast
//! against the world's cuboids and the ground, with intensity and ring, then
//! the scene kind's lidar degradations. Points are in the lidar frame
//! (`ecofusion_types::calib::radar_to_lidar`).

use super::rng::Rng64;
use super::weather::LidarEffects;
use super::world::{Ground, Part, World};
use ecofusion_types::LidarPoint;
use ecofusion_types::calib::{self, GROUND_Z_M};

/// Laser rings.
pub const RINGS: usize = 32;
/// Azimuth steps per revolution (0.2°).
pub const AZIMUTH_STEPS: usize = 1800;
/// Lowest ring's elevation, degrees (HDL-32E: −30.67° .. +10.67°).
pub const LOWEST_ELEVATION_DEG: f64 = -30.67;
/// Elevation step between rings, degrees.
pub const RING_STEP_DEG: f64 = 4.0 / 3.0;
/// Maximum range, metres.
pub const MAX_RANGE_M: f64 = 100.0;
const BINS: usize = 360;

/// Precomputed beams.
#[derive(Debug, Clone)]
pub struct LidarRig {
    /// Lidar centre in the radar frame.
    pub origin: [f64; 3],
    radar_to_lidar: calib::Mat4,
    /// Unit directions in the radar frame, ring-major within an azimuth step.
    dirs: Vec<[f64; 3]>,
}

impl Default for LidarRig {
    fn default() -> Self {
        Self::new()
    }
}

impl LidarRig {
    /// Beams of the HDL-32E at RADIATE's lidar pose.
    pub fn new() -> Self {
        let a = calib::radar_to_lidar();
        let inv = calib::invert_rigid(&a);
        let origin = calib::transform_point(&inv, [0.0, 0.0, 0.0]);
        let mut dirs = Vec::with_capacity(RINGS * AZIMUTH_STEPS);
        for k in 0..AZIMUTH_STEPS {
            let az = (k as f64 + 0.5) / AZIMUTH_STEPS as f64 * std::f64::consts::TAU;
            for r in 0..RINGS {
                let el = (LOWEST_ELEVATION_DEG + RING_STEP_DEG * r as f64).to_radians();
                // Lidar frame: x right, y forward, z up (as the radar's).
                let d = [el.cos() * az.sin(), el.cos() * az.cos(), el.sin()];
                dirs.push([0, 1, 2].map(|i| inv[i][0] * d[0] + inv[i][1] * d[1] + inv[i][2] * d[2]));
            }
        }
        LidarRig { origin, radar_to_lidar: a, dirs }
    }
}

/// One rendered revolution.
#[derive(Debug, Clone)]
pub struct LidarFrame {
    /// Points in the lidar frame.
    pub points: Vec<LidarPoint>,
    /// Per actor: `[returns kept after the weather, beams it is the nearest
    /// hit of, beams hitting its silhouette]`.
    pub hits: Vec<[u32; 3]>,
}

fn bin_of(az: f64) -> usize {
    ((az.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * BINS as f64) as usize).min(BINS - 1)
}

fn ground_intensity(g: Ground) -> f32 {
    match g {
        Ground::Asphalt => 7.0,
        Ground::Paint => 55.0,
        Ground::Sidewalk => 18.0,
        Ground::Grass => 24.0,
    }
}

/// Renders one revolution of `world` at time `t` (`parts` = `world.parts_at(t)`).
pub fn render_lidar(
    rig: &LidarRig,
    world: &World,
    t: f64,
    parts: &[Part],
    fx: &LidarEffects,
    rng: &mut Rng64,
) -> LidarFrame {
    let o = rig.origin;
    let ego = world.ego_position(t);
    // Azimuth bins (clockwise from forward, as the beams) of every part in range.
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); BINS];
    for (i, p) in parts.iter().enumerate() {
        let (dx, dy) = (p.centre[0] - o[0], p.centre[1] - o[1]);
        let reach = p.half[0].hypot(p.half[1]);
        if dx.hypot(dy) - reach > MAX_RANGE_M {
            continue;
        }
        if dx.hypot(dy) <= reach + 0.5 {
            for b in &mut bins {
                b.push(i as u32);
            }
            continue;
        }
        let mid = dx.atan2(dy);
        let (mut lo, mut hi) = (0f64, 0f64);
        for c in p.corners() {
            let a = (c[0] - o[0]).atan2(c[1] - o[1]);
            let mut d = a - mid;
            while d > std::f64::consts::PI {
                d -= std::f64::consts::TAU;
            }
            while d < -std::f64::consts::PI {
                d += std::f64::consts::TAU;
            }
            lo = lo.min(d);
            hi = hi.max(d);
        }
        let (b0, b1) = (
            ((mid + lo) / std::f64::consts::TAU * BINS as f64).floor() as i64,
            ((mid + hi) / std::f64::consts::TAU * BINS as f64).floor() as i64,
        );
        for b in b0..=b1 {
            bins[b.rem_euclid(BINS as i64) as usize].push(i as u32);
        }
    }

    let mut hits = vec![[0u32; 3]; world.actors.len()];
    let mut points = Vec::with_capacity(RINGS * AZIMUTH_STEPS / 2 + fx.clutter_points as usize);
    let a = &rig.radar_to_lidar;
    let emit = |p: [f64; 3], intensity: f32, ring: usize, points: &mut Vec<LidarPoint>| {
        let q = calib::transform_point(a, p);
        points.push(LidarPoint {
            x: q[0] as f32,
            y: q[1] as f32,
            z: q[2] as f32,
            intensity: intensity.round().clamp(0.0, 255.0),
            ring: ring as u32,
        });
    };
    for k in 0..AZIMUTH_STEPS {
        let az = (k as f64 + 0.5) / AZIMUTH_STEPS as f64 * std::f64::consts::TAU;
        let cand = &bins[bin_of(az)];
        for r in 0..RINGS {
            let d = rig.dirs[k * RINGS + r];
            let mut best = MAX_RANGE_M;
            let mut best_part: Option<u32> = None;
            if d[2] < -1e-6 {
                let tg = (GROUND_Z_M - o[2]) / d[2];
                if tg < best {
                    best = tg;
                }
            }
            let mut last_owner = u32::MAX;
            for &pi in cand {
                let part = &parts[pi as usize];
                if let Some((tt, _)) = part.intersect(o, d) {
                    if tt > MAX_RANGE_M {
                        continue;
                    }
                    if let Some(ow) = part.owner
                        && ow != last_owner
                    {
                        last_owner = ow;
                        hits[ow as usize][2] += 1;
                    }
                    if tt < best {
                        best = tt;
                        best_part = Some(pi);
                    }
                }
            }
            if best >= MAX_RANGE_M {
                continue;
            }
            let hit_ground = best_part.is_none();
            if let Some(ow) = best_part.and_then(|pi| parts[pi as usize].owner) {
                hits[ow as usize][1] += 1;
            }
            // Weather: two-way extinction.
            if fx.extinction_per_m > 0.0 && (rng.unit() as f32) > (-2.0 * fx.extinction_per_m * best as f32).exp() {
                continue;
            }
            let range = best + fx.range_noise_m as f64 * rng.normal();
            let p = [o[0] + range * d[0], o[1] + range * d[1], o[2] + range * d[2]];
            let base = if hit_ground {
                let g = world.road.ground(p[0] + ego[0], p[1] + ego[1]);
                ground_intensity(g)
            } else {
                let part = &parts[best_part.unwrap_or(0) as usize];
                if let Some(ow) = part.owner {
                    hits[ow as usize][0] += 1;
                }
                part.reflectivity
            };
            let falloff = 1.0 - 0.35 * (best / MAX_RANGE_M) as f32;
            let intensity = base * falloff * (0.85 + 0.3 * rng.unit_f32());
            emit(p, intensity, r, &mut points);
        }
    }
    // Near-range clutter: fog backscatter, rain drops, snow flakes.
    for _ in 0..fx.clutter_points {
        let k = rng.below(AZIMUTH_STEPS);
        let r = rng.below(RINGS);
        let d = rig.dirs[k * RINGS + r];
        let range = 0.8 + (fx.clutter_range_m as f64 - 0.8) * rng.unit().powf(1.5);
        let p = [o[0] + range * d[0], o[1] + range * d[1], o[2] + range * d[2]];
        if p[2] <= GROUND_Z_M {
            continue;
        }
        emit(p, 1.0 + 6.0 * rng.unit_f32(), r, &mut points);
    }
    LidarFrame { points, hits }
}

/// Writes points as RADIATE's `velo_lidar` CSV: `x,y,z,intensity,ring`, no
/// header, coordinates to 4 decimals, intensity and ring as integers.
pub fn points_to_csv(points: &[LidarPoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 36);
    for p in points {
        fixed4(&mut out, p.x);
        out.push(b',');
        fixed4(&mut out, p.y);
        out.push(b',');
        fixed4(&mut out, p.z);
        out.push(b',');
        uint(&mut out, p.intensity as u64);
        out.push(b',');
        uint(&mut out, p.ring as u64);
        out.push(b'\n');
    }
    out
}

fn uint(out: &mut Vec<u8>, mut v: u64) {
    let mut buf = [0u8; 20];
    let mut i = buf.len();
    loop {
        i -= 1;
        buf[i] = b'0' + (v % 10) as u8;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    out.extend_from_slice(&buf[i..]);
}

fn fixed4(out: &mut Vec<u8>, v: f32) {
    let scaled = (v as f64 * 10_000.0).round() as i64;
    if scaled < 0 {
        out.push(b'-');
    }
    let a = scaled.unsigned_abs();
    uint(out, a / 10_000);
    out.push(b'.');
    let f = a % 10_000;
    out.extend_from_slice(&[
        b'0' + (f / 1000) as u8,
        b'0' + (f / 100 % 10) as u8,
        b'0' + (f / 10 % 10) as u8,
        b'0' + (f % 10) as u8,
    ]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_formatting() {
        let p = [
            LidarPoint { x: -0.00004, y: 12.34567, z: -1.5, intensity: 7.0, ring: 31 },
            LidarPoint { x: -3.25, y: 0.0, z: 100.0, intensity: 255.0, ring: 0 },
        ];
        let s = String::from_utf8(points_to_csv(&p)).unwrap();
        assert_eq!(s, "0.0000,12.3457,-1.5000,7,31\n-3.2500,0.0000,100.0000,255,0\n");
    }
}
