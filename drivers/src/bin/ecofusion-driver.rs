//! `ecofusion-driver`: replays one sensor of a RADIATE-layout sequence into
//! shared memory at its recorded rate, honouring the clock-gating advisory,
//! or (`--context`) publishes the sequence's scene kind. Thin: parses
//! arguments and calls `ecofusion_drivers::replay`.

use clap::Parser;
use ecofusion_client::Transport;
use ecofusion_drivers::replay::{
    ContextConfig, DriverReport, ReplayConfig, mute_on_sigusr1, publish_context, replay_sensor_muted,
};
use ecofusion_types::Sensor;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "ecofusion-driver",
    version,
    about = "Replay a RADIATE-format sequence as a sensor driver",
    after_help = "SIGUSR1 mutes the sensor (its frames are lost, the driver lives on) and a second SIGUSR1 unmutes it: the soak's silent-sensor fault."
)]
struct Cli {
    /// Sensor to replay: camera_left, camera_right, lidar, radar.
    #[arg(long, required_unless_present = "context", conflicts_with = "context")]
    sensor: Option<Sensor>,
    /// Publish the sequence's scene kind (meta.json) as the driving context instead.
    #[arg(long)]
    context: bool,
    /// The sequence folder.
    #[arg(long)]
    sequence: PathBuf,
    /// Playback speed (1.0 = recorded rate).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Namespace of the services (default: $ECOFUSION_NAMESPACE or `ecofusion`).
    #[arg(long)]
    namespace: Option<String>,
    /// Start again after the last frame.
    #[arg(long = "loop")]
    looping: bool,
    /// Stop after this many frame periods (or context messages).
    #[arg(long)]
    max_periods: Option<u64>,
    /// Keep the frame counts in this file (memory-mapped; survives kill -9; read by `cargo xtask soak`).
    #[arg(long)]
    counters: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed)) {
        tracing::warn!("cannot install the Ctrl-C handler: {e}");
    }
    let transport = Transport::from_env(cli.namespace.as_deref());
    let result = match cli.sensor {
        Some(sensor) => replay_sensor_muted(
            &ReplayConfig {
                sensor,
                sequence: cli.sequence,
                speed: cli.speed,
                looping: cli.looping,
                max_periods: cli.max_periods,
                transport,
                counters: cli.counters,
            },
            &stop,
            mute_on_sigusr1(),
        )
        .map(|replay| println!("{}", serde_json::to_string(&DriverReport { sensor, replay }).unwrap_or_default())),
        None => publish_context(
            &ContextConfig {
                sequence: cli.sequence,
                period: Duration::from_secs(1),
                max_messages: cli.max_periods,
                transport,
            },
            &stop,
        )
        .map(|n| println!("{}", serde_json::json!({"context_messages": n}))),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
