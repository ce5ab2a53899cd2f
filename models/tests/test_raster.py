"""raster.py: lidar points -> BEV and forward images."""

import doctest
import re
from pathlib import Path

import numpy as np
import pytest

from ecofusion_models import geometry as g
from ecofusion_models import raster
from ecofusion_models.raster import LidarRaster, RasterError, lidar_bev, lidar_forward

MANIFEST_RS = Path(__file__).resolve().parents[2] / "shared-types" / "src" / "manifest.rs"


def pts(*rows):
    return np.array([list(r) + [0] * (5 - len(r)) for r in rows], dtype=np.float32)


def test_doctests():
    res = doctest.testmod(raster)
    assert res.attempted > 0 and res.failed == 0


def test_shapes_and_empty():
    assert lidar_bev(np.zeros((0, 5), np.float32)).shape == (1152, 1152)
    assert lidar_forward(np.zeros((0, 5), np.float32)).shape == (376, 672)
    assert lidar_bev(np.zeros((0, 5), np.float32)).dtype == np.uint8
    assert not lidar_bev(np.zeros((0, 5))).any() and not lidar_forward(np.zeros((0, 5))).any()


def test_bad_shape():
    with pytest.raises(RasterError, match=r"\[N, 5\]"):
        lidar_bev(np.zeros((10, 3)))
    with pytest.raises(RasterError, match=r"\[N, 5\]"):
        lidar_forward(np.zeros(10))


def test_ground_removed_from_bev_only():
    p = pts((0.5, 10.0, -1.5, 200.0), (0.5, 10.0, -1.6, 200.0))
    assert not lidar_bev(p).any()
    assert lidar_forward(p).any()
    assert lidar_bev(pts((0.5, 10.0, -1.49, 200.0))).any()


def test_bev_value_and_ties():
    p = pts((0.5, 10.0, 0.0, 10.0), (0.52, 10.01, 0.3, 201.0), (0.51, 10.0, 1.0, 90.0))
    img = lidar_bev(p)
    assert raster.sparse(img) == [[518, 578, 128 + 100]]
    assert raster.sparse(lidar_bev(pts((0, 5, 0, -7.0)))) [0][2] == 128
    assert raster.sparse(lidar_bev(pts((0, 5, 0, 1e6)))) [0][2] == 255


def test_bev_grid_edges():
    inside = lidar_bev(pts((-100.0, 0, 0, 0), (99.9, 0, 0, 0), (0, 99.9, 0, 0), (0, -99.9, 0, 0)))
    assert len(raster.sparse(inside)) == 4
    outside = lidar_bev(pts((100.0, 0, 0, 0), (-100.01, 0, 0, 0), (0, 100.01, 0, 0), (0, -100.0, 0, 0)))
    assert not outside.any()


def test_bev_is_the_radar_grid():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-90, 90, size=(200, 2))
    img = lidar_bev(np.hstack([xy, np.zeros((200, 3))]).astype(np.float32))
    for x, y in xy.astype(np.float32).astype(np.float64):
        px, py = g.radar_m_to_px((x, y))
        win = img[max(0, int(py) - 1) : int(py) + 2, max(0, int(px) - 1) : int(px) + 2]
        assert win.any(), (x, y)


def test_non_finite_dropped():
    p = pts((np.nan, 5, 0, 10), (1, 5, 0, np.inf), (1, np.inf, 0, 10))
    assert not lidar_bev(p).any() and not lidar_forward(p).any()


def test_forward_nearest_wins_and_order_free():
    # Same viewing ray from the lidar, two ranges.
    d = np.array([0.05, 1.0, -0.02])
    p = np.array([[*(d * 10), 50, 0], [*(d * 30), 50, 0]], dtype=np.float32)
    img = lidar_forward(p)
    nz = raster.sparse(img)
    r_near = float(np.linalg.norm(p[0, :3].astype(np.float64)))
    # Rays through the lidar origin land in (nearly) the same pixel from the camera;
    # whichever pixel the near point hits has the near value.
    assert max(v for _, _, v in nz) == 255 - int(np.floor(254 * r_near / 100.0))
    rng = np.random.default_rng(0)
    scan = rng.uniform([-30, 0, -2, 0, 0], [30, 60, 2, 255, 31], size=(3000, 5)).astype(np.float32)
    perm = rng.permutation(len(scan))
    assert np.array_equal(lidar_forward(scan), lidar_forward(scan[perm]))
    assert np.array_equal(lidar_bev(scan), lidar_bev(scan[perm]))


def test_forward_matches_projection():
    p = np.array([[1.0, 20.0, 0.0, 10.0, 0]], dtype=np.float32)
    cam = g.transform_point(g.lidar_to_camera(g.Camera.RIGHT), (1.0, 20.0, 0.0))
    u, v = g.project(g.CAMERA_RIGHT_INTRINSICS, cam)
    r = float(np.sqrt(1.0 + 400.0))
    assert raster.sparse(lidar_forward(p)) == [[int(np.floor(v)), int(np.floor(u)), 255 - int(np.floor(254 * r / 100))]]


def test_forward_drops_behind_and_far():
    assert not lidar_forward(pts((0, -10, 0, 1), (0, 100.5, 0, 1), (0, 0, 0, 1))).any()
    assert raster.sparse(lidar_forward(pts((0, 100.0, 0, 1))))[0][2] == 1
    assert raster.sparse(lidar_forward(pts((0, 99.99, 0, 1))))[0][2] == 2


def test_params_json_round_trip_and_manifest_fields():
    d = raster.DEFAULT.to_json()
    assert LidarRaster.from_json(d) == raster.DEFAULT
    with pytest.raises(RasterError, match="ground_z_m"):
        LidarRaster.from_json({k: v for k, v in d.items() if k != "ground_z_m"})
    if MANIFEST_RS.exists():
        body = MANIFEST_RS.read_text().split("pub struct LidarRaster {")[1].split("}")[0]
        assert re.findall(r"pub (\w+):", body) == list(d)


def test_custom_params():
    p = LidarRaster(ground_z_m=-3.0, forward_max_range_m=50.0)
    pt = pts((0.5, 10.0, -2.0, 0.0))
    assert lidar_bev(pt, p).any() and not lidar_bev(pt).any()
    assert not lidar_forward(pts((0.5, 60.0, 0.0, 0.0)), p).any()
