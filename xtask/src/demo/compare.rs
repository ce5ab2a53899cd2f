//! The demo's figures against `ecofusion eval`'s for the same drive and the
//! same gate, λ_E and γ: a side-by-side table whose rows are flagged when
//! they differ by more than a stated tolerance.
//!
//! Eval's side is its `report.json` (`service/src/eval/report.rs`):
//! `per_scene` rows of the demo's setting with clock gating replayed
//! (`clock_gating`: Table 4's method, the closest eval comes to a live
//! run) and the `late fusion` row for the energy baseline.
//!
//! Why the two differ at all, and the tolerances that follow:
//! * **Frames.** Eval scores one frame per radar frame (4 Hz, the right
//!   camera frame RADIATE's sync pairs with it), frame-synchronously; the
//!   live service runs every 100 ms on whatever frames are fresh, so the demo
//!   scores other (more) camera frames of the same drive. mAP over a few
//!   dozen frames moves with which frames were drawn: the tolerance is three
//!   combined standard errors, the demo's from a bootstrap over its frames
//!   and eval's scaled from it by the frame counts (√(n_demo / n_eval)),
//!   with a floor of [`MAP_FLOOR`].
//! * **Timing.** Live cycles see stale or missing frames at the ends of each
//!   leg, and under CPU load the deadline check (time actually left, not the
//!   px2 profile eval uses) can rule out slower configurations; a learned gate
//!   sees different frames than eval's. Configuration shares may differ by
//!   [`SHARE_TOLERANCE`], energy relative to late fusion by
//!   [`ENERGY_TOLERANCE`] overall and twice that per scene (fewer cycles).
//! * **Clock gating** changes which frames exist: the live advisory is timed
//!   (hold 1 s, probes every 2 s for 300 ms, lease) and the drivers account
//!   their own frame periods, where eval replays the policy at radar
//!   timestamps. Sensor energy saved may differ by [`GATING_TOLERANCE`].

use super::stats::{SensorLedger, Window, branch_names};
use super::truth::RunningMap;
use crate::{Error, Result};
use ecofusion_types::SceneKind;
use serde_json::Value;
use std::fmt::Write as _;
use std::path::Path;

/// Least mAP tolerance (absolute), for drives so small the bootstrap says little.
pub const MAP_FLOOR: f64 = 0.02;
/// Standard errors of the mAP difference accepted.
pub const MAP_SIGMAS: f64 = 3.0;
/// Energy relative to late fusion, overall: accepted difference (fraction of late fusion's).
pub const ENERGY_TOLERANCE: f64 = 0.08;
/// Share of the most-chosen configuration: accepted difference (fraction of cycles).
pub const SHARE_TOLERANCE: f64 = 0.25;
/// Sensor energy saved by clock gating: accepted difference (fraction of always-measuring energy).
pub const GATING_TOLERANCE: f64 = 0.10;
/// Bootstrap resamples for the mAP standard error.
pub const BOOTSTRAP_REPS: usize = 300;

/// The demo's side: what it measured live.
pub struct DemoFigures<'a> {
    /// Every cycle.
    pub total: &'a Window,
    /// Detections scored against ground truth.
    pub map: &'a RunningMap,
    /// Sensor energy from the drivers.
    pub sensors: &'a SensorLedger,
    /// Late fusion's energy per cycle (px2), from the pack.
    pub late_j: Option<f64>,
    /// The service's gate (`knowledge`, `deep`, `attention`).
    pub gate: &'a str,
    /// The service's λ_E.
    pub lambda_e: f64,
}

/// One row of the comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// What is compared.
    pub figure: String,
    /// The demo's value, formatted.
    pub demo: String,
    /// Eval's value, formatted.
    pub eval: String,
    /// |difference| and the tolerance, formatted; empty when not numeric.
    pub diff: String,
    /// Beyond tolerance.
    pub flagged: bool,
}

/// The comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The eval row compared with (`knowledge λ_E=0.01`).
    pub setting: String,
    /// The rows.
    pub rows: Vec<Row>,
}

impl Comparison {
    /// Rows beyond tolerance.
    pub fn flagged(&self) -> Vec<&Row> {
        self.rows.iter().filter(|r| r.flagged).collect()
    }

    /// The side-by-side table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "demo vs ecofusion eval, same drive, {} (eval with clock gating replayed)", self.setting);
        let _ = writeln!(s, "  {:<34} {:>40} {:>40}  {:<22}", "figure", "demo", "eval", "|diff| (tolerance)");
        for r in &self.rows {
            let _ = writeln!(
                s,
                "  {:<34} {:>40} {:>40}  {:<22}{}",
                r.figure,
                r.demo,
                r.eval,
                r.diff,
                if r.flagged { " DIFFERS" } else { "" }
            );
        }
        let n = self.flagged().len();
        let _ = writeln!(
            s,
            "  {}. Tolerances: mAP {MAP_SIGMAS} standard errors of the difference (bootstrap over the demo's frames, \
             floor {MAP_FLOOR}: the two score different frames of the same drive);",
            if n == 0 { "All rows within tolerance".to_string() } else { format!("{n} rows beyond tolerance") },
        );
        let _ = writeln!(
            s,
            "  energy / late fusion {:.0} pt overall, {:.0} pt per scene; most-chosen share {:.0} pt (live cycles are \
             timed and each leg starts on the sensors that are back, eval is frame-synchronous);",
            100.0 * ENERGY_TOLERANCE,
            200.0 * ENERGY_TOLERANCE,
            100.0 * SHARE_TOLERANCE
        );
        let _ = writeln!(
            s,
            "  sensor energy saved {:.0} pt (clock gating changes which frames exist: the live advisory is timed, eval \
             replays it at radar timestamps).",
            100.0 * GATING_TOLERANCE
        );
        s
    }
}

fn f64_at(v: &Value, path: &[&str]) -> Option<f64> {
    let mut x = v;
    for p in path {
        x = x.get(*p)?;
    }
    x.as_f64()
}

/// The most-chosen configuration of a `chosen` map and its share.
fn top(chosen: &Value) -> Option<(String, f64)> {
    let m = chosen.as_object()?;
    let n: f64 = m.values().filter_map(Value::as_f64).sum();
    let (name, k) = m.iter().filter_map(|(k, v)| Some((k, v.as_f64()?))).max_by(|a, b| a.1.total_cmp(&b.1))?;
    (n > 0.0).then(|| (name.clone(), k / n))
}

fn share_of(chosen: &Value, name: &str) -> f64 {
    let Some(m) = chosen.as_object() else { return 0.0 };
    let n: f64 = m.values().filter_map(Value::as_f64).sum();
    if n > 0.0 { m.get(name).and_then(Value::as_f64).unwrap_or(0.0) / n } else { 0.0 }
}

fn num_row(figure: String, demo: Option<f64>, eval: Option<f64>, tol: Option<f64>, pct: bool) -> Row {
    let fmt = |x: Option<f64>| match x {
        Some(v) if pct => format!("{:.1}%", if v.abs() < 5e-4 { 0.0 } else { 100.0 * v }),
        Some(v) => format!("{v:.3}"),
        None => "-".into(),
    };
    let (diff, flagged) = match (demo, eval, tol) {
        (Some(a), Some(b), Some(t)) => {
            let d = (a - b).abs();
            let s = if pct { format!("{:.1} pt ({:.1})", 100.0 * d, 100.0 * t) } else { format!("{d:.3} ({t:.3})") };
            (s, d > t)
        }
        (Some(a), Some(b), None) => {
            (if pct { format!("{:.1} pt", 100.0 * (a - b).abs()) } else { format!("{:.3}", (a - b).abs()) }, false)
        }
        _ => (String::new(), false),
    };
    Row { figure, demo: fmt(demo), eval: fmt(eval), diff, flagged }
}

/// Compares `demo` with eval's `report` (the parsed `report.json`).
pub fn compare(demo: &DemoFigures<'_>, report: &Value) -> Result<Comparison> {
    let per_scene = report.get("per_scene").and_then(Value::as_array).ok_or_else(|| {
        Error::Demo("eval's report.json has no `per_scene` rows (an older `ecofusion` binary?)".into())
    })?;
    let same_setting = |r: &&Value| {
        r.get("gate").and_then(Value::as_str) == Some(demo.gate)
            && r.get("lambda_e").and_then(Value::as_f64).is_some_and(|l| (l - demo.lambda_e).abs() < 1e-9)
            && r.get("clock_gating").is_some_and(|g| !g.is_null())
    };
    let mine: Vec<&Value> = per_scene.iter().filter(same_setting).collect();
    let Some(setting) = mine.first().and_then(|r| r.get("row")).and_then(Value::as_str).map(String::from) else {
        let mut have: Vec<String> = per_scene
            .iter()
            .filter_map(|r| Some(format!("{} λ_E={}", r.get("gate")?.as_str()?, r.get("lambda_e")?.as_f64()?)))
            .collect();
        have.sort();
        have.dedup();
        return Err(Error::Demo(format!(
            "eval's report has no row for gate {} at λ_E {} to compare with (it has: {})",
            demo.gate,
            demo.lambda_e,
            have.join(", ")
        )));
    };
    let mine: Vec<&Value> =
        mine.into_iter().filter(|r| r.get("row").and_then(Value::as_str) == Some(&setting)).collect();
    let eval_of = |scene: &str| mine.iter().find(|r| r.get("scene").and_then(Value::as_str) == Some(scene)).copied();
    let late_eval = |scene: &str| {
        per_scene
            .iter()
            .find(|r| {
                r.get("row").and_then(Value::as_str) == Some("late fusion")
                    && r.get("scene").and_then(Value::as_str) == Some(scene)
            })
            .and_then(|r| f64_at(r, &["metrics", "energy_px2_j"]))
    };
    let mut rows = Vec::new();
    rows.push(num_row("late fusion J/cycle (px2)".into(), demo.late_j, late_eval("overall"), Some(1e-3), false));
    let map_row = |name: String, scene: Option<SceneKind>, e: Option<&Value>| {
        let eval_map = e.and_then(|e| f64_at(e, &["clock_gating", "map"]));
        let eval_n = e.and_then(|e| f64_at(e, &["clock_gating", "frames"])).unwrap_or(0.0);
        let n = demo.map.count(scene) as f64;
        let tol = demo.map.bootstrap_se(scene, BOOTSTRAP_REPS).filter(|_| eval_n > 0.0).map(|se| {
            let se_eval = se * (n / eval_n).sqrt();
            (MAP_SIGMAS * (se * se + se_eval * se_eval).sqrt()).max(MAP_FLOOR)
        });
        let mut r = num_row(name, demo.map.map(scene), eval_map, tol, false);
        r.demo = format!("{} ({} fr)", r.demo, n);
        r.eval = format!("{} ({} fr)", r.eval, eval_n);
        r
    };
    let energy_row = |name: String, w: &Window, e: Option<&Value>, scene: &str, tol: f64| {
        let d = demo.late_j.filter(|_| w.active() > 0).map(|l| w.energy_j() / w.active() as f64 / l);
        let ev = e.and_then(|e| f64_at(e, &["clock_gating", "energy_px2_j"])).zip(late_eval(scene)).map(|(a, l)| a / l);
        num_row(name, d, ev, Some(tol), true)
    };
    let share_row = |name: String, w: &Window, e: Option<&Value>| {
        let demo_counts = w.branch_counts();
        let n = w.len().max(1) as f64;
        let chosen = e.and_then(|e| e.get("clock_gating")).and_then(|g| g.get("chosen"));
        let eval_top = chosen.and_then(top);
        let demo_top = branch_names(w.usual_branches());
        let demo_share_of = |k: &str| demo_counts.get(k).copied().unwrap_or(0) as f64 / n;
        let (eval_s, flagged, diff) = match (&eval_top, chosen) {
            (Some((k, s)), Some(ch)) => {
                // Compare the shares of both sides' most-chosen configurations.
                let d1 = (demo_share_of(k) - s).abs();
                let d2 = (demo_share_of(&demo_top) - share_of(ch, &demo_top)).abs();
                let d = d1.max(d2);
                (
                    format!("{k} {:.0}%", 100.0 * s),
                    d > SHARE_TOLERANCE,
                    format!("{:.0} pt ({:.0})", 100.0 * d, 100.0 * SHARE_TOLERANCE),
                )
            }
            _ => ("-".to_string(), false, String::new()),
        };
        Row {
            figure: name,
            demo: format!("{demo_top} {:.0}%", 100.0 * demo_share_of(&demo_top)),
            eval: eval_s,
            diff,
            flagged,
        }
    };
    let all = eval_of("overall");
    rows.push(map_row("mAP@0.5, all".into(), None, all));
    rows.push(energy_row("energy / late fusion, all".into(), demo.total, all, "overall", ENERGY_TOLERANCE));
    rows.push(share_row("most chosen, all".into(), demo.total, all));
    let (used, measuring) = demo.sensors.energy_j();
    let demo_gating = (measuring > 0.0).then(|| (measuring - used) / measuring);
    let eval_gating = all.and_then(|e| {
        let s = f64_at(e, &["clock_gating", "sensor_j"])?;
        let m = f64_at(e, &["clock_gating", "sensor_all_measuring_j"])?;
        (m > 0.0).then(|| (m - s) / m)
    });
    rows.push(num_row(
        "sensor energy saved (gating), all".into(),
        demo_gating,
        eval_gating,
        Some(GATING_TOLERANCE),
        true,
    ));
    for (scene, w) in demo.total.per_scene() {
        let e = eval_of(scene.name());
        rows.push(map_row(format!("mAP@0.5, {scene}"), Some(scene), e));
        rows.push(energy_row(format!("energy / late fusion, {scene}"), &w, e, scene.name(), 2.0 * ENERGY_TOLERANCE));
        rows.push(share_row(format!("most chosen, {scene}"), &w, e));
    }
    Ok(Comparison { setting, rows })
}

/// Reads `report.json` from eval's output folder.
pub fn read_report(dir: &Path) -> Result<Value> {
    let p = dir.join("report.json");
    let text = std::fs::read_to_string(&p).map_err(crate::io_err(&p))?;
    serde_json::from_str(&text).map_err(|e| Error::Demo(format!("{}: {e}", p.display())))
}

#[cfg(test)]
mod tests {
    use super::super::stats::Cycle;
    use super::super::truth::{FrameKey, Scored};
    use super::*;
    use ecofusion_service::fuse::BoxDet;
    use ecofusion_service::fuse::loss::GroundTruth;
    use ecofusion_types::{BranchSet, Sensor, SensorSet};
    use serde_json::json;

    /// Eval's per-scene rows as `report.json` writes them, for one scene.
    fn report(map: f64, energy: f64, chosen: Value) -> Value {
        let eco = |scene: &str| {
            json!({"row": "knowledge λ_E=0.01", "gate": "knowledge", "lambda_e": 0.01, "scene": scene,
                "metrics": {"map": map, "energy_px2_j": energy, "frames": 16, "chosen": chosen},
                "clock_gating": {"map": map, "energy_px2_j": energy, "frames": 16, "chosen": chosen,
                    "sensor_j": 90.0, "sensor_all_measuring_j": 100.0}})
        };
        let late = |scene: &str| {
            json!({"row": "late fusion", "gate": null, "lambda_e": null, "scene": scene,
                "metrics": {"map": 0.2, "energy_px2_j": 2.0, "frames": 16, "chosen": {}}, "clock_gating": null})
        };
        json!({"per_scene": [eco("fog"), eco("overall"), late("fog"), late("overall")]})
    }

    /// 20 fog cycles on camera_right at 1 J (late fusion 2 J), each on a
    /// frame whose single box it finds (a perfect mAP of 1).
    fn demo_side() -> (Window, RunningMap) {
        let mut w = Window::default();
        let mut m = RunningMap::default();
        let g = GroundTruth { bbox: [0.0, 0.0, 10.0, 10.0], label: 1, difficult: false };
        for i in 0..20 {
            w.push(Cycle {
                cycle: i,
                scene: Some(SceneKind::Fog),
                branches: BranchSet::EMPTY.with(ecofusion_types::Branch::CameraRight),
                used: SensorSet::EMPTY.with(Sensor::CameraRight),
                energy_j: Some(1.0),
                deadline_met: true,
                ..Default::default()
            });
            m.push_scored(Scored {
                key: FrameKey { leg: 0, camera_index: i as u32 + 1 },
                scene: SceneKind::Fog,
                detections: vec![BoxDet { bbox: g.bbox, score: 0.9, label: 1 }],
                ground_truth: vec![g],
            });
        }
        (w, m)
    }

    #[test]
    fn agreeing_figures_pass_and_a_disagreement_is_flagged() {
        let (w, m) = demo_side();
        let sensors = SensorLedger::default();
        let demo =
            DemoFigures { total: &w, map: &m, sensors: &sensors, late_j: Some(2.0), gate: "knowledge", lambda_e: 0.01 };
        // Same figures: nothing flagged.
        let ok = compare(&demo, &report(1.0, 1.0, json!({"camera_right": 16}))).unwrap();
        assert_eq!(ok.setting, "knowledge λ_E=0.01");
        assert!(ok.flagged().is_empty(), "{}", ok.table());
        assert!(ok.table().contains("All rows within tolerance"), "{}", ok.table());
        let row = |c: &Comparison, name: &str| c.rows.iter().find(|r| r.figure == name).cloned().unwrap();
        assert_eq!(row(&ok, "energy / late fusion, all").demo, "50.0%");
        assert_eq!(row(&ok, "most chosen, fog").eval, "camera_right 100%");
        // Eval's mAP far lower, its energy higher and another configuration: flagged.
        let bad = compare(&demo, &report(0.3, 1.6, json!({"radar": 12, "camera_right": 4}))).unwrap();
        let flagged: Vec<&str> = bad.flagged().iter().map(|r| r.figure.as_str()).collect();
        for want in
            ["mAP@0.5, all", "energy / late fusion, all", "most chosen, all", "mAP@0.5, fog", "most chosen, fog"]
        {
            assert!(flagged.contains(&want), "{want} not flagged:\n{}", bad.table());
        }
        assert!(bad.table().contains("DIFFERS"));
        // A setting eval did not evaluate is an error that lists what it has.
        let other = DemoFigures { gate: "attention", ..demo };
        let e = compare(&other, &report(1.0, 1.0, json!({}))).unwrap_err().to_string();
        assert!(e.contains("knowledge λ_E=0.01"), "{e}");
        assert!(compare(&demo, &json!({})).is_err());
    }
}
