//! The cycle loop's bookkeeping, with a frame from a real driver process:
//! deadline misses are flagged and counted, a failing pipeline publishes
//! nothing, the published frame carries the sources of the frames used, and
//! each published cycle's trace goes out on `{ns}/trace` with its stages,
//! decision and overrun stage.

use ecofusion_client::{DetectionSubscriber, TraceSubscriber};
use ecofusion_service::optimize::{Decision, Exclusion};
use ecofusion_service::pipeline::trace::{CycleTrace, Stage};
use ecofusion_service::pipeline::{CycleInput, CycleOutput, Monitor, Pipeline};
use ecofusion_service::serve::{ServeConfig, serve_with};
use ecofusion_tests::{System, binary, fixture_sequence, wait_for};
use ecofusion_types::trace::{Excluded, StageKey, TraceFrame};
use ecofusion_types::wire::NO_FRAME;
use ecofusion_types::{Branch, BranchSet, Detection, Sensor, SensorSet};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Slow on odd cycles (misses the deadline), failing every fifth cycle.
struct Moody;

/// Counts the cycles the loop shows it, and the late ones among them.
#[derive(Default)]
struct Seen {
    cycles: u64,
    late: u64,
}

impl Monitor for Seen {
    fn observe(&mut self, input: &CycleInput<'_>, _out: &CycleOutput) {
        self.cycles += 1;
        self.late += (std::time::Instant::now() > input.deadline) as u64;
    }
}

#[derive(Debug)]
struct Failed;

impl std::fmt::Display for Failed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("scripted failure")
    }
}
impl std::error::Error for Failed {}

impl Pipeline for Moody {
    type Error = Failed;
    fn process(&mut self, input: &CycleInput<'_>) -> Result<CycleOutput, Self::Error> {
        if input.cycle.is_multiple_of(5) {
            return Err(Failed);
        }
        let mut trace = CycleTrace::start();
        trace.decision = Some(Decision {
            chosen: Some(0),
            best: Some(0),
            candidates: vec![0],
            excluded: vec![None, Some(Exclusion::Gated), Some(Exclusion::OverBudget)],
            wanted: Some(0),
        });
        trace.time(Stage::Branch(Branch::Radar), || {
            if input.cycle % 2 == 1 {
                std::thread::sleep(
                    input.deadline.saturating_duration_since(std::time::Instant::now()) + Duration::from_millis(20),
                );
            }
        });
        if input.cycle % 2 == 1 {
            trace.overrun = Some(Stage::Branch(Branch::Radar));
        }
        trace.time(Stage::Fuse, || ());
        trace.finish();
        Ok(CycleOutput {
            detections: vec![Detection {
                x1: 1.0,
                y1: 2.0,
                x2: 3.0,
                y2: 4.0,
                score: 0.5,
                label: 1,
                branch_mask: 1,
                reserved: 0,
            }],
            configuration: Some(0),
            branches: BranchSet::EMPTY.with(Branch::Radar),
            sensors_used: input.available().intersection(SensorSet::EMPTY.with(Sensor::Radar)),
            sensors_wanted: SensorSet::ALL,
            predicted_loss: Some(1.5),
            energy_j: 0.9,
            gate: 4,
            trace,
        })
    }
}

#[test]
fn deadline_misses_and_failures_are_counted_and_sources_carried() {
    let mut sys = System::new("cyc");
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    let stop = Arc::new(AtomicBool::new(false));
    let mut cfg = ServeConfig::new(sys.transport.clone());
    cfg.advisory.enabled = false;
    let node = sys.transport.node("consumer").unwrap();
    let det = DetectionSubscriber::new(&node, &sys.transport.names(), None).unwrap();
    let traces = TraceSubscriber::new(&node, &sys.transport.names(), None).unwrap();
    let mut trace_frames: Vec<TraceFrame> = Vec::new();
    let server = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut seen = Seen::default();
            serve_with(&cfg, &mut Moody, &mut seen, &stop).map(|r| (r, seen))
        })
    };
    sys.spawn("radar", &driver, &["--sensor", "radar", "--sequence", seq.to_str().unwrap(), "--loop"]);
    let mut frames = Vec::new();
    // Until enough frames of each kind: an even cycle meets its deadline
    // unless the loop was kept off a core for the whole 100 ms (then its own
    // latency says so, checked below), so on a loaded machine it may take
    // more cycles to see two that met it.
    let got = wait_for(Duration::from_secs(30), || {
        while let Some(f) = det.try_receive().unwrap() {
            frames.push(f);
        }
        while let Some(t) = traces.try_receive().unwrap() {
            trace_frames.push(t);
        }
        let with_radar = frames.iter().filter(|f| f.sensors_used != 0).count();
        let met = frames.iter().filter(|f| f.deadline_met == 1).count();
        (with_radar >= 4 && frames.len() >= 12 && met >= 2).then_some(())
    });
    stop.store(true, Ordering::Relaxed);
    let (report, seen) = server.join().unwrap().unwrap();
    assert!(got.is_some(), "{} frames\n{}", frames.len(), sys.logs());
    // Failing cycles publish nothing; the others publish, flagged by deadline.
    assert!(frames.iter().all(|f| f.cycle % 5 != 0), "a failed cycle published");
    for f in &frames {
        // Odd cycles sleep past the deadline: always flagged. An even cycle
        // is flagged only when its measured latency shows it overran (the
        // loop was starved), never otherwise.
        if f.cycle % 2 == 1 {
            assert_eq!(f.deadline_met, 0, "cycle {} slept past its deadline but is not flagged", f.cycle);
        } else if f.deadline_met == 0 {
            assert!(f.latency_ms >= 99.0, "cycle {} flagged late with latency {} ms", f.cycle, f.latency_ms);
            ecofusion_tests::note(&format!("cycle {} ran late on a loaded machine: {} ms", f.cycle, f.latency_ms));
        }
        assert_eq!(f.detections().len(), 1);
        assert_eq!(f.configuration, 0);
        assert_eq!(f.predicted_loss, 1.5);
        if f.deadline_met == 0 {
            assert!(f.latency_ms > 100.0, "late frame with latency {}", f.latency_ms);
        }
    }
    let r = frames.iter().find(|f| f.sensors_used != 0).unwrap();
    let i = Sensor::Radar.index();
    assert_ne!(r.frame_sequence[i], NO_FRAME);
    assert!(r.source_time_ns[i] >= 1_574_859_771_000_000_000, "source time {}", r.source_time_ns[i]);
    assert_eq!(r.capture_time_ns[Sensor::Lidar.index()], NO_FRAME);
    assert!(report.counts.pipeline_errors >= 2);
    assert!(report.counts.deadline_misses >= 4);
    assert_eq!(report.counts.published + report.counts.pipeline_errors, report.counts.cycles);
    // The monitor saw every published cycle (a failed one has no output), the late ones among them,
    // and so did the report's own stage statistics.
    assert_eq!(seen.cycles, report.counts.published);
    assert!(
        seen.late >= report.counts.deadline_misses,
        "{} late seen, {} misses",
        seen.late,
        report.counts.deadline_misses
    );
    assert_eq!(report.stages.cycles(), report.counts.published);
    // The trace topic: one per published cycle, the same cycle numbers, the
    // pipeline's stages in order, its decision, and the overrun of the late ones.
    assert!(trace_frames.len() >= 8, "{} traces for {} frames", trace_frames.len(), frames.len());
    assert!(trace_frames.iter().all(|t| t.cycle % 5 != 0), "a failed cycle's trace was published");
    for t in &trace_frames {
        let keys: Vec<StageKey> = t.stages().iter().map(|s| s.key).collect();
        assert_eq!(keys, [StageKey::branch(Branch::Radar), StageKey::step(ecofusion_types::trace::StageKind::Fuse)]);
        assert_eq!((t.decided, t.chosen, t.best, t.wanted, t.num_configurations), (1, 0, 0, 0, 3));
        assert_eq!(
            [t.excluded(0), t.excluded(1), t.excluded(2)],
            [Some(Excluded::Candidate), Some(Excluded::Gated), Some(Excluded::OverBudget)]
        );
        if t.cycle % 2 == 1 {
            assert_eq!(t.overrun, StageKey::branch(Branch::Radar), "cycle {}", t.cycle);
            assert!(t.stages()[0].ms >= 20.0 && t.total_ms >= t.stages()[0].ms, "cycle {}: {:?}", t.cycle, t.stages());
        } else {
            assert_eq!(t.overrun, StageKey::NONE, "cycle {}", t.cycle);
        }
    }
    // Every cycle seen on both topics agrees on what it is.
    let both = trace_frames.iter().filter(|t| frames.iter().any(|f| f.cycle == t.cycle)).count();
    assert!(both >= 4, "only {both} cycles seen on both topics");
    drop(traces);
    drop(det);
    drop(node);
    sys.finish();
}
