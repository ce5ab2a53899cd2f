//! The fault schedule: which fault, on what, with which delays, drawn from
//! the seed alone, so the same seed replays the same schedule.

use ecofusion_types::Sensor;
use rand::{Rng, SeedableRng};

/// Uniform in `lo..=hi` (the modulo bias is irrelevant here).
fn pick(rng: &mut ChaCha8Rng, lo: u64, hi: u64) -> u64 {
    lo + rng.next_u64() % (hi - lo + 1)
}
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Duration;

/// The kinds of fault the soak injects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// `kill -9` of a sensor driver, restarted after a delay.
    KillDriver,
    /// `kill -9` of the service, restarted after a delay.
    KillService,
    /// `kill -9` of the consumer, restarted after a delay.
    KillConsumer,
    /// SIGSTOP of a driver, SIGCONT after up to 2 s.
    StopDriver,
    /// SIGSTOP of the service, SIGCONT after up to 2 s.
    StopService,
    /// A driver replaced for 3 s by one replaying at ten times its rate.
    Flood,
    /// A burst of malformed frames on a sensor's service (wrong length,
    /// dimensions, sensor, a sequence going back).
    Malformed,
    /// A driver whose sensor goes silent for 3 to 5 s while the process
    /// lives on (SIGUSR1 mutes it, a second SIGUSR1 unmutes it).
    Silent,
}

impl FaultKind {
    /// Every kind.
    pub const ALL: [FaultKind; 8] = [
        FaultKind::KillDriver,
        FaultKind::KillService,
        FaultKind::KillConsumer,
        FaultKind::StopDriver,
        FaultKind::StopService,
        FaultKind::Flood,
        FaultKind::Malformed,
        FaultKind::Silent,
    ];

    /// snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::KillDriver => "kill_driver",
            FaultKind::KillService => "kill_service",
            FaultKind::KillConsumer => "kill_consumer",
            FaultKind::StopDriver => "stop_driver",
            FaultKind::StopService => "stop_service",
            FaultKind::Flood => "flood",
            FaultKind::Malformed => "malformed",
            FaultKind::Silent => "silent",
        }
    }
}

/// One planned fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fault {
    /// What.
    pub kind: FaultKind,
    /// The sensor whose driver (or frame service) it hits, where it hits one.
    #[serde(serialize_with = "sensor_name")]
    pub sensor: Sensor,
    /// Restart delay, stop length or flood/silence length.
    #[serde(serialize_with = "millis")]
    pub hold: Duration,
    /// Quiet time after this fault has recovered, before the next.
    #[serde(serialize_with = "millis")]
    pub gap: Duration,
}

fn sensor_name<S: serde::Serializer>(s: &Sensor, ser: S) -> Result<S::Ok, S::Error> {
    ser.serialize_str(s.name())
}

fn millis<S: serde::Serializer>(d: &Duration, ser: S) -> Result<S::Ok, S::Error> {
    ser.serialize_u64(d.as_millis() as u64)
}

/// The fault schedule of `seed`: rounds of every kind in a shuffled order
/// (so every kind comes as often as any other, give or take one), each
/// with its target and delays drawn from the same stream.
///
/// ```
/// use xtask::soak::faults::schedule;
/// assert_eq!(schedule(1, 40), schedule(1, 40));
/// assert_ne!(schedule(1, 40), schedule(2, 40));
/// ```
pub fn schedule(seed: u64, n: usize) -> Vec<Fault> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let mut round = FaultKind::ALL;
        for i in (1..round.len()).rev() {
            let j = pick(&mut rng, 0, i as u64) as usize;
            round.swap(i, j);
        }
        for kind in round {
            let sensor = Sensor::ALL[pick(&mut rng, 0, 3) as usize];
            let ms = |rng: &mut ChaCha8Rng, lo: u64, hi: u64| Duration::from_millis(pick(rng, lo, hi));
            let hold = match kind {
                FaultKind::KillDriver | FaultKind::KillService | FaultKind::KillConsumer => ms(&mut rng, 200, 2000),
                FaultKind::StopDriver | FaultKind::StopService => ms(&mut rng, 100, 2000),
                FaultKind::Flood => ms(&mut rng, 2500, 3500),
                FaultKind::Malformed => Duration::ZERO,
                FaultKind::Silent => ms(&mut rng, 3000, 5000),
            };
            let gap = ms(&mut rng, 500, 2500);
            out.push(Fault { kind, sensor, hold, gap });
        }
    }
    out.truncate(n);
    out
}
