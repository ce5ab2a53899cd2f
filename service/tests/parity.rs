//! Rust/Python parity on a real model pack (issue 5: stem features within
//! 1e-4, identical fused detections within 1e-4 in box coordinates): the
//! trainer's export writes `parity.json` (PyTorch outputs on a fixture frame)
//! and `parity_inputs.npz` (the native uint8 inputs) into the pack; this
//! test runs the same inputs through the service's stems, branches, gates,
//! BEV projection and WBF and compares.
//!
//! Packs checked: `$ECOFUSION_PARITY_PACK`, `models/pack`, `target/pack-smoke`.
//! An absent pack is skipped with a message; a present one must pass (and
//! must carry its parity files).

use ecofusion_service::branches::run_branch;
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::fuse::project::to_camera_right;
use ecofusion_service::fuse::wbf::{WbfParams, weighted_boxes_fusion};
use ecofusion_service::gate::run_learned;
use ecofusion_service::pack::ModelPack;
use ecofusion_service::stems::{FeatureMap, run_image};
use ecofusion_types::{Branch, BranchSet};
use ort::session::RunOptions;
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

fn packs() -> Vec<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut v: Vec<PathBuf> = std::env::var_os("ECOFUSION_PARITY_PACK").map(PathBuf::from).into_iter().collect();
    v.push(root.join("models/pack"));
    v.push(root.join("target/pack-smoke"));
    v
}

/// Reads every `uint8` array of a `.npz` (numpy's zip of `.npy` files).
fn read_npz(path: &Path) -> BTreeMap<String, (Vec<usize>, Vec<u8>)> {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut z = zip::ZipArchive::new(f).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = BTreeMap::new();
    for i in 0..z.len() {
        let mut e = z.by_index(i).unwrap();
        let name = e.name().expect("zip entry name").trim_end_matches(".npy").to_string();
        let mut buf = Vec::new();
        e.read_to_end(&mut buf).unwrap();
        assert_eq!(&buf[..6], b"\x93NUMPY", "{name}: not an .npy");
        let (hlen, start) = if buf[6] == 1 {
            (u16::from_le_bytes([buf[8], buf[9]]) as usize, 10)
        } else {
            (u32::from_le_bytes([buf[8], buf[9], buf[10], buf[11]]) as usize, 12)
        };
        let header = std::str::from_utf8(&buf[start..start + hlen]).unwrap();
        assert!(header.contains("'|u1'") && header.contains("'fortran_order': False"), "{name}: {header}");
        let shape_txt = header.split("'shape': (").nth(1).unwrap().split(')').next().unwrap();
        let shape: Vec<usize> =
            shape_txt.split(',').filter(|s| !s.trim().is_empty()).map(|s| s.trim().parse().unwrap()).collect();
        let data = buf[start + hlen..].to_vec();
        assert_eq!(data.len(), shape.iter().product::<usize>(), "{name}: size");
        out.insert(name, (shape, data));
    }
    out
}

fn dets_of(v: &Value) -> Vec<BoxDet> {
    let boxes = v["boxes"].as_array().unwrap();
    let scores = v["scores"].as_array().unwrap();
    let labels = v["labels"].as_array().unwrap();
    (0..scores.len())
        .map(|i| {
            let b: Vec<f64> = boxes[i].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
            BoxDet {
                bbox: [b[0], b[1], b[2], b[3]],
                score: scores[i].as_f64().unwrap(),
                label: labels[i].as_u64().unwrap() as u32,
            }
        })
        .collect()
}

/// Largest score and box differences seen, for the report.
static MAX_DIFF: std::sync::Mutex<[f64; 3]> = std::sync::Mutex::new([0.0; 3]);

fn compare_dets(what: &str, want: &[BoxDet], got: &[BoxDet], score_tol: f64, box_tol: f64, problems: &mut Vec<String>) {
    if want.len() != got.len() || want.iter().zip(got).any(|(a, b)| a.label != b.label) {
        problems.push(format!(
            "{what}: {} detections (labels {:?}) vs Python's {} ({:?})",
            got.len(),
            got.iter().map(|d| d.label).take(10).collect::<Vec<_>>(),
            want.len(),
            want.iter().map(|d| d.label).take(10).collect::<Vec<_>>()
        ));
        return;
    }
    for (i, (a, b)) in want.iter().zip(got).enumerate() {
        let ds = (a.score - b.score).abs();
        let db = (0..4).map(|k| (a.bbox[k] - b.bbox[k]).abs()).fold(0.0, f64::max);
        {
            let mut m = MAX_DIFF.lock().unwrap();
            m[0] = m[0].max(ds);
            m[1] = m[1].max(db);
        }
        if ds > score_tol || db > box_tol {
            problems.push(format!(
                "{what}[{i}]: score differs by {ds:.3e}, box by {db:.3e} px ({:?} vs {:?})",
                b.bbox, a.bbox
            ));
        }
    }
}

fn check(pack_dir: &Path) -> Vec<String> {
    *MAX_DIFF.lock().unwrap() = [0.0; 3];
    let ref_path = pack_dir.join("parity.json");
    let inputs_path = pack_dir.join("parity_inputs.npz");
    assert!(ref_path.is_file(), "{}: missing (the pack's export writes it)", ref_path.display());
    let reference: Value = serde_json::from_str(&std::fs::read_to_string(&ref_path).unwrap()).unwrap();
    let inputs = read_npz(&inputs_path);
    let pack = ModelPack::load(pack_dir).unwrap();
    let m = pack.manifest().clone();
    let rt = ecofusion_service::runtime::try_default().expect("ONNX Runtime (cargo xtask setup, or ORT_DYLIB_PATH)");
    let mut s = pack.open(rt).unwrap();
    let tol = &reference["tolerance"];
    let ftol = tol["features"].as_f64().unwrap_or(1e-4);
    // The reference is PyTorch; ONNX Runtime's kernels differ from it in the last float32 bits, which
    // moves boxes by up to ~1e-3 px: boxes are held to the reference's own `boxes_px` bound (0.01 px,
    // 1.5e-5 of the image width), scores to 1e-4, features to 1e-4.
    let box_tol = tol["boxes_px"].as_f64().unwrap_or(0.01);
    let score_tol = tol["scores"].as_f64().unwrap_or(1e-4);
    let mut problems = Vec::new();

    // Stems: the same native inputs, feature samples compared.
    let mut features = FeatureMap::default();
    for i in &m.gates.deep.inputs {
        let key = i.tensor.name.as_str();
        let (_, bytes) = inputs.get(key).unwrap_or_else(|| panic!("parity_inputs.npz has no `{key}`"));
        let spec = m.stem(i.stem).unwrap();
        let f = run_image(s.stems.get_mut(&i.stem).unwrap(), spec, bytes).unwrap();
        let r = &reference["features"][key];
        let shape: Vec<usize> = r["shape"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
        if shape != f.shape {
            problems.push(format!("features {key}: shape {:?} vs Python's {shape:?}", f.shape));
            continue;
        }
        let stride = r["stride"].as_u64().unwrap() as usize;
        let samples = r["samples"].as_array().unwrap();
        let d = samples
            .iter()
            .enumerate()
            .map(|(k, v)| (f.data[k * stride] as f64 - v.as_f64().unwrap()).abs())
            .fold(0.0, f64::max);
        {
            let mut m = MAX_DIFF.lock().unwrap();
            m[2] = m[2].max(d);
        }
        if d > ftol {
            problems.push(format!("features {key}: samples differ by {d:.3e} > {ftol}"));
        }
        features.insert((i.stem, i.sensor), f);
    }
    let ro = RunOptions::new().unwrap();

    // Branches in their own frames.
    let mut cam: Vec<Vec<BoxDet>> = Vec::new();
    for b in Branch::ALL {
        let spec = &m.branches[b.index()];
        let got = run_branch(s.branch(b), spec, &features, &ro, || false).unwrap();
        // parity.json rounds branch boxes to 1e-4 px and scores to 1e-6.
        compare_dets(
            &format!("branch {b}"),
            &dets_of(&reference["branches"][b.name()]),
            &got,
            score_tol + 1e-6,
            box_tol,
            &mut problems,
        );
        cam.push(to_camera_right(&got, spec.frame, spec.frame_size));
    }
    // Gates.
    for (name, spec, sess) in
        [("deep", &m.gates.deep, &mut s.deep), ("attention", &m.gates.attention, &mut s.attention)]
    {
        let got = run_learned(sess, spec, &features, m.configurations.len(), &ro, || false, &mut Vec::new()).unwrap();
        let want = reference["gates"][name].as_array().unwrap();
        let d = want.iter().zip(&got).map(|(w, g)| (w.as_f64().unwrap() - *g as f64).abs()).fold(0.0, f64::max);
        if want.len() != got.len() || d > tol["gate"].as_f64().unwrap_or(1e-4) {
            problems.push(format!("gate {name}: {} losses, differ by {d:.3e}", got.len()));
        }
    }
    // Fused configurations: projection + WBF, identical detections within 1e-4.
    let configs = reference["configurations"].as_object().unwrap();
    assert!(!configs.is_empty());
    for (idx, r) in configs {
        let branches: BranchSet = r["branches"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| Branch::try_from(b.as_u64().unwrap() as u32).unwrap())
            .collect();
        let lists: Vec<Vec<BoxDet>> = branches.iter().map(|b| cam[b.index()].clone()).collect();
        let fused: Vec<BoxDet> =
            weighted_boxes_fusion(&lists, None, &WbfParams::default()).unwrap().into_iter().map(|f| f.det).collect();
        compare_dets(
            &format!("configuration {idx} ({branches})"),
            &dets_of(r),
            &fused,
            score_tol + 1e-6,
            box_tol,
            &mut problems,
        );
    }
    problems
}

#[test]
fn rust_matches_python_on_the_pack_fixture_frame() {
    let mut checked = 0;
    for p in packs() {
        if !p.join("manifest.json").is_file() {
            eprintln!("parity: skipping {}: no pack there", p.display());
            continue;
        }
        let problems = check(&p);
        assert!(problems.is_empty(), "{}: Rust/Python parity fails:\n  {}", p.display(), problems.join("\n  "));
        let m = *MAX_DIFF.lock().unwrap();
        eprintln!(
            "parity: {} matches parity.json (max differences: features {:.2e}, scores {:.2e}, boxes {:.2e} px)",
            p.display(),
            m[2],
            m[0],
            m[1]
        );
        checked += 1;
    }
    if checked == 0 {
        eprintln!("parity: SKIPPED: no model pack present (models/pack, target/pack-smoke, $ECOFUSION_PARITY_PACK)");
    }
}
