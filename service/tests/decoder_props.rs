//! Property tests of the service's side of the shared-memory boundary: frame
//! headers and payload geometry ([`validate`]), lidar payloads
//! ([`Rasterizer::rasterize`]: any bytes, any floats) and the consumer's view
//! of every message (`echo`'s JSON). Any bit pattern a peer can write must
//! give a value, a typed [`DropReason`] or a [`RasterError`], never a panic.
//!
//! Cases: proptest's default (256 per property) in `cargo xtask test`; the
//! long run sets `PROPTEST_CASES=100000` (see docs/trust.md).

use ecofusion_service::echo::line::{DetectionLine, TraceLine};
use ecofusion_service::echo::{
    advisory_json, context_json, detection_json, detection_line, frame_json, status_json, trace_line,
};
use ecofusion_service::ingest::{DropReason, validate};
use ecofusion_service::raster::{RasterError, Rasterizer};
use ecofusion_types::manifest::LidarRaster;
use ecofusion_types::trace::TraceFrame;
use ecofusion_types::{
    ClockGatingAdvisory, DetectionFrame, DrivingContext, FrameHeader, LidarPoint, Sensor, SensorGeometry, SensorStatus,
};
use proptest::prelude::*;

fn sensor() -> impl Strategy<Value = Sensor> {
    prop::sample::select(Sensor::ALL.to_vec())
}

/// Headers near the valid ones (one field replaced) as well as random ones.
fn header(s: Sensor) -> impl Strategy<Value = FrameHeader> {
    let valid = match s.geometry() {
        SensorGeometry::Image { width, height, .. } => FrameHeader::image(s, 1, 0, width, height),
        SensorGeometry::Points { .. } => FrameHeader::points(s, 1, 0, 1000),
    };
    prop_oneof![
        prop::collection::vec(any::<u8>(), 56).prop_map(|b| bytemuck::pod_read_unaligned::<FrameHeader>(&b)),
        (0usize..6, any::<u32>()).prop_map(move |(field, v)| {
            let mut h = valid;
            match field {
                0 => h.sensor = v % 6,
                1 => h.encoding = v % 5,
                2 => h.width = v,
                3 => h.height = v,
                4 => h.stride = v,
                _ => h.point_count = v,
            }
            h
        }),
        Just(valid),
    ]
}

proptest! {
    #[test]
    fn validate_any_header((s, h) in sensor().prop_flat_map(|s| (Just(s), header(s))), len_pick in 0usize..4, len in any::<u32>()) {
        let expected = h.expected_payload_len();
        let payload_len = match (len_pick, expected) {
            (0, Some(n)) => n,
            (1, Some(n)) => n.wrapping_add(1),
            (2, Some(n)) => n.saturating_sub(1),
            _ => len as usize,
        };
        match validate(s, &h, payload_len) {
            Ok(()) => {
                // Accepted means: this sensor, its encoding, its geometry, the length the header implies.
                prop_assert_eq!(h.sensor(), Ok(s));
                prop_assert_eq!(h.encoding().ok(), Some(s.geometry().encoding()));
                prop_assert_eq!(expected, Some(payload_len));
                prop_assert!(payload_len <= s.geometry().max_payload_bytes());
            }
            Err(r) => prop_assert!(DropReason::ALL.contains(&r)),
        }
    }

    #[test]
    fn raster_any_payload(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let mut r = Rasterizer::new(&params()).unwrap();
        match r.rasterize(&bytes) {
            Ok(()) => prop_assert_eq!(bytes.len() % 20, 0),
            Err(RasterError::Payload { len, .. }) => prop_assert_eq!(len, bytes.len()),
            Err(e) => return Err(TestCaseError::fail(format!("unexpected error: {e}"))),
        }
    }

    #[test]
    fn raster_hostile_points(pts in prop::collection::vec(
        (prop_oneof![any::<f32>(), Just(f32::NAN), Just(f32::INFINITY), Just(-1e30f32), -60f32..60.0],
         prop_oneof![any::<f32>(), -60f32..60.0],
         prop_oneof![any::<f32>(), -3f32..3.0],
         any::<f32>(), any::<u32>()), 0..64)) {
        let pts: Vec<LidarPoint> = pts.into_iter().map(|(x, y, z, intensity, ring)| LidarPoint { x, y, z, intensity, ring }).collect();
        let mut r = Rasterizer::new(&params()).unwrap();
        r.rasterize(bytemuck::cast_slice(&pts)).unwrap();
        prop_assert!(r.bev().iter().all(|&v| v == 0 || v >= 128));
    }

    #[test]
    fn consumer_json_any_message(
        d in prop::collection::vec(any::<u8>(), std::mem::size_of::<DetectionFrame>()),
        a in prop::collection::vec(any::<u8>(), 32),
        c in prop::collection::vec(any::<u8>(), 24),
        st in prop::collection::vec(any::<u8>(), 64),
        h in prop::collection::vec(any::<u8>(), 56),
        tr in prop::collection::vec(any::<u8>(), std::mem::size_of::<TraceFrame>()),
        s in sensor(),
        len in any::<usize>(),
    ) {
        let d: DetectionFrame = bytemuck::pod_read_unaligned(&d);
        let a: ClockGatingAdvisory = bytemuck::pod_read_unaligned(&a);
        let c: DrivingContext = bytemuck::pod_read_unaligned(&c);
        let st: SensorStatus = bytemuck::pod_read_unaligned(&st);
        let h: FrameHeader = bytemuck::pod_read_unaligned(&h);
        for v in [detection_json(&d), advisory_json(&a), context_json(&c), status_json(&st), frame_json(s, &h, len)] {
            // Every line echo prints is JSON that parses back (NaN and inf become null).
            let text = v.to_string();
            prop_assert!(serde_json::from_str::<serde_json::Value>(&text).is_ok(), "{}", text);
        }
        // The trace line likewise, from any bytes of a trace frame.
        let t: TraceFrame = bytemuck::pod_read_unaligned(&tr);
        let tl = trace_line(&t);
        let back = serde_json::from_str::<TraceLine>(&tl);
        prop_assert!(back.is_ok(), "{} -> {:?}", tl, back);
        let (x, y) = (serde_json::to_value(TraceLine::from(&t)).unwrap(), serde_json::to_value(back.unwrap()).unwrap());
        prop_assert!(close(&x, &y), "{} vs {}", x, y);
        // And the detection line reads back as the type it was written from, equal to it (floats
        // within one f32 step: the JSON parser reads an f32 through an f64).
        let line = detection_line(&d);
        let back = serde_json::from_str::<DetectionLine>(&line);
        prop_assert!(back.is_ok(), "{} -> {:?}", line, back);
        let (a, b) = (serde_json::to_value(DetectionLine::from(&d)).unwrap(), serde_json::to_value(back.unwrap()).unwrap());
        prop_assert!(close(&a, &b), "{} vs {}", a, b);
    }
}

/// Equal JSON, numbers within one f32 step of each other.
fn close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value::{Array, Number, Object};
    match (a, b) {
        (Number(x), Number(y)) if x.is_f64() || y.is_f64() => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => x == y || (x - y).abs() <= f64::from(f32::EPSILON) * x.abs().max(y.abs()),
            _ => false,
        },
        (Array(x), Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(x, y)| close(x, y)),
        (Object(x), Object(y)) => x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| close(v, w))),
        _ => a == b,
    }
}

fn params() -> LidarRaster {
    LidarRaster {
        bev_size_px: [1152, 1152],
        bev_cell_m: 100.0 / 576.0,
        ground_z_m: -1.5,
        forward_size_px: [672, 376],
        forward_max_range_m: 100.0,
    }
}
