//! Lanes: which of a cycle's stem runs and branches run side by side on
//! which thread.
//!
//! The branches of one configuration share nothing but their read-only stem
//! features, and on a small CPU one Faster R-CNN branch does not keep two
//! cores busy (its RPN, RoI align and NMS are largely serial); stems on
//! different sessions are as independent. So the pipeline runs them on up
//! to `lanes` threads at once, each lane its items in turn. [`assign`]
//! balances the lanes by the energy profile's latencies: longest first, each
//! onto the lane that is free soonest (the LPT rule), so the stage ends with
//! the slowest lane.

/// `items` spread over at most `lanes` lanes by `latency_ms` (longest
/// first, each to the least-loaded lane); empty lanes are left out, and
/// within a lane items keep the order they are given in. `lanes` 0 or 1
/// gives one lane with every item.
///
/// ```
/// use ecofusion_service::ecofusion::lanes::assign;
/// use ecofusion_types::Branch::*;
/// let cost = |b| match b { CameraLeft | CameraRight => 23.0, _ => 16.0 };
/// let lanes = assign(&[Radar, CameraLeft, CameraRight, Lidar], 2, cost);
/// assert_eq!(lanes, vec![vec![Radar, CameraLeft], vec![CameraRight, Lidar]]);
/// assert_eq!(assign(&[Radar, Lidar], 1, cost), vec![vec![Radar, Lidar]]);
/// ```
pub fn assign<T: Copy>(branches: &[T], lanes: usize, latency_ms: impl Fn(T) -> f64) -> Vec<Vec<T>> {
    let n = lanes.clamp(1, branches.len().max(1));
    let mut order: Vec<usize> = (0..branches.len()).collect();
    // Stable: equal latencies keep the given order.
    order.sort_by(|&a, &b| latency_ms(branches[b]).total_cmp(&latency_ms(branches[a])));
    let mut load = vec![0.0f64; n];
    let mut lane_of = vec![0usize; branches.len()];
    for i in order {
        let lane = (0..n).min_by(|&a, &b| load[a].total_cmp(&load[b])).unwrap_or(0);
        load[lane] += latency_ms(branches[i]).max(0.0);
        lane_of[i] = lane;
    }
    let mut out: Vec<Vec<T>> = (0..n).map(|_| Vec::new()).collect();
    for (i, &b) in branches.iter().enumerate() {
        out[lane_of[i]].push(b);
    }
    out.retain(|l| !l.is_empty());
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use ecofusion_types::Branch::{self, *};

    #[test]
    fn every_branch_runs_once_and_the_slowest_lane_is_balanced() {
        let cost = |b: Branch| (b.index() + 1) as f64 * 5.0;
        for lanes in 0..5 {
            let all: Vec<Branch> = Branch::ALL.to_vec();
            let got = assign(&all, lanes, cost);
            let mut flat: Vec<Branch> = got.iter().flatten().copied().collect();
            flat.sort_by_key(|b| b.index());
            assert_eq!(flat, all, "{lanes} lanes: {got:?}");
            assert_eq!(got.len(), lanes.clamp(1, 7));
            let loads: Vec<f64> = got.iter().map(|l| l.iter().map(|&b| cost(b)).sum()).collect();
            let (max, min) = loads.iter().fold((0.0f64, f64::MAX), |(a, b), &x| (a.max(x), b.min(x)));
            // LPT: the spread is at most the longest single branch.
            assert!(max - min <= 35.0 + 1e-9, "{lanes} lanes: {loads:?}");
        }
    }

    #[test]
    fn fewer_branches_than_lanes_and_none_at_all() {
        assert_eq!(assign(&[Radar], 4, |_| 1.0), vec![vec![Radar]]);
        assert!(assign::<Branch>(&[], 2, |_| 1.0).is_empty());
    }
}
