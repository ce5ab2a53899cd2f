//! The EcoFusion perception service.
//!
//! Data flows one way through the modules, each with one job:
//! `ingest` (frames from shared memory, validated, borrowed) → `pipeline`
//! (stems → gate → optimize → branches → fuse) → `publish` (detections) and
//! `advisory` (clock gating).

pub mod pipeline;

// EcoFusion pipeline stages (issue 5).
pub mod branches;
pub mod deadline;
pub mod ecofusion;
pub mod advisory;
pub mod echo;
pub mod energy;
pub mod eval;
pub mod fuse;
pub mod gate;
pub mod ingest;
pub mod optimize;
pub mod pack;
pub mod raster;
pub mod runtime;
pub mod stems;
#[cfg(test)]
mod testvectors;
pub mod serve;
