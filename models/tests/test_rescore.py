"""rescore.py: an exported pack re-scored from its ONNX files on a simulated test sequence."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from ecofusion_models import radiate, rescore

REPO = Path(__file__).resolve().parents[2]
TINY_PACK = REPO / "service" / "tests" / "fixtures" / "tiny-pack"


def test_missing_pack_names_the_path_and_the_fix(tmp_path):
    with pytest.raises(rescore.RescoreError, match=r"manifest\.json: missing .*cargo xtask train"):
        rescore.PackRunner(tmp_path)


def test_no_test_sequence_is_a_clear_error(tmp_path):
    with pytest.raises(rescore.RescoreError, match="no sequence whose meta.json set is `test`"):
        rescore.test_sequences(tmp_path)


def test_rescore_writes_scenes_and_says_which_ground_truth(tmp_path, simulator):
    sim = simulator
    if not TINY_PACK.is_dir():
        pytest.skip("service/tests/fixtures/tiny-pack not in this checkout")
    data = tmp_path / "data"
    seq = data / "fog_5_0"
    r = subprocess.run([*sim, "generate", "--scene", "fog", "--seconds", "1", "--seed", "5", "--out", str(seq), "--threads", "2"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    pack = tmp_path / "pack"
    shutil.copytree(TINY_PACK, pack)
    m = rescore.rescore(pack, data, max_frames=3)
    assert m["frames"] == 3 and set(m["per_scene"]) == {"fog"}
    assert m["ground_truth"] == ["annotations+sensor_truth"]
    assert set(m["map_branch"]) == {"radar", "camera_left", "camera_right", "lidar", "camera_both", "camera_lidar", "radar_lidar"}
    rescore.write(pack, m)
    assert "Re-scored from the pack's ONNX files" in (pack / "SCENES.md").read_text()
    assert json.loads((pack / "rescore.json").read_text())["frames"] == 3
    # RADIATE's layout without the simulator's sensor truth: the annotations alone.
    (seq / radiate.SENSOR_TRUTH_FILE).unlink()
    assert rescore.rescore(pack, data, max_frames=3)["ground_truth"] == ["annotations"]
