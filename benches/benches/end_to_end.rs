//! End to end on a real system: four replay drivers at RADIATE rates
//! publishing through iceoryx2 shared memory, the `ecofusion` service, and a
//! consumer timing every detection frame (`ecofusion_benches::e2e`), for late
//! fusion and for EcoFusion (attention gate, λ_E = 0.01), over a fixed number
//! of cycles. Prints median, p99 and max of end-to-end (cycle start to
//! consumer) and capture-to-detection latency.
//!
//! `cargo bench -p ecofusion-benches --bench end_to_end`. Cycles per run:
//! `$ECOFUSION_BENCH_CYCLES` (default 100). The pack as for the other benches
//! (`$ECOFUSION_BENCH_PACK`, `models/pack`, `target/pack-smoke`). Timing is
//! not asserted here; `cargo xtask bench-check` applies the 100 ms limit to
//! every Table 2 baseline.
//!
//! Not a criterion loop: a cycle's latency is set by the 10 Hz service, not
//! by how often the bench asks, so the bench collects a fixed number of
//! cycles and reports their distribution.

use ecofusion_benches::baselines::table2;
use ecofusion_benches::e2e::{Binaries, LatencyRun, ensure_sequence, measure_latency};
use ecofusion_benches::{bench_pack, workspace_root};

fn main() {
    let Some(pack) = bench_pack() else {
        eprintln!(
            "end_to_end: no model pack (set ECOFUSION_BENCH_PACK, or build models/pack or target/pack-smoke); nothing measured"
        );
        return;
    };
    let cycles: u64 = std::env::var("ECOFUSION_BENCH_CYCLES").ok().and_then(|v| v.parse().ok()).unwrap_or(100);
    let bins = Binaries::build();
    let seq =
        ensure_sequence(&bins, &workspace_root().join("target/bench-data/city_s11_6s"), 6).expect("replay sequence");
    println!("end_to_end: pack {}, {cycles} cycles per run", pack.display());
    println!("| run | frames | misses | end to end p50 / p99 / max (ms) | capture to detection p50 / p99 / max (ms) |");
    println!("|---|---|---|---|---|");
    for b in table2().into_iter().filter(|b| b.label == "late" || b.label == "ecofusion-0.01") {
        let run =
            LatencyRun { label: b.label.clone(), service_args: b.service_args.clone(), warmup: 10, cycles, speed: 1.0 };
        let r = measure_latency(&bins, &pack, &seq, &run).expect("end-to-end run");
        let (e, c) = (r.end_to_end().expect("frames"), r.capture().expect("frames"));
        println!(
            "| {} | {} | {} | {:.1} / {:.1} / {:.1} | {:.1} / {:.1} / {:.1} |",
            r.label,
            r.frames.len(),
            r.deadline_misses(),
            e.median,
            e.p99,
            e.max,
            c.median,
            c.p99,
            c.max
        );
    }
}
