"""Detector branches: ResNet-18 ``layer2 .. layer4``, a feature pyramid, torchvision Faster R-CNN heads.

A branch takes one stem's features (single-sensor branches) or several (early-fusion
branches: concatenated and reduced with a 3x3 conv first) and returns detections in
*native* pixels of its frame: the radar's 1152 px grid for BEV branches (though their
stems saw only the forward crop), the right camera's 672x376 image for camera branches.
Training targets are given in the same native pixels; the branch maps them into its
region at model resolution itself (:func:`targets_to_model`).

>>> import torch
>>> spec = BranchGeometry("radar", 1, (64, 64), (256, 256), ((4,), (8,), (16,)))
>>> b = DetBranch(spec, width=8).eval()
>>> boxes, scores, labels = b([torch.zeros(1, 8, 16, 16)])
>>> boxes.shape[1], boxes.dtype, labels.dtype
(4, torch.float32, torch.int64)
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from types import SimpleNamespace

import torch
from torch import nn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.models.detection.rpn import RegionProposalNetwork, RPNHead
from torchvision.ops import FeaturePyramidNetwork, MultiScaleRoIAlign

from ..calibration import EPS as SCORE_EPS
from .blocks import init_weights, make_layer
from .lite0 import LAYER_CHANNELS as LITE0_LAYER_CHANNELS, STEM_CHANNELS as LITE0_STEM_CHANNELS, lite0_layers

#: Number of detector classes including background (RADIATE's eight, labels 1..=8).
NUM_CLASSES = 9


@dataclass(frozen=True)
class BranchGeometry:
    """A branch's frame: model-resolution image size, native frame, the region seen, anchors.

    ``model_hw`` is the (height, width) its stems computed at; ``native_hw`` the frame its
    boxes are reported in; ``region`` the native ``(top, left, height, width)`` its stems
    resized to ``model_hw`` (``None``: the whole frame); ``anchor_sizes`` are in
    model-resolution pixels, one tuple per feature-pyramid level (finest first), all of
    one length; ``stem_stride`` is the stem's (model pixels per stem-feature cell);
    ``first_level`` is where the pyramid starts: 0 at the stem's features, 1 at ``layer2``
    (twice the stem's stride), so the heads read ``levels()`` maps from there on.
    """

    name: str
    n_inputs: int
    model_hw: tuple[int, int]
    native_hw: tuple[int, int]
    anchor_sizes: tuple[tuple[int, ...], ...]
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    region: tuple[int, int, int, int] | None = None
    stem_stride: int = 4
    first_level: int = 0

    def scale_xy(self) -> tuple[float, float]:
        """Native pixels per model pixel, (x, y)."""
        _, _, h, w = self.native_region()
        return (w / self.model_hw[1], h / self.model_hw[0])

    def offset_xy(self) -> tuple[float, float]:
        """Native position of the model image's top-left corner, (x, y)."""
        top, left, _, _ = self.native_region()
        return (float(left), float(top))

    def native_region(self) -> tuple[int, int, int, int]:
        """``region``, or the whole native frame."""
        return self.region if self.region is not None else (0, 0, *self.native_hw)

    def levels(self) -> int:
        """Feature-pyramid levels the heads read (from ``first_level`` on: stem stride, x2, x4, x8)."""
        return len(self.anchor_sizes)

    def strides(self) -> tuple[int, ...]:
        """Model pixels per cell of each level the heads read, finest first.

        >>> BranchGeometry("camera_right", 1, (188, 336), (376, 672), ((6,), (24,), (64,)), stem_stride=2, first_level=1).strides()
        (4, 8, 16)
        """
        return tuple(self.stem_stride * 2 ** (self.first_level + i) for i in range(self.levels()))


class GridAnchorGenerator(AnchorGenerator):
    """torchvision's ``AnchorGenerator`` with each level's stride the power of two it is.

    torchvision derives a level's stride as ``image // grid``, which is wrong wherever the
    image is not a multiple of it: a 188-row camera image gives vertical strides 4, 7, 15
    for levels at 4, 8, 16, and the 202 px BEV crop gives 3, 7, 15, 28 for 4 .. 32, so the
    anchor grid covers only three quarters of the image and leaves the far edge without
    small anchors. Rounding ``image / grid`` to a power of two (as ``MultiScaleRoIAlign``
    does for its scales) puts every anchor over the cell whose features predict it.

    >>> g = GridAnchorGenerator(((8,),), ((1.0,),))
    >>> from types import SimpleNamespace as NS
    >>> a = g(NS(tensors=torch.zeros(1, 1, 202, 202), image_sizes=[(202, 202)]), [torch.zeros(1, 1, 51, 51)])[0]
    >>> float(a[:, 0].max() + 4)
    200.0
    """

    def forward(self, image_list, feature_maps: list[torch.Tensor]) -> list[torch.Tensor]:
        image_size = image_list.tensors.shape[-2:]
        device = feature_maps[0].device
        grid_sizes = [f.shape[-2:] for f in feature_maps]
        strides = [
            [torch.tensor(_pow2(int(image_size[d]) / int(g[d])), dtype=torch.int64, device=device) for d in (0, 1)]
            for g in grid_sizes
        ]
        self.set_cell_anchors(feature_maps[0].dtype, device)
        per_level = self.grid_anchors(grid_sizes, strides)
        return [torch.cat(per_level) for _ in range(len(image_list.image_sizes))]


def _pow2(ratio: float) -> int:
    """The power of two nearest to ``ratio`` on a log scale."""
    return int(2 ** round(math.log2(ratio)))


#: A target box keeps a training target when at least this share of its area lies in
#: the branch's region (it is then clipped to the region); the rest are left out.
MIN_INSIDE_FRACTION = 0.5


def targets_to_model(boxes: torch.Tensor, labels: torch.Tensor, geometry: BranchGeometry) -> tuple[torch.Tensor, torch.Tensor]:
    """Native-frame target boxes -> model-resolution boxes inside the branch's region.

    >>> g = BranchGeometry("radar", 1, (10, 10), (100, 100), ((4,),), region=(50, 50, 20, 20))
    >>> b, l = targets_to_model(torch.tensor([[52., 52., 56., 56.], [10., 10., 20., 20.], [66., 60., 72., 64.]]), torch.tensor([1, 2, 3]), g)
    >>> b.tolist(), l.tolist()
    ([[1.0, 1.0, 3.0, 3.0], [8.0, 5.0, 10.0, 7.0]], [1, 3])
    """
    sx, sy = geometry.scale_xy()
    ox, oy = geometry.offset_xy()
    b = boxes.to(torch.float32).reshape(-1, 4)
    m = (b - torch.tensor([ox, oy, ox, oy])) / torch.tensor([sx, sy, sx, sy])
    h, w = geometry.model_hw
    c = torch.stack([m[:, 0].clamp(0, w), m[:, 1].clamp(0, h), m[:, 2].clamp(0, w), m[:, 3].clamp(0, h)], dim=1)
    area = (m[:, 2] - m[:, 0]).clamp(min=0) * (m[:, 3] - m[:, 1]).clamp(min=0)
    inside = (c[:, 2] - c[:, 0]).clamp(min=0) * (c[:, 3] - c[:, 1]).clamp(min=0)
    keep = (inside > 0) & (inside >= MIN_INSIDE_FRACTION * area) & (c[:, 2] - c[:, 0] >= 0.5) & (c[:, 3] - c[:, 1] >= 0.5)
    return c[keep], labels.to(torch.int64).reshape(-1)[keep]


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
    """One EcoFusion branch: ResNet-18 ``layer2 .. layer4`` (or EfficientNet-Lite0's, ``backbone``),
    a feature pyramid, Faster R-CNN heads.

    The pyramid (``torchvision.ops.FeaturePyramidNetwork``) runs over ``geometry.levels()``
    of the stem's features and ``layer2 .. layer4``, starting at ``geometry.first_level``:
    BEV branches read the stem's own resolution for small objects (1.39 m per cell) and
    the deeper levels for large ones; camera branches start at ``layer2`` (8 native px
    per cell), because a stride-2 level's saturated objectness fills the RPN's proposal
    budget and starves the near objects (``models/README.md``).

    ``in_channels`` are the input features' channels (default ``width`` each); an
    early-fusion branch reduces their concatenation to the backbone's stem width with a
    3x3 conv. ``backbone`` ``efficientnet_lite0`` puts Lite0's blocks 1-10 in
    ``layer2 .. layer4`` (from ImageNet weights when ``pretrained``,
    :mod:`ecofusion_models.nets.lite0`) on 16-channel input.
    """

    def __init__(
        self,
        geometry: BranchGeometry,
        width: int = 16,
        head_channels: int = 32,
        representation: int = 128,
        fpn_channels: int = 32,
        detections_per_img: int = 50,
        score_thresh: float = 0.05,
        in_channels: tuple[int, ...] | None = None,
        backbone: str = "resnet",
        pretrained: bool = True,
    ) -> None:
        super().__init__()
        self.geometry = geometry
        if backbone not in ("resnet", "efficientnet_lite0"):
            raise ValueError(f"branch {geometry.name}: backbone {backbone!r}, expected resnet or efficientnet_lite0")
        base = LITE0_STEM_CHANNELS if backbone == "efficientnet_lite0" else width
        ins = tuple(in_channels) if in_channels is not None else (width,) * geometry.n_inputs
        if len(ins) != geometry.n_inputs:
            raise ValueError(f"branch {geometry.name}: {len(ins)} input channel counts for {geometry.n_inputs} inputs")
        if geometry.n_inputs == 1 and ins[0] != base:
            raise ValueError(f"branch {geometry.name}: a {ins[0]}-channel input for a backbone that takes {base}")
        self.fuse: nn.Module | None = None
        if geometry.n_inputs > 1:
            self.fuse = nn.Sequential(
                nn.Conv2d(sum(ins), base, 3, padding=1, bias=False),
                nn.BatchNorm2d(base),
                nn.ReLU(inplace=True),
            )
        n_levels = geometry.levels()
        first = geometry.first_level
        if not (first >= 0 and 1 <= n_levels and first + n_levels <= 4):
            raise ValueError(
                f"branch {geometry.name}: {n_levels} pyramid levels from level {first}, expected 1 to 4 levels ending by level 3"
            )
        if backbone == "efficientnet_lite0":
            if self.fuse is not None:
                init_weights(self.fuse)
            self.layer2, self.layer3, self.layer4 = lite0_layers(pretrained)
            chans = [base, *LITE0_LAYER_CHANNELS][first : first + n_levels]
        else:
            self.layer2 = make_layer(width, 2 * width, stride=2)
            self.layer3 = make_layer(2 * width, 4 * width, stride=2)
            self.layer4 = make_layer(4 * width, 8 * width, stride=2)
            init_weights(self)
            chans = [width, 2 * width, 4 * width, 8 * width][first : first + n_levels]
        self.fpn = FeaturePyramidNetwork(chans, fpn_channels)
        self._names = [str(i) for i in range(n_levels)]
        anchors = GridAnchorGenerator(sizes=tuple(tuple(a) for a in geometry.anchor_sizes), aspect_ratios=(tuple(geometry.aspect_ratios),) * n_levels)
        self.rpn = RegionProposalNetwork(
            anchors,
            RPNHead(fpn_channels, anchors.num_anchors_per_location()[0]),
            fg_iou_thresh=0.7,
            bg_iou_thresh=0.3,
            batch_size_per_image=128,
            positive_fraction=0.5,
            pre_nms_top_n=dict(training=600, testing=300),
            post_nms_top_n=dict(training=300, testing=100),
            nms_thresh=0.7,
        )
        box_head = BoxHead(fpn_channels, head_channels, representation)
        self.roi_heads = RoIHeads(
            MultiScaleRoIAlign(featmap_names=self._names, output_size=7, sampling_ratio=2),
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
        ox, oy = geometry.offset_xy()
        self.register_buffer("_scale", torch.tensor([sx, sy, sx, sy], dtype=torch.float32), persistent=False)
        self.register_buffer("_offset", torch.tensor([ox, oy, ox, oy], dtype=torch.float32), persistent=False)
        #: Platt map ``(a, b)`` on the output scores, ``sigmoid(a * logit(s) + b)``; ``(1, 0)``
        #: until :mod:`ecofusion_models.calibration` fits it on validation frames.
        self.register_buffer("score_calibration", torch.tensor([1.0, 0.0], dtype=torch.float32))

    def calibrate(self, scores: torch.Tensor) -> torch.Tensor:
        """The branch's score map (monotone; the identity until fitted)."""
        a, b = self.score_calibration[0], self.score_calibration[1]
        s = scores.clamp(SCORE_EPS, 1.0 - SCORE_EPS)
        return torch.sigmoid(a * torch.log(s / (1.0 - s)) + b)

    def backbone(self, feats: list[torch.Tensor]) -> "OrderedDict[str, torch.Tensor]":
        """Stem features -> the pyramid the heads read, finest level first (``"0"``, ``"1"``, ...)."""
        x = feats[0] if self.fuse is None else self.fuse(torch.cat(feats, dim=1))
        first = self.geometry.first_level
        levels = [x]
        for layer in (self.layer2, self.layer3, self.layer4)[: first + len(self._names) - 1]:
            levels.append(layer(levels[-1]))
        return self.fpn(OrderedDict(zip(self._names, levels[first:])))

    def _images(self, batch: int) -> SimpleNamespace:
        h, w = self.geometry.model_hw
        # AnchorGenerator and the RPN read only the image tensor's shape and the sizes.
        return SimpleNamespace(tensors=SimpleNamespace(shape=torch.Size([batch, 1, h, w])), image_sizes=[(h, w)] * batch)

    def losses(self, feats: list[torch.Tensor], targets: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        """Training losses; ``targets[i]`` has ``boxes [K,4]`` (native px, x1y1x2y2) and ``labels [K]``."""
        fmap = self.backbone(feats)
        images = self._images(feats[0].shape[0])
        scaled = []
        for t in targets:
            b, l = targets_to_model(t["boxes"], t["labels"], self.geometry)
            scaled.append({"boxes": b, "labels": l})
        proposals, rpn_losses = self.rpn(images, fmap, scaled)
        _, det_losses = self.roi_heads(fmap, proposals, images.image_sizes, scaled)
        return {**rpn_losses, **det_losses}

    def detect(self, feats: list[torch.Tensor]) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Detections per image in native pixels: ``(boxes [N,4], calibrated scores [N], labels [N])``."""
        fmap = self.backbone(feats)
        images = self._images(feats[0].shape[0])
        proposals, _ = self.rpn(images, fmap)
        dets, _ = self.roi_heads(fmap, proposals, images.image_sizes)
        return [(d["boxes"] * self._scale + self._offset, self.calibrate(d["scores"]), d["labels"]) for d in dets]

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
