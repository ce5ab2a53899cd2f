//! The paper's Table 2 configurations, as branch sets and `ecofusion serve`
//! flags, and the configurations EcoFusion picks most on a pack's test split.
//!
//! Early fusion "C_L + C_R + L" has no single branch in the seven-branch
//! topology (docs/design.md §4): it is `camera_both + camera_lidar`, the two
//! early-fusion branches whose inputs are exactly both cameras and lidar
//! (one branch more than the paper's single early-fusion network).

use ecofusion_types::manifest::Manifest;
use ecofusion_types::{Branch, BranchSet};

/// One row of Table 2.
#[derive(Debug, Clone, PartialEq)]
pub struct Baseline {
    /// Short label for tables (`C_L`, `late`, `ecofusion-0.01`, ...).
    pub label: String,
    /// The forced configuration; `None` for EcoFusion rows (the gate picks).
    pub branches: Option<BranchSet>,
    /// The `ecofusion serve` pipeline flags that select it.
    pub service_args: Vec<String>,
}

/// A baseline as `ecofusion-bench-e2e baselines` lists it and `cargo xtask
/// bench-check` reads it: what selects it.
///
/// ```
/// use ecofusion_benches::baselines::{BaselineFlags, table2};
/// let rows: Vec<BaselineFlags> = table2().iter().map(BaselineFlags::from).collect();
/// let text = serde_json::to_string(&rows).unwrap();
/// let back: Vec<BaselineFlags> = serde_json::from_str(&text).unwrap();
/// assert_eq!(back, rows);
/// ```
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BaselineFlags {
    /// Short label.
    pub label: String,
    /// The `ecofusion serve` pipeline flags.
    pub service_args: Vec<String>,
}

impl From<&Baseline> for BaselineFlags {
    fn from(b: &Baseline) -> Self {
        BaselineFlags { label: b.label.clone(), service_args: b.service_args.clone() }
    }
}

fn forced(label: &str, branches: &[Branch]) -> Baseline {
    let set: BranchSet = branches.iter().copied().collect();
    let names: Vec<&str> = branches.iter().map(|b| b.name()).collect();
    Baseline { label: label.into(), branches: Some(set), service_args: vec!["--configuration".into(), names.join("+")] }
}

/// EcoFusion with the attention gate (the paper's best) at `lambda_e`.
pub fn ecofusion(lambda_e: f64) -> Baseline {
    Baseline {
        label: format!("ecofusion-{lambda_e}"),
        branches: None,
        service_args: vec!["--gate".into(), "attention".into(), "--lambda-e".into(), lambda_e.to_string()],
    }
}

/// Every row of Table 2: four single sensors, early fusion, late fusion and
/// EcoFusion at λ_E = 0, 0.01 and 0.05.
///
/// ```
/// let rows = ecofusion_benches::baselines::table2();
/// assert_eq!(rows.len(), 9);
/// assert_eq!(rows[5].service_args[1], "radar+camera_left+camera_right+lidar");
/// ```
pub fn table2() -> Vec<Baseline> {
    use Branch::*;
    vec![
        forced("C_L", &[CameraLeft]),
        forced("C_R", &[CameraRight]),
        forced("R", &[Radar]),
        forced("L", &[Lidar]),
        forced("early", &[CameraBoth, CameraLidar]),
        forced("late", &[Radar, CameraLeft, CameraRight, Lidar]),
        ecofusion(0.0),
        ecofusion(0.01),
        ecofusion(0.05),
    ]
}

/// The configurations EcoFusion picks most on the pack's test split: the
/// attention gate's `most_chosen` from the pack's provenance metrics
/// (`ecofusion_selection`, written by training), else, for packs without it,
/// the knowledge table's configurations by how many scene kinds pick them.
/// Returns at most `k`, with where they came from.
pub fn most_chosen(m: &Manifest, k: usize) -> (Vec<BranchSet>, &'static str) {
    let sets = m.configuration_sets();
    let from_metrics: Vec<BranchSet> = m
        .provenance
        .metrics
        .get("ecofusion_selection")
        .and_then(|s| s.get("attention"))
        .and_then(|a| a.get("most_chosen"))
        .and_then(|c| c.as_array())
        .map(|list| {
            list.iter()
                .filter_map(|c| c.as_array())
                .map(|idx| {
                    idx.iter()
                        .filter_map(|i| i.as_u64())
                        .filter_map(|i| Branch::ALL.get(i as usize).copied())
                        .collect::<BranchSet>()
                })
                .filter(|s| !s.is_empty())
                .collect()
        })
        .unwrap_or_default();
    if !from_metrics.is_empty() {
        return (from_metrics.into_iter().take(k).collect(), "test-split selection of the attention gate");
    }
    let mut count: Vec<(usize, usize)> = Vec::new();
    for &c in m.gates.knowledge.values() {
        match count.iter_mut().find(|(i, _)| *i == c) {
            Some(e) => e.1 += 1,
            None => count.push((c, 1)),
        }
    }
    count.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let out = count.into_iter().filter_map(|(i, _)| sets.get(i).copied()).take(k).collect();
    (out, "knowledge table (pack has no test-split selection metrics)")
}
