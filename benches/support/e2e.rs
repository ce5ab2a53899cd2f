//! End-to-end measurements on a real system: the `ecofusion` service and
//! four `ecofusion-driver` replay processes (RADIATE rates: cameras 15 Hz,
//! lidar 10 Hz, radar 4 Hz) publishing through iceoryx2 shared memory, and a
//! consumer in this process timing every `DetectionFrame` it receives.
//!
//! Each measurement runs in its own isolated system (namespace, iceoryx2
//! prefix and root from `ecofusion_tests::System`) and checks that nothing is
//! left in `/dev/shm` afterwards.
//!
//! Per received frame the consumer records, on the shared `CLOCK_MONOTONIC`:
//!
//! * **end to end** = receive time − cycle start (the moment the service took
//!   its input frames: `publish_time_ns − latency_ms`). This is what the
//!   100 ms deadline governs: input taken, every stage, publish, transport to
//!   the consumer.
//! * **capture to detection** = receive time − capture time of the newest
//!   frame the cycle used. It adds the sampling wait between a frame's
//!   capture and the next 10 Hz cycle, bounded by the cycle period (and, as
//!   frames are reused while fresh, by the sensor period plus the freshness
//!   slack) whatever the service's speed. It is reported, not bounded: for a
//!   configuration on the 4 Hz radar alone the newest frame used is up to
//!   one radar period (250 ms) old at cycle start, so no service speed could
//!   hold it under 100 ms, and for the others it depends on the phase between
//!   the drivers' clocks and the service's. The deadline the service owns,
//!   and the one a code change can break, is the end-to-end figure above.
//! * the service's own `latency_ms` and `deadline_met`.
//!
//! [`measure_idle`] reads the service's CPU time from `/proc/<pid>/stat`
//! with no driver running; [`measure_memory`] reads `VmRSS` from
//! `/proc/<pid>/status` when the cycle counter passes two marks.

use ecofusion_client::{ClientError, DetectionSubscriber};
use ecofusion_service::serve::ServeSummary;
use ecofusion_tests::{System, binary};
use ecofusion_types::wire::NO_FRAME;
use ecofusion_types::{DetectionFrame, Sensor, monotonic_ns};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What can go wrong in a measurement.
#[derive(Debug, thiserror::Error)]
pub enum E2eError {
    /// The consumer's iceoryx2 ports failed.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The system did not deliver what was expected in time.
    #[error("{what}\n--- process logs (tails) ---\n{logs}")]
    Stalled {
        /// What was waited for.
        what: String,
        /// The children's stderr tails.
        logs: String,
    },
    /// A `/proc` file did not have the expected layout.
    #[error("/proc/{pid}/{file}: {why}")]
    Proc {
        /// The process.
        pid: u32,
        /// `stat` or `status`.
        file: &'static str,
        /// What was wrong.
        why: String,
    },
    /// A result could not be written as JSON.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// The simulator failed to write the replay sequence.
    #[error("ecofusion-sim failed writing {}: {status}", dir.display())]
    Sim {
        /// The sequence folder.
        dir: PathBuf,
        /// Its exit status.
        status: std::process::ExitStatus,
    },
}

/// The binaries a measurement starts.
#[derive(Debug, Clone)]
pub struct Binaries {
    /// `ecofusion`.
    pub service: PathBuf,
    /// `ecofusion-driver`.
    pub driver: PathBuf,
    /// `ecofusion-sim`.
    pub sim: PathBuf,
}

impl Binaries {
    /// The binaries in the running executable's folder, if all three are
    /// there (what `cargo xtask bench-check` builds before it runs
    /// `ecofusion-bench-e2e`); no cargo call, so no wait for the build lock.
    pub fn beside_exe() -> Option<Self> {
        let dir = std::env::current_exe().ok()?.parent()?.to_path_buf();
        let b = Binaries {
            service: dir.join("ecofusion"),
            driver: dir.join("ecofusion-driver"),
            sim: dir.join("ecofusion-sim"),
        };
        [&b.service, &b.driver, &b.sim].iter().all(|p| p.is_file()).then_some(b)
    }

    /// Builds (through cargo, with the profile of the running executable, so
    /// never stale) and locates the binaries. Panics if cargo fails, as the
    /// integration tests' helper does.
    pub fn build() -> Self {
        Binaries {
            service: binary("ecofusion-cli", "ecofusion"),
            driver: binary("ecofusion-drivers", "ecofusion-driver"),
            sim: binary("ecofusion-drivers", "ecofusion-sim"),
        }
    }
}

/// What `ecofusion-bench-e2e sequence` prints: where the replay sequence is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceLine {
    /// The sequence folder.
    pub sequence: PathBuf,
}

/// Writes the replay sequence (a simulated `city` drive, seed 11) into `dir`
/// unless it is already there; returns `dir`.
pub fn ensure_sequence(bins: &Binaries, dir: &Path, seconds: u32) -> Result<PathBuf, E2eError> {
    if dir.join("meta.json").is_file() {
        return Ok(dir.to_path_buf());
    }
    let status = std::process::Command::new(&bins.sim)
        .args(["generate", "--scene", "city", "--seed", "11", "--seconds"])
        .arg(seconds.to_string())
        .arg("--out")
        .arg(dir)
        .env("RUST_LOG", "warn")
        .status()
        .map_err(|source| E2eError::Io { path: bins.sim.clone(), source })?;
    if !status.success() {
        return Err(E2eError::Sim { dir: dir.to_path_buf(), status });
    }
    Ok(dir.to_path_buf())
}

/// One end-to-end latency run.
#[derive(Debug, Clone)]
pub struct LatencyRun {
    /// Short label (`late`, `radar`, ...), for reports.
    pub label: String,
    /// Pipeline flags of `ecofusion serve`, e.g. `["--configuration", "radar"]`
    /// or `["--gate", "attention", "--lambda-e", "0.01"]`.
    pub service_args: Vec<String>,
    /// Frames that ran branches to skip first (ONNX Runtime warm-up).
    pub warmup: u64,
    /// Frames that ran branches to measure.
    pub cycles: u64,
    /// Driver replay speed (1.0: RADIATE rates).
    pub speed: f64,
}

/// One received detection frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTiming {
    /// Service cycle.
    pub cycle: u64,
    /// Receive − cycle start, ms.
    pub end_to_end_ms: f64,
    /// Receive − capture of the newest frame used, ms.
    pub capture_ms: f64,
    /// The service's cycle-start-to-publish latency, ms.
    pub service_ms: f64,
    /// The service's deadline flag.
    pub deadline_met: bool,
    /// `BranchSet` bits of what ran.
    pub branch_mask: u32,
}

impl FrameTiming {
    /// The timing of `f`, received at `recv_ns`; `None` when the cycle ran
    /// no branch (no fresh frame yet) and so says nothing about latency.
    pub fn of(f: &DetectionFrame, recv_ns: u64) -> Option<Self> {
        let newest = f.capture_time_ns.iter().copied().filter(|&t| t != NO_FRAME).max()?;
        if f.branch_mask == 0 {
            return None;
        }
        let start_ns = f.publish_time_ns as f64 - f64::from(f.latency_ms) * 1e6;
        Some(FrameTiming {
            cycle: f.cycle,
            end_to_end_ms: (recv_ns as f64 - start_ns) / 1e6,
            capture_ms: recv_ns.saturating_sub(newest) as f64 / 1e6,
            service_ms: f64::from(f.latency_ms),
            deadline_met: f.deadline_met != 0,
            branch_mask: f.branch_mask,
        })
    }
}

/// Median, 99th percentile (nearest rank) and maximum.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Number of values.
    pub n: usize,
    /// Median.
    pub median: f64,
    /// 99th percentile, nearest rank.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

impl Stats {
    /// Stats of `v` (NaN-free); `None` when empty.
    ///
    /// ```
    /// let s = ecofusion_benches::e2e::Stats::of((1..=100).map(f64::from)).unwrap();
    /// assert_eq!((s.median, s.p99, s.max), (50.5, 99.0, 100.0));
    /// ```
    pub fn of(v: impl IntoIterator<Item = f64>) -> Option<Self> {
        let mut v: Vec<f64> = v.into_iter().collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
        let rank = ((0.99 * n as f64).ceil() as usize).clamp(1, n);
        Some(Stats { n, median, p99: v[rank - 1], max: v[n - 1] })
    }
}

/// What a latency run measured.
#[derive(Debug, Clone)]
pub struct LatencyReport {
    /// The run's label.
    pub label: String,
    /// The service flags.
    pub service_args: Vec<String>,
    /// Every measured frame.
    pub frames: Vec<FrameTiming>,
    /// Cycles whose number the consumer never saw (lost or failed cycles).
    pub missing_cycles: u64,
    /// The service's final report (its last stdout line), if it printed one.
    pub service_report: Option<ServeSummary>,
    /// Wall time of the measured part, s.
    pub seconds: f64,
}

impl LatencyReport {
    /// Stats of end-to-end latency.
    pub fn end_to_end(&self) -> Option<Stats> {
        Stats::of(self.frames.iter().map(|f| f.end_to_end_ms))
    }
    /// Stats of capture-to-detection latency.
    pub fn capture(&self) -> Option<Stats> {
        Stats::of(self.frames.iter().map(|f| f.capture_ms))
    }
    /// Stats of the service's own latency.
    pub fn service(&self) -> Option<Stats> {
        Stats::of(self.frames.iter().map(|f| f.service_ms))
    }
    /// Measured frames flagged late by the service.
    pub fn deadline_misses(&self) -> usize {
        self.frames.iter().filter(|f| !f.deadline_met).count()
    }

    /// What `ecofusion-bench-e2e latency` prints: the figures without the
    /// per-frame timings.
    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            label: self.label.clone(),
            service_args: self.service_args.clone(),
            frames: self.frames.len(),
            seconds: self.seconds,
            missing_cycles: self.missing_cycles,
            deadline_misses: self.deadline_misses(),
            end_to_end_ms: self.end_to_end(),
            capture_to_detection_ms: self.capture(),
            service_ms: self.service(),
            service_report: self.service_report.clone(),
        }
    }
}

/// One latency run as `ecofusion-bench-e2e latency` prints it and `cargo
/// xtask bench-check` reads it back (`None`: no frame measured).
///
/// ```
/// use ecofusion_benches::e2e::{LatencySummary, Stats};
/// let s = LatencySummary {
///     label: "late".into(), service_args: vec![], frames: 2, seconds: 1.0, missing_cycles: 0,
///     deadline_misses: 0, end_to_end_ms: Stats::of([40.0, 60.0]), capture_to_detection_ms: None,
///     service_ms: None, service_report: None,
/// };
/// let back: LatencySummary = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
/// assert_eq!(back, s);
/// assert_eq!(back.end_to_end_ms.unwrap().median, 50.0);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    /// The run's label.
    pub label: String,
    /// The service flags.
    pub service_args: Vec<String>,
    /// Frames measured.
    pub frames: usize,
    /// Wall time of the measured part, s.
    pub seconds: f64,
    /// Cycles whose number the consumer never saw.
    pub missing_cycles: u64,
    /// Measured frames the service flagged late.
    pub deadline_misses: usize,
    /// End-to-end latency, ms.
    pub end_to_end_ms: Option<Stats>,
    /// Capture-to-detection latency, ms.
    pub capture_to_detection_ms: Option<Stats>,
    /// The service's own latency, ms.
    pub service_ms: Option<Stats>,
    /// The service's final report.
    pub service_report: Option<ServeSummary>,
}

fn tag() -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    format!("b{}", N.fetch_add(1, Ordering::Relaxed))
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn spawn_service(sys: &mut System, bins: &Binaries, pack: &Path, extra: &[String]) -> u32 {
    let mut args = vec!["serve".to_owned(), "--pack".to_owned(), pack.display().to_string()];
    args.extend(extra.iter().cloned());
    sys.spawn("service", &bins.service, &strs(&args))
}

fn spawn_drivers(sys: &mut System, bins: &Binaries, seq: &Path, speed: f64) {
    for s in Sensor::ALL {
        let args = [
            "--sensor".to_owned(),
            s.name().to_owned(),
            "--sequence".to_owned(),
            seq.display().to_string(),
            "--loop".to_owned(),
            "--speed".to_owned(),
            speed.to_string(),
        ];
        sys.spawn(s.name(), &bins.driver, &strs(&args));
    }
}

/// Stops the drivers (if `drivers`) then the service; returns the service's report.
fn stop_all(mut sys: System, drivers: bool) -> Option<ServeSummary> {
    for s in Sensor::ALL.into_iter().filter(|_| drivers) {
        let _ = sys.stop(s.name());
    }
    let (_, out) = sys.stop("service");
    sys.finish();
    out.lines().rev().find_map(|l| serde_json::from_str::<ServeSummary>(l).ok())
}

/// Runs one latency measurement: service with `run.service_args`, four
/// drivers replaying `seq`, `run.warmup + run.cycles` frames that ran
/// branches received.
pub fn measure_latency(bins: &Binaries, pack: &Path, seq: &Path, run: &LatencyRun) -> Result<LatencyReport, E2eError> {
    let mut sys = System::new(&tag());
    spawn_service(&mut sys, bins, pack, &run.service_args);
    let node = sys.transport.node("bench-consumer")?;
    let det = DetectionSubscriber::new(&node, &sys.transport.names(), None)?;
    spawn_drivers(&mut sys, bins, seq, run.speed);
    let mut frames = Vec::with_capacity(run.cycles as usize);
    let mut seen = 0u64;
    let mut last_cycle: Option<u64> = None;
    let mut missing = 0u64;
    let mut started: Option<Instant> = None;
    let mut last_rx = Instant::now();
    // Model loading can take a while on a loaded machine.
    let mut patience = Duration::from_secs(60);
    while (frames.len() as u64) < run.cycles {
        let Some(f) = det.receive(Duration::from_millis(500))? else {
            if last_rx.elapsed() > patience {
                let what = format!("{}: no detection frame for {:?} ({} measured)", run.label, patience, frames.len());
                let logs = sys.logs();
                drop(sys);
                return Err(E2eError::Stalled { what, logs });
            }
            continue;
        };
        let recv = monotonic_ns();
        last_rx = Instant::now();
        patience = Duration::from_secs(10);
        let Some(t) = FrameTiming::of(&f, recv) else { continue };
        seen += 1;
        if seen <= run.warmup {
            last_cycle = Some(f.cycle);
            continue;
        }
        if started.is_none() {
            started = Some(Instant::now());
        }
        if let Some(l) = last_cycle {
            missing += f.cycle.saturating_sub(l + 1);
        }
        last_cycle = Some(f.cycle);
        frames.push(t);
    }
    let seconds = started.map(|s| s.elapsed().as_secs_f64()).unwrap_or(0.0);
    drop(det);
    drop(node);
    let service_report = stop_all(sys, true);
    Ok(LatencyReport {
        label: run.label.clone(),
        service_args: run.service_args.clone(),
        frames,
        missing_cycles: missing,
        service_report,
        seconds,
    })
}

/// CPU time (user + system) of `pid` in clock ticks, from `/proc/<pid>/stat`.
pub fn cpu_ticks(pid: u32) -> Result<u64, E2eError> {
    let path = format!("/proc/{pid}/stat");
    let s = std::fs::read_to_string(&path).map_err(|source| E2eError::Io { path: path.into(), source })?;
    // The command name (field 2) may hold spaces: fields count from after its ')'.
    let rest = s.rsplit_once(')').map(|(_, r)| r).ok_or_else(|| E2eError::Proc {
        pid,
        file: "stat",
        why: "no ')' after the command name".into(),
    })?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // rest starts at field 3 (state); utime is field 14, stime 15.
    let field = |i: usize| -> Result<u64, E2eError> {
        f.get(i - 3).and_then(|v| v.parse().ok()).ok_or_else(|| E2eError::Proc {
            pid,
            file: "stat",
            why: format!("field {i} missing or not a number"),
        })
    };
    Ok(field(14)? + field(15)?)
}

/// Resident set size of `pid` in KiB (`VmRSS` of `/proc/<pid>/status`).
pub fn rss_kib(pid: u32) -> Result<u64, E2eError> {
    let path = format!("/proc/{pid}/status");
    let s = std::fs::read_to_string(&path).map_err(|source| E2eError::Io { path: path.into(), source })?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| E2eError::Proc { pid, file: "status", why: "no VmRSS line".into() })
}

/// Clock ticks per second (`sysconf(_SC_CLK_TCK)`).
pub fn clock_ticks_per_s() -> f64 {
    // SAFETY: sysconf has no memory effects.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as f64 } else { 100.0 }
}

/// What the idle measurement found (`ecofusion-bench-e2e idle` prints it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IdleReport {
    /// Seconds measured.
    pub seconds: f64,
    /// CPU used over that time, as a fraction of one core.
    pub cpu_fraction: f64,
    /// Detection frames received meanwhile (the loop kept cycling).
    pub frames: u64,
    /// The service flags.
    pub service_args: Vec<String>,
}

/// The service alone (no driver, so no frame), after its loop is up and a
/// second has passed: CPU time over `seconds`.
pub fn measure_idle(
    bins: &Binaries,
    pack: &Path,
    service_args: &[String],
    seconds: f64,
) -> Result<IdleReport, E2eError> {
    let mut sys = System::new(&tag());
    let pid = spawn_service(&mut sys, bins, pack, service_args);
    let node = sys.transport.node("bench-consumer")?;
    let det = DetectionSubscriber::new(&node, &sys.transport.names(), None)?;
    if det.receive(Duration::from_secs(60))?.is_none() {
        let logs = sys.logs();
        drop(sys);
        return Err(E2eError::Stalled { what: "idle: the service loop never published".into(), logs });
    }
    std::thread::sleep(Duration::from_secs(1));
    let t0 = Instant::now();
    let c0 = cpu_ticks(pid)?;
    let mut frames = 0u64;
    while t0.elapsed().as_secs_f64() < seconds {
        if det.receive(Duration::from_millis(200))?.is_some() {
            frames += 1;
        }
    }
    let c1 = cpu_ticks(pid)?;
    let secs = t0.elapsed().as_secs_f64();
    drop(det);
    drop(node);
    stop_all(sys, false);
    Ok(IdleReport {
        seconds: secs,
        cpu_fraction: (c1 - c0) as f64 / clock_ticks_per_s() / secs,
        frames,
        service_args: service_args.to_vec(),
    })
}

/// What the memory measurement found (`ecofusion-bench-e2e memory` prints
/// it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemoryReport {
    /// Cycle marks at which RSS was read.
    pub marks: Vec<u64>,
    /// RSS at each mark, KiB.
    pub rss_kib: Vec<u64>,
    /// Frames received that ran branches.
    pub frames_with_branches: u64,
    /// Wall time, s.
    pub seconds: f64,
    /// The service flags.
    pub service_args: Vec<String>,
    /// The service's final report.
    pub service_report: Option<ServeSummary>,
}

impl MemoryReport {
    /// Relative RSS growth from the first mark to the last.
    pub fn growth(&self) -> f64 {
        match (self.rss_kib.first(), self.rss_kib.last()) {
            (Some(&a), Some(&b)) if a > 0 => (b as f64 - a as f64) / a as f64,
            _ => f64::NAN,
        }
    }
}

/// Service (with `service_args`, typically a short `--cycle-ms` and a cheap
/// configuration so that many cycles run quickly) and four drivers; reads
/// the service's RSS when the published cycle number first reaches each of
/// `marks` (ascending).
pub fn measure_memory(
    bins: &Binaries,
    pack: &Path,
    seq: &Path,
    service_args: &[String],
    marks: &[u64],
) -> Result<MemoryReport, E2eError> {
    let mut sys = System::new(&tag());
    let pid = spawn_service(&mut sys, bins, pack, service_args);
    let node = sys.transport.node("bench-consumer")?;
    let det = DetectionSubscriber::new(&node, &sys.transport.names(), None)?;
    spawn_drivers(&mut sys, bins, seq, 1.0);
    let t0 = Instant::now();
    let mut rss = Vec::new();
    let mut with_branches = 0u64;
    let mut last_rx = Instant::now();
    let mut patience = Duration::from_secs(60);
    while rss.len() < marks.len() {
        let Some(f) = det.receive(Duration::from_millis(500))? else {
            if last_rx.elapsed() > patience {
                let what = format!("memory: no detection frame for {patience:?} (RSS read at {} marks)", rss.len());
                let logs = sys.logs();
                drop(sys);
                return Err(E2eError::Stalled { what, logs });
            }
            continue;
        };
        last_rx = Instant::now();
        patience = Duration::from_secs(10);
        with_branches += u64::from(f.branch_mask != 0);
        while rss.len() < marks.len() && f.cycle >= marks[rss.len()] {
            rss.push(rss_kib(pid)?);
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    drop(det);
    drop(node);
    let service_report = stop_all(sys, true);
    Ok(MemoryReport {
        marks: marks.to_vec(),
        rss_kib: rss,
        frames_with_branches: with_branches,
        seconds,
        service_args: service_args.to_vec(),
        service_report,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_nearest_rank() {
        let s = Stats::of([3.0, 1.0, 2.0]).unwrap();
        assert_eq!((s.n, s.median, s.p99, s.max), (3, 2.0, 3.0, 3.0));
        let s = Stats::of((1..=200).map(f64::from)).unwrap();
        assert_eq!(s.p99, 198.0);
        assert!(Stats::of(std::iter::empty()).is_none());
    }

    #[test]
    fn frame_timing_from_a_frame() {
        let mut f = DetectionFrame { publish_time_ns: 1_000_000_000, latency_ms: 40.0, ..Default::default() };
        // Nothing ran: no timing.
        assert!(FrameTiming::of(&f, 1_002_000_000).is_none());
        f.branch_mask = 1;
        assert!(FrameTiming::of(&f, 1_002_000_000).is_none(), "no frame used");
        f.capture_time_ns[Sensor::Radar.index()] = 900_000_000;
        f.capture_time_ns[Sensor::CameraRight.index()] = 950_000_000;
        let t = FrameTiming::of(&f, 1_002_000_000).unwrap();
        assert!((t.end_to_end_ms - 42.0).abs() < 1e-6, "{t:?}");
        assert!((t.capture_ms - 52.0).abs() < 1e-6, "{t:?}");
        assert!(!t.deadline_met);
    }

    #[test]
    fn proc_readers_on_this_process() {
        let me = std::process::id();
        assert!(rss_kib(me).unwrap() > 0);
        let spin = Instant::now();
        while spin.elapsed() < Duration::from_millis(50) {
            std::hint::black_box(0u64);
        }
        let _ = cpu_ticks(me).unwrap();
        assert!(matches!(rss_kib(u32::MAX), Err(E2eError::Io { .. })));
    }
}
