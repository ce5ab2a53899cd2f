//! Helpers shared by the RADIATE reader's integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The hand-made RADIATE-layout fixture.
pub fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/fog_6_0")
}
