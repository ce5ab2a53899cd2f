"""RADIATE's right-camera ground truth (:mod:`ecofusion_models.groundtruth`).

The shared vectors pin the rules; on simulated sequences of every scene kind
the annotations themselves, taken as a perfect BEV detector (axis-aligned box,
right class, score 1, projected as the service projects BEV branches), must
score at least 0.95 mAP, and so must the simulator's rendered right-camera boxes taken as
a perfect camera detector (:mod:`ecofusion_models.ceiling`), and a camera detector that
boxes each object's visible pixels must score at least 0.85: no BEV or camera branch is
capped by the evaluation. A sequence
without the simulator's sensor truth (real RADIATE) gets the projections alone.
"""

from __future__ import annotations

import doctest
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ecofusion_models import dataset as ds
from ecofusion_models import ceiling, evaluate, groundtruth, radiate, testvectors

SCENES = ("city", "fog", "junction", "motorway", "night", "rain", "rural", "snow")


def test_doctests():
    res = doctest.testmod(groundtruth)
    assert res.attempted > 0 and res.failed == 0


def test_shared_vectors_pass():
    doc = json.loads((testvectors.DEFAULT_DIR / "camera_truth.json").read_text())
    names = {c["name"] for c in doc["cases"]}
    for want in ("radar_shadowed_object_is_difficult", "object_beyond_radar_range_is_difficult", "fog_hidden_object_stays_counted"):
        assert want in names
    for c in doc["cases"]:
        got = groundtruth.camera_ground_truth(c["annotated"], c["camera_truth"])
        assert [(b["id"], b["label"], b["difficult"]) for b in got] == [(b["id"], b["label"], b["difficult"]) for b in c["expected"]], c["name"]
        for g, e in zip(got, c["expected"]):
            np.testing.assert_allclose(g["bbox"], e["bbox"], atol=doc["tolerance_px"])


def test_sensor_truth_only_adds_difficult():
    car = {"id": 1, "class_name": "car", "position": [570.0, 430.0, 11.0, 25.0], "rotation": 0.0}
    alone = groundtruth.camera_ground_truth([car], None)
    seen = groundtruth.camera_ground_truth([car], [{"id": 1, "class_name": "car", "bbox": alone[0]["bbox"], "visible_fraction": 1.0}])
    assert alone == seen
    other = {"id": 9, "class_name": "bus", "bbox": [1.0, 2.0, 30.0, 40.0], "visible_fraction": 1.0}
    more = groundtruth.camera_ground_truth([car], [{"id": 1, "class_name": "car", "bbox": alone[0]["bbox"], "visible_fraction": 1.0}, other])
    assert more[:1] == alone and more[1] == {"id": 9, "label": 4, "bbox": other["bbox"], "difficult": True}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory, simulator) -> Path:
    sim = simulator
    root = tmp_path_factory.mktemp("gt")
    for i, scene in enumerate(SCENES):
        out = root / f"{scene}_{40 + i}_0"
        r = subprocess.run(
            [*sim, "generate", "--scene", scene, "--seconds", "3", "--seed", str(40 + i), "--out", str(out), "--threads", "2"],
            capture_output=True,
            text=True,
        )
        assert r.returncode == 0, r.stderr
    return root


def test_perfect_detectors_score_at_least_095_in_every_scene(scenes):
    """The annotations as BEV detections, and the simulator's rendered camera boxes as camera
    detections: neither a BEV nor a camera branch is capped by the evaluation."""
    got = ceiling.ceilings(sorted(scenes.iterdir()))
    assert sorted(got) == sorted((*SCENES, "all"))
    for scene, c in got.items():
        assert c["counted_boxes"] > 0, f"{scene}: no counted ground truth"
        assert c["perfect_bev"] >= 0.95, f"{scene}: a perfect BEV detector scores {c['perfect_bev']:.3f} ({got})"
        assert c["perfect_camera"] >= 0.95, f"{scene}: a perfect camera detector scores {c['perfect_camera']:.3f} ({got})"


def test_a_camera_that_boxes_what_it_shows_reaches_the_ground_truth(scenes):
    """The camera's real ceiling: every rendered object boxed by its visible pixels. Before
    world model 4 a group of pedestrians' annotated footprint was twice as wide as its
    members, and this detector scored groups at AP 0.12."""
    got = ceiling.ceilings(sorted(scenes.iterdir()))
    for scene, c in got.items():
        assert c["perfect_camera_pixels"] is not None, f"{scene}: no visible pixel boxes in the camera's sensor truth"
        assert c["perfect_camera_pixels"] >= 0.85, f"{scene}: a camera detector boxing its pixels scores {c['perfect_camera_pixels']:.3f}"
    for name, ap in got["all"]["perfect_camera_pixels_ap"].items():
        assert ap >= 0.8, f"{name}: a camera detector boxing its pixels scores AP {ap:.3f} ({got['all']['perfect_camera_pixels_ap']})"


def test_the_ceiling_command_reports_every_scene_of_the_split(scenes, capsys):
    assert ceiling.main(["--data", str(scenes), "--split", radiate.Sequence(sorted(scenes.iterdir())[0]).meta.set, "--max-frames", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sequences"] == len(SCENES) and out["ceilings"]["all"]["frames"] == 2 * len(SCENES)
    assert ceiling.main(["--data", str(scenes), "--split", "no-such-set"]) == 2


def test_a_camera_detector_that_misses_the_far_half_is_scored_below_the_ceiling(scenes):
    """The camera ceiling can fail: dropping every rendered box under 20 px tall lowers it."""
    seq = radiate.Sequence(sorted(scenes.iterdir())[0])
    dets, gts = [], []
    for f in seq.frames("radar"):
        b, s_, l = ceiling.perfect_camera(seq, f.index)
        keep = (b[:, 3] - b[:, 1]) >= 20
        dets.append((b[keep], s_[keep], l[keep]))
        t = ds.camera_target(seq, f.index)
        gts.append((t.boxes, t.labels, t.difficult))
    assert evaluate.voc_map(dets, gts)["map"] < 0.95


def test_sequence_without_sensor_truth_uses_the_projection_alone(scenes, tmp_path):
    src = sorted(scenes.iterdir())[0]
    real = tmp_path / src.name
    shutil.copytree(src, real)
    (real / radiate.SENSOR_TRUTH_FILE).unlink()
    sim, bare = radiate.Sequence(src), radiate.Sequence(real)
    assert sim.has_sensor_truth() and not bare.has_sensor_truth()
    n_extra = 0
    for f in bare.frames("radar"):
        boxes, source, cam = groundtruth.sequence_camera_truth(bare, f.index)
        assert source == groundtruth.SOURCE_ANNOTATIONS and cam is not None
        with_truth, source_sim, _ = groundtruth.sequence_camera_truth(sim, f.index)
        assert source_sim == groundtruth.SOURCE_WITH_SENSOR_TRUTH
        # The same projected boxes, in the same order; sensor truth only adds difficult ones.
        assert [b["bbox"] for b in boxes] == [b["bbox"] for b in with_truth[: len(boxes)]]
        assert all(b["difficult"] for b in with_truth[len(boxes) :])
        n_extra += len(with_truth) - len(boxes)
        for b in boxes:
            assert b["difficult"] == (b["bbox"][3] - b["bbox"][1] < groundtruth.CAMERA_DIFFICULT_HEIGHT_PX)
    assert n_extra > 0, "the city sequence has no object the camera sees beyond the annotations"
