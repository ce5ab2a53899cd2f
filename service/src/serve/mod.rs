//! The service's cycle loop: wake on frame events and a fixed-rate cycle,
//! keep the newest valid frame of each sensor in its sample, hand the fresh
//! ones of measuring sensors to the [`Pipeline`] as borrowed views, publish
//! the `DetectionFrame`, run the advisory policy, count deadline misses and
//! clean up dead nodes.

use crate::advisory::{AdvisoryConfig, AdvisoryPolicy};
use crate::ingest::{DropReason, FrameCounters, FrameInputs, IngestState, SensorFrames};
use crate::pipeline::trace::{StageRow, StageStats};
use crate::pipeline::{CycleInput, CycleOutput, Monitor, Pipeline, SensorView};
use ecofusion_client::CounterFile;
use ecofusion_client::{
    AdvisoryPublisher, ClientError, ContextSubscriber, DetectionPublisher, Ipc, TracePublisher, Transport,
};
use ecofusion_types::counters::ServiceCounters;
use ecofusion_types::wire::NO_FRAME;
use ecofusion_types::{DetectionFrame, MAX_DETECTIONS, SceneKind, Sensor, SensorSet, monotonic_ns};
use iceoryx2::node::{Node, NodeState};
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Settings of the cycle loop.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Namespace and iceoryx2 configuration.
    pub transport: Transport,
    /// Node name of the service.
    pub node_name: String,
    /// Cycle period (default 100 ms, 10 Hz).
    pub cycle: Duration,
    /// Time from cycle start to the publish deadline (default 100 ms).
    pub deadline: Duration,
    /// A frame is fresh while its age is at most its sensor's period plus
    /// this slack (default 50 ms).
    pub freshness_slack: Duration,
    /// The clock-gating policy.
    pub advisory: AdvisoryConfig,
    /// How often to look for dead nodes (default 500 ms).
    pub cleanup_every: Duration,
    /// Stop after this many cycles (tests); `None` runs until stopped.
    pub max_cycles: Option<u64>,
    /// Log a counter summary this often (default 10 s).
    pub log_every: Duration,
    /// Keep [`ServiceCounters`] in this counter file, rewritten on every
    /// wake-up (see [`ecofusion_client::CounterFile`]); they survive `kill -9`.
    pub counters: Option<std::path::PathBuf>,
}

impl ServeConfig {
    /// Defaults for `transport`.
    pub fn new(transport: Transport) -> Self {
        Self {
            transport,
            node_name: "ecofusion-service".into(),
            cycle: Duration::from_millis(crate::defaults::CYCLE_MS),
            deadline: Duration::from_millis(crate::defaults::DEADLINE_MS),
            freshness_slack: Duration::from_millis(50),
            advisory: AdvisoryConfig::default(),
            cleanup_every: Duration::from_millis(500),
            max_cycles: None,
            log_every: Duration::from_secs(10),
            counters: None,
        }
    }

    /// Oldest capture age (ns) at which a frame of `s` is still fresh.
    pub fn max_age_ns(&self, s: Sensor) -> u64 {
        s.period_ns() + self.freshness_slack.as_nanos() as u64
    }
}

/// The cycle and publication counts of a serve run; [`ServeReport`] keeps them
/// and [`ServeSummary`] prints them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ServeCounts {
    /// Cycles run.
    pub cycles: u64,
    /// Detection frames published.
    pub published: u64,
    /// Cycles whose pipeline failed (nothing published for them).
    pub pipeline_errors: u64,
    /// Published frames that missed the deadline.
    pub deadline_misses: u64,
    /// Cycle ticks that came more than one period late (the loop fell behind).
    pub late_cycles: u64,
    /// Advisories published.
    pub advisories: u64,
    /// Dead nodes found and cleaned up.
    pub dead_nodes_cleaned: u64,
}

/// What a serve run did.
#[derive(Debug, Clone, Default)]
pub struct ServeReport {
    /// Cycles, publications and failures.
    pub counts: ServeCounts,
    /// Frame acceptance and drop counters.
    pub frames: FrameCounters,
    /// Per-stage latency of the published cycles, from their traces.
    pub stages: StageStats,
}

impl ServeReport {
    /// The typed counters of this report with `state`'s frame counts.
    pub fn counters(&self, state: &IngestState) -> ServiceCounters {
        let f = state.counters();
        let per = |g: &dyn Fn(Sensor) -> u64| Sensor::ALL.map(g);
        ServiceCounters {
            pid: std::process::id(),
            reserved: 0,
            cycles: self.counts.cycles,
            published: self.counts.published,
            pipeline_errors: self.counts.pipeline_errors,
            late_cycles: self.counts.late_cycles,
            received: per(&|s| f.received(s)),
            accepted: per(&|s| f.accepted(s)),
            used: per(&|s| f.used(s)),
            superseded: per(&|s| f.superseded(s)),
            expired: per(&|s| f.expired(s)),
            held: per(&|s| state.held_unused(s)),
            overflowed: per(&|s| f.overflowed(s)),
            dropped: Sensor::ALL.map(|s| DropReason::ALL.map(|r| f.dropped(s, r))),
        }
    }

    /// What `ecofusion serve` prints when it stops: this report as a type
    /// that reads back.
    pub fn summary(&self) -> ServeSummary {
        ServeSummary {
            counts: self.counts,
            frames: self.frames.by_sensor(),
            stages: self.stages.rows(),
            overruns: self.stages.overruns().clone(),
        }
    }

    /// [`summary`](Self::summary) as one JSON line.
    pub fn to_json(&self) -> String {
        self.summary().to_string()
    }
}

/// The JSON object `ecofusion serve` prints on its last line when it stops
/// ([`ServeReport::summary`]); benches and tests read it back.
///
/// ```
/// use ecofusion_service::serve::{ServeCounts, ServeReport, ServeSummary};
/// let counts = ServeCounts { cycles: 3, published: 3, ..Default::default() };
/// let line = ServeReport { counts, ..Default::default() }.to_json();
/// assert!(line.contains(r#""cycles":3"#), "counts are top-level keys: {line}");
/// let back: ServeSummary = serde_json::from_str(&line).unwrap();
/// assert_eq!((back.counts.cycles, back.counts.published), (3, 3));
/// assert_eq!(back.frames.len(), 4, "every sensor, counted or not");
/// ```
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ServeSummary {
    /// Cycles, publications and failures (flattened into the line).
    #[serde(flatten)]
    pub counts: ServeCounts,
    /// Frame counts by sensor.
    pub frames: BTreeMap<Sensor, SensorFrames>,
    /// Per-stage latency of the published cycles (`cycle`: the whole cycle).
    pub stages: Vec<StageRow>,
    /// Cycles over the deadline, by the stage that overran.
    pub overruns: BTreeMap<String, u64>,
}

impl std::fmt::Display for ServeSummary {
    /// One JSON line.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let text = serde_json::to_string(self).map_err(|_| std::fmt::Error)?;
        f.write_str(&text)
    }
}

/// Why the loop could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// Opening or using a service failed.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// A WaitSet operation failed.
    #[error("waitset: {0}")]
    WaitSet(String),
}

fn ws_err<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> ServeError {
    move |e| ServeError::WaitSet(format!("{what}: {e:?}"))
}

/// Runs the loop until `stop` is set (or `max_cycles` ran), calling
/// `pipeline` once per cycle. A failing cycle is logged and counted; it
/// publishes nothing.
///
/// ```no_run
/// use ecofusion_client::Transport;
/// use ecofusion_service::pipeline::{CycleInput, CycleOutput, Pipeline};
/// use ecofusion_service::serve::{serve, ServeConfig};
/// use std::sync::atomic::AtomicBool;
/// struct Nothing;
/// impl Pipeline for Nothing {
///     type Error = std::convert::Infallible;
///     fn process(&mut self, i: &CycleInput<'_>) -> Result<CycleOutput, Self::Error> {
///         Ok(CycleOutput { sensors_wanted: i.available(), ..Default::default() })
///     }
/// }
/// let cfg = ServeConfig { max_cycles: Some(10), ..ServeConfig::new(Transport::from_env(None)) };
/// let report = serve(&cfg, &mut Nothing, &AtomicBool::new(false))?;
/// assert_eq!(report.counts.cycles, 10);
/// # Ok::<(), ecofusion_service::serve::ServeError>(())
/// ```
pub fn serve<P: Pipeline>(cfg: &ServeConfig, pipeline: &mut P, stop: &AtomicBool) -> Result<ServeReport, ServeError> {
    serve_with(cfg, pipeline, &mut (), stop)
}

/// [`serve`], with `monitor` shown every cycle that produced an output
/// (after it is published). The report's [`ServeReport::stages`] is the
/// loop's own monitor.
///
/// ```no_run
/// use ecofusion_client::Transport;
/// use ecofusion_service::pipeline::{CycleInput, CycleOutput, Monitor, Pipeline};
/// use ecofusion_service::serve::{serve_with, ServeConfig};
/// use std::sync::atomic::AtomicBool;
/// # struct Nothing;
/// # impl Pipeline for Nothing {
/// #     type Error = std::convert::Infallible;
/// #     fn process(&mut self, i: &CycleInput<'_>) -> Result<CycleOutput, Self::Error> { Ok(CycleOutput::default()) }
/// # }
/// struct Slow(u64);
/// impl Monitor for Slow {
///     fn observe(&mut self, _: &CycleInput<'_>, out: &CycleOutput) {
///         self.0 += (out.trace.total_ms > 50.0) as u64;
///     }
/// }
/// let cfg = ServeConfig { max_cycles: Some(10), ..ServeConfig::new(Transport::from_env(None)) };
/// let mut slow = Slow(0);
/// serve_with(&cfg, &mut Nothing, &mut slow, &AtomicBool::new(false))?;
/// # Ok::<(), ecofusion_service::serve::ServeError>(())
/// ```
pub fn serve_with<P: Pipeline>(
    cfg: &ServeConfig,
    pipeline: &mut P,
    monitor: &mut dyn Monitor,
    stop: &AtomicBool,
) -> Result<ServeReport, ServeError> {
    let span = tracing::info_span!("serve", ns = cfg.transport.namespace());
    let _enter = span.enter();
    let node = cfg.transport.node(&cfg.node_name)?;
    let names = cfg.transport.names();
    let inputs = FrameInputs::new(&node, &names)?;
    let context = ContextSubscriber::new(&node, &names, None)?;
    let detections = DetectionPublisher::new(&node, &names, None)?;
    let traces = TracePublisher::new(&node, &names, None)?;
    let advisory = AdvisoryPublisher::new(&node, &names, None)?;
    let outputs = Outputs { detections: &detections, traces: &traces, advisory: &advisory };

    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(ws_err("create"))?;
    let mut guards = Vec::new();
    for (_, sub) in inputs.subscribers() {
        guards.push(waitset.attach_notification(sub.listener()).map_err(ws_err("attach frame listener"))?);
    }
    guards.push(waitset.attach_notification(context.listener()).map_err(ws_err("attach context listener"))?);
    let _tick = waitset.attach_interval(cfg.cycle).map_err(ws_err("attach interval"))?;

    let mut state = IngestState::default();
    let mut policy = AdvisoryPolicy::new(cfg.advisory, monotonic_ns());
    let mut report = ServeReport::default();
    let mut scene: Option<SceneKind> = None;
    let mut next_cycle = Instant::now() + cfg.cycle;
    let mut last_cleanup = Instant::now();
    let mut last_log = Instant::now();
    let max_age: [u64; 4] = Sensor::ALL.map(|s| cfg.max_age_ns(s));
    let mut counter_file = match &cfg.counters {
        Some(p) => Some(CounterFile::<ServiceCounters>::create(p)?),
        None => None,
    };
    tracing::info!(cycle_ms = cfg.cycle.as_millis() as u64, "service loop up");

    while !stop.load(Ordering::Relaxed) {
        let timeout = next_cycle.saturating_duration_since(Instant::now());
        // Wake-ups only tell us something is ready; the polls below consume it.
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(ws_err("wait"))?;
        inputs.poll(&mut state)?;
        if let Some(f) = counter_file.as_mut() {
            f.write(&report.counters(&state));
        }
        context.drain_events()?;
        if let Some(c) = context.try_latest()? {
            match c.scene() {
                Ok(s) => scene = Some(s),
                Err(e) => tracing::warn!(code = c.scene, "context dropped: {e}"),
            }
        }
        let now = Instant::now();
        if now >= next_cycle {
            if now >= next_cycle + cfg.cycle {
                report.counts.late_cycles += 1;
                next_cycle = now + cfg.cycle;
            } else {
                next_cycle += cfg.cycle;
            }
            report.counts.cycles += 1;
            run_cycle(cfg, pipeline, monitor, &mut state, &mut policy, scene, &outputs, &mut report)?;
            // A driver that started since the last advisory gets it (history 1)
            // within a cycle, not at the next change.
            advisory.update_connections()?;
            state.release_stale(monotonic_ns(), max_age);
            if let Some(f) = counter_file.as_mut() {
                f.write(&report.counters(&state));
            }
            if cfg.max_cycles.is_some_and(|m| report.counts.cycles >= m) {
                break;
            }
        }
        if now.duration_since(last_cleanup) >= cfg.cleanup_every {
            last_cleanup = now;
            report.counts.dead_nodes_cleaned += cleanup_dead_nodes(&node);
            detections.update_connections()?;
            traces.update_connections()?;
        }
        if now.duration_since(last_log) >= cfg.log_every {
            last_log = now;
            tracing::info!(
                cycles = report.counts.cycles,
                published = report.counts.published,
                misses = report.counts.deadline_misses,
                errors = report.counts.pipeline_errors,
                dropped = state.counters().dropped_all(),
                "service counters"
            );
        }
    }
    report.frames = state.counters().clone();
    if let Some(f) = counter_file.as_mut() {
        f.write(&report.counters(&state));
    }
    tracing::info!(cycles = report.counts.cycles, published = report.counts.published, "service loop stopped");
    Ok(report)
}

/// What a cycle publishes on.
struct Outputs<'a> {
    detections: &'a DetectionPublisher,
    traces: &'a TracePublisher,
    advisory: &'a AdvisoryPublisher,
}

#[allow(clippy::too_many_arguments)]
fn run_cycle<P: Pipeline>(
    cfg: &ServeConfig,
    pipeline: &mut P,
    monitor: &mut dyn Monitor,
    state: &mut IngestState,
    policy: &mut AdvisoryPolicy,
    scene: Option<SceneKind>,
    outputs: &Outputs<'_>,
    report: &mut ServeReport,
) -> Result<(), ServeError> {
    let started = Instant::now();
    let now_ns = monotonic_ns();
    let cycle = report.counts.cycles;
    let span = tracing::debug_span!("cycle", cycle);
    let _enter = span.enter();
    let gated = policy.gated_at(now_ns);
    let mut frames: [Option<SensorView<'_>>; 4] = [None; 4];
    for s in Sensor::ALL {
        if gated.contains(s) {
            continue;
        }
        if let Some(f) = state.fresh(s, now_ns, cfg.max_age_ns(s)) {
            frames[s.index()] = Some(SensorView { header: f.header(), payload: f.payload() });
        }
    }
    let input = CycleInput { cycle, started, deadline: started + cfg.deadline, frames, gated, scene };
    let result = pipeline.process(&input);
    let wanted = match &result {
        Ok(out) => {
            let frame = detection_frame(&input, out, scene);
            let mut frame = frame;
            frame.publish_time_ns = monotonic_ns();
            frame.latency_ms = started.elapsed().as_secs_f32() * 1e3;
            frame.deadline_met = (Instant::now() <= input.deadline && out.overrun_stage().is_none()) as u32;
            outputs.detections.publish(&frame)?;
            report.counts.published += 1;
            let mut trace = out.trace.to_wire(input.cycle);
            trace.publish_time_ns = monotonic_ns();
            outputs.traces.publish(&trace)?;
            if frame.deadline_met == 0 {
                report.counts.deadline_misses += 1;
                tracing::warn!(
                    latency_ms = frame.latency_ms,
                    stage = out.overrun_stage().map(|s| s.to_string()),
                    "deadline missed"
                );
            }
            report.stages.add(&out.trace);
            monitor.observe(&input, out);
            // What the decision wants, not what ran: a learned gate runs the stems of
            // every sensor it reads before it decides, and counting those would keep
            // the radar and lidar measuring on every cycle (docs/design.md §5 step 7).
            out.sensors_wanted
        }
        Err(e) => {
            report.counts.pipeline_errors += 1;
            tracing::warn!(error = %e, "pipeline cycle failed; nothing published");
            // Without a decision, keep every sensor measuring.
            SensorSet::ALL
        }
    };
    let used = result.as_ref().map(|o| o.sensors_used).unwrap_or(SensorSet::EMPTY);
    for s in used.iter() {
        state.mark_used(s);
    }
    if let Some(a) = policy.observe(monotonic_ns(), wanted) {
        outputs.advisory.publish(&a)?;
        report.counts.advisories += 1;
        tracing::debug!(seq = a.sequence, gated = a.gated, probe = a.probe, "advisory");
    }
    Ok(())
}

/// The `DetectionFrame` for a cycle's output (publish time, latency and
/// deadline flag are set by the caller).
pub fn detection_frame(input: &CycleInput<'_>, out: &CycleOutput, scene: Option<SceneKind>) -> DetectionFrame {
    let mut f = DetectionFrame { cycle: input.cycle, ..Default::default() };
    let mut used = SensorSet::EMPTY;
    for s in out.sensors_used.iter() {
        if let Some(v) = input.frame(s) {
            f.capture_time_ns[s.index()] = v.header.capture_time_ns;
            f.frame_sequence[s.index()] = v.header.sequence;
            f.source_time_ns[s.index()] = v.header.source_time_ns;
            used = used.with(s);
        }
    }
    for s in Sensor::ALL {
        if !used.contains(s) {
            f.source_time_ns[s.index()] = 0;
            f.capture_time_ns[s.index()] = NO_FRAME;
            f.frame_sequence[s.index()] = NO_FRAME;
        }
    }
    f.configuration = out.configuration.unwrap_or(u32::MAX);
    f.branch_mask = out.branches.bits();
    f.sensors_used = used.bits();
    f.sensors_gated = input.gated.bits();
    f.sensors_fresh = input.available().bits();
    f.scene = scene.map(|s| s as u32).unwrap_or(u32::MAX);
    f.gate = out.gate;
    f.predicted_loss = out.predicted_loss.unwrap_or(f32::NAN);
    f.energy_j = out.energy_j;
    if out.detections.len() > MAX_DETECTIONS {
        tracing::warn!(n = out.detections.len(), "more detections than a frame carries; keeping the first");
    }
    for d in out.detections.iter().take(MAX_DETECTIONS) {
        let _ = f.push(*d);
    }
    f
}

/// Lists the nodes of this system and, when some are dead, removes their
/// resources. Returns how many were cleaned up.
pub fn cleanup_dead_nodes(node: &Node<Ipc>) -> u64 {
    let mut dead = 0u64;
    let listed = Node::<Ipc>::list(node.config(), |state| {
        if let NodeState::Dead(_) = state {
            dead += 1;
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("listing nodes failed: {e:?}");
        return 0;
    }
    if dead == 0 {
        return 0;
    }
    let c = node.try_cleanup_dead_nodes();
    if c.cleanups > 0 || c.failed_cleanups > 0 {
        tracing::info!(dead, cleaned = c.cleanups, failed = c.failed_cleanups, "cleaned up dead nodes");
    }
    c.cleanups
}
