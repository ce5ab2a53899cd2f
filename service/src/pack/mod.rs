//! The model pack (docs/design.md §4): `manifest.json` read into
//! [`Manifest`], validated, and every ONNX file opened and checked against it
//! (input and output names, element types, shapes), each mismatch reported
//! by file and tensor name.
//!
//! A `host` energy profile measured by `ecofusion profile` lives beside the
//! manifest in [`HOST_PROFILE_FILE`] when it is not in the manifest itself.

use crate::runtime::{Runtime, RuntimeError};
use ecofusion_types::manifest::{DType, EnergyProfile, Manifest, ManifestError, StemKind, TensorSpec};
use ecofusion_types::{Branch, GateKind};
use ort::session::Session;
use ort::value::{TensorElementType, ValueType};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The manifest's file name inside a pack folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The `host` energy profile `ecofusion profile` writes beside the manifest.
pub const HOST_PROFILE_FILE: &str = "energy-host.json";

/// What can be wrong with a pack.
#[derive(Debug, thiserror::Error)]
pub enum PackError {
    /// A file could not be read.
    #[error("{path}: {source}{hint}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
        /// How to fix it, if known (leading separator included).
        hint: String,
    },
    /// A JSON file did not parse into the expected structure.
    #[error("{path}:{line}:{column}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// serde's message, naming the field.
        message: String,
    },
    /// The manifest is internally inconsistent.
    #[error("{path}: {source}")]
    Invalid {
        /// The manifest file.
        path: PathBuf,
        /// What is inconsistent.
        source: ManifestError,
    },
    /// A model file the manifest names does not exist.
    #[error("{path} ({what}) is missing; fix: {fix}")]
    MissingFile {
        /// The file.
        path: PathBuf,
        /// Which model it is (`stem camera`, `branch radar`, `gate deep`).
        what: String,
        /// How to get it back.
        fix: String,
    },
    /// Model files disagree with the manifest.
    #[error("{} model file(s) disagree with the manifest:\n  {}", mismatches.len(), mismatches.join("\n  "))]
    Mismatch {
        /// One line per mismatch: file, tensor, what differs.
        mismatches: Vec<String>,
    },
    /// The energy profile asked for is not in the pack.
    #[error(
        "energy profile `{name}` not in the pack (has: {available}); for `host`, run `ecofusion profile --pack <dir>`"
    )]
    NoProfile {
        /// The name asked for.
        name: String,
        /// Profiles present, comma separated.
        available: String,
    },
    /// A regate stopped while it moved checked gates into the pack, so its
    /// files may be half old and half new ([`REGATE_CHECKED_MARK`]).
    #[error(
        "{pack}: a regate stopped while it replaced the pack's gates ({mark} exists), so the pack may mix old and new files; fix: `python -m ecofusion_models.cli regate --finish --pack {pack}` (from models/, venv active)"
    )]
    InterruptedRegate {
        /// The pack folder.
        pack: PathBuf,
        /// The mark in the staged copy.
        mark: PathBuf,
    },
    /// ONNX Runtime failed.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// The file `python -m ecofusion_models.cli regate` writes into its staged
/// copy of a pack (`.{name}.regate/` beside it) once the new gates pass
/// export parity, before it moves them in; it is removed last. While it
/// exists the pack may mix old and new files, and [`ModelPack::load`]
/// refuses it (`models/ecofusion_models/regate.py`, `CHECKED_MARK`).
pub const REGATE_CHECKED_MARK: &str = "regate-checked.json";

/// The mark of an interrupted regate of the pack in `dir`, if there is one.
fn interrupted_regate(dir: &Path) -> Option<PathBuf> {
    let name = dir.file_name()?.to_string_lossy();
    let mark = dir.parent()?.join(format!(".{name}.regate")).join(REGATE_CHECKED_MARK);
    mark.is_file().then_some(mark)
}

/// A loaded, validated manifest and the folder it came from.
#[derive(Debug, Clone)]
pub struct ModelPack {
    dir: PathBuf,
    manifest: Manifest,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path, hint: &str) -> Result<T, PackError> {
    let text = std::fs::read_to_string(path).map_err(|source| PackError::Read {
        path: path.to_path_buf(),
        source,
        hint: hint.to_owned(),
    })?;
    serde_json::from_str(&text).map_err(|e| PackError::Parse {
        path: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })
}

impl ModelPack {
    /// Reads and validates `dir/manifest.json` (plus `energy-host.json` if
    /// present) and checks that every model file exists. Does not open the
    /// models: [`ModelPack::open`] does and checks them.
    #[tracing::instrument(name = "pack_load", skip_all, fields(dir = %dir.as_ref().display()))]
    pub fn load(dir: impl AsRef<Path>) -> Result<Self, PackError> {
        let dir = dir.as_ref().to_path_buf();
        if let Some(mark) = interrupted_regate(&dir) {
            return Err(PackError::InterruptedRegate { pack: dir, mark });
        }
        let mpath = dir.join(MANIFEST_FILE);
        let mut manifest: Manifest =
            read_json(&mpath, "; fix: build a pack (models/README) or point --pack at a folder with manifest.json")?;
        manifest.validate().map_err(|source| PackError::Invalid { path: mpath.clone(), source })?;
        let hpath = dir.join(HOST_PROFILE_FILE);
        if !manifest.energy.contains_key("host") && hpath.is_file() {
            let host: EnergyProfile = read_json(&hpath, "")?;
            manifest.energy.insert("host".into(), host);
            manifest.validate().map_err(|source| PackError::Invalid { path: hpath.clone(), source })?;
        }
        let pack = ModelPack { dir, manifest };
        for (what, file) in pack.model_files() {
            let path = pack.dir.join(file);
            if !path.is_file() {
                return Err(PackError::MissingFile { path, what, fix: pack.rebuild_hint() });
            }
        }
        tracing::info!(name = %pack.manifest.name, configurations = pack.manifest.configurations.len(), "pack loaded");
        Ok(pack)
    }

    /// Wraps an already parsed manifest (tests, tools); validates it.
    pub fn from_manifest(dir: impl Into<PathBuf>, manifest: Manifest) -> Result<Self, PackError> {
        let dir = dir.into();
        manifest.validate().map_err(|source| PackError::Invalid { path: dir.join(MANIFEST_FILE), source })?;
        Ok(ModelPack { dir, manifest })
    }

    fn rebuild_hint(&self) -> String {
        let c = self.manifest.provenance.command.trim();
        if c.is_empty() {
            "rebuild the model pack (see models/README)".into()
        } else {
            format!("rebuild the pack with `{c}`")
        }
    }

    /// Every model file with a description, stems first.
    pub fn model_files(&self) -> Vec<(String, &str)> {
        let m = &self.manifest;
        let mut v: Vec<(String, &str)> =
            m.stems.iter().map(|s| (format!("stem {:?}", s.kind), s.file.as_str())).collect();
        v.extend(m.branches.iter().map(|b| (format!("branch {}", b.branch), b.file.as_str())));
        v.push(("gate deep".into(), m.gates.deep.file.as_str()));
        v.push(("gate attention".into(), m.gates.attention.file.as_str()));
        v
    }

    /// The pack folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The energy profile `name`.
    pub fn energy_profile(&self, name: &str) -> Result<&EnergyProfile, PackError> {
        self.manifest.energy.get(name).ok_or_else(|| PackError::NoProfile {
            name: name.into(),
            available: self.manifest.energy.keys().cloned().collect::<Vec<_>>().join(", "),
        })
    }

    /// Opens every model on `rt` and checks each against the manifest; all
    /// mismatches of all files are reported together.
    #[tracing::instrument(name = "pack_open", skip_all, fields(dir = %self.dir.display()))]
    pub fn open(&self, rt: &Runtime) -> Result<PackSessions, PackError> {
        let m = &self.manifest;
        let mut mismatches = Vec::new();
        let mut stems = BTreeMap::new();
        for s in &m.stems {
            let sess = rt.session(&self.dir.join(&s.file))?;
            check_io(&s.file, &sess, std::slice::from_ref(&s.input), std::slice::from_ref(&s.output), &mut mismatches);
            stems.insert(s.kind, sess);
        }
        let mut branches = Vec::with_capacity(m.branches.len());
        for b in &m.branches {
            let sess = rt.session(&self.dir.join(&b.file))?;
            let inputs: Vec<TensorSpec> = b.inputs.iter().map(|i| i.tensor.clone()).collect();
            check_io(&b.file, &sess, &inputs, &b.outputs, &mut mismatches);
            branches.push(sess);
        }
        let mut gate = |spec: &ecofusion_types::manifest::GateModelSpec| -> Result<Session, PackError> {
            let sess = rt.session(&self.dir.join(&spec.file))?;
            let inputs: Vec<TensorSpec> = spec.inputs.iter().map(|i| i.tensor.clone()).collect();
            check_io(&spec.file, &sess, &inputs, std::slice::from_ref(&spec.output), &mut mismatches);
            Ok(sess)
        };
        let deep = gate(&m.gates.deep)?;
        let attention = gate(&m.gates.attention)?;
        for (name, spec) in [("deep", &m.gates.deep), ("attention", &m.gates.attention)] {
            let n = m.configurations.len() as i64;
            if spec.output.shape.last().is_some_and(|&d| d >= 0 && d != n) {
                mismatches.push(format!(
                    "{}: gate {name} output `{}` has {:?} entries per row in the manifest, Φ has {n}",
                    spec.file, spec.output.name, spec.output.shape
                ));
            }
        }
        if !mismatches.is_empty() {
            return Err(PackError::Mismatch { mismatches });
        }
        Ok(PackSessions { stems, branches, deep, attention })
    }
}

/// The opened models of a pack.
#[derive(Debug)]
pub struct PackSessions {
    /// Stem sessions by kind.
    pub stems: BTreeMap<StemKind, Session>,
    /// Branch sessions in [`Branch`] index order.
    pub branches: Vec<Session>,
    /// The deep gate.
    pub deep: Session,
    /// The attention gate.
    pub attention: Session,
}

impl PackSessions {
    /// The session of branch `b`.
    pub fn branch(&mut self, b: Branch) -> &mut Session {
        &mut self.branches[b.index()]
    }

    /// The session of the ONNX gate of `kind`; `None` for a gate without a
    /// model (the pair of [`ecofusion_types::manifest::GateSpecs::learned`]).
    pub fn learned_gate(&mut self, kind: GateKind) -> Option<&mut Session> {
        match kind {
            GateKind::Deep => Some(&mut self.deep),
            GateKind::Attention => Some(&mut self.attention),
            GateKind::Knowledge | GateKind::LossBased | GateKind::Fixed => None,
        }
    }
}

/// The manifest's element type as ONNX Runtime names it.
pub fn element_type(d: DType) -> TensorElementType {
    match d {
        DType::Uint8 => TensorElementType::Uint8,
        DType::Float32 => TensorElementType::Float32,
        DType::Int64 => TensorElementType::Int64,
    }
}

fn describe(ty: &ValueType) -> String {
    match ty {
        ValueType::Tensor { ty, shape, .. } => format!("{ty:?} {:?}", shape.iter().collect::<Vec<_>>()),
        other => format!("{other:?}"),
    }
}

/// Compares one side (inputs or outputs) of a model against the manifest.
fn check_side(file: &str, side: &str, actual: &[ort::value::Outlet], expected: &[TensorSpec], out: &mut Vec<String>) {
    if actual.len() != expected.len() {
        out.push(format!(
            "{file}: {} {side}s in the model ({}), {} in the manifest ({})",
            actual.len(),
            actual.iter().map(|o| o.name()).collect::<Vec<_>>().join(", "),
            expected.len(),
            expected.iter().map(|t| t.name.as_str()).collect::<Vec<_>>().join(", ")
        ));
    }
    for (i, (a, e)) in actual.iter().zip(expected).enumerate() {
        if a.name() != e.name {
            out.push(format!("{file}: {side} #{i} is named `{}` in the model, `{}` in the manifest", a.name(), e.name));
        }
        match a.dtype() {
            ValueType::Tensor { ty, shape, .. } => {
                if *ty != element_type(e.dtype) {
                    out.push(format!(
                        "{file}: {side} `{}` is {ty:?} in the model, {:?} in the manifest",
                        e.name, e.dtype
                    ));
                }
                let dims: Vec<i64> = shape.iter().copied().collect();
                let ok =
                    dims.len() == e.shape.len() && dims.iter().zip(&e.shape).all(|(&a, &m)| a < 0 || m < 0 || a == m);
                if !ok {
                    out.push(format!(
                        "{file}: {side} `{}` has shape {dims:?} in the model, {:?} in the manifest",
                        e.name, e.shape
                    ));
                }
            }
            other => out.push(format!("{file}: {side} `{}` is not a tensor ({})", e.name, describe(other))),
        }
    }
}

/// Checks a session's inputs and outputs against the manifest's specs,
/// appending one line per mismatch to `out`.
pub fn check_io(file: &str, s: &Session, inputs: &[TensorSpec], outputs: &[TensorSpec], out: &mut Vec<String>) {
    check_side(file, "input", s.inputs(), inputs, out);
    check_side(file, "output", s.outputs(), outputs, out);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-pack")
    }

    fn rt() -> &'static Runtime {
        crate::runtime::try_default().expect("ONNX Runtime (cargo xtask setup, or ORT_DYLIB_PATH)")
    }

    #[test]
    fn tiny_pack_loads_and_checks() {
        let p = ModelPack::load(tiny()).unwrap();
        assert_eq!(p.manifest().configurations.len(), 127);
        let s = p.open(rt()).unwrap();
        assert_eq!(s.branches.len(), 7);
        assert_eq!(s.stems.len(), 4);
        assert!(p.energy_profile("px2").is_ok());
        assert!(p.energy_profile("host").unwrap_err().to_string().contains("ecofusion profile"));
    }

    #[test]
    fn every_mismatch_is_reported_by_name() {
        let p = ModelPack::load(tiny()).unwrap();
        let mut m = p.manifest().clone();
        m.stems[0].input.shape[1] = 999; // camera height
        m.branches[4].inputs[1].tensor.name = "camera_rigth".into();
        m.branches[0].outputs[2].dtype = DType::Float32;
        m.gates.deep.inputs.pop();
        let bad = ModelPack::from_manifest(tiny(), m).unwrap();
        let e = bad.open(rt()).unwrap_err();
        let PackError::Mismatch { mismatches } = &e else { panic!("{e}") };
        let all = mismatches.join("\n");
        assert!(all.contains("stem_camera.onnx: input `image` has shape"), "{all}");
        assert!(
            all.contains("branch_camera_both.onnx: input #1 is named `camera_right` in the model, `camera_rigth`"),
            "{all}"
        );
        assert!(all.contains("branch_radar.onnx: output `labels` is Int64 in the model, Float32"), "{all}");
        assert!(all.contains("gate_deep.onnx: 5 inputs in the model"), "{all}");
        assert_eq!(mismatches.len(), 4, "{all}");
    }

    #[test]
    fn a_pack_mid_regate_is_refused_with_the_fix() {
        let root = ecofusion_testkit::ScratchDir::new("pack-regate");
        let (dir, stage) = (root.join("pack"), root.join(".pack.regate"));
        ecofusion_testkit::copy_tree(&tiny(), &dir);
        std::fs::create_dir_all(&stage).unwrap();
        // A staged copy that never passed its check does not matter.
        assert!(ModelPack::load(&dir).is_ok());
        std::fs::write(stage.join(REGATE_CHECKED_MARK), "{}").unwrap();
        let e = ModelPack::load(&dir).unwrap_err();
        assert!(matches!(e, PackError::InterruptedRegate { .. }), "{e}");
        assert!(
            e.to_string().contains("regate --finish --pack") && e.to_string().contains("regate-checked.json"),
            "{e}"
        );
    }

    #[test]
    fn missing_file_and_bad_json_name_the_path() {
        let dir = ecofusion_testkit::ScratchDir::new("pack-test");
        let text = std::fs::read_to_string(tiny().join(MANIFEST_FILE)).unwrap();
        std::fs::write(dir.join(MANIFEST_FILE), &text).unwrap();
        let e = ModelPack::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("stem_camera.onnx") && e.contains("missing") && e.contains("make_tiny_pack.py"), "{e}");
        std::fs::write(
            dir.join(MANIFEST_FILE),
            text.replacen("\"format_version\": 1", "\"format_version\": \"one\"", 1),
        )
        .unwrap();
        let e = ModelPack::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("manifest.json:2:") && e.contains("format_version") || e.contains("invalid type"), "{e}");
        let e = ModelPack::load("/nonexistent/pack").unwrap_err().to_string();
        assert!(e.contains("/nonexistent/pack/manifest.json") && e.contains("fix"), "{e}");
    }
}
