//! Malformed frames from another process are dropped and counted by reason;
//! the service keeps its cycle and takes valid frames again.

use ecofusion_service::ingest::DropReason;
use ecofusion_service::pipeline::{CycleInput, CycleOutput, Pipeline};
use ecofusion_service::serve::{ServeConfig, serve};
use ecofusion_tests::{System, binary};
use ecofusion_types::{Sensor, SensorSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

struct UseAll;

impl Pipeline for UseAll {
    type Error = std::convert::Infallible;
    fn process(&mut self, input: &CycleInput<'_>) -> Result<CycleOutput, Self::Error> {
        for s in Sensor::ALL {
            if let Some(v) = input.frame(s) {
                // Only validated frames reach the pipeline.
                assert_eq!(Some(v.payload.len()), v.header.expected_payload_len());
            }
        }
        Ok(CycleOutput { sensors_used: input.available(), sensors_wanted: SensorSet::ALL, ..Default::default() })
    }
}

#[test]
fn malformed_frames_are_dropped_and_counted() {
    let mut sys = System::new("bad");
    let peer = binary("ecofusion-tests", "ecofusion-test-peer");
    let stop = Arc::new(AtomicBool::new(false));
    let mut cfg = ServeConfig::new(sys.transport.clone());
    cfg.advisory.enabled = false;
    let started = Instant::now();
    let server = {
        let stop = stop.clone();
        std::thread::spawn(move || serve(&cfg, &mut UseAll, &stop))
    };
    std::thread::sleep(Duration::from_millis(300));
    sys.spawn("peer", &peer, &["malformed"]);
    let exited = sys.wait_exit("peer", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    stop.store(true, Ordering::Relaxed);
    let report = server.join().unwrap().expect("serve");
    let elapsed = started.elapsed();
    assert_eq!(exited, Some(true), "peer failed\n{}", sys.logs());
    let f = &report.frames;
    let cam = Sensor::CameraLeft;
    let expect = [
        (cam, DropReason::LengthMismatch, 2),
        (cam, DropReason::BadDimensions, 3),
        (cam, DropReason::UnknownSensor, 1),
        (cam, DropReason::WrongSensor, 1),
        (cam, DropReason::WrongEncoding, 1),
        (cam, DropReason::SequenceBackwards, 2),
        (cam, DropReason::BadPointCount, 0),
        (Sensor::Lidar, DropReason::BadPointCount, 2),
        (Sensor::Lidar, DropReason::LengthMismatch, 1),
        (Sensor::Lidar, DropReason::BadDimensions, 0),
    ];
    for (s, r, n) in expect {
        assert_eq!(f.dropped(s, r), n, "{s} {}: {}", r.name(), report.to_json());
    }
    assert_eq!(f.accepted(cam), 7, "{}", report.to_json());
    assert_eq!(f.accepted(Sensor::Lidar), 2, "{}", report.to_json());
    assert_eq!(f.dropped_all(), 13);
    // The cycle went on throughout: about one cycle per 100 ms, each published.
    let expected_cycles = (elapsed.as_millis() / 100) as u64;
    assert!(report.cycles + 3 >= expected_cycles, "{} cycles in {elapsed:?}", report.cycles);
    assert_eq!(report.published, report.cycles);
    assert_eq!(report.pipeline_errors, 0);
    sys.finish();
}
