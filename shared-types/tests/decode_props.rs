//! Property tests of everything in this crate that turns outside bytes into
//! values: the wire messages as a driver, the service or a consumer reads
//! them out of shared memory (any bit pattern is a valid `Pod`, so every
//! accessor must cope with any of them) and the model-pack manifest (any
//! text, and mutations of a real manifest). Never a panic; unknown codes are
//! typed errors, bad manifests a `serde_json` or [`ManifestError`].
//!
//! Cases: proptest's default (256 per property) in `cargo xtask test`; the
//! long run sets `PROPTEST_CASES=100000` (see docs/trust.md).

use ecofusion_testkit::mutate::{edit, mutate};
use ecofusion_types::manifest::Manifest;
use ecofusion_types::trace::{MAX_CONFIGURATIONS, MAX_STAGES, TraceFrame};
use ecofusion_types::{
    ClockGatingAdvisory, DetectionFrame, DrivingContext, Encoding, FrameHeader, MAX_DETECTIONS, SceneKind, Sensor,
    SensorStatus,
};
use proptest::prelude::*;

/// The tiny fixture pack's manifest: a valid one to mutate.
const MANIFEST: &str = include_str!("../../service/tests/fixtures/tiny-pack/manifest.json");

fn pod<T: bytemuck::Pod>(bytes: &[u8]) -> T {
    bytemuck::pod_read_unaligned(&bytes[..std::mem::size_of::<T>()])
}

proptest! {
    #[test]
    fn frame_header_any_bytes(bytes in prop::collection::vec(any::<u8>(), 56)) {
        let h: FrameHeader = pod(&bytes);
        let sensor = h.sensor();
        prop_assert_eq!(sensor.is_ok(), Sensor::ALL.iter().any(|s| *s as u32 == h.sensor));
        match h.encoding() {
            Ok(Encoding::PointsXyzir) => {
                prop_assert_eq!(h.expected_payload_len(), Some(h.point_count as usize * 20));
            }
            Ok(_) => prop_assert_eq!(h.expected_payload_len(), Some(h.stride as usize * h.height as usize)),
            Err(_) => prop_assert_eq!(h.expected_payload_len(), None),
        }
    }

    #[test]
    fn advisory_any_bytes(bytes in prop::collection::vec(any::<u8>(), 32), now in any::<u64>()) {
        let a: ClockGatingAdvisory = pod(&bytes);
        prop_assert!(a.expires_ns() >= a.issued_ns);
        for s in Sensor::ALL {
            let m = a.should_measure(s, now);
            // Cameras always measure; a lapsed lease always measures; a sensor
            // not named always measures.
            if !s.gateable() || now >= a.expires_ns() || !a.gated_set().contains(s) {
                prop_assert!(m);
            } else {
                prop_assert!(!m);
            }
        }
        // Bits beyond the four sensors name nothing.
        prop_assert!(a.gated_set().iter().count() <= 4);
    }

    #[test]
    fn context_any_bytes(bytes in prop::collection::vec(any::<u8>(), 24)) {
        let c: DrivingContext = pod(&bytes);
        match c.scene() {
            Ok(s) => prop_assert_eq!(s as u32, c.scene),
            Err(_) => prop_assert!(SceneKind::ALL.iter().all(|s| *s as u32 != c.scene)),
        }
    }

    #[test]
    fn status_any_bytes(bytes in prop::collection::vec(any::<u8>(), 64)) {
        let s: SensorStatus = pod(&bytes);
        let _ = s.energy_j();
        if let Ok(sensor) = s.sensor() {
            prop_assert_eq!(sensor as u32, s.sensor);
        }
    }

    #[test]
    fn detection_frame_any_bytes(
        bytes in prop::collection::vec(any::<u8>(), std::mem::size_of::<DetectionFrame>()),
        n in any::<u32>(),
    ) {
        let mut f: DetectionFrame = pod(&bytes);
        f.num_detections = n;
        let d = f.detections();
        prop_assert!(d.len() <= MAX_DETECTIONS);
        prop_assert_eq!(d.len(), (n as usize).min(MAX_DETECTIONS));
        for det in d {
            let _ = det.class();
            let _ = det.branches().to_string();
        }
        let _ = (f.branches().to_string(), f.gated().iter().count(), f.scene());
    }

    #[test]
    fn trace_frame_any_bytes(
        bytes in prop::collection::vec(any::<u8>(), std::mem::size_of::<TraceFrame>()),
        n in any::<u32>(),
        c in any::<u32>(),
    ) {
        let mut t: TraceFrame = pod(&bytes);
        t.num_stages = n;
        t.num_configurations = c;
        let s = t.stages();
        prop_assert_eq!(s.len(), (n as usize).min(MAX_STAGES));
        for r in s {
            let _ = (r.key.to_string(), r.key.kind(), r.key.sensor(), r.key.branch_of());
        }
        let _ = t.overrun.to_string();
        for i in 0..(MAX_CONFIGURATIONS + 2) {
            let e = t.excluded(i);
            prop_assert!(e.is_none() || i < (c as usize).min(MAX_CONFIGURATIONS));
        }
    }

    #[test]
    fn manifest_any_text(text in ".{0,400}") {
        if let Ok(m) = serde_json::from_str::<Manifest>(&text) {
            let _ = m.validate();
            let _ = m.configuration_sets();
        }
    }

    #[test]
    fn manifest_mutated(edits in prop::collection::vec(edit(), 1..8)) {
        let bytes = mutate(MANIFEST.as_bytes(), &edits);
        let Ok(text) = std::str::from_utf8(&bytes) else { return Ok(()) };
        if let Ok(m) = serde_json::from_str::<Manifest>(text) {
            let _ = m.validate();
            let _ = m.configuration_sets();
        }
    }

    /// Structured mutation: one JSON value somewhere in a valid manifest
    /// replaced by a hostile one (huge index, negative number, wrong type).
    #[test]
    fn manifest_value_replaced(pick in any::<usize>(), kind in 0u8..6, num in any::<i64>()) {
        let mut v: serde_json::Value = serde_json::from_str(MANIFEST).unwrap();
        let mut leaves = Vec::new();
        collect_pointers(&v, String::new(), &mut leaves);
        let at = &leaves[pick % leaves.len()];
        let new = match kind {
            0 => serde_json::json!(num),
            1 => serde_json::json!(u64::MAX),
            2 => serde_json::json!(-1),
            3 => serde_json::json!("x"),
            4 => serde_json::json!([]),
            _ => serde_json::Value::Null,
        };
        if let Some(slot) = v.pointer_mut(at) {
            *slot = new;
        }
        if let Ok(m) = serde_json::from_value::<Manifest>(v) {
            let _ = m.validate();
            let _ = m.configuration_sets();
        }
    }
}

fn collect_pointers(v: &serde_json::Value, at: String, out: &mut Vec<String>) {
    out.push(at.clone());
    match v {
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate().take(40) {
                collect_pointers(x, format!("{at}/{i}"), out);
            }
        }
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                collect_pointers(x, format!("{at}/{}", k.replace('~', "~0").replace('/', "~1")), out);
            }
        }
        _ => {}
    }
}

#[test]
fn the_fixture_manifest_is_valid() {
    let m: Manifest = serde_json::from_str(MANIFEST).unwrap();
    m.validate().unwrap();
}
