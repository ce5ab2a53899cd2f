//! Clock gating against a real replay driver: the test plays the service,
//! publishing advisories, and watches the radar's frames and status.

use ecofusion_client::{AdvisoryPublisher, FrameSubscriber, Ipc, StatusSubscriber};
use ecofusion_drivers::replay::DriverReport;
use ecofusion_tests::{SchedProbe, System, binary, fixture_sequence, wait_for};
use ecofusion_types::{ClockGatingAdvisory, Sensor, SensorSet, SensorStatus, ServiceNames, monotonic_ns};
use iceoryx2::node::Node;
use std::time::Duration;

const MS: u64 = 1_000_000;
/// What a driver's reaction may take beyond the spec on an idle machine (its
/// own work between deciding and stamping a frame).
const SLACK: Duration = Duration::from_millis(60);
const CYCLE: u64 = 100 * MS;

// Why these bounds cannot fail by chance. Every time compared is a stamp of
// the processes themselves (the advisory's issue time, the driver's capture
// time in the frame header), never the test's receive time. What load can
// still add is the wait of the driver (or the test, between stamping an
// advisory and publishing it) for a core. A `SchedProbe` runs beside each
// test and sees the wake-up delays this machine gives at that moment; every
// real-time bound adds twice the worst of them over the interval it covers
// (`SchedProbe::slack`). On an idle machine that is well under a
// millisecond, so a driver a period late still fails.

fn ns(d: Duration) -> u64 {
    d.as_nanos() as u64
}

/// Capture times of every radar frame received within `window`.
fn frames_for(sub: &FrameSubscriber, window: Duration) -> Vec<u64> {
    let end = std::time::Instant::now() + window;
    let mut v = Vec::new();
    while let Some(left) = end.checked_duration_since(std::time::Instant::now()) {
        if let Some(f) = sub.receive_timeout(left).unwrap() {
            v.push(f.user_header().capture_time_ns);
        }
    }
    v
}

fn first_frame_after(sub: &FrameSubscriber, after_ns: u64, timeout: Duration) -> Option<u64> {
    wait_for(timeout, || {
        let f = sub.receive_timeout(Duration::from_millis(50)).unwrap()?;
        let t = f.user_header().capture_time_ns;
        (t > after_ns).then_some(t)
    })
}

fn latest_status(sub: &StatusSubscriber) -> Option<SensorStatus> {
    sub.latest(Duration::from_secs(1)).unwrap()
}

/// The test in the service's place: its node, advisory publisher and subscribers.
struct FakeService {
    node: Node<Ipc>,
    names: ServiceNames,
    adv: AdvisoryPublisher,
}

impl FakeService {
    fn new(sys: &System) -> Self {
        let node = sys.transport.node("fake-service").unwrap();
        let names = sys.transport.names();
        let adv = AdvisoryPublisher::new(&node, &names, None).unwrap();
        FakeService { node, names, adv }
    }

    fn frames(&self, s: Sensor) -> FrameSubscriber {
        FrameSubscriber::new(&self.node, &self.names.frames(s), &self.names.frame_events(s)).unwrap()
    }

    fn status(&self, s: Sensor) -> StatusSubscriber {
        StatusSubscriber::new(&self.node, &self.names, Some(s)).unwrap()
    }
}

/// Starts a looping replay driver for `sensor`.
fn spawn_driver(sys: &mut System, sensor: &str) {
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    sys.spawn(sensor, &driver, &["--sensor", sensor, "--sequence", seq.to_str().unwrap(), "--loop"]);
}

/// Starts the driver and waits for its first frame.
fn start_driver(sys: &mut System, sensor: &str, frames: &FrameSubscriber) {
    spawn_driver(sys, sensor);
    assert!(
        first_frame_after(frames, 0, Duration::from_secs(10)).is_some(),
        "{sensor} never published\n{}",
        sys.logs()
    );
}

fn gate(seq: u64, lease_ms: u64, gated: SensorSet) -> ClockGatingAdvisory {
    ClockGatingAdvisory {
        sequence: seq,
        issued_ns: monotonic_ns(),
        lease_ns: lease_ms * MS,
        gated: gated.bits(),
        probe: 0,
    }
}

#[test]
fn advisory_gates_radar_within_a_cycle_and_ungating_resumes_within_a_period() {
    let mut sys = System::new("gate");
    {
        let svc = FakeService::new(&sys);
        let adv = &svc.adv;
        let frames = svc.frames(Sensor::Radar);
        let status = svc.status(Sensor::Radar);
        let probe = SchedProbe::start();
        start_driver(&mut sys, "radar", &frames);

        // Gate radar (a lease far longer than the test): no frame captured
        // more than one cycle later. A frame the driver decided to measure
        // just before the advisory came may carry a later stamp only by the
        // time it waited for a core in between: the probe's slack.
        probe.reset();
        let g = gate(1, 60_000, SensorSet::EMPTY.with(Sensor::Radar));
        adv.publish(&g).unwrap();
        let during = frames_for(&frames, Duration::from_millis(1200));
        let bound = g.issued_ns + CYCLE + ns(probe.slack(Duration::ZERO));
        let late: Vec<_> = during.iter().filter(|t| **t > bound).collect();
        assert!(
            late.is_empty(),
            "radar published {} frames after being gated (worst wake-up delay {:?})",
            late.len(),
            probe.worst()
        );
        // The driver counts suppressed periods as they pass; a starved driver
        // passes fewer per second, so wait for them rather than for a time.
        let st = wait_for(Duration::from_secs(10), || latest_status(&status).filter(|s| s.frames_suppressed >= 3));
        let st = st.unwrap_or_else(|| panic!("suppressed periods not counted: {:?}", latest_status(&status)));
        assert_eq!(st.measuring, 0, "status says measuring while gated");
        assert_eq!(st.motor_running, 1, "motor must keep running while gated");
        // Gated periods cost motor power only: measuring energy stands still.
        let st2 = wait_for(Duration::from_secs(10), || {
            latest_status(&status).filter(|s| s.frames_suppressed >= st.frames_suppressed + 2)
        });
        let st2 = st2.expect("no further gated period");
        assert_eq!(st2.measuring_energy_j, st.measuring_energy_j);
        assert!(st2.motor_energy_j > st.motor_energy_j);

        // Ungate: measuring again within one radar period.
        probe.reset();
        let u = gate(2, 60_000, SensorSet::EMPTY);
        adv.publish(&u).unwrap();
        let t = first_frame_after(&frames, u.issued_ns, Duration::from_secs(5)).expect("radar did not resume");
        let delay = t - u.issued_ns;
        let slack = probe.slack(SLACK);
        ecofusion_tests::note(&format!("radar resumed after {} ms (slack {slack:?})", delay / MS));
        assert!(
            delay <= Sensor::Radar.period_ns() + ns(slack),
            "resumed after {} ms (bound: one period + {slack:?})",
            delay / MS
        );
        let st3 = wait_for(Duration::from_secs(5), || latest_status(&status).filter(|s| s.measuring == 1));
        assert!(st3.is_some_and(|s| s.measuring_energy_j > st2.measuring_energy_j));
    }
    sys.finish();
}

#[test]
fn lapsed_lease_resumes_gated_driver() {
    let mut sys = System::new("lease");
    {
        let svc = FakeService::new(&sys);
        let adv = &svc.adv;
        let frames = svc.frames(Sensor::Lidar);
        let probe = SchedProbe::start();
        start_driver(&mut sys, "lidar", &frames);
        let lease_ms = 700;
        probe.reset();
        let g = gate(1, lease_ms, SensorSet::EMPTY.with(Sensor::Lidar).with(Sensor::Radar));
        adv.publish(&g).unwrap();
        // Then silence, as if the service died: the driver must come back by itself.
        // Every frame up to the first one at or after the lapse: the earlier
        // ones may only be frames decided before the gate came (as above).
        let mut early = Vec::new();
        let t = wait_for(Duration::from_secs(5), || {
            let f = frames.receive_timeout(Duration::from_millis(50)).unwrap()?;
            let t = f.user_header().capture_time_ns;
            if t >= g.expires_ns() {
                return Some(t);
            }
            early.push(t);
            None
        });
        let t = t.expect("lidar stayed off");
        let gated_by = g.issued_ns + CYCLE + ns(probe.slack(Duration::ZERO));
        let before: Vec<_> = early.iter().filter(|e| **e > gated_by).map(|e| (g.expires_ns() - e) / MS).collect();
        assert!(before.is_empty(), "measured before the lease lapsed (ms before): {before:?}");
        let slack = probe.slack(SLACK);
        ecofusion_tests::note(&format!(
            "lidar resumed {} ms after the lapse (slack {slack:?})",
            (t - g.expires_ns()) / MS
        ));
        assert!(
            t <= g.expires_ns() + Sensor::Lidar.period_ns() + ns(slack),
            "resumed {} ms after the lease lapsed (bound: one period + {slack:?})",
            (t - g.expires_ns()) / MS
        );
    }
    sys.finish();
}

#[test]
fn late_driver_takes_the_current_advisory_from_history() {
    let mut sys = System::new("late");
    {
        let svc = FakeService::new(&sys);
        let adv = &svc.adv;
        let frames = svc.frames(Sensor::Radar);
        let status = svc.status(Sensor::Radar);
        // The advice is out before the driver exists (a lease far longer than the test).
        adv.publish(&gate(1, 60_000, SensorSet::EMPTY.with(Sensor::Radar))).unwrap();
        let probe = SchedProbe::start();
        spawn_driver(&mut sys, "radar");
        // Like the service: connect newcomers once per 100 ms cycle, which
        // hands them the history sample. Until 5 periods are suppressed (a
        // count of the driver's periods, not a time: a starved driver passes
        // fewer per second).
        let mut sent = Vec::new();
        let mut st: Option<SensorStatus> = None;
        let mut connects = Vec::new();
        let end = std::time::Instant::now() + Duration::from_secs(20);
        while std::time::Instant::now() < end && st.is_none_or(|s| s.frames_suppressed < 5) {
            let t0 = monotonic_ns();
            adv.update_connections().unwrap();
            connects.push((t0, monotonic_ns()));
            while let Some(f) = frames.receive().unwrap() {
                sent.push(f.user_header().capture_time_ns);
            }
            st = status.try_latest().unwrap().or(st);
            std::thread::sleep(Duration::from_millis(100));
        }
        while let Some(f) = frames.receive().unwrap() {
            sent.push(f.user_header().capture_time_ns);
        }
        // The driver's advisory subscriber exists before its first frame, so
        // the first connect begun after that frame's capture hands it the
        // history sample. Frames measured before then are allowed (one on a
        // timely loop; more only if this test was kept off a core longer than
        // a radar period); none stamped after it, beyond the wait for a core
        // between the driver's decision and its stamp.
        let first = sent.iter().min().copied();
        if let Some(handed) = first.and_then(|first| connects.iter().find(|(t0, _)| *t0 > first)).map(|c| c.1) {
            let bound = handed + ns(probe.slack(Duration::ZERO));
            let after: Vec<_> = sent.iter().filter(|t| **t > bound).collect();
            assert!(
                after.is_empty(),
                "a late-started gated driver measured {} frames after taking the advisory (of {}; worst wake-up delay {:?})",
                after.len(),
                sent.len(),
                probe.worst()
            );
        }
        let st = st.expect("no status from the radar driver");
        assert_eq!(st.measuring, 0);
        assert!(st.frames_suppressed >= 5, "{st:?}");
    }
    sys.finish();
}

#[test]
fn muted_driver_loses_its_frames_but_lives_and_unmutes_within_a_period() {
    let mut sys = System::new("mute");
    {
        let svc = FakeService::new(&sys);
        let frames = svc.frames(Sensor::Lidar);
        let status = svc.status(Sensor::Lidar);
        let probe = SchedProbe::start();
        let driver = binary("ecofusion-drivers", "ecofusion-driver");
        let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
        let pid = sys.spawn("lidar", &driver, &["--sensor", "lidar", "--sequence", seq.to_str().unwrap(), "--loop"]);
        assert!(
            first_frame_after(&frames, 0, Duration::from_secs(10)).is_some(),
            "lidar never published\n{}",
            sys.logs()
        );
        probe.reset();
        let muted_at = monotonic_ns();
        ecofusion_tests::sigusr1(pid);
        // A frame decided before the signal may still come; none captured after it.
        let seen = frames_for(&frames, Duration::from_millis(1500));
        let late: Vec<u64> = seen
            .iter()
            .filter(|t| **t > muted_at + ns(probe.slack(Duration::ZERO)))
            .map(|t| (t - muted_at) / MS)
            .collect();
        assert!(late.is_empty(), "frames captured after the mute (ms after): {late:?}");
        // The driver lives on: its status keeps coming, measuring, and sends nothing more.
        let a = latest_status(&status).expect("a muted driver still reports its status");
        std::thread::sleep(Duration::from_millis(500));
        let b = latest_status(&status).expect("status keeps coming");
        assert!(b.time_ns > a.time_ns && b.measuring == 1, "{a:?} then {b:?}");
        assert_eq!(b.frames_sent, a.frames_sent, "a muted driver sends nothing");
        probe.reset();
        let unmuted_at = monotonic_ns();
        ecofusion_tests::sigusr1(pid);
        let t = first_frame_after(&frames, unmuted_at, Duration::from_secs(3)).expect("lidar stayed silent");
        let slack = probe.slack(SLACK);
        assert!(
            t <= unmuted_at + Sensor::Lidar.period_ns() + ns(slack),
            "spoke again {} ms after the unmute (bound: one period + {slack:?})",
            (t - unmuted_at) / MS
        );
        let (stopped, out) = sys.stop("lidar");
        assert!(stopped, "the driver ends cleanly after a mute\n{}", sys.logs());
        let report: DriverReport = out.lines().rev().find_map(|l| serde_json::from_str(l).ok()).expect("a report line");
        assert!(report.replay.muted >= 5, "its report counts the lost frames: {out}");
    }
    sys.finish();
}
