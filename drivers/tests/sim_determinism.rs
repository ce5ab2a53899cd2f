//! Same seed, same bytes: whatever the thread count.

use ecofusion_drivers::sim::{SimConfig, generate};
use ecofusion_testkit::ScratchDir;
use ecofusion_types::SceneKind;
use std::path::Path;

#[test]
fn same_seed_same_bytes_any_thread_count() {
    let tmp = ScratchDir::new("determinism");
    let mut cfg = SimConfig::new(SceneKind::Night, 0.5, 11);
    cfg.threads = 1;
    let a = generate(&cfg, &tmp.path().join("a")).unwrap();
    cfg.threads = 2;
    generate(&cfg, &tmp.path().join("b")).unwrap();
    assert_eq!(a.frames, [8, 8, 5, 2]);
    let (ta, tb) = (read_tree(&tmp.path().join("a")), read_tree(&tmp.path().join("b")));
    assert_eq!(ta.len(), 8 + 8 + 5 + 2 + 4 + 2 + 1, "frames, timestamp files, annotations, meta");
    for ((na, ba), (nb, bb)) in ta.iter().zip(&tb) {
        assert_eq!(na, nb);
        assert!(ba == bb, "{na} differs between 1 and 2 threads");
    }
    // Another seed gives another world.
    let mut other = cfg.clone();
    other.seed = 12;
    other.seconds = 0.25;
    other.sensors = vec![ecofusion_types::Sensor::Radar];
    generate(&other, &tmp.path().join("c")).unwrap();
    let tc = read_tree(&tmp.path().join("c"));
    let radar = |t: &[(String, Vec<u8>)]| {
        t.iter().find(|(n, _)| n.ends_with("Navtech_Cartesian/000001.png")).unwrap().1.clone()
    };
    assert_ne!(radar(&ta), radar(&tc));
}

/// Every file under a folder with its bytes, sorted by relative path.
fn read_tree(root: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = Vec::new();
    walk(root, root, &mut out);
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}
