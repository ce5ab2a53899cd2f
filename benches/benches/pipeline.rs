//! Pipeline latency per configuration, each stage and in total, in process
//! on synthetic frames of all four sensors (70 000 lidar points): every
//! Table 2 baseline (four single sensors, early fusion `camera_both +
//! camera_lidar`, late fusion), EcoFusion with the attention gate at λ_E =
//! 0.01 (full cycle: every stem, the gate, optimization, the chosen
//! branches), and the configurations EcoFusion picks most on the pack's test
//! split (`ecofusion_benches::baselines::most_chosen`).
//!
//! Stage times come from each cycle's own `CycleTrace` (the spans the
//! pipeline times, `ecofusion_service::pipeline::trace`): stems, gate, the
//! decision (candidates and φ*, with and without gated sensors, in µs),
//! branches (with projection), fusion, total.
//!
//! `cargo bench -p ecofusion-benches --bench pipeline`. Prints a table of
//! medians over 30 cycles (after 5 warm-up cycles) per configuration, then
//! criterion's estimate of the whole cycle. The pack: `$ECOFUSION_BENCH_PACK`,
//! `models/pack` or `target/pack-smoke`. ONNX Runtime: `ORT_DYLIB_PATH` or
//! the `cargo xtask setup` cache. Nothing here asserts a time.

use criterion::Criterion;
use ecofusion_benches::baselines::{Baseline, most_chosen, table2};
use ecofusion_benches::bench_pack;
use ecofusion_service::ecofusion::synthetic::SyntheticFrames;
use ecofusion_service::ecofusion::{EcoFusionConfig, EcoFusionPipeline};
use ecofusion_service::gate::GateKind;
use ecofusion_service::optimize::OptimizeParams;
use ecofusion_service::pack::ModelPack;
use ecofusion_service::pipeline::{CycleTrace, Pipeline, Stage};
use ecofusion_types::{BranchSet, SensorSet};
use std::path::Path;
use std::time::Duration;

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

fn bench(c: &mut Criterion) {
    let Some(pack) = bench_pack() else {
        eprintln!(
            "pipeline: no model pack (set ECOFUSION_BENCH_PACK, or build models/pack or target/pack-smoke); nothing measured"
        );
        return;
    };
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
    println!("median of {CYCLES} cycles per row, ms (the decision in µs):");
    println!("| configuration | ran | stems | gate | decide (µs) | branches | fuse | total | energy px2 (J) |");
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
        let mut energy = 0.0;
        let mut chosen = String::new();
        let mut traces: Vec<CycleTrace> = Vec::with_capacity(CYCLES);
        for _ in 0..CYCLES {
            let out =
                row.pipeline.process(&frames.input(SensorSet::ALL, SensorSet::EMPTY, None, budget)).expect("cycle");
            energy = out.energy_j;
            chosen = out.branches.to_string();
            traces.push(out.trace);
        }
        let m = |which: fn(&Stage) -> bool| median(traces.iter().map(|t| t.ms(which)).collect());
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} | {:.1} | {:.3} |",
            row.label,
            chosen,
            m(|s| matches!(s, Stage::Stem(..))),
            m(|s| *s == Stage::Gate),
            1e3 * m(|s| *s == Stage::Decide),
            m(|s| matches!(s, Stage::Branch(_))),
            m(|s| *s == Stage::Fuse),
            median(traces.iter().map(|t| t.total_ms).collect()),
            energy
        );
        g.bench_function(row.label.as_str(), |bch| {
            bch.iter(|| {
                row.pipeline.process(&frames.input(SensorSet::ALL, SensorSet::EMPTY, None, budget)).expect("cycle")
            })
        });
    }
    g.finish();
}

fn main() {
    // No plots: the plotters backend needs a system font this machine lacks.
    let mut c = Criterion::default().configure_from_args().without_plots();
    bench(&mut c);
    c.final_summary();
}
