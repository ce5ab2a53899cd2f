//! Running programs as named steps: print the command, run it with the
//! terminal attached, turn failure into an [`Error`] naming step and command.

use crate::{Error, Result};
use std::ffi::OsStr;
use std::path::PathBuf;
use std::process::{Command, Stdio};

/// The command line of `cmd` as a shell would show it (arguments with
/// spaces or quotes are single-quoted).
///
/// ```
/// let mut c = std::process::Command::new("pip");
/// c.args(["download", "onnxruntime==1.31.1", "a b"]);
/// assert_eq!(xtask::cmd::display(&c), "pip download onnxruntime==1.31.1 'a b'");
/// ```
pub fn display(cmd: &Command) -> String {
    std::iter::once(cmd.get_program()).chain(cmd.get_args()).map(quote).collect::<Vec<_>>().join(" ")
}

fn quote(s: &OsStr) -> String {
    let s = s.to_string_lossy();
    let plain = !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_=./:,+@%".contains(c));
    if plain { s.into_owned() } else { format!("'{}'", s.replace('\'', r"'\''")) }
}

/// Prints a progress line for `step`.
pub fn say(step: &str, msg: impl std::fmt::Display) {
    eprintln!("xtask: [{step}] {msg}");
}

/// Runs `cmd` to completion with inherited stdio; fails unless it exits 0.
/// A Ctrl-C during the run turns into [`Error::Interrupted`].
pub fn run(step: &str, cmd: &mut Command) -> Result<()> {
    let line = display(cmd);
    say(step, format_args!("$ {line}"));
    let mut child = cmd.spawn().map_err(|source| Error::Spawn { step: step.into(), command: line.clone(), source })?;
    // Wait, passing an interrupt on: a Ctrl-C in a terminal reaches the child
    // too, but a SIGINT or SIGTERM sent to xtask alone would not.
    let mut forwarded = false;
    let status = loop {
        match child.try_wait() {
            Ok(Some(status)) => break status,
            Ok(None) => {}
            Err(source) => return Err(Error::Spawn { step: step.into(), command: line, source }),
        }
        if crate::interrupted() && !forwarded {
            // SAFETY: plain syscall on our own, not yet reaped child.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
            forwarded = true;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    if crate::interrupted() {
        return Err(Error::Interrupted);
    }
    if !status.success() {
        return Err(Error::Failed { step: step.into(), command: line, status, detail: String::new() });
    }
    Ok(())
}

/// Runs `cmd` quietly and returns whether it exited 0 (`false` as well when
/// it cannot start). For probes such as "does this module import".
pub fn probe(cmd: &mut Command) -> bool {
    cmd.stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
}

/// Runs `cmd` quietly and returns its stdout; fails (with its stderr in the
/// message's command) unless it exits 0.
pub fn output(step: &str, cmd: &mut Command) -> Result<String> {
    let line = display(cmd);
    let out = cmd.stdin(Stdio::null()).output().map_err(|source| Error::Spawn {
        step: step.into(),
        command: line.clone(),
        source,
    })?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(Error::Failed {
            step: step.into(),
            command: line,
            status: out.status,
            detail: format!("; its stderr: {}", err.trim()),
        });
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The cargo that runs this xtask (`$CARGO`), or `cargo` from `PATH`.
pub fn cargo() -> Command {
    Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()))
}

/// The system interpreter used to create the venv and to fetch wheels
/// (`$XTASK_PYTHON`, else `python3` from `PATH`).
pub fn system_python() -> PathBuf {
    std::env::var_os("XTASK_PYTHON").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("python3"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failure_names_step_and_command() {
        let mut c = Command::new("sh");
        c.args(["-c", "exit 3"]);
        let e = run("unit", &mut c).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("step `unit` failed"), "{msg}");
        assert!(msg.contains("sh -c 'exit 3'"), "{msg}");
        assert!(msg.contains('3'), "{msg}");
    }

    #[test]
    fn missing_program_is_a_spawn_error() {
        let e = run("unit", &mut Command::new("definitely-not-a-program-xtask")).unwrap_err();
        assert!(matches!(e, Error::Spawn { .. }), "{e}");
        assert!(e.to_string().contains("definitely-not-a-program-xtask"));
    }

    #[test]
    fn output_and_probe() {
        let mut c = Command::new("sh");
        c.args(["-c", "echo hi"]);
        assert_eq!(output("unit", &mut c).unwrap(), "hi\n");
        let mut bad = Command::new("sh");
        bad.args(["-c", "echo oops >&2; exit 1"]);
        let e = output("unit", &mut bad).unwrap_err().to_string();
        assert!(e.contains("oops"), "{e}");
        assert!(probe(Command::new("true").arg("x")));
        assert!(!probe(&mut Command::new("false")));
    }

    #[test]
    fn quoting() {
        assert_eq!(quote(OsStr::new("it's")), r"'it'\''s'");
        assert_eq!(quote(OsStr::new("")), "''");
    }
}
