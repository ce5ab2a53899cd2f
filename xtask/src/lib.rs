//! `cargo xtask`: the project's developer commands, written in Rust so they
//! run wherever cargo runs.
//!
//! * [`setup`]: fetch the ONNX Runtime shared library (from the PyPI wheel,
//!   with pip) into `target/onnxruntime/`, and create the Python environment
//!   `models/.venv`.
//! * [`suite`]: every Rust test, every Python test and the training smoke run,
//!   as named steps with a pass/fail summary (`cargo xtask test`).
//! * [`train`]: wraps the Python training CLI.
//! * [`demo`]: a simulated drive through every scene kind, the service and
//!   one driver per sensor as separate processes, with a live dashboard of
//!   what the service publishes (running mAP against the simulator's ground
//!   truth included) and its figures compared with `ecofusion eval`'s.
//!
//! Every command prints what it runs (`xtask: [step] $ command`) and fails
//! with an [`Error`] naming the step and the command.

pub mod bench_check;
pub mod cmd;
pub mod demo;
pub mod setup;
pub mod soak;
pub mod suite;
pub mod train;

use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::sync::atomic::{AtomicBool, Ordering};

/// Everything that can make an xtask command fail.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A program could not be started at all (not installed, not executable).
    #[error("step `{step}`: could not start `{command}`: {source}")]
    Spawn {
        /// The step that ran it.
        step: String,
        /// The command line.
        command: String,
        /// Why it did not start.
        source: std::io::Error,
    },
    /// A program ran and failed.
    #[error("step `{step}` failed: `{command}` {status}{detail}")]
    Failed {
        /// The step that ran it.
        step: String,
        /// The command line.
        command: String,
        /// How it ended.
        status: ExitStatus,
        /// More about the failure (its stderr), or empty.
        detail: String,
    },
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Something a command needs is not there; `hint` says how to make it.
    #[error("{what} is missing ({}).\n  {hint}", path.display())]
    Missing {
        /// What is missing, in words.
        what: String,
        /// Where it was looked for.
        path: PathBuf,
        /// How to make it.
        hint: String,
    },
    /// The model pack's manifest does not parse or is inconsistent.
    #[error("{}: invalid model-pack manifest: {why}", path.display())]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong (serde's message carries line and column).
        why: String,
    },
    /// A supervised demo process misbehaved.
    #[error("demo: {0}")]
    Demo(String),
    /// A step needs more free disk than the filesystem has.
    #[error(
        "step `{step}` needs about {need_gib:.1} GiB free under {}, and {free_gib:.1} GiB are free.\n  {hint}",
        path.display()
    )]
    DiskSpace {
        /// The step.
        step: String,
        /// Where it writes.
        path: PathBuf,
        /// What it needs, GiB.
        need_gib: f64,
        /// What is free, GiB.
        free_gib: f64,
        /// What takes the room, and how to free it.
        hint: String,
    },
    /// `cargo xtask soak`: the soak found a fault.
    #[error("soak: {0}")]
    Soak(String),
    /// `cargo xtask bench-check`: a limit was exceeded or a run gave no figures.
    #[error("bench-check: {0}")]
    BenchCheck(String),
    /// Ctrl-C (or SIGTERM) arrived.
    #[error("interrupted")]
    Interrupted,
}

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Attaches the path to an I/O error.
pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.into();
    move |source| Error::Io { path, source }
}

/// Where the workspace and its build outputs are.
///
/// ```
/// let ws = xtask::Workspace::locate();
/// assert!(ws.root().join("Cargo.toml").is_file());
/// assert!(ws.ort_lib().ends_with("onnxruntime/libonnxruntime.so.1.31.1"));
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Workspace {
    root: PathBuf,
    target: PathBuf,
}

impl Workspace {
    /// The workspace this xtask was built from; the target folder honours
    /// `CARGO_TARGET_DIR` as cargo does.
    pub fn locate() -> Self {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap_or(Path::new(".")).to_path_buf();
        let target = match std::env::var_os("CARGO_TARGET_DIR") {
            Some(t) if !t.is_empty() => root.join(t),
            _ => root.join("target"),
        };
        Self { root, target }
    }

    /// A workspace rooted elsewhere (tests use temporary folders).
    pub fn at(root: impl Into<PathBuf>) -> Self {
        let root = root.into();
        let target = root.join("target");
        Self { root, target }
    }

    /// The workspace root (holds the root `Cargo.toml`).
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The cargo target folder.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Where `cargo xtask setup` puts the ONNX Runtime shared library; the
    /// value to give `ORT_DYLIB_PATH`.
    pub fn ort_lib(&self) -> PathBuf {
        self.target.join("onnxruntime").join(setup::ORT_LIB_NAME)
    }

    /// The Python environment of `models/`.
    pub fn venv(&self) -> PathBuf {
        self.root.join("models").join(".venv")
    }

    /// The environment's interpreter.
    pub fn venv_python(&self) -> PathBuf {
        self.venv().join("bin").join("python")
    }

    /// The model pack folder the demo serves.
    pub fn pack(&self) -> PathBuf {
        self.root.join("models").join("pack")
    }

    /// A path relative to the root, for messages (absolute if outside).
    pub fn rel<'a>(&self, p: &'a Path) -> std::borrow::Cow<'a, str> {
        match p.strip_prefix(&self.root) {
            Ok(r) => r.to_string_lossy().into_owned().into(),
            Err(_) => p.to_string_lossy(),
        }
    }
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C / SIGTERM handler (once per process; later calls are
/// no-ops). Afterwards [`interrupted`] reports whether one arrived; children
/// in the terminal's process group receive the signal themselves.
pub fn install_interrupt_handler() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if let Err(e) = ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst)) {
            eprintln!("xtask: warning: no Ctrl-C handler ({e}); Ctrl-C will end xtask at once");
        }
    });
}

/// Whether Ctrl-C or SIGTERM arrived since [`install_interrupt_handler`].
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}
