//! `ecofusion`: the EcoFusion perception service (`serve`), a topic
//! monitor (`echo`) and an MCAP recorder (`record`). Thin: parses arguments
//! and calls the library.

use clap::{Args, Parser, Subcommand};
use ecofusion_client::Transport;
use ecofusion_service::advisory::AdvisoryConfig;
use ecofusion_service::defaults;
use ecofusion_service::echo::{EchoLimits, EchoTopic, echo};
use ecofusion_service::serve::ServeConfig;
use ecofusion_types::{Sensor, SensorSet};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(name = "ecofusion", version, about = "EcoFusion: energy-aware sensor fusion service")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the perception service: frames in, detections and advisory out.
    Serve(ServeArgs),
    /// Print each message of a topic as one JSON line.
    Echo(EchoArgs),
    /// Measure every stem and branch of a pack on this host; writes a `host` energy profile.
    Profile(ecofusion_service::ecofusion::cli::ProfileArgs),
    /// Evaluate a pack on a dataset: the paper's tables and figures (report.json, report.md, PNG/SVG).
    Eval(ecofusion_eval::EvalArgs),
    /// Render one cycle on one recorded frame as a PNG: camera with fused boxes, radar BEV with BEV boxes.
    Snapshot(ecofusion_eval::snapshot::SnapshotArgs),
    /// Record a running system to an MCAP file Foxglove opens (frames, boxes, decisions, advisory, status).
    Record(RecordArgs),
}

#[derive(Args, Debug)]
struct RecordArgs {
    /// The MCAP file to write.
    #[arg(long)]
    out: PathBuf,
    /// Namespace of the services (default: $ECOFUSION_NAMESPACE or `ecofusion`).
    #[arg(long)]
    namespace: Option<String>,
    /// Stop after this many seconds (default: on Ctrl-C / SIGTERM).
    #[arg(long)]
    seconds: Option<f64>,
    /// Comma-separated: camera_left, camera_right, radar, lidar, detections, trace, advisory, status
    /// (default: camera_right,radar,detections,trace,advisory,status).
    #[arg(long, value_delimiter = ',')]
    topics: Option<Vec<ecofusion_client::record::RecordTopic>>,
    /// Record every N-th camera and radar image.
    #[arg(long, default_value_t = 1)]
    image_every: u32,
    /// Image compression: jpeg (quality 80, small files) or png (lossless; about 8x the bytes per second in the README's measurement).
    #[arg(long, default_value = "jpeg")]
    image_format: ecofusion_client::record::foxglove::ImageFormat,
}

#[derive(Args, Debug)]
struct ServeArgs {
    /// Model pack directory (holds manifest.json and the ONNX files).
    #[arg(long, default_value = "models/pack")]
    pack: PathBuf,
    /// Namespace of the services (default: $ECOFUSION_NAMESPACE or `ecofusion`).
    #[arg(long)]
    namespace: Option<String>,
    /// Cycle period in milliseconds.
    #[arg(long, default_value_t = defaults::CYCLE_MS)]
    cycle_ms: u64,
    /// Deadline from cycle start to publish, milliseconds.
    #[arg(long, default_value_t = defaults::DEADLINE_MS)]
    deadline_ms: u64,
    /// Gate a sensor after it was not wanted for this long (ms).
    #[arg(long, default_value_t = defaults::HOLD_MS)]
    hold_ms: u64,
    /// Probe period (ms); 0 disables probes.
    #[arg(long, default_value_t = defaults::PROBE_MS)]
    probe_ms: u64,
    /// Probe duration (ms).
    #[arg(long, default_value_t = defaults::PROBE_DURATION_MS)]
    probe_duration_ms: u64,
    /// Advisory lease (ms).
    #[arg(long, default_value_t = defaults::LEASE_MS)]
    lease_ms: u64,
    /// Never gate sensors.
    #[arg(long)]
    no_gating: bool,
    /// Keep the frame and cycle counts in this file (memory-mapped; survives kill -9; read by `cargo xtask soak`).
    #[arg(long)]
    counters: Option<PathBuf>,
    #[command(flatten)]
    pipeline: ecofusion_service::ecofusion::cli::PipelineArgs,
}

#[derive(Args, Debug)]
struct EchoArgs {
    /// detections, trace, advisory, context, status or frames.
    topic: EchoTopic,
    /// Namespace of the services (default: $ECOFUSION_NAMESPACE or `ecofusion`).
    #[arg(long)]
    namespace: Option<String>,
    /// For status and frames: only this sensor (default: all).
    #[arg(long)]
    sensor: Option<Sensor>,
    /// Stop after this many messages.
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration_s: Option<f64>,
}

fn stop_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed)) {
        tracing::warn!("cannot install the Ctrl-C handler: {e}");
    }
    stop
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,ort=warn".into());
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}

fn serve_config(a: &ServeArgs) -> ServeConfig {
    let mut cfg = ServeConfig::new(Transport::from_env(a.namespace.as_deref()));
    cfg.cycle = Duration::from_millis(a.cycle_ms.max(1));
    cfg.deadline = Duration::from_millis(a.deadline_ms);
    cfg.advisory = AdvisoryConfig {
        hold: Duration::from_millis(a.hold_ms),
        probe_period: Duration::from_millis(a.probe_ms),
        probe_duration: Duration::from_millis(a.probe_duration_ms),
        lease: Duration::from_millis(a.lease_ms),
        renew_before: Duration::from_millis(a.lease_ms / 2),
        enabled: !a.no_gating,
    };
    cfg.counters = a.counters.clone();
    cfg
}

fn run_serve(a: ServeArgs) -> ExitCode {
    let manifest = a.pack.join("manifest.json");
    if !manifest.is_file() {
        eprintln!(
            "error: no model pack at {}: {} does not exist.\n  Build one with `cargo xtask train`, or pass --pack DIR pointing at a pack.",
            a.pack.display(),
            manifest.display()
        );
        return ExitCode::from(2);
    }
    let cfg = serve_config(&a);
    let mut pipeline = match a.pipeline.build(&a.pack) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(3);
        }
    };
    let stop = stop_flag();
    finish(ecofusion_service::serve::serve(&cfg, &mut pipeline, &stop), |report| report.to_json().to_string())
}

/// Prints what a subcommand produced on stdout and exits 0, or its error on
/// stderr and exits 1.
fn finish<T, E: std::fmt::Display>(result: Result<T, E>, show: impl FnOnce(T) -> String) -> ExitCode {
    match result {
        Ok(v) => {
            println!("{}", show(v));
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run_profile(a: ecofusion_service::ecofusion::cli::ProfileArgs) -> ExitCode {
    finish(ecofusion_service::ecofusion::cli::run_profile(&a), |path| path.display().to_string())
}

fn run_eval(a: ecofusion_eval::EvalArgs) -> ExitCode {
    match ecofusion_eval::run(&a) {
        Ok(r) => {
            println!("{}", a.out.join("report.md").display());
            if !(r.bar.map_met && r.bar.energy_met && r.bar.gating_met) {
                eprintln!("note: the issue's bar is not met in full (see the report's verdict)");
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run_echo(a: EchoArgs) -> ExitCode {
    let stop = stop_flag();
    let transport = Transport::from_env(a.namespace.as_deref());
    let sensors = a.sensor.map(|s| SensorSet::EMPTY.with(s)).unwrap_or(SensorSet::ALL);
    let limits = EchoLimits { count: a.count, duration: a.duration_s.map(Duration::from_secs_f64) };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    match echo(&transport, a.topic, sensors, &mut out, &stop, limits) {
        Ok(_) => ExitCode::SUCCESS,
        Err(ecofusion_service::echo::EchoError::Io(e)) if e.kind() == std::io::ErrorKind::BrokenPipe => {
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run_record(a: RecordArgs) -> ExitCode {
    use ecofusion_client::record::{RecordConfig, record};
    let stop = stop_flag();
    let mut cfg = RecordConfig::new(&a.out);
    if let Some(t) = a.topics {
        cfg.topics = t;
    }
    cfg.duration = a.seconds.filter(|s| s.is_finite() && *s >= 0.0).map(Duration::from_secs_f64);
    cfg.image_every = a.image_every;
    cfg.image_format = a.image_format;
    finish(record(&Transport::from_env(a.namespace.as_deref()), &cfg, &stop), |report| report.to_json().to_string())
}

fn run_snapshot(a: ecofusion_eval::snapshot::SnapshotArgs) -> ExitCode {
    use ecofusion_eval::snapshot::{SnapshotError, run};
    match run(&a) {
        Ok(summary) => {
            println!("{}", summary.to_json());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            let usage =
                matches!(e, SnapshotError::Data { .. } | SnapshotError::Frame { .. } | SnapshotError::NoPack { .. });
            ExitCode::from(if usage { 2 } else { 1 })
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_tracing();
    match cli.command {
        Command::Serve(a) => run_serve(a),
        Command::Echo(a) => run_echo(a),
        Command::Profile(a) => run_profile(a),
        Command::Eval(a) => run_eval(a),
        Command::Snapshot(a) => run_snapshot(a),
        Command::Record(a) => run_record(a),
    }
}
