"""The training data, planned by purpose and built one sequence at a time.

A :class:`DataPlan` names every sequence a profile trains on: per scene kind, how many
sequences the detectors train on (``train``), how many calibrate the branches' scores and
give the gates their targets and the knowledge table its losses (``calib``, sequences
the detectors never saw), and how many the pack is judged on (``test``, seeds no stage
used). Every sequence has its own seed, and the three purposes draw from disjoint seed
ranges, so no test seed can appear in a training stage.

:func:`prepare` builds the plan into the dataset cache one sequence at a time: it runs
``ecofusion-sim generate`` for a sequence the data folder lacks, caches it at model
resolution (:func:`ecofusion_models.dataset.cache_sequence`) and, for the purposes the
plan does not keep (``keep_raw``), deletes the simulator's output again, so the disk
holds the cache and the raw test sequences (which ``ecofusion eval`` and the parity
fixture read), not the whole raw dataset (about 29 MB per simulated second). Rerunning
resumes: a cached sequence is skipped, a raw one is cached without simulating again.
Both count only when they come from the simulator's current world model: every
sequence's ``meta.json`` records ``simulator_model_version``, which the cache copies, and
a sequence of another version (:func:`simulator_model_version`) is simulated and cached
again.

>>> plan = DataPlan(train=2, calib=1, test=1, seconds=1.0, seed=7)
>>> [s.name for s in plan.sequences()][:4]
['city_1_0', 'city_2_0', 'city_3_0', 'city_4_0']
>>> [s.set for s in plan.sequences()][:4]
['train_good_weather', 'train_good_weather', 'validation', 'test']
>>> len({s.seed for s in plan.sequences()}) == len(plan.sequences()) == 32
True
"""

from __future__ import annotations

import json
import functools
import logging
import shlex
import shutil
import subprocess
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

from . import dataset as ds
from . import parallel
from .radiate import SCENE_KINDS

log = logging.getLogger(__name__)

#: Purposes in plan order, and the ``meta.json`` set each one writes.
PURPOSES: tuple[str, ...] = ("train", "calib", "test")
#: RADIATE's training sets by weather (``drivers/src/sim/mod.rs`` ``set_for``).
BAD_WEATHER = frozenset({"fog", "night", "rain", "snow"})
#: The ``meta.json`` set of calibration sequences (RADIATE has none; its splits are
#: train and test only).
CALIB_SET = "validation"
#: Seed ranges per purpose: ``seed * 1_000_003 + offset + kind * 1000 + i``.
_SEED_OFFSET = {"train": 0, "calib": 100_000, "test": 200_000}


class DataPlanError(RuntimeError):
    """The simulator failed or the plan cannot be met; the message names the sequence."""


@dataclass(frozen=True)
class PlannedSequence:
    """One sequence of the plan."""

    name: str
    scene: str
    purpose: str
    set: str
    seed: int
    seconds: float


@dataclass(frozen=True)
class DataPlan:
    """Sequences per scene kind and purpose, their length and the base seed."""

    train: int
    calib: int
    test: int
    seconds: float
    seed: int
    #: Purposes whose raw (simulator) sequences stay on disk after caching.
    keep_raw: tuple[str, ...] = ("test",)
    #: Scene kinds (all eight unless a test asks for fewer).
    scenes: tuple[str, ...] = SCENE_KINDS

    def __post_init__(self) -> None:
        if self.train < 1 or self.calib < 0 or self.test < 1 or self.seconds <= 0:
            raise DataPlanError(f"data plan {self}: needs train >= 1, calib >= 0, test >= 1 sequences and seconds > 0")
        if max(self.train, self.calib, self.test) >= 1000:
            raise DataPlanError("data plan: at most 999 sequences per scene kind and purpose (the seed ranges are 1000 wide)")
        unknown = [s for s in self.scenes if s not in SCENE_KINDS] + [p for p in self.keep_raw if p not in PURPOSES]
        if unknown:
            raise DataPlanError(f"data plan: unknown scene kinds or purposes {unknown}")

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        d = asdict(self)
        d["keep_raw"] = list(self.keep_raw)
        d["scenes"] = list(self.scenes)
        return d

    def count(self, purpose: str) -> int:
        """Sequences per scene kind of ``purpose``."""
        return {"train": self.train, "calib": self.calib, "test": self.test}[purpose]

    def sequences(self) -> list[PlannedSequence]:
        """Every planned sequence: per scene kind, train then calib then test, numbered from 1."""
        out = []
        for scene in self.scenes:
            k = SCENE_KINDS.index(scene)
            n = 0
            for purpose in PURPOSES:
                for i in range(self.count(purpose)):
                    n += 1
                    if purpose == "test":
                        set_ = "test"
                    elif purpose == "calib":
                        set_ = CALIB_SET
                    else:
                        set_ = "train_good_and_bad_weather" if scene in BAD_WEATHER else "train_good_weather"
                    seed = self.seed * 1_000_003 + _SEED_OFFSET[purpose] + k * 1000 + i
                    out.append(PlannedSequence(f"{scene}_{n}_0", scene, purpose, set_, seed, self.seconds))
        return out


def simulator_model_version(simulator: Sequence[str], cwd: Path | None = None) -> int:
    """The world-model version ``simulator`` writes into each sequence (``ecofusion-sim model-version``)."""
    cmd = [*simulator, "model-version"]
    try:
        out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    except OSError as e:
        raise DataPlanError(f"cannot run the simulator ({shlex.join(cmd)}): {e}; build it with `cargo build --release -p ecofusion-drivers` or set $ECOFUSION_SIM") from e
    try:
        if out.returncode != 0:
            raise ValueError(f"exit {out.returncode}: {out.stderr.strip()[-500:]}")
        version = json.loads(out.stdout)["model_version"]
        if not isinstance(version, int):
            raise ValueError(f"model_version {version!r} is not an integer")
    except (ValueError, KeyError, TypeError) as e:
        raise DataPlanError(f"{shlex.join(cmd)} gave no world-model version: {e}") from e
    return version


def raw_is_current(raw: Path, version: int) -> bool:
    """Whether the raw sequence folder ``raw`` is complete and from world model ``version``."""
    return ds.model_version_of(Path(raw) / "meta.json") == version


def _cached(cache_dir: Path, name: str, version: int) -> bool:
    meta = cache_dir / name / "meta.json"
    try:
        m = json.loads(meta.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return m.get("fingerprint") == ds.fingerprint() and m.get("simulator_model_version") == version


def pending(plan: DataPlan, data: Path, cache_dir: Path, version: int) -> list[PlannedSequence]:
    """The planned sequences :func:`prepare` still has to build from world model ``version`` (cache, or a raw folder it keeps)."""
    data, cache_dir = Path(data), Path(cache_dir)
    return [
        s
        for s in plan.sequences()
        if not (_cached(cache_dir, s.name, version) and (s.purpose not in plan.keep_raw or raw_is_current(data / s.name, version)))
    ]


class _Simulation:
    """One ``ecofusion-sim generate`` run in the background (its log beside the folder)."""

    def __init__(self, s: PlannedSequence, raw: Path, simulator: Sequence[str], cwd: Path | None) -> None:
        if raw.exists():
            shutil.rmtree(raw)  # a run cut off mid-sequence
        self.name = s.name
        self.cmd = [*simulator, "generate", "--scene", s.scene, "--seconds", str(s.seconds), "--seed", str(s.seed), "--out", str(raw), "--name", s.name, "--set", s.set]
        self.log_path = raw.parent / f".{s.name}.sim.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(self.cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=self._log)

    def wait(self) -> None:
        rc = self.proc.wait()
        self._log.close()
        if rc != 0:
            tail = self.log_path.read_text(errors="replace")[-2000:]
            raise DataPlanError(f"{self.name}: simulator failed (exit {rc}): {shlex.join(self.cmd)}\n{tail}")
        self.log_path.unlink(missing_ok=True)

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()
        self._log.close()


def prepare(
    plan: DataPlan, data: Path, cache_dir: Path, simulator: Sequence[str], cwd: Path | None = None, workers: int = 1, version: int | None = None
) -> list[PlannedSequence]:
    """Builds every planned sequence into ``cache_dir`` (see the module docstring); returns the plan.

    ``simulator`` is the command that runs ``ecofusion-sim`` (its arguments follow). The
    next sequence is simulated while the current one is cached (the simulator runs on its
    own threads, caching on this one). ``workers`` forked processes
    (:func:`ecofusion_models.parallel.map_chunks`) each build an interleaved share of the
    sequences still to build (so each gets every scene kind): caching is single-threaded Python, so one process leaves a
    second core mostly idle. The cache does not depend on ``workers``. Progress with an ETA
    goes to the log after every sequence. ``version`` is the simulator's world-model version
    when the caller already asked it (:func:`simulator_model_version`).
    """
    seqs = plan.sequences()
    data, cache_dir = Path(data).resolve(), Path(cache_dir).resolve()  # the simulator runs in ``cwd``
    data.mkdir(parents=True, exist_ok=True)
    cache_dir.mkdir(parents=True, exist_ok=True)
    for stale in list(cache_dir.glob(".*.tmp*")) + list(data.glob(".*.sim.log")):  # left by a run cut off
        shutil.rmtree(stale) if stale.is_dir() else stale.unlink()
    if version is None:
        version = simulator_model_version(simulator, cwd)
    todo = pending(plan, data, cache_dir, version)
    for s in seqs:
        if s not in todo and s.purpose not in plan.keep_raw and (data / s.name).exists():
            shutil.rmtree(data / s.name)
    t0 = time.monotonic()
    if todo:
        # map_chunks hands out contiguous chunks: order the list so each chunk interleaves the
        # plan (scene kinds differ in cost: night and rain cache slower than the city)
        w = max(1, workers)
        shares = [s for k in range(w) for s in todo[k::w]]
        parallel.map_chunks(functools.partial(_build, plan, data, cache_dir, simulator, cwd, version), shares, workers)
    log.info("data: %d sequences planned, %d were ready, %d built in %.0f s", len(seqs), len(seqs) - len(todo), len(todo), time.monotonic() - t0)
    return seqs


def simulate(plan: DataPlan, data: Path, simulator: Sequence[str], cwd: Path | None = None, purposes: Sequence[str] = ("test",), workers: int = 2) -> list[PlannedSequence]:
    """Simulates the planned sequences of ``purposes`` into ``data`` as raw folders, without caching them.

    What ``ecofusion eval`` and the parity fixture read is the raw test split, so a machine
    that only evaluates a pack needs the 24 test sequences of the full profile (about two
    minutes on two cores), not the whole plan with its cache. The sequences are the plan's
    own (the same names and seeds as :func:`prepare` writes), so a later :func:`prepare` on
    the same folder caches them without simulating again. ``workers`` simulator processes run
    at once; a sequence already there from the current world model is skipped. Returns the
    planned sequences of ``purposes``.
    """
    unknown = [q for q in purposes if q not in PURPOSES]
    if unknown or not purposes:
        raise DataPlanError(f"simulate: purposes must be some of {list(PURPOSES)}, got {list(purposes)}")
    data = Path(data).resolve()
    data.mkdir(parents=True, exist_ok=True)
    wanted = [s for s in plan.sequences() if s.purpose in purposes]
    version = simulator_model_version(simulator, cwd)
    todo = [s for s in wanted if not raw_is_current(data / s.name, version)]
    t0 = time.monotonic()
    running: list[_Simulation] = []
    try:
        for n, s in enumerate(todo):
            running.append(_Simulation(s, data / s.name, simulator, cwd))
            if len(running) >= max(1, workers):
                running.pop(0).wait()
                log.info("simulate: %d/%d sequences; elapsed %.0f s", n + 1 - len(running), len(todo), time.monotonic() - t0)
        while running:
            running.pop(0).wait()
    finally:
        for sim in running:
            sim.kill()
    log.info("simulate: %d sequences of %s planned, %d were there, %d simulated in %.0f s", len(wanted), "/".join(purposes), len(wanted) - len(todo), len(todo), time.monotonic() - t0)
    return wanted


def _build(plan: DataPlan, data: Path, cache_dir: Path, simulator: Sequence[str], cwd: Path | None, version: int, todo: list[PlannedSequence]) -> int:
    """Simulates and caches ``todo`` in order, one sequence ahead; returns how many it built."""

    def has_raw(s: PlannedSequence) -> bool:
        return raw_is_current(data / s.name, version)

    t0 = time.monotonic()
    running: dict[str, _Simulation] = {}
    try:
        for n, s in enumerate(todo):
            raw = data / s.name
            for ahead in todo[n : n + 2]:  # this sequence, and the next one in the background
                if ahead.name not in running and not has_raw(ahead):
                    running[ahead.name] = _Simulation(ahead, data / ahead.name, simulator, cwd)
            if s.name in running:
                running.pop(s.name).wait()
            ds.cache_sequence(raw, cache_dir)
            if s.purpose not in plan.keep_raw:
                shutil.rmtree(raw)
            el = time.monotonic() - t0
            log.info("data: %s (%s, seed %d) cached, %d/%d of this process; elapsed %.0f s, ETA %.0f s", s.name, s.purpose, s.seed, n + 1, len(todo), el, el / (n + 1) * (len(todo) - n - 1))
    finally:
        for sim in running.values():
            sim.kill()
    return len(todo)


def disk_use(path: Path) -> int:
    """Bytes under ``path`` (0 if it does not exist)."""
    if not path.exists():
        return 0
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
