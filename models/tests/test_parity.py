"""A pack written from random weights passes its own parity check, and a tampered one fails it;
the pipeline reference is the Python pipeline on the pack's ONNX Runtime outputs."""

from __future__ import annotations

import doctest
import json
import shutil

import numpy as np
import pytest
import torch

from ecofusion_models import manifest as mf
from ecofusion_models import parity
from ecofusion_models.export import write_pack
from ecofusion_models.nets import FEATURES, EcoFusionNet, NetConfig

CFG = NetConfig(width=8, camera_hw=(94, 168), bev_hw=(101, 101), head_channels=8, representation=32)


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


def test_doctests():
    res = doctest.testmod(parity)
    assert res.failed == 0 and res.attempted >= 4


def test_pack_passes_parity(pack, tmp_path):
    assert parity.check_pack(pack) == []
    assert parity.main(["--pack", str(pack), "--check-only"]) == 0
    copy = tmp_path / "copy"
    shutil.copytree(pack, copy)
    before = json.loads((copy / "parity.json").read_text())
    assert parity.main(["--pack", str(copy)]) == 0
    after = json.loads((copy / "parity.json").read_text())
    # Regenerating rewrites the ONNX Runtime sections to the same values and keeps the PyTorch ones.
    assert after == before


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
    assert ref["rounding"] == {"boxes_px": None, "scores": None}
    ep = ref["export_parity"]
    assert ep["holds"] and ep["mismatches"] == []
    assert set(ep["max_abs_diff"]) >= {"features", "gate", "branch_scores", "branch_boxes_px"}
    assert all(0 <= v <= ep["tolerance"].get(k.split("_", 1)[-1], 1.0) for k, v in ep["max_abs_diff"].items() if k != "label_mismatches")
    # Every recorded configuration is either compared or counted as open to float error.
    ties = ep["near_ties"]
    assert set(ties) == set(parity.TIE_COUNTS) and 0 < ties["tie_scores"] < ep["tolerance"]["scores"]
    compared = len(ref["configurations"]) - ties["configurations_undecidable"]
    assert ("configuration_boxes_px" in ep["max_abs_diff"]) == (compared > 0)
    p = ref["pipeline"]
    assert p["tolerance"] == {"boxes_px": 1e-4, "scores": 1e-5}
    assert p["wbf"] == {"iou_thr": 0.4, "skip_box_thr": 0.01, "conf_type": "avg", "image_size": [672, 376]}
    assert p["session"]["inter_op_threads"] == 1 and p["session"]["spinning"] is False
    assert set(p["features"]) == set(FEATURES) and len(p["gates"]["deep"]) == 127
    assert set(p["branches"]) == set(ref["branches"])
    phi = mf.all_configurations()
    assert [c["branches"] for c in p["configurations"]] == phi
    assert [c["index"] for c in p["configurations"]] == list(range(len(phi)))


def test_pipeline_is_the_python_pipeline_on_onnx_outputs(pack):
    """Recomputed here from the ONNX files: projection, then ensemble_boxes WBF per configuration."""
    from ecofusion_models.fusion import weighted_boxes_fusion
    from ecofusion_models.nets import BRANCHES
    from ecofusion_models.targets import to_camera

    ref = json.loads((pack / "parity.json").read_text())
    m = mf.load(pack / "manifest.json")
    out = parity.onnx_outputs(pack, m, parity.load_inputs(pack))
    for b in BRANCHES:
        boxes, scores, labels = out["branches"][b]
        rec = ref["pipeline"]["branches"][b]
        assert np.array_equal(np.asarray(rec["boxes"]).reshape(-1, 4), boxes.astype(np.float64)), b  # exact float32 values
        assert np.array_equal(rec["scores"], scores.astype(np.float64)) and rec["labels"] == labels.tolist(), b
    cam = {b: to_camera(b, *out["branches"][b]) for b in BRANCHES}
    n_boxes = 0
    for c in ref["pipeline"]["configurations"]:
        f = weighted_boxes_fusion([cam[BRANCHES[i]] for i in c["branches"]])
        assert c["labels"] == f.labels.tolist(), c["index"]
        assert np.allclose(c["boxes"], f.boxes.reshape(-1, 4), atol=5e-7, rtol=0) if len(f) else c["boxes"] == []
        assert np.allclose(c["scores"], f.scores, atol=5e-10, rtol=0)
        n_boxes += len(f)
    assert n_boxes > 0, "the random pack's fixture gives no fused box: the test would prove nothing"
    late = ref["pipeline"]["configurations"][mf.late_fusion_index()]
    assert late["branches"] == mf.LATE_FUSION and late["scores"] == sorted(late["scores"], reverse=True)


def test_tampered_pipeline_reference_fails_and_regenerates(pack, tmp_path):
    bad = tmp_path / "badp"
    shutil.copytree(pack, bad)
    ref = json.loads((bad / "parity.json").read_text())
    c = next(c for c in ref["pipeline"]["configurations"] if c["boxes"])
    c["boxes"][0][0] += 5e-5  # within the pipeline bound
    (bad / "parity.json").write_text(json.dumps(ref))
    assert parity.check_pack(bad) == []
    c["boxes"][0][0] += 1e-4  # now 1.5e-4 px off
    (bad / "parity.json").write_text(json.dumps(ref))
    problems = parity.check_pack(bad)
    assert any(p.startswith(f"pipeline configuration {c['index']} ") and "without a counterpart" in p for p in problems), problems
    assert parity.main(["--pack", str(bad), "--check-only"]) == 1
    del ref["pipeline"]
    (bad / "parity.json").write_text(json.dumps(ref))
    assert any("no pipeline section" in p for p in parity.check_pack(bad))
    # The parity command alone writes it back.
    assert parity.main(["--pack", str(bad)]) == 0
    assert parity.check_pack(bad) == []
    assert json.loads((bad / "parity.json").read_text())["pipeline"] == json.loads((pack / "parity.json").read_text())["pipeline"]


def test_tampered_pack_fails_parity(pack, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(pack, bad)
    torch.manual_seed(1)
    other = EcoFusionNet(CFG, n_configs=127).eval()
    from ecofusion_models.export import export_stem

    export_stem(other.stems["radar"], bad / mf.stem_file("radar"))
    problems = parity.check_pack(bad)
    assert any("features radar" in p for p in problems)
    assert parity.main(["--pack", str(bad), "--check-only"]) == 1
    # Regenerating records the failed export parity (and still exits 1).
    assert parity.main(["--pack", str(bad)]) == 1
    ep = json.loads((bad / "parity.json").read_text())["export_parity"]
    assert not ep["holds"] and any("features radar" in p for p in ep["mismatches"])
    assert ep["max_abs_diff"]["features"] > 1e-4


def test_changed_fixture_is_refused(pack, tmp_path):
    bad = tmp_path / "bad2"
    shutil.copytree(pack, bad)
    inputs = fixture_inputs(seed=5)
    np.savez_compressed(bad / "parity_inputs.npz", **inputs)
    with pytest.raises(parity.ParityError, match="SHA-256"):
        parity.check_pack(bad)


def test_matching_allows_what_float_error_can_do_and_nothing_else():
    def dets(rows):
        return {"boxes": [[x, 0, x + 10, 10] for x, _ in rows], "scores": [s for _, s in rows], "labels": [1] * len(rows)}

    def problems(a, b, exchanges=True):
        out: list[str] = []
        parity._cmp_dets("t", a, b, 1e-4, 0.01, out, {}, "branch", exchanges)
        return out

    rows = [(100.0 * i, 0.9 - 0.05 * i) for i in range(10)]
    want = dets(rows)
    swapped = rows.copy()
    swapped[3], swapped[4] = swapped[4], swapped[3]
    assert problems(want, dets(swapped), exchanges=False) == []
    moved = dets(rows)
    moved["boxes"][2][0] += 0.02
    assert problems(want, moved) and problems(want, moved, exchanges=False)
    nms = rows.copy()
    nms[5] = (502.0, rows[5][1] + 5e-5)  # NMS kept the other of two overlapping near-tied candidates
    assert problems(want, dets(nms)) == [] and problems(want, dets(nms), exchanges=False)
    shifted = [(x + 2.0, s) for x, s in rows]  # every box moved 2 px: a defect, not near ties
    assert "exchanged at near ties" in problems(want, dets(shifted))[0]
    assert problems(want, dets(rows[:9]))
