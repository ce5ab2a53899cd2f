//! The pipeline's command-line flags (`ecofusion serve`) and the
//! `ecofusion profile` subcommand, as clap argument structs the binary
//! flattens in, so the binary stays a thin parser.

use super::{EcoFusionConfig, EcoFusionPipeline, PipelineError};
use crate::energy::profile::{ProfileError, ProfileOptions, profile_pack, write_host_profile};
use crate::gate::GateKind;
use crate::optimize::OptimizeParams;
use crate::pack::{ModelPack, PackError};
use crate::runtime::{ExecutionProvider, Runtime, RuntimeConfig, RuntimeError};
use ecofusion_types::{Branch, BranchSet};
use std::path::{Path, PathBuf};

/// EcoFusion pipeline flags of `ecofusion serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct PipelineArgs {
    /// Gate: knowledge (scene table), deep, attention (ONNX on the stem features).
    #[arg(long, default_value = "knowledge")]
    pub gate: GateKind,
    /// λ_E: weight of energy against predicted loss, in [0, 1].
    #[arg(long, default_value_t = crate::defaults::LAMBDA_E)]
    pub lambda_e: f64,
    /// γ: candidates are configurations within γ of the lowest predicted loss.
    #[arg(long, default_value_t = crate::defaults::GAMMA)]
    pub gamma: f64,
    /// ONNX Runtime execution provider: cpu, cuda or tensorrt (falls back to cpu, logged).
    #[arg(long, default_value = "cpu")]
    pub execution_provider: ExecutionProvider,
    /// Energy profile of the pack for E(φ): px2 (paper Table 2) or host (`ecofusion profile`).
    #[arg(long, default_value = "px2")]
    pub energy_profile: String,
    /// Force one configuration, as `+`-joined branch names (e.g.
    /// `radar+camera_left+camera_right+lidar` for late fusion); implies `--gate fixed`.
    #[arg(long)]
    pub configuration: Option<String>,
    /// ONNX Runtime intra-op threads (default: the cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Branches that run at once, each on its own thread (default: the cores; 1: one after another).
    #[arg(long)]
    pub branch_lanes: Option<usize>,
}

/// Parses `a+b+c` branch names.
///
/// ```
/// use ecofusion_service::ecofusion::cli::parse_branch_set;
/// assert_eq!(parse_branch_set("radar+lidar").unwrap().len(), 2);
/// assert!(parse_branch_set("radar+sonar").is_err());
/// ```
pub fn parse_branch_set(s: &str) -> Result<BranchSet, ecofusion_types::UnknownName> {
    s.split('+').map(|n| n.trim().parse::<Branch>()).collect()
}

impl PipelineArgs {
    /// The pipeline configuration for the pack at `pack`.
    pub fn config(&self, pack: &Path) -> Result<EcoFusionConfig, PipelineError> {
        let mut cfg = EcoFusionConfig::new(pack);
        cfg.gate = self.gate;
        cfg.optimize = OptimizeParams { gamma: self.gamma, lambda_e: self.lambda_e };
        cfg.execution_provider = self.execution_provider;
        cfg.energy_profile = self.energy_profile.clone();
        cfg.intra_threads = self.threads;
        cfg.branch_lanes = self.branch_lanes;
        if let Some(c) = &self.configuration {
            let set = parse_branch_set(c).map_err(|e| PipelineError::Config(format!("--configuration: {e}")))?;
            let pack = ModelPack::load(pack)?;
            let idx = pack
                .manifest()
                .configuration_sets()
                .iter()
                .position(|&x| x == set)
                .ok_or_else(|| PipelineError::Config(format!("--configuration {set} is not in the pack's Φ")))?;
            cfg.gate = GateKind::Fixed;
            cfg.fixed_configuration = Some(idx);
        }
        Ok(cfg)
    }

    /// Builds the pipeline for the pack at `pack`.
    pub fn build(&self, pack: &Path) -> Result<EcoFusionPipeline, PipelineError> {
        EcoFusionPipeline::new(self.config(pack)?)
    }
}

/// `ecofusion profile`: measure every stem and branch on this host.
#[derive(clap::Args, Debug, Clone)]
pub struct ProfileArgs {
    /// Model pack directory.
    #[arg(long, default_value = "models/pack")]
    pub pack: PathBuf,
    /// Platform power under load, watts (energy = latency x power; 45.4 W is the PX2's).
    #[arg(long, default_value_t = 45.4)]
    pub platform_power_w: f64,
    /// Warm-up runs per model.
    #[arg(long, default_value_t = 5)]
    pub warmup: usize,
    /// Timed runs per model (the median is kept).
    #[arg(long, default_value_t = 30)]
    pub runs: usize,
    /// ONNX Runtime execution provider.
    #[arg(long, default_value = "cpu")]
    pub execution_provider: ExecutionProvider,
    /// ONNX Runtime intra-op threads (default: the cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Branches that run at once, each on its own thread (default: the cores; 1: one after another).
    #[arg(long)]
    pub branch_lanes: Option<usize>,
}

/// Why `ecofusion profile` failed.
#[derive(Debug, thiserror::Error)]
pub enum ProfileCmdError {
    /// The pack.
    #[error(transparent)]
    Pack(#[from] PackError),
    /// ONNX Runtime.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// Measuring or writing.
    #[error(transparent)]
    Profile(#[from] ProfileError),
}

/// Runs `ecofusion profile`; returns the file written.
pub fn run_profile(a: &ProfileArgs) -> Result<PathBuf, ProfileCmdError> {
    let pack = ModelPack::load(&a.pack)?;
    let rt =
        Runtime::get_or_init(RuntimeConfig { execution_provider: a.execution_provider, intra_threads: a.threads })?;
    let mut sessions = pack.open(rt)?;
    let opts = ProfileOptions { warmup: a.warmup, runs: a.runs, platform_power_w: a.platform_power_w };
    let profile = profile_pack(&pack, &mut sessions, &opts)?;
    Ok(write_host_profile(pack.dir(), &profile)?)
}
