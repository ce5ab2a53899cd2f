"""Late fusion of branch outputs and the fusion loss (docs/design.md §5).

Three things live here, each mirrored by the Rust service and checked against
the shared test vectors (``models/testvectors/wbf.json`` and
``fusion_loss.json``):

- :func:`weighted_boxes_fusion`: ``ensemble_boxes.weighted_boxes_fusion`` with
  the parameters of docs/design.md §5 (``iou_thr`` 0.4, ``skip_box_thr`` 0.01, ``conf_type``
  ``'avg'``), on boxes in right-camera pixels normalised by the right camera's
  image size (672 x 376) and returned in pixels.
- :func:`branch_to_camera`: a branch's output in its own frame -> the
  ``camera_right`` frame (BEV branches go through the pseudo-3D projection of
  :func:`ecofusion_models.geometry.bev_box_to_camera`).
- :func:`fusion_loss`: the score of a fused output against ground truth.

Fusion loss, exactly (docs/design.md §5 states the same rules):

1. Detections are visited by descending score (ties: lower index first). Each
   is matched to the not-yet-matched ground-truth box of highest IoU (ties:
   lower index first) if that IoU is at least 0.5. Matching ignores the class.
2. Classification term, per matched pair of the right class ``-ln(s)``; per
   ground truth left unmatched or matched by a detection of another class
   ``-ln(0.05)``; per unmatched detection ``-ln(1 - s)``. Scores are clamped to
   ``[SCORE_EPS, 1 - SCORE_EPS]`` (``SCORE_EPS`` = 1e-6) before the logarithm,
   so a score of exactly 0 or 1 costs at most ``-ln(1e-6)`` = 13.8155 instead
   of infinity.
3. Regression term, per matched pair (whatever the classes): smooth-L1 with
   beta 1/9 summed over the four coordinates, each divided by the image width
   (x1, x2) or height (y1, y2) first.
4. Loss = (classification + regression) / max(1, number of ground-truth boxes).

``difficult`` ground truth (PASCAL VOC): such a box takes part in matching,
but neither it nor a detection matched to it contributes any term, and it is
not counted in the divisor. Without difficult flags every box counts.

IoU is the continuous one (no +1 pixel): ``inter / (area_a + area_b - inter)``,
0 when the union is empty.

>>> import numpy as np
>>> det = Detections(np.array([[10., 10., 50., 50.]]), np.array([0.9]), np.array([1]))
>>> fused = weighted_boxes_fusion([det, det])
>>> [round(float(v), 3) for v in fused.boxes[0]], round(float(fused.scores[0]), 3)
([10.0, 10.0, 50.0, 50.0], 0.9)
>>> round(fusion_loss(fused, np.array([[10., 10., 50., 50.]]), np.array([1])).total, 4)
0.1054
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from ensemble_boxes import weighted_boxes_fusion as _ensemble_wbf

from . import geometry

log = logging.getLogger(__name__)

#: Right-camera image size (width, height), px: the frame every fused box is in.
CAMERA_SIZE: tuple[int, int] = (geometry.CAMERA_WIDTH, geometry.CAMERA_HEIGHT)
#: WBF: a box joins a cluster only if its IoU with the cluster's fused box is strictly above this.
IOU_THR = 0.4
#: WBF: boxes whose (unweighted) score is below this are dropped before fusion.
SKIP_BOX_THR = 0.01
#: WBF confidence type.
CONF_TYPE = "avg"
#: Fusion loss: a detection matches a ground-truth box at IoU at least this.
MATCH_IOU = 0.5
#: Fusion loss: the score a missed (or misclassified) ground-truth box is charged as, ``-ln(0.05)``.
MISS_SCORE = 0.05
#: Fusion loss: smooth-L1 beta on normalised coordinates.
SMOOTH_L1_BETA = 1.0 / 9.0
#: Fusion loss: scores are clamped to ``[SCORE_EPS, 1 - SCORE_EPS]`` before taking logarithms.
SCORE_EPS = 1e-6


class FusionError(ValueError):
    """Malformed input to fusion or the fusion loss (the message names the field and index)."""


@dataclass
class Detections:
    """Boxes ``[N, 4]`` (x1, y1, x2, y2, pixels), scores ``[N]``, labels ``[N]`` (1..8).

    >>> d = Detections.empty()
    >>> len(d)
    0
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)
        self.scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        self.labels = np.asarray(self.labels).reshape(-1)
        if self.labels.size and not np.all(np.isfinite(self.labels.astype(np.float64))):
            raise FusionError("labels: not finite")
        if self.labels.size and np.any(self.labels.astype(np.float64) != np.round(self.labels.astype(np.float64))):
            raise FusionError(f"labels: not integers: {self.labels.tolist()}")
        self.labels = self.labels.astype(np.int64)
        n = self.boxes.shape[0]
        if self.scores.shape[0] != n or self.labels.shape[0] != n:
            raise FusionError(f"{n} boxes but {self.scores.shape[0]} scores and {self.labels.shape[0]} labels")

    @staticmethod
    def empty() -> "Detections":
        """No detections."""
        return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64))

    def __len__(self) -> int:
        return self.boxes.shape[0]

    def to_json(self) -> dict:
        """Plain lists (for test vectors and logs)."""
        return {
            "boxes": self.boxes.tolist(),
            "scores": self.scores.tolist(),
            "labels": self.labels.tolist(),
        }


def _check_boxes(boxes: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(boxes)):
        i = int(np.argwhere(~np.isfinite(boxes))[0][0])
        raise FusionError(f"{what}[{i}]: non-finite coordinate {boxes[i].tolist()}")
    bad = (boxes[:, 2] < boxes[:, 0]) | (boxes[:, 3] < boxes[:, 1])
    if np.any(bad):
        i = int(np.argmax(bad))
        raise FusionError(f"{what}[{i}]: x2 < x1 or y2 < y1 in {boxes[i].tolist()}")


def weighted_boxes_fusion(
    branch_outputs: Sequence[Detections],
    image_size: tuple[int, int] = CAMERA_SIZE,
    weights: Sequence[float] | None = None,
    iou_thr: float = IOU_THR,
    skip_box_thr: float = SKIP_BOX_THR,
    conf_type: str = CONF_TYPE,
) -> Detections:
    """Fuses the branches' detections (all in the same ``image_size`` frame, pixels).

    Boxes are divided by (width, height, width, height), fused by
    ``ensemble_boxes.weighted_boxes_fusion`` (which clips them to [0, 1] and
    drops zero-area ones) and multiplied back. ``weights`` default to 1 per
    branch. The result is sorted by descending score.

    >>> a = Detections([[0, 0, 100, 100]], [0.8], [1])
    >>> b = Detections([[10, 0, 110, 100]], [0.6], [1])
    >>> f = weighted_boxes_fusion([a, b])
    >>> len(f), round(float(f.scores[0]), 3), f.labels.tolist()
    (1, 0.7, [1])
    """
    w, h = image_size
    if w <= 0 or h <= 0:
        raise FusionError(f"image_size {image_size}: must be positive")
    if weights is not None and len(weights) != len(branch_outputs):
        raise FusionError(f"{len(weights)} weights for {len(branch_outputs)} branches")
    scale = np.array([w, h, w, h], dtype=np.float64)
    boxes_list, scores_list, labels_list = [], [], []
    for t, d in enumerate(branch_outputs):
        _check_boxes(d.boxes, f"branch {t} boxes")
        if not np.all(np.isfinite(d.scores)):
            raise FusionError(f"branch {t} scores: not finite")
        boxes_list.append(d.boxes / scale)
        scores_list.append(d.scores)
        labels_list.append(d.labels)
    if not branch_outputs or all(len(d) == 0 for d in branch_outputs):
        return Detections.empty()
    with warnings.catch_warnings():
        # ensemble_boxes warns for every box it clips to the image or skips for
        # zero area; both are expected for boxes at the image border.
        warnings.simplefilter("ignore")
        boxes, scores, labels = _ensemble_wbf(
            boxes_list,
            scores_list,
            labels_list,
            weights=None if weights is None else list(weights),
            iou_thr=iou_thr,
            skip_box_thr=skip_box_thr,
            conf_type=conf_type,
        )
    out = Detections(np.asarray(boxes, dtype=np.float64) * scale, scores, np.asarray(labels))
    log.debug("wbf: %d branches, %d boxes in, %d out", len(branch_outputs), sum(map(len, branch_outputs)), len(out))
    return out


def branch_to_camera(frame: str, detections: Detections) -> Detections:
    """A branch's output in its own frame -> right-camera pixels (docs/design.md §5 step 6).

    ``frame`` is the branch frame (``camera_right``: returned as is; ``bev``:
    each axis-aligned radar-pixel box becomes the camera box of its pseudo-3D
    cuboid, :func:`geometry.bev_box_to_camera` with rotation 0 and the class
    height; boxes out of view or with a label outside 1..8 are dropped, the
    rest keep their order, score and label).

    >>> bev = Detections([[571.0, 448.0, 581.0, 474.0]], [0.8], [1])  # a car 20 m ahead
    >>> cam = branch_to_camera("bev", bev)
    >>> len(cam), bool(cam.boxes[0, 0] < 330.0 < cam.boxes[0, 2])
    (1, True)
    """
    from . import geometry

    if frame == "camera_right":
        return detections
    if frame != "bev":
        raise FusionError(f"branch frame {frame!r}: expected 'camera_right' or 'bev'")
    _check_boxes(detections.boxes, "bev boxes")
    out_b, out_s, out_l = [], [], []
    for b, s, lab in zip(detections.boxes, detections.scores, detections.labels):
        h = geometry.CLASS_HEIGHT_M.get(int(lab))
        if h is None:
            continue
        cam = geometry.bev_box_to_camera((b[0], b[1], b[2] - b[0], b[3] - b[1]), 0.0, h, geometry.Camera.RIGHT)
        if cam is not None:
            out_b.append(cam)
            out_s.append(s)
            out_l.append(lab)
    if not out_b:
        return Detections.empty()
    return Detections(np.array(out_b), np.array(out_s), np.array(out_l))


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix ``[len(a), len(b)]`` of x1, y1, x2, y2 boxes (continuous, no +1).

    >>> float(box_iou(np.array([[0., 0., 2., 2.]]), np.array([[1., 0., 3., 2.]]))[0, 0])
    0.3333333333333333
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    ix = np.maximum(0.0, np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]))
    iy = np.maximum(0.0, np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]))
    inter = ix * iy
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    return iou


def smooth_l1(d: np.ndarray, beta: float = SMOOTH_L1_BETA) -> np.ndarray:
    """Elementwise smooth-L1: ``0.5 d^2 / beta`` where ``|d| < beta``, else ``|d| - 0.5 beta``.

    >>> smooth_l1(np.array([0.0, 1.0])).tolist()
    [0.0, 0.9444444444444444]
    """
    ad = np.abs(d)
    return np.where(ad < beta, 0.5 * ad * ad / beta, ad - 0.5 * beta)


@dataclass
class LossBreakdown:
    """The fusion loss and its parts (all before division except ``total``)."""

    #: (classification + regression) / max(1, n_gt).
    total: float
    #: Sum of the classification terms.
    classification: float
    #: Sum of the regression terms.
    regression: float
    #: Ground-truth boxes counted in the divisor (non-difficult ones).
    n_gt: int
    #: Matched (detection index, ground-truth index, IoU), in matching order.
    matches: list[tuple[int, int, float]] = field(default_factory=list)


def _clamp_score(s: float) -> float:
    return min(max(float(s), SCORE_EPS), 1.0 - SCORE_EPS)


def fusion_loss(
    detections: Detections,
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    image_size: tuple[int, int] = CAMERA_SIZE,
    gt_difficult: np.ndarray | None = None,
) -> LossBreakdown:
    """The fusion loss of ``detections`` against ground truth (module docstring gives the exact rules).

    >>> gt = np.array([[0., 0., 100., 100.]])
    >>> fusion_loss(Detections.empty(), gt, np.array([1])).total == -math.log(MISS_SCORE)
    True
    """
    w, h = image_size
    if w <= 0 or h <= 0:
        raise FusionError(f"image_size {image_size}: must be positive")
    gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    gt_labels = np.asarray(gt_labels).reshape(-1).astype(np.int64)
    m = gt_boxes.shape[0]
    if gt_labels.shape[0] != m:
        raise FusionError(f"{m} ground-truth boxes but {gt_labels.shape[0]} labels")
    if gt_difficult is None:
        difficult = np.zeros(m, dtype=bool)
    else:
        difficult = np.asarray(gt_difficult, dtype=bool).reshape(-1)
        if difficult.shape[0] != m:
            raise FusionError(f"{m} ground-truth boxes but {difficult.shape[0]} difficult flags")
    _check_boxes(gt_boxes, "gt_boxes")
    _check_boxes(detections.boxes, "detections.boxes")
    if not np.all(np.isfinite(detections.scores)):
        raise FusionError("detections.scores: not finite")

    scale = np.array([w, h, w, h], dtype=np.float64)
    iou = box_iou(detections.boxes, gt_boxes)
    order = np.argsort(-detections.scores, kind="stable")
    gt_taken = np.zeros(m, dtype=bool)
    det_match = np.full(len(detections), -1, dtype=np.int64)
    matches: list[tuple[int, int, float]] = []
    for i in order:
        if m == 0:
            break
        cand = np.where(gt_taken, -1.0, iou[i])
        j = int(np.argmax(cand))  # first index on ties
        if cand[j] >= MATCH_IOU:
            gt_taken[j] = True
            det_match[i] = j
            matches.append((int(i), j, float(iou[i, j])))

    cls = 0.0
    reg = 0.0
    miss = -math.log(MISS_SCORE)
    for i in range(len(detections)):
        j = int(det_match[i])
        s = _clamp_score(detections.scores[i])
        if j < 0:
            cls += -math.log(1.0 - s)
        elif not difficult[j]:
            if detections.labels[i] == gt_labels[j]:
                cls += -math.log(s)
            else:
                cls += miss
            d = (detections.boxes[i] - gt_boxes[j]) / scale
            reg += float(np.sum(smooth_l1(d)))
    for j in range(m):
        if not gt_taken[j] and not difficult[j]:
            cls += miss
    n_gt = int(np.sum(~difficult))
    total = (cls + reg) / max(1, n_gt)
    return LossBreakdown(total=total, classification=cls, regression=reg, n_gt=n_gt, matches=matches)
