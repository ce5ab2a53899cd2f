//! Child processes of the demo: each in its own process group (so a Ctrl-C
//! in the terminal reaches only xtask, which then stops them in order), each
//! told by the kernel to terminate if xtask itself dies, stopped with SIGINT
//! and, after a grace period, SIGKILL.

use crate::{Error, Result};
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Index of a child in its [`Supervisor`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChildId(usize);

/// How a child ended when it was stopped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Stopped {
    /// It had already exited by itself.
    Exited(ExitStatus),
    /// It exited after SIGINT.
    Interrupted(ExitStatus),
    /// It ignored SIGINT for the grace period and was killed.
    Killed,
}

struct Proc {
    name: String,
    child: Child,
    log: Option<PathBuf>,
    status: Option<ExitStatus>,
}

/// The demo's children, stopped in reverse start order on [`Supervisor::stop_all`]
/// or drop.
#[derive(Default)]
pub struct Supervisor {
    procs: Vec<Proc>,
}

/// Prepares `cmd` to run supervised: own process group, SIGTERM when the
/// parent dies, stdin closed.
fn isolate(cmd: &mut Command) {
    cmd.stdin(Stdio::null()).process_group(0);
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

impl Supervisor {
    /// An empty supervisor.
    pub fn new() -> Self {
        Self::default()
    }

    /// Starts `cmd` as `name` with stdout and stderr appended to `log`.
    pub fn spawn_logged(&mut self, name: &str, mut cmd: Command, log: &Path) -> Result<ChildId> {
        let open = |p: &Path| {
            File::options().create(true).append(true).open(p).map_err(|source| Error::Io { path: p.into(), source })
        };
        let out = open(log)?;
        let err = out.try_clone().map_err(|source| Error::Io { path: log.into(), source })?;
        cmd.stdout(out).stderr(err);
        self.start(name, cmd, Some(log.to_path_buf())).map(|(id, _)| id)
    }

    /// Starts `cmd` as `name` with the output it was given (the caller set
    /// its stdout and stderr).
    pub fn spawn_with_output(&mut self, name: &str, cmd: Command) -> Result<ChildId> {
        self.start(name, cmd, None).map(|(id, _)| id)
    }

    /// Starts `cmd` as `name` with stderr appended to `log` and stdout read
    /// line by line into the returned channel (closed when the child's
    /// stdout closes).
    pub fn spawn_piped(
        &mut self,
        name: &str,
        mut cmd: Command,
        log: &Path,
    ) -> Result<(ChildId, mpsc::Receiver<String>)> {
        let err = File::options()
            .create(true)
            .append(true)
            .open(log)
            .map_err(|source| Error::Io { path: log.into(), source })?;
        cmd.stdout(Stdio::piped()).stderr(err);
        let (id, child) = self.start(name, cmd, Some(log.to_path_buf()))?;
        let stdout = child.stdout.take().ok_or_else(|| Error::Demo(format!("{name}: no stdout pipe")))?;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Ok((id, rx))
    }

    fn start(&mut self, name: &str, mut cmd: Command, log: Option<PathBuf>) -> Result<(ChildId, &mut Child)> {
        isolate(&mut cmd);
        let line = crate::cmd::display(&cmd);
        crate::cmd::say("demo", format_args!("start {name}: {line}"));
        let child =
            cmd.spawn().map_err(|source| Error::Spawn { step: format!("demo {name}"), command: line, source })?;
        self.procs.push(Proc { name: name.to_owned(), child, log, status: None });
        let id = ChildId(self.procs.len() - 1);
        Ok((id, &mut self.procs[id.0].child))
    }

    /// The child's name.
    pub fn name(&self, id: ChildId) -> &str {
        &self.procs[id.0].name
    }

    /// The child's process id.
    pub fn pid(&self, id: ChildId) -> u32 {
        self.procs[id.0].child.id()
    }

    /// The child's log file, if it has one.
    pub fn log(&self, id: ChildId) -> Option<&Path> {
        self.procs[id.0].log.as_deref()
    }

    /// The exit status, if the child has exited (reaps it).
    pub fn exited(&mut self, id: ChildId) -> Option<ExitStatus> {
        let p = &mut self.procs[id.0];
        if p.status.is_none() {
            p.status = p.child.try_wait().ok().flatten();
        }
        p.status
    }

    /// Waits up to `timeout` for the child to exit by itself.
    pub fn wait_timeout(&mut self, id: ChildId, timeout: Duration) -> Option<ExitStatus> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(s) = self.exited(id) {
                return Some(s);
            }
            if Instant::now() >= until {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stops the child: SIGINT, then SIGKILL after `grace`. A zero grace
    /// kills at once, without SIGINT: a SIGINT it could not wait for would
    /// only race the kill (the child dying of either, by chance).
    pub fn stop(&mut self, id: ChildId, grace: Duration) -> Stopped {
        if let Some(s) = self.exited(id) {
            return Stopped::Exited(s);
        }
        if !grace.is_zero() {
            let pid = self.pid(id) as libc::pid_t;
            // SAFETY: plain syscall on a child we have not reaped, so the pid is ours.
            unsafe { libc::kill(pid, libc::SIGINT) };
            if let Some(s) = self.wait_timeout(id, grace) {
                return Stopped::Interrupted(s);
            }
        }
        let p = &mut self.procs[id.0];
        let _ = p.child.kill();
        p.status = p.child.wait().ok();
        Stopped::Killed
    }

    /// Stops every child still running, newest first; returns `(name, how)`
    /// for each child that had to be stopped.
    pub fn stop_all(&mut self, grace: Duration) -> Vec<(String, Stopped)> {
        let mut out = Vec::new();
        for i in (0..self.procs.len()).rev() {
            let id = ChildId(i);
            if self.exited(id).is_none() {
                let how = self.stop(id, grace);
                out.push((self.procs[i].name.clone(), how));
            }
        }
        out
    }

    /// Every child, with its exit status if it has exited.
    pub fn children(&mut self) -> Vec<(String, Option<ExitStatus>)> {
        (0..self.procs.len()).map(|i| (self.procs[i].name.clone(), self.exited(ChildId(i)))).collect()
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.stop_all(Duration::from_secs(2));
    }
}

/// The last `n` lines of a log file, for error messages.
pub fn tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn log(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("xtask-sup-{name}-{}.log", std::process::id()))
    }

    fn sleep30() -> Command {
        let mut c = Command::new("sleep");
        c.arg("30");
        c
    }

    /// Running (not a zombie: PID 1 here may not reap orphans).
    fn alive(pid: u32) -> bool {
        match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
            Ok(stat) => stat.rsplit_once(") ").is_some_and(|(_, rest)| !rest.starts_with('Z')),
            Err(_) => false,
        }
    }

    #[test]
    fn sigint_then_sigkill() {
        let mut s = Supervisor::new();
        let l = log("stop");
        let polite = s.spawn_logged("polite", sleep30(), &l).unwrap();
        let mut stubborn = Command::new("sh");
        stubborn.args(["-c", "trap '' INT; echo ready; sleep 30"]);
        let (stubborn, rx) = s.spawn_piped("stubborn", stubborn, &l).unwrap();
        assert_eq!(rx.recv_timeout(Duration::from_secs(5)).unwrap(), "ready");
        let pids = [s.pid(polite), s.pid(stubborn)];
        assert!(matches!(s.stop(polite, Duration::from_secs(5)), Stopped::Interrupted(_)));
        let t = Instant::now();
        assert_eq!(s.stop(stubborn, Duration::from_millis(300)), Stopped::Killed);
        assert!(t.elapsed() < Duration::from_secs(5));
        assert!(pids.iter().all(|&p| !alive(p)));
        let _ = std::fs::remove_file(l);
    }

    #[test]
    fn drop_stops_everything_and_exited_children_are_reported() {
        let l = log("drop");
        let pid;
        {
            let mut s = Supervisor::new();
            let quick = s.spawn_logged("quick", Command::new("true"), &l).unwrap();
            let slow = s.spawn_logged("slow", sleep30(), &l).unwrap();
            pid = s.pid(slow);
            assert!(s.wait_timeout(quick, Duration::from_secs(5)).unwrap().success());
            assert!(matches!(s.stop(quick, Duration::ZERO), Stopped::Exited(_)));
            assert!(s.exited(slow).is_none());
        }
        assert!(!alive(pid), "drop left a child running");
        let _ = std::fs::remove_file(l);
    }

    #[test]
    fn children_die_with_the_parent() {
        // A middle process (sh) starts a supervised-style child and is then
        // killed: the kernel must deliver SIGTERM to the grandchild.
        let l = log("orphan");
        let mut s = Supervisor::new();
        let exe = std::env::current_exe().unwrap();
        let mut mid = Command::new(exe);
        mid.args(["--exact", "demo::supervisor::tests::orphan_helper", "--nocapture", "--ignored"]);
        mid.env("XTASK_ORPHAN_HELPER", &l);
        let (mid_id, rx) = s.spawn_piped("mid", mid, &l).unwrap();
        let grandchild: u32 = loop {
            let line = rx.recv_timeout(Duration::from_secs(20)).expect("helper printed no pid");
            if let Some(p) = line.strip_prefix("grandchild ") {
                break p.trim().parse().unwrap();
            }
        };
        assert!(alive(grandchild));
        let _ = s.stop(mid_id, Duration::ZERO); // SIGKILL at once
        let t = Instant::now();
        while alive(grandchild) && t.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(!alive(grandchild), "grandchild outlived its parent");
        let _ = std::fs::remove_file(l);
    }

    /// Run by `children_die_with_the_parent` in a child process.
    #[test]
    #[ignore = "helper process of children_die_with_the_parent"]
    fn orphan_helper() {
        let Some(log) = std::env::var_os("XTASK_ORPHAN_HELPER") else {
            return;
        };
        let mut s = Supervisor::new();
        let id = s.spawn_logged("sleeper", sleep30(), Path::new(&log)).unwrap();
        println!("grandchild {}", s.pid(id));
        std::mem::forget(s); // never stop it ourselves: only the kernel may
        std::thread::sleep(Duration::from_secs(30));
    }
}
