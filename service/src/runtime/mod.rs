//! ONNX Runtime for the service: finding the shared library, the one
//! process-wide environment (a global intra-op thread pool sized to the cores,
//! spinning off) and sessions on the chosen execution provider.
//!
//! The library is looked up in this order (docs/design.md §2, issue 5):
//! 1. `ORT_DYLIB_PATH` (a file);
//! 2. `ECOFUSION_ORT_CACHE` (a file, or a folder holding [`LIBRARY_NAME`]);
//! 3. the cache `cargo xtask setup` fills, `target/onnxruntime/` + [`LIBRARY_NAME`],
//!    searched above the running executable and above this crate's source;
//! 4. the system: `LD_LIBRARY_PATH` folders, `/usr/local/lib`, `/usr/lib`,
//!    `/usr/lib/x86_64-linux-gnu`, as `libonnxruntime.so` or `libonnxruntime.so.1`.
//!
//! If none exists, [`RuntimeError::LibraryNotFound`] lists every path tried
//! and the fix (`cargo xtask setup`).
//!
//! ```
//! use ecofusion_service::runtime::ExecutionProvider;
//! assert_eq!("cuda".parse::<ExecutionProvider>().unwrap(), ExecutionProvider::Cuda);
//! assert!("metal".parse::<ExecutionProvider>().is_err());
//! ```

use ort::ep::ExecutionProvider as _;
use ort::session::Session;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// File name of the ONNX Runtime library the project pins (the PyPI wheel's).
pub const LIBRARY_NAME: &str = "libonnxruntime.so.1.31.1";

/// Which ONNX Runtime execution provider sessions ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ExecutionProvider {
    /// The default CPU provider.
    #[default]
    Cpu,
    /// NVIDIA CUDA; falls back to CPU (logged) when it cannot load.
    Cuda,
    /// NVIDIA TensorRT (with CUDA behind it); falls back to CPU (logged).
    TensorRt,
}

impl ExecutionProvider {
    /// The CLI name.
    pub const fn name(self) -> &'static str {
        match self {
            ExecutionProvider::Cpu => "cpu",
            ExecutionProvider::Cuda => "cuda",
            ExecutionProvider::TensorRt => "tensorrt",
        }
    }
}

impl std::str::FromStr for ExecutionProvider {
    type Err = ecofusion_types::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "cpu" => Ok(ExecutionProvider::Cpu),
            "cuda" => Ok(ExecutionProvider::Cuda),
            "tensorrt" => Ok(ExecutionProvider::TensorRt),
            _ => Err(ecofusion_types::UnknownName {
                kind: "execution provider",
                name: s.to_owned(),
                expected: "cpu, cuda, tensorrt".into(),
            }),
        }
    }
}

impl std::fmt::Display for ExecutionProvider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How the process-wide runtime is set up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RuntimeConfig {
    /// Requested execution provider.
    pub execution_provider: ExecutionProvider,
    /// Intra-op threads of the global pool; `None` sizes it to the cores.
    pub intra_threads: Option<usize>,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self { execution_provider: ExecutionProvider::Cpu, intra_threads: None }
    }
}

/// What can go wrong setting up ONNX Runtime or opening a model.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// No library file exists at any candidate path.
    #[error(
        "ONNX Runtime library not found; tried:\n  {}\nfix: run `cargo xtask setup` (fills target/onnxruntime/), or set ORT_DYLIB_PATH to {LIBRARY_NAME}",
        tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join("\n  ")
    )]
    LibraryNotFound {
        /// Every path tried, in order.
        tried: Vec<PathBuf>,
    },
    /// The library exists but did not load (wrong version, not a library...).
    #[error("ONNX Runtime library {path} did not load: {message}")]
    Load {
        /// The file.
        path: PathBuf,
        /// The loader's message.
        message: String,
    },
    /// An earlier attempt in this process failed; ort allows one environment per process.
    #[error("ONNX Runtime setup failed earlier in this process: {0}")]
    Earlier(String),
    /// The runtime was already set up with another configuration.
    #[error("ONNX Runtime already set up with {existing:?}, requested {requested:?} (one environment per process)")]
    Reconfigured {
        /// The configuration in force.
        existing: RuntimeConfig,
        /// The one asked for.
        requested: RuntimeConfig,
    },
    /// ONNX Runtime reported an error.
    #[error("ONNX Runtime: {0}")]
    Ort(String),
    /// A model file failed to open.
    #[error("model {path}: {message}")]
    Model {
        /// The file.
        path: PathBuf,
        /// ONNX Runtime's message.
        message: String,
    },
}

impl From<ort::Error> for RuntimeError {
    fn from(e: ort::Error) -> Self {
        RuntimeError::Ort(e.to_string())
    }
}

/// The process-wide ONNX Runtime: its environment, the library it came from
/// and the execution provider sessions actually get.
#[derive(Debug)]
pub struct Runtime {
    env: ort::environment::Environment,
    library: PathBuf,
    config: RuntimeConfig,
    effective: ExecutionProvider,
}

static RUNTIME: OnceLock<Result<Runtime, String>> = OnceLock::new();

/// Every path the lookup tries, in order, whether or not it exists
/// (environment variables read now).
pub fn candidate_paths() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        out.push(PathBuf::from(p));
    }
    if let Some(p) = std::env::var_os("ECOFUSION_ORT_CACHE").filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        if p.is_dir() {
            out.push(p.join(LIBRARY_NAME));
        } else {
            out.push(p);
        }
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().skip(1).map(Path::to_path_buf));
    }
    roots.extend(Path::new(env!("CARGO_MANIFEST_DIR")).ancestors().map(Path::to_path_buf));
    for r in roots {
        // An ancestor that is itself `target/` holds `onnxruntime/`; otherwise look for `target/onnxruntime/`.
        let c = if r.file_name().is_some_and(|n| n == "target") {
            r.join("onnxruntime").join(LIBRARY_NAME)
        } else {
            r.join("target").join("onnxruntime").join(LIBRARY_NAME)
        };
        if !out.contains(&c) {
            out.push(c);
        }
    }
    let mut sys_dirs: Vec<PathBuf> = std::env::var_os("LD_LIBRARY_PATH")
        .map(|v| std::env::split_paths(&v).filter(|p| !p.as_os_str().is_empty()).collect())
        .unwrap_or_default();
    sys_dirs.extend(["/usr/local/lib", "/usr/lib", "/usr/lib/x86_64-linux-gnu"].map(PathBuf::from));
    for d in sys_dirs {
        for name in ["libonnxruntime.so", "libonnxruntime.so.1", LIBRARY_NAME] {
            out.push(d.join(name));
        }
    }
    out
}

/// The first candidate that exists, or the typed error listing them all.
pub fn locate_library() -> Result<PathBuf, RuntimeError> {
    let tried = candidate_paths();
    match tried.iter().find(|p| p.is_file()) {
        Some(p) => Ok(p.clone()),
        None => Err(RuntimeError::LibraryNotFound { tried }),
    }
}

fn cores() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

impl Runtime {
    /// The process-wide runtime, set up on first call with `config`. Later
    /// calls return the same runtime; asking for a different configuration
    /// is an error (ort allows one environment per process).
    pub fn get_or_init(config: RuntimeConfig) -> Result<&'static Runtime, RuntimeError> {
        let r = RUNTIME.get_or_init(|| Runtime::init(config).map_err(|e| e.to_string()));
        match r {
            Ok(rt) if rt.config == config => Ok(rt),
            Ok(rt) => Err(RuntimeError::Reconfigured { existing: rt.config, requested: config }),
            Err(e) => Err(RuntimeError::Earlier(e.clone())),
        }
    }

    /// The runtime if some caller already set it up.
    pub fn get() -> Option<&'static Runtime> {
        RUNTIME.get().and_then(|r| r.as_ref().ok())
    }

    #[tracing::instrument(name = "ort_init", skip_all, fields(ep = %config.execution_provider))]
    fn init(config: RuntimeConfig) -> Result<Runtime, RuntimeError> {
        let library = locate_library()?;
        // `init_from` must come before any other ort call; no `ort::Error` may exist before it.
        let builder = ort::init_from(&library)
            .map_err(|e| RuntimeError::Load { path: library.clone(), message: e.to_string() })?;
        let threads = config.intra_threads.unwrap_or_else(cores).max(1);
        let pool = ort::environment::GlobalThreadPoolOptions::default()
            .with_intra_threads(threads)?
            .with_inter_threads(1)?
            .with_spin_control(false)?;
        let env = builder.with_name("ecofusion").with_telemetry(false).with_global_thread_pool(pool).build()?;
        let effective = match config.execution_provider {
            ExecutionProvider::Cpu => ExecutionProvider::Cpu,
            ExecutionProvider::Cuda => {
                if ort::ep::CUDA::is_available().unwrap_or(false) {
                    ExecutionProvider::Cuda
                } else {
                    tracing::warn!(library = %library.display(), "CUDA execution provider is not in this ONNX Runtime build; falling back to CPU");
                    ExecutionProvider::Cpu
                }
            }
            ExecutionProvider::TensorRt => {
                if ort::ep::TensorRT::is_available().unwrap_or(false) {
                    ExecutionProvider::TensorRt
                } else {
                    tracing::warn!(library = %library.display(), "TensorRT execution provider is not in this ONNX Runtime build; falling back to CPU");
                    ExecutionProvider::Cpu
                }
            }
        };
        tracing::info!(library = %library.display(), threads, requested = %config.execution_provider, effective = %effective, "ONNX Runtime ready (global pool, spinning off)");
        Ok(Runtime { env, library, config, effective })
    }

    /// The library file loaded.
    pub fn library(&self) -> &Path {
        &self.library
    }

    /// The configuration asked for.
    pub fn config(&self) -> RuntimeConfig {
        self.config
    }

    /// The execution provider sessions get after any fallback.
    pub fn effective_provider(&self) -> ExecutionProvider {
        self.effective
    }

    /// Opens `path` as a session on the global pool and the effective
    /// provider. A GPU provider that fails to register for this model falls
    /// back to CPU with a warning naming the model.
    pub fn session(&self, path: &Path) -> Result<Session, RuntimeError> {
        let model_err =
            |e: &dyn std::fmt::Display| RuntimeError::Model { path: path.to_path_buf(), message: e.to_string() };
        if !path.is_file() {
            return Err(RuntimeError::Model { path: path.to_path_buf(), message: "file not found".into() });
        }
        let builder = Session::builder(&self.env)
            .map_err(|e| model_err(&e))?
            .with_log_level(ort::logging::LogLevel::Warning)
            .map_err(|e| model_err(&e))?;
        let builder = match self.effective {
            ExecutionProvider::Cpu => builder,
            ExecutionProvider::Cuda => {
                match builder.with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()]) {
                    Ok(b) => b,
                    Err(e) => {
                        tracing::warn!(model = %path.display(), error = %e, "CUDA did not register; falling back to CPU");
                        e.recover()
                    }
                }
            }
            ExecutionProvider::TensorRt => {
                match builder.with_execution_providers([
                    ort::ep::TensorRT::default().build().error_on_failure(),
                    ort::ep::CUDA::default().build(),
                ]) {
                    Ok(b) => b,
                    Err(e) => {
                        tracing::warn!(model = %path.display(), error = %e, "TensorRT did not register; falling back to CPU");
                        e.recover()
                    }
                }
            }
        };
        let mut builder = builder;
        builder.commit_from_file(path).map_err(|e| model_err(&e))
    }
}

/// The runtime with the default configuration (CPU, threads = cores), for
/// tests and tools.
pub fn try_default() -> Result<&'static Runtime, RuntimeError> {
    Runtime::get_or_init(RuntimeConfig::default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_include_the_xtask_cache() {
        let c = candidate_paths();
        let cache =
            Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().join("target/onnxruntime").join(LIBRARY_NAME);
        assert!(c.contains(&cache), "{cache:?} not in {c:?}");
        assert!(c.iter().any(|p| p.ends_with("libonnxruntime.so")));
    }

    #[test]
    fn not_found_lists_paths_and_fix() {
        let e = RuntimeError::LibraryNotFound { tried: vec![PathBuf::from("/a/b.so"), PathBuf::from("/c/d.so")] };
        let s = e.to_string();
        assert!(s.contains("/a/b.so") && s.contains("/c/d.so") && s.contains("cargo xtask setup"), "{s}");
    }

    #[test]
    fn provider_names_round_trip() {
        for p in [ExecutionProvider::Cpu, ExecutionProvider::Cuda, ExecutionProvider::TensorRt] {
            assert_eq!(p.name().parse::<ExecutionProvider>().unwrap(), p);
        }
    }
}
