//! `--execution-provider cuda|tensorrt` on a host whose ONNX Runtime cannot
//! load them: the binary falls back to CPU, says so in the log, and works.

use ecofusion_testkit::{ScratchDir, copy_tree};
use std::path::PathBuf;
use std::process::Command;

fn tiny_pack_copy(tag: &str) -> ScratchDir {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../service/tests/fixtures/tiny-pack");
    let dir = ScratchDir::new(&format!("provider-{tag}"));
    copy_tree(&src, dir.path());
    dir
}

#[test]
fn gpu_providers_fall_back_to_cpu_with_a_log_line() {
    for ep in ["cuda", "tensorrt"] {
        let dir = tiny_pack_copy(ep);
        let out = Command::new(env!("CARGO_BIN_EXE_ecofusion"))
            .args(["profile", "--runs", "2", "--warmup", "0", "--execution-provider", ep, "--pack"])
            .arg(dir.path())
            .env("RUST_LOG", "info,ort=warn")
            .env("NO_COLOR", "1")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{ep}: profile failed:\n{err}");
        let fell_back = err.contains("falling back to CPU") || err.contains("did not register; falling back to CPU");
        let used_gpu = err.contains(&format!("effective={ep}"));
        assert!(fell_back || used_gpu, "{ep}: neither a fallback line nor the provider in use:\n{err}");
        if fell_back {
            assert!(err.contains("effective=cpu"), "{ep}: fallback logged but the runtime does not say cpu:\n{err}");
        }
        assert!(dir.join("energy-host.json").is_file());
    }
}
