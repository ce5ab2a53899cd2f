//! The clock-gating advisory policy (docs/design.md §6).
//!
//! A gateable sensor (radar, lidar) is gated once no cycle has wanted it for
//! the hold window; it is ungated the first cycle that wants it again, and
//! during a periodic probe (every sensor measures, so learned gates can see
//! the context change). Every advisory carries a lease; the policy re-issues
//! it before the lease runs out, and a driver that sees it expire measures
//! again. Cameras are never gated. Times are `CLOCK_MONOTONIC` nanoseconds.

use crate::defaults;
use ecofusion_types::{ClockGatingAdvisory, Sensor, SensorSet};
use std::time::Duration;

/// Policy settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AdvisoryConfig {
    /// Gate a sensor after no cycle wanted it for this long (default 1 s).
    pub hold: Duration,
    /// Start a probe this long after the previous one began (default 2 s);
    /// `Duration::ZERO` disables probing.
    pub probe_period: Duration,
    /// How long a probe keeps every sensor measuring (default 300 ms: at
    /// least one radar period, so every gate sees a frame of every sensor).
    pub probe_duration: Duration,
    /// Lease of each advisory (default 1 s).
    pub lease: Duration,
    /// Re-issue an unchanged advisory when this much of its lease is left
    /// (default 500 ms).
    pub renew_before: Duration,
    /// Whether gating is enabled at all (false: the advisory never gates).
    pub enabled: bool,
}

impl Default for AdvisoryConfig {
    fn default() -> Self {
        Self {
            hold: Duration::from_millis(defaults::HOLD_MS),
            probe_period: Duration::from_millis(defaults::PROBE_MS),
            probe_duration: Duration::from_millis(defaults::PROBE_DURATION_MS),
            lease: Duration::from_millis(defaults::LEASE_MS),
            renew_before: Duration::from_millis(defaults::LEASE_MS / 2),
            enabled: true,
        }
    }
}

/// The policy's state. Feed it every cycle with [`AdvisoryPolicy::observe`].
///
/// ```
/// use ecofusion_service::advisory::{AdvisoryConfig, AdvisoryPolicy};
/// use ecofusion_types::{Sensor, SensorSet};
/// let cfg = AdvisoryConfig { probe_period: std::time::Duration::ZERO, ..Default::default() };
/// let mut p = AdvisoryPolicy::new(cfg, 0);
/// let cams = SensorSet::EMPTY.with(Sensor::CameraLeft).with(Sensor::CameraRight);
/// assert!(p.observe(0, cams).is_some()); // first advisory: nothing gated yet
/// let a = (1..=10).filter_map(|i| p.observe(i * 100_000_000, cams)).last().unwrap();
/// assert!(a.gated_set().contains(Sensor::Radar)); // unwanted for the 1 s hold window
/// let b = p.observe(1_100_000_000, cams.with(Sensor::Radar)).unwrap();
/// assert!(!b.gated_set().contains(Sensor::Radar)); // wanted again: ungated at once
/// ```
#[derive(Debug, Clone)]
pub struct AdvisoryPolicy {
    cfg: AdvisoryConfig,
    last_wanted_ns: [u64; 4],
    next_probe_ns: u64,
    probe_until_ns: u64,
    current: Option<ClockGatingAdvisory>,
    sequence: u64,
}

impl AdvisoryPolicy {
    /// A policy starting at `now_ns` with every sensor considered wanted.
    pub fn new(cfg: AdvisoryConfig, now_ns: u64) -> Self {
        let next_probe_ns = now_ns.saturating_add(cfg.probe_period.as_nanos() as u64);
        Self { cfg, last_wanted_ns: [now_ns; 4], next_probe_ns, probe_until_ns: 0, current: None, sequence: 0 }
    }

    /// The configuration.
    pub fn config(&self) -> &AdvisoryConfig {
        &self.cfg
    }

    /// The advisory last issued.
    pub fn current(&self) -> Option<&ClockGatingAdvisory> {
        self.current.as_ref()
    }

    /// Sensors gated by the advisory in force at `now_ns` (none once its lease ran out).
    pub fn gated_at(&self, now_ns: u64) -> SensorSet {
        match &self.current {
            Some(a) if now_ns < a.expires_ns() => a.gated_set(),
            _ => SensorSet::EMPTY,
        }
    }

    /// Records that the cycle at `now_ns` wanted `wanted` and returns the
    /// advisory to publish, if it changed or its lease needs renewing.
    pub fn observe(&mut self, now_ns: u64, wanted: SensorSet) -> Option<ClockGatingAdvisory> {
        for s in wanted.iter() {
            self.last_wanted_ns[s.index()] = now_ns;
        }
        let probing = self.probing(now_ns);
        let hold = self.cfg.hold.as_nanos() as u64;
        let mut gated = SensorSet::EMPTY;
        if self.cfg.enabled && !probing {
            for s in Sensor::ALL.into_iter().filter(|s| s.gateable()) {
                if now_ns.saturating_sub(self.last_wanted_ns[s.index()]) >= hold {
                    gated = gated.with(s);
                }
            }
        }
        let lease = self.cfg.lease.as_nanos() as u64;
        let renew = self.cfg.renew_before.as_nanos() as u64;
        let due = match &self.current {
            None => true,
            Some(a) => {
                a.gated_set() != gated || (a.probe != 0) != probing || now_ns.saturating_add(renew) >= a.expires_ns()
            }
        };
        if !due {
            return None;
        }
        self.sequence += 1;
        let a = ClockGatingAdvisory {
            sequence: self.sequence,
            issued_ns: now_ns,
            lease_ns: lease,
            gated: gated.bits(),
            probe: probing as u32,
        };
        self.current = Some(a);
        Some(a)
    }

    fn probing(&mut self, now_ns: u64) -> bool {
        let period = self.cfg.probe_period.as_nanos() as u64;
        if period == 0 {
            return false;
        }
        if now_ns >= self.next_probe_ns {
            self.probe_until_ns = now_ns.saturating_add(self.cfg.probe_duration.as_nanos() as u64);
            self.next_probe_ns = now_ns.saturating_add(period);
        }
        now_ns < self.probe_until_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn cams() -> SensorSet {
        SensorSet::EMPTY.with(Sensor::CameraLeft).with(Sensor::CameraRight)
    }

    #[test]
    fn gates_after_hold_and_never_cameras() {
        let cfg = AdvisoryConfig { probe_period: Duration::ZERO, ..Default::default() };
        let mut p = AdvisoryPolicy::new(cfg, 0);
        let first = p.observe(0, SensorSet::EMPTY).unwrap();
        assert_eq!(first.gated, 0);
        assert_eq!(first.lease_ns, 1_000 * MS);
        assert!(p.observe(900 * MS, SensorSet::EMPTY).is_none() || p.gated_at(900 * MS).is_empty());
        let a = p.observe(1_000 * MS, SensorSet::EMPTY).unwrap();
        assert_eq!(a.gated_set(), SensorSet::EMPTY.with(Sensor::Lidar).with(Sensor::Radar));
        assert!(a.sequence > first.sequence);
        assert_eq!(p.gated_at(1_500 * MS), a.gated_set());
        assert_eq!(p.gated_at(2_000 * MS), SensorSet::EMPTY); // lease out
    }

    #[test]
    fn ungates_on_first_want_and_renews_lease() {
        let cfg = AdvisoryConfig { probe_period: Duration::ZERO, ..Default::default() };
        let mut p = AdvisoryPolicy::new(cfg, 0);
        p.observe(0, cams());
        let g = p.observe(1_000 * MS, cams()).unwrap();
        assert!(g.gated_set().contains(Sensor::Radar));
        // Unchanged: nothing new until the lease nears its end.
        assert!(p.observe(1_100 * MS, cams()).is_none());
        let renewed = p.observe(1_500 * MS, cams()).unwrap();
        assert_eq!(renewed.gated, g.gated);
        assert_eq!(renewed.issued_ns, 1_500 * MS);
        let u = p.observe(1_600 * MS, cams().with(Sensor::Lidar)).unwrap();
        assert!(!u.gated_set().contains(Sensor::Lidar));
        assert!(u.gated_set().contains(Sensor::Radar));
    }

    #[test]
    fn probe_ungates_everything_periodically() {
        let cfg = AdvisoryConfig {
            probe_period: Duration::from_secs(2),
            probe_duration: Duration::from_millis(300),
            ..Default::default()
        };
        let mut p = AdvisoryPolicy::new(cfg, 0);
        let mut seen_probe_at = None;
        let mut gated_before_probe = false;
        for i in 0..=30 {
            let t = i * 100 * MS;
            p.observe(t, cams());
            let a = *p.current().unwrap();
            if t < 2_000 * MS && a.gated != 0 {
                gated_before_probe = true;
            }
            if a.probe == 1 && seen_probe_at.is_none() {
                seen_probe_at = Some(t);
                assert_eq!(a.gated, 0);
            }
            if t >= 2_300 * MS {
                assert_eq!(a.probe, 0, "probe over at {t}");
                assert_ne!(a.gated, 0, "gated again after probe at {t}");
            }
        }
        assert!(gated_before_probe);
        assert_eq!(seen_probe_at, Some(2_000 * MS));
    }

    #[test]
    fn disabled_never_gates() {
        let cfg = AdvisoryConfig { enabled: false, ..Default::default() };
        let mut p = AdvisoryPolicy::new(cfg, 0);
        for i in 0..50 {
            p.observe(i * 100 * MS, SensorSet::EMPTY);
            assert_eq!(p.current().unwrap().gated, 0);
        }
    }
}
