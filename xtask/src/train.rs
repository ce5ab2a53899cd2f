//! `cargo xtask train [--smoke|--full] [--data DIR] [--out DIR]`: the Python
//! training CLI (`python -m ecofusion_models.cli train`) in the project venv.

use crate::cmd;
use crate::{Result, Workspace, setup};
use std::path::PathBuf;
use std::process::Command;

/// The Python module of the training CLI.
pub const CLI_MODULE: &str = "ecofusion_models.cli";

/// Training profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// Minutes on a laptop: tiny data, few steps; proves the pipeline end to end.
    Smoke,
    /// The reference pack in `models/pack`.
    Full,
}

impl Profile {
    /// The CLI's `--profile` value.
    pub const fn name(self) -> &'static str {
        match self {
            Profile::Smoke => "smoke",
            Profile::Full => "full",
        }
    }
}

/// Options of `cargo xtask train`.
#[derive(Debug, Clone)]
pub struct TrainArgs {
    /// Which profile.
    pub profile: Profile,
    /// Data folder; default `target/data/<profile>`.
    pub data: Option<PathBuf>,
    /// Output pack folder; default `models/pack` (full) or `target/pack-smoke` (smoke).
    pub out: Option<PathBuf>,
}

impl TrainArgs {
    /// The data folder this run uses.
    ///
    /// ```
    /// use xtask::train::{Profile, TrainArgs};
    /// let ws = xtask::Workspace::at("/r");
    /// let a = TrainArgs { profile: Profile::Smoke, data: None, out: None };
    /// assert_eq!(a.data_dir(&ws), std::path::Path::new("/r/target/data/smoke"));
    /// assert_eq!(a.out_dir(&ws), std::path::Path::new("/r/target/pack-smoke"));
    /// let f = TrainArgs { profile: Profile::Full, data: None, out: None };
    /// assert_eq!(f.out_dir(&ws), std::path::Path::new("/r/models/pack"));
    /// ```
    pub fn data_dir(&self, ws: &Workspace) -> PathBuf {
        self.data.clone().unwrap_or_else(|| ws.target().join("data").join(self.profile.name()))
    }
    /// The pack folder this run writes.
    pub fn out_dir(&self, ws: &Workspace) -> PathBuf {
        self.out.clone().unwrap_or_else(|| match self.profile {
            Profile::Smoke => ws.target().join("pack-smoke"),
            Profile::Full => ws.pack(),
        })
    }
}

/// The environment variable the training CLI (and its tests) run the
/// simulator from; without it they `cargo run --release` it themselves.
pub const SIM_ENV: &str = "ECOFUSION_SIM";

/// Builds the release `ecofusion-sim` and returns its path, for [`SIM_ENV`]:
/// the build then happens here, as a step of its own, not inside a timed
/// Python run.
pub fn build_simulator(ws: &Workspace) -> Result<PathBuf> {
    cmd::run(
        "build simulator",
        cmd::cargo().current_dir(ws.root()).args([
            "build",
            "--release",
            "-p",
            "ecofusion-drivers",
            "--bin",
            "ecofusion-sim",
        ]),
    )?;
    let sim = ws.target().join("release").join("ecofusion-sim");
    if sim.is_file() {
        Ok(sim)
    } else {
        Err(crate::Error::Missing {
            what: "the `ecofusion-sim` binary".into(),
            path: sim,
            hint: "cargo build reported success but left no binary there".into(),
        })
    }
}

/// Whether `data` holds a RADIATE-layout sequence (a `meta.json` in it or
/// in a sub-folder), as the CLI looks for one before it generates data.
pub fn has_sequences(data: &std::path::Path) -> bool {
    data.join("meta.json").is_file()
        || std::fs::read_dir(data)
            .map(|rd| rd.filter_map(|e| e.ok()).any(|e| e.path().join("meta.json").is_file()))
            .unwrap_or(false)
}

/// Whether the venv can import the training CLI.
pub fn cli_available(ws: &Workspace) -> bool {
    let code = format!("import importlib.util, sys; sys.exit(0 if importlib.util.find_spec('{CLI_MODULE}') else 1)");
    ws.venv_python().is_file()
        && cmd::probe(Command::new(ws.venv_python()).current_dir(ws.root().join("models")).arg("-c").arg(code))
}

/// Sets up the venv and runs the training CLI; returns the pack folder.
pub fn train(ws: &Workspace, args: &TrainArgs) -> Result<PathBuf> {
    let step = match args.profile {
        Profile::Smoke => "train smoke",
        Profile::Full => "train full",
    };
    setup::onnxruntime(ws)?;
    let py = setup::python_env(ws)?;
    if !cli_available(ws) {
        return Err(crate::Error::Missing {
            what: format!("the training CLI `{CLI_MODULE}`"),
            path: ws.root().join("models").join("ecofusion_models").join("cli.py"),
            hint: "the Python package in models/ does not provide it yet".into(),
        });
    }
    let data = args.data_dir(ws);
    let out = args.out_dir(ws);
    let mut c = Command::new(py);
    if std::env::var_os(SIM_ENV).is_none() && !has_sequences(&data) {
        c.env(SIM_ENV, build_simulator(ws)?);
    }
    cmd::run(
        step,
        c.current_dir(ws.root())
            .env("ORT_DYLIB_PATH", ws.ort_lib())
            .args(["-m", CLI_MODULE, "train", "--profile", args.profile.name(), "--data"])
            .arg(&data)
            .arg("--out")
            .arg(&out),
    )?;
    cmd::say(step, format_args!("pack written to {}", ws.rel(&out)));
    Ok(out)
}
