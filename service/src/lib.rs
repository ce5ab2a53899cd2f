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
//!
//! This crate is the hot path only: it links neither the simulator, the
//! RADIATE reader nor plotting. Evaluation and snapshots (`ecofusion-eval`)
//! and the `ecofusion` binary (`ecofusion-cli`) build on it.

pub mod advisory;
pub mod branches;
pub mod deadline;
pub mod defaults;
pub mod echo;
pub mod ecofusion;
pub mod energy;
pub mod fuse;
pub mod gate;
pub mod ingest;
pub mod optimize;
pub mod pack;
pub mod pipeline;
pub mod raster;
pub mod runtime;
pub mod serve;
pub mod stems;
#[cfg(test)]
mod testvectors;
