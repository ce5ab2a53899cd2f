//! `cargo xtask bench-check`: the deadline, idle-CPU and memory checks, on
//! real processes (service, four replay drivers at RADIATE rates, a
//! consumer), through `ecofusion-bench-e2e` (crate `ecofusion-benches`).
//!
//! It fails when, for any Table 2 baseline (each single sensor, early fusion,
//! late fusion, EcoFusion at λ_E 0 / 0.01 / 0.05), the end-to-end p99 (cycle
//! start to the consumer's receive; capture to detection is reported beside
//! it, see `ecofusion_benches::e2e` for why it is not the bounded figure)
//! exceeds 100 ms; when the idle service (no
//! frames) uses more than 1 % of a core over 10 s; or when its resident
//! memory after 10 000 cycles is more than 5 % above that after 1 000. The
//! memory run uses a 5 ms cycle period and a single cheap branch
//! (`camera_right`) so 10 000 cycles take minutes, not 17 of them.
//!
//! Prints its table, and writes it with the raw JSON of every run to
//! `target/bench-check/`. Timings are noisy: this is not part of
//! `cargo xtask test`.

use crate::cmd::{self, say};
use crate::{Error, Result, Workspace, io_err};
use ecofusion_benches::baselines::BaselineFlags;
use ecofusion_benches::e2e::{IdleReport, LatencySummary, MemoryReport, SequenceLine, Stats};
use serde::de::DeserializeOwned;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

const STEP: &str = "bench-check";

/// The limits the check enforces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// End-to-end p99, ms.
    pub p99_ms: f64,
    /// Idle CPU, fraction of one core.
    pub idle_cpu: f64,
    /// RSS growth between the memory marks, fraction.
    pub rss_growth: f64,
}

impl Default for Limits {
    /// 100 ms, 1 % of a core, 5 %.
    fn default() -> Self {
        Limits { p99_ms: 100.0, idle_cpu: 0.01, rss_growth: 0.05 }
    }
}

/// Options of `cargo xtask bench-check`.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchCheckArgs {
    /// Model pack (default `models/pack`, else `target/pack-smoke`).
    pub pack: Option<PathBuf>,
    /// Measured cycles per baseline.
    pub cycles: u64,
    /// Idle measurement, seconds.
    pub idle_seconds: f64,
    /// Memory marks (cycles).
    pub memory_marks: [u64; 2],
    /// Only these baselines (labels); empty: all.
    pub only: Vec<String>,
    /// The limits.
    pub limits: Limits,
}

impl Default for BenchCheckArgs {
    fn default() -> Self {
        BenchCheckArgs {
            pack: None,
            cycles: 200,
            idle_seconds: 10.0,
            memory_marks: [1000, 10_000],
            only: Vec::new(),
            limits: Limits::default(),
        }
    }
}

fn pack(ws: &Workspace, a: &BenchCheckArgs) -> Result<PathBuf> {
    let candidates = match &a.pack {
        Some(p) => vec![if p.is_relative() { ws.root().join(p) } else { p.clone() }],
        None => vec![ws.pack(), ws.target().join("pack-smoke")],
    };
    candidates.iter().find(|p| p.join("manifest.json").is_file()).cloned().ok_or_else(|| Error::Missing {
        what: "a model pack".into(),
        path: candidates[0].join("manifest.json"),
        hint: "train one with `cargo xtask train` (smoke: target/pack-smoke) or pass --pack DIR".into(),
    })
}

/// The last line of `out` that reads as a `T` (the bench prints its result
/// as one JSON line), and that line.
fn json<'a, T: DeserializeOwned>(step: &str, out: &'a str) -> Result<(T, &'a str)> {
    out.lines()
        .rev()
        .find_map(|l| serde_json::from_str::<T>(l).ok().map(|v| (v, l)))
        .ok_or_else(|| Error::BenchCheck(format!("{step}: no result line in the output: {}", out.trim())))
}

/// Runs `ecofusion-bench-e2e sub args -- service_args`; its result line and the line as printed.
fn e2e<T: DeserializeOwned>(
    ws: &Workspace,
    sub: &str,
    args: &[String],
    service_args: &[String],
) -> Result<(T, String)> {
    let bin = ws.target().join("release").join("ecofusion-bench-e2e");
    let mut c = Command::new(&bin);
    c.arg(sub).args(args);
    if !service_args.is_empty() {
        c.arg("--").args(service_args);
    }
    say(STEP, format_args!("$ {}", cmd::display(&c)));
    let out = cmd::output(STEP, &mut c)?;
    if crate::interrupted() {
        return Err(Error::Interrupted);
    }
    json(sub, &out).map(|(v, line)| (v, line.to_owned()))
}

fn stat(s: Option<Stats>, pick: fn(&Stats) -> f64) -> f64 {
    s.as_ref().map(pick).unwrap_or(f64::NAN)
}

/// One baseline's verdict line.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Label.
    pub label: String,
    /// The run's result (`ecofusion-bench-e2e latency`).
    pub result: LatencySummary,
}

impl Row {
    /// End-to-end p99, ms (NaN: nothing measured).
    pub fn p99(&self) -> f64 {
        stat(self.result.end_to_end_ms, |s| s.p99)
    }
    /// Whether it meets `limits`.
    pub fn passes(&self, limits: &Limits) -> bool {
        self.p99() <= limits.p99_ms
    }
}

/// The markdown table of the latency rows.
///
/// ```
/// use ecofusion_benches::e2e::{LatencySummary, Stats};
/// use xtask::bench_check::{Limits, Row, table};
/// let stats = |median, p99, max| Some(Stats { n: 200, median, p99, max });
/// let r = Row { label: "late".into(), result: LatencySummary {
///     label: "late".into(), service_args: vec!["--configuration".into(), "radar".into()],
///     frames: 200, seconds: 20.0, missing_cycles: 0, deadline_misses: 1,
///     end_to_end_ms: stats(40.0, 90.0, 120.0), capture_to_detection_ms: stats(80.0, 150.0, 160.0),
///     service_ms: stats(39.0, 89.0, 119.0), service_report: None }};
/// let t = table(&[r], &Limits::default());
/// assert!(t.contains("| late | 200 | 1 | 40.0 | 90.0 | 120.0 | 80.0 | 150.0 | 160.0 | pass |"), "{t}");
/// ```
pub fn table(rows: &[Row], limits: &Limits) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "| baseline | frames | deadline misses | e2e p50 (ms) | e2e p99 (ms) | e2e max (ms) | capture→det p50 (ms) | capture→det p99 (ms) | capture→det max (ms) | p99 ≤ {:.0} ms |",
        limits.p99_ms
    );
    let _ = writeln!(t, "|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let v = &r.result;
        let _ = writeln!(
            t,
            "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {} |",
            r.label,
            v.frames,
            v.deadline_misses,
            stat(v.end_to_end_ms, |s| s.median),
            r.p99(),
            stat(v.end_to_end_ms, |s| s.max),
            stat(v.capture_to_detection_ms, |s| s.median),
            stat(v.capture_to_detection_ms, |s| s.p99),
            stat(v.capture_to_detection_ms, |s| s.max),
            if r.passes(limits) { "pass" } else { "FAIL" }
        );
    }
    t
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(io_err(path))
}

/// Runs the check: build, every baseline, idle, memory; prints the table;
/// fails naming every limit exceeded.
pub fn bench_check(ws: &Workspace, a: &BenchCheckArgs) -> Result<()> {
    let pack = pack(ws, a)?;
    cmd::run(
        STEP,
        cmd::cargo().current_dir(ws.root()).args([
            "build",
            "--release",
            "-p",
            "ecofusion-cli",
            "--bin",
            "ecofusion",
            "-p",
            "ecofusion-drivers",
            "--bin",
            "ecofusion-driver",
            "--bin",
            "ecofusion-sim",
            "-p",
            "ecofusion-benches",
            "--bin",
            "ecofusion-bench-e2e",
        ]),
    )?;
    let out_dir = ws.target().join("bench-check");
    std::fs::create_dir_all(&out_dir).map_err(io_err(&out_dir))?;
    let seq = ws.target().join("bench-data").join("city_s11_6s");
    let seq_args = ["--out".into(), seq.display().to_string(), "--seconds".into(), "6".into()];
    let _: (SequenceLine, String) = e2e(ws, "sequence", &seq_args, &[])?;
    let (baselines, _): (Vec<BaselineFlags>, String) = e2e(ws, "baselines", &[], &[])?;
    let mut raw = String::new();
    let mut rows = Vec::new();
    for b in baselines {
        if !a.only.is_empty() && !a.only.contains(&b.label) {
            continue;
        }
        let args = vec![
            "--pack".into(),
            pack.display().to_string(),
            "--sequence".into(),
            seq.display().to_string(),
            "--label".into(),
            b.label.clone(),
            "--cycles".into(),
            a.cycles.to_string(),
        ];
        let (result, line): (LatencySummary, String) = e2e(ws, "latency", &args, &b.service_args)?;
        let _ = writeln!(raw, "{line}");
        let row = Row { label: b.label, result };
        say(STEP, format_args!("{}: end-to-end p99 {:.1} ms", row.label, row.p99()));
        rows.push(row);
    }
    let eco = vec!["--gate".to_owned(), "attention".to_owned()];
    let idle_args = ["--pack".into(), pack.display().to_string(), "--seconds".into(), a.idle_seconds.to_string()];
    let (idle, line): (IdleReport, String) = e2e(ws, "idle", &idle_args, &eco)?;
    let _ = writeln!(raw, "{line}");
    let marks = format!("{},{}", a.memory_marks[0], a.memory_marks[1]);
    let mem_service: Vec<String> = ["--configuration", "camera_right", "--cycle-ms", "5"].map(String::from).to_vec();
    let mem_args = [
        "--pack".into(),
        pack.display().to_string(),
        "--sequence".into(),
        seq.display().to_string(),
        "--marks".into(),
        marks,
    ];
    let (mem, line): (MemoryReport, String) = e2e(ws, "memory", &mem_args, &mem_service)?;
    let _ = writeln!(raw, "{line}");

    let l = &a.limits;
    let cpu = idle.cpu_fraction;
    let growth = mem.growth();
    let rss = &mem.rss_kib;
    let mut report = format!("EcoFusion bench-check, pack {}\n\n", ws.rel(&pack));
    report.push_str(&table(&rows, l));
    let _ = writeln!(
        report,
        "\nIdle service (`--gate attention`, no frames): {:.2} % of a core over {:.1} s (limit {:.0} %): {}",
        cpu * 100.0,
        idle.seconds,
        l.idle_cpu * 100.0,
        if cpu <= l.idle_cpu { "pass" } else { "FAIL" }
    );
    let _ = writeln!(
        report,
        "Service RSS (`{}`): {} KiB after {} cycles, {} KiB after {} ({:+.2} %, limit {:.0} %; {:.0} s): {}",
        mem_service.join(" "),
        rss.first().copied().unwrap_or(0),
        a.memory_marks[0],
        rss.last().copied().unwrap_or(0),
        a.memory_marks[1],
        growth * 100.0,
        l.rss_growth * 100.0,
        mem.seconds,
        if growth <= l.rss_growth { "pass" } else { "FAIL" }
    );
    println!("{report}");
    write(&out_dir.join("report.md"), &report)?;
    write(&out_dir.join("results.jsonl"), &raw)?;
    say(STEP, format_args!("table and raw results in {}", ws.rel(&out_dir)));

    let mut failed: Vec<String> = rows
        .iter()
        .filter(|r| !r.passes(l))
        .map(|r| format!("{}: end-to-end p99 {:.1} ms > {:.0} ms", r.label, r.p99(), l.p99_ms))
        .collect();
    // Negated so that a NaN measurement fails the check.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(cpu <= l.idle_cpu) {
        failed.push(format!("idle CPU {:.2} % of a core > {:.0} %", cpu * 100.0, l.idle_cpu * 100.0));
    }
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(growth <= l.rss_growth) {
        failed.push(format!("RSS growth {:+.2} % > {:.0} %", growth * 100.0, l.rss_growth * 100.0));
    }
    if failed.is_empty() { Ok(()) } else { Err(Error::BenchCheck(failed.join("; "))) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(end_to_end_ms: Option<Stats>) -> LatencySummary {
        LatencySummary {
            label: "x".into(),
            service_args: vec![],
            frames: 1,
            seconds: 1.0,
            missing_cycles: 0,
            deadline_misses: 0,
            end_to_end_ms,
            capture_to_detection_ms: None,
            service_ms: None,
            service_report: None,
        }
    }

    fn row(p99: f64) -> Row {
        Row { label: "x".into(), result: summary(Some(Stats { n: 1, median: 1.0, p99, max: p99 })) }
    }

    #[test]
    fn verdicts() {
        let l = Limits::default();
        assert!(row(99.9).passes(&l));
        assert!(row(100.0).passes(&l));
        assert!(!row(100.1).passes(&l));
        // A run without figures never passes.
        assert!(!Row { label: "x".into(), result: summary(None) }.passes(&l));
        assert!(table(&[row(150.0)], &l).contains("FAIL"));
    }

    #[test]
    fn json_takes_the_last_line_of_the_type() {
        let out = "noise\n{\"sequence\":\"a\"}\n{\"sequence\":\"b\"}\n{\"other\":1}\n";
        let (v, line) = json::<SequenceLine>("t", out).unwrap();
        assert_eq!((v.sequence.to_str(), line), (Some("b"), "{\"sequence\":\"b\"}"));
        assert!(json::<SequenceLine>("t", "no json here\n{\"other\":1}").is_err());
    }

    #[test]
    fn missing_pack_names_the_fix() {
        let dir = std::env::temp_dir().join(format!("xtask-bench-check-{}", std::process::id()));
        let ws = Workspace::at(&dir);
        let e = pack(&ws, &BenchCheckArgs::default()).unwrap_err().to_string();
        assert!(e.contains("cargo xtask train"), "{e}");
    }
}
