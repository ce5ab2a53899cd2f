//! The EcoFusion pipeline (paper Alg. 1, docs/design.md §5): the
//! [`Pipeline`] the serve loop runs each cycle.
//!
//! Per cycle: arm the deadline watchdog; gate (the learned gates first run
//! every available stem); optimize; for each branch of φ* run its missing
//! stems and the branch, projecting BEV boxes into the right camera; fuse
//! with WBF. If the deadline terminates a run, the branches that finished
//! are fused and the output names the stage that overran. Every cycle's
//! decision is logged in a `cycle` span: scene, the top candidates'
//! predicted losses, the chosen configuration, energy and per-stage latency.

pub mod cli;
pub mod synthetic;

use crate::deadline::{DeadlineError, Watchdog};
use crate::energy::{CostModel, MissingCost, StemRun};
use crate::fuse::wbf::{WbfParams, weighted_boxes_fusion};
use crate::fuse::{BoxDet, FuseError, project::to_camera_right};
use crate::gate::{self, GateKind};
use crate::optimize::{self, OptimizeParams, Problem};
use crate::pack::{ModelPack, PackError, PackSessions};
use crate::pipeline::{CycleInput, CycleOutput, Pipeline};
use crate::raster::RasterError;
use crate::runtime::{ExecutionProvider, Runtime, RuntimeConfig, RuntimeError};
use crate::stems::{FeatureMap, StageError, StemRunner};
use ecofusion_types::manifest::StemKind;
use ecofusion_types::{Branch, BranchSet, Detection, MAX_DETECTIONS, SensorSet};
use std::path::PathBuf;
use std::time::Instant;

/// The pipeline's configuration (the `ecofusion serve` flags).
#[derive(Debug, Clone, PartialEq)]
pub struct EcoFusionConfig {
    /// Model pack folder.
    pub pack: PathBuf,
    /// Which gate predicts the losses.
    pub gate: GateKind,
    /// γ and λ_E.
    pub optimize: OptimizeParams,
    /// ONNX Runtime execution provider.
    pub execution_provider: ExecutionProvider,
    /// Intra-op threads (`None`: the cores).
    pub intra_threads: Option<usize>,
    /// Energy profile in the pack (`px2`, `host`).
    pub energy_profile: String,
    /// The configuration index in Φ for [`GateKind::Fixed`].
    pub fixed_configuration: Option<usize>,
    /// Fusion parameters.
    pub wbf: WbfParams,
}

impl EcoFusionConfig {
    /// Defaults (docs/design.md §5) for the pack at `pack`: knowledge gate, γ 0.5,
    /// λ_E 0.01, CPU, the `px2` profile.
    pub fn new(pack: impl Into<PathBuf>) -> Self {
        EcoFusionConfig {
            pack: pack.into(),
            gate: GateKind::Knowledge,
            optimize: OptimizeParams::default(),
            execution_provider: ExecutionProvider::Cpu,
            intra_threads: None,
            energy_profile: "px2".into(),
            fixed_configuration: None,
            wbf: WbfParams::default(),
        }
    }
}

/// What can fail building or running the pipeline.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The pack did not load or check.
    #[error(transparent)]
    Pack(#[from] PackError),
    /// ONNX Runtime setup failed.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// The lidar raster parameters are unusable.
    #[error(transparent)]
    Raster(#[from] RasterError),
    /// The energy profile lacks a figure.
    #[error(transparent)]
    Cost(#[from] MissingCost),
    /// The watchdog could not start or arm.
    #[error(transparent)]
    Deadline(#[from] DeadlineError),
    /// A stage failed (not by the deadline).
    #[error(transparent)]
    Stage(#[from] StageError),
    /// Fusion rejected the branch outputs.
    #[error(transparent)]
    Fuse(#[from] FuseError),
    /// The configuration is inconsistent.
    #[error("configuration: {0}")]
    Config(String),
}

/// Supplies the true loss of every configuration for the loss-based gate
/// (evaluation, where ground truth exists); `None` when the frame has none.
pub type LossOracle = Box<dyn FnMut(&CycleInput<'_>) -> Option<Vec<f32>> + Send>;

/// Static stage names for [`CycleOutput::overrun_stage`].
fn stage_name(s: &str) -> &'static str {
    const NAMES: [&str; 13] = [
        "stem Camera",
        "stem Radar",
        "stem LidarBev",
        "stem LidarForward",
        "branch radar",
        "branch camera_left",
        "branch camera_right",
        "branch lidar",
        "branch camera_both",
        "branch camera_lidar",
        "branch radar_lidar",
        "gate deep",
        "gate attention",
    ];
    let key = s.split('@').next().unwrap_or(s);
    NAMES.into_iter().find(|n| *n == key).unwrap_or(if s.starts_with("gate") { "gate" } else { "pipeline" })
}

/// The EcoFusion pipeline over a loaded, checked model pack.
pub struct EcoFusionPipeline {
    cfg: EcoFusionConfig,
    pack: ModelPack,
    sessions: PackSessions,
    configs: Vec<BranchSet>,
    costs: CostModel,
    energy: Vec<f64>,
    stems: StemRunner,
    features: FeatureMap,
    zeros: Vec<Vec<f32>>,
    watchdog: Watchdog,
    oracle: Option<LossOracle>,
    last_losses: Vec<f32>,
    branch_boxes: Vec<(Branch, Vec<BoxDet>)>,
    cycles: u64,
    misses: u64,
}

impl std::fmt::Debug for EcoFusionPipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EcoFusionPipeline")
            .field("cfg", &self.cfg)
            .field("cycles", &self.cycles)
            .finish_non_exhaustive()
    }
}

impl EcoFusionPipeline {
    /// Loads and checks the pack, sets up ONNX Runtime (once per process) and
    /// opens every model.
    #[tracing::instrument(name = "pipeline_new", skip_all, fields(pack = %cfg.pack.display(), gate = %cfg.gate))]
    pub fn new(cfg: EcoFusionConfig) -> Result<Self, PipelineError> {
        if !(0.0..=1.0).contains(&cfg.optimize.lambda_e) {
            return Err(PipelineError::Config(format!("lambda_e {} must be in [0, 1]", cfg.optimize.lambda_e)));
        }
        if cfg.optimize.gamma.is_nan() || cfg.optimize.gamma < 0.0 {
            return Err(PipelineError::Config(format!("gamma {} must be >= 0", cfg.optimize.gamma)));
        }
        let pack = ModelPack::load(&cfg.pack)?;
        let n = pack.manifest().configurations.len();
        if cfg.gate == GateKind::Fixed {
            match cfg.fixed_configuration {
                Some(i) if i < n => {}
                other => {
                    return Err(PipelineError::Config(format!(
                        "gate fixed needs a configuration index below |Φ| = {n}, got {other:?}"
                    )));
                }
            }
        }
        let profile = pack.energy_profile(&cfg.energy_profile)?;
        let costs = CostModel::new(pack.manifest(), &cfg.energy_profile, profile)?;
        let rt = Runtime::get_or_init(RuntimeConfig {
            execution_provider: cfg.execution_provider,
            intra_threads: cfg.intra_threads,
        })?;
        let sessions = pack.open(rt)?;
        let configs = pack.manifest().configuration_sets();
        let energy = configs.iter().map(|&c| costs.energy_j(c)).collect();
        let stems = StemRunner::new(pack.manifest())?;
        let watchdog = Watchdog::spawn()?;
        tracing::info!(configurations = n, profile = %cfg.energy_profile, provider = %rt.effective_provider(), "EcoFusion pipeline ready");
        Ok(EcoFusionPipeline {
            cfg,
            pack,
            sessions,
            configs,
            costs,
            energy,
            stems,
            features: FeatureMap::default(),
            zeros: Vec::new(),
            watchdog,
            oracle: None,
            last_losses: Vec::new(),
            branch_boxes: Vec::new(),
            cycles: 0,
            misses: 0,
        })
    }

    /// Installs the loss-based gate's source of true losses.
    pub fn set_loss_oracle(&mut self, oracle: LossOracle) {
        self.oracle = Some(oracle);
    }

    /// The pack.
    pub fn pack(&self) -> &ModelPack {
        &self.pack
    }

    /// Φ as branch sets.
    pub fn configurations(&self) -> &[BranchSet] {
        &self.configs
    }

    /// The index of `set` in Φ.
    pub fn configuration_index(&self, set: BranchSet) -> Option<usize> {
        self.configs.iter().position(|&c| c == set)
    }

    /// E(φ) of every configuration, joules.
    pub fn energies(&self) -> &[f64] {
        &self.energy
    }

    /// Cycles run and deadline misses so far.
    pub fn counters(&self) -> (u64, u64) {
        (self.cycles, self.misses)
    }

    /// The predicted losses of the last cycle, by configuration.
    pub fn last_losses(&self) -> &[f32] {
        &self.last_losses
    }

    /// The boxes of each branch that ran in the last cycle, in run order and
    /// in the branch's own frame (manifest `frame` and `frame_size`: BEV
    /// branches in radar-grid pixels), before projection and fusion. For
    /// tools that show what each branch saw (`ecofusion snapshot`); read-only.
    pub fn last_branch_boxes(&self) -> &[(Branch, Vec<BoxDet>)] {
        &self.branch_boxes
    }

    /// The features of the last cycle (parity checks).
    pub fn features(&self) -> &FeatureMap {
        &self.features
    }

    fn run_stem(
        &mut self,
        run: StemRun,
        input: &CycleInput<'_>,
        guard: &crate::deadline::CycleGuard,
    ) -> Result<(), StageError> {
        let view = input.frame(run.1).ok_or_else(|| StageError::Input {
            stage: format!("stem {:?}@{}", run.0, run.1),
            message: "no fresh frame".into(),
        })?;
        if guard.fired() {
            return Err(StageError::Terminated { stage: format!("stem {:?}@{}", run.0, run.1) });
        }
        let fired = || guard.fired();
        self.stems.run(
            &mut self.sessions,
            self.pack.manifest(),
            run,
            view,
            guard.run_options(),
            fired,
            &mut self.features,
        )
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Pipeline for EcoFusionPipeline {
    type Error = PipelineError;

    fn process(&mut self, input: &CycleInput<'_>) -> Result<CycleOutput, PipelineError> {
        let t_cycle = Instant::now();
        self.cycles += 1;
        let span = tracing::info_span!(
            "cycle",
            cycle = input.cycle,
            scene = input.scene.map(|s| s.name()).unwrap_or("unknown"),
            gate = %self.cfg.gate,
        );
        let _enter = span.enter();
        let available = input.available();
        self.branch_boxes.clear();
        if available.is_empty() {
            self.features.clear();
            // No sensor has a fresh frame: no branch can run, so no gate is
            // asked (an idle service then costs next to nothing). Nothing is
            // known about the scene, so every sensor is wanted, as after a
            // failed cycle: measuring is the safe side.
            self.last_losses.clear();
            self.last_losses.resize(self.configs.len(), f32::NAN);
            tracing::debug!("no fresh frame: nothing to decide");
            return Ok(CycleOutput {
                sensors_wanted: SensorSet::ALL,
                gate: self.cfg.gate.code(),
                ..CycleOutput::default()
            });
        }
        let guard = self.watchdog.arm(input.deadline)?;
        let gated = input.gated;
        let n = self.configs.len();
        self.features.clear();
        let mut stages: Vec<(String, f64)> = Vec::new();
        let mut overrun: Option<String> = None;

        // Step 3: predicted losses.
        let t = Instant::now();
        let losses: Vec<f32> = match self.cfg.gate {
            GateKind::Knowledge => gate::knowledge_losses(self.pack.manifest(), input.scene),
            GateKind::LossBased => match self.oracle.as_mut().and_then(|o| o(input)) {
                Some(l) if l.len() == n => l,
                Some(l) => {
                    return Err(PipelineError::Config(format!("loss oracle gave {} losses, |Φ| = {n}", l.len())));
                }
                None => vec![f32::NAN; n],
            },
            GateKind::Fixed => {
                let mut l = vec![f32::NAN; n];
                l[self.cfg.fixed_configuration.unwrap_or(0)] = 0.0;
                l
            }
            GateKind::Deep | GateKind::Attention => {
                let spec = if self.cfg.gate == GateKind::Deep {
                    self.pack.manifest().gates.deep.clone()
                } else {
                    self.pack.manifest().gates.attention.clone()
                };
                for i in &spec.inputs {
                    let run = (i.stem, i.sensor);
                    if overrun.is_some()
                        || !available.contains(i.sensor)
                        || gated.contains(i.sensor)
                        || self.features.contains(run)
                    {
                        continue;
                    }
                    let ts = Instant::now();
                    match self.run_stem(run, input, &guard) {
                        Ok(()) => stages.push((format!("stem {:?}@{}", run.0, run.1), ms(ts))),
                        Err(StageError::Terminated { stage }) => overrun = Some(stage),
                        Err(e) => return Err(e.into()),
                    }
                }
                if overrun.is_none() && guard.fired() {
                    overrun = Some(format!("gate {}", self.cfg.gate));
                }
                if overrun.is_none() {
                    let session = if self.cfg.gate == GateKind::Deep {
                        &mut self.sessions.deep
                    } else {
                        &mut self.sessions.attention
                    };
                    let fired = || guard.fired();
                    match gate::run_learned(
                        session,
                        &spec,
                        &self.features,
                        n,
                        guard.run_options(),
                        fired,
                        &mut self.zeros,
                    ) {
                        Ok(l) => l,
                        Err(StageError::Terminated { .. }) => {
                            overrun = Some(format!("gate {}", self.cfg.gate));
                            vec![f32::NAN; n]
                        }
                        Err(e) => return Err(e.into()),
                    }
                } else {
                    vec![f32::NAN; n]
                }
            }
        };
        stages.push(("gate".into(), ms(t)));

        // Steps 4-5: candidates and φ*.
        let done = self.features.runs();
        let latency: Vec<f64> = self.configs.iter().map(|&c| self.costs.remaining_latency_ms(c, &done)).collect();
        let time_left = if self.cfg.gate == GateKind::Fixed { f64::INFINITY } else { guard.time_left_ms() };
        let problem = Problem {
            losses: &losses,
            energy_j: &self.energy,
            latency_ms: &latency,
            configurations: &self.configs,
            gated,
            available,
            time_left_ms: time_left,
        };
        let decision = optimize::decide(&problem, &self.cfg.optimize);
        let chosen = if overrun.is_some() { None } else { decision.chosen };

        // Step 6: branches of φ*, their missing stems first, then projection and fusion.
        let mut outputs: Vec<Vec<BoxDet>> = Vec::new();
        let mut ran: Vec<Branch> = Vec::new();
        if let Some(c) = chosen {
            'branches: for b in self.configs[c].iter() {
                for run in self.costs.stem_runs(BranchSet::EMPTY.with(b)) {
                    if self.features.contains(run) {
                        continue;
                    }
                    let ts = Instant::now();
                    match self.run_stem(run, input, &guard) {
                        Ok(()) => stages.push((format!("stem {:?}@{}", run.0, run.1), ms(ts))),
                        Err(StageError::Terminated { stage }) => {
                            overrun = Some(stage);
                            break 'branches;
                        }
                        Err(e) => return Err(e.into()),
                    }
                }
                if guard.fired() {
                    overrun = Some(format!("branch {b}"));
                    break 'branches;
                }
                let ts = Instant::now();
                let spec = &self.pack.manifest().branches[b.index()];
                let fired = || guard.fired();
                match crate::branches::run_branch(
                    self.sessions.branch(b),
                    spec,
                    &self.features,
                    guard.run_options(),
                    fired,
                ) {
                    Ok(dets) => {
                        outputs.push(to_camera_right(&dets, spec.frame, spec.frame_size));
                        self.branch_boxes.push((b, dets));
                        ran.push(b);
                        stages.push((format!("branch {b}"), ms(ts)));
                    }
                    Err(StageError::Terminated { stage }) => {
                        overrun = Some(stage);
                        break 'branches;
                    }
                    Err(e) => return Err(e.into()),
                }
            }
        }
        let tf = Instant::now();
        let fused = weighted_boxes_fusion(&outputs, None, &self.cfg.wbf)?;
        stages.push(("fuse".into(), ms(tf)));
        let detections: Vec<Detection> = fused
            .iter()
            .take(MAX_DETECTIONS)
            .map(|f| Detection {
                x1: f.det.bbox[0] as f32,
                y1: f.det.bbox[1] as f32,
                x2: f.det.bbox[2] as f32,
                y2: f.det.bbox[3] as f32,
                score: f.det.score as f32,
                label: f.det.label,
                branch_mask: ran
                    .iter()
                    .enumerate()
                    .filter(|(t, _)| f.sources >> t & 1 == 1)
                    .fold(BranchSet::EMPTY, |s, (_, &b)| s.with(b))
                    .bits(),
                reserved: 0,
            })
            .collect();
        let stems_ran = self.features.runs();
        let branches: BranchSet = ran.iter().copied().collect();
        let energy_j = self.costs.energy_of_run(&stems_ran, branches);
        let sensors_used: SensorSet = stems_ran.iter().map(|r| r.1).collect();
        // A forced configuration has no prediction: its 0.0 only steers the optimizer.
        let predicted_loss = chosen.filter(|_| self.cfg.gate != GateKind::Fixed).map(|c| losses[c]);
        if let Some(stage) = &overrun {
            self.misses += 1;
            tracing::warn!(stage = %stage, misses = self.misses, finished = %branches, "deadline missed: fusing the branches that finished");
        }
        let mut top: Vec<usize> = (0..n).filter(|&i| losses[i].is_finite()).collect();
        top.sort_by(|&a, &b| losses[a].total_cmp(&losses[b]));
        let top: Vec<String> = top.iter().take(3).map(|&i| format!("{}={:.3}", self.configs[i], losses[i])).collect();
        let stage_ms: Vec<String> = stages.iter().map(|(s, t)| format!("{s}:{t:.1}")).collect();
        tracing::info!(
            chosen = %chosen.map(|c| self.configs[c].to_string()).unwrap_or_else(|| "none".into()),
            configuration = chosen.map(|c| c as i64).unwrap_or(-1),
            predicted_loss = predicted_loss.unwrap_or(f32::NAN),
            energy_j,
            candidates = decision.candidates.len(),
            top = %top.join(" "),
            excluded_gated = decision.count(optimize::Exclusion::Gated),
            excluded_stale = decision.count(optimize::Exclusion::Stale),
            excluded_budget = decision.count(optimize::Exclusion::OverBudget),
            detections = detections.len(),
            stages_ms = %stage_ms.join(" "),
            total_ms = ms(t_cycle),
            overrun = overrun.as_deref().unwrap_or(""),
            "decision"
        );
        self.last_losses = losses;
        Ok(CycleOutput {
            detections,
            configuration: chosen.map(|c| c as u32),
            branches,
            sensors_used,
            sensors_wanted: decision.wanted.map(|c| self.configs[c].sensors()).unwrap_or(SensorSet::EMPTY),
            predicted_loss,
            energy_j: energy_j as f32,
            gate: self.cfg.gate.code(),
            overrun_stage: overrun.as_deref().map(stage_name),
        })
    }
}

/// The late-fusion configuration (the four single-sensor branches).
pub fn late_fusion() -> BranchSet {
    BranchSet::from_iter([Branch::Radar, Branch::CameraLeft, Branch::CameraRight, Branch::Lidar])
}

/// Stem kinds in manifest order (re-exported for tools).
pub const STEM_KINDS: [StemKind; 4] = StemKind::ALL;

#[cfg(test)]
mod tests;
