//! The messages a recording holds, as JSON values with their JSON schemas.
//!
//! Foxglove recognises its well-known schemas by name (`foxglove.CompressedImage`,
//! `foxglove.ImageAnnotations`, `foxglove.PointCloud`) and reads JSON messages
//! whose fields follow them; byte fields are base64 strings and times are
//! `{sec, nsec}` objects. The project's own messages (`ecofusion.Decision`,
//! `ecofusion.ClockGatingAdvisory`, `ecofusion.SensorStatus`) follow the
//! same conventions so Foxglove's raw-message and plot panels read them.
//!
//! Every builder is pure: wire message in, JSON out. Non-finite floats become
//! `null` (JSON has no NaN) and unknown codes become `null` or are skipped,
//! never a panic.

use super::RecordError;
use base64::Engine as _;
use ecofusion_types::trace::{Excluded, StageKey, TraceFrame};
use ecofusion_types::wire::NO_FRAME;
use ecofusion_types::{
    ClockGatingAdvisory, DetectionFrame, Encoding, FrameHeader, ObjectClass, Sensor, SensorSet, SensorStatus,
};
use serde_json::{Value, json};

/// Schema name of camera and radar images.
pub const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";
/// Schema name of the fused boxes drawn on the right camera's image.
pub const IMAGE_ANNOTATIONS: &str = "foxglove.ImageAnnotations";
/// Schema name of lidar point clouds.
pub const POINT_CLOUD: &str = "foxglove.PointCloud";
/// Schema name of the per-cycle decision of the service.
pub const DECISION: &str = "ecofusion.Decision";
/// Schema name of a service cycle's trace.
pub const TRACE: &str = "ecofusion.CycleTrace";
/// Schema name of the clock-gating advisory.
pub const ADVISORY: &str = "ecofusion.ClockGatingAdvisory";
/// Schema name of a driver's status.
pub const SENSOR_STATUS: &str = "ecofusion.SensorStatus";
/// The MCAP schema encoding of every schema here.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// The MCAP message encoding of every message here.
pub const MESSAGE_ENCODING: &str = "json";

/// `LINE_LOOP` in `foxglove.PointsAnnotationType`.
pub const LINE_LOOP: u32 = 2;

/// Foxglove `time` (`{sec, nsec}`) of a nanosecond timestamp.
///
/// ```
/// let t = ecofusion_client::record::foxglove::time(3_000_000_007);
/// assert_eq!(t["sec"], 3);
/// assert_eq!(t["nsec"], 7);
/// ```
pub fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn num(x: f32) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

fn base64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

fn sensor_names(bits: u32) -> Vec<&'static str> {
    SensorSet::from_bits(bits).iter().map(Sensor::name).collect()
}

/// The Foxglove `frame_id` of a sensor's data (its name: `camera_right`, `radar`, ...).
pub fn frame_id(sensor: Sensor) -> &'static str {
    sensor.name()
}

/// How images are compressed into `foxglove.CompressedImage`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    /// Lossless PNG (fast compression). The README's measured recording of
    /// the default topics: 8.2 MB/s, against 0.99 MB/s with JPEG.
    Png,
    /// Baseline JPEG at this quality (1-100); 80 by default.
    Jpeg(u8),
}

impl ImageFormat {
    /// The `format` field Foxglove reads (`png`, `jpeg`).
    pub const fn name(self) -> &'static str {
        match self {
            ImageFormat::Png => "png",
            ImageFormat::Jpeg(_) => "jpeg",
        }
    }
}

impl std::str::FromStr for ImageFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "png" => Ok(ImageFormat::Png),
            "jpeg" | "jpg" => Ok(ImageFormat::Jpeg(80)),
            _ => Err(format!("unknown image format `{s}` (expected png or jpeg)")),
        }
    }
}

/// The tightly packed pixel rows of a `Gray8` or `Rgb8` frame (borrowed when
/// the stride has no padding), with channels per pixel. A header that does
/// not describe the payload (wrong encoding, zero or oversized geometry,
/// short payload) is an error.
fn packed_rows<'a>(
    header: &FrameHeader,
    payload: &'a [u8],
) -> Result<(std::borrow::Cow<'a, [u8]>, usize), RecordError> {
    let bad = |why: &str| RecordError::BadFrame(format!("{why}: {header:?}, {} payload bytes", payload.len()));
    let bpp = match header.encoding() {
        Ok(Encoding::Rgb8) => 3usize,
        Ok(Encoding::Gray8) => 1usize,
        _ => return Err(bad("not an 8-bit image")),
    };
    let (w, h, stride) = (header.width as usize, header.height as usize, header.stride as usize);
    let row = w.checked_mul(bpp).ok_or_else(|| bad("width overflows"))?;
    if w == 0 || h == 0 || stride < row {
        return Err(bad("empty image or stride below the row length"));
    }
    let need = stride.checked_mul(h - 1).and_then(|n| n.checked_add(row)).ok_or_else(|| bad("size overflows"))?;
    if payload.len() < need {
        return Err(bad("payload shorter than the header says"));
    }
    if stride == row {
        return Ok((std::borrow::Cow::Borrowed(&payload[..row * h]), bpp));
    }
    let mut packed = Vec::with_capacity(row * h);
    for y in 0..h {
        packed.extend_from_slice(&payload[y * stride..y * stride + row]);
    }
    Ok((std::borrow::Cow::Owned(packed), bpp))
}

/// Encodes a `Gray8` or `Rgb8` frame as PNG (fast compression), honouring
/// the header's row stride. A header that does not describe the payload is
/// an error.
///
/// ```
/// use ecofusion_types::{FrameHeader, Sensor};
/// let h = FrameHeader::image(Sensor::Radar, 1, 0, 4, 2);
/// let png = ecofusion_client::record::foxglove::encode_png(&h, &[7u8; 8]).unwrap();
/// assert_eq!(&png[1..4], b"PNG");
/// ```
pub fn encode_png(header: &FrameHeader, payload: &[u8]) -> Result<Vec<u8>, RecordError> {
    let (rows, bpp) = packed_rows(header, payload)?;
    let color = if bpp == 3 { png::ColorType::Rgb } else { png::ColorType::Grayscale };
    let enc_err = |e: png::EncodingError| RecordError::Encode(e.to_string());
    let mut out = Vec::with_capacity(rows.len() / 2);
    let mut enc = png::Encoder::new(&mut out, header.width, header.height);
    enc.set_color(color);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let mut wr = enc.write_header().map_err(enc_err)?;
    wr.write_image_data(&rows).map_err(enc_err)?;
    wr.finish().map_err(enc_err)?;
    Ok(out)
}

/// Encodes a `Gray8` or `Rgb8` frame as baseline JPEG at `quality` (1-100),
/// honouring the header's row stride. Images wider or taller than 65535
/// pixels, or headers that do not describe the payload, are errors.
///
/// ```
/// use ecofusion_types::{FrameHeader, Sensor};
/// let h = FrameHeader::image(Sensor::CameraRight, 1, 0, 8, 8);
/// let jpg = ecofusion_client::record::foxglove::encode_jpeg(&h, &[90u8; 192], 80).unwrap();
/// assert_eq!(&jpg[..2], &[0xFF, 0xD8]);
/// ```
pub fn encode_jpeg(header: &FrameHeader, payload: &[u8], quality: u8) -> Result<Vec<u8>, RecordError> {
    let (rows, bpp) = packed_rows(header, payload)?;
    let (Ok(w), Ok(h)) = (u16::try_from(header.width), u16::try_from(header.height)) else {
        return Err(RecordError::BadFrame(format!("too large for JPEG: {}x{}", header.width, header.height)));
    };
    let color = if bpp == 3 { jpeg_encoder::ColorType::Rgb } else { jpeg_encoder::ColorType::Luma };
    let mut out = Vec::with_capacity(rows.len() / 8);
    jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100))
        .encode(&rows, w, h, color)
        .map_err(|e| RecordError::Encode(e.to_string()))?;
    Ok(out)
}

/// Encodes a frame in `format` (see [`encode_png`], [`encode_jpeg`]).
pub fn encode_image(header: &FrameHeader, payload: &[u8], format: ImageFormat) -> Result<Vec<u8>, RecordError> {
    match format {
        ImageFormat::Png => encode_png(header, payload),
        ImageFormat::Jpeg(q) => encode_jpeg(header, payload, q),
    }
}

/// A `foxglove.CompressedImage` message.
///
/// ```
/// let m = ecofusion_client::record::foxglove::compressed_image("camera_right", 5, "png", b"abc");
/// assert_eq!(m["frame_id"], "camera_right");
/// assert_eq!(m["data"], "YWJj");
/// ```
pub fn compressed_image(frame_id: &str, timestamp_ns: u64, format: &str, data: &[u8]) -> Value {
    json!({"timestamp": time(timestamp_ns), "frame_id": frame_id, "data": base64(data), "format": format})
}

/// A `foxglove.PointCloud` of a lidar frame: the payload's
/// `x, y, z, intensity` (f32) and `ring` (u32) fields as they lie on the wire
/// (20-byte stride, little-endian), identity pose in the lidar's frame.
pub fn point_cloud(frame_id: &str, header: &FrameHeader, payload: &[u8]) -> Result<Value, RecordError> {
    let stride = Encoding::PointsXyzir.bytes_per_element();
    let need = header.expected_payload_len().filter(|_| matches!(header.encoding(), Ok(Encoding::PointsXyzir)));
    let n = match need {
        Some(n) if n <= payload.len() => n,
        _ => {
            return Err(RecordError::BadFrame(format!(
                "not a point cloud of the declared size: {header:?}, {} payload bytes",
                payload.len()
            )));
        }
    };
    let field = |name: &str, offset: usize, ty: u32| json!({"name": name, "offset": offset, "type": ty});
    const FLOAT32: u32 = 7;
    const UINT32: u32 = 5;
    Ok(json!({
        "timestamp": time(header.capture_time_ns),
        "frame_id": frame_id,
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "point_stride": stride,
        "fields": [
            field("x", 0, FLOAT32), field("y", 4, FLOAT32), field("z", 8, FLOAT32),
            field("intensity", 12, FLOAT32), field("ring", 16, UINT32),
        ],
        "data": base64(&payload[..n]),
    }))
}

/// RGBA colour of a class (one hue per class; unknown labels grey).
pub fn class_color(label: u32) -> [f32; 4] {
    const PALETTE: [[f32; 4]; 8] = [
        [0.12, 0.47, 0.71, 1.0], // car: blue
        [1.00, 0.50, 0.05, 1.0], // van: orange
        [0.17, 0.63, 0.17, 1.0], // truck: green
        [0.84, 0.15, 0.16, 1.0], // bus: red
        [0.58, 0.40, 0.74, 1.0], // motorbike: purple
        [0.55, 0.34, 0.29, 1.0], // bicycle: brown
        [0.89, 0.47, 0.76, 1.0], // pedestrian: pink
        [0.74, 0.74, 0.13, 1.0], // group of pedestrians: olive
    ];
    match ObjectClass::try_from(label) {
        Ok(c) => PALETTE[(c.label() as usize - 1) % PALETTE.len()],
        Err(_) => [0.5, 0.5, 0.5, 1.0],
    }
}

fn color(c: [f32; 4]) -> Value {
    json!({"r": c[0], "g": c[1], "b": c[2], "a": c[3]})
}

/// A `foxglove.ImageAnnotations` message of a detection frame: per fused box
/// one `LINE_LOOP` points annotation (colour by class) and one text label
/// (`class score [branches]`), all stamped `image_time_ns` (the capture time
/// of the image they belong to). Boxes with non-finite corners are skipped.
///
/// ```
/// use ecofusion_types::{Detection, DetectionFrame};
/// let mut f = DetectionFrame::default();
/// f.push(Detection { x1: 1.0, y1: 2.0, x2: 3.0, y2: 4.0, score: 0.5, label: 1, branch_mask: 1, reserved: 0 }).unwrap();
/// let a = ecofusion_client::record::foxglove::image_annotations(&f, 9);
/// assert_eq!(a["points"][0]["points"].as_array().unwrap().len(), 4);
/// assert_eq!(a["texts"][0]["text"], "car 0.50 [radar]");
/// ```
pub fn image_annotations(frame: &DetectionFrame, image_time_ns: u64) -> Value {
    let t = time(image_time_ns);
    let mut points = Vec::new();
    let mut texts = Vec::new();
    for d in frame.detections() {
        if ![d.x1, d.y1, d.x2, d.y2].iter().all(|v| v.is_finite()) {
            continue;
        }
        let c = class_color(d.label);
        let class = d.class().map(ObjectClass::name).unwrap_or("unknown");
        let score = if d.score.is_finite() { d.score } else { 0.0 };
        let branches = d.branches().to_string();
        let corner = |x: f32, y: f32| json!({"x": x, "y": y});
        points.push(json!({
            "timestamp": t,
            "type": LINE_LOOP,
            "points": [corner(d.x1, d.y1), corner(d.x2, d.y1), corner(d.x2, d.y2), corner(d.x1, d.y2)],
            "outline_color": color(c),
            "outline_colors": [],
            "fill_color": color([c[0], c[1], c[2], 0.0]),
            "thickness": 2.0,
            "metadata": [
                {"key": "class", "value": class},
                {"key": "score", "value": format!("{score:.3}")},
                {"key": "branches", "value": branches},
            ],
        }));
        texts.push(json!({
            "timestamp": t,
            "position": {"x": d.x1.min(d.x2), "y": (d.y1.min(d.y2) - 2.0).max(10.0)},
            "text": format!("{class} {score:.2} [{branches}]"),
            "font_size": 12.0,
            "text_color": color([1.0, 1.0, 1.0, 1.0]),
            "background_color": color([c[0], c[1], c[2], 0.7]),
            "metadata": [],
        }));
    }
    json!({"circles": [], "points": points, "texts": texts})
}

/// Name of a `DetectionFrame::gate` code ([`ecofusion_types::GateKind`]).
pub fn gate_name(code: u32) -> Option<&'static str> {
    ecofusion_types::GateKind::try_from(code).ok().map(ecofusion_types::GateKind::name)
}

/// An `ecofusion.Decision`: what the service decided in one cycle.
///
/// ```
/// use ecofusion_types::DetectionFrame;
/// let d = ecofusion_client::record::foxglove::decision(&DetectionFrame { cycle: 4, ..Default::default() });
/// assert_eq!(d["cycle"], 4);
/// assert!(d["configuration"].is_null() && d["predicted_loss"].is_null());
/// ```
pub fn decision(f: &DetectionFrame) -> Value {
    let mut capture = serde_json::Map::new();
    for s in Sensor::ALL {
        let t = f.capture_time_ns[s.index()];
        capture.insert(s.name().into(), if t == NO_FRAME { Value::Null } else { json!(t) });
    }
    json!({
        "timestamp": time(f.publish_time_ns),
        "cycle": f.cycle,
        "configuration": if f.configuration == u32::MAX { Value::Null } else { json!(f.configuration) },
        "branches": f.branches().iter().map(|b| b.name()).collect::<Vec<_>>(),
        "gate": gate_name(f.gate),
        "predicted_loss": num(f.predicted_loss),
        "energy_j": num(f.energy_j),
        "latency_ms": num(f.latency_ms),
        "deadline_met": f.deadline_met != 0,
        "sensors_used": sensor_names(f.sensors_used),
        "sensors_gated": sensor_names(f.sensors_gated),
        "scene": f.scene().map(|s| s.name()),
        "num_detections": f.detections().len(),
        "capture_time_ns": capture,
    })
}

/// An `ecofusion.CycleTrace`: a cycle's stages in order, each stage's
/// duration by name (`stages_ms`, for a plot panel), the overrun stage and
/// the decision, with how many configurations each reason left out.
///
/// ```
/// use ecofusion_types::trace::{Excluded, StageKey, TraceFrame};
/// use ecofusion_types::Branch;
/// let mut t = TraceFrame { cycle: 5, publish_time_ns: 2_000_000_001, ..Default::default() };
/// t.push(StageKey::branch(Branch::Radar), 0.5, 12.5).unwrap();
/// t.set_excluded(0, Excluded::Gated);
/// let j = ecofusion_client::record::foxglove::trace(&t);
/// assert_eq!(j["stages_ms"]["branch radar"], 12.5);
/// assert_eq!(j["excluded"]["gated"], 1);
/// assert!(j["overrun"].is_null() && j["chosen"].is_null());
/// ```
pub fn trace(t: &TraceFrame) -> Value {
    let idx = |v: u32| if v == u32::MAX { Value::Null } else { json!(v) };
    let mut by_name = serde_json::Map::new();
    for s in t.stages() {
        let name = s.key.to_string();
        let sum = by_name.get(&name).and_then(Value::as_f64).unwrap_or(0.0) + f64::from(s.ms);
        by_name.insert(name, json!(sum));
    }
    let mut excluded = serde_json::Map::new();
    for i in 0..(t.num_configurations as usize).min(ecofusion_types::trace::MAX_CONFIGURATIONS) {
        let name = t.excluded(i).map_or("unknown", Excluded::name);
        let n = excluded.get(name).and_then(Value::as_u64).unwrap_or(0) + 1;
        excluded.insert(name.into(), json!(n));
    }
    json!({
        "timestamp": time(t.publish_time_ns),
        "cycle": t.cycle,
        "total_ms": num(t.total_ms),
        "stages": t.stages().iter().map(|s| json!({"stage": s.key.to_string(), "start_ms": num(s.start_ms), "ms": num(s.ms)})).collect::<Vec<_>>(),
        "stages_ms": by_name,
        "overrun": if t.overrun == StageKey::NONE { Value::Null } else { json!(t.overrun.to_string()) },
        "decided": t.decided != 0,
        "chosen": idx(t.chosen),
        "best": idx(t.best),
        "wanted": idx(t.wanted),
        "excluded": excluded,
    })
}

/// An `ecofusion.ClockGatingAdvisory`.
///
/// ```
/// use ecofusion_types::{ClockGatingAdvisory, Sensor, SensorSet};
/// let a = ClockGatingAdvisory { gated: SensorSet::EMPTY.with(Sensor::Lidar).bits(), ..Default::default() };
/// assert_eq!(ecofusion_client::record::foxglove::advisory(&a)["gated"][0], "lidar");
/// ```
pub fn advisory(a: &ClockGatingAdvisory) -> Value {
    json!({
        "timestamp": time(a.issued_ns),
        "sequence": a.sequence,
        "lease_ns": a.lease_ns,
        "expires": time(a.expires_ns()),
        "gated": sensor_names(a.gated),
        "probe": a.probe != 0,
    })
}

/// An `ecofusion.SensorStatus`.
pub fn sensor_status(s: &SensorStatus) -> Value {
    json!({
        "timestamp": time(s.time_ns),
        "sensor": s.sensor().map(Sensor::name).ok(),
        "measuring": s.measuring != 0,
        "motor_running": s.motor_running != 0,
        "frames_sent": s.frames_sent,
        "frames_suppressed": s.frames_suppressed,
        "last_sequence": s.last_sequence,
        "measuring_energy_j": if s.measuring_energy_j.is_finite() { json!(s.measuring_energy_j) } else { Value::Null },
        "motor_energy_j": if s.motor_energy_j.is_finite() { json!(s.motor_energy_j) } else { Value::Null },
    })
}

// ---- schemas ----------------------------------------------------------------

fn time_schema(what: &str) -> Value {
    json!({
        "type": "object", "title": "time", "description": what,
        "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
    })
}

fn color_schema(what: &str) -> Value {
    let c = |n: &str| json!({"type": "number", "description": format!("{n} value between 0 and 1")});
    json!({
        "title": "foxglove.Color", "description": what, "type": "object",
        "properties": {"r": c("Red"), "g": c("Green"), "b": c("Blue"), "a": c("Alpha")},
        "required": ["r", "g", "b", "a"],
    })
}

fn point2_schema(what: &str) -> Value {
    json!({
        "title": "foxglove.Point2", "description": what, "type": "object",
        "properties": {"x": {"type": "number"}, "y": {"type": "number"}}, "required": ["x", "y"],
    })
}

fn key_values_schema() -> Value {
    json!({
        "type": "array",
        "items": {
            "title": "foxglove.KeyValuePair", "type": "object",
            "properties": {"key": {"type": "string"}, "value": {"type": "string"}}, "required": ["key", "value"],
        },
    })
}

fn nullable(ty: &str) -> Value {
    json!({"type": [ty, "null"]})
}

fn sensor_list() -> Value {
    json!({"type": "array", "items": {"type": "string"}})
}

/// The JSON schema (MCAP encoding `jsonschema`) of a schema named here, or
/// `None` for an unknown name. Foxglove's schemas carry the fields of its
/// published definitions that the recorder writes.
///
/// ```
/// use ecofusion_client::record::foxglove::{schema, COMPRESSED_IMAGE};
/// assert_eq!(schema(COMPRESSED_IMAGE).unwrap()["title"], COMPRESSED_IMAGE);
/// assert!(schema("nope").is_none());
/// ```
pub fn schema(name: &str) -> Option<Value> {
    let s = match name {
        COMPRESSED_IMAGE => json!({
            "title": COMPRESSED_IMAGE, "description": "A compressed image", "type": "object",
            "properties": {
                "timestamp": time_schema("Timestamp of image"),
                "frame_id": {"type": "string", "description": "Frame of reference for the image"},
                "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
                "format": {"type": "string", "description": "Image format: `jpeg`, `png`, `webp` or `avif`"},
            },
            "required": ["timestamp", "frame_id", "data", "format"],
        }),
        IMAGE_ANNOTATIONS => json!({
            "title": IMAGE_ANNOTATIONS, "description": "Array of annotations for a 2D image", "type": "object",
            "properties": {
                "circles": {"type": "array", "items": {
                    "title": "foxglove.CircleAnnotation", "type": "object",
                    "properties": {
                        "timestamp": time_schema("Timestamp of circle"),
                        "position": point2_schema("Center of the circle"),
                        "diameter": {"type": "number"}, "thickness": {"type": "number"},
                        "fill_color": color_schema("Fill color"), "outline_color": color_schema("Outline color"),
                    },
                    "required": ["timestamp", "position", "diameter", "thickness", "fill_color", "outline_color"],
                }},
                "points": {"type": "array", "items": {
                    "title": "foxglove.PointsAnnotation", "type": "object",
                    "properties": {
                        "timestamp": time_schema("Timestamp of annotation"),
                        "type": {"title": "foxglove.PointsAnnotationType", "oneOf": [
                            {"title": "UNKNOWN", "const": 0}, {"title": "POINTS", "const": 1},
                            {"title": "LINE_LOOP", "const": 2}, {"title": "LINE_STRIP", "const": 3},
                            {"title": "LINE_LIST", "const": 4},
                        ]},
                        "points": {"type": "array", "items": point2_schema("A point in image pixels")},
                        "outline_color": color_schema("Outline color"),
                        "outline_colors": {"type": "array", "items": color_schema("Per-segment color")},
                        "fill_color": color_schema("Fill color"),
                        "thickness": {"type": "number", "description": "Stroke thickness in pixels"},
                        "metadata": key_values_schema(),
                    },
                    "required": ["timestamp", "type", "points", "outline_color", "outline_colors", "fill_color", "thickness"],
                }},
                "texts": {"type": "array", "items": {
                    "title": "foxglove.TextAnnotation", "type": "object",
                    "properties": {
                        "timestamp": time_schema("Timestamp of annotation"),
                        "position": point2_schema("Bottom-left origin of the text label"),
                        "text": {"type": "string"}, "font_size": {"type": "number"},
                        "text_color": color_schema("Text color"), "background_color": color_schema("Background fill color"),
                        "metadata": key_values_schema(),
                    },
                    "required": ["timestamp", "position", "text", "font_size", "text_color", "background_color"],
                }},
            },
            "required": ["circles", "points", "texts"],
        }),
        POINT_CLOUD => {
            let v3 = json!({"title": "foxglove.Vector3", "type": "object",
                "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}, "required": ["x", "y", "z"]});
            let q = json!({"title": "foxglove.Quaternion", "type": "object",
                "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}},
                "required": ["x", "y", "z", "w"]});
            json!({
                "title": POINT_CLOUD, "description": "A collection of N-dimensional points", "type": "object",
                "properties": {
                    "timestamp": time_schema("Timestamp of point cloud"),
                    "frame_id": {"type": "string"},
                    "pose": {"title": "foxglove.Pose", "type": "object", "properties": {"position": v3, "orientation": q},
                        "required": ["position", "orientation"]},
                    "point_stride": {"type": "integer", "minimum": 0},
                    "fields": {"type": "array", "items": {
                        "title": "foxglove.PackedElementField", "type": "object",
                        "properties": {"name": {"type": "string"}, "offset": {"type": "integer", "minimum": 0},
                            "type": {"title": "foxglove.NumericType", "oneOf": [
                                {"title": "UNKNOWN", "const": 0}, {"title": "UINT8", "const": 1}, {"title": "INT8", "const": 2},
                                {"title": "UINT16", "const": 3}, {"title": "INT16", "const": 4}, {"title": "UINT32", "const": 5},
                                {"title": "INT32", "const": 6}, {"title": "FLOAT32", "const": 7}, {"title": "FLOAT64", "const": 8},
                            ]}},
                        "required": ["name", "offset", "type"],
                    }},
                    "data": {"type": "string", "contentEncoding": "base64"},
                },
                "required": ["timestamp", "frame_id", "pose", "point_stride", "fields", "data"],
            })
        }
        DECISION => json!({
            "title": DECISION, "type": "object",
            "description": "One EcoFusion service cycle: the configuration chosen and what it cost",
            "properties": {
                "timestamp": time_schema("Publish time of the cycle's detections (CLOCK_MONOTONIC)"),
                "cycle": {"type": "integer", "minimum": 0},
                "configuration": {"type": ["integer", "null"], "description": "Index in the pack's configurations"},
                "branches": {"type": "array", "items": {"type": "string"}, "description": "Branches run"},
                "gate": {"type": ["string", "null"], "description": "knowledge, deep, attention, loss or fixed"},
                "predicted_loss": nullable("number"),
                "energy_j": nullable("number"),
                "latency_ms": nullable("number"),
                "deadline_met": {"type": "boolean"},
                "sensors_used": sensor_list(),
                "sensors_gated": sensor_list(),
                "scene": nullable("string"),
                "num_detections": {"type": "integer", "minimum": 0},
                "capture_time_ns": {"type": "object", "additionalProperties": nullable("integer"),
                    "description": "Capture time of each sensor's frame used, null where none"},
            },
            "required": ["timestamp", "cycle", "configuration", "branches", "gate", "predicted_loss", "energy_j",
                "latency_ms", "deadline_met", "sensors_used", "sensors_gated", "scene", "num_detections"],
        }),
        TRACE => json!({
            "title": TRACE, "type": "object",
            "description": "One EcoFusion service cycle's stages, overrun and decision",
            "properties": {
                "timestamp": time_schema("Publish time of the trace (CLOCK_MONOTONIC)"),
                "cycle": {"type": "integer", "minimum": 0},
                "total_ms": nullable("number"),
                "stages": {"type": "array", "items": {"type": "object", "properties": {
                    "stage": {"type": "string"}, "start_ms": nullable("number"), "ms": nullable("number")},
                    "required": ["stage", "start_ms", "ms"]}},
                "stages_ms": {"type": "object", "additionalProperties": {"type": "number"},
                    "description": "Duration of each stage by name, ms"},
                "overrun": {"type": ["string", "null"], "description": "The stage the deadline cut short"},
                "decided": {"type": "boolean"},
                "chosen": {"type": ["integer", "null"]},
                "best": {"type": ["integer", "null"]},
                "wanted": {"type": ["integer", "null"]},
                "excluded": {"type": "object", "additionalProperties": {"type": "integer"},
                    "description": "How many configurations each reason left out (candidate: how many were candidates)"},
            },
            "required": ["timestamp", "cycle", "total_ms", "stages", "stages_ms", "overrun", "decided", "chosen",
                "best", "wanted", "excluded"],
        }),
        ADVISORY => json!({
            "title": ADVISORY, "type": "object", "description": "Which sensors should stop measuring, and until when",
            "properties": {
                "timestamp": time_schema("Issue time (CLOCK_MONOTONIC)"),
                "sequence": {"type": "integer", "minimum": 0},
                "lease_ns": {"type": "integer", "minimum": 0},
                "expires": time_schema("When the lease runs out"),
                "gated": sensor_list(),
                "probe": {"type": "boolean"},
            },
            "required": ["timestamp", "sequence", "lease_ns", "expires", "gated", "probe"],
        }),
        SENSOR_STATUS => json!({
            "title": SENSOR_STATUS, "type": "object", "description": "What a sensor driver is doing and what it spent",
            "properties": {
                "timestamp": time_schema("Publish time (CLOCK_MONOTONIC)"),
                "sensor": nullable("string"),
                "measuring": {"type": "boolean"},
                "motor_running": {"type": "boolean"},
                "frames_sent": {"type": "integer", "minimum": 0},
                "frames_suppressed": {"type": "integer", "minimum": 0},
                "last_sequence": {"type": "integer", "minimum": 0},
                "measuring_energy_j": nullable("number"),
                "motor_energy_j": nullable("number"),
            },
            "required": ["timestamp", "sensor", "measuring", "motor_running", "frames_sent", "frames_suppressed",
                "last_sequence", "measuring_energy_j", "motor_energy_j"],
        }),
        _ => return None,
    };
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ecofusion_types::Detection;

    fn required_present(schema_name: &str, msg: &Value) {
        let s = schema(schema_name).unwrap();
        for r in s["required"].as_array().unwrap() {
            let k = r.as_str().unwrap();
            assert!(msg.get(k).is_some(), "{schema_name}: `{k}` missing in {msg}");
        }
    }

    #[test]
    fn png_round_trip_honours_stride() {
        // 3x2 RGB with a 2-byte pad per row.
        let mut h = FrameHeader::image(Sensor::CameraRight, 1, 10, 3, 2);
        h.stride = 11;
        let payload: Vec<u8> = (0..22).collect();
        let png = encode_png(&h, &payload).unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(png));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height, info.color_type), (3, 2, png::ColorType::Rgb));
        let want: Vec<u8> = (0..9).chain(11..20).collect();
        assert_eq!(&buf[..info.buffer_size()], &want[..]);
    }

    #[test]
    fn jpeg_of_rgb_and_gray_frames() {
        let mut h = FrameHeader::image(Sensor::CameraRight, 1, 10, 16, 8);
        h.stride = 50; // 2 bytes of padding per row
        let payload: Vec<u8> = (0..400).map(|i| (i % 251) as u8).collect();
        let jpg = encode_image(&h, &payload, ImageFormat::Jpeg(80)).unwrap();
        assert_eq!((&jpg[..2], &jpg[jpg.len() - 2..]), (&[0xFF, 0xD8][..], &[0xFF, 0xD9][..]));
        let g = FrameHeader::image(Sensor::Radar, 1, 10, 16, 16);
        assert!(encode_jpeg(&g, &[128; 256], 80).is_ok());
        assert!(encode_jpeg(&g, &[128; 255], 80).is_err());
        let mut wide = g;
        wide.width = 70_000;
        wide.stride = 70_000;
        assert!(encode_jpeg(&wide, &vec![0; 70_000 * 16], 80).is_err());
        assert_eq!("jpeg".parse::<ImageFormat>().map(ImageFormat::name), Ok("jpeg"));
        assert!("gif".parse::<ImageFormat>().is_err());
    }

    #[test]
    fn bad_frames_are_errors_not_panics() {
        let h = FrameHeader::image(Sensor::Radar, 1, 0, 4, 4);
        assert!(matches!(encode_png(&h, &[0; 15]), Err(RecordError::BadFrame(_))));
        let mut z = h;
        z.width = 0;
        assert!(encode_png(&z, &[]).is_err());
        let mut huge = h;
        huge.width = u32::MAX;
        huge.height = u32::MAX;
        huge.stride = u32::MAX;
        assert!(encode_png(&huge, &[0; 16]).is_err());
        let p = FrameHeader::points(Sensor::Lidar, 1, 0, 3);
        assert!(encode_png(&p, &[0; 60]).is_err());
        assert!(point_cloud("lidar", &p, &[0; 59]).is_err());
        assert!(point_cloud("lidar", &h, &[0; 16]).is_err());
    }

    #[test]
    fn point_cloud_carries_the_wire_bytes() {
        let h = FrameHeader::points(Sensor::Lidar, 1, 2_500_000_000, 2);
        let payload: Vec<u8> = (0..40).collect();
        let m = point_cloud("lidar", &h, &payload).unwrap();
        required_present(POINT_CLOUD, &m);
        assert_eq!(m["point_stride"], 20);
        assert_eq!(m["timestamp"], json!({"sec": 2, "nsec": 500_000_000}));
        let data = base64::engine::general_purpose::STANDARD.decode(m["data"].as_str().unwrap()).unwrap();
        assert_eq!(data, payload);
        assert_eq!(m["fields"][4]["name"], "ring");
    }

    #[test]
    fn annotations_one_loop_and_label_per_finite_box() {
        let mut f = DetectionFrame::default();
        let d =
            Detection { x1: 10.0, y1: 20.0, x2: 30.0, y2: 60.0, score: 0.8, label: 7, branch_mask: 0b11, reserved: 0 };
        f.push(d).unwrap();
        f.push(Detection { x1: f32::NAN, ..d }).unwrap();
        f.push(Detection { label: 99, ..d }).unwrap();
        let a = image_annotations(&f, 1_000_000_001);
        required_present(IMAGE_ANNOTATIONS, &a);
        let pts = a["points"].as_array().unwrap();
        assert_eq!(pts.len(), 2, "the NaN box is skipped");
        required_present_item(IMAGE_ANNOTATIONS, "points", &pts[0]);
        assert_eq!(pts[0]["type"], LINE_LOOP);
        assert_eq!(pts[0]["points"][2], json!({"x": 30.0, "y": 60.0}));
        assert_eq!(pts[0]["timestamp"], json!({"sec": 1, "nsec": 1}));
        let texts = a["texts"].as_array().unwrap();
        required_present_item(IMAGE_ANNOTATIONS, "texts", &texts[0]);
        assert!(texts[0]["text"].as_str().unwrap().starts_with("pedestrian 0.80"));
        assert!(texts[1]["text"].as_str().unwrap().starts_with("unknown"));
        assert_ne!(pts[0]["outline_color"], pts[1]["outline_color"]);
    }

    fn required_present_item(schema_name: &str, list: &str, item: &Value) {
        let s = schema(schema_name).unwrap();
        for r in s["properties"][list]["items"]["required"].as_array().unwrap() {
            let k = r.as_str().unwrap();
            assert!(item.get(k).is_some(), "{schema_name}.{list}: `{k}` missing in {item}");
        }
    }

    #[test]
    fn project_messages_fill_their_schemas() {
        let mut f = DetectionFrame {
            cycle: 7,
            publish_time_ns: 5,
            configuration: 3,
            branch_mask: 0b101,
            sensors_used: SensorSet::EMPTY.with(Sensor::Radar).bits(),
            gate: 2,
            predicted_loss: f32::NAN,
            energy_j: 1.5,
            latency_ms: 40.0,
            deadline_met: 1,
            scene: 1,
            ..Default::default()
        };
        f.capture_time_ns[Sensor::Radar.index()] = 42;
        let d = decision(&f);
        required_present(DECISION, &d);
        assert_eq!(d["gate"], "attention");
        assert!(d["predicted_loss"].is_null());
        assert_eq!(d["sensors_used"], json!(["radar"]));
        assert_eq!(d["capture_time_ns"]["radar"], 42);
        assert!(d["capture_time_ns"]["lidar"].is_null());
        assert_eq!(d["branches"].as_array().unwrap().len(), 2);
        let a = advisory(&ClockGatingAdvisory { sequence: 2, issued_ns: 10, lease_ns: 5, gated: 0b1100, probe: 1 });
        required_present(ADVISORY, &a);
        assert_eq!(a["expires"]["nsec"], 15);
        assert_eq!(a["probe"], true);
        let s = sensor_status(&SensorStatus { sensor: Sensor::Lidar as u32, measuring: 1, ..Default::default() });
        required_present(SENSOR_STATUS, &s);
        assert_eq!(s["sensor"], "lidar");
        let bad = sensor_status(&SensorStatus { sensor: 77, measuring_energy_j: f64::INFINITY, ..Default::default() });
        assert!(bad["sensor"].is_null() && bad["measuring_energy_j"].is_null());
        let mut t = ecofusion_types::trace::TraceFrame { cycle: 3, decided: 1, chosen: 1, ..Default::default() };
        t.push(ecofusion_types::trace::StageKey::step(ecofusion_types::trace::StageKind::Fuse), 1.0, 0.25).unwrap();
        t.push(ecofusion_types::trace::StageKey::step(ecofusion_types::trace::StageKind::Fuse), 2.0, 0.5).unwrap();
        t.overrun = ecofusion_types::trace::StageKey::step(ecofusion_types::trace::StageKind::Fuse);
        let j = trace(&t);
        required_present(TRACE, &j);
        assert_eq!(
            (j["stages_ms"]["fuse"].as_f64(), j["overrun"].as_str(), j["chosen"].as_u64()),
            (Some(0.75), Some("fuse"), Some(1))
        );
        for name in [COMPRESSED_IMAGE, IMAGE_ANNOTATIONS, POINT_CLOUD, DECISION, TRACE, ADVISORY, SENSOR_STATUS] {
            assert_eq!(schema(name).unwrap()["title"], name);
        }
    }
}
