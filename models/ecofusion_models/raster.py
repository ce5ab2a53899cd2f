"""Lidar points -> the lidar stems' input images (docs/design.md §3, §8).

The service rasterises every lidar frame with a Rust port of this module and
is tested bit for bit against ``models/testvectors/lidar_raster.json``. The
algorithm is deliberately integer-exact given IEEE-754 float64 arithmetic:

Input: ``[N, 5]`` points ``x, y, z, intensity, ring`` in the lidar frame
(metres; axes as the SDK treats lidar points, the radar frame's: ``x`` right,
``y`` forward, ``z`` up). Points are taken as **float32** (the wire's
``LidarPoint``), then widened to float64 for all arithmetic. A point with any
non-finite ``x``, ``y``, ``z`` or intensity is dropped. ``ring`` is unused.

**BEV image** (``uint8 [H, W]``, H = W = 1152, the radar's grid), as the SDK's
``lidar_to_image`` (without its radius-1 circle):

1. drop ground: keep a point only if ``z > ground_z_m`` (-1.5 m);
2. ``px = floor(x / cell + W / 2)``, ``py = floor(H / 2 - y / cell)`` with
   ``cell`` = ``bev_cell_m`` = 100 / 576 m, evaluated in that order;
3. drop points outside ``0 <= px < W``, ``0 <= py < H``;
4. value ``128 + floor(clamp(intensity, 0, 255) / 2)`` (so every return is at
   least 128 and intensity refines it up to 255);
5. several points in one pixel: the **maximum** value wins. Empty pixels are 0.

**Forward image** (``uint8 [H, W]``, 376 x 672, the right camera's):

1. ``r = sqrt(x*x + y*y + z*z)`` (lidar frame, ``(x*x + y*y) + z*z``);
   keep only ``r <= forward_max_range_m`` (100 m); ground is kept;
2. camera point ``p = lidar_to_camera(RIGHT) . [x, y, z, 1]`` exactly as
   ``geometry.transform_point`` (row sums left to right, divided by ``w``);
3. ``geometry.project`` with the right camera's intrinsics and distortion;
   drop points nearer than ``NEAR_PLANE_M`` (0.1 m);
4. ``u = floor(px_u)``, ``v = floor(px_v)``; drop outside ``0 <= u < W``,
   ``0 <= v < H``;
5. value ``255 - floor(254 * r / forward_max_range_m)`` (``(254 * r) / max``):
   255 at the sensor, 1 at the maximum range;
6. several points in one pixel: the **maximum** value (the nearest point) wins.

>>> import numpy as np
>>> pts = np.array([[0.5, 10.0, 0.0, 200.0, 3], [0.5, 10.0, -2.0, 90.0, 1]], dtype=np.float32)
>>> bev = lidar_bev(pts)
>>> int(bev.sum()), [int(v) for v in np.argwhere(bev)[0]]
(228, [518, 578])
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from . import geometry

log = logging.getLogger(__name__)


class RasterError(ValueError):
    """Malformed lidar input (the message names the shape or field)."""


@dataclass(frozen=True)
class LidarRaster:
    """The manifest's ``lidar_raster`` (``shared-types/src/manifest.rs`` ``LidarRaster``)."""

    #: BEV image (width, height), px: the radar grid's.
    bev_size_px: tuple[int, int] = (geometry.RADAR_SIZE_PX, geometry.RADAR_SIZE_PX)
    #: BEV cell size, metres (100/576, as the SDK draws it).
    bev_cell_m: float = geometry.LIDAR_BEV_CELL_M
    #: Points with z at or below this (lidar frame, m) are ground and left out of the BEV.
    ground_z_m: float = -1.5
    #: Forward image (width, height), px: the right camera's.
    forward_size_px: tuple[int, int] = (geometry.CAMERA_WIDTH, geometry.CAMERA_HEIGHT)
    #: Range mapped to the darkest forward-image value (1), metres; farther points are left out.
    forward_max_range_m: float = 100.0

    def to_json(self) -> dict:
        """The manifest's ``lidar_raster`` object."""
        return {
            "bev_size_px": list(self.bev_size_px),
            "bev_cell_m": self.bev_cell_m,
            "ground_z_m": self.ground_z_m,
            "forward_size_px": list(self.forward_size_px),
            "forward_max_range_m": self.forward_max_range_m,
        }

    @staticmethod
    def from_json(d: dict) -> "LidarRaster":
        """Reads the manifest's ``lidar_raster`` object (``RasterError`` naming a missing field)."""
        try:
            return LidarRaster(
                bev_size_px=tuple(int(v) for v in d["bev_size_px"]),
                bev_cell_m=float(d["bev_cell_m"]),
                ground_z_m=float(d["ground_z_m"]),
                forward_size_px=tuple(int(v) for v in d["forward_size_px"]),
                forward_max_range_m=float(d["forward_max_range_m"]),
            )
        except KeyError as e:
            raise RasterError(f"lidar_raster: missing field {e.args[0]!r}") from None


#: The reference parameters (docs/design.md §8).
DEFAULT = LidarRaster()


def _points64(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 4:
        raise RasterError(f"lidar points: expected shape [N, 5] (x, y, z, intensity, ring), got {list(p.shape)}")
    p = p[:, :4].astype(np.float32).astype(np.float64)
    return p[np.all(np.isfinite(p), axis=1)]


def _scatter_max(shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray, values: np.ndarray) -> np.ndarray:
    img = np.zeros(shape, dtype=np.uint8)
    np.maximum.at(img, (rows, cols), values.astype(np.uint8))
    return img


def lidar_bev(points: np.ndarray, params: LidarRaster = DEFAULT) -> np.ndarray:
    """Lidar points ``[N, 5]`` -> BEV image ``uint8 [H, W]`` in the radar grid (rules in the module docstring)."""
    p = _points64(points)
    w, h = params.bev_size_px
    p = p[p[:, 2] > params.ground_z_m]
    px = np.floor(p[:, 0] / params.bev_cell_m + w / 2.0)
    py = np.floor(h / 2.0 - p[:, 1] / params.bev_cell_m)
    keep = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    val = 128.0 + np.floor(np.clip(p[keep, 3], 0.0, 255.0) / 2.0)
    img = _scatter_max((h, w), py[keep].astype(np.int64), px[keep].astype(np.int64), val)
    log.debug("lidar_bev: %d points, %d in grid", len(p), int(keep.sum()))
    return img


def lidar_forward(points: np.ndarray, params: LidarRaster = DEFAULT) -> np.ndarray:
    """Lidar points ``[N, 5]`` -> forward range image ``uint8 [H, W]`` in the right camera (rules in the module docstring)."""
    p = _points64(points)
    w, h = params.forward_size_px
    r = np.sqrt(p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1] + p[:, 2] * p[:, 2])
    near = r <= params.forward_max_range_m
    p, r = p[near], r[near]
    cam = geometry.transform_points(geometry.lidar_to_camera(geometry.Camera.RIGHT), p[:, :3])
    uv, valid = geometry.project_points(geometry.CAMERA_RIGHT_INTRINSICS, cam)
    u = np.floor(uv[:, 0])
    v = np.floor(uv[:, 1])
    keep = valid & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    val = 255.0 - np.floor(254.0 * r[keep] / params.forward_max_range_m)
    img = _scatter_max((h, w), v[keep].astype(np.int64), u[keep].astype(np.int64), val)
    log.debug("lidar_forward: %d points in range, %d in view", len(p), int(keep.sum()))
    return img


def sparse(img: np.ndarray) -> list[list[int]]:
    """Nonzero pixels of an image as ``[row, col, value]``, row-major order (the vectors' format)."""
    rows, cols = np.nonzero(img)
    return [[int(r), int(c), int(img[r, c])] for r, c in zip(rows, cols)]
