//! The demo's live dashboard: the newest cycle's decision, the last second's
//! and the whole drive's figures, and a table per scene kind with the
//! running mAP. Rendered as plain text; on a terminal the demo redraws it in
//! place once a second ([`redraw`]: ANSI cursor-home and clear-to-end, which
//! every terminal emulator in use understands, so no terminal crate is
//! needed), elsewhere (pipes, CI) it prints one line per second instead.

use super::stats::{SensorLedger, Window, branch_names, sensor_names};
use super::truth::RunningMap;
use ecofusion_types::SceneKind;
use std::fmt::{self, Write as _};

/// Everything one frame of the dashboard shows.
pub struct Dashboard<'a> {
    /// Seconds since the drive began.
    pub t_s: f64,
    /// The current leg (0-based) and the number of legs.
    pub leg: Option<(usize, usize)>,
    /// Every cycle so far.
    pub total: &'a Window,
    /// The last second's cycles.
    pub second: &'a Window,
    /// Sensor energy from the drivers.
    pub sensors: &'a SensorLedger,
    /// Detections scored against RADIATE's camera ground truth (eval's).
    pub map: &'a RunningMap,
    /// Late fusion's energy per cycle (px2 profile), if the pack has it.
    pub late_j: Option<f64>,
}

fn opt(v: Option<f64>, d: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.d$}"))
}

/// Joules to one decimal; float noise around zero (the drivers' own sums
/// against periods x per-frame energy) prints as 0.0, never -0.0.
fn joules(j: f64) -> String {
    format!("{:.1}", if j.abs() < 0.05 { 0.0 } else { j })
}

fn pct(part: f64, whole: f64) -> String {
    if whole > 0.0 {
        let p = 100.0 * part / whole;
        format!("{:.1}%", if p.abs() < 0.05 { 0.0 } else { p })
    } else {
        "-".into()
    }
}

impl fmt::Display for Dashboard<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (total, second) = (self.total, self.second);
        let leg = self.leg.map_or(String::new(), |(i, n)| format!("   leg {}/{n}", i + 1));
        writeln!(f, "EcoFusion demo   {:>5.1} s{leg}   {} cycles   (Ctrl-C ends it)", self.t_s, total.len())?;
        let Some(last) = total.last() else {
            return writeln!(f, "no detections published yet");
        };
        let usual_now = if second.is_empty() { "-".into() } else { branch_names(second.usual_branches()) };
        writeln!(f, "scene            {}", last.scene.map_or("unknown", SceneKind::name))?;
        writeln!(
            f,
            "branches         last {}   usual (last 1 s) {}   usual (drive) {}",
            branch_names(last.branches),
            usual_now,
            branch_names(total.usual_branches())
        )?;
        writeln!(f, "gated sensors    {}", sensor_names(last.gated))?;
        writeln!(
            f,
            "predicted loss   {} (last cycle)   {} (mean, last 1 s)",
            opt(last.predicted_loss, 3),
            opt(second.mean_predicted_loss(), 3)
        )?;
        let n = second.active().max(1) as f64;
        write!(f, "energy / cycle   {:.3} J (last 1 s)", second.energy_j() / n)?;
        match self.late_j {
            Some(l) => writeln!(f, " against late fusion {l:.3} J: {} of it", pct(second.energy_j() / n, l))?,
            None => writeln!(f)?,
        }
        let (used, all) = self.sensors.energy_j();
        write!(f, "energy saved     ")?;
        if let Some(l) = self.late_j {
            let late = l * total.active() as f64;
            write!(
                f,
                "compute {} of {late:.1} J ({})   ",
                joules(late - total.energy_j()),
                pct(late - total.energy_j(), late)
            )?;
        }
        writeln!(f, "sensor {} of {all:.1} J ({}, clock gating)", joules(all - used), pct(all - used, all))?;
        writeln!(
            f,
            "latency          p50 {} ms  p99 {} ms (drive)   p50 {} p99 {} (last 1 s)",
            opt(total.latency_ms(0.5), 1),
            opt(total.latency_ms(0.99), 1),
            opt(second.latency_ms(0.5), 1),
            opt(second.latency_ms(0.99), 1)
        )?;
        writeln!(
            f,
            "deadline misses  {} of {} ({})   {} in the last second",
            total.misses(),
            total.len(),
            pct(total.misses() as f64, total.len() as f64),
            second.misses()
        )?;
        writeln!(
            f,
            "mAP@0.5          {} over {} frames (RADIATE ground truth, VOC all-point, difficult ignored)",
            opt(self.map.map(None), 3),
            self.map.count(None)
        )?;
        writeln!(f)?;
        f.write_str(&scene_table(total, self.map, self.late_j))
    }
}

/// The table per scene kind (drive order is alphabetical) and `all`:
/// cycles, usual branches, compute energy per cycle and saving against late
/// fusion, latency p50/p99, deadline misses, mAP@0.5 and frames scored.
pub fn scene_table(total: &Window, map: &RunningMap, late_j: Option<f64>) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<9} {:>6} {:<44} {:>8} {:>7} {:>7} {:>7} {:>6} {:>8} {:>6}",
        "scene", "cycles", "usual branches", "J/cycle", "saved", "p50 ms", "p99 ms", "misses", "mAP@0.5", "frames"
    );
    let mut row = |name: &str, w: &Window, scene: Option<SceneKind>| {
        let e = w.energy_j() / w.active().max(1) as f64;
        let saved = late_j.map_or("-".into(), |l| pct(l - e, l));
        let _ = writeln!(
            s,
            "{:<9} {:>6} {:<44} {:>8.3} {:>7} {:>7} {:>7} {:>6} {:>8} {:>6}",
            name,
            w.len(),
            branch_names(w.usual_branches()),
            e,
            saved,
            opt(w.latency_ms(0.5), 1),
            opt(w.latency_ms(0.99), 1),
            w.misses(),
            opt(map.map(scene), 3),
            map.count(scene)
        );
    };
    for (scene, w) in total.per_scene() {
        row(scene.name(), &w, Some(scene));
    }
    row("all", total, None);
    s
}

/// Redraws `text` in place on a terminal: cursor home, the text, clear to
/// the end of the screen (so a shorter frame leaves nothing behind).
/// `first` clears the screen once before the first frame.
pub fn redraw(text: &str, first: bool) -> String {
    let mut out = String::with_capacity(text.len() + 16);
    if first {
        out.push_str("\x1b[2J");
    }
    out.push_str("\x1b[H");
    for line in text.lines() {
        // Clear each line's rest: the previous frame's may have been longer.
        out.push_str(line);
        out.push_str("\x1b[K\n");
    }
    out.push_str("\x1b[J");
    out
}

#[cfg(test)]
mod tests {
    use super::super::stats::{Cycle, Status};
    use super::super::truth::{FrameKey, Scored};
    use super::*;
    use ecofusion_service::fuse::BoxDet;
    use ecofusion_service::fuse::loss::GroundTruth;
    use ecofusion_types::{BranchSet, Sensor, SensorSet};

    fn cycle(scene: SceneKind, branches: &str, gated: SensorSet, e: f64, lat: f64, met: bool) -> Cycle {
        Cycle {
            scene: Some(scene),
            branches: branches.split('+').map(|b| b.parse().unwrap()).collect::<BranchSet>(),
            gated,
            used: SensorSet::EMPTY.with(Sensor::CameraRight),
            predicted_loss: Some(2.5),
            energy_j: Some(e),
            latency_ms: Some(lat),
            deadline_met: met,
            ..Default::default()
        }
    }

    /// A fixed window: 3 fog cycles (radar, one missed), then 2 city cycles
    /// (camera_right, radar gated); one scored frame per scene.
    #[test]
    fn renders_the_expected_rows() {
        let radar = SensorSet::EMPTY.with(Sensor::Radar);
        let mut total = Window::default();
        let mut second = Window::default();
        for c in [
            cycle(SceneKind::Fog, "radar", SensorSet::EMPTY, 1.0, 40.0, true),
            cycle(SceneKind::Fog, "radar", SensorSet::EMPTY, 1.0, 50.0, true),
            cycle(SceneKind::Fog, "radar", SensorSet::EMPTY, 1.0, 120.0, false),
            cycle(SceneKind::City, "camera_right", radar, 0.5, 30.0, true),
            cycle(SceneKind::City, "camera_right", radar, 0.5, 32.0, true),
        ] {
            total.push(c);
        }
        second.push(cycle(SceneKind::City, "camera_right", radar, 0.5, 30.0, true));
        second.push(cycle(SceneKind::City, "camera_right", radar, 0.5, 32.0, true));
        let mut sensors = SensorLedger::default();
        sensors.update(
            Sensor::Radar,
            Status { frames_sent: 2, frames_suppressed: 2, periods: 4, energy_j: 13.2, measuring: false },
        );
        let mut map = RunningMap::default();
        let g = GroundTruth { bbox: [0.0, 0.0, 10.0, 10.0], label: 1, difficult: false };
        let hit = BoxDet { bbox: [0.0, 0.0, 10.0, 10.0], score: 0.9, label: 1 };
        map.push_scored(Scored {
            key: FrameKey { leg: 0, camera_index: 1 },
            scene: SceneKind::Fog,
            detections: vec![],
            ground_truth: vec![g],
        });
        map.push_scored(Scored {
            key: FrameKey { leg: 1, camera_index: 1 },
            scene: SceneKind::City,
            detections: vec![hit],
            ground_truth: vec![g],
        });
        let d = Dashboard {
            t_s: 2.0,
            leg: Some((1, 8)),
            total: &total,
            second: &second,
            sensors: &sensors,
            map: &map,
            late_j: Some(2.0),
        }
        .to_string();
        let want = "\
EcoFusion demo     2.0 s   leg 2/8   5 cycles   (Ctrl-C ends it)
scene            city
branches         last camera_right   usual (last 1 s) camera_right   usual (drive) radar
gated sensors    radar
predicted loss   2.500 (last cycle)   2.500 (mean, last 1 s)
energy / cycle   0.500 J (last 1 s) against late fusion 2.000 J: 25.0% of it
energy saved     compute 6.0 of 10.0 J (60.0%)   sensor 10.8 of 24.0 J (45.0%, clock gating)
latency          p50 40.0 ms  p99 120.0 ms (drive)   p50 30.0 p99 32.0 (last 1 s)
deadline misses  1 of 5 (20.0%)   0 in the last second
mAP@0.5          0.500 over 2 frames (RADIATE ground truth, VOC all-point, difficult ignored)

scene     cycles usual branches                                J/cycle   saved  p50 ms  p99 ms misses  mAP@0.5 frames
city           2 camera_right                                    0.500   75.0%    30.0    32.0      0    1.000      1
fog            3 radar                                           1.000   50.0%    50.0   120.0      1    0.000      1
all            5 radar                                           0.800   60.0%    40.0   120.0      1    0.500      2
";
        assert_eq!(d, want, "\n{d}");
        assert_eq!(joules(-1e-12), "0.0");
        assert_eq!(joules(-0.2), "-0.2");
        let empty = Window::default();
        let d = Dashboard {
            t_s: 0.5,
            leg: None,
            total: &empty,
            second: &empty,
            sensors: &sensors,
            map: &map,
            late_j: None,
        };
        assert!(d.to_string().ends_with("no detections published yet\n"), "{d}");
        let r = redraw("a\nb", true);
        assert_eq!(r, "\x1b[2J\x1b[Ha\x1b[K\nb\x1b[K\n\x1b[J");
        assert!(!redraw("a", false).contains("\x1b[2J"));
    }
}
