//! Test-only peer process publishing raw frames through the client crate.
//!
//! * `ecofusion-test-peer blob <sensor> <len> <count> <interval_ms>`: frames
//!   of `len` bytes on `sensor`'s frame service, byte `i` of frame `seq`
//!   being `ecofusion_tests::blob_pattern`.
//! * `ecofusion-test-peer malformed`: the malformed-frame script (see
//!   `it/malformed.rs` for the expected counts), valid frames around it.

use ecofusion_client::{FramePublisher, Transport};
use ecofusion_types::{FrameHeader, Sensor};
use std::process::ExitCode;
use std::time::Duration;

use ecofusion_tests::blob_pattern as pattern;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let t = Transport::from_env(None);
    let node = t.node("test-peer").expect("node");
    let names = t.names();
    match args.first().map(String::as_str) {
        Some("blob") => {
            let sensor: Sensor = args[1].parse().expect("sensor");
            let len: usize = args[2].parse().expect("len");
            let count: u64 = args[3].parse().expect("count");
            let interval = Duration::from_millis(args[4].parse().expect("interval"));
            let p = FramePublisher::new(&node, &names.frames(sensor), &names.frame_events(sensor), len).expect("pub");
            for _ in 0..count {
                let mut loan = p.loan(len).expect("loan");
                let seq = loan.header().sequence;
                for (i, b) in loan.payload_mut().iter_mut().enumerate() {
                    *b = pattern(seq, i);
                }
                loan.header_mut().sensor = sensor as u32;
                loan.send().expect("send");
                std::thread::sleep(interval);
            }
            ExitCode::SUCCESS
        }
        Some("malformed") => {
            malformed(&node, &names);
            ExitCode::SUCCESS
        }
        _ => {
            eprintln!("usage: ecofusion-test-peer blob <sensor> <len> <count> <interval_ms> | malformed");
            ExitCode::from(2)
        }
    }
}

fn malformed(node: &iceoryx2::node::Node<ecofusion_client::Ipc>, names: &ecofusion_types::ServiceNames) {
    let cam = Sensor::CameraLeft;
    let cam_len = cam.geometry().max_payload_bytes();
    let cp = FramePublisher::new(node, &names.frames(cam), &names.frame_events(cam), cam_len).expect("cam pub");
    let lp = FramePublisher::new(
        node,
        &names.frames(Sensor::Lidar),
        &names.frame_events(Sensor::Lidar),
        Sensor::Lidar.geometry().max_payload_bytes(),
    )
    .expect("lidar pub");
    let pause = || std::thread::sleep(Duration::from_millis(40));
    let send_cam = |len: usize, edit: &dyn Fn(&mut FrameHeader)| {
        let mut loan = cp.loan(len).expect("loan");
        loan.payload_mut().fill(9);
        let h = loan.header_mut();
        let (seq, t) = (h.sequence, ecofusion_types::monotonic_ns());
        *h = FrameHeader::image(cam, seq, t, 672, 376);
        edit(h);
        loan.send().expect("send");
        pause();
    };
    let send_lidar = |points: u32, len: usize, edit: &dyn Fn(&mut FrameHeader)| {
        let mut loan = lp.loan(len).expect("loan");
        loan.payload_mut().fill(0);
        let h = loan.header_mut();
        let (seq, t) = (h.sequence, ecofusion_types::monotonic_ns());
        *h = FrameHeader::points(Sensor::Lidar, seq, t, points);
        edit(h);
        loan.send().expect("send");
        pause();
    };
    // 3 valid camera frames, 1 valid lidar frame.
    for _ in 0..3 {
        send_cam(cam_len, &|_| {});
    }
    send_lidar(100, 2000, &|_| {});
    // Camera: length mismatch x2, zero width, oversize height, stride off,
    // unknown sensor code, another sensor's code, wrong encoding.
    send_cam(cam_len - 1, &|_| {});
    send_cam(1000, &|_| {});
    send_cam(cam_len, &|h| h.width = 0);
    send_cam(cam_len, &|h| h.height = 100_000);
    send_cam(cam_len, &|h| h.stride = 673 * 3);
    send_cam(cam_len, &|h| h.sensor = 77);
    send_cam(cam_len, &|h| h.sensor = Sensor::Radar as u32);
    send_cam(cam_len, &|h| h.encoding = 99);
    // Sequence going backwards (same publisher): a valid frame with a high
    // number, then one lower, then one equal.
    send_cam(cam_len, &|h| h.sequence = 1000);
    send_cam(cam_len, &|h| h.sequence = 500);
    send_cam(cam_len, &|h| h.sequence = 1000);
    // Lidar: zero points, more than the maximum, length mismatch.
    send_lidar(0, 0, &|_| {});
    send_lidar(100, 20, &|h| h.point_count = u32::MAX);
    send_lidar(100, 1999, &|_| {});
    // Valid frames again: the service took them back.
    for _ in 0..3 {
        send_cam(cam_len, &|h| h.sequence += 1000);
    }
    send_lidar(100, 2000, &|_| {});
}
