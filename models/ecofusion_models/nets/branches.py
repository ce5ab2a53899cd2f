"""Detector branches: ResNet-18 ``layer2 .. layer4`` + torchvision Faster R-CNN heads.

A branch takes one stem's features (single-sensor branches) or several (early-fusion
branches: concatenated and reduced with a 3x3 conv first) and returns detections in
*native* pixels of its frame: the radar's 1152 px grid for BEV branches, the right
camera's 672x376 image for camera branches. Training targets are given in the same
native pixels; the branch scales them to its model resolution itself.

>>> import torch
>>> spec = BranchGeometry("radar", 1, (64, 64), (256, 256), (4, 8, 16))
>>> b = DetBranch(spec, width=8).eval()
>>> boxes, scores, labels = b([torch.zeros(1, 8, 16, 16)])
>>> boxes.shape[1], boxes.dtype, labels.dtype
(4, torch.float32, torch.int64)
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import torch
from torch import nn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.models.detection.rpn import RegionProposalNetwork, RPNHead
from torchvision.ops import MultiScaleRoIAlign

from ..calibration import EPS as SCORE_EPS
from .blocks import init_weights, make_layer

#: Number of detector classes including background (RADIATE's eight, labels 1..=8).
NUM_CLASSES = 9


@dataclass(frozen=True)
class BranchGeometry:
    """A branch's frame: model-resolution image size, native frame size, anchor sizes.

    ``model_hw`` is the (height, width) its stems computed at; ``native_hw`` the frame its
    boxes are reported in; ``anchor_sizes`` are in model-resolution pixels.
    """

    name: str
    n_inputs: int
    model_hw: tuple[int, int]
    native_hw: tuple[int, int]
    anchor_sizes: tuple[int, ...]
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)

    def scale_xy(self) -> tuple[float, float]:
        """Native pixels per model pixel, (x, y)."""
        return (self.native_hw[1] / self.model_hw[1], self.native_hw[0] / self.model_hw[0])


class BoxHead(nn.Module):
    """The small RoI box head: 1x1 conv to ``channels``, flatten, one linear layer.

    torchvision's default ``TwoMLPHead`` is 1024 wide (6.4 M parameters at 128x7x7);
    reducing channels before flattening keeps a branch near 0.5 M parameters.
    """

    def __init__(self, in_ch: int, channels: int = 32, representation: int = 128, pool: int = 7) -> None:
        super().__init__()
        self.reduce = nn.Conv2d(in_ch, channels, 1)
        self.fc = nn.Linear(channels * pool * pool, representation)
        self.out_channels = representation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.reduce(x))
        return torch.relu(self.fc(x.flatten(start_dim=1)))


class DetBranch(nn.Module):
    """One EcoFusion branch (Faster R-CNN over ResNet-18 ``layer2 .. layer4``).

    ``layer4_stride`` 1 (instead of ResNet's 2) keeps the heads at output stride 16, which
    the small objects of a down-scaled BEV need; the layer structure is unchanged.
    """

    def __init__(
        self,
        geometry: BranchGeometry,
        width: int = 16,
        layer4_stride: int = 1,
        head_channels: int = 32,
        representation: int = 128,
        detections_per_img: int = 50,
        score_thresh: float = 0.05,
    ) -> None:
        super().__init__()
        self.geometry = geometry
        self.fuse: nn.Module | None = None
        if geometry.n_inputs > 1:
            self.fuse = nn.Sequential(
                nn.Conv2d(width * geometry.n_inputs, width, 3, padding=1, bias=False),
                nn.BatchNorm2d(width),
                nn.ReLU(inplace=True),
            )
        self.layer2 = make_layer(width, 2 * width, stride=2)
        self.layer3 = make_layer(2 * width, 4 * width, stride=2)
        self.layer4 = make_layer(4 * width, 8 * width, stride=layer4_stride)
        init_weights(self)
        out_ch = 8 * width
        anchors = AnchorGenerator(sizes=(tuple(geometry.anchor_sizes),), aspect_ratios=(tuple(geometry.aspect_ratios),))
        self.rpn = RegionProposalNetwork(
            anchors,
            RPNHead(out_ch, anchors.num_anchors_per_location()[0]),
            fg_iou_thresh=0.7,
            bg_iou_thresh=0.3,
            batch_size_per_image=128,
            positive_fraction=0.5,
            pre_nms_top_n=dict(training=600, testing=300),
            post_nms_top_n=dict(training=300, testing=100),
            nms_thresh=0.7,
        )
        box_head = BoxHead(out_ch, head_channels, representation)
        self.roi_heads = RoIHeads(
            MultiScaleRoIAlign(featmap_names=["0"], output_size=7, sampling_ratio=2),
            box_head,
            FastRCNNPredictor(representation, NUM_CLASSES),
            fg_iou_thresh=0.5,
            bg_iou_thresh=0.5,
            batch_size_per_image=64,
            positive_fraction=0.25,
            bbox_reg_weights=None,
            score_thresh=score_thresh,
            nms_thresh=0.5,
            detections_per_img=detections_per_img,
        )
        sx, sy = geometry.scale_xy()
        self.register_buffer("_scale", torch.tensor([sx, sy, sx, sy], dtype=torch.float32), persistent=False)
        #: Platt map ``(a, b)`` on the output scores, ``sigmoid(a * logit(s) + b)``; ``(1, 0)``
        #: until :mod:`ecofusion_models.calibration` fits it on validation frames.
        self.register_buffer("score_calibration", torch.tensor([1.0, 0.0], dtype=torch.float32))

    def calibrate(self, scores: torch.Tensor) -> torch.Tensor:
        """The branch's score map (monotone; the identity until fitted)."""
        a, b = self.score_calibration[0], self.score_calibration[1]
        s = scores.clamp(SCORE_EPS, 1.0 - SCORE_EPS)
        return torch.sigmoid(a * torch.log(s / (1.0 - s)) + b)

    def backbone(self, feats: list[torch.Tensor]) -> torch.Tensor:
        """Stem features -> ``layer4`` features."""
        x = feats[0] if self.fuse is None else self.fuse(torch.cat(feats, dim=1))
        return self.layer4(self.layer3(self.layer2(x)))

    def _images(self, batch: int) -> SimpleNamespace:
        h, w = self.geometry.model_hw
        # AnchorGenerator and the RPN read only the image tensor's shape and the sizes.
        return SimpleNamespace(tensors=SimpleNamespace(shape=torch.Size([batch, 1, h, w])), image_sizes=[(h, w)] * batch)

    def losses(self, feats: list[torch.Tensor], targets: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        """Training losses; ``targets[i]`` has ``boxes [K,4]`` (native px, x1y1x2y2) and ``labels [K]``."""
        x = self.backbone(feats)
        images = self._images(x.shape[0])
        scaled = [{"boxes": t["boxes"].to(torch.float32) / self._scale, "labels": t["labels"].to(torch.int64)} for t in targets]
        fmap = {"0": x}
        proposals, rpn_losses = self.rpn(images, fmap, scaled)
        _, det_losses = self.roi_heads(fmap, proposals, images.image_sizes, scaled)
        return {**rpn_losses, **det_losses}

    def detect(self, feats: list[torch.Tensor]) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Detections per image in native pixels: ``(boxes [N,4], calibrated scores [N], labels [N])``."""
        x = self.backbone(feats)
        images = self._images(x.shape[0])
        fmap = {"0": x}
        proposals, _ = self.rpn(images, fmap)
        dets, _ = self.roi_heads(fmap, proposals, images.image_sizes)
        return [(d["boxes"] * self._scale, self.calibrate(d["scores"]), d["labels"]) for d in dets]

    def forward(self, feats: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Batch-1 inference (the exported graph): ``boxes [N,4]``, ``scores [N]``, ``labels [N]``."""
        return self.detect(feats)[0]


class ExportBranch(nn.Module):
    """Positional-argument wrapper for ONNX export (one graph input per stem feature)."""

    def __init__(self, branch: DetBranch) -> None:
        super().__init__()
        self.branch = branch

    def forward(self, *feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.branch(list(feats))
