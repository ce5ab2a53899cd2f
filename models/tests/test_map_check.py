"""The reference mAP (mean-average-precision) agrees with the trainer's VOC mAP."""

import numpy as np
import pytest

pytest.importorskip("mean_average_precision")

from ecofusion_models.evaluate import voc_map
from ecofusion_models.map_check import reference_map


def random_case(rng, n_images=12, n_classes=4, p_difficult=0.15):
    images = []
    for _ in range(n_images):
        m = int(rng.integers(0, 6))
        xy = rng.uniform(0, 600, (m, 2))
        wh = rng.uniform(4, 80, (m, 2))
        gb = np.concatenate([xy, xy + wh], 1)
        gl = rng.integers(1, n_classes + 1, m)
        gd = rng.random(m) < p_difficult
        dets = []
        for j in range(m):
            if rng.random() < 0.8:  # a jittered hit, sometimes of the wrong class
                jit = rng.normal(0, 0.15, 4) * np.r_[wh[j], wh[j]]
                lab = gl[j] if rng.random() < 0.85 else int(rng.integers(1, n_classes + 1))
                dets.append((gb[j] + jit, lab))
            if rng.random() < 0.2:  # a duplicate
                dets.append((gb[j] + rng.normal(0, 0.05, 4) * np.r_[wh[j], wh[j]], gl[j]))
        for _ in range(int(rng.integers(0, 3))):  # false alarms
            p = rng.uniform(0, 600, 2)
            dets.append((np.r_[p, p + rng.uniform(4, 60, 2)], int(rng.integers(1, n_classes + 1))))
        db = np.array([np.r_[min(b[0], b[2]), min(b[1], b[3]), max(b[0], b[2]), max(b[1], b[3])] for b, _ in dets]).reshape(-1, 4)
        images.append(
            {
                "detections": {"boxes": db.tolist(), "scores": rng.random(len(dets)).tolist(), "labels": [int(l) for _, l in dets]},
                "ground_truth": {"boxes": gb.tolist(), "labels": gl.tolist(), "difficult": gd.tolist()},
            }
        )
    return images


@pytest.mark.parametrize("seed", range(8))
def test_reference_matches_trainer_voc_map(seed):
    images = random_case(np.random.default_rng(seed))
    ref = reference_map(images)
    ours = voc_map(
        [(np.array(i["detections"]["boxes"]), np.array(i["detections"]["scores"]), np.array(i["detections"]["labels"])) for i in images],
        [(np.array(i["ground_truth"]["boxes"]), np.array(i["ground_truth"]["labels"]), np.array(i["ground_truth"]["difficult"])) for i in images],
    )
    assert ref["map"] == pytest.approx(ours["map"], abs=1e-6)
    for c, v in ref["ap"].items():
        assert v == pytest.approx(ours["ap"][c], abs=1e-6)


def test_difficult_boxes_are_not_positives():
    # One easy box found, one difficult box missed: VOC AP 1 (the difficult one does not count).
    images = [
        {
            "detections": {"boxes": [[0, 0, 10, 10]], "scores": [0.9], "labels": [1]},
            "ground_truth": {"boxes": [[0, 0, 10, 10], [50, 50, 60, 60]], "labels": [1, 1], "difficult": [False, True]},
        }
    ]
    assert reference_map(images)["map"] == pytest.approx(1.0)


def test_difficult_flags_per_ground_truth_with_several_predictions():
    # Two predictions, an easy box and a difficult one: the prediction on the difficult box is
    # ignored, the other is a true positive (AP 1). The package's own flag tiling gets this wrong.
    images = [
        {
            "detections": {"boxes": [[50, 50, 60, 60], [0, 0, 10, 10]], "scores": [0.9, 0.8], "labels": [1, 1]},
            "ground_truth": {"boxes": [[0, 0, 10, 10], [50, 50, 60, 60]], "labels": [1, 1], "difficult": [False, True]},
        }
    ]
    assert reference_map(images)["map"] == pytest.approx(1.0)
