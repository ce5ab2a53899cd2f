"""Stems: ResNet-18 ``conv1 .. layer1`` per sensor modality.

The camera-frame stems (camera, lidar forward image) leave out ResNet's max-pool, so
their features sit at stride 2 of the half-resolution image (4 native pixels per cell)
and the branches' ``layer2``, the finest level their heads read, at 8. The BEV stems
keep it: stride 4 of the 0.347 m/px forward crop is 1.39 m per cell.

Training runs :meth:`Stem.forward` on the preprocessed cache (already resized and
normalised). Export wraps the stem in :class:`NativeStem`, which takes the sensor's
``uint8`` NHWC frame at native resolution and does the cast, resize and normalisation
inside the graph, so the service can hand ONNX Runtime the shared-memory bytes as is.

>>> import torch
>>> geo = StemGeometry("radar", 1, (64, 64), (32, 32), (15.5574,), (18.4687,))
>>> stem = Stem(geo, width=8).eval()
>>> tuple(NativeStem(stem)(torch.zeros(1, 64, 64, 1, dtype=torch.uint8)).shape)
(1, 8, 8, 8)
>>> cropped = StemGeometry("radar", 1, (64, 64), (16, 16), (15.5574,), (18.4687,), crop=(0, 16, 32, 32))
>>> tuple(NativeStem(Stem(cropped, width=8).eval())(torch.zeros(1, 64, 64, 1, dtype=torch.uint8)).shape)
(1, 8, 4, 4)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..preprocess import filter_and_crop
from .blocks import BasicBlock, init_weights, make_layer
from .lite0 import STEM_CHANNELS as LITE0_STEM_CHANNELS, Lite0Stem


@dataclass(frozen=True)
class StemGeometry:
    """What a stem sees: its input at native resolution and the resolution it computes at.

    ``mean`` / ``std`` are per channel on the 0..255 scale (HydraFusion's constants).
    ``crop`` is the native region ``(top, left, height, width)`` the stem resizes to
    ``model_hw`` (``None``: the whole frame); ``pool`` keeps ResNet's max-pool.
    """

    kind: str
    channels: int
    native_hw: tuple[int, int]
    model_hw: tuple[int, int]
    mean: tuple[float, ...]
    std: tuple[float, ...]
    crop: tuple[int, int, int, int] | None = None
    pool: bool = True

    def __post_init__(self) -> None:
        if self.crop is not None:
            top, left, h, w = self.crop
            if top < 0 or left < 0 or h <= 0 or w <= 0 or top + h > self.native_hw[0] or left + w > self.native_hw[1]:
                raise ValueError(f"{self.kind} stem: crop {self.crop} does not fit the native frame {self.native_hw}")

    def region(self) -> tuple[int, int, int, int]:
        """The native region the stem sees, ``(top, left, height, width)``."""
        return self.crop if self.crop is not None else (0, 0, *self.native_hw)

    def stride(self) -> int:
        """Model pixels per feature cell."""
        return 4 if self.pool else 2

    def feature_hw(self) -> tuple[int, int]:
        """Spatial size of the stem's output (conv1 stride 2, then the max-pool's stride 2 if kept)."""
        h, w = self.model_hw
        h = (h + 2 * 3 - 7) // 2 + 1
        w = (w + 2 * 3 - 7) // 2 + 1
        if not self.pool:
            return (h, w)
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
    x = filter_and_crop(x, geo.crop, geo.kind in ("lidar_bev", "lidar_forward"))
    if tuple(geo.model_hw) != tuple(geo.region()[2:]):
        x = F.interpolate(x, size=tuple(geo.model_hw), mode="bilinear", align_corners=False, antialias=False)
    mean = torch.tensor(geo.mean, dtype=torch.float32).view(1, -1, 1, 1)
    std = torch.tensor(geo.std, dtype=torch.float32).view(1, -1, 1, 1)
    return (x - mean) / std


class Stem(nn.Module):
    """ResNet-18 ``conv1, bn1, relu, maxpool, layer1`` at base width ``width`` (no max-pool
    where the geometry says so)."""

    def __init__(self, geometry: StemGeometry, width: int = 16) -> None:
        super().__init__()
        self.geometry = geometry
        self.width = width
        self.conv1 = nn.Conv2d(geometry.channels, width, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1) if geometry.pool else nn.Identity()
        self.layer1 = make_layer(width, width, stride=1)
        init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised float NCHW at model resolution -> features ``[N, width, H/s, W/s]``, ``s`` = :meth:`StemGeometry.stride`."""
        return self.layer1(self.maxpool(self.relu(self.bn1(self.conv1(x)))))


class CameraLite0Stem(nn.Module):
    """The camera stem of a Lite0 camera backbone (:class:`ecofusion_models.nets.lite0.Lite0Stem`):
    the same contract as :class:`Stem` (normalised input at model resolution, features at
    stride 2), with 16 channels.

    >>> geo = StemGeometry("camera", 3, (64, 128), (32, 64), (88.0, 90.0, 90.0), (60.0, 60.0, 60.0), pool=False)
    >>> tuple(NativeStem(CameraLite0Stem(geo, pretrained=False).eval())(torch.zeros(1, 64, 128, 3, dtype=torch.uint8)).shape)
    (1, 16, 16, 32)
    """

    def __init__(self, geometry: StemGeometry, pretrained: bool = True) -> None:
        super().__init__()
        if geometry.pool or geometry.channels != 3:
            raise ValueError(f"{geometry.kind} stem: a Lite0 stem takes a 3-channel image without a max-pool")
        self.geometry = geometry
        self.width = LITE0_STEM_CHANNELS
        self.body = Lite0Stem(geometry.mean, geometry.std, pretrained=pretrained)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised float NCHW at model resolution -> features ``[N, 16, H/2, W/2]``."""
        return self.body(x)


class NativeStem(nn.Module):
    """The exported form: ``uint8`` NHWC native frame -> stem features."""

    def __init__(self, stem: Stem) -> None:
        super().__init__()
        self.stem = stem

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stem(resize_normalise(x, self.stem.geometry))


__all__ = ["BasicBlock", "CameraLite0Stem", "NativeStem", "Stem", "StemGeometry", "resize_normalise"]
