//! Scratch folders for tests.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

/// How many scratch folders this process has made (part of each name, so two
/// tests of one binary never share a folder even under the same tag).
static MADE: AtomicU32 = AtomicU32::new(0);

/// A fresh, empty folder under the system's temporary directory, named
/// `ecofusion-{tag}-{pid}-{n}`.
///
/// Dropped while the thread is unwinding from a failed assertion, the folder
/// stays and its path goes to stderr, so what the test wrote can be read;
/// otherwise it is removed.
///
/// ```
/// use ecofusion_testkit::ScratchDir;
///
/// let dir = ScratchDir::new("doc");
/// std::fs::write(dir.join("frame.bin"), [1u8, 2, 3]).unwrap();
/// assert_eq!(std::fs::read(dir.join("frame.bin")).unwrap(), [1, 2, 3]);
/// let path = dir.path().to_path_buf();
/// drop(dir);
/// assert!(!path.exists());
/// ```
#[derive(Debug)]
pub struct ScratchDir {
    path: PathBuf,
}

impl ScratchDir {
    /// Creates the folder (a leftover of the same name is removed first).
    ///
    /// # Panics
    /// When the folder cannot be created: a test cannot go on without it.
    pub fn new(tag: &str) -> Self {
        let n = MADE.fetch_add(1, Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("ecofusion-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).unwrap_or_else(|e| panic!("create {}: {e}", path.display()));
        Self { path }
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A path inside the folder.
    pub fn join(&self, rel: impl AsRef<Path>) -> PathBuf {
        self.path.join(rel)
    }
}

impl AsRef<Path> for ScratchDir {
    fn as_ref(&self) -> &Path {
        &self.path
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept for the failed test: {}", self.path.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_folders_of_one_tag_are_distinct() {
        let (a, b) = (ScratchDir::new("same"), ScratchDir::new("same"));
        assert_ne!(a.path(), b.path());
        assert!(a.path().is_dir() && b.path().is_dir());
    }

    #[test]
    fn a_failed_test_keeps_its_folder() {
        let kept = std::thread::spawn(|| {
            let dir = ScratchDir::new("failed");
            let path = dir.path().to_path_buf();
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
                let _dir = dir;
                panic!("the test fails");
            }))
            .unwrap_err();
            path
        })
        .join()
        .unwrap();
        assert!(kept.is_dir(), "{} was removed", kept.display());
        std::fs::remove_dir_all(&kept).unwrap();
    }
}
