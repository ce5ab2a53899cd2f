"""Export every kind of graph and run it in ONNX Runtime, including the zero-detection case."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
import torch

from ecofusion_models.export import export_branch, export_gate, export_stem, stem_example
from ecofusion_models.nets import BRANCH_INPUTS, FEATURES, EcoFusionNet, NetConfig

CFG = NetConfig(width=8, camera_hw=(94, 168), bev_hw=(101, 101), head_channels=8, representation=32)


def _session(path) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


@pytest.fixture(scope="module")
def net() -> EcoFusionNet:
    torch.manual_seed(0)
    return EcoFusionNet(CFG, n_configs=5).eval()


def test_stem_export_matches_torch(net, tmp_path):
    stem = net.stems["camera"]
    spec = export_stem(stem, tmp_path / "camera.onnx")
    assert spec["input"] == {"name": "image", "dtype": "uint8", "shape": [1, 376, 672, 3]}
    x = torch.randint(0, 256, tuple(spec["input"]["shape"]), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ref = net.stems["camera"](
            __import__("ecofusion_models.nets", fromlist=["resize_normalise"]).resize_normalise(x, stem.geometry)
        ).numpy()
    (out,) = _session(tmp_path / "camera.onnx").run(None, {"image": x.numpy()})
    assert out.shape == tuple(spec["output"]["shape"])
    assert np.max(np.abs(out - ref)) < 1e-4


@pytest.mark.parametrize("name", ["radar", "camera_both"])
def test_branch_export_runs_and_matches(net, tmp_path, name):
    shapes = {k: CFG.feature_shape(k) for k in FEATURES}
    spec = export_branch(net.branches[name], name, shapes, tmp_path / f"{name}.onnx")
    assert [i["name"] for i in spec["inputs"]] == list(BRANCH_INPUTS[name])
    g = torch.Generator().manual_seed(2)
    feats = [torch.rand(*shapes[k], generator=g) * 3 for k in BRANCH_INPUTS[name]]
    with torch.no_grad():
        boxes, scores, labels = net.branches[name](feats)
    out = _session(tmp_path / f"{name}.onnx").run(None, {k: f.numpy() for k, f in zip(BRANCH_INPUTS[name], feats)})
    assert out[0].dtype == np.float32 and out[1].dtype == np.float32 and out[2].dtype == np.int64
    assert out[0].shape[1] == 4 and out[0].shape[0] == out[1].shape[0] == out[2].shape[0]
    assert len(scores) > 0, "random weights should detect something"
    np.testing.assert_array_equal(out[2], labels.numpy())
    np.testing.assert_allclose(out[1], scores.numpy(), atol=1e-4)
    np.testing.assert_allclose(out[0], boxes.numpy(), atol=1e-2)


def test_branch_zero_detections(tmp_path):
    """A branch whose classifier always says background: ORT must return empty outputs, not fail."""
    torch.manual_seed(3)
    net = EcoFusionNet(CFG, n_configs=5).eval()
    b = net.branches["camera_right"]
    with torch.no_grad():
        b.roi_heads.box_predictor.cls_score.bias[0] = 50.0
    shapes = {k: CFG.feature_shape(k) for k in FEATURES}
    export_branch(b, "camera_right", shapes, tmp_path / "cr.onnx")
    sess = _session(tmp_path / "cr.onnx")
    for feat in (np.zeros(shapes["camera_right"], np.float32), np.random.default_rng(0).random(shapes["camera_right"], np.float32)):
        boxes, scores, labels = sess.run(None, {"camera_right": feat})
        assert boxes.shape == (0, 4) and scores.shape == (0,) and labels.shape == (0,)


def test_gate_export_matches(net, tmp_path):
    shapes = {k: CFG.feature_shape(k) for k in FEATURES}
    for kind in ("deep", "attention"):
        keys = CFG.gate_features
        spec = export_gate(net.gates[kind], shapes, 5, tmp_path / f"{kind}.onnx", keys)
        assert spec["output"]["shape"] == [1, 5]
        assert [t["name"] for t in spec["inputs"]] == list(keys)
        feats = [torch.randn(*shapes[k]) for k in keys]
        with torch.no_grad():
            ref = net.gates[kind](feats).numpy()
        (out,) = _session(tmp_path / f"{kind}.onnx").run(None, {k: f.numpy() for k, f in zip(keys, feats)})
        assert out.shape == (1, 5)
        assert np.max(np.abs(out - ref)) < 1e-4


def test_stem_example_is_native_uint8(net):
    x = stem_example(net.stems["radar"])
    assert x.dtype == torch.uint8 and tuple(x.shape) == (1, 1152, 1152, 1)


def test_lite0_camera_stem_and_branch_export_match_torch(tmp_path):
    cfg = NetConfig(width=8, camera_hw=(94, 168), bev_hw=(101, 101), head_channels=8, representation=32, camera_backbone="efficientnet_lite0")
    torch.manual_seed(4)
    net = EcoFusionNet(cfg, n_configs=5).eval()
    spec = export_stem(net.stems["camera"], tmp_path / "camera.onnx")
    assert spec["output"]["shape"] == list(cfg.feature_shape("camera_right"))
    x = torch.randint(0, 256, tuple(spec["input"]["shape"]), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    from ecofusion_models.nets import NativeStem

    with torch.no_grad():
        ref = NativeStem(net.stems["camera"])(x).numpy()
    (out,) = _session(tmp_path / "camera.onnx").run(None, {"image": x.numpy()})
    assert np.max(np.abs(out - ref)) < 1e-4
    shapes = {k: cfg.feature_shape(k) for k in FEATURES}
    for name in ("camera_right", "camera_lidar"):
        export_branch(net.branches[name], name, shapes, tmp_path / f"{name}.onnx")
        feats = [torch.from_numpy(out)] if name == "camera_right" else [torch.from_numpy(out), torch.rand(*shapes["lidar_forward"]) * 3]
        with torch.no_grad():
            boxes, scores, labels = net.branches[name](feats)
        got = _session(tmp_path / f"{name}.onnx").run(None, {k: f.numpy() for k, f in zip(BRANCH_INPUTS[name], feats)})
        np.testing.assert_array_equal(got[2], labels.numpy())
        np.testing.assert_allclose(got[1], scores.numpy(), atol=1e-4)
        np.testing.assert_allclose(got[0], boxes.numpy(), atol=1e-2)
    spec = export_gate(net.gates["attention"], shapes, 5, tmp_path / "attention.onnx", cfg.gate_features)
    assert [i["shape"][1] for i in spec["inputs"]] == [16, 8, 8]
