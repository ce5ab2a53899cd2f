//! Property tests of the RADIATE readers, which read files from outside:
//! timestamp files, `velo_lidar` CSV, PNG frames and `annotations.json`.
//! Arbitrary and mutated inputs must give a value or a typed [`ReadError`],
//! never a panic, and a decoder must never write past what it reports.
//!
//! Cases: proptest's default (256 per property) in `cargo xtask test`; the
//! long run sets `PROPTEST_CASES=100000` (see docs/trust.md).

use ecofusion_radiate::FrameShape;
use ecofusion_radiate::{
    ReadError, decode_lidar_csv, decode_png_into, format_time_ns, parse_annotations, parse_time_ns, parse_timestamps,
};
use ecofusion_testkit::mutate::{edit, mutate};
use proptest::prelude::*;
use std::path::{Path, PathBuf};

const STAMPS: &str = "Frame: 000001 Time: 1574859771.744660272\nFrame: 000002 Time: 1574859771.811\n\nFrame: 000003 Time: 1574859772.0\n";
const CSV: &str = "1.5,-2,0.25,12,3\n\n4,5,6,7,31.0\n-0.0,1e3,2.5e-3,255,0\n";
const ANNOTATIONS: &str = r#"[{"id": 1, "class_name": "car", "bboxes": [{"position": [10.5, 20, 5, 3], "rotation": 12.5}, [], {"position": [1, 2, 3, 4], "rotation": -90}]},
 {"id": 7, "class_name": "pedestrian", "bboxes": [[], {"position": [0, 0, 1, 1], "rotation": 0}]}]"#;

fn png_bytes(w: u32, h: u32, color: png::ColorType, depth: png::BitDepth) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(color);
        enc.set_depth(depth);
        let bits = color.samples() * depth as usize;
        let row = (w as usize * bits).div_ceil(8);
        let data: Vec<u8> = (0..row * h as usize).map(|i| (i * 37 % 251) as u8).collect();
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(&data).unwrap();
        wr.finish().unwrap();
    }
    out
}

/// A file of this test thread's own, rewritten per case.
fn scratch_file(bytes: &[u8]) -> PathBuf {
    let name =
        format!("ecofusion-props-{}-{:?}.png", std::process::id(), std::thread::current().id()).replace(['(', ')'], "");
    let p = std::env::temp_dir().join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn check_png(bytes: &[u8], channels: usize, buf_len: usize) -> Result<(), TestCaseError> {
    let p = scratch_file(bytes);
    let mut buf = vec![0u8; buf_len];
    match decode_png_into(&p, channels, &mut buf) {
        Ok(shape) => {
            let FrameShape::Image { width, height, stride } = shape else {
                return Err(TestCaseError::fail("an image decoded as points"));
            };
            prop_assert_eq!(stride as usize, width as usize * channels);
            prop_assert!(shape.payload_len() <= buf_len);
            let _ = height;
        }
        Err(ReadError::Png { .. } | ReadError::BufferTooSmall { .. } | ReadError::Io { .. }) => {}
        Err(e) => return Err(TestCaseError::fail(format!("unexpected error kind: {e}"))),
    }
    let _ = std::fs::remove_file(&p);
    Ok(())
}

proptest! {
    #[test]
    fn time_any_text(s in ".{0,40}") {
        if let Some(t) = parse_time_ns(&s) {
            // What parses is digits and at most one dot; it formats back to the same instant.
            prop_assert_eq!(parse_time_ns(&format_time_ns(t)), Some(t));
        }
    }

    #[test]
    fn time_round_trips(t in any::<u64>()) {
        prop_assert_eq!(parse_time_ns(&format_time_ns(t)), Some(t));
    }

    #[test]
    fn timestamps_any_text(s in "(Frame: [0-9x]{0,8} Time: [0-9.\\-]{0,22}\n|.{0,30}\n){0,6}") {
        let p = Path::new("x/radar.txt");
        match parse_timestamps(p, &s) {
            Ok(v) => prop_assert!(v.len() <= s.lines().count()),
            Err(e) => prop_assert!(e.line_number().is_some_and(|l| l >= 1 && l <= s.lines().count().max(1))),
        }
    }

    #[test]
    fn timestamps_mutated(edits in prop::collection::vec(edit(), 1..6)) {
        let bytes = mutate(STAMPS.as_bytes(), &edits);
        let text = String::from_utf8_lossy(&bytes);
        let _ = parse_timestamps(Path::new("x/radar.txt"), &text);
    }

    #[test]
    fn lidar_csv_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..300), cap in 0usize..8) {
        let mut buf = vec![0u8; cap * 20];
        match decode_lidar_csv(Path::new("x/velo_lidar/000001.csv"), &bytes, &mut buf) {
            Ok(n) => prop_assert!(n as usize <= cap),
            Err(ReadError::Line { line, .. }) => prop_assert!(line >= 1),
            Err(ReadError::BufferTooSmall { available, .. }) => prop_assert_eq!(available, cap * 20),
            Err(e) => return Err(TestCaseError::fail(format!("unexpected error kind: {e}"))),
        }
    }

    #[test]
    fn lidar_csv_mutated(edits in prop::collection::vec(edit(), 1..6), cap in 0usize..8) {
        let bytes = mutate(CSV.as_bytes(), &edits);
        let mut buf = vec![0u8; cap * 20 + 3]; // not a whole number of points
        if let Ok(n) = decode_lidar_csv(Path::new("x/velo_lidar/000001.csv"), &bytes, &mut buf) {
            prop_assert!(n as usize <= cap);
            let pts: Vec<ecofusion_types::LidarPoint> =
                buf[..n as usize * 20].chunks_exact(20).map(bytemuck::pod_read_unaligned).collect();
            for p in pts {
                prop_assert!(p.x.is_finite() && p.y.is_finite() && p.z.is_finite() && p.intensity.is_finite());
                prop_assert!(p.ring <= 255);
            }
        }
    }

    #[test]
    fn annotations_any_text(s in ".{0,200}") {
        let _ = parse_annotations(Path::new("a/annotations.json"), &s);
    }

    #[test]
    fn annotations_mutated(edits in prop::collection::vec(edit(), 1..6)) {
        let bytes = mutate(ANNOTATIONS.as_bytes(), &edits);
        let text = String::from_utf8_lossy(&bytes);
        if let Ok(tracks) = parse_annotations(Path::new("a/annotations.json"), &text) {
            for t in tracks {
                for b in t.bboxes.iter().flatten() {
                    prop_assert!(b.position.iter().all(|v| v.is_finite()) && b.rotation.is_finite());
                    prop_assert!(b.position[2] >= 0.0 && b.position[3] >= 0.0);
                }
            }
        }
    }

    #[test]
    fn png_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..200), channels in prop_oneof![Just(1usize), Just(3usize)]) {
        check_png(&bytes, channels, 64 * 64 * 3)?;
    }

    #[test]
    fn png_mutated(
        kind in 0usize..6,
        w in 1u32..24,
        h in 1u32..24,
        edits in prop::collection::vec(edit(), 1..5),
        channels in prop_oneof![Just(1usize), Just(3usize)],
        small in any::<bool>(),
    ) {
        use png::{BitDepth, ColorType};
        let (color, depth) = [
            (ColorType::Grayscale, BitDepth::Eight),
            (ColorType::Rgb, BitDepth::Eight),
            (ColorType::Rgba, BitDepth::Eight),
            (ColorType::GrayscaleAlpha, BitDepth::Eight),
            (ColorType::Rgb, BitDepth::Sixteen),
            (ColorType::Grayscale, BitDepth::Four),
        ][kind];
        let base = png_bytes(w, h, color, depth);
        let bytes = mutate(&base, &edits);
        let need = (w * h) as usize * channels;
        check_png(&bytes, channels, if small { need / 2 } else { need })?;
    }
}

#[test]
fn unmutated_inputs_decode() {
    assert_eq!(parse_timestamps(Path::new("t"), STAMPS).unwrap().len(), 3);
    let mut buf = vec![0u8; 80];
    assert_eq!(decode_lidar_csv(Path::new("c"), CSV.as_bytes(), &mut buf).unwrap(), 3);
    assert_eq!(parse_annotations(Path::new("a"), ANNOTATIONS).unwrap().len(), 2);
    let p = scratch_file(&png_bytes(5, 4, png::ColorType::Rgb, png::BitDepth::Eight));
    let mut img = vec![0u8; 5 * 4 * 3];
    assert!(matches!(decode_png_into(&p, 3, &mut img), Ok(FrameShape::Image { width: 5, height: 4, stride: 15 })));
    let _ = std::fs::remove_file(p);
}
