//! The demo's figures against `ecofusion eval`'s for the same drive and the
//! same gate, λ_E and γ: a side-by-side table whose rows are flagged when
//! they differ by more than a bound that follows from their samples, and
//! marked "too few to decide" when their samples cannot tell agreement from
//! disagreement.
//!
//! Eval's side is its `report.json` (`eval/src/report.rs`):
//! `per_scene` rows of the demo's setting with clock gating replayed
//! (`clock_gating`: Table 4's method, the closest eval comes to a live
//! run) and the `late fusion` row for the energy baseline.
//!
//! **Which live cycles are compared** ([`classify`]). Eval decides once per
//! radar frame, frame-synchronously, on every sensor the frame has, with the
//! advisory replayed from a fresh policy at the start of each sequence. A
//! live cycle decides on what is fresh at the time. Cycles whose decision
//! eval cannot make are left out, each for a reason the published frame
//! states: no fresh frame at all (the gaps between legs, the ends of the
//! drive); a driving context that is not yet the one of the leg whose frames
//! it used (the context driver of a new leg has not spoken yet: the service
//! decides for the previous scene); a sensor neither fresh nor gated (stale:
//! a driver starting, resuming after an ungate, or late under load); the
//! first cycle on a new context while some sensor is gated (gating carried
//! over from the previous leg can rule out what the new scene wants; the
//! policy ungates it after that cycle, and the cycles until its frame
//! arrives are stale); a missed deadline (the branches published are those
//! that finished). The table says how many cycles each reason removed. This
//! is what made short legs fail by chance: with ~20 cycles a leg, the
//! leg-start and leg-end cycles without frames or on the previous scene's
//! decision were a third of a scene's cycles, and how many there were
//! depended on how fast the processes started.
//!
//! **The sample.** Consecutive 10 Hz cycles share their radar frame (4 Hz)
//! and mostly their decision, so cycles are not independent draws. The unit
//! is one radar period of the recording (a *slot*: the cycles whose newest
//! frame falls in the same 250 ms of the leg), as eval's unit is one radar
//! frame; a slot's cycles count as one observation (their mean). Slots are
//! taken as independent: positive correlation between neighbouring slots
//! would widen the true spread, which the margin of [`SIGMAS`] standard
//! errors absorbs up to a variance inflation of about 1.8 while keeping
//! three of them.
//!
//! **Bounds.** With `n_d` slots live and `n_e` eval frames:
//! * *Most chosen* (the share of each side's most-chosen configuration):
//!   two-proportion test, `|p_d − p_e| ≤ SIGMAS · √(p̄(1 − p̄)(1/n_d + 1/n_e))`
//!   with the pooled share `p̄`, for both configurations.
//! * *Energy relative to late fusion*: the difference of two means of the
//!   chosen configurations' px2 energy; its standard error from the pooled
//!   distribution of the configurations chosen on both sides and their
//!   energies from the pack's px2 profile (`√(Var·(1/n_d + 1/n_e))` over
//!   late fusion's energy). Behind a learned gate a cycle also pays for the
//!   stems the gate reads on each sensor that is measuring, and when the radar
//!   or lidar is gated differs by construction (as for the sensor energy
//!   below), so the bound adds, per gateable sensor, that sensor's gate stems'
//!   energy times the share of the stratum's radar periods the two gating
//!   schedules may disagree on ([`gate_stem_bound`]).
//! * *mAP*: a bootstrap over the demo's scored frames; the demo scores
//!   camera frames that pair with eval's radar frames, several per radar
//!   frame with the same annotations, so its effective sample is at most
//!   eval's frames: each side's standard error is the bootstrap's scaled to
//!   `min(n_demo, n_eval)` and `n_eval` frames (floor [`MAP_FLOOR`] for
//!   frames that all score alike).
//! * *Sensor energy saved by clock gating* is no draw: the policy is
//!   deterministic given the decisions. It differs by construction, and the
//!   bound is that difference's explicit worst case ([`gating_bound`]):
//!   eval measures every sensor for the first hold window of each sequence
//!   where a live leg after the first may start gated (hold 1 s per later
//!   leg); the probes' phase differs (one probe window, 300 ms, per leg);
//!   eval samples the gating at radar timestamps, so each gating change the
//!   live frames show may be placed up to one radar period and one cycle
//!   apart.
//! * Late fusion's energy per cycle is the same profile on both sides (1 mJ).
//! * *All scenes* (energy and most chosen): the live cycles left out are not
//!   spread evenly over the scenes (under load the slow configurations of one
//!   scene miss their deadline far more often), so pooling the compared
//!   cycles would weight the scenes differently from eval's equal frames per
//!   sequence and flag a scene mix, not a disagreement. These rows are
//!   post-stratified: each scene both sides sampled weighs its share of
//!   eval's frames, on both sides, and the variance is the weighted sum of
//!   the scenes' (`Σ w²·var`). The mAP row pools frames (mAP does not
//!   decompose by scene) and its bootstrap bound is correspondingly wide.
//!
//! At [`SIGMAS`] = 4 the chance that a row of agreeing figures is flagged is
//! at most 6.3e-5 per test under the normal approximation (two tests per
//! most-chosen row): at most 8e-4 per run of the two-scene demo smoke
//! (twelve tests) and 2.3e-3 per run of the eight-scene demo (36 tests).
//! A row is decided only when both samples have at least [`MIN_UNITS`]
//! units (fewer and the normal approximation is not to be trusted) and a
//! total disagreement (one side always, the other never) would exceed the
//! bound (`SIGMAS²·(1/n_d + 1/n_e) < 4`); otherwise it shows "too few to
//! decide" and is not flagged. Two-second legs (8 radar frames) leave every
//! per-scene row undecided: the suite's demo smoke drives 4 s legs.

use super::stats::{Cycle, SensorLedger, Window, branch_names};
use super::truth::RunningMap;
use crate::{Error, Result};
use ecofusion_eval::Report;
use ecofusion_eval::report::SceneRow;
use ecofusion_eval::tables::GatedMetrics;
use ecofusion_service::advisory::AdvisoryConfig;
use ecofusion_types::{SceneKind, Sensor};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// Standard errors of a difference accepted before a row is flagged.
pub const SIGMAS: f64 = 4.0;
/// Least units (radar periods, eval frames) on each side for a row to be decided.
pub const MIN_UNITS: usize = 8;
/// Least standard error of an mAP (absolute), for frames that all score alike.
pub const MAP_FLOOR: f64 = 0.01;
/// Bootstrap resamples for the mAP standard error.
pub const BOOTSTRAP_REPS: usize = 300;
/// Added to every bound: the service publishes energy as `f32` (relative
/// resolution 6e-8), so equal figures may differ in the seventh digit.
const FLOAT_SLACK: f64 = 1e-6;
/// A slot: one radar period of the recording.
const SLOT_NS: u64 = Sensor::Radar.period_ns();

/// The demo's side: what it measured live.
pub struct DemoFigures<'a> {
    /// Every cycle, in order.
    pub total: &'a Window,
    /// Detections of the compared cycles ([`classify`]) scored against ground truth.
    pub map: &'a RunningMap,
    /// Sensor energy from the drivers.
    pub sensors: &'a SensorLedger,
    /// Late fusion's energy per cycle (px2), from the pack.
    pub late_j: Option<f64>,
    /// Energy (px2, J) of each configuration of the pack, by name (`radar+lidar`).
    pub config_energy_j: &'a BTreeMap<String, f64>,
    /// Energy (px2, J) of the stems the service's gate reads on each sensor
    /// before it decides (none for the knowledge gate).
    pub gate_stem_j: &'a BTreeMap<Sensor, f64>,
    /// The service's gate (`knowledge`, `deep`, `attention`).
    pub gate: &'a str,
    /// The service's λ_E.
    pub lambda_e: f64,
}

/// Why a live cycle is or is not compared with eval's decisions (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Class {
    /// Compared.
    Compared,
    /// No fresh frame: nothing decided.
    NoFrame,
    /// The published context is not the scene of the leg its frames came from.
    ContextPending,
    /// A sensor was neither fresh nor gated.
    Stale,
    /// First cycle on a new context with a sensor gated.
    CarriedGating,
    /// Missed the deadline: the branches published are those that finished.
    Overrun,
}

impl Class {
    /// Every reason to leave a cycle out.
    pub const EXCLUDED: [Class; 5] =
        [Class::NoFrame, Class::ContextPending, Class::Stale, Class::CarriedGating, Class::Overrun];

    /// Its words in the table.
    pub fn describe(self) -> &'static str {
        match self {
            Class::Compared => "compared",
            Class::NoFrame => "without a frame",
            Class::ContextPending => "before the leg's context",
            Class::Stale => "with a stale sensor",
            Class::CarriedGating => "first on a new context under carried-over gating",
            Class::Overrun => "past the deadline",
        }
    }
}

/// Classifies cycle `c`, given the cycle published before it (module docs).
///
/// ```
/// use xtask::demo::compare::{classify, Class};
/// use xtask::demo::stats::Cycle;
/// use ecofusion_types::{SceneKind, Sensor, SensorSet};
/// let cam = SensorSet::EMPTY.with(Sensor::CameraRight);
/// let fog = Cycle { scene: Some(SceneKind::Fog), used: cam, fresh: Some(SensorSet::ALL), deadline_met: true,
///     frame_leg: Some((0, SceneKind::Fog)), ..Default::default() };
/// assert_eq!(classify(Some(&fog), &fog), Class::Compared);
/// assert_eq!(classify(None, &Cycle { used: SensorSet::EMPTY, ..fog.clone() }), Class::NoFrame);
/// let stale = Cycle { fresh: Some(cam), ..fog.clone() };
/// assert_eq!(classify(Some(&fog), &stale), Class::Stale);
/// ```
pub fn classify(prev: Option<&Cycle>, c: &Cycle) -> Class {
    if c.used.is_empty() {
        return Class::NoFrame;
    }
    if c.frame_leg.is_some_and(|(_, scene)| c.scene != Some(scene)) {
        return Class::ContextPending;
    }
    // Frames used were fresh: a set that lacks one is not the service's word (an older binary's zero).
    if let Some(fresh) = c.fresh.filter(|f| f.is_superset(c.used))
        && Sensor::ALL.iter().any(|&s| !fresh.contains(s) && !c.gated.contains(s))
    {
        return Class::Stale;
    }
    if !c.gated.is_empty() && prev.is_none_or(|p| p.scene != c.scene) {
        return Class::CarriedGating;
    }
    if !c.deadline_met {
        return Class::Overrun;
    }
    Class::Compared
}

/// Each cycle of `w` with its class.
pub fn classified(w: &Window) -> Vec<(Class, &Cycle)> {
    let cs = w.cycles();
    cs.iter().enumerate().map(|(i, c)| (classify(i.checked_sub(1).map(|j| &cs[j]), c), c)).collect()
}

/// The compared cycles of one window, grouped by slot (module docs).
#[derive(Debug, Default)]
struct Sample<'c> {
    slots: BTreeMap<(usize, u64), Vec<&'c Cycle>>,
}

impl<'c> Sample<'c> {
    fn of(cycles: impl IntoIterator<Item = &'c Cycle>) -> Self {
        let mut slots: BTreeMap<(usize, u64), Vec<&Cycle>> = BTreeMap::new();
        for c in cycles {
            let t = c.source_time_ns.iter().max().copied().unwrap_or(0);
            let leg = c.frame_leg.map_or(0, |(l, _)| l);
            // A cycle without a recording time is its own slot.
            let key = if t == 0 { (usize::MAX, c.cycle) } else { (leg, t / SLOT_NS) };
            slots.entry(key).or_default().push(c);
        }
        Self { slots }
    }
    fn n(&self) -> usize {
        self.slots.len()
    }
    /// Slot-weighted share of each configuration run.
    fn shares(&self) -> BTreeMap<String, f64> {
        let mut m: BTreeMap<String, f64> = BTreeMap::new();
        let n = self.n().max(1) as f64;
        for cs in self.slots.values() {
            for c in cs {
                *m.entry(branch_names(c.branches)).or_default() += 1.0 / (cs.len() as f64 * n);
            }
        }
        m
    }
    /// The sample's cycles in recording order.
    fn cycles(&self) -> impl Iterator<Item = &'c Cycle> + '_ {
        self.slots.values().flatten().copied()
    }
    /// Slot-weighted mean energy per cycle, J.
    fn mean_energy_j(&self) -> Option<f64> {
        let v: Vec<f64> = self
            .slots
            .values()
            .filter_map(|cs| {
                let e: Vec<f64> = cs.iter().filter_map(|c| c.energy_j).collect();
                (!e.is_empty()).then(|| e.iter().sum::<f64>() / e.len() as f64)
            })
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }
}

/// Whether samples of `n_d` and `n_e` units can decide a row (module docs).
///
/// ```
/// use xtask::demo::compare::decidable;
/// assert!(!decidable(6, 8), "two-second legs");
/// assert!(decidable(12, 16));
/// ```
pub fn decidable(n_d: usize, n_e: usize) -> bool {
    n_d >= MIN_UNITS && n_e >= MIN_UNITS && SIGMAS * SIGMAS * (1.0 / n_d as f64 + 1.0 / n_e as f64) < 4.0
}

/// The bound on the difference of two shares `p_d` (of `n_d`) and `p_e` (of
/// `n_e`): [`SIGMAS`] standard errors of the two-proportion test.
///
/// ```
/// let b = xtask::demo::compare::share_bound(0.5, 40, 0.5, 40);
/// assert!((b - 4.0 * (0.25f64 * 2.0 / 40.0).sqrt()).abs() < 1e-12);
/// assert_eq!(xtask::demo::compare::share_bound(1.0, 16, 1.0, 16), 0.0);
/// ```
pub fn share_bound(p_d: f64, n_d: usize, p_e: f64, n_e: usize) -> f64 {
    let (nd, ne) = (n_d as f64, n_e as f64);
    let p = (p_d * nd + p_e * ne) / (nd + ne).max(1.0);
    SIGMAS * (p * (1.0 - p) * (1.0 / nd.max(1.0) + 1.0 / ne.max(1.0))).max(0.0).sqrt()
}

/// Seconds of `cycles` in which the live and the replayed gating of `s` may
/// disagree by construction (module docs): the hold window for each leg after
/// the drive's first (`first_leg`), one probe window per leg, and a radar
/// period plus a cycle per gating change of `s` in `cycles`.
fn gating_disagreement_s<C: std::borrow::Borrow<Cycle>>(
    cycles: &[C],
    s: Sensor,
    first_leg: Option<usize>,
    advisory: &AdvisoryConfig,
) -> f64 {
    let mut legs: Vec<usize> = cycles.iter().filter_map(|c| c.borrow().frame_leg.map(|(l, _)| l)).collect();
    legs.sort_unstable();
    legs.dedup();
    let later = legs.iter().filter(|l| Some(**l) != first_leg).count() as f64;
    let changes =
        cycles.windows(2).filter(|p| p[0].borrow().gated.contains(s) != p[1].borrow().gated.contains(s)).count() as f64;
    let step_s = (SLOT_NS as f64 + 100e6) * 1e-9;
    advisory.hold.as_secs_f64() * later
        + advisory.probe_duration.as_secs_f64() * legs.len().max(1) as f64
        + step_s * changes
}

/// The drive's first leg: where live and replay both start measuring.
fn first_leg(w: &Window) -> Option<usize> {
    w.cycles().iter().filter_map(|c| c.frame_leg.map(|(l, _)| l)).min()
}

/// The explicit worst-case difference between the live and the replayed
/// sensor energy saved by clock gating, as a fraction of the live
/// always-measuring energy `measuring_j` (module docs): per gateable sensor,
/// its measuring power times the seconds the two schedules may disagree
/// (hold × legs after the first + probe window × legs + (radar period +
/// cycle) × gating changes seen in `w`).
pub fn gating_bound(w: &Window, advisory: &AdvisoryConfig, measuring_j: f64) -> Option<f64> {
    if measuring_j <= 0.0 {
        return None;
    }
    let first = first_leg(w);
    let j: f64 = Sensor::ALL
        .into_iter()
        .filter(|s| s.gateable())
        .map(|s| s.measuring_power_w() * gating_disagreement_s(w.cycles(), s, first, advisory))
        .sum();
    Some(j / measuring_j)
}

/// The explicit worst-case difference, in J per cycle, between the live and
/// the replayed mean energy of a learned gate's stems over `slots` radar
/// periods (module docs): per gateable sensor, its gate stems' energy
/// `gate_stem_j` times the share of those periods in which the two gating
/// schedules may disagree, the same windows as [`gating_bound`] (`first_leg`:
/// the drive's first leg, which both sides start measuring).
///
/// ```
/// use std::collections::BTreeMap;
/// use ecofusion_service::advisory::AdvisoryConfig;
/// use ecofusion_types::Sensor;
/// use xtask::demo::compare::gate_stem_bound;
/// // The knowledge gate reads no stem: nothing to bound.
/// assert_eq!(gate_stem_bound(&[], 40, None, &BTreeMap::new(), &AdvisoryConfig::default()), 0.0);
/// // A gate reading a 0.226 J lidar stem, 40 radar periods (10 s) of the drive's first
/// // leg and no gating change: one 0.3 s probe window of 10 s of the stem's energy.
/// let j = gate_stem_bound(&[], 40, None, &BTreeMap::from([(Sensor::Lidar, 0.226)]), &AdvisoryConfig::default());
/// assert!((j - 0.226 * 0.3 / 10.0).abs() < 1e-9);
/// ```
pub fn gate_stem_bound(
    cycles: &[&Cycle],
    slots: usize,
    first_leg: Option<usize>,
    gate_stem_j: &BTreeMap<Sensor, f64>,
    advisory: &AdvisoryConfig,
) -> f64 {
    if slots == 0 {
        return 0.0;
    }
    let span_s = slots as f64 * SLOT_NS as f64 * 1e-9;
    gate_stem_j
        .iter()
        .filter(|(s, _)| s.gateable())
        .map(|(s, j)| j * (gating_disagreement_s(cycles, *s, first_leg, advisory) / span_s).min(1.0))
        .sum()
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
    /// |difference| and the bound, formatted (or "too few to decide"); empty when not numeric.
    pub diff: String,
    /// Beyond tolerance.
    pub flagged: bool,
    /// |difference| over the bound, when decided (how close the row came).
    pub ratio: Option<f64>,
}

/// The comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The eval row compared with (`knowledge λ_E=0.01`).
    pub setting: String,
    /// The rows.
    pub rows: Vec<Row>,
    /// Live cycles by [`Class`].
    pub cycles: BTreeMap<Class, usize>,
}

impl Comparison {
    /// Rows beyond tolerance.
    pub fn flagged(&self) -> Vec<&Row> {
        self.rows.iter().filter(|r| r.flagged).collect()
    }

    /// Rows decided (not "too few to decide") with a bound.
    pub fn decided(&self) -> Vec<&Row> {
        self.rows.iter().filter(|r| r.ratio.is_some()).collect()
    }

    /// The side-by-side table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "demo vs ecofusion eval, same drive, {} (eval with clock gating replayed)", self.setting);
        let all: usize = self.cycles.values().sum();
        let left: Vec<String> = Class::EXCLUDED
            .iter()
            .filter_map(|c| self.cycles.get(c).filter(|&&n| n > 0).map(|n| format!("{n} {}", c.describe())))
            .collect();
        let _ = writeln!(
            s,
            "  live cycles compared: {} of {all}{}",
            self.cycles.get(&Class::Compared).copied().unwrap_or(0),
            if left.is_empty() { String::new() } else { format!(" (left out: {})", left.join(", ")) }
        );
        let _ = writeln!(s, "  {:<34} {:>40} {:>40}  {:<26}", "figure", "demo", "eval", "|diff| (bound)");
        for r in &self.rows {
            let _ = writeln!(
                s,
                "  {:<34} {:>40} {:>40}  {:<26}{}",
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
            "  {}. Bounds: {SIGMAS} standard errors of each difference over its sample (units: radar periods live, \
             frames in eval; at most 6.3e-5 chance per test of flagging agreeing figures), decided only with at least \
             {MIN_UNITS} units a side;",
            if n == 0 { "All rows within their bounds".to_string() } else { format!("{n} rows beyond their bounds") },
        );
        let _ = writeln!(
            s,
            "  sensor energy saved: the worst case of leg starts, probe phase and gating changes (clock gating is \
             timed live and replayed per sequence at radar timestamps in eval)."
        );
        s
    }
}

/// A row's figures with clock gating replayed (eval's EcoFusion rows have them).
fn gated(e: Option<&SceneRow>) -> Option<&GatedMetrics> {
    e?.clock_gating.as_ref()
}

/// A `chosen` map of eval as shares.
fn eval_shares(chosen: &BTreeMap<String, usize>) -> Option<BTreeMap<String, f64>> {
    let n: f64 = chosen.values().map(|&v| v as f64).sum();
    (n > 0.0).then(|| chosen.iter().map(|(k, &v)| (k.clone(), v as f64 / n)).collect())
}

/// Eval's gated `chosen` shares of a row.
fn gated_shares(e: Option<&SceneRow>) -> Option<BTreeMap<String, f64>> {
    eval_shares(&gated(e)?.metrics.chosen)
}

fn top(m: &BTreeMap<String, f64>) -> Option<(String, f64)> {
    m.iter().max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(a.0))).map(|(k, v)| (k.clone(), *v))
}

fn pct(v: f64) -> String {
    format!("{:.1}%", if v.abs() < 5e-4 { 0.0 } else { 100.0 * v })
}

/// A numeric row: flagged when decided and |demo − eval| > bound.
fn bounded_row(
    figure: String,
    (demo, eval): (Option<f64>, Option<f64>),
    bound: Option<f64>,
    decided: bool,
    as_pct: bool,
) -> Row {
    let fmt = |x: Option<f64>| match x {
        Some(v) if as_pct => pct(v),
        Some(v) => format!("{v:.3}"),
        None => "-".into(),
    };
    let show = |d: f64| if as_pct { format!("{:.1} pt", 100.0 * d) } else { format!("{d:.3}") };
    let (diff, flagged, ratio) = match (demo, eval, bound) {
        (Some(a), Some(b), Some(t)) if decided => {
            let d = (a - b).abs();
            (format!("{} ({})", show(d), show(t).trim_end_matches(" pt")), d > t + FLOAT_SLACK, Some(d / t.max(1e-12)))
        }
        (Some(a), Some(b), _) => (format!("{} (too few to decide)", show((a - b).abs())), false, None),
        _ => (String::new(), false, None),
    };
    Row { figure, demo: fmt(demo), eval: fmt(eval), diff, flagged, ratio }
}

/// Compares `demo` with eval's per-scene rows (`report.json`'s `per_scene`).
pub fn compare(demo: &DemoFigures<'_>, per_scene: &[SceneRow]) -> Result<Comparison> {
    if per_scene.is_empty() {
        return Err(Error::Demo("eval's report.json has no `per_scene` rows".into()));
    }
    let same_setting = |r: &&SceneRow| {
        r.gate.as_deref() == Some(demo.gate)
            && r.lambda_e.is_some_and(|l| (l - demo.lambda_e).abs() < 1e-9)
            && r.clock_gating.is_some()
    };
    let mine: Vec<&SceneRow> = per_scene.iter().filter(same_setting).collect();
    let Some(setting) = mine.first().map(|r| r.row.clone()) else {
        let mut have: Vec<String> =
            per_scene.iter().filter_map(|r| Some(format!("{} λ_E={}", r.gate.as_deref()?, r.lambda_e?))).collect();
        have.sort();
        have.dedup();
        return Err(Error::Demo(format!(
            "eval's report has no row for gate {} at λ_E {} to compare with (it has: {})",
            demo.gate,
            demo.lambda_e,
            have.join(", ")
        )));
    };
    let mine: Vec<&SceneRow> = mine.into_iter().filter(|r| r.row == setting).collect();
    let eval_of = |scene: &str| mine.iter().find(|r| r.scene == scene).copied();
    let late_eval = |scene: &str| {
        per_scene.iter().find(|r| r.row == "late fusion" && r.scene == scene).map(|r| r.metrics.energy_px2_j)
    };
    let classes = classified(demo.total);
    let mut cycles: BTreeMap<Class, usize> = BTreeMap::new();
    for (c, _) in &classes {
        *cycles.entry(*c).or_default() += 1;
    }
    let compared = |scene: Option<SceneKind>| {
        Sample::of(
            classes
                .iter()
                .filter(|(k, c)| *k == Class::Compared && scene.is_none_or(|s| c.scene == Some(s)))
                .map(|(_, c)| *c),
        )
    };
    let eval_frames = |e: Option<&SceneRow>| gated(e).map_or(0, |g| g.metrics.frames);

    let mut rows = Vec::new();
    // The same profile on both sides: a difference is a different pack.
    let late =
        bounded_row("late fusion J/cycle (px2)".into(), (demo.late_j, late_eval("overall")), Some(1e-3), true, false);
    rows.push(Row { ratio: None, ..late });

    let map_row = |name: String, scene: Option<SceneKind>, e: Option<&SceneRow>| {
        let eval_map = gated(e).and_then(|g| g.metrics.map);
        let n_e = eval_frames(e);
        let n = demo.map.count(scene);
        let n_eff = n.min(n_e);
        let bound = demo.map.bootstrap_se(scene, BOOTSTRAP_REPS).filter(|_| n_e > 0).map(|se| {
            let per_frame = se * (n as f64).sqrt();
            let se_d = (per_frame / (n_eff.max(1) as f64).sqrt()).max(MAP_FLOOR);
            let se_e = (per_frame / (n_e as f64).sqrt()).max(MAP_FLOOR);
            SIGMAS * (se_d * se_d + se_e * se_e).sqrt()
        });
        let decided = decidable(n_eff, n_e) && bound.is_some_and(|b| b < 1.0);
        let mut r = bounded_row(name, (demo.map.map(scene), eval_map), bound, decided, false);
        r.demo = format!("{} ({n} fr)", r.demo);
        r.eval = format!("{} ({n_e} fr)", r.eval);
        r
    };
    // One stratum per scene kind: the compared live cycles of that scene and eval's row for it.
    // A row over several scenes weights each scene by eval's frames in it (post-stratification),
    // so scenes whose live cycles were left out more often (slow configurations missing their
    // deadline under load) do not tilt the live figure away from eval's scene mix.
    let strata = |scenes: &[SceneKind]| -> Vec<(f64, Sample<'_>, Option<&SceneRow>, &'static str)> {
        let parts: Vec<(Sample<'_>, Option<&SceneRow>, &'static str)> =
            scenes.iter().map(|&sc| (compared(Some(sc)), eval_of(sc.name()), sc.name())).collect();
        let total: f64 = parts.iter().filter(|(d, _, _)| d.n() > 0).map(|(_, e, _)| eval_frames(*e) as f64).sum();
        parts
            .into_iter()
            .filter(|(d, e, _)| d.n() > 0 && eval_frames(*e) > 0)
            .map(|(d, e, sc)| (eval_frames(e) as f64 / total.max(1.0), d, e, sc))
            .collect()
    };
    let energy_row = |name: String, strata: &[(f64, Sample<'_>, Option<&SceneRow>, &'static str)]| {
        let late = demo.late_j.filter(|l| *l > 0.0);
        let (mut d_sum, mut e_sum, mut var_sum, mut ok) = (0.0, 0.0, 0.0, !strata.is_empty());
        let mut stems_sum = 0.0;
        let first = first_leg(demo.total);
        let (mut n_d_all, mut n_e_all) = (0, 0);
        for (w, sample, e, scene) in strata {
            let d = late.zip(sample.mean_energy_j()).map(|(l, m)| m / l);
            let ev = gated(*e).map(|g| g.metrics.energy_px2_j).zip(late_eval(scene)).map(|(a, l)| a / l);
            let (n_d, n_e) = (sample.n(), eval_frames(*e));
            n_d_all += n_d;
            n_e_all += n_e;
            // Pooled distribution of the configurations chosen on both sides, their px2 energy.
            let mut pooled: BTreeMap<String, f64> = BTreeMap::new();
            for (k, p) in sample.shares() {
                *pooled.entry(k).or_default() += p * n_d as f64;
            }
            if let Some(sh) = gated_shares(*e) {
                for (k, p) in sh {
                    *pooled.entry(k).or_default() += p * n_e as f64;
                }
            }
            let total: f64 = pooled.values().sum();
            let energies: Option<Vec<(f64, f64)>> = pooled
                .iter()
                .map(|(k, wt)| {
                    let j = if k == "none" { Some(0.0) } else { demo.config_energy_j.get(k).copied() };
                    j.map(|j| (wt / total.max(1e-12), j))
                })
                .collect();
            let var = energies.zip(late).map(|(v, l)| {
                let mean: f64 = v.iter().map(|(p, j)| p * j).sum();
                let var: f64 = v.iter().map(|(p, j)| p * (j - mean).powi(2)).sum();
                var * (1.0 / n_d.max(1) as f64 + 1.0 / n_e.max(1) as f64) / (l * l)
            });
            let cycles: Vec<&Cycle> = sample.cycles().collect();
            let stems =
                late.map(|l| gate_stem_bound(&cycles, n_d, first, demo.gate_stem_j, &AdvisoryConfig::default()) / l);
            match (d, ev, var, stems) {
                (Some(d), Some(ev), Some(var), Some(stems)) => {
                    d_sum += w * d;
                    e_sum += w * ev;
                    var_sum += w * w * var;
                    stems_sum += w * stems;
                }
                _ => ok = false,
            }
        }
        let (d, ev, bound) =
            if ok { (Some(d_sum), Some(e_sum), Some(SIGMAS * var_sum.sqrt() + stems_sum)) } else { (None, None, None) };
        bounded_row(name, (d, ev), bound, decidable(n_d_all, n_e_all), true)
    };
    let share_row = |name: String, strata: &[(f64, Sample<'_>, Option<&SceneRow>, &'static str)]| {
        // Weighted shares per configuration on both sides, and each side's units per stratum.
        let mut mine: BTreeMap<String, f64> = BTreeMap::new();
        let mut theirs: BTreeMap<String, f64> = BTreeMap::new();
        let mut parts = Vec::new();
        let (mut n_d_all, mut n_e_all) = (0, 0);
        for (w, sample, e, _) in strata {
            let Some(sh) = gated_shares(*e) else {
                continue;
            };
            let m = sample.shares();
            for (k, p) in &m {
                *mine.entry(k.clone()).or_default() += w * p;
            }
            for (k, p) in &sh {
                *theirs.entry(k.clone()).or_default() += w * p;
            }
            let (n_d, n_e) = (sample.n(), eval_frames(*e));
            n_d_all += n_d;
            n_e_all += n_e;
            parts.push((*w, m, sh, n_d, n_e));
        }
        let demo_top = top(&mine);
        let demo_s = demo_top.as_ref().map_or("-".to_string(), |(k, p)| format!("{k} {:.0}%", 100.0 * p));
        if parts.is_empty() {
            return Row {
                figure: name,
                demo: demo_s,
                eval: "-".into(),
                diff: String::new(),
                flagged: false,
                ratio: None,
            };
        }
        let eval_top = top(&theirs);
        let eval_s = eval_top.as_ref().map_or("-".to_string(), |(k, p)| format!("{k} {:.0}%", 100.0 * p));
        // Both sides' most-chosen configurations: the one nearest its bound speaks for the row.
        let worst = [&eval_top, &demo_top]
            .into_iter()
            .flatten()
            .map(|(k, _)| {
                let (a, b) = (mine.get(k).copied().unwrap_or(0.0), theirs.get(k).copied().unwrap_or(0.0));
                // Σ w² · (the two-proportion test's variance in each stratum).
                let var: f64 = parts
                    .iter()
                    .map(|(w, m, sh, n_d, n_e)| {
                        let t = share_bound(
                            m.get(k).copied().unwrap_or(0.0),
                            *n_d,
                            sh.get(k).copied().unwrap_or(0.0),
                            *n_e,
                        ) / SIGMAS;
                        w * w * t * t
                    })
                    .sum();
                ((a - b).abs(), SIGMAS * var.sqrt())
            })
            .max_by(|x, y| (x.0 / x.1.max(1e-12)).total_cmp(&(y.0 / y.1.max(1e-12))));
        let Some((d, t)) = worst else {
            return Row { figure: name, demo: demo_s, eval: eval_s, diff: String::new(), flagged: false, ratio: None };
        };
        let decided = decidable(n_d_all, n_e_all);
        let (diff, flagged, ratio) = if decided {
            (format!("{:.0} pt ({:.0})", 100.0 * d, 100.0 * t), d > t + FLOAT_SLACK, Some(d / t.max(1e-12)))
        } else {
            (format!("{:.0} pt (too few to decide)", 100.0 * d), false, None)
        };
        Row {
            figure: name,
            demo: format!("{demo_s} /{n_d_all}"),
            eval: format!("{eval_s} /{n_e_all}"),
            diff,
            flagged,
            ratio,
        }
    };
    let all = eval_of("overall");
    let scenes: Vec<SceneKind> = demo.total.per_scene().into_keys().collect();
    let all_strata = strata(&scenes);
    rows.push(map_row("mAP@0.5, all".into(), None, all));
    rows.push(energy_row("energy / late fusion, all".into(), &all_strata));
    rows.push(share_row("most chosen, all".into(), &all_strata));
    let (used, measuring) = demo.sensors.energy_j();
    let demo_gating = (measuring > 0.0).then(|| (measuring - used) / measuring);
    let eval_gating = gated(all).and_then(|g| {
        let (s, m) = (g.sensor_j, g.sensor_all_measuring_j);
        (m > 0.0).then(|| (m - s) / m)
    });
    let gb = gating_bound(demo.total, &AdvisoryConfig::default(), measuring);
    rows.push(bounded_row("sensor energy saved (gating), all".into(), (demo_gating, eval_gating), gb, true, true));
    for &scene in &scenes {
        let e = eval_of(scene.name());
        let one = strata(&[scene]);
        rows.push(map_row(format!("mAP@0.5, {scene}"), Some(scene), e));
        rows.push(energy_row(format!("energy / late fusion, {scene}"), &one));
        rows.push(share_row(format!("most chosen, {scene}"), &one));
    }
    Ok(Comparison { setting, rows, cycles })
}

/// A deliberately wrong copy of the live cycles, for the suite's negative
/// check: every compared cycle is relabelled to run a configuration that
/// eval's `report` chose least in its scene (never, where one exists), so a
/// comparison of it must flag the most-chosen rows wherever they are decided.
pub fn counterfeit(w: &Window, per_scene: &[SceneRow], gate: &str, config_energy_j: &BTreeMap<String, f64>) -> Window {
    let chosen_in = |scene: &str| -> BTreeMap<String, f64> {
        gated_shares(
            per_scene.iter().find(|r| r.gate.as_deref() == Some(gate) && r.scene == scene && r.clock_gating.is_some()),
        )
        .unwrap_or_default()
    };
    let mut out = Window::default();
    let mut prev: Option<Cycle> = None;
    for c in w.cycles() {
        let mut fake = c.clone();
        if classify(prev.as_ref(), c) == Class::Compared {
            let chosen = chosen_in(c.scene.map_or("overall", SceneKind::name));
            let least = config_energy_j
                .keys()
                .min_by(|a, b| {
                    let (x, y) = (chosen.get(*a).copied().unwrap_or(0.0), chosen.get(*b).copied().unwrap_or(0.0));
                    x.total_cmp(&y).then(a.cmp(b))
                })
                .cloned();
            if let Some(name) = least {
                let bs: ecofusion_types::BranchSet = name.split('+').filter_map(|b| b.parse().ok()).collect();
                fake.branches = bs;
            }
        }
        prev = Some(c.clone());
        out.push(fake);
    }
    out
}

/// Reads `report.json` from eval's output folder (the typed [`Report`] eval writes).
pub fn read_report(dir: &Path) -> Result<Report> {
    let p = dir.join("report.json");
    let text = std::fs::read_to_string(&p).map_err(crate::io_err(&p))?;
    serde_json::from_str(&text).map_err(|e| Error::Demo(format!("{}: {e}", p.display())))
}

#[cfg(test)]
mod tests {
    use super::super::truth::{FrameKey, Scored};
    use super::*;
    use ecofusion_eval::tables::Metrics;
    use ecofusion_service::fuse::BoxDet;
    use ecofusion_service::fuse::loss::GroundTruth;
    use ecofusion_types::{Branch, BranchSet, SensorSet};

    /// A metrics block with the fields the comparison reads.
    fn metrics(map: f64, energy: f64, frames: usize, chosen: &[(&str, usize)]) -> Metrics {
        let chosen = chosen.iter().map(|(k, n)| (k.to_string(), *n)).collect();
        Metrics { map: Some(map), energy_px2_j: energy, frames, chosen, ..Metrics::default() }
    }

    /// An EcoFusion row (knowledge gate, λ_E 0.01) of one scene, with clock gating replayed.
    fn eco_row(scene: &str, map: f64, energy: f64, frames: usize, chosen: &[(&str, usize)]) -> SceneRow {
        let m = metrics(map, energy, frames, chosen);
        SceneRow {
            row: "knowledge λ_E=0.01".into(),
            gate: Some("knowledge".into()),
            lambda_e: Some(0.01),
            scene: scene.into(),
            metrics: m.clone(),
            clock_gating: Some(GatedMetrics {
                metrics: m,
                sensor_j: 90.0,
                sensor_all_measuring_j: 100.0,
                radar_gated_fraction: 0.0,
                lidar_gated_fraction: 0.0,
            }),
        }
    }

    /// The late-fusion row of one scene.
    fn late_row(scene: &str, frames: usize) -> SceneRow {
        SceneRow {
            row: "late fusion".into(),
            gate: None,
            lambda_e: None,
            scene: scene.into(),
            metrics: metrics(0.2, 2.0, frames, &[]),
            clock_gating: None,
        }
    }

    /// Eval's per-scene rows as `report.json` writes them, for fog, over `frames` frames.
    fn report(map: f64, energy: f64, chosen: &[(&str, usize)], frames: usize) -> Vec<SceneRow> {
        vec![
            eco_row("fog", map, energy, frames, chosen),
            eco_row("overall", map, energy, frames, chosen),
            late_row("fog", frames),
            late_row("overall", frames),
        ]
    }

    fn energies() -> BTreeMap<String, f64> {
        [("camera_right", 1.0), ("radar", 0.9), ("radar+camera_right", 1.9)]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect()
    }

    /// `slots` radar periods of fog, `per_slot` cycles each, all on
    /// `branches` at their px2 energy, each on a frame whose single box it
    /// finds (a perfect mAP of 1); the first cycle has no frame and the
    /// second still the previous context (both left out).
    fn demo_side(slots: u64, per_slot: u64, branches: BranchSet) -> (Window, RunningMap) {
        let mut w = Window::default();
        let mut m = RunningMap::default();
        let g = GroundTruth { bbox: [0.0, 0.0, 10.0, 10.0], label: 1, difficult: false };
        let cam = SensorSet::EMPTY.with(Sensor::CameraRight);
        let energy = energies()[&branches.to_string()];
        let base = Cycle {
            scene: Some(SceneKind::Fog),
            branches,
            used: branches.sensors(),
            fresh: Some(SensorSet::ALL),
            frame_leg: Some((0, SceneKind::Fog)),
            energy_j: Some(energy),
            deadline_met: true,
            ..Default::default()
        };
        w.push(Cycle { cycle: 0, used: SensorSet::EMPTY, branches: BranchSet::EMPTY, energy_j: None, ..base.clone() });
        w.push(Cycle { cycle: 1, scene: Some(SceneKind::City), ..base.clone() });
        for i in 0..slots * per_slot {
            let t = 1_000_000_000 + i / per_slot * SLOT_NS + i % per_slot;
            w.push(Cycle { cycle: i + 2, source_time_ns: [0, t, 0, 0], used: base.used.union(cam), ..base.clone() });
            if i % per_slot == 0 {
                m.push_scored(Scored {
                    key: FrameKey { leg: 0, camera_index: i as u32 + 1 },
                    scene: SceneKind::Fog,
                    detections: vec![BoxDet { bbox: g.bbox, score: 0.9, label: 1 }],
                    ground_truth: vec![g],
                });
            }
        }
        (w, m)
    }

    fn figures<'a>(
        w: &'a Window,
        m: &'a RunningMap,
        s: &'a SensorLedger,
        e: &'a BTreeMap<String, f64>,
    ) -> DemoFigures<'a> {
        DemoFigures {
            total: w,
            map: m,
            sensors: s,
            late_j: Some(2.0),
            config_energy_j: e,
            gate_stem_j: &NO_GATE_STEMS,
            gate: "knowledge",
            lambda_e: 0.01,
        }
    }

    static NO_GATE_STEMS: BTreeMap<Sensor, f64> = BTreeMap::new();

    fn row(c: &Comparison, name: &str) -> Row {
        c.rows.iter().find(|r| r.figure == name).cloned().unwrap_or_else(|| panic!("no row {name}"))
    }

    const CAM: BranchSet = BranchSet::EMPTY.with(Branch::CameraRight);

    #[test]
    fn agreeing_figures_pass_and_the_transition_cycles_are_left_out() {
        let (w, m) = demo_side(16, 3, CAM);
        let (s, e) = (SensorLedger::default(), energies());
        let ok = compare(&figures(&w, &m, &s, &e), &report(1.0, 1.0, &[("camera_right", 16)], 16)).unwrap();
        assert_eq!(ok.setting, "knowledge λ_E=0.01");
        assert!(ok.flagged().is_empty(), "{}", ok.table());
        assert!(ok.table().contains("All rows within their bounds"), "{}", ok.table());
        assert_eq!(ok.cycles[&Class::Compared], 48);
        assert_eq!((ok.cycles[&Class::NoFrame], ok.cycles[&Class::ContextPending]), (1, 1));
        assert!(ok.table().contains("1 without a frame, 1 before the leg's context"), "{}", ok.table());
        assert_eq!(row(&ok, "energy / late fusion, all").demo, "50.0%");
        // 48 cycles in 16 radar periods: 16 units, as eval's 16 frames.
        assert_eq!(row(&ok, "most chosen, fog").demo, "camera_right 100% /16");
        assert_eq!(row(&ok, "most chosen, fog").eval, "camera_right 100% /16");
        assert!(row(&ok, "most chosen, fog").ratio.is_some(), "decided");
    }

    /// The negative test: with samples large enough to decide, a wrong live
    /// configuration, energy or mAP is flagged.
    #[test]
    fn a_real_disagreement_is_flagged() {
        let radar = BranchSet::EMPTY.with(Branch::Radar);
        let (w, m) = demo_side(40, 2, radar);
        let (s, e) = (SensorLedger::default(), energies());
        // Eval: camera_right in every frame, its energy 1.9 J, mAP 0.3.
        let bad = compare(&figures(&w, &m, &s, &e), &report(0.3, 1.9, &[("camera_right", 40)], 40)).unwrap();
        let flagged: Vec<&str> = bad.flagged().iter().map(|r| r.figure.as_str()).collect();
        for want in
            ["mAP@0.5, all", "energy / late fusion, all", "most chosen, all", "mAP@0.5, fog", "most chosen, fog"]
        {
            assert!(flagged.contains(&want), "{want} not flagged:\n{}", bad.table());
        }
        assert!(bad.table().contains("DIFFERS"));
        // A partial disagreement, 100% against 60% of 40: flagged as well.
        let (w, m) = demo_side(40, 2, CAM);
        let part =
            compare(&figures(&w, &m, &s, &e), &report(1.0, 1.0, &[("camera_right", 24), ("radar", 16)], 40)).unwrap();
        assert!(row(&part, "most chosen, fog").flagged, "{}", part.table());
        // The relabelled copy of agreeing figures is flagged (the suite's negative check).
        let rep = report(1.0, 1.0, &[("camera_right", 40)], 40);
        let fake = counterfeit(&w, &rep, "knowledge", &e);
        let c = compare(&DemoFigures { total: &fake, ..figures(&w, &m, &s, &e) }, &rep).unwrap();
        assert!(row(&c, "most chosen, fog").flagged, "{}", c.table());
        assert!(compare(&figures(&w, &m, &s, &e), &rep).unwrap().flagged().is_empty());
    }

    /// Behind a learned gate the energy rows allow for its stems on a sensor the
    /// two gating schedules may treat differently, and for no more: 0.2 pt of
    /// late fusion's energy apart passes with a 0.226 J lidar stem read by the
    /// gate (the drive's first leg, so one 0.3 s probe window of 10 s: bound
    /// 0.226 J × 0.03 over 2 J, 0.34 pt), is flagged without one, and 10 pt
    /// apart is flagged either way.
    #[test]
    fn a_learned_gates_stems_widen_the_energy_bound_by_the_gating_windows_only() {
        let (w, m) = demo_side(40, 2, CAM);
        let (s, e) = (SensorLedger::default(), energies());
        let stems = BTreeMap::from([(Sensor::Lidar, 0.226)]);
        // The stems are what the demo passes for a learned gate; the report's rows here are
        // labelled `knowledge`, and the bound reads only the stems.
        let learned = DemoFigures { gate_stem_j: &stems, ..figures(&w, &m, &s, &e) };
        let close = report(1.0, 1.004, &[("camera_right", 40)], 40);
        let energy = |c: &Comparison| row(c, "energy / late fusion, fog");
        assert!(!energy(&compare(&learned, &close).unwrap()).flagged, "{}", compare(&learned, &close).unwrap().table());
        assert!(energy(&compare(&figures(&w, &m, &s, &e), &close).unwrap()).flagged);
        let far = report(1.0, 1.2, &[("camera_right", 40)], 40);
        assert!(energy(&compare(&learned, &far).unwrap()).flagged);
    }

    /// Two scenes whose live cycles were left out unevenly (city's slow
    /// configuration missed most deadlines): the all-scenes rows weight each
    /// scene as eval does and agree; pooled, the share would have been 91%
    /// against 50%, beyond its bound.
    #[test]
    fn all_scenes_rows_weight_the_scenes_as_eval() {
        let rc = BranchSet::EMPTY.with(Branch::Radar).with(Branch::CameraRight);
        let (fog, m) = demo_side(80, 2, CAM);
        let (city, _) = demo_side(8, 2, rc);
        let mut w = Window::default();
        for c in fog.cycles() {
            w.push(c.clone());
        }
        for c in city.cycles().iter().skip(2) {
            let t = c.source_time_ns[1] + 100 * SLOT_NS;
            w.push(Cycle {
                scene: Some(SceneKind::City),
                frame_leg: Some((1, SceneKind::City)),
                source_time_ns: [0, t, 0, 0],
                cycle: c.cycle + 1000,
                ..c.clone()
            });
        }
        let rep = vec![
            eco_row("fog", 1.0, 1.0, 80, &[("camera_right", 80)]),
            eco_row("city", 1.0, 1.9, 80, &[("radar+camera_right", 80)]),
            eco_row("overall", 1.0, 1.45, 80, &[("camera_right", 80), ("radar+camera_right", 80)]),
            late_row("fog", 80),
            late_row("city", 80),
            late_row("overall", 80),
        ];
        let (s, e) = (SensorLedger::default(), energies());
        let c = compare(&figures(&w, &m, &s, &e), &rep).unwrap();
        let share = row(&c, "most chosen, all");
        assert!(!share.flagged && share.ratio.is_some(), "{}", c.table());
        assert!(share.demo.contains("50%") && share.demo.ends_with("/88"), "{}", c.table());
        // Pooled as before, the same cycles would have been flagged: 80 + 0 of 88 slots on camera_right.
        let pooled = (80.0 / 88.0 - 0.5f64).abs();
        assert!(pooled > share_bound(80.0 / 88.0, 88, 0.5, 160), "pooling would not have shown the bias");
        let energy = row(&c, "energy / late fusion, all");
        assert_eq!((energy.demo.as_str(), energy.eval.as_str()), ("72.5%", "72.5%"), "{}", c.table());
        assert!(!energy.flagged, "{}", c.table());
        // The same drive with city on the wrong configuration is still flagged, scene and all.
        let wrong: Window = {
            let mut x = Window::default();
            for c in w.cycles() {
                let mut c = c.clone();
                if c.scene == Some(SceneKind::City) && c.frame_leg.is_some() {
                    c.branches = CAM;
                    c.energy_j = Some(1.0);
                }
                x.push(c);
            }
            x
        };
        let bad = compare(&DemoFigures { total: &wrong, ..figures(&w, &m, &s, &e) }, &rep).unwrap();
        assert!(row(&bad, "most chosen, all").flagged, "{}", bad.table());
    }

    #[test]
    fn small_samples_are_too_few_to_decide() {
        // Two-second legs: 8 radar periods, a few left out at the start.
        let radar = BranchSet::EMPTY.with(Branch::Radar);
        let (w, m) = demo_side(6, 2, radar);
        let (s, e) = (SensorLedger::default(), energies());
        let c = compare(&figures(&w, &m, &s, &e), &report(0.3, 1.9, &[("camera_right", 8)], 8)).unwrap();
        let r = row(&c, "most chosen, fog");
        assert!(!r.flagged && r.ratio.is_none() && r.diff.contains("too few to decide"), "{}", c.table());
        assert!(c.flagged().iter().all(|r| !r.figure.starts_with("most chosen")), "{}", c.table());
    }

    #[test]
    fn cycles_are_classified_by_what_constrained_them() {
        let cam = SensorSet::EMPTY.with(Sensor::CameraRight);
        let radar = SensorSet::EMPTY.with(Sensor::Radar);
        let c = Cycle {
            scene: Some(SceneKind::Fog),
            used: cam,
            fresh: Some(SensorSet::ALL.without(Sensor::Radar)),
            gated: radar,
            frame_leg: Some((1, SceneKind::Fog)),
            deadline_met: true,
            ..Default::default()
        };
        let prev = Cycle { scene: Some(SceneKind::Fog), ..c.clone() };
        assert_eq!(classify(Some(&prev), &c), Class::Compared, "gated, not stale");
        let city = Cycle { scene: Some(SceneKind::City), ..c.clone() };
        assert_eq!(classify(Some(&city), &c), Class::CarriedGating);
        assert_eq!(classify(Some(&prev), &Cycle { gated: SensorSet::EMPTY, ..c.clone() }), Class::Stale);
        assert_eq!(classify(Some(&prev), &city), Class::ContextPending);
        assert_eq!(classify(Some(&prev), &Cycle { deadline_met: false, ..c.clone() }), Class::Overrun);
        assert_eq!(classify(Some(&prev), &Cycle { fresh: None, ..c.clone() }), Class::Compared, "not said: not stale");
    }

    #[test]
    fn errors_name_what_eval_has() {
        let (w, m) = demo_side(2, 1, CAM);
        let (s, e) = (SensorLedger::default(), energies());
        let other = DemoFigures { gate: "attention", ..figures(&w, &m, &s, &e) };
        let err = compare(&other, &report(1.0, 1.0, &[], 16)).unwrap_err().to_string();
        assert!(err.contains("knowledge λ_E=0.01"), "{err}");
        assert!(compare(&figures(&w, &m, &s, &e), &[]).is_err());
    }
}
