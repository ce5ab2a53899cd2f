"""geometry.py: the port of shared-types/src/calib.rs (same constants, same behaviour)."""

import doctest
import math
import re
from pathlib import Path

import numpy as np
import pytest

from ecofusion_models import geometry as g

CALIB_RS = Path(__file__).resolve().parents[2] / "shared-types" / "src" / "calib.rs"


def test_doctests():
    res = doctest.testmod(g)
    assert res.attempted > 0 and res.failed == 0


def _rust_source() -> str:
    if not CALIB_RS.exists():
        pytest.skip("shared-types/src/calib.rs not in this checkout")
    return CALIB_RS.read_text()


def _rust_numbers(src: str, const: str) -> list[float]:
    m = re.search(rf"pub const {const}: \w+ =(.*?);\n", src, re.S)
    assert m, f"{const} not found in calib.rs"
    body = re.sub(r"\b(fx|fy|cx|cy|k1|k2|translation|rotation_deg)\s*:", "", m.group(1))
    return [float(eval(x)) for x in re.findall(r"-?[\d.]+(?:e-?\d+)?(?:\s*/\s*[\d.]+)?", body)]


@pytest.mark.parametrize(
    "const, value",
    [
        ("RADAR_M_PER_PX", [g.RADAR_M_PER_PX]),
        ("RADAR_CENTRE_PX", [g.RADAR_CENTRE_PX]),
        ("RADAR_SIZE_PX", [g.RADAR_SIZE_PX]),
        ("LIDAR_BEV_CELL_M", [g.LIDAR_BEV_CELL_M]),
        ("GROUND_Z_M", [g.GROUND_Z_M]),
        ("CAMERA_WIDTH", [g.CAMERA_WIDTH]),
        ("CAMERA_HEIGHT", [g.CAMERA_HEIGHT]),
        ("NEAR_PLANE_M", [g.NEAR_PLANE_M]),
        ("EDGE_SAMPLES", [g.EDGE_SAMPLES]),
        ("STEREO_TX", [g.STEREO_TX]),
        ("LIDAR_EXTRINSICS", [*g.LIDAR_EXTRINSICS.translation, *g.LIDAR_EXTRINSICS.rotation_deg]),
        ("CAMERA_LEFT_EXTRINSICS", [*g.CAMERA_LEFT_EXTRINSICS.translation, *g.CAMERA_LEFT_EXTRINSICS.rotation_deg]),
        ("CAMERA_RIGHT_EXTRINSICS", [*g.CAMERA_RIGHT_EXTRINSICS.translation, *g.CAMERA_RIGHT_EXTRINSICS.rotation_deg]),
        ("CAMERA_LEFT_INTRINSICS", list(g.CAMERA_LEFT_INTRINSICS.to_json().values())),
        ("CAMERA_RIGHT_INTRINSICS", list(g.CAMERA_RIGHT_INTRINSICS.to_json().values())),
    ],
)
def test_constants_equal_calib_rs(const, value):
    assert _rust_numbers(_rust_source(), const) == value


def test_class_heights_match_class_rs():
    src = (CALIB_RS.parent / "class.rs").read_text()
    heights = re.findall(r"ObjectClass::(\w+) => ([\d.]+),", src.split("fn height_m")[1].split("}")[0])
    assert len(heights) == 8
    names = [re.sub(r"(?<!^)([A-Z])", r"_\1", n).lower() for n, _ in heights]
    assert {g.class_label(n): float(h) for n, h in zip(names, [h for _, h in heights])} == g.CLASS_HEIGHT_M


def test_class_label():
    assert [g.class_label(n) for n in g.CLASS_NAMES] == list(range(1, 9))
    with pytest.raises(ValueError, match="vehicle"):
        g.class_label("vehicle")


def test_radar_pixels_round_trip():
    for p in [(0.0, 0.0), (576.0, 576.0), (1151.5, 3.25), (100.0, 900.0)]:
        back = g.radar_m_to_px(g.radar_px_to_m(p))
        assert abs(back[0] - p[0]) < 1e-9 and abs(back[1] - p[1]) < 1e-9
    m = g.radar_px_to_m((600.0, 500.0))
    assert m[0] > 0 and m[1] > 0  # image-right is right, image-up is forward


def test_zero_rotation_transform_is_the_sdk_axis_swap():
    m = g.sdk_transform((0.0, 0.0, 0.0), (1.0, 2.0, 3.0))
    assert g.transform_point(m, (0.5, 10.0, -1.0)) == (1.5, 3.0, 13.0)


def test_rigid_inverse():
    m = g.radar_to_camera(g.Camera.LEFT)
    inv = g.invert_rigid(m)
    p = (3.0, 17.0, -1.2)
    q = g.transform_point(inv, g.transform_point(m, p))
    assert max(abs(a - b) for a, b in zip(p, q)) < 1e-12


def test_rotation_matches_sdk_composition():
    m = g.radar_to_camera(g.Camera.RIGHT)
    ax, ay, az = (math.radians(-d) for d in g.CAMERA_RIGHT_EXTRINSICS.rotation_deg)
    assert abs(m[0][0] - math.cos(ay) * math.cos(az)) < 1e-12
    assert abs(m[2][1] - math.cos(ax) * math.cos(ay)) < 1e-12
    assert m[0][3] == -g.CAMERA_RIGHT_EXTRINSICS.translation[0]
    r = np.array(m)[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_distortion_round_trips():
    for cam in g.Camera:
        for px in [(0.0, 0.0), (671.9, 375.9), (300.0, 200.0), (10.0, 370.0), (-200.0, 500.0)]:
            x, y = g.unproject(cam.intrinsics, px)
            back = g.project(cam.intrinsics, (x, y, 1.0))
            assert abs(back[0] - px[0]) < 1e-6 and abs(back[1] - px[1]) < 1e-6


def test_project_behind_is_none():
    assert g.project(g.CAMERA_RIGHT_INTRINSICS, (0.0, 0.0, 0.05)) is None
    assert g.project(g.CAMERA_RIGHT_INTRINSICS, (0.0, 0.0, float("nan"))) is None


def test_corners_follow_sdk_rotation():
    c = g.bev_box_corners((100.0, 100.0, 10.0, 20.0), 90.0)
    assert abs(c[0][0] - 95.0) < 1e-9 and abs(c[0][1] - 115.0) < 1e-9
    assert g.bev_box_corners((100.0, 100.0, 10.0, 20.0), 0.0)[2] == (110.0, 120.0)


def test_aabb_encloses_rotated_footprint():
    for rot in (0.0, 17.0, 45.0, 90.0, -130.0):
        x1, y1, x2, y2 = g.bev_aabb((300.0, 400.0, 12.0, 26.0), rot)
        for cx, cy in g.bev_box_corners((300.0, 400.0, 12.0, 26.0), rot):
            assert x1 <= cx <= x2 and y1 <= cy <= y2
    a = g.bev_aabb((300.0, 400.0, 12.0, 26.0), 90.0)
    assert abs((a[2] - a[0]) - 26.0) < 1e-9 and abs((a[3] - a[1]) - 12.0) < 1e-9


def _place(x, y, w=1.8, l=4.5):
    cx, cy = g.radar_m_to_px((x, y))
    return (cx - w / g.RADAR_M_PER_PX / 2, cy - l / g.RADAR_M_PER_PX / 2, w / g.RADAR_M_PER_PX, l / g.RADAR_M_PER_PX)


def test_projected_box_is_plausible():
    near = g.bev_box_to_camera(_place(0.0, 10.0), 0.0, 1.5, g.Camera.RIGHT)
    far = g.bev_box_to_camera(_place(0.0, 40.0), 0.0, 1.5, g.Camera.RIGHT)
    assert near[2] - near[0] > 2 * (far[2] - far[0])
    assert far[3] > g.CAMERA_RIGHT_INTRINSICS.cy > far[1]
    assert g.bev_box_to_camera(_place(60.0, 5.0), 0.0, 1.5, g.Camera.RIGHT) is None
    side = g.bev_box_to_camera(_place(2.5, 1.0), 0.0, 1.5, g.Camera.RIGHT)
    assert side[2] >= g.CAMERA_WIDTH - 1e-9
    # Taller class, taller box; the bottom edge (ground) stays put.
    bus = g.bev_box_to_camera(_place(0.0, 20.0), 0.0, 3.0, g.Camera.RIGHT)
    car = g.bev_box_to_camera(_place(0.0, 20.0), 0.0, 1.5, g.Camera.RIGHT)
    assert bus[1] < car[1] and bus[3] == car[3]


def test_vectorised_equals_scalar_bit_for_bit():
    rng = np.random.default_rng(1)
    p = rng.uniform(-50, 50, size=(500, 3))
    m = g.lidar_to_camera(g.Camera.RIGHT)
    vec = g.transform_points(m, p)
    for i in range(len(p)):
        assert tuple(vec[i]) == g.transform_point(m, p[i])
    uv, valid = g.project_points(g.CAMERA_RIGHT_INTRINSICS, vec)
    for i in range(len(p)):
        s = g.project(g.CAMERA_RIGHT_INTRINSICS, tuple(vec[i]))
        assert (s is not None) == bool(valid[i])
        if s is not None:
            assert tuple(uv[i]) == s


def test_calibration_json_matches_manifest_fields():
    c = g.calibration_json()
    assert set(c) == {"radar", "lidar", "camera_left", "camera_right", "camera_left_intrinsics", "camera_right_intrinsics", "stereo_tx"}
    assert c["radar"]["size_px"] == [1152, 1152]
