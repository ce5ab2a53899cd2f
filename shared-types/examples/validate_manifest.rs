//! `cargo run -p ecofusion-types --example validate_manifest -- PATH`: parses a
//! `manifest.json` into [`ecofusion_types::manifest::Manifest`] and runs
//! `Manifest::validate`. The Python pack writer's tests use it to prove every
//! manifest it writes is one the service accepts.

use ecofusion_types::manifest::Manifest;
use std::process::ExitCode;

fn main() -> ExitCode {
    let Some(path) = std::env::args().nth(1) else {
        eprintln!("usage: validate_manifest PATH/manifest.json");
        return ExitCode::from(2);
    };
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("{path}: {e}");
            return ExitCode::from(2);
        }
    };
    let manifest: Manifest = match serde_json::from_str(&text) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("{path}:{}:{}: {e}", e.line(), e.column());
            return ExitCode::FAILURE;
        }
    };
    if let Err(e) = manifest.validate() {
        eprintln!("{path}: {e}");
        return ExitCode::FAILURE;
    }
    println!(
        "{path}: valid ({} stems, {} branches, {} configurations)",
        manifest.stems.len(),
        manifest.branches.len(),
        manifest.configurations.len()
    );
    ExitCode::SUCCESS
}
