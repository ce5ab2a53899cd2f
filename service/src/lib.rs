//! The EcoFusion perception service.
//!
//! Data flows one way through the modules, each with one job:
//!
//! * transport side: [`ingest`] (frames from shared memory, validated, kept
//!   in their samples) → [`serve`] (the cycle loop, publishing detections) →
//!   [`advisory`] (the clock-gating policy); [`echo`] prints any topic.
//! * the per-cycle [`pipeline`] trait, implemented by [`ecofusion`], which
//!   composes [`stems`] (with [`raster`] for lidar) → [`gate`] → [`optimize`]
//!   → [`branches`] → [`fuse`], under the [`deadline`] watchdog, costed by
//!   [`energy`], on models loaded by [`pack`] into the ONNX Runtime of
//!   [`runtime`].
//! * [`eval`]: the paper's tables and figures, through the same stages.
//! * [`snapshot`]: one cycle of [`ecofusion`] on one recorded frame,
//!   rendered as a PNG (camera with fused boxes, radar BEV with the BEV
//!   branches' boxes).

pub mod advisory;
pub mod branches;
pub mod deadline;
pub mod defaults;
pub mod echo;
pub mod ecofusion;
pub mod energy;
pub mod eval;
pub mod fuse;
pub mod gate;
pub mod ingest;
pub mod optimize;
pub mod pack;
pub mod pipeline;
pub mod raster;
pub mod runtime;
pub mod serve;
pub mod snapshot;
pub mod stems;
#[cfg(test)]
mod testvectors;
