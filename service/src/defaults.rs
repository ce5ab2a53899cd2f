//! The service's defaults in one place (docs/design.md §5 and §6): the
//! `ecofusion` flags, `ecofusion eval`, `ecofusion snapshot`, the library's
//! `Default`s and `cargo xtask demo` and `soak` all read these, and
//! `models/testvectors/decide.json` carries γ and λ_E from the Python side
//! (`ecofusion_models.decide`), which a test compares with these.
//!
//! ```
//! use ecofusion_service::{defaults, optimize::OptimizeParams};
//! assert_eq!(OptimizeParams::default(), OptimizeParams { gamma: defaults::GAMMA, lambda_e: defaults::LAMBDA_E });
//! ```

/// γ: the candidate window on predicted loss (the paper's value).
pub const GAMMA: f64 = 0.5;
/// λ_E: the weight of energy against loss.
pub const LAMBDA_E: f64 = 0.01;
/// The cycle period, ms (10 FPS).
pub const CYCLE_MS: u64 = 100;
/// From cycle start to publish, ms.
pub const DEADLINE_MS: u64 = 100;
/// Gate a sensor after no cycle wanted it for this long, ms.
pub const HOLD_MS: u64 = 1000;
/// Start a probe this long after the previous one began, ms (0: no probes).
pub const PROBE_MS: u64 = 2000;
/// How long a probe keeps every sensor measuring, ms (at least one radar period).
pub const PROBE_DURATION_MS: u64 = 300;
/// The lease of each advisory, ms; an unchanged one is renewed at half of it.
pub const LEASE_MS: u64 = 1000;
