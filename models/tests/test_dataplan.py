"""The data plan: disjoint seeds per purpose, and streaming generation that resumes."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from ecofusion_models import cli, dataplan
from ecofusion_models.dataplan import DataPlan, DataPlanError
from ecofusion_models.profiles import PROFILES
from ecofusion_models.radiate import SCENE_KINDS

REPO = Path(__file__).resolve().parents[2]


def test_purposes_never_share_a_seed_and_names_are_unique():
    plan = PROFILES["full"].data
    seqs = plan.sequences()
    by_purpose = {p: {s.seed for s in seqs if s.purpose == p} for p in dataplan.PURPOSES}
    assert not (by_purpose["train"] & by_purpose["calib"]) and not (by_purpose["test"] & (by_purpose["train"] | by_purpose["calib"]))
    assert len({s.name for s in seqs}) == len(seqs) == 8 * (20 + 4 + 3)
    # ten times the 768 training frames of the previous pack (radar at 4 Hz)
    assert plan.train * 8 * plan.seconds * 4 >= 7680
    assert {s.set for s in seqs if s.purpose == "calib"} == {dataplan.CALIB_SET}
    assert {s.set for s in seqs if s.purpose == "test"} == {"test"}


def test_a_plan_rejects_what_it_cannot_build():
    with pytest.raises(DataPlanError):
        DataPlan(train=0, calib=1, test=1, seconds=1.0, seed=1)
    with pytest.raises(DataPlanError, match="unknown"):
        DataPlan(train=1, calib=1, test=1, seconds=1.0, seed=1, scenes=("mars",))


def test_splits_follow_the_sets(tmp_path):
    for name, scene, set_ in [("fog_1_0", "fog", "train_good_and_bad_weather"), ("fog_2_0", "fog", "validation"), ("fog_3_0", "fog", "test")]:
        (tmp_path / name).mkdir()
        (tmp_path / name / "meta.json").write_text(json.dumps({"name": name, "scene": scene, "set": set_}))
    assert cli.split_sequences(tmp_path) == {"train": ["fog_1_0"], "val": ["fog_2_0"], "test": ["fog_3_0"]}
    assert cli.split_sequences(tmp_path, {"fog_1_0", "fog_3_0"}) == {"train": ["fog_1_0"], "val": [], "test": ["fog_3_0"]}


def _simulator() -> list[str] | None:
    exe = os.environ.get("ECOFUSION_SIM")
    if exe:
        return exe.split()
    built = REPO / "target" / "release" / "ecofusion-sim"
    if built.is_file():
        return [str(built)]
    return cli.simulator_command() if shutil.which("cargo") else None


@pytest.mark.skipif(_simulator() is None, reason="needs ecofusion-sim ($ECOFUSION_SIM) or cargo")
def test_prepare_streams_sequences_keeps_only_the_test_raw_and_resumes(tmp_path, caplog):
    plan = DataPlan(train=1, calib=1, test=1, seconds=0.5, seed=3, scenes=("fog",))
    data, cache = tmp_path / "data", tmp_path / "cache"
    seqs = dataplan.prepare(plan, data, cache, _simulator(), cwd=REPO)
    assert [s.name for s in seqs] == ["fog_1_0", "fog_2_0", "fog_3_0"]
    assert sorted(p.name for p in data.iterdir()) == ["fog_3_0"]  # train and calib raw deleted
    assert sorted(p.name for p in cache.iterdir() if not p.name.startswith(".")) == ["fog_1_0", "fog_2_0", "fog_3_0"]
    assert json.loads((cache / "fog_2_0" / "meta.json").read_text())["set"] == "validation"
    caplog.set_level("INFO")
    dataplan.prepare(plan, data, cache, _simulator(), cwd=REPO)
    assert "3 were ready, 0 built" in caplog.text
    # a cut-off run: the test sequence's cache is gone, its raw folder is reused
    shutil.rmtree(cache / "fog_3_0")
    dataplan.prepare(plan, data, cache, _simulator(), cwd=REPO)
    assert "2 were ready, 1 built" in caplog.text


@pytest.mark.skipif(_simulator() is None, reason="needs ecofusion-sim ($ECOFUSION_SIM) or cargo")
def test_two_workers_build_the_same_cache_as_one(tmp_path):
    plan = DataPlan(train=2, calib=1, test=1, seconds=0.5, seed=5, scenes=("night",))
    caches = {}
    for w in (1, 2):
        data, cache = tmp_path / f"data{w}", tmp_path / f"cache{w}"
        dataplan.prepare(plan, data, cache, _simulator(), cwd=REPO, workers=w)
        assert sorted(p.name for p in data.iterdir()) == ["night_4_0"]  # only the test raw is kept
        caches[w] = {
            p.relative_to(cache).as_posix(): p.read_bytes() for p in sorted(cache.rglob("*")) if p.is_file() and p.name != "meta.json"
        }
        metas = {p.parent.name: json.loads(p.read_text()) for p in cache.glob("*/meta.json")}
        assert sorted(metas) == ["night_1_0", "night_2_0", "night_3_0", "night_4_0"]
        for m in metas.values():
            m.pop("source")  # the raw folder it was cached from
        caches[w]["meta"] = json.dumps(metas, sort_keys=True).encode()
    assert caches[1].keys() == caches[2].keys()
    assert [k for k in caches[1] if caches[1][k] != caches[2][k]] == []


def test_doctests():
    import doctest

    from ecofusion_models import bands

    for mod in (dataplan, bands, cli):
        res = doctest.testmod(mod)
        assert res.attempted > 0 and res.failed == 0, mod.__name__


def test_band_ap_ignores_boxes_outside_the_band_and_unranged_boxes():
    import numpy as np

    from ecofusion_models.bands import band_maps

    gt = [(np.array([[0.0, 0.0, 10.0, 10.0], [20.0, 0.0, 30.0, 10.0], [40.0, 0.0, 50.0, 10.0]]), np.array([1, 1, 1]), np.array([False, False, False]))]
    ranges = [np.array([5.0, 50.0, np.nan])]
    # finds the near one and the camera-only one (no range: difficult, neither hit nor miss)
    det = [(np.array([[0.0, 0.0, 10.0, 10.0], [40.0, 0.0, 50.0, 10.0]]), np.array([0.9, 0.8]), np.array([1, 1]))]
    m = band_maps(det, gt, ranges, ((0, 20), (40, 70)))
    assert m == {"0-20": 1.0, "40-70": 0.0}


def test_simulate_rejects_unknown_purposes(tmp_path):
    plan = DataPlan(train=1, calib=1, test=1, seconds=0.5, seed=3, scenes=("fog",))
    with pytest.raises(DataPlanError, match="purposes"):
        dataplan.simulate(plan, tmp_path, ["true"], purposes=("holdout",))
    with pytest.raises(DataPlanError, match="purposes"):
        dataplan.simulate(plan, tmp_path, ["true"], purposes=())


@pytest.mark.skipif(_simulator() is None, reason="needs ecofusion-sim ($ECOFUSION_SIM) or cargo")
def test_simulate_writes_only_the_raw_test_split_that_prepare_then_reuses(tmp_path, caplog):
    plan = DataPlan(train=1, calib=1, test=2, seconds=0.5, seed=3, scenes=("fog",))
    data, cache = tmp_path / "data", tmp_path / "cache"
    seqs = dataplan.simulate(plan, data, _simulator(), cwd=REPO)
    assert [s.name for s in seqs] == ["fog_3_0", "fog_4_0"]
    assert sorted(p.name for p in data.iterdir()) == ["fog_3_0", "fog_4_0"] and not cache.exists()
    meta = json.loads((data / "fog_3_0" / "meta.json").read_text())
    assert meta["set"] == "test"
    stamp = (data / "fog_3_0" / "meta.json").stat().st_mtime_ns
    caplog.set_level("INFO")
    dataplan.simulate(plan, data, _simulator(), cwd=REPO)
    assert "2 were there, 0 simulated" in caplog.text
    # prepare finds the raw test sequences and caches them as they are: only train and calib are simulated
    dataplan.prepare(plan, data, cache, _simulator(), cwd=REPO)
    assert (data / "fog_3_0" / "meta.json").stat().st_mtime_ns == stamp
    assert sorted(p.name for p in cache.iterdir() if not p.name.startswith(".")) == ["fog_1_0", "fog_2_0", "fog_3_0", "fog_4_0"]


def test_the_simulate_command_refuses_a_folder_of_another_plan(tmp_path):
    (tmp_path / cli.PLAN_FILE).write_text(json.dumps({"train": 99}))
    assert cli.main(["simulate", "--profile", "smoke", "--data", str(tmp_path)]) != 0


def test_more_test_sequences_start_with_the_profiles_own_and_add_unused_seeds():
    parser = cli.build_parser()
    base = cli.simulate_plan(parser.parse_args(["simulate", "--profile", "full", "--data", "d"]))
    more = cli.simulate_plan(parser.parse_args(["simulate", "--profile", "full", "--data", "d", "--test-sequences", "8"]))
    assert (base.train, base.calib) == (more.train, more.calib)
    own = [(s.name, s.seed) for s in base.sequences() if s.purpose == "test"]
    extra = [s for s in more.sequences() if s.purpose == "test"]
    assert len(own) == 24 and len(extra) == 64
    for scene in SCENE_KINDS:
        mine = [x for x in own if x[0].startswith(scene + "_")]
        theirs = [(s.name, s.seed) for s in extra if s.scene == scene]
        assert theirs[: len(mine)] == mine
    trained = {s.seed for s in more.sequences() if s.purpose != "test"}
    assert len({s.seed for s in extra}) == 64 and not trained & {s.seed for s in extra}
    # the training and calibration sequences are the profile's, name for name
    assert [s for s in more.sequences() if s.purpose != "test"] == [s for s in base.sequences() if s.purpose != "test"]


def test_the_simulate_command_refuses_zero_test_sequences_and_claims_nothing(tmp_path, caplog):
    assert cli.main(["simulate", "--profile", "smoke", "--data", str(tmp_path), "--test-sequences", "0"]) == 1
    assert "test >= 1" in caplog.text
    assert not (tmp_path / cli.PLAN_FILE).exists()


def test_a_relative_simulator_path_is_taken_from_where_the_cli_started(monkeypatch, tmp_path):
    """The simulator runs in the repository root; ``ECOFUSION_SIM=../target/...`` from models/ must still find it."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("ECOFUSION_SIM", "bin/sim --threads 2")
    assert cli.simulator_command() == [str(tmp_path / "bin" / "sim"), "--threads", "2"]
    monkeypatch.setenv("ECOFUSION_SIM", "/opt/sim")
    assert cli.simulator_command() == ["/opt/sim"]
    monkeypatch.setenv("ECOFUSION_SIM", "ecofusion-sim")
    assert cli.simulator_command() == ["ecofusion-sim"]  # a bare name is left to PATH


@pytest.mark.skipif(_simulator() is None, reason="needs ecofusion-sim ($ECOFUSION_SIM) or cargo")
def test_sequences_of_another_world_model_are_simulated_and_cached_again(tmp_path, caplog):
    """A simulator change (a new ``MODEL_VERSION``) must not leave a stale cache or raw test folder in use."""
    plan = DataPlan(train=1, calib=1, test=1, seconds=0.5, seed=3, scenes=("fog",))
    data, cache = tmp_path / "data", tmp_path / "cache"
    dataplan.prepare(plan, data, cache, _simulator(), cwd=REPO)
    version = dataplan.simulator_model_version(_simulator(), REPO)
    assert json.loads((cache / "fog_1_0" / "meta.json").read_text())["simulator_model_version"] == version
    assert dataplan.pending(plan, data, cache, version) == []
    for meta in (cache / "fog_1_0" / "meta.json", data / "fog_3_0" / "meta.json"):
        m = json.loads(meta.read_text())
        m["simulator_model_version"] = version - 1
        meta.write_text(json.dumps(m))
    assert [s.name for s in dataplan.pending(plan, data, cache, version)] == ["fog_1_0", "fog_3_0"]
    caplog.set_level("INFO")
    dataplan.prepare(plan, data, cache, _simulator(), cwd=REPO)
    assert "1 were ready, 2 built" in caplog.text
    assert dataplan.raw_is_current(data / "fog_3_0", version)
    assert json.loads((cache / "fog_3_0" / "meta.json").read_text())["simulator_model_version"] == version


def test_a_simulator_without_a_model_version_is_a_clear_error():
    with pytest.raises(DataPlanError, match="no world-model version"):
        dataplan.simulator_model_version(["false"])
    with pytest.raises(DataPlanError, match="cannot run the simulator"):
        dataplan.simulator_model_version(["/nonexistent/ecofusion-sim"])


def test_train_command_records_the_overrides_that_change_a_pack():
    """A pack trained with a budget override records it: the plain command would train
    another number of steps and not reproduce the pack."""
    ns = cli.build_parser().parse_args(["train", "--profile", "full", "--data", str(cli.REPO / "target/data/full"), "--out", str(cli.REPO / "models/pack")])
    assert cli.train_command(ns) == "python -m ecofusion_models.cli train --profile full --data target/data/full --out models/pack"
    ns = cli.build_parser().parse_args(
        ["train", "--profile", "full", "--data", str(cli.REPO / "d"), "--out", str(cli.REPO / "p"), "--budget-s", "60", "--camera-budget-s", "2900", "--det-workers", "1", "--calibrate-scores"]
    )
    assert cli.train_command(ns).endswith(" --budget-s 60 --camera-budget-s 2900 --det-workers 1 --calibrate-scores")
    ns = cli.build_parser().parse_args(["train", "--profile", "full", "--data", str(cli.REPO / "d"), "--out", str(cli.REPO / "p"), "--det-steps", "1296", "--camera-steps", "1382"])
    assert cli.train_command(ns).endswith(" --det-steps 1296 --camera-steps 1382")


def test_a_fixed_step_count_below_one_is_refused(tmp_path):
    base = ["train", "--profile", "smoke", "--data", str(tmp_path / "d"), "--out", str(tmp_path / "p"), "--work", str(tmp_path / "w")]
    assert cli.main(base + ["--camera-steps", "0"]) == 1
    assert cli.main(base + ["--camera-budget-s", "0", "--camera-steps", "5"]) == 1
    assert not (tmp_path / "w").exists() and not (tmp_path / "d").exists()
