//! `ecofusion snapshot` as a process: one cycle of the tiny fixture pack on
//! the drivers' RADIATE fixture sequence, the PNG decoded and checked (size,
//! boxes in their branch colours where the fixture's branches put them), and
//! bad input (frame index, pack, sequence) failing with a message that names
//! the path or index and the fix.

use ecofusion_eval::snapshot::render::branch_colour;
use ecofusion_testkit::{ScratchDir, copy_tree};
use ecofusion_types::Branch;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tiny_pack() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../service/tests/fixtures/tiny-pack")
}

fn fixture_data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../radiate/testdata")
}

fn snapshot(args: &[&str], pack: &Path, out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ecofusion"))
        .arg("snapshot")
        .args(args)
        .arg("--pack")
        .arg(pack)
        .arg("--out")
        .arg(out)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap()
}

struct Png {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Png {
    fn read(path: &Path) -> Png {
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0u8; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        assert_eq!(info.bit_depth, png::BitDepth::Eight);
        buf.truncate(info.buffer_size());
        Png { width: info.width as usize, height: info.height as usize, rgb: buf }
    }
    fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
    /// Pixels of colour `c` in `x0..x1`, `y0..y1` (clipped to the image).
    fn count(&self, (x0, x1): (f64, f64), (y0, y1): (f64, f64), c: [u8; 3]) -> usize {
        let xr = (x0.max(0.0) as usize)..(x1.max(0.0) as usize).min(self.width);
        let yr = (y0.max(0.0) as usize)..(y1.max(0.0) as usize).min(self.height);
        yr.flat_map(|y| xr.clone().map(move |x| (x, y))).filter(|&(x, y)| self.pixel(x, y) == c).count()
    }
}

fn json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "snapshot failed:\n{}\n{stdout}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("stdout is not one JSON line ({e}): {stdout}"))
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn late_fusion_snapshot_of_the_fixture_draws_the_fixture_boxes() {
    let dir = ScratchDir::new("snapshot-late");
    let png_path = dir.join("sub/snap.png");
    let data = fixture_data();
    let args = ["--data", data.to_str().unwrap(), "--sequence", "fog_6_0", "--frame", "1"];
    let out = snapshot(
        &[&args[..], &["--gate", "late", "--min-score", "0.05", "--deadline-ms", "10000"]].concat(),
        &tiny_pack(),
        &png_path,
    );
    let s = json(&out);
    assert_eq!(s["configuration"], "radar+camera_left+camera_right+lidar");
    assert_eq!(s["scene"], "fog");
    assert_eq!(s["overrun_stage"], serde_json::Value::Null);
    // Every BEV box of the radar and lidar branches (three each); the one radar annotation of
    // frame 1 in BEV and, projected, in the camera: RADIATE's camera ground truth, which the
    // fixture (no sensor truth file) has too.
    assert_eq!(s["bev_boxes_drawn"], 6);
    assert_eq!(s["truth_drawn"], 2);
    assert!(s["ground_truth"].as_str().unwrap().contains("no sensor truth"), "{s}");
    assert!(s["detections_drawn"].as_u64().unwrap() >= 3, "{s}");

    let img = Png::read(&png_path);
    assert_eq!(
        (img.width, img.height),
        (s["width"].as_u64().unwrap() as usize, s["height"].as_u64().unwrap() as usize)
    );
    assert_eq!(img.width, 8 + 672 + 8 + 376 + 8, "camera panel, radar panel at the camera's height, gaps");
    let cam: Vec<f64> = s["camera_panel"].as_array().unwrap().iter().map(f).collect();
    let bev: Vec<f64> = s["bev_panel"].as_array().unwrap().iter().map(f).collect();
    assert_eq!(cam[2..], [672.0, 376.0]);
    assert_eq!(bev[2..], [376.0, 376.0]);
    assert!(img.height as f64 > cam[1] + cam[3], "header above, legend below");

    // The camera branches' box [120, 160, 200, 230], fused from camera_left and camera_right:
    // its left edge dashed in both colours.
    let (cx, cy) = (cam[0], cam[1]);
    let edge = ((cx + 119.0, cx + 122.0), (cy + 162.0, cy + 229.0));
    let left = img.count(edge.0, edge.1, branch_colour(Branch::CameraLeft));
    let right = img.count(edge.0, edge.1, branch_colour(Branch::CameraRight));
    assert!(left >= 20 && right >= 20, "multi-colour outline: {left} camera_left, {right} camera_right pixels");
    // Nothing drawn in lidar green on a plain stretch of the camera image where no box lies.
    assert_eq!(img.count((cx + 10.0, cx + 100.0), (cy + 10.0, cy + 100.0), branch_colour(Branch::Lidar)), 0);

    // BEV: the fixture's car 15 m ahead (radar over lidar: same box, higher score) and the one
    // 10 m right / 12 m ahead (lidar scores it higher), at their radar-grid places in the crop.
    let crop: Vec<f64> = s["bev_crop"].as_array().unwrap().iter().map(f).collect();
    let k = bev[2] / crop[2];
    let at = |x_m: f64, y_m: f64| {
        let (px, py) = (x_m / 0.173611 + 576.0, 576.0 - y_m / 0.173611);
        let (hw, hh) = (0.9 / 0.173611 * k + 3.0, 2.25 / 0.173611 * k + 3.0);
        let (x, y) = (bev[0] + (px - crop[0]) * k, bev[1] + (py - crop[1]) * k);
        ((x - hw, x + hw), (y - hh, y + hh))
    };
    let (xr, yr) = at(0.0, 15.0);
    assert!(img.count(xr, yr, branch_colour(Branch::Radar)) >= 30, "radar box 15 m ahead");
    let (xr, yr) = at(10.0, 12.0);
    assert!(img.count(xr, yr, branch_colour(Branch::Lidar)) >= 30, "lidar box 10 m right");
    let (xr, yr) = at(-10.0, 12.0);
    assert_eq!(img.count(xr, yr, branch_colour(Branch::Lidar)), 0, "no box where the fixture has none");
}

#[test]
fn attention_gate_snapshot_of_a_sequence_folder_runs_and_writes_a_png() {
    let dir = ScratchDir::new("snapshot-attention");
    let png_path = dir.join("snap.png");
    let seq = fixture_data().join("fog_6_0");
    let out =
        snapshot(&["--data", seq.to_str().unwrap(), "--frame", "3", "--deadline-ms", "10000"], &tiny_pack(), &png_path);
    let s = json(&out);
    assert_eq!(s["gate"], "attention");
    assert_eq!(s["frame"], 3);
    assert_ne!(s["configuration"], "none", "{s}");
    assert!(s["predicted_loss"].is_number());
    let img = Png::read(&png_path);
    assert_eq!(img.width, 1072);
}

fn failure(out: &Output) -> (i32, String) {
    assert!(!out.status.success(), "expected a failure, got: {}", String::from_utf8_lossy(&out.stdout));
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn bad_input_fails_naming_the_path_or_index_and_the_fix() {
    let dir = ScratchDir::new("snapshot-bad");
    let png_path = dir.join("snap.png");
    let data = fixture_data();
    let data_s = data.to_str().unwrap();

    // A radar frame the sequence lacks (frame 2 is listed in its timestamps, but has no file).
    for frame in ["99", "2"] {
        let (code, err) =
            failure(&snapshot(&["--data", data_s, "--sequence", "fog_6_0", "--frame", frame], &tiny_pack(), &png_path));
        assert_eq!(code, 2, "{err}");
        assert!(err.contains(&format!("radar frame {frame} is not in")), "{err}");
        assert!(err.contains("Navtech_Cartesian") && err.contains("radar frames 1, 3"), "{err}");
        assert!(err.contains("fix: pass --frame"), "{err}");
    }
    // A dataset folder and no --sequence.
    let (code, err) = failure(&snapshot(&["--data", data_s, "--frame", "1"], &tiny_pack(), &png_path));
    assert_eq!(code, 2);
    assert!(err.contains("pass --sequence with one of: fog_6_0"), "{err}");
    // No pack there.
    let nopack = dir.join("no-pack");
    let (code, err) =
        failure(&snapshot(&["--data", data_s, "--sequence", "fog_6_0", "--frame", "1"], &nopack, &png_path));
    assert_eq!(code, 2);
    assert!(err.contains(&nopack.join("manifest.json").display().to_string()), "{err}");
    assert!(err.contains("cargo xtask train"), "{err}");
    // A pack missing one model file.
    let pack = dir.join("pack");
    copy_tree(&tiny_pack(), &pack);
    std::fs::remove_file(pack.join("branch_radar.onnx")).unwrap();
    let (code, err) =
        failure(&snapshot(&["--data", data_s, "--sequence", "fog_6_0", "--frame", "1"], &pack, &png_path));
    assert_ne!(code, 0);
    assert!(err.contains(&pack.join("branch_radar.onnx").display().to_string()) && err.contains("fix"), "{err}");
    assert!(!png_path.exists(), "no image written on failure");
}
