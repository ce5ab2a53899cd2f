//! Reader for sequences in the RADIATE layout (docs/design.md §7): real RADIATE
//! sequences and the simulator's output alike.
//!
//! A [`Sequence`] lists each sensor's frames in time order (only those whose
//! file exists: real timestamp files may list frames an excerpt lacks), looks
//! up annotations per radar frame, synchronises sensors as RADIATE's SDK does
//! ([`Sequence::sync`]), and decodes frames straight into a caller's buffer
//! ([`Sequence::load_into`]), such as a loaned shared-memory sample.
//!
//! ```no_run
//! use ecofusion_radiate::Sequence;
//! use ecofusion_types::Sensor;
//! let seq = Sequence::open("data/fog_6_0".as_ref())?;
//! let radar = &seq.frames(Sensor::Radar)[0];
//! let mut buf = vec![0u8; Sensor::Radar.geometry().max_payload_bytes()];
//! let shape = seq.load_into(radar, &mut buf)?;
//! let objects = seq.radar_objects(radar.index)?;
//! let synced = seq.sync(radar.index);
//! # let _ = (shape, objects, synced);
//! # Ok::<(), ecofusion_radiate::ReadError>(())
//! ```

mod annotations;
mod decode;
mod error;
mod ground_truth;
mod timestamps;
mod truth;

pub use annotations::{BevBox, Track, annotations_to_json, parse_annotations, read_annotations};
pub use decode::{decode_lidar_csv, decode_png_into};
pub use error::ReadError;
pub use ground_truth::{AnnotatedObject, CameraGroundTruth, TruthSource, camera_ground_truth};
pub use timestamps::{Stamp, format_time_ns, parse_time_ns, parse_timestamps, read_timestamps};
pub use truth::*;

use ecofusion_types::{ObjectClass, SceneKind, Sensor};
use serde::Deserialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Sync offsets of RADIATE's SDK (`config.yaml` `sync`), seconds, as
/// nanoseconds: the frame used for a radar time `t` is the one nearest
/// `t − offset`.
pub const SYNC_OFFSET_NS: [i64; 4] = [250_000_000, 250_000_000, 250_000_000, 0];

/// `meta.json`: `{"name": "fog_6_0", "type": "fog", "set": "test"}`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Meta {
    /// Sequence name (RADIATE's folder name).
    pub name: String,
    /// Scene kind.
    pub scene: SceneKind,
    /// RADIATE set: `train_good_weather`, `train_good_and_bad_weather` or
    /// `test` (empty when the sequence has no `meta.json`).
    pub set: String,
}

/// One frame of one sensor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRef {
    /// The sensor.
    pub sensor: Sensor,
    /// RADIATE frame index (the file name's `%06d`, 1-based).
    pub index: u32,
    /// Capture time from the sensor's timestamp file, Unix nanoseconds.
    pub timestamp_ns: u64,
    /// The frame's file.
    pub path: PathBuf,
}

/// What [`Sequence::load_into`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameShape {
    /// A tightly packed image (RGB8 for cameras, Gray8 for radar).
    Image {
        /// Pixels.
        width: u32,
        /// Pixels.
        height: u32,
        /// Bytes per row.
        stride: u32,
    },
    /// Packed [`ecofusion_types::LidarPoint`]s.
    Points {
        /// How many.
        count: u32,
    },
}

impl FrameShape {
    /// Bytes written into the buffer.
    pub fn payload_len(&self) -> usize {
        match *self {
            FrameShape::Image { height, stride, .. } => height as usize * stride as usize,
            FrameShape::Points { count } => count as usize * std::mem::size_of::<ecofusion_types::LidarPoint>(),
        }
    }
}

/// One object annotated in one radar frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadarObject {
    /// RADIATE object id.
    pub id: u32,
    /// Class.
    pub class: ObjectClass,
    /// `[x, y, w, h]`, radar pixels (see [`ecofusion_types::calib`]).
    pub position: [f32; 4],
    /// Degrees.
    pub rotation_deg: f32,
    /// VOC difficult ([`radar_difficult`]; occlusion only where the sequence
    /// has sensor truth).
    pub difficult: bool,
}

/// One object's box in one camera frame (simulator sequences only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraBox {
    /// RADIATE object id.
    pub id: u32,
    /// Class.
    pub class: ObjectClass,
    /// `[x1, y1, x2, y2]`, pixels.
    pub bbox: [f32; 4],
    /// VOC difficult ([`camera_difficult`]).
    pub difficult: bool,
}

/// The frames [`Sequence::sync`] picked for one radar frame.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SyncedFrames {
    /// Per sensor, indexed by [`Sensor::index`]; `None` where the sensor has
    /// no frames.
    pub frames: [Option<FrameRef>; 4],
}

impl SyncedFrames {
    /// The frame picked for `sensor`.
    pub fn get(&self, sensor: Sensor) -> Option<&FrameRef> {
        self.frames[sensor.index()].as_ref()
    }
}

/// A RADIATE-layout sequence on disk.
#[derive(Debug, Clone)]
pub struct Sequence {
    dir: PathBuf,
    meta: Meta,
    frames: [Vec<FrameRef>; 4],
    by_index: [HashMap<u32, usize>; 4],
    annotations: Option<Vec<Track>>,
    annotations_path: PathBuf,
    truth: Option<HashMap<(Sensor, u32), Vec<ObjectTruth>>>,
    camera_boxes: HashMap<(Sensor, u32), Vec<CameraBox>>,
}

fn frame_ext(sensor: Sensor) -> &'static str {
    if sensor == Sensor::Lidar { "csv" } else { "png" }
}

impl Sequence {
    /// Opens the sequence in `dir`: reads `meta.json` (or derives the meta from
    /// the folder name, `fog_6_0` being fog), every sensor's timestamp file and
    /// frame list, `annotations/annotations.json` if present and the
    /// simulator's [`SENSOR_TRUTH_FILE`] if present. Frames are not decoded.
    pub fn open(dir: &Path) -> Result<Self, ReadError> {
        let _span = tracing::debug_span!("radiate_open", dir = %dir.display()).entered();
        if !dir.is_dir() {
            return Err(ReadError::Missing { path: dir.to_owned(), what: "sequence folder" });
        }
        let meta = read_meta(dir)?;
        let mut frames: [Vec<FrameRef>; 4] = Default::default();
        for sensor in Sensor::ALL {
            frames[sensor.index()] = list_frames(dir, sensor)?;
        }
        let by_index = std::array::from_fn(|i| frames[i].iter().enumerate().map(|(k, f)| (f.index, k)).collect());
        let annotations_path = dir.join("annotations").join("annotations.json");
        let annotations = if annotations_path.is_file() { Some(read_annotations(&annotations_path)?) } else { None };
        let truth_path = dir.join(SENSOR_TRUTH_FILE);
        let (truth, camera_boxes) = if truth_path.is_file() {
            let text = std::fs::read_to_string(&truth_path).map_err(|e| ReadError::io(&truth_path, e))?;
            let file: SensorTruthFile = serde_json::from_str(&text).map_err(|e| ReadError::json(&truth_path, &e))?;
            if file.format != SENSOR_TRUTH_FORMAT || file.version != SENSOR_TRUTH_VERSION {
                return Err(ReadError::Json {
                    path: truth_path,
                    line: 1,
                    column: 1,
                    msg: format!(
                        "format `{}` version {}, this build reads `{SENSOR_TRUTH_FORMAT}` version {SENSOR_TRUTH_VERSION}",
                        file.format, file.version
                    ),
                });
            }
            let mut truth = HashMap::new();
            let mut boxes = HashMap::new();
            for (folder, list) in file.sensors {
                let Some(sensor) = Sensor::ALL.into_iter().find(|s| s.radiate_folder() == folder) else {
                    return Err(ReadError::Json {
                        path: truth_path,
                        line: 0,
                        column: 0,
                        msg: format!("unknown sensor folder `{folder}` in `sensors`"),
                    });
                };
                for ft in list {
                    if matches!(sensor, Sensor::CameraLeft | Sensor::CameraRight) {
                        let cb = ft
                            .objects
                            .iter()
                            .filter_map(|o| {
                                o.bbox.map(|bbox| CameraBox {
                                    id: o.id,
                                    class: o.class_name,
                                    bbox,
                                    difficult: o.difficult,
                                })
                            })
                            .collect();
                        boxes.insert((sensor, ft.frame), cb);
                    }
                    truth.insert((sensor, ft.frame), ft.objects);
                }
            }
            (Some(truth), boxes)
        } else {
            (None, HashMap::new())
        };
        tracing::debug!(
            radar = frames[Sensor::Radar.index()].len(),
            lidar = frames[Sensor::Lidar.index()].len(),
            camera = frames[Sensor::CameraLeft.index()].len(),
            "opened sequence"
        );
        Ok(Sequence { dir: dir.to_owned(), meta, frames, by_index, annotations, annotations_path, truth, camera_boxes })
    }

    /// The sequence folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Name, scene kind and set.
    pub fn meta(&self) -> &Meta {
        &self.meta
    }

    /// The sensor's frames in time order, only those whose file exists.
    pub fn frames(&self, sensor: Sensor) -> &[FrameRef] {
        &self.frames[sensor.index()]
    }

    /// The frame of `sensor` with RADIATE index `index`.
    pub fn frame(&self, sensor: Sensor, index: u32) -> Option<&FrameRef> {
        self.by_index[sensor.index()].get(&index).map(|&k| &self.frames[sensor.index()][k])
    }

    /// Decodes a frame straight into `buf`: images tightly packed (RGB8 for
    /// cameras, Gray8 for radar; other PNG colour types are converted), lidar
    /// as packed [`ecofusion_types::LidarPoint`]s. Fails if `buf` is too small.
    pub fn load_into(&self, f: &FrameRef, buf: &mut [u8]) -> Result<FrameShape, ReadError> {
        let _span = tracing::trace_span!("load_frame", sensor = %f.sensor, index = f.index).entered();
        match f.sensor {
            Sensor::Lidar => {
                let text = std::fs::read(&f.path).map_err(|e| ReadError::io(&f.path, e))?;
                let count = decode_lidar_csv(&f.path, &text, buf)?;
                Ok(FrameShape::Points { count })
            }
            Sensor::Radar => decode_png_into(&f.path, 1, buf),
            Sensor::CameraLeft | Sensor::CameraRight => decode_png_into(&f.path, 3, buf),
        }
    }

    /// The annotation tracks (`None` without `annotations/annotations.json`).
    pub fn tracks(&self) -> Option<&[Track]> {
        self.annotations.as_deref()
    }

    /// The objects annotated in radar frame `radar_index` (annotation entry
    /// `radar_index - 1`, as the SDK reads it). Tracks whose list is shorter are
    /// absent from that frame.
    pub fn radar_objects(&self, radar_index: u32) -> Result<Vec<RadarObject>, ReadError> {
        let Some(tracks) = &self.annotations else {
            return Err(ReadError::NoAnnotations { path: self.annotations_path.clone() });
        };
        if radar_index == 0 {
            return Err(ReadError::UnknownFrame { sensor: Sensor::Radar, index: 0 });
        }
        let slot = radar_index as usize - 1;
        let truth = self.truth.as_ref().and_then(|t| t.get(&(Sensor::Radar, radar_index)));
        Ok(tracks
            .iter()
            .filter_map(|t| {
                let b = t.bboxes.get(slot).copied().flatten()?;
                let position = b.position.map(|v| v as f32);
                let visible =
                    truth.and_then(|objs| objs.iter().find(|o| o.id == t.id)).map_or(1.0, |o| o.visible_fraction);
                Some(RadarObject {
                    id: t.id,
                    class: t.class,
                    position,
                    rotation_deg: b.rotation as f32,
                    difficult: radar_difficult(position, visible),
                })
            })
            .collect())
    }

    /// The simulator's boxes for one camera frame; `None` for real RADIATE
    /// (no [`SENSOR_TRUTH_FILE`]) or a frame it does not list.
    pub fn camera_boxes(&self, camera: Sensor, index: u32) -> Option<&[CameraBox]> {
        self.camera_boxes.get(&(camera, index)).map(Vec::as_slice)
    }

    /// The simulator's per-sensor truth for one frame of any sensor (BEV box
    /// at that frame's instant, visible fraction, lidar point count).
    pub fn sensor_truth(&self, sensor: Sensor, index: u32) -> Option<&[ObjectTruth]> {
        self.truth.as_ref()?.get(&(sensor, index)).map(Vec::as_slice)
    }

    /// RADIATE's synchronisation for radar frame `radar_index`: for each
    /// sensor, the existing frame whose timestamp is nearest `t − offset`
    /// ([`SYNC_OFFSET_NS`]), `t` the radar frame's time; ties go to the earlier
    /// frame. An unknown radar index gives no frames.
    pub fn sync(&self, radar_index: u32) -> SyncedFrames {
        let Some(radar) = self.frame(Sensor::Radar, radar_index) else {
            return SyncedFrames::default();
        };
        let t = radar.timestamp_ns as i128;
        let frames = std::array::from_fn(|i| {
            let target = t - SYNC_OFFSET_NS[i] as i128;
            self.frames[i].iter().min_by_key(|f| (f.timestamp_ns as i128 - target).abs()).cloned()
        });
        SyncedFrames { frames }
    }
}

impl Sequence {
    /// Everything the reader derives, as JSON, for comparing readers (the
    /// Python reader's test uses it through `ecofusion-sim inspect`): meta,
    /// per-sensor frame lists `[index, timestamp_ns]`, the synchronised
    /// frames of every radar frame, radar objects per radar frame and camera
    /// boxes per camera frame.
    ///
    /// A `serde_json::Value` on purpose: it is a dump for diffing two readers,
    /// keyed by sensor and frame index, which nothing reads back in Rust (the
    /// Python test compares it as a dict with its own reader's).
    pub fn summary_json(&self) -> serde_json::Value {
        use serde_json::json;
        let frames: serde_json::Map<String, serde_json::Value> = Sensor::ALL
            .into_iter()
            .map(|s| {
                (
                    s.name().to_owned(),
                    json!(self.frames(s).iter().map(|f| json!([f.index, f.timestamp_ns])).collect::<Vec<_>>()),
                )
            })
            .collect();
        let sync: Vec<_> = self
            .frames(Sensor::Radar)
            .iter()
            .map(|r| {
                let sf = self.sync(r.index);
                let m: serde_json::Map<String, serde_json::Value> =
                    Sensor::ALL.into_iter().map(|s| (s.name().to_owned(), json!(sf.get(s).map(|f| f.index)))).collect();
                serde_json::Value::Object(m)
            })
            .collect();
        let radar_objects: serde_json::Map<String, serde_json::Value> = self
            .frames(Sensor::Radar)
            .iter()
            .map(|r| {
                let objs = self.radar_objects(r.index).unwrap_or_default();
                let v: Vec<_> = objs
                    .iter()
                    .map(|o| json!({"id": o.id, "class_name": o.class.name(), "position": o.position, "rotation": o.rotation_deg, "difficult": o.difficult}))
                    .collect();
                (r.index.to_string(), json!(v))
            })
            .collect();
        let mut camera_boxes = serde_json::Map::new();
        for s in [Sensor::CameraLeft, Sensor::CameraRight] {
            let m: serde_json::Map<String, serde_json::Value> = self
                .frames(s)
                .iter()
                .filter_map(|f| {
                    let b = self.camera_boxes(s, f.index)?;
                    let v: Vec<_> = b
                        .iter()
                        .map(|c| json!({"id": c.id, "class_name": c.class.name(), "bbox": c.bbox, "difficult": c.difficult}))
                        .collect();
                    Some((f.index.to_string(), json!(v)))
                })
                .collect();
            camera_boxes.insert(s.name().to_owned(), serde_json::Value::Object(m));
        }
        json!({
            "meta": {"name": self.meta.name, "type": self.meta.scene.name(), "set": self.meta.set},
            "frames": frames,
            "sync": sync,
            "radar_objects": radar_objects,
            "camera_boxes": camera_boxes,
        })
    }
}

fn read_meta(dir: &Path) -> Result<Meta, ReadError> {
    let path = dir.join("meta.json");
    let folder_name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    if !path.is_file() {
        let prefix = folder_name.split('_').next().unwrap_or("");
        let scene = prefix.parse::<SceneKind>().map_err(|_| ReadError::Missing {
            path: path.clone(),
            what: "meta.json (and the folder name does not start with a scene kind)",
        })?;
        return Ok(Meta { name: folder_name, scene, set: String::new() });
    }
    #[derive(Deserialize)]
    struct Raw {
        name: Option<String>,
        #[serde(rename = "type")]
        kind: SceneKind,
        #[serde(default)]
        set: String,
    }
    let text = std::fs::read_to_string(&path).map_err(|e| ReadError::io(&path, e))?;
    let raw: Raw = serde_json::from_str(&text).map_err(|e| ReadError::json(&path, &e))?;
    Ok(Meta { name: raw.name.unwrap_or(folder_name), scene: raw.kind, set: raw.set })
}

fn list_frames(dir: &Path, sensor: Sensor) -> Result<Vec<FrameRef>, ReadError> {
    let folder = dir.join(sensor.radiate_folder());
    if !folder.is_dir() {
        return Err(ReadError::Missing { path: folder, what: "sensor folder" });
    }
    let mut stamps_path = dir.join(format!("{}.txt", sensor.radiate_folder()));
    if !stamps_path.is_file() && sensor == Sensor::CameraRight {
        // The SDK reads the right camera through the left camera's timestamps.
        stamps_path = dir.join(format!("{}.txt", Sensor::CameraLeft.radiate_folder()));
    }
    if !stamps_path.is_file() {
        return Err(ReadError::Missing { path: stamps_path, what: "timestamp file" });
    }
    let stamps = read_timestamps(&stamps_path)?;
    let ext = frame_ext(sensor);
    let mut out: Vec<FrameRef> = stamps
        .into_iter()
        .filter_map(|s| {
            let path = folder.join(format!("{:06}.{ext}", s.index));
            path.is_file().then_some(FrameRef { sensor, index: s.index, timestamp_ns: s.time_ns, path })
        })
        .collect();
    out.sort_by_key(|f| (f.timestamp_ns, f.index));
    out.dedup_by_key(|f| f.index);
    Ok(out)
}
