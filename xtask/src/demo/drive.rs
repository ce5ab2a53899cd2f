//! The demo drive: one short simulated sequence per scene kind, written by
//! `ecofusion-sim` in RADIATE layout under `target/demo/drive/`, regenerated
//! only when the simulator binary or its arguments change.

use crate::cmd;
use crate::{Error, Result, Workspace, io_err};
use ecofusion_types::SceneKind;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The stamp in each sequence folder recording what generated it.
pub const STAMP: &str = ".xtask-demo-stamp";

/// One leg of the drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Leg {
    /// Its scene kind.
    pub scene: SceneKind,
    /// The RADIATE-layout sequence folder.
    pub dir: PathBuf,
    /// Its length in seconds.
    pub seconds: f64,
}

/// Identity of a file's contents (for cache keys; not cryptographic).
pub fn file_fingerprint(path: &Path) -> Result<u64> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let mut h = std::hash::DefaultHasher::new();
    bytes.hash(&mut h);
    Ok(h.finish())
}

/// The simulator command that writes `scene`'s sequence into `dir`
/// (`ecofusion-sim generate`, held-out `test` set as RADIATE files it).
///
/// ```
/// use ecofusion_types::SceneKind;
/// let c = xtask::demo::drive::sim_command("ecofusion-sim".as_ref(), SceneKind::Fog, 4.0, 3, "d/01_fog".as_ref());
/// assert_eq!(xtask::cmd::display(&c), "ecofusion-sim generate --scene fog --seconds 4 --seed 3 --set test --out d/01_fog");
/// ```
pub fn sim_command(sim: &Path, scene: SceneKind, seconds: f64, seed: u64, dir: &Path) -> Command {
    let mut c = Command::new(sim);
    c.args(["generate", "--scene", scene.name(), "--seconds", &format!("{seconds}"), "--seed", &seed.to_string()]);
    c.args(["--set", "test", "--out"]).arg(dir);
    c
}

/// Makes sure every leg's sequence exists, generating the missing or stale
/// ones. Legs are named `NN_<scene>` in drive order.
pub fn ensure(ws: &Workspace, sim: &Path, scenes: &[SceneKind], seconds: f64, seed: u64) -> Result<Vec<Leg>> {
    let root = ws.target().join("demo").join("drive");
    std::fs::create_dir_all(&root).map_err(io_err(&root))?;
    let sim_id = file_fingerprint(sim)?;
    let mut legs = Vec::with_capacity(scenes.len());
    for (i, &scene) in scenes.iter().enumerate() {
        let dir = root.join(format!("{i:02}_{}", scene.name()));
        let cmd = sim_command(sim, scene, seconds, seed + i as u64, &dir);
        let want = format!(
            "{}\nsimulator {sim_id:016x}\n",
            cmd::display(&cmd).replace(&*sim.to_string_lossy(), "ecofusion-sim")
        );
        let stamp = dir.join(STAMP);
        if std::fs::read_to_string(&stamp).ok().as_deref() == Some(want.as_str()) {
            cmd::say("demo", format_args!("{} cached", ws.rel(&dir)));
        } else {
            if dir.exists() {
                std::fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
            }
            let mut cmd = cmd;
            cmd::run("demo drive", &mut cmd)?;
            if !dir.join("meta.json").is_file() {
                return Err(Error::Missing {
                    what: format!("the simulated {scene} sequence's meta.json"),
                    path: dir.join("meta.json"),
                    hint: "ecofusion-sim exited 0 but did not write a RADIATE-layout sequence".into(),
                });
            }
            std::fs::write(&stamp, want).map_err(io_err(&stamp))?;
        }
        legs.push(Leg { scene, dir, seconds });
    }
    Ok(legs)
}
