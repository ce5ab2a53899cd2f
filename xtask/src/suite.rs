//! `cargo xtask test`: setup, every Rust test, every Python test and the
//! training smoke run, as named steps. Stops at the first failing step and
//! always ends with a `N passed, N failed` line counting the steps.

use crate::cmd::{self, say};
use crate::train::{self, Profile, TrainArgs};
use crate::{Error, Result, Workspace, setup};
use std::time::{Duration, Instant};

/// How one step ended.
#[derive(Debug)]
pub enum Outcome {
    /// It ran and succeeded.
    Passed,
    /// It ran and failed.
    Failed(Error),
    /// It did not apply (e.g. no Python tests exist yet); says why.
    Skipped(String),
}

/// One step's name, outcome and duration.
#[derive(Debug)]
pub struct StepReport {
    /// The step's name.
    pub name: &'static str,
    /// How it ended.
    pub outcome: Outcome,
    /// Wall time.
    pub elapsed: Duration,
}

/// The reports of the steps that ran.
#[derive(Debug, Default)]
pub struct Summary {
    /// In order.
    pub steps: Vec<StepReport>,
}

impl Summary {
    /// Steps that passed.
    pub fn passed(&self) -> usize {
        self.steps.iter().filter(|s| matches!(s.outcome, Outcome::Passed)).count()
    }
    /// Steps that failed.
    pub fn failed(&self) -> usize {
        self.steps.iter().filter(|s| matches!(s.outcome, Outcome::Failed(_))).count()
    }
    /// The final line: `N passed, N failed`, plus skipped steps when any.
    ///
    /// ```
    /// use xtask::suite::{Outcome, StepReport, Summary};
    /// let mut s = Summary::default();
    /// s.steps.push(StepReport { name: "a", outcome: Outcome::Passed, elapsed: Default::default() });
    /// s.steps.push(StepReport { name: "b", outcome: Outcome::Skipped("n/a".into()), elapsed: Default::default() });
    /// assert_eq!(s.line(), "1 passed, 0 failed (1 skipped: b)");
    /// ```
    pub fn line(&self) -> String {
        let skipped: Vec<&str> =
            self.steps.iter().filter(|s| matches!(s.outcome, Outcome::Skipped(_))).map(|s| s.name).collect();
        let mut line = format!("{} passed, {} failed", self.passed(), self.failed());
        if !skipped.is_empty() {
            line.push_str(&format!(" ({} skipped: {})", skipped.len(), skipped.join(", ")));
        }
        line
    }
    /// A table of every step with its outcome and time, for the end of the run.
    pub fn table(&self) -> String {
        let mut out = String::new();
        for s in &self.steps {
            let what = match &s.outcome {
                Outcome::Passed => "passed".to_owned(),
                Outcome::Failed(e) => format!("FAILED: {e}"),
                Outcome::Skipped(why) => format!("skipped: {why}"),
            };
            out.push_str(&format!("  {:<20} {:>7.1}s  {what}\n", s.name, s.elapsed.as_secs_f64()));
        }
        out
    }
}

/// A step: its name and what it does (`Ok(None)` passed, `Ok(Some(why))`
/// skipped).
type StepFn<'a> = Box<dyn FnOnce() -> Result<Option<String>> + 'a>;

/// Runs `steps` in order until one fails; returns every report so far.
pub fn run_steps(steps: Vec<(&'static str, StepFn<'_>)>) -> Summary {
    let mut summary = Summary::default();
    for (name, f) in steps {
        let t = Instant::now();
        say("test", format_args!("=== {name}"));
        let outcome = match f() {
            Ok(None) => Outcome::Passed,
            Ok(Some(why)) => Outcome::Skipped(why),
            Err(e) => Outcome::Failed(e),
        };
        let stop = matches!(outcome, Outcome::Failed(_));
        summary.steps.push(StepReport { name, outcome, elapsed: t.elapsed() });
        if stop {
            break;
        }
    }
    summary
}

/// Options of `cargo xtask test`.
#[derive(Debug, Clone, Default)]
pub struct TestArgs {
    /// Skip the training smoke run.
    pub no_train: bool,
    /// Skip the steps before this one (the setup steps always run), to
    /// resume after a failure that has been fixed.
    pub from: Option<String>,
    /// Run only this step (the setup steps always run), e.g. to repeat the
    /// demo smoke many times.
    pub only: Option<String>,
    /// The demo smoke uses the release binaries as last built.
    pub no_build: bool,
}

/// The step names of `cargo xtask test`, in order.
pub const STEPS: [&str; 7] =
    ["setup onnxruntime", "setup python", "rust tests", "python tests", "training smoke", "demo smoke", "soak smoke"];

/// Runs the whole suite and prints the summary; `Err` if any step failed
/// (the first failure, already printed).
pub fn test(ws: &Workspace, args: &TestArgs) -> Result<()> {
    let started = Instant::now();
    let steps: Vec<(&'static str, StepFn<'_>)> = vec![
        ("setup onnxruntime", Box::new(|| setup::onnxruntime(ws).map(|_| None))),
        ("setup python", Box::new(|| setup::python_env(ws).map(|_| None))),
        ("rust tests", Box::new(|| rust_tests(ws))),
        ("python tests", Box::new(|| python_tests(ws))),
        ("training smoke", Box::new(move || training_smoke(ws, args))),
        ("demo smoke", Box::new(move || demo_smoke(ws, args))),
        ("soak smoke", Box::new(move || crate::soak::smoke(ws, !args.no_build))),
    ];
    for name in [&args.from, &args.only].into_iter().flatten() {
        if !STEPS.contains(&name.as_str()) {
            return Err(Error::Missing {
                what: format!("a step named `{name}`"),
                path: ws.root().join("xtask/src/suite.rs"),
                hint: format!("the steps are: {}", STEPS.join(", ")),
            });
        }
    }
    let start = args.from.as_deref().and_then(|f| STEPS.iter().position(|s| *s == f)).unwrap_or(0);
    let steps = steps
        .into_iter()
        .enumerate()
        .map(|(i, (name, f))| -> (&'static str, StepFn<'_>) {
            if i >= 2 && i < start {
                (name, Box::new(|| Ok(Some("before --from".to_owned()))))
            } else if i >= 2 && args.only.as_deref().is_some_and(|o| o != name) {
                (name, Box::new(|| Ok(Some("not --only".to_owned()))))
            } else {
                (name, f)
            }
        })
        .collect();
    let summary = run_steps(steps);
    eprintln!("\nxtask test, {:.0}s in all:\n{}", started.elapsed().as_secs_f64(), summary.table());
    println!("{}", summary.line());
    match summary.steps.into_iter().find_map(|s| match s.outcome {
        Outcome::Failed(e) => Some(e),
        _ => None,
    }) {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// What a clean `cargo test --workspace` writes into `target/debug`, with
/// room to spare: 3.3 to 3.4 GiB on the project's 2-core machine under the
/// workspace's dev profile (line tables only, dependencies without
/// debuginfo), 2.0 GiB of it built code in `deps/` and 1.3 GiB incremental
/// state (building the 43 test executables alone, `--no-run`, left 2.1 GiB);
/// with full debuginfo target/debug grew to 8.5 GiB.
pub const RUST_TESTS_NEED_BYTES: u64 = 4 << 30;

/// The free disk `rust tests` still needs given what `target/debug` already
/// holds: a warm build needs little, a clean one all of
/// [`RUST_TESTS_NEED_BYTES`].
///
/// ```
/// use xtask::suite::{rust_tests_need, RUST_TESTS_NEED_BYTES};
/// assert_eq!(rust_tests_need(0), RUST_TESTS_NEED_BYTES);
/// assert_eq!(rust_tests_need(u64::MAX), 0);
/// ```
pub fn rust_tests_need(built_bytes: u64) -> u64 {
    RUST_TESTS_NEED_BYTES.saturating_sub(built_bytes)
}

/// `cargo test --workspace` with `ORT_DYLIB_PATH` set to the cached library,
/// once the target folder's filesystem has room for the build: on a full disk
/// the linker dies with SIGBUS deep in the build, which names nothing.
fn rust_tests(ws: &Workspace) -> Result<Option<String>> {
    let built = setup::tree_bytes(&ws.target().join("debug"));
    setup::ensure_free(
        "rust tests",
        ws.target(),
        rust_tests_need(built),
        "a clean build of the workspace's tests writes there; free space on that filesystem \
         (old clones, `target/`, `models/runs/`) and rerun",
    )?;
    cmd::run(
        "rust tests",
        cmd::cargo().current_dir(ws.root()).env("ORT_DYLIB_PATH", ws.ort_lib()).args(["test", "--workspace"]),
    )?;
    Ok(None)
}

/// `pytest models/tests` in the venv, when there are Python tests.
fn python_tests(ws: &Workspace) -> Result<Option<String>> {
    let dir = ws.root().join("models").join("tests");
    let has_tests = std::fs::read_dir(&dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok()).any(|e| {
                let n = e.file_name();
                let n = n.to_string_lossy();
                n.starts_with("test_") && n.ends_with(".py")
            })
        })
        .unwrap_or(false);
    if !has_tests {
        return Ok(Some(format!("no test_*.py in {}", ws.rel(&dir))));
    }
    // The training smoke test simulates its data; build the simulator first
    // so its build time does not count against that test's time limit.
    let sim = match std::env::var_os(train::SIM_ENV) {
        Some(s) => s.into(),
        None => train::build_simulator(ws)?,
    };
    cmd::run(
        "python tests",
        std::process::Command::new(ws.venv_python())
            .current_dir(ws.root())
            .env("ORT_DYLIB_PATH", ws.ort_lib())
            .env(train::SIM_ENV, sim)
            .args(["-m", "pytest", "-q"])
            .arg(&dir),
    )?;
    Ok(None)
}

/// `cargo xtask train --smoke --out target/pack-smoke`, once the CLI exists.
fn training_smoke(ws: &Workspace, args: &TestArgs) -> Result<Option<String>> {
    if args.no_train {
        return Ok(Some("--no-train".into()));
    }
    if !train::cli_available(ws) {
        return Ok(Some(format!("{} is not importable yet", train::CLI_MODULE)));
    }
    train::train(ws, &TrainArgs { profile: Profile::Smoke, data: None, out: None })?;
    Ok(None)
}

/// A short demo drive (two scene kinds, 4 s each) on the smoke pack: the
/// release binaries, the simulator, the service and the drivers as separate
/// processes, nothing left in `/dev/shm`, the demo's figures within their
/// bounds of `ecofusion eval`'s on the same drive, and a deliberately wrong
/// copy of them flagged (else the step fails). 4 s legs: each scene then has
/// 16 radar frames, enough for its rows to be decided
/// (`demo::compare::decidable`); 2 s legs leave them "too few to decide".
fn demo_smoke(ws: &Workspace, args: &TestArgs) -> Result<Option<String>> {
    let pack = TrainArgs { profile: Profile::Smoke, data: None, out: None }.out_dir(ws);
    if args.no_train && !pack.join("manifest.json").is_file() {
        return Ok(Some(format!("--no-train and no pack in {}", ws.rel(&pack))));
    }
    if !pack.join("manifest.json").is_file() {
        return Ok(Some(format!("no smoke pack in {} (training smoke skipped)", ws.rel(&pack))));
    }
    let demo = crate::demo::DemoArgs {
        pack: Some(pack),
        scenes: vec![ecofusion_types::SceneKind::Fog, ecofusion_types::SceneKind::Motorway],
        seconds: 4.0,
        build: !args.no_build,
        // Its figures must agree with `ecofusion eval` on the same drive,
        // and the comparison must flag figures that do not.
        eval: true,
        require_agreement: true,
        negative_check: true,
        ..Default::default()
    };
    crate::demo::demo(ws, &demo)?;
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_names_match_the_suite() {
        // `--from` validates against STEPS; the suite must use the same names.
        let src = include_str!("suite.rs");
        for name in STEPS {
            assert!(src.contains(&format!("(\"{name}\", Box::new")), "step `{name}` not in the suite");
        }
    }

    #[test]
    fn stops_at_first_failure_and_counts() {
        let ran_after = std::cell::Cell::new(false);
        let steps: Vec<(&'static str, StepFn<'_>)> = vec![
            ("one", Box::new(|| Ok(None))),
            ("two", Box::new(|| Ok(Some("nothing to do".into())))),
            ("three", Box::new(|| Err(Error::Demo("boom".into())))),
            (
                "four",
                Box::new(|| {
                    ran_after.set(true);
                    Ok(None)
                }),
            ),
        ];
        let s = run_steps(steps);
        assert!(!ran_after.get(), "a step after a failure ran");
        assert_eq!((s.passed(), s.failed(), s.steps.len()), (1, 1, 3));
        assert_eq!(s.line(), "1 passed, 1 failed (1 skipped: two)");
        assert!(s.table().contains("FAILED: demo: boom"));
    }
}
