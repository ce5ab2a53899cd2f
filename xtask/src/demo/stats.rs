//! Summaries of what the service publishes, from `ecofusion echo detections`
//! JSON lines: one line per second while the drive runs, totals at the end.

use ecofusion_drivers::replay::DriverReport;
use ecofusion_service::echo::line::{DetectionLine, PerSensor, StatusLine, TraceLine};
use ecofusion_service::fuse::BoxDet;
use ecofusion_types::{BranchSet, SceneKind, Sensor, SensorSet};
use std::collections::BTreeMap;
use std::fmt;
use std::fmt::Write as _;

/// The fields of one published `DetectionFrame` the demo shows.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Cycle {
    /// Service cycle number.
    pub cycle: u64,
    /// The driving context, if known.
    pub scene: Option<SceneKind>,
    /// The branches run.
    pub branches: BranchSet,
    /// Sensors gated during the cycle.
    pub gated: SensorSet,
    /// Predicted fusion loss of the chosen configuration.
    pub predicted_loss: Option<f64>,
    /// Energy of the chosen configuration, joules.
    pub energy_j: Option<f64>,
    /// Cycle start to publish, milliseconds.
    pub latency_ms: Option<f64>,
    /// Whether the deadline was met.
    pub deadline_met: bool,
    /// Number of fused boxes.
    pub detections: usize,
    /// Sensors whose frames the cycle used.
    pub used: SensorSet,
    /// Sensors whose fresh frame the cycle was offered (`sensors_fresh`);
    /// `None` when the service does not say (older binaries). A sensor
    /// neither offered nor gated was stale or missing.
    pub fresh: Option<SensorSet>,
    /// The leg whose recording the used frames came from, and its scene
    /// kind, as [`super::truth::DriveTruth::locate`] finds them (set by the
    /// demo when it reads the cycle; `None` without a located frame).
    pub frame_leg: Option<(usize, SceneKind)>,
    /// Recording time of each used sensor's frame (the replay driver sets
    /// it from the sequence's timestamp file), by [`Sensor::index`]; 0 where
    /// none was used. Finds the frame's ground truth ([`super::truth`]).
    pub source_time_ns: [u64; 4],
    /// Capture time (`CLOCK_MONOTONIC` ns) of each used sensor's frame, by
    /// [`Sensor::index`]; 0 where none was used. Tells which leg's drivers
    /// measured it.
    pub capture_time_ns: [u64; 4],
    /// The fused boxes (right-camera pixels), as the service published them.
    pub boxes: Vec<BoxDet>,
}

impl Cycle {
    /// Reads one `ecofusion echo detections` line (a [`DetectionLine`]);
    /// `None` for a line that is not one.
    ///
    /// ```
    /// use ecofusion_service::echo::detection_line;
    /// use ecofusion_types::{Branch, DetectionFrame, SceneKind, Sensor, SensorSet};
    /// use xtask::demo::stats::Cycle;
    /// let f = DetectionFrame {
    ///     cycle: 3, scene: SceneKind::Fog as u32, branch_mask: 0b1001,
    ///     sensors_gated: SensorSet::EMPTY.with(Sensor::Radar).bits(), deadline_met: 1, ..Default::default()
    /// };
    /// let c = Cycle::parse(&detection_line(&f)).unwrap();
    /// assert_eq!(c.scene, Some(SceneKind::Fog));
    /// assert!(c.branches.contains(Branch::Lidar));
    /// assert!(c.gated.contains(Sensor::Radar));
    /// assert!(c.deadline_met);
    /// assert!(Cycle::parse("not json").is_none());
    /// ```
    pub fn parse(line: &str) -> Option<Cycle> {
        let l: DetectionLine = serde_json::from_str(line).ok()?;
        let per_sensor = |m: &PerSensor| Sensor::ALL.map(|s| m.get(&s).copied().flatten().unwrap_or(0));
        let set = |v: &[Sensor]| v.iter().copied().collect::<SensorSet>();
        Some(Cycle {
            cycle: l.cycle,
            scene: l.scene,
            branches: l.branches,
            gated: set(&l.sensors_gated),
            predicted_loss: l.predicted_loss.map(f64::from),
            energy_j: l.energy_j.map(f64::from),
            latency_ms: l.latency_ms.map(f64::from),
            deadline_met: l.deadline_met,
            detections: l.detections.len(),
            used: set(&l.sensors_used),
            fresh: Some(set(&l.sensors_fresh)),
            frame_leg: None,
            source_time_ns: per_sensor(&l.source_time_ns),
            capture_time_ns: per_sensor(&l.capture_time_ns),
            // A box with a coordinate or score that is not finite is dropped.
            boxes: l
                .detections
                .iter()
                .filter_map(|d| {
                    let c = |i: usize| d.bbox[i].map(f64::from);
                    Some(BoxDet { bbox: [c(0)?, c(1)?, c(2)?, c(3)?], score: f64::from(d.score?), label: d.label })
                })
                .collect(),
        })
    }
}

/// Names of a branch set, `+`-joined, or `none`.
pub fn branch_names(b: BranchSet) -> String {
    b.to_string()
}

/// Names of a sensor set, `+`-joined, or `none`.
pub fn sensor_names(s: SensorSet) -> String {
    let v: Vec<&str> = s.iter().map(Sensor::name).collect();
    if v.is_empty() { "none".into() } else { v.join("+") }
}

/// The `q` quantile (0..=1) of `xs` by nearest rank; `None` when empty.
///
/// ```
/// assert_eq!(xtask::demo::stats::quantile(&[3.0, 1.0, 2.0], 0.5), Some(2.0));
/// assert_eq!(xtask::demo::stats::quantile(&[], 0.5), None);
/// ```
pub fn quantile(xs: &[f64], q: f64) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some(v[rank - 1])
}

/// Cycles seen over some span (a second, or the whole drive).
#[derive(Debug, Clone, Default)]
pub struct Window {
    cycles: Vec<Cycle>,
}

impl Window {
    /// Adds a cycle.
    pub fn push(&mut self, c: Cycle) {
        self.cycles.push(c);
    }
    /// Number of cycles.
    pub fn len(&self) -> usize {
        self.cycles.len()
    }
    /// Whether no cycle was seen.
    pub fn is_empty(&self) -> bool {
        self.cycles.is_empty()
    }
    /// Cycles that missed the deadline.
    pub fn misses(&self) -> usize {
        self.cycles.iter().filter(|c| !c.deadline_met).count()
    }
    /// Sum of the chosen configurations' energy, joules.
    pub fn energy_j(&self) -> f64 {
        self.cycles.iter().filter_map(|c| c.energy_j).sum()
    }
    /// Latency quantile, ms.
    pub fn latency_ms(&self, q: f64) -> Option<f64> {
        quantile(&self.cycles.iter().filter_map(|c| c.latency_ms).collect::<Vec<_>>(), q)
    }
    /// The branch set run most often.
    pub fn usual_branches(&self) -> BranchSet {
        let mut n: BTreeMap<u32, usize> = BTreeMap::new();
        for c in &self.cycles {
            *n.entry(c.branches.bits()).or_default() += 1;
        }
        n.into_iter().max_by_key(|&(_, k)| k).map(|(b, _)| BranchSet::from_bits(b)).unwrap_or_default()
    }
    /// Cycles per scene kind.
    pub fn per_scene(&self) -> BTreeMap<SceneKind, Window> {
        let mut m: BTreeMap<SceneKind, Window> = BTreeMap::new();
        for c in &self.cycles {
            if let Some(s) = c.scene {
                m.entry(s).or_default().push(c.clone());
            }
        }
        m
    }
    /// The newest cycle.
    pub fn last(&self) -> Option<&Cycle> {
        self.cycles.last()
    }
    /// Cycles that used at least one sensor's frame. A cycle without any
    /// fresh frame runs nothing, as late fusion would not either, so energy
    /// per cycle and savings against late fusion count these only.
    pub fn active(&self) -> usize {
        self.cycles.iter().filter(|c| !c.used.is_empty()).count()
    }
    /// Mean predicted loss of the cycles that report one.
    pub fn mean_predicted_loss(&self) -> Option<f64> {
        let v: Vec<f64> = self.cycles.iter().filter_map(|c| c.predicted_loss).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }
    /// The cycles, oldest first.
    pub fn cycles(&self) -> &[Cycle] {
        &self.cycles
    }
    /// How often each branch set was run, by its name (`radar+lidar`, `none`).
    pub fn branch_counts(&self) -> BTreeMap<String, usize> {
        let mut n = BTreeMap::new();
        for c in &self.cycles {
            *n.entry(branch_names(c.branches)).or_default() += 1;
        }
        n
    }
}

/// One line of the live view: a second's cycles, with late fusion's energy
/// per cycle (from the pack's profile) for comparison.
pub struct SecondLine<'a> {
    /// Seconds since the drive began.
    pub t_s: f64,
    /// That second's cycles.
    pub window: &'a Window,
    /// Late fusion's energy per cycle, if known.
    pub late_j: Option<f64>,
}

impl fmt::Display for SecondLine<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let w = self.window;
        write!(f, "[{:>5.1}s] ", self.t_s)?;
        let Some(last) = w.last() else {
            return write!(f, "no detections published");
        };
        let scene = last.scene.map_or("unknown", SceneKind::name);
        write!(
            f,
            "{scene:<8} {:>2} cycles  branches {:<24} gated {:<12}",
            w.len(),
            branch_names(w.usual_branches()),
            sensor_names(last.gated)
        )?;
        let n = w.len() as f64;
        write!(f, " E {:.3} J/cycle", w.energy_j() / n)?;
        if let Some(l) = self.late_j {
            write!(f, " (late {l:.3})")?;
        }
        if let (Some(p50), Some(p99)) = (w.latency_ms(0.5), w.latency_ms(0.99)) {
            write!(f, "  latency p50 {p50:.1} p99 {p99:.1} ms")?;
        }
        write!(f, "  misses {}  boxes {}", w.misses(), last.detections)
    }
}

/// The service's per-cycle traces as the demo saw them (`ecofusion echo
/// trace`): every stage's durations, which stage the deadline cut short, and
/// how often each reason left a configuration out.
///
/// ```
/// use ecofusion_service::echo::line::TraceLine;
/// use ecofusion_types::trace::{StageKey, TraceFrame};
/// use ecofusion_types::Branch;
/// use xtask::demo::stats::TraceStats;
/// let mut t = TraceFrame { cycle: 1, ..Default::default() };
/// t.push(StageKey::branch(Branch::Radar), 0.0, 14.0).unwrap();
/// let mut s = TraceStats::default();
/// assert!(s.push_line(&serde_json::to_string(&TraceLine::from(&t)).unwrap()));
/// assert!(!s.push_line("not json"));
/// assert_eq!(s.median_ms("branch radar"), Some(14.0));
/// ```
#[derive(Debug, Clone, Default)]
pub struct TraceStats {
    /// Cycles traced.
    pub cycles: u64,
    /// Durations by stage name, ms, in arrival order.
    pub stages: BTreeMap<String, Vec<f32>>,
    /// Cycles whose deadline each stage cut short.
    pub overruns: BTreeMap<String, u64>,
    /// Configurations each reason left out, summed over the cycles that decided.
    pub excluded: BTreeMap<String, u64>,
}

impl TraceStats {
    /// Adds one `ecofusion echo trace` line; `false` if it is not a [`TraceLine`].
    pub fn push_line(&mut self, line: &str) -> bool {
        let Ok(t) = serde_json::from_str::<TraceLine>(line) else {
            return false;
        };
        self.cycles += 1;
        for s in t.stages {
            if let Some(ms) = s.ms {
                self.stages.entry(s.stage).or_default().push(ms);
            }
        }
        if let Some(o) = t.overrun {
            *self.overruns.entry(o).or_default() += 1;
        }
        for (why, n) in t.excluded {
            *self.excluded.entry(why).or_default() += u64::from(n);
        }
        true
    }

    /// The median duration of a stage, ms.
    pub fn median_ms(&self, stage: &str) -> Option<f32> {
        let mut v = self.stages.get(stage)?.clone();
        v.sort_by(f32::total_cmp);
        v.get(v.len() / 2).copied()
    }

    /// One line per stage (runs, median, maximum; slowest median first), then the overruns.
    pub fn table(&self) -> String {
        let mut rows: Vec<(&String, usize, f32, f32)> = self
            .stages
            .iter()
            .map(|(name, v)| {
                let max = v.iter().copied().fold(f32::MIN, f32::max);
                (name, v.len(), self.median_ms(name).unwrap_or(f32::NAN), max)
            })
            .collect();
        rows.sort_by(|a, b| b.2.total_cmp(&a.2).then(a.0.cmp(b.0)));
        let mut out = String::new();
        for (name, runs, median, max) in rows {
            let _ = writeln!(out, "{name:<28} {runs:>6} runs  median {median:>7.1} ms  max {max:>7.1} ms");
        }
        if !self.overruns.is_empty() {
            let o: Vec<String> = self.overruns.iter().map(|(k, n)| format!("{k} {n}")).collect();
            let _ = writeln!(out, "deadline cut short: {}", o.join(", "));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(cycle: u64, scene: &str, branches: u32, e: f64, lat: f64, met: bool) -> Cycle {
        Cycle {
            cycle,
            scene: scene.parse().ok(),
            branches: BranchSet::from_bits(branches),
            energy_j: Some(e),
            latency_ms: Some(lat),
            deadline_met: met,
            ..Default::default()
        }
    }

    #[test]
    fn parses_the_echo_line() {
        use ecofusion_service::echo::detection_line;
        use ecofusion_types::{Detection, DetectionFrame};
        let mut f = DetectionFrame {
            cycle: 9,
            scene: SceneKind::Fog as u32,
            branch_mask: 9,
            sensors_gated: 8,
            predicted_loss: 0.25,
            energy_j: 1.1,
            latency_ms: 12.5,
            ..Default::default()
        };
        f.sensors_used = SensorSet::EMPTY.with(Sensor::CameraRight).with(Sensor::Radar).bits();
        f.sensors_fresh = SensorSet::EMPTY.with(Sensor::CameraLeft).with(Sensor::Lidar).bits();
        f.source_time_ns[Sensor::CameraRight.index()] = 1574867689816666667;
        let d = Detection { x1: 1.0, y1: 2.0, x2: 30.5, y2: 40.0, score: 0.75, label: 1, branch_mask: 4, reserved: 0 };
        f.push(d).unwrap();
        f.push(Detection { y1: f32::NAN, label: 2, ..d }).unwrap();
        let x = Cycle::parse(&detection_line(&f)).unwrap();
        assert_eq!(x.scene, Some(SceneKind::Fog));
        assert_eq!(branch_names(x.branches), "radar+lidar");
        assert_eq!(sensor_names(x.gated), "radar");
        assert!(!x.deadline_met);
        assert_eq!(x.predicted_loss, Some(0.25));
        assert_eq!(x.energy_j, Some(f64::from(1.1f32)));
        assert_eq!(sensor_names(x.used), "camera_right+radar");
        assert_eq!(x.fresh.map(sensor_names).as_deref(), Some("camera_left+lidar"));
        assert_eq!(x.source_time_ns[Sensor::CameraRight.index()], 1574867689816666667);
        assert_eq!(x.source_time_ns[Sensor::Lidar.index()], 0, "no frame: 0");
        assert_eq!(x.detections, 2);
        assert_eq!(
            x.boxes,
            vec![BoxDet { bbox: [1.0, 2.0, 30.5, 40.0], score: 0.75, label: 1 }],
            "a NaN coordinate drops the box"
        );
        // Not a detection line.
        assert!(Cycle::parse(r#"{"scene":"fog"}"#).is_none());
        assert!(Cycle::parse("[1,2]").is_none());
        let mut bad: serde_json::Value = serde_json::from_str(&detection_line(&f)).unwrap();
        bad["branches"] = "radar+nonsense".into();
        assert!(Cycle::parse(&bad.to_string()).is_none(), "an unknown branch name is not read as none");
    }

    #[test]
    fn window_figures() {
        let mut w = Window::default();
        w.push(c(1, "fog", 1, 1.0, 10.0, true));
        w.push(c(2, "fog", 1, 2.0, 30.0, false));
        w.push(c(3, "city", 4, 3.0, 20.0, true));
        assert_eq!(w.misses(), 1);
        assert!((w.energy_j() - 6.0).abs() < 1e-12);
        assert_eq!(w.latency_ms(0.5), Some(20.0));
        assert_eq!(w.latency_ms(0.99), Some(30.0));
        assert_eq!(w.usual_branches(), BranchSet::from_bits(1));
        let per = w.per_scene();
        assert_eq!(per[&SceneKind::Fog].len(), 2);
        let line = SecondLine { t_s: 2.0, window: &w, late_j: Some(3.8) }.to_string();
        assert!(line.contains("city") && line.contains("late 3.800") && line.contains("misses 1"), "{line}");
        let empty = Window::default();
        assert!(SecondLine { t_s: 0.0, window: &empty, late_j: None }.to_string().contains("no detections"));
    }
}

/// The fields of one `ecofusion echo status` line the demo uses.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Status {
    /// Frames published since the driver started.
    pub frames_sent: u64,
    /// Frame periods in which the sensor did not measure.
    pub frames_suppressed: u64,
    /// Frame periods since the driver started.
    pub periods: u64,
    /// Sensor energy since the driver started, joules.
    pub energy_j: f64,
    /// Whether it is measuring now.
    pub measuring: bool,
}

impl Status {
    /// Reads one echo status line ([`StatusLine`]): `(sensor, status)`.
    ///
    /// ```
    /// use ecofusion_service::echo::line::StatusLine;
    /// use ecofusion_types::{Sensor, SensorStatus};
    /// use xtask::demo::stats::Status;
    /// let wire = SensorStatus { sensor: Sensor::Radar as u32, frames_sent: 3, frames_suppressed: 5, measuring_energy_j: 21.0, ..Default::default() };
    /// let (s, st) = Status::parse(&serde_json::to_string(&StatusLine::from(&wire)).unwrap()).unwrap();
    /// assert_eq!(s, ecofusion_types::Sensor::Radar);
    /// assert_eq!((st.frames_sent, st.frames_suppressed, st.energy_j, st.measuring), (3, 5, 21.0, false));
    /// ```
    pub fn parse(line: &str) -> Option<(Sensor, Status)> {
        let l: StatusLine = serde_json::from_str(line).ok()?;
        Some((
            l.sensor?,
            Status {
                frames_sent: l.frames_sent,
                frames_suppressed: l.frames_suppressed,
                periods: l.frames_sent + l.frames_suppressed,
                energy_j: l.energy_j,
                measuring: l.measuring,
            },
        ))
    }

    /// Reads the report line `ecofusion-driver` prints when it ends (a
    /// [`DriverReport`]): exact where status lines may miss the last periods.
    ///
    /// ```
    /// use xtask::demo::stats::Status;
    /// let line = r#"{"sensor":"lidar","periods":40,"frames_sent":30,"frames_suppressed":10,"skipped":0,"energy_j":38.4,"resyncs":0}"#;
    /// let (_, st) = Status::parse_report(line).unwrap();
    /// assert_eq!((st.periods, st.frames_sent, st.frames_suppressed), (40, 30, 10));
    /// ```
    pub fn parse_report(line: &str) -> Option<(Sensor, Status)> {
        let r: DriverReport = serde_json::from_str(line.trim()).ok()?;
        Some((
            r.sensor,
            Status {
                frames_sent: r.replay.sent,
                frames_suppressed: r.replay.suppressed,
                periods: r.replay.periods,
                energy_j: r.replay.energy_j,
                measuring: true,
            },
        ))
    }
}

/// Sensor energy over a drive whose drivers restart each leg: the newest
/// status of each sensor in the current leg, and the sums of finished legs.
#[derive(Debug, Clone, Default)]
pub struct SensorLedger {
    current: [Option<Status>; 4],
    done: [Status; 4],
}

impl SensorLedger {
    /// Records a status line of the current leg (counters only grow within a leg).
    pub fn update(&mut self, sensor: Sensor, s: Status) {
        let c = &mut self.current[sensor.index()];
        if c.is_none_or(|old| s.periods >= old.periods) {
            *c = Some(s);
        }
    }
    /// Records a driver's final report for the current leg (replaces its status lines).
    pub fn report(&mut self, sensor: Sensor, s: Status) {
        self.current[sensor.index()] = Some(s);
    }
    /// Closes the current leg (its drivers have stopped).
    pub fn end_leg(&mut self) {
        for (d, c) in self.done.iter_mut().zip(self.current.iter_mut()) {
            if let Some(s) = c.take() {
                d.frames_sent += s.frames_sent;
                d.frames_suppressed += s.frames_suppressed;
                d.periods += s.periods;
                d.energy_j += s.energy_j;
            }
        }
    }
    /// Totals per sensor, finished legs plus the current one.
    pub fn totals(&self) -> [Status; 4] {
        let mut t = self.done;
        for (t, c) in t.iter_mut().zip(self.current.iter()) {
            if let Some(s) = c {
                t.frames_sent += s.frames_sent;
                t.frames_suppressed += s.frames_suppressed;
                t.periods += s.periods;
                t.energy_j += s.energy_j;
            }
        }
        t
    }
    /// `(used, always-measuring)` sensor energy in joules: what the drivers
    /// report, and what the same frame periods would have cost measuring
    /// every one (docs/design.md §6: (P_meas + P_motor) / f per period).
    pub fn energy_j(&self) -> (f64, f64) {
        let t = self.totals();
        let used = t.iter().map(|s| s.energy_j).sum();
        let all = Sensor::ALL.iter().map(|&s| t[s.index()].periods as f64 * s.frame_energy_j(true)).sum();
        (used, all)
    }
    /// The gateable sensors not measuring at their newest status.
    pub fn gated_now(&self) -> SensorSet {
        Sensor::ALL.into_iter().filter(|s| self.current[s.index()].is_some_and(|st| !st.measuring)).collect()
    }
}

#[cfg(test)]
mod ledger_tests {
    use super::*;

    #[test]
    fn legs_add_up_and_gating_saves() {
        let mut l = SensorLedger::default();
        let st = |sent, supp, e, m| Status {
            frames_sent: sent,
            frames_suppressed: supp,
            periods: sent + supp,
            energy_j: e,
            measuring: m,
        };
        // Leg 1: radar measured 4 periods (6 J each).
        l.update(Sensor::Radar, st(2, 0, 12.0, true));
        l.update(Sensor::Radar, st(4, 0, 24.0, true));
        l.update(Sensor::Radar, st(3, 0, 18.0, true)); // late, older line: ignored
        l.end_leg();
        // Leg 2: radar gated 4 periods (0.6 J each): saved 4 x 5.4 J.
        l.update(Sensor::Radar, st(0, 4, 2.4, false));
        assert_eq!(l.gated_now(), SensorSet::EMPTY.with(Sensor::Radar));
        let (used, all) = l.energy_j();
        assert!((used - 26.4).abs() < 1e-9, "{used}");
        assert!((all - 48.0).abs() < 1e-9, "{all}");
        assert_eq!(l.totals()[Sensor::Radar.index()].frames_sent, 4);
        // A final report replaces the leg's status lines.
        l.report(
            Sensor::Radar,
            Status { frames_sent: 0, frames_suppressed: 5, periods: 5, energy_j: 3.0, measuring: true },
        );
        l.end_leg();
        let (used, all) = l.energy_j();
        assert!((used - 27.0).abs() < 1e-9 && (all - 54.0).abs() < 1e-9, "{used} {all}");
        assert!(Status::parse(r#"{"sensor":"sonar","frames_sent":1,"energy_j":1}"#).is_none());
    }
}
