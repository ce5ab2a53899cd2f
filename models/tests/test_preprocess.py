"""preprocess.py: the stems' in-graph resize + normalisation, and its ONNX export."""

import doctest

import numpy as np
import onnxruntime as ort
import pytest
import torch
import torch.nn.functional as F

from ecofusion_models import preprocess as pp


def test_doctests():
    res = doctest.testmod(pp)
    assert res.attempted > 0 and res.failed == 0


def test_early_fusion_sizes_agree():
    assert pp.STEM_SIZE["radar"] == pp.STEM_SIZE["lidar_bev"]
    assert pp.STEM_SIZE["camera"] == pp.STEM_SIZE["lidar_forward"]
    for k in pp.KINDS:
        assert len(pp.MEAN[k]) == len(pp.STD[k]) == pp.NATIVE_SHAPE[k][2]


def test_camera_resize_is_plain_bilinear():
    x = torch.randint(0, 256, (2, 376, 672, 3), dtype=torch.uint8)
    ref = F.interpolate(x.permute(0, 3, 1, 2).float(), size=(188, 336), mode="bilinear", align_corners=False)
    assert torch.equal(pp.resize_for_stem("camera", x), ref)
    assert torch.equal(pp.resize_for_stem("camera", x.numpy()), ref)


def test_sparse_points_survive_resize():
    rng = np.random.default_rng(0)
    top, left, h, w = pp.STEM_CROP["lidar_bev"]
    img = np.zeros((1, 1152, 1152, 1), np.uint8)
    ys, xs = rng.integers(top, top + h, 300), rng.integers(left, left + w, 300)
    img[0, ys, xs, 0] = 200
    out = pp.resize_for_stem("lidar_bev", img)[0, 0]
    n = pp.STEM_SIZE["lidar_bev"][0]
    for y, x in zip(ys, xs):
        oy, ox = min(int((y - top) * n / h), n - 1), min(int((x - left) * n / w), n - 1)
        assert out[max(0, oy - 1) : oy + 2, max(0, ox - 1) : ox + 2].max() > 0, (y, x)
    # Plain bilinear without the max filter loses many of them.
    cropped = torch.from_numpy(img[:, top : top + h, left : left + w]).permute(0, 3, 1, 2).float()
    plain = F.interpolate(cropped, size=pp.STEM_SIZE["lidar_bev"], mode="bilinear", align_corners=False)
    assert (plain > 0).sum() < (out > 0).sum()


def test_bev_crop_is_the_forward_region_and_points_outside_it_are_left_out():
    top, left, h, w = pp.STEM_CROP["radar"]
    cell = 100.0 / 576.0
    # 3 m behind the radar to 67 m ahead, 35 m to either side (pixel rows grow backwards)
    assert abs((576 - top) * cell - 66.8) < 0.1 and abs((top + h - 576) * cell - 3.3) < 0.1
    assert abs((576 - left) * cell - 35.07) < 0.01 and left + w - 576 == 576 - left
    img = np.zeros((1, 1152, 1152, 1), np.uint8)
    img[0, top + 100, left + 50, 0] = 255  # inside: model pixel (50, 25)
    img[0, top + h + 10, left + 50, 0] = 255  # behind the crop
    out = pp.resize_for_stem("radar", img)[0, 0]
    # factor 2 bilinear averages 2x2 native pixels: the inside return alone, a quarter of it
    assert float(out.sum()) == 255.0 / 4 and float(out[50, 25]) == 255.0 / 4
    assert pp.STEM_CROP["lidar_bev"] == pp.STEM_CROP["radar"]


def test_normalise():
    x = torch.full((1, 1, 4, 4), 15.5574 + 18.4687)
    assert torch.allclose(pp.normalise("radar", x), torch.ones(1, 1, 4, 4))


@pytest.mark.parametrize("bad", [torch.zeros(1, 376, 672, 1, dtype=torch.uint8), torch.zeros(376, 672, 3, dtype=torch.uint8), torch.zeros(1, 376, 672, 3)])
def test_rejects_wrong_input(bad):
    with pytest.raises(pp.PreprocessError, match="camera stem input"):
        pp.resize_for_stem("camera", bad)


def test_rejects_unknown_kind():
    with pytest.raises(pp.PreprocessError, match="unknown stem kind"):
        pp.StemPreprocess("sonar")


def test_from_resized_equals_full():
    x = torch.randint(0, 256, (1, 1152, 1152, 1), dtype=torch.uint8)
    full = pp.StemPreprocess("radar")(x)
    cached = pp.StemPreprocess("radar", from_resized=True)(pp.resize_for_stem("radar", x))
    assert torch.equal(full, cached)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("kind", pp.KINDS)
def test_onnx_export_parity(kind, tmp_path):
    h, w, c = pp.NATIVE_SHAPE[kind]
    x = torch.randint(0, 256, (1, h, w, c), dtype=torch.uint8)
    if kind.startswith("lidar"):
        x = torch.where(torch.rand(1, h, w, c) < 0.02, x, torch.zeros_like(x))
    m = pp.StemPreprocess(kind).eval()
    path = tmp_path / f"{kind}.onnx"
    torch.onnx.export(m, (x,), str(path), input_names=["input"], output_names=["output"], opset_version=17, dynamo=False)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {"input": x.numpy()})[0]
    ref = m(x).numpy()
    assert got.shape == ref.shape
    assert np.max(np.abs(got - ref)) < 1e-4
