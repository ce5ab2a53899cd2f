//! `cargo xtask soak`: the system under faults on purpose, for minutes.
//!
//! The service loop (`ecofusion-test-service`: the real `serve` loop, ingest,
//! advisory and publishing, with a scripted pipeline that wants the cameras
//! and the radar, so the lidar is clock-gated), four replay drivers looping a
//! simulated sequence, the context driver and a consumer (`ecofusion echo
//! detections`) run as processes while the soak injects one fault at a time
//! from a seeded schedule ([`faults::schedule`]): `kill -9` of a driver, the
//! service or the consumer with a restart after a delay, SIGSTOP/SIGCONT of a
//! driver or the service, a driver flooding at ten times its rate, a burst of
//! malformed frames, a sensor going silent. It measures each fault's recovery
//! against its bound ([`Bounds`]), then accounts for every frame from the
//! processes' own counter files (typed [`DriverCounters`] and
//! [`ServiceCounters`], memory-mapped so they survive `kill -9`), checks that
//! nothing leaks (processes, `/dev/shm`, the service's RSS and descriptors),
//! and prints one JSON summary ([`Summary`]).

pub mod faults;

use crate::demo::supervisor::{ChildId, Supervisor};
use crate::{Error, Result, Workspace, cmd};
use ecofusion_client::{
    DetectionSubscriber, FramePublisher, Ipc, StatusSubscriber, Transport, channels, read_counters,
};
use ecofusion_service::echo::line::DetectionLine;
use ecofusion_types::counters::{DriverCounters, ServiceCounters};
use ecofusion_types::{FrameHeader, Sensor, SensorGeometry, SensorStatus, monotonic_ns};
use faults::{Fault, FaultKind};
use iceoryx2::node::Node;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const MS: u64 = 1_000_000;

/// Settings of a soak.
#[derive(Debug, Clone)]
pub struct SoakArgs {
    /// Length of the run, faults and the quiet end together.
    pub minutes: f64,
    /// Seed of the fault schedule.
    pub seed: u64,
    /// Build the release binaries first.
    pub build: bool,
    /// Serve with `ecofusion serve` on this model pack (the real pipeline,
    /// fixed to [`PACK_CONFIGURATION`]) instead of `ecofusion-test-service`.
    pub pack: Option<PathBuf>,
}

/// The configuration `ecofusion serve` runs under `--pack`: it uses the
/// sensors of [`WANTED`], so the lidar is gated as with the test service.
pub const PACK_CONFIGURATION: &str = "camera_both+radar";

/// The recovery bounds, in milliseconds. The bounds plus a stated
/// margin for a loaded 2-core machine (other builds, CI).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Bounds {
    /// The advisory lease the service runs with.
    pub lease_ms: u64,
    /// Added to every bound below for scheduling on a loaded machine.
    pub margin_ms: u64,
    /// Added instead where the measure includes starting a process (exec,
    /// linking, iceoryx2 set-up): measured up to 2.4 s for the service with
    /// the machine at load average 12.
    pub restart_margin_ms: u64,
    /// After a service restart, detections resume within this.
    pub detections_resume_ms: u64,
    /// A stopped service that continues publishes again within this.
    pub service_continue_ms: u64,
    /// A restarted or continued driver's first frame is used within one
    /// cycle of its capture (plus the margin).
    pub frame_used_ms: u64,
    /// A driver whose frames the service does not want (lidar, gated) is
    /// heard again (status) within this of its restart.
    pub driver_up_ms: u64,
    /// A restarted consumer prints again within this.
    pub consumer_ms: u64,
    /// While a sensor is silent, flooded or sends garbage, detections never
    /// pause longer than this.
    pub serving_gap_ms: u64,
}

impl Default for Bounds {
    fn default() -> Self {
        Self {
            lease_ms: ecofusion_service::defaults::LEASE_MS,
            margin_ms: 300,
            restart_margin_ms: 1500,
            detections_resume_ms: 2000,
            service_continue_ms: 500,
            frame_used_ms: 100,
            driver_up_ms: 2000,
            consumer_ms: 2000,
            serving_gap_ms: 500,
        }
    }
}

/// The sensors the soak's service wants (used every cycle); the lidar is not
/// wanted, so the advisory gates it between probes.
const WANTED: [Sensor; 3] = [Sensor::CameraLeft, Sensor::CameraRight, Sensor::Radar];

/// Worst and median of one kind of recovery.
#[derive(Debug, Clone, Serialize)]
pub struct RecoveryStats {
    /// How many were measured.
    pub count: usize,
    /// Worst, milliseconds.
    pub worst_ms: f64,
    /// Median, milliseconds.
    pub median_ms: f64,
    /// The bound, milliseconds (margin included).
    pub bound_ms: f64,
    /// How many broke it (a recovery never seen counts as broken).
    pub broken: usize,
}

/// Every frame of one sensor, by fate.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FrameFates {
    /// Sent by the drivers and the fault injector, reaching a subscriber.
    pub sent_delivered: u64,
    /// Sent while nobody subscribed (no service up).
    pub sent_no_service: u64,
    /// Used by a cycle.
    pub used: u64,
    /// Replaced by a newer frame before a cycle used it.
    pub superseded: u64,
    /// Released unused when too old (gated or unwanted sensor).
    pub expired: u64,
    /// Held unused when the service stopped or was killed.
    pub held_at_stop: u64,
    /// Dropped, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// Overwritten in the service's queue (gaps in a publisher's sequence).
    pub overflowed: u64,
    /// Delivered but never taken out by a service that was then killed
    /// (its queue) or whose publisher was killed before the service read it;
    /// bounded per kill.
    pub in_queue_at_kill: i64,
    /// The most `in_queue_at_kill` may be from the kills that happened.
    pub in_queue_bound: i64,
    /// Frames that fit no fate (must be 0).
    pub lost: i64,
}

/// What a soak did: the JSON it prints.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Seed of the schedule.
    pub seed: u64,
    /// Seconds run.
    pub seconds: f64,
    /// Faults injected, by kind.
    pub faults: BTreeMap<&'static str, usize>,
    /// Faults in all.
    pub faults_total: usize,
    /// Recovery per fault kind (and per extra measure).
    pub recovery: BTreeMap<String, RecoveryStats>,
    /// The bounds.
    pub bounds: Bounds,
    /// Frames by fate, per sensor.
    pub frames: BTreeMap<&'static str, FrameFates>,
    /// What served: `ecofusion-test-service` or `ecofusion serve --pack <dir> --configuration ...`.
    pub service: String,
    /// Cycles run, published, missed (pipeline errors) over every service life.
    pub cycles: BTreeMap<&'static str, u64>,
    /// Detection frames whose cycle number did not increase within one service life.
    pub cycles_backwards: u64,
    /// Service RSS (kB) after the first minute and at the end.
    pub rss_kb: [u64; 2],
    /// Service open descriptors after the first minute and at the end.
    pub fds: [u64; 2],
    /// Processes of the system left at the end.
    pub processes_left: usize,
    /// Files of the system left in /dev/shm at the end.
    pub shm_left: Vec<String>,
    /// Why the soak failed; empty when it passed.
    pub failures: Vec<String>,
}

struct Bins {
    service: PathBuf,
    driver: PathBuf,
    ecofusion: PathBuf,
    sim: PathBuf,
}

fn build(ws: &Workspace, build: bool) -> Result<Bins> {
    if build {
        cmd::run(
            "soak build",
            cmd::cargo().current_dir(ws.root()).args([
                "build",
                "--release",
                "-p",
                "ecofusion-cli",
                "-p",
                "ecofusion-drivers",
                "-p",
                "ecofusion-tests",
                "--bins",
            ]),
        )?;
    }
    let dir = ws.target().join("release");
    let find = |n: &str| {
        let p = dir.join(n);
        if p.is_file() {
            Ok(p)
        } else {
            Err(Error::Missing {
                what: format!("the `{n}` binary"),
                path: p,
                hint: "run the soak without --no-build".into(),
            })
        }
    };
    Ok(Bins {
        service: find("ecofusion-test-service")?,
        driver: find("ecofusion-driver")?,
        ecofusion: find("ecofusion")?,
        sim: find("ecofusion-sim")?,
    })
}

/// One process of the system and its counter files, one per life.
struct Role {
    id: Option<ChildId>,
    lives: Vec<PathBuf>,
}

struct Soak {
    /// `Some`: serve with `ecofusion serve` on this pack.
    pack: Option<PathBuf>,
    sup: Supervisor,
    transport: Transport,
    dir: PathBuf,
    bins: Bins,
    seq: PathBuf,
    bounds: Bounds,
    service: Role,
    drivers: [Role; 4],
    consumer: Role,
    context: Role,
    monitor: Monitor,
    recoveries: BTreeMap<String, Vec<(f64, f64)>>,
    service_kills: u64,
    driver_kills: [u64; 4],
    injected: [DriverCounters; 4],
    injected_drops: [BTreeMap<&'static str, u64>; 4],
    spawned_pids: Vec<u32>,
    service_started: Instant,
    service_starts: Vec<Instant>,
    consumer_lives: Vec<(Instant, Option<Instant>)>,
    failures: Vec<String>,
}

/// What the soak's own subscriber sees.
struct Monitor {
    node: Node<Ipc>,
    detections: DetectionSubscriber,
    status: Vec<(Sensor, StatusSubscriber)>,
    /// Recent detections: (publish time, capture time per sensor).
    dets: std::collections::VecDeque<(u64, [u64; 4])>,
    /// Publish time of the last detection.
    last_det_ns: u64,
    max_gap_ns: u64,
    /// Recent status: (sensor, status).
    stats: std::collections::VecDeque<(Sensor, SensorStatus)>,
    last_cycle: Option<u64>,
    backwards: u64,
    seen: u64,
}

impl Monitor {
    fn new(t: &Transport) -> Result<Self> {
        let e = |e: ecofusion_client::ClientError| Error::Soak(format!("soak monitor: {e}"));
        let node = t.node("soak-monitor").map_err(e)?;
        let names = t.names();
        let detections = DetectionSubscriber::new(&node, &names, None).map_err(e)?;
        let status = Sensor::ALL
            .into_iter()
            .map(|s| StatusSubscriber::new(&node, &names, Some(s)).map(|x| (s, x)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(e)?;
        Ok(Self {
            node,
            detections,
            status,
            dets: Default::default(),
            last_det_ns: 0,
            max_gap_ns: 0,
            stats: Default::default(),
            last_cycle: None,
            backwards: 0,
            seen: 0,
        })
    }

    fn pump(&mut self) {
        while let Ok(Some(d)) = self.detections.try_receive() {
            // The service's own publish times: a pause of the soak itself
            // (a slow loan under load) is not a pause of the service.
            // Only between consecutive cycles: a detection this subscriber
            // missed (its queue overflowed while the soak was busy) is no pause.
            let t = d.publish_time_ns;
            if self.last_det_ns != 0 && self.last_cycle.is_some_and(|c| d.cycle == c + 1) {
                self.max_gap_ns = self.max_gap_ns.max(t.saturating_sub(self.last_det_ns));
            }
            self.last_det_ns = t;
            self.seen += 1;
            if let Some(c) = self.last_cycle
                && d.cycle <= c
            {
                self.backwards += 1;
            }
            self.last_cycle = Some(d.cycle);
            self.dets.push_back((d.publish_time_ns, d.capture_time_ns));
            if self.dets.len() > 400 {
                self.dets.pop_front();
            }
        }
        for (s, sub) in &self.status {
            while let Ok(Some(st)) = sub.try_receive() {
                self.stats.push_back((*s, st));
                if self.stats.len() > 800 {
                    self.stats.pop_front();
                }
            }
        }
    }

    /// A new service life starts: cycle numbers start again.
    fn new_service_life(&mut self) {
        self.pump();
        self.last_cycle = None;
    }

    /// Starts measuring the longest pause between detections (by their
    /// publish times) from the last one published before now.
    fn reset_gap(&mut self) {
        self.pump();
        self.max_gap_ns = 0;
    }

    fn first_detection_after(&self, t: u64) -> Option<u64> {
        self.dets.iter().find(|(p, _)| *p > t).map(|(p, _)| *p)
    }

    /// The first detection that used a frame of `s` captured at or after `t`:
    /// (publish time, capture time).
    fn first_use_after(&self, s: Sensor, t: u64) -> Option<(u64, u64)> {
        self.dets.iter().find(|(_, c)| c[s.index()] != u64::MAX && c[s.index()] >= t).map(|(p, c)| (*p, c[s.index()]))
    }

    fn first_status_after(&self, s: Sensor, t: u64, measuring: Option<bool>) -> Option<u64> {
        self.stats
            .iter()
            .find(|(x, st)| *x == s && st.time_ns > t && measuring.is_none_or(|m| (st.measuring != 0) == m))
            .map(|(_, st)| st.time_ns)
    }

    fn measuring_now(&self, s: Sensor) -> Option<bool> {
        self.stats.iter().rev().find(|(x, _)| *x == s).map(|(_, st)| st.measuring != 0)
    }
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: plain syscall on a child of ours that has not been reaped.
    unsafe { libc::kill(pid as libc::pid_t, sig) };
}

fn proc_field(pid: u32, field: &str) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix(field).map(|r| r.trim().trim_end_matches(" kB").trim().parse().unwrap_or(0)))
        .unwrap_or(0)
}

fn fd_count(pid: u32) -> u64 {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map(|d| d.count() as u64).unwrap_or(0)
}

impl Soak {
    fn cmd(&self, bin: &Path) -> Command {
        let mut c = Command::new(bin);
        for (k, v) in self.transport.child_env() {
            c.env(k, v);
        }
        c.env("RUST_LOG", "warn");
        c
    }

    fn log(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.log"))
    }

    fn counters_path(&self, name: &str, life: usize) -> PathBuf {
        self.dir.join("counters").join(format!("{name}-{life}.cnt"))
    }

    fn start_service(&mut self) -> Result<()> {
        let life = self.service.lives.len();
        let path = self.counters_path("service", life);
        let lease = self.bounds.lease_ms.to_string();
        let mut c = match &self.pack {
            Some(pack) => {
                let mut c = self.cmd(&self.bins.ecofusion.clone());
                c.arg("serve").arg("--pack").arg(pack).args(["--configuration", PACK_CONFIGURATION]);
                c
            }
            None => {
                let mut c = self.cmd(&self.bins.service.clone());
                c.args(["--want", "camera_left,camera_right,radar"]);
                c
            }
        };
        c.args(["--lease-ms", &lease, "--counters"]).arg(&path);
        self.monitor.new_service_life();
        let id = self.sup.spawn_logged("service", c, &self.log("service"))?;
        self.spawned_pids.push(self.sup.pid(id));
        self.service.id = Some(id);
        self.service.lives.push(path);
        self.service_started = Instant::now();
        self.service_starts.push(self.service_started);
        Ok(())
    }

    fn start_driver(&mut self, s: Sensor, speed: f64) -> Result<()> {
        self.cleanup_dead();
        let i = s.index();
        let life = self.drivers[i].lives.len();
        let path = self.counters_path(s.name(), life);
        let mut c = self.cmd(&self.bins.driver.clone());
        c.args(["--sensor", s.name(), "--loop", "--speed", &speed.to_string(), "--sequence"])
            .arg(&self.seq)
            .arg("--counters")
            .arg(&path);
        let id = self.sup.spawn_logged(s.name(), c, &self.log(s.name()))?;
        self.spawned_pids.push(self.sup.pid(id));
        self.drivers[i].id = Some(id);
        self.drivers[i].lives.push(path);
        Ok(())
    }

    fn start_consumer(&mut self) -> Result<()> {
        let mut c = self.cmd(&self.bins.ecofusion.clone());
        c.args(["echo", "detections"]);
        let life = self.consumer.lives.len();
        let out = self.dir.join(format!("consumer-{life}.jsonl"));
        let f = std::fs::File::create(&out).map_err(crate::io_err(&out))?;
        let log = self.log("consumer");
        let err = std::fs::File::options().create(true).append(true).open(&log).map_err(crate::io_err(&log))?;
        c.stdout(f).stderr(err);
        // spawn_logged would send stdout to the log; this keeps the JSON lines apart.
        let id = self.sup.spawn_with_output("consumer", c)?;
        self.spawned_pids.push(self.sup.pid(id));
        self.consumer.id = Some(id);
        self.consumer.lives.push(out);
        self.consumer_lives.push((Instant::now(), None));
        Ok(())
    }

    fn start_context(&mut self) -> Result<()> {
        let mut c = self.cmd(&self.bins.driver.clone());
        c.args(["--context", "--sequence"]).arg(&self.seq);
        let id = self.sup.spawn_logged("context", c, &self.log("context"))?;
        self.spawned_pids.push(self.sup.pid(id));
        self.context.id = Some(id);
        Ok(())
    }

    /// Removes what killed nodes left (the service does this too, but not
    /// while it is down), so a restarted process finds its publisher slot.
    fn cleanup_dead(&self) {
        self.monitor.node.try_cleanup_dead_nodes();
    }

    fn kill9(&mut self, id: ChildId) {
        signal(self.sup.pid(id), libc::SIGKILL);
        let _ = self.sup.wait_timeout(id, Duration::from_secs(5));
    }

    /// Pumps the monitor for `d` (or until interrupted).
    fn wait(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end && !crate::interrupted() {
            self.monitor.pump();
            std::thread::sleep(Duration::from_millis(5));
        }
        self.monitor.pump();
    }

    /// Pumps until `f` gives a value or `timeout` passes.
    fn wait_for<T>(&mut self, timeout: Duration, mut f: impl FnMut(&Monitor) -> Option<T>) -> Option<T> {
        let end = Instant::now() + timeout;
        loop {
            self.monitor.pump();
            if let Some(v) = f(&self.monitor) {
                return Some(v);
            }
            if Instant::now() >= end || crate::interrupted() {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Records one recovery against `bound_ms` plus `margin_ms`.
    fn record(&mut self, what: &str, ms: Option<f64>, bound_ms: u64, margin_ms: u64) {
        let bound = (bound_ms + margin_ms) as f64;
        let v = ms.unwrap_or(f64::INFINITY);
        self.recoveries.entry(what.to_owned()).or_default().push((v, bound));
    }

    /// How long after `t` a frame of `s` captured after `t` was used (publish
    /// minus capture), or, for the unwanted lidar, when its driver was heard.
    fn driver_back(&mut self, kind: FaultKind, s: Sensor, t: u64) {
        let b = self.bounds;
        if WANTED.contains(&s) {
            let r = self.wait_for(Duration::from_secs(6), |m| m.first_use_after(s, t));
            self.record(
                kind.name(),
                r.map(|(p, c)| (p.saturating_sub(c)) as f64 / MS as f64),
                b.frame_used_ms,
                b.margin_ms,
            );
            self.record(
                "driver_back_to_frame_used",
                r.map(|(p, _)| (p.saturating_sub(t)) as f64 / MS as f64),
                b.driver_up_ms,
                b.restart_margin_ms,
            );
        } else {
            let r = self.wait_for(Duration::from_secs(6), |m| m.first_status_after(s, t, None));
            let what = format!("{}_unwanted_sensor_heard", kind.name());
            self.record(
                &what,
                r.map(|x| (x.saturating_sub(t)) as f64 / MS as f64),
                b.driver_up_ms,
                b.restart_margin_ms,
            );
        }
    }

    fn serving_gap(&mut self, what: &str) {
        self.monitor.pump();
        let gap = self.monitor.max_gap_ns as f64 / MS as f64;
        let b = self.bounds.serving_gap_ms;
        self.record(what, Some(gap), b, self.bounds.margin_ms);
    }

    fn inject(&mut self, f: Fault) -> Result<()> {
        let b = self.bounds;
        let i = f.sensor.index();
        match f.kind {
            FaultKind::KillDriver => {
                let id = self.drivers[i].id.take().ok_or_else(|| Error::Soak("driver not running".into()))?;
                self.kill9(id);
                self.cleanup_dead();
                self.driver_kills[i] += 1;
                self.wait(f.hold);
                let t = monotonic_ns();
                self.start_driver(f.sensor, 1.0)?;
                self.driver_back(f.kind, f.sensor, t);
            }
            FaultKind::KillService => {
                let gated: Vec<Sensor> =
                    Sensor::ALL.into_iter().filter(|s| self.monitor.measuring_now(*s) == Some(false)).collect();
                let id = self.service.id.take().ok_or_else(|| Error::Soak("service not running".into()))?;
                let t0 = monotonic_ns();
                self.kill9(id);
                // At once, so drivers stop counting frames to the dead subscriber as delivered.
                self.cleanup_dead();
                self.service_kills += 1;
                self.wait(f.hold);
                // Gated drivers measure again once the lease runs out (whether or not the service is back).
                for s in gated {
                    let r = self.wait_for(Duration::from_secs(5), |m| m.first_status_after(s, t0, Some(true)));
                    let bound = b.lease_ms + s.period_ns() / MS;
                    self.record(
                        "gated_driver_measures_after_service_kill",
                        r.map(|x| (x - t0) as f64 / MS as f64),
                        bound,
                        b.margin_ms,
                    );
                }
                self.cleanup_dead();
                let t1 = monotonic_ns();
                self.start_service()?;
                let r = self.wait_for(Duration::from_secs(6), |m| m.first_detection_after(t1));
                self.record(
                    f.kind.name(),
                    r.map(|x| (x - t1) as f64 / MS as f64),
                    b.detections_resume_ms,
                    b.restart_margin_ms,
                );
            }
            FaultKind::KillConsumer => {
                let id = self.consumer.id.take().ok_or_else(|| Error::Soak("consumer not running".into()))?;
                self.kill9(id);
                if let Some(l) = self.consumer_lives.last_mut() {
                    l.1 = Some(Instant::now());
                }
                self.wait(f.hold);
                let t = Instant::now();
                self.start_consumer()?;
                let out = self.consumer.lives.last().cloned().unwrap_or_default();
                let r = self.wait_for(Duration::from_secs(6), |_| {
                    std::fs::read_to_string(&out).ok().filter(|s| s.contains('\n')).map(|_| t.elapsed())
                });
                self.record(f.kind.name(), r.map(|d| d.as_secs_f64() * 1e3), b.consumer_ms, b.restart_margin_ms);
            }
            FaultKind::StopDriver | FaultKind::Silent => {
                let id = self.drivers[i].id.ok_or_else(|| Error::Soak("driver not running".into()))?;
                let pid = self.sup.pid(id);
                self.monitor.reset_gap();
                // Stopped: the whole process freezes (no frames, no status). Silent: the
                // driver lives on (schedule, advisories, status) but its frames are lost.
                let (off, on) = if f.kind == FaultKind::Silent {
                    (libc::SIGUSR1, libc::SIGUSR1)
                } else {
                    (libc::SIGSTOP, libc::SIGCONT)
                };
                signal(pid, off);
                self.wait(f.hold);
                let t = monotonic_ns();
                signal(pid, on);
                if f.kind == FaultKind::Silent {
                    self.serving_gap("serving_while_a_sensor_is_silent");
                }
                self.driver_back(f.kind, f.sensor, t);
                if self.sup.exited(id).is_some() {
                    self.failures.push(format!("{} did not survive {}", f.sensor, f.kind.name()));
                }
            }
            FaultKind::StopService => {
                let id = self.service.id.ok_or_else(|| Error::Soak("service not running".into()))?;
                let pid = self.sup.pid(id);
                signal(pid, libc::SIGSTOP);
                self.wait(f.hold);
                let t = monotonic_ns();
                signal(pid, libc::SIGCONT);
                let r = self.wait_for(Duration::from_secs(5), |m| m.first_detection_after(t));
                self.record(f.kind.name(), r.map(|x| (x - t) as f64 / MS as f64), b.service_continue_ms, b.margin_ms);
                if self.sup.exited(id).is_some() {
                    self.failures.push("the service did not survive SIGSTOP/SIGCONT".into());
                }
            }
            FaultKind::Flood => {
                let id = self.drivers[i].id.take().ok_or_else(|| Error::Soak("driver not running".into()))?;
                self.sup.stop(id, Duration::from_secs(3));
                self.monitor.reset_gap();
                self.start_driver(f.sensor, 10.0)?;
                self.wait(f.hold);
                let flood = self.drivers[i].id.take().ok_or_else(|| Error::Soak("flood driver not running".into()))?;
                self.sup.stop(flood, Duration::from_secs(3));
                self.serving_gap("serving_while_a_sensor_floods");
                let t = monotonic_ns();
                self.start_driver(f.sensor, 1.0)?;
                self.driver_back(f.kind, f.sensor, t);
            }
            FaultKind::Malformed => {
                self.monitor.reset_gap();
                self.malformed_burst(f.sensor)?;
                self.serving_gap("serving_while_frames_are_malformed");
                let t = monotonic_ns();
                self.driver_back(f.kind, f.sensor, t);
            }
        }
        Ok(())
    }

    /// Publishes, from a node of the soak's own, one valid frame and then one
    /// each of: wrong length, wrong dimensions, wrong sensor, and a sequence
    /// going back, counting them as a driver would.
    fn malformed_burst(&mut self, s: Sensor) -> Result<()> {
        let e = |e: ecofusion_client::ClientError| Error::Soak(format!("soak injector: {e}"));
        self.cleanup_dead();
        let node = self.transport.node("soak-injector").map_err(e)?;
        let names = self.transport.names();
        let max = s.geometry().max_payload_bytes();
        let p = FramePublisher::new(&node, &names.frames(s), &names.frame_events(s), max).map_err(e)?;
        // Give the service's subscriber a moment to connect to the new publisher.
        self.wait(Duration::from_millis(100));
        let good = |seq: u64, t: u64| match s.geometry() {
            SensorGeometry::Image { width, height, .. } => FrameHeader::image(s, seq, t, width, height),
            SensorGeometry::Points { .. } => FrameHeader::points(s, seq, t, 1000),
        };
        let len = good(0, 0).expected_payload_len().unwrap_or(0);
        let other = Sensor::ALL[(s.index() + 1) % 4];
        let mut first_seq = 0;
        let mut first_delivered = false;
        // (header edit, payload length, drop reason expected)
        for step in 0..5 {
            let n = if step == 1 { len - 1 } else { len };
            let mut loan = p.loan(n).map_err(e)?;
            let seq = loan.header().sequence;
            let mut h = good(seq, monotonic_ns());
            let reason = match step {
                0 => {
                    first_seq = seq;
                    None
                }
                1 => Some("length_mismatch"),
                2 => {
                    match s.geometry() {
                        SensorGeometry::Image { .. } => h.width += 1,
                        SensorGeometry::Points { .. } => h.width = 1,
                    }
                    Some("bad_dimensions")
                }
                3 => {
                    h.sensor = other as u32;
                    Some("wrong_sensor")
                }
                _ => {
                    h.sequence = first_seq;
                    Some("sequence_backwards")
                }
            };
            loan.payload_mut().fill(0);
            *loan.header_mut() = h;
            let (_, reached) = loan.send_counted().map_err(e)?;
            let c = &mut self.injected[s.index()];
            if step == 0 {
                first_delivered = reached > 0;
            }
            if reached > 0 {
                c.delivered += 1;
                // Going back is only a drop if the frame it goes back to arrived
                // (a brand-new publisher's first send may reach nobody yet).
                let expected = if step == 4 && !first_delivered { None } else { reason };
                if let Some(r) = expected {
                    *self.injected_drops[s.index()].entry(r).or_default() += 1;
                }
            } else {
                c.undelivered += 1;
            }
            // Far enough apart that the service polls between two of them: the
            // connection queues two frames, and a third arriving while one long
            // cycle runs (the real pipeline: 50-150 ms under load) would
            // overwrite one unread, a frame then counted as overflowed, not as
            // the drop it was sent to cause.
            std::thread::sleep(Duration::from_millis(150));
        }
        // Keep the publisher until the service has taken the frames out.
        self.wait(Duration::from_millis(300));
        drop(p);
        drop(node);
        Ok(())
    }
}

fn percentile_median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() { 0.0 } else { v[v.len() / 2] }
}

/// Runs a soak and prints its summary; `Err` when a check failed.
pub fn soak(ws: &Workspace, args: &SoakArgs) -> Result<()> {
    let summary = run(ws, args)?;
    println!("{}", serde_json::to_string(&summary).unwrap_or_default());
    if summary.failures.is_empty() {
        cmd::say("soak", "passed");
        Ok(())
    } else {
        Err(Error::Soak(format!("soak failed: {}", summary.failures.join("; "))))
    }
}

fn generate_sequence(ws: &Workspace, sim: &Path) -> Result<PathBuf> {
    let dir = ws.target().join("soak").join("sequence").join("fog_1_0");
    if !dir.join("meta.json").is_file() {
        let _ = std::fs::remove_dir_all(&dir);
        cmd::run(
            "soak sequence",
            Command::new(sim)
                .args(["generate", "--scene", "fog", "--seconds", "3", "--seed", "1", "--set", "test", "--out"])
                .arg(&dir),
        )?;
    }
    Ok(dir)
}

/// Runs a soak: starts the system, injects the schedule, stops it, accounts.
pub fn run(ws: &Workspace, args: &SoakArgs) -> Result<Summary> {
    let bins = build(ws, args.build)?;
    let seq = generate_sequence(ws, &bins.sim)?;
    let pid = std::process::id();
    let dir = ws.target().join("soak").join(format!("run-{pid}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("counters")).map_err(crate::io_err(&dir))?;
    let root = dir.join("iox");
    let prefix = format!("efsoak{pid}_");
    let transport = Transport::new(format!("soak{pid}")).with_prefix(&prefix).with_root(&root);
    let monitor = Monitor::new(&transport)?;
    let role = |_: &str| Role { id: None, lives: Vec::new() };
    let pack = match &args.pack {
        Some(p) if !p.join("manifest.json").is_file() => {
            return Err(Error::Missing {
                what: "a model pack".into(),
                path: p.join("manifest.json"),
                hint: "train one with `cargo xtask train` or pass another --pack".into(),
            });
        }
        Some(p) => Some(std::path::absolute(p).map_err(crate::io_err(p))?),
        None => None,
    };
    let mut s = Soak {
        pack,
        sup: Supervisor::new(),
        transport: transport.clone(),
        dir: dir.clone(),
        bins,
        seq,
        bounds: Bounds::default(),
        service: role("service"),
        drivers: Sensor::ALL.map(|x| role(x.name())),
        consumer: role("consumer"),
        context: role("context"),
        monitor,
        recoveries: BTreeMap::new(),
        service_kills: 0,
        driver_kills: [0; 4],
        injected: Default::default(),
        injected_drops: Default::default(),
        spawned_pids: Vec::new(),
        service_started: Instant::now(),
        service_starts: Vec::new(),
        consumer_lives: Vec::new(),
        failures: Vec::new(),
    };
    let total = Duration::from_secs_f64(args.minutes * 60.0);
    let quiet_end = Duration::from_secs(20).min(total / 4);
    let started = Instant::now();
    cmd::say("soak", format_args!("{} min, seed {}, logs and counters in {}", args.minutes, args.seed, ws.rel(&dir)));

    s.start_service()?;
    s.start_consumer()?;
    s.start_context()?;
    for x in Sensor::ALL {
        s.start_driver(x, 1.0)?;
    }
    if s.wait_for(Duration::from_secs(20), |m| m.first_detection_after(0)).is_none() {
        s.failures.push("no detection within 20 s of the start".into());
    }
    s.wait(Duration::from_secs(3));

    let plan = faults::schedule(args.seed, 100_000);
    let mut done: Vec<Fault> = Vec::new();
    let mut baseline: Option<(u64, u64)> = None;
    for f in plan {
        if started.elapsed() + quiet_end + f.hold + Duration::from_secs(4) >= total || crate::interrupted() {
            break;
        }
        if baseline.is_none() && started.elapsed() >= Duration::from_secs(60) {
            baseline = s.service_sample();
        }
        let on = match f.kind {
            FaultKind::KillService | FaultKind::StopService | FaultKind::KillConsumer => String::new(),
            _ => format!(" {}", f.sensor),
        };
        cmd::say("soak", format_args!("{:6.1} s  {}{on}", started.elapsed().as_secs_f64(), f.kind.name()));
        s.inject(f)?;
        done.push(f);
        s.wait(f.gap);
    }
    while started.elapsed() < total && !crate::interrupted() {
        s.wait(Duration::from_millis(200));
        if baseline.is_none() && started.elapsed() >= Duration::from_secs(60) {
            baseline = s.service_sample();
        }
    }
    if crate::interrupted() {
        return Err(Error::Interrupted);
    }
    let end = s.service_sample();
    finish(s, args, started, done, baseline, end)
}

impl Soak {
    /// The service's RSS (kB) and descriptor count now; `None` while no
    /// service is up or it started less than 10 s ago (still settling).
    fn service_sample(&mut self) -> Option<(u64, u64)> {
        let id = self.service.id?;
        if self.service_started.elapsed() < Duration::from_secs(10) {
            return None;
        }
        let pid = self.sup.pid(id);
        Some((proc_field(pid, "VmRSS:"), fd_count(pid)))
    }
}

fn finish(
    mut s: Soak,
    args: &SoakArgs,
    started: Instant,
    done: Vec<Fault>,
    baseline: Option<(u64, u64)>,
    end: Option<(u64, u64)>,
) -> Result<Summary> {
    // Drivers first (their last frames reach the service), then the rest.
    for i in 0..4 {
        if let Some(id) = s.drivers[i].id.take() {
            s.sup.stop(id, Duration::from_secs(5));
        }
    }
    s.wait(Duration::from_millis(500));
    for id in [s.context.id.take(), s.consumer.id.take(), s.service.id.take()].into_iter().flatten() {
        s.sup.stop(id, Duration::from_secs(5));
    }
    let seconds = started.elapsed().as_secs_f64();
    let cycles_backwards = s.monitor.backwards;
    let mut failures = std::mem::take(&mut s.failures);

    // Frames, per sensor.
    let mut services = Vec::new();
    for p in &s.service.lives {
        match read_counters::<ServiceCounters>(p) {
            Ok(c) => services.push(c),
            Err(e) => failures.push(format!("service counters: {e}")),
        }
    }
    let mut frames = BTreeMap::new();
    for x in Sensor::ALL {
        let i = x.index();
        let mut f = FrameFates::default();
        let mut drivers = vec![s.injected[i]];
        for p in &s.drivers[i].lives {
            match read_counters::<DriverCounters>(p) {
                Ok(c) => drivers.push(c),
                Err(e) => failures.push(format!("{x} counters: {e}")),
            }
        }
        f.sent_delivered = drivers.iter().map(|d| d.delivered).sum();
        f.sent_no_service = drivers.iter().map(|d| d.undelivered).sum();
        let mut received = 0;
        for c in &services {
            received += c.received[i];
            f.used += c.used[i];
            f.superseded += c.superseded[i];
            f.expired += c.expired[i];
            f.held_at_stop += c.held[i];
            f.overflowed += c.overflowed[i];
            for (k, r) in ecofusion_service::ingest::DropReason::ALL.iter().enumerate() {
                if c.dropped[i][k] > 0 {
                    *f.dropped.entry(r.name().to_owned()).or_default() += c.dropped[i][k];
                }
            }
            let accepted = c.used[i] + c.superseded[i] + c.expired[i] + c.held[i];
            if accepted + c.dropped_total(i) != c.received[i] {
                failures.push(format!(
                    "{x}: a service life received {} frames but accounts for {}",
                    c.received[i],
                    accepted + c.dropped_total(i)
                ));
            }
        }
        // Delivered frames the service never took out: its queue when it was
        // killed (per publisher up to its buffer plus the one being read), or
        // a killed driver's frames cleaned up with it. A driver killed between
        // sending and counting leaves one frame the service has and it does not.
        let per_publisher = (channels::FRAME_BUFFER + channels::FRAME_MAX_BORROWED) as i64;
        f.in_queue_at_kill = f.sent_delivered as i64 - (received + f.overflowed) as i64;
        f.in_queue_bound = s.service_kills as i64 * per_publisher * channels::FRAME_MAX_PUBLISHERS as i64
            + s.driver_kills[i] as i64 * per_publisher;
        let lower = -(s.driver_kills[i] as i64);
        f.lost = if f.in_queue_at_kill < lower {
            lower - f.in_queue_at_kill
        } else if f.in_queue_at_kill > f.in_queue_bound {
            f.in_queue_at_kill - f.in_queue_bound
        } else {
            0
        };
        if f.lost != 0 {
            failures.push(format!(
                "{x}: {} frames lost (in queue at kill {}, bound {lower}..={})",
                f.lost, f.in_queue_at_kill, f.in_queue_bound
            ));
        }
        for (r, n) in &s.injected_drops[i] {
            let got = f.dropped.get(*r).copied().unwrap_or(0);
            if got != *n {
                failures.push(format!("{x}: {n} frames injected as {r}, the service dropped {got} for it"));
            }
        }
        frames.insert(x.name(), f);
    }

    // Cycles.
    let mut cycles = BTreeMap::new();
    cycles.insert("run", services.iter().map(|c| c.cycles).sum());
    cycles.insert("published", services.iter().map(|c| c.published).sum());
    cycles.insert("missed", services.iter().map(|c| c.pipeline_errors).sum());
    cycles.insert("late", services.iter().map(|c| c.late_cycles).sum());
    cycles.insert("seen_by_monitor", s.monitor.seen);
    for c in &services {
        if c.cycles != c.published + c.pipeline_errors {
            failures.push(format!(
                "a service life ran {} cycles, published {} and missed {}",
                c.cycles, c.published, c.pipeline_errors
            ));
        }
    }
    // What the consumer printed: its cycle numbers go back only where a service restarted.
    for (k, path) in s.consumer.lives.iter().enumerate() {
        let (from, to) = s.consumer_lives.get(k).copied().unwrap_or((started, None));
        let restarts = s.service_starts.iter().filter(|t| **t > from && to.is_none_or(|e| **t < e)).count();
        let text = std::fs::read_to_string(path).unwrap_or_default();
        let mut last = None;
        let mut back = 0;
        for line in text.lines() {
            // A line cut by kill -9 is not a frame the consumer saw.
            let Ok(l) = serde_json::from_str::<DetectionLine>(line) else { continue };
            if last.is_some_and(|c| l.cycle <= c) {
                back += 1;
            }
            last = Some(l.cycle);
        }
        if back > restarts {
            failures.push(format!(
                "consumer life {k}: cycle numbers went back {back} times, the service restarted {restarts} times"
            ));
        }
    }
    if s.monitor.backwards > 0 {
        failures.push(format!("{} detection frames went back in cycle number", s.monitor.backwards));
    }

    // Recoveries.
    let mut recovery = BTreeMap::new();
    for (k, v) in &s.recoveries {
        let mut ms: Vec<f64> = v.iter().map(|(m, _)| *m).collect();
        let bound = v.iter().map(|(_, b)| *b).fold(0.0, f64::max);
        // Negated so that a NaN recovery time counts as broken.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        let broken = v.iter().filter(|(m, b)| !(m <= b)).count();
        let worst = ms.iter().cloned().fold(0.0, f64::max);
        let median = percentile_median(&mut ms);
        if broken > 0 {
            failures.push(format!(
                "{k}: {broken} of {} recoveries broke the bound (worst {worst:.0} ms, bound {bound:.0} ms)",
                v.len()
            ));
        }
        recovery.insert(
            k.clone(),
            RecoveryStats { count: v.len(), worst_ms: worst, median_ms: median, bound_ms: bound, broken },
        );
    }

    let mut by_kind = BTreeMap::new();
    for k in FaultKind::ALL {
        by_kind.insert(k.name(), done.iter().filter(|f| f.kind == k).count());
    }

    // Leaks.
    let (rss, fds) = match (baseline, end) {
        (Some(a), Some(b)) => ([a.0, b.0], [a.1, b.1]),
        _ => ([0, 0], [0, 0]),
    };
    if rss[0] > 0 && (rss[1] as f64) > rss[0] as f64 * 1.05 {
        failures.push(format!("service RSS grew from {} kB to {} kB", rss[0], rss[1]));
    }
    if fds[1] > fds[0] && fds[0] > 0 {
        failures.push(format!("service descriptors grew from {} to {}", fds[0], fds[1]));
    }
    s.sup.stop_all(Duration::from_secs(3));
    let processes_left = s.spawned_pids.iter().filter(|p| alive(**p)).count();
    if processes_left > 0 {
        failures.push(format!("{processes_left} processes of the system left"));
    }
    let transport = s.transport.clone();
    let dir = s.dir.clone();
    let service = match &s.pack {
        Some(p) => format!("ecofusion serve --pack {} --configuration {PACK_CONFIGURATION}", p.display()),
        None => "ecofusion-test-service".into(),
    };
    s.cleanup_dead();
    drop(s);
    if let Ok(node) = transport.node("soak-cleanup") {
        node.try_cleanup_dead_nodes();
    }
    for p in transport.shm_files() {
        if p.to_string_lossy().ends_with(".global_mgmt") {
            let _ = std::fs::remove_file(p);
        }
    }
    let shm_left: Vec<String> = transport.shm_files().iter().map(|p| p.display().to_string()).collect();
    if !shm_left.is_empty() {
        failures.push(format!("{} files left in /dev/shm", shm_left.len()));
        for p in &shm_left {
            let _ = std::fs::remove_file(p);
        }
    }
    let _ = std::fs::remove_dir_all(dir.join("iox"));
    Ok(Summary {
        seed: args.seed,
        seconds,
        service,
        faults_total: done.len(),
        faults: by_kind,
        recovery,
        bounds: Bounds::default(),
        frames,
        cycles,
        cycles_backwards,
        rss_kb: rss,
        fds,
        processes_left,
        shm_left,
        failures,
    })
}

/// Running (not a zombie).
fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat.rsplit_once(") ").is_some_and(|(_, rest)| !rest.starts_with('Z')),
        Err(_) => false,
    }
}

/// The decoders' property tests (see docs/trust.md) with `cases` cases each.
pub fn fuzz(ws: &Workspace, cases: u64) -> Result<()> {
    for (pkg, test) in [
        ("ecofusion-types", "decode_props"),
        ("ecofusion-client", "advisory_props"),
        ("ecofusion-service", "decoder_props"),
        ("ecofusion-radiate", "decoder_props"),
    ] {
        cmd::run(
            "soak fuzz",
            cmd::cargo().current_dir(ws.root()).env("PROPTEST_CASES", cases.to_string()).args([
                "test",
                "--release",
                "-p",
                pkg,
                "--test",
                test,
            ]),
        )?;
    }
    Ok(())
}

/// The suite's step (`cargo xtask test`): a 2-minute soak, seed 1.
pub fn smoke(ws: &Workspace, build: bool) -> Result<Option<String>> {
    soak(ws, &SoakArgs { minutes: 2.0, seed: 1, build, pack: None })?;
    Ok(None)
}
