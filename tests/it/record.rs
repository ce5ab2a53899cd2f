//! `ecofusion record` against real processes: replay drivers and the real
//! service on the tiny fixture pack; the MCAP file is read back with the
//! `mcap` crate (summary and indexes, then every message of the data
//! section), checked against Foxglove's required fields, and the recorder's
//! manners on the bus (frame slots, never slowing a driver) are checked too.

use ecofusion_client::record::foxglove::{
    ADVISORY, COMPRESSED_IMAGE, DECISION, IMAGE_ANNOTATIONS, POINT_CLOUD, SENSOR_STATUS, TRACE,
};
use ecofusion_client::{DetectionSubscriber, FrameSubscriber, StatusSubscriber};
use ecofusion_tests::{System, binary, fixture_sequence, note, wait_for};
use ecofusion_types::{Sensor, SensorSet};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn tiny_pack() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../service/tests/fixtures/tiny-pack")
}

unsafe extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) has no memory effects; a stale pid only yields ESRCH.
    unsafe { kill(pid as i32, sig) };
}
const SIGKILL: i32 = 9;
const SIGCONT: i32 = 18;
const SIGSTOP: i32 = 19;

fn spawn_drivers(sys: &mut System, driver: &Path, seq: &Path, sensors: &[&str]) {
    let seq = seq.to_str().unwrap();
    for s in sensors {
        sys.spawn(s, driver, &["--sensor", s, "--sequence", seq, "--loop"]);
    }
}

/// The recorder's JSON report (last stdout line).
/// How long a recorder may take to write a given amount or to finish. Its
/// speed is CPU-bound (PNG encoding takes most of a second per image in a
/// debug build on a loaded 2-core machine), so load stretches it by any
/// factor; this only bounds a recorder that hangs, and a passing run never
/// waits for it.
const RECORDER_PATIENCE: Duration = Duration::from_secs(180);

fn report(stdout: &str) -> Value {
    let line = stdout.lines().last().unwrap_or_else(|| panic!("record printed nothing"));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("report `{line}`: {e}"))
}

/// Everything a test wants to know about a finished MCAP file, read the two
/// ways a reader does: the summary (channels, schemas, statistics, chunk and
/// message indexes) and a linear pass over the data section.
struct Recording {
    /// topic -> (schema name, schema encoding, message encoding, channel metadata)
    channels: BTreeMap<String, (String, String, String, BTreeMap<String, String>)>,
    /// topic -> messages (log time, parsed JSON)
    messages: BTreeMap<String, Vec<(u64, Value)>>,
    stats_count: u64,
    indexed_count: u64,
    metadata: Vec<String>,
}

fn read_back(path: &Path) -> Recording {
    let buf = std::fs::read(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let summary = mcap::Summary::read(&buf).expect("a valid summary section").expect("the file has a summary");
    let stats = summary.stats.as_ref().expect("statistics record");
    assert!(!summary.chunk_indexes.is_empty(), "no chunk index");
    let mut indexed_count = 0;
    for ci in &summary.chunk_indexes {
        let idx = summary.read_message_indexes(&buf, ci).expect("message indexes of a chunk");
        indexed_count += idx.values().map(|v| v.len() as u64).sum::<u64>();
        for m in summary.stream_chunk(&buf, ci).expect("chunk by its index") {
            m.expect("message of an indexed chunk");
        }
    }
    let metadata = summary
        .metadata_indexes
        .iter()
        .map(|mi| mcap::read::metadata(&buf, mi).expect("metadata record").name)
        .collect();
    let mut channels = BTreeMap::new();
    for c in summary.channels.values() {
        let s = c.schema.as_ref().expect("every channel has a schema");
        channels.insert(
            c.topic.clone(),
            (s.name.clone(), s.encoding.clone(), c.message_encoding.clone(), c.metadata.clone()),
        );
        let body: Value = serde_json::from_slice(&s.data).expect("schema data is JSON");
        assert_eq!(body["title"], s.name.as_str(), "schema title");
        assert_eq!(body["type"], "object");
    }
    let mut messages: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&buf).expect("message stream") {
        let m = m.expect("every message reads");
        let v: Value =
            serde_json::from_slice(&m.data).unwrap_or_else(|e| panic!("{}: message is not JSON: {e}", m.channel.topic));
        messages.entry(m.channel.topic.clone()).or_default().push((m.log_time, v));
    }
    Recording { channels, messages, stats_count: stats.message_count, indexed_count, metadata }
}

impl Recording {
    fn total(&self) -> u64 {
        self.messages.values().map(|v| v.len() as u64).sum()
    }
    fn count(&self, topic: &str) -> usize {
        self.messages.get(topic).map_or(0, Vec::len)
    }
}

fn has_time(v: &Value, what: &str) -> u64 {
    let (s, n) = (v["sec"].as_u64(), v["nsec"].as_u64());
    assert!(s.is_some() && n.is_some_and(|n| n < 1_000_000_000), "{what}: not a Foxglove time: {v}");
    s.unwrap() * 1_000_000_000 + n.unwrap()
}

fn color_ok(c: &Value) -> bool {
    ["r", "g", "b", "a"].iter().all(|k| c[k].as_f64().is_some_and(|x| (0.0..=1.0).contains(&x)))
}

fn b64(s: &str) -> Vec<u8> {
    use base64::Engine as _;
    base64::engine::general_purpose::STANDARD.decode(s).expect("base64 data")
}

/// Checks the required fields of every message of the file per its schema;
/// returns the image timestamps per frame_id.
fn check_messages(rec: &Recording) -> HashMap<String, BTreeSet<u64>> {
    let mut images: HashMap<String, BTreeSet<u64>> = HashMap::new();
    for (topic, msgs) in &rec.messages {
        let (schema, _, _, _) = &rec.channels[topic];
        for (log_time, m) in msgs {
            assert!(*log_time > 0, "{topic}: log time 0");
            match schema.as_str() {
                COMPRESSED_IMAGE => {
                    let t = has_time(&m["timestamp"], topic);
                    assert_eq!(t, *log_time, "{topic}: log time is the capture time");
                    let data = b64(m["data"].as_str().expect("data"));
                    match m["format"].as_str() {
                        Some("png") => assert_eq!(&data[..8], b"\x89PNG\r\n\x1a\n", "{topic}: PNG data"),
                        Some("jpeg") => assert_eq!(&data[..3], &[0xFF, 0xD8, 0xFF], "{topic}: JPEG data"),
                        f => panic!("{topic}: format {f:?}"),
                    }
                    let fid = m["frame_id"].as_str().expect("frame_id").to_owned();
                    images.entry(fid).or_default().insert(t);
                }
                POINT_CLOUD => {
                    has_time(&m["timestamp"], topic);
                    assert_eq!(m["frame_id"], "lidar");
                    assert_eq!(m["point_stride"], 20);
                    assert!(m["pose"]["orientation"]["w"].is_number());
                    let names: Vec<&str> =
                        m["fields"].as_array().unwrap().iter().map(|f| f["name"].as_str().unwrap()).collect();
                    assert_eq!(names, ["x", "y", "z", "intensity", "ring"]);
                    let data = b64(m["data"].as_str().unwrap());
                    assert!(!data.is_empty() && data.len().is_multiple_of(20), "{} point bytes", data.len());
                }
                IMAGE_ANNOTATIONS => {
                    for k in ["circles", "points", "texts"] {
                        assert!(m[k].is_array(), "{topic}: `{k}` missing");
                    }
                    for p in m["points"].as_array().unwrap() {
                        has_time(&p["timestamp"], topic);
                        assert_eq!(p["type"], 2, "LINE_LOOP");
                        assert_eq!(p["points"].as_array().unwrap().len(), 4);
                        assert!(color_ok(&p["outline_color"]) && color_ok(&p["fill_color"]));
                        assert!(p["outline_colors"].is_array() && p["thickness"].is_number());
                    }
                    for t in m["texts"].as_array().unwrap() {
                        has_time(&t["timestamp"], topic);
                        assert!(t["text"].is_string() && t["font_size"].is_number());
                        assert!(color_ok(&t["text_color"]) && color_ok(&t["background_color"]));
                    }
                }
                DECISION => {
                    has_time(&m["timestamp"], topic);
                    for k in
                        ["cycle", "branches", "energy_j", "latency_ms", "deadline_met", "sensors_used", "sensors_gated"]
                    {
                        assert!(!m[k].is_null(), "{topic}: `{k}` missing in {m}");
                    }
                    for k in ["configuration", "gate", "predicted_loss", "scene"] {
                        assert!(m.get(k).is_some(), "{topic}: `{k}` missing");
                    }
                }
                TRACE => {
                    let t = has_time(&m["timestamp"], topic);
                    assert_eq!(t, *log_time, "{topic}: log time is the publish time");
                    assert!(m["stages"].is_array() && m["stages_ms"].is_object() && m["decided"].is_boolean(), "{m}");
                    assert!(m.get("overrun").is_some() && m.get("chosen").is_some(), "{m}");
                }
                ADVISORY => {
                    has_time(&m["timestamp"], topic);
                    assert!(m["gated"].is_array() && m["probe"].is_boolean() && m["lease_ns"].is_u64());
                }
                SENSOR_STATUS => {
                    has_time(&m["timestamp"], topic);
                    assert!(m["measuring"].is_boolean() && m["frames_sent"].is_u64(), "{m}");
                    assert_eq!(format!("/sensor/{}/status", m["sensor"].as_str().unwrap()), *topic);
                }
                other => panic!("{topic}: unexpected schema {other}"),
            }
        }
    }
    images
}

#[test]
fn recording_of_a_running_system_reads_back_with_foxglove_schemas() {
    let mut sys = System::new("rec");
    let ecofusion = binary("ecofusion-cli", "ecofusion");
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    let out = sys.root.join("drive.mcap");
    {
        let node = sys.transport.node("watcher").unwrap();
        let det = DetectionSubscriber::new(&node, &sys.transport.names(), None).unwrap();
        let pack = tiny_pack();
        sys.spawn("service", &ecofusion, &["serve", "--pack", pack.to_str().unwrap()]);
        spawn_drivers(&mut sys, &driver, &seq, &["camera_right", "radar", "lidar"]);
        sys.spawn("context", &driver, &["--context", "--sequence", seq.to_str().unwrap(), "--loop"]);
        let up = wait_for(Duration::from_secs(60), || {
            let f = det.try_receive().unwrap()?;
            SensorSet::from_bits(f.sensors_used).contains(Sensor::CameraRight).then_some(())
        });
        assert!(up.is_some(), "the service never used a camera frame\n{}", sys.logs());
        let topics = "camera_right,radar,lidar,detections,trace,advisory,status";
        let cam_status = StatusSubscriber::new(&node, &sys.transport.names(), Some(Sensor::CameraRight)).unwrap();
        sys.spawn("record", &ecofusion, &["record", "--out", out.to_str().unwrap(), "--topics", topics]);
        // Record for 60 camera frames (4 s at 15 Hz) counted by the driver
        // from when the recorder is subscribed, not for 4 s of this test's
        // clock: a recorder or driver slow to start under load would
        // otherwise leave a handful of frames in the window.
        let subscribed = wait_for(Duration::from_secs(30), || sys.errors("record").contains("recording").then_some(()));
        assert!(subscribed.is_some(), "recorder never started\n{}", sys.logs());
        let seq_at = |st: &StatusSubscriber| st.latest(Duration::from_secs(1)).unwrap().map(|s| s.last_sequence);
        let s0 = seq_at(&cam_status).expect("no camera_right status");
        let window = wait_for(Duration::from_secs(60), || seq_at(&cam_status).filter(|s| *s >= s0 + 60));
        assert!(window.is_some(), "camera driver stalled\n{}", sys.logs());
        let (ok, stdout) = sys.stop("record");
        assert!(ok, "record failed\n{}", sys.logs());
        let r = report(&stdout);
        note(&format!("record report: {r}"));
        assert!(r["skipped"].as_object().unwrap().is_empty(), "{r}");

        let rec = read_back(&out);
        let want = [
            ("/camera_right/image", COMPRESSED_IMAGE),
            ("/radar/image", COMPRESSED_IMAGE),
            ("/lidar/points", POINT_CLOUD),
            ("/camera_right/detections", IMAGE_ANNOTATIONS),
            ("/ecofusion/decision", DECISION),
            ("/ecofusion/trace", TRACE),
            ("/ecofusion/advisory", ADVISORY),
            ("/sensor/camera_right/status", SENSOR_STATUS),
            ("/sensor/radar/status", SENSOR_STATUS),
            ("/sensor/lidar/status", SENSOR_STATUS),
        ];
        for (topic, schema) in want {
            let (s, se, me, _) =
                rec.channels.get(topic).unwrap_or_else(|| panic!("no channel {topic}: {:?}", rec.channels.keys()));
            assert_eq!((s.as_str(), se.as_str(), me.as_str()), (schema, "jsonschema", "json"), "{topic}");
            assert!(rec.count(topic) > 0, "no message on {topic}; report {r}");
        }
        assert_eq!(rec.total(), rec.stats_count, "statistics count every message");
        assert_eq!(rec.indexed_count, rec.stats_count, "message indexes cover every message");
        assert_eq!(r["messages"].as_u64(), Some(rec.total()));
        assert!(rec.metadata.iter().any(|m| m == "ecofusion.recorder"));
        // The recorder followed the camera through the 60 frames: it took
        // them or counted them missed (overwritten while it waited for a
        // core: losing frames under load is by design, slowing the driver is
        // not), and wrote every one it took that it did not drop or decimate.
        let cam = &r["topics"]["/camera_right/image"];
        let n = |k: &str| cam[k].as_u64().unwrap_or_else(|| panic!("{k} in {cam}"));
        assert!(n("received") + n("missed") >= 58, "camera stream not followed: {cam}");
        assert_eq!(n("written") + n("dropped") + n("decimated") + n("malformed"), n("received"), "{cam}");
        assert_eq!(rec.count("/camera_right/image") as u64, n("written"), "{cam}");
        if n("missed") + n("dropped") == 0 {
            // Nothing lost: most frames, not a handful.
            assert!(n("written") >= 50, "{cam}");
        }

        let images = check_messages(&rec);
        // Annotations belong to the right camera's images: same frame_id on
        // the channel, and every timestamp is one of an image in the file.
        let ann_fid = &rec.channels["/camera_right/detections"].3["frame_id"];
        assert_eq!(ann_fid, "camera_right");
        let cam = &images[ann_fid.as_str()];
        let mut boxes = 0;
        for (_, a) in &rec.messages["/camera_right/detections"] {
            for p in a["points"].as_array().unwrap().iter().chain(a["texts"].as_array().unwrap()) {
                let t = has_time(&p["timestamp"], "annotation");
                assert!(cam.contains(&t), "annotation at {t} matches no camera_right image");
                boxes += 1;
            }
        }
        note(&format!("{boxes} annotation items on {} frames", rec.count("/camera_right/detections")));
        let decisions = &rec.messages["/ecofusion/decision"];
        assert!(decisions.iter().any(|(_, d)| !d["branches"].as_array().unwrap().is_empty()), "no cycle ran a branch");
        let cycles: Vec<u64> = decisions.iter().map(|(_, d)| d["cycle"].as_u64().unwrap()).collect();
        assert!(cycles.windows(2).all(|w| w[0] < w[1]), "decisions out of order");
        // The real service's traces: its stages by name, and the cycles the decisions have.
        let traces = &rec.messages["/ecofusion/trace"];
        let ran_branch = traces.iter().any(|(_, t)| {
            t["stages"].as_array().unwrap().iter().any(|s| s["stage"].as_str().unwrap().starts_with("branch "))
        });
        assert!(ran_branch, "no trace shows a branch stage");
        assert!(
            traces
                .iter()
                .all(|(_, t)| t["excluded"].as_object().is_some_and(|m| !m.is_empty() || t["decided"] == false))
        );
        let traced: Vec<u64> = traces.iter().map(|(_, t)| t["cycle"].as_u64().unwrap()).collect();
        let both = cycles.iter().filter(|c| traced.contains(c)).count();
        assert!(both * 2 >= cycles.len().min(traced.len()), "{both} of {} decisions have a trace", cycles.len());
        drop(det);
        drop(node);
    }
    sys.finish();
}

#[test]
fn recordings_ended_by_sigint_seconds_or_kill9_stay_readable() {
    let mut sys = System::new("recint");
    let ecofusion = binary("ecofusion-cli", "ecofusion");
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    {
        // A watcher holds a frame subscription like the service would.
        let node = sys.transport.node("ecofusion-service").unwrap();
        let names = sys.transport.names();
        let _subs: Vec<FrameSubscriber> = [Sensor::CameraRight, Sensor::Radar, Sensor::Lidar]
            .into_iter()
            .map(|s| FrameSubscriber::new(&node, &names.frames(s), &names.frame_events(s)).unwrap())
            .collect();
        let status = StatusSubscriber::new(&node, &names, Some(Sensor::CameraRight)).unwrap();
        spawn_drivers(&mut sys, &driver, &seq, &["camera_right", "radar", "lidar"]);
        assert!(wait_for(Duration::from_secs(20), || status.try_latest().unwrap()).is_some(), "{}", sys.logs());
        let topics = "camera_right,radar,lidar,status";

        // 1. SIGINT while frames are being encoded and written.
        let a = sys.root.join("sigint.mcap");
        let args = ["record", "--out", a.to_str().unwrap(), "--topics", topics, "--image-format", "png"];
        sys.spawn("rec-int", &ecofusion, &args);
        let grown =
            wait_for(RECORDER_PATIENCE, || std::fs::metadata(&a).ok().filter(|m| m.len() > 200_000).map(|_| ()));
        assert!(grown.is_some(), "the recorder wrote nothing\n{}", sys.logs());
        let (ok, stdout) = sys.stop("rec-int");
        assert!(ok, "record after SIGINT\n{}", sys.logs());
        let r = report(&stdout);
        let rec = read_back(&a);
        assert!(rec.count("/camera_right/image") > 0 && rec.count("/lidar/points") > 0, "{r}");
        assert_eq!(rec.total(), rec.stats_count);
        check_messages(&rec);
        note(&format!("SIGINT: {} messages, {} bytes", rec.total(), r["file_bytes"]));

        // 2. --seconds ends it by itself.
        let b = sys.root.join("seconds.mcap");
        let t0 = Instant::now();
        sys.spawn(
            "rec-sec",
            &ecofusion,
            &["record", "--out", b.to_str().unwrap(), "--topics", topics, "--seconds", "1.5"],
        );
        assert_eq!(sys.wait_exit("rec-sec", RECORDER_PATIENCE), Some(true), "{}", sys.logs());
        assert!(t0.elapsed() >= Duration::from_millis(1500));
        let rec = read_back(&b);
        assert!(rec.count("/camera_right/image") > 0);
        check_messages(&rec);

        // 3. kill -9: no summary, but the chunks finished before (one per
        // second at least) read back linearly.
        let c = sys.root.join("kill9.mcap");
        let pid = sys.spawn("rec-kill", &ecofusion, &["record", "--out", c.to_str().unwrap(), "--topics", topics]);
        let flushed =
            wait_for(RECORDER_PATIENCE, || std::fs::metadata(&c).ok().filter(|m| m.len() > 400_000).map(|_| ()));
        assert!(flushed.is_some(), "{}", sys.logs());
        std::thread::sleep(Duration::from_millis(1300));
        signal(pid, SIGKILL);
        assert!(sys.wait_exit("rec-kill", Duration::from_secs(5)).is_some());
        let buf = std::fs::read(&c).unwrap();
        assert!(mcap::Summary::read(&buf).map(|s| s.is_none()).unwrap_or(true), "a killed file has no summary");
        let good = mcap::MessageStream::new_with_options(&buf, mcap::read::Options::IgnoreEndMagic.into())
            .expect("header of a killed recording")
            .take_while(Result::is_ok)
            .count();
        note(&format!("kill -9: {good} messages readable of a {} byte file", buf.len()));
        assert!(good > 0, "nothing readable after kill -9");
        drop(status);
    }
    sys.finish();
}

#[test]
fn recorder_keeps_a_frame_slot_for_the_service_and_never_slows_a_driver() {
    let mut sys = System::new("recslot");
    let ecofusion = binary("ecofusion-cli", "ecofusion");
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    {
        let names = sys.transport.names();
        let (svc, ev) = (names.frames(Sensor::CameraRight), names.frame_events(Sensor::CameraRight));
        spawn_drivers(&mut sys, &driver, &seq, &["camera_right"]);
        // Two viewers (not the service) hold two of the three slots.
        let viewers = sys.transport.node("viewer").unwrap();
        let v1 = FrameSubscriber::new(&viewers, &svc, &ev).unwrap();
        let v2 = FrameSubscriber::new(&viewers, &svc, &ev).unwrap();
        let a = sys.root.join("no-slot.mcap");
        sys.spawn(
            "rec-a",
            &ecofusion,
            &["record", "--out", a.to_str().unwrap(), "--topics", "camera_right,status", "--seconds", "1"],
        );
        assert_eq!(sys.wait_exit("rec-a", RECORDER_PATIENCE), Some(true), "{}", sys.logs());
        let r = report(&sys.output("rec-a"));
        assert!(r["skipped"]["/camera_right/image"].as_str().is_some_and(|s| s.contains("left for")), "{r}");
        let rec = read_back(&a);
        assert!(!rec.channels.contains_key("/camera_right/image"));
        assert!(rec.count("/sensor/camera_right/status") > 0, "other topics still recorded");
        // The last slot is still there for the service.
        let service = sys.transport.node("ecofusion-service").unwrap();
        let svc_sub = FrameSubscriber::new(&service, &svc, &ev).expect("the service gets the slot the recorder left");
        drop(v2);

        // With the service subscribed, the recorder may take the last slot.
        let b = sys.root.join("paused.mcap");
        let pid = sys.spawn("rec-b", &ecofusion, &["record", "--out", b.to_str().unwrap(), "--topics", "camera_right"]);
        let up = wait_for(RECORDER_PATIENCE, || std::fs::metadata(&b).ok().filter(|m| m.len() > 100_000));
        assert!(up.is_some(), "{}", sys.logs());
        // A stopped recorder (as if it could not keep up at all) does not slow the driver.
        while svc_sub.receive().unwrap().is_some() {}
        signal(pid, SIGSTOP);
        // Counted in the driver's own sequence numbers over its own capture
        // times, not in frames this test received per second of its clock:
        // the service-side queue holds two frames, so a test kept off a core
        // under load misses frames the driver did send.
        let mut span: Option<((u64, u64), (u64, u64))> = None;
        let window_ns = 1_500_000_000u64;
        let done = wait_for(Duration::from_secs(20), || {
            while let Some(f) = svc_sub.receive_timeout(Duration::from_millis(5)).unwrap() {
                let h = f.user_header();
                let p = (h.sequence, h.capture_time_ns);
                span = Some((span.map_or(p, |s| s.0), p));
            }
            while v1.receive().unwrap().is_some() {}
            span.filter(|(a, b)| b.1 - a.1 >= window_ns).map(|_| ())
        });
        signal(pid, SIGCONT);
        let ((s0, t0), (s1, t1)) = span.expect("no camera frame with the recorder stopped");
        assert!(
            done.is_some(),
            "driver stopped with the recorder stopped: {} frames in {} ms",
            s1 - s0,
            (t1 - t0) / 1_000_000
        );
        let got = s1 - s0;
        let expect = (Sensor::CameraRight.rate_hz() * (t1 - t0) as f64 / 1e9) as u64;
        note(&format!(
            "driver sent {got} camera frames in {} ms of its time with the recorder stopped (its rate: {expect})",
            (t1 - t0) / 1_000_000
        ));
        // A driver held up by the stopped recorder stalls once its queue and
        // loans are used up (a few frames) and cannot reach the 1.5 s span
        // above at all; one throttled by it would send a fraction. Half the
        // rate leaves room for the periods a loaded machine costs the driver
        // (it skips a frame when it wakes more than a period late; 70% of
        // the rate was the worst seen with 4 CPU hogs beside the test).
        assert!(got >= expect / 2, "driver slowed by a stopped recorder: {got} of {expect} frames");
        std::thread::sleep(Duration::from_millis(500));
        let (ok, stdout) = sys.stop("rec-b");
        assert!(ok, "{}", sys.logs());
        let r = report(&stdout);
        note(&format!("paused recorder: {}", r["topics"]["/camera_right/image"]));
        assert!(r["skipped"].as_object().unwrap().is_empty(), "{r}");
        assert!(
            r["topics"]["/camera_right/image"]["missed"].as_u64().unwrap() >= 10,
            "overflowed frames are counted: {r}"
        );
        read_back(&b);
        drop((v1, svc_sub, service, viewers));
    }
    sys.finish();
}
