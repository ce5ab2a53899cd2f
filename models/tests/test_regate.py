"""The gates' input choice (nets.GATE_FEATURES) and regate.py: new gates for an exported pack."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from ecofusion_models import cli
from ecofusion_models import manifest as mf
from ecofusion_models import regate
from ecofusion_models import train as T
from ecofusion_models.export import export_gate
from ecofusion_models.nets import FEATURES, GATE_FEATURES, EcoFusionNet, NetConfig
from ecofusion_models.profiles import PROFILES

REPO = Path(__file__).resolve().parents[2]
TINY_PACK = REPO / "service" / "tests" / "fixtures" / "tiny-pack"
SMALL = dict(width=4, camera_hw=(94, 168), bev_hw=(101, 101), bev_crop=None)


def test_gate_features_are_an_ordered_subset_of_the_features():
    assert list(GATE_FEATURES) == [k for k in FEATURES if k in GATE_FEATURES]
    with pytest.raises(ValueError, match="in that order"):
        NetConfig(gate_features=("radar", "camera_right"))
    with pytest.raises(ValueError, match="subset"):
        NetConfig(gate_features=("sonar",))
    with pytest.raises(ValueError, match="non-empty"):
        NetConfig(gate_features=())


def test_checkpoints_from_before_the_choice_read_every_stem():
    d = NetConfig().to_dict()
    del d["gate_features"]
    assert NetConfig.from_dict(d).gate_features == tuple(FEATURES)
    assert NetConfig.from_dict(NetConfig(gate_features=("radar",)).to_dict()).gate_features == ("radar",)


def test_gate_input_takes_the_gates_channels_from_every_stems():
    w = 2
    x = torch.arange(5 * w, dtype=torch.float32)[None, :, None, None].expand(3, -1, 4, 4).clone()
    t = T.Targets(x, np.zeros((3, 1), np.float32), [{}] * 3, ["fog"] * 3)
    cfg = NetConfig(width=w, gate_features=("camera_right", "lidar_bev"))
    got = T.gate_input(t, cfg)
    assert got.shape == (3, 2 * w, 4, 4)
    assert got[0, :, 0, 0].tolist() == [2.0, 3.0, 6.0, 7.0]  # camera_right is key 1, lidar_bev key 3
    with pytest.raises(T.TrainError, match="expected 20"):
        T.gate_input(t, NetConfig(width=4))


def test_gate_input_with_lite0_cameras_takes_their_16_channels():
    w = 2
    # camera_left, camera_right 16 each, then radar, lidar_bev, lidar_forward 2 each
    x = torch.arange(32 + 3 * w, dtype=torch.float32)[None, :, None, None].expand(2, -1, 1, 1).clone()
    t = T.Targets(x, np.zeros((2, 1), np.float32), [{}] * 2, ["fog"] * 2)
    cfg = NetConfig(width=w, gate_features=("camera_right", "radar"), camera_backbone="efficientnet_lite0")
    got = T.gate_input(t, cfg)
    assert got[0, :, 0, 0].tolist() == list(range(16, 34))
    with pytest.raises(T.TrainError, match="expected 38"):
        T.gate_input(T.Targets(x[:, :10], t.losses, t.dets, t.scenes), cfg)


def test_regate_reads_the_camera_backbone_from_the_stems_channels():
    def manifest(camera: int, bev: int) -> dict:
        shape = lambda c: {"output": {"shape": [1, c, 8, 8]}}
        return {"stems": [{"kind": "camera", **shape(camera)}, {"kind": "radar", **shape(bev)}, {"kind": "lidar_bev", **shape(bev)}, {"kind": "lidar_forward", **shape(bev)}]}

    prof = PROFILES["full"]
    assert regate.net_config(prof, manifest(12, 12), None).camera_backbone == "resnet"
    cfg = regate.net_config(prof, manifest(16, 12), None)
    assert (cfg.camera_backbone, cfg.width) == ("efficientnet_lite0", 12)
    with pytest.raises(regate.RegateError, match="neither"):
        regate.net_config(prof, manifest(20, 12), None)


def test_sensor_dropout_zeroes_only_the_dropped_sensors_features():
    keys = ("camera_right", "radar", "lidar_bev")
    phi = mf.all_configurations()
    masks = T.sensor_masks(phi)
    x = torch.ones(64, 3 * 2, 2, 2)
    valid = torch.ones(64, len(phi), dtype=torch.bool)
    g = torch.Generator().manual_seed(0)
    out, v = T.sensor_dropout(x, valid, 2, masks, 1.0, g, keys)
    ch = T.feature_channels(2, keys)
    assert bool((out[:, ch["camera_right"]] == 1).all()), "a camera is never dropped"
    radar_off = (out[:, ch["radar"]] == 0).flatten(1).all(1)
    lidar_off = (out[:, ch["lidar_bev"]] == 0).flatten(1).all(1)
    assert bool((radar_off | lidar_off).all()) and bool(radar_off.any()) and bool(lidar_off.any())
    # a configuration needing a dropped sensor is left out of the loss
    assert bool((v[radar_off][:, masks["radar"]] == 0).all())
    assert bool(v[~radar_off & lidar_off][:, ~masks["lidar"] & ~masks["radar"]].all())


def test_energy_counts_the_gates_stems_once():
    p2 = mf.px2_energy()
    e = T.configuration_energy([0], stems_ran=GATE_FEATURES)
    want = p2["stems"]["camera"]["energy_j"] + p2["stems"]["radar"]["energy_j"] + p2["stems"]["lidar_bev"]["energy_j"] + p2["branches"]["radar"]["energy_j"]
    assert e == pytest.approx(want)
    # radar_lidar needs two of the gate's stems: they are not counted twice
    rl = [6]
    assert T.configuration_energy(rl, stems_ran=GATE_FEATURES) == pytest.approx(
        p2["stems"]["camera"]["energy_j"] + p2["stems"]["radar"]["energy_j"] + p2["stems"]["lidar_bev"]["energy_j"] + p2["branches"]["radar_lidar"]["energy_j"]
    )
    assert T.configuration_energy(rl) < T.configuration_energy(rl, stems_ran=GATE_FEATURES)


def test_an_exported_gate_names_its_inputs_by_feature_key(tmp_path):
    keys = ("camera_right", "radar", "lidar_bev")
    cfg = NetConfig(**SMALL, gate_features=keys)
    net = EcoFusionNet(cfg, n_configs=5).eval()
    shapes = {k: cfg.feature_shape(k) for k in FEATURES}
    spec = export_gate(net.gates["attention"], shapes, 5, tmp_path / "g.onnx", keys)
    assert [t["name"] for t in spec["inputs"]] == list(keys)
    sess = ort.InferenceSession(str(tmp_path / "g.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == list(keys)
    feats = {k: np.random.default_rng(1).standard_normal(shapes[k]).astype(np.float32) for k in keys}
    got = sess.run(None, feats)[0]
    with torch.no_grad():
        want = net.gates["attention"]([torch.from_numpy(feats[k]) for k in keys]).numpy()
    assert np.abs(got - want).max() < 1e-4


def test_regate_without_calibration_sequences_says_how_to_make_them(tmp_path):
    if not TINY_PACK.is_dir():
        pytest.skip("service/tests/fixtures/tiny-pack not in this checkout")
    with pytest.raises(regate.RegateError, match="--purposes calib test"):
        regate.regate(TINY_PACK, tmp_path, tmp_path / "work", PROFILES["smoke"])


def test_regate_writes_gates_that_read_the_chosen_stems(tmp_path, simulator):
    if not TINY_PACK.is_dir():
        pytest.skip("service/tests/fixtures/tiny-pack not in this checkout")
    data = tmp_path / "data"
    for name, scene, seed, set_ in (("fog_1_0", "fog", 11, "validation"), ("city_2_0", "city", 12, "validation"), ("fog_3_0", "fog", 13, "test")):
        r = subprocess.run(
            [*simulator, "generate", "--scene", scene, "--seconds", "1", "--seed", str(seed), "--out", str(data / name), "--set", set_, "--threads", "2"],
            capture_output=True,
            text=True,
        )
        assert r.returncode == 0, r.stderr
    pack = tmp_path / "pack"
    shutil.copytree(TINY_PACK, pack)
    before = json.loads((pack / "manifest.json").read_text())
    work = tmp_path / "work"
    m = regate.regate(pack, data, work, PROFILES["smoke"], ("radar", "lidar_bev"), provenance={"command": "test"})
    assert m["frames"]["val"] > 0 and m["frames"]["test"] > 0
    assert m["ecofusion_selection"]["gate_features"] == ["radar", "lidar_bev"]
    after = json.loads((pack / "manifest.json").read_text())
    for kind in ("deep", "attention"):
        assert [i["tensor"]["name"] for i in after["gates"][kind]["inputs"]] == ["radar", "lidar_bev"]
        assert [(i["stem"], i["sensor"]) for i in after["gates"][kind]["inputs"]] == [("radar", "radar"), ("lidar_bev", "lidar")]
    assert after["provenance"]["regate"]["command"] == "test" and after["provenance"]["regate"]["gate_features"] == ["radar", "lidar_bev"]
    assert after["stems"] == before["stems"] and after["branches"] == before["branches"] and after["gates"]["knowledge"] == before["gates"]["knowledge"]
    mf.validate(after)
    assert "retrained on the pack's own ONNX stems" in (pack / "SCENES.md").read_text()
    assert "`radar`, `lidar_bev`" in (pack / "SCENES.md").read_text()
    # the cached targets are reused by a second run on the same pack and data
    stamp = (work / "targets_val.pt").stat().st_mtime_ns
    regate.regate(pack, data, work, PROFILES["smoke"], ("radar", "lidar_bev"))
    assert (work / "targets_val.pt").stat().st_mtime_ns == stamp


PACK = REPO / "models" / "pack"


def _regate_inputs(tmp_path):
    """A copy of the committed pack (it has a parity fixture) and fresh gates for it."""
    if not (PACK / "parity.json").is_file():
        pytest.skip("models/pack has no parity.json in this checkout")
    pack = tmp_path / "pack"
    shutil.copytree(PACK, pack)
    m = mf.load(pack / "manifest.json")
    cfg = regate.net_config(PROFILES["full"], m, None)
    torch.manual_seed(1)
    net = EcoFusionNet(cfg, n_configs=len(m["configurations"]), pretrained=False)
    return pack, net, len(m["configurations"])


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_gates_that_fail_export_parity_leave_the_pack_as_it_was(tmp_path, monkeypatch):
    pack, net, n = _regate_inputs(tmp_path)
    before = _files(pack)
    monkeypatch.setattr(regate.parity, "regenerate", lambda p: ({}, ["gate attention: max abs diff 1e-1"]))
    with pytest.raises(regate.RegateError, match="the pack is unchanged") as e:
        regate.write_gates(pack, net, n, {"command": "test"}, "new table\n")
    assert _files(pack) == before
    stage = tmp_path / ".pack.regate"
    assert str(stage) in str(e.value) and (stage / "SCENES.md").read_text() == "new table\n"


def test_gates_that_pass_export_parity_replace_the_packs_and_nothing_else(tmp_path):
    pack, net, n = _regate_inputs(tmp_path)
    (pack / regate.RESCORE_FILE).write_text("{}\n")
    before = _files(pack)
    regate.write_gates(pack, net, n, {"command": "test"}, "new table\n")
    after = _files(pack)
    changed = {f for f in after if after[f] != before[f]}
    assert changed == set(regate.REGATED_FILES)
    # rescore.json scored the old gates: gone, and nothing else is
    assert after.keys() == before.keys() - {regate.RESCORE_FILE}
    assert not (tmp_path / ".pack.regate").exists()
    m = mf.load(pack / "manifest.json")
    assert m["provenance"]["regate"] == {"command": "test"} and (pack / "SCENES.md").read_text() == "new table\n"
    ref = json.loads((pack / "parity.json").read_text())
    assert ref["export_parity"]["holds"] and not ref["export_parity"]["mismatches"], ref["export_parity"]["mismatches"][:3]


def test_target_smoothing_stays_inside_a_sequence_and_needs_the_sequences():
    losses = np.array([[1.0, 0.0], [3.0, 0.0], [5.0, 3.0], [100.0, 7.0], [200.0, 9.0]], np.float32)
    t = T.Targets(torch.zeros(0), losses, [{}] * 5, ["city"] * 5, sequences=["a", "a", "a", "b", "b"])
    got = T.smoothed_losses(t, 2)
    assert got[:3, 0].tolist() == pytest.approx([3.0, 3.0, 3.0]) and got[3:, 0].tolist() == pytest.approx([150.0, 150.0])
    assert got[:, 1].tolist() == pytest.approx([1.0, 1.0, 1.0, 8.0, 8.0])
    assert T.smoothed_losses(t, 0) is losses
    with pytest.raises(T.TrainError, match="each frame's sequence"):
        T.smoothed_losses(T.Targets(torch.zeros(0), losses, [{}] * 5, ["city"] * 5), 1)


def test_gate_targets_shrink_toward_each_scene_kinds_own_mean():
    losses = np.array([[1.0, 2.0], [3.0, 2.0], [10.0, 0.0], [20.0, 4.0]], np.float32)
    t = T.Targets(torch.zeros(0), losses, [{}] * 4, ["fog", "fog", "city", "city"], sequences=["a", "a", "b", "c"])
    got = T.gate_targets(t, 0, 0.25)
    # fog's mean is (2, 2), city's (15, 2): each frame keeps a quarter of its distance to its own scene's mean
    assert got[:, 0].tolist() == pytest.approx([1.75, 2.25, 13.75, 16.25])
    assert got[:, 1].tolist() == pytest.approx([2.0, 2.0, 1.5, 2.5])
    # the scene means are kept exactly, so the knowledge table's choice per scene does not move
    for s in ("fog", "city"):
        m = np.array(t.scenes) == s
        assert got[m].mean(0) == pytest.approx(losses[m].mean(0))
    # smoothing applies to the frame's own part, inside its sequence (frames 0 and 1 share "a")
    assert T.gate_targets(t, 1, 0.0)[:, 0].tolist() == pytest.approx([2.0, 2.0, 15.0, 15.0])
    assert T.gate_targets(t, 1, 0.5)[:2, 0].tolist() == pytest.approx([2.0, 2.0])
    assert T.gate_targets(t, 0, 1.0) is losses
    with pytest.raises(T.TrainError, match="must lie in"):
        T.gate_targets(t, 0, 1.5)
    with pytest.raises(T.TrainError, match="scene kind"):
        T.gate_targets(T.Targets(torch.zeros(0), losses, [{}] * 4, ["fog"] * 3, sequences=["a"] * 4), 0, 0.5)


def test_the_full_profile_shrinks_its_gate_targets():
    from ecofusion_models.profiles import PROFILES

    full = PROFILES["full"]
    assert 0.0 < full.gate_target_frame_weight < 1.0 and full.gate_target_smoothing == 4


def test_a_swap_stopped_halfway_is_completed_not_mixed(tmp_path, monkeypatch):
    """The process dies after the first checked file moved in: the pack mixes new and old
    files until the next regate (or ``cli regate --finish``) completes the swap."""
    pack, net, n = _regate_inputs(tmp_path)
    (pack / regate.RESCORE_FILE).write_text("{}\n")
    before = _files(pack)
    stage = regate.stage_of(pack)
    real, moved = os.replace, []

    def dies_after_one(src, dst):
        if Path(src).parent == stage and Path(dst).parent == pack:
            if moved:
                raise KeyboardInterrupt("the process stops mid-swap")
            moved.append(Path(dst).name)
        real(src, dst)

    monkeypatch.setattr(regate.os, "replace", dies_after_one)
    with pytest.raises(KeyboardInterrupt):
        regate.write_gates(pack, net, n, {"command": "test"}, "new table\n")
    monkeypatch.setattr(regate.os, "replace", real)
    half = _files(pack)
    assert moved == [regate.REGATED_FILES[0]] and half[moved[0]] != before[moved[0]]
    assert half["manifest.json"] == before["manifest.json"], "the manifest moves last"
    assert (stage / regate.CHECKED_MARK).is_file()
    assert cli.main(["regate", "--pack", str(pack), "--finish"]) == 0
    after = _files(pack)
    assert {f for f in after if after[f] != before.get(f)} == set(regate.REGATED_FILES)
    assert regate.RESCORE_FILE not in after and not stage.exists()
    assert mf.load(pack / "manifest.json")["provenance"]["regate"] == {"command": "test"}
    assert not regate.finish_interrupted_swap(pack), "nothing left to finish"


def test_an_unchecked_stage_is_never_swapped_in(tmp_path, monkeypatch):
    pack, net, n = _regate_inputs(tmp_path)
    before = _files(pack)
    monkeypatch.setattr(regate.parity, "regenerate", lambda p: ({}, ["gate deep: max abs diff 1e-1"]))
    with pytest.raises(regate.RegateError):
        regate.write_gates(pack, net, n, {"command": "test"}, "new table\n")
    assert not regate.finish_interrupted_swap(pack)
    assert _files(pack) == before and regate.stage_of(pack).is_dir()


def test_regate_without_data_or_finish_is_a_clear_error(tmp_path, caplog):
    assert cli.main(["regate", "--pack", str(tmp_path)]) == 1
    assert "regate needs --data" in caplog.text


def test_doctests():
    import doctest

    res = doctest.testmod(regate)
    assert res.attempted > 0 and res.failed == 0
