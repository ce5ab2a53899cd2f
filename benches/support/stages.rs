//! Per-stage latency of pipeline cycles, taken from the `decision` event the
//! EcoFusion pipeline logs every cycle (`stages_ms = "gate:0.0 stem
//! Radar@radar:2.7 branch radar:14.6 ... fuse:0.0"`, `total_ms`), so the
//! bench times exactly what the service times, with no second clock.
//!
//! Install [`StageRecorder::layer`] as the tracing subscriber, run cycles,
//! then [`StageRecorder::take`] the parsed cycles.

use std::sync::{Arc, Mutex};
use tracing::field::{Field, Visit};
use tracing_subscriber::layer::Context;

/// One cycle's stages, summed by kind, in ms.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CycleStages {
    /// Every stem run.
    pub stems: f64,
    /// The gate itself (a learned gate's stems excluded, they are in `stems`).
    pub gate: f64,
    /// Every branch run (inference, box decoding, projection).
    pub branches: f64,
    /// Weighted boxes fusion.
    pub fuse: f64,
    /// The whole cycle as the pipeline timed it.
    pub total: f64,
}

impl CycleStages {
    /// Parses a `stages_ms` string and `total_ms`. Stems listed before the
    /// `gate` entry ran inside the gate stage (learned gates) and are taken
    /// out of it. `None` when an entry does not parse.
    ///
    /// ```
    /// use ecofusion_benches::stages::CycleStages;
    /// let s = CycleStages::parse("stem Camera@camera_right:2.0 gate:5.0 branch camera_right:6.0 fuse:0.5", 14.0).unwrap();
    /// assert_eq!((s.stems, s.gate, s.branches, s.fuse, s.total), (2.0, 3.0, 6.0, 0.5, 14.0));
    /// ```
    pub fn parse(stages: &str, total: f64) -> Option<Self> {
        let mut c = CycleStages { total, ..Default::default() };
        let mut stems_before_gate = 0.0;
        let mut gate_seen = false;
        // Entries are `name:ms`, names may hold spaces: split on the spaces that precede a new entry.
        let mut entries: Vec<String> = Vec::new();
        for tok in stages.split(' ').filter(|t| !t.is_empty()) {
            match entries.last_mut() {
                Some(last) if !last.contains(':') => {
                    last.push(' ');
                    last.push_str(tok);
                }
                _ => entries.push(tok.to_owned()),
            }
        }
        for e in entries {
            let (name, ms) = e.rsplit_once(':')?;
            let ms: f64 = ms.parse().ok()?;
            if name.starts_with("stem") {
                c.stems += ms;
                if !gate_seen {
                    stems_before_gate += ms;
                }
            } else if name == "gate" {
                gate_seen = true;
                c.gate += ms;
            } else if name.starts_with("branch") {
                c.branches += ms;
            } else if name == "fuse" {
                c.fuse += ms;
            } else {
                return None;
            }
        }
        if gate_seen {
            c.gate = (c.gate - stems_before_gate).max(0.0);
        }
        Some(c)
    }
}

/// Collects the `decision` events of the current process.
#[derive(Debug, Clone, Default)]
pub struct StageRecorder {
    cycles: Arc<Mutex<Vec<(CycleStages, String)>>>,
}

impl StageRecorder {
    /// A recorder and the layer feeding it (install with
    /// `tracing_subscriber::registry().with(layer)`).
    pub fn new() -> (Self, RecorderLayer) {
        let r = StageRecorder::default();
        let layer = RecorderLayer { sink: r.cycles.clone() };
        (r, layer)
    }

    /// The cycles recorded since the last call, with the chosen configuration.
    pub fn take(&self) -> Vec<(CycleStages, String)> {
        std::mem::take(&mut *self.cycles.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// The tracing layer of a [`StageRecorder`].
#[derive(Debug)]
pub struct RecorderLayer {
    sink: Arc<Mutex<Vec<(CycleStages, String)>>>,
}

#[derive(Default)]
struct Fields {
    message: String,
    stages: Option<String>,
    total: Option<f64>,
    chosen: String,
}

impl Visit for Fields {
    fn record_f64(&mut self, field: &Field, value: f64) {
        if field.name() == "total_ms" {
            self.total = Some(value);
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        self.record_debug(field, &value);
    }
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        let s = format!("{value:?}");
        match field.name() {
            "message" => self.message = s,
            "stages_ms" => self.stages = Some(s.trim_matches('"').to_owned()),
            "chosen" => self.chosen = s.trim_matches('"').to_owned(),
            _ => {}
        }
    }
}

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for RecorderLayer {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: Context<'_, S>) {
        let mut f = Fields::default();
        event.record(&mut f);
        if f.message != "decision" {
            return;
        }
        if let (Some(s), Some(t)) = (f.stages, f.total)
            && let Some(c) = CycleStages::parse(&s, t)
        {
            self.sink.lock().unwrap_or_else(|p| p.into_inner()).push((c, f.chosen));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::layer::SubscriberExt;

    #[test]
    fn parses_fixed_and_learned_gate_cycles() {
        let s = CycleStages::parse(
            "gate:0.0 stem Radar@radar:2.7 branch radar:14.6 stem Camera@camera_left:2.5 branch camera_left:5.0 fuse:0.1",
            25.0,
        )
        .unwrap();
        assert!((s.stems - 5.2).abs() < 1e-9 && (s.branches - 19.6).abs() < 1e-9, "{s:?}");
        assert_eq!(s.gate, 0.0);
        let s = CycleStages::parse("stem LidarBev@lidar:4.0 stem Radar@radar:3.0 gate:9.0 fuse:0.0", 9.5).unwrap();
        assert_eq!((s.stems, s.gate), (7.0, 2.0));
        assert!(CycleStages::parse("gate:x", 1.0).is_none());
        assert!(CycleStages::parse("nonsense:1.0", 1.0).is_none());
    }

    #[test]
    fn records_decision_events_only() {
        let (rec, layer) = StageRecorder::new();
        let sub = tracing_subscriber::registry().with(layer);
        tracing::subscriber::with_default(sub, || {
            tracing::info!(chosen = %"radar", stages_ms = %"gate:0.0 branch radar:3.0 fuse:0.1", total_ms = 3.5, "decision");
            tracing::info!(stages_ms = %"gate:1.0", total_ms = 1.0, "something else");
        });
        let got = rec.take();
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].1, "radar");
        assert_eq!(got[0].0.branches, 3.0);
        assert!(rec.take().is_empty());
    }
}
