//! A full EcoFusion cycle with late fusion forced (radar + camera_left +
//! camera_right + lidar, each with its own stem; lidar rasterised from a
//! 70 000-point frame; BEV boxes projected; WBF), on synthetic frames.
//!
//! The pack is `$ECOFUSION_BENCH_PACK` (relative to the workspace root), else `models/pack`, else
//! `target/pack-smoke`. Without one the bench says so and measures nothing.
//! ONNX Runtime: `ORT_DYLIB_PATH` or the `cargo xtask setup` cache.
//!
//! `cargo bench -p ecofusion-benches --bench late_fusion_cycle`; besides
//! criterion's estimate it prints the median of 50 cycles and how many of
//! them exceeded 100 ms.

use criterion::{Criterion, criterion_group};
use ecofusion_service::ecofusion::synthetic::SyntheticFrames;
use ecofusion_service::ecofusion::{EcoFusionConfig, EcoFusionPipeline, late_fusion};
use ecofusion_service::gate::GateKind;
use ecofusion_service::pipeline::Pipeline;
use ecofusion_types::SensorSet;
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn pipeline(pack: &PathBuf) -> EcoFusionPipeline {
    let probe = EcoFusionPipeline::new(EcoFusionConfig::new(pack)).expect("pack loads");
    let idx = probe.configuration_index(late_fusion()).expect("late fusion in Φ");
    drop(probe);
    let mut cfg = EcoFusionConfig::new(pack);
    cfg.gate = GateKind::Fixed;
    cfg.fixed_configuration = Some(idx);
    EcoFusionPipeline::new(cfg).expect("pipeline")
}

fn bench(c: &mut Criterion) {
    let Some(pack) = ecofusion_benches::bench_pack() else {
        eprintln!(
            "late_fusion_cycle: no model pack (set ECOFUSION_BENCH_PACK, or build models/pack or target/pack-smoke); nothing measured"
        );
        return;
    };
    let mut p = pipeline(&pack);
    let frames = SyntheticFrames::new(1, 70_000);
    let budget = Duration::from_secs(10); // measure the whole cycle; the deadline is not in play
    for _ in 0..5 {
        p.process(&frames.input(SensorSet::ALL, SensorSet::EMPTY, None, budget)).expect("cycle");
    }
    let mut times: Vec<f64> = (0..50)
        .map(|_| {
            let t = Instant::now();
            let out = p.process(&frames.input(SensorSet::ALL, SensorSet::EMPTY, None, budget)).expect("cycle");
            assert_eq!(out.branches, late_fusion());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let over = times.iter().filter(|&&t| t > 100.0).count();
    eprintln!(
        "late_fusion_cycle: pack {}: median {:.1} ms over 50 cycles (min {:.1}, max {:.1}); {over} above 100 ms",
        pack.display(),
        0.5 * (times[24] + times[25]),
        times[0],
        times[49]
    );
    let mut g = c.benchmark_group("pipeline");
    g.sample_size(20).measurement_time(Duration::from_secs(8));
    g.bench_function("late_fusion_cycle", |b| {
        b.iter(|| p.process(&frames.input(SensorSet::ALL, SensorSet::EMPTY, None, budget)).expect("cycle"))
    });
    g.finish();
}

// Plots off: criterion's plotters backend needs a system font to label them,
// which a bare machine lacks (it panics after measuring); the figures are printed.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = bench
}

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
}
