"""RADIATE's default calibration and the rig's geometry: a line-for-line port of
``shared-types/src/calib.rs`` (same constants, same conventions, same order of
floating-point operations, so both sides give bit-identical results on the
same platform libm).

Frames and conventions (as calib.rs):

- **Radar frame** (also the frame the SDK treats lidar points in): origin at the
  radar, metres, ``x`` to the right, ``y`` forward, ``z`` up. The SDK's
  sensor-to-camera matrix maps a zero-rotation point ``(x, y, z)`` to camera
  ``(x, -z, y)``.
- **Radar pixels**: the Navtech cartesian image, 1152x1152, radar at pixel
  (576, 576), image-up is forward: ``px = x / res + 576``, ``py = 576 - y / res``.
  Pixel coordinates are continuous (pixel ``i`` covers ``[i, i + 1)``).
- **Camera frame**: OpenCV's, ``x`` right, ``y`` down, ``z`` along the optical
  axis. Camera pixels are continuous, origin at the top-left corner.
- **BEV boxes** (RADIATE annotations): ``position = [x, y, w, h]`` in radar
  pixels, ``(x, y)`` the top-left corner of the unrotated box; ``rotation`` in
  degrees, the box turned about its centre by ``R(-rotation)`` applied to pixel
  coordinates, as the SDK's ``draw_boundingbox_rot``.

>>> res = RADAR_M_PER_PX
>>> cx, cy = radar_m_to_px((0.0, 20.0))
>>> w, h = 1.8 / res, 4.5 / res
>>> b = bev_box_to_camera((cx - w / 2, cy - h / 2, w, h), 0.0, 1.5, Camera.RIGHT)
>>> b[0] < 330.0 < b[2]
True
>>> bev_box_to_camera((cx - w / 2, radar_m_to_px((0.0, -20.0))[1] - h / 2, w, h), 0.0, 1.5, Camera.RIGHT) is None
True
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

#: Metres per radar pixel (Navtech cartesian image; the SDK's ``range_res``).
RADAR_M_PER_PX = 0.173611
#: The radar's position in its cartesian image, pixels (x and y).
RADAR_CENTRE_PX = 576.0
#: Radar cartesian image width and height, pixels.
RADAR_SIZE_PX = 1152
#: Lidar BEV cell as the SDK draws it: 100 m over 576 cells.
LIDAR_BEV_CELL_M = 100.0 / 576.0
#: The ground plane's height in the radar frame, metres (every BEV footprint sits here).
GROUND_Z_M = -1.7
#: Camera image width, pixels (ZED, both eyes).
CAMERA_WIDTH = 672
#: Camera image height, pixels.
CAMERA_HEIGHT = 376
#: Points nearer than this to the camera plane (camera ``z``, metres) are clipped away before projection.
NEAR_PLANE_M = 0.1
#: Each of a cuboid's 12 edges is sampled at this many segments (+1 points) when its image is bounded.
EDGE_SAMPLES = 8
#: Stereo baseline term TX as the SDK gives it (px x fx units).
STEREO_TX = -120.7469


@dataclass(frozen=True)
class Extrinsics:
    """Pose of a sensor relative to the radar: translation (m), rotation (degrees, x, y, z)."""

    translation: tuple[float, float, float]
    rotation_deg: tuple[float, float, float]

    def to_json(self) -> dict:
        """The manifest's ``Extrinsics``."""
        return {"translation": list(self.translation), "rotation_deg": list(self.rotation_deg)}


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (px) with two radial distortion terms."""

    fx: float
    fy: float
    cx: float
    cy: float
    k1: float
    k2: float

    def to_json(self) -> dict:
        """The manifest's ``Intrinsics``."""
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "k1": self.k1, "k2": self.k2}


#: Radar pose: the origin.
RADAR_EXTRINSICS = Extrinsics((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
#: Lidar pose relative to the radar.
LIDAR_EXTRINSICS = Extrinsics((0.6003, -0.120102, 0.250012), (0.0001655, 0.000213, 0.000934))
#: Left ZED eye pose relative to the radar.
CAMERA_LEFT_EXTRINSICS = Extrinsics((0.34001, -0.06988923, 0.287893), (1.278946, -0.530201, 0.000132))
#: Right ZED eye pose relative to the radar.
CAMERA_RIGHT_EXTRINSICS = Extrinsics((0.4593822, -0.0600343, 0.287433309324), (0.8493049332, 0.37113944, 0.000076230))
#: Left eye intrinsics.
CAMERA_LEFT_INTRINSICS = Intrinsics(
    fx=337.9191448899105,
    fy=338.6957068549526,
    cx=341.7366010946575,
    cy=200.7359735313929,
    k1=-0.183879883467351,
    k2=0.0308609205858947,
)
#: Right eye intrinsics.
CAMERA_RIGHT_INTRINSICS = Intrinsics(
    fx=337.873451599077,
    fy=338.530902554779,
    cx=329.137695760749,
    cy=186.166590759716,
    k1=-0.181771143569008,
    k2=0.0295682692890613,
)

#: A 4x4 homogeneous transform, row-major nested lists: ``p' = M . [p, 1]``.
Mat4 = list


class Camera(enum.Enum):
    """One eye of the ZED stereo camera."""

    LEFT = "camera_left"
    RIGHT = "camera_right"

    @property
    def extrinsics(self) -> Extrinsics:
        """Pose relative to the radar."""
        return CAMERA_LEFT_EXTRINSICS if self is Camera.LEFT else CAMERA_RIGHT_EXTRINSICS

    @property
    def intrinsics(self) -> Intrinsics:
        """Pinhole intrinsics and distortion."""
        return CAMERA_LEFT_INTRINSICS if self is Camera.LEFT else CAMERA_RIGHT_INTRINSICS


#: Assumed object height (m) per class label 1..8 for the pseudo-3D projection (HydraFusion's, docs/design.md §5).
CLASS_HEIGHT_M: dict[int, float] = {1: 1.5, 2: 2.0, 3: 2.5, 4: 3.0, 5: 1.5, 6: 1.5, 7: 1.8, 8: 1.8}
#: RADIATE class names by label 1..8.
CLASS_NAMES: tuple[str, ...] = (
    "car",
    "van",
    "truck",
    "bus",
    "motorbike",
    "bicycle",
    "pedestrian",
    "group_of_pedestrians",
)


def class_label(name: str) -> int:
    """RADIATE ``class_name`` -> label 1..8 (``ValueError`` naming the class otherwise).

    >>> class_label("bus")
    4
    """
    try:
        return CLASS_NAMES.index(name) + 1
    except ValueError:
        raise ValueError(f"unknown class {name!r}; expected one of {', '.join(CLASS_NAMES)}") from None


def radar_px_to_m(px: Sequence[float]) -> tuple[float, float]:
    """Radar pixel (continuous) to radar-frame metres ``(x right, y forward)``.

    >>> m = radar_px_to_m((576.0, 476.0))
    >>> abs(m[0]) < 1e-12 and abs(m[1] - 100.0 * 0.173611) < 1e-9
    True
    """
    return ((px[0] - RADAR_CENTRE_PX) * RADAR_M_PER_PX, (RADAR_CENTRE_PX - px[1]) * RADAR_M_PER_PX)


def radar_m_to_px(m: Sequence[float]) -> tuple[float, float]:
    """Radar-frame metres ``(x right, y forward)`` to radar pixel (continuous)."""
    return (m[0] / RADAR_M_PER_PX + RADAR_CENTRE_PX, RADAR_CENTRE_PX - m[1] / RADAR_M_PER_PX)


def _to_radians(d: float) -> float:
    # Rust's f64::to_radians: self * (PI / 180).
    return d * (math.pi / 180.0)


def _mat3_mul(a, b):
    out = [[0.0] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += a[i][k] * b[k][j]
            out[i][j] = s
    return out


def sdk_transform(rotation_deg: Sequence[float], translation: Sequence[float]) -> Mat4:
    """The SDK's ``Calibration.transform``: ``M = [[1,0,0],[0,0,1],[0,-1,0]] . Rx . Ry . Rz``; result ``[[M^T, T], [0, 1]]``.

    >>> sdk_transform((0, 0, 0), (1, 2, 3))[1]
    [0.0, 0.0, -1.0, 2]
    """
    ax, ay, az = (_to_radians(d) for d in rotation_deg)
    rx = [[1.0, 0.0, 0.0], [0.0, math.cos(ax), -math.sin(ax)], [0.0, math.sin(ax), math.cos(ax)]]
    ry = [[math.cos(ay), 0.0, math.sin(ay)], [0.0, 1.0, 0.0], [-math.sin(ay), 0.0, math.cos(ay)]]
    rz = [[math.cos(az), -math.sin(az), 0.0], [math.sin(az), math.cos(az), 0.0], [0.0, 0.0, 1.0]]
    c = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    m = _mat3_mul(c, _mat3_mul(rx, _mat3_mul(ry, rz)))
    out = [[0.0] * 4 for _ in range(4)]
    for i in range(3):
        for j in range(3):
            out[i][j] = m[j][i]
        out[i][3] = translation[i]
    out[3][3] = 1.0
    return out


def sensor_to_camera(sensor: Extrinsics, camera: Extrinsics) -> Mat4:
    """Sensor-to-camera transform as the SDK builds it: ``R_sensor - R_camera``, ``T_sensor - T_camera``."""
    r = [sensor.rotation_deg[i] - camera.rotation_deg[i] for i in range(3)]
    t = [sensor.translation[i] - camera.translation[i] for i in range(3)]
    return sdk_transform(r, t)


def radar_to_camera(camera: Camera) -> Mat4:
    """Radar-to-camera transform (the SDK's ``RadarToLeft`` / ``RadarToRight``)."""
    return sensor_to_camera(RADAR_EXTRINSICS, camera.extrinsics)


def lidar_to_camera(camera: Camera) -> Mat4:
    """Lidar-to-camera transform (the SDK's ``LidarToLeft`` / ``LidarToRight``)."""
    return sensor_to_camera(LIDAR_EXTRINSICS, camera.extrinsics)


def transform_point(m: Mat4, p: Sequence[float]) -> tuple[float, float, float]:
    """Applies a homogeneous transform to a point (divides by ``w``)."""
    v = (p[0], p[1], p[2], 1.0)
    r = []
    for i in range(4):
        s = 0.0
        for j in range(4):
            s += m[i][j] * v[j]
        r.append(s)
    return (r[0] / r[3], r[1] / r[3], r[2] / r[3])


def transform_points(m: Mat4, p: np.ndarray) -> np.ndarray:
    """:func:`transform_point` over ``[N, 3]`` float64 points, same operation order (bit-identical)."""
    p = np.asarray(p, dtype=np.float64)
    cols = [p[:, 0], p[:, 1], p[:, 2], np.ones(p.shape[0])]
    r = []
    for i in range(4):
        s = np.zeros(p.shape[0])
        for j in range(4):
            s = s + m[i][j] * cols[j]
        r.append(s)
    return np.stack([r[0] / r[3], r[1] / r[3], r[2] / r[3]], axis=1)


def invert_rigid(m: Mat4) -> Mat4:
    """The inverse of a rigid transform ``[[R, t], [0, 1]]`` (``R`` orthonormal)."""
    out = [[0.0] * 4 for _ in range(4)]
    for i in range(3):
        for j in range(3):
            out[i][j] = m[j][i]
    for i in range(3):
        s = 0.0
        for j in range(3):
            s += out[i][j] * m[j][3]
        out[i][3] = -s
    out[3][3] = 1.0
    return out


def distortion_factor(intr: Intrinsics, r2: float):
    """Radial distortion factor ``1 + k1 r^2 + k2 r^4`` (scalar or array ``r2``)."""
    return 1.0 + intr.k1 * r2 + intr.k2 * r2 * r2


def project(intr: Intrinsics, p_cam: Sequence[float]) -> tuple[float, float] | None:
    """Camera-frame point to distorted pixel coordinates, ``None`` nearer than :data:`NEAR_PLANE_M`.

    >>> u, v = project(CAMERA_RIGHT_INTRINSICS, (0.0, 0.0, 10.0))
    >>> u == CAMERA_RIGHT_INTRINSICS.cx and v == CAMERA_RIGHT_INTRINSICS.cy
    True
    """
    if not (p_cam[2] >= NEAR_PLANE_M):
        return None
    x, y = p_cam[0] / p_cam[2], p_cam[1] / p_cam[2]
    d = distortion_factor(intr, x * x + y * y)
    return (intr.fx * x * d + intr.cx, intr.fy * y * d + intr.cy)


def project_points(intr: Intrinsics, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project` over ``[N, 3]`` camera-frame points: ``(uv [N, 2], valid [N])``, same operation order."""
    p_cam = np.asarray(p_cam, dtype=np.float64)
    valid = p_cam[:, 2] >= NEAR_PLANE_M
    z = np.where(valid, p_cam[:, 2], 1.0)
    x, y = p_cam[:, 0] / z, p_cam[:, 1] / z
    d = distortion_factor(intr, x * x + y * y)
    uv = np.stack([intr.fx * x * d + intr.cx, intr.fy * y * d + intr.cy], axis=1)
    return uv, valid


def unproject(intr: Intrinsics, pixel: Sequence[float]) -> tuple[float, float]:
    """The normalised undistorted ray ``(x', y')`` of a distorted pixel (Newton on the radius)."""
    xd = (pixel[0] - intr.cx) / intr.fx
    yd = (pixel[1] - intr.cy) / intr.fy
    rd = math.sqrt(xd * xd + yd * yd)
    if rd < 1e-15:
        return (xd, yd)
    r = rd
    for _ in range(30):
        r2 = r * r
        f = r * distortion_factor(intr, r2) - rd
        df = 1.0 + 3.0 * intr.k1 * r2 + 5.0 * intr.k2 * r2 * r2
        step = f / df
        r -= step
        if abs(step) < 1e-13:
            break
    s = r / rd
    return (xd * s, yd * s)


def bev_box_corners(position: Sequence[float], rotation_deg: float) -> list[tuple[float, float]]:
    """Footprint corners of a BEV box in radar pixels: ``(x, y)``, ``(x+w, y)``, ``(x+w, y+h)``, ``(x, y+h)``, turned by ``R(-rotation)``."""
    x, y, w, h = position
    cx, cy = x + w / 2.0, y + h / 2.0
    t = _to_radians(-rotation_deg)
    s, c = math.sin(t), math.cos(t)
    out = []
    for px, py in ((x, y), (x + w, y), (x + w, y + h), (x, y + h)):
        dx, dy = px - cx, py - cy
        out.append((c * dx - s * dy + cx, s * dx + c * dy + cy))
    return out


def bev_box_cuboid(position: Sequence[float], rotation_deg: float, height_m: float) -> list[tuple[float, float, float]]:
    """The eight radar-frame corners (m) of a BEV box's pseudo-3D cuboid: footprint at :data:`GROUND_Z_M`, then raised by ``height_m``."""
    foot = [radar_px_to_m(p) for p in bev_box_corners(position, rotation_deg)]
    out = [(m[0], m[1], GROUND_Z_M) for m in foot]
    out += [(m[0], m[1], GROUND_Z_M + height_m) for m in foot]
    return out


#: The 12 edges of a cuboid from :func:`bev_box_cuboid`, as corner index pairs.
CUBOID_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))


def _clamp(v: float, lo: float, hi: float) -> float:
    return min(max(v, lo), hi)


def cuboid_to_camera(corners: Sequence[Sequence[float]], camera: Camera) -> tuple[float, float, float, float] | None:
    """Axis-aligned image box bounding a radar-frame cuboid's image, clipped to the image; ``None`` if not in view.

    Each edge is clipped to the near plane and sampled at :data:`EDGE_SAMPLES` + 1 points, projected with distortion.
    """
    m = radar_to_camera(camera)
    intr = camera.intrinsics
    cam = [transform_point(m, p) for p in corners]
    x1 = y1 = math.inf
    x2 = y2 = -math.inf
    found = False
    for a, b in CUBOID_EDGES:
        pa, pb = cam[a], cam[b]
        if pa[2] < NEAR_PLANE_M and pb[2] < NEAR_PLANE_M:
            continue
        if pa[2] < NEAR_PLANE_M or pb[2] < NEAR_PLANE_M:
            inside, outside = (pa, pb) if pa[2] >= NEAR_PLANE_M else (pb, pa)
            t = (NEAR_PLANE_M - inside[2]) / (outside[2] - inside[2])
            cut = [inside[i] + t * (outside[i] - inside[i]) for i in range(3)]
            pa, pb = inside, (cut[0], cut[1], NEAR_PLANE_M)
        for k in range(EDGE_SAMPLES + 1):
            t = k / EDGE_SAMPLES
            p = [pa[i] + t * (pb[i] - pa[i]) for i in range(3)]
            uv = project(intr, (p[0], p[1], max(p[2], NEAR_PLANE_M)))
            if uv is not None:
                found = True
                u, v = uv
                x1 = min(x1, u)
                y1 = min(y1, v)
                x2 = max(x2, u)
                y2 = max(y2, v)
    if not found:
        return None
    w, h = float(CAMERA_WIDTH), float(CAMERA_HEIGHT)
    b = (_clamp(x1, 0.0, w), _clamp(y1, 0.0, h), _clamp(x2, 0.0, w), _clamp(y2, 0.0, h))
    if b[2] - b[0] <= 0.0 or b[3] - b[1] <= 0.0:
        return None
    return b


def bev_box_to_camera(position: Sequence[float], rotation_deg: float, height_m: float, camera: Camera) -> tuple[float, float, float, float] | None:
    """A RADIATE BEV box (radar px, degrees) and object height (m) -> ``[x1, y1, x2, y2]`` camera pixels, or ``None``.

    Pseudo-3D as HydraFusion and the SDK: footprint at :data:`GROUND_Z_M` and at
    ``GROUND_Z_M + height_m``, projected with distortion, bounding rectangle,
    clipped to the image (the full footprint, continuous, unlike the SDK's
    drawing code).
    """
    return cuboid_to_camera(bev_box_cuboid(position, rotation_deg, height_m), camera)


def bev_aabb(position: Sequence[float], rotation_deg: float) -> tuple[float, float, float, float]:
    """Axis-aligned ``[x1, y1, x2, y2]`` (radar px) enclosing a rotated BEV box's footprint (the BEV branches' target).

    >>> bev_aabb((100.0, 100.0, 10.0, 20.0), 0.0)
    (100.0, 100.0, 110.0, 120.0)
    """
    c = bev_box_corners(position, rotation_deg)
    xs = [p[0] for p in c]
    ys = [p[1] for p in c]
    return (min(xs), min(ys), max(xs), max(ys))


def calibration_json() -> dict:
    """The manifest's ``calibration`` object (``Calibration::radiate_default()`` in Rust)."""
    return {
        "radar": {
            "m_per_px": RADAR_M_PER_PX,
            "centre_px": [RADAR_CENTRE_PX, RADAR_CENTRE_PX],
            "size_px": [RADAR_SIZE_PX, RADAR_SIZE_PX],
        },
        "lidar": LIDAR_EXTRINSICS.to_json(),
        "camera_left": CAMERA_LEFT_EXTRINSICS.to_json(),
        "camera_right": CAMERA_RIGHT_EXTRINSICS.to_json(),
        "camera_left_intrinsics": CAMERA_LEFT_INTRINSICS.to_json(),
        "camera_right_intrinsics": CAMERA_RIGHT_INTRINSICS.to_json(),
        "stereo_tx": STEREO_TX,
    }
