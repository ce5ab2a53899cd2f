"""The stems' input preprocessing, in one place (docs/design.md §3, §8).

Stems take ``uint8`` NHWC at the sensor's native resolution; resizing and
normalisation happen inside the exported stem graph. The training cache
(``dataset.py``) stores inputs already resized with the very same function, so
what the models train on is what the exported stems compute:

- :func:`resize_for_stem` (``kind``, ``uint8 [N, H, W, C]``) -> ``float32
  [N, C, h, w]`` on the 0..255 scale at the stem's internal size
  (:data:`STEM_SIZE`): a cast, then for the lidar images a 3x3 max filter
  (stride 1, so each sparse return covers 3x3 pixels and survives the
  down-sampling), then for the BEV images the forward crop
  (:data:`STEM_CROP`: the region that holds the camera's scored boxes), then
  ``torch.nn.functional.interpolate(mode='bilinear', align_corners=False,
  antialias=False)``.
- :func:`normalise` (``kind``, float NCHW) -> ``(x - mean) / std`` with
  HydraFusion's constants (:data:`MEAN`, :data:`STD`).
- :func:`stem_input` = ``normalise(resize_for_stem(...))``: what the stem's
  ``conv1`` sees. Export it inside the stem module (``StemPreprocess``).

All of it is plain torch ops that the TorchScript ONNX exporter maps to
``Transpose``, ``Cast``, ``MaxPool``, ``Resize`` (linear, half_pixel) and
elementwise ``Sub``/``Div``.

>>> import torch
>>> x = torch.zeros(1, 376, 672, 3, dtype=torch.uint8)
>>> tuple(resize_for_stem("camera", x).shape)
(1, 3, 188, 336)
>>> tuple(stem_input("radar", torch.zeros(2, 1152, 1152, 1, dtype=torch.uint8)).shape)
(2, 1, 202, 202)
"""

from __future__ import annotations

from typing import Union

import numpy as np
import torch
import torch.nn.functional as F

from . import geometry

#: Stem kinds (the manifest's ``StemKind`` names).
KINDS: tuple[str, ...] = ("camera", "radar", "lidar_bev", "lidar_forward")

#: Native input (height, width, channels) per stem kind: the sensor's or the raster's.
NATIVE_SHAPE: dict[str, tuple[int, int, int]] = {
    "camera": (geometry.CAMERA_HEIGHT, geometry.CAMERA_WIDTH, 3),
    "radar": (geometry.RADAR_SIZE_PX, geometry.RADAR_SIZE_PX, 1),
    "lidar_bev": (geometry.RADAR_SIZE_PX, geometry.RADAR_SIZE_PX, 1),
    "lidar_forward": (geometry.CAMERA_HEIGHT, geometry.CAMERA_WIDTH, 1),
}

#: Internal (height, width) each stem resizes to. Early-fusion branches
#: concatenate stem features, so radar and lidar_bev must agree, and so must
#: camera and lidar_forward. Every factor is an integer (2 and 4): with a
#: non-integer factor (1152 -> 320) ONNX Runtime's Resize computes its sample
#: positions differently from torch and the outputs differ by up to 0.04 on the
#: 0..255 scale; with integer factors they agree to float rounding.
STEM_SIZE: dict[str, tuple[int, int]] = {
    "camera": (188, 336),
    "radar": (202, 202),
    "lidar_bev": (202, 202),
    "lidar_forward": (188, 336),
}

#: The BEV stems' forward crop, ``(top, left, height, width)`` in native radar
#: pixels: 70 x 70 m from 3 m behind the radar to 67 m ahead, 35 m to either
#: side. The fused output lives in the right camera's frame, so a BEV branch only
#: has to cover what the camera can be scored on: measured on simulated
#: sequences (2 per scene kind, 4 s, seed 901), 99.7 % of the non-difficult
#: camera boxes' objects lie less than 60 m ahead and 30 m aside, the nearest
#: 1 m behind the radar. 404 native px at 100/576 m make 202 model px at
#: 0.347 m/px (an integer factor, see :data:`STEM_SIZE`). ``None``: the whole
#: frame.
STEM_CROP: dict[str, tuple[int, int, int, int] | None] = {
    "camera": None,
    "radar": (
        geometry.RADAR_SIZE_PX // 2 - round(67.0 / geometry.LIDAR_BEV_CELL_M) + 1,
        geometry.RADAR_SIZE_PX // 2 - 202,
        404,
        404,
    ),
    "lidar_bev": None,  # set below: the radar's (early fusion concatenates the two)
    "lidar_forward": None,
}
STEM_CROP["lidar_bev"] = STEM_CROP["radar"]

#: Per-channel mean on the 0..255 scale. Camera, radar and lidar_bev are
#: HydraFusion's (docs/design.md §8). HydraFusion has no forward lidar image; its
#: value is measured: the mean and standard deviation of
#: ``resize_for_stem("lidar_forward", ...)`` over every radar frame of one
#: simulated 2-second sequence per scene kind (``ecofusion-sim generate
#: --seconds 2 --seed 3``; fog seed 1, 3 s): 47.75 and 82.30 (per scene
#: 42.2..54.3 and 79.4..85.4).
MEAN: dict[str, tuple[float, ...]] = {
    "camera": (88.127, 90.561, 90.510),
    "radar": (15.5574,),
    "lidar_bev": (2.17140,),
    "lidar_forward": (47.75,),
}
#: Per-channel standard deviation on the 0..255 scale (sources as :data:`MEAN`).
STD: dict[str, tuple[float, ...]] = {
    "camera": (66.745, 74.389, 75.687),
    "radar": (18.4687,),
    "lidar_bev": (20.9803,),
    "lidar_forward": (82.30,),
}

#: Stem kinds whose input is a sparse lidar raster (max-filtered before resizing).
SPARSE_KINDS = frozenset({"lidar_bev", "lidar_forward"})

Tensorish = Union[torch.Tensor, np.ndarray]


class PreprocessError(ValueError):
    """Wrong stem kind or input shape/dtype (the message names what was expected)."""


def _check(kind: str, x: torch.Tensor) -> None:
    if kind not in NATIVE_SHAPE:
        raise PreprocessError(f"unknown stem kind {kind!r}; expected one of {', '.join(KINDS)}")
    if x.dim() != 4 or tuple(x.shape[1:]) != NATIVE_SHAPE[kind]:
        raise PreprocessError(f"{kind} stem input: expected [N, {', '.join(map(str, NATIVE_SHAPE[kind]))}] NHWC, got {list(x.shape)}")
    if x.dtype != torch.uint8:
        raise PreprocessError(f"{kind} stem input: expected uint8, got {x.dtype}")


def resize_for_stem(kind: str, uint8_nhwc: Tensorish) -> torch.Tensor:
    """``uint8 [N, H, W, C]`` at native size -> ``float32 [N, C, h, w]`` (0..255 scale) at :data:`STEM_SIZE`.

    Traceable (no data-dependent control flow); the shape checks use static shapes.
    """
    if torch.jit.is_tracing():  # exporting: shapes are fixed by the example input
        x = uint8_nhwc
    else:
        x = torch.as_tensor(uint8_nhwc)
        _check(kind, x)
    x = x.permute(0, 3, 1, 2).to(torch.float32)
    x = filter_and_crop(x, STEM_CROP[kind], kind in SPARSE_KINDS)
    return F.interpolate(x, size=STEM_SIZE[kind], mode="bilinear", align_corners=False, antialias=False)


def filter_and_crop(x: torch.Tensor, region: tuple[int, int, int, int] | None, sparse: bool) -> torch.Tensor:
    """The crop, after the 3x3 max filter when ``sparse``: exactly ``crop(max_filter(x))``,
    but the filter runs only on the region and its one-pixel margin.

    >>> x = torch.zeros(1, 1, 6, 6); x[0, 0, 1, 1] = 9.0
    >>> full = crop(F.max_pool2d(x, 3, stride=1, padding=1), (2, 2, 3, 3))
    >>> torch.equal(filter_and_crop(x, (2, 2, 3, 3), True), full), float(full.sum())
    (True, 9.0)
    """
    if not sparse:
        return crop(x, region)
    if region is None:
        return F.max_pool2d(x, kernel_size=3, stride=1, padding=1)
    top, left, h, w = region
    t0, l0 = max(top - 1, 0), max(left - 1, 0)
    # a slice past the frame's edge stops at the edge (the region itself fits the frame)
    m = F.max_pool2d(x[:, :, t0 : top + h + 1, l0 : left + w + 1], kernel_size=3, stride=1, padding=1)
    return m[:, :, top - t0 : top - t0 + h, left - l0 : left - l0 + w]


def crop(x: torch.Tensor, region: tuple[int, int, int, int] | None) -> torch.Tensor:
    """``x[..., top:top + height, left:left + width]`` of NCHW ``x`` (``None``: ``x``).

    A static slice, which the ONNX exporter writes as ``Slice``.

    >>> crop(torch.arange(16.0).view(1, 1, 4, 4), (1, 2, 2, 2)).flatten().tolist()
    [6.0, 7.0, 10.0, 11.0]
    """
    if region is None:
        return x
    top, left, h, w = region
    return x[:, :, top : top + h, left : left + w]


def normalise(kind: str, x: torch.Tensor) -> torch.Tensor:
    """``(x - mean) / std`` per channel, for float NCHW on the 0..255 scale."""
    if kind not in MEAN:
        raise PreprocessError(f"unknown stem kind {kind!r}; expected one of {', '.join(KINDS)}")
    mean = torch.tensor(MEAN[kind], dtype=x.dtype, device=x.device).view(1, -1, 1, 1)
    std = torch.tensor(STD[kind], dtype=x.dtype, device=x.device).view(1, -1, 1, 1)
    return (x - mean) / std


def stem_input(kind: str, uint8_nhwc: Tensorish) -> torch.Tensor:
    """What the stem's ``conv1`` sees: :func:`normalise` of :func:`resize_for_stem`."""
    return normalise(kind, resize_for_stem(kind, uint8_nhwc))


class StemPreprocess(torch.nn.Module):
    """:func:`stem_input` as a module, to put in front of a stem before export.

    ``from_resized=True`` skips the resize (for training on cached, already
    resized inputs): ``forward`` then takes float NCHW at :data:`STEM_SIZE`.
    """

    def __init__(self, kind: str, from_resized: bool = False):
        super().__init__()
        if kind not in KINDS:
            raise PreprocessError(f"unknown stem kind {kind!r}; expected one of {', '.join(KINDS)}")
        self.kind = kind
        self.from_resized = from_resized
        self.register_buffer("mean", torch.tensor(MEAN[kind], dtype=torch.float32).view(1, -1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD[kind], dtype=torch.float32).view(1, -1, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        if not self.from_resized:
            x = resize_for_stem(self.kind, x)
        return (x - self.mean) / self.std
