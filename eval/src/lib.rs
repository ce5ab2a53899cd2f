//! Evaluation and rendering of the EcoFusion service on recorded data, kept
//! apart from the serving crate (`ecofusion-service`) so that the service links
//! neither the RADIATE reader, the simulator nor the plotting stack.
//!
//! * this crate's root and [`cache`], [`map`], [`plot`], [`report`], [`tables`]:
//!   the paper's Tables 2-4 and Figures 4-5 on a RADIATE-layout dataset
//!   (`ecofusion eval`);
//! * [`snapshot`]: one cycle on one recorded frame, rendered as a PNG
//!   (`ecofusion snapshot`).
//!
//! One pass over the test frames runs every stem, branch and learned gate
//! once per frame through the service's own stages and caches their outputs
//! ([`cache`]); every configuration, gate, λ_E and γ is then evaluated by
//! re-running only the service's decision ([`ecofusion_service::optimize`]) and the
//! cached fusion ([`tables`]). Clock gating replays the service's
//! [`ecofusion_service::advisory::AdvisoryPolicy`] over each sequence's cycles. The
//! outputs are `report.json` (stable keys), `report.md` and the figures
//! ([`plot`], PNG and SVG).
//!
//! Metrics: mAP@0.5 in the right-camera frame, PASCAL VOC all-point, difficult
//! boxes ignored ([`map`]); mean fusion loss (docs/design.md §5,
//! [`ecofusion_service::fuse::loss`]); compute energy from the pack's `px2` profile (and
//! `host`, if the pack has one); latency both profiled (px2) and measured on
//! this host during the run (median per model).

pub mod cache;
pub mod map;
pub mod plot;
pub mod report;
pub mod snapshot;
pub mod tables;

use ecofusion_service::ecofusion::PipelineError;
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
    #[arg(long, default_value_t = ecofusion_service::defaults::GAMMA)]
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
