//! `ecofusion-bench-e2e`: one end-to-end measurement on a real system
//! (service, four replay drivers, a consumer), printed as one JSON line.
//! `cargo xtask bench-check` runs it per Table 2 baseline; thin over
//! `ecofusion_benches::e2e`.

use clap::{Parser, Subcommand};
use ecofusion_benches::baselines::BaselineFlags;
use ecofusion_benches::e2e::{self, Binaries, E2eError, LatencyRun, SequenceLine};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "ecofusion-bench-e2e", about = "End-to-end latency, idle CPU and memory of the EcoFusion service")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print the Table 2 baselines (label and `ecofusion serve` flags) as JSON.
    Baselines,
    /// Write the replay sequence (simulated city drive) unless present.
    Sequence {
        /// Sequence folder.
        #[arg(long)]
        out: PathBuf,
        /// Seconds of drive.
        #[arg(long, default_value_t = 6)]
        seconds: u32,
    },
    /// Capture-to-detection and end-to-end latency over a fixed number of cycles.
    Latency {
        /// Model pack.
        #[arg(long)]
        pack: PathBuf,
        /// Sequence the drivers replay (looped).
        #[arg(long)]
        sequence: PathBuf,
        /// Label of the run.
        #[arg(long)]
        label: String,
        /// Frames that ran branches to measure.
        #[arg(long, default_value_t = 200)]
        cycles: u64,
        /// Frames to skip first (warm-up).
        #[arg(long, default_value_t = 10)]
        warmup: u64,
        /// Replay speed.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// `ecofusion serve` pipeline flags, after `--`.
        #[arg(last = true)]
        service_args: Vec<String>,
    },
    /// CPU of the service with no frames, as a fraction of one core.
    Idle {
        /// Model pack.
        #[arg(long)]
        pack: PathBuf,
        /// Seconds measured.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// `ecofusion serve` flags, after `--`.
        #[arg(last = true)]
        service_args: Vec<String>,
    },
    /// Service RSS when the cycle counter reaches each mark.
    Memory {
        /// Model pack.
        #[arg(long)]
        pack: PathBuf,
        /// Sequence the drivers replay (looped).
        #[arg(long)]
        sequence: PathBuf,
        /// Cycle marks, ascending.
        #[arg(long, value_delimiter = ',', default_value = "1000,10000")]
        marks: Vec<u64>,
        /// `ecofusion serve` flags, after `--`.
        #[arg(last = true)]
        service_args: Vec<String>,
    },
}

/// `value` as one JSON line.
fn line<T: serde::Serialize>(value: &T) -> Result<String, E2eError> {
    serde_json::to_string(value).map_err(E2eError::Json)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Beside this executable when built together (the bench-check flow), else through cargo.
    let bins = Binaries::beside_exe().unwrap_or_else(Binaries::build);
    let out = match cli.command {
        Cmd::Baselines => {
            let rows: Vec<BaselineFlags> =
                ecofusion_benches::baselines::table2().iter().map(BaselineFlags::from).collect();
            line(&rows)
        }
        Cmd::Sequence { out, seconds } => {
            e2e::ensure_sequence(&bins, &out, seconds).and_then(|sequence| line(&SequenceLine { sequence }))
        }
        Cmd::Latency { pack, sequence, label, cycles, warmup, speed, service_args } => {
            let run = LatencyRun { label, service_args, warmup, cycles, speed };
            e2e::measure_latency(&bins, &pack, &sequence, &run).and_then(|r| line(&r.summary()))
        }
        Cmd::Idle { pack, seconds, service_args } => {
            e2e::measure_idle(&bins, &pack, &service_args, seconds).and_then(|r| line(&r))
        }
        Cmd::Memory { pack, sequence, marks, service_args } => {
            e2e::measure_memory(&bins, &pack, &sequence, &service_args, &marks).and_then(|r| line(&r))
        }
    };
    match out {
        Ok(j) => {
            println!("{j}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("ecofusion-bench-e2e: error: {e}");
            ExitCode::FAILURE
        }
    }
}
