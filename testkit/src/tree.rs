//! Folder trees for tests: a fixture copied where a test may change it.

use std::path::Path;

/// Copies the folder `from` and everything under it to `to` (created, with
/// its parents, if missing; files already there are overwritten).
///
/// # Panics
/// When a file cannot be read or written: a test cannot go on without its
/// copy.
///
/// ```
/// use ecofusion_testkit::{ScratchDir, copy_tree};
///
/// let src = ScratchDir::new("doc-tree-src");
/// std::fs::create_dir_all(src.join("fog_6_0/Navtech_Cartesian")).unwrap();
/// std::fs::write(src.join("fog_6_0/meta.json"), "{}").unwrap();
/// let dst = ScratchDir::new("doc-tree-dst");
/// copy_tree(src.path(), &dst.join("copy"));
/// assert_eq!(std::fs::read_to_string(dst.join("copy/fog_6_0/meta.json")).unwrap(), "{}");
/// assert!(dst.join("copy/fog_6_0/Navtech_Cartesian").is_dir());
/// ```
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap_or_else(|e| panic!("create {}: {e}", to.display()));
    let entries = std::fs::read_dir(from).unwrap_or_else(|e| panic!("read {}: {e}", from.display()));
    for e in entries {
        let e = e.unwrap_or_else(|err| panic!("read {}: {err}", from.display()));
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if e.file_type().is_ok_and(|t| t.is_dir()) {
            copy_tree(&src, &dst);
        } else {
            std::fs::copy(&src, &dst)
                .unwrap_or_else(|err| panic!("copy {} to {}: {err}", src.display(), dst.display()));
        }
    }
}
