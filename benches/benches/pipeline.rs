//! Pipeline latency per configuration, each stage and in total, in process
//! on synthetic frames of all four sensors (70 000 lidar points): every
//! Table 2 baseline (four single sensors, early fusion `camera_both +
//! camera_lidar`, late fusion), EcoFusion with the attention gate at λ_E =
//! 0.01 (full cycle: every stem, the gate, optimization, the chosen
//! branches), and the configurations EcoFusion picks most on the pack's test
//! split (`ecofusion_benches::baselines::most_chosen`).
//!
//! Stage times come from the pipeline's own `decision` event
//! (`ecofusion_benches::stages`): stems, gate, branches (with projection),
//! fusion, total. Optimization (candidates and φ*, twice per cycle as the
//! pipeline does: with and without gated sensors) is timed here, apart,
//! over 1 000 repetitions on the cycle's predicted losses.
//!
//! `cargo bench -p ecofusion-benches --bench pipeline`. Prints a table of
//! medians over 30 cycles (after 5 warm-up cycles) per configuration, then
//! criterion's estimate of the whole cycle. The pack: `$ECOFUSION_BENCH_PACK`,
//! `models/pack` or `target/pack-smoke`. ONNX Runtime: `ORT_DYLIB_PATH` or
//! the `cargo xtask setup` cache. Nothing here asserts a time.

use criterion::Criterion;
use ecofusion_benches::baselines::{Baseline, most_chosen, table2};
use ecofusion_benches::bench_pack;
use ecofusion_benches::stages::{CycleStages, StageRecorder};
use ecofusion_service::ecofusion::synthetic::SyntheticFrames;
use ecofusion_service::ecofusion::{EcoFusionConfig, EcoFusionPipeline};
use ecofusion_service::gate::GateKind;
use ecofusion_service::optimize::{OptimizeParams, Problem, decide};
use ecofusion_service::pack::ModelPack;
use ecofusion_service::pipeline::Pipeline;
use ecofusion_types::{BranchSet, SensorSet};
use std::path::Path;
use std::time::{Duration, Instant};
use tracing_subscriber::Layer;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

const WARMUP: usize = 5;
const CYCLES: usize = 30;

struct Row {
    label: String,
    pipeline: EcoFusionPipeline,
    budget: Duration,
}

fn build(pack: &Path, b: &Baseline, sets: &[BranchSet]) -> Option<Row> {
    let mut cfg = EcoFusionConfig::new(pack);
    let budget = match b.branches {
        Some(set) => {
            cfg.gate = GateKind::Fixed;
            cfg.fixed_configuration = Some(sets.iter().position(|&c| c == set)?);
            Duration::from_secs(10) // measure the whole cycle; the deadline is not in play
        }
        None => {
            cfg.gate = GateKind::Attention;
            cfg.optimize = OptimizeParams { gamma: 0.5, lambda_e: 0.01 };
            Duration::from_millis(100) // the gate's choice depends on the time left, as in service
        }
    };
    let pipeline = EcoFusionPipeline::new(cfg).expect("pipeline builds");
    Some(Row { label: b.label.clone(), pipeline, budget })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn optimize_us(p: &EcoFusionPipeline) -> f64 {
    let losses = p.last_losses().to_vec();
    let zeros = vec![0.0; losses.len()];
    let problem = Problem {
        losses: &losses,
        energy_j: p.energies(),
        latency_ms: &zeros,
        configurations: p.configurations(),
        gated: SensorSet::EMPTY,
        available: SensorSet::ALL,
        time_left_ms: 100.0,
    };
    let params = OptimizeParams::default();
    let t = Instant::now();
    for _ in 0..1000 {
        // One decision: φ* and the choice without gating (two solves), as a cycle makes it.
        std::hint::black_box(decide(std::hint::black_box(&problem), &params));
    }
    t.elapsed().as_secs_f64() * 1e6 / 1000.0
}

fn bench(c: &mut Criterion) {
    let Some(pack) = bench_pack() else {
        eprintln!(
            "pipeline: no model pack (set ECOFUSION_BENCH_PACK, or build models/pack or target/pack-smoke); nothing measured"
        );
        return;
    };
    let (rec, layer) = StageRecorder::new();
    let filter = tracing_subscriber::filter::Targets::new().with_target("ecofusion_service", tracing::Level::INFO);
    tracing_subscriber::registry().with(layer.with_filter(filter)).init();

    let manifest = ModelPack::load(&pack).expect("pack loads").manifest().clone();
    let sets = manifest.configuration_sets();
    let mut rows: Vec<Baseline> =
        table2().into_iter().filter(|b| b.label != "ecofusion-0" && b.label != "ecofusion-0.05").collect();
    let (picked, source) = most_chosen(&manifest, 3);
    for set in &picked {
        if !rows.iter().any(|r| r.branches == Some(*set)) {
            rows.push(Baseline { label: format!("picked {set}"), branches: Some(*set), service_args: Vec::new() });
        }
    }
    let frames = SyntheticFrames::new(1, 70_000);
    println!(
        "pipeline: pack {}; most-chosen configurations from the {source}: {}",
        pack.display(),
        picked.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")
    );
    println!("median of {CYCLES} cycles per row, ms (optimization in µs):");
    println!("| configuration | ran | stems | gate | optimize (µs) | branches | fuse | total | energy px2 (J) |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut g = c.benchmark_group("pipeline_cycle");
    g.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    for b in &rows {
        let Some(mut row) = build(&pack, b, &sets) else {
            println!("| {} | not in the pack's Φ | | | | | | | |", b.label);
            continue;
        };
        let budget = row.budget;
        for _ in 0..WARMUP {
            row.pipeline.process(&frames.input(SensorSet::ALL, SensorSet::EMPTY, None, budget)).expect("cycle");
        }
        rec.take();
        let mut energy = 0.0;
        let mut chosen = String::new();
        for _ in 0..CYCLES {
            let out =
                row.pipeline.process(&frames.input(SensorSet::ALL, SensorSet::EMPTY, None, budget)).expect("cycle");
            energy = out.energy_j;
            chosen = out.branches.to_string();
        }
        let opt = optimize_us(&row.pipeline);
        let cycles: Vec<CycleStages> = rec.take().into_iter().map(|(s, _)| s).collect();
        let m = |f: fn(&CycleStages) -> f64| median(cycles.iter().map(f).collect());
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} | {:.1} | {:.3} |",
            row.label,
            chosen,
            m(|s| s.stems),
            m(|s| s.gate),
            opt,
            m(|s| s.branches),
            m(|s| s.fuse),
            m(|s| s.total),
            energy
        );
        g.bench_function(row.label.as_str(), |bch| {
            bch.iter(|| {
                row.pipeline.process(&frames.input(SensorSet::ALL, SensorSet::EMPTY, None, budget)).expect("cycle")
            })
        });
        rec.take();
    }
    g.finish();
}

fn main() {
    // No plots: the plotters backend needs a system font this machine lacks.
    let mut c = Criterion::default().configure_from_args().without_plots();
    bench(&mut c);
    c.final_summary();
}
