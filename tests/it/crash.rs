//! `kill -9` of the service and of a driver, with real processes.

use ecofusion_client::{AdvisorySubscriber, DetectionSubscriber, FrameSubscriber, StatusSubscriber};
use ecofusion_service::serve::ServeSummary;
use ecofusion_tests::{SchedProbe, System, binary, fixture_sequence, wait_for, wait_radar_and_lidar_gated};
use ecofusion_types::{DetectionFrame, Sensor, SensorSet};
use std::time::Duration;

const MS: u64 = 1_000_000;
/// What a driver's reaction may take beyond the spec on an idle machine.
/// Under load, the bound adds twice the worst wake-up delay a `SchedProbe`
/// sees beside the test over the same interval (see `tests/it/gating.rs`):
/// the times compared are the service's advisory stamp and the drivers'
/// capture stamps, so all load can add is a driver's wait for a core, and
/// that is what the probe measures; on an idle machine it is under a
/// millisecond, so a driver a period late still fails.
const SLACK: Duration = Duration::from_millis(60);

#[test]
fn killed_service_lets_gated_drivers_measure_within_lease_and_a_period() {
    let mut sys = System::new("ksvc");
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let service = binary("ecofusion-tests", "ecofusion-test-service");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    let lease_ms = 800u64;
    {
        let node = sys.transport.node("watcher").unwrap();
        let names = sys.transport.names();
        let adv = AdvisorySubscriber::new(&node, &names, None).unwrap();
        let radar_status = StatusSubscriber::new(&node, &names, Some(Sensor::Radar)).unwrap();
        let lidar_status = StatusSubscriber::new(&node, &names, Some(Sensor::Lidar)).unwrap();
        let frames: Vec<(Sensor, FrameSubscriber)> = [Sensor::Radar, Sensor::Lidar]
            .into_iter()
            .map(|s| (s, FrameSubscriber::new(&node, &names.frames(s), &names.frame_events(s)).unwrap()))
            .collect();
        let lease = lease_ms.to_string();
        sys.spawn(
            "service",
            &service,
            &["--want", "camera_left,camera_right", "--hold-ms", "300", "--probe-ms", "0", "--lease-ms", &lease],
        );
        for s in ["radar", "lidar", "camera_left"] {
            sys.spawn(s, &driver, &["--sensor", s, "--sequence", seq.to_str().unwrap(), "--loop"]);
        }
        // Both spinning sensors get gated by the service's policy.
        let gated = wait_radar_and_lidar_gated(&adv, &radar_status, &lidar_status, Duration::from_secs(10));
        let mut last = match gated {
            Ok(a) => Some(a),
            Err(last) => panic!("radar and lidar never gated (last advisory {last:?})\n{}", sys.logs()),
        };
        for (_, sub) in &frames {
            while sub.receive().unwrap().is_some() {}
        }
        let probe = SchedProbe::start();
        let killed_ns = ecofusion_types::monotonic_ns();
        sys.kill9("service");
        // Whatever advisory arrived before the kill is the last one.
        while let Some(a) = adv.try_receive().unwrap() {
            last = Some(a);
        }
        let last = last.unwrap();
        assert_eq!(last.lease_ns, lease_ms * MS);
        // Watch both sensors at once (a subscriber queue is short: waiting on
        // one while the other's queue overflows would lose its first frames).
        let mut first: [Option<u64>; 2] = [None, None];
        let all = wait_for(Duration::from_secs(5), || {
            for (k, (_, sub)) in frames.iter().enumerate() {
                while let Some(f) = sub.receive().unwrap() {
                    let t = f.user_header().capture_time_ns;
                    if t > killed_ns && first[k].is_none() {
                        first[k] = Some(t);
                    }
                }
            }
            first.iter().all(Option::is_some).then_some(())
        });
        assert!(all.is_some(), "gated drivers never measured again after the service died: {first:?}\n{}", sys.logs());
        let slack = probe.slack(SLACK);
        for (k, (s, _)) in frames.iter().enumerate() {
            let t = first[k].unwrap();
            let after = t as i64 - last.expires_ns() as i64;
            ecofusion_tests::note(&format!(
                "{s}: measured again {} ms after the lease lapsed (slack {slack:?})",
                after / MS as i64
            ));
            assert!(after >= 0, "{s} measured before the lease lapsed");
            assert!(
                t <= last.expires_ns() + s.period_ns() + slack.as_nanos() as u64,
                "{s} measured again {} ms after the lease lapsed (bound: one period + {slack:?})",
                after / MS as i64
            );
        }
    }
    sys.finish();
}

fn used(f: &DetectionFrame) -> SensorSet {
    SensorSet::from_bits(f.sensors_used)
}

/// The first detection frame within `timeout` that satisfies `pred`.
fn detection_where(
    sub: &DetectionSubscriber,
    timeout: Duration,
    pred: impl Fn(&DetectionFrame) -> bool,
) -> Option<DetectionFrame> {
    wait_for(timeout, || sub.receive(Duration::from_millis(100)).unwrap().filter(|f| pred(f)))
}

#[test]
fn killed_driver_is_cleaned_up_others_served_and_restart_taken_back() {
    let mut sys = System::new("kdrv");
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let service = binary("ecofusion-tests", "ecofusion-test-service");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    let seq_arg = seq.to_str().unwrap().to_owned();
    let (cam, radar) = (Sensor::CameraLeft, Sensor::Radar);
    {
        let node = sys.transport.node("watcher").unwrap();
        let det = DetectionSubscriber::new(&node, &sys.transport.names(), None).unwrap();
        sys.spawn("service", &service, &["--want", "all", "--probe-ms", "0", "--cleanup-ms", "200"]);
        for s in ["radar", "camera_left"] {
            sys.spawn(s, &driver, &["--sensor", s, "--sequence", &seq_arg, "--loop"]);
        }
        let both = SensorSet::EMPTY.with(cam).with(radar);
        assert!(
            detection_where(&det, Duration::from_secs(10), |f| used(f).is_superset(both)).is_some(),
            "service never used camera and radar together\n{}",
            sys.logs()
        );
        sys.kill9("radar");
        // The service keeps serving the camera without radar ...
        let f = detection_where(&det, Duration::from_secs(3), |f| used(f).contains(cam) && !used(f).contains(radar));
        assert!(f.is_some(), "no camera-only cycle after the radar driver died\n{}", sys.logs());
        // ... and the dead node's resources are cleaned up (by the service: nobody else runs).
        let clean = wait_for(Duration::from_secs(5), || (sys.dead_nodes() == 0).then_some(()));
        assert!(clean.is_some(), "dead radar node never cleaned up\n{}", sys.logs());
        // A restarted driver is taken back.
        sys.spawn("radar2", &driver, &["--sensor", "radar", "--sequence", &seq_arg, "--loop"]);
        let back = detection_where(&det, Duration::from_secs(10), |f| used(f).is_superset(both));
        assert!(back.is_some(), "restarted radar driver not taken back\n{}", sys.logs());
        let (ok, out) = sys.stop("service");
        assert!(ok, "service did not exit cleanly\n{}", sys.logs());
        let report: ServeSummary = serde_json::from_str(out.trim()).expect("service report");
        assert!(report.counts.dead_nodes_cleaned >= 1, "{report}");
        assert_eq!(report.counts.pipeline_errors, 0, "{report}");
    }
    sys.finish();
}
