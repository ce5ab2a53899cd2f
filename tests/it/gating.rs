//! Clock gating against a real replay driver: the test plays the service,
//! publishing advisories, and watches the radar's frames and status.

use ecofusion_client::{AdvisoryPublisher, FrameSubscriber, Ipc, StatusSubscriber};
use ecofusion_tests::{System, binary, fixture_sequence, wait_for};
use ecofusion_types::{ClockGatingAdvisory, Sensor, SensorSet, SensorStatus, ServiceNames, monotonic_ns};
use iceoryx2::node::Node;
use std::time::Duration;

const MS: u64 = 1_000_000;
/// Scheduling slack allowed on a loaded 2-core machine.
const SLACK: u64 = 60 * MS;
const CYCLE: u64 = 100 * MS;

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
        start_driver(&mut sys, "radar", &frames);

        // Gate radar (long lease): no frame captured more than one cycle later.
        let g = gate(1, 10_000, SensorSet::EMPTY.with(Sensor::Radar));
        adv.publish(&g).unwrap();
        let during = frames_for(&frames, Duration::from_millis(1200));
        let late: Vec<_> = during.iter().filter(|t| **t > g.issued_ns + CYCLE).collect();
        assert!(late.is_empty(), "radar published {} frames after being gated", late.len());
        let st = latest_status(&status).expect("status while gated");
        assert_eq!(st.measuring, 0, "status says measuring while gated");
        assert_eq!(st.motor_running, 1, "motor must keep running while gated");
        assert!(st.frames_suppressed >= 3, "suppressed periods not counted: {st:?}");
        // Gated periods cost motor power only: measuring energy stands still.
        let st2 = {
            std::thread::sleep(Duration::from_millis(600));
            latest_status(&status).unwrap()
        };
        assert_eq!(st2.measuring_energy_j, st.measuring_energy_j);
        assert!(st2.motor_energy_j > st.motor_energy_j);

        // Ungate: measuring again within one radar period.
        let u = gate(2, 10_000, SensorSet::EMPTY);
        adv.publish(&u).unwrap();
        let t = first_frame_after(&frames, u.issued_ns, Duration::from_secs(2)).expect("radar did not resume");
        let delay = t - u.issued_ns;
        assert!(delay <= Sensor::Radar.period_ns() + SLACK, "resumed after {} ms", delay / MS);
        let st3 = wait_for(Duration::from_secs(2), || latest_status(&status).filter(|s| s.measuring == 1));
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
        start_driver(&mut sys, "lidar", &frames);
        let lease_ms = 700;
        let g = gate(1, lease_ms, SensorSet::EMPTY.with(Sensor::Lidar).with(Sensor::Radar));
        adv.publish(&g).unwrap();
        // Then silence, as if the service died: the driver must come back by itself.
        let t = first_frame_after(&frames, g.issued_ns + CYCLE, Duration::from_secs(3)).expect("lidar stayed off");
        assert!(t >= g.expires_ns(), "measured {} ms before the lease lapsed", (g.expires_ns() - t) / MS);
        assert!(
            t <= g.expires_ns() + Sensor::Lidar.period_ns() + SLACK,
            "resumed {} ms after the lease lapsed",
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
        // The advice is out before the driver exists.
        adv.publish(&gate(1, 10_000, SensorSet::EMPTY.with(Sensor::Radar))).unwrap();
        spawn_driver(&mut sys, "radar");
        // Like the service: connect newcomers once per 100 ms cycle, which
        // hands them the history sample.
        let mut sent = Vec::new();
        let mut st = None;
        let end = std::time::Instant::now() + Duration::from_millis(2000);
        while std::time::Instant::now() < end {
            adv.update_connections().unwrap();
            while let Some(f) = frames.receive().unwrap() {
                sent.push(f.user_header().capture_time_ns);
            }
            st = status.try_latest().unwrap().or(st);
            std::thread::sleep(Duration::from_millis(100));
        }
        // At most the frame measured before the history sample reached it.
        assert!(sent.len() <= 1, "a late-started gated driver published {} frames", sent.len());
        let st = st.expect("no status from the radar driver");
        assert_eq!(st.measuring, 0);
        assert!(st.frames_suppressed >= 5, "{st:?}");
    }
    sys.finish();
}
