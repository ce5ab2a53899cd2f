"""Stems: ResNet-18 ``conv1 .. layer1`` per sensor modality.

Training runs :meth:`Stem.forward` on the preprocessed cache (already resized and
normalised). Export wraps the stem in :class:`NativeStem`, which takes the sensor's
``uint8`` NHWC frame at native resolution and does the cast, resize and normalisation
inside the graph, so the service can hand ONNX Runtime the shared-memory bytes as is.

>>> import torch
>>> geo = StemGeometry("radar", 1, (64, 64), (32, 32), (15.5574,), (18.4687,))
>>> stem = Stem(geo, width=8).eval()
>>> tuple(NativeStem(stem)(torch.zeros(1, 64, 64, 1, dtype=torch.uint8)).shape)
(1, 8, 8, 8)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .blocks import BasicBlock, init_weights, make_layer


@dataclass(frozen=True)
class StemGeometry:
    """What a stem sees: its input at native resolution and the resolution it computes at.

    ``mean`` / ``std`` are per channel on the 0..255 scale (HydraFusion's constants).
    """

    kind: str
    channels: int
    native_hw: tuple[int, int]
    model_hw: tuple[int, int]
    mean: tuple[float, ...]
    std: tuple[float, ...]

    def feature_hw(self) -> tuple[int, int]:
        """Spatial size of the stem's output (stride 4: conv1 stride 2, max-pool stride 2)."""
        h, w = self.model_hw
        h = (h + 2 * 3 - 7) // 2 + 1
        w = (w + 2 * 3 - 7) // 2 + 1
        return ((h + 2 - 3) // 2 + 1, (w + 2 - 3) // 2 + 1)


def resize_normalise(x: torch.Tensor, geo: StemGeometry) -> torch.Tensor:
    """``uint8`` NHWC at native resolution -> normalised float NCHW at model resolution.

    The same ops as :func:`ecofusion_models.preprocess.stem_input` (which the training
    cache uses; ``tests/test_nets.py`` checks they agree at the default sizes), but for
    any model size: cast, a 3x3 stride-1 max filter for the sparse lidar rasters, bilinear
    ``align_corners=False`` without antialias (ONNX ``Resize`` linear, half_pixel), then
    ``(x - mean) / std``.
    """
    x = x.permute(0, 3, 1, 2).to(torch.float32)
    if geo.kind in ("lidar_bev", "lidar_forward"):
        x = F.max_pool2d(x, kernel_size=3, stride=1, padding=1)
    if tuple(geo.model_hw) != tuple(geo.native_hw):
        x = F.interpolate(x, size=tuple(geo.model_hw), mode="bilinear", align_corners=False, antialias=False)
    mean = torch.tensor(geo.mean, dtype=torch.float32).view(1, -1, 1, 1)
    std = torch.tensor(geo.std, dtype=torch.float32).view(1, -1, 1, 1)
    return (x - mean) / std


class Stem(nn.Module):
    """ResNet-18 ``conv1, bn1, relu, maxpool, layer1`` at base width ``width``."""

    def __init__(self, geometry: StemGeometry, width: int = 16) -> None:
        super().__init__()
        self.geometry = geometry
        self.width = width
        self.conv1 = nn.Conv2d(geometry.channels, width, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = make_layer(width, width, stride=1)
        init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised float NCHW at model resolution -> features ``[N, width, H/4, W/4]``."""
        return self.layer1(self.maxpool(self.relu(self.bn1(self.conv1(x)))))


class NativeStem(nn.Module):
    """The exported form: ``uint8`` NHWC native frame -> stem features."""

    def __init__(self, stem: Stem) -> None:
        super().__init__()
        self.stem = stem

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stem(resize_normalise(x, self.stem.geometry))


__all__ = ["BasicBlock", "NativeStem", "Stem", "StemGeometry", "resize_normalise"]
