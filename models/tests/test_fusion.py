"""Weighted boxes fusion and the fusion loss (ecofusion_models.fusion)."""

import doctest
import math

import numpy as np
import pytest

from ecofusion_models import fusion
from ecofusion_models.fusion import Detections, FusionError, fusion_loss, weighted_boxes_fusion

W, H = fusion.CAMERA_SIZE


def det(boxes, scores, labels):
    return Detections(np.array(boxes, dtype=float).reshape(-1, 4), scores, labels)


def test_doctests():
    res = doctest.testmod(fusion)
    assert res.attempted > 0 and res.failed == 0


def test_parameters_are_designs():
    assert (fusion.IOU_THR, fusion.SKIP_BOX_THR, fusion.CONF_TYPE) == (0.4, 0.01, "avg")
    assert fusion.CAMERA_SIZE == (672, 376)


def test_wbf_two_boxes_is_score_weighted_mean():
    a = det([[100, 120, 180, 200]], [0.9], [1])
    b = det([[110, 125, 190, 210]], [0.6], [1])
    f = weighted_boxes_fusion([a, b])
    assert len(f) == 1 and f.labels.tolist() == [1]
    expect = (0.9 * np.array([100, 120, 180, 200]) + 0.6 * np.array([110, 125, 190, 210])) / 1.5
    np.testing.assert_allclose(f.boxes[0], expect, atol=1e-3)
    assert f.scores[0] == pytest.approx(0.75, abs=1e-6)


def test_wbf_missing_branch_halves_score():
    f = weighted_boxes_fusion([det([[10, 10, 50, 50]], [0.8], [2]), Detections.empty()])
    assert f.scores.tolist() == pytest.approx([0.4])


def test_wbf_iou_threshold_is_strict():
    # normalised [0,0,.25,.5] vs [0,0,.625,.5]: IoU == 0.4 exactly
    at = weighted_boxes_fusion([det([[0, 0, 168, 188]], [0.9], [3]), det([[0, 0, 420, 188]], [0.8], [3])])
    assert len(at) == 2
    above = weighted_boxes_fusion([det([[0, 0, 168, 188]], [0.9], [3]), det([[0, 0, 419, 188]], [0.8], [3])])
    assert len(above) == 1


def test_wbf_labels_never_merge():
    f = weighted_boxes_fusion([det([[0, 0, 100, 100]], [0.9], [1]), det([[0, 0, 100, 100]], [0.7], [2])])
    assert sorted(f.labels.tolist()) == [1, 2]


def test_wbf_skip_threshold_and_clipping():
    f = weighted_boxes_fusion([det([[0, 0, 10, 10], [600, 300, 700, 400]], [0.005, 0.9], [1, 1])])
    assert len(f) == 1
    np.testing.assert_allclose(f.boxes[0], [600, 300, W, H])


def test_wbf_weights():
    a = det([[0, 0, 100, 100]], [0.5], [1])
    b = det([[0, 0, 100, 100]], [0.5], [1])
    f = weighted_boxes_fusion([a, b], weights=[3.0, 1.0])
    # avg of weighted scores (1.5 + 0.5) / 2 = 1.0, times min(2, 2) / 4
    assert f.scores[0] == pytest.approx(0.5)


def test_wbf_empty():
    assert len(weighted_boxes_fusion([])) == 0
    assert len(weighted_boxes_fusion([Detections.empty(), Detections.empty()])) == 0


def test_wbf_output_sorted_by_score():
    rng = np.random.default_rng(0)
    branches = []
    for _ in range(3):
        x = rng.uniform(0, 500, size=(10, 1))
        y = rng.uniform(0, 300, size=(10, 1))
        boxes = np.hstack([x, y, x + rng.uniform(5, 100, (10, 1)), y + rng.uniform(5, 60, (10, 1))])
        branches.append(det(boxes, rng.uniform(0.02, 1, 10), rng.integers(1, 9, 10)))
    f = weighted_boxes_fusion(branches)
    assert np.all(np.diff(f.scores) <= 0)
    assert np.all((f.boxes >= 0) & (f.boxes <= np.array([W, H, W, H])))


@pytest.mark.parametrize(
    "boxes, msg",
    [([[10, 10, 5, 20]], "x2 < x1"), ([[0, 0, np.nan, 1]], "non-finite")],
)
def test_wbf_rejects_bad_boxes(boxes, msg):
    with pytest.raises(FusionError, match=msg):
        weighted_boxes_fusion([det(boxes, [0.5], [1])])


def test_wbf_rejects_wrong_weight_count():
    with pytest.raises(FusionError, match="weights"):
        weighted_boxes_fusion([Detections.empty()], weights=[1.0, 2.0])


def test_detections_shape_mismatch():
    with pytest.raises(FusionError, match="2 scores"):
        Detections(np.zeros((1, 4)), [0.1, 0.2], [1])
    with pytest.raises(FusionError, match="integers"):
        Detections(np.zeros((1, 4)), [0.1], [1.5])


MISS = -math.log(0.05)


def test_loss_empty():
    assert fusion_loss(Detections.empty(), np.zeros((0, 4)), np.zeros(0)).total == 0.0


def test_loss_misses():
    gt = np.array([[0, 0, 10, 10], [20, 20, 40, 40]], dtype=float)
    r = fusion_loss(Detections.empty(), gt, np.array([1, 2]))
    assert r.total == pytest.approx(MISS) and r.n_gt == 2 and r.regression == 0.0


def test_loss_false_positives_divided_by_one():
    r = fusion_loss(det([[0, 0, 10, 10], [20, 20, 40, 40]], [0.5, 0.2], [1, 1]), np.zeros((0, 4)), np.zeros(0))
    assert r.total == pytest.approx(-math.log(0.5) - math.log(0.8))


def test_loss_perfect_and_wrong_class():
    gt = np.array([[100, 150, 220, 240]], dtype=float)
    r = fusion_loss(det(gt, [0.9], [1]), gt, np.array([1]))
    assert r.total == pytest.approx(-math.log(0.9)) and r.regression == 0.0
    r = fusion_loss(det(gt, [0.9], [2]), gt, np.array([1]))
    assert r.total == pytest.approx(MISS) and r.matches == [(0, 0, 1.0)]


def test_loss_regression_by_hand():
    gt = np.array([[100, 150, 220, 240]], dtype=float)
    d = det([[100 + 6.72, 150, 220, 240 + 75.2]], [1 - 1e-9], [1])  # dx1 = 0.01, dy2 = 0.2 normalised
    r = fusion_loss(d, gt, np.array([1]))
    beta = 1 / 9
    expect_reg = 0.5 * 0.01**2 / beta + (0.2 - 0.5 * beta)
    assert r.regression == pytest.approx(expect_reg, rel=1e-9)
    assert r.classification == pytest.approx(-math.log(1 - fusion.SCORE_EPS))


def test_loss_match_threshold_inclusive():
    gt = np.array([[0, 0, 100, 50]], dtype=float)
    assert fusion_loss(det([[0, 0, 100, 100]], [0.5], [1]), gt, np.array([1])).matches
    gt2 = np.array([[0, 0, 100, 49.9]], dtype=float)
    assert not fusion_loss(det([[0, 0, 100, 100]], [0.5], [1]), gt2, np.array([1])).matches


def test_loss_greedy_by_score():
    gt = np.array([[100, 100, 200, 200]], dtype=float)
    d = det([[100, 100, 200, 200], [101, 100, 201, 200]], [0.3, 0.9], [1, 1])
    r = fusion_loss(d, gt, np.array([1]))
    assert [(i, j) for i, j, _ in r.matches] == [(1, 0)]
    assert r.classification == pytest.approx(-math.log(0.9) - math.log(0.7))


def test_loss_clamps_scores():
    gt = np.array([[0, 0, 10, 10]], dtype=float)
    r = fusion_loss(det([[0, 0, 10, 10], [50, 50, 60, 60]], [0.0, 1.0], [1, 1]), gt, np.array([1]))
    assert math.isfinite(r.total)
    assert r.total == pytest.approx(2 * -math.log(fusion.SCORE_EPS))


def test_loss_difficult_is_ignored():
    gt = np.array([[0, 0, 10, 10], [50, 50, 60, 60]], dtype=float)
    d = det([[50, 50, 60, 60]], [0.3], [1])
    r = fusion_loss(d, gt, np.array([1, 1]), gt_difficult=[False, True])
    assert r.n_gt == 1 and r.total == pytest.approx(MISS)  # only the missed non-difficult box


def test_loss_orders_better_below_worse():
    gt = np.array([[100, 100, 200, 200], [300, 120, 360, 200]], dtype=float)
    labels = np.array([1, 7])
    good = det(gt + 1, [0.9, 0.8], labels)
    shifted = det(gt + 12, [0.9, 0.8], labels)
    half = det(gt[:1], [0.9], labels[:1])
    lg, ls, lh = (fusion_loss(x, gt, labels).total for x in (good, shifted, half))
    assert lg < ls < lh


def test_loss_rejects_bad_input():
    with pytest.raises(FusionError, match="labels"):
        fusion_loss(Detections.empty(), np.zeros((2, 4)), np.array([1]))
    with pytest.raises(FusionError, match="difficult"):
        fusion_loss(Detections.empty(), np.zeros((1, 4)), np.array([1]), gt_difficult=[True, False])
    with pytest.raises(FusionError, match="gt_boxes"):
        fusion_loss(Detections.empty(), np.array([[5, 0, 1, 1]], dtype=float), np.array([1]))


def test_branch_to_camera():
    from ecofusion_models import geometry as g

    cam = det([[1, 2, 3, 4]], [0.5], [1])
    assert fusion.branch_to_camera("camera_right", cam) is cam
    cx, cy = g.radar_m_to_px((0.0, 20.0))
    ahead = [cx - 5, cy - 13, cx + 5, cy + 13]
    behind = [cx - 5, cy + 200, cx + 5, cy + 226]
    out = fusion.branch_to_camera("bev", det([ahead, behind, ahead], [0.9, 0.8, 0.7], [4, 1, 99]))
    assert out.labels.tolist() == [4] and out.scores.tolist() == [0.9]
    expect = g.bev_box_to_camera((ahead[0], ahead[1], 10, 26), 0.0, 3.0, g.Camera.RIGHT)
    np.testing.assert_allclose(out.boxes[0], expect)
    assert len(fusion.branch_to_camera("bev", Detections.empty())) == 0
    with pytest.raises(FusionError, match="branch frame"):
        fusion.branch_to_camera("lidar", cam)
