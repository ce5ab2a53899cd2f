"""VOC mAP@0.5, gate correlation, knowledge table and sensor dropout (training-side logic)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ecofusion_models import evaluate
from ecofusion_models import manifest as mf
from ecofusion_models.train import Targets, knowledge_table, sensor_dropout, sensor_masks, spearman

B = np.array


def _gt(boxes, labels, difficult=None):
    boxes = B(boxes, dtype=float).reshape(-1, 4)
    return boxes, B(labels), B(difficult if difficult is not None else [False] * len(labels))


def test_perfect_and_empty():
    gt = [_gt([[0, 0, 10, 10], [20, 20, 40, 40]], [1, 2])]
    det = [(B([[0, 0, 10, 10], [20, 20, 40, 40]], float), B([0.9, 0.8]), B([1, 2]))]
    r = evaluate.voc_map(det, gt)
    assert r["map"] == pytest.approx(1.0) and set(r["ap"]) == {1, 2}
    none = [(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int))]
    assert evaluate.voc_map(none, gt)["map"] == 0.0


def test_duplicate_is_a_false_positive_and_class_must_match():
    gt = [_gt([[0, 0, 10, 10]], [1])]
    det = [(B([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], float), B([0.9, 0.8, 0.95]), B([1, 1, 2]))]
    r = evaluate.voc_map(det, gt)
    assert r["ap"][1] == pytest.approx(1.0)  # the duplicate comes after full recall
    assert 2 not in r["ap"]  # no class-2 ground truth: not averaged


def test_difficult_is_ignored():
    gt = [_gt([[0, 0, 10, 10], [50, 50, 52, 52]], [1, 1], [False, True])]
    det = [(B([[0, 0, 10, 10], [50, 50, 52, 52]], float), B([0.5, 0.9]), B([1, 1]))]
    r = evaluate.voc_map(det, gt)
    assert r["n_gt"][1] == 1 and r["ap"][1] == pytest.approx(1.0)


def test_iou_threshold_and_interpolation():
    gt = [_gt([[0, 0, 10, 10]], [1]), _gt([[0, 0, 10, 10]], [1])]
    # image 0: a box at IoU 0.6 (hit) with low score; image 1: a miss (IoU < 0.5) with high score
    det = [(B([[0, 0, 10, 6]], float), B([0.3]), B([1])), (B([[0, 0, 10, 4]], float), B([0.9]), B([1]))]
    r = evaluate.voc_map(det, gt)
    # ranks: FP (0.9), TP (0.3): recall 0.5 at precision 0.5 -> AP 0.25
    assert r["ap"][1] == pytest.approx(0.25)


def test_spearman_pooled_and_per_frame():
    true = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0]])
    assert spearman(true * 2, true)["per_frame_mean"] == pytest.approx(1.0)
    assert spearman(-true, true)["per_frame_mean"] == pytest.approx(-1.0)


def test_knowledge_table_picks_lowest_mean_loss_and_falls_back():
    losses = np.array([[1.0, 0.2, 3.0], [1.0, 0.4, 0.1], [0.1, 2.0, 2.0]], np.float32)
    val = Targets(torch.zeros(3), losses, [{}] * 3, ["fog", "fog", "city"])
    train = Targets(torch.zeros(1), np.array([[5.0, 0.0, 5.0]], np.float32), [{}], ["snow"])
    table, rows = knowledge_table(val, train)
    assert table == {"fog": 1, "city": 0, "snow": 1}
    assert rows["fog"] == pytest.approx([1.0, 0.3, 1.55])


def test_sensor_dropout_zeroes_features_and_masks_configurations():
    phi = mf.all_configurations()
    masks = sensor_masks(phi)
    assert masks["radar"][mf.configuration_index([0])] and not masks["radar"][mf.configuration_index([2])]
    assert masks["lidar"][mf.configuration_index([5])] and masks["radar"][mf.configuration_index([6])]
    width = 4
    x = torch.ones(64, 5 * width, 3, 3)
    valid = torch.ones(64, len(phi), dtype=torch.bool)
    xd, vd = sensor_dropout(x, valid, width, masks, p=1.0, rng=torch.Generator().manual_seed(0))
    cams = xd[:, : 2 * width]
    assert torch.all(cams == 1), "camera features are never dropped"
    for i in range(64):
        radar_off = bool(torch.all(xd[i, 2 * width : 3 * width] == 0))
        lidar_off = bool(torch.all(xd[i, 3 * width :] == 0))
        assert radar_off or lidar_off
        assert not bool(vd[i][masks["radar"]].any()) if radar_off else bool(vd[i][masks["radar"] & ~masks["lidar"]].all())
        assert not bool(vd[i][masks["lidar"]].any()) if lidar_off else True
        cam_only = ~(masks["radar"] | masks["lidar"])
        assert bool(vd[i][cam_only].all())
    assert torch.all(x == 1), "input not modified in place"


def test_configuration_energy_matches_the_paper_rows():
    from ecofusion_models.train import configuration_energy

    assert configuration_energy([0]) == pytest.approx(0.954)  # radar: stem 0.226 + branch 0.728
    assert configuration_energy([2]) == pytest.approx(0.945)  # camera_right
    assert configuration_energy(mf.LATE_FUSION) == pytest.approx(3.798)
    assert configuration_energy([4]) == pytest.approx(0.217 * 2 + 0.728)  # camera_both: two camera stems


def test_select_applies_gamma_then_energy():
    from ecofusion_models.decide import select

    pred = np.array([[1.0, 1.3, 2.0], [1.0, 1.3, 2.0]])
    energy = np.array([3.8, 0.9, 0.2])
    assert select(pred, energy, gamma=0.5, lambda_e=0.5).tolist() == [1, 1]  # 2.0 is outside gamma
    assert select(pred, energy, gamma=0.0, lambda_e=1.0).tolist() == [0, 0]  # gamma 0 leaves only the best
