//! In-process round trips through real iceoryx2 shared memory, each test in
//! its own prefix and root so tests run in parallel.

use ecofusion_client::{
    AdvisoryPublisher, AdvisorySubscriber, ClientError, FramePublisher, FrameSubscriber, MeasureDecision,
    SensorPublisher, StatusSubscriber, Transport,
};
use ecofusion_types::{ClockGatingAdvisory, FrameHeader, Sensor, SensorSet, monotonic_ns};
use std::time::Duration;

fn isolated(tag: &str) -> (Transport, String, std::path::PathBuf) {
    let prefix = format!("efc{}{}_", tag, std::process::id());
    let root = std::env::temp_dir().join(format!("efc-root-{tag}-{}", std::process::id()));
    (Transport::new(format!("t{tag}")).with_prefix(&prefix).with_root(&root), prefix, root)
}

fn shm_entries(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect::<Vec<_>>())
        .unwrap_or_default()
        .into_iter()
        .filter(|n: &String| n.starts_with(prefix))
        .collect()
}

fn cleanup(prefix: &str, root: &std::path::Path) {
    for n in shm_entries(prefix) {
        if n.ends_with("global_mgmt") || n.contains("global_mgmt") {
            let _ = std::fs::remove_file(format!("/dev/shm/{n}"));
        }
    }
    let left = shm_entries(prefix);
    let _ = std::fs::remove_dir_all(root);
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn frame_round_trip_in_place() {
    let (t, prefix, root) = isolated("fr");
    {
        let node = t.node("pub").unwrap();
        let names = t.names();
        let len = 4 * 1024 * 1024;
        let p =
            FramePublisher::new(&node, &names.frames(Sensor::Lidar), &names.frame_events(Sensor::Lidar), len).unwrap();
        let node2 = t.node("sub").unwrap();
        let s = FrameSubscriber::new(&node2, &names.frames(Sensor::Lidar), &names.frame_events(Sensor::Lidar)).unwrap();
        let mut loan = p.loan(len).unwrap();
        for (i, b) in loan.payload_mut().iter_mut().enumerate() {
            *b = (i % 251) as u8;
        }
        loan.header_mut().point_count = 7;
        assert_eq!(loan.send().unwrap(), 1);
        let got = s.receive_timeout(Duration::from_secs(2)).unwrap().expect("frame");
        assert_eq!(got.user_header().point_count, 7);
        assert_eq!(got.user_header().sequence, 1);
        assert_eq!(got.payload().len(), len);
        assert_eq!(got.payload().as_ptr() as usize % 64, 0, "frame payload not 64-byte aligned");
        assert!(got.payload().iter().enumerate().all(|(i, b)| *b == (i % 251) as u8));
        assert_eq!(p.next_sequence(), 2);
        // The static allocation refuses anything larger.
        assert!(matches!(p.loan(len + 1), Err(ClientError::FrameTooLarge { .. })));
        // Nothing more: a timed receive returns None, bounded.
        let t0 = std::time::Instant::now();
        assert!(s.receive_timeout(Duration::from_millis(50)).unwrap().is_none());
        assert!(t0.elapsed() < Duration::from_secs(1));
    }
    cleanup(&prefix, &root);
}

#[test]
fn advisory_history_and_lease() {
    let (t, prefix, root) = isolated("adv");
    {
        let node = t.node("svc").unwrap();
        let adv = AdvisoryPublisher::new(&node, &t.names(), None).unwrap();
        let now = monotonic_ns();
        // A lease far longer than this test takes even on a loaded machine:
        // expiry is checked below at a given instant, not by waiting for it.
        let lease_ns = 60_000_000_000;
        let a = ClockGatingAdvisory {
            sequence: 1,
            issued_ns: now,
            lease_ns,
            gated: SensorSet::EMPTY.with(Sensor::Radar).with(Sensor::CameraLeft).bits(),
            probe: 0,
        };
        adv.publish(&a).unwrap();
        // A driver starting after the advisory was published gets it from history.
        let mut radar = SensorPublisher::new(&t, Sensor::Radar).unwrap();
        let mut cam = SensorPublisher::new(&t, Sensor::CameraLeft).unwrap();
        adv.update_connections().unwrap();
        let d = (0..50)
            .find_map(|_| {
                let d = radar.poll_advisory().unwrap();
                if d == MeasureDecision::NoAdvisory {
                    std::thread::sleep(Duration::from_millis(10));
                    adv.update_connections().unwrap();
                    None
                } else {
                    Some(d)
                }
            })
            .expect("history sample delivered");
        assert_eq!(d, MeasureDecision::Gated);
        // Cameras are never gated, even when asked.
        std::thread::sleep(Duration::from_millis(20));
        assert!(cam.poll_advisory().unwrap().measure());
        // The lease runs out: measure again, at the instant it ends and not before.
        assert_eq!(radar.decide(now + lease_ns - 1), MeasureDecision::Gated);
        assert_eq!(radar.decide(now + lease_ns), MeasureDecision::LeaseExpired);
        // Status goes out with the energy accounting.
        let node3 = t.node("watch").unwrap();
        let st = StatusSubscriber::new(&node3, &t.names(), Some(Sensor::Radar)).unwrap();
        radar.finish_period(false).unwrap();
        let s = st.receive(Duration::from_secs(2)).unwrap().expect("status");
        assert_eq!(s.measuring, 0);
        assert_eq!(s.motor_running, 1);
        assert_eq!(s.frames_suppressed, 1);
        assert!((s.motor_energy_j - 0.6).abs() < 1e-9);
        // A sensor-less status subscription is refused with a clear error.
        assert!(matches!(StatusSubscriber::new(&node3, &t.names(), None), Err(ClientError::SensorRequired { .. })));
        let _ = FrameHeader::default();
        let sub = AdvisorySubscriber::new(&node3, &t.names(), None).unwrap();
        adv.publish(&ClockGatingAdvisory { sequence: 2, ..a }).unwrap();
        assert_eq!(sub.latest(Duration::from_secs(2)).unwrap().unwrap().sequence, 2);
    }
    cleanup(&prefix, &root);
}
