//! The evaluation run and its outputs: `report.json` (stable keys, every
//! figure of the tables) and `report.md`.

use super::cache::FrameCache;
use super::tables::{self, EvalSetup, FrameRecord, GatingRow, Metrics, Setting};
use super::{EvalArgs, EvalError, plot};
use ecofusion_radiate::Sequence;
use ecofusion_service::advisory::AdvisoryConfig;
use ecofusion_service::ecofusion::{PipelineError, late_fusion};
use ecofusion_service::energy::CostModel;
use ecofusion_service::fuse::wbf::WbfParams;
use ecofusion_service::gate::GateKind;
use ecofusion_service::optimize::OptimizeParams;
use ecofusion_service::pack::ModelPack;
use ecofusion_service::runtime::{ExecutionProvider, Runtime, RuntimeConfig};
use ecofusion_types::manifest::Provenance;
use ecofusion_types::{Branch, BranchSet, Sensor};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// Format name in `report.json`.
pub const REPORT_FORMAT: &str = "ecofusion-eval";
/// Version of `report.json`'s layout.
pub const REPORT_VERSION: u32 = 1;
/// λ_E of Table 2's EcoFusion rows.
pub const TABLE2_LAMBDAS: [f64; 3] = [0.0, 0.01, 0.05];
/// λ_E of Table 3.
pub const TABLE3_LAMBDAS: [f64; 3] = [0.0, 0.01, 0.1];
/// λ_E of Figure 4's sweep.
pub const SWEEP_LAMBDAS: [f64; 12] = [0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0];
/// Radar frames each side over which [`Bar::expected_oracle_map`] averages a frame's
/// true losses: ±4 at RADIATE's 4 Hz is ±1 s, short enough to stay in one context.
pub const EXPECTED_LOSS_WINDOW: usize = 4;
/// The gates of Table 3 and Figure 4.
pub const GATES: [GateKind; 4] = [GateKind::Knowledge, GateKind::Deep, GateKind::Attention, GateKind::LossBased];
/// The bar's energy: EcoFusion's px2 energy at most this share of late fusion's.
pub const ENERGY_BAR_RATIO: f64 = 0.45;
/// Cycle deadline, ms (docs/design.md §5).
pub const DEADLINE_MS: f64 = 100.0;

/// One row of Table 2 or 3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Row label (`radar`, `early fusion`, `EcoFusion λ_E=0.01`, ...).
    pub name: String,
    /// The paper's sensor label (`R`, `C_L+C_R+L`, ...).
    pub sensors: String,
    /// The branches (fixed rows) or `gate` (EcoFusion rows).
    pub configuration: String,
    /// Gate name, `null` for fixed rows.
    pub gate: Option<String>,
    /// λ_E, `null` for fixed rows.
    pub lambda_e: Option<f64>,
    /// γ, `null` for fixed rows.
    pub gamma: Option<f64>,
    /// The metrics.
    #[serde(flatten)]
    pub metrics: Metrics,
}

/// One point of Figure 4 or 5.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// Gate (Fig. 4) or method (Fig. 5).
    pub series: String,
    /// Scene kind (Fig. 5) or `all`.
    pub scene: String,
    /// λ_E (Fig. 4), `null` in Fig. 5.
    pub lambda_e: Option<f64>,
    /// Mean fusion loss.
    pub avg_loss: f64,
    /// Mean compute energy, px2, J.
    pub energy_j: f64,
}

/// Whether the issue's bar is met.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Bar {
    /// EcoFusion attention λ_E 0.01 mAP.
    pub ecofusion_map: Option<f64>,
    /// Early fusion mAP.
    pub early_map: Option<f64>,
    /// Late fusion mAP.
    pub late_map: Option<f64>,
    /// EcoFusion energy / late-fusion energy (px2).
    pub energy_ratio: f64,
    /// mAP at least early's and late's.
    pub map_met: bool,
    /// Energy ratio at most [`ENERGY_BAR_RATIO`].
    pub energy_met: bool,
    /// Overall combined-energy savings with clock gating, %.
    pub gating_savings_pct: f64,
    /// Savings at least 40 %.
    pub gating_met: bool,
    /// The loss-based (oracle) gate at λ_E 0.01: what a perfect gate reaches with these branches.
    pub oracle_map: Option<f64>,
    /// The oracle's energy / late-fusion energy.
    pub oracle_energy_ratio: f64,
    /// The loss-based gate at λ_E 0.01 on each frame's expected losses (true losses
    /// averaged over ±[`EXPECTED_LOSS_WINDOW`] frames of its sequence,
    /// [`tables::expected_losses`]): what a gate that knew each context's expected loss
    /// perfectly reaches, the ceiling of a deployable gate. `null` in reports made
    /// before it was measured.
    #[serde(default)]
    pub expected_oracle_map: Option<f64>,
    /// Its energy / late-fusion energy.
    #[serde(default)]
    pub expected_oracle_energy_ratio: f64,
    /// The least the attention gate can spend / late-fusion energy: its
    /// input stems (run before it decides) plus the cheapest configuration.
    pub attention_floor_energy_ratio: f64,
    /// The stem runs the attention gate reads, as `kind on sensor`.
    #[serde(default)]
    pub attention_gate_stems: Vec<String>,
}

/// What a report was computed on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportData {
    /// The dataset folder.
    pub dir: String,
    /// The `meta.json` split evaluated.
    pub split: String,
    /// The sequences of that split, in evaluation order.
    pub sequences: Vec<SequenceRef>,
    /// Frames evaluated (one per radar frame).
    pub frames: usize,
    /// Ground-truth boxes scored.
    pub ground_truth_boxes: usize,
    /// Difficult ground-truth boxes (ignored by the metric).
    pub difficult_boxes: usize,
    /// Which ground truth the sequences carry (`TruthSource::describe`, joined).
    pub ground_truth: String,
}

/// One evaluated sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceRef {
    /// Sequence name (its folder).
    pub name: String,
    /// Its scene kind's name.
    pub scene: String,
}

/// The pack a report scored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportPack {
    /// The pack folder.
    pub dir: String,
    /// The manifest's name.
    pub name: String,
    /// |Φ|, the branch configurations.
    pub configurations: usize,
    /// The energy profiles the pack holds (`px2`, and `host` once profiled).
    pub energy_profiles: Vec<String>,
    /// Where the pack came from.
    pub provenance: Provenance,
}

/// The machine host latencies were measured on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    /// CPU model name, `unknown` where `/proc/cpuinfo` has none.
    pub cpu: String,
    /// Cores available to the process.
    pub cores: usize,
    /// Memory, GiB (one decimal), where `/proc/meminfo` tells.
    pub memory_gib: Option<f64>,
    /// Operating system.
    pub os: String,
    /// ONNX Runtime's execution provider for the run.
    pub execution_provider: String,
    /// The 1-minute load average (`/proc/loadavg`) when the run began, before
    /// it loaded the machine itself: how busy the machine was with other jobs
    /// while the host latencies were measured. Absent where the system does
    /// not tell, and in reports written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_average_at_start: Option<f64>,
}

/// How a report's figures are computed, in words (`report.md`'s Method).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Method {
    /// The metric.
    pub map: String,
    /// The ground truth.
    pub ground_truth: String,
    /// Which boxes are difficult.
    pub difficult: String,
    /// The fusion loss.
    pub loss: String,
    /// The energy per frame.
    pub energy: String,
    /// Profiled latency.
    pub latency_px2_ms: String,
    /// Measured latency.
    pub latency_host_ms: String,
    /// The decision.
    pub decision: String,
    /// Early fusion's definition.
    pub early_fusion: String,
    /// Clock gating's replay.
    pub clock_gating: String,
    /// γ of the run.
    pub gamma: f64,
}

impl Method {
    /// The items by their `report.json` key, in key order, as `report.md`
    /// lists them.
    ///
    /// ```
    /// # let m = ecofusion_eval::report::Method { map: "m".into(), ground_truth: "g".into(),
    /// #   difficult: "d".into(), loss: "l".into(), energy: "e".into(), latency_px2_ms: "p".into(),
    /// #   latency_host_ms: "h".into(), decision: "x".into(), early_fusion: "f".into(),
    /// #   clock_gating: "c".into(), gamma: 0.5 };
    /// let items = m.items();
    /// assert_eq!(items.first(), Some(&("clock_gating", "c".to_string())));
    /// assert_eq!(items.last(), Some(&("map", "m".to_string())));
    /// ```
    pub fn items(&self) -> Vec<(&'static str, String)> {
        vec![
            ("clock_gating", self.clock_gating.clone()),
            ("decision", self.decision.clone()),
            ("difficult", self.difficult.clone()),
            ("early_fusion", self.early_fusion.clone()),
            ("energy", self.energy.clone()),
            ("gamma", self.gamma.to_string()),
            ("ground_truth", self.ground_truth.clone()),
            ("latency_host_ms", self.latency_host_ms.clone()),
            ("latency_px2_ms", self.latency_px2_ms.clone()),
            ("loss", self.loss.clone()),
            ("map", self.map.clone()),
        ]
    }
}

/// `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// [`REPORT_FORMAT`].
    pub format: String,
    /// [`REPORT_VERSION`].
    pub version: u32,
    /// The command line that reproduces it.
    pub command: String,
    /// Dataset, split, sequences and frame count.
    pub data: ReportData,
    /// Pack name and provenance.
    pub pack: ReportPack,
    /// The machine the latencies were measured on.
    pub machine: Machine,
    /// How the metrics are computed.
    pub method: Method,
    /// Host latencies measured in this run (median per model, ms).
    pub measured_latency: tables::MeasuredLatency,
    /// Table 2.
    pub table2: Vec<Row>,
    /// Table 3.
    pub table3: Vec<Row>,
    /// Table 4, per scene kind and `overall`.
    pub table4: Vec<GatingRow>,
    /// Figure 4's points.
    pub fig4: Vec<Point>,
    /// Figure 5's points.
    pub fig5: Vec<Point>,
    /// The issue's bar.
    pub bar: Bar,
    /// The figure files written (relative to the report).
    pub figures: Vec<String>,
    /// Every Table 2 and 3 row per scene kind and `overall`, the
    /// EcoFusion rows also with clock gating replayed ([`SceneRow`]).
    pub per_scene: Vec<SceneRow>,
}

/// One Table 2 or 3 row on one scene kind's frames (or `overall`): what
/// `cargo xtask demo` compares its live figures with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRow {
    /// The row's name in Table 2 or 3.
    pub row: String,
    /// Gate name, `null` for fixed rows.
    pub gate: Option<String>,
    /// λ_E, `null` for fixed rows.
    pub lambda_e: Option<f64>,
    /// Scene kind, or `overall`.
    pub scene: String,
    /// Every sensor measuring (as the tables).
    pub metrics: Metrics,
    /// EcoFusion rows: the decisions with the advisory replayed as in Table 4
    /// ([`tables::gated_metrics`]); `null` for fixed rows.
    pub clock_gating: Option<tables::GatedMetrics>,
}

/// [`SceneRow`]s of `rows` (Table 2 and 3 rows, as [`build_tables`] makes them).
pub fn scene_rows(setup: &EvalSetup, frames: &[FrameRecord], rows: &[Row]) -> Result<Vec<SceneRow>, EvalError> {
    let mut scenes: Vec<String> = frames.iter().map(|f| f.scene.name().to_string()).collect();
    scenes.sort();
    scenes.dedup();
    scenes.push("overall".into());
    let mut out = Vec::new();
    for r in rows {
        let setting = match (&r.gate, r.lambda_e) {
            (Some(g), Some(lambda_e)) => {
                let g: GateKind = g.parse().map_err(|e| EvalError::Data(format!("row `{}`: {e}", r.name)))?;
                Setting::Gate(g, OptimizeParams { gamma: r.gamma.unwrap_or(0.5), lambda_e })
            }
            _ => {
                let c = setup
                    .configurations
                    .iter()
                    .position(|c| c.to_string() == r.configuration)
                    .ok_or_else(|| EvalError::Data(format!("row `{}`: configuration not in Φ", r.name)))?;
                Setting::Fixed(c)
            }
        };
        let gated = match setting {
            Setting::Gate(..) => Some(tables::gated_metrics(setup, frames, setting, AdvisoryConfig::default())),
            Setting::Fixed(_) => None,
        };
        for scene in &scenes {
            let fs: Vec<&FrameRecord> =
                frames.iter().filter(|f| scene == "overall" || f.scene.name() == scene.as_str()).collect();
            out.push(SceneRow {
                row: r.name.clone(),
                gate: r.gate.clone(),
                lambda_e: r.lambda_e,
                scene: scene.clone(),
                metrics: tables::evaluate(setup, &fs, setting),
                clock_gating: gated.as_ref().and_then(|g| g.get(scene).cloned()),
            });
        }
    }
    Ok(out)
}

fn sensors_label(set: BranchSet) -> String {
    let s = set.sensors();
    let mut v = Vec::new();
    for (sensor, l) in
        [(Sensor::CameraLeft, "C_L"), (Sensor::CameraRight, "C_R"), (Sensor::Lidar, "L"), (Sensor::Radar, "R")]
    {
        if s.contains(sensor) {
            v.push(l);
        }
    }
    v.join("+")
}

/// The configuration the tables call early fusion (C_L+C_R+L): the pack's
/// early-fusion branches that together take both cameras and the lidar,
/// `camera_both` (C_L+C_R) and `camera_lidar` (C_R+L), fused by WBF. The
/// HydraFusion topology the pack follows has no single C_L+C_R+L branch.
pub fn early_fusion() -> BranchSet {
    BranchSet::from_iter([Branch::CameraBoth, Branch::CameraLidar])
}

/// Tables 2, 3 and 4, Figures 4 and 5 and the bar, in that order.
pub type Tables = (Vec<Row>, Vec<Row>, Vec<GatingRow>, Vec<Point>, Vec<Point>, Bar);

/// Builds every table and figure from cached frames.
pub fn build_tables(setup: &EvalSetup, frames: &[FrameRecord], gamma: f64) -> Result<Tables, EvalError> {
    let all: Vec<&FrameRecord> = frames.iter().collect();
    let index = |set: BranchSet| {
        setup
            .configurations
            .iter()
            .position(|&c| c == set)
            .ok_or_else(|| EvalError::Data(format!("configuration {set} is not in the pack's Φ")))
    };
    let fixed_row = |name: &str, set: BranchSet| -> Result<Row, EvalError> {
        let c = index(set)?;
        Ok(Row {
            name: name.into(),
            sensors: sensors_label(set),
            configuration: set.to_string(),
            gate: None,
            lambda_e: None,
            gamma: None,
            metrics: tables::evaluate(setup, &all, Setting::Fixed(c)),
        })
    };
    let gate_row = |name: String, g: GateKind, lambda_e: f64| Row {
        name,
        sensors: "gated".into(),
        configuration: "gate".into(),
        gate: Some(g.name().into()),
        lambda_e: Some(lambda_e),
        gamma: Some(gamma),
        metrics: tables::evaluate(setup, &all, Setting::Gate(g, OptimizeParams { gamma, lambda_e })),
    };
    let mut t2 = Vec::new();
    for b in [Branch::CameraLeft, Branch::CameraRight, Branch::Lidar, Branch::Radar] {
        t2.push(fixed_row(b.name(), BranchSet::EMPTY.with(b))?);
    }
    t2.push(fixed_row("early fusion", early_fusion())?);
    t2.push(fixed_row("late fusion", late_fusion())?);
    for l in TABLE2_LAMBDAS {
        t2.push(gate_row(format!("EcoFusion (attention) λ_E={l}"), GateKind::Attention, l));
    }
    let mut t3 = Vec::new();
    for g in GATES {
        for l in TABLE3_LAMBDAS {
            t3.push(gate_row(format!("{g} λ_E={l}"), g, l));
        }
    }
    let late = index(late_fusion())?;
    let eco =
        Setting::Gate(GateKind::Attention, OptimizeParams { gamma, lambda_e: ecofusion_service::defaults::LAMBDA_E });
    let t4 = tables::clock_gating(setup, frames, eco, late, AdvisoryConfig::default());
    let mut fig4 = Vec::new();
    for g in GATES {
        for l in SWEEP_LAMBDAS {
            let m = tables::evaluate(setup, &all, Setting::Gate(g, OptimizeParams { gamma, lambda_e: l }));
            fig4.push(Point {
                series: g.name().into(),
                scene: "all".into(),
                lambda_e: Some(l),
                avg_loss: m.avg_loss,
                energy_j: m.energy_px2_j,
            });
        }
    }
    // "none": the single-sensor branch of lowest mean loss over the split.
    let none = t2[..4]
        .iter()
        .min_by(|a, b| a.metrics.avg_loss.total_cmp(&b.metrics.avg_loss))
        .map(|r| r.configuration.clone())
        .unwrap_or_default();
    let none_set = setup.configurations.iter().copied().find(|c| c.to_string() == none).unwrap_or(late_fusion());
    let mut scenes: Vec<_> = frames.iter().map(|f| f.scene).collect();
    scenes.sort();
    scenes.dedup();
    let mut fig5 = Vec::new();
    for s in scenes {
        let fs: Vec<&FrameRecord> = frames.iter().filter(|f| f.scene == s).collect();
        for (name, setting) in [
            (format!("none ({none})"), Setting::Fixed(index(none_set)?)),
            ("early".to_string(), Setting::Fixed(index(early_fusion())?)),
            ("late".to_string(), Setting::Fixed(late)),
            ("EcoFusion".to_string(), eco),
        ] {
            let m = tables::evaluate(setup, &fs, setting);
            fig5.push(Point {
                series: name,
                scene: s.name().into(),
                lambda_e: None,
                avg_loss: m.avg_loss,
                energy_j: m.energy_px2_j,
            });
        }
    }
    let by_name = |name: &str| {
        t2.iter()
            .find(|r| r.name == name)
            .map(|r| r.metrics.clone())
            .ok_or_else(|| EvalError::Data(format!("no Table 2 row `{name}`")))
    };
    let e = &by_name("EcoFusion (attention) λ_E=0.01")?;
    let oracle = t3
        .iter()
        .find(|r| r.gate.as_deref() == Some(GateKind::LossBased.name()) && r.lambda_e == Some(0.01))
        .map(|r| r.metrics.clone())
        .ok_or_else(|| EvalError::Data("no loss-based row at λ_E 0.01".into()))?;
    let expected = tables::evaluate_expected_oracle(
        setup,
        &all,
        EXPECTED_LOSS_WINDOW,
        OptimizeParams { gamma, lambda_e: ecofusion_service::defaults::LAMBDA_E },
    );
    let (early, late_r) = (&by_name("early fusion")?, &by_name("late fusion")?);
    let overall = t4.iter().find(|r| r.scene == "overall").map(|r| r.savings_pct).unwrap_or(0.0);
    let to_late = |j: f64| if late_r.energy_px2_j > 0.0 { j / late_r.energy_px2_j } else { f64::NAN };
    let ratio = to_late(e.energy_px2_j);
    let bar = Bar {
        ecofusion_map: e.map,
        early_map: early.map,
        late_map: late_r.map,
        energy_ratio: ratio,
        map_met: ge_opt(e.map, early.map) && ge_opt(e.map, late_r.map),
        energy_met: ratio <= ENERGY_BAR_RATIO,
        gating_savings_pct: overall,
        gating_met: overall >= 40.0,
        oracle_map: oracle.map,
        oracle_energy_ratio: to_late(oracle.energy_px2_j),
        expected_oracle_map: expected.map,
        expected_oracle_energy_ratio: to_late(expected.energy_px2_j),
        attention_floor_energy_ratio: setup
            .configurations
            .iter()
            .map(|&c| {
                let mut runs = setup.gate_stems[1].clone();
                for r in setup.px2.stem_runs(c) {
                    if !runs.contains(&r) {
                        runs.push(r);
                    }
                }
                setup.px2.energy_of_run(&runs, c)
            })
            .fold(f64::INFINITY, f64::min)
            / late_r.energy_px2_j,
        attention_gate_stems: setup.gate_stems[1].iter().map(|(k, s)| format!("{k:?} on {s}")).collect(),
    };
    Ok((t2, t3, t4, fig4, fig5, bar))
}

/// The 1-minute load average, where `/proc/loadavg` tells.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

fn machine(load_average_at_start: Option<f64>) -> Machine {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let os = std::fs::read_to_string("/etc/os-release")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("PRETTY_NAME=")).map(|l| l[12..].trim_matches('"').to_string()))
        .unwrap_or_else(|| std::env::consts::OS.into());
    let mem_gib = std::fs::read_to_string("/proc/meminfo").ok().and_then(|s| {
        s.lines().find(|l| l.starts_with("MemTotal:")).and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
    });
    Machine {
        cpu,
        cores: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        memory_gib: mem_gib.map(|k| (k / 1048576.0 * 10.0).round() / 10.0),
        os,
        execution_provider: "cpu".into(),
        load_average_at_start,
    }
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), EvalError> {
    std::fs::write(path, bytes).map_err(|e| EvalError::Output { path: path.into(), message: e.to_string() })
}

/// Runs the evaluation of `args` and writes its outputs; returns the report.
#[tracing::instrument(name = "eval", skip_all, fields(data = %args.data.display(), pack = %args.pack.display(), split = %args.split))]
pub fn run(args: &EvalArgs) -> Result<Report, EvalError> {
    let load_at_start = load_average();
    let pack = ModelPack::load(&args.pack).map_err(PipelineError::from)?;
    let m = pack.manifest();
    let px2 = CostModel::new(m, "px2", pack.energy_profile("px2").map_err(PipelineError::from)?)
        .map_err(PipelineError::from)?;
    let host = match pack.energy_profile("host") {
        Ok(p) => Some(CostModel::new(m, "host", p).map_err(PipelineError::from)?),
        Err(_) => None,
    };
    let rt =
        Runtime::get_or_init(RuntimeConfig { execution_provider: ExecutionProvider::Cpu, intra_threads: args.threads })
            .map_err(PipelineError::from)?;
    let sessions = pack.open(rt).map_err(PipelineError::from)?;
    // Sequences of the split.
    let mut dirs: Vec<_> = std::fs::read_dir(&args.data)
        .map_err(|e| EvalError::Data(format!("{}: {e}", args.data.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("meta.json").is_file())
        .collect();
    dirs.sort();
    let mut seqs = Vec::new();
    for d in dirs {
        let s = Sequence::open(&d).map_err(|e| EvalError::Data(e.to_string()))?;
        if s.meta().set == args.split {
            seqs.push(s);
        }
    }
    if seqs.is_empty() {
        return Err(EvalError::Data(format!(
            "{}: no sequence whose meta.json set is `{}`",
            args.data.display(),
            args.split
        )));
    }
    let mut cache = FrameCache::new(&pack, sessions, px2.clone(), WbfParams::default())?;
    let mut frames = Vec::new();
    for s in &seqs {
        let radar: Vec<u32> = s.frames(Sensor::Radar).iter().map(|f| f.index).collect();
        let take = if args.max_frames == 0 { radar.len() } else { args.max_frames.min(radar.len()) };
        let before = frames.len();
        for &i in &radar[..take] {
            if let Some(r) = cache.frame(s, i)? {
                frames.push(r);
            }
        }
        tracing::info!(sequence = %s.meta().name, scene = %s.meta().scene.name(), frames = frames.len() - before, "cached");
    }
    if frames.is_empty() {
        return Err(EvalError::Data(
            "no radar frame has right-camera ground truth: the sequences need annotations/annotations.json \
             and right-camera frames (zed_right/)"
                .into(),
        ));
    }
    let gate_stems = [&m.gates.deep, &m.gates.attention].map(|g| g.stem_runs());
    let setup = EvalSetup {
        configurations: m.configuration_sets(),
        px2,
        host,
        measured: cache.timings.medians(),
        deadline_ms: DEADLINE_MS,
        gate_stems,
    };
    let (table2, table3, table4, fig4, fig5, bar) = build_tables(&setup, &frames, args.gamma)?;
    let rows: Vec<Row> = table2.iter().chain(&table3).cloned().collect();
    let per_scene = scene_rows(&setup, &frames, &rows)?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| EvalError::Output { path: args.out.clone(), message: e.to_string() })?;
    let figures = plot::draw_all(&args.out, &fig4, &fig5);
    let mut command = format!(
        "ecofusion eval --data {} --pack {} --out {} --split {}",
        args.data.display(),
        args.pack.display(),
        args.out.display(),
        args.split
    );
    if args.gamma != 0.5 {
        let _ = write!(command, " --gamma {}", args.gamma);
    }
    if args.max_frames != 0 {
        let _ = write!(command, " --max-frames {}", args.max_frames);
    }
    let n_gt: usize = frames.iter().map(|f| f.ground_truth.iter().filter(|g| !g.difficult).count()).sum();
    let n_diff: usize = frames.iter().map(|f| f.ground_truth.iter().filter(|g| g.difficult).count()).sum();
    let mut sources: Vec<&str> = seqs.iter().map(|s| s.truth_source().describe()).collect();
    sources.sort();
    sources.dedup();
    let report = Report {
        format: REPORT_FORMAT.into(),
        version: REPORT_VERSION,
        command,
        data: ReportData {
            dir: args.data.display().to_string(),
            split: args.split.clone(),
            sequences: seqs
                .iter()
                .map(|s| SequenceRef { name: s.meta().name.clone(), scene: s.meta().scene.name().into() })
                .collect(),
            frames: frames.len(),
            ground_truth_boxes: n_gt,
            difficult_boxes: n_diff,
            ground_truth: sources.join("; "),
        },
        pack: ReportPack {
            dir: args.pack.display().to_string(),
            name: m.name.clone(),
            configurations: setup.configurations.len(),
            energy_profiles: m.energy.keys().cloned().collect(),
            provenance: m.provenance.clone(),
        },
        machine: machine(load_at_start),
        method: Method {
            map: "mAP@0.5, right-camera frame, PASCAL VOC all-point interpolation (VOC2010+), difficult ground truth ignored, mean over classes with ground truth".into(),
            ground_truth: "RADIATE's definition (docs/ground-truth.md): the radar frame's annotations projected into the synchronised right-camera frame with the pseudo-3D box and class heights".into(),
            difficult: "projected boxes lower than 10 px (5 px at the models' input); with the simulator's sensor truth also annotated objects mostly occluded in the camera (visible fraction below 0.5) and, added as difficult boxes, objects the camera sees that the annotations lack (radar shadow, beyond range)".into(),
            loss: "docs/design.md §5 fusion loss of the fused detections, mean per frame".into(),
            energy: "compute energy per frame from the pack's px2 profile (stems that ran + chosen branches; a learned gate first runs every available stem)".into(),
            latency_px2_ms: "profiled (px2) latency of the stems and branches run, sequential".into(),
            latency_host_ms: "sum of the medians measured on this machine during this run, per stem/branch/gate".into(),
            decision: "optimize::decide as the service: γ window, λ_E objective, deadline 100 ms against the px2 profile".into(),
            early_fusion: "camera_both + camera_lidar (the pack's early-fusion branches covering C_L, C_R and L), fused by WBF".into(),
            clock_gating: "AdvisoryPolicy (hold 1 s, probe 2 s/300 ms, lease 1 s) replayed per sequence at radar timestamps; sensor energy per 0.25 s cycle from the sensors' measuring and motor power".into(),
            gamma: args.gamma,
        },
        measured_latency: setup.measured.clone(),
        table2,
        table3,
        table4,
        fig4,
        fig5,
        bar,
        figures,
        per_scene,
    };
    let json = serde_json::to_string_pretty(&report)
        .map_err(|e| EvalError::Output { path: args.out.join("report.json"), message: e.to_string() })?;
    write(&args.out.join("report.json"), json.as_bytes())?;
    write(&args.out.join("report.md"), markdown(&report).as_bytes())?;
    tracing::info!(out = %args.out.display(), frames = frames.len(), "report written");
    Ok(report)
}

fn f(v: Option<f64>, d: usize) -> String {
    v.map(|v| format!("{v:.d$}")).unwrap_or_else(|| "n/a".into())
}

fn rows_md(s: &mut String, rows: &[Row]) {
    let _ = writeln!(
        s,
        "| row | sensors | gate | λ_E | mAP@0.5 | avg loss | energy px2 (J) | latency px2 (ms) | latency host (ms) | energy host (J) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let m = &r.metrics;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.3} | {:.3} | {:.1} | {:.1} | {} |",
            r.name,
            r.sensors,
            r.gate.as_deref().unwrap_or("—"),
            r.lambda_e.map(|l| l.to_string()).unwrap_or_else(|| "—".into()),
            f(m.map, 4),
            m.avg_loss,
            m.energy_px2_j,
            m.latency_px2_ms,
            m.latency_host_ms,
            f(m.energy_host_j, 3),
        );
    }
}

/// The closing note's first point: what the per-frame oracle and the expected-loss
/// oracle reach, and so where the gap to the bar is.
///
/// ```
/// # use ecofusion_eval::report::{gap_sentence, Bar};
/// let mut b = Bar { early_map: Some(0.5), late_map: Some(0.75), oracle_map: Some(0.80), oracle_energy_ratio: 0.42,
///                   expected_oracle_map: Some(0.74), expected_oracle_energy_ratio: 0.43, ..Bar::default() };
/// assert!(gap_sentence(&b).contains("not in the learned gate"));
/// b.expected_oracle_map = Some(0.76);
/// assert!(gap_sentence(&b).contains("the learned gate's loss prediction"));
/// assert!(gap_sentence(&b).contains("by 0.0100 mAP"));
/// b.oracle_map = Some(0.70);
/// assert!(gap_sentence(&b).contains("in the detectors themselves"));
/// ```
pub fn gap_sentence(b: &Bar) -> String {
    let meets =
        |map: Option<f64>, ratio: f64| ge_opt(map, b.early_map) && ge_opt(map, b.late_map) && ratio <= ENERGY_BAR_RATIO;
    let oracle = format!(
        "The loss-based gate (true losses, an oracle only evaluation can run) at λ_E 0.01 reaches mAP {} at {:.1}% of late fusion's energy",
        f(b.oracle_map, 4),
        100.0 * b.oracle_energy_ratio
    );
    let expected = format!(
        "on each frame's expected losses (true losses averaged over ±{EXPECTED_LOSS_WINDOW} radar frames of its sequence: what a gate that knew each context's expected loss perfectly would choose) mAP {} at {:.1}%; neither counts the stems a learned gate runs before it decides",
        f(b.expected_oracle_map, 4),
        100.0 * b.expected_oracle_energy_ratio
    );
    let margin = match (b.expected_oracle_map, b.early_map, b.late_map) {
        (Some(e), Some(a), Some(l)) => Some(e - a.max(l)),
        _ => None,
    };
    if !meets(b.oracle_map, b.oracle_energy_ratio) {
        format!(
            "{oracle}; {expected}. Even a perfect gate misses the bar with these branches, so the gap is in the detectors themselves: longer training of the branches (more frames, more epochs) so that cheap configurations are accurate enough to be chosen."
        )
    } else if b.expected_oracle_map.is_some() && !meets(b.expected_oracle_map, b.expected_oracle_energy_ratio) {
        format!(
            "{oracle}, but it knows which objects each branch happened to find in each frame, which no gate sees; {expected}, short of the bar. So the gap is not in the learned gate: the fusion loss that the gates predict ranks the configurations of a context otherwise than the mAP the bar measures, and closing it needs branches whose loss agrees with their mAP, or gate targets that do."
        )
    } else {
        format!(
            "{oracle}; {expected}. A gate that knew each context's expected loss perfectly would meet the accuracy and energy bar with these branches, by {} mAP over the better of early and late fusion, so the gap is in the learned gate's loss prediction. That average still knows which objects each branch happened to find in the frames around, which no gate sees before the branches run: the thinner the margin, the less it says a learned gate can close the gap.",
            f(margin, 4)
        )
    }
}

fn ge_opt(a: Option<f64>, b: Option<f64>) -> bool {
    matches!((a, b), (Some(a), Some(b)) if a >= b)
}

/// The most clock gating can save against late fusion (compute energy
/// `late_j` per cycle): radar and lidar gated every cycle and one camera
/// branch (compute energy `camera_j`) run.
pub fn max_gating_savings(late_j: f64, camera_j: f64) -> f64 {
    use super::tables::sensor_energy_j;
    use ecofusion_types::SensorSet;
    let dt = Sensor::Radar.period_ns() as f64 * 1e-9;
    let late = sensor_energy_j(SensorSet::EMPTY, dt) + late_j;
    let best = sensor_energy_j(SensorSet::EMPTY.with(Sensor::Radar).with(Sensor::Lidar), dt) + camera_j;
    1.0 - best / late
}

/// The markdown report of `r`.
pub fn markdown(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# EcoFusion evaluation\n");
    let _ = writeln!(s, "Command: `{}`\n", r.command);
    let _ = writeln!(
        s,
        "Data: `{}`, split `{}`: {} sequences, {} frames (one per radar frame), {} ground-truth boxes (+{} difficult, ignored). Ground truth: {}.\n",
        r.data.dir,
        r.data.split,
        r.data.sequences.len(),
        r.data.frames,
        r.data.ground_truth_boxes,
        r.data.difficult_boxes,
        r.data.ground_truth,
    );
    let _ = writeln!(
        s,
        "Pack: `{}` (`{}`, |Φ| = {}, energy profiles {}).\n",
        r.pack.dir,
        r.pack.name,
        r.pack.configurations,
        serde_json::to_string(&r.pack.energy_profiles).unwrap_or_default()
    );
    let load = match r.machine.load_average_at_start {
        Some(l) => format!("; the 1-minute load average was {l:.2} when the run began (other jobs on the machine)"),
        None => "; the machine's load when the run began is not recorded".into(),
    };
    let _ = writeln!(
        s,
        "Machine: {} ({} cores, {} GiB, {}), ONNX Runtime CPU. Host latencies are medians measured on this machine during this run{load}.\n",
        r.machine.cpu,
        r.machine.cores,
        serde_json::to_string(&r.machine.memory_gib).unwrap_or_default(),
        r.machine.os
    );
    let _ = writeln!(s, "## Method\n");
    for (k, v) in r.method.items() {
        let _ = writeln!(s, "- **{k}**: {v}");
    }
    let _ = writeln!(s, "\n## Verdict against the issue's bar\n");
    let b = &r.bar;
    let _ = writeln!(
        s,
        "- EcoFusion (attention, λ_E 0.01) mAP {} vs early {} and late {}: **{}**.",
        f(b.ecofusion_map, 4),
        f(b.early_map, 4),
        f(b.late_map, 4),
        if b.map_met { "met" } else { "NOT met" }
    );
    let _ = writeln!(
        s,
        "- Its energy is {:.1}% of late fusion's (bar: at most 45%): **{}**.",
        100.0 * b.energy_ratio,
        if b.energy_met { "met" } else { "NOT met" }
    );
    let _ = writeln!(
        s,
        "- Clock gating saves {:.1}% of late fusion's combined sensor + platform energy overall (bar: at least 40%): **{}**.\n",
        b.gating_savings_pct,
        if b.gating_met { "met" } else { "NOT met" }
    );
    let energy_of =
        |name: &str| r.table2.iter().find(|x| x.name == name).map(|x| x.metrics.energy_px2_j).unwrap_or(f64::NAN);
    if !(b.map_met && b.energy_met && b.gating_met) {
        let _ = writeln!(s, "### Closing note: where the gap is\n");
        let _ = writeln!(s, "- {}", gap_sentence(b));
        if !b.energy_met && b.attention_floor_energy_ratio > ENERGY_BAR_RATIO {
            let _ = writeln!(
                s,
                "- The energy bar is out of reach of the attention gate under this accounting: it first runs every stem it takes ({}), so its cheapest cycle (those stems plus one branch) already costs {:.1}% of late fusion's energy. Closing it needs a cheaper gate input (fewer stems, or stems shared with the branches it then runs) or a gate that decides before the stems (knowledge).",
                b.attention_gate_stems.join(", "),
                100.0 * b.attention_floor_energy_ratio
            );
        }
        if let Some(row) = r.table2.iter().find(|x| x.name == "EcoFusion (attention) λ_E=0.01") {
            let mut top: Vec<(&String, &usize)> = row.metrics.chosen.iter().collect();
            top.sort_by(|a, b| b.1.cmp(a.1));
            let top: Vec<String> = top.iter().take(4).map(|(k, v)| format!("{k} ({v})")).collect();
            let _ = writeln!(s, "- What the attention gate chose at λ_E 0.01 (frames): {}.", top.join(", "));
        }
        if !b.gating_met {
            let _ = writeln!(
                s,
                "- Clock gating can only save what the chosen configurations leave unused: a radar or lidar is gated after 1 s unwanted. Gating both on every cycle would save {:.1}% of late fusion's combined energy at most (the cameras and the motors keep drawing); configurations that need the radar or lidar keep them measuring.",
                100.0 * max_gating_savings(energy_of("late fusion"), energy_of("camera_right"))
            );
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s, "## Table 2: sensor configurations\n");
    rows_md(&mut s, &r.table2);
    let _ = writeln!(s, "\n## Table 3: gates (γ = {})\n", r.method.gamma);
    rows_md(&mut s, &r.table3);
    let _ = writeln!(s, "\n## Table 4: clock gating, energy per scene kind (J, summed over the cycles)\n");
    let _ = writeln!(
        s,
        "| scene | cycles | late sensor | late platform | late combined | EcoFusion sensor | EcoFusion platform | EcoFusion combined | savings % | radar gated | lidar gated | EcoFusion avg loss |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for g in &r.table4 {
        let _ = writeln!(
            s,
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0}% | {:.0}% | {:.3} |",
            g.scene,
            g.cycles,
            g.late.sensor_j,
            g.late.platform_j,
            g.late.combined_j,
            g.ecofusion.sensor_j,
            g.ecofusion.platform_j,
            g.ecofusion.combined_j,
            g.savings_pct,
            100.0 * g.radar_gated_fraction,
            100.0 * g.lidar_gated_fraction,
            g.avg_loss
        );
    }
    let _ = writeln!(s, "\n## Figures\n");
    for fig in &r.figures {
        if fig.ends_with(".png") {
            let _ = writeln!(s, "![{fig}]({fig})\n");
        }
    }
    let _ = writeln!(s, "## Measured host latency (median, ms)\n");
    let ml = &r.measured_latency;
    for (k, v) in ml
        .stems_ms
        .iter()
        .map(|(k, v)| (format!("stem {k}"), v))
        .chain(ml.branches_ms.iter().map(|(k, v)| (format!("branch {k}"), v)))
        .chain(ml.gates_ms.iter().map(|(k, v)| (format!("gate {k}"), v)))
    {
        let _ = writeln!(s, "- {k}: {v:.2}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_load_at_start_is_read_and_old_reports_still_parse() {
        #[cfg(target_os = "linux")]
        assert!(load_average().is_some_and(|l| l >= 0.0 && l.is_finite()));
        let m = machine(Some(0.25));
        assert_eq!(m.load_average_at_start, Some(0.25));
        let mut v = serde_json::to_value(&m).unwrap();
        assert_eq!(v["load_average_at_start"], 0.25);
        v.as_object_mut().unwrap().remove("load_average_at_start");
        let old: Machine = serde_json::from_value(v).unwrap();
        assert_eq!(old.load_average_at_start, None);
    }
}
