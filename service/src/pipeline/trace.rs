//! The typed record of one cycle: which stages ran, when and for how long,
//! what was decided and which stage overran the deadline; and the
//! [`Monitor`] that sees every cycle's record.
//!
//! A pipeline fills a [`CycleTrace`] as it runs (one [`StageSpan`] per stem,
//! gate, decision, branch and fusion) and returns it in
//! [`CycleOutput::trace`](super::CycleOutput); the serve loop hands every
//! cycle to its monitors, and the benches read the same spans, so every
//! latency figure comes from the one clock the pipeline reads.
//!
//! ```
//! use ecofusion_service::pipeline::trace::{CycleTrace, Stage, StageStats};
//! use ecofusion_types::Branch;
//! let mut t = CycleTrace::start();
//! t.record(Stage::Gate, 0.0, 0.1);
//! t.record(Stage::Branch(Branch::Radar), 0.2, 14.0);
//! t.record(Stage::Fuse, 14.2, 0.3);
//! assert_eq!(t.ms(|s| matches!(s, Stage::Branch(_))), 14.0);
//! let mut stats = StageStats::default();
//! stats.add(&t);
//! assert_eq!(stats.median_ms("branch radar"), Some(14.0));
//! ```

use crate::optimize::{Decision, Exclusion};
use ecofusion_types::manifest::StemKind;
use ecofusion_types::trace::{Excluded, StageKey, StageKind, TraceFrame};
use ecofusion_types::{Branch, Sensor};
use std::collections::{BTreeMap, VecDeque};
use std::time::Instant;

/// One step of a cycle (paper Alg. 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stage {
    /// A stem on one sensor's frame.
    Stem(StemKind, Sensor),
    /// The gate's predicted losses (a learned gate's stems are their own stages).
    Gate,
    /// Candidates and φ* ([`crate::optimize::decide`]).
    Decide,
    /// One branch of φ*: inference, box decoding, projection.
    Branch(Branch),
    /// Weighted boxes fusion.
    Fuse,
}

impl std::fmt::Display for Stage {
    /// `stem Camera@camera_right`, `gate`, `decide`, `branch radar`, `fuse`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stage::Stem(k, s) => write!(f, "stem {k:?}@{}", s.name()),
            Stage::Gate => f.write_str("gate"),
            Stage::Decide => f.write_str("decide"),
            Stage::Branch(b) => write!(f, "branch {}", b.name()),
            Stage::Fuse => f.write_str("fuse"),
        }
    }
}

/// One stage run: when it started (ms after the cycle began) and how long it took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageSpan {
    /// The stage.
    pub stage: Stage,
    /// Start, ms after the cycle's start.
    pub start_ms: f64,
    /// Duration, ms.
    pub ms: f64,
}

/// What one cycle did, in order.
#[derive(Debug, Clone)]
pub struct CycleTrace {
    started: Instant,
    /// The stages that ran, in run order.
    pub stages: Vec<StageSpan>,
    /// The decision, when there was one to make (`None`: no fresh frame).
    pub decision: Option<Decision>,
    /// The stage the deadline terminated, if any.
    pub overrun: Option<Stage>,
    /// The whole cycle, ms.
    pub total_ms: f64,
}

impl Default for CycleTrace {
    fn default() -> Self {
        CycleTrace::start()
    }
}

impl CycleTrace {
    /// An empty trace whose clock starts now.
    pub fn start() -> Self {
        CycleTrace { started: Instant::now(), stages: Vec::new(), decision: None, overrun: None, total_ms: 0.0 }
    }

    /// Appends a stage that started `start_ms` after the cycle and took `ms`.
    pub fn record(&mut self, stage: Stage, start_ms: f64, ms: f64) {
        self.stages.push(StageSpan { stage, start_ms, ms });
    }

    /// Milliseconds from the cycle's start to `t` (0 before it).
    pub fn offset_ms(&self, t: Instant) -> f64 {
        t.saturating_duration_since(self.started).as_secs_f64() * 1e3
    }

    /// Runs `f` as `stage`, recording its span (also when it fails).
    pub fn time<T>(&mut self, stage: Stage, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let out = f();
        let start_ms = t.duration_since(self.started).as_secs_f64() * 1e3;
        self.record(stage, start_ms, t.elapsed().as_secs_f64() * 1e3);
        out
    }

    /// Stops the cycle's clock (sets [`CycleTrace::total_ms`]).
    pub fn finish(&mut self) {
        self.total_ms = self.started.elapsed().as_secs_f64() * 1e3;
    }

    /// Summed duration of the stages `which` selects, ms.
    pub fn ms(&self, which: impl Fn(&Stage) -> bool) -> f64 {
        self.stages.iter().filter(|s| which(&s.stage)).map(|s| s.ms).sum()
    }
}

impl Stage {
    /// The stage as the wire names it ([`StageKey`]).
    pub fn key(&self) -> StageKey {
        match *self {
            Stage::Stem(k, s) => StageKey::stem(StemKind::ALL.iter().position(|x| *x == k).unwrap_or(0) as u32, s),
            Stage::Gate => StageKey::step(StageKind::Gate),
            Stage::Decide => StageKey::step(StageKind::Decide),
            Stage::Branch(b) => StageKey::branch(b),
            Stage::Fuse => StageKey::step(StageKind::Fuse),
        }
    }
}

impl CycleTrace {
    /// The trace as cycle `cycle`'s [`TraceFrame`] on `{ns}/trace` (publish
    /// time left 0 for the publisher). Stages past [`ecofusion_types::trace::MAX_STAGES`]
    /// are left out.
    ///
    /// ```
    /// use ecofusion_service::pipeline::trace::{CycleTrace, Stage};
    /// use ecofusion_types::trace::StageKind;
    /// let mut t = CycleTrace::start();
    /// t.record(Stage::Fuse, 1.0, 0.5);
    /// t.overrun = Some(Stage::Fuse);
    /// let w = t.to_wire(4);
    /// assert_eq!((w.cycle, w.stages().len(), w.decided), (4, 1, 0));
    /// assert_eq!(w.overrun.kind(), Ok(StageKind::Fuse));
    /// ```
    pub fn to_wire(&self, cycle: u64) -> TraceFrame {
        let mut w = TraceFrame { cycle, total_ms: self.total_ms as f32, ..Default::default() };
        for s in &self.stages {
            if w.push(s.stage.key(), s.start_ms as f32, s.ms as f32).is_err() {
                break;
            }
        }
        w.overrun = self.overrun.map_or(StageKey::NONE, |s| s.key());
        if let Some(d) = &self.decision {
            let code = |i: Option<usize>| i.map_or(u32::MAX, |i| i as u32);
            w.decided = 1;
            w.chosen = code(d.chosen);
            w.best = code(d.best);
            w.wanted = code(d.wanted);
            for (i, e) in d.excluded.iter().enumerate() {
                w.set_excluded(i, e.map_or(Excluded::Candidate, Exclusion::wire));
            }
        }
        w
    }
}

impl std::fmt::Display for CycleTrace {
    /// `stem Radar@radar:2.7 gate:0.0 decide:0.0 branch radar:14.6 fuse:0.1`, for logs.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, s) in self.stages.iter().enumerate() {
            if i > 0 {
                f.write_str(" ")?;
            }
            write!(f, "{}:{:.1}", s.stage, s.ms)?;
        }
        Ok(())
    }
}

/// Sees every cycle: the serve loop calls [`Monitor::observe`] after each
/// [`Pipeline::process`](super::Pipeline::process) that returned an output.
pub trait Monitor {
    /// One cycle's input and output (its [`CycleTrace`] in `output.trace`).
    fn observe(&mut self, input: &super::CycleInput<'_>, output: &super::CycleOutput);
}

/// No monitor.
impl Monitor for () {
    fn observe(&mut self, _input: &super::CycleInput<'_>, _output: &super::CycleOutput) {}
}

/// Per-stage durations over the last [`StageStats::WINDOW`] runs of each
/// stage (by [`Stage`]'s display name), runs and deadline overruns counted
/// over all cycles: bounded memory for a service that runs for days.
#[derive(Debug, Clone, Default)]
pub struct StageStats {
    /// By stage (`None`: the whole cycle); named only when read, not per cycle.
    by_stage: BTreeMap<Option<Stage>, (u64, VecDeque<f64>)>,
    cycles: u64,
    overruns: BTreeMap<String, u64>,
}

impl StageStats {
    /// Runs of each stage kept for its median and maximum.
    pub const WINDOW: usize = 4096;

    /// Adds one cycle's trace.
    pub fn add(&mut self, t: &CycleTrace) {
        let mut push = |stage: Option<Stage>, ms: f64| {
            let (n, w) = self.by_stage.entry(stage).or_default();
            *n += 1;
            if w.len() == Self::WINDOW {
                w.pop_front();
            }
            w.push_back(ms);
        };
        for s in &t.stages {
            push(Some(s.stage), s.ms);
        }
        push(None, t.total_ms);
        self.cycles += 1;
        if let Some(o) = t.overrun {
            *self.overruns.entry(o.to_string()).or_default() += 1;
        }
    }

    /// Cycles added.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// Median duration of the stage named `name` (or `cycle`, the whole
    /// cycle) over its window, ms (`None`: it never ran).
    pub fn median_ms(&self, name: &str) -> Option<f64> {
        self.by_stage.iter().find(|(k, _)| row_label(**k) == name).map(|(_, (_, w))| median(w.iter().copied()))
    }

    /// Per stage name (and `cycle`): runs, then median and maximum over the
    /// window, ms.
    pub fn rows(&self) -> Vec<StageRow> {
        let mut rows: Vec<StageRow> = self
            .by_stage
            .iter()
            .map(|(k, (n, w))| StageRow {
                stage: row_label(*k),
                runs: *n,
                median_ms: median(w.iter().copied()),
                max_ms: w.iter().copied().fold(0.0, f64::max),
            })
            .collect();
        rows.sort_by(|a, b| a.stage.cmp(&b.stage));
        rows
    }

    /// Deadline overruns by the stage that overran.
    pub fn overruns(&self) -> &BTreeMap<String, u64> {
        &self.overruns
    }
}

impl Monitor for StageStats {
    fn observe(&mut self, _input: &super::CycleInput<'_>, output: &super::CycleOutput) {
        self.add(&output.trace);
    }
}

/// A [`StageRow`]'s label: the stage's display, or `cycle` for the whole cycle.
fn row_label(s: Option<Stage>) -> String {
    s.map(|s| s.to_string()).unwrap_or_else(|| "cycle".into())
}

/// One line of [`StageStats::rows`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageRow {
    /// The stage's name ([`Stage`]'s display), or `cycle`.
    pub stage: String,
    /// Runs over all cycles.
    pub runs: u64,
    /// Median over the window, ms.
    pub median_ms: f64,
    /// Maximum over the window, ms.
    pub max_ms: f64,
}

fn median(v: impl Iterator<Item = f64>) -> f64 {
    let mut s: Vec<f64> = v.collect();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_bounds_memory_and_counts_every_run() {
        let mut s = StageStats::default();
        for i in 0..(StageStats::WINDOW + 10) {
            let mut t = CycleTrace::start();
            t.record(Stage::Fuse, 0.0, i as f64);
            s.add(&t);
        }
        let fuse = s.rows().into_iter().find(|r| r.stage == "fuse").unwrap();
        assert_eq!(fuse.runs as usize, StageStats::WINDOW + 10);
        assert_eq!(fuse.max_ms, (StageStats::WINDOW + 9) as f64);
        assert_eq!(s.median_ms("fuse"), Some(10.0 + (StageStats::WINDOW as f64 - 1.0) / 2.0));
    }

    #[test]
    fn names_are_the_stage_and_its_subject() {
        assert_eq!(Stage::Stem(StemKind::LidarBev, Sensor::Lidar).to_string(), "stem LidarBev@lidar");
        assert_eq!(Stage::Branch(Branch::RadarLidar).to_string(), "branch radar_lidar");
        assert_eq!(Stage::Gate.to_string(), "gate");
    }

    #[test]
    fn time_records_span_in_order_and_stats_summarise() {
        let mut t = CycleTrace::start();
        let x = t.time(Stage::Gate, || 7);
        assert_eq!(x, 7);
        t.time(Stage::Decide, || ());
        t.overrun = Some(Stage::Fuse);
        t.finish();
        assert_eq!(t.stages.iter().map(|s| s.stage).collect::<Vec<_>>(), vec![Stage::Gate, Stage::Decide]);
        assert!(t.stages[1].start_ms >= t.stages[0].start_ms && t.total_ms >= t.stages[1].start_ms);
        let mut s = StageStats::default();
        s.add(&t);
        s.add(&t);
        let rows = s.rows();
        assert_eq!(rows.iter().map(|r| r.stage.as_str()).collect::<Vec<_>>(), vec!["cycle", "decide", "gate"]);
        assert!(rows.iter().all(|r| r.runs == 2));
        assert_eq!(s.overruns().get("fuse"), Some(&2));
        assert_eq!(s.cycles(), 2);
        assert_eq!(s.median_ms("branch radar"), None);
    }
}
