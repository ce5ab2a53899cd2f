//! Helpers shared by the multi-process tests: an isolated system (own
//! namespace, iceoryx2 prefix and root, checked to leave nothing in
//! `/dev/shm`), the real binaries built on demand, child processes that are
//! always reaped, bounded waits, and a tiny RADIATE-layout fixture writer.

use ecofusion_client::{AdvisorySubscriber, Ipc, StatusSubscriber, Transport};
use ecofusion_types::{ClockGatingAdvisory, Sensor, SensorSet, SensorStatus};
use iceoryx2::node::{Node, NodeState};
use iceoryx2::prelude::CallbackProgression;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

/// One isolated EcoFusion system for one test.
pub struct System {
    /// Namespace and iceoryx2 configuration of the system.
    pub transport: Transport,
    /// The shared-memory prefix.
    pub prefix: String,
    /// The iceoryx2 root directory (also holds child logs).
    pub root: PathBuf,
    children: Vec<(String, Child)>,
}

impl System {
    /// A fresh system named after `tag` (unique per test and process).
    pub fn new(tag: &str) -> Self {
        let pid = std::process::id();
        let prefix = format!("eft{tag}{pid}_");
        let root = std::env::temp_dir().join(format!("ecofusion-test-{tag}-{pid}"));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).expect("create test root");
        let transport = Transport::new(format!("t{tag}{pid}")).with_prefix(&prefix).with_root(&root);
        Self { transport, prefix, root, children: Vec::new() }
    }

    /// Spawns `bin` with `args` in this system (environment carries the
    /// namespace, prefix and root). Output goes to `{root}/{name}.out|.err`.
    pub fn spawn(&mut self, name: &str, bin: &Path, args: &[&str]) -> u32 {
        let out = std::fs::File::create(self.root.join(format!("{name}.out"))).unwrap();
        let err = std::fs::File::create(self.root.join(format!("{name}.err"))).unwrap();
        let mut cmd = Command::new(bin);
        cmd.args(args).stdin(Stdio::null()).stdout(out).stderr(err);
        for (k, v) in self.transport.child_env() {
            cmd.env(k, v);
        }
        cmd.env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()));
        let child = cmd.spawn().unwrap_or_else(|e| panic!("spawn {}: {e}", bin.display()));
        let pid = child.id();
        self.children.push((name.to_owned(), child));
        pid
    }

    /// `kill -9` of the child `name` (reaped at once).
    pub fn kill9(&mut self, name: &str) {
        let i = self.children.iter().position(|(n, _)| n == name).unwrap_or_else(|| panic!("no child {name}"));
        let (_, mut c) = self.children.remove(i);
        c.kill().expect("SIGKILL");
        c.wait().expect("reap");
    }

    /// SIGINT to `name`, then wait (at most 10 s, SIGKILL after) and return
    /// its exit success and stdout.
    pub fn stop(&mut self, name: &str) -> (bool, String) {
        let i = self.children.iter().position(|(n, _)| n == name).unwrap_or_else(|| panic!("no child {name}"));
        let (_, mut c) = self.children.remove(i);
        let ok = interrupt_and_wait(&mut c);
        (ok, self.output(name))
    }

    /// Waits (at most `timeout`) for child `name` to exit by itself.
    pub fn wait_exit(&mut self, name: &str, timeout: Duration) -> Option<bool> {
        let i = self.children.iter().position(|(n, _)| n == name)?;
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Ok(Some(st)) = self.children[i].1.try_wait() {
                self.children.remove(i);
                return Some(st.success());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// The stdout of child `name` so far.
    pub fn output(&self, name: &str) -> String {
        std::fs::read_to_string(self.root.join(format!("{name}.out"))).unwrap_or_default()
    }

    /// The stderr of child `name` so far.
    pub fn errors(&self, name: &str) -> String {
        std::fs::read_to_string(self.root.join(format!("{name}.err"))).unwrap_or_default()
    }

    /// Every child's stderr, for failure messages.
    pub fn logs(&self) -> String {
        let mut s = String::new();
        if let Ok(d) = std::fs::read_dir(&self.root) {
            for e in d.flatten() {
                let p = e.path();
                if p.extension().is_some_and(|x| x == "err") {
                    let text = std::fs::read_to_string(&p).unwrap_or_default();
                    let tail: String = text
                        .lines()
                        .rev()
                        .take(30)
                        .collect::<Vec<_>>()
                        .into_iter()
                        .rev()
                        .collect::<Vec<_>>()
                        .join("\n");
                    s.push_str(&format!("--- {}\n{}\n", p.display(), tail));
                }
            }
        }
        s
    }

    /// Counts the system's nodes that are dead.
    pub fn dead_nodes(&self) -> usize {
        let cfg = self.transport.iceoryx_config().unwrap();
        let mut n = 0;
        let _ = Node::<Ipc>::list(&cfg, |s| {
            if matches!(s, NodeState::Dead(_)) {
                n += 1;
            }
            CallbackProgression::Continue
        });
        n
    }

    /// The `/dev/shm` entries of this system.
    pub fn shm_entries(&self) -> Vec<String> {
        shm_entries(&self.prefix)
    }

    /// Stops every child (SIGINT, then SIGKILL), cleans up what dead nodes
    /// left, removes the prefix's management file and asserts that nothing
    /// of this system remains in `/dev/shm`.
    pub fn finish(mut self) {
        self.shutdown_children();
        // Nodes killed with SIGKILL leave resources; clean them like a restart would.
        if let Ok(node) = self.transport.node("test-cleanup") {
            node.try_cleanup_dead_nodes();
        }
        for n in shm_entries(&self.prefix) {
            if n.contains("global_mgmt") {
                let _ = std::fs::remove_file(format!("/dev/shm/{n}"));
            }
        }
        let left = shm_entries(&self.prefix);
        for n in &left {
            let _ = std::fs::remove_file(format!("/dev/shm/{n}"));
        }
        let _ = std::fs::remove_dir_all(&self.root);
        assert!(left.is_empty(), "shared memory left in /dev/shm: {left:?}");
    }

    fn shutdown_children(&mut self) {
        for (_, c) in self.children.iter_mut() {
            interrupt_and_wait(c);
        }
        self.children.clear();
    }
}

impl Drop for System {
    fn drop(&mut self) {
        if self.children.is_empty() && !self.root.exists() {
            return; // finished normally
        }
        // A failed test: never leave processes or shared memory behind.
        for (_, c) in self.children.iter_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
        self.children.clear();
        if let Ok(node) = self.transport.node("test-cleanup") {
            node.try_cleanup_dead_nodes();
        }
        // The prefix is unique to this test and process and every process
        // using it is gone, so what is left can go.
        for n in shm_entries(&self.prefix) {
            let _ = std::fs::remove_file(format!("/dev/shm/{n}"));
        }
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

fn interrupt_and_wait(c: &mut Child) -> bool {
    if let Ok(Some(st)) = c.try_wait() {
        return st.success();
    }
    sigint(c.id());
    // A clean shutdown may first finish work in hand (a recorder encodes
    // the frames it queued, about a second each on a loaded machine), so
    // this is generous: it only bounds a child that ignores SIGINT.
    let end = Instant::now() + Duration::from_secs(120);
    while Instant::now() < end {
        if let Ok(Some(st)) = c.try_wait() {
            return st.success();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = c.kill();
    let _ = c.wait();
    false
}

unsafe extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

/// Sends SIGINT to `pid` (what Ctrl-C sends; the binaries' `ctrlc` handler
/// turns it into a clean shutdown).
pub fn sigint(pid: u32) {
    const SIGINT: i32 = 2;
    // SAFETY: kill(2) has no memory effects; a stale pid only yields ESRCH.
    unsafe { kill(pid as i32, SIGINT) };
}

/// Sends SIGUSR1 to `pid` (`ecofusion-driver` toggles its mute on it: the
/// silent-sensor fault).
pub fn sigusr1(pid: u32) {
    const SIGUSR1: i32 = 10;
    // SAFETY: kill(2) has no memory effects; a stale pid only yields ESRCH.
    unsafe { kill(pid as i32, SIGUSR1) };
}

/// `/dev/shm` entries whose name starts with `prefix`.
pub fn shm_entries(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| d.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect::<Vec<_>>())
        .unwrap_or_default()
        .into_iter()
        .filter(|n| n.starts_with(prefix))
        .collect()
}

/// Polls `f` every 10 ms until it returns `Some` or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= end {
            return None;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Waits up to `timeout` until the latest advisory gates both the radar and
/// the lidar and both drivers' statuses say they stopped measuring. `Ok` holds
/// that advisory; `Err` the last one seen (if any) when the time ran out.
pub fn wait_radar_and_lidar_gated(
    adv: &AdvisorySubscriber,
    radar: &StatusSubscriber,
    lidar: &StatusSubscriber,
    timeout: Duration,
) -> Result<ClockGatingAdvisory, Option<ClockGatingAdvisory>> {
    let both = SensorSet::EMPTY.with(Sensor::Radar).with(Sensor::Lidar);
    let mut last: Option<ClockGatingAdvisory> = None;
    let (mut r, mut l): (Option<SensorStatus>, Option<SensorStatus>) = (None, None);
    let off = |s: &Option<SensorStatus>| s.is_some_and(|s| s.measuring == 0);
    wait_for(timeout, || {
        if let Some(a) = adv.try_latest().unwrap() {
            last = Some(a);
        }
        r = radar.try_latest().unwrap().or(r);
        l = lidar.try_latest().unwrap().or(l);
        last.filter(|a| a.gated_set().is_superset(both) && off(&r) && off(&l))
    })
    .ok_or(last)
}

/// The path of binary `bin` of workspace package `package`, built (once per
/// test process) with the same profile as the running test, through cargo
/// itself so it is never stale.
pub fn binary(package: &str, bin: &str) -> PathBuf {
    static BUILT: OnceLock<Mutex<HashMap<String, PathBuf>>> = OnceLock::new();
    let map = BUILT.get_or_init(|| Mutex::new(HashMap::new()));
    let mut map = map.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(p) = map.get(bin) {
        return p.clone();
    }
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let exe = std::env::current_exe().expect("test executable path");
    let release = exe.components().any(|c| c.as_os_str() == "release");
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "--quiet", "--message-format=json", "-p", package, "--bin", bin]);
    if release {
        cmd.arg("--release");
    }
    cmd.current_dir(env!("CARGO_MANIFEST_DIR"));
    let out = cmd.stderr(Stdio::inherit()).output().unwrap_or_else(|e| panic!("run cargo build for {bin}: {e}"));
    assert!(out.status.success(), "cargo build -p {package} --bin {bin} failed");
    let mut path = None;
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(line)
            && v["reason"] == "compiler-artifact"
            && v["target"]["name"] == bin
            && let Some(p) = v["executable"].as_str()
        {
            path = Some(PathBuf::from(p));
        }
    }
    let path = path.unwrap_or_else(|| panic!("cargo did not report the executable of {bin}"));
    map.insert(bin.to_owned(), path.clone());
    path
}

/// Value of radar pixel (x, y) in fixture frame `index`.
pub fn radar_pixel(index: u32, x: usize, y: usize) -> u8 {
    ((x * 7 + y * 13 + index as usize * 31) % 251) as u8
}

/// Value of camera byte `i` in fixture frame `index`.
pub fn camera_byte(index: u32, i: usize) -> u8 {
    ((i * 3 + index as usize * 17) % 253) as u8
}

/// Writes a RADIATE-layout sequence under `dir` (scene `fog`): `radar`
/// radar frames at 4 Hz, `lidar` lidar frames at 10 Hz with `points` points
/// each (x = index, y = point number), `camera` frames per eye at 15 Hz.
/// Pixel values follow [`radar_pixel`] and [`camera_byte`].
pub fn write_sequence(dir: &Path, radar: u32, lidar: u32, camera: u32, points: u32) {
    let t0: u64 = 1_574_859_771_000_000_000;
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("meta.json"), r#"{"name":"fog_test","type":"fog","set":"test"}"#).unwrap();
    let stamps = |sensor: Sensor, n: u32| {
        let mut s = String::new();
        for i in 1..=n {
            let t = t0 + (i as u64 - 1) * sensor.period_ns();
            s.push_str(&format!("Frame: {:06} Time: {}.{:09}\n", i, t / 1_000_000_000, t % 1_000_000_000));
        }
        std::fs::write(dir.join(format!("{}.txt", sensor.radiate_folder())), s).unwrap();
        let folder = dir.join(sensor.radiate_folder());
        std::fs::create_dir_all(&folder).unwrap();
        folder
    };
    let f = stamps(Sensor::Radar, radar);
    for i in 1..=radar {
        let mut px = vec![0u8; 1152 * 1152];
        for y in 0..1152 {
            for x in 0..1152 {
                px[y * 1152 + x] = radar_pixel(i, x, y);
            }
        }
        write_png(&f.join(format!("{i:06}.png")), 1152, 1152, png::ColorType::Grayscale, &px);
    }
    for cam in [Sensor::CameraLeft, Sensor::CameraRight] {
        let f = stamps(cam, camera);
        for i in 1..=camera {
            let px: Vec<u8> = (0..672 * 376 * 3).map(|k| camera_byte(i, k)).collect();
            write_png(&f.join(format!("{i:06}.png")), 672, 376, png::ColorType::Rgb, &px);
        }
    }
    let f = stamps(Sensor::Lidar, lidar);
    for i in 1..=lidar {
        let mut s = String::new();
        for p in 0..points {
            s.push_str(&format!("{}.0,{}.0,0.5,10.0,{}\n", i, p, p % 32));
        }
        std::fs::write(f.join(format!("{i:06}.csv")), s).unwrap();
    }
}

fn write_png(path: &Path, w: u32, h: u32, color: png::ColorType, data: &[u8]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut enc = png::Encoder::new(file, w, h);
    enc.set_color(color);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let mut wr = enc.write_header().unwrap();
    wr.write_image_data(data).unwrap();
    wr.finish().unwrap();
}

/// The shared fixture sequence under `tmp` (pass `env!("CARGO_TARGET_TMPDIR")`),
/// written once (atomically, by rename) and reused: 4 radar, 5 lidar (2000
/// points each) and 6 camera frames.
pub fn fixture_sequence(tmp: &str) -> PathBuf {
    static SEQ: OnceLock<PathBuf> = OnceLock::new();
    SEQ.get_or_init(|| {
        let base = Path::new(tmp).join("ecofusion-fixture-v1");
        let dir = base.join("fog_test");
        if !dir.join("meta.json").is_file() {
            let staging = base.join(format!("staging-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&staging);
            write_sequence(&staging, 4, 5, 6, 2000);
            if std::fs::rename(&staging, &dir).is_err() {
                // Another test process won the race; its copy is identical.
                let _ = std::fs::remove_dir_all(&staging);
            }
        }
        dir
    })
    .clone()
}

/// Writes one line to stderr (visible with `--nocapture`).
pub fn note(msg: &str) {
    let _ = writeln!(std::io::stderr(), "{msg}");
}

/// Byte `i` of blob frame `seq` (what `ecofusion-test-peer blob` writes).
pub fn blob_pattern(seq: u64, i: usize) -> u8 {
    ((i.wrapping_mul(31).wrapping_add(seq as usize * 7) % 256) as u8) ^ ((i >> 12) as u8)
}

/// Whether `[start, end)` lies inside one mapping of this process backed by
/// a `/dev/shm` file whose name starts with `prefix` (from `/proc/self/maps`).
pub fn in_shm_mapping(start: usize, end: usize, prefix: &str) -> Result<String, String> {
    let maps = std::fs::read_to_string("/proc/self/maps").map_err(|e| e.to_string())?;
    for line in maps.lines() {
        let mut it = line.split_whitespace();
        let range = it.next().unwrap_or("");
        let path = it.nth(4).unwrap_or("");
        let Some((a, b)) = range.split_once('-') else { continue };
        let (Ok(a), Ok(b)) = (usize::from_str_radix(a, 16), usize::from_str_radix(b, 16)) else { continue };
        if a <= start && end <= b {
            let shm = format!("/dev/shm/{prefix}");
            return if path.starts_with(&shm) {
                Ok(path.to_owned())
            } else {
                Err(format!("range {start:#x}..{end:#x} lies in mapping `{line}`, not in /dev/shm/{prefix}*"))
            };
        }
    }
    Err(format!("range {start:#x}..{end:#x} lies in no single mapping"))
}

/// Watches the scheduling latency this machine gives a process like the
/// test's drivers, while it runs: a thread that sleeps 1 ms at a time and
/// keeps the worst overshoot of its wake-up. A bound on a real-time reaction
/// of another process (a driver measuring again after an advisory or a lease
/// lapse) adds the worst delay seen over the same interval, so the bound
/// tracks what the machine did at that moment: a process at the same
/// priority waiting for a core waits about as long as this thread does.
/// On an idle machine the worst is well under a millisecond, so a spec
/// violation (a reaction a whole period late) still fails there.
pub struct SchedProbe {
    worst_ns: std::sync::Arc<std::sync::atomic::AtomicU64>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl SchedProbe {
    /// Starts watching.
    pub fn start() -> Self {
        use std::sync::atomic::Ordering;
        let worst_ns = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let thread = {
            let (worst_ns, stop) = (worst_ns.clone(), stop.clone());
            std::thread::spawn(move || {
                let nap = Duration::from_millis(1);
                while !stop.load(Ordering::Relaxed) {
                    let t = Instant::now();
                    std::thread::sleep(nap);
                    let over = t.elapsed().saturating_sub(nap).as_nanos() as u64;
                    worst_ns.fetch_max(over, Ordering::Relaxed);
                }
            })
        };
        SchedProbe { worst_ns, stop, thread: Some(thread) }
    }

    /// Forgets what was seen so far: [`Self::worst`] covers from now on.
    pub fn reset(&self) {
        self.worst_ns.store(0, std::sync::atomic::Ordering::Relaxed);
    }

    /// The longest a wake-up was late since the start or the last reset.
    pub fn worst(&self) -> Duration {
        Duration::from_nanos(self.worst_ns.load(std::sync::atomic::Ordering::Relaxed))
    }

    /// The slack for a reaction of another process over the interval watched:
    /// `fixed` (its own work on an idle machine) plus twice the worst wake-up
    /// delay (one to wake it, one more for a preemption before it stamps the
    /// time it acted).
    pub fn slack(&self, fixed: Duration) -> Duration {
        fixed + 2 * self.worst()
    }
}

impl Drop for SchedProbe {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
