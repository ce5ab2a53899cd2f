"""Pieces of the training pipeline (the end-to-end run is ``test_train_smoke``)."""

from __future__ import annotations

import doctest

import numpy as np
import torch

from ecofusion_models import manifest as mf
from ecofusion_models import train
from ecofusion_models.nets import FEATURES, EcoFusionNet, NetConfig
from ecofusion_models.train import Frame, compute_targets

CFG = NetConfig(width=8, camera_hw=(94, 168), bev_hw=(101, 101), head_channels=8, representation=32)


def _frames(n: int) -> list[Frame]:
    g = torch.Generator().manual_seed(3)
    frames = []
    for i in range(n):
        inputs = {}
        for key, (kind, _) in FEATURES.items():
            geo = CFG.stem_geometry(kind)
            inputs[key] = torch.randint(0, 256, (geo.channels, *geo.model_hw), generator=g).float()
        w, h = CFG.stem_geometry("camera").native_hw[::-1]
        boxes = torch.tensor([[0.1 * w, 0.2 * h, 0.3 * w, 0.5 * h], [0.5 * w, 0.4 * h, 0.7 * w, 0.9 * h]])
        targets = {"camera_right": {"boxes": boxes, "labels": torch.tensor([1, 3])}, "bev": {"boxes": torch.zeros(0, 4), "labels": torch.zeros(0, dtype=torch.int64)}}
        frames.append(Frame(inputs=inputs, targets=targets, scene=mf.SCENES[i % len(mf.SCENES)], sequence="s", index=i))
    return frames


def test_two_workers_give_the_targets_of_one_process():
    torch.manual_seed(0)
    phi = mf.all_configurations()
    phi = phi[:7] + phi[-2:]  # every single branch, and the two largest sets
    net = EcoFusionNet(CFG, n_configs=len(phi)).eval()
    for b in net.branches.values():  # an untrained head scores near 1/9: let its boxes through
        b.roi_heads.score_thresh = 0.0
    frames = _frames(4)
    one = compute_targets(net, frames, phi, "test", workers=1)
    two = compute_targets(net, frames, phi, "test", workers=2)

    assert sum(len(d[b].scores) for d in one.dets for b in d) > 0, "no detections: the comparison would be empty"
    assert torch.equal(one.gate_in, two.gate_in)
    np.testing.assert_array_equal(one.losses, two.losses)
    assert one.scenes == two.scenes == [f.scene for f in frames]
    for a, b in zip(one.dets, two.dets):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k].boxes, b[k].boxes)
            np.testing.assert_array_equal(a[k].scores, b[k].scores)
            np.testing.assert_array_equal(a[k].labels, b[k].labels)


def test_doctests():
    res = doctest.testmod(train)
    assert res.failed == 0 and res.attempted > 0


def test_the_schedule_is_measured_after_the_warm_up_steps():
    from ecofusion_models.profiles import PROFILES

    full = PROFILES["full"]
    det, camera = train.detector_stages(full)
    smoke_det = train.detector_stages(PROFILES["smoke"])[0]
    # the rate the measurement window saw, over the budget that is left
    assert train.schedule_steps(25, 0.46, 70.0, det) == 25 + int(0.46 * (full.det_budget_s - 70.0))
    assert train.schedule_steps(25, 0.46, 70.0, camera) == 25 + int(0.46 * (full.camera_budget_s - 70.0))
    assert train.schedule_steps(3, 10.0, 1e9, smoke_det) == PROFILES["smoke"].det_min_steps
    assert train.schedule_steps(10, 1e6, 0.0, det) == full.det_max_steps


def test_evaluation_reports_ap_per_class_and_the_scene_table():
    torch.manual_seed(0)
    phi = mf.all_configurations()
    net = EcoFusionNet(CFG, n_configs=len(phi)).eval()
    for b in net.branches.values():
        b.roi_heads.score_thresh = 0.0
    t = compute_targets(net, _frames(2), phi, "test")
    m = train.evaluate_split(train.gate_predictions(net, t), t, phi)
    per_class = m["ap_late_fusion_per_class"]
    assert list(per_class) == mf.CLASSES
    assert per_class["car"]["n_gt"] == 2 and per_class["truck"]["n_gt"] == 2 and per_class["bus"]["n_gt"] == 0
    with_gt = [r["ap"] for r in per_class.values() if r["n_gt"]]
    assert np.isclose(np.mean(with_gt), m["map_late_fusion"])
    md = train.per_scene_markdown(m)
    assert "Late fusion AP per class (ground-truth boxes): car " in md and "bus n/a (0)" in md
    # a box or two of a class are too few to rank sensors by: the scene's classes are all sparse
    for r in m["per_scene"].values():
        assert r["sparse_classes"] == {"car": 1, "truck": 1}  # one frame per scene
        assert all(np.isnan(v) for v in r["map_supported"].values())
        assert r["best_sensor_by_map"] in train.PREMISE_BRANCHES
    assert "| car (1), truck (1) | " in md


def test_the_scene_table_says_when_the_premise_rests_on_a_sparse_class():
    # the committed pack's test motorway: one bus decides camera_left against radar
    def voc(aps):
        return {"map": float(np.mean(list(aps.values()))), "ap": aps, "n_gt": {1: 133, 2: 186, 3: 146, 4: 1}}

    radar = voc({1: 0.99, 2: 0.98, 3: 0.31, 4: 0.0})
    camera = voc({1: 0.92, 2: 0.97, 3: 0.52, 4: 1.0})
    assert camera["map"] > radar["map"] + 0.25
    from ecofusion_models import evaluate

    assert evaluate.sparse_classes(radar) == {4: 1}
    assert 0.0 < evaluate.supported_map(camera) - evaluate.supported_map(radar) < 0.05
    nan = float("nan")
    row = {
        "frames": 144,
        "map": {"radar": 0.57, "camera_left": 0.85, "camera_right": 0.61, "lidar": 0.47},
        "map_supported": {"radar": 0.81, "camera_left": 0.80, "camera_right": nan, "lidar": 0.62},
        "sparse_classes": {"bus": 1},
    }
    row["best_sensor_by_map"] = train._best(row["map"], train.PREMISE_BRANCHES)
    row["best_sensor_by_supported_map"] = train._best(row["map_supported"], train.PREMISE_BRANCHES)
    md = "\n".join(train._support_markdown({"motorway": row}))
    assert "| motorway | bus (1) | 0.570 / 0.810 | 0.850 / 0.800 | 0.610 / n/a | 0.470 / 0.620 | camera_left | radar (differs) |" in md
    assert train._support_markdown({"motorway": {k: v for k, v in row.items() if k != "map_supported"}}) == []


def test_the_camera_stage_trains_only_the_camera_frame_branches_and_invalidates_what_follows(tmp_path):
    from dataclasses import replace

    from ecofusion_models.profiles import PROFILES

    torch.manual_seed(0)
    net = EcoFusionNet(CFG, n_configs=len(mf.all_configurations()))
    profile = replace(PROFILES["smoke"], net=CFG, det_workers=1, batch=2, checkpoint_s=1e9)
    camera = train.detector_stages(profile)[1]
    assert camera.name == "camera" and set(camera.branches) == {"camera_left", "camera_right", "camera_both", "camera_lidar"}
    stale = tmp_path / "targets.pt"
    stale.write_bytes(b"computed from the old weights")
    before = {k: v.clone() for k, v in net.state_dict().items()}
    stage = replace(camera, budget_s=0.0, min_steps=3)
    train.train_stage(net, _frames(3), profile, stage, tmp_path, invalidate=["targets.pt"])

    after = net.state_dict()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert not stale.exists(), "the targets computed from the old weights must go"
    assert moved, "the stage trained nothing"
    for k in moved:
        assert k.startswith(tuple(f"branches.{b}." for b in camera.branches)), f"{k} changed"
    # the stems ran frozen: weights and batch-norm statistics alike
    assert not any(k.startswith("stems.") for k in moved)
    ck = torch.load(tmp_path / "camera.pt", weights_only=False)
    assert ck["done"] and ck["step"] >= stage.min_steps and ck["stage"] == "camera"
    # a finished stage is skipped, and then removes nothing
    stale.write_bytes(b"new")
    train.train_stage(net, _frames(3), profile, stage, tmp_path, invalidate=["targets.pt"])
    assert stale.exists()


def test_a_checkpoint_of_another_network_is_refused_with_the_fields_that_differ(tmp_path):
    import dataclasses

    import pytest

    from ecofusion_models.profiles import PROFILES

    old = EcoFusionNet(CFG, n_configs=3, pretrained=False)
    torch.save({"model": old.state_dict(), "net_cfg": CFG.to_dict(), "step": 1, "total": 2, "spent_s": 1.0, "workers": 1}, tmp_path / "det.pt")
    new_cfg = dataclasses.replace(CFG, camera_backbone="efficientnet_lite0")
    profile = dataclasses.replace(PROFILES["smoke"], net=new_cfg, det_workers=1)
    stage = train.detector_stages(profile)[0]
    with pytest.raises(train.TrainError, match="camera_backbone 'resnet' -> 'efficientnet_lite0'.*another --work"):
        train.train_stage(EcoFusionNet(new_cfg, n_configs=3, pretrained=False), _frames(1), profile, stage, tmp_path)
    # a state of other shapes without a config says it does not fit, not a torch traceback
    with pytest.raises(train.TrainError, match="does not fit this network"):
        train.load_state(EcoFusionNet(new_cfg, n_configs=3, pretrained=False), old.state_dict(), "det.pt")


def test_pretrained_parts_train_at_the_pretrained_rate_at_most():
    import dataclasses

    from ecofusion_models.profiles import PROFILES

    cfg = dataclasses.replace(CFG, camera_backbone="efficientnet_lite0")
    net = EcoFusionNet(cfg, n_configs=3, pretrained=False)
    profile = PROFILES["full"]
    det, camera = train.detector_stages(profile)
    groups = train.param_groups(net, det, profile)
    assert [g["lr_scale"] for g in groups] == [1.0, profile.pretrained_lr / profile.lr]
    names = {id(p): n for n, p in net.named_parameters()}
    slow = {names[id(p)].split(".")[1] for p in groups[1]["params"]}
    assert slow == {"camera", "camera_left", "camera_right"}
    assert sum(len(g["params"]) for g in groups) == len(list(net.stems.parameters())) + len(list(net.branches.parameters()))
    # the camera stage (frozen stems, camera_lr 0.01) keeps the rate; ResNet cameras: one group
    assert [g["lr_scale"] for g in train.param_groups(net, camera, profile)] == [1.0, 1.0]
    assert len(train.param_groups(EcoFusionNet(CFG, n_configs=3, pretrained=False), det, profile)) == 1


def test_a_one_branch_configuration_is_scored_fused_as_the_service_fuses_it():
    """``ecofusion eval`` and the service pass every configuration through weighted boxes
    fusion, one branch included; Python's figures must score the same boxes (they once took a
    lone branch's raw output and sat about 0.02 mAP under the service's)."""
    from ecofusion_models.fusion import Detections
    from ecofusion_models.nets import BRANCHES

    phi = mf.all_configurations()
    assert phi[0] == [0], "the radar branch alone is configuration 0"
    empty = Detections.empty()
    # two overlapping radar boxes of one class: fusion merges them into one
    radar = Detections(np.array([[100.0, 100.0, 200.0, 200.0], [104.0, 102.0, 204.0, 198.0]]), np.array([0.9, 0.6]), np.array([1, 1]))
    dets = {b: (radar if b == "radar" else empty) for b in BRANCHES}
    gt = (np.array([[100.0, 100.0, 200.0, 200.0], [104.0, 102.0, 204.0, 198.0]]), np.array([1, 1]), np.zeros(2, dtype=bool))
    t = train.Targets(torch.zeros(0), np.zeros((1, len(phi)), np.float32), [dets], ["city"], [gt], ["s"])
    boxes, scores, _ = train._config_dets(t, [0])[0]
    assert len(boxes) == 1, "a lone branch's overlapping boxes were not fused"
    np.testing.assert_allclose(scores, [0.75])
    # the selection scores what it chose the same way: one fused box finds one of two objects
    pred = np.full((1, len(phi)), 9.0, np.float32)
    pred[0, 0] = 0.0
    sel = train.selection_metrics({"attention": pred, "deep": pred}, t, phi)
    assert sel["attention"]["most_chosen"][0] == [0]
    assert np.isclose(sel["attention"]["map"], 0.5)
