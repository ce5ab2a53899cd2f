"""Shared test vectors: ``python -m ecofusion_models.testvectors [OUT_DIR]``.

Writes ``wbf.json``, ``fusion_loss.json``, ``lidar_raster.json``,
``projection.json`` and ``camera_truth.json`` (default folder
``models/testvectors``) from the Python reference implementations. The Rust
service tests its own WBF, fusion loss, lidar rasteriser and BEV -> camera
projection against these files, and the Rust RADIATE reader its camera
ground truth;
``tests/test_testvectors.py`` checks that the committed files equal a fresh
regeneration. Every case is deterministic (fixed seeds, exact inputs), and
JSON floats are written with Python's shortest round-trip repr.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import re
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from . import decide, fusion, geometry, groundtruth, raster

log = logging.getLogger(__name__)

#: Where the committed vectors live.
DEFAULT_DIR = Path(__file__).resolve().parent.parent / "testvectors"


class VectorError(RuntimeError):
    """A generated case breaks one of the generator's own preconditions (e.g. a score tie)."""


# ---------------------------------------------------------------------------
# Weighted boxes fusion
# ---------------------------------------------------------------------------


def _det(boxes, scores, labels) -> fusion.Detections:
    return fusion.Detections(np.array(boxes, dtype=np.float64).reshape(-1, 4), scores, np.array(labels, dtype=np.int64))


def _random_branches(rng: np.random.Generator, n_branches: int, n_objects: int) -> list[fusion.Detections]:
    """Realistic-looking branch outputs: noisy copies of a few objects plus clutter."""
    w, h = fusion.CAMERA_SIZE
    objs = []
    for _ in range(n_objects):
        bw = rng.uniform(20, 160)
        bh = rng.uniform(15, 110)
        x1 = rng.uniform(-20, w - bw + 20)
        y1 = rng.uniform(120, h - bh + 10)
        objs.append((x1, y1, x1 + bw, y1 + bh, int(rng.integers(1, 9))))
    out = []
    for _ in range(n_branches):
        boxes, scores, labels = [], [], []
        for x1, y1, x2, y2, lab in objs:
            if rng.random() < 0.2:
                continue  # this branch misses the object
            jit = rng.normal(0, 0.08 * (x2 - x1), size=4)
            b = [x1 + jit[0], y1 + jit[1], x2 + jit[2], y2 + jit[3]]
            b = [min(b[0], b[2] - 1), min(b[1], b[3] - 1), max(b[2], b[0] + 1), max(b[3], b[1] + 1)]
            boxes.append([round(v, 2) for v in b])
            scores.append(round(float(rng.uniform(0.05, 0.99)), 4))
            labels.append(lab if rng.random() > 0.1 else int(rng.integers(1, 9)))
        for _ in range(int(rng.integers(0, 3))):  # clutter
            x1, y1 = rng.uniform(0, w - 30), rng.uniform(0, h - 30)
            boxes.append([round(x1, 2), round(y1, 2), round(x1 + rng.uniform(5, 30), 2), round(y1 + rng.uniform(5, 30), 2)])
            scores.append(round(float(rng.uniform(0.0, 0.3)), 4))
            labels.append(int(rng.integers(1, 9)))
        out.append(_det(boxes, scores, labels))
    return out


def _check_no_ties(branches: list[fusion.Detections], weights, result: fusion.Detections, name: str) -> None:
    """ensemble_boxes sorts with numpy's unstable argsort; ties would make the order ill-defined."""
    ws = [1.0] * len(branches) if weights is None else list(weights)
    by_label: dict[int, list[float]] = {}
    for d, wt in zip(branches, ws):
        for s, lab in zip(d.scores, d.labels):
            if s >= fusion.SKIP_BOX_THR:
                by_label.setdefault(int(lab), []).append(float(s) * wt)
    for lab, ss in by_label.items():
        if len(set(ss)) != len(ss):
            raise VectorError(f"wbf case {name}: tied weighted scores in label {lab}")
    if len(set(result.scores.tolist())) != len(result):
        raise VectorError(f"wbf case {name}: tied output scores")


def wbf_vectors() -> dict:
    """The WBF cases and ``ensemble_boxes`` 1.0.9's answers."""
    w, h = fusion.CAMERA_SIZE
    cases: list[tuple[str, str, list[fusion.Detections], list[float] | None]] = [
        ("no_branches", "no branch ran", [], None),
        ("all_branches_empty", "three branches, no boxes", [fusion.Detections.empty()] * 3, None),
        ("single_box", "one branch, one box", [_det([[100, 120, 180, 200]], [0.9], [1])], None),
        (
            "single_box_two_branches",
            "one branch has a box, the other none: avg score is halved (min(T, n) / sum(w) = 1/2)",
            [_det([[100, 120, 180, 200]], [0.9], [1]), fusion.Detections.empty()],
            None,
        ),
        (
            "two_branches_fuse",
            "same object, same label, IoU well above 0.4",
            [_det([[100, 120, 180, 200]], [0.9], [1]), _det([[110, 125, 190, 210]], [0.7], [1])],
            None,
        ),
        (
            "different_labels_stay_apart",
            "same place, different labels: WBF clusters per label",
            [_det([[100, 120, 180, 200]], [0.9], [1]), _det([[100, 120, 180, 200]], [0.7], [2])],
            None,
        ),
        (
            "iou_exactly_at_thr",
            "normalised boxes [0,0,.25,.5] and [0,0,.625,.5]: IoU is exactly 0.4, not strictly above: no fusion",
            [_det([[0, 0, 168, 188]], [0.9], [3]), _det([[0, 0, 420, 188]], [0.8], [3])],
            None,
        ),
        (
            "iou_just_above_thr",
            "as iou_exactly_at_thr with the second box one pixel narrower: IoU just above 0.4: fused",
            [_det([[0, 0, 168, 188]], [0.9], [3]), _det([[0, 0, 419, 188]], [0.8], [3])],
            None,
        ),
        (
            "weighted_three_branches",
            "weights 2, 1, 1; scores are multiplied by the weight, avg rescaled by min(T, n) / sum(w)",
            [
                _det([[200, 150, 300, 250], [400, 160, 460, 220]], [0.6, 0.5], [1, 7]),
                _det([[205, 148, 306, 255], [402, 158, 458, 224]], [0.8, 0.45], [1, 7]),
                _det([[195, 152, 298, 247]], [0.7], [1]),
            ],
            [2.0, 1.0, 1.0],
        ),
        (
            "skip_box_thr",
            "scores 0.0099 (dropped), 0.01 (kept: the test is score < thr) and 0.5",
            [_det([[10, 10, 40, 40], [100, 100, 140, 140], [300, 200, 380, 260]], [0.0099, 0.01, 0.5], [1, 1, 1])],
            None,
        ),
        (
            "clipped_and_zero_area",
            "a box over the image edge is clipped to [0, 1]; a zero-area box and one wholly outside are dropped",
            [_det([[600, 300, 700, 400], [100, 100, 100, 150], [700, 0, 800, 50], [-20, -10, 30, 40]], [0.9, 0.8, 0.7, 0.6], [1, 1, 1, 2])],
            None,
        ),
        (
            "more_boxes_than_branches",
            "one branch, three overlapping boxes of one label: one cluster of n=3 > T=1, score = avg * min(T, n) / sum(w)",
            [_det([[100, 100, 200, 200], [105, 102, 203, 198], [98, 104, 196, 206]], [0.9, 0.6, 0.3], [4, 4, 4])],
            None,
        ),
        (
            "cluster_drifts",
            "the first two fuse (IoU 0.43); the third overlaps their fused box with IoU 0.42 > 0.4, the first box only 0.25",
            [
                _det([[0, 100, 100, 200]], [0.9], [1]),
                _det([[40, 100, 140, 200]], [0.85], [1]),
                _det([[60, 100, 160, 200]], [0.8], [1]),
            ],
            None,
        ),
    ]
    rng = np.random.default_rng(20221)
    for k, (nb, no) in enumerate([(4, 5), (7, 8), (2, 3)]):
        cases.append((f"random_{k}", f"seeded random scene: {nb} branches, {no} objects, clutter", _random_branches(rng, nb, no), None))
    cases.append(("random_weighted", "seeded random scene with unequal weights", _random_branches(rng, 3, 4), [1.5, 1.0, 0.5]))

    out_cases = []
    for name, what, branches, weights in cases:
        res = fusion.weighted_boxes_fusion(branches, weights=weights)
        _check_no_ties(branches, weights, res, name)
        scale = np.array([w, h, w, h], dtype=np.float64)
        out_cases.append(
            {
                "name": name,
                "description": what,
                "weights": weights,
                "branches": [d.to_json() for d in branches],
                "expected": {
                    "boxes": res.boxes.tolist(),
                    "boxes_normalised": (res.boxes / scale).tolist(),
                    "scores": res.scores.tolist(),
                    "labels": res.labels.tolist(),
                },
            }
        )
    return {
        "description": (
            "Weighted boxes fusion reference: ensemble_boxes 1.0.9 weighted_boxes_fusion. Input boxes are "
            "right-camera pixels (x1, y1, x2, y2); divide x by width and y by height (float64), fuse, multiply back. "
            "weights null means 1 per branch. Semantics to reproduce: boxes with score < skip_box_thr are dropped "
            "(before weighting), then clipped to [0, 1] (after swapping reversed corners), zero-area boxes dropped; "
            "per label (in order of first appearance) boxes are visited by descending weighted score and join the "
            "cluster whose current fused box has the highest IoU with them if that IoU is strictly above iou_thr, "
            "else start a cluster; a cluster's fused box is the score-weighted mean of its members (computed in "
            "float32 by ensemble_boxes for clusters of two or more), its score the mean weighted score times "
            "min(number of branches, cluster size) / sum(weights). Output sorted by descending score. The cases "
            "contain no score ties (ensemble_boxes' order for ties is undefined)."
        ),
        "parameters": {
            "iou_thr": fusion.IOU_THR,
            "skip_box_thr": fusion.SKIP_BOX_THR,
            "conf_type": fusion.CONF_TYPE,
            "image_size": list(fusion.CAMERA_SIZE),
        },
        "tolerance": {"boxes_normalised": 1e-6, "boxes_px": 1e-3, "scores": 1e-6},
        "cases": out_cases,
    }


# ---------------------------------------------------------------------------
# Fusion loss
# ---------------------------------------------------------------------------


def fusion_loss_vectors() -> dict:
    """Fusion-loss cases and the Python reference's answers."""
    cases: list[tuple[str, str, fusion.Detections, list, list, list | None]] = [
        ("no_gt_no_detections", "nothing to find, nothing found: 0", fusion.Detections.empty(), [], [], None),
        (
            "no_gt_with_detections",
            "every detection is a false positive: sum of -ln(1 - s), divided by max(1, 0) = 1",
            _det([[10, 10, 60, 60], [200, 100, 260, 180]], [0.7, 0.2], [1, 3]),
            [],
            [],
            None,
        ),
        (
            "no_detections",
            "three ground-truth boxes missed: 3 * -ln(0.05) / 3",
            fusion.Detections.empty(),
            [[10, 10, 60, 60], [200, 100, 260, 180], [400, 150, 500, 250]],
            [1, 2, 7],
            None,
        ),
        (
            "perfect_match",
            "exact box, right class: -ln(s) only",
            _det([[100, 150, 220, 240]], [0.93], [1]),
            [[100, 150, 220, 240]],
            [1],
            None,
        ),
        (
            "wrong_class",
            "exact box, wrong class: -ln(0.05) for the ground truth, no false-positive term, regression 0",
            _det([[100, 150, 220, 240]], [0.93], [2]),
            [[100, 150, 220, 240]],
            [1],
            None,
        ),
        (
            "offset_match_both_smooth_l1_regimes",
            "IoU >= 0.5 with offsets both below and above beta = 1/9 after normalisation",
            _det([[100, 150, 220, 240]], [0.8], [1]),
            [[103, 150, 300, 245]],
            [1],
            None,
        ),
        (
            "iou_exactly_half",
            "IoU exactly 0.5 matches (>=)",
            _det([[0, 0, 100, 100]], [0.6], [5]),
            [[0, 0, 100, 50]],
            [5],
            None,
        ),
        (
            "iou_below_half",
            "IoU 0.4975 < 0.5: one false positive and one miss",
            _det([[0, 0, 100, 100]], [0.6], [5]),
            [[0, 0, 100, 49.75]],
            [5],
            None,
        ),
        (
            "greedy_higher_score_first",
            "two detections on one ground truth: the higher score (listed second) matches; the other is a false positive",
            _det([[100, 100, 200, 200], [102, 101, 201, 199]], [0.5, 0.9], [1, 1]),
            [[101, 100, 200, 200]],
            [1],
            None,
        ),
        (
            "greedy_takes_best_unmatched",
            "the second detection's best ground truth is taken, so it matches the next best (IoU >= 0.5)",
            _det([[100, 100, 200, 200], [130, 100, 230, 200]], [0.9, 0.8], [1, 1]),
            [[110, 100, 210, 200], [150, 100, 250, 200]],
            [1, 1],
            None,
        ),
        (
            "score_clamp",
            "an unmatched detection of score 1.0 costs -ln(1e-6); a matched one of score 0.0 costs -ln(1e-6)",
            _det([[300, 100, 360, 160], [10, 10, 60, 60]], [1.0, 0.0], [1, 1]),
            [[10, 10, 60, 60]],
            [1],
            None,
        ),
        (
            "difficult_ground_truth",
            "a difficult box matched by a detection and another left unmatched: neither counts, nor does the detection",
            _det([[100, 150, 220, 240], [400, 100, 440, 140]], [0.9, 0.4], [1, 7]),
            [[100, 150, 220, 240], [401, 101, 441, 141], [600, 300, 640, 340]],
            [1, 7, 6],
            [False, True, True],
        ),
        (
            "only_difficult",
            "all ground truth difficult: divisor max(1, 0) = 1, only false positives count",
            _det([[100, 150, 220, 240], [10, 10, 30, 30]], [0.9, 0.3], [1, 2]),
            [[100, 150, 220, 240]],
            [1],
            [True],
        ),
    ]
    rng = np.random.default_rng(5)
    for k in range(3):
        branches = _random_branches(rng, 3, 6)
        fused = fusion.weighted_boxes_fusion(branches)
        gt = _random_branches(rng, 1, 6)[0]
        # ground truth near the fused boxes so that some match
        gt_boxes = np.concatenate([fused.boxes[: 4] + rng.normal(0, 4, size=(min(4, len(fused)), 4)), gt.boxes[:2]])
        gt_boxes = np.round(np.sort(gt_boxes.reshape(-1, 2, 2), axis=1).reshape(-1, 4), 2)
        gt_labels = np.concatenate([fused.labels[:4], gt.labels[:2]])
        diff = (rng.random(len(gt_boxes)) < 0.2).tolist()
        cases.append((f"random_{k}", "seeded: WBF of three random branches against jittered ground truth", fused, gt_boxes.tolist(), gt_labels.tolist(), diff))

    out_cases = []
    for name, what, det, gt_boxes, gt_labels, diff in cases:
        r = fusion.fusion_loss(det, np.array(gt_boxes, dtype=np.float64).reshape(-1, 4), np.array(gt_labels, dtype=np.int64), gt_difficult=diff)
        out_cases.append(
            {
                "name": name,
                "description": what,
                "detections": det.to_json(),
                "ground_truth": {
                    "boxes": np.array(gt_boxes, dtype=np.float64).reshape(-1, 4).tolist(),
                    "labels": [int(v) for v in gt_labels],
                    "difficult": diff,
                },
                "expected": {
                    "total": r.total,
                    "classification": r.classification,
                    "regression": r.regression,
                    "n_gt": r.n_gt,
                    "matches": [[i, j] for i, j, _ in r.matches],
                    "match_ious": [iou for _, _, iou in r.matches],
                },
            }
        )
    return {
        "description": (
            "Fusion loss reference (docs/design.md section 5; exact rules in models/ecofusion_models/fusion.py). Boxes in "
            "pixels of an image of image_size. Detections visited by descending score (ties: lower index first), each "
            "matched class-agnostically to the unmatched ground truth of highest IoU (ties: lower index) if IoU >= "
            "match_iou. Classification: -ln(s) per matched pair of the right class; -ln(miss_score) per ground truth "
            "unmatched or matched with the wrong class; -ln(1 - s) per unmatched detection; s clamped to "
            "[score_eps, 1 - score_eps]. Regression: smooth-L1 (beta) summed over the 4 coordinates divided by "
            "(w, h, w, h), per matched pair. Difficult ground truth (difficult null = none) takes part in matching "
            "but contributes no term, neither does its matched detection, and it is not counted in n_gt. "
            "total = (classification + regression) / max(1, n_gt). matches: [detection index, ground-truth index] "
            "in matching order."
        ),
        "parameters": {
            "image_size": list(fusion.CAMERA_SIZE),
            "match_iou": fusion.MATCH_IOU,
            "miss_score": fusion.MISS_SCORE,
            "smooth_l1_beta": fusion.SMOOTH_L1_BETA,
            "score_eps": fusion.SCORE_EPS,
        },
        "tolerance": {"loss": 1e-6},
        "cases": out_cases,
    }


# ---------------------------------------------------------------------------
# Lidar rasterisation
# ---------------------------------------------------------------------------


def _hand_points() -> tuple[np.ndarray, list[str]]:
    """Hand-placed points, each with the rule it exercises."""
    cell = geometry.LIDAR_BEV_CELL_M
    rows = [
        ((0.5, 10.0, 0.0, 200.0), "ahead, 10 m, right camera view centre-ish; BEV value 128 + 100"),
        ((0.5, 10.0, -1.5, 250.0), "same x, y at z = -1.5 exactly: ground, not in the BEV; in the forward image"),
        ((0.5, 10.0, -1.49, 30.0), "z just above ground: BEV pixel shared with the first point, max value wins"),
        ((0.52, 10.01, 0.3, 60.0), "same BEV pixel again with a lower value"),
        ((-3.0, 25.0, 0.5, -20.0), "negative intensity clamps to 0: value 128"),
        ((3.0, 25.0, 0.5, 900.0), "intensity above 255 clamps: value 255"),
        ((4.0, 30.0, 1.0, 101.0), "odd intensity: floor(101 / 2) = 50, value 178"),
        ((0.0, 0.0, 0.0, 10.0), "at the origin: BEV pixel (576, 576); range 0 is behind the right camera"),
        ((-0.01, 0.01, 0.0, 10.0), "just left of and ahead of the centre: px floor(575.94) = 575, py floor(575.94) = 575"),
        ((99.9, 0.0, 0.0, 50.0), "right edge of the grid: px 1151"),
        ((100.0, 0.0, 0.0, 50.0), "x = 100 m: px = 1152, outside the grid"),
        ((-100.0, 0.0, 0.0, 50.0), "x = -100 m: px = 0, inside"),
        ((-100.01, 0.0, 0.0, 50.0), "x just below -100 m: px = -1, outside"),
        ((0.0, 150.0, 0.0, 50.0), "150 m ahead: outside both grids (range > 100 m)"),
        ((0.0, -20.0, 0.0, 80.0), "20 m behind: in the BEV, behind the camera"),
        ((-12.0, 8.0, 0.2, 120.0), "ahead-left, outside the right camera's field of view"),
        ((6.0, 8.0, -1.0, 40.0), "ahead-right, low: in view near the image's right half"),
        ((1.0, 99.0, 0.0, 40.0), "99 m ahead: forward value 255 - floor(254 * r / 100) small"),
        ((1.0, 40.0, 0.0, 40.0), "40 m ahead, same camera column region as a nearer point"),
        ((1.0, 20.0, 0.0, 40.0), "20 m ahead"),
        ((2.0, 15.0, -1.8, 7.0), "ground point ahead: forward image only"),
        ((float("nan"), 5.0, 0.0, 10.0), "NaN x (written null): dropped"),
        ((1.0, 5.0, 0.0, float("nan")), "NaN intensity (written null): dropped"),
    ]
    pts = np.array([[*r[0], i % 32] for i, r in enumerate(rows)], dtype=np.float32)
    return pts, [r[1] for r in rows]


def _scan_points(rng: np.random.Generator) -> np.ndarray:
    """A small synthetic scan: rings over ground and a few boxy obstacles, plus far returns.

    Coordinates are multiples of 1/64 m and intensities integers, so every value
    is short in JSON and exact in float32.
    """
    pts = []
    for ring in range(0, 32, 3):
        n = 40
        elev = np.deg2rad(-30.67 + ring * 1.33)
        az = rng.uniform(-np.pi, np.pi, size=n)
        r = np.where(elev < 0, np.minimum(1.7 / np.tan(-elev + 1e-3), 90.0), rng.uniform(5, 120, size=n))
        r = r * rng.uniform(0.9, 1.1, size=n)
        x = r * np.cos(elev) * np.sin(az)
        y = r * np.cos(elev) * np.cos(az)
        z = r * np.sin(elev)
        pts.append(np.stack([x, y, z, rng.integers(0, 256, size=n), np.full(n, ring)], axis=1))
    for cx, cy in [(2.0, 12.0), (-5.0, 20.0), (8.0, 35.0), (0.0, -15.0)]:
        n = 50
        pts.append(
            np.stack(
                [cx + rng.uniform(-0.9, 0.9, n), cy + rng.uniform(-2.2, 2.2, n), rng.uniform(-1.6, 0.0, n), rng.integers(20, 241, n), rng.integers(0, 32, n)],
                axis=1,
            )
        )
    p = np.concatenate(pts)
    p[:, :3] = np.round(p[:, :3] * 64.0) / 64.0
    p = p.astype(np.float32)
    # Keep the vectors robust to a last-ulp difference in the camera matrix: no
    # forward-projected point within 1e-6 px of a pixel boundary.
    cam = geometry.transform_points(geometry.lidar_to_camera(geometry.Camera.RIGHT), p[:, :3].astype(np.float64))
    uv, _ = geometry.project_points(geometry.CAMERA_RIGHT_INTRINSICS, cam)
    frac = np.abs(uv - np.round(uv))
    return p[np.all(frac > 1e-6, axis=1)]


def lidar_raster_vectors() -> dict:
    """Rasterisation cases: points and the sparse nonzero pixels of both images."""
    params = raster.DEFAULT
    hand, notes = _hand_points()
    scan = _scan_points(np.random.default_rng(32))
    cases = []
    for name, what, pts, pt_notes in [
        ("hand_placed", "one point per rule (see point_notes)", hand, notes),
        ("synthetic_scan", "seeded 32-ring scan with ground, obstacles, out-of-range returns", scan, None),
    ]:
        bev = raster.lidar_bev(pts, params)
        fwd = raster.lidar_forward(pts, params)
        case = {
            "name": name,
            "description": what,
            "points": [[float(v) if np.isfinite(v) else None for v in row[:4]] + [int(row[4])] for row in pts],
        }
        if pt_notes is not None:
            case["point_notes"] = pt_notes
        case["expected"] = {"bev": raster.sparse(bev), "forward": raster.sparse(fwd)}
        cases.append(case)
    return {
        "description": (
            "Lidar rasterisation reference (rules in models/ecofusion_models/raster.py). points: [x, y, z, intensity, "
            "ring] lidar frame, each exactly a float32 (use them as f32, widen to f64 for all arithmetic; null stands "
            "for NaN, which JSON cannot write). expected.bev / expected.forward: every nonzero pixel as [row, col, value] in "
            "row-major order; all other pixels are 0. Images: BEV bev_size_px (w, h), forward forward_size_px (w, h) "
            "uint8 single channel. Must match bit for bit."
        ),
        "params": params.to_json(),
        "cases": cases,
    }


# ---------------------------------------------------------------------------
# BEV box -> camera projection
# ---------------------------------------------------------------------------


def _place(x_m: float, y_m: float, w_m: float, l_m: float) -> list[float]:
    """RADIATE position [x, y, w, h] (radar px) of a w_m x l_m footprint centred at (x_m, y_m)."""
    cx, cy = geometry.radar_m_to_px((x_m, y_m))
    w, h = w_m / geometry.RADAR_M_PER_PX, l_m / geometry.RADAR_M_PER_PX
    return [cx - w / 2.0, cy - h / 2.0, w, h]


def projection_vectors() -> dict:
    """BEV boxes and their pseudo-3D camera boxes, plus the transforms and a few point projections."""
    boxes = [
        ("car_ahead_20m", _place(0.0, 20.0, 1.8, 4.5), 0.0, 1),
        ("car_ahead_20m_rotated_30", _place(0.0, 20.0, 1.8, 4.5), 30.0, 1),
        ("van_ahead_left_12m", _place(-3.5, 12.0, 2.0, 5.2), 0.0, 2),
        ("truck_far_60m_rotated_-80", _place(4.0, 60.0, 2.5, 9.0), -80.0, 3),
        ("bus_right_25m", _place(6.0, 25.0, 2.6, 11.0), 5.0, 4),
        ("motorbike_8m", _place(1.0, 8.0, 0.8, 2.0), 12.5, 5),
        ("bicycle_15m_crossing", _place(-2.0, 15.0, 0.6, 1.8), 90.0, 6),
        ("pedestrian_5m", _place(0.5, 5.0, 0.6, 0.6), 0.0, 7),
        ("group_of_pedestrians_10m_right", _place(3.0, 10.0, 2.0, 1.5), 45.0, 8),
        ("car_very_far_95m", _place(0.0, 95.0, 1.8, 4.5), 0.0, 1),
        ("car_behind", _place(0.0, -20.0, 1.8, 4.5), 0.0, 1),
        ("car_far_right_out_of_view", _place(60.0, 5.0, 1.8, 4.5), 0.0, 1),
        ("car_straddling_camera_plane_right", _place(2.5, 1.0, 1.8, 4.5), 0.0, 1),
        ("car_partly_out_of_view_left", _place(-9.0, 10.0, 1.8, 4.5), 0.0, 1),
        ("car_beside_left_out_of_view", _place(-3.0, 0.0, 1.8, 4.5), 0.0, 1),
        ("bus_close_4m_fills_the_image", _place(0.0, 4.0, 2.6, 3.0), 0.0, 4),
    ]
    cases = []
    for name, pos, rot, label in boxes:
        height = geometry.CLASS_HEIGHT_M[label]
        for cam in geometry.Camera:
            b = geometry.bev_box_to_camera(pos, rot, height, cam)
            cases.append(
                {
                    "name": f"{name}/{cam.value}",
                    "position": pos,
                    "rotation_deg": rot,
                    "label": label,
                    "height_m": height,
                    "camera": cam.value,
                    "corners_px": [list(c) for c in geometry.bev_box_corners(pos, rot)],
                    "aabb_px": list(geometry.bev_aabb(pos, rot)),
                    "expected": None if b is None else list(b),
                }
            )
    points = []
    for cam in geometry.Camera:
        for p in [(0.0, 10.0, 0.0), (3.0, 20.0, -1.7), (-5.0, 8.0, 1.0), (0.2, 0.05, 0.0), (0.0, -5.0, 0.0), (30.0, 10.0, 0.5)]:
            pc = geometry.transform_point(geometry.radar_to_camera(cam), p)
            uv = geometry.project(cam.intrinsics, pc)
            points.append({"camera": cam.value, "radar_m": list(p), "camera_m": list(pc), "pixel": None if uv is None else list(uv)})
    return {
        "description": (
            "BEV box -> camera box reference (port of shared-types/src/calib.rs in models/ecofusion_models/geometry.py). "
            "position [x, y, w, h] radar px, rotation_deg, height_m (class height of label), camera; corners_px: the "
            "footprint corners (bev_box_corners), aabb_px: their axis-aligned bounds (the BEV branches' target box); "
            "expected: [x1, y1, x2, y2] camera px or null when not in view. points: radar-frame points through "
            "radar_to_camera and project (null: behind the near plane). transforms: row-major 4x4. geometry: the "
            "constants of models/ecofusion_models/geometry.py, which equal those of shared-types/src/calib.rs."
        ),
        "geometry": {
            "radar_m_per_px": geometry.RADAR_M_PER_PX,
            "radar_centre_px": geometry.RADAR_CENTRE_PX,
            "radar_size_px": geometry.RADAR_SIZE_PX,
            "lidar_bev_cell_m": geometry.LIDAR_BEV_CELL_M,
            "ground_z_m": geometry.GROUND_Z_M,
            "camera_width": geometry.CAMERA_WIDTH,
            "camera_height": geometry.CAMERA_HEIGHT,
            "near_plane_m": geometry.NEAR_PLANE_M,
        },
        "tolerance": {"pixel": 1e-9, "matrix": 1e-15},
        "transforms": {
            "radar_to_camera_left": geometry.radar_to_camera(geometry.Camera.LEFT),
            "radar_to_camera_right": geometry.radar_to_camera(geometry.Camera.RIGHT),
            "lidar_to_camera_left": geometry.lidar_to_camera(geometry.Camera.LEFT),
            "lidar_to_camera_right": geometry.lidar_to_camera(geometry.Camera.RIGHT),
        },
        "points": points,
        "cases": cases,
    }


def _annotated(oid: int, class_name: str, x_m: float, y_m: float, w_m: float, l_m: float, rot: float = 0.0) -> dict:
    return {"id": oid, "class_name": class_name, "position": _place(x_m, y_m, w_m, l_m), "rotation": rot}


def _seen(a: dict, visible_fraction: float) -> dict:
    """The camera truth of annotated object ``a`` as the simulator writes it (its box projected, float32)."""
    label = geometry.CLASS_NAMES.index(a["class_name"]) + 1
    b = geometry.bev_box_to_camera(a["position"], a["rotation"], groundtruth.class_height_m(label), geometry.Camera.RIGHT)
    assert b is not None, a
    return {"id": a["id"], "class_name": a["class_name"], "bbox": [float(np.float32(v)) for v in b], "visible_fraction": visible_fraction}


def camera_truth_vectors() -> dict:
    """RADIATE's right-camera ground truth (:mod:`groundtruth`): annotated objects, camera truth, expected boxes."""
    car = _annotated(1, "car", 0.0, 20.0, 1.8, 4.5)
    van = _annotated(2, "van", -3.5, 14.0, 2.0, 5.2, 10.0)
    # A car straight behind the first one, in its radar shadow: the camera sees its roof, the radar does not.
    shadowed = _annotated(3, "car", 0.3, 32.0, 1.8, 4.5)
    # A truck beyond the radar's range (100 m): not annotated, but the camera sees it.
    beyond = _annotated(4, "truck", 2.0, 104.0, 2.5, 9.0)
    far_ped = _annotated(5, "pedestrian", 1.0, 70.0, 0.6, 0.6)
    behind = _annotated(6, "bus", 0.0, -15.0, 2.6, 11.0)
    bike = _annotated(7, "bicycle", -2.0, 9.0, 0.6, 1.8, 90.0)
    cases = [
        ("real_radiate_no_sensor_truth", [car, van, far_ped, behind], None),
        ("all_seen_unoccluded", [car, van, bike], [_seen(car, 1.0), _seen(van, 0.93), _seen(bike, 0.6)]),
        ("radar_shadowed_object_is_difficult", [car, van], [_seen(car, 1.0), _seen(van, 1.0), _seen(shadowed, 0.35)]),
        ("object_beyond_radar_range_is_difficult", [car], [_seen(car, 1.0), _seen(beyond, 1.0)]),
        # Fog hides the van from the camera image, not from the geometry: the camera truth still lists it
        # unoccluded, and it stays a counted box (missing it is the camera's loss).
        ("fog_hidden_object_stays_counted", [car, van], [_seen(car, 1.0), _seen(van, 1.0)]),
        ("mostly_occluded_annotated_object_is_difficult", [car, van], [_seen(car, 1.0), _seen(van, 0.3)]),
        ("visible_fraction_exactly_half_is_counted", [car, van], [_seen(car, 1.0), _seen(van, 0.5)]),
        ("annotated_object_the_camera_does_not_see_is_difficult", [car, van], [_seen(car, 1.0)]),
        ("tiny_projected_box_is_difficult", [far_ped, car], [_seen(far_ped, 1.0), _seen(car, 1.0)]),
        ("behind_the_camera_is_dropped", [behind, car], [_seen(car, 1.0)]),
        ("empty_frame", [], []),
    ]
    out = []
    for name, annotated, truth in cases:
        expected = groundtruth.camera_ground_truth(annotated, truth)
        out.append({"name": name, "annotated": annotated, "camera_truth": truth, "expected": expected})
    by_name = {c["name"]: c["expected"] for c in out}
    # The generator's own preconditions: each case shows the rule it is named for.
    assert [b["difficult"] for b in by_name["radar_shadowed_object_is_difficult"]] == [False, False, True]
    assert [b["difficult"] for b in by_name["object_beyond_radar_range_is_difficult"]] == [False, True]
    assert [b["difficult"] for b in by_name["fog_hidden_object_stays_counted"]] == [False, False]
    assert [b["difficult"] for b in by_name["mostly_occluded_annotated_object_is_difficult"]] == [False, True]
    assert [b["difficult"] for b in by_name["annotated_object_the_camera_does_not_see_is_difficult"]] == [False, True]
    assert [b["difficult"] for b in by_name["tiny_projected_box_is_difficult"]] == [True, False]
    assert [b["id"] for b in by_name["behind_the_camera_is_dropped"]] == [1]
    assert [b["difficult"] for b in by_name["real_radiate_no_sensor_truth"]] == [False, False, True]
    return {
        "description": (
            "RADIATE's right-camera ground truth (models/ecofusion_models/groundtruth.py, "
            "radiate/src/ground_truth.rs). annotated: one radar frame's annotations (position [x, y, w, h] "
            "radar px, rotation degrees); camera_truth: the synchronised right-camera frame's sensor truth (bbox "
            "[x1, y1, x2, y2] px, visible_fraction), null for real RADIATE; expected: boxes in order (annotated "
            "objects projected with the class height, then objects only the camera truth holds), label 1..8, "
            "difficult as the definition says."
        ),
        "tolerance_px": 1e-3,
        "cases": out,
    }


# ---------------------------------------------------------------------------
# The per-cycle decision
# ---------------------------------------------------------------------------


def _decide_case(name: str, why: str, configs: list[list[int]], losses, energy, latency=None, gated=(), available=None,
                 time_left_ms=None, gamma=decide.GAMMA, lambda_e=decide.LAMBDA_E) -> dict:
    """One decision case and :func:`decide.decide`'s answer (``null`` loss: no prediction)."""
    from . import manifest as mf

    ls = [math.nan if v is None else float(np.float32(v)) for v in losses]
    sensors = [mf.configuration_sensors(c) for c in configs]
    d = decide.decide(ls, energy, sensors, latency, gated, available, math.inf if time_left_ms is None else time_left_ms,
                      gamma, lambda_e)
    return {
        "name": name,
        "why": why,
        "configurations": configs,
        "losses": [None if math.isnan(v) else v for v in ls],
        "energy_j": [float(v) for v in energy],
        "latency_ms": None if latency is None else [float(v) for v in latency],
        "gated": sorted(gated),
        "available": None if available is None else sorted(available),
        "time_left_ms": time_left_ms,
        "gamma": gamma,
        "lambda_e": lambda_e,
        "chosen": d.chosen,
        "best": d.best,
        "candidates": d.candidates,
        "excluded": d.excluded,
        "wanted": d.wanted,
    }


def decide_vectors() -> dict:
    """Decision cases: hand-made ones for every rule and tie, then random ones over the full Φ."""
    from . import manifest as mf

    R, CL, CR, L, CB, CLI, RL = range(7)
    lf = mf.LATE_FUSION
    cases = [
        _decide_case("lowest_objective", "λ_E 1: the cheapest of the candidates", [[R], [CR]], [1.0, 1.2], [0.95, 0.94],
                     gamma=0.5, lambda_e=1.0),
        _decide_case("gamma_zero", "γ 0: only φ' is a candidate", [[R], [CR], lf], [1.3, 1.6, 1.0], [0.954, 0.945, 3.798],
                     gamma=0.0, lambda_e=0.99),
        _decide_case("objective_tie_lower_loss", "equal objectives (0.5·1 + 0.5·2 = 0.5·2 + 0.5·1): the lower loss, "
                     "though at the higher index", [[R], [CR]], [2.0, 1.0], [1.0, 2.0], gamma=1.5, lambda_e=0.5),
        _decide_case("full_tie_lower_index", "equal loss and energy: the lower index, for φ' and φ*", [[L], [R], [CR]],
                     [1.25, 1.25, 1.25], [0.9, 0.9, 0.9]),
        _decide_case("loss_tie_order", "candidates listed by loss, then index", [[R], [CL], [CR], [L]], [1.5, 1.0, 1.5, 1.0],
                     [1.0, 2.0, 0.5, 3.0], gamma=0.5, lambda_e=0.5),
        _decide_case("gamma_edge_exact", "1.5 - 1.0 = 0.5 exactly: inside γ", [[R], [CR]], [1.0, 1.5], [3.0, 0.5],
                     gamma=0.5, lambda_e=1.0),
        _decide_case("gamma_edge_float32", "float32 0.6 - float32 0.1 = 0.50000002 in float64: outside γ (a float32 "
                     "difference would round to 0.5, inside)", [[R], [CR]], [0.1, 0.6], [3.0, 0.5], gamma=0.5, lambda_e=1.0),
        _decide_case("negative_zero", "-0.0 equals 0.0: the lower index", [[R], [CR]], [0.0, -0.0], [1.0, 1.0]),
        _decide_case("gated", "lidar gated: its configurations excluded; the choice without gating is wanted",
                     [[L], [R], [RL]], [0.5, 1.0, 0.4], [1.0, 0.95, 1.2], gated={"lidar"},
                     available={"radar", "camera_left", "camera_right"}),
        _decide_case("stale", "no fresh radar frame: its configurations excluded, also from wanted", [[R], [CR], [RL]],
                     [0.5, 1.0, 0.4], [0.95, 0.94, 1.2], available={"camera_left", "camera_right", "lidar"}),
        _decide_case("gated_before_stale", "a gated sensor is also not fresh: the reason is gated", [[L], [R]], [0.5, 1.0],
                     [1.0, 1.0], gated={"lidar"}, available={"radar"}),
        _decide_case("no_prediction", "no finite loss: not a candidate", [[R], [CR], lf], [None, 1.2, 1.0], [0.95, 0.94, 3.8]),
        _decide_case("over_budget", "late fusion needs 87.8 ms, 50 are left", [[R], [RL], lf], [1.3, 1.1, 1.0],
                     [0.954, 1.43, 3.798], latency=[21.9, 27.1, 87.8], time_left_ms=50.0, gamma=0.0, lambda_e=0.0),
        _decide_case("nothing_fits", "5 ms left: nothing feasible, nothing chosen", [[R], [CR]], [1.0, 1.2], [0.95, 0.94],
                     latency=[21.9, 21.6], time_left_ms=5.0),
        _decide_case("all_gated", "every sensor a configuration needs gated: nothing chosen, one still wanted",
                     [[R], [L]], [1.0, 0.5], [0.95, 1.0], gated={"radar", "lidar"}, available=set()),
    ]
    # Random cycles over the full Φ with the px2 profile: float32 losses with repeats (ties),
    # random gating and staleness, and the deadline's time left after a gate's stems.
    rng = np.random.default_rng(20261217)
    phi = mf.all_configurations()
    p2 = mf.px2_energy()
    from .nets import BRANCH_INPUTS, BRANCHES, FEATURES

    def cost(c: list[int], what: str) -> float:
        # Sorted: a set's order follows string hashing, which changes per run, and float sums with it.
        keys = sorted({k for b in c for k in BRANCH_INPUTS[BRANCHES[b]]})
        return float(sum(p2["stems"][FEATURES[k][0]][what] for k in keys) + sum(p2["branches"][BRANCHES[b]][what] for b in c))

    energy = [cost(c, "energy_j") for c in phi]
    latency = [cost(c, "latency_ms") for c in phi]
    sensors_all = sorted(mf.SENSORS)
    for k in range(12):
        levels = np.round(rng.uniform(0.2, 2.0, 6), 3)
        losses = rng.choice(levels, len(phi)).astype(np.float32).tolist()
        gated = {s for s in sensors_all if rng.random() < 0.2}
        available = {s for s in sensors_all if s not in gated and rng.random() < 0.85}
        cases.append(_decide_case(
            f"random_{k}", "random losses (six levels: many ties), gating, staleness and time left", phi, losses, energy,
            latency=latency, gated=gated, available=available, time_left_ms=float(np.round(rng.uniform(20.0, 100.0), 1)),
            gamma=float(rng.choice([0.0, 0.25, 0.5, 1.0])), lambda_e=float(rng.choice([0.0, 0.01, 0.5, 1.0])),
        ))
    return {
        "description": (
            "The per-cycle decision (docs/design.md §5 steps 4-5) as ecofusion_models.decide.decide and the service's "
            "optimize::decide make it. Per configuration (branch indices radar 0, camera_left 1, camera_right 2, lidar 3, "
            "camera_both 4, camera_lidar 5, radar_lidar 6), in this order: excluded 'gated' if it needs a gated sensor, "
            "else 'stale' if it needs a sensor not in 'available' (null: every sensor), else 'no_prediction' if its loss "
            "is null, else 'over_budget' if latency_ms (null: 0) exceeds time_left_ms (null: no deadline). Losses are "
            "float32 values, compared in float64. best = the feasible configuration of lowest loss (ties: lower index); "
            "'outside_gamma' if loss - loss[best] > gamma; candidates by ascending loss, then index; chosen = lowest "
            "(1 - lambda_e)*loss + lambda_e*energy_j (ties: lower loss, then lower index); -0.0 equals 0.0; wanted = "
            "chosen with gated empty and available joined by gated. defaults: the service's γ and λ_E."
        ),
        "defaults": {"gamma": decide.GAMMA, "lambda_e": decide.LAMBDA_E},
        "cases": cases,
    }


#: Each vector file and the function that builds it.
BUILDERS: dict[str, Callable[[], dict]] = {
    "wbf.json": wbf_vectors,
    "fusion_loss.json": fusion_loss_vectors,
    "lidar_raster.json": lidar_raster_vectors,
    "projection.json": projection_vectors,
    "camera_truth.json": camera_truth_vectors,
    "decide.json": decide_vectors,
}


_FLAT_LIST = re.compile(r"\[\s*([^\[\]{}\"]*?)\s*\]")


def render(doc: dict) -> str:
    """The exact text written for a vector document (stable across runs).

    Indented JSON with innermost lists of numbers on one line. Strictly valid
    JSON: ``allow_nan=False``, so a non-finite value is a generator bug.
    """
    text = json.dumps(doc, indent=1, allow_nan=False)
    text = _FLAT_LIST.sub(lambda m: "[" + re.sub(r"\s*\n\s*", " ", m.group(1)) + "]", text)
    return text + "\n"


def generate(out_dir: Path = DEFAULT_DIR) -> list[Path]:
    """Writes every vector file into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for fname, build in BUILDERS.items():
        p = out_dir / fname
        text = render(build())
        p.write_text(text)
        log.info("wrote %s (%d bytes)", p, len(text))
        paths.append(p)
    return paths


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", nargs="?", type=Path, default=DEFAULT_DIR)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for p in generate(args.out_dir):
        print(f"{p}: {p.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
