//! Rust/Python parity on a real model pack.
//!
//! Issue 5's done-when: stem features within 1e-4, identical fused detections
//! within 1e-4 in box coordinates. `python -m ecofusion_models.parity --pack
//! DIR` (also run by the trainer's export) writes into the pack
//! `parity_inputs.npz` (the fixture frame's native uint8 inputs) and
//! `parity.json`, which holds
//!
//! * the PyTorch outputs on that frame (`features`, `branches`, `gates`,
//!   `configurations`) and `export_parity`, the ONNX-vs-PyTorch differences
//!   Python measured (issue 4; Python asserts them, and so does
//!   [`rust_onnx_matches_the_pytorch_export`] here with the same bounds);
//! * `pipeline`: the ONNX Runtime outputs of the pack's files on that frame
//!   (session options as `service/src/runtime`) and the *Python pipeline*
//!   (BEV->camera projection, `ensemble_boxes` WBF) on those outputs for every
//!   configuration of Φ.
//!
//! [`rust_pipeline_matches_the_python_pipeline`] compares pipelines on the
//! same branch outputs, so float32 differences between PyTorch's and ONNX
//! Runtime's kernels do not enter: fused boxes within 1e-4 px, scores within
//! 1e-5, the same detections (as sets), on the branch outputs Python recorded
//! (the projection and fusion alone); on the service's own ONNX Runtime run
//! (stems, branches, projection, fusion) the same, except boxes within 0.01 px,
//! since ONNX Runtime's float32 kernels differ between kinds of CPU and
//! `parity.json` may come from another one (its export bound, `tolerance.boxes_px`);
//! boxes and scores are compared as the service publishes them (`f32`).
//!
//! Detection lists are compared as sets, and where scores tie, as
//! `parity.match_detections` and `parity.undecidable` on the Python side do:
//! float error may exchange near-tied detections (counted, a tenth of a list
//! at most), and a configuration whose inputs hold a tie among overlapping
//! boxes of one label (exact, for the pipeline alone, where numpy's unstable
//! sort orders them; within twice the measured score difference, end to end)
//! has more than one right answer and is counted, not compared. An untrained
//! pack's branches give many equal scores; the committed pack, none.
//!
//! Packs checked: `$ECOFUSION_PARITY_PACK`, `models/pack`, `target/pack-smoke`.
//! An absent pack is skipped with a message; a present one must pass (and
//! must carry its parity files, with the `pipeline` section).

use ecofusion_service::branches::run_branch;
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::fuse::project::to_camera_right;
use ecofusion_service::fuse::wbf::{WbfParams, weighted_boxes_fusion};
use ecofusion_service::gate::run_learned;
use ecofusion_service::pack::ModelPack;
use ecofusion_service::stems::{FeatureMap, run_image};
use ecofusion_types::manifest::{FeatureInput, Manifest};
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
    v.retain(|p| {
        let present = p.join("manifest.json").is_file();
        if !present {
            eprintln!("parity: skipping {}: no pack there", p.display());
        }
        present
    });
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
    let boxes = v["boxes"].as_array().expect("boxes");
    let scores = v["scores"].as_array().expect("scores");
    let labels = v["labels"].as_array().expect("labels");
    assert_eq!(boxes.len(), scores.len());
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

fn branch_set(v: &Value) -> BranchSet {
    v.as_array().unwrap().iter().map(|b| Branch::try_from(b.as_u64().unwrap() as u32).unwrap()).collect()
}

/// The service's projection and fusion (`service/src/ecofusion`, step 6) of
/// native-frame branch outputs (`branches[b.index()]`) for `config`, in f64.
fn fuse(m: &Manifest, branches: &[Vec<BoxDet>], config: BranchSet) -> Vec<BoxDet> {
    let lists: Vec<Vec<BoxDet>> = config
        .iter()
        .map(|b| {
            let spec = &m.branches[b.index()];
            to_camera_right(&branches[b.index()], spec.frame, spec.frame_size)
        })
        .collect();
    weighted_boxes_fusion(&lists, None, &WbfParams::default()).unwrap().into_iter().map(|f| f.det).collect()
}

/// [`fuse`] as the service publishes it: the `Detection` fields are `f32`.
fn fuse_published(m: &Manifest, branches: &[Vec<BoxDet>], config: BranchSet) -> Vec<BoxDet> {
    fuse(m, branches, config)
        .into_iter()
        .map(|d| BoxDet { bbox: d.bbox.map(|v| v as f32 as f64), score: d.score as f32 as f64, ..d })
        .collect()
}

/// Largest differences seen, by what was compared.
#[derive(Default)]
struct Worst(BTreeMap<&'static str, f64>);

impl Worst {
    fn see(&mut self, key: &'static str, d: f64) {
        let e = self.0.entry(key).or_insert(0.0);
        *e = e.max(d);
    }
    fn add(&mut self, key: &'static str) {
        *self.0.entry(key).or_insert(0.0) += 1.0;
    }
    fn get(&self, key: &str) -> f64 {
        self.0.get(key).copied().unwrap_or(0.0)
    }
}

/// Two detections that NMS could have exchanged overlap at least this much
/// (the RoI heads' NMS threshold, `models/ecofusion_models/nets/branches.py`).
const NMS_IOU: f64 = 0.5;
/// Closer than this (px, any coordinate): one candidate, not two exchanged.
const EXCHANGE_PX: f64 = 1.0;
/// At most this share of a list (and at least one) may be exchanged at near ties.
const MAX_EXCHANGED: f64 = 0.1;
/// One float32 step at 1.0 is 6e-8: the least score gap taken for a near tie.
const MIN_TIE: f64 = 1.2e-7;

fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let ix = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let iy = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = ix * iy;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

fn box_diff(a: &BoxDet, b: &BoxDet) -> f64 {
    (0..4).map(|k| (a.bbox[k] - b.bbox[k]).abs()).fold(0.0, f64::max)
}

/// `parity.match_detections` of the Python side: the two lists as sets.
///
/// Float error moves a score by `score_tol` and a box by `box_tol` at most,
/// but where two scores lie within `score_tol` it may exchange their order and
/// with it what NMS and the top-k cut keep. So (1) order is free: each wanted
/// detection pairs with an unpaired one of the same label, score and box within
/// bounds; (2) with `exchanges`, one left over on each side is an exchange when
/// both have the same label, scores within `score_tol`, boxes at least
/// `EXCHANGE_PX` apart, and either overlap as NMS compares them or both sit at
/// the bottom of equally long lists; (3) anything else is a difference.
/// Returns (paired, exchanged, left over in `want`, left over in `got`).
#[allow(clippy::type_complexity)]
fn match_dets(
    want: &[BoxDet],
    got: &[BoxDet],
    score_tol: f64,
    box_tol: f64,
    exchanges: bool,
) -> (Vec<(usize, usize)>, Vec<(usize, usize)>, Vec<usize>, Vec<usize>) {
    let mut free: Vec<bool> = vec![true; got.len()];
    let mut pairs = Vec::new();
    let mut left_a = Vec::new();
    for (i, a) in want.iter().enumerate() {
        let best = (0..got.len())
            .filter(|&j| free[j] && got[j].label == a.label && (got[j].score - a.score).abs() <= score_tol)
            .map(|j| (j, box_diff(a, &got[j])))
            .filter(|&(_, d)| d <= box_tol)
            .min_by(|x, y| x.1.total_cmp(&y.1));
        match best {
            Some((j, _)) => {
                free[j] = false;
                pairs.push((i, j));
            }
            None => left_a.push(i),
        }
    }
    let floor = |v: &[BoxDet]| v.iter().map(|d| d.score).fold(f64::INFINITY, f64::min);
    let (floor_a, floor_b) = (floor(want), floor(got));
    let mut exchanged = Vec::new();
    let mut only_a = Vec::new();
    for i in left_a {
        let a = &want[i];
        let pick = (0..got.len()).find(|&j| {
            let b = &got[j];
            exchanges
                && free[j]
                && b.label == a.label
                && (b.score - a.score).abs() <= score_tol
                && box_diff(a, b) >= EXCHANGE_PX
                && (iou(&a.bbox, &b.bbox) >= NMS_IOU
                    || (want.len() == got.len() && a.score - floor_a <= score_tol && b.score - floor_b <= score_tol))
        });
        match pick {
            Some(j) => {
                free[j] = false;
                exchanged.push((i, j));
            }
            None => only_a.push(i),
        }
    }
    let only_b = (0..got.len()).filter(|&j| free[j]).collect();
    (pairs, exchanged, only_a, only_b)
}

/// The same detections as sets ([`match_dets`]), scores and boxes within bounds.
#[allow(clippy::too_many_arguments)]
fn compare_dets(
    what: &str,
    want: &[BoxDet],
    got: &[BoxDet],
    score_tol: f64,
    box_tol: f64,
    exchanges: bool,
    worst: &mut Worst,
    key: (&'static str, &'static str),
    problems: &mut Vec<String>,
) {
    let (pairs, exchanged, only_a, only_b) = match_dets(want, got, score_tol, box_tol, exchanges);
    let allowed = ((MAX_EXCHANGED * (pairs.len() + exchanged.len()).max(1) as f64) as usize).max(1);
    if exchanged.len() > allowed {
        problems.push(format!(
            "{what}: {} detections exchanged at near ties, more than float error explains ({allowed})",
            exchanged.len()
        ));
        return;
    }
    if !only_a.is_empty() || !only_b.is_empty() {
        problems.push(format!(
            "{what}: {} of Python's {} detections without a counterpart among these {} (labels {:?} vs {:?}; \
             scores within {score_tol:e}, boxes within {box_tol:e} px)",
            only_a.len(),
            want.len(),
            got.len(),
            only_a.iter().map(|&i| want[i].label).take(10).collect::<Vec<_>>(),
            only_b.iter().map(|&j| got[j].label).take(10).collect::<Vec<_>>()
        ));
        return;
    }
    worst.see("exchanged at near ties", exchanged.len() as f64);
    for (i, j) in pairs {
        worst.see(key.0, (want[i].score - got[j].score).abs());
        worst.see(key.1, box_diff(&want[i], &got[j]));
    }
}

/// `parity.undecidable` of the Python side: whether score differences of `tie`
/// could change the fused result of `config`. WBF visits a label's boxes in
/// score order; two inputs of one label within `tie` of each other that
/// overlap, directly or through other boxes of that label (one connected group
/// of overlapping camera-frame boxes), may build other clusters in the other
/// order, and `tie` 0 still leaves exact ties to numpy's unstable sort.
fn undecidable(m: &Manifest, branches: &[Vec<BoxDet>], config: BranchSet, tie: f64) -> bool {
    let all: Vec<BoxDet> = config
        .iter()
        .flat_map(|b| {
            let spec = &m.branches[b.index()];
            to_camera_right(&branches[b.index()], spec.frame, spec.frame_size)
        })
        .collect();
    let mut labels: Vec<u32> = all.iter().map(|d| d.label).collect();
    labels.sort_unstable();
    labels.dedup();
    labels.into_iter().any(|label| {
        let v: Vec<&BoxDet> = all.iter().filter(|d| d.label == label).collect();
        let overlap = |a: &BoxDet, b: &BoxDet| {
            a.bbox[2].min(b.bbox[2]) > a.bbox[0].max(b.bbox[0]) && a.bbox[3].min(b.bbox[3]) > a.bbox[1].max(b.bbox[1])
        };
        // Connected groups of overlapping boxes.
        let mut group = vec![usize::MAX; v.len()];
        for start in 0..v.len() {
            if group[start] != usize::MAX {
                continue;
            }
            group[start] = start;
            let mut todo = vec![start];
            while let Some(k) = todo.pop() {
                for n in 0..v.len() {
                    if group[n] == usize::MAX && overlap(v[k], v[n]) {
                        group[n] = start;
                        todo.push(n);
                    }
                }
            }
        }
        let mut order: Vec<usize> = (0..v.len()).collect();
        order.sort_by(|&x, &y| v[x].score.total_cmp(&v[y].score));
        order.windows(2).any(|w| v[w[1]].score - v[w[0]].score <= tie && group[w[0]] == group[w[1]])
    })
}

/// Largest difference between a feature map's data and a `parity.json` features entry.
fn feature_diff(key: &str, data: &[f32], shape: &[usize], r: &Value, problems: &mut Vec<String>) -> f64 {
    let want: Vec<usize> = r["shape"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    if want != shape {
        problems.push(format!("features {key}: shape {shape:?} vs Python's {want:?}"));
        return f64::INFINITY;
    }
    let stride = r["stride"].as_u64().unwrap() as usize;
    r["samples"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
        .map(|(k, v)| (data[k * stride] as f64 - v.as_f64().unwrap()).abs())
        .fold(0.0, f64::max)
}

/// One pack's fixture frame through the service's stems, branches and gates.
struct Run {
    reference: Value,
    manifest: Manifest,
    /// Per feature key, (data, shape).
    features: BTreeMap<String, (Vec<f32>, Vec<usize>)>,
    /// Native-frame detections, by `Branch::index`.
    branches: Vec<Vec<BoxDet>>,
    /// Gate name -> predicted losses.
    gates: BTreeMap<&'static str, Vec<f32>>,
}

fn run_pack(pack_dir: &Path) -> Run {
    let ref_path = pack_dir.join("parity.json");
    assert!(
        ref_path.is_file(),
        "{}: missing (run `python -m ecofusion_models.parity --pack {}`)",
        ref_path.display(),
        pack_dir.display()
    );
    let reference: Value = serde_json::from_str(&std::fs::read_to_string(&ref_path).unwrap()).unwrap();
    let inputs = read_npz(&pack_dir.join("parity_inputs.npz"));
    let pack = ModelPack::load(pack_dir).unwrap();
    let manifest = pack.manifest().clone();
    let rt = ecofusion_service::runtime::try_default().expect("ONNX Runtime (cargo xtask setup, or ORT_DYLIB_PATH)");
    let mut s = pack.open(rt).unwrap();
    let mut fm = FeatureMap::default();
    let mut features = BTreeMap::new();
    // Every stem run a branch or a gate reads (the gates may read fewer than all five).
    let mut wanted: Vec<&FeatureInput> = Vec::new();
    for i in manifest.branches.iter().flat_map(|b| &b.inputs).chain(&manifest.gates.deep.inputs) {
        if !wanted.iter().any(|w| (w.stem, w.sensor) == (i.stem, i.sensor)) {
            wanted.push(i);
        }
    }
    for i in wanted {
        let key = i.tensor.name.as_str();
        let (_, bytes) = inputs.get(key).unwrap_or_else(|| panic!("parity_inputs.npz has no `{key}`"));
        let spec = manifest.stem(i.stem).unwrap();
        let f = run_image(s.stems.get_mut(&i.stem).unwrap(), spec, bytes).unwrap();
        features.insert(key.to_string(), (f.data.clone(), f.shape.clone()));
        fm.insert((i.stem, i.sensor), f);
    }
    let ro = RunOptions::new().unwrap();
    let branches = Branch::ALL
        .iter()
        .map(|&b| run_branch(s.branch(b), &manifest.branches[b.index()], &fm, &ro, || false).unwrap())
        .collect();
    let mut gates = BTreeMap::new();
    for (name, spec, sess) in
        [("deep", &manifest.gates.deep, &mut s.deep), ("attention", &manifest.gates.attention, &mut s.attention)]
    {
        let got = run_learned(sess, spec, &fm, manifest.configurations.len(), &ro, || false, &mut Vec::new()).unwrap();
        gates.insert(name, got);
    }
    Run { reference, manifest, features, branches, gates }
}

/// Issue 5: the service's stems match PyTorch within 1e-4; its projection and
/// fusion equal the Python pipeline's on the same ONNX Runtime branch outputs.
fn check_pipeline(run: &Run, worst: &mut Worst) -> Vec<String> {
    let mut problems = Vec::new();
    let r = &run.reference;
    let p = &r["pipeline"];
    if !p.is_object() {
        return vec![
            "parity.json has no `pipeline` section: run `python -m ecofusion_models.parity --pack <pack>`".into(),
        ];
    }
    let box_tol = p["tolerance"]["boxes_px"].as_f64().unwrap();
    let score_tol = p["tolerance"]["scores"].as_f64().unwrap();
    assert!(box_tol <= 1e-4 && score_tol <= 1e-5, "pipeline tolerance loosened in parity.json: {}", p["tolerance"]);
    // The Python side fused with the service's parameters.
    let wbf = WbfParams::default();
    let pw = &p["wbf"];
    assert_eq!(pw["iou_thr"].as_f64(), Some(wbf.iou_thr), "{pw}");
    assert_eq!(pw["skip_box_thr"].as_f64(), Some(wbf.skip_box_thr), "{pw}");
    assert_eq!(pw["conf_type"].as_str(), Some("avg"), "{pw}");
    let size: Vec<f64> = pw["image_size"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(size, wbf.image_size, "{pw}");

    // Stems: PyTorch reference within 1e-4 (and the Python ONNX Runtime run, reported).
    let ftol = r["tolerance"]["features"].as_f64().unwrap_or(1e-4).min(1e-4);
    for (key, (data, shape)) in &run.features {
        let d = feature_diff(key, data, shape, &r["features"][key.as_str()], &mut problems);
        worst.see("features vs pytorch", d);
        if d > ftol {
            problems.push(format!("features {key}: differ from PyTorch by {d:.3e} > {ftol}"));
        }
        let d = feature_diff(key, data, shape, &p["features"][key.as_str()], &mut problems);
        worst.see("features vs python ort", d);
        if d > ftol {
            problems.push(format!("features {key}: differ from Python's ONNX Runtime run by {d:.3e} > {ftol}"));
        }
    }
    // Gates: PyTorch reference within its bound.
    let gtol = r["tolerance"]["gate"].as_f64().unwrap_or(1e-4);
    for (name, got) in &run.gates {
        let want = r["gates"][*name].as_array().unwrap();
        let d = want.iter().zip(got).map(|(w, g)| (w.as_f64().unwrap() - *g as f64).abs()).fold(0.0, f64::max);
        worst.see("gates vs pytorch", d);
        if want.len() != got.len() || d > gtol {
            problems.push(format!("gate {name}: {} losses vs {}, differ by {d:.3e}", got.len(), want.len()));
        }
        let want = p["gates"][*name].as_array().unwrap();
        let d = want.iter().zip(got).map(|(w, g)| (w.as_f64().unwrap() - *g as f64).abs()).fold(0.0, f64::max);
        worst.see("gates vs python ort", d);
        if want.len() != got.len() || d > gtol {
            problems.push(format!("gate {name}: differs from Python's ONNX Runtime run by {d:.3e}"));
        }
    }
    // Branch outputs: the service's ONNX Runtime run against Python's (the pipelines' inputs).
    // These two ONNX Runtime runs agree to 1e-13 px on the same kind of CPU, but `parity.json`
    // may come from another: ORT picks its float32 kernels by instruction set, and a run on
    // an AMD EPYC against a reference written on an Intel Xeon measured boxes 1.2e-4 px apart
    // (fused, 7.4e-4 px). So everything downstream of this machine's own ORT run is held to
    // the export bound (0.01 px); the pipeline itself, on the branch outputs Python recorded,
    // stays within `box_tol` (1e-4 px) below.
    let export_box_tol = r["tolerance"]["boxes_px"].as_f64().unwrap();
    assert!(export_box_tol <= 0.01, "export box bound loosened in parity.json: {}", r["tolerance"]);
    let ort_box_tol = box_tol.max(export_box_tol);
    let mut recorded: Vec<Vec<BoxDet>> = Vec::new();
    for b in Branch::ALL {
        let want = dets_of(&p["branches"][b.name()]);
        compare_dets(
            &format!("branch {b} (ONNX Runtime, Rust vs Python)"),
            &want,
            &run.branches[b.index()],
            score_tol,
            ort_box_tol,
            true,
            worst,
            ("branch scores vs python ort", "branch boxes px vs python ort"),
            &mut problems,
        );
        recorded.push(want);
    }
    // What float error moved the service's branch scores by (against Python's ONNX Runtime
    // run): two inputs within twice that may be fused in either order.
    let tie = (2.0 * worst.get("branch scores vs python ort")).max(MIN_TIE);
    // Fused configurations: every one Python recorded, on both inputs.
    let configs = p["configurations"].as_array().unwrap();
    assert!(!configs.is_empty(), "pipeline.configurations is empty");
    for c in configs {
        let set = branch_set(&c["branches"]);
        let idx = c["index"].as_u64().unwrap() as usize;
        let phi: Option<BranchSet> = run
            .manifest
            .configurations
            .get(idx)
            .map(|c| c.iter().map(|&b| Branch::try_from(b as u32).unwrap()).collect());
        assert_eq!(phi, Some(set), "configuration {idx}: not the manifest's Φ[{idx}]");
        let want = dets_of(c);
        worst.see("fused boxes (count)", want.len() as f64);
        // Exact score ties leave the order to numpy's sort (not stable beyond 16 elements):
        // Python's reference is then one of several, and is counted, not compared.
        if undecidable(&run.manifest, &recorded, set, 0.0) {
            worst.add("configurations with exact ties (not compared)");
            continue;
        }
        // The same in f64, before the published f32 rounding (reported; bounded by the published check).
        compare_dets(
            &format!("configuration {idx} ({set}), projection + WBF of Python's branch outputs, f64"),
            &want,
            &fuse(&run.manifest, &recorded, set),
            score_tol,
            box_tol,
            false,
            worst,
            ("pipeline-only f64 scores", "pipeline-only f64 boxes px"),
            &mut problems,
        );
        compare_dets(
            &format!("configuration {idx} ({set}), projection + WBF of Python's branch outputs"),
            &want,
            &fuse_published(&run.manifest, &recorded, set),
            score_tol,
            box_tol,
            false,
            worst,
            ("pipeline-only scores", "pipeline-only boxes px"),
            &mut problems,
        );
        if undecidable(&run.manifest, &run.branches, set, tie) {
            worst.add("configurations open to float error (end-to-end not compared)");
            continue;
        }
        compare_dets(
            &format!("configuration {idx} ({set}), the service's own run"),
            &want,
            &fuse_published(&run.manifest, &run.branches, set),
            score_tol,
            ort_box_tol,
            true,
            worst,
            ("end-to-end scores", "end-to-end boxes px"),
            &mut problems,
        );
    }
    worst.see("configurations", configs.len() as f64);
    problems
}

/// Issue 4's export parity, as the service sees it: its ONNX Runtime branch
/// outputs and fused configurations against the PyTorch ones, within
/// `parity.json`'s own bounds (boxes 0.01 px, scores 1e-4): float32 kernel
/// differences, amplified by box decoding, move boxes by up to ~1e-3 px.
fn check_export(run: &Run, worst: &mut Worst) -> Vec<String> {
    let mut problems = Vec::new();
    let r = &run.reference;
    let tol = &r["tolerance"];
    // Files written before the `rounding` key rounded PyTorch scores to 1e-6 (boxes to 1e-4 px).
    let rounding = if r.get("rounding").is_some() { 0.0 } else { 1e-6 };
    let score_tol = tol["scores"].as_f64().unwrap_or(1e-4) + rounding;
    let box_tol = tol["boxes_px"].as_f64().unwrap_or(0.01);
    for b in Branch::ALL {
        compare_dets(
            &format!("branch {b} (Rust ONNX Runtime vs PyTorch)"),
            &dets_of(&r["branches"][b.name()]),
            &run.branches[b.index()],
            score_tol,
            box_tol,
            true,
            worst,
            ("branch scores", "branch boxes px"),
            &mut problems,
        );
    }
    let torch: Vec<Vec<BoxDet>> = Branch::ALL.iter().map(|b| dets_of(&r["branches"][b.name()])).collect();
    let tie = (2.0 * worst.get("branch scores")).max(MIN_TIE);
    for (idx, c) in r["configurations"].as_object().unwrap() {
        let set = branch_set(&c["branches"]);
        if undecidable(&run.manifest, &torch, set, tie) || undecidable(&run.manifest, &run.branches, set, tie) {
            worst.add("configurations open to float error (not compared)");
            continue;
        }
        compare_dets(
            &format!("configuration {idx} ({set}) (Rust ONNX Runtime vs PyTorch)"),
            &dets_of(c),
            &fuse_published(&run.manifest, &run.branches, set),
            score_tol,
            box_tol,
            true,
            worst,
            ("fused scores", "fused boxes px"),
            &mut problems,
        );
    }
    problems
}

#[test]
fn rust_pipeline_matches_the_python_pipeline() {
    let mut checked = 0;
    for p in packs() {
        let run = run_pack(&p);
        let mut w = Worst::default();
        let problems = check_pipeline(&run, &mut w);
        assert!(
            problems.is_empty(),
            "{}: Rust/Python pipeline parity fails:\n  {}",
            p.display(),
            problems.join("\n  ")
        );
        eprintln!(
            "parity: {}: pipeline matches Python's ({} configurations recorded, {} fused boxes at most): \
             features {:.2e} vs PyTorch ({:.2e} vs Python ORT); branch outputs vs Python ORT: scores {:.2e}, boxes {:.2e} px; \
             fused, projection + WBF alone: scores {:.2e}, boxes {:.2e} px as published (f32), {:.2e} px in f64; \
             fused, the service's own run: scores {:.2e}, boxes {:.2e} px; gates {:.2e} vs PyTorch ({:.2e} vs Python ORT)",
            p.display(),
            w.get("configurations"),
            w.get("fused boxes (count)"),
            w.get("features vs pytorch"),
            w.get("features vs python ort"),
            w.get("branch scores vs python ort"),
            w.get("branch boxes px vs python ort"),
            w.get("pipeline-only scores"),
            w.get("pipeline-only boxes px"),
            w.get("pipeline-only f64 boxes px"),
            w.get("end-to-end scores"),
            w.get("end-to-end boxes px"),
            w.get("gates vs pytorch"),
            w.get("gates vs python ort"),
        );
        let exact = w.get("configurations with exact ties (not compared)");
        let open = w.get("configurations open to float error (end-to-end not compared)");
        eprintln!(
            "parity: {}: {exact} configurations hold exact score ties (pipeline not compared), \
             {open} more are open to float error at near ties (end-to-end not compared), \
             {} detections exchanged at near ties at most",
            p.display(),
            w.get("exchanged at near ties")
        );
        assert!(
            exact < w.get("configurations"),
            "{}: every configuration holds an exact score tie: nothing compared",
            p.display()
        );
        checked += 1;
    }
    if checked == 0 {
        eprintln!("parity: SKIPPED: no model pack present (models/pack, target/pack-smoke, $ECOFUSION_PARITY_PACK)");
    }
}

#[test]
fn rust_onnx_matches_the_pytorch_export() {
    for p in packs() {
        let run = run_pack(&p);
        let mut w = Worst::default();
        let problems = check_export(&run, &mut w);
        assert!(problems.is_empty(), "{}: export parity fails:\n  {}", p.display(), problems.join("\n  "));
        eprintln!(
            "parity: {}: export parity (Rust ONNX Runtime vs PyTorch): branch scores {:.2e}, boxes {:.2e} px; fused scores {:.2e}, boxes {:.2e} px",
            p.display(),
            w.get("branch scores"),
            w.get("branch boxes px"),
            w.get("fused scores"),
            w.get("fused boxes px"),
        );
        eprintln!(
            "parity: {}: export parity: {} recorded configurations open to float error at near ties (not compared), \
             {} detections exchanged at near ties at most",
            p.display(),
            w.get("configurations open to float error (not compared)"),
            w.get("exchanged at near ties")
        );
    }
}

fn det(x: f64, score: f64) -> BoxDet {
    BoxDet { bbox: [x, 0.0, x + 10.0, 10.0], score, label: 1 }
}

#[test]
fn matching_allows_what_float_error_can_do_and_nothing_else() {
    let mut w = Worst::default();
    let mut problems = Vec::new();
    let mut cmp = |want: &[BoxDet], got: &[BoxDet], exchanges: bool| {
        problems.clear();
        compare_dets("t", want, got, 1e-4, 0.01, exchanges, &mut w, ("s", "b"), &mut problems);
        problems.len()
    };
    let want: Vec<BoxDet> = (0..10).map(|i| det(100.0 * i as f64, 0.9 - 0.05 * i as f64)).collect();
    // Near-tied detections in the other order: the same set.
    let mut swapped = want.clone();
    swapped.swap(3, 4);
    assert_eq!(cmp(&want, &swapped, false), 0);
    // A box moved beyond the bound, same score: a difference, with or without exchanges.
    let mut moved = want.clone();
    moved[2].bbox[0] += 0.02;
    assert_eq!(cmp(&want, &moved, false), 1);
    assert_eq!(cmp(&want, &moved, true), 1);
    // NMS kept the other of two overlapping near-tied candidates: an exchange, only where allowed.
    let mut nms = want.clone();
    nms[5] = BoxDet { bbox: [502.0, 0.0, 512.0, 10.0], score: want[5].score + 5e-5, label: 1 };
    assert_eq!(cmp(&want, &nms, true), 0);
    assert_eq!(cmp(&want, &nms, false), 1);
    // Every box shifted by 2 px with its score kept: an export defect, not near ties.
    let shifted: Vec<BoxDet> = want.iter().map(|d| BoxDet { bbox: d.bbox.map(|v| v + 2.0), ..*d }).collect();
    assert_eq!(cmp(&want, &shifted, true), 1);
    // A detection missing: a difference.
    assert_eq!(cmp(&want, &want[..9], true), 1);
}
