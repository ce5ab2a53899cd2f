//! Test-only service: the real `ecofusion_service::serve` loop with a
//! scripted pipeline that uses the frames of the sensors it is told to want
//! and detects nothing. Prints the loop's report as JSON on exit (SIGINT).
//! `--reads` names sensors it also uses without wanting them, as a learned
//! gate reads the stems of sensors its chosen configuration does not need.
//!
//! `ecofusion-test-service [--want all|s1,s2,..|none] [--reads all|s1,s2,..|none] [--hold-ms N] [--probe-ms N] [--lease-ms N] [--max-cycles N]`

use ecofusion_client::Transport;
use ecofusion_service::pipeline::{CycleInput, CycleOutput, Pipeline};
use ecofusion_service::serve::{ServeConfig, serve};
use ecofusion_types::{Sensor, SensorSet};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

struct Scripted {
    want: SensorSet,
    reads: SensorSet,
}

impl Pipeline for Scripted {
    type Error = std::convert::Infallible;
    fn process(&mut self, input: &CycleInput<'_>) -> Result<CycleOutput, Self::Error> {
        let used = input.available().intersection(self.want.union(self.reads));
        Ok(CycleOutput { sensors_used: used, sensors_wanted: self.want, gate: 4, ..Default::default() })
    }
}

fn parse_set(s: &str) -> Result<SensorSet, String> {
    match s {
        "all" => Ok(SensorSet::ALL),
        "none" => Ok(SensorSet::EMPTY),
        _ => s.split(',').map(|x| x.parse::<Sensor>().map_err(|e| e.to_string())).collect(),
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let mut cfg = ServeConfig::new(Transport::from_env(None));
    let mut want = SensorSet::ALL;
    let mut reads = SensorSet::EMPTY;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let v = args.get(i + 1).cloned().unwrap_or_default();
        let ms = || v.parse::<u64>().map(Duration::from_millis).map_err(|e| format!("{}: {e}", args[i]));
        let r: Result<(), String> = match args[i].as_str() {
            "--want" => parse_set(&v).map(|s| want = s),
            "--reads" => parse_set(&v).map(|s| reads = s),
            "--hold-ms" => ms().map(|d| cfg.advisory.hold = d),
            "--probe-ms" => ms().map(|d| cfg.advisory.probe_period = d),
            "--lease-ms" => ms().map(|d| {
                cfg.advisory.lease = d;
                cfg.advisory.renew_before = d / 2;
            }),
            "--cleanup-ms" => ms().map(|d| cfg.cleanup_every = d),
            "--counters" => {
                cfg.counters = Some(v.clone().into());
                Ok(())
            }
            "--max-cycles" => v.parse().map(|n| cfg.max_cycles = Some(n)).map_err(|e| format!("--max-cycles: {e}")),
            other => Err(format!("unknown argument {other}")),
        };
        if let Err(e) = r {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
        i += 2;
    }
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed)).expect("ctrlc");
    match serve(&cfg, &mut Scripted { want, reads }, &stop) {
        Ok(report) => {
            println!("{}", report.to_json());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
