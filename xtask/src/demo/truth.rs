//! The running mAP of the demo: each published cycle matched to the frame
//! its detections were computed from, scored against RADIATE's camera-frame
//! ground truth with the service's own VOC mAP
//! ([`ecofusion_eval::map::voc_map`]). Ground truth is read as
//! `ecofusion eval` reads it ([`camera_ground_truth`]: a radar frame's
//! annotations projected into the right-camera frame RADIATE's sync pairs
//! with it; the simulator's sensor truth only adds `difficult`), so only
//! camera frames that pair with a radar frame have ground truth, as in
//! RADIATE: the demo scores the frames eval scores.
//!
//! Which camera frame a cycle is scored on: the right camera's frame when
//! the cycle used it (the detections are in its image); otherwise the
//! left camera's frame of the same instant (the ZED eyes share timestamps),
//! the right-camera frame nearest the lidar frame's time, or, for a cycle
//! that used only the radar, the right-camera frame RADIATE's
//! synchronisation pairs with that radar frame ([`Sequence::sync`], the
//! pairing eval scores radar frames on). A camera frame is scored once, on
//! the first cycle that reached it, as eval scores each frame once (a 4 Hz
//! radar frame stays fresh for two or three 10 Hz cycles).

use super::drive::Leg;
use super::stats::Cycle;
use crate::{Error, Result};
use ecofusion_eval::cache::camera_ground_truth;
use ecofusion_eval::map::{ImageDets, voc_map};
use ecofusion_radiate::Sequence;
use ecofusion_service::fuse::BoxDet;
use ecofusion_service::fuse::loss::GroundTruth;
use ecofusion_types::{SceneKind, Sensor};
use std::collections::{BTreeMap, HashMap, HashSet};

/// IoU threshold of the demo's mAP (as eval's tables).
pub const IOU_THRESHOLD: f64 = 0.5;

/// The ground truth of the drive's legs, indexed by frame time.
pub struct DriveTruth {
    legs: Vec<LegTruth>,
}

struct LegTruth {
    scene: SceneKind,
    seq: Sequence,
    /// Per sensor: recording time -> RADIATE frame index.
    by_time: [HashMap<u64, u32>; 4],
    /// Right-camera frame -> the radar frame RADIATE's sync pairs it with
    /// (the first in time), whose annotations are its ground truth.
    radar_of_camera: HashMap<u32, u32>,
}

/// Where a cycle's detections are scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameKey {
    /// Leg of the drive (index into the legs).
    pub leg: usize,
    /// RADIATE index of the right-camera frame.
    pub camera_index: u32,
}

impl DriveTruth {
    /// Opens every leg's sequence with the RADIATE reader.
    pub fn open(legs: &[Leg]) -> Result<Self> {
        let mut out = Vec::with_capacity(legs.len());
        for leg in legs {
            let seq = Sequence::open(&leg.dir)
                .map_err(|e| Error::Demo(format!("ground truth of {}: {e}", leg.dir.display())))?;
            let by_time =
                std::array::from_fn(|i| seq.frames(Sensor::ALL[i]).iter().map(|f| (f.timestamp_ns, f.index)).collect());
            let mut radar_of_camera = HashMap::new();
            for r in seq.frames(Sensor::Radar) {
                if let Some(c) = seq.sync(r.index).get(Sensor::CameraRight) {
                    radar_of_camera.entry(c.index).or_insert(r.index);
                }
            }
            out.push(LegTruth { scene: leg.scene, seq, by_time, radar_of_camera });
        }
        Ok(DriveTruth { legs: out })
    }

    /// The scene kind of leg `leg`.
    pub fn scene(&self, leg: usize) -> Option<SceneKind> {
        self.legs.get(leg).map(|l| l.scene)
    }

    /// The right-camera frame `c` is scored on (module docs), or `None` when
    /// it used no frame of this drive.
    pub fn locate(&self, c: &Cycle) -> Option<FrameKey> {
        for s in [Sensor::CameraRight, Sensor::CameraLeft, Sensor::Lidar, Sensor::Radar] {
            let t = c.source_time_ns[s.index()];
            if !c.used.contains(s) || t == 0 {
                continue;
            }
            // Legs whose recording has a frame of `s` at `t`; the cycle's own
            // scene first (two sequences may share timestamps).
            let mut hits =
                self.legs.iter().enumerate().filter_map(|(i, l)| l.by_time[s.index()].get(&t).map(|&k| (i, k)));
            let first = hits.next()?;
            let (leg, index) =
                std::iter::once(first).chain(hits).find(|&(i, _)| Some(self.legs[i].scene) == c.scene).unwrap_or(first);
            let l = &self.legs[leg];
            let camera_index = match s {
                Sensor::CameraRight => Some(index),
                Sensor::Radar => l.seq.sync(index).get(Sensor::CameraRight).map(|f| f.index),
                Sensor::CameraLeft | Sensor::Lidar => nearest(&l.seq, t),
            }?;
            return Some(FrameKey { leg, camera_index });
        }
        None
    }

    /// The ground truth of a right-camera frame, as eval reads it: that of
    /// the radar frame it pairs with; `None` for a camera frame between radar
    /// frames (RADIATE annotates radar frames only).
    pub fn ground_truth(&self, k: FrameKey) -> Option<Vec<GroundTruth>> {
        let leg = self.legs.get(k.leg)?;
        camera_ground_truth(&leg.seq, *leg.radar_of_camera.get(&k.camera_index)?)
    }
}

/// The right-camera frame nearest `t` (ties: the earlier, as RADIATE's sync).
fn nearest(seq: &Sequence, t: u64) -> Option<u32> {
    seq.frames(Sensor::CameraRight).iter().min_by_key(|f| f.timestamp_ns.abs_diff(t)).map(|f| f.index)
}

/// One scored frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Scored {
    /// The frame.
    pub key: FrameKey,
    /// Its leg's scene kind.
    pub scene: SceneKind,
    /// The cycle's fused boxes.
    pub detections: Vec<BoxDet>,
    /// The frame's ground truth.
    pub ground_truth: Vec<GroundTruth>,
}

/// Detections and ground truth accumulated over the drive.
#[derive(Debug, Clone, Default)]
pub struct RunningMap {
    frames: Vec<Scored>,
    seen: HashSet<FrameKey>,
    /// Cycles that used no frame of the drive (none fresh, or a frame time
    /// no leg has): not scored.
    pub unmatched: usize,
    /// Cycles on a frame already scored (a radar frame reused): not scored again.
    pub repeats: usize,
    /// Cycles on a camera frame without ground truth (one that pairs with no
    /// radar frame): not scored.
    pub no_truth: usize,
}

impl RunningMap {
    /// Scores cycle `c` (see the module docs for which frame).
    /// Takes the cycle's boxes (whether it is scored or not), so the cycle
    /// kept for the other figures does not carry them.
    pub fn push(&mut self, truth: &DriveTruth, c: &mut Cycle) {
        let detections = std::mem::take(&mut c.boxes);
        let Some(key) = truth.locate(c) else {
            self.unmatched += 1;
            return;
        };
        if self.seen.contains(&key) {
            self.repeats += 1;
            return;
        }
        let Some(ground_truth) = truth.ground_truth(key) else {
            self.no_truth += 1;
            return;
        };
        let scene = truth.scene(key.leg).unwrap_or(SceneKind::City);
        self.seen.insert(key);
        self.frames.push(Scored { key, scene, detections, ground_truth });
    }

    /// Adds an already matched frame (tests, and eval-style inputs).
    pub fn push_scored(&mut self, s: Scored) {
        if self.seen.insert(s.key) {
            self.frames.push(s);
        } else {
            self.repeats += 1;
        }
    }

    /// Frames scored of `scene` (`None`: all).
    pub fn count(&self, scene: Option<SceneKind>) -> usize {
        self.frames.iter().filter(|f| scene.is_none_or(|s| f.scene == s)).count()
    }

    /// VOC mAP@0.5 over the frames of `scene` (`None`: all), by the
    /// service's implementation; `None` without ground truth.
    pub fn map(&self, scene: Option<SceneKind>) -> Option<f64> {
        let images: Vec<ImageDets<'_>> = self
            .frames
            .iter()
            .filter(|f| scene.is_none_or(|s| f.scene == s))
            .map(|f| ImageDets { detections: &f.detections, ground_truth: &f.ground_truth })
            .collect();
        if images.is_empty() {
            return None;
        }
        voc_map(&images, IOU_THRESHOLD).map
    }

    /// mAP per scene kind scored so far.
    pub fn per_scene(&self) -> BTreeMap<SceneKind, Option<f64>> {
        let mut scenes: Vec<SceneKind> = self.frames.iter().map(|f| f.scene).collect();
        scenes.sort();
        scenes.dedup();
        scenes.into_iter().map(|s| (s, self.map(Some(s)))).collect()
    }

    /// Bootstrap standard error of [`RunningMap::map`] over the frames of
    /// `scene`: `reps` resamples of the frames with replacement (a fixed
    /// xorshift seed, so the figure is reproducible). `None` with fewer than
    /// two frames or no mAP.
    ///
    /// It measures how much the mAP of this many frames moves with which
    /// frames were drawn, which is what separates the demo's frames from
    /// eval's (see [`super::compare`]).
    pub fn bootstrap_se(&self, scene: Option<SceneKind>, reps: usize) -> Option<f64> {
        let fs: Vec<&Scored> = self.frames.iter().filter(|f| scene.is_none_or(|s| f.scene == s)).collect();
        if fs.len() < 2 || reps < 2 {
            return None;
        }
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut values = Vec::with_capacity(reps);
        for _ in 0..reps {
            let images: Vec<ImageDets<'_>> = (0..fs.len())
                .map(|_| {
                    let f = fs[(next() % fs.len() as u64) as usize];
                    ImageDets { detections: &f.detections, ground_truth: &f.ground_truth }
                })
                .collect();
            if let Some(m) = voc_map(&images, IOU_THRESHOLD).map {
                values.push(m);
            }
        }
        if values.len() < 2 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (values.len() - 1) as f64;
        Some(var.sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ecofusion_types::SensorSet;
    use std::path::PathBuf;

    /// A two-leg drive (1 s each) written by the release simulator, which
    /// `cargo xtask demo` builds; skipped without it.
    fn drive() -> Option<Vec<Leg>> {
        let ws = crate::Workspace::locate();
        let sim = ws.target().join("release").join("ecofusion-sim");
        if !sim.is_file() {
            eprintln!("skipped: no release ecofusion-sim (cargo build --release -p ecofusion-drivers)");
            return None;
        }
        let root = std::env::temp_dir().join(format!("xtask-truth-{}", std::process::id()));
        let mut legs = Vec::new();
        for (i, scene) in [SceneKind::Fog, SceneKind::City].into_iter().enumerate() {
            let dir: PathBuf = root.join(format!("{i:02}_{}", scene.name()));
            if !dir.join("meta.json").is_file() {
                let st = super::super::drive::sim_command(&sim, scene, 1.0, 7 + i as u64, &dir)
                    .stdout(std::process::Stdio::null())
                    .stderr(std::process::Stdio::null())
                    .status()
                    .unwrap();
                assert!(st.success());
            }
            legs.push(Leg { scene, dir, seconds: 1.0 });
        }
        Some(legs)
    }

    fn cycle(scene: SceneKind, used: &[Sensor], times: [u64; 4], boxes: Vec<BoxDet>) -> Cycle {
        Cycle {
            scene: Some(scene),
            used: used.iter().copied().collect::<SensorSet>(),
            source_time_ns: times,
            boxes,
            ..Default::default()
        }
    }

    #[test]
    fn cycles_find_their_frame_and_eval_ground_truth() {
        let Some(legs) = drive() else { return };
        let truth = DriveTruth::open(&legs).unwrap();
        let leg = 1;
        let seq = Sequence::open(&legs[leg].dir).unwrap();
        // A camera_right cycle: its own frame (one RADIATE's sync pairs with radar frame 3).
        let paired = seq.sync(seq.frames(Sensor::Radar)[2].index).get(Sensor::CameraRight).unwrap().index;
        let cam = seq.frame(Sensor::CameraRight, paired).unwrap();
        let mut t = [0u64; 4];
        t[Sensor::CameraRight.index()] = cam.timestamp_ns;
        let c = cycle(SceneKind::City, &[Sensor::CameraRight], t, Vec::new());
        assert_eq!(truth.locate(&c), Some(FrameKey { leg, camera_index: cam.index }));
        // Its ground truth is eval's for that radar frame.
        let gt = truth.ground_truth(FrameKey { leg, camera_index: cam.index }).unwrap();
        assert_eq!(Some(gt), camera_ground_truth(&seq, seq.frames(Sensor::Radar)[2].index));
        // A camera frame between radar frames has none (RADIATE annotates radar frames).
        let unpaired = seq
            .frames(Sensor::CameraRight)
            .iter()
            .find(|f| seq.frames(Sensor::Radar).iter().all(|r| seq.sync(r.index).get(Sensor::CameraRight) != Some(f)))
            .unwrap();
        assert_eq!(truth.ground_truth(FrameKey { leg, camera_index: unpaired.index }), None);
        // A radar-only cycle: the camera frame RADIATE's sync pairs with it (eval's frame).
        let radar = &seq.frames(Sensor::Radar)[2];
        let mut t = [0u64; 4];
        t[Sensor::Radar.index()] = radar.timestamp_ns;
        let c = cycle(SceneKind::City, &[Sensor::Radar], t, Vec::new());
        let want = seq.sync(radar.index).get(Sensor::CameraRight).unwrap().index;
        assert_eq!(truth.locate(&c), Some(FrameKey { leg, camera_index: want }));
        // The right camera wins over the radar when both were used.
        t[Sensor::CameraRight.index()] = cam.timestamp_ns;
        let c = cycle(SceneKind::City, &[Sensor::Radar, Sensor::CameraRight], t, Vec::new());
        assert_eq!(truth.locate(&c).unwrap().camera_index, cam.index);
        // A lidar cycle: the camera frame nearest its time.
        let lidar = &seq.frames(Sensor::Lidar)[3];
        let mut t = [0u64; 4];
        t[Sensor::Lidar.index()] = lidar.timestamp_ns;
        let c = cycle(SceneKind::City, &[Sensor::Lidar], t, Vec::new());
        let k = truth.locate(&c).unwrap();
        let f = seq.frame(Sensor::CameraRight, k.camera_index).unwrap();
        assert!(f.timestamp_ns.abs_diff(lidar.timestamp_ns) <= Sensor::CameraRight.period_ns() / 2);
        // No frame used, or a time no leg has: unmatched.
        assert_eq!(truth.locate(&cycle(SceneKind::City, &[], [0; 4], Vec::new())), None);
        let mut t = [0u64; 4];
        t[Sensor::CameraRight.index()] = 17;
        assert_eq!(truth.locate(&cycle(SceneKind::City, &[Sensor::CameraRight], t, Vec::new())), None);
        // A repeat of a frame is scored once.
        let mut m = RunningMap::default();
        let mut t = [0u64; 4];
        t[Sensor::Radar.index()] = radar.timestamp_ns;
        m.push(&truth, &mut cycle(SceneKind::City, &[Sensor::Radar], t, Vec::new()));
        m.push(&truth, &mut cycle(SceneKind::City, &[Sensor::Radar], t, Vec::new()));
        m.push(&truth, &mut cycle(SceneKind::City, &[], [0; 4], Vec::new()));
        assert_eq!((m.count(None), m.repeats, m.unmatched), (1, 1, 1));
        let _ = std::fs::remove_dir_all(legs[0].dir.parent().unwrap());
    }

    fn gt(b: [f64; 4], label: u32, difficult: bool) -> GroundTruth {
        GroundTruth { bbox: b, label, difficult }
    }
    fn det(b: [f64; 4], score: f64, label: u32) -> BoxDet {
        BoxDet { bbox: b, score, label }
    }

    #[test]
    fn running_map_is_the_eval_map_of_the_same_frames() {
        // Three frames over two scenes, with a difficult box, a duplicate
        // detection and a wrong class: the running mAP must be voc_map's.
        let frames = [
            (
                SceneKind::Fog,
                vec![det([0., 0., 10., 10.], 0.9, 1), det([1., 0., 10., 10.], 0.5, 1)],
                vec![gt([0., 0., 10., 10.], 1, false), gt([40., 0., 50., 10.], 1, true)],
            ),
            (SceneKind::Fog, vec![det([20., 20., 30., 30.], 0.7, 2)], vec![gt([20., 20., 30., 30.], 1, false)]),
            (
                SceneKind::City,
                vec![det([5., 5., 15., 15.], 0.6, 1), det([40., 0., 50., 10.], 0.8, 2)],
                vec![gt([5., 5., 15., 15.], 1, false), gt([40., 0., 50., 10.], 2, false)],
            ),
        ];
        let mut m = RunningMap::default();
        for (i, (scene, d, g)) in frames.iter().enumerate() {
            m.push_scored(Scored {
                key: FrameKey { leg: 0, camera_index: i as u32 + 1 },
                scene: *scene,
                detections: d.clone(),
                ground_truth: g.clone(),
            });
        }
        let all: Vec<ImageDets<'_>> =
            frames.iter().map(|(_, d, g)| ImageDets { detections: d, ground_truth: g }).collect();
        let want = voc_map(&all, 0.5).map;
        assert!(want.is_some_and(|w| w > 0.0 && w < 1.0), "{want:?}");
        assert_eq!(m.map(None), want);
        assert_eq!(m.map(Some(SceneKind::Fog)), voc_map(&all[..2], 0.5).map);
        assert_eq!(m.map(Some(SceneKind::City)), Some(1.0));
        assert_eq!(m.per_scene().len(), 2);
        assert_eq!(m.map(Some(SceneKind::Snow)), None);
        let se = m.bootstrap_se(None, 200).unwrap();
        assert!(se > 0.0 && se < 0.5, "{se}");
        assert_eq!(m.bootstrap_se(None, 200), Some(se), "not reproducible");
    }
}
