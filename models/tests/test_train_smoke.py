"""The smoke profile end to end: simulate, cache, train, targets, gates, evaluate, export, parity.

Runs the real CLI in a subprocess on data from the real simulator (``$ECOFUSION_SIM`` or
``cargo run --release -p ecofusion-drivers --bin ecofusion-sim``); skipped when neither is
available. Budget: under 3 minutes on 2 cores.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def _have_simulator() -> bool:
    return bool(os.environ.get("ECOFUSION_SIM")) or shutil.which("cargo") is not None


@pytest.mark.skipif(not _have_simulator(), reason="needs ecofusion-sim ($ECOFUSION_SIM) or cargo")
def test_smoke_profile_end_to_end(tmp_path):
    data, out, work = tmp_path / "data", tmp_path / "pack", tmp_path / "work"
    env = {**os.environ, "PYTHONPATH": str(REPO / "models"), "OMP_WAIT_POLICY": "PASSIVE"}
    # 180 s is the budget on an otherwise idle 2-core machine; other jobs sharing the cores
    # (load average above 3) stretch it, so the bound doubles then.
    budget = 180 if os.getloadavg()[0] <= 3 else 360
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "ecofusion_models.cli", "train", "--profile", "smoke", "--data", str(data), "--out", str(out), "--work", str(work)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    elapsed = time.monotonic() - t0
    assert r.returncode == 0, r.stderr[-4000:]
    assert elapsed < budget, f"smoke profile took {elapsed:.0f} s (budget {budget} s)"

    from ecofusion_models import manifest as mf
    from ecofusion_models import parity

    m = mf.load(out / "manifest.json")
    for f in [s["file"] for s in m["stems"]] + [b["file"] for b in m["branches"]] + [m["gates"][g]["file"] for g in ("deep", "attention")]:
        assert (out / f).is_file(), f
    prov = m["provenance"]
    assert prov["profile"] == "smoke" and "--profile smoke" in prov["command"]
    metrics = prov["metrics"]
    assert set(metrics["map_branch"]) == {b["branch"] for b in m["branches"]}
    assert metrics["map_implementation"].startswith("ecofusion_models.evaluate.voc_map")
    assert metrics["frames"] > 0 and set(metrics["per_scene"]) <= set(mf.SCENES)
    assert "gate_attention_spearman" in metrics
    assert set(m["gates"]["knowledge"]) == set(mf.SCENES)  # the smoke data has every scene kind
    assert all(len(r) == 127 for r in m["gates"]["knowledge_losses"].values())
    assert (out / "SCENES.md").read_text().startswith("# Per-scene results")
    assert sum(p.stat().st_size for p in out.iterdir()) < 24 * 2**20
    assert parity.check_pack(out) == []
    log = (work / "train.log").read_text()
    assert "eta" in log and "pack written" in log

    timing = dict(metrics["timing_s"])
    assert set(timing) == {"detectors", "calibration", "targets", "gates", "this_run_before_export"}
    assert 0 < timing["detectors"] < timing["this_run_before_export"]

    # Rerunning resumes: every stage is found complete, and the pack is rewritten identically.
    before = json.loads((out / "parity.json").read_text())
    r = subprocess.run(
        [sys.executable, "-m", "ecofusion_models.cli", "train", "--profile", "smoke", "--data", str(data), "--out", str(out), "--work", str(work)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert "is complete" in r.stderr
    after = json.loads((out / "parity.json").read_text())
    # The same checkpoints are exported again: the stem features agree within the
    # parity tolerance. Branch detections are not compared exactly: with
    # random-quality weights a box near the score threshold can flip with the
    # float noise of a different torch thread count between the two runs.
    tol = before["tolerance"]["features"]
    assert after["features"].keys() == before["features"].keys()
    for k, f in before["features"].items():
        assert after["features"][k]["shape"] == f["shape"], k
        assert np.allclose(after["features"][k]["samples"], f["samples"], atol=tol, rtol=0), k
    assert after["branches"].keys() == before["branches"].keys()
    # The resumed run reports the stages' times from when they ran, not their loading.
    timing_after = mf.load(out / "manifest.json")["provenance"]["metrics"]["timing_s"]
    this_run = timing_after.pop("this_run_before_export")
    timing.pop("this_run_before_export")
    assert timing_after == timing and this_run < timing["detectors"]
