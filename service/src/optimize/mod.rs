//! The joint energy-loss optimization, docs/design.md §5 steps 4-5.
//!
//! 1. A configuration is *feasible* unless it needs a gated sensor, a stale
//!    sensor (no fresh frame and not gated), has no finite predicted loss, or
//!    its profiled latency does not fit the time left before the deadline.
//! 2. φ' is the feasible configuration of lowest predicted loss; the
//!    candidates are Φ* = { feasible φ : L(φ) − L(φ') ≤ γ }.
//! 3. φ* = argmin over Φ* of (1 − λ_E)·L(φ) + λ_E·E(φ) (ties: lower loss,
//!    then lower index).
//! 4. `wanted`: what step 3 would choose were no sensor gated (gated sensors
//!    taken as fresh), which the clock-gating advisory keeps measuring.
//!
//! φ' is taken among feasible configurations (not all of Φ): an infeasible
//! optimum must not empty the candidate set. [`decide`] is the one decision
//! of the service, `ecofusion eval` and (through the service's frames) the
//! demo; `models/ecofusion_models/decide.py` makes the same one for training
//! and both pass `models/testvectors/decide.json`, ties included. Losses are
//! widened from `f32` and every comparison is in `f64`.
//!
//! ```
//! use ecofusion_service::optimize::{decide, OptimizeParams, Problem};
//! use ecofusion_types::{Branch, BranchSet, Sensor, SensorSet};
//! let configs = [BranchSet::EMPTY.with(Branch::Radar), BranchSet::EMPTY.with(Branch::CameraRight)];
//! let p = Problem {
//!     losses: &[1.0, 1.2], energy_j: &[0.95, 0.94], latency_ms: &[20.0, 20.0], configurations: &configs,
//!     gated: SensorSet::EMPTY, available: SensorSet::ALL, time_left_ms: 100.0,
//! };
//! // γ = 0: only the lowest loss is a candidate.
//! assert_eq!(decide(&p, &OptimizeParams { gamma: 0.0, lambda_e: 0.01 }).chosen, Some(0));
//! // λ_E = 1 and both within γ: the cheaper one.
//! let d = decide(&p, &OptimizeParams { gamma: 0.5, lambda_e: 1.0 });
//! assert_eq!((d.chosen, d.wanted), (Some(1), Some(1)));
//! // The right camera gated: radar is chosen, the camera still wanted.
//! let d = decide(&Problem { gated: SensorSet::EMPTY.with(Sensor::CameraRight), ..p }, &OptimizeParams { gamma: 0.5, lambda_e: 1.0 });
//! assert_eq!((d.chosen, d.wanted), (Some(0), Some(1)));
//! ```

// Index loops mirror the reference implementations line by line.
#![allow(clippy::needless_range_loop)]

use core::cmp::Ordering;
use ecofusion_types::{BranchSet, SensorSet};

/// γ and λ_E.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimizeParams {
    /// Candidate window on predicted loss.
    pub gamma: f64,
    /// Weight of energy against loss, in [0, 1].
    pub lambda_e: f64,
}

impl Default for OptimizeParams {
    /// docs/design.md §5: γ = 0.5, λ_E = 0.01 ([`crate::defaults`]).
    fn default() -> Self {
        Self { gamma: crate::defaults::GAMMA, lambda_e: crate::defaults::LAMBDA_E }
    }
}

/// One cycle's optimization input; slices are indexed by configuration.
#[derive(Debug, Clone, Copy)]
pub struct Problem<'a> {
    /// Predicted loss L(φ).
    pub losses: &'a [f32],
    /// E(φ), joules.
    pub energy_j: &'a [f64],
    /// Profiled latency still needed to run φ, ms.
    pub latency_ms: &'a [f64],
    /// Φ.
    pub configurations: &'a [BranchSet],
    /// Sensors gated by the advisory.
    pub gated: SensorSet,
    /// Sensors with a fresh frame.
    pub available: SensorSet,
    /// Time left before the deadline, ms.
    pub time_left_ms: f64,
}

/// Why a configuration was not a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exclusion {
    /// Needs a gated sensor.
    Gated,
    /// Needs a sensor with no fresh frame.
    Stale,
    /// Profiled latency exceeds the time left.
    OverBudget,
    /// No finite predicted loss.
    NoPrediction,
    /// Feasible, but more than γ above the best.
    OutsideGamma,
}

/// The outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// φ*, or `None` when no configuration is feasible.
    pub chosen: Option<usize>,
    /// φ', the feasible configuration of lowest loss.
    pub best: Option<usize>,
    /// Φ*, by ascending predicted loss.
    pub candidates: Vec<usize>,
    /// Per configuration: `None` for candidates, else why not.
    pub excluded: Vec<Option<Exclusion>>,
    /// What would be chosen were no sensor gated: the sensors the advisory keeps measuring.
    pub wanted: Option<usize>,
}

impl Exclusion {
    /// The wire's code for it (`ecofusion_types::trace::Excluded`).
    pub fn wire(self) -> ecofusion_types::trace::Excluded {
        use ecofusion_types::trace::Excluded;
        match self {
            Exclusion::Gated => Excluded::Gated,
            Exclusion::Stale => Excluded::Stale,
            Exclusion::OverBudget => Excluded::OverBudget,
            Exclusion::NoPrediction => Excluded::NoPrediction,
            Exclusion::OutsideGamma => Excluded::OutsideGamma,
        }
    }
}

impl Decision {
    /// How many configurations were excluded for `why`.
    pub fn count(&self, why: Exclusion) -> usize {
        self.excluded.iter().filter(|e| **e == Some(why)).count()
    }
}

/// Decides one cycle: φ*, its candidates, why the others are not, and what
/// would be chosen without gating.
pub fn decide(p: &Problem<'_>, params: &OptimizeParams) -> Decision {
    let wanted =
        solve(&Problem { gated: SensorSet::EMPTY, available: p.available.union(p.gated), ..*p }, params).chosen;
    Decision { wanted, ..solve(p, params) }
}

/// `f64` order of finite values (`-0.0 == 0.0`, as Python compares them).
fn cmp(a: f64, b: f64) -> Ordering {
    a.partial_cmp(&b).unwrap_or(Ordering::Equal)
}

/// Steps 1-3 (`wanted` left `None`).
fn solve(p: &Problem<'_>, params: &OptimizeParams) -> Decision {
    let n = p.configurations.len();
    let mut excluded: Vec<Option<Exclusion>> = Vec::with_capacity(n);
    for (i, phi) in p.configurations.iter().enumerate() {
        let need = phi.sensors();
        let loss = p.losses.get(i).copied().unwrap_or(f32::NAN);
        let why = if need.iter().any(|s| p.gated.contains(s)) {
            Some(Exclusion::Gated)
        } else if need.iter().any(|s| !p.available.contains(s)) {
            Some(Exclusion::Stale)
        } else if !loss.is_finite() {
            Some(Exclusion::NoPrediction)
        } else if p.latency_ms.get(i).copied().unwrap_or(f64::INFINITY) > p.time_left_ms {
            Some(Exclusion::OverBudget)
        } else {
            None
        };
        excluded.push(why);
    }
    let loss = |i: usize| p.losses[i] as f64;
    let by_loss = |a: &usize, b: &usize| cmp(loss(*a), loss(*b)).then(a.cmp(b));
    let best = (0..n).filter(|&i| excluded[i].is_none()).min_by(by_loss);
    let Some(best) = best else {
        return Decision { chosen: None, best: None, candidates: Vec::new(), excluded, wanted: None };
    };
    let l0 = loss(best);
    for i in 0..n {
        if excluded[i].is_none() && loss(i) - l0 > params.gamma {
            excluded[i] = Some(Exclusion::OutsideGamma);
        }
    }
    let mut candidates: Vec<usize> = (0..n).filter(|&i| excluded[i].is_none()).collect();
    candidates.sort_by(by_loss);
    let energy = |i: usize| p.energy_j.get(i).copied().unwrap_or(f64::INFINITY);
    let objective = |i: usize| (1.0 - params.lambda_e) * loss(i) + params.lambda_e * energy(i);
    let chosen = candidates.iter().copied().min_by(|&a, &b| cmp(objective(a), objective(b)).then(by_loss(&a, &b)));
    Decision { chosen, best: Some(best), candidates, excluded, wanted: None }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ecofusion_types::{Branch, Sensor};

    fn set(bs: &[Branch]) -> BranchSet {
        bs.iter().copied().collect()
    }

    struct Fixture {
        configs: Vec<BranchSet>,
        losses: Vec<f32>,
        energy: Vec<f64>,
        latency: Vec<f64>,
    }

    fn fixture() -> Fixture {
        use Branch::*;
        let configs = vec![
            set(&[Radar]),                                 // 0: cheap, mediocre
            set(&[CameraRight]),                           // 1: cheapest, worst
            set(&[Radar, Lidar, CameraLeft, CameraRight]), // 2: late fusion: best, expensive, slow
            set(&[RadarLidar]),                            // 3: good, mid
            set(&[CameraBoth]),                            // 4
        ];
        Fixture {
            configs,
            losses: vec![1.30, 1.60, 1.00, 1.10, 1.45],
            energy: vec![0.954, 0.945, 3.798, 1.43, 1.16],
            latency: vec![21.9, 21.6, 87.8, 27.1, 26.5],
        }
    }

    fn problem<'a>(f: &'a Fixture, gated: SensorSet, available: SensorSet, time_left_ms: f64) -> Problem<'a> {
        Problem {
            losses: &f.losses,
            energy_j: &f.energy,
            latency_ms: &f.latency,
            configurations: &f.configs,
            gated,
            available,
            time_left_ms,
        }
    }

    #[test]
    fn gamma_zero_picks_lowest_predicted_loss() {
        let f = fixture();
        // Even with energy dominating, γ = 0 leaves only φ'.
        let d = decide(
            &problem(&f, SensorSet::EMPTY, SensorSet::ALL, 100.0),
            &OptimizeParams { gamma: 0.0, lambda_e: 0.99 },
        );
        assert_eq!(d.best, Some(2));
        assert_eq!(d.candidates, vec![2]);
        assert_eq!(d.chosen, Some(2));
    }

    #[test]
    fn lambda_one_picks_cheapest_candidate() {
        let f = fixture();
        let d = decide(
            &problem(&f, SensorSet::EMPTY, SensorSet::ALL, 100.0),
            &OptimizeParams { gamma: 10.0, lambda_e: 1.0 },
        );
        assert_eq!(d.candidates.len(), 5);
        assert_eq!(d.chosen, Some(1), "camera_right is the cheapest");
        // With γ = 0.35 only {2, 3, 0} are within γ of 1.00: the cheapest of those is radar.
        let d = decide(
            &problem(&f, SensorSet::EMPTY, SensorSet::ALL, 100.0),
            &OptimizeParams { gamma: 0.35, lambda_e: 1.0 },
        );
        assert_eq!(d.candidates, vec![2, 3, 0]);
        assert_eq!(d.chosen, Some(0));
        assert_eq!(d.count(Exclusion::OutsideGamma), 2);
    }

    #[test]
    fn default_params_trade_loss_for_energy() {
        let f = fixture();
        // λ_E = 0.01, γ = 0.5: late fusion 0.99·1.00 + 0.038 = 1.028 vs radar_lidar 0.99·1.1 + 0.0143 = 1.103.
        let d = decide(&problem(&f, SensorSet::EMPTY, SensorSet::ALL, 100.0), &OptimizeParams::default());
        assert_eq!(d.chosen, Some(2));
    }

    #[test]
    fn gated_sensor_excludes_its_configurations() {
        let f = fixture();
        let gated = SensorSet::EMPTY.with(Sensor::Lidar);
        let avail = SensorSet::ALL.without(Sensor::Lidar);
        let d = decide(&problem(&f, gated, avail, 100.0), &OptimizeParams { gamma: 0.0, lambda_e: 0.0 });
        assert_eq!(d.excluded[2], Some(Exclusion::Gated));
        assert_eq!(d.excluded[3], Some(Exclusion::Gated));
        assert_eq!(d.chosen, Some(0), "radar alone is the best without lidar");
    }

    #[test]
    fn stale_sensor_excludes_its_configurations() {
        let f = fixture();
        let avail = SensorSet::ALL.without(Sensor::Radar);
        let d = decide(&problem(&f, SensorSet::EMPTY, avail, 100.0), &OptimizeParams { gamma: 0.0, lambda_e: 0.0 });
        for i in [0, 2, 3] {
            assert_eq!(d.excluded[i], Some(Exclusion::Stale), "config {i}");
        }
        assert_eq!(d.chosen, Some(4));
    }

    #[test]
    fn over_budget_configurations_are_excluded() {
        let f = fixture();
        // 50 ms left: late fusion (87.8 ms profiled) does not fit.
        let d =
            decide(&problem(&f, SensorSet::EMPTY, SensorSet::ALL, 50.0), &OptimizeParams { gamma: 0.0, lambda_e: 0.0 });
        assert_eq!(d.excluded[2], Some(Exclusion::OverBudget));
        assert_eq!(d.best, Some(3));
        assert_eq!(d.chosen, Some(3));
        // Nothing fits in 5 ms.
        let d = decide(&problem(&f, SensorSet::EMPTY, SensorSet::ALL, 5.0), &OptimizeParams::default());
        assert_eq!(d.chosen, None);
        assert_eq!(d.count(Exclusion::OverBudget), 5);
    }

    /// `models/testvectors/decide.json`: the Python side's decision, case by case.
    #[test]
    fn matches_the_shared_decision_vectors() {
        #[derive(serde::Deserialize)]
        struct Case {
            name: String,
            configurations: Vec<Vec<u32>>,
            losses: Vec<Option<f32>>,
            energy_j: Vec<f64>,
            latency_ms: Option<Vec<f64>>,
            gated: Vec<String>,
            available: Option<Vec<String>>,
            time_left_ms: Option<f64>,
            gamma: f64,
            lambda_e: f64,
            chosen: Option<usize>,
            best: Option<usize>,
            candidates: Vec<usize>,
            excluded: Vec<Option<String>>,
            wanted: Option<usize>,
        }
        let doc = crate::testvectors::load("decide.json");
        // One home per constant: Python's defaults are the service's.
        assert_eq!(doc["defaults"]["gamma"].as_f64(), Some(crate::defaults::GAMMA));
        assert_eq!(doc["defaults"]["lambda_e"].as_f64(), Some(crate::defaults::LAMBDA_E));
        let cases: Vec<Case> = serde_json::from_value(doc["cases"].clone()).unwrap();
        assert!(cases.len() >= 20);
        let sensors = |names: &[String]| -> SensorSet {
            names.iter().map(|n| *Sensor::ALL.iter().find(|s| s.name() == n).unwrap()).collect()
        };
        let why = |e: Option<Exclusion>| {
            e.map(|e| match e {
                Exclusion::Gated => "gated",
                Exclusion::Stale => "stale",
                Exclusion::NoPrediction => "no_prediction",
                Exclusion::OverBudget => "over_budget",
                Exclusion::OutsideGamma => "outside_gamma",
            })
        };
        for c in &cases {
            let configs: Vec<BranchSet> =
                c.configurations.iter().map(|b| b.iter().map(|&i| Branch::try_from(i).unwrap()).collect()).collect();
            let losses: Vec<f32> = c.losses.iter().map(|l| l.unwrap_or(f32::NAN)).collect();
            let latency = c.latency_ms.clone().unwrap_or_else(|| vec![0.0; configs.len()]);
            let p = Problem {
                losses: &losses,
                energy_j: &c.energy_j,
                latency_ms: &latency,
                configurations: &configs,
                gated: sensors(&c.gated),
                available: c.available.as_deref().map(sensors).unwrap_or(SensorSet::ALL),
                time_left_ms: c.time_left_ms.unwrap_or(f64::INFINITY),
            };
            let d = decide(&p, &OptimizeParams { gamma: c.gamma, lambda_e: c.lambda_e });
            let name = &c.name;
            assert_eq!((d.chosen, d.best, d.wanted), (c.chosen, c.best, c.wanted), "{name}: chosen, best, wanted");
            assert_eq!(d.candidates, c.candidates, "{name}: candidates");
            let got: Vec<Option<&str>> = d.excluded.iter().map(|&e| why(e)).collect();
            let want: Vec<Option<&str>> = c.excluded.iter().map(|e| e.as_deref()).collect();
            assert_eq!(got, want, "{name}: exclusions");
        }
    }

    #[test]
    fn non_finite_predictions_are_not_candidates() {
        let mut f = fixture();
        f.losses[2] = f32::NAN;
        let d = decide(
            &problem(&f, SensorSet::EMPTY, SensorSet::ALL, 100.0),
            &OptimizeParams { gamma: 0.0, lambda_e: 0.0 },
        );
        assert_eq!(d.excluded[2], Some(Exclusion::NoPrediction));
        assert_eq!(d.chosen, Some(3));
    }
}
