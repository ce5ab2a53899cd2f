//! Helpers shared by the benches.
//!
//! * [`transport`]: the peer process of the transport bench and the protocol
//!   both sides speak.
//! * [`e2e`]: end-to-end measurements on a real multi-process system
//!   (latency, idle CPU, memory), used by the `end_to_end` bench and by
//!   `ecofusion-bench-e2e`, which `cargo xtask bench-check` runs.
//! * [`baselines`]: the paper's Table 2 configurations as `ecofusion serve`
//!   flags and branch sets.

pub mod baselines;
pub mod e2e;
pub mod transport;

use std::path::PathBuf;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The model pack the benches use: `$ECOFUSION_BENCH_PACK` (relative to the
/// workspace root), else `models/pack`, else `target/pack-smoke`; `None`
/// when none holds a `manifest.json`.
pub fn bench_pack() -> Option<PathBuf> {
    let root = workspace_root();
    std::env::var_os("ECOFUSION_BENCH_PACK")
        .map(PathBuf::from)
        .map(|p| if p.is_relative() { root.join(p) } else { p })
        .into_iter()
        .chain([root.join("models/pack"), root.join("target/pack-smoke")])
        .find(|p| p.join("manifest.json").is_file())
}
