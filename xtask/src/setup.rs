//! `cargo xtask setup [--python]`: the ONNX Runtime shared library and the
//! Python environment, each fetched only from the package registry (pip) and
//! skipped when already in place.

use crate::cmd::{self, say};
use crate::{Error, Result, Workspace, io_err};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The ONNX Runtime release the `ort` crate is built against (API 31).
pub const ORT_VERSION: &str = "1.31.1";
/// The library file inside the wheel and in the cache.
pub const ORT_LIB_NAME: &str = "libonnxruntime.so.1.31.1";
/// Where the library sits inside the wheel.
pub const ORT_WHEEL_MEMBER: &str = "onnxruntime/capi/libonnxruntime.so.1.31.1";
/// The stamp in the venv that records what was installed into it.
pub const VENV_STAMP: &str = ".xtask-installed";

const STEP_ORT: &str = "setup onnxruntime";
const STEP_PY: &str = "setup python";

/// Makes sure `target/onnxruntime/libonnxruntime.so.1.31.1` exists: downloads
/// the `onnxruntime==1.31.1` wheel with `pip download` (into
/// `target/onnxruntime/wheel/`) unless it is already there, and extracts the
/// library with Python's `zipfile`. Returns the library's path.
pub fn onnxruntime(ws: &Workspace) -> Result<PathBuf> {
    let lib = ws.ort_lib();
    if is_elf(&lib) {
        say(STEP_ORT, format_args!("{} present, skipped", ws.rel(&lib)));
        return Ok(lib);
    }
    let dir = lib.parent().unwrap_or(ws.target()).to_path_buf();
    let wheels = dir.join("wheel");
    fs::create_dir_all(&wheels).map_err(io_err(&wheels))?;
    let wheel = match find_wheel(&wheels)? {
        Some(w) => w,
        None => {
            cmd::run(
                STEP_ORT,
                Command::new(cmd::system_python())
                    .args(["-m", "pip", "download", "--no-deps", "--only-binary=:all:", "--dest"])
                    .arg(&wheels)
                    .arg(format!("onnxruntime=={ORT_VERSION}")),
            )?;
            find_wheel(&wheels)?.ok_or_else(|| Error::Missing {
                what: format!("the onnxruntime {ORT_VERSION} wheel"),
                path: wheels.clone(),
                hint: "pip download reported success but left no onnxruntime wheel there".into(),
            })?
        }
    };
    extract_member(STEP_ORT, &wheel, ORT_WHEEL_MEMBER, &lib)?;
    if !is_elf(&lib) {
        return Err(Error::Missing {
            what: format!("a shared library in {}", wheel.display()),
            path: lib,
            hint: format!("the wheel's {ORT_WHEEL_MEMBER} is not an ELF file; delete the wheel and rerun"),
        });
    }
    say(STEP_ORT, format_args!("extracted {}", ws.rel(&lib)));
    Ok(lib)
}

/// The `onnxruntime-1.31.1-*.whl` file in `dir`, if any.
fn find_wheel(dir: &Path) -> Result<Option<PathBuf>> {
    let prefix = format!("onnxruntime-{ORT_VERSION}-");
    let mut found: Vec<PathBuf> = fs::read_dir(dir)
        .map_err(io_err(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(&prefix) && n.ends_with(".whl"))
        })
        .collect();
    found.sort();
    Ok(found.pop())
}

/// Extracts one member of a zip file (a wheel) to `out`, through a temporary
/// file so a crash never leaves half a library behind.
pub fn extract_member(step: &str, zip: &Path, member: &str, out: &Path) -> Result<()> {
    if let Some(parent) = out.parent() {
        fs::create_dir_all(parent).map_err(io_err(parent))?;
    }
    let mut tmp = out.as_os_str().to_owned();
    tmp.push(".partial");
    let tmp = PathBuf::from(tmp);
    let script = "import sys, zipfile; open(sys.argv[3], 'wb').write(zipfile.ZipFile(sys.argv[1]).read(sys.argv[2]))";
    cmd::run(step, Command::new(cmd::system_python()).arg("-c").arg(script).arg(zip).arg(member).arg(&tmp))?;
    fs::rename(&tmp, out).map_err(io_err(out))
}

/// Whether `p` is a non-empty file starting with the ELF magic.
fn is_elf(p: &Path) -> bool {
    use std::io::Read;
    let mut magic = [0u8; 4];
    fs::File::open(p).and_then(|mut f| f.read_exact(&mut magic)).is_ok() && magic == *b"\x7fELF"
}

/// What the venv should hold: the requirements file and, when present, the
/// package's `pyproject.toml` (installed editable). The stamp stores this
/// text; a venv whose stamp matches is left alone.
fn wanted_stamp(ws: &Workspace) -> Result<(String, bool)> {
    let req = ws.root().join("models").join("requirements.txt");
    let reqs = fs::read_to_string(&req).map_err(io_err(&req))?;
    let pyproject = ws.root().join("models").join("pyproject.toml");
    let (proj, has_proj) = match fs::read_to_string(&pyproject) {
        Ok(s) => (s, true),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => (String::new(), false),
        Err(e) => return Err(Error::Io { path: pyproject, source: e }),
    };
    Ok((format!("# requirements.txt\n{reqs}\n# pyproject.toml\n{proj}\n"), has_proj))
}

/// Whether the venv already holds what `models/requirements.txt` and
/// `models/pyproject.toml` ask for (its stamp matches).
pub fn python_env_current(ws: &Workspace) -> Result<bool> {
    let (want, _) = wanted_stamp(ws)?;
    let have = fs::read_to_string(ws.venv().join(VENV_STAMP)).ok();
    Ok(ws.venv_python().is_file() && have.as_deref() == Some(want.as_str()))
}

/// Free disk an installer needs for `models/.venv`: torch's wheel pulls in
/// the CUDA runtime wheels (the registry's Linux build), about 6 GiB
/// installed, plus pip's unpacked downloads beside it.
pub const VENV_NEED_BYTES: u64 = 8 << 30;

/// Bytes an unprivileged writer may still use on the filesystem that holds
/// `path` (or its nearest existing ancestor).
///
/// ```
/// let free = xtask::setup::free_bytes(std::path::Path::new(".")).unwrap();
/// assert!(free > 0);
/// ```
pub fn free_bytes(path: &Path) -> Result<u64> {
    let mut p = path;
    while !p.exists() {
        p = p.parent().unwrap_or(Path::new("/"));
    }
    let c = std::ffi::CString::new(p.as_os_str().as_encoded_bytes())
        .map_err(|e| Error::Io { path: p.to_owned(), source: std::io::Error::other(e) })?;
    let mut st = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: `c` is a NUL-terminated path and `st` is written by statvfs on success.
    if unsafe { libc::statvfs(c.as_ptr(), st.as_mut_ptr()) } != 0 {
        return Err(Error::Io { path: p.to_owned(), source: std::io::Error::last_os_error() });
    }
    // SAFETY: statvfs returned 0, so it filled `st`.
    let st = unsafe { st.assume_init() };
    // The statvfs fields are u64 on this target but not on every libc target.
    #[allow(clippy::unnecessary_cast)]
    Ok(st.f_bavail as u64 * st.f_frsize as u64)
}

/// Bytes the files under `path` take, counted by their lengths without
/// following symbolic links; 0 when `path` does not exist. Entries that vanish
/// or cannot be read while it walks are left out: it sizes a build folder
/// that a concurrent build may be changing.
///
/// ```
/// let d = std::env::temp_dir().join(format!("xtask-doc-tree-{}", std::process::id()));
/// std::fs::create_dir_all(d.join("sub")).unwrap();
/// std::fs::write(d.join("sub/a"), [0u8; 3]).unwrap();
/// assert_eq!(xtask::setup::tree_bytes(&d), 3);
/// assert_eq!(xtask::setup::tree_bytes(&d.join("absent")), 0);
/// std::fs::remove_dir_all(&d).unwrap();
/// ```
pub fn tree_bytes(path: &Path) -> u64 {
    let mut total = 0u64;
    let mut stack = vec![path.to_owned()];
    while let Some(p) = stack.pop() {
        let Ok(meta) = fs::symlink_metadata(&p) else { continue };
        if meta.is_dir() {
            if let Ok(rd) = fs::read_dir(&p) {
                stack.extend(rd.filter_map(|e| e.ok()).map(|e| e.path()));
            }
        } else if meta.is_file() {
            total = total.saturating_add(meta.len());
        }
    }
    total
}

/// Refuses a step before it starts when `path`'s filesystem has under
/// `need` bytes free, so a full disk is named as such instead of failing
/// deep inside an installer.
pub fn ensure_free(step: &str, path: &Path, need: u64, hint: &str) -> Result<()> {
    let free = free_bytes(path)?;
    if free >= need {
        return Ok(());
    }
    let gib = |b: u64| b as f64 / f64::from(1u32 << 30);
    Err(Error::DiskSpace {
        step: step.into(),
        path: path.to_owned(),
        need_gib: gib(need),
        free_gib: gib(free),
        hint: hint.into(),
    })
}

/// Makes sure `models/.venv` exists and holds `models/requirements.txt`
/// (plus `pip install -e models/` once `models/pyproject.toml` exists).
/// Skipped when the stamp shows the same files were installed. Returns the
/// venv's interpreter.
pub fn python_env(ws: &Workspace) -> Result<PathBuf> {
    let py = ws.venv_python();
    let (want, has_proj) = wanted_stamp(ws)?;
    if python_env_current(ws)? {
        say(STEP_PY, format_args!("{} matches models/requirements.txt, skipped", ws.rel(&ws.venv())));
        return Ok(py);
    }
    let models = ws.root().join("models");
    ensure_free(
        STEP_PY,
        &models,
        VENV_NEED_BYTES,
        "torch and its CUDA runtime wheels install there; free space on that filesystem (old clones, \
         `target/`, `models/runs/`) and rerun",
    )?;
    if !py.is_file() {
        cmd::run(STEP_PY, Command::new(cmd::system_python()).args(["-m", "venv"]).arg(ws.venv()))?;
    }
    cmd::run(
        STEP_PY,
        Command::new(&py)
            .args(["-m", "pip", "install", "--disable-pip-version-check", "-r"])
            .arg(models.join("requirements.txt")),
    )?;
    if has_proj {
        cmd::run(
            STEP_PY,
            Command::new(&py)
                .args(["-m", "pip", "install", "--disable-pip-version-check", "--no-deps", "-e"])
                .arg(&models),
        )?;
    }
    let stamp = ws.venv().join(VENV_STAMP);
    fs::write(&stamp, want).map_err(io_err(&stamp))?;
    say(STEP_PY, format_args!("{} ready", ws.rel(&ws.venv())));
    Ok(py)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("xtask-setup-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn extracts_a_member_from_a_wheel() {
        let d = temp("zip");
        let zip = d.join("onnxruntime-1.31.1-cp311-none-any.whl");
        let script = "import sys, zipfile\nz = zipfile.ZipFile(sys.argv[1], 'w')\nz.writestr('onnxruntime/capi/libonnxruntime.so.1.31.1', b'\\x7fELF rest')\nz.close()\n";
        assert!(cmd::probe(Command::new(cmd::system_python()).arg("-c").arg(script).arg(&zip)));
        assert_eq!(find_wheel(&d).unwrap().as_deref(), Some(zip.as_path()));
        let out = d.join("lib").join(ORT_LIB_NAME);
        extract_member("unit", &zip, ORT_WHEEL_MEMBER, &out).unwrap();
        assert!(is_elf(&out));
        assert!(!d.join("lib").join(format!("{ORT_LIB_NAME}.partial")).exists());
        let e = extract_member("unit", &zip, "no/such/member", &d.join("x")).unwrap_err();
        assert!(matches!(e, Error::Failed { .. }), "{e}");
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn present_library_is_not_fetched_again() {
        let d = temp("present");
        let ws = Workspace::at(&d);
        fs::create_dir_all(ws.ort_lib().parent().unwrap()).unwrap();
        fs::write(ws.ort_lib(), b"\x7fELF...").unwrap();
        // No wheel folder, no network: succeeds only because it skips.
        assert_eq!(onnxruntime(&ws).unwrap(), ws.ort_lib());
        assert!(!ws.ort_lib().parent().unwrap().join("wheel").exists());
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn stamp_tracks_requirements_and_pyproject() {
        let d = temp("stamp");
        let ws = Workspace::at(&d);
        fs::create_dir_all(d.join("models/.venv/bin")).unwrap();
        fs::write(d.join("models/requirements.txt"), "numpy==2.4.6\n").unwrap();
        fs::write(ws.venv_python(), "").unwrap();
        assert!(!python_env_current(&ws).unwrap(), "no stamp yet");
        let (want, has_proj) = wanted_stamp(&ws).unwrap();
        assert!(!has_proj);
        fs::write(ws.venv().join(VENV_STAMP), &want).unwrap();
        assert!(python_env_current(&ws).unwrap());
        fs::write(d.join("models/pyproject.toml"), "[project]\nname = \"x\"\n").unwrap();
        assert!(!python_env_current(&ws).unwrap(), "a new pyproject must reinstall");
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_full_disk_is_named_before_the_step_starts() {
        let d = temp("disk");
        let free = free_bytes(&d).unwrap();
        assert!(free > 0);
        ensure_free("setup python", &d, 1, "free space").unwrap();
        let e = ensure_free("setup python", &d.join("not/yet"), free.saturating_mul(4).max(1 << 50), "free space")
            .unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::DiskSpace { .. }), "{msg}");
        assert!(msg.contains("setup python") && msg.contains("GiB are free") && msg.contains("free space"), "{msg}");
    }

    #[test]
    fn tree_bytes_counts_files_once_and_does_not_follow_links() {
        let d = temp("tree");
        fs::create_dir_all(d.join("a/b")).unwrap();
        fs::write(d.join("a/x"), [0u8; 10]).unwrap();
        fs::write(d.join("a/b/y"), [0u8; 32]).unwrap();
        // a link back to the top would loop, and one to a file would count it twice
        std::os::unix::fs::symlink(&d, d.join("a/b/up")).unwrap();
        std::os::unix::fs::symlink(d.join("a/x"), d.join("x-again")).unwrap();
        assert_eq!(tree_bytes(&d), 42);
        assert_eq!(tree_bytes(&d.join("a/x")), 10, "a file is its own tree");
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn missing_requirements_names_the_file() {
        let d = temp("noreq");
        let e = python_env_current(&Workspace::at(&d)).unwrap_err().to_string();
        assert!(e.contains("requirements.txt"), "{e}");
        fs::remove_dir_all(&d).unwrap();
    }
}
