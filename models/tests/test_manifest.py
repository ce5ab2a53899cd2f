"""The manifest the pack writer produces is one ``ecofusion_types::manifest::Manifest`` accepts."""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from ecofusion_models import manifest as mf
from ecofusion_models.nets import BRANCHES, FEATURES, NetConfig

REPO = Path(__file__).resolve().parents[2]


def _specs(cfg: NetConfig):
    t = lambda name, dtype, shape: {"name": name, "dtype": dtype, "shape": list(shape)}  # noqa: E731
    stems = {}
    for k in ("camera", "radar", "lidar_bev", "lidar_forward"):
        g = cfg.stem_geometry(k)
        stems[k] = {"input": t("image", "uint8", (1, *g.native_hw, g.channels)), "output": t("features", "float32", (1, cfg.width, *g.feature_hw()))}
    from ecofusion_models.nets import BRANCH_INPUTS

    branches = {
        b: {
            "inputs": [t(k, "float32", cfg.feature_shape(k)) for k in BRANCH_INPUTS[b]],
            "outputs": [t("boxes", "float32", (-1, 4)), t("scores", "float32", (-1,)), t("labels", "int64", (-1,))],
        }
        for b in BRANCHES
    }
    gates = {g: {"inputs": [t(k, "float32", cfg.feature_shape(k)) for k in FEATURES], "output": t("losses", "float32", (1, 127))} for g in ("deep", "attention")}
    return stems, branches, gates


@pytest.fixture
def manifest() -> dict:
    stems, branches, gates = _specs(NetConfig())
    return mf.build_manifest(
        name="t",
        stem_specs=stems,
        branch_specs=branches,
        gate_specs=gates,
        knowledge={"fog": 0, "city": mf.late_fusion_index()},
        knowledge_losses={"fog": [0.5] * 127},
        provenance={"dataset": "d", "command": "c", "commit": "x", "profile": "smoke", "metrics": {"map_late_fusion": 0.1}},
    )


def test_configurations_are_the_bitmask_order():
    phi = mf.all_configurations()
    assert len(phi) == 127 and len({tuple(c) for c in phi}) == 127
    for i, c in enumerate(phi):
        assert sum(1 << b for b in c) == i + 1
    assert phi[mf.late_fusion_index()] == [0, 1, 2, 3]
    assert mf.configuration_sensors([6]) == {"radar", "lidar"}


def test_px2_profile_matches_design():
    p = mf.px2_energy()
    late = sum(p["stems"][k]["energy_j"] for k in ("camera", "camera", "radar", "lidar_bev")) + 4 * p["branches"]["radar"]["energy_j"]
    assert abs(late - 3.798) < 0.01  # paper Table 2, late fusion
    assert p["platform_power_w"] == 45.4


def test_built_manifest_validates_and_names_files(manifest):
    mf.validate(manifest)
    assert [b["file"] for b in manifest["branches"]] == [f"branch_{b}.onnx" for b in BRANCHES]
    assert manifest["branches"][0]["frame_size"] == [1152, 1152]
    assert manifest["branches"][2]["frame_size"] == [672, 376]
    assert manifest["calibration"]["camera_right_intrinsics"]["fx"] == pytest.approx(337.873451599077)
    assert [i["tensor"]["name"] for i in manifest["gates"]["attention"]["inputs"]] == list(FEATURES)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda m: m["branches"].reverse(), "branches"),
        (lambda m: m["configurations"].append([]), "empty"),
        (lambda m: m["configurations"].append([1, 1]), "repeated"),
        (lambda m: m["gates"]["knowledge"].update(fog=500), "Φ has"),
        (lambda m: m["gates"]["knowledge_losses"].update(fog=[1.0]), "entries"),
        (lambda m: m["energy"]["px2"]["branches"].pop("lidar"), "no cost for branch lidar"),
        (lambda m: m.pop("lidar_raster"), "missing keys"),
        (lambda m: m["stems"][0].update(extra=1), "unknown keys"),
        (lambda m: m.update(format_version=2), "format_version"),
    ],
)
def test_validate_rejects(manifest, mutate, message):
    bad = copy.deepcopy(manifest)
    mutate(bad)
    with pytest.raises(mf.ManifestError, match=message):
        mf.validate(bad)


def test_load_names_the_json_position(tmp_path):
    p = tmp_path / "manifest.json"
    p.write_text('{"format_version": 1,\n "name": }')
    with pytest.raises(mf.ManifestError, match=r"manifest.json:2:"):
        mf.load(p)


def _rust_validator() -> list[str] | None:
    exe = REPO / "target" / "debug" / "examples" / "validate_manifest"
    if os.environ.get("ECOFUSION_SKIP_CARGO") != "1" and shutil.which("cargo"):
        r = subprocess.run(
            ["cargo", "build", "-q", "-p", "ecofusion-types", "--example", "validate_manifest"], cwd=REPO, capture_output=True, text=True
        )
        if r.returncode == 0 and exe.is_file():
            return [str(exe)]
    return [str(exe)] if exe.is_file() else None


def test_rust_accepts_the_manifest(manifest, tmp_path):
    """Deserialises into the Rust struct and passes ``Manifest::validate`` (skipped without cargo)."""
    cmd = _rust_validator()
    if cmd is None:
        pytest.skip("cargo / the validate_manifest example is not available")
    path = tmp_path / "manifest.json"
    mf.write(manifest, path)
    r = subprocess.run(cmd + [str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    bad = json.loads(path.read_text())
    bad["gates"]["knowledge"]["fog"] = 999
    path.write_text(json.dumps(bad))
    r = subprocess.run(cmd + [str(path)], capture_output=True, text=True)
    assert r.returncode != 0 and "knowledge" in r.stderr
