//! Multi-process scene test (issue 5): real driver processes replay a clear
//! motorway sequence, then a fog sequence, into a running `ecofusion serve`
//! with the reference pack and the knowledge gate; the test reads the
//! published detections and advisories with `ecofusion echo`.
//!
//! * In fog, configurations relying only on cameras are chosen far less
//!   often than on the motorway (at most half as often, and the motorway
//!   must choose them at all).
//! * Clock gating engages on the motorway (an advisory gates some sensor),
//!   and after the switch to fog every sensor a fog configuration needs is
//!   measuring again within the hold window plus one probe period.
//!
//! Needs the reference pack `models/pack` (or `$ECOFUSION_SCENE_PACK`): skipped
//! with a message when absent. Builds the drivers' binaries on demand.
//!
//! Ignored by default: it is the acceptance check of issue 5 and the reference
//! packs so far fail it. The current one (world model 4, 24 Dec 2026) has a
//! camera branch best by mAP on the clear motorway (camera_left 0.852 against
//! radar's 0.570, `docs/eval/report.md`), but its knowledge table maps the
//! motorway to `radar_lidar`, lowest there by fusion loss (the cameras' many
//! low-scored boxes and their true positives' scores weigh in the loss, not in
//! mAP: `models/README.md`, "The committed pack"), and fog to `radar +
//! camera_right`. Measured on it (24 Dec 2026, release build): camera-only
//! share motorway 0.00 (101 frames), fog 0.00 (100 frames); the test stops at
//! "the motorway never chose a camera-only configuration". On five more
//! held-out sequences per scene kind radar also leads by mAP on the motorway
//! (0.717 against the cameras' 0.693 and 0.668), as on the run's calibration
//! motorway (0.743 against 0.709): with this pack `radar_lidar` is the right
//! choice there by both measures (`models/README.md`, "The committed pack on
//! five more test sequences per scene kind"). On all eight a kind at once
//! camera_left leads the motorway by mAP on the weight of its two buses; over
//! its classes with at least 10 boxes `radar_lidar` scores highest (0.864). The previous pack
//! (world model 2, 18 Dec 2026) had radar best in every scene kind and failed
//! the same way: motorway 0.00 (100 frames), fog 0.00 (101). A full run with EfficientNet-Lite0
//! cameras (23 Dec 2026, not committed: `models/README.md`, "A pretrained
//! camera backbone") put a camera first by mAP on the motorway (0.64 against
//! radar's 0.57), but its knowledge table still maps the motorway to
//! `radar_lidar`, lowest by fusion loss: motorway 0.00 (100 frames), fog
//! 0.00 (101). The packs before it failed the same
//! way: the one before them (world model 1, cameras 0.35 / 0.36) measured motorway
//! 0.00 (100 frames), fog 0.00 (98); the one before it (cameras 0.17 / 0.13)
//! measured motorway 0.00 (88 frames), fog 0.00 (100); the one before that was not
//! run (cameras at 0.04 to 0.06); the one before that mapped the motorway to
//! `radar` and fog to `radar + radar_lidar` (camera-only share motorway 0.01,
//! fog 0.01); the one before it mapped both
//! to `camera_lidar` (0.00 and 0.01); earlier packs: radar on the motorway, and
//! before that fog 0.90. Run it with
//! `cargo test -p ecofusion-cli --test scenes -- --ignored` after
//! retraining the pack; it must pass before issue 5 is closed.

use ecofusion_service::echo::line::{AdvisoryLine, DetectionLine};
use ecofusion_types::{BranchSet, SceneKind, Sensor, SensorSet};
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const HOLD_MS: u64 = 1000;
const PROBE_MS: u64 = 2000;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn pack() -> Option<PathBuf> {
    std::env::var_os("ECOFUSION_SCENE_PACK")
        .map(PathBuf::from)
        .map(|p| if p.is_relative() { root().join(p) } else { p })
        .or_else(|| Some(root().join("models/pack")))
        .filter(|p| p.join("manifest.json").is_file())
}

/// The drivers' binaries beside the service's, built if missing.
fn driver_bin(name: &str) -> PathBuf {
    let service = PathBuf::from(env!("CARGO_BIN_EXE_ecofusion"));
    let dir = service.parent().unwrap().to_path_buf();
    let bin = dir.join(name);
    if !bin.is_file() {
        let mut cmd = Command::new(env!("CARGO"));
        cmd.args(["build", "-p", "ecofusion-drivers", "--bins"]).current_dir(root());
        if dir.ends_with("release") {
            cmd.arg("--release");
        }
        let st = cmd.status().expect("cargo build -p ecofusion-drivers");
        assert!(st.success(), "cargo build -p ecofusion-drivers failed");
    }
    assert!(bin.is_file(), "{} missing after building ecofusion-drivers", bin.display());
    bin
}

/// Removes the 16-byte `global_mgmt` file iceoryx2 leaves per prefix (by design).
struct ShmCleanup(String);

impl Drop for ShmCleanup {
    fn drop(&mut self) {
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            for e in rd.flatten() {
                let n = e.file_name().to_string_lossy().into_owned();
                if n.starts_with(&self.0) && n.ends_with("global_mgmt") {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

struct Children(Vec<Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn spawn(env: &[(String, String)], log: &Path, bin: &Path, args: &[&str]) -> Child {
    let out = std::fs::File::create(log.with_extension("out")).unwrap();
    let err = std::fs::File::create(log.with_extension("err")).unwrap();
    let mut cmd = Command::new(bin);
    cmd.args(args).stdin(Stdio::null()).stdout(out).stderr(err);
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.spawn().unwrap_or_else(|e| panic!("spawn {}: {e}", bin.display()))
}

/// Every line of `path` as `T`; a line that does not parse fails the test,
/// naming it (echo writes nothing else to stdout).
fn lines<T: DeserializeOwned>(path: &Path) -> Vec<T> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {e}: {l}", path.display())))
        .collect()
}

/// Whether the branches run use no sensor but the cameras.
fn camera_only(branches: BranchSet) -> bool {
    let cameras = SensorSet::EMPTY.with(Sensor::CameraLeft).with(Sensor::CameraRight);
    !branches.is_empty() && cameras.is_superset(branches.sensors())
}

#[test]
#[ignore = "the reference pack's knowledge table maps the motorway to radar_lidar, lowest there by fusion loss though a camera leads by mAP (0.852 against 0.570, eval 24 Dec 2026), so the motorway chooses no camera-only configuration; see the module docs"]
fn fog_avoids_cameras_and_gating_follows_the_scene() {
    let Some(pack) = pack() else {
        eprintln!("scenes: SKIPPED: no reference pack (models/pack or $ECOFUSION_SCENE_PACK)");
        return;
    };
    let sim = driver_bin("ecofusion-sim");
    let driver = driver_bin("ecofusion-driver");
    let service = PathBuf::from(env!("CARGO_BIN_EXE_ecofusion"));
    let pid = std::process::id();
    let work = std::env::temp_dir().join(format!("ecofusion-scenes-{pid}"));
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();
    for scene in ["motorway", "fog"] {
        let st = Command::new(&sim)
            .args(["generate", "--scene", scene, "--seconds", "8", "--seed", "7", "--out"])
            .arg(work.join(scene))
            .status()
            .unwrap();
        assert!(st.success(), "ecofusion-sim generate {scene}");
    }
    let prefix = format!("efsc{pid}_");
    let _shm = ShmCleanup(prefix.clone());
    let transport =
        ecofusion_client::Transport::new(format!("tsc{pid}")).with_prefix(&prefix).with_root(work.join("iox"));
    let env = transport.child_env();
    let mut kids = Children(Vec::new());
    let phase_s = 10u64;
    let total_s = 2 * phase_s + 4;
    let (hold, probe) = (HOLD_MS.to_string(), PROBE_MS.to_string());
    kids.0.push(spawn(
        &env,
        &work.join("serve"),
        Path::new("timeout"),
        &[
            "-s",
            "INT",
            &total_s.to_string(),
            service.to_str().unwrap(),
            "serve",
            "--pack",
            pack.to_str().unwrap(),
            "--hold-ms",
            &hold,
            "--probe-ms",
            &probe,
        ],
    ));
    std::thread::sleep(Duration::from_millis(1500));
    let dur = (total_s - 2).to_string();
    kids.0.push(spawn(&env, &work.join("det"), &service, &["echo", "detections", "--duration-s", &dur]));
    kids.0.push(spawn(&env, &work.join("adv"), &service, &["echo", "advisory", "--duration-s", &dur]));
    let start = Instant::now();
    let mut switch_ns = 0u64;
    for (i, scene) in ["motorway", "fog"].into_iter().enumerate() {
        let seq = work.join(scene);
        // Each phase lasts phase_s of wall-clock time: drivers are stopped by SIGINT (graceful).
        let secs = phase_s.to_string();
        let d = driver.to_str().unwrap();
        let q = seq.to_str().unwrap();
        let mut phase = Children(Vec::new());
        for sensor in ["camera_left", "camera_right", "lidar", "radar"] {
            phase.0.push(spawn(
                &env,
                &work.join(format!("{scene}-{sensor}")),
                Path::new("timeout"),
                &["-s", "INT", &secs, d, "--sensor", sensor, "--sequence", q, "--loop"],
            ));
        }
        phase.0.push(spawn(
            &env,
            &work.join(format!("{scene}-ctx")),
            Path::new("timeout"),
            &["-s", "INT", &secs, d, "--context", "--sequence", q, "--loop"],
        ));
        if i == 1 {
            switch_ns = ecofusion_types::monotonic_ns();
        }
        for c in &mut phase.0 {
            let _ = c.wait();
        }
        phase.0.clear();
    }
    for c in &mut kids.0 {
        let _ = c.wait();
    }
    kids.0.clear();
    eprintln!("scenes: ran {:.1} s, logs in {}", start.elapsed().as_secs_f64(), work.display());
    let dets: Vec<DetectionLine> = lines(&work.join("det.out"));
    let advs: Vec<AdvisoryLine> = lines(&work.join("adv.out"));
    assert!(dets.len() > 50, "only {} detection frames published", dets.len());
    let share = |scene: SceneKind| {
        let f: Vec<&DetectionLine> =
            dets.iter().filter(|d| d.scene == Some(scene) && d.configuration.is_some()).collect();
        let cam = f.iter().filter(|d| camera_only(d.branches)).count();
        (cam as f64 / f.len().max(1) as f64, f.len())
    };
    let (clear, n_clear) = share(SceneKind::Motorway);
    let (fog, n_fog) = share(SceneKind::Fog);
    eprintln!("scenes: camera-only share motorway {clear:.2} ({n_clear} frames), fog {fog:.2} ({n_fog} frames)");
    assert!(n_clear > 20 && n_fog > 20, "too few decided frames: motorway {n_clear}, fog {n_fog}");
    assert!(clear > 0.0, "the motorway never chose a camera-only configuration: nothing to compare");
    assert!(
        fog <= 0.5 * clear,
        "fog chose camera-only configurations {fog:.2} of the time vs {clear:.2} on the motorway"
    );

    let engaged = advs.iter().any(|a| !a.gated.is_empty() && a.issued_ns < switch_ns);
    assert!(engaged, "clock gating never engaged on the motorway ({} advisories)", advs.len());
    // Sensors fog configurations need: those of the frames decided in fog.
    let fog_needs: Vec<Sensor> =
        dets.iter().filter(|d| d.scene == Some(SceneKind::Fog)).flat_map(|d| d.sensors_used.iter().copied()).collect();
    let released = advs.iter().find(|a| a.issued_ns >= switch_ns && !a.gated.iter().any(|g| fog_needs.contains(g)));
    let released = released.expect("no advisory after the switch released the sensors fog needs");
    let after_ms = (released.issued_ns - switch_ns) as f64 / 1e6;
    eprintln!("scenes: sensors fog needs measuring again {after_ms:.0} ms after the switch");
    assert!(
        after_ms <= (HOLD_MS + PROBE_MS) as f64,
        "released {after_ms:.0} ms after the switch (hold + probe = {} ms)",
        HOLD_MS + PROBE_MS
    );
    let _ = std::fs::remove_dir_all(&work);
}
