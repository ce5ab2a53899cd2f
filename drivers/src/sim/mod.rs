//! The simulator: a synthetic multimodal driving world written as RADIATE
//! sequences (docs/design.md §7), every sensor rendered from the same world with
//! RADIATE's default calibration (docs/design.md §8).
//!
//! * [`world`]: road layouts per scene kind, the ego, traffic of all eight
//!   classes, scenery.
//! * [`camera`], [`lidar`], [`radar`]: the renderers.
//! * [`weather`]: every degradation strength, one struct per scene kind.
//! * [`generate`] writes one sequence, [`generate_dataset`] a train/test
//!   split over all eight scene kinds, [`contact`] the contact sheet.
//!
//! Output is deterministic from the seed: the world comes from one ChaCha8
//! stream and every frame's noise from its own stream, so the bytes do not
//! depend on the thread count.
//!
//! ```no_run
//! use ecofusion_drivers::sim::{SimConfig, generate};
//! use ecofusion_types::SceneKind;
//! let cfg = SimConfig::new(SceneKind::Fog, 2.0, 42);
//! let summary = generate(&cfg, "out/fog_42_0".as_ref())?;
//! println!("{} radar frames", summary.frames[3]);
//! # Ok::<(), ecofusion_drivers::sim::SimError>(())
//! ```

pub mod camera;
pub mod contact;
pub mod lidar;
pub mod radar;
pub mod rng;
pub mod weather;
pub mod world;

use camera::CameraRig;
use ecofusion_radiate::{
    self as radiate, BevBox, FrameTruth, ObjectTruth, SENSOR_TRUTH_FILE, SENSOR_TRUTH_FORMAT, SENSOR_TRUTH_VERSION,
    SensorTruthFile, Track,
};
use ecofusion_types::calib::{self, Camera, RADAR_M_PER_PX, RADAR_SIZE_PX};
use ecofusion_types::{SceneKind, Sensor};
use lidar::LidarRig;
use rng::Rng64;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use weather::Degradation;
use world::{Layout, World};

/// Why generation failed.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("{}: PNG: {msg}", path.display())]
    Png {
        /// The file.
        path: PathBuf,
        /// The encoder's message.
        msg: String,
    },
    /// A configuration that cannot be generated.
    #[error("invalid simulator configuration: {0}")]
    Config(String),
    /// Reading back (contact sheet from a dataset) failed.
    #[error(transparent)]
    Read(#[from] radiate::ReadError),
}

/// Version of the world model: what the renderers, degradations and
/// ground truth make of a seed. Bump it whenever a change alters the bytes
/// a seed produces; every sequence's `meta.json` records it
/// (`simulator_model_version`), so caches built from an older world model
/// (`models/`, `python -m ecofusion_models.cli prepare`) are rebuilt rather
/// than reused.
///
/// Version 2: lidar fog extinction equal to the camera's (0.055 /m) and radar
/// returns from a vehicle's radar-facing skin only (`docs/simulator.md`,
/// "Checked against physics").
///
/// Version 3: the radar's antenna pattern acts on its dB image, so a return
/// spreads in azimuth with its strength, the CTS350-X's 1.8° half-power
/// beamwidth read at 0.5 dB a grey level (`sim::radar::beam_level`).
///
/// Version 4: what the camera shows of an object fills its annotated box. A
/// group of pedestrians is annotated with the footprint that bounds its
/// members (it was a drawn 2.2 x 1.5 m box that placed them, about half of
/// which the people covered); bicycles and motorbikes carry a handlebar as
/// wide as their annotated width. Camera sensor truth records each object's
/// visible pixel box (`visible_bbox`), the camera's own ceiling.
///
/// ```
/// assert!(ecofusion_drivers::sim::MODEL_VERSION >= 4);
/// ```
pub const MODEL_VERSION: u32 = 4;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io { path: path.to_owned(), source }
}

/// Everything one sequence is generated from.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Scene kind (`meta.json` `type`).
    pub scene: SceneKind,
    /// Road layout (defaults to [`Layout::for_scene`]).
    pub layout: Layout,
    /// Degradations (defaults to [`Degradation::for_scene`]).
    pub degradation: Degradation,
    /// Duration, seconds.
    pub seconds: f64,
    /// Seed of every random draw.
    pub seed: u64,
    /// Sequence name (`meta.json` `name`).
    pub name: String,
    /// RADIATE set (`meta.json` `set`).
    pub set: String,
    /// Worker threads (output does not depend on it).
    pub threads: usize,
    /// Which sensors to write (all four by default).
    pub sensors: Vec<Sensor>,
}

impl SimConfig {
    /// Defaults for a scene kind: its layout and degradations, name
    /// `<kind>_<seed>_0`, set `test`, two threads, every sensor.
    pub fn new(scene: SceneKind, seconds: f64, seed: u64) -> Self {
        SimConfig {
            scene,
            layout: Layout::for_scene(scene),
            degradation: Degradation::for_scene(scene),
            seconds,
            seed,
            name: format!("{}_{}_0", scene.name(), seed),
            set: "test".into(),
            threads: 2,
            sensors: Sensor::ALL.to_vec(),
        }
    }
}

/// What [`generate`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// The sequence folder.
    pub dir: PathBuf,
    /// Frames written per sensor (indexed by [`Sensor::index`]).
    pub frames: [usize; 4],
    /// Annotated objects (tracks in `annotations.json`).
    pub tracks: usize,
}

/// Unix time of the first radar frame of a seed's sequence.
pub fn start_time_ns(seed: u64) -> u64 {
    (1_574_859_771 + (seed.wrapping_mul(7919) % 10_000_000)) * 1_000_000_000
}

/// The clock offset the simulated camera and lidar timestamps carry
/// relative to the radar (their stamps read this much earlier for the same
/// instant), which RADIATE's SDK sync offsets undo.
pub const SENSOR_CLOCK_LAG_NS: [u64; 4] = [250_000_000, 250_000_000, 250_000_000, 0];

/// World time (ns since the first radar frame) of frame `k` (0-based) of a sensor.
pub fn world_time_ns(sensor: Sensor, k: usize) -> u64 {
    k as u64 * sensor.period_ns()
}

/// Frames of a sensor in a sequence of `seconds`.
pub fn frame_count(sensor: Sensor, seconds: f64) -> usize {
    let n = (seconds * 1e9 / sensor.period_ns() as f64 - 1e-9).ceil();
    n.max(0.0) as usize
}

/// RADIATE BEV box of an actor footprint (radar frame metres; heading unit
/// vector; length, width).
pub fn bev_box(centre: [f64; 2], axis: [f64; 2], size: [f64; 2]) -> BevBox {
    let [cx, cy] = calib::radar_m_to_px(centre);
    let (w, h) = (size[1] / RADAR_M_PER_PX, size[0] / RADAR_M_PER_PX);
    let phi = axis[1].atan2(axis[0]);
    let mut rot = (phi - std::f64::consts::FRAC_PI_2).to_degrees();
    while rot > 180.0 {
        rot -= 360.0;
    }
    while rot <= -180.0 {
        rot += 360.0;
    }
    BevBox { position: [cx - w / 2.0, cy - h / 2.0, w, h], rotation: rot }
}

/// Whether a radar-frame point is inside the radar image and its 100 m circle.
fn in_radar_view(c: [f64; 2]) -> bool {
    let [px, py] = calib::radar_m_to_px(c);
    let n = RADAR_SIZE_PX as f64;
    c[0].hypot(c[1]) < 99.0 && (0.0..n).contains(&px) && (0.0..n).contains(&py)
}

#[derive(Debug, Clone, Copy)]
enum Job {
    Camera(Camera, usize),
    Lidar(usize),
    Radar(usize),
}

enum JobOut {
    Camera(Camera, usize, Vec<ObjectTruth>),
    Lidar(usize, Vec<ObjectTruth>),
    Radar(usize, Vec<(u32, Option<BevBox>)>, Vec<ObjectTruth>),
}

/// Rigs shared by the workers.
struct Rigs {
    cameras: [CameraRig; 2],
    lidar: LidarRig,
}

/// Writes a PNG (8-bit gray or RGB) with fast compression (sensor frames).
pub fn write_png(path: &Path, width: u32, height: u32, channels: usize, data: &[u8]) -> Result<(), SimError> {
    write_png_with(path, width, height, channels, data, png::Compression::Fast)
}

/// Writes a PNG (8-bit gray or RGB) with the given compression.
pub fn write_png_with(
    path: &Path,
    width: u32,
    height: u32,
    channels: usize,
    data: &[u8],
    compression: png::Compression,
) -> Result<(), SimError> {
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let png_err = |e: png::EncodingError| SimError::Png { path: path.to_owned(), msg: e.to_string() };
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(if channels == 1 { png::ColorType::Grayscale } else { png::ColorType::Rgb });
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(compression);
    let mut w = enc.write_header().map_err(png_err)?;
    w.write_image_data(data).map_err(png_err)?;
    w.finish().map_err(png_err)
}

fn run_job(job: Job, cfg: &SimConfig, world: &World, rigs: &Rigs, dir: &Path) -> Result<JobOut, SimError> {
    let _span = tracing::trace_span!("sim_job", ?job).entered();
    match job {
        Job::Camera(cam, k) => {
            let sensor = cam.sensor();
            let t = world_time_ns(sensor, k) as f64 * 1e-9;
            let parts = world.parts_at(t);
            let mut rng = Rng64::for_frame(cfg.seed, sensor as u32, k as u32);
            let rig = &rigs.cameras[if cam == Camera::Left { 0 } else { 1 }];
            let f = camera::render_camera(rig, world, t, &parts, &cfg.degradation.camera, &mut rng);
            let path = dir.join(sensor.radiate_folder()).join(format!("{:06}.png", k + 1));
            write_png(&path, calib::CAMERA_WIDTH, calib::CAMERA_HEIGHT, 3, &f.rgb)?;
            let extents = camera::visible_extents(&f, world.actors.len());
            let mut objects = Vec::new();
            for (i, a) in world.actors.iter().enumerate() {
                let (visible, silhouette) = f.pixels[i];
                if visible == 0 || silhouette == 0 {
                    continue;
                }
                let frac = visible as f32 / silhouette as f32;
                if frac < radiate::NOT_VISIBLE_FRACTION {
                    continue;
                }
                let (c, axis, size) = world.actor_box(i, t);
                let bev = bev_box(c, axis, size);
                let Some(b) = calib::bev_box_to_camera(bev.position, bev.rotation, a.class.height_m() as f64, cam)
                else {
                    continue;
                };
                let bbox = b.map(|v| v as f32);
                objects.push(ObjectTruth {
                    id: a.id,
                    class_name: a.class,
                    bev: bev.into(),
                    bbox: Some(bbox),
                    visible_bbox: Some(extents[i].map(|v| v as f32)),
                    points: None,
                    visible_fraction: frac,
                    difficult: radiate::camera_difficult(bbox, frac),
                });
            }
            Ok(JobOut::Camera(cam, k, objects))
        }
        Job::Lidar(k) => {
            let t = world_time_ns(Sensor::Lidar, k) as f64 * 1e-9;
            let parts = world.parts_at(t);
            let mut rng = Rng64::for_frame(cfg.seed, Sensor::Lidar as u32, k as u32);
            let f = lidar::render_lidar(&rigs.lidar, world, t, &parts, &cfg.degradation.lidar, &mut rng);
            let path = dir.join(Sensor::Lidar.radiate_folder()).join(format!("{:06}.csv", k + 1));
            std::fs::write(&path, lidar::points_to_csv(&f.points)).map_err(io_err(&path))?;
            let mut objects = Vec::new();
            for (i, a) in world.actors.iter().enumerate() {
                let [kept, nearest, silhouette] = f.hits[i];
                if kept == 0 || silhouette == 0 {
                    continue;
                }
                // Occlusion share: beams the object is the nearest hit of, before the weather.
                let frac = nearest as f32 / silhouette as f32;
                let (c, axis, size) = world.actor_box(i, t);
                objects.push(ObjectTruth {
                    id: a.id,
                    class_name: a.class,
                    bev: bev_box(c, axis, size).into(),
                    bbox: None,
                    visible_bbox: None,
                    points: Some(kept),
                    visible_fraction: frac,
                    difficult: radiate::lidar_difficult(kept, frac),
                });
            }
            Ok(JobOut::Lidar(k, objects))
        }
        Job::Radar(k) => {
            let t = world_time_ns(Sensor::Radar, k) as f64 * 1e-9;
            let parts = world.parts_at(t);
            let mut rng = Rng64::for_frame(cfg.seed, Sensor::Radar as u32, k as u32);
            let f = radar::render_radar(world, t, &parts, &cfg.degradation.radar, &mut rng);
            let path = dir.join(Sensor::Radar.radiate_folder()).join(format!("{:06}.png", k + 1));
            write_png(&path, RADAR_SIZE_PX, RADAR_SIZE_PX, 1, &f.gray)?;
            let mut slots = Vec::new();
            let mut objects = Vec::new();
            for (i, a) in world.actors.iter().enumerate() {
                let (c, axis, size) = world.actor_box(i, t);
                let frac = f.visible[i];
                let visible = in_radar_view(c) && frac >= radiate::NOT_VISIBLE_FRACTION;
                let bev = bev_box(c, axis, size);
                slots.push((a.id, visible.then_some(bev)));
                if visible {
                    let pos = bev.position.map(|v| v as f32);
                    objects.push(ObjectTruth {
                        id: a.id,
                        class_name: a.class,
                        bev: bev.into(),
                        bbox: None,
                        visible_bbox: None,
                        points: None,
                        visible_fraction: frac,
                        difficult: radiate::radar_difficult(pos, frac),
                    });
                }
            }
            Ok(JobOut::Radar(k, slots, objects))
        }
    }
}

fn write_timestamps(dir: &Path, sensor: Sensor, n: usize, start: u64) -> Result<(), SimError> {
    let mut s = String::with_capacity(n * 40);
    for k in 0..n {
        let t = start + world_time_ns(sensor, k) - SENSOR_CLOCK_LAG_NS[sensor.index()];
        s.push_str(&format!("Frame: {:06} Time: {}\n", k + 1, radiate::format_time_ns(t)));
    }
    let path = dir.join(format!("{}.txt", sensor.radiate_folder()));
    std::fs::write(&path, s).map_err(io_err(&path))
}

/// Generates one sequence into `dir` (created if needed): every sensor's
/// frames and timestamp file, `annotations/annotations.json`,
/// [`SENSOR_TRUTH_FILE`] and `meta.json`.
pub fn generate(cfg: &SimConfig, dir: &Path) -> Result<Summary, SimError> {
    let _span = tracing::info_span!("sim_generate", name = %cfg.name, scene = %cfg.scene).entered();
    if !(cfg.seconds > 0.0 && cfg.seconds <= 3600.0) {
        return Err(SimError::Config(format!("seconds must be in (0, 3600], got {}", cfg.seconds)));
    }
    if cfg.threads == 0 {
        return Err(SimError::Config("threads must be at least 1".into()));
    }
    let mut wrng = Rng64::new(cfg.seed, 0);
    let world = World::generate(cfg.layout, cfg.seconds, &mut wrng);
    let counts = Sensor::ALL.map(|s| if cfg.sensors.contains(&s) { frame_count(s, cfg.seconds) } else { 0 });
    for s in Sensor::ALL {
        let d = dir.join(s.radiate_folder());
        std::fs::create_dir_all(&d).map_err(io_err(&d))?;
    }
    let ann = dir.join("annotations");
    std::fs::create_dir_all(&ann).map_err(io_err(&ann))?;
    let rigs = Rigs { cameras: [CameraRig::new(Camera::Left), CameraRig::new(Camera::Right)], lidar: LidarRig::new() };

    // Interleave sensors so both workers stay busy to the end.
    let mut jobs = Vec::new();
    let longest = *counts.iter().max().unwrap_or(&0);
    for k in 0..longest {
        if k < counts[Sensor::Radar.index()] {
            jobs.push(Job::Radar(k));
        }
        if k < counts[Sensor::Lidar.index()] {
            jobs.push(Job::Lidar(k));
        }
        for cam in Camera::ALL {
            if k < counts[cam.sensor().index()] {
                jobs.push(Job::Camera(cam, k));
            }
        }
    }
    let next = AtomicUsize::new(0);
    let results: Vec<Vec<(usize, Result<JobOut, SimError>)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..cfg.threads.min(jobs.len().max(1)))
            .map(|_| {
                s.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= jobs.len() {
                            break;
                        }
                        let r = run_job(jobs[i], cfg, &world, &rigs, dir);
                        let failed = r.is_err();
                        out.push((i, r));
                        if failed {
                            // Stop handing out work; the error is reported below.
                            next.store(jobs.len(), Ordering::Relaxed);
                        }
                    }
                    out
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_default()).collect()
    });
    let mut flat: Vec<(usize, Result<JobOut, SimError>)> = results.into_iter().flatten().collect();
    flat.sort_by_key(|(i, _)| *i);

    let nr = counts[Sensor::Radar.index()];
    let mut tracks: Vec<Track> =
        world.actors.iter().map(|a| Track { id: a.id, class: a.class, bboxes: vec![None; nr] }).collect();
    let mut truth: BTreeMap<String, Vec<FrameTruth>> = BTreeMap::new();
    for (_, r) in flat {
        match r? {
            JobOut::Radar(k, slots, objects) => {
                for (i, (_, b)) in slots.into_iter().enumerate() {
                    tracks[i].bboxes[k] = b;
                }
                truth
                    .entry(Sensor::Radar.radiate_folder().into())
                    .or_default()
                    .push(FrameTruth { frame: k as u32 + 1, objects });
            }
            JobOut::Lidar(k, objects) => {
                truth
                    .entry(Sensor::Lidar.radiate_folder().into())
                    .or_default()
                    .push(FrameTruth { frame: k as u32 + 1, objects });
            }
            JobOut::Camera(cam, k, objects) => {
                truth
                    .entry(cam.sensor().radiate_folder().into())
                    .or_default()
                    .push(FrameTruth { frame: k as u32 + 1, objects });
            }
        }
    }
    for list in truth.values_mut() {
        list.sort_by_key(|f| f.frame);
    }
    tracks.retain(|t| t.bboxes.iter().any(Option::is_some));

    let start = start_time_ns(cfg.seed);
    for s in Sensor::ALL {
        write_timestamps(dir, s, counts[s.index()], start)?;
    }
    let p = ann.join("annotations.json");
    std::fs::write(&p, radiate::annotations_to_json(&tracks)).map_err(io_err(&p))?;
    let file = SensorTruthFile { format: SENSOR_TRUTH_FORMAT.into(), version: SENSOR_TRUTH_VERSION, sensors: truth };
    let p = dir.join(SENSOR_TRUTH_FILE);
    std::fs::write(&p, serde_json::to_string(&file).expect("plain data serialises")).map_err(io_err(&p))?;
    let meta = serde_json::json!({
        "name": cfg.name,
        "type": cfg.scene.name(),
        "set": cfg.set,
        "simulator_model_version": MODEL_VERSION,
    });
    let p = dir.join("meta.json");
    std::fs::write(&p, serde_json::to_string_pretty(&meta).expect("plain data serialises")).map_err(io_err(&p))?;
    tracing::info!(frames = ?counts, tracks = tracks.len(), "sequence written");
    Ok(Summary { dir: dir.to_owned(), frames: counts, tracks: tracks.len() })
}

/// The RADIATE set of sequence `i` of `n` of a scene kind: the last of two or
/// more is `test`; the others `train_good_weather` (city, junction, motorway,
/// rural) or `train_good_and_bad_weather` (fog, night, rain, snow). Training
/// on good and bad weather uses both training sets, as in RADIATE.
pub fn set_for(kind: SceneKind, i: usize, n: usize) -> &'static str {
    if n >= 2 && i == n - 1 {
        "test"
    } else if kind.bad_weather() {
        "train_good_and_bad_weather"
    } else {
        "train_good_weather"
    }
}

/// Generates `per_scene` sequences of every scene kind under `out`, named
/// `<kind>_<i>_0` (1-based `i`), each with its own seed derived from `seed`.
pub fn generate_dataset(
    out: &Path,
    per_scene: usize,
    seconds: f64,
    seed: u64,
    threads: usize,
) -> Result<Vec<Summary>, SimError> {
    if per_scene == 0 {
        return Err(SimError::Config("sequences per scene must be at least 1".into()));
    }
    let mut all = Vec::new();
    for kind in SceneKind::ALL {
        for i in 0..per_scene {
            let s = seed.wrapping_mul(1_000_003).wrapping_add(kind as u64 * 1000 + i as u64);
            let mut cfg = SimConfig::new(kind, seconds, s);
            cfg.name = format!("{}_{}_0", kind.name(), i + 1);
            cfg.set = set_for(kind, i, per_scene).into();
            cfg.threads = threads;
            all.push(generate(&cfg, &out.join(&cfg.name))?);
        }
    }
    Ok(all)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bev_box_matches_the_footprint() {
        for heading in [0.3f64, 1.2, std::f64::consts::FRAC_PI_2, 2.8, -0.7] {
            let centre = [3.0, 20.0];
            let axis = [heading.cos(), heading.sin()];
            let size = [4.4, 1.8];
            let b = bev_box(centre, axis, size);
            let corners = calib::bev_box_corners(b.position, b.rotation).map(calib::radar_px_to_m);
            let part = world::Part {
                owner: None,
                centre,
                axis,
                half: [2.2, 0.9],
                z: [0.0, 1.0],
                color: [0.0; 3],
                surface: world::Surface::Body,
                reflectivity: 0.0,
                rcs: 0.0,
            };
            for c in part.corners() {
                let d = corners.iter().map(|q| (q[0] - c[0]).hypot(q[1] - c[1])).fold(f64::INFINITY, f64::min);
                assert!(d < 1e-9, "heading {heading}: corner {c:?} not in {corners:?}");
            }
        }
    }

    #[test]
    fn frame_counts_and_sets() {
        assert_eq!(frame_count(Sensor::Radar, 10.0), 40);
        assert_eq!(frame_count(Sensor::CameraLeft, 10.0), 150);
        assert_eq!(frame_count(Sensor::Lidar, 0.25), 3);
        assert_eq!(set_for(SceneKind::Fog, 0, 3), "train_good_and_bad_weather");
        assert_eq!(set_for(SceneKind::City, 1, 3), "train_good_weather");
        assert_eq!(set_for(SceneKind::City, 2, 3), "test");
        assert_eq!(set_for(SceneKind::City, 0, 1), "train_good_weather");
    }
}
