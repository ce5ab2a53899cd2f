//! Zero copy, across real processes: 4 MiB frames arrive byte-exact, and the
//! payload the pipeline receives lies inside the shared-memory sample.

use ecofusion_client::FrameSubscriber;
use ecofusion_service::pipeline::{CycleInput, CycleOutput, Pipeline};
use ecofusion_service::serve::{ServeConfig, serve};
use ecofusion_tests::{
    System, binary, blob_pattern, camera_byte, fixture_sequence, in_shm_mapping, radar_pixel, wait_for,
};
use ecofusion_types::{LidarPoint, Sensor, SensorSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

#[test]
fn four_mib_frames_arrive_byte_exact() {
    let mut sys = System::new("blob");
    let peer = binary("ecofusion-tests", "ecofusion-test-peer");
    {
        let node = sys.transport.node("blob-sub").unwrap();
        let names = sys.transport.names();
        let sub =
            FrameSubscriber::new(&node, &names.frames(Sensor::Radar), &names.frame_events(Sensor::Radar)).unwrap();
        let len = 4 * 1024 * 1024;
        sys.spawn("peer", &peer, &["blob", "radar", &len.to_string(), "6", "150"]);
        let mut seqs = Vec::new();
        while seqs.len() < 4 {
            let frame = sub
                .receive_timeout(Duration::from_secs(10))
                .unwrap()
                .unwrap_or_else(|| panic!("no 4 MiB frame within 10 s (got {seqs:?})\n{}", sys.logs()));
            let seq = frame.user_header().sequence;
            let p = frame.payload();
            assert_eq!(p.len(), len);
            if let Some(i) = p.iter().enumerate().position(|(i, b)| *b != blob_pattern(seq, i)) {
                panic!("frame {seq}: byte {i} is {} not {}", p[i], blob_pattern(seq, i));
            }
            // The bytes are read where the publisher wrote them: in shared memory.
            let start = p.as_ptr() as usize;
            in_shm_mapping(start, start + p.len(), &sys.prefix).unwrap();
            seqs.push(seq);
        }
        assert!(seqs.windows(2).all(|w| w[0] < w[1]), "sequences not increasing: {seqs:?}");
        assert_eq!(sys.wait_exit("peer", Duration::from_secs(10)), Some(true), "{}", sys.logs());
    }
    sys.finish();
}

#[derive(Default, Debug)]
struct Seen {
    verified: [u64; 4],
    failures: Vec<String>,
}

/// Checks each frame it is handed: in shared memory, and byte-exact against
/// the fixture it was decoded from.
struct Probe {
    prefix: String,
    seen: Arc<Mutex<Seen>>,
}

impl Pipeline for Probe {
    type Error = std::convert::Infallible;
    fn process(&mut self, input: &CycleInput<'_>) -> Result<CycleOutput, Self::Error> {
        let mut seen = self.seen.lock().unwrap();
        for s in Sensor::ALL {
            let Some(v) = input.frame(s) else { continue };
            let start = v.payload.as_ptr() as usize;
            if let Err(e) = in_shm_mapping(start, start + v.payload.len(), &self.prefix) {
                seen.failures.push(format!("{s}: {e}"));
                continue;
            }
            if !start.is_multiple_of(64) {
                seen.failures.push(format!("{s}: payload at {start:#x} not 64-byte aligned"));
            }
            let idx = v.header.source_index;
            let ok = match s {
                Sensor::Radar => {
                    (0..1152 * 1152).step_by(7).all(|k| v.payload[k] == radar_pixel(idx, k % 1152, k / 1152))
                }
                Sensor::CameraLeft | Sensor::CameraRight => {
                    (0..v.payload.len()).step_by(5).all(|k| v.payload[k] == camera_byte(idx, k))
                }
                Sensor::Lidar => {
                    let pts: &[LidarPoint] = bytemuck_cast(v.payload);
                    pts.len() == 2000
                        && pts
                            .iter()
                            .enumerate()
                            .all(|(k, p)| p.x == idx as f32 && p.y == k as f32 && p.ring == k as u32 % 32)
                }
            };
            if ok && v.header.source_time_ns > 0 {
                seen.verified[s.index()] += 1;
            } else {
                seen.failures.push(format!("{s}: frame {idx} content differs from the fixture"));
            }
        }
        Ok(CycleOutput { sensors_used: input.available(), sensors_wanted: SensorSet::ALL, ..Default::default() })
    }
}

fn bytemuck_cast(b: &[u8]) -> &[LidarPoint] {
    assert_eq!(b.len() % std::mem::size_of::<LidarPoint>(), 0);
    assert_eq!(b.as_ptr() as usize % std::mem::align_of::<LidarPoint>(), 0, "lidar payload misaligned");
    // SAFETY: LidarPoint is plain old data (repr(C), no padding), the length
    // and alignment are checked above.
    unsafe { std::slice::from_raw_parts(b.as_ptr().cast(), b.len() / std::mem::size_of::<LidarPoint>()) }
}

#[test]
fn service_reads_driver_frames_in_place() {
    let mut sys = System::new("zc");
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    let seen = Arc::new(Mutex::new(Seen::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let mut cfg = ServeConfig::new(sys.transport.clone());
    cfg.advisory.enabled = false;
    let server = {
        let (seen, stop, prefix) = (seen.clone(), stop.clone(), sys.prefix.clone());
        std::thread::spawn(move || serve(&cfg, &mut Probe { prefix, seen }, &stop).map(|r| r.frames))
    };
    std::thread::sleep(Duration::from_millis(300));
    let seq_arg = seq.to_str().unwrap();
    for s in ["radar", "lidar", "camera_left"] {
        sys.spawn(s, &driver, &["--sensor", s, "--sequence", seq_arg, "--loop"]);
    }
    let done = wait_for(Duration::from_secs(20), || {
        let s = seen.lock().unwrap();
        (s.verified[Sensor::Radar.index()] >= 3 && s.verified[Sensor::Lidar.index()] >= 5 && s.verified[0] >= 5)
            .then_some(())
    });
    stop.store(true, Ordering::Relaxed);
    let counters = server.join().unwrap().unwrap();
    let s = seen.lock().unwrap();
    assert!(s.failures.is_empty(), "{:?}", &s.failures[..s.failures.len().min(5)]);
    assert!(done.is_some(), "not enough verified frames: {:?}\n{}", s.verified, sys.logs());
    assert_eq!(counters.dropped_all(), 0, "{counters:?}");
    drop(s);
    sys.finish();
}
