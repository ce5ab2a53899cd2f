//! Evaluation: the paper's Tables 2-4 and Figures 4-5 on a RADIATE-layout
//! dataset (`ecofusion eval`).
//!
//! One pass over the test frames runs every stem, branch and learned gate
//! once per frame through the service's own stages and caches their outputs
//! ([`cache`]); every configuration, gate, λ_E and γ is then evaluated by
//! re-running only the service's decision ([`crate::optimize`]) and the
//! cached fusion ([`tables`]). Clock gating replays the service's
//! [`crate::advisory::AdvisoryPolicy`] over each sequence's cycles. The
//! outputs are `report.json` (stable keys), `report.md` and the figures
//! ([`plot`], PNG and SVG).
//!
//! Metrics: mAP@0.5 in the right-camera frame, PASCAL VOC all-point, difficult
//! boxes ignored ([`map`]); mean fusion loss (docs/design.md §5,
//! [`crate::fuse::loss`]); compute energy from the pack's `px2` profile (and
//! `host`, if the pack has one); latency both profiled (px2) and measured on
//! this host during the run (median per model).

pub mod cache;
pub mod map;
pub mod plot;
pub mod report;
pub mod tables;

use crate::ecofusion::PipelineError;
use std::path::PathBuf;

/// `ecofusion eval` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Dataset folder: one RADIATE-layout sequence per sub-folder.
    #[arg(long)]
    pub data: PathBuf,
    /// Model pack folder.
    #[arg(long, default_value = "models/pack")]
    pub pack: PathBuf,
    /// Output folder (report.json, report.md, figures).
    #[arg(long)]
    pub out: PathBuf,
    /// Which sequences: those whose meta.json `set` is this.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// γ of the EcoFusion rows.
    #[arg(long, default_value_t = crate::defaults::GAMMA)]
    pub gamma: f64,
    /// Intra-op threads (default: the cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// At most this many radar frames per sequence (0: all).
    #[arg(long, default_value_t = 0)]
    pub max_frames: usize,
}

/// What evaluation can fail with.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The dataset is missing, unreadable or has no frames with ground truth.
    #[error("data: {0}")]
    Data(String),
    /// A pipeline stage failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// Writing the outputs failed.
    #[error("writing {path}: {message}")]
    Output {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

pub use report::{Report, run};
