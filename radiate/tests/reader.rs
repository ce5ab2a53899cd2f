//! The RADIATE reader on the hand-made real-layout fixture
//! (`testdata/fog_6_0`: no `meta.json`, timestamp files listing absent
//! frames, more annotation entries than radar frames, lidar CSV without a
//! header, an unpadded nanosecond fraction, a radar PNG with three channels)
//! and on malformed copies of it.

mod common;

use common::fixture;
use ecofusion_radiate::{FrameShape, ReadError, Sequence};
use ecofusion_testkit::{ScratchDir, copy_tree};
use ecofusion_types::{LidarPoint, ObjectClass, SceneKind, Sensor};

#[test]
fn reads_the_real_layout_fixture() {
    let seq = Sequence::open(&fixture()).unwrap();
    assert_eq!(seq.meta().name, "fog_6_0");
    assert_eq!(seq.meta().scene, SceneKind::Fog);
    assert_eq!(seq.meta().set, "");

    // Only frames whose file exists, in time order.
    let idx = |s| seq.frames(s).iter().map(|f| f.index).collect::<Vec<_>>();
    assert_eq!(idx(Sensor::Radar), [1, 3]);
    assert_eq!(idx(Sensor::CameraLeft), [1, 2, 3, 4]);
    assert_eq!(idx(Sensor::CameraRight), [1, 2, 3, 4]);
    // Lidar frame 1's fraction `50000000` is 050000000 ns: it sorts first.
    assert_eq!(idx(Sensor::Lidar), [1, 2]);
    assert_eq!(seq.frames(Sensor::Lidar)[0].timestamp_ns, 1_574_859_771_050_000_000);
    assert_eq!(seq.frames(Sensor::CameraLeft)[1].timestamp_ns, 1_574_859_771_266_666_667);
    assert!(seq.frames(Sensor::Radar)[1].path.ends_with("Navtech_Cartesian/000003.png"));

    // SDK sync: nearest to t - 0.25 s for cameras and lidar.
    let s1 = seq.sync(1);
    assert_eq!(s1.get(Sensor::Radar).unwrap().index, 1);
    assert_eq!(s1.get(Sensor::CameraLeft).unwrap().index, 2);
    assert_eq!(s1.get(Sensor::CameraRight).unwrap().index, 2);
    assert_eq!(s1.get(Sensor::Lidar).unwrap().index, 2);
    let s3 = seq.sync(3);
    assert_eq!(s3.get(Sensor::CameraLeft).unwrap().index, 4);
    // Read as a float, `.50000000` would be 0.5 s and win here; as nanoseconds it is 0.05 s.
    assert_eq!(s3.get(Sensor::Lidar).unwrap().index, 2);
    assert_eq!(seq.sync(2), Default::default(), "radar frame 2 is listed but absent");

    // Annotations: entry n-1 for radar frame n; the list is longer than the frames.
    let a1 = seq.radar_objects(1).unwrap();
    assert_eq!(a1.len(), 1);
    assert_eq!((a1[0].id, a1[0].class), (1, ObjectClass::Car));
    assert_eq!(a1[0].position, [590.0, 380.0, 10.4, 25.9]);
    assert_eq!(a1[0].rotation_deg, 12.5);
    assert!(!a1[0].difficult);
    let a3 = seq.radar_objects(3).unwrap();
    assert_eq!(a3.len(), 2);
    let ped = a3.iter().find(|o| o.id == 7).unwrap();
    assert_eq!(ped.class, ObjectClass::Pedestrian);
    assert!(ped.difficult, "a 3x3 px pedestrian is below the radar size threshold");
    assert!(seq.radar_objects(9).unwrap().is_empty());
    assert!(seq.camera_boxes(Sensor::CameraLeft, 1).is_none(), "real RADIATE has no camera boxes");
}

#[test]
fn decodes_frames_into_caller_buffers() {
    let seq = Sequence::open(&fixture()).unwrap();
    let mut radar = vec![0u8; 1152 * 1152];
    let r1 = &seq.frames(Sensor::Radar)[0];
    assert_eq!(seq.load_into(r1, &mut radar).unwrap(), FrameShape::Image { width: 1152, height: 1152, stride: 1152 });
    assert_eq!(radar[400 * 1152 + 600], 200);
    // Frame 3 is stored with three channels; it still arrives as Gray8.
    radar.fill(0);
    seq.load_into(&seq.frames(Sensor::Radar)[1], &mut radar).unwrap();
    assert_eq!(radar[390 * 1152 + 610], 150);
    assert_eq!(radar[0], 0);

    let mut cam = vec![0u8; 672 * 376 * 3];
    let c2 = &seq.frames(Sensor::CameraRight)[1];
    let shape = seq.load_into(c2, &mut cam).unwrap();
    assert_eq!(shape, FrameShape::Image { width: 672, height: 376, stride: 672 * 3 });
    let px = |x: usize, y: usize| &cam[(y * 672 + x) * 3..(y * 672 + x) * 3 + 3];
    assert_eq!(px(310, 120), [20, 200, 60]);
    assert_eq!(px(5, 5), [0, 0, 90]);

    let mut pts = vec![0u8; 20 * 16];
    let l1 = &seq.frames(Sensor::Lidar)[0];
    let FrameShape::Points { count } = seq.load_into(l1, &mut pts).unwrap() else { panic!("points expected") };
    assert_eq!(count, 3, "no header row swallowed");
    let p: &[LidarPoint] = bytemuck::cast_slice(&pts[..60]);
    assert_eq!(p[0], LidarPoint { x: -2.9734, y: 1.6124, z: -1.6925, intensity: 6.0, ring: 17 });

    // A buffer that is too small is an error, not a panic.
    let mut small = vec![0u8; 100];
    assert!(matches!(seq.load_into(r1, &mut small), Err(ReadError::BufferTooSmall { needed: 1_327_104, .. })));
    assert!(matches!(seq.load_into(l1, &mut small[..40]), Err(ReadError::BufferTooSmall { .. })));
}

#[test]
fn right_camera_falls_back_to_left_timestamps() {
    let tmp = ScratchDir::new("fallback");
    let dir = tmp.path().join("fog_6_0");
    copy_tree(&fixture(), &dir);
    std::fs::remove_file(dir.join("zed_right.txt")).unwrap();
    let seq = Sequence::open(&dir).unwrap();
    assert_eq!(seq.frames(Sensor::CameraRight).len(), 4);
    assert_eq!(seq.frames(Sensor::CameraRight)[3].timestamp_ns, seq.frames(Sensor::CameraLeft)[3].timestamp_ns);
}

/// A malformed copy of the fixture: apply `damage`, open, and return the error text.
fn open_damaged(tag: &str, damage: impl FnOnce(&std::path::Path)) -> (ScratchDir, Result<Sequence, ReadError>) {
    let tmp = ScratchDir::new(tag);
    let dir = tmp.path().join("fog_6_0");
    copy_tree(&fixture(), &dir);
    damage(&dir);
    let r = Sequence::open(&dir);
    (tmp, r)
}

#[test]
fn missing_folder_names_it() {
    let (_t, r) = open_damaged("missing", |d| std::fs::remove_dir_all(d.join("velo_lidar")).unwrap());
    let e = r.unwrap_err();
    assert!(matches!(e, ReadError::Missing { .. }));
    assert!(e.to_string().contains("velo_lidar") && e.to_string().contains("sensor folder"), "{e}");
    let e = Sequence::open("does/not/exist".as_ref()).unwrap_err();
    assert!(e.to_string().contains("does/not/exist"), "{e}");
}

#[test]
fn bad_timestamp_line_names_file_and_line() {
    let (_t, r) = open_damaged("stamps", |d| {
        std::fs::write(d.join("zed_left.txt"), "Frame: 000001 Time: 1574859771.2\nFrame: 000002 Tme: 1.0\n").unwrap()
    });
    let e = r.unwrap_err();
    assert_eq!(e.line_number(), Some(2));
    assert!(e.to_string().contains("zed_left.txt:2:"), "{e}");
}

#[test]
fn bad_csv_row_names_file_and_line() {
    let (_t, r) = open_damaged("csv", |d| {
        std::fs::write(d.join("velo_lidar/000002.csv"), "1,2,3,4,5\n1,2,3,4,5\n1,2,,4,5\n").unwrap()
    });
    let seq = r.unwrap();
    let f = seq.frame(Sensor::Lidar, 2).unwrap().clone();
    let mut buf = vec![0u8; 20 * 10];
    let e = seq.load_into(&f, &mut buf).unwrap_err();
    assert_eq!(e.line_number(), Some(3));
    assert!(e.to_string().contains("velo_lidar/000002.csv:3:"), "{e}");
}

#[test]
fn bad_json_names_file_and_line() {
    let (_t, r) = open_damaged("json", |d| {
        let p = d.join("annotations/annotations.json");
        let text = std::fs::read_to_string(&p).unwrap().replacen("\"rotation\": 10.0", "\"rotation\": ten", 1);
        std::fs::write(p, text).unwrap()
    });
    let e = r.unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("annotations.json:"), "{msg}");
    let line = e.line_number().unwrap();
    assert!(line > 1, "{msg}");
    let (_t, r) = open_damaged("meta", |d| {
        std::fs::write(d.join("meta.json"), "{\"name\": \"x\",\n \"type\": \"sleet\"}").unwrap()
    });
    let e = r.unwrap_err();
    assert!(e.to_string().contains("meta.json:2:") && e.to_string().contains("sleet"), "{e}");
}

#[test]
fn truncated_png_names_the_file() {
    let (_t, r) = open_damaged("png", |d| {
        let p = d.join("zed_left/000003.png");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        // And one that is not a PNG at all.
        std::fs::write(d.join("Navtech_Cartesian/000001.png"), b"not a png").unwrap();
    });
    let seq = r.unwrap();
    let mut buf = vec![0u8; 1152 * 1152 * 3];
    for (s, i) in [(Sensor::CameraLeft, 3), (Sensor::Radar, 1)] {
        let f = seq.frame(s, i).unwrap().clone();
        let e = seq.load_into(&f, &mut buf).unwrap_err();
        assert!(matches!(e, ReadError::Png { .. }), "{e}");
        assert!(e.to_string().contains(&f.path.display().to_string()), "{e}");
    }
    // The undamaged neighbours still load.
    let f = seq.frame(Sensor::CameraLeft, 2).unwrap().clone();
    seq.load_into(&f, &mut buf).unwrap();
}
