//! `cargo xtask <command>`: thin over the `xtask` library.

use clap::{Parser, Subcommand};
use ecofusion_types::SceneKind;
use std::path::PathBuf;
use std::process::ExitCode;
use xtask::Workspace;
use xtask::demo::DemoArgs;
use xtask::suite::TestArgs;
use xtask::train::{Profile, TrainArgs};

#[derive(Parser)]
#[command(name = "cargo xtask", about = "EcoFusion developer commands")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fetch the ONNX Runtime library into target/onnxruntime/ (and, with
    /// --python, create models/.venv).
    Setup {
        /// Also create or update the Python environment models/.venv.
        #[arg(long)]
        python: bool,
    },
    /// Every Rust test, every Python test and the training smoke run.
    Test {
        /// Skip the training smoke run.
        #[arg(long)]
        no_train: bool,
        /// Skip the steps before this one (setup always runs): "rust tests",
        /// "python tests", "training smoke" or "demo smoke".
        #[arg(long)]
        from: Option<String>,
        /// Run only this step (setup always runs), e.g. `--only "demo smoke" --no-build` in a loop.
        #[arg(long, conflicts_with = "from")]
        only: Option<String>,
        /// The demo smoke uses the release binaries as last built (repeated
        /// runs, e.g. `--from "demo smoke" --no-build`, while others edit the tree).
        #[arg(long)]
        no_build: bool,
    },
    /// Train a model pack with the Python CLI.
    Train {
        /// Smoke profile (default): minutes, proves the pipeline.
        #[arg(long, conflicts_with = "full")]
        smoke: bool,
        /// Full profile: the reference pack (default out models/pack).
        #[arg(long)]
        full: bool,
        /// Data folder (default target/data/<profile>).
        #[arg(long)]
        data: Option<PathBuf>,
        /// Output pack folder (default target/pack-smoke or models/pack).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Deadline (end-to-end p99 <= 100 ms per Table 2 baseline), idle CPU and memory checks on real processes.
    BenchCheck {
        /// Model pack (default models/pack, else target/pack-smoke).
        #[arg(long)]
        pack: Option<PathBuf>,
        /// Measured cycles per baseline.
        #[arg(long, default_value_t = 200)]
        cycles: u64,
        /// Only these baselines (labels, comma separated).
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
    },
    /// The system under faults on purpose (kill -9, SIGSTOP, floods, malformed
    /// frames, silent sensors) for minutes; accounts for every frame, checks
    /// recovery bounds and leaks, prints one JSON summary.
    Soak {
        /// Minutes to run.
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        /// Seed of the fault schedule (the same seed replays the same faults).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Use the release binaries as they are instead of building them.
        #[arg(long)]
        no_build: bool,
        /// Instead: the decoders' property tests with 100 000 cases each.
        #[arg(long)]
        fuzz: bool,
        /// Serve with `ecofusion serve` on this model pack (configuration
        /// camera_both+radar) instead of the scripted test service.
        #[arg(long)]
        pack: Option<PathBuf>,
    },
    /// A simulated drive through every scene kind, served live.
    Demo {
        /// Model pack to serve (default models/pack).
        #[arg(long)]
        pack: Option<PathBuf>,
        /// Scene kinds in drive order, comma separated (default all eight).
        #[arg(long, value_delimiter = ',')]
        scenes: Vec<SceneKind>,
        /// Seconds of drive per scene.
        #[arg(long, default_value_t = 4.0)]
        seconds: f64,
        /// Replay speed factor.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Simulator seed of the first scene.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Use the release binaries as they are instead of building them.
        #[arg(long)]
        no_build: bool,
        /// Skip `ecofusion eval` on the same sequences after the drive (and
        /// the comparison of its figures with the demo's).
        #[arg(long)]
        no_eval: bool,
        /// The service's gate: knowledge, deep or attention.
        #[arg(long, default_value = "knowledge")]
        gate: ecofusion_service::gate::GateKind,
        /// The service's λ_E (eval has rows for 0, 0.01, 0.05 and 0.1).
        #[arg(long, default_value_t = ecofusion_service::defaults::LAMBDA_E)]
        lambda_e: f64,
        /// Redraw the dashboard in place even when stdout is not a terminal
        /// (default: only on a terminal; otherwise one line per second).
        #[arg(long)]
        dashboard: bool,
        /// Do not record the drive (default: `ecofusion record` writes
        /// target/demo/drive.mcap, which Foxglove opens).
        #[arg(long)]
        no_record: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let ws = Workspace::locate();
    xtask::install_interrupt_handler();
    let result = match cli.command {
        Cmd::Setup { python } => xtask::setup::onnxruntime(&ws)
            .and_then(|_| if python { xtask::setup::python_env(&ws).map(|_| ()) } else { Ok(()) }),
        Cmd::Test { no_train, from, only, no_build } => {
            xtask::suite::test(&ws, &TestArgs { no_train, from, only, no_build })
        }
        Cmd::Train { smoke: _, full, data, out } => {
            let profile = if full { Profile::Full } else { Profile::Smoke };
            xtask::train::train(&ws, &TrainArgs { profile, data, out }).map(|_| ())
        }
        Cmd::BenchCheck { pack, cycles, only } => xtask::bench_check::bench_check(
            &ws,
            &xtask::bench_check::BenchCheckArgs { pack, cycles, only, ..Default::default() },
        ),
        Cmd::Soak { minutes, seed, no_build, fuzz, pack } => {
            if fuzz {
                xtask::soak::fuzz(&ws, 100_000)
            } else {
                xtask::soak::soak(&ws, &xtask::soak::SoakArgs { minutes, seed, build: !no_build, pack })
            }
        }
        Cmd::Demo { pack, scenes, seconds, speed, seed, no_build, no_eval, gate, lambda_e, dashboard, no_record } => {
            let mut args = DemoArgs {
                pack,
                seconds,
                speed,
                seed,
                build: !no_build,
                eval: !no_eval,
                gate,
                lambda_e,
                live_dashboard: dashboard.then_some(true),
                record: !no_record,
                ..DemoArgs::default()
            };
            if !scenes.is_empty() {
                args.scenes = scenes;
            }
            xtask::demo::demo(&ws, &args)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(xtask::Error::Interrupted) => {
            eprintln!("xtask: interrupted");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("xtask: error: {e}");
            ExitCode::FAILURE
        }
    }
}
