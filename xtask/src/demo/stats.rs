//! Summaries of what the service publishes, from `ecofusion echo detections`
//! JSON lines: one line per second while the drive runs, totals at the end.

use ecofusion_drivers::replay::DriverReport;
use ecofusion_service::fuse::BoxDet;
use ecofusion_types::{Branch, BranchSet, SceneKind, Sensor, SensorSet};
use serde_json::Value;
use std::collections::BTreeMap;
use std::fmt;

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

fn field<'a>(v: &'a Value, names: &[&str]) -> Option<&'a Value> {
    names.iter().find_map(|n| v.get(*n)).filter(|v| !v.is_null())
}

fn num(v: &Value, names: &[&str]) -> Option<f64> {
    field(v, names).and_then(Value::as_f64).filter(|x| x.is_finite())
}

/// A set given as a bit mask, a list of names, or names joined by `+`
/// (`none` for the empty set), as `ecofusion echo` writes branch sets.
fn set_of<T>(v: Option<&Value>, from_bits: impl Fn(u32) -> T, from_names: impl Fn(&[&str]) -> T) -> Option<T> {
    match v? {
        Value::Number(n) => Some(from_bits(n.as_u64()? as u32)),
        Value::Array(a) => {
            let names: Vec<&str> = a.iter().filter_map(Value::as_str).collect();
            Some(from_names(&names))
        }
        Value::String(s) => {
            let names: Vec<&str> = s.split('+').map(str::trim).filter(|n| !n.is_empty() && *n != "none").collect();
            Some(from_names(&names))
        }
        _ => None,
    }
}

impl Cycle {
    /// Reads one echo line. Accepts names or wire codes for scene, branches
    /// and sensors. `None` for lines that are not a detection frame object.
    ///
    /// ```
    /// use xtask::demo::stats::Cycle;
    /// use ecofusion_types::{Branch, SceneKind, Sensor};
    /// let c = Cycle::parse(r#"{"cycle":3,"scene":"fog","branches":"radar+lidar","sensors_gated":["radar"],
    ///   "energy_j":1.5,"latency_ms":40.0,"deadline_met":true,"detections":[{},{}]}"#).unwrap();
    /// assert_eq!(c.scene, Some(SceneKind::Fog));
    /// assert!(c.branches.contains(Branch::Lidar));
    /// assert!(c.gated.contains(Sensor::Radar));
    /// assert_eq!(c.detections, 2);
    /// assert!(Cycle::parse("not json").is_none());
    /// ```
    pub fn parse(line: &str) -> Option<Cycle> {
        let v: Value = serde_json::from_str(line).ok()?;
        let obj = v.as_object()?;
        let cycle = obj.get("cycle")?.as_u64()?;
        let scene = match field(&v, &["scene"]) {
            Some(Value::String(s)) => s.parse().ok(),
            Some(Value::Number(n)) => n.as_u64().and_then(|c| SceneKind::try_from(c as u32).ok()),
            _ => None,
        };
        let branches = set_of(field(&v, &["branches", "branch_mask"]), BranchSet::from_bits, |names| {
            names.iter().filter_map(|n| n.parse::<Branch>().ok()).collect()
        })
        .unwrap_or_default();
        let gated = set_of(field(&v, &["sensors_gated", "gated"]), SensorSet::from_bits, |names| {
            names.iter().filter_map(|n| n.parse::<Sensor>().ok()).collect()
        })
        .unwrap_or_default();
        let deadline_met = match field(&v, &["deadline_met"]) {
            Some(Value::Bool(b)) => *b,
            Some(Value::Number(n)) => n.as_u64() == Some(1),
            _ => false,
        };
        let (detections, boxes) = match field(&v, &["detections"]) {
            Some(Value::Array(a)) => (a.len(), a.iter().filter_map(parse_box).collect()),
            _ => (num(&v, &["num_detections"]).map_or(0, |n| n as usize), Vec::new()),
        };
        let used = set_of(field(&v, &["sensors_used"]), SensorSet::from_bits, |names| {
            names.iter().filter_map(|n| n.parse::<Sensor>().ok()).collect()
        })
        .unwrap_or_default();
        let fresh = set_of(field(&v, &["sensors_fresh"]), SensorSet::from_bits, |names| {
            names.iter().filter_map(|n| n.parse::<Sensor>().ok()).collect()
        });
        let per_sensor = |name: &str| {
            let mut t = [0u64; 4];
            if let Some(Value::Object(m)) = field(&v, &[name]) {
                for s in Sensor::ALL {
                    t[s.index()] = m.get(s.name()).and_then(Value::as_u64).filter(|&x| x != u64::MAX).unwrap_or(0);
                }
            }
            t
        };
        let source_time_ns = per_sensor("source_time_ns");
        let capture_time_ns = per_sensor("capture_time_ns");
        Some(Cycle {
            cycle,
            scene,
            branches,
            gated,
            predicted_loss: num(&v, &["predicted_loss"]),
            energy_j: num(&v, &["energy_j"]),
            latency_ms: num(&v, &["latency_ms"]),
            deadline_met,
            detections,
            used,
            fresh,
            frame_leg: None,
            source_time_ns,
            capture_time_ns,
            boxes,
        })
    }
}

/// One echoed detection (`{"box": [x1, y1, x2, y2], "score", "label"}`);
/// `None` when a field is missing or not finite.
fn parse_box(v: &Value) -> Option<BoxDet> {
    let b = v.get("box")?.as_array()?;
    if b.len() != 4 {
        return None;
    }
    let mut bbox = [0.0; 4];
    for (o, x) in bbox.iter_mut().zip(b) {
        *o = x.as_f64().filter(|x| x.is_finite())?;
    }
    let score = v.get("score")?.as_f64().filter(|x| x.is_finite())?;
    let label = u32::try_from(v.get("label")?.as_u64()?).ok()?;
    Some(BoxDet { bbox, score, label })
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
    fn parses_codes_and_masks() {
        let line = r#"{"cycle":9,"scene":1,"branch_mask":9,"sensors_gated":8,"predicted_loss":0.25,
            "energy_j":1.1,"latency_ms":12.5,"deadline_met":0,"num_detections":4}"#;
        let x = Cycle::parse(line).unwrap();
        assert_eq!(x.scene, Some(SceneKind::Fog));
        assert_eq!(branch_names(x.branches), "radar+lidar");
        assert_eq!(sensor_names(x.gated), "radar");
        assert!(!x.deadline_met);
        assert_eq!(x.detections, 4);
        assert_eq!(x.predicted_loss, Some(0.25));
        assert!(Cycle::parse(r#"{"scene":"fog"}"#).is_none(), "no cycle number");
        assert!(Cycle::parse("[1,2]").is_none());
        let named = Cycle::parse(r#"{"cycle":1,"branches":["camera_both","radar"],"sensors_gated":"none"}"#).unwrap();
        assert_eq!(branch_names(named.branches), "radar+camera_both");
        assert!(named.gated.is_empty());
        // What the running mAP needs: the frames used, their recording times and the boxes.
        let echo = r#"{"cycle":4,"sensors_used":["camera_right","radar"],
            "source_time_ns":{"camera_left":null,"camera_right":1574867689816666667,"lidar":null,"radar":1574867689750000000},
            "detections":[{"box":[1.0,2.0,30.5,40.0],"score":0.75,"class":"car","label":1,"branches":"camera_right"},
                          {"box":[1.0,null,3.0,4.0],"score":0.5,"label":2}]}"#;
        let x = Cycle::parse(echo).unwrap();
        assert_eq!(sensor_names(x.used), "camera_right+radar");
        assert_eq!(x.fresh, None, "not said: unknown");
        let f = Cycle::parse(r#"{"cycle":5,"sensors_fresh":["camera_left","lidar"]}"#).unwrap();
        assert_eq!(f.fresh.map(sensor_names).as_deref(), Some("camera_left+lidar"));
        assert_eq!(x.source_time_ns[Sensor::CameraRight.index()], 1574867689816666667);
        assert_eq!(x.source_time_ns[Sensor::Lidar.index()], 0);
        assert_eq!(x.detections, 2);
        assert_eq!(
            x.boxes,
            vec![BoxDet { bbox: [1.0, 2.0, 30.5, 40.0], score: 0.75, label: 1 }],
            "a null coordinate drops the box"
        );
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
    /// Reads one echo status line: `(sensor, status)`.
    ///
    /// ```
    /// use xtask::demo::stats::Status;
    /// let (s, st) = Status::parse(r#"{"sensor":"radar","frames_sent":3,"frames_suppressed":5,"energy_j":21.0,"measuring":false}"#).unwrap();
    /// assert_eq!(s, ecofusion_types::Sensor::Radar);
    /// assert_eq!((st.frames_sent, st.frames_suppressed, st.measuring), (3, 5, false));
    /// ```
    pub fn parse(line: &str) -> Option<(Sensor, Status)> {
        let v: Value = serde_json::from_str(line).ok()?;
        let sensor: Sensor = v.get("sensor")?.as_str()?.parse().ok()?;
        let frames_sent = v.get("frames_sent")?.as_u64()?;
        let frames_suppressed = v.get("frames_suppressed").and_then(Value::as_u64).unwrap_or(0);
        Some((
            sensor,
            Status {
                frames_sent,
                frames_suppressed,
                periods: frames_sent + frames_suppressed,
                energy_j: v.get("energy_j")?.as_f64()?,
                measuring: v.get("measuring").and_then(Value::as_bool).unwrap_or(true),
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
