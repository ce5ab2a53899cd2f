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
    cmd::run(
        step,
        Command::new(py)
            .current_dir(ws.root())
            .env("ORT_DYLIB_PATH", ws.ort_lib())
            .args(["-m", CLI_MODULE, "train", "--profile", args.profile.name(), "--data"])
            .arg(&data)
            .arg("--out")
            .arg(&out),
    )?;
    cmd::say(step, format_args!("pack written to {}", ws.rel(&out)));
    Ok(out)
}
