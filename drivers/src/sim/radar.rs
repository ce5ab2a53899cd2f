//! Navtech CTS350-X rendering. Returns are formed in the sensor's native polar
//! grid (400 azimuths × 576 range bins of 0.1736 m, so the azimuth blur grows
//! with range as in the real sensor), with speckle, a Rayleigh noise floor,
//! clutter and multipath ghosts, then resampled to the 1152x1152 cartesian
//! image RADIATE ships (radar at (576, 576), image-up forward, black beyond
//! 100 m).

use super::rng::Rng64;
use super::weather::RadarEffects;
use super::world::{Layout, Part, Surface, World};
use ecofusion_types::ObjectClass;
use ecofusion_types::calib::{RADAR_CENTRE_PX, RADAR_M_PER_PX, RADAR_SIZE_PX};
use std::sync::OnceLock;

/// Azimuth bins per revolution.
pub const AZIMUTHS: usize = 400;
/// Range bins (0.1736 m each, 100 m).
pub const RANGE_BINS: usize = 576;
const N: usize = RADAR_SIZE_PX as usize;
/// Edge sampling step, metres.
const SAMPLE_M: f64 = 0.12;

/// One rendered radar frame.
#[derive(Debug, Clone)]
pub struct RadarFrame {
    /// Gray8, 1152x1152.
    pub gray: Vec<u8>,
    /// Per actor: share of its radar-facing outline not shadowed by another
    /// object (1 for actors out of range).
    pub visible: Vec<f32>,
}

struct Sample {
    az: f64,
    range: f64,
    amp: f32,
    owner: Option<u32>,
    solid: bool,
}

/// Depth behind a radar-facing face from which an actor still returns energy,
/// metres: bumpers, wheel houses and the underbody edge sit just behind the
/// skin. A 77 GHz wave does not pass through a car body, so the far part of
/// its footprint stays dark.
const SKIN_DEPTH_M: f64 = 0.6;

/// A face of a footprint: its two corners.
type Edge = ([f64; 2], [f64; 2]);

/// The faces of a footprint (corners `c`, counter-clockwise) that face the
/// sensor at the origin, as corner pairs: the first `n` of the array, on the
/// stack (this runs for every part of every frame).
fn facing_edges(c: &[[f64; 2]; 4]) -> ([Edge; 4], usize) {
    let mut out = [([0.0; 2], [0.0; 2]); 4];
    let mut n = 0;
    for i in 0..4 {
        let (a, b) = (c[i], c[(i + 1) % 4]);
        // Corners are counter-clockwise: the outward normal is the edge turned clockwise.
        let normal = [b[1] - a[1], a[0] - b[0]];
        let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
        if normal[0] * -mid[0] + normal[1] * -mid[1] > 0.0 {
            out[n] = (a, b);
            n += 1;
        }
    }
    (out, n)
}

/// Distance from `q` to the segment `a`-`b`.
fn segment_distance(q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let t = if len2 > 0.0 { (((q[0] - a[0]) * d[0] + (q[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (q[0] - a[0] - t * d[0]).hypot(q[1] - a[1] - t * d[1])
}

fn radar_facing_samples(p: &Part, amp_of: impl Fn(f64) -> f32, out: &mut Vec<Sample>) {
    let c = p.corners();
    let solid = !matches!(p.surface, Surface::Person | Surface::Glass);
    let (edges, n_faces) = facing_edges(&c);
    let faces = &edges[..n_faces];
    // Actors (vehicles, people) also return from just behind their facing
    // skin; scenery only returns from its faces.
    if p.owner.is_some() {
        let (nu, nv) = ((p.half[0] / 0.35).ceil() as usize, (p.half[1] / 0.35).ceil() as usize);
        for i in 0..nu {
            for j in 0..nv {
                let fu = ((i as f64 + 0.5) / nu as f64) * 2.0 - 1.0;
                let fv = ((j as f64 + 0.5) / nv as f64) * 2.0 - 1.0;
                let (a, b) = (fu * p.half[0], fv * p.half[1]);
                let q = [p.centre[0] + a * p.axis[0] - b * p.axis[1], p.centre[1] + a * p.axis[1] + b * p.axis[0]];
                if !faces.iter().any(|&(e0, e1)| segment_distance(q, e0, e1) <= SKIN_DEPTH_M) {
                    continue;
                }
                let range = q[0].hypot(q[1]);
                out.push(Sample {
                    az: q[0].atan2(q[1]).rem_euclid(std::f64::consts::TAU),
                    range,
                    amp: 0.55 * amp_of(range),
                    owner: p.owner,
                    solid: false,
                });
            }
        }
    }
    for &(a, b) in faces {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let steps = (len / SAMPLE_M).ceil().max(1.0) as usize;
        for s in 0..=steps {
            let f = s as f64 / steps as f64;
            let q = [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])];
            let range = q[0].hypot(q[1]);
            out.push(Sample {
                az: q[0].atan2(q[1]).rem_euclid(std::f64::consts::TAU),
                range,
                amp: amp_of(range),
                owner: p.owner,
                solid,
            });
        }
    }
}

/// Gentle range dependence of the dB-scaled returns.
fn range_gain(r: f64) -> f32 {
    (25.0 / r.max(1.0)).powf(0.5).clamp(0.45, 1.6) as f32
}

/// Grey levels per dB: the CTS350-X's 8-bit FFT data is a fixed-point dB
/// value with one fractional bit (0.5 dB a level, Navtech's IASDK `FFT_8bit`),
/// which is what RADIATE's images hold.
pub const GREY_PER_DB: f64 = 2.0;
/// The CTS350-X's horizontal beamwidth (half power, Navtech's datasheet): 1.8°.
pub const BEAMWIDTH_DEG: f64 = 1.8;
/// Range spread of a return, bins (one σ).
const RANGE_SIGMA_BINS: f64 = 0.9;

/// First null of the main lobe, in half-power beamwidths off the bearing: 1.13
/// for a uniformly lit aperture (first null at λ/D, half-power width
/// 0.886·λ/D), a little more for the tapered apertures radar antennas use.
const FIRST_NULL_BEAMWIDTHS: f64 = 1.2;

/// Grey level a return of peak level `amp` leaves `offset_bins` azimuth bins
/// off its bearing. The image is in dB, so the antenna pattern subtracts: a
/// Gaussian main lobe with the half-power width [`BEAMWIDTH_DEG`] falls
/// 12.04·(θ/θ₃)² dB (3 dB at θ₃/2), out to its first null at
/// [`FIRST_NULL_BEAMWIDTHS`]·θ₃ (17 dB down); side lobes are left out, their
/// level not being in the public datasheet. A strong return therefore spreads
/// over about ±2.2° of azimuth, a weak one less, as the arcs in RADIATE's
/// frames do; until world model 3 the pattern multiplied the grey level,
/// which kept a return within about ±0.8° whatever its strength.
///
/// ```
/// use ecofusion_drivers::sim::radar::beam_level;
/// // Half the beamwidth off the bearing: 3 dB (6 grey levels) down.
/// assert!((beam_level(100.0, 1.0) - 94.0).abs() < 0.1);
/// // Past the first null (2.4 bins): nothing.
/// assert_eq!(beam_level(200.0, 2.5), 0.0);
/// assert_eq!(beam_level(10.0, 2.0), 0.0);
/// ```
pub fn beam_level(amp: f32, offset_bins: f64) -> f32 {
    let theta3_bins = BEAMWIDTH_DEG / (360.0 / AZIMUTHS as f64);
    let x = offset_bins / theta3_bins;
    if x.abs() > FIRST_NULL_BEAMWIDTHS {
        return 0.0;
    }
    let drop_db = 10.0 * std::f64::consts::LOG10_E * 4.0 * std::f64::consts::LN_2 * x * x;
    (amp as f64 - GREY_PER_DB * drop_db).max(0.0) as f32
}

/// Azimuth bins either side of its bearing a return can reach: the main
/// lobe's first null.
fn beam_reach_bins() -> i64 {
    (FIRST_NULL_BEAMWIDTHS * BEAMWIDTH_DEG / (360.0 / AZIMUTHS as f64)).ceil() as i64 + 1
}

struct PolarToCart {
    /// Per cartesian pixel: azimuth (fractional bins) and range (fractional bins), or negative range outside.
    map: Vec<(f32, f32)>,
}

fn polar_map() -> &'static PolarToCart {
    static MAP: OnceLock<PolarToCart> = OnceLock::new();
    MAP.get_or_init(|| {
        let mut map = Vec::with_capacity(N * N);
        for i in 0..N {
            for j in 0..N {
                let x = (j as f64 + 0.5 - RADAR_CENTRE_PX) * RADAR_M_PER_PX;
                let y = (RADAR_CENTRE_PX - (i as f64 + 0.5)) * RADAR_M_PER_PX;
                let r = x.hypot(y) / RADAR_M_PER_PX;
                let az = x.atan2(y).rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * AZIMUTHS as f64;
                map.push((az as f32, if r < RANGE_BINS as f64 - 1.0 { r as f32 } else { -1.0 }));
            }
        }
        PolarToCart { map }
    })
}

/// Renders one radar frame of `world` at time `t` (`parts` = `world.parts_at(t)`).
pub fn render_radar(world: &World, t: f64, parts: &[Part], fx: &RadarEffects, rng: &mut Rng64) -> RadarFrame {
    let mut samples = Vec::new();
    for p in parts {
        let rcs = p.rcs * fx.attenuation;
        radar_facing_samples(p, |r| rcs * range_gain(r), &mut samples);
    }
    // Shadowing: per azimuth bin, the nearest solid return and its owner.
    let mut nearest = vec![(f64::INFINITY, u32::MAX); AZIMUTHS];
    let az_bin = |az: f64| ((az / std::f64::consts::TAU * AZIMUTHS as f64) as usize).min(AZIMUTHS - 1);
    for s in &samples {
        if s.solid && s.range > 1.0 {
            let b = az_bin(s.az);
            if s.range < nearest[b].0 {
                nearest[b] = (s.range, s.owner.unwrap_or(u32::MAX - 1));
            }
        }
    }
    let mut seen = vec![(0u32, 0u32); world.actors.len()];
    let mut polar = vec![0f32; AZIMUTHS * RANGE_BINS];
    let reach = beam_reach_bins();
    let splat = |polar: &mut Vec<f32>, az: f64, range: f64, amp: f32| {
        let fa = az / std::f64::consts::TAU * AZIMUTHS as f64;
        let fr = range / RADAR_M_PER_PX;
        if fr >= RANGE_BINS as f64 - 1.0 {
            return;
        }
        let (a0, r0) = (fa.floor() as i64, fr.floor() as i64);
        for da in -reach..=reach {
            for dr in -2..=2i64 {
                let a = a0 + da;
                let r = r0 + dr;
                if r < 0 || r >= RANGE_BINS as i64 {
                    continue;
                }
                let er = (r as f64 + 0.5 - fr) / RANGE_SIGMA_BINS;
                let v = beam_level(amp * (-(er * er) / 2.0).exp() as f32, a as f64 + 0.5 - fa);
                let q = a.rem_euclid(AZIMUTHS as i64) as usize * RANGE_BINS + r as usize;
                if v > polar[q] {
                    polar[q] = v;
                }
            }
        }
    };
    for s in &samples {
        let b = az_bin(s.az);
        let (near, who) = nearest[b];
        let own = s.owner.unwrap_or(u32::MAX - 1);
        let shadowed = near < s.range - 0.6 && who != own;
        if let Some(o) = s.owner {
            seen[o as usize].1 += 1;
            if !shadowed {
                seen[o as usize].0 += 1;
            }
        }
        let amp = if shadowed { s.amp * 0.15 } else { s.amp };
        splat(&mut polar, s.az, s.range, amp);
    }
    // Multipath: vehicles mirrored in the nearer building wall, unshadowed.
    if fx.multipath > 0.0 {
        let ego = world.ego_position(t);
        let wall = match world.layout {
            Layout::City | Layout::Junction => Some(9.5),
            Layout::Suburban => Some(11.0),
            Layout::Motorway => Some(12.2),
            Layout::Rural => None,
        };
        if let Some(wall) = wall {
            for (i, a) in world.actors.iter().enumerate() {
                if !matches!(a.class, ObjectClass::Car | ObjectClass::Van | ObjectClass::Truck | ObjectClass::Bus) {
                    continue;
                }
                let (c, _, _) = world.actor_box(i, t);
                if c[0].hypot(c[1]) > 45.0 {
                    continue;
                }
                let wx = if c[0] + ego[0] >= 0.0 { wall - ego[0] } else { -wall - ego[0] };
                let gain = fx.multipath * (0.5 + 0.5 * rng.unit_f32());
                let mut ghost = Vec::new();
                for p in parts.iter().filter(|p| p.owner == Some(i as u32)) {
                    let mut g = *p;
                    g.centre[0] = 2.0 * wx - p.centre[0];
                    g.axis[0] = -p.axis[0];
                    let rcs = p.rcs * fx.attenuation * gain;
                    radar_facing_samples(&g, |r| rcs * range_gain(r), &mut ghost);
                }
                for s in ghost {
                    splat(&mut polar, s.az, s.range, s.amp);
                }
            }
        }
    }
    // Clutter blobs: small unannotated reflectors and side lobes.
    for _ in 0..fx.clutter_blobs {
        let az = rng.unit() * std::f64::consts::TAU;
        let range = 3.0 + 95.0 * rng.unit();
        let amp = (35.0 + 90.0 * rng.unit_f32()) * range_gain(range);
        splat(&mut polar, az, range, amp);
    }
    // Speckle on returns, noise floor (Rayleigh, brighter near the sensor), per-azimuth gain.
    let floor = fx.noise_floor;
    for a in 0..AZIMUTHS {
        let gain = 0.88 + 0.24 * rng.unit_f32();
        for r in 0..RANGE_BINS {
            let q = a * RANGE_BINS + r;
            let u = 1.0 - rng.unit_f32();
            let rayleigh = (-(4.0 / std::f32::consts::PI) * u.ln()).sqrt();
            let near = 1.0 + 2.5 * (-(r as f32) / 25.0).exp();
            let speck = 1.0 + fx.speckle * (rng.unit_f32() - 0.5) * 2.0;
            let mut v = polar[q] * speck.max(0.0) + floor * near * rayleigh;
            if r < 5 {
                v += 140.0 * (1.0 - r as f32 / 5.0); // the ego vehicle's own reflection
            }
            polar[q] = v * gain;
        }
    }
    // Polar to cartesian (bilinear).
    let map = polar_map();
    let mut gray = vec![0u8; N * N];
    for (px, &(fa, fr)) in gray.iter_mut().zip(&map.map) {
        if fr < 0.0 {
            continue;
        }
        let (a0, r0) = (fa.floor(), fr.floor());
        let (ta, tr) = (fa - a0, fr - r0);
        let a0 = a0 as usize % AZIMUTHS;
        let a1 = (a0 + 1) % AZIMUTHS;
        let r0 = r0 as usize;
        let r1 = (r0 + 1).min(RANGE_BINS - 1);
        let v = (polar[a0 * RANGE_BINS + r0] * (1.0 - tr) + polar[a0 * RANGE_BINS + r1] * tr) * (1.0 - ta)
            + (polar[a1 * RANGE_BINS + r0] * (1.0 - tr) + polar[a1 * RANGE_BINS + r1] * tr) * ta;
        *px = v.clamp(0.0, 255.0) as u8;
    }
    let visible = seen.iter().map(|&(v, n)| if n == 0 { 1.0 } else { v as f32 / n as f32 }).collect();
    RadarFrame { gray, visible }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::Surface;

    fn car_ahead(range: f64) -> Part {
        Part {
            owner: Some(0),
            centre: [0.0, range],
            axis: [0.0, 1.0],
            half: [2.3, 0.9],
            z: [0.0, 1.5],
            color: [0.5; 3],
            surface: Surface::Body,
            reflectivity: 80.0,
            rcs: 120.0,
        }
    }

    #[test]
    fn a_car_returns_from_its_facing_skin_not_its_far_half() {
        let mut out = Vec::new();
        radar_facing_samples(&car_ahead(20.0), |_| 1.0, &mut out);
        // The rear face (17.7 m) faces the sensor; nothing comes from beyond
        // the skin depth behind it.
        assert!(out.iter().any(|s| (s.range - 17.7).abs() < 0.05), "no return from the facing face");
        let deepest = out.iter().map(|s| s.range).fold(0.0, f64::max);
        assert!(deepest <= 17.7 + SKIN_DEPTH_M + 0.2, "a return from {deepest:.2} m, inside the car body");
        assert!(out.iter().any(|s| !s.solid && s.range > 17.8), "no scatterer just behind the skin");
    }

    #[test]
    fn only_the_faces_towards_the_sensor_face_it() {
        let c = car_ahead(20.0).corners();
        assert_eq!(facing_edges(&c).1, 1, "straight ahead, only the rear face is seen");
        let side = Part { centre: [3.0, 20.0], ..car_ahead(20.0) };
        assert_eq!(facing_edges(&side.corners()).1, 2, "ahead and to the side: rear and one flank");
        assert!((segment_distance([0.0, 0.0], [1.0, -1.0], [1.0, 1.0]) - 1.0).abs() < 1e-12);
        assert!((segment_distance([3.0, 0.0], [0.0, 0.0], [1.0, 0.0]) - 2.0).abs() < 1e-12);
    }
}
