//! The `ecofusion` binary: `serve` refuses without a model pack, `echo`
//! prints messages (advisory, context, cycle trace) as JSON lines that read
//! back as their types.

use ecofusion_client::{AdvisoryPublisher, ContextPublisher, TracePublisher};
use ecofusion_service::echo::line::{AdvisoryLine, TraceLine};
use ecofusion_tests::{System, binary, wait_for};
use ecofusion_types::Branch;
use ecofusion_types::trace::{Excluded, StageKey, TraceFrame};
use ecofusion_types::{ClockGatingAdvisory, DrivingContext, SceneKind, Sensor, SensorSet};
use std::process::Command;
use std::time::Duration;

#[test]
fn serve_without_pack_exits_nonzero_naming_path_and_fix() {
    let bin = binary("ecofusion-cli", "ecofusion");
    let dir = std::env::temp_dir().join(format!("ecofusion-no-pack-{}", std::process::id()));
    let out = Command::new(&bin).args(["serve", "--pack"]).arg(&dir).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&dir.join("manifest.json").display().to_string()), "{err}");
    assert!(err.contains("cargo xtask train") && err.contains("--pack"), "{err}");
    assert!(out.stdout.is_empty());
}

#[test]
fn echo_prints_json_lines() {
    let mut sys = System::new("echo");
    let bin = binary("ecofusion-cli", "ecofusion");
    {
        let node = sys.transport.node("pub").unwrap();
        let names = sys.transport.names();
        let adv = AdvisoryPublisher::new(&node, &names, None).unwrap();
        let ctx = ContextPublisher::new(&node, &names, None).unwrap();
        let trace = TracePublisher::new(&node, &names, None).unwrap();
        sys.spawn("echo-adv", &bin, &["echo", "advisory", "--count", "2", "--duration-s", "20"]);
        sys.spawn("echo-ctx", &bin, &["echo", "context", "--count", "1", "--duration-s", "20"]);
        sys.spawn("echo-trace", &bin, &["echo", "trace", "--count", "1", "--duration-s", "20"]);
        let mut seq = 0;
        let done = wait_for(Duration::from_secs(20), || {
            seq += 1;
            let a = ClockGatingAdvisory {
                sequence: seq,
                issued_ns: 5,
                lease_ns: 7,
                gated: SensorSet::EMPTY.with(Sensor::Radar).bits(),
                probe: 0,
            };
            adv.publish(&a).unwrap();
            ctx.publish(&DrivingContext { sequence: seq, time_ns: 1, scene: SceneKind::Snow as u32, reserved: 0 })
                .unwrap();
            let mut t = TraceFrame { cycle: seq, decided: 1, chosen: 2, ..Default::default() };
            t.push(StageKey::branch(Branch::Lidar), 1.0, 30.0).unwrap();
            t.overrun = StageKey::branch(Branch::Lidar);
            t.set_excluded(0, Excluded::Stale);
            trace.publish(&t).unwrap();
            std::thread::sleep(Duration::from_millis(100));
            let a_done = sys.output("echo-adv").lines().count() >= 2;
            let c_done = sys.output("echo-ctx").lines().count() >= 1;
            let t_done = sys.output("echo-trace").lines().count() >= 1;
            (a_done && c_done && t_done).then_some(())
        });
        assert!(done.is_some(), "echo printed nothing\n{}", sys.logs());
        assert_eq!(sys.wait_exit("echo-adv", Duration::from_secs(5)), Some(true));
        assert_eq!(sys.wait_exit("echo-ctx", Duration::from_secs(5)), Some(true));
        assert_eq!(sys.wait_exit("echo-trace", Duration::from_secs(5)), Some(true));
        // Lines read back as the types the echo writes.
        let a: AdvisoryLine = serde_json::from_str(sys.output("echo-adv").lines().next().unwrap()).unwrap();
        assert_eq!((a.gated, a.lease_ns), (vec![Sensor::Radar], 7));
        let t: TraceLine = serde_json::from_str(sys.output("echo-trace").lines().next().unwrap()).unwrap();
        assert_eq!(
            (t.chosen, t.overrun.as_deref(), t.stages[0].stage.as_str()),
            (Some(2), Some("branch lidar"), "branch lidar")
        );
        assert_eq!(t.excluded.get("stale"), Some(&1));
        let lines: Vec<serde_json::Value> =
            sys.output("echo-adv").lines().map(|l| serde_json::from_str(l).expect("JSON line")).collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["gated"], serde_json::json!(["radar"]));
        assert_eq!(lines[0]["lease_ns"], 7);
        assert!(lines[1]["sequence"].as_u64() > lines[0]["sequence"].as_u64());
        let c: serde_json::Value = serde_json::from_str(sys.output("echo-ctx").lines().next().unwrap()).unwrap();
        assert_eq!(c["scene"], "snow");
    }
    sys.finish();
}
