"""dataset.py: samples per radar frame, targets per branch frame, and the cache.

The first tests replace the reader by an in-memory sequence with the reader's
API, to pin dataset.py's own rules; the last ones run on files through the
project's reader: the hand-made RADIATE fixture in radiate/testdata, and two
short simulated sequences when an ecofusion-sim binary is built (skipped
otherwise).
"""

import doctest
import json
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ecofusion_models import dataset as ds
from ecofusion_models import geometry as g
from ecofusion_models import groundtruth as gt
from ecofusion_models import preprocess as pp
from ecofusion_models import raster


@dataclass
class Frame:
    index: int
    timestamp_ns: int


class FakeSequence:
    """Two radar frames, cameras and lidar; camera truth only for right frame 2 unless disabled."""

    def __init__(self, name="fog_1_0", with_truth=True, with_lidar=True, seed=0):
        rng = np.random.default_rng(seed)
        self.meta = SimpleNamespace(name=name, scene=name.split("_")[0], set="train_good_and_bad_weather")
        self._frames = {
            "radar": [Frame(1, 1000), Frame(2, 1250)],
            "camera_left": [Frame(i, 1000 + 66 * i) for i in range(1, 6)],
            "camera_right": [Frame(i, 1000 + 66 * i) for i in range(1, 6)],
            "lidar": [Frame(i, 1000 + 100 * i) for i in range(1, 4)] if with_lidar else [],
        }
        self.data = {}
        for s, fs in self._frames.items():
            for f in fs:
                if s.startswith("camera"):
                    self.data[(s, f.index)] = rng.integers(0, 256, (376, 672, 3), dtype=np.uint8)
                elif s == "radar":
                    self.data[(s, f.index)] = rng.integers(0, 256, (1152, 1152), dtype=np.uint8)
                else:
                    p = rng.uniform([-40, 0, -2, 0, 0], [40, 60, 1, 255, 31], (2000, 5)).astype(np.float32)
                    self.data[(s, f.index)] = p
        cx, cy = g.radar_m_to_px((0.0, 20.0))
        car = {"id": 1, "class_name": "car", "position": [cx - 5, cy - 13, 10.4, 26.0], "rotation_deg": 30.0, "difficult": False}
        ped = {"id": 2, "class_name": "pedestrian", "position": [600.0, 500.0, 3.0, 3.0], "rotation_deg": 0.0, "difficult": True}
        edge = {"id": 3, "class_name": "bus", "position": [1140.0, 10.0, 40.0, 20.0], "rotation_deg": 0.0, "difficult": False}
        behind = {"id": 4, "class_name": "van", "position": [570.0, 700.0, 11.0, 30.0], "rotation_deg": 0.0, "difficult": False}
        self.objects = {1: [car, ped, edge, behind], 2: [car]}
        self.with_truth = with_truth
        self.truth = {("camera_right", 5): [{"id": 7, "class_name": "truck", "bbox": [10.0, 20.0, 110.0, 90.0], "visible_fraction": 1.0}]} if with_truth else {}

    def frames(self, sensor):
        return self._frames[sensor]

    def load(self, frame):
        for (s, i), v in self.data.items():
            if i == frame.index and any(f is frame for f in self._frames[s]):
                return v
        raise KeyError(frame)

    def radar_objects(self, radar_index):
        return [dict(o) for o in self.objects[radar_index]]

    def annotated_objects(self, radar_index):
        return [{"id": o["id"], "class_name": o["class_name"], "position": o["position"], "rotation": o["rotation_deg"]} for o in self.objects[radar_index]]

    def has_sensor_truth(self):
        return self.with_truth

    def sensor_truth(self, sensor, index):
        return self.truth.get((sensor, index))

    def sync(self, radar_index):
        t = next(f.timestamp_ns for f in self._frames["radar"] if f.index == radar_index)
        out = {}
        for s, fs in self._frames.items():
            off = 0 if s == "radar" else 250
            out[s] = min(fs, key=lambda f: abs(f.timestamp_ns - (t - off))) if fs else None
        return out


@pytest.fixture
def fake(monkeypatch):
    seqs = {}

    def open_sequence(path):
        return seqs[str(path)]

    monkeypatch.setattr(ds, "open_sequence", open_sequence)
    return seqs


def test_doctests():
    res = doctest.testmod(ds)
    assert res.attempted > 0 and res.failed == 0


def test_sample_images_and_sync():
    seq = FakeSequence()
    s = ds.load_sample(seq, 2)
    assert (s.sequence, s.scene, s.radar_index) == ("fog_1_0", "fog", 2)
    shapes = {k: v.shape for k, v in s.images.items()}
    assert shapes == {
        "camera_left": (376, 672, 3),
        "camera_right": (376, 672, 3),
        "radar": (1152, 1152, 1),
        "lidar_bev": (1152, 1152, 1),
        "lidar_forward": (376, 672, 1),
    }
    assert all(v.dtype == np.uint8 for v in s.images.values())
    # radar t=1250, others nearest 1000: camera frame 0 doesn't exist; 1066 is frame 1; lidar 1100 frame 1
    assert s.frame_index == {"camera_left": 1, "camera_right": 1, "lidar": 1, "radar": 2}
    assert np.array_equal(s.camera_right, seq.data[("camera_right", 1)])
    pts = seq.data[("lidar", 1)]
    assert np.array_equal(s.lidar_bev[:, :, 0], raster.lidar_bev(pts))
    assert np.array_equal(s.lidar_forward[:, :, 0], raster.lidar_forward(pts))
    assert np.array_equal(s.radar[:, :, 0], seq.data[("radar", 2)])


def test_bev_targets_enclose_rotated_boxes_and_clip():
    seq = FakeSequence()
    t = ds.load_sample(seq, 1).targets["bev"]
    assert t.labels.tolist() == [1, 7, 4, 2]
    car = seq.objects[1][0]
    np.testing.assert_allclose(t.boxes[0], g.bev_aabb(car["position"], 30.0), rtol=1e-6)
    assert t.boxes[0, 2] - t.boxes[0, 0] > car["position"][2]  # rotated: wider than unrotated
    assert t.boxes[2].tolist() == [1140.0, 10.0, 1152.0, 30.0]  # clipped to the image
    assert t.difficult.tolist() == [False, True, False, False]
    assert t.boxes.dtype == np.float32 and t.labels.dtype == np.int64


def test_camera_targets_projected_without_truth():
    seq = FakeSequence(with_truth=False)
    t = ds.load_sample(seq, 1).targets["camera_right"]
    # the van is behind the camera: dropped; the car is where the projection puts it
    assert 2 not in t.labels.tolist()
    car = seq.objects[1][0]
    expect = g.bev_box_to_camera(car["position"], 30.0, 1.5, g.Camera.RIGHT)
    np.testing.assert_allclose(t.boxes[t.labels.tolist().index(1)], expect, rtol=1e-6)
    assert np.all(t.boxes[:, 2] > t.boxes[:, 0])


def test_camera_targets_with_simulator_truth_are_the_projection_plus_difficult():
    seq = FakeSequence()
    seq._frames["camera_right"].append(Frame(9, 1000))  # the frame sync picks for radar frame 2 (t-250 = 1000)
    seq.data[("camera_right", 9)] = np.zeros((376, 672, 3), np.uint8)
    car = seq.objects[2][0]
    car_box = g.bev_box_to_camera(car["position"], 30.0, 1.5, g.Camera.RIGHT)
    # The camera sees the annotated car unoccluded and a truck the annotations lack (radar shadow).
    seq.truth[("camera_right", 9)] = [
        {"id": 1, "class_name": "car", "bbox": list(car_box), "visible_fraction": 0.9},
        {"id": 7, "class_name": "truck", "bbox": [10.0, 20.0, 110.0, 90.0], "visible_fraction": 1.0},
    ]
    s = ds.load_sample(seq, 2)
    assert s.frame_index["camera_right"] == 9
    t = s.targets["camera_right"]
    assert t.labels.tolist() == [1, 3] and t.difficult.tolist() == [False, True]
    np.testing.assert_allclose(t.boxes[0], car_box, rtol=1e-6)
    assert t.boxes[1].tolist() == [10.0, 20.0, 110.0, 90.0]
    # Mostly occluded in the camera: still there, difficult.
    seq.truth[("camera_right", 9)][0]["visible_fraction"] = 0.2
    assert ds.load_sample(seq, 2).targets["camera_right"].difficult.tolist() == [True, True]


def test_projected_small_boxes_are_difficult():
    far = {"id": 9, "class_name": "pedestrian", "position": list(np.array(g.radar_m_to_px((0.0, 80.0))) - 1.5) + [3.0, 3.0], "rotation": 0.0}
    boxes = gt.camera_ground_truth([far], None)
    assert len(boxes) == 1 and boxes[0]["difficult"] is True
    assert boxes[0]["bbox"][3] - boxes[0]["bbox"][1] < gt.CAMERA_DIFFICULT_HEIGHT_PX


def test_missing_lidar_gives_zeros():
    s = ds.load_sample(FakeSequence(with_lidar=False), 1)
    assert s.present["lidar"] is False and not s.lidar_bev.any() and not s.lidar_forward.any()


def test_bad_image_shape_named():
    seq = FakeSequence()
    seq.data[("radar", 1)] = np.zeros((100, 100), np.uint8)
    with pytest.raises(ds.DatasetError, match="radar frame 1.*1152"):
        ds.load_sample(seq, 1)


def test_unknown_class_named():
    seq = FakeSequence()
    seq.objects[1][0]["class_name"] = "tram"
    with pytest.raises(ValueError, match="tram"):
        ds.load_sample(seq, 1)


def test_cache_dtypes_are_exact():
    for kind in pp.KINDS:
        assert ds.cache_dtype(kind) == np.float16  # every stem factor is an integer
    x = np.random.default_rng(0).integers(0, 256, (1152, 1152, 1), dtype=np.uint8)
    a = ds._stem_array("radar", x)
    assert np.array_equal(a.astype(np.float32), pp.resize_for_stem("radar", x[None])[0].numpy())


def test_cache_round_trip(fake, tmp_path):
    fake["data/fog_1_0"] = FakeSequence("fog_1_0", seed=1)
    fake["data/city_2_0"] = FakeSequence("city_2_0", seed=2, with_truth=False)
    dirs = ds.build_cache(["data/fog_1_0", "data/city_2_0"], tmp_path)
    assert [d.name for d in dirs] == ["fog_1_0", "city_2_0"]
    data = ds.CachedDataset(tmp_path)
    assert len(data) == 4
    item = data[0]  # city_2_0 sorts first
    assert (item.sequence, item.scene, item.radar_index) == ("city_2_0", "city", 1)
    ref = ds.load_sample(fake["data/city_2_0"], 1)
    for key, kind in ds.INPUTS.items():
        expect = pp.resize_for_stem(kind, torch.from_numpy(ref.images[key])[None])[0]
        assert item.inputs[key].dtype == torch.float32
        assert torch.equal(item.inputs[key], expect), key
    for f in ds.FRAMES:
        np.testing.assert_array_equal(item.targets[f].boxes, ref.targets[f].boxes)
        assert item.targets[f].labels.tolist() == ref.targets[f].labels.tolist()
    assert len(ds.CachedDataset(tmp_path, scenes=["fog"])) == 2
    batch = ds.collate([data[0], data[1]])
    assert batch["inputs"]["radar"].shape == (2, 1, *pp.STEM_SIZE["radar"])
    assert item.targets["bev"].tensors()["boxes"].dtype == torch.float32


def test_cache_is_reused_and_rebuilt_when_stale(fake, tmp_path, monkeypatch):
    fake["a"] = FakeSequence("fog_1_0")
    d = ds.cache_sequence("a", tmp_path)
    stamp = (d / "radar.npy").stat().st_mtime_ns
    ds.cache_sequence("a", tmp_path)
    assert (d / "radar.npy").stat().st_mtime_ns == stamp
    meta = json.loads((d / "meta.json").read_text())
    meta["fingerprint"] = "0" * 16
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ds.DatasetError, match="rebuild"):
        ds.CachedDataset(tmp_path)
    ds.cache_sequence("a", tmp_path)
    assert len(ds.CachedDataset(tmp_path)) == 2


def test_incomplete_cache_is_not_listed(fake, tmp_path):
    fake["a"] = FakeSequence("fog_1_0")
    ds.cache_sequence("a", tmp_path)
    (tmp_path / ".junk.tmp123").mkdir()
    (tmp_path / "half").mkdir()
    assert len(ds.CachedDataset(tmp_path)) == 2
    with pytest.raises(ds.DatasetError, match="not a complete cache"):
        ds.CachedDataset(tmp_path, sequences=["half"])


# ---------------------------------------------------------------------------
# On disk, through the project's reader (ecofusion_models.radiate)
# ---------------------------------------------------------------------------

import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "radiate" / "testdata" / "fog_6_0"


def test_fixture_sequence_through_the_reader():
    from ecofusion_models import radiate

    if not FIXTURE.is_dir():
        pytest.skip("radiate/testdata fixture not in this checkout")
    seq = radiate.Sequence(FIXTURE)
    samples = list(ds.iter_samples(FIXTURE))
    assert [s.radar_index for s in samples] == [f.index for f in seq.frames("radar")]
    for s in samples:
        assert (s.sequence, s.scene) == (seq.meta.name, seq.meta.scene)
        synced = seq.sync(s.radar_index)
        assert s.frame_index == {k: synced.get(k).index for k in ds.SENSORS}
        pts = seq.load(synced.get("lidar"))
        assert np.array_equal(s.lidar_bev[:, :, 0], raster.lidar_bev(pts))
        assert np.array_equal(s.lidar_forward[:, :, 0], raster.lidar_forward(pts))
        assert np.array_equal(s.camera_left, seq.load(synced.get("camera_left")))
        objs = seq.radar_objects(s.radar_index)
        bev = s.targets["bev"]
        assert bev.labels.tolist() == [o.label for o in objs]
        for box, o in zip(bev.boxes, objs):
            np.testing.assert_allclose(box, np.clip(g.bev_aabb(o.position, o.rotation_deg), 0, 1152), rtol=1e-6)
        assert bev.difficult.tolist() == [o.difficult for o in objs]
        # Real-RADIATE-like: no camera truth, so camera targets are the projections.
        cam = s.targets["camera_right"]
        ref = gt.camera_ground_truth(seq.annotated_objects(s.radar_index), None)
        np.testing.assert_array_equal(cam.boxes, np.array([b["bbox"] for b in ref], np.float32).reshape(-1, 4))
        assert cam.labels.tolist() == [b["label"] for b in ref]


@pytest.fixture(scope="module")
def sim_data(tmp_path_factory, simulator):
    sim = simulator
    root = tmp_path_factory.mktemp("sim")
    for scene, seed in (("fog", 1), ("city", 2)):
        out = root / f"{scene}_{seed}_0"
        r = subprocess.run([*sim, "generate", "--scene", scene, "--seconds", "1", "--seed", str(seed), "--out", str(out), "--threads", "1"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    return root


def test_simulated_sequence_uses_radiate_camera_truth(sim_data):
    from ecofusion_models import radiate

    d = sim_data / "fog_1_0"
    seq = radiate.Sequence(d)
    n_boxes = 0
    for s in ds.iter_samples(d):
        boxes, source, cam_index = gt.sequence_camera_truth(seq, s.radar_index)
        assert source == gt.SOURCE_WITH_SENSOR_TRUTH and cam_index == s.frame_index["camera_right"]
        cam = s.targets["camera_right"]
        assert cam.labels.tolist() == [b["label"] for b in boxes]
        np.testing.assert_array_equal(cam.boxes, np.array([b["bbox"] for b in boxes], np.float32).reshape(-1, 4))
        assert cam.difficult.tolist() == [b["difficult"] for b in boxes]
        n_boxes += len(boxes)
        assert all(s.present.values())
    assert n_boxes > 0


def test_simulated_cache_round_trip_with_workers(sim_data, tmp_path):
    seqs = sorted(sim_data.iterdir())
    dirs = ds.build_cache(seqs, tmp_path / "cache", workers=2)
    assert [p.name for p in dirs] == [p.name for p in seqs]
    data = ds.CachedDataset(tmp_path / "cache")
    samples = [s for p in seqs for s in ds.iter_samples(p)]
    assert len(data) == len(samples)
    by_key = {(s.sequence, s.radar_index): s for s in samples}
    for i in range(len(data)):
        it = data[i]
        s = by_key[(it.sequence, it.radar_index)]
        for key, kind in ds.INPUTS.items():
            assert torch.equal(it.inputs[key], pp.resize_for_stem(kind, torch.from_numpy(s.images[key].copy())[None])[0]), key
        for f in ds.FRAMES:
            np.testing.assert_array_equal(it.targets[f].boxes, s.targets[f].boxes)
    metas = [json.loads((p / "meta.json").read_text()) for p in dirs]
    assert {m["scene"] for m in metas} == {"fog", "city"} and all(m["set"] == "test" for m in metas)
