//! Transport latency, publish to receive, between two processes: iceoryx2
//! zero copy against a Unix-domain-socket copying baseline, same run, same
//! peer process. `cargo bench -p ecofusion-benches --bench transport`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use ecofusion_benches::transport::{IceoryxPing, SIZES, socket_once};
use ecofusion_client::Transport;
use std::os::unix::net::UnixListener;
use std::process::{Command, Stdio};
use std::time::Duration;

fn human(n: usize) -> String {
    if n >= 1 << 20 { format!("{}MiB", n >> 20) } else { format!("{}KiB", n >> 10) }
}

fn transport(c: &mut Criterion) {
    let pid = std::process::id();
    let prefix = format!("efbench{pid}_");
    let root = std::env::temp_dir().join(format!("ecofusion-bench-{pid}"));
    std::fs::create_dir_all(&root).unwrap();
    let t = Transport::new(format!("bench{pid}")).with_prefix(&prefix).with_root(&root);
    let sock_path = root.join("baseline.sock");
    let listener = UnixListener::bind(&sock_path).unwrap();
    let ping = IceoryxPing::new(&t).unwrap();
    let mut peer = Command::new(env!("CARGO_BIN_EXE_ecofusion-bench-peer"));
    peer.arg(&sock_path).stdin(Stdio::null());
    for (k, v) in t.child_env() {
        peer.env(k, v);
    }
    let mut peer = peer.spawn().unwrap();
    let (mut sock, _) = listener.accept().unwrap();
    // The peer's subscriber must exist before the first ping.
    let warm = (0..200).find_map(|_| {
        std::thread::sleep(Duration::from_millis(10));
        ping.once(16).ok()
    });
    assert!(warm.is_some(), "bench peer never answered");

    let mut g = c.benchmark_group("transport");
    g.sample_size(30).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
    for &n in &SIZES {
        g.throughput(Throughput::Bytes(n as u64));
        g.bench_with_input(BenchmarkId::new("iceoryx2", human(n)), &n, |b, &n| {
            b.iter_custom(|iters| (0..iters).map(|_| ping.once(n).unwrap()).sum())
        });
        let frame: Vec<u8> = (0..n).map(|i| i as u8).collect();
        g.bench_with_input(BenchmarkId::new("unix_socket", human(n)), &n, |b, _| {
            b.iter_custom(|iters| (0..iters).map(|_| socket_once(&mut sock, &frame).unwrap()).sum())
        });
    }
    g.finish();
    ping.stop().unwrap();
    drop(sock);
    let _ = peer.wait();
    drop(ping);
    // Leave nothing in /dev/shm: the management file of the prefix goes too.
    if let Ok(d) = std::fs::read_dir("/dev/shm") {
        for e in d.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let _ = std::fs::remove_dir_all(&root);
}

// Plots off: criterion's plotters backend needs a system font to label them,
// which a bare machine lacks (it panics after measuring); the figures are printed.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = transport
}
criterion_main!(benches);
