//! `cargo xtask demo`: a simulated drive through every scene kind with the
//! service and one replay driver per sensor (plus the context driver) as
//! separate processes in a namespace and shared-memory prefix of their own.
//!
//! It degrades honestly: without a model pack, without a binary, or when the
//! service publishes nothing, it stops with an error that says what is
//! missing and how to make it. It never shows invented output.

pub mod compare;
pub mod dashboard;
pub mod drive;
pub mod stats;
pub mod supervisor;
pub mod truth;

use crate::cmd::{self, say};
use crate::{Error, Result, Workspace, io_err, setup};
use drive::Leg;
use ecofusion_client::{NAMESPACE_ENV, PREFIX_ENV, ROOT_ENV, Transport, read_counters};
use ecofusion_eval::report::SceneRow;
use ecofusion_service::energy::CostModel;
use ecofusion_service::gate::GateKind;
use ecofusion_types::counters::ServiceCounters;
use ecofusion_types::manifest::{Manifest, StemKind};
use ecofusion_types::{Branch, BranchSet, SceneKind, Sensor, monotonic_ns};
use stats::{Cycle, SecondLine, SensorLedger, Status, TraceStats, Window};
use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::mpsc;
use std::time::{Duration, Instant};
use supervisor::{ChildId, Stopped, Supervisor};
use truth::{DriveTruth, RunningMap};

/// Options of `cargo xtask demo`.
#[derive(Debug, Clone)]
pub struct DemoArgs {
    /// The model pack to serve (default `models/pack`).
    pub pack: Option<PathBuf>,
    /// Scene kinds in drive order (default all eight).
    pub scenes: Vec<SceneKind>,
    /// Seconds of simulated drive per scene.
    pub seconds: f64,
    /// Replay speed factor for the drivers.
    pub speed: f64,
    /// Simulator seed of the first leg.
    pub seed: u64,
    /// Build the release binaries first (default); `false` uses them as they are.
    pub build: bool,
    /// After the drive, run `ecofusion eval` on the same sequences and
    /// compare its figures with the demo's (default).
    pub eval: bool,
    /// Fail when the comparison flags a figure beyond its bound (the
    /// suite's demo smoke); otherwise the flagged rows are only shown.
    pub require_agreement: bool,
    /// Also compare a deliberately wrong copy of the live figures
    /// ([`compare::counterfeit`]) with eval's and fail unless that is
    /// flagged: the comparison must be able to fail (the suite's demo smoke).
    pub negative_check: bool,
    /// The service's gate (`ecofusion serve --gate`).
    pub gate: GateKind,
    /// The service's λ_E (`ecofusion serve --lambda-e`).
    pub lambda_e: f64,
    /// Redraw the dashboard in place: `None` decides by whether stdout is a terminal.
    pub live_dashboard: Option<bool>,
    /// Record the drive for Foxglove with `ecofusion record` (default): an
    /// MCAP file at [`recording_path`].
    pub record: bool,
}

/// Where the demo writes its recording: `target/demo/drive.mcap`.
pub fn recording_path(ws: &Workspace) -> PathBuf {
    ws.target().join("demo").join("drive.mcap")
}

impl Default for DemoArgs {
    fn default() -> Self {
        Self {
            pack: None,
            scenes: SceneKind::ALL.to_vec(),
            seconds: 4.0,
            speed: 1.0,
            seed: 1,
            build: true,
            eval: true,
            require_agreement: false,
            negative_check: false,
            gate: GateKind::Knowledge,
            lambda_e: ecofusion_service::defaults::LAMBDA_E,
            live_dashboard: None,
            record: true,
        }
    }
}

/// The three binaries the demo runs.
#[derive(Debug, Clone)]
pub struct Binaries {
    /// `ecofusion` (serve, echo).
    pub ecofusion: PathBuf,
    /// `ecofusion-driver`.
    pub driver: PathBuf,
    /// `ecofusion-sim`.
    pub sim: PathBuf,
}

/// Reads and checks the pack's manifest; a missing pack says how to make one.
pub fn load_pack(ws: &Workspace, pack: &Path) -> Result<Manifest> {
    let path = pack.join("manifest.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(Error::Missing {
                what: "the model pack".into(),
                path,
                hint: format!(
                    "the demo serves a trained pack. Make one with `cargo xtask train --full` (writes {}), \
                     or pass another with `cargo xtask demo --pack DIR` (e.g. target/pack-smoke from \
                     `cargo xtask train --smoke`, which detects little)",
                    ws.rel(&ws.pack())
                ),
            });
        }
        Err(e) => return Err(Error::Io { path, source: e }),
    };
    let m: Manifest =
        serde_json::from_str(&text).map_err(|e| Error::Manifest { path: path.clone(), why: e.to_string() })?;
    m.validate().map_err(|e| Error::Manifest { path: path.clone(), why: e.to_string() })?;
    for file in m.stems.iter().map(|s| &s.file).chain(m.branches.iter().map(|b| &b.file)) {
        if !pack.join(file).is_file() {
            return Err(Error::Manifest {
                path: path.clone(),
                why: format!("it names `{file}`, which is not in the pack"),
            });
        }
    }
    Ok(m)
}

/// Late fusion's energy per cycle in `profile`: the four single-sensor
/// branches (radar, camera_left, camera_right, lidar) and the stems they run
/// (the camera stem once per camera). `None` if the profile lacks a cost.
pub fn late_fusion_energy_j(m: &Manifest, profile: &str) -> Option<f64> {
    let p = m.energy.get(profile)?;
    let stems = 2.0 * p.stems.get(&StemKind::Camera)?.energy_j
        + p.stems.get(&StemKind::Radar)?.energy_j
        + p.stems.get(&StemKind::LidarBev)?.energy_j;
    let branches = [Branch::Radar, Branch::CameraLeft, Branch::CameraRight, Branch::Lidar]
        .iter()
        .map(|b| p.branches.get(b).map(|c| c.energy_j))
        .sum::<Option<f64>>()?;
    Some(stems + branches)
}

/// Energy per cycle (J) of each configuration of the pack in `profile`, by
/// name (`radar+lidar`); empty if the profile is missing.
pub fn configuration_energy_j(m: &Manifest, profile: &str) -> BTreeMap<String, f64> {
    let Some(model) = m.energy.get(profile).and_then(|p| CostModel::new(m, profile, p).ok()) else {
        return BTreeMap::new();
    };
    m.configurations
        .iter()
        .map(|c| c.iter().filter_map(|&i| Branch::ALL.get(i).copied()).collect::<BranchSet>())
        .map(|c| (c.to_string(), model.energy_j(c)))
        .collect()
}

/// Energy (px2, J) of the stems `gate` reads on each sensor: a learned gate runs
/// them on every measuring sensor before it decides. Empty for the knowledge
/// gate, a fixed configuration, or a pack without the profile.
pub fn gate_stem_energy_j(m: &Manifest, profile: &str, gate: GateKind) -> BTreeMap<Sensor, f64> {
    let Some(spec) = m.gates.learned(gate) else { return BTreeMap::new() };
    let Some(model) = m.energy.get(profile).and_then(|p| CostModel::new(m, profile, p).ok()) else {
        return BTreeMap::new();
    };
    let mut out: BTreeMap<Sensor, f64> = BTreeMap::new();
    for r in spec.stem_runs() {
        *out.entry(r.1).or_default() += model.energy_of_run(&[r], BranchSet::EMPTY);
    }
    out
}

/// Builds the release binaries and checks each exists.
pub fn build(ws: &Workspace) -> Result<Binaries> {
    cmd::run(
        "demo build",
        cmd::cargo().current_dir(ws.root()).args([
            "build",
            "--release",
            "-p",
            "ecofusion-cli",
            "-p",
            "ecofusion-drivers",
            "--bins",
        ]),
    )?;
    find_binaries(ws)
}

/// The release binaries as last built, each checked to exist.
pub fn find_binaries(ws: &Workspace) -> Result<Binaries> {
    let dir = ws.target().join("release");
    let find = |name: &str, pkg: &str| {
        let p = dir.join(name);
        if p.is_file() {
            Ok(p)
        } else {
            Err(Error::Missing {
                what: format!("the `{name}` binary"),
                path: p,
                hint: format!("build it with `cargo build --release -p {pkg}` (or run the demo without --no-build)"),
            })
        }
    };
    Ok(Binaries {
        ecofusion: find("ecofusion", "ecofusion-cli")?,
        driver: find("ecofusion-driver", "ecofusion-drivers")?,
        sim: find("ecofusion-sim", "ecofusion-drivers")?,
    })
}

/// Where the demo's processes meet: a namespace, an iceoryx2 shared-memory
/// prefix and root folder of their own, so nothing else on the machine is
/// touched and leftovers are easy to find.
#[derive(Debug, Clone)]
pub struct Isolation {
    /// Service-name namespace.
    pub namespace: String,
    /// iceoryx2 `global.prefix`.
    pub prefix: String,
    /// iceoryx2 `global.root-path`.
    pub root: PathBuf,
}

impl Isolation {
    /// A fresh one for this process.
    pub fn for_this_process() -> Self {
        Self::for_pid(std::process::id())
    }

    /// The one a demo run by process `pid` uses (tests look for its leftovers).
    ///
    /// ```
    /// let iso = xtask::demo::Isolation::for_pid(42);
    /// assert_eq!((iso.namespace.as_str(), iso.prefix.as_str()), ("demo42", "efdemo42_"));
    /// ```
    pub fn for_pid(pid: u32) -> Self {
        Self {
            namespace: format!("demo{pid}"),
            prefix: format!("efdemo{pid}_"),
            root: std::env::temp_dir().join(format!("ecofusion-demo-{pid}")),
        }
    }

    /// Sets the environment every demo process reads.
    pub fn apply(&self, c: &mut Command) {
        c.env(NAMESPACE_ENV, &self.namespace).env(PREFIX_ENV, &self.prefix).env(ROOT_ENV, &self.root);
    }

    /// The transport every demo process builds from the environment.
    pub fn transport(&self) -> Transport {
        Transport::new(&self.namespace).with_prefix(&self.prefix).with_root(&self.root)
    }

    /// Once every demo process has stopped: removes the resources of nodes
    /// that died without cleaning up (a child killed after ignoring SIGINT),
    /// then the prefix's global management file, which iceoryx2 leaves by
    /// design. Returns how many dead nodes `try_cleanup_dead_nodes` removed
    /// (iceoryx2 may already have removed them when the cleanup node was
    /// created, so 0 does not mean nothing was cleaned).
    pub fn clean_up(&self) -> usize {
        let mut cleaned = 0;
        // Its "no config file" warning is noise here ($IOX2_LOG_LEVEL overrides).
        iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
        match self.transport().node("xtask-demo-cleanup") {
            Ok(node) => {
                let c = node.try_cleanup_dead_nodes();
                cleaned = c.cleanups as usize;
                if c.failed_cleanups > 0 {
                    say("demo", format_args!("{} dead nodes could not be cleaned up", c.failed_cleanups));
                }
            }
            Err(e) => say("demo", format_args!("no cleanup node: {e}")),
        }
        for p in self.leftovers() {
            if p.file_name().is_some_and(|n| n.to_string_lossy().contains("global_mgmt")) {
                let _ = std::fs::remove_file(&p);
            }
        }
        let _ = std::fs::remove_dir_all(&self.root);
        cleaned
    }

    /// Shared-memory files under this prefix still in `/dev/shm`.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .filter(|e| e.file_name().to_string_lossy().starts_with(&self.prefix))
                    .map(|e| e.path())
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    }
}

/// Runs the demo end to end.
pub fn demo(ws: &Workspace, args: &DemoArgs) -> Result<()> {
    let pack = args.pack.clone().unwrap_or_else(|| ws.pack());
    let manifest = load_pack(ws, &pack)?;
    say("demo", format_args!("pack {} ({})", ws.rel(&pack), manifest.name));
    let ort = setup::onnxruntime(ws)?;
    let bins = if args.build { build(ws)? } else { find_binaries(ws)? };
    let legs = drive::ensure(ws, &bins.sim, &args.scenes, args.seconds, args.seed)?;
    let late_j = late_fusion_energy_j(&manifest, "px2");
    let truth = DriveTruth::open(&legs)?;
    let iso = Isolation::for_this_process();
    let logs = fresh_log_dir(ws)?;
    let live_dashboard = args.live_dashboard.unwrap_or_else(|| std::io::stdout().is_terminal());
    let recording = args.record.then(|| recording_path(ws));
    let run = Run {
        bins: &bins,
        iso: &iso,
        ort: &ort,
        pack: &pack,
        logs: &logs,
        speed: args.speed,
        gate: args.gate,
        lambda_e: args.lambda_e,
        live_dashboard,
        recording: recording.as_deref(),
    };
    let outcome = run.drive(&legs, late_j, &truth);
    let cleaned = iso.clean_up();
    if cleaned > 0 {
        say("demo", format_args!("cleaned up {cleaned} dead iceoryx2 nodes"));
    }
    let left = iso.leftovers();
    match (&outcome, left.is_empty()) {
        (_, true) => say("demo", format_args!("nothing left in /dev/shm under prefix {}", iso.prefix)),
        (_, false) => {
            let names: Vec<String> = left.iter().map(|p| p.display().to_string()).collect();
            say("demo", format_args!("LEFT IN /dev/shm: {}", names.join(", ")));
        }
    }
    let live = outcome?;
    summary(&live.total, &live.sensors, &live.map, late_j);
    if live.stages.cycles > 0 {
        println!("  stages of {} traced cycles ({{ns}}/trace):", live.stages.cycles);
        for line in live.stages.table().lines() {
            println!("    {line}");
        }
    }
    say("demo", format_args!("logs in {}", ws.rel(&logs)));
    if !left.is_empty() {
        return Err(Error::Demo(format!("{} shared-memory files left behind (see above)", left.len())));
    }
    if crate::interrupted() {
        return Err(Error::Interrupted);
    }
    if args.eval {
        let t = Instant::now();
        let out = evaluate(ws, &bins, &pack, &ort, &legs)?;
        say("demo", format_args!("ecofusion eval took {:.1}s", t.elapsed().as_secs_f64()));
        let report = compare::read_report(&out)?;
        let energies = configuration_energy_j(&manifest, "px2");
        let gate_stems = gate_stem_energy_j(&manifest, "px2", args.gate);
        let figures = compare::DemoFigures {
            total: &live.total,
            map: &live.compared_map,
            sensors: &live.sensors,
            late_j,
            config_energy_j: &energies,
            gate_stem_j: &gate_stems,
            gate: args.gate.name(),
            lambda_e: args.lambda_e,
        };
        let c = compare::compare(&figures, &report.per_scene)?;
        println!("\n{}", c.table());
        let flagged = c.flagged();
        if args.require_agreement && !flagged.is_empty() {
            let names: Vec<&str> = flagged.iter().map(|r| r.figure.as_str()).collect();
            return Err(Error::Demo(format!(
                "the demo's figures disagree with ecofusion eval's beyond their bounds: {}",
                names.join(", ")
            )));
        }
        if args.negative_check {
            negative_check(&figures, &report.per_scene)?;
        }
    }
    Ok(())
}

/// The comparison must be able to fail: a copy of the live cycles that runs,
/// in every compared cycle, a configuration eval chose least in its scene
/// must be flagged, or the comparison checks nothing (e.g. a drive too short
/// for any most-chosen row to be decided).
fn negative_check(figures: &compare::DemoFigures<'_>, per_scene: &[SceneRow]) -> Result<()> {
    let fake = compare::counterfeit(figures.total, per_scene, figures.gate, figures.config_energy_j);
    let c = compare::compare(&compare::DemoFigures { total: &fake, ..*figures }, per_scene)?;
    let flagged: Vec<&str> = c.flagged().iter().map(|r| r.figure.as_str()).collect();
    let shares = flagged.iter().filter(|f| f.starts_with("most chosen")).count();
    if shares == 0 {
        return Err(Error::Demo(format!(
            "negative check: live figures relabelled to configurations eval did not choose were not flagged, \
             so the comparison cannot fail:\n{}",
            c.table()
        )));
    }
    say(
        "demo",
        format_args!(
            "negative check: the relabelled live figures are flagged as they must be ({})",
            flagged.join(", ")
        ),
    );
    Ok(())
}

/// `ecofusion eval` over exactly this drive's sequences (linked into a
/// folder of their own), for the figures that need ground truth (mAP) and
/// the paper's tables on the same frames.
fn evaluate(ws: &Workspace, bins: &Binaries, pack: &Path, ort: &Path, legs: &[Leg]) -> Result<PathBuf> {
    let demo = ws.target().join("demo");
    let data = demo.join("eval-data");
    let out = demo.join("eval");
    if data.exists() {
        std::fs::remove_dir_all(&data).map_err(io_err(&data))?;
    }
    std::fs::create_dir_all(&data).map_err(io_err(&data))?;
    for leg in legs {
        let name = leg.dir.file_name().unwrap_or_default();
        let link = data.join(name);
        std::os::unix::fs::symlink(&leg.dir, &link).map_err(io_err(&link))?;
    }
    let mut c = Command::new(&bins.ecofusion);
    c.env("ORT_DYLIB_PATH", ort).arg("eval").arg("--data").arg(&data).arg("--pack").arg(pack).arg("--out").arg(&out);
    cmd::run("demo eval", &mut c)?;
    say("demo", format_args!("evaluation of this drive: {}", ws.rel(&out.join("report.md"))));
    Ok(out)
}

/// `target/demo/logs/<pid>/` for this run; the folders of earlier runs whose
/// process is gone are removed (a demo running beside this one keeps its own).
fn fresh_log_dir(ws: &Workspace) -> Result<PathBuf> {
    let all = ws.target().join("demo").join("logs");
    if let Ok(rd) = std::fs::read_dir(&all) {
        for e in rd.filter_map(|e| e.ok()) {
            let running = e
                .file_name()
                .to_str()
                .and_then(|n| n.parse::<u32>().ok())
                .is_some_and(|pid| std::path::Path::new(&format!("/proc/{pid}")).exists());
            if !running {
                let p = e.path();
                let _ = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
            }
        }
    }
    let logs = all.join(std::process::id().to_string());
    std::fs::create_dir_all(&logs).map_err(io_err(&logs))?;
    Ok(logs)
}

struct Run<'a> {
    bins: &'a Binaries,
    iso: &'a Isolation,
    ort: &'a Path,
    pack: &'a Path,
    logs: &'a Path,
    speed: f64,
    gate: GateKind,
    lambda_e: f64,
    live_dashboard: bool,
    recording: Option<&'a Path>,
}

/// Time `ecofusion record` gets after SIGINT to close its file (summary,
/// indexes, footer) before it is killed.
const RECORD_GRACE: Duration = Duration::from_secs(10);

const GRACE: Duration = Duration::from_secs(3);
const READY_WAIT: Duration = Duration::from_secs(30);

impl Run<'_> {
    fn command(&self, program: &Path) -> Command {
        let mut c = Command::new(program);
        self.iso.apply(&mut c);
        c.env("ORT_DYLIB_PATH", self.ort);
        c
    }

    fn log(&self, name: &str) -> PathBuf {
        self.logs.join(format!("{name}.log"))
    }

    /// Fails if `id` has exited, with the tail of its log.
    fn check_alive(&self, sup: &mut Supervisor, id: ChildId) -> Result<()> {
        match sup.exited(id) {
            None => Ok(()),
            Some(status) => {
                let log = sup.log(id).map(|l| supervisor::tail(l, 15)).unwrap_or_default();
                Err(Error::Demo(format!("{} exited early ({status}); its last output:\n{log}", sup.name(id))))
            }
        }
    }

    fn drive<'t>(&self, legs: &[Leg], late_j: Option<f64>, truth: &'t DriveTruth) -> Result<Live<'t>> {
        let mut sup = Supervisor::new();
        let ns = self.iso.namespace.as_str();
        let mut serve = self.command(&self.bins.ecofusion);
        serve.arg("serve").arg("--pack").arg(self.pack).args(["--namespace", ns]);
        serve.args(["--gate", self.gate.name(), "--lambda-e", &self.lambda_e.to_string()]);
        // The service loads and checks every model before its loop is up; its
        // loop then writes its typed counters (ServiceCounters, with its pid)
        // on every wake-up. Drivers started earlier would only lose frames,
        // so wait for those counters, but not forever.
        let counters = self.logs.join("service.counters");
        let _ = std::fs::remove_file(&counters);
        serve.arg("--counters").arg(&counters);
        let service = sup.spawn_logged("service", serve, &self.log("service"))?;
        let t = Instant::now();
        loop {
            self.check_alive(&mut sup, service)?;
            if crate::interrupted() {
                return Err(Error::Interrupted);
            }
            if read_counters::<ServiceCounters>(&counters).is_ok_and(|c| c.pid == sup.pid(service)) {
                say("demo", format_args!("service up after {:.1}s", t.elapsed().as_secs_f64()));
                break;
            }
            if t.elapsed() > READY_WAIT {
                say(
                    "demo",
                    format_args!(
                        "service alive but its loop wrote no counters to {} after {READY_WAIT:?}; going on",
                        counters.display()
                    ),
                );
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let mut echo = self.command(&self.bins.ecofusion);
        echo.args(["echo", "detections", "--namespace", ns]);
        let (echo_det, det_lines) = sup.spawn_piped("echo detections", echo, &self.log("echo-detections"))?;
        let mut echo = self.command(&self.bins.ecofusion);
        echo.args(["echo", "status", "--namespace", ns]);
        let (echo_st, st_lines) = sup.spawn_piped("echo status", echo, &self.log("echo-status"))?;
        let mut echo = self.command(&self.bins.ecofusion);
        echo.args(["echo", "trace", "--namespace", ns]);
        let (echo_tr, tr_lines) = sup.spawn_piped("echo trace", echo, &self.log("echo-trace"))?;
        let recorder = match self.recording {
            Some(path) => {
                if let Some(dir) = path.parent() {
                    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
                }
                let mut rec = self.command(&self.bins.ecofusion);
                rec.arg("record").arg("--out").arg(path).args(["--namespace", ns]);
                Some(sup.spawn_logged("record", rec, &self.log("record"))?)
            }
            None => None,
        };
        let mut live = Live::new(det_lines, st_lines, tr_lines, truth);
        let started = Instant::now();
        let mut next_tick = started + Duration::from_secs(1);
        let mut result = Ok(());
        let mut first_frame = true;
        'legs: for (leg_index, leg) in legs.iter().enumerate() {
            say("demo", format_args!("scene {} ({})", leg.scene, leg.dir.display()));
            // Frames captured from now on are this leg's (its drivers start below).
            live.leg_starts.push((monotonic_ns(), leg_index, leg.scene));
            let mut ctx = self.command(&self.bins.driver);
            ctx.args(["--context", "--sequence"]).arg(&leg.dir).args(["--namespace", ns]);
            let mut drivers = vec![sup.spawn_logged("context", ctx, &self.log(&format!("{}-context", leg.scene)))?];
            for s in Sensor::ALL {
                let mut d = self.command(&self.bins.driver);
                d.args(["--sensor", s.name(), "--sequence"]).arg(&leg.dir).args([
                    "--speed",
                    &self.speed.to_string(),
                    "--namespace",
                    ns,
                ]);
                drivers.push(sup.spawn_logged(s.name(), d, &self.log(&format!("{}-{}", leg.scene, s.name())))?);
            }
            let leg_end = Instant::now() + Duration::from_secs_f64(leg.seconds / self.speed) + Duration::from_secs(5);
            let mut last_leg = false;
            loop {
                if crate::interrupted() {
                    say("demo", "Ctrl-C: stopping");
                    last_leg = true;
                    break;
                }
                if let Err(e) = self.check_alive(&mut sup, service) {
                    result = Err(e);
                    last_leg = true;
                    break;
                }
                live.drain();
                if Instant::now() >= next_tick {
                    let t_s = started.elapsed().as_secs_f64();
                    if self.live_dashboard {
                        let d = live.dashboard(t_s, (leg_index, legs.len()), late_j);
                        let mut out = std::io::stdout().lock();
                        let _ = out.write_all(dashboard::redraw(&d, first_frame).as_bytes());
                        let _ = out.flush();
                        first_frame = false;
                    } else {
                        println!("{}", live.second_line(t_s, late_j));
                    }
                    if live.total.is_empty() && started.elapsed() > Duration::from_secs(10) {
                        let log = supervisor::tail(&self.log("service"), 15);
                        result = Err(Error::Demo(format!(
                            "the service published no detections in 10 s; its last output:\n{log}"
                        )));
                        last_leg = true;
                        break;
                    }
                    live.second = Window::default();
                    next_tick += Duration::from_secs(1);
                }
                let sensors_done = drivers[1..].iter().all(|&d| sup.exited(d).is_some());
                if sensors_done || Instant::now() >= leg_end {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            for &d in drivers.iter().rev() {
                if let Stopped::Killed = sup.stop(d, GRACE) {
                    say("demo", format_args!("{} ignored SIGINT and was killed", sup.name(d)));
                }
            }
            std::thread::sleep(Duration::from_millis(100));
            live.drain();
            for (&d, s) in drivers[1..].iter().zip(Sensor::ALL) {
                let text = sup.log(d).and_then(|l| std::fs::read_to_string(l).ok()).unwrap_or_default();
                if let Some((_, report)) = text.lines().rev().find_map(Status::parse_report).filter(|(r, _)| *r == s) {
                    live.sensors.report(s, report);
                }
            }
            live.sensors.end_leg();
            if last_leg {
                break;
            }
            for &d in &drivers[1..] {
                if let Some(s) = sup.exited(d).filter(|s| !s.success() && s.code().is_some()) {
                    let log = sup.log(d).map(|l| supervisor::tail(l, 10)).unwrap_or_default();
                    result = Err(Error::Demo(format!("driver {} failed ({s}):\n{log}", sup.name(d))));
                    break 'legs;
                }
            }
        }
        // The recorder stops first, while the service still publishes, so its
        // file ends with the last cycles; then it must have closed the file.
        if let (Some(rec), Some(path)) = (recorder, self.recording) {
            let stopped = sup.stop(rec, RECORD_GRACE);
            let report = sup
                .log(rec)
                .and_then(|l| std::fs::read_to_string(l).ok())
                .and_then(|t| t.lines().rev().find(|l| l.trim_start().starts_with('{')).map(str::to_owned));
            match (stopped, sup.exited(rec)) {
                (Stopped::Killed, _) => {
                    say("demo", format_args!("the recorder ignored SIGINT for {RECORD_GRACE:?} and was killed"));
                    if result.is_ok() {
                        result = Err(Error::Demo(format!("{} was not closed (recorder killed)", path.display())));
                    }
                }
                (_, Some(status)) if !status.success() && !crate::interrupted() => {
                    let log = sup.log(rec).map(|l| supervisor::tail(l, 10)).unwrap_or_default();
                    if result.is_ok() {
                        result = Err(Error::Demo(format!("ecofusion record failed ({status}):\n{log}")));
                    }
                }
                _ => {
                    let mib = std::fs::metadata(path).map(|m| m.len() as f64 / (1024.0 * 1024.0)).unwrap_or(0.0);
                    say(
                        "demo",
                        format_args!(
                            "recording {} ({mib:.1} MiB, MCAP for Foxglove){}",
                            path.display(),
                            report.map(|r| format!(": {r}")).unwrap_or_default()
                        ),
                    );
                }
            }
        }
        if let Stopped::Killed = sup.stop(service, GRACE) {
            say("demo", "the service ignored SIGINT and was killed");
        }
        std::thread::sleep(Duration::from_millis(200));
        live.drain();
        sup.stop(echo_det, GRACE);
        sup.stop(echo_st, GRACE);
        sup.stop(echo_tr, GRACE);
        for (name, how) in sup.stop_all(GRACE) {
            say("demo", format_args!("stopped {name}: {how:?}"));
        }
        result?;
        if live.total.is_empty() && !crate::interrupted() {
            let log = supervisor::tail(&self.log("service"), 15);
            return Err(Error::Demo(format!("the service published no detections; its last output:\n{log}")));
        }
        Ok(live)
    }
}

/// What the demo has seen so far.
struct Live<'t> {
    detections: mpsc::Receiver<String>,
    status: mpsc::Receiver<String>,
    traces: mpsc::Receiver<String>,
    /// The service's per-cycle traces (`{ns}/trace`).
    stages: TraceStats,
    total: Window,
    second: Window,
    sensors: SensorLedger,
    truth: &'t DriveTruth,
    map: RunningMap,
    /// The map of the cycles the comparison with eval counts ([`compare::classify`]).
    compared_map: RunningMap,
    /// When each leg's drivers were started (`CLOCK_MONOTONIC` ns), its index and scene.
    leg_starts: Vec<(u64, usize, SceneKind)>,
}

impl<'t> Live<'t> {
    fn new(
        detections: mpsc::Receiver<String>,
        status: mpsc::Receiver<String>,
        traces: mpsc::Receiver<String>,
        truth: &'t DriveTruth,
    ) -> Self {
        Self {
            detections,
            status,
            traces,
            stages: TraceStats::default(),
            total: Window::default(),
            second: Window::default(),
            sensors: SensorLedger::default(),
            truth,
            map: RunningMap::default(),
            compared_map: RunningMap::default(),
            leg_starts: Vec::new(),
        }
    }

    fn drain(&mut self) {
        while let Ok(line) = self.detections.try_recv() {
            if let Some(mut c) = Cycle::parse(&line) {
                let captured = c.capture_time_ns.iter().copied().filter(|&t| t > 0).max();
                c.frame_leg = captured.and_then(|t| {
                    self.leg_starts.iter().rev().find(|(start, _, _)| *start <= t).map(|&(_, i, s)| (i, s))
                });
                if compare::classify(self.total.last(), &c) == compare::Class::Compared {
                    self.compared_map.push(self.truth, &mut c.clone());
                }
                self.map.push(self.truth, &mut c);
                self.total.push(c.clone());
                self.second.push(c);
            }
        }
        while let Ok(line) = self.status.try_recv() {
            if let Some((s, st)) = Status::parse(&line) {
                self.sensors.update(s, st);
            }
        }
        while let Ok(line) = self.traces.try_recv() {
            self.stages.push_line(&line);
        }
    }

    fn dashboard(&self, t_s: f64, leg: (usize, usize), late_j: Option<f64>) -> String {
        dashboard::Dashboard {
            t_s,
            leg: Some(leg),
            total: &self.total,
            second: &self.second,
            sensors: &self.sensors,
            map: &self.map,
            late_j,
        }
        .to_string()
    }

    fn second_line(&self, t_s: f64, late_j: Option<f64>) -> String {
        let mut line = SecondLine { t_s, window: &self.second, late_j }.to_string();
        if let Some(l) = late_j.filter(|_| !self.total.is_empty()) {
            let late = l * self.total.len() as f64;
            line.push_str(&format!("  saved {:.0}%", 100.0 * (late - self.total.energy_j()) / late));
        }
        line
    }
}

fn summary(total: &Window, sensors: &SensorLedger, map: &RunningMap, late_j: Option<f64>) {
    println!("\nsummary: {} cycles ({} used a frame), {} deadline misses", total.len(), total.active(), total.misses());
    if let Some(l) = late_j {
        println!("  late fusion: {l:.3} J/cycle (px2 profile); J/cycle and saved count the cycles that used a frame");
    }
    for line in dashboard::scene_table(total, map, late_j).lines() {
        println!("  {line}");
    }
    if let Some(l) = late_j.filter(|_| total.active() > 0) {
        let late = l * total.active() as f64;
        let saved = late - total.energy_j();
        println!(
            "  compute energy {:.1} J against late fusion's {late:.1} J: {:.1}% saved (px2 profile)",
            total.energy_j(),
            100.0 * saved / late
        );
    }
    println!(
        "  mAP@0.5 {} over {} frames against RADIATE's camera ground truth ({} cycles on a frame already scored, {} on a camera frame between radar frames, {} without a frame)",
        map.map(None).map_or("-".to_string(), |m| format!("{m:.3}")),
        map.count(None),
        map.repeats,
        map.no_truth,
        map.unmatched
    );
    let (used, all) = sensors.energy_j();
    if all > 0.0 {
        let saved = 100.0 * (all - used) / all;
        let saved = if saved.abs() < 0.05 { 0.0 } else { saved }; // no "-0.0%"
        println!(
            "  sensor energy {used:.1} J against {all:.1} J measuring every period: {saved:.1}% saved by clock gating"
        );
        for s in Sensor::ALL {
            let t = sensors.totals()[s.index()];
            println!(
                "    {:<13} {:>5} frames sent {:>5} suppressed {:>8.1} J",
                s.name(),
                t.frames_sent,
                t.frames_suppressed,
                t.energy_j
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ecofusion_client::DetectionPublisher;

    #[test]
    fn missing_pack_says_how_to_make_one() {
        let d = std::env::temp_dir().join(format!("xtask-nopack-{}", std::process::id()));
        let ws = Workspace::at(&d);
        let e = load_pack(&ws, &ws.pack()).unwrap_err().to_string();
        assert!(e.contains("manifest.json") && e.contains("cargo xtask train --full"), "{e}");
        std::fs::create_dir_all(ws.pack()).unwrap();
        std::fs::write(ws.pack().join("manifest.json"), "{\"format_version\": 1,\n \"name\": 3}").unwrap();
        let e = load_pack(&ws, &ws.pack()).unwrap_err().to_string();
        assert!(e.contains("invalid model-pack manifest") && e.contains("line 2"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// A process with a node and a publisher under a test prefix is killed
    /// with SIGKILL (so it cannot clean up); `clean_up` must leave nothing.
    #[test]
    fn clean_up_removes_what_a_killed_process_left() {
        let iso = Isolation {
            namespace: format!("xtcl{}", std::process::id()),
            prefix: format!("xtcl{}_", std::process::id()),
            root: std::env::temp_dir().join(format!("xtask-cleanup-{}", std::process::id())),
        };
        let log = std::env::temp_dir().join(format!("xtask-cleanup-{}.log", std::process::id()));
        let mut sup = Supervisor::new();
        let mut helper = Command::new(std::env::current_exe().unwrap());
        helper.args(["--exact", "demo::tests::publisher_helper", "--nocapture", "--ignored"]);
        iso.apply(&mut helper);
        let (id, rx) = sup.spawn_piped("helper", helper, &log).unwrap();
        loop {
            match rx.recv_timeout(Duration::from_secs(30)) {
                Ok(l) if l == "published" => break,
                Ok(_) => continue,
                Err(e) => panic!("helper never published ({e}): {}", supervisor::tail(&log, 20)),
            }
        }
        assert!(!iso.leftovers().is_empty(), "the helper made no shared memory under {}", iso.prefix);
        // SIGKILL at once: the helper cannot clean up after itself.
        assert_eq!(sup.stop(id, Duration::ZERO), Stopped::Killed);
        assert!(!iso.leftovers().is_empty(), "the killed helper left nothing to clean up");
        iso.clean_up();
        assert_eq!(iso.leftovers(), Vec::<PathBuf>::new());
        assert!(!iso.root.exists());
        let _ = std::fs::remove_file(log);
    }

    /// Run by `clean_up_removes_what_a_killed_process_left` in a child process.
    #[test]
    #[ignore = "helper process of clean_up_removes_what_a_killed_process_left"]
    fn publisher_helper() {
        if std::env::var_os(PREFIX_ENV).is_none() {
            return;
        }
        let t = Transport::from_env(None);
        let node = t.node("helper").unwrap();
        let publisher = DetectionPublisher::new(&node, &t.names(), None).unwrap();
        publisher.publish(&ecofusion_types::DetectionFrame::default()).unwrap();
        println!("published");
        std::thread::sleep(Duration::from_secs(60));
    }
}
