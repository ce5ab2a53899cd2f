"""A pack written from random weights passes its own parity check, and a tampered one fails it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from ecofusion_models import manifest as mf
from ecofusion_models import parity
from ecofusion_models.export import write_pack
from ecofusion_models.nets import FEATURES, EcoFusionNet, NetConfig

CFG = NetConfig(width=8, camera_hw=(94, 168), bev_hw=(96, 96), head_channels=8, representation=32)


def fixture_inputs(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for k, (kind, _) in FEATURES.items():
        geo = CFG.stem_geometry(kind)
        x = rng.integers(0, 256, (1, *geo.native_hw, geo.channels), dtype=np.uint8)
        if kind.startswith("lidar"):
            x = (x * (rng.random(x.shape) < 0.02)).astype(np.uint8)
        out[k] = x
    return out


@pytest.fixture(scope="module")
def pack(tmp_path_factory):
    torch.manual_seed(0)
    net = EcoFusionNet(CFG, n_configs=127).eval()
    out = tmp_path_factory.mktemp("pack")
    phi = mf.all_configurations()
    write_pack(
        net,
        out,
        name="test",
        knowledge={"fog": 0, "city": 14},
        knowledge_losses={"fog": [1.0] * len(phi)},
        provenance={"dataset": "random", "command": "pytest", "commit": "none", "profile": "test", "metrics": {}},
        fixture_inputs=fixture_inputs(),
        fixture={"source": "random uint8, numpy PCG64 seed 0"},
    )
    return out


def test_pack_passes_parity(pack):
    assert parity.check_pack(pack) == []
    assert parity.main(["--pack", str(pack)]) == 0


def test_parity_json_has_what_rust_needs(pack):
    ref = json.loads((pack / "parity.json").read_text())
    assert set(ref["features"]) == set(FEATURES)
    f = ref["features"]["radar"]
    assert len(f["samples"]) <= parity.N_SAMPLES and f["stride"] >= 1
    assert len(ref["branches"]) == 7
    assert len(ref["gates"]["attention"]) == 127
    assert str(mf.late_fusion_index()) in ref["configurations"]
    for k, v in ref["fixture"]["inputs"].items():
        assert len(v["sha256"]) == 64, k


def test_tampered_pack_fails_parity(pack, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(pack, bad)
    torch.manual_seed(1)
    other = EcoFusionNet(CFG, n_configs=127).eval()
    from ecofusion_models.export import export_stem

    export_stem(other.stems["radar"], bad / mf.stem_file("radar"))
    problems = parity.check_pack(bad)
    assert any("features radar" in p for p in problems)
    assert parity.main(["--pack", str(bad)]) == 1


def test_changed_fixture_is_refused(pack, tmp_path):
    bad = tmp_path / "bad2"
    shutil.copytree(pack, bad)
    inputs = fixture_inputs(seed=5)
    np.savez_compressed(bad / "parity_inputs.npz", **inputs)
    with pytest.raises(parity.ParityError, match="SHA-256"):
        parity.check_pack(bad)
