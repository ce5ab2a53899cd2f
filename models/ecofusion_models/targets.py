"""Gate training targets: every branch on every frame, every configuration fused and scored.

For one frame: run the seven branches, bring their boxes into the right camera's frame
(BEV branches through the pseudo-3D projection with class heights, docs/design.md §5 step 6),
fuse each configuration of Φ with weighted boxes fusion and score the result with the
fusion loss against the frame's right-camera ground truth. The result, ``[|Φ|]`` losses
per frame, is what the deep and attention gates learn to predict, what the knowledge
table is derived from, and what the loss-based (oracle) gate reports.

>>> import numpy as np
>>> from ecofusion_models.fusion import Detections
>>> dets = {b: Detections.empty() for b in BRANCHES}
>>> dets["camera_right"] = Detections([[10., 10., 50., 50.]], [0.9], [1])
>>> losses = configuration_losses(dets, np.array([[10., 10., 50., 50.]]), np.array([1]), None, [[2], [0]])
>>> [round(float(v), 4) for v in losses]
[0.1054, 2.9957]
"""

from __future__ import annotations

import logging
from typing import Sequence

import numpy as np
import torch

from . import fusion
from .fusion import Detections
from .nets import BRANCH_FRAME, BRANCHES, EcoFusionNet

log = logging.getLogger(__name__)


def to_camera(branch: str, boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray) -> Detections:
    """A branch's native-frame output -> :class:`Detections` in right-camera pixels.

    Camera-frame branches pass through; BEV boxes go through
    :func:`ecofusion_models.fusion.branch_to_camera` (the pseudo-3D projection the
    service uses), boxes out of view are dropped.
    """
    dets = Detections(
        np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
        np.asarray(scores, dtype=np.float64).reshape(-1),
        np.asarray(labels, dtype=np.int64).reshape(-1),
    )
    return fusion.branch_to_camera(BRANCH_FRAME[branch], dets)


@torch.no_grad()
def run_branches(net: EcoFusionNet, feats: dict[str, torch.Tensor]) -> list[dict[str, Detections]]:
    """Every branch on a batch of stem features -> per image, branch -> camera-frame detections."""
    n = next(iter(feats.values())).shape[0]
    out: list[dict[str, Detections]] = [{} for _ in range(n)]
    for b in BRANCHES:
        br = net.branches[b]
        for i, (boxes, scores, labels) in enumerate(br.detect(net.branch_feats(b, feats))):
            out[i][b] = to_camera(b, boxes.numpy(), scores.numpy(), labels.numpy())
    return out


def fuse(dets: dict[str, Detections], config: Sequence[int]) -> Detections:
    """Weighted boxes fusion of the branches of one configuration (docs/design.md §5 parameters)."""
    return fusion.weighted_boxes_fusion([dets[BRANCHES[b]] for b in config])


def configuration_losses(
    dets: dict[str, Detections],
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    gt_difficult: np.ndarray | None,
    configs: Sequence[Sequence[int]],
) -> np.ndarray:
    """The fusion loss of every configuration, ``float32 [len(configs)]``."""
    out = np.empty(len(configs), dtype=np.float32)
    for i, c in enumerate(configs):
        out[i] = fusion.fusion_loss(fuse(dets, c), gt_boxes, gt_labels, gt_difficult=gt_difficult).total
    return out
