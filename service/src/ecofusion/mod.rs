//! The EcoFusion pipeline (paper Alg. 1, docs/design.md §5): the
//! [`Pipeline`] the serve loop runs each cycle.
//!
//! Per cycle: arm the deadline watchdog; gate (the learned gates first run
//! every available stem); optimize; run the stems φ* still needs, then its
//! branches, side by side on up to one lane per core ([`lanes`]), projecting
//! BEV boxes into the right camera; fuse with WBF. If the deadline terminates a run, the branches that finished
//! are fused and the output names the stage that overran. Every cycle's
//! decision is logged in a `cycle` span: scene, the top candidates'
//! predicted losses, the chosen configuration, energy and per-stage latency.

pub mod cli;
pub mod lanes;
pub mod synthetic;

use crate::deadline::CycleGuard;
use crate::deadline::{DeadlineError, Watchdog};
use crate::energy::{CostModel, MissingCost, StemRun};
use crate::fuse::wbf::{Fused, WbfParams, weighted_boxes_fusion};
use crate::fuse::{BoxDet, FuseError, project::to_camera_right};
use crate::gate::{self, GateKind};
use crate::optimize::{self, OptimizeParams, Problem};
use crate::pack::{ModelPack, PackError, PackSessions};
use crate::pipeline::{CycleInput, CycleOutput, CycleTrace, Pipeline, Stage};
use crate::raster::RasterError;
use crate::runtime::{ExecutionProvider, Runtime, RuntimeConfig, RuntimeError};
use crate::stems::{Feature, FeatureMap, StageError, StemRunner};
use ecofusion_types::manifest::StemKind;
use ecofusion_types::{Branch, BranchSet, Detection, MAX_DETECTIONS, SensorSet};
use std::path::PathBuf;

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
    /// How many of a configuration's branches run at once, each on its own
    /// thread ([`lanes`]; `None`: the cores, 1: one after another).
    pub branch_lanes: Option<usize>,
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
            branch_lanes: None,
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
    /// The stem runs the configured learned gate reads, once each (empty for the
    /// other gates): fixed by the pack, so taken once rather than every cycle.
    gate_runs: Vec<StemRun>,
    zeros: Vec<Vec<f32>>,
    watchdog: Watchdog,
    oracle: Option<LossOracle>,
    last_losses: Vec<f32>,
    branch_boxes: Vec<(Branch, Vec<BoxDet>)>,
    lanes: usize,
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
        let gate_runs = pack.manifest().gates.learned(cfg.gate).map_or_else(Vec::new, |g| g.stem_runs());
        let watchdog = Watchdog::spawn()?;
        let lanes =
            cfg.branch_lanes.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
        tracing::info!(configurations = n, branch_lanes = lanes, profile = %cfg.energy_profile, provider = %rt.effective_provider(), "EcoFusion pipeline ready");
        Ok(EcoFusionPipeline {
            cfg,
            pack,
            sessions,
            configs,
            costs,
            energy,
            stems,
            features: FeatureMap::default(),
            gate_runs,
            zeros: Vec::new(),
            watchdog,
            oracle: None,
            last_losses: Vec::new(),
            branch_boxes: Vec::new(),
            lanes,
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

    /// Runs the stem runs of `runs` that have not run this cycle, on up to
    /// [`EcoFusionConfig::branch_lanes`] threads: runs that share a session
    /// (the camera stem on both cameras) or the lidar raster stay on one
    /// lane. Records each run's span in start order; `Ok(false)` when the
    /// deadline terminated one (the trace then names it).
    fn run_stems(
        &mut self,
        runs: &[StemRun],
        input: &CycleInput<'_>,
        guard: &CycleGuard,
        trace: &mut CycleTrace,
    ) -> Result<bool, StageError> {
        // One group per resource: a stem session, or the lidar raster with both lidar stems.
        let resource = |k: StemKind| match k {
            StemKind::LidarBev | StemKind::LidarForward => StemKind::LidarBev,
            k => k,
        };
        let mut groups: Vec<Vec<StemRun>> = Vec::new();
        for &run in runs {
            if self.features.contains(run) {
                continue;
            }
            match groups.iter_mut().find(|g| resource(g[0].0) == resource(run.0)) {
                Some(g) => g.push(run),
                None => groups.push(vec![run]),
            }
        }
        if groups.is_empty() {
            return Ok(true);
        }
        let costs = &self.costs;
        let cost = |g: usize| groups[g].iter().map(|r| costs.stem_cost(r.0).latency_ms).sum::<f64>();
        let ids: Vec<usize> = (0..groups.len()).collect();
        let plan = lanes::assign(&ids, self.lanes, cost);
        // Each group gets the sessions of its stem kinds (disjoint `&mut`s), the lidar group the raster.
        let mut sessions: Vec<(StemKind, Option<&mut ort::session::Session>)> =
            self.sessions.stems.iter_mut().map(|(k, s)| (*k, Some(s))).collect();
        let mut runner = Some(&mut self.stems);
        let mut work: Vec<Vec<StemGroup<'_>>> = Vec::with_capacity(plan.len());
        for lane in &plan {
            let mut l = Vec::with_capacity(lane.len());
            for &g in lane {
                let mut own: Vec<(StemKind, &mut ort::session::Session)> = Vec::new();
                for &run in &groups[g] {
                    if own.iter().any(|(k, _)| *k == run.0) {
                        continue;
                    }
                    let session =
                        sessions.iter_mut().find(|(k, _)| *k == run.0).and_then(|(_, s)| s.take()).ok_or_else(
                            || StageError::Input {
                                stage: Stage::Stem(run.0, run.1).to_string(),
                                message: "stem not opened".into(),
                            },
                        )?;
                    own.push((run.0, session));
                }
                let lidar = resource(groups[g][0].0) == StemKind::LidarBev;
                l.push(StemGroup {
                    runs: groups[g].clone(),
                    sessions: own,
                    raster: if lidar { runner.take() } else { None },
                });
            }
            work.push(l);
        }
        let manifest = self.pack.manifest();
        let run_lane = |lane: Vec<StemGroup<'_>>| {
            let mut done: Vec<(StemRun, std::time::Instant, f64, Result<Feature, StageError>)> = Vec::new();
            for mut group in lane {
                for run in group.runs {
                    let started = std::time::Instant::now();
                    let stage = Stage::Stem(run.0, run.1);
                    let session = group.sessions.iter_mut().find(|(k, _)| *k == run.0).map(|(_, s)| &mut **s);
                    let result = match (input.frame(run.1), session) {
                        _ if guard.fired() => Err(StageError::Terminated { stage: stage.to_string() }),
                        (None, _) => {
                            Err(StageError::Input { stage: stage.to_string(), message: "no fresh frame".into() })
                        }
                        (_, None) => {
                            Err(StageError::Input { stage: stage.to_string(), message: "stem not opened".into() })
                        }
                        (Some(view), Some(session)) => match group.raster.as_deref_mut() {
                            Some(r) => r.run_on(session, manifest, run, view, guard.run_options(), || guard.fired()),
                            None => crate::stems::frame_stem(session, manifest, run, view, guard.run_options(), || {
                                guard.fired()
                            }),
                        },
                    };
                    done.push((run, started, started.elapsed().as_secs_f64() * 1e3, result));
                }
            }
            done
        };
        let mut done = run_on_lanes(work, run_lane);
        done.sort_by_key(|d| d.1);
        let mut finished = true;
        for (run, started, ms, result) in done {
            let stage = Stage::Stem(run.0, run.1);
            trace.record(stage, trace.offset_ms(started), ms);
            match result {
                Ok(f) => self.features.insert(run, f),
                Err(StageError::Terminated { .. }) => {
                    if finished {
                        trace.overrun = Some(stage);
                    }
                    finished = false;
                }
                Err(e) => return Err(e),
            }
        }
        Ok(finished)
    }
}

/// Runs each lane of `work` with `run_lane`, the first on this thread and
/// the others on threads of their own; the results of every lane, in lane order.
fn run_on_lanes<L: Send, R: Send>(work: Vec<L>, run_lane: impl Fn(L) -> Vec<R> + Sync) -> Vec<R> {
    if work.len() <= 1 {
        return work.into_iter().flat_map(&run_lane).collect();
    }
    std::thread::scope(|scope| {
        let mut lanes = work.into_iter();
        let first = lanes.next();
        let run_lane = &run_lane;
        let handles: Vec<_> = lanes.map(|lane| scope.spawn(move || run_lane(lane))).collect();
        let mut out = first.map(run_lane).unwrap_or_default();
        for h in handles {
            // A lane returns its errors; only a panic in ONNX Runtime's bindings ends up here.
            out.extend(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
        }
        out
    })
}

/// Stem runs that share a resource, with the sessions of their stem kinds
/// and, for the lidar stems, the raster.
struct StemGroup<'a> {
    runs: Vec<StemRun>,
    sessions: Vec<(StemKind, &'a mut ort::session::Session)>,
    raster: Option<&'a mut StemRunner>,
}

/// One branch run on a lane: when it started, how long it took, what it gave.
struct LaneRun {
    branch: Branch,
    started: std::time::Instant,
    ms: f64,
    result: Result<(Vec<BoxDet>, Vec<BoxDet>), StageError>,
}

/// Whether a stage error is the deadline's termination (the stage is then the trace's overrun).
fn terminated<T>(r: Result<T, StageError>, stage: Stage, trace: &mut CycleTrace) -> Result<Option<T>, StageError> {
    match r {
        Ok(v) => Ok(Some(v)),
        Err(StageError::Terminated { .. }) => {
            trace.overrun = Some(stage);
            Ok(None)
        }
        Err(e) => Err(e),
    }
}

impl EcoFusionPipeline {
    /// Step 3: the gate's predicted loss of every configuration. A learned
    /// gate first runs every available, ungated stem (each its own stage).
    fn predict(
        &mut self,
        input: &CycleInput<'_>,
        guard: &CycleGuard,
        trace: &mut CycleTrace,
    ) -> Result<Vec<f32>, PipelineError> {
        let n = self.configs.len();
        match self.cfg.gate {
            GateKind::Deep | GateKind::Attention => {}
            GateKind::Knowledge => {
                let m = self.pack.manifest();
                return Ok(trace.time(Stage::Gate, || gate::knowledge_losses(m, input.scene)));
            }
            GateKind::LossBased => {
                let oracle = self.oracle.as_mut();
                return match trace.time(Stage::Gate, || oracle.and_then(|o| o(input))) {
                    Some(l) if l.len() == n => Ok(l),
                    Some(l) => Err(PipelineError::Config(format!("loss oracle gave {} losses, |Φ| = {n}", l.len()))),
                    None => Ok(vec![f32::NAN; n]),
                };
            }
            GateKind::Fixed => {
                let mut l = vec![f32::NAN; n];
                l[self.cfg.fixed_configuration.unwrap_or(0)] = 0.0;
                return Ok(l);
            }
        }
        let available = input.available();
        let runs: Vec<StemRun> = self
            .gate_runs
            .iter()
            .copied()
            .filter(|&(_, s)| available.contains(s) && !input.gated.contains(s))
            .collect();
        if !self.run_stems(&runs, input, guard, trace)? {
            return Ok(vec![f32::NAN; n]);
        }
        if guard.fired() {
            trace.overrun = Some(Stage::Gate);
            return Ok(vec![f32::NAN; n]);
        }
        // Borrowed from the pack, not cloned: this runs every cycle.
        let (Some(learned), Some(session)) =
            (self.pack.manifest().gates.learned(self.cfg.gate), self.sessions.learned_gate(self.cfg.gate))
        else {
            return Err(PipelineError::Config(format!("gate {} has no ONNX model", self.cfg.gate)));
        };
        let (features, zeros) = (&self.features, &mut self.zeros);
        let fired = || guard.fired();
        let r = trace
            .time(Stage::Gate, || gate::run_learned(session, learned, features, n, guard.run_options(), fired, zeros));
        Ok(terminated(r, Stage::Gate, trace)?.unwrap_or_else(|| vec![f32::NAN; n]))
    }

    /// Steps 4-5: candidates and φ* under the time left ([`optimize::decide`]).
    fn decide(&self, losses: &[f32], input: &CycleInput<'_>, guard: &CycleGuard) -> optimize::Decision {
        let done = self.features.runs();
        let latency: Vec<f64> = self.configs.iter().map(|&c| self.costs.remaining_latency_ms(c, &done)).collect();
        let time_left = if self.cfg.gate == GateKind::Fixed { f64::INFINITY } else { guard.time_left_ms() };
        let problem = Problem {
            losses,
            energy_j: &self.energy,
            latency_ms: &latency,
            configurations: &self.configs,
            gated: input.gated,
            available: input.available(),
            time_left_ms: time_left,
        };
        optimize::decide(&problem, &self.cfg.optimize)
    }

    /// Step 6: the stems `chosen`'s branches need, then its branches on up to
    /// [`EcoFusionConfig::branch_lanes`] threads at once ([`lanes`]), their
    /// boxes projected into the right camera. At the deadline every run
    /// stops; what finished is kept. Returns the camera-frame outputs and the
    /// branches they came from, in `chosen`'s order.
    fn run_branches(
        &mut self,
        chosen: BranchSet,
        input: &CycleInput<'_>,
        guard: &CycleGuard,
        trace: &mut CycleTrace,
    ) -> Result<(Vec<Vec<BoxDet>>, Vec<Branch>), PipelineError> {
        if !self.run_stems(&self.costs.stem_runs(chosen), input, guard, trace)? {
            return Ok((Vec::new(), Vec::new()));
        }
        let order: Vec<Branch> = chosen.iter().collect();
        let costs = &self.costs;
        let plan = lanes::assign(&order, self.lanes, |b| costs.branch_cost(b).latency_ms);
        // Each lane gets the sessions of its own branches (disjoint `&mut`s).
        let mut sessions: Vec<Option<&mut ort::session::Session>> =
            self.sessions.branches.iter_mut().map(Some).collect();
        let mut work: Vec<Vec<(Branch, &mut ort::session::Session)>> = Vec::with_capacity(plan.len());
        for lane in &plan {
            let mut l = Vec::with_capacity(lane.len());
            for &b in lane {
                let s = sessions
                    .get_mut(b.index())
                    .and_then(Option::take)
                    .ok_or_else(|| PipelineError::Config(format!("branch {b} has no session, or is in two lanes")))?;
                l.push((b, s));
            }
            work.push(l);
        }
        let (manifest, features) = (self.pack.manifest(), &self.features);
        let run_lane = |lane: Vec<(Branch, &mut ort::session::Session)>| -> Vec<LaneRun> {
            let mut done = Vec::with_capacity(lane.len());
            for (b, session) in lane {
                let started = std::time::Instant::now();
                let result = if guard.fired() {
                    Err(StageError::Terminated { stage: Stage::Branch(b).to_string() })
                } else {
                    let spec = &manifest.branches[b.index()];
                    crate::branches::run_branch(session, spec, features, guard.run_options(), || guard.fired())
                        .map(|dets| (to_camera_right(&dets, spec.frame, spec.frame_size), dets))
                };
                done.push(LaneRun { branch: b, started, ms: started.elapsed().as_secs_f64() * 1e3, result });
            }
            done
        };
        let mut runs: Vec<LaneRun> = run_on_lanes(work, run_lane);
        // Spans in the order they started; outputs in `chosen`'s order.
        runs.sort_by_key(|r| r.started);
        let mut kept: Vec<(Branch, Vec<BoxDet>, Vec<BoxDet>)> = Vec::with_capacity(runs.len());
        let mut overrun = None;
        for r in runs {
            let stage = Stage::Branch(r.branch);
            trace.record(stage, trace.offset_ms(r.started), r.ms);
            match r.result {
                Ok((camera, native)) => kept.push((r.branch, camera, native)),
                Err(StageError::Terminated { .. }) => {
                    if overrun.is_none_or(|o: Branch| o.index() > r.branch.index()) {
                        overrun = Some(r.branch);
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
        if let Some(b) = overrun {
            trace.overrun = Some(Stage::Branch(b));
        }
        kept.sort_by_key(|(b, ..)| order.iter().position(|x| x == b));
        let mut outputs = Vec::with_capacity(kept.len());
        let mut ran = Vec::with_capacity(kept.len());
        for (b, camera, native) in kept {
            outputs.push(camera);
            self.branch_boxes.push((b, native));
            ran.push(b);
        }
        Ok((outputs, ran))
    }

    /// Step 7's detections: the fused boxes as published, each with the branches it came from.
    fn detections(fused: &[Fused], ran: &[Branch]) -> Vec<Detection> {
        fused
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
            .collect()
    }

    /// The cycle's `decision` event: the top candidates, the choice, the stages.
    fn log(&self, losses: &[f32], out: &CycleOutput) {
        let mut top: Vec<usize> = (0..losses.len()).filter(|&i| losses[i].is_finite()).collect();
        top.sort_by(|&a, &b| losses[a].total_cmp(&losses[b]));
        let top: Vec<String> = top.iter().take(3).map(|&i| format!("{}={:.3}", self.configs[i], losses[i])).collect();
        let t = &out.trace;
        let count = |why| t.decision.as_ref().map(|d| d.count(why)).unwrap_or(0);
        tracing::info!(
            chosen = %out.configuration.map(|c| self.configs[c as usize].to_string()).unwrap_or_else(|| "none".into()),
            configuration = out.configuration.map(|c| c as i64).unwrap_or(-1),
            predicted_loss = out.predicted_loss.unwrap_or(f32::NAN),
            energy_j = out.energy_j,
            candidates = t.decision.as_ref().map(|d| d.candidates.len()).unwrap_or(0),
            top = %top.join(" "),
            excluded_gated = count(optimize::Exclusion::Gated),
            excluded_stale = count(optimize::Exclusion::Stale),
            excluded_budget = count(optimize::Exclusion::OverBudget),
            detections = out.detections.len(),
            stages = %t,
            total_ms = t.total_ms,
            overrun = %t.overrun.map(|s| s.to_string()).unwrap_or_default(),
            "decision"
        );
    }
}

impl Pipeline for EcoFusionPipeline {
    type Error = PipelineError;

    /// Paper Alg. 1, one call per step: predict, decide, run the branches, fuse.
    fn process(&mut self, input: &CycleInput<'_>) -> Result<CycleOutput, PipelineError> {
        let mut trace = CycleTrace::start();
        self.cycles += 1;
        let span = tracing::info_span!(
            "cycle",
            cycle = input.cycle,
            scene = input.scene.map(|s| s.name()).unwrap_or("unknown"),
            gate = %self.cfg.gate,
        );
        let _enter = span.enter();
        self.branch_boxes.clear();
        self.features.clear();
        if input.available().is_empty() {
            // No sensor has a fresh frame: no branch can run, so no gate is
            // asked (an idle service then costs next to nothing). Nothing is
            // known about the scene, so every sensor is wanted, as after a
            // failed cycle: measuring is the safe side.
            self.last_losses.clear();
            self.last_losses.resize(self.configs.len(), f32::NAN);
            tracing::debug!("no fresh frame: nothing to decide");
            trace.finish();
            return Ok(CycleOutput {
                sensors_wanted: SensorSet::ALL,
                gate: self.cfg.gate.code(),
                trace,
                ..CycleOutput::default()
            });
        }
        let guard = self.watchdog.arm(input.deadline)?;

        let losses = self.predict(input, &guard, &mut trace)?;
        let decision = trace.time(Stage::Decide, || self.decide(&losses, input, &guard));
        let chosen = decision.chosen.filter(|_| trace.overrun.is_none());
        let branches = chosen.map(|c| self.configs[c]).unwrap_or(BranchSet::EMPTY);
        let (outputs, ran) = self.run_branches(branches, input, &guard, &mut trace)?;
        let fused = trace.time(Stage::Fuse, || weighted_boxes_fusion(&outputs, None, &self.cfg.wbf))?;

        let stems_ran = self.features.runs();
        let branches: BranchSet = ran.iter().copied().collect();
        let energy_j = self.costs.energy_of_run(&stems_ran, branches);
        if let Some(stage) = trace.overrun {
            self.misses += 1;
            tracing::warn!(stage = %stage, misses = self.misses, finished = %branches, "deadline missed: fusing the branches that finished");
        }
        let out = CycleOutput {
            detections: Self::detections(&fused, &ran),
            configuration: chosen.map(|c| c as u32),
            branches,
            sensors_used: stems_ran.iter().map(|r| r.1).collect(),
            // No configuration would be chosen even with nothing gated (none fits the
            // time left, or the gate predicted nothing): nothing is known about what
            // the scene needs, so every sensor stays wanted, as after a failed cycle.
            sensors_wanted: decision.wanted.map(|c| self.configs[c].sensors()).unwrap_or(SensorSet::ALL),
            // A forced configuration has no prediction: its 0.0 only steers the optimizer.
            predicted_loss: chosen.filter(|_| self.cfg.gate != GateKind::Fixed).map(|c| losses[c]),
            energy_j: energy_j as f32,
            gate: self.cfg.gate.code(),
            trace,
        };
        let mut out = out;
        out.trace.decision = Some(decision);
        out.trace.finish();
        self.log(&losses, &out);
        self.last_losses = losses;
        Ok(out)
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
