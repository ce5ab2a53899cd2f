"""The Python RADIATE reader: the hand-made real-layout fixture, malformed
input, and agreement with the Rust reader on a simulated sequence.

The agreement test runs ``ecofusion-sim`` (``$ECOFUSION_SIM`` if set, else it
builds the debug binary with cargo) to generate a short sequence and to dump
what the Rust reader reads (``ecofusion-sim inspect``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ecofusion_models import radiate
from ecofusion_models.radiate import ReadError, Sequence

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "radiate" / "testdata" / "fog_6_0"


def test_fixture_frames_timestamps_sync_annotations():
    seq = Sequence(FIXTURE)
    assert seq.meta == radiate.Meta("fog_6_0", "fog", "")
    assert [f.index for f in seq.frames("radar")] == [1, 3]
    assert [f.index for f in seq.frames("camera_left")] == [1, 2, 3, 4]
    assert [f.index for f in seq.frames("zed_right")] == [1, 2, 3, 4]
    assert [f.index for f in seq.frames("lidar")] == [1, 2]
    assert seq.frames("lidar")[0].timestamp_ns == 1_574_859_771_050_000_000
    assert seq.frames("camera_left")[1].timestamp_ns == 1_574_859_771_266_666_667
    s1 = seq.sync(1)
    assert (s1.get("radar").index, s1.get("camera_left").index, s1.get("camera_right").index, s1.get("lidar").index) == (1, 2, 2, 2)
    s3 = seq.sync(3)
    assert (s3.get("camera_left").index, s3.get("lidar").index) == (4, 2)
    assert seq.sync(2).get("radar") is None
    a1 = seq.radar_objects(1)
    assert [(o.id, o.class_name, o.difficult) for o in a1] == [(1, "car", False)]
    assert a1[0].position == pytest.approx((590.0, 380.0, 10.4, 25.9), abs=1e-4)
    assert a1[0].rotation_deg == 12.5
    a3 = {o.id: o for o in seq.radar_objects(3)}
    assert set(a3) == {1, 7} and a3[7].difficult and a3[7].label == 7
    assert seq.radar_objects(9) == []
    assert seq.camera_boxes("camera_left", 1) is None


def test_fixture_decoding():
    seq = Sequence(FIXTURE)
    r1 = seq.load(seq.frames("radar")[0])
    assert r1.shape == (1152, 1152) and r1.dtype == np.uint8 and r1[400, 600] == 200
    r3 = seq.load(seq.frames("radar")[1])  # stored as three channels
    assert r3.shape == (1152, 1152) and r3[390, 610] == 150
    c = seq.load(seq.frame("camera_right", 2))
    assert c.shape == (376, 672, 3) and tuple(c[120, 310]) == (20, 200, 60) and tuple(c[5, 5]) == (0, 0, 90)
    p = seq.load(seq.frames("lidar")[0])
    assert p.shape == (3, 5) and p.dtype == np.float32, "no header row swallowed"
    assert p[0].tolist() == pytest.approx([-2.9734, 1.6124, -1.6925, 6.0, 17.0], abs=1e-6)


def _damaged(tmp_path: Path) -> Path:
    d = tmp_path / "fog_6_0"
    shutil.copytree(FIXTURE, d)
    return d


def test_missing_folder(tmp_path):
    d = _damaged(tmp_path)
    shutil.rmtree(d / "velo_lidar")
    with pytest.raises(ReadError, match="velo_lidar.*sensor folder"):
        Sequence(d)
    with pytest.raises(ReadError, match="does/not/exist"):
        Sequence(tmp_path / "does/not/exist")


def test_bad_timestamp_line(tmp_path):
    d = _damaged(tmp_path)
    (d / "zed_left.txt").write_text("Frame: 000001 Time: 1574859771.2\nFrame: 000002 Tme: 1.0\n")
    with pytest.raises(ReadError) as e:
        Sequence(d)
    assert e.value.line == 2 and "zed_left.txt:2:" in str(e.value)


def test_bad_csv_row(tmp_path):
    d = _damaged(tmp_path)
    (d / "velo_lidar" / "000002.csv").write_text("1,2,3,4,5\n1,2,3,4,5\n1,2,,4,5\n")
    seq = Sequence(d)
    with pytest.raises(ReadError) as e:
        seq.load(seq.frame("lidar", 2))
    assert e.value.line == 3 and "000002.csv:3:" in str(e.value)
    (d / "velo_lidar" / "000002.csv").write_text("1,2,3,4,5\n1,2,3,4\n")
    with pytest.raises(ReadError, match=r"000002.csv:2: 4 fields"):
        seq.load(seq.frame("lidar", 2))
    (d / "velo_lidar" / "000002.csv").write_text("1,2,3,4,2.5\n")
    with pytest.raises(ReadError, match=r"000002.csv:1: ring"):
        seq.load(seq.frame("lidar", 2))


def test_bad_json(tmp_path):
    d = _damaged(tmp_path)
    p = d / "annotations" / "annotations.json"
    p.write_text(p.read_text().replace('"rotation": 10.0', '"rotation": ten', 1))
    with pytest.raises(ReadError) as e:
        Sequence(d)
    assert "annotations.json:" in str(e.value) and e.value.line > 1
    p.write_text('[{"id": 1, "class_name": "tram", "bboxes": []}]')
    with pytest.raises(ReadError, match="tram"):
        Sequence(d)
    p.write_text('[{"id": 1, "class_name": "car", "bboxes": [[1]]}]')
    with pytest.raises(ReadError, match="must be empty"):
        Sequence(d)
    p.unlink()
    (d / "meta.json").write_text('{"name": "x",\n "type": "sleet"}')
    with pytest.raises(ReadError, match=r"meta.json:2: .*sleet"):
        Sequence(d)


def test_truncated_png(tmp_path):
    d = _damaged(tmp_path)
    p = d / "zed_left" / "000003.png"
    b = p.read_bytes()
    p.write_bytes(b[: len(b) // 2])
    (d / "Navtech_Cartesian" / "000001.png").write_bytes(b"not a png")
    seq = Sequence(d)
    for s, i in (("camera_left", 3), ("radar", 1)):
        f = seq.frame(s, i)
        with pytest.raises(ReadError) as e:
            seq.load(f)
        assert str(f.path) in str(e.value) and "PNG" in str(e.value)
    assert seq.load(seq.frame("camera_left", 2)).shape == (376, 672, 3)


def _sim_binary() -> Path:
    env = os.environ.get("ECOFUSION_SIM")
    if env:
        return Path(env)
    cargo = shutil.which("cargo")
    if cargo is None:
        pytest.skip("no ECOFUSION_SIM and no cargo to build ecofusion-sim")
    subprocess.run(
        [cargo, "build", "-q", "-p", "ecofusion-drivers", "--bin", "ecofusion-sim"], cwd=REPO, check=True, timeout=1200
    )
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "debug" / "ecofusion-sim"


def test_rust_and_python_readers_agree(tmp_path):
    sim = _sim_binary()
    seq_dir = tmp_path / "junction_4_0"
    subprocess.run(
        [str(sim), "generate", "--scene", "junction", "--seconds", "1", "--seed", "4", "--out", str(seq_dir)],
        check=True,
        capture_output=True,
        timeout=900,
    )
    out = subprocess.run([str(sim), "inspect", "--seq", str(seq_dir)], check=True, capture_output=True, timeout=300)
    rust = json.loads(out.stdout)
    py = Sequence(seq_dir).summary()

    assert py["meta"] == rust["meta"] == {"name": "junction_4_0", "type": "junction", "set": "test"}
    assert py["frames"] == rust["frames"], "frame lists and timestamps"
    assert [len(py["frames"][s]) for s in radiate.SENSORS] == [15, 15, 10, 4]
    assert py["sync"] == rust["sync"]
    assert py["radar_objects"].keys() == rust["radar_objects"].keys()
    n_radar = 0
    for k, objs in rust["radar_objects"].items():
        mine = py["radar_objects"][k]
        assert [(o["id"], o["class_name"], o["difficult"]) for o in mine] == [
            (o["id"], o["class_name"], o["difficult"]) for o in objs
        ]
        for a, b in zip(mine, objs):
            assert a["position"] == pytest.approx(b["position"], abs=1e-3)
            assert a["rotation"] == pytest.approx(b["rotation"], abs=1e-4)
        n_radar += len(objs)
    n_cam = 0
    for s in ("camera_left", "camera_right"):
        assert py["camera_boxes"][s].keys() == rust["camera_boxes"][s].keys()
        for k, boxes in rust["camera_boxes"][s].items():
            mine = py["camera_boxes"][s][k]
            assert [(b["id"], b["class_name"], b["difficult"]) for b in mine] == [
                (b["id"], b["class_name"], b["difficult"]) for b in boxes
            ]
            for a, b in zip(mine, boxes):
                assert a["bbox"] == pytest.approx(b["bbox"], abs=1e-3)
            n_cam += len(boxes)
    assert n_radar >= 20 and n_cam >= 50, (n_radar, n_cam)

    # Frames decode in Python to what the layout promises.
    seq = Sequence(seq_dir)
    assert seq.load(seq.frames("radar")[0]).shape == (1152, 1152)
    assert seq.load(seq.frames("camera_right")[0]).shape == (376, 672, 3)
    pts = seq.load(seq.frames("lidar")[0])
    assert pts.shape[1] == 5 and len(pts) > 10_000 and set(np.unique(pts[:, 4])) <= set(range(32))
