//! `ecofusion snapshot`: one real cycle of the service's pipeline on one
//! frame of a RADIATE-layout sequence, rendered as a PNG.
//!
//! The frame is loaded as `ecofusion eval` loads frames
//! ([`crate::cache::FrameBuffers`]: the drivers crate's reader, the
//! SDK's synchronisation to the radar frame, the headers ingest would
//! see) and handed to [`EcoFusionPipeline::process`] as a [`CycleInput`]
//! with every sensor measuring, the sequence's scene kind as context and
//! the service's deadline. Warm-up cycles on the same frame come first
//! (ONNX Runtime's first run of a model is slow), so the latency shown is
//! a steady one. [`render`] then draws the right camera with the fused
//! boxes and the radar BEV with the BEV branches' own boxes
//! ([`EcoFusionPipeline::last_branch_boxes`]), with ground truth where the
//! sequence has it; [`draw`] holds the primitives.
//!
//! ```no_run
//! use ecofusion_eval::snapshot::{SnapshotArgs, SnapshotGate, run};
//! let args = SnapshotArgs {
//!     data: "target/data/full".into(),
//!     sequence: Some("city_6_0".into()),
//!     frame: 20,
//!     pack: "models/pack".into(),
//!     out: "snapshot.png".into(),
//!     gate: SnapshotGate::Attention,
//!     lambda_e: 0.01,
//!     gamma: 0.5,
//!     energy_profile: "px2".into(),
//!     deadline_ms: 100,
//!     warmup: 1,
//!     min_score: 0.3,
//!     threads: None,
//! };
//! let summary = run(&args)?;
//! println!("{}", summary.to_json());
//! # Ok::<(), ecofusion_eval::snapshot::SnapshotError>(())
//! ```

pub mod draw;
pub mod render;

use crate::cache::FrameBuffers;
use ecofusion_radiate::Sequence;
use ecofusion_service::ecofusion::{EcoFusionConfig, EcoFusionPipeline, PipelineError, late_fusion};
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::gate::GateKind;
use ecofusion_service::optimize::OptimizeParams;
use ecofusion_service::pack::ModelPack;
use ecofusion_service::pipeline::{CycleInput, CycleOutput, Pipeline};
use ecofusion_types::calib::RADAR_SIZE_PX;
use ecofusion_types::{BranchFrame, BranchSet, Sensor, SensorSet};
use render::{BevTruth, CameraTruth, Image, SnapshotScene};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Which gate decides the snapshot's cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SnapshotGate {
    /// The knowledge gate (scene table; the scene kind from `meta.json`).
    Knowledge,
    /// The deep gate (ONNX on every stem's features).
    Deep,
    /// The attention gate (ONNX on every stem's features).
    Attention,
    /// No gate: late fusion (radar, both cameras, lidar), fixed.
    Late,
}

impl SnapshotGate {
    /// The name shown in the header.
    pub const fn name(self) -> &'static str {
        match self {
            SnapshotGate::Knowledge => "knowledge",
            SnapshotGate::Deep => "deep",
            SnapshotGate::Attention => "attention",
            SnapshotGate::Late => "late fusion (fixed)",
        }
    }
}

/// `ecofusion snapshot` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct SnapshotArgs {
    /// A RADIATE-layout sequence folder, or a folder of them (then --sequence names one).
    #[arg(long)]
    pub data: PathBuf,
    /// The sequence inside --data, by folder name (e.g. city_6_0).
    #[arg(long)]
    pub sequence: Option<String>,
    /// RADIATE radar frame index (the N of Navtech_Cartesian/%06d.png); the
    /// other sensors' frames are synchronised to it as the RADIATE SDK does.
    #[arg(long)]
    pub frame: u32,
    /// Model pack folder.
    #[arg(long, default_value = "models/pack")]
    pub pack: PathBuf,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Gate deciding the cycle.
    #[arg(long, value_enum, default_value = "attention")]
    pub gate: SnapshotGate,
    /// λ_E: weight of energy against predicted loss, in [0, 1].
    #[arg(long, default_value_t = ecofusion_service::defaults::LAMBDA_E)]
    pub lambda_e: f64,
    /// γ: candidates are configurations within γ of the lowest predicted loss.
    #[arg(long, default_value_t = ecofusion_service::defaults::GAMMA)]
    pub gamma: f64,
    /// Energy profile of the pack (px2, or host from `ecofusion profile`).
    #[arg(long, default_value = "px2")]
    pub energy_profile: String,
    /// Cycle deadline, milliseconds (the service's default).
    #[arg(long, default_value_t = ecofusion_service::defaults::DEADLINE_MS)]
    pub deadline_ms: u64,
    /// Cycles run on the same frame before the one shown.
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Boxes scoring below this are not drawn.
    #[arg(long, default_value_t = 0.3)]
    pub min_score: f64,
    /// ONNX Runtime intra-op threads (default: the cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// Why a snapshot failed; each names the path or index and the fix.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// The data folder or sequence is missing or unreadable.
    #[error("{path}: {message}\n  fix: {fix}")]
    Data {
        /// The folder or file.
        path: PathBuf,
        /// What is wrong.
        message: String,
        /// What to do.
        fix: String,
    },
    /// The radar frame index is not in the sequence.
    #[error(
        "radar frame {frame} is not in {dir} (it has {available})\n  fix: pass --frame with one of those radar frame indices"
    )]
    Frame {
        /// The index asked for.
        frame: u32,
        /// The sequence's radar folder.
        dir: PathBuf,
        /// The indices it has.
        available: String,
    },
    /// No manifest at the pack path.
    #[error(
        "no model pack at {dir}: {manifest} does not exist\n  fix: build one with `cargo xtask train --full` (or `--smoke`), or pass --pack DIR pointing at a pack"
    )]
    NoPack {
        /// The pack folder.
        dir: PathBuf,
        /// Its manifest path.
        manifest: PathBuf,
    },
    /// The pack or a pipeline stage failed (the message names the file).
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// Writing the PNG failed.
    #[error("writing {path}: {message}\n  fix: pass --out with a writable file path")]
    Output {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

/// What the snapshot showed (printed as one JSON line by the binary).
#[derive(Debug, Clone, serde::Serialize)]
pub struct SnapshotSummary {
    /// The PNG written.
    pub out: PathBuf,
    /// Image size, pixels.
    pub width: usize,
    /// Image size, pixels.
    pub height: usize,
    /// Sequence name.
    pub sequence: String,
    /// Scene kind.
    pub scene: String,
    /// Radar frame index.
    pub frame: u32,
    /// Gate.
    pub gate: String,
    /// The chosen configuration's branches (`+`-joined; `none`).
    pub configuration: String,
    /// The branches that ran.
    pub branches: String,
    /// Predicted loss of the chosen configuration (`None` for a fixed one).
    pub predicted_loss: Option<f32>,
    /// Compute energy of the cycle, joules.
    pub energy_j: f64,
    /// Late fusion's compute energy in the same profile, joules.
    pub late_fusion_energy_j: f64,
    /// Wall time of the cycle shown, ms.
    pub latency_ms: f64,
    /// The stage that overran the deadline, if any.
    pub overrun_stage: Option<String>,
    /// Fused detections in the cycle's output.
    pub detections: usize,
    /// Fused detections drawn (score at least `min_score`).
    pub detections_drawn: usize,
    /// BEV branch boxes drawn.
    pub bev_boxes_drawn: usize,
    /// Ground-truth boxes drawn (camera and radar).
    pub truth_drawn: usize,
    /// Which ground truth the camera boxes are
    /// ([`ecofusion_radiate::TruthSource::describe`]).
    pub ground_truth: String,
    /// Radar crop `[x0, y0, side]`, radar pixels.
    pub bev_crop: [f64; 3],
    /// Where the camera panel is in the image `[x, y, w, h]`.
    pub camera_panel: [usize; 4],
    /// Where the radar panel is `[x, y, w, h]`.
    pub bev_panel: [usize; 4],
}

impl SnapshotSummary {
    /// One JSON line.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    }
}

fn is_sequence(dir: &Path) -> bool {
    dir.join("Navtech_Cartesian").is_dir() || dir.join("meta.json").is_file()
}

fn sequence_names(data: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(data)
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok())
        .filter(|e| is_sequence(&e.path()))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn name_list(names: &[String]) -> String {
    const SHOWN: usize = 12;
    let mut s = names.iter().take(SHOWN).cloned().collect::<Vec<_>>().join(", ");
    if names.len() > SHOWN {
        s.push_str(&format!(", ... ({} in all)", names.len()));
    }
    s
}

/// The sequence folder `--data` / `--sequence` name.
pub fn resolve_sequence(data: &Path, sequence: Option<&str>) -> Result<PathBuf, SnapshotError> {
    let layout_fix = "pass --data with a RADIATE-layout sequence folder (holding Navtech_Cartesian/, zed_right/, ...) \
                      or a folder of such sequences (e.g. target/data/full)";
    if !data.is_dir() {
        return Err(SnapshotError::Data {
            path: data.into(),
            message: "no such folder".into(),
            fix: layout_fix.into(),
        });
    }
    if let Some(name) = sequence {
        if is_sequence(data) && data.file_name().is_some_and(|n| n == name) {
            return Ok(data.into());
        }
        let dir = data.join(name);
        if is_sequence(&dir) {
            return Ok(dir);
        }
        let names = sequence_names(data);
        return Err(SnapshotError::Data {
            path: dir,
            message: format!("no sequence `{name}` in {}", data.display()),
            fix: if names.is_empty() {
                layout_fix.into()
            } else {
                format!("pass --sequence with one of: {}", name_list(&names))
            },
        });
    }
    if is_sequence(data) {
        return Ok(data.into());
    }
    let names = sequence_names(data);
    Err(SnapshotError::Data {
        path: data.into(),
        message: if names.is_empty() {
            "neither a RADIATE-layout sequence (no Navtech_Cartesian/ or meta.json) nor a folder of them".into()
        } else {
            format!("a folder of sequences ({} found): which one?", names.len())
        },
        fix: if names.is_empty() {
            layout_fix.into()
        } else {
            format!("pass --sequence with one of: {}", name_list(&names))
        },
    })
}

/// `1, 3` or `1..=40 (40 frames)`: radar frame indices, compactly.
pub fn describe_indices(idx: &[u32]) -> String {
    let (Some(&first), Some(&last)) = (idx.first(), idx.last()) else {
        return "no radar frames".into();
    };
    if idx.len() <= 8 {
        return format!("radar frames {}", idx.iter().map(u32::to_string).collect::<Vec<_>>().join(", "));
    }
    if last.checked_sub(first).map(|d| d as usize + 1) == Some(idx.len()) {
        format!("radar frames {first}..={last} ({} frames)", idx.len())
    } else {
        format!("{} radar frames between {first} and {last}, with gaps", idx.len())
    }
}

fn cycle(p: &mut EcoFusionPipeline, input: CycleInput<'_>) -> Result<(CycleOutput, f64), SnapshotError> {
    let t = Instant::now();
    let out = p.process(&input)?;
    Ok((out, t.elapsed().as_secs_f64() * 1e3))
}

/// Runs `ecofusion snapshot`: one cycle on the frame, the PNG written.
#[tracing::instrument(name = "snapshot", skip_all, fields(data = %args.data.display(), frame = args.frame, gate = args.gate.name()))]
pub fn run(args: &SnapshotArgs) -> Result<SnapshotSummary, SnapshotError> {
    let manifest = args.pack.join("manifest.json");
    if !manifest.is_file() {
        return Err(SnapshotError::NoPack { dir: args.pack.clone(), manifest });
    }
    let dir = resolve_sequence(&args.data, args.sequence.as_deref())?;
    let seq = Sequence::open(&dir).map_err(|e| SnapshotError::Data {
        path: dir.clone(),
        message: e.to_string(),
        fix: "check the sequence against the RADIATE layout (docs/simulator.md)".into(),
    })?;
    if seq.frame(Sensor::Radar, args.frame).is_none() {
        let idx: Vec<u32> = seq.frames(Sensor::Radar).iter().map(|f| f.index).collect();
        return Err(SnapshotError::Frame {
            frame: args.frame,
            dir: dir.join(Sensor::Radar.radiate_folder()),
            available: describe_indices(&idx),
        });
    }
    let synced = seq.sync(args.frame);
    let mut buffers = FrameBuffers::default();
    let headers = buffers.load(&seq, &synced).map_err(|e| SnapshotError::Data {
        path: dir.clone(),
        message: e.to_string(),
        fix: "check the frame files of that radar frame and the frames synchronised with it".into(),
    })?;

    let mut cfg = EcoFusionConfig::new(&args.pack);
    cfg.optimize = OptimizeParams { gamma: args.gamma, lambda_e: args.lambda_e };
    cfg.energy_profile = args.energy_profile.clone();
    cfg.intra_threads = args.threads;
    cfg.gate = match args.gate {
        SnapshotGate::Knowledge => GateKind::Knowledge,
        SnapshotGate::Deep => GateKind::Deep,
        SnapshotGate::Attention => GateKind::Attention,
        SnapshotGate::Late => {
            let pack = ModelPack::load(&args.pack).map_err(PipelineError::from)?;
            let sets = pack.manifest().configuration_sets();
            cfg.fixed_configuration = Some(sets.iter().position(|&c| c == late_fusion()).ok_or_else(|| {
                PipelineError::Config(format!("late fusion ({}) is not in the pack's Φ", late_fusion()))
            })?);
            GateKind::Fixed
        }
    };
    let mut pipeline = EcoFusionPipeline::new(cfg)?;
    let scene = seq.meta().scene;
    let deadline = Duration::from_millis(args.deadline_ms);
    let views = buffers.views(&headers);
    let input = |k: usize| {
        let now = Instant::now();
        CycleInput {
            cycle: k as u64,
            started: now,
            deadline: now + deadline,
            frames: views,
            gated: SensorSet::EMPTY,
            scene: Some(scene),
        }
    };
    for k in 0..args.warmup {
        cycle(&mut pipeline, input(k))?;
    }
    let (out, latency_ms) = cycle(&mut pipeline, input(args.warmup))?;

    // The BEV branches' own boxes, scaled to the 1152 x 1152 radar grid.
    let m = pipeline.pack().manifest();
    let grid = RADAR_SIZE_PX as f64;
    let bev_boxes = pipeline
        .last_branch_boxes()
        .iter()
        .filter(|(b, _)| m.branches[b.index()].frame == BranchFrame::Bev)
        .flat_map(|(b, boxes)| {
            let fs = m.branches[b.index()].frame_size;
            let (sx, sy) = (grid / fs[0].max(1) as f64, grid / fs[1].max(1) as f64);
            boxes.iter().map(move |d| {
                (*b, BoxDet { bbox: [d.bbox[0] * sx, d.bbox[1] * sy, d.bbox[2] * sx, d.bbox[3] * sy], ..*d })
            })
        })
        .collect();
    // RADIATE's camera ground truth of this radar frame (eval's definition).
    let camera_truth = seq
        .camera_ground_truth(args.frame)
        .map(|g| g.boxes)
        .unwrap_or_default()
        .iter()
        .map(|b| CameraTruth { bbox: b.bbox.map(f64::from), difficult: b.difficult })
        .collect();
    let bev_truth = seq
        .radar_objects(args.frame)
        .unwrap_or_default()
        .iter()
        .map(|o| BevTruth {
            position: o.position.map(f64::from),
            rotation_deg: o.rotation_deg as f64,
            difficult: o.difficult,
        })
        .collect();
    let image = |s: Sensor| {
        views[s.index()].map(|v| Image {
            width: v.header.width as usize,
            height: v.header.height as usize,
            stride: v.header.stride as usize,
            data: v.payload,
        })
    };

    let configuration: BranchSet =
        out.configuration.and_then(|c| pipeline.configurations().get(c as usize).copied()).unwrap_or_default();
    let late_j = pipeline.configuration_index(late_fusion()).map(|i| pipeline.energies()[i]).unwrap_or(f64::NAN);
    let energy_j = out.energy_j as f64;
    let mut header = vec![
        format!("scene {}", scene.name()),
        format!("{} radar frame {}", seq.meta().name, args.frame),
        format!("gate {}", args.gate.name()),
        format!("configuration {configuration}"),
        match out.predicted_loss {
            Some(l) => format!("predicted loss {l:.3}"),
            None => "predicted loss n/a".into(),
        },
        format!(
            "energy {energy_j:.2} J vs late fusion {late_j:.2} J ({:.0}%, {})",
            100.0 * energy_j / late_j,
            args.energy_profile
        ),
        format!("latency {latency_ms:.1} ms"),
        match out.overrun_stage() {
            Some(s) => format!("deadline missed in {s}"),
            None => format!("deadline {} ms met", args.deadline_ms),
        },
        format!("boxes with score ≥ {:.2}", args.min_score),
    ];
    if out.branches != configuration {
        header.insert(4, format!("ran {}", out.branches));
    }
    let scene_data = SnapshotScene {
        camera: image(Sensor::CameraRight),
        radar: image(Sensor::Radar),
        detections: &out.detections,
        bev_boxes,
        camera_truth,
        bev_truth,
        header,
        ran: out.branches,
        min_score: args.min_score,
    };
    let r = render::render(&scene_data);
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .map_err(|e| SnapshotError::Output { path: args.out.clone(), message: e.to_string() })?;
    }
    ecofusion_drivers::sim::write_png_with(
        &args.out,
        r.canvas.width() as u32,
        r.canvas.height() as u32,
        3,
        r.canvas.data(),
        png::Compression::High,
    )
    .map_err(|e| SnapshotError::Output { path: args.out.clone(), message: e.to_string() })?;
    let rect = |x: render::Rect| [x.x, x.y, x.w, x.h];
    let summary = SnapshotSummary {
        out: args.out.clone(),
        width: r.canvas.width(),
        height: r.canvas.height(),
        sequence: seq.meta().name.clone(),
        scene: scene.name().into(),
        frame: args.frame,
        gate: args.gate.name().into(),
        configuration: configuration.to_string(),
        branches: out.branches.to_string(),
        predicted_loss: out.predicted_loss,
        energy_j,
        late_fusion_energy_j: late_j,
        latency_ms,
        overrun_stage: out.overrun_stage().map(|s| s.to_string()),
        detections: out.detections.len(),
        detections_drawn: r.detections_drawn,
        bev_boxes_drawn: r.bev_boxes_drawn,
        truth_drawn: r.truth_drawn,
        ground_truth: seq.truth_source().describe().into(),
        bev_crop: [r.crop.x0, r.crop.y0, r.crop.side],
        camera_panel: rect(r.layout.camera),
        bev_panel: rect(r.layout.bev),
    };
    tracing::info!(out = %args.out.display(), configuration = %summary.configuration, detections = summary.detections_drawn, bev_boxes = summary.bev_boxes_drawn, latency_ms, "snapshot written");
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_are_described_compactly() {
        assert_eq!(describe_indices(&[]), "no radar frames");
        assert_eq!(describe_indices(&[1, 3]), "radar frames 1, 3");
        let all: Vec<u32> = (1..=40).collect();
        assert_eq!(describe_indices(&all), "radar frames 1..=40 (40 frames)");
        let gaps: Vec<u32> = (1..=40).filter(|i| i % 7 != 0).collect();
        assert_eq!(describe_indices(&gaps), "35 radar frames between 1 and 40, with gaps");
    }

    #[test]
    fn sequence_resolution_names_the_folder_and_the_fix() {
        let fixture = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../radiate/testdata");
        // A dataset folder: with --sequence, or without it an error listing the choices.
        assert_eq!(resolve_sequence(&fixture, Some("fog_6_0")).unwrap(), fixture.join("fog_6_0"));
        let e = resolve_sequence(&fixture, None).unwrap_err().to_string();
        assert!(e.contains("pass --sequence with one of: fog_6_0"), "{e}");
        let e = resolve_sequence(&fixture, Some("city_9_9")).unwrap_err().to_string();
        assert!(e.contains("city_9_9") && e.contains("one of: fog_6_0"), "{e}");
        // A sequence folder itself, with or without its own name.
        let seq = fixture.join("fog_6_0");
        assert_eq!(resolve_sequence(&seq, None).unwrap(), seq);
        assert_eq!(resolve_sequence(&seq, Some("fog_6_0")).unwrap(), seq);
        let e = resolve_sequence(&fixture.join("nope"), None).unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("no such folder") && e.contains("fix: pass --data"), "{e}");
    }
}
