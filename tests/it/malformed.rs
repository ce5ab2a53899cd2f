//! Malformed frames from another process are dropped and counted by reason;
//! the service keeps its cycle and takes valid frames again.

use ecofusion_client::DetectionSubscriber;
use ecofusion_service::ingest::DropReason;
use ecofusion_service::pipeline::{CycleInput, CycleOutput, Pipeline};
use ecofusion_service::serve::{ServeConfig, serve};
use ecofusion_tests::{System, binary, wait_for};
use ecofusion_types::{Sensor, SensorSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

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

/// Frames the peer's `malformed` script sends, camera and lidar together.
const SENT: u64 = 22;

/// One run of the peer's script against a serving loop; the loop's report.
fn run(tag: &str) -> ecofusion_service::serve::ServeReport {
    let mut sys = System::new(tag);
    let peer = binary("ecofusion-tests", "ecofusion-test-peer");
    let stop = Arc::new(AtomicBool::new(false));
    let mut cfg = ServeConfig::new(sys.transport.clone());
    cfg.advisory.enabled = false;
    let node = sys.transport.node("consumer").unwrap();
    let det = DetectionSubscriber::new(&node, &sys.transport.names(), None).unwrap();
    // The highest cycle the loop has published (drained from the queue).
    let latest = |last: &mut Option<u64>| {
        while let Some(f) = det.try_receive().unwrap() {
            *last = Some(last.map_or(f.cycle, |l| l.max(f.cycle)));
        }
    };
    let server = {
        let stop = stop.clone();
        std::thread::spawn(move || serve(&cfg, &mut UseAll, &stop))
    };
    // Up and cycling (its frame subscribers exist) before the peer sends.
    let mut last = None;
    let up = wait_for(Duration::from_secs(20), || {
        latest(&mut last);
        last
    });
    sys.spawn("peer", &peer, &["malformed"]);
    let exited = sys.wait_exit("peer", Duration::from_secs(20));
    // The cycle went on after the peer's frames: two more cycles begun after
    // the peer exited means a poll of the inputs after its last frame, so
    // every frame it sent is counted. Counted in cycles the loop published,
    // not in time: a loop kept off a core cycles late, not wrongly.
    let mut at_exit = None;
    latest(&mut at_exit);
    let at_exit = at_exit.or(last).unwrap_or(0);
    let mut now = None;
    let went_on = wait_for(Duration::from_secs(20), || {
        latest(&mut now);
        now.filter(|c| *c >= at_exit + 3)
    });
    stop.store(true, Ordering::Relaxed);
    let report = server.join().unwrap().expect("serve");
    assert!(up.is_some(), "the loop never published\n{}", sys.logs());
    assert_eq!(exited, Some(true), "peer failed\n{}", sys.logs());
    assert!(went_on.is_some(), "the loop stopped cycling after the malformed frames: {}", report.to_json());
    // Each cycle published.
    assert_eq!(report.counts.published, report.counts.cycles);
    assert_eq!(report.counts.pipeline_errors, 0);
    drop(det);
    drop(node);
    sys.finish();
    report
}

#[test]
fn malformed_frames_are_dropped_and_counted() {
    // The service's frame queues hold two samples and overwrite the oldest
    // (safe overflow): a service kept off a core for longer than two of the
    // peer's 40 ms pauses loses frames, and the exact counts below cannot
    // hold. That shows as fewer frames taken than sent; such a run says
    // nothing about the counting and is repeated (each is an independent
    // draw of the machine's load; an idle machine never loses one).
    let mut report = None;
    for attempt in 1..=5 {
        let r = run(&format!("bad{attempt}"));
        let f = &r.frames;
        let taken = f.accepted(Sensor::CameraLeft) + f.accepted(Sensor::Lidar) + f.dropped_all();
        if taken == SENT {
            report = Some(r);
            break;
        }
        assert!(taken < SENT, "more frames taken than sent: {}", r.to_json());
        ecofusion_tests::note(&format!(
            "attempt {attempt}: the service took {taken} of {SENT} frames (queue overwritten while it waited for a core); again"
        ));
    }
    let report = report.expect("every attempt lost frames to a full queue");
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
}
