//! `cargo xtask demo` interrupted at any moment (SIGINT, as Ctrl-C sends)
//! leaves no process and no shared-memory file behind; a run left alone ends
//! by itself, also leaving nothing. Real processes throughout: the xtask
//! binary, the release `ecofusion`, `ecofusion-driver` and `ecofusion-sim`,
//! on the committed tiny fixture pack.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use xtask::Workspace;
use xtask::demo::Isolation;

struct Demo {
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
}

impl Demo {
    /// Starts the demo; `build: false` reuses the release binaries the first
    /// run built (others may be editing the tree: a rebuild per run would be
    /// slow and could fail on their half-written code).
    fn start(build: bool) -> Demo {
        let ws = Workspace::locate();
        let pack = ws.root().join("service/tests/fixtures/tiny-pack");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_xtask"));
        cmd.args(["demo", "--scenes", "fog,night", "--seconds", "2", "--pack"]).arg(pack);
        if !build {
            cmd.arg("--no-build");
        }
        let mut child =
            cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("start xtask demo");
        let lines = Arc::new(Mutex::new(Vec::new()));
        for stream in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let lines = lines.clone();
            std::thread::spawn(move || {
                for l in BufReader::new(stream).lines().map_while(Result::ok) {
                    lines.lock().unwrap().push(l);
                }
            });
        }
        Demo { child, lines }
    }

    fn output(&self) -> String {
        self.lines.lock().unwrap().join("\n")
    }

    /// Waits until a line containing `marker` appears (or the demo exits).
    fn wait_for(&mut self, marker: &str, timeout: Duration) {
        let t = Instant::now();
        while !self.lines.lock().unwrap().iter().any(|l| l.contains(marker)) {
            if let Ok(Some(s)) = self.child.try_wait() {
                panic!("demo exited ({s}) before `{marker}`:\n{}", self.output());
            }
            assert!(t.elapsed() < timeout, "no `{marker}` within {timeout:?}:\n{}", self.output());
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn interrupt(&self) {
        // SAFETY: plain syscall on our own, not yet reaped child.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGINT) };
    }

    fn wait(&mut self, timeout: Duration) -> (ExitStatus, Isolation, String) {
        let t = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if t.elapsed() > timeout {
                let _ = self.child.kill();
                panic!("demo did not end within {timeout:?}:\n{}", self.output());
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        std::thread::sleep(Duration::from_millis(100)); // let the reader threads finish
        (status, Isolation::for_pid(self.child.id()), self.output())
    }
}

impl Drop for Demo {
    /// A failed assertion must not leave the demo running.
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            self.interrupt();
            std::thread::sleep(Duration::from_secs(5));
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Processes (not zombies) whose environment carries the demo's prefix.
fn processes_with(prefix: &str) -> Vec<String> {
    let needle = format!("ECOFUSION_IOX_PREFIX={prefix}");
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().filter_map(Result::ok) {
        let p = e.path();
        let Ok(env) = std::fs::read(p.join("environ")) else { continue };
        let zombie = std::fs::read_to_string(p.join("stat"))
            .ok()
            .and_then(|s| s.rsplit_once(") ").map(|(_, r)| r.starts_with('Z')))
            .unwrap_or(true);
        if !zombie && env.split(|&b| b == 0).any(|kv| kv == needle.as_bytes()) {
            let cmd = std::fs::read_to_string(p.join("cmdline")).unwrap_or_default().replace('\0', " ");
            found.push(format!("{}: {cmd}", p.display()));
        }
    }
    found
}

fn assert_nothing_left(iso: &Isolation, out: &str) {
    let procs = processes_with(&iso.prefix);
    assert!(procs.is_empty(), "processes left running: {procs:?}\n{out}");
    assert_eq!(iso.leftovers(), Vec::<PathBuf>::new(), "shared memory left behind\n{out}");
    assert!(!iso.root.exists(), "iceoryx2 root {} left behind\n{out}", iso.root.display());
}

#[test]
fn demo_ends_by_itself_and_any_interrupt_leaves_nothing() {
    // Left alone (this also builds the release binaries and the drive once).
    let mut demo = Demo::start(true);
    let (status, iso, out) = demo.wait(Duration::from_secs(1800));
    assert!(status.success(), "demo failed ({status}):\n{out}");
    assert!(out.contains("summary:") && out.contains("nothing left in /dev/shm"), "{out}");
    assert_nothing_left(&iso, &out);

    // Interrupted: during setup, while the service loads, at the start
    // of the first leg, mid-leg, and during the second leg.
    let moments: [(&str, u64); 5] =
        [("[demo] pack", 0), ("start service", 0), ("] scene fog", 0), ("] scene fog", 900), ("] scene night", 400)];
    for (marker, after_ms) in moments {
        let mut demo = Demo::start(false);
        demo.wait_for(marker, Duration::from_secs(120));
        std::thread::sleep(Duration::from_millis(after_ms));
        demo.interrupt();
        let (status, iso, out) = demo.wait(Duration::from_secs(60));
        assert_eq!(status.code(), Some(130), "interrupt at `{marker}` + {after_ms} ms: demo ended {status}:\n{out}");
        assert_nothing_left(&iso, &out);
    }
}
