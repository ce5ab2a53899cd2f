"""Score calibration of the detector branches (Platt scaling, fitted on validation frames).

Faster R-CNN's class scores come from a softmax trained on sampled RoIs (a quarter of
them positive), so at test time, where most proposals are background, they are
overconfident: on the validation frames of the reference pack's first run a branch's
mean score was 0.25 to 0.33 while only 6 to 10 % of its detections were correct. The
fusion loss (docs/design.md §5) charges ``-ln(1 - s)`` per false positive and ``-ln(s)`` per
true positive, which a calibrated score minimises, and weighted boxes fusion averages
the scores of different branches, which only makes sense when a score means the same
thing in every branch. Calibration makes both hold.

Per branch, two numbers ``(a, b)``: ``s' = sigmoid(a * logit(s) + b)``, a monotone map
(``a`` is kept positive), so each branch's own ranking, and with it its mAP, is unchanged.
They are fitted by logistic regression of "this detection is a true positive" on
``logit(s)``, where a true positive is what the fusion loss counts as one: matched
(greedily by score, IoU at least 0.5, in the right camera's frame) to a non-difficult
ground-truth box of its class. Detections matched to difficult boxes are left out, as
the loss leaves them out. The map lives inside the branch
(:class:`ecofusion_models.nets.branches.DetBranch`'s ``score_calibration`` buffer), so
the exported ONNX graph and the Rust service see calibrated scores without knowing it.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> z = rng.normal(size=4000)
>>> s = 1 / (1 + np.exp(-z))                                  # the branch's raw scores
>>> y = rng.random(4000) < 1 / (1 + np.exp(-(0.5 * z - 2)))    # truth: a = 0.5, b = -2
>>> fit = fit_platt(s, y)
>>> abs(fit.a - 0.5) < 0.1, abs(fit.b + 2.0) < 0.2, fit.used
(True, True, True)
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Iterable, Sequence

import numpy as np
import torch

from . import fusion
from .fusion import Detections

log = logging.getLogger(__name__)

#: Fewer true positives than this (or as many false ones) in the validation detections:
#: too little to fit on, the branch keeps its raw scores (identity map).
MIN_EXAMPLES = 20
#: Bounds on the fitted slope and offset; the slope stays positive so the map is monotone.
A_RANGE = (0.05, 5.0)
B_RANGE = (-8.0, 8.0)
#: Scores are clamped to ``[EPS, 1 - EPS]`` before the logit (the branch does the same).
EPS = 1e-6


@dataclass(frozen=True)
class PlattFit:
    """One branch's map ``s' = sigmoid(a * logit(s) + b)`` and what it was fitted on."""

    a: float
    b: float
    #: Validation detections used and the share of them that were true positives.
    detections: int
    tp_rate: float
    #: Mean raw score and mean calibrated score over those detections.
    mean_score: float
    mean_calibrated: float
    #: False when there was too little to fit on and the identity map is used.
    used: bool

    @staticmethod
    def identity(detections: int = 0, tp_rate: float = float("nan"), mean_score: float = float("nan")) -> "PlattFit":
        """The map that leaves scores as they are."""
        return PlattFit(1.0, 0.0, detections, tp_rate, mean_score, mean_score, False)

    def to_dict(self) -> dict:
        """JSON-friendly form (provenance)."""
        return asdict(self)


def logit(s: np.ndarray) -> np.ndarray:
    """``ln(s / (1 - s))`` of scores clamped to ``[EPS, 1 - EPS]``."""
    s = np.clip(np.asarray(s, dtype=np.float64), EPS, 1 - EPS)
    return np.log(s / (1 - s))


def apply(scores: np.ndarray, a: float, b: float) -> np.ndarray:
    """The map on an array of scores (float64)."""
    return 1.0 / (1.0 + np.exp(-(a * logit(scores) + b)))


def fit_platt(scores: Sequence[float], is_tp: Sequence[bool]) -> PlattFit:
    """Logistic regression of ``is_tp`` on ``logit(scores)``; identity when there is too little data."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(is_tp, dtype=np.float64).reshape(-1)
    if s.shape != y.shape:
        raise ValueError(f"{s.size} scores but {y.size} labels")
    n_pos = int(y.sum())
    if n_pos < MIN_EXAMPLES or s.size - n_pos < MIN_EXAMPLES:
        return PlattFit.identity(int(s.size), float(y.mean()) if s.size else float("nan"), float(s.mean()) if s.size else float("nan"))
    z = torch.from_numpy(logit(s))
    t = torch.from_numpy(y)
    p = torch.tensor([1.0, 0.0], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([p], max_iter=200, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(p[0] * z + p[1], t)
        loss.backward()
        return loss

    opt.step(closure)
    a = float(np.clip(float(p[0].detach()), *A_RANGE))
    b = float(np.clip(float(p[1].detach()), *B_RANGE))
    return PlattFit(a, b, int(s.size), float(y.mean()), float(s.mean()), float(apply(s, a, b).mean()), True)


def true_positives(dets: Detections, gt_boxes: np.ndarray, gt_labels: np.ndarray, gt_difficult: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Per detection: whether the fusion loss counts it as a true positive, and whether it counts at all.

    Uses :func:`ecofusion_models.fusion.fusion_loss`'s own matching, so the labels are
    exactly the loss's; a detection matched to a difficult box does not count.
    """
    gt_labels = np.asarray(gt_labels).reshape(-1)
    difficult = np.zeros(len(gt_labels), bool) if gt_difficult is None else np.asarray(gt_difficult, bool).reshape(-1)
    tp = np.zeros(len(dets), dtype=bool)
    counts = np.ones(len(dets), dtype=bool)
    if len(dets) == 0:
        return tp, counts
    for i, j, _ in fusion.fusion_loss(dets, gt_boxes, gt_labels, gt_difficult=difficult).matches:
        if difficult[j]:
            counts[i] = False
        else:
            tp[i] = int(dets.labels[i]) == int(gt_labels[j])
    return tp, counts


def fit_branches(frames: Iterable[tuple[dict[str, Detections], tuple[np.ndarray, np.ndarray, np.ndarray]]], branches: Sequence[str]) -> dict[str, PlattFit]:
    """One :class:`PlattFit` per branch from ``(camera-frame detections per branch, ground truth)`` pairs."""
    scores: dict[str, list[np.ndarray]] = {b: [] for b in branches}
    labels: dict[str, list[np.ndarray]] = {b: [] for b in branches}
    for dets, (gb, gl, gd) in frames:
        for b in branches:
            tp, counts = true_positives(dets[b], gb, gl, gd)
            scores[b].append(np.asarray(dets[b].scores)[counts])
            labels[b].append(tp[counts])
    out = {}
    for b in branches:
        s = np.concatenate(scores[b]) if scores[b] else np.zeros(0)
        y = np.concatenate(labels[b]) if labels[b] else np.zeros(0, bool)
        out[b] = fit_platt(s, y)
        f = out[b]
        log.info(
            "calibration %s: %d detections, %.1f%% true, mean score %.3f -> %.3f (a %.3f, b %.3f%s)",
            b, f.detections, 100 * f.tp_rate, f.mean_score, f.mean_calibrated, f.a, f.b, "" if f.used else ", too few examples: identity",
        )
    return out
