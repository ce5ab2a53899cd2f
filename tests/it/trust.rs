//! The shared-memory trust boundary (docs/trust.md): a running system's
//! files in `/dev/shm` and under its iceoryx2 root are its user's alone, the
//! iceoryx2 management segment included; a management segment that another
//! user owns is refused; `ECOFUSION_IOX_ACCESS=iceoryx2` leaves iceoryx2's
//! own modes (the documented way to share on purpose).

use ecofusion_client::{ClientError, SegmentAccess};
use ecofusion_tests::{System, binary, fixture_sequence, wait_for};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Every file and folder under `dir`, with its mode.
fn tree(dir: &Path, out: &mut Vec<(PathBuf, u32, bool)>) {
    let Ok(rd) = std::fs::read_dir(dir) else { return };
    for e in rd.flatten() {
        let p = e.path();
        let Ok(m) = std::fs::symlink_metadata(&p) else { continue };
        out.push((p.clone(), m.mode() & 0o7777, m.is_dir()));
        if m.is_dir() {
            tree(&p, out);
        }
    }
}

fn shm_modes(sys: &System) -> Vec<(String, u32)> {
    sys.shm_entries()
        .into_iter()
        .filter_map(|n| std::fs::metadata(format!("/dev/shm/{n}")).ok().map(|m| (n, m.mode() & 0o7777)))
        .collect()
}

#[test]
fn a_running_system_is_owner_only() {
    let mut sys = System::new("trust");
    let service = binary("ecofusion-tests", "ecofusion-test-service");
    let driver = binary("ecofusion-drivers", "ecofusion-driver");
    let ecofusion = binary("ecofusion-cli", "ecofusion");
    let seq = fixture_sequence(env!("CARGO_TARGET_TMPDIR"));
    sys.spawn("service", &service, &["--want", "all"]);
    sys.spawn("radar", &driver, &["--sensor", "radar", "--sequence", seq.to_str().unwrap(), "--loop"]);
    sys.spawn("context", &driver, &["--context", "--sequence", seq.to_str().unwrap()]);
    sys.spawn("consumer", &ecofusion, &["echo", "detections"]);
    let up = wait_for(Duration::from_secs(20), || (sys.output("consumer").lines().count() >= 3).then_some(()));
    assert!(up.is_some(), "no detections reached the consumer\n{}", sys.logs());

    let shm = shm_modes(&sys);
    assert!(shm.iter().any(|(n, _)| n.ends_with(".global_mgmt")), "no management segment among {shm:?}");
    assert!(shm.iter().any(|(n, _)| n.ends_with(".data")), "no data segment among {shm:?}");
    let open: Vec<_> = shm.iter().filter(|(_, m)| m & 0o077 != 0).collect();
    assert!(open.is_empty(), "segments other users can open: {open:?}");
    let mut files = Vec::new();
    tree(&sys.root, &mut files);
    let iox: Vec<_> = files
        .iter()
        .filter(|(p, _, _)| !p.extension().is_some_and(|x| x == "out" || x == "err"))
        .filter(|(p, _, _)| p != &sys.root.join("logs"))
        .collect();
    assert!(!iox.is_empty());
    // Files: nobody else reads or writes them. Folders: nobody else may enter or
    // write; the group may list them (iceoryx2's 0750).
    let loose: Vec<_> = iox.iter().filter(|(_, m, dir)| if *dir { m & 0o027 != 0 } else { m & 0o077 != 0 }).collect();
    assert!(loose.is_empty(), "files under the iceoryx2 root other users can open: {loose:?}");
    for (n, m) in &shm {
        ecofusion_tests::note(&format!("{m:04o} /dev/shm/{n}"));
    }
    sys.finish();
}

#[test]
fn a_foreign_management_segment_is_refused_and_sharing_is_explicit() {
    let sys = System::new("trustown");
    // iceoryx2's own modes when asked for: the management segment stays 0666.
    let shared = sys.transport.clone().with_access(SegmentAccess::Iceoryx2);
    drop(shared.node("shared").unwrap());
    let mgmt = wait_for(Duration::from_secs(2), || {
        sys.shm_entries()
            .into_iter()
            .find(|n| n.ends_with(".global_mgmt"))
            .map(|n| PathBuf::from(format!("/dev/shm/{n}")))
    })
    .expect("management segment");
    assert_eq!(std::fs::metadata(&mgmt).unwrap().mode() & 0o777, 0o666);
    // The default tightens it.
    drop(sys.transport.node("owner").unwrap());
    assert_eq!(std::fs::metadata(&mgmt).unwrap().mode() & 0o777, 0o600);
    // Owned by someone else (only root can arrange that here): refused, typed.
    // SAFETY: geteuid has no preconditions.
    if unsafe { geteuid() } == 0 {
        std::os::unix::fs::chown(&mgmt, Some(65534), None).unwrap();
        std::fs::set_permissions(&mgmt, std::fs::Permissions::from_mode(0o666)).unwrap();
        match sys.transport.node("victim") {
            Err(ClientError::Segment { path, why }) => {
                assert_eq!(path, mgmt);
                assert!(why.contains("uid 65534"), "{why}");
            }
            other => panic!("a foreign management segment was accepted: {other:?}"),
        }
        std::os::unix::fs::chown(&mgmt, Some(0), None).unwrap();
    }
    sys.finish();
}

unsafe extern "C" {
    fn geteuid() -> u32;
}
