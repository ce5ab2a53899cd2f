//! The service's clock-gating advisory follows what its decisions want, with
//! the real serve loop, real replay drivers and real shared memory.

use ecofusion_client::{AdvisorySubscriber, StatusSubscriber};
use ecofusion_tests::{System, binary, fixture_sequence, wait_radar_and_lidar_gated};
use ecofusion_types::Sensor;
use std::time::Duration;

/// A learned gate runs the stems of every sensor it reads before it decides, so
/// its cycles use the radar and the lidar whatever they choose. A configuration
/// that needs neither must still let the advisory gate both (docs/design.md §5
/// step 7), or clock gating never engages behind a learned gate.
#[test]
fn sensors_a_cycle_reads_but_does_not_want_are_gated() {
    let mut sys = System::new("advread");
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let service = binary("ecofusion-tests", "ecofusion-test-service");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    // The test's own node and ports live in this block, so they are gone when
    // `finish` checks that nothing is left in shared memory.
    {
        let node = sys.transport.node("watcher").unwrap();
        let names = sys.transport.names();
        let adv = AdvisorySubscriber::new(&node, &names, None).unwrap();
        let radar = StatusSubscriber::new(&node, &names, Some(Sensor::Radar)).unwrap();
        let lidar = StatusSubscriber::new(&node, &names, Some(Sensor::Lidar)).unwrap();
        sys.spawn(
            "service",
            &service,
            &["--want", "camera_left,camera_right", "--reads", "all", "--hold-ms", "300", "--probe-ms", "0"],
        );
        for s in ["radar", "lidar", "camera_left"] {
            sys.spawn(s, &driver, &["--sensor", s, "--sequence", seq.to_str().unwrap(), "--loop"]);
        }
        // Radar frames come at 4 Hz: within 10 s the service has read both sensors on
        // dozens of cycles, and the 300 ms hold has long passed.
        if let Err(last) = wait_radar_and_lidar_gated(&adv, &radar, &lidar, Duration::from_secs(10)) {
            panic!("radar and lidar never gated though no cycle wanted them (last advisory {last:?})\n{}", sys.logs());
        }
    }
    sys.finish();
}
