//! Test-only access to the shared Python/Rust test vectors.

/// Loads `models/testvectors/<name>` (or `$ECOFUSION_TESTVECTORS/<name>`).
/// Panics naming the file and the command that regenerates it: these
/// vectors are committed, so their absence is a failure, not a skip.
pub(crate) fn load(name: &str) -> serde_json::Value {
    let dir = std::env::var_os("ECOFUSION_TESTVECTORS")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/testvectors"));
    let path = dir.join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e}; regenerate with `cd models && .venv/bin/python -m ecofusion_models.testvectors`",
            path.display()
        )
    });
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// One detection list as the vectors write it (labels are JSON numbers).
#[derive(serde::Deserialize)]
pub(crate) struct Dets {
    pub boxes: Vec<[f64; 4]>,
    pub scores: Vec<f64>,
    pub labels: Vec<f64>,
}

impl Dets {
    /// As the fusion stage's input.
    pub fn to_box_dets(&self) -> Vec<crate::fuse::BoxDet> {
        (self.boxes.iter().zip(&self.scores).zip(&self.labels))
            .map(|((b, &s), &l)| crate::fuse::BoxDet { bbox: *b, score: s, label: l as u32 })
            .collect()
    }
}
