"""``python -m ecofusion_models.cli train --profile smoke|full --data DIR --out DIR``, and
``python -m ecofusion_models.cli rescore --pack DIR --data DIR`` (:mod:`ecofusion_models.rescore`),
``regate --pack DIR --data DIR`` (new learned gates for a pack, :mod:`ecofusion_models.regate`),
``prepare`` (the profile's data only) and ``simulate --profile full --data DIR`` (only the raw
test sequences, :func:`ecofusion_models.dataplan.simulate`: what ``ecofusion eval`` reads;
``--test-sequences N`` for more of them than the profile scores, :func:`simulate_plan`).

Rebuilds a model pack from nothing: the profile's data plan (:mod:`ecofusion_models.dataplan`)
is simulated with the project's simulator (``$ECOFUSION_SIM`` if set, else ``cargo run
--release -p ecofusion-drivers --bin ecofusion-sim``) into ``--data``, one sequence at a
time, and cached at model resolution (:mod:`ecofusion_models.dataset`); a ``--data`` folder
of RADIATE-layout sequences that no plan built (real RADIATE) is cached as it is. Then
:func:`ecofusion_models.train.run_pipeline` trains, evaluates and exports. Progress with
ETAs goes to the console and to ``<work>/train.log``; every stage checkpoints under
``<work>`` (default ``models/runs/<profile>``), so rerunning the same command resumes.

Splits: sequences whose ``meta.json`` says ``"set": "test"`` are the held-out test set;
``"set": "validation"`` (the plan's calibration sequences) are validation: score
calibration, the gates' targets and the knowledge table, on frames the detectors never
saw. Without any validation sequence (real RADIATE), the last sequence (by name) of each
scene kind with at least two becomes validation; the rest train.
"""

from __future__ import annotations

import os

# Passive OpenMP waiting: with busy-waiting threads, a 2-core machine shared with other
# jobs ran PyTorch 20x slower (measured: 7 s instead of 0.3 s for the seven branches).
# Must be set before torch loads its OpenMP runtime.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import logging
import shlex
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from . import dataplan, dataset as ds
from .nets import FEATURES
from .profiles import PROFILES, Profile
from .train import Frame, StageTimes, TrainError, run_pipeline

log = logging.getLogger("ecofusion_models.cli")

REPO = Path(__file__).resolve().parents[2]


def find_sequences(data: Path) -> list[Path]:
    """Every RADIATE-layout sequence folder (one with ``meta.json``) under ``data``, sorted."""
    if not data.is_dir():
        return []
    found = sorted({p.parent for p in data.glob("meta.json")} | {p.parent for p in data.glob("*/meta.json")} | {p.parent for p in data.glob("*/*/meta.json")})
    return [p for p in found if (p / "Navtech_Cartesian").is_dir()]


def simulator_command() -> list[str]:
    """How to run ``ecofusion-sim``: ``$ECOFUSION_SIM`` (split as a shell would), else cargo.

    The simulator runs in the repository root, so a relative program path in
    ``$ECOFUSION_SIM`` is made absolute against the directory the CLI was started in,
    where the user wrote it (``ECOFUSION_SIM=../target/release/ecofusion-sim`` from
    ``models/``); a bare program name is left to ``PATH``.
    """
    exe = os.environ.get("ECOFUSION_SIM")
    if exe:
        cmd = shlex.split(exe)
        if cmd and os.sep in cmd[0] and not os.path.isabs(cmd[0]):
            cmd[0] = str(Path.cwd() / cmd[0])
        return cmd
    return ["cargo", "run", "--release", "-q", "-p", "ecofusion-drivers", "--bin", "ecofusion-sim", "--"]


def _target(t: ds.Target, keep_difficult: bool) -> dict[str, torch.Tensor]:
    keep = np.ones(len(t.labels), bool) if keep_difficult else ~t.difficult
    return {"boxes": torch.from_numpy(t.boxes[keep].astype(np.float32)), "labels": torch.from_numpy(t.labels[keep].astype(np.int64))}


def to_frame(item: ds.CachedItem, train: bool) -> Frame:
    """A cached sample as a :class:`~ecofusion_models.train.Frame`.

    Training frames leave ``difficult`` BEV boxes out of the detector targets (as VOC
    training does) but keep every camera box: a camera-frame ``difficult`` box is an object
    the camera does see (mostly occluded, tiny, or one the radar annotations lack), and
    leaving it out would teach the camera branches to call it background. Every frame
    carries the camera boxes' flags, so the fusion loss (gate targets, calibration) and the
    mAP ignore difficult boxes on training frames as on evaluation frames.
    """
    cam = item.targets["camera_right"]
    targets = {"bev": _target(item.targets["bev"], keep_difficult=not train), "camera_right": _target(cam, keep_difficult=True)}
    inputs = {k: item.inputs[k].to(torch.float16) for k in FEATURES}
    return Frame(inputs, targets, item.scene, item.sequence, item.radar_index, cam.difficult.copy())


def split_sequences(cache: Path, only: set[str] | None = None) -> dict[str, list[str]]:
    """Sequence names per split (see the module docstring), of the cached sequences in ``only``."""
    import json

    metas = [json.loads((p / "meta.json").read_text()) for p in sorted(cache.iterdir()) if (p / "meta.json").is_file()]
    if only is not None:
        metas = [m for m in metas if m["name"] in only]
    test = [m["name"] for m in metas if m.get("set") == "test"]
    rest = [m for m in metas if m.get("set") != "test"]
    val = [m["name"] for m in rest if m.get("set") == dataplan.CALIB_SET]
    if not val:  # no calibration set (real RADIATE): the last sequence of each scene kind
        by_scene: dict[str, list[str]] = {}
        for m in rest:
            by_scene.setdefault(m["scene"], []).append(m["name"])
        val = [sorted(v)[-1] for v in by_scene.values() if len(v) >= 2]
    train = [m["name"] for m in rest if m["name"] not in val]
    return {"train": sorted(train), "val": sorted(val), "test": sorted(test)}


def frames_from_cache(cache: Path, names: dict[str, list[str]], what: str) -> dict[str, list[Frame]]:
    """The cached sequences of each split as frames."""
    if not names["train"]:
        raise TrainError(f"{what}: no training sequence (every sequence is set=test?)")
    splits = {}
    for split, seq_names in names.items():
        d = ds.CachedDataset(cache, sequences=seq_names) if seq_names else []
        splits[split] = [to_frame(d[i], train=(split == "train")) for i in range(len(d))]
    return splits


def load_frames(data: Path, cache: Path) -> tuple[dict[str, list[Frame]], list[Path], dict[str, list[str]]]:
    """Caches the sequences under ``data`` and loads them as frames per split."""
    seqs = find_sequences(data)
    if not seqs:
        raise TrainError(f"{data}: no RADIATE-layout sequence (a folder with meta.json and Navtech_Cartesian/)")
    log.info("cache: %d sequences into %s", len(seqs), cache)
    cache.mkdir(parents=True, exist_ok=True)
    ds.build_cache(seqs, cache)
    names = split_sequences(cache, {p.name for p in seqs})
    return frames_from_cache(cache, names, str(data)), seqs, names


PLAN_FILE = "plan.json"


def claim_data_folder(data: Path, plan: dataplan.DataPlan) -> None:
    """Records in ``data/plan.json`` the plan the folder is built for; a folder built for another plan is refused."""
    import json

    want = {**plan.to_dict(), "sequences": [s.name for s in plan.sequences()]}
    pf = data / PLAN_FILE
    if pf.is_file() and json.loads(pf.read_text()) != want:
        raise TrainError(f"{data} was built for another data plan ({pf}); remove the folder or pass another --data")
    data.mkdir(parents=True, exist_ok=True)
    pf.write_text(json.dumps(want, indent=1) + "\n")


def load_planned(data: Path, cache: Path, profile: Profile, load: bool = True) -> tuple[dict[str, list[Frame]], list[Path], dict[str, list[str]]]:
    """Builds the profile's data plan (:mod:`ecofusion_models.dataplan`) and loads it as frames per split.

    ``data/plan.json`` records the plan the folder was built for; a folder built for
    another plan is refused (its sequences would carry other seeds under the same names).
    """
    import json

    plan = profile.data
    claim_data_folder(data, plan)
    sim = simulator_command()
    version = dataplan.simulator_model_version(sim, REPO)
    building = bool(dataplan.pending(plan, data, cache, version))
    t0 = time.monotonic()
    seqs = dataplan.prepare(plan, data, cache, sim, cwd=REPO, workers=profile.data_workers, version=version)
    if building:  # a resumed build adds its time to the time the cut-off runs took
        StageTimes(cache.parent / "timing.json").add("data", time.monotonic() - t0)
    names = split_sequences(cache, {s.name for s in seqs})
    log.info("data: cache %.1f GB, raw sequences kept %.1f GB", dataplan.disk_use(cache) / 1e9, dataplan.disk_use(data) / 1e9)
    test_dirs = [data / s.name for s in seqs if s.purpose == "test"]
    return (frames_from_cache(cache, names, str(data)) if load else {}), test_dirs, names


def fixture_from(seq_dir: Path) -> tuple[dict[str, np.ndarray], dict]:
    """The parity fixture: the first sample of a sequence at native resolution (uint8 NHWC, batch 1)."""
    sample = next(ds.iter_samples(seq_dir))
    inputs = {k: np.ascontiguousarray(sample.images[k][None]) for k in FEATURES}
    desc = {
        "sequence": sample.sequence,
        "scene": sample.scene,
        "radar_index": sample.radar_index,
        "frame_index": sample.frame_index,
        "path": os.path.relpath(seq_dir, REPO) if seq_dir.is_relative_to(REPO) else seq_dir.name,
        "note": "lidar_bev / lidar_forward are the rasters of the synchronised lidar frame (ecofusion_models.raster)",
    }
    return inputs, desc


def git_commit() -> str:
    """``HEAD`` plus ``-dirty`` when tracked files under models/ differ."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "models"], cwd=REPO, capture_output=True, text=True).stdout.strip()
        return head + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _rel(p: Path) -> str:
    p = p.resolve()
    return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else p.name


def train_command(args: argparse.Namespace) -> str:
    """The ``train`` command line that made a pack, with every option that changes what it
    trains (a budget or a fixed step count, the workers, calibration, threads), as the manifest's
    provenance records it.

    A budget override changes the number of steps a stage runs, so a command without it
    would not reproduce the pack.

    >>> ns = argparse.Namespace(profile="full", data=REPO / "target/data/full", out=REPO / "models/pack", budget_s=None,
    ...                         camera_budget_s=2900.0, det_steps=None, camera_steps=None, det_workers=None,
    ...                         calibrate_scores=False, threads=2)
    >>> train_command(ns)
    'python -m ecofusion_models.cli train --profile full --data target/data/full --out models/pack --camera-budget-s 2900 --threads 2'
    """
    parts = ["python -m ecofusion_models.cli train", f"--profile {args.profile}", f"--data {_rel(args.data)}", f"--out {_rel(args.out)}"]
    for flag, value in (
        ("--budget-s", args.budget_s),
        ("--camera-budget-s", args.camera_budget_s),
        ("--det-steps", args.det_steps),
        ("--camera-steps", args.camera_steps),
        ("--det-workers", args.det_workers),
    ):
        if value is not None:
            parts.append(f"{flag} {value:g}")
    if args.calibrate_scores:
        parts.append("--calibrate-scores")
    if args.threads is not None:
        parts.append(f"--threads {args.threads}")
    return " ".join(parts)


def cmd_train(args: argparse.Namespace) -> int:
    profile = PROFILES[args.profile]
    if args.budget_s is not None:
        profile = replace(profile, det_budget_s=args.budget_s)
    if args.camera_budget_s is not None:
        profile = replace(profile, camera_budget_s=args.camera_budget_s)
    for flag, value, field_name in (("--det-steps", args.det_steps, "det_steps"), ("--camera-steps", args.camera_steps, "camera_steps")):
        if value is not None:
            if value < 1:
                raise TrainError(f"{flag} {value}: must be at least 1")
            profile = replace(profile, **{field_name: value})
    if profile.camera_steps and profile.camera_budget_s <= 0:
        raise TrainError("--camera-steps: this run has no camera stage (its camera budget is 0)")
    if args.det_workers is not None:
        if args.det_workers < 1:
            raise TrainError(f"--det-workers {args.det_workers}: must be at least 1")
        profile = replace(profile, det_workers=args.det_workers)
    if args.calibrate_scores:
        profile = replace(profile, score_calibration=True)
    work = args.work or (REPO / "models" / "runs" / profile.name)
    work.mkdir(parents=True, exist_ok=True)
    fh = logging.FileHandler(work / "train.log")
    fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.getLogger().addHandler(fh)
    threads = args.threads
    if threads is None:
        # On a loaded 2-core machine one thread trained faster than two (2.0 vs 1.55 samples/s).
        threads = 1 if os.getloadavg()[0] > 2.5 else 2
    torch.set_num_threads(threads)
    log.info("torch threads: %d (load average %.1f)", threads, os.getloadavg()[0])
    t0 = time.monotonic()
    log.info("train: profile %s, data %s, out %s, work %s", profile.name, args.data, args.out, work)
    existing = find_sequences(args.data)
    if existing and not (args.data / PLAN_FILE).is_file():
        # a folder of RADIATE-layout sequences the profile's plan did not build (real RADIATE)
        splits, seqs, names = load_frames(args.data, work / "cache")
        test_dirs = [p for p in seqs if p.name in names["test"]] or [p for p in seqs if p.name in names["train"]]
        source = "RADIATE-layout sequences"
    else:
        splits, test_dirs, names = load_planned(args.data, work / "cache", profile)
        source = f"simulated RADIATE-layout sequences, data plan {profile.data.to_dict()}"
    n_seqs = sum(len(v) for v in names.values())
    provenance = {
        "dataset": f"{_rel(args.data)}: {n_seqs} {source} ({', '.join(f'{k} {len(v)}' for k, v in names.items())}); "
        f"frames train {len(splits['train'])}, val {len(splits['val'])}, test {len(splits['test'])}",
        "command": train_command(args),
        "commit": git_commit(),
    }
    run_pipeline(splits, profile, work, args.out, fixture=lambda: fixture_from(test_dirs[0]), provenance=provenance)
    log.info("train: done in %.0f s; pack in %s", time.monotonic() - t0, args.out)
    return 0


def cmd_prepare(args: argparse.Namespace) -> int:
    """``prepare``: only the profile's data (simulate and cache), as ``train`` would build it."""
    profile = PROFILES[args.profile]
    work = args.work or (REPO / "models" / "runs" / profile.name)
    work.mkdir(parents=True, exist_ok=True)
    fh = logging.FileHandler(work / "train.log")
    fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.getLogger().addHandler(fh)
    _, _, names = load_planned(args.data, work / "cache", profile, load=False)
    log.info("prepare: %s", {k: len(v) for k, v in names.items()})
    return 0


def simulate_plan(args: argparse.Namespace) -> dataplan.DataPlan:
    """The data plan ``simulate`` writes: the profile's, with ``--test-sequences`` test
    sequences per scene kind where it is given. The first ones are the profile's own test
    sequences (same names and seeds), the rest the next seeds of the test range, which no
    training stage reads, so a pack can be judged on more held-out frames than its
    profile scores.

    >>> p = build_parser()
    >>> simulate_plan(p.parse_args(["simulate", "--profile", "full", "--data", "d"])).test
    3
    >>> plan = simulate_plan(p.parse_args(["simulate", "--profile", "full", "--data", "d", "--test-sequences", "8"]))
    >>> [s.name for s in plan.sequences() if s.purpose == "test"][:9]
    ['city_25_0', 'city_26_0', 'city_27_0', 'city_28_0', 'city_29_0', 'city_30_0', 'city_31_0', 'city_32_0', 'fog_25_0']
    """
    plan = PROFILES[args.profile].data
    if args.test_sequences is not None:
        plan = replace(plan, test=args.test_sequences)  # DataPlan checks the count
    return plan


def cmd_simulate(args: argparse.Namespace) -> int:
    """``simulate``: the raw sequences of some purposes of the profile's plan, not cached (what eval reads)."""
    plan = simulate_plan(args)
    claim_data_folder(args.data, plan)
    seqs = dataplan.simulate(plan, args.data, simulator_command(), cwd=REPO, purposes=args.purposes)
    log.info("simulate: %d sequences in %s (%.1f GB)", len(seqs), args.data, dataplan.disk_use(args.data) / 1e9)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser, every subcommand with its options."""
    ap = argparse.ArgumentParser(prog="python -m ecofusion_models.cli", description="EcoFusion training pipeline")
    sub = ap.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train, evaluate and export a model pack")
    t.add_argument("--profile", choices=sorted(PROFILES), default="smoke")
    t.add_argument("--data", type=Path, required=True, help="RADIATE-layout data folder (generated if empty)")
    t.add_argument("--out", type=Path, required=True, help="pack folder to write")
    t.add_argument("--work", type=Path, help="checkpoints, cache and log (default models/runs/<profile>)")
    t.add_argument("--threads", type=int, help="torch threads (default: 2, or 1 when the machine is busy)")
    t.add_argument("--budget-s", type=float, help="override the profile's detector training budget, seconds")
    t.add_argument("--camera-budget-s", type=float, help="override the profile's camera stage budget, seconds (0 leaves the stage out)")
    t.add_argument("--det-steps", type=int, help="train the det stage for exactly this many steps instead of fixing them from the step rate and --budget-s")
    t.add_argument("--camera-steps", type=int, help="train the camera stage for exactly this many steps instead of fixing them from the step rate and --camera-budget-s")
    t.add_argument("--det-workers", type=int, help="override the profile's data-parallel detector processes (each takes its own batch)")
    t.add_argument("--calibrate-scores", action="store_true", help="fit each branch's score map on the validation frames (see ecofusion_models.calibration)")
    pr = sub.add_parser("prepare", help="simulate and cache the profile's data plan only (train does it too)")
    pr.add_argument("--profile", choices=sorted(PROFILES), default="smoke")
    pr.add_argument("--data", type=Path, required=True, help="folder for the raw sequences the plan keeps")
    pr.add_argument("--work", type=Path, help="work folder whose cache/ is filled (default models/runs/<profile>)")
    sm = sub.add_parser("simulate", help="simulate the plan's raw sequences of some purposes only, without caching (the test split that ecofusion eval reads)")
    sm.add_argument("--profile", choices=sorted(PROFILES), default="smoke")
    sm.add_argument("--data", type=Path, required=True, help="folder for the raw sequences")
    sm.add_argument("--purposes", nargs="+", choices=dataplan.PURPOSES, default=["test"], help="which purposes' sequences (default: test)")
    sm.add_argument(
        "--test-sequences", type=int, metavar="N",
        help="test sequences per scene kind instead of the profile's (the profile's own first, then the test range's next seeds, which no stage trains on); the folder is then claimed for that plan",
    )
    rg = sub.add_parser("regate", help="retrain a pack's deep and attention gates on its own ONNX stems and branches (calibration frames), score them on the test frames, write them into the pack")
    rg.add_argument("--profile", choices=sorted(PROFILES), default="full", help="the profile whose gate training settings apply (default full)")
    rg.add_argument("--pack", type=Path, required=True, help="pack folder (manifest.json and its ONNX files); its gates are replaced")
    rg.add_argument("--data", type=Path, help="RADIATE-layout data folder holding the calibration and test sequences (required unless --finish)")
    rg.add_argument("--work", type=Path, help="targets cache and gate checkpoint (default models/runs/<profile>-regate)")
    rg.add_argument("--gate-features", nargs="+", choices=list(FEATURES), help="feature keys the gates read (default: the profile's, ecofusion_models.nets.GATE_FEATURES)")
    rg.add_argument("--threads", type=int, help="ONNX Runtime intra-op threads (default: the machine's cores, at most 2)")
    rg.add_argument("--finish", action="store_true", help="only complete a regate of --pack that stopped while it moved its checked gates into the pack (the service refuses such a pack), and exit")
    r = sub.add_parser("rescore", help="re-score an exported pack on the test split with its ONNX files (rewrites SCENES.md and rescore.json)")
    r.add_argument("--pack", type=Path, required=True, help="pack folder (manifest.json and its ONNX files)")
    r.add_argument("--data", type=Path, required=True, help="RADIATE-layout data folder holding the test sequences")
    r.add_argument("--split", default="test", help="meta.json set to score (default test)")
    r.add_argument("--threads", type=int, help="ONNX Runtime intra-op threads (default: the machine's cores, at most 2)")
    r.add_argument("--max-frames", type=int, default=0, help="only the first N radar frames of each sequence (0: all)")
    return ap


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    from .regate import RegateError
    from .rescore import RescoreError

    try:
        if args.command == "train":
            return cmd_train(args)
        if args.command == "rescore":
            return cmd_rescore(args)
        if args.command == "prepare":
            return cmd_prepare(args)
        if args.command == "simulate":
            return cmd_simulate(args)
        if args.command == "regate":
            return cmd_regate(args)
    except (TrainError, ds.DatasetError, dataplan.DataPlanError, RescoreError, RegateError) as e:
        log.error("%s", e)
        return 1
    return 2


def cmd_regate(args) -> int:
    """``regate``: new learned gates for a pack, from its own ONNX stems and branches."""
    from . import regate

    if args.finish:
        done = regate.finish_interrupted_swap(args.pack)
        log.info("regate --finish: %s", f"completed the interrupted regate of {args.pack}" if done else f"{args.pack} has no interrupted regate")
        return 0
    if args.data is None:
        raise regate.RegateError("regate needs --data (the folder holding the calibration and test sequences) unless --finish")
    profile = PROFILES[args.profile]
    work = args.work or REPO / "models" / "runs" / f"{profile.name}-regate"
    argv = ["regate", "--profile", profile.name, "--pack", _rel(args.pack), "--data", _rel(args.data)]
    if args.gate_features:
        argv += ["--gate-features", *args.gate_features]
    prov = {"command": "python -m ecofusion_models.cli " + " ".join(argv), "commit": git_commit()}
    metrics = regate.regate(args.pack, args.data, work, profile, args.gate_features, args.threads, prov)
    sel = metrics["ecofusion_selection"]
    log.info(
        "regate: attention mAP %.3f at %.3f J (run), deep mAP %.3f at %.3f J, late fusion %.3f J; wrote the gates into %s",
        sel["attention"]["map"], sel["attention"]["mean_energy_run_j"], sel["deep"]["map"], sel["deep"]["mean_energy_run_j"],
        sel["late_fusion"]["mean_energy_j"], args.pack,
    )
    return 0


def cmd_rescore(args) -> int:
    """``rescore``: the pack's figures on the test split under the current evaluation."""
    from . import rescore

    metrics = rescore.rescore(args.pack, args.data, args.split, args.threads, args.max_frames)
    rescore.write(args.pack, metrics)
    log.info("rescore: late fusion mAP %.3f, branches %s; wrote %s", metrics["map_late_fusion"], {k: round(v, 3) for k, v in metrics["map_branch"].items()}, args.pack / "SCENES.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
