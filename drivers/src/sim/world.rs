//! The world: a straight road whose layout fits the scene kind, the ego
//! vehicle driving along it, traffic of all eight classes, and static scenery.
//!
//! World frame: metres, `x` right, `y` along the road (the ego's heading),
//! `z` up with the road surface at [`GROUND_Z_M`] relative to the radar. The
//! ego never turns, so the radar frame at time `t` is the world frame shifted
//! by the ego position.

use super::rng::Rng64;
use ecofusion_types::calib::GROUND_Z_M;
use ecofusion_types::{ObjectClass, SceneKind};

/// Road layouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Two lanes, parked cars, sidewalks with pedestrians and groups, buildings.
    City,
    /// A city road with a crossing road and crossing traffic.
    Junction,
    /// Three lanes each way, fast, guard rails.
    Motorway,
    /// Two narrow lanes, sparse traffic, bicycles, trees.
    Rural,
    /// Two lanes, houses, some parked cars, pedestrians and cyclists.
    Suburban,
}

impl Layout {
    /// The layout a scene kind is simulated on.
    pub const fn for_scene(kind: SceneKind) -> Layout {
        match kind {
            SceneKind::City | SceneKind::Night => Layout::City,
            SceneKind::Junction => Layout::Junction,
            SceneKind::Motorway | SceneKind::Rain => Layout::Motorway,
            SceneKind::Rural => Layout::Rural,
            SceneKind::Fog | SceneKind::Snow => Layout::Suburban,
        }
    }

    /// Ego speed, m/s.
    pub const fn ego_speed(self) -> f64 {
        match self {
            Layout::City => 8.0,
            Layout::Junction => 5.0,
            Layout::Motorway => 27.0,
            Layout::Rural => 14.0,
            Layout::Suburban => 9.0,
        }
    }
}

/// What a part looks like to each sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    /// Painted vehicle body.
    Body,
    /// Glass (windows, cabin).
    Glass,
    /// Clothing and skin.
    Person,
    /// Building facade.
    Facade,
    /// Tree or hedge.
    Foliage,
    /// Guard rail, pole or sign (metal).
    Metal,
}

/// One cuboid of the world at one instant, in the radar frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    /// Index of the owning actor in [`World::actors`], `None` for scenery.
    pub owner: Option<u32>,
    /// Footprint centre, metres.
    pub centre: [f64; 2],
    /// Heading: unit vector of the length axis, `(cos φ, sin φ)`.
    pub axis: [f64; 2],
    /// Half length (along `axis`) and half width, metres.
    pub half: [f64; 2],
    /// Bottom and top, radar-frame z, metres.
    pub z: [f64; 2],
    /// Base colour (linear 0..1).
    pub color: [f32; 3],
    /// Material.
    pub surface: Surface,
    /// Lidar reflectivity (0..255 intensity at short range).
    pub reflectivity: f32,
    /// Radar return strength (grey levels at 25 m).
    pub rcs: f32,
}

impl Part {
    /// Footprint corners (metres, radar frame), counter-clockwise.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let [ax, ay] = self.axis;
        let (l, w) = (self.half[0], self.half[1]);
        let (c0, c1) = (self.centre[0], self.centre[1]);
        [[l, w], [-l, w], [-l, -w], [l, -w]].map(|[a, b]| [c0 + a * ax - b * ay, c1 + a * ay + b * ax])
    }

    /// The eight corners (footprint at the bottom, then at the top).
    pub fn cuboid(&self) -> [[f64; 3]; 8] {
        let c = self.corners();
        let mut out = [[0.0; 3]; 8];
        for i in 0..4 {
            out[i] = [c[i][0], c[i][1], self.z[0]];
            out[i + 4] = [c[i][0], c[i][1], self.z[1]];
        }
        out
    }

    /// Ray intersection: the entry distance `t` (in units of `d`) and the
    /// face hit (0/1: ±length axis, 2/3: ±width axis, 4: top, 5: bottom).
    pub fn intersect(&self, o: [f64; 3], d: [f64; 3]) -> Option<(f64, u8)> {
        let [ax, ay] = self.axis;
        let (px, py) = (o[0] - self.centre[0], o[1] - self.centre[1]);
        // Into the part frame: u along the axis, v across.
        let ou = [px * ax + py * ay, -px * ay + py * ax, o[2]];
        let du = [d[0] * ax + d[1] * ay, -d[0] * ay + d[1] * ax, d[2]];
        let lo = [-self.half[0], -self.half[1], self.z[0]];
        let hi = [self.half[0], self.half[1], self.z[1]];
        let (mut tmin, mut tmax) = (f64::NEG_INFINITY, f64::INFINITY);
        let mut face = 0u8;
        for k in 0..3 {
            if du[k].abs() < 1e-12 {
                if ou[k] < lo[k] || ou[k] > hi[k] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / du[k];
            let (mut t0, mut t1) = ((lo[k] - ou[k]) * inv, (hi[k] - ou[k]) * inv);
            // Entering through the low face means the ray runs towards +k.
            let mut f = 2 * k as u8 + 1;
            if t0 > t1 {
                std::mem::swap(&mut t0, &mut t1);
                f = 2 * k as u8;
            }
            if t0 > tmin {
                tmin = t0;
                face = f;
            }
            tmax = tmax.min(t1);
            if tmin > tmax {
                return None;
            }
        }
        if tmin <= 1e-9 {
            return None;
        }
        Some((tmin, face))
    }
}

/// An object that is annotated: one of the eight classes.
#[derive(Debug, Clone, PartialEq)]
pub struct Actor {
    /// RADIATE object id (1-based).
    pub id: u32,
    /// Class.
    pub class: ObjectClass,
    /// Length (along the heading) and width, metres.
    pub size: [f64; 2],
    /// Position at t = 0, world frame.
    pub start: [f64; 2],
    /// Heading angle φ (radians, from world +x, counter-clockwise).
    pub heading: f64,
    /// Speed along the heading, m/s.
    pub speed: f64,
    /// Main colour.
    pub color: [f32; 3],
    /// Parts in the actor frame: (u offset, v offset, half length, half width,
    /// bottom, top as fractions of the class height, surface, colour).
    pub parts: Vec<LocalPart>,
}

/// A part of an actor in the actor's own frame (metres, relative to the footprint centre).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalPart {
    /// Offset along the length axis and across it.
    pub offset: [f64; 2],
    /// Half length and half width.
    pub half: [f64; 2],
    /// Bottom and top above the ground, metres.
    pub z: [f64; 2],
    /// Surface.
    pub surface: Surface,
    /// Colour.
    pub color: [f32; 3],
}

impl Actor {
    /// Footprint centre at world time `t`.
    pub fn position(&self, t: f64) -> [f64; 2] {
        let (s, c) = self.heading.sin_cos();
        [self.start[0] + c * self.speed * t, self.start[1] + s * self.speed * t]
    }
}

/// Static scenery (not annotated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scenery {
    /// Footprint centre, world frame.
    pub centre: [f64; 2],
    /// Half extents along world x and y.
    pub half: [f64; 2],
    /// Height above the ground.
    pub height: f64,
    /// Surface.
    pub surface: Surface,
    /// Colour.
    pub color: [f32; 3],
}

/// Road cross-section and markings.
#[derive(Debug, Clone, PartialEq)]
pub struct Road {
    /// Paved carriageway |x| at most this (world x).
    pub half_width: f64,
    /// World x of lane separators (dashed lines).
    pub dashed: Vec<f64>,
    /// World x of solid lines.
    pub solid: Vec<f64>,
    /// Sidewalk between these |x| (None: verge / grass).
    pub sidewalk: Option<[f64; 2]>,
    /// Crossing road: world y range of its carriageway.
    pub crossing: Option<[f64; 2]>,
    /// Street lamps every this many metres along both sides (0: none), at |x| = `lamp_x`.
    pub lamp_spacing: f64,
    /// |x| of the lamps.
    pub lamp_x: f64,
}

/// `x` modulo `m` in `[0, m)` (cheaper than `rem_euclid`'s fmod).
#[inline]
pub fn wrap(x: f64, m: f64) -> f64 {
    x - floor_i64(x / m) as f64 * m
}

/// `floor` as an integer without a libm call (the baseline x86-64 target has
/// no rounding instruction). Exact for |x| < 2⁶³.
#[inline]
pub fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x { i - 1 } else { i }
}

/// What the ground looks like at a world point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ground {
    /// Asphalt.
    Asphalt,
    /// Lane paint.
    Paint,
    /// Sidewalk paving.
    Sidewalk,
    /// Grass or verge.
    Grass,
}

impl Road {
    /// The ground material at world `(x, y)`.
    pub fn ground(&self, x: f64, y: f64) -> Ground {
        let ax = x.abs();
        let on_crossing = self.crossing.is_some_and(|[a, b]| y >= a && y <= b);
        if ax <= self.half_width || on_crossing {
            if on_crossing {
                // Crossing-road centre line and the stop lines.
                let [a, b] = self.crossing.unwrap_or([0.0, 0.0]);
                let mid = 0.5 * (a + b);
                if ax > self.half_width && (y - mid).abs() < 0.08 && wrap(x, 9.0) < 3.0 {
                    return Ground::Paint;
                }
                return Ground::Asphalt;
            }
            for &s in &self.solid {
                if (x - s).abs() < 0.09 {
                    return Ground::Paint;
                }
            }
            for &s in &self.dashed {
                if (x - s).abs() < 0.08 && wrap(y, 9.0) < 3.0 {
                    return Ground::Paint;
                }
            }
            return Ground::Asphalt;
        }
        match self.sidewalk {
            Some([a, b]) if ax >= a && ax <= b => Ground::Sidewalk,
            _ => Ground::Grass,
        }
    }
}

/// The whole world of one sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// Layout.
    pub layout: Layout,
    /// Ego lane centre, world x.
    pub ego_x: f64,
    /// Ego speed, m/s.
    pub ego_speed: f64,
    /// Annotated objects.
    pub actors: Vec<Actor>,
    /// Scenery.
    pub scenery: Vec<Scenery>,
    /// Road.
    pub road: Road,
}

/// The ego vehicle's footprint relative to the radar (x range, y range), metres.
pub const EGO_FOOTPRINT: [[f64; 2]; 2] = [[-0.95, 0.95], [-3.2, 1.4]];

/// Typical sizes (length, width) and their spread, per class.
fn class_size(class: ObjectClass, rng: &mut Rng64) -> [f64; 2] {
    let (l, w, dl, dw) = match class {
        ObjectClass::Car => (4.4, 1.8, 0.35, 0.08),
        ObjectClass::Van => (5.3, 2.0, 0.3, 0.06),
        ObjectClass::Truck => (8.5, 2.5, 1.5, 0.05),
        ObjectClass::Bus => (11.5, 2.55, 0.8, 0.03),
        ObjectClass::Motorbike => (2.1, 0.8, 0.15, 0.05),
        ObjectClass::Bicycle => (1.8, 0.6, 0.1, 0.05),
        ObjectClass::Pedestrian => (0.5, 0.55, 0.05, 0.05),
        ObjectClass::GroupOfPedestrians => (2.2, 1.5, 0.5, 0.3),
    };
    [l + dl * rng.symmetric(), w + dw * rng.symmetric()]
}

const CAR_PAINTS: [[f32; 3]; 7] = [
    [0.55, 0.06, 0.05],
    [0.06, 0.12, 0.45],
    [0.62, 0.63, 0.65],
    [0.05, 0.05, 0.06],
    [0.85, 0.85, 0.83],
    [0.25, 0.27, 0.3],
    [0.1, 0.3, 0.15],
];
const CLOTHES: [[f32; 3]; 6] =
    [[0.08, 0.08, 0.1], [0.15, 0.2, 0.45], [0.5, 0.1, 0.1], [0.35, 0.3, 0.25], [0.7, 0.6, 0.2], [0.2, 0.35, 0.2]];
const GLASS: [f32; 3] = [0.08, 0.1, 0.13];
const TYRE: [f32; 3] = [0.03, 0.03, 0.03];
const SKIN: [f32; 3] = [0.75, 0.55, 0.42];

fn person_parts(offset: [f64; 2], height: f64, clothes: [f32; 3]) -> [LocalPart; 2] {
    let h = height;
    [
        LocalPart { offset, half: [0.14, 0.24], z: [0.0, 0.84 * h], surface: Surface::Person, color: clothes },
        LocalPart { offset, half: [0.1, 0.1], z: [0.84 * h, h], surface: Surface::Person, color: SKIN },
    ]
}

/// The cuboids an actor is drawn with (inside its class box: length, width, class height).
fn actor_parts(class: ObjectClass, size: [f64; 2], color: [f32; 3], rng: &mut Rng64) -> Vec<LocalPart> {
    let h = class.height_m() as f64;
    let (hl, hw) = (size[0] / 2.0, size[1] / 2.0);
    let p =
        |offset: [f64; 2], half: [f64; 2], z: [f64; 2], surface, color| LocalPart { offset, half, z, surface, color };
    match class {
        ObjectClass::Car | ObjectClass::Van => {
            let body_top = if class == ObjectClass::Car { 0.55 * h } else { 0.6 * h };
            let cabin_len = if class == ObjectClass::Car { 0.55 } else { 0.8 };
            vec![
                p([0.0, 0.0], [hl, hw], [0.12, body_top], Surface::Body, color),
                p([hl * 0.7, 0.0], [hl * 0.12, hw * 0.95], [0.0, 0.12], Surface::Body, TYRE),
                p([-hl * 0.7, 0.0], [hl * 0.12, hw * 0.95], [0.0, 0.12], Surface::Body, TYRE),
                p(
                    [-hl * (1.0 - cabin_len) * 0.4, 0.0],
                    [hl * cabin_len, hw * 0.92],
                    [body_top, h],
                    Surface::Glass,
                    GLASS,
                ),
            ]
        }
        ObjectClass::Truck => {
            let cab = 2.2f64.min(size[0] * 0.3);
            let cab_color = color;
            let cargo = [0.7, 0.7, 0.72];
            vec![
                p([hl - cab / 2.0, 0.0], [cab / 2.0, hw * 0.96], [0.35, h * 0.92], Surface::Body, cab_color),
                p([hl - cab * 0.15, 0.0], [cab * 0.15, hw * 0.9], [h * 0.5, h * 0.85], Surface::Glass, GLASS),
                p([-cab / 2.0, 0.0], [hl - cab / 2.0, hw], [0.35, h], Surface::Body, cargo),
                p([0.0, 0.0], [hl * 0.95, hw * 0.9], [0.0, 0.35], Surface::Body, TYRE),
            ]
        }
        ObjectClass::Bus => vec![
            p([0.0, 0.0], [hl, hw], [0.3, h * 0.55], Surface::Body, color),
            p([0.0, 0.0], [hl * 0.98, hw * 0.98], [h * 0.55, h * 0.88], Surface::Glass, GLASS),
            p([0.0, 0.0], [hl, hw], [h * 0.88, h], Surface::Body, color),
            p([0.0, 0.0], [hl * 0.9, hw * 0.9], [0.0, 0.3], Surface::Body, TYRE),
        ],
        ObjectClass::Motorbike | ObjectClass::Bicycle => {
            let rider = CLOTHES[rng.below(CLOTHES.len())];
            let frame_top = if class == ObjectClass::Motorbike { 0.75 } else { 0.6 };
            let frame_w = if class == ObjectClass::Motorbike { hw * 0.6 } else { hw * 0.15 };
            // The handlebar (with a motorbike's mirrors) spans the class width, as
            // on a real bicycle or motorbike: the annotated footprint is what the
            // camera sees from behind, not only the frame and the rider.
            let bar_z = if class == ObjectClass::Motorbike { [0.66 * h, 0.72 * h] } else { [0.62 * h, 0.67 * h] };
            vec![
                p([0.0, 0.0], [hl, frame_w], [0.0, frame_top], Surface::Metal, color),
                p([hl * 0.55, 0.0], [0.04, hw], bar_z, Surface::Metal, [0.1, 0.1, 0.1]),
                p([-hl * 0.15, 0.0], [0.2, hw * 0.7], [frame_top, h * 0.88], Surface::Person, rider),
                p([-hl * 0.1, 0.0], [0.11, 0.11], [h * 0.88, h], Surface::Person, [0.15, 0.15, 0.15]),
            ]
        }
        ObjectClass::Pedestrian => person_parts([0.0, 0.0], h * (0.92 + 0.08 * rng.unit()), color).to_vec(),
        ObjectClass::GroupOfPedestrians => {
            let n = 2 + rng.below(3);
            let mut parts = Vec::new();
            for k in 0..n {
                let fu = (k as f64 + 0.5) / n as f64 * 2.0 - 1.0;
                let off = [fu * (hl - 0.25), (hw - 0.3) * rng.symmetric()];
                let clothes = CLOTHES[rng.below(CLOTHES.len())];
                parts.extend(person_parts(off, h * (0.88 + 0.12 * rng.unit()), clothes));
            }
            parts
        }
    }
}

/// The footprint that bounds `parts` (length, width), with the parts moved so
/// that it is centred on the actor's position.
///
/// ```
/// # use ecofusion_drivers::sim::world::{tight_footprint, LocalPart, Surface};
/// let part = |u: f64| LocalPart { offset: [u, 0.3], half: [0.1, 0.2], z: [0.0, 1.0], surface: Surface::Person, color: [0.5; 3] };
/// let mut parts = vec![part(-0.5), part(1.5)];
/// let size = tight_footprint(&mut parts);
/// assert!((size[0] - 2.2).abs() < 1e-9 && (size[1] - 0.4).abs() < 1e-9);
/// assert!((parts[0].offset[0] + 1.0).abs() < 1e-9 && parts[0].offset[1].abs() < 1e-9);
/// ```
pub fn tight_footprint(parts: &mut [LocalPart]) -> [f64; 2] {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for q in parts.iter() {
        for a in 0..2 {
            lo[a] = lo[a].min(q.offset[a] - q.half[a]);
            hi[a] = hi[a].max(q.offset[a] + q.half[a]);
        }
    }
    if !(lo[0] <= hi[0] && lo[1] <= hi[1]) {
        return [0.0, 0.0];
    }
    let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    for q in parts.iter_mut() {
        q.offset = [q.offset[0] - mid[0], q.offset[1] - mid[1]];
    }
    [hi[0] - lo[0], hi[1] - lo[1]]
}

fn class_color(class: ObjectClass, rng: &mut Rng64) -> [f32; 3] {
    match class {
        ObjectClass::Car => CAR_PAINTS[rng.below(CAR_PAINTS.len())],
        ObjectClass::Van => [[0.88, 0.88, 0.86], [0.85, 0.8, 0.55], [0.3, 0.35, 0.5]][rng.below(3)],
        ObjectClass::Truck => [[0.85, 0.45, 0.08], [0.7, 0.1, 0.08], [0.15, 0.3, 0.6]][rng.below(3)],
        ObjectClass::Bus => [[0.75, 0.08, 0.06], [0.1, 0.45, 0.25], [0.9, 0.75, 0.1]][rng.below(3)],
        ObjectClass::Motorbike => [[0.1, 0.1, 0.1], [0.6, 0.05, 0.05]][rng.below(2)],
        ObjectClass::Bicycle => [[0.2, 0.5, 0.7], [0.7, 0.7, 0.1], [0.1, 0.1, 0.1]][rng.below(3)],
        ObjectClass::Pedestrian | ObjectClass::GroupOfPedestrians => CLOTHES[rng.below(CLOTHES.len())],
    }
}

/// Lidar reflectivity of a surface.
pub fn reflectivity(surface: Surface) -> f32 {
    match surface {
        Surface::Body => 70.0,
        Surface::Glass => 12.0,
        Surface::Person => 25.0,
        Surface::Facade => 40.0,
        Surface::Foliage => 30.0,
        Surface::Metal => 90.0,
    }
}

/// Radar return strength of an actor's class at 25 m (grey levels).
pub fn class_rcs(class: ObjectClass) -> f32 {
    match class {
        ObjectClass::Car => 150.0,
        ObjectClass::Van => 175.0,
        ObjectClass::Truck => 215.0,
        ObjectClass::Bus => 215.0,
        ObjectClass::Motorbike => 110.0,
        ObjectClass::Bicycle => 75.0,
        ObjectClass::Pedestrian => 60.0,
        ObjectClass::GroupOfPedestrians => 85.0,
    }
}

fn surface_rcs(surface: Surface) -> f32 {
    match surface {
        Surface::Facade => 95.0,
        Surface::Metal => 120.0,
        Surface::Foliage => 45.0,
        _ => 60.0,
    }
}

/// A lane: world x of its centre, direction (+1 forward, -1 oncoming), speed.
struct Lane {
    x: f64,
    dir: f64,
    speed: f64,
    classes: &'static [(ObjectClass, f64)],
    /// Mean gap between vehicles, metres.
    gap: f64,
}

const MOTORWAY_MIX: &[(ObjectClass, f64)] = &[
    (ObjectClass::Car, 0.6),
    (ObjectClass::Van, 0.15),
    (ObjectClass::Truck, 0.14),
    (ObjectClass::Bus, 0.05),
    (ObjectClass::Motorbike, 0.06),
];
const CITY_MIX: &[(ObjectClass, f64)] = &[
    (ObjectClass::Car, 0.55),
    (ObjectClass::Van, 0.12),
    (ObjectClass::Bus, 0.1),
    (ObjectClass::Truck, 0.06),
    (ObjectClass::Motorbike, 0.09),
    (ObjectClass::Bicycle, 0.08),
];
const RURAL_MIX: &[(ObjectClass, f64)] = &[
    (ObjectClass::Car, 0.6),
    (ObjectClass::Van, 0.15),
    (ObjectClass::Truck, 0.12),
    (ObjectClass::Motorbike, 0.08),
    (ObjectClass::Bus, 0.05),
];
const PARKED_MIX: &[(ObjectClass, f64)] = &[(ObjectClass::Car, 0.8), (ObjectClass::Van, 0.2)];
const WALKER_MIX: &[(ObjectClass, f64)] = &[(ObjectClass::Pedestrian, 0.68), (ObjectClass::GroupOfPedestrians, 0.32)];
const CYCLE_MIX: &[(ObjectClass, f64)] = &[(ObjectClass::Bicycle, 0.8), (ObjectClass::Motorbike, 0.2)];

fn pick(mix: &[(ObjectClass, f64)], rng: &mut Rng64) -> ObjectClass {
    let total: f64 = mix.iter().map(|m| m.1).sum();
    let mut u = rng.unit() * total;
    for &(c, w) in mix {
        if u < w {
            return c;
        }
        u -= w;
    }
    mix[mix.len() - 1].0
}

/// Oriented-rectangle overlap (separating axes), with a margin in metres.
fn rects_overlap(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4], margin: f64) -> bool {
    for poly in [a, b] {
        for i in 0..4 {
            let p = poly[i];
            let q = poly[(i + 1) % 4];
            let n = [q[1] - p[1], p[0] - q[0]];
            let len = (n[0] * n[0] + n[1] * n[1]).sqrt().max(1e-12);
            let n = [n[0] / len, n[1] / len];
            let proj = |r: &[[f64; 2]; 4]| {
                r.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), c| {
                    let d = c[0] * n[0] + c[1] * n[1];
                    (lo.min(d), hi.max(d))
                })
            };
            let (a0, a1) = proj(a);
            let (b0, b1) = proj(b);
            if a1 + margin < b0 || b1 + margin < a0 {
                return false;
            }
        }
    }
    true
}

fn footprint(centre: [f64; 2], heading: f64, size: [f64; 2]) -> [[f64; 2]; 4] {
    let (s, c) = heading.sin_cos();
    let (l, w) = (size[0] / 2.0, size[1] / 2.0);
    [[l, w], [-l, w], [-l, -w], [l, -w]].map(|[a, b]| [centre[0] + a * c - b * s, centre[1] + a * s + b * c])
}

impl World {
    /// Builds the world of a sequence `seconds` long from the layout and a seed.
    pub fn generate(layout: Layout, seconds: f64, rng: &mut Rng64) -> World {
        let ego_speed = layout.ego_speed();
        let travel = ego_speed * seconds;
        // Everything that may come within ~110 m of the ego during the sequence.
        let y_lo = -70.0;
        let y_hi = travel + 120.0;
        let mut w = World {
            layout,
            ego_x: 0.0,
            ego_speed,
            actors: Vec::new(),
            scenery: Vec::new(),
            road: Road {
                half_width: 3.5,
                dashed: vec![],
                solid: vec![],
                sidewalk: None,
                crossing: None,
                lamp_spacing: 0.0,
                lamp_x: 0.0,
            },
        };
        let mut lanes: Vec<Lane> = Vec::new();
        let mut walkers = 0.0; // pedestrians per metre of sidewalk, each side
        let mut parked = 0.0; // parked vehicles per metre, each side
        let mut cyclists = 0.0; // cyclists per metre, on the kerb side
        let mut buildings = None; // (inner |x|, height range)
        match layout {
            Layout::Motorway => {
                let lw = 3.6;
                w.road = Road {
                    half_width: 11.5,
                    dashed: vec![4.1, 7.7, -4.1, -7.7],
                    solid: vec![0.5, -0.5, 11.3, -11.3],
                    ..w.road
                };
                w.ego_x = 0.5 + lw * 1.5;
                for (k, &speed) in [31.0, 27.0, 23.0].iter().enumerate() {
                    let x = 0.5 + lw * (k as f64 + 0.5);
                    let s = if (x - w.ego_x).abs() < 0.1 { ego_speed } else { speed };
                    lanes.push(Lane { x, dir: 1.0, speed: s, classes: MOTORWAY_MIX, gap: 55.0 });
                    lanes.push(Lane { x: -x, dir: -1.0, speed: speed + 2.0, classes: MOTORWAY_MIX, gap: 70.0 });
                }
                // Guard rails: median and both edges.
                let mut y = y_lo;
                while y < y_hi {
                    for x in [0.0, 12.2, -12.2] {
                        w.scenery.push(Scenery {
                            centre: [x, y + 10.0],
                            half: [0.15, 9.8],
                            height: 0.8,
                            surface: Surface::Metal,
                            color: [0.55, 0.56, 0.58],
                        });
                    }
                    y += 20.0;
                }
                // Trees far off the road.
                let mut y = y_lo;
                while y < y_hi {
                    y += 15.0 + 25.0 * rng.unit();
                    let side = if rng.unit() < 0.5 { -1.0 } else { 1.0 };
                    let x = side * (16.0 + 15.0 * rng.unit());
                    let r = 1.0 + rng.unit();
                    w.scenery.push(Scenery {
                        centre: [x, y],
                        half: [r, r],
                        height: 5.0 + 5.0 * rng.unit(),
                        surface: Surface::Foliage,
                        color: [0.1, 0.28, 0.1],
                    });
                }
            }
            Layout::City | Layout::Junction => {
                w.road = Road {
                    half_width: 5.5,
                    dashed: vec![0.0],
                    solid: vec![3.5, -3.5],
                    sidewalk: Some([5.5, 9.0]),
                    lamp_spacing: 25.0,
                    lamp_x: 8.5,
                    ..w.road
                };
                w.ego_x = 1.75;
                let (speed, gap) = if layout == Layout::City { (8.0, 22.0) } else { (5.0, 18.0) };
                lanes.push(Lane { x: 1.75, dir: 1.0, speed: ego_speed.min(speed), classes: CITY_MIX, gap });
                lanes.push(Lane { x: -1.75, dir: -1.0, speed: 9.0, classes: CITY_MIX, gap: gap * 1.2 });
                walkers = 0.09;
                parked = 0.07;
                buildings = Some((9.5, [6.0, 18.0]));
                if layout == Layout::Junction {
                    let yc = travel * 0.5 + 22.0 + 6.0 * rng.unit();
                    w.road.crossing = Some([yc - 5.5, yc + 5.5]);
                }
            }
            Layout::Rural => {
                w.road = Road { half_width: 3.4, dashed: vec![0.0], solid: vec![3.2, -3.2], ..w.road };
                w.ego_x = 1.6;
                lanes.push(Lane { x: 1.6, dir: 1.0, speed: ego_speed, classes: RURAL_MIX, gap: 80.0 });
                lanes.push(Lane { x: -1.6, dir: -1.0, speed: 16.0, classes: RURAL_MIX, gap: 70.0 });
                cyclists = 0.02;
                walkers = 0.008;
                // Trees and hedges.
                let mut y = y_lo;
                while y < y_hi {
                    y += 6.0 + 14.0 * rng.unit();
                    let side = if rng.unit() < 0.5 { -1.0 } else { 1.0 };
                    let x = side * (6.5 + 14.0 * rng.unit());
                    let r = 0.8 + 1.2 * rng.unit();
                    w.scenery.push(Scenery {
                        centre: [x, y],
                        half: [r, r],
                        height: 4.0 + 6.0 * rng.unit(),
                        surface: Surface::Foliage,
                        color: [0.08 + 0.05 * rng.unit() as f32, 0.25 + 0.1 * rng.unit() as f32, 0.08],
                    });
                }
            }
            Layout::Suburban => {
                w.road = Road {
                    half_width: 5.0,
                    dashed: vec![0.0],
                    solid: vec![3.5, -3.5],
                    sidewalk: Some([5.0, 8.0]),
                    ..w.road
                };
                w.ego_x = 1.75;
                lanes.push(Lane { x: 1.75, dir: 1.0, speed: ego_speed, classes: CITY_MIX, gap: 30.0 });
                lanes.push(Lane { x: -1.75, dir: -1.0, speed: 11.0, classes: CITY_MIX, gap: 32.0 });
                walkers = 0.05;
                parked = 0.03;
                cyclists = 0.015;
                buildings = Some((11.0, [5.0, 8.0]));
            }
        }

        // Buildings on both sides.
        if let Some((inner, [h0, h1])) = buildings {
            for side in [-1.0, 1.0] {
                let mut y = y_lo;
                while y < y_hi {
                    let len = 8.0 + 17.0 * rng.unit();
                    let depth = 8.0 + 6.0 * rng.unit();
                    let cy = y + len / 2.0;
                    let blocked =
                        w.road.crossing.is_some_and(|[a, b]| cy + len / 2.0 > a - 3.0 && cy - len / 2.0 < b + 3.0);
                    if !blocked {
                        let shade = 0.35 + 0.35 * rng.unit() as f32;
                        w.scenery.push(Scenery {
                            centre: [side * (inner + depth / 2.0), cy],
                            half: [depth / 2.0, len / 2.0],
                            height: h0 + (h1 - h0) * rng.unit(),
                            surface: Surface::Facade,
                            color: [shade, shade * 0.92, shade * 0.85],
                        });
                    }
                    y += len + 2.0 + 5.0 * rng.unit();
                }
            }
            // Poles and signs at the kerb: small strong radar reflectors.
            let mut y = y_lo;
            while y < y_hi {
                y += 12.0 + 20.0 * rng.unit();
                let side = if rng.unit() < 0.5 { -1.0 } else { 1.0 };
                let x = side * (w.road.half_width + 0.4);
                if w.road.crossing.is_some_and(|[a, b]| y > a - 1.0 && y < b + 1.0) {
                    continue;
                }
                w.scenery.push(Scenery {
                    centre: [x, y],
                    half: [0.12, 0.12],
                    height: 3.5,
                    surface: Surface::Metal,
                    color: [0.3, 0.3, 0.32],
                });
            }
        }

        let mut next_id = 1u32;
        let mut add =
            |w: &mut World, class: ObjectClass, start: [f64; 2], heading: f64, speed: f64, rng: &mut Rng64| {
                let size = class_size(class, rng);
                let color = class_color(class, rng);
                let candidate = Actor { id: 0, class, size, start, heading, speed, color, parts: Vec::new() };
                if w.conflicts(&candidate, seconds) {
                    return false;
                }
                let mut parts = actor_parts(class, size, color, rng);
                // A group's annotation bounds its members, as an annotator boxes
                // the people; the drawn footprint only placed them.
                let size = if class == ObjectClass::GroupOfPedestrians { tight_footprint(&mut parts) } else { size };
                w.actors.push(Actor { id: next_id, parts, size, ..candidate });
                next_id += 1;
                true
            };

        // Moving traffic.
        for lane in &lanes {
            let heading = if lane.dir > 0.0 { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 };
            // Oncoming traffic starts further ahead so it stays in range longer.
            let (lo, hi) = if lane.dir > 0.0 { (y_lo, y_hi) } else { (y_lo, y_hi + lane.speed * seconds) };
            let mut y = lo + lane.gap * rng.unit();
            while y < hi {
                let class = pick(lane.classes, rng);
                let x = lane.x + 0.25 * rng.symmetric();
                add(&mut w, class, [x, y], heading, lane.speed, rng);
                y += lane.gap * (0.4 + 1.2 * rng.unit()) + 6.0;
            }
        }
        // Crossing traffic at a junction.
        if let Some([a, b]) = w.road.crossing {
            let yc = 0.5 * (a + b);
            for (dir, y) in [(1.0, yc - 2.0), (-1.0, yc + 2.0)] {
                let heading = if dir > 0.0 { 0.0 } else { std::f64::consts::PI };
                let speed = 8.0;
                let span = 60.0 + speed * seconds;
                let mut s = 0.0;
                while s < span {
                    s += 12.0 + 18.0 * rng.unit();
                    let x = -dir * (s - 20.0);
                    let class = pick(CITY_MIX, rng);
                    add(&mut w, class, [x, y], heading, speed, rng);
                }
            }
            // Pedestrians crossing the crossing road on the crosswalks beside the junction.
            for side in [-1.0, 1.0] {
                for k in 0..2 {
                    let dir = if k == 0 { 1.0 } else { -1.0 };
                    let heading = if dir > 0.0 { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 };
                    let start_y = if dir > 0.0 { a - 4.0 - 8.0 * rng.unit() } else { b + 4.0 + 8.0 * rng.unit() };
                    let class = pick(WALKER_MIX, rng);
                    add(&mut w, class, [side * (7.0 + rng.unit()), start_y], heading, 1.3, rng);
                }
            }
        }
        // Parked vehicles.
        if parked > 0.0 {
            for side in [-1.0, 1.0] {
                let mut y = y_lo;
                while y < y_hi {
                    y += 5.0 + rng.exp() / parked;
                    let class = pick(PARKED_MIX, rng);
                    let x = side * (w.road.half_width - 1.1);
                    let heading = if side > 0.0 { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 };
                    add(&mut w, class, [x, y], heading, 0.0, rng);
                }
            }
        }
        // Pedestrians and groups on the sidewalks (or the verge).
        if walkers > 0.0 {
            let [inner, outer] = w.road.sidewalk.unwrap_or([w.road.half_width + 0.8, w.road.half_width + 2.5]);
            for side in [-1.0, 1.0] {
                let mut y = y_lo;
                while y < y_hi {
                    y += 1.5 + rng.exp() / walkers;
                    let class = pick(WALKER_MIX, rng);
                    let forward = rng.unit() < 0.5;
                    let lanefrac = if forward { 0.3 } else { 0.72 };
                    let x = side * (inner + (outer - inner) * lanefrac);
                    let heading = if forward { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 };
                    let speed = if rng.unit() < 0.2 { 0.0 } else { 0.9 + 0.6 * rng.unit() };
                    add(&mut w, class, [x, y], heading, speed, rng);
                }
            }
        }
        // Cyclists at the kerb, riding with the traffic on each side.
        if cyclists > 0.0 {
            for side in [-1.0, 1.0] {
                let mut y = y_lo;
                while y < y_hi {
                    y += 8.0 + rng.exp() / cyclists;
                    let class = pick(CYCLE_MIX, rng);
                    let x = side * (w.road.half_width - 0.6);
                    let heading = if side > 0.0 { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 };
                    let speed = if class == ObjectClass::Bicycle { 4.0 + 2.0 * rng.unit() } else { 9.0 };
                    add(&mut w, class, [x, y], heading, speed, rng);
                }
            }
        }
        w
    }

    /// Ego position (radar origin) at time `t`, world frame.
    pub fn ego_position(&self, t: f64) -> [f64; 2] {
        [self.ego_x, self.ego_speed * t]
    }

    /// Whether a candidate actor would ever overlap the ego, another actor or
    /// scenery during `[0, seconds]` (checked every 0.1 s).
    fn conflicts(&self, a: &Actor, seconds: f64) -> bool {
        let steps = (seconds / 0.1).ceil() as usize + 1;
        for k in 0..steps {
            let t = k as f64 * 0.1;
            let fa = footprint(a.position(t), a.heading, a.size);
            let e = self.ego_position(t);
            let ego = [
                [e[0] + EGO_FOOTPRINT[0][1], e[1] + EGO_FOOTPRINT[1][1]],
                [e[0] + EGO_FOOTPRINT[0][0], e[1] + EGO_FOOTPRINT[1][1]],
                [e[0] + EGO_FOOTPRINT[0][0], e[1] + EGO_FOOTPRINT[1][0]],
                [e[0] + EGO_FOOTPRINT[0][1], e[1] + EGO_FOOTPRINT[1][0]],
            ];
            if rects_overlap(&fa, &ego, 1.0) {
                return true;
            }
            for b in &self.actors {
                let fb = footprint(b.position(t), b.heading, b.size);
                if rects_overlap(&fa, &fb, 0.3) {
                    return true;
                }
            }
        }
        let fa0 = footprint(a.start, a.heading, a.size);
        let fa1 = footprint(a.position(seconds), a.heading, a.size);
        for s in &self.scenery {
            let fs = footprint(s.centre, 0.0, [2.0 * s.half[0], 2.0 * s.half[1]]);
            if rects_overlap(&fa0, &fs, 0.2) || rects_overlap(&fa1, &fs, 0.2) {
                return true;
            }
        }
        false
    }

    /// Every part of the world at time `t`, in the radar frame.
    pub fn parts_at(&self, t: f64) -> Vec<Part> {
        let e = self.ego_position(t);
        let mut out = Vec::with_capacity(self.actors.len() * 4 + self.scenery.len());
        for (i, a) in self.actors.iter().enumerate() {
            let p = a.position(t);
            let (s, c) = a.heading.sin_cos();
            for lp in &a.parts {
                let cx = p[0] + lp.offset[0] * c - lp.offset[1] * s - e[0];
                let cy = p[1] + lp.offset[0] * s + lp.offset[1] * c - e[1];
                out.push(Part {
                    owner: Some(i as u32),
                    centre: [cx, cy],
                    axis: [c, s],
                    half: lp.half,
                    z: [GROUND_Z_M + lp.z[0], GROUND_Z_M + lp.z[1]],
                    color: lp.color,
                    surface: lp.surface,
                    reflectivity: reflectivity(lp.surface),
                    rcs: class_rcs(a.class),
                });
            }
        }
        for s in &self.scenery {
            out.push(Part {
                owner: None,
                centre: [s.centre[0] - e[0], s.centre[1] - e[1]],
                axis: [1.0, 0.0],
                half: s.half,
                z: [GROUND_Z_M, GROUND_Z_M + s.height],
                color: s.color,
                surface: s.surface,
                reflectivity: reflectivity(s.surface),
                rcs: surface_rcs(s.surface),
            });
        }
        out
    }

    /// An actor's footprint at time `t` in the radar frame: centre, heading
    /// unit vector, (length, width).
    pub fn actor_box(&self, i: usize, t: f64) -> ([f64; 2], [f64; 2], [f64; 2]) {
        let a = &self.actors[i];
        let e = self.ego_position(t);
        let p = a.position(t);
        let (s, c) = a.heading.sin_cos();
        ([p[0] - e[0], p[1] - e[1]], [c, s], a.size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_and_wrap_match_libm() {
        for x in [-3.5, -3.0, -0.2, 0.0, 0.2, 7.9, 8.0, -1e-12] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
        assert!((wrap(-0.5, 9.0) - 8.5).abs() < 1e-12 && (wrap(19.0, 9.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn ray_hits_the_near_face() {
        let p = Part {
            owner: None,
            centre: [0.0, 10.0],
            axis: [0.0, 1.0],
            half: [2.0, 1.0],
            z: [-1.7, 0.0],
            color: [0.0; 3],
            surface: Surface::Body,
            reflectivity: 1.0,
            rcs: 1.0,
        };
        let (t, face) = p.intersect([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap();
        assert!((t - 8.0).abs() < 1e-9);
        assert_eq!(face, 1, "entered through the -axis face");
        assert!(p.intersect([0.0, 0.0, -1.0], [0.0, -1.0, 0.0]).is_none());
        assert!(p.intersect([0.0, 0.0, 0.5], [0.0, 1.0, 0.0]).is_none(), "passes above");
    }

    #[test]
    fn worlds_have_traffic_of_the_layout_without_overlaps() {
        for layout in [Layout::City, Layout::Junction, Layout::Motorway, Layout::Rural, Layout::Suburban] {
            let mut rng = Rng64::new(7, 0);
            let w = World::generate(layout, 4.0, &mut rng);
            assert!(w.actors.len() > 10, "{layout:?}: {}", w.actors.len());
            for t in [0.0, 2.0, 4.0] {
                for (i, a) in w.actors.iter().enumerate() {
                    let fa = footprint(a.position(t), a.heading, a.size);
                    for b in &w.actors[i + 1..] {
                        assert!(!rects_overlap(&fa, &footprint(b.position(t), b.heading, b.size), 0.0));
                    }
                }
            }
        }
        let mut rng = Rng64::new(1, 0);
        let city = World::generate(Layout::City, 4.0, &mut rng);
        for c in [ObjectClass::Pedestrian, ObjectClass::GroupOfPedestrians, ObjectClass::Car] {
            assert!(city.actors.iter().any(|a| a.class == c), "city lacks {c}");
        }
    }
}
