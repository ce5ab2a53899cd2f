"""Retrains a pack's learned gates on the pack's own ONNX stems and branches.

``python -m ecofusion_models.cli regate --profile full --pack models/pack --data target/data/full``
runs the pack's stems and all seven branches in ONNX Runtime on every radar frame of the
calibration sequences (``meta.json`` set ``validation``: frames the detectors never saw)
and of the test sequences, computes every configuration's true fusion loss per frame
(stage 3 of training, :mod:`ecofusion_models.train`, from the exported graphs instead of a
checkpoint), trains the deep and attention gates on the calibration frames exactly as
training's stage 4 does (same profile, sensor dropout, epochs), scores them on the test
frames, and writes the new ``gate_deep.onnx`` and ``gate_attention.onnx`` into the pack
with their ``manifest.json`` entries and ``parity.json`` reference, once they pass export
parity in a staged copy of the pack (a failing check leaves the pack as it was).

It is how a change to the gates alone (their inputs, :data:`ecofusion_models.nets.GATE_FEATURES`)
reaches a pack without retraining its detectors, which no checkpoint may be left to rebuild.
Stems, branches, the knowledge table and ``provenance.metrics`` (what training measured)
stay; what regating measured goes into ``provenance.regate``. Targets are cached in the work
folder, keyed by the pack's stem and branch files and the data, so a rerun resumes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from . import dataplan
from . import dataset as ds
from . import manifest as mf
from . import parallel, parity
from . import radiate
from . import targets as tg
from .export import export_gate
from .nets import FEATURES, LITE0_STEM_CHANNELS, EcoFusionNet, NetConfig, resample
from .profiles import Profile
from .rescore import PackRunner, RescoreError, camera_truth, radar_frames, test_sequences
from .train import Progress, Targets, TrainError, _atomic_save, _jsonable, evaluate_split, gate_predictions, per_scene_markdown, train_gates

log = logging.getLogger(__name__)


class RegateError(RuntimeError):
    """A pack, data folder or work folder that cannot be regated (the message names the path)."""


def pack_key(pack: Path, manifest: dict, seqs: Sequence[Path]) -> str:
    """SHA-256 over the pack's stem and branch files and the sequence folders' names and
    ``meta.json``: what the cached targets depend on."""
    h = hashlib.sha256()
    for f in [s["file"] for s in manifest["stems"]] + [b["file"] for b in manifest["branches"]]:
        h.update(f.encode())
        h.update((pack / f).read_bytes())
    for s in seqs:
        h.update(s.name.encode())
        h.update((s / "meta.json").read_bytes())
    return h.hexdigest()


@torch.no_grad()
def _targets_chunk(pack: Path, threads: int | None, frames: list[tuple[Path, int]], grid: int, what: str) -> tuple:
    """Stage 3 on some frames from the pack's ONNX graphs (its own sessions: a forked worker
    opens them itself). Gate inputs come back as NumPy."""
    runner = PackRunner(pack, threads)
    phi = runner.configurations
    gate_in, losses, dets, scenes, gts = [], [], [], [], []
    seqs: dict[Path, radiate.Sequence] = {}
    prog = Progress(f"regate targets[{what}]", len(frames))
    for i, (d, index) in enumerate(frames):
        if d not in seqs:  # one reader per sequence, not per frame
            seqs[d] = radiate.Sequence(d)
        seq = seqs[d]
        s = ds.load_sample(seq, index)
        gt = camera_truth(s)
        feats = runner.features(s.images)
        d_frame, _ = runner.run(s.images, feats)
        gate_in.append(resample([torch.from_numpy(feats[k]) for k in FEATURES], grid)[0].numpy())
        losses.append(tg.configuration_losses(d_frame, gt[0], gt[1], gt[2], phi))
        dets.append(d_frame)
        scenes.append(s.scene)
        gts.append(gt)
        prog.update(i + 1)
    prog.update(len(frames), "done", force=True)
    return gate_in, losses, dets, scenes, gts


def pack_targets(pack: Path, seqs: Sequence[Path], grid: int, what: str, max_frames: int = 0, workers: int = 1, threads: int | None = None) -> Targets:
    """Stage 3 from the pack's ONNX graphs, on ``workers`` forked processes: every stem's
    resampled features (all five, as training caches them), every configuration's true
    loss, the branches' detections."""
    frames = radar_frames(seqs, max_frames)
    if not frames:
        raise RegateError(f"{what}: no radar frames in {[str(s) for s in seqs]}")
    per_worker = threads if threads else (1 if workers > 1 else None)
    parts = parallel.map_chunks(lambda chunk: _targets_chunk(pack, per_worker, chunk, grid, what), frames, workers)
    gate_in, losses, dets, scenes, gts = ([x for p in parts for x in p[j]] for j in range(5))
    return Targets(torch.from_numpy(np.stack(gate_in)), np.stack(losses), dets, scenes, gts, [d.name for d, _ in frames])


def cached_targets(
    runner: PackRunner, pack: Path, seqs: Sequence[Path], grid: int, what: str, work: Path, max_frames: int = 0, workers: int = 1, threads: int | None = None
) -> Targets:
    """:func:`pack_targets`, loaded from ``work`` when the pack's stems and branches and the
    sequences are the ones it was computed from."""
    key = pack_key(pack, runner.manifest, seqs) + f":{grid}:{max_frames}"
    path = work / f"targets_{what}.pt"
    if path.is_file():
        ck = torch.load(path, map_location="cpu", weights_only=False)
        if ck.get("key") == key:
            log.info("regate: %s targets loaded from %s", what, path)
            t = ck["targets"]
            if not getattr(t, "sequences", None):  # cached before targets named their sequences
                t.sequences = [d.name for d, _ in radar_frames(seqs, max_frames)]
            if len(t.sequences) != len(t.losses):
                raise RegateError(f"{path}: {len(t.losses)} frames, the sequences hold {len(t.sequences)}: delete it to recompute")
            return t
        log.info("regate: %s was computed from another pack or data, recomputing", path)
    t = pack_targets(pack, seqs, grid, what, max_frames, workers, threads)
    work.mkdir(parents=True, exist_ok=True)
    _atomic_save({"key": key, "targets": t}, path)
    return t


def feature_shapes(manifest: dict) -> dict[str, tuple[int, ...]]:
    """``[1, C, H, W]`` of every feature key, as the pack's stems give them."""
    by_kind = {s["kind"]: tuple(int(d) for d in s["output"]["shape"]) for s in manifest["stems"]}
    missing = sorted({v[0] for v in FEATURES.values()} - by_kind.keys())
    if missing:
        raise RegateError(f"manifest.json: no stem {missing}")
    return {k: by_kind[v[0]] for k, v in FEATURES.items()}


def net_config(profile: Profile, manifest: dict, gate_features: Sequence[str] | None) -> NetConfig:
    """The profile's network configuration with the gates' inputs and the pack's feature
    channels (the gates resample every feature map to their own grid, so only the channels
    must match the pack's stems): ``width`` from the non-camera stems, which share it, and
    a Lite0 camera backbone where the camera stem gives Lite0's 16 channels instead."""
    shapes = feature_shapes(manifest)
    widths = {shapes[k][1] for k, (kind, _) in FEATURES.items() if kind != "camera"}
    if len(widths) != 1:
        raise RegateError(f"manifest.json: radar and lidar stems of different widths {sorted(widths)}")
    width = widths.pop()
    camera = shapes["camera_right"][1]
    if camera == width:
        backbone = "resnet"
    elif camera == LITE0_STEM_CHANNELS:
        backbone = "efficientnet_lite0"
    else:
        raise RegateError(f"manifest.json: a {camera}-channel camera stem is neither ResNet's width {width} nor Lite0's {LITE0_STEM_CHANNELS}")
    return dataclasses.replace(
        profile.net,
        width=width,
        camera_backbone=backbone,
        gate_features=tuple(gate_features) if gate_features else profile.net.gate_features,
    )


#: What regating rewrites in a pack, in the order the staged files replace the pack's:
#: the gate graphs first and the manifest that names them last.
REGATED_FILES = (mf.gate_file("deep"), mf.gate_file("attention"), "parity.json", "SCENES.md", "manifest.json")
#: ``cli rescore``'s figures, which describe the gates they were made with: regating removes them.
RESCORE_FILE = "rescore.json"


#: Written into the staged copy once its gates pass export parity, naming the files it will
#: move into the pack: from then on an interrupted swap is completed
#: (:func:`finish_interrupted_swap`), never thrown away. The service refuses to load a pack
#: whose staged copy holds it (``service/src/pack/mod.rs``), since the pack may then mix old
#: and new files.
CHECKED_MARK = "regate-checked.json"


def stage_of(pack: Path) -> Path:
    """The staged copy of ``pack`` that :func:`write_gates` checks the new gates in."""
    pack = Path(pack)
    return pack.parent / f".{pack.name}.regate"


def _swap(stage: Path, pack: Path) -> None:
    """Moves the staged files still in ``stage`` into ``pack`` (each an atomic rename, the
    manifest last), removes the old gates' ``rescore.json``, then the staged copy (the
    marker last, so a swap stopped anywhere is found and completed)."""
    for f in REGATED_FILES:
        if (stage / f).is_file():
            os.replace(stage / f, pack / f)
    stale = pack / RESCORE_FILE
    if stale.is_file():  # the old gates' figures: `cli rescore` writes it again for the new ones
        stale.unlink()
        log.info("regate: removed %s (it scored the previous gates; `cli rescore` writes it for these)", stale)
    for p in stage.iterdir():
        if p.name != CHECKED_MARK:
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    (stage / CHECKED_MARK).unlink()
    stage.rmdir()


def finish_interrupted_swap(pack: Path) -> bool:
    """Completes a regate that stopped while it moved checked gates into ``pack`` (the staged
    copy holds :data:`CHECKED_MARK`); returns whether there was one. A staged copy without the
    mark never passed its check and is left alone (:func:`write_gates` replaces it).

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     pack, stage = Path(d) / "pack", stage_of(Path(d) / "pack")
    ...     pack.mkdir(); stage.mkdir()
    ...     _ = (pack / "SCENES.md").write_text("old"), (stage / "SCENES.md").write_text("new")
    ...     _ = (stage / CHECKED_MARK).write_text("{}")
    ...     (finish_interrupted_swap(pack), (pack / "SCENES.md").read_text(), stage.exists())
    (True, 'new', False)
    """
    stage = stage_of(pack)
    if not (stage / CHECKED_MARK).is_file():
        return False
    log.warning("regate: completing the interrupted replacement of %s's gates from %s", pack, stage)
    _swap(stage, Path(pack))
    return True


def write_gates(pack: Path, net: EcoFusionNet, n_configs: int, provenance: dict, scenes_md: str | None = None) -> dict:
    """Exports both gates of ``net`` into ``pack``, updates their manifest entries and
    ``provenance.regate``, rewrites ``parity.json``'s gate reference (the new PyTorch
    gates on the pack's ONNX stem features of the parity fixture) and its export-parity
    and pipeline sections, and writes ``scenes_md`` as ``SCENES.md``. Returns the manifest.

    Everything is written into a copy of the pack beside it first (``.<name>.regate``) and
    checked there: only when the new gates pass export parity do the changed files
    (:data:`REGATED_FILES`) replace the pack's, each by an atomic rename, and the pack's
    ``rescore.json``, which scored the previous gates, is removed. A failing check leaves
    the pack as it was and the staged copy for inspection. The swap is marked in the staged
    copy before it starts (:data:`CHECKED_MARK`), so one stopped halfway is completed by
    :func:`finish_interrupted_swap` (the next regate, or ``cli regate --finish``).
    """
    pack = Path(pack)
    finish_interrupted_swap(pack)
    stage = stage_of(pack)
    if stage.exists():
        shutil.rmtree(stage)
    shutil.copytree(pack, stage)
    cfg = net.cfg
    m = mf.load(stage / "manifest.json")
    shapes = feature_shapes(m)
    for kind in ("deep", "attention"):
        spec = export_gate(net.gates[kind], shapes, n_configs, stage / mf.gate_file(kind), cfg.gate_features)
        m["gates"][kind] = mf.gate_entry(kind, spec)
    m["provenance"]["regate"] = provenance
    mf.write(m, stage / "manifest.json")
    if scenes_md is not None:
        (stage / "SCENES.md").write_text(scenes_md)
    if (stage / "parity.json").is_file():
        ref = json.loads((stage / "parity.json").read_text())
        inputs = parity.load_inputs(stage)
        feats = parity.onnx_outputs(stage, m, inputs)["feats"]
        with torch.no_grad():
            ref["gates"] = {
                kind: net.gates[kind].eval()([torch.from_numpy(feats[k]) for k in cfg.gate_features]).numpy().reshape(-1).tolist()
                for kind in ("deep", "attention")
            }
        (stage / "parity.json").write_text(json.dumps(ref, indent=1) + "\n")
        _, problems = parity.regenerate(stage)
        if problems:
            raise RegateError(f"{pack}: the new gates fail export parity ({problems[:3]}); the pack is unchanged, the regated copy is in {stage}")
    else:
        log.warning("regate: %s has no parity.json (a hand-made fixture): no parity reference written", pack)
    (stage / CHECKED_MARK).write_text(json.dumps({"pack": pack.name, "files": [f for f in REGATED_FILES if (stage / f).is_file()]}) + "\n")
    _swap(stage, pack)
    return m


def regate(
    pack: Path,
    data: Path,
    work: Path,
    profile: Profile,
    gate_features: Sequence[str] | None = None,
    threads: int | None = None,
    provenance: dict | None = None,
) -> dict:
    """Retrains and writes ``pack``'s learned gates (see the module docstring); returns
    the test metrics of the new gates."""
    t0 = time.monotonic()
    finish_interrupted_swap(pack)  # the pack this run reads must be one pack, not half of two
    try:
        runner = PackRunner(pack, threads)
        val_seqs = test_sequences(data, dataplan.CALIB_SET)
        test_seqs = test_sequences(data, "test")
    except RescoreError as e:
        raise RegateError(f"{e} (simulate them: `python -m ecofusion_models.cli simulate --profile {profile.name} --data {data} --purposes calib test`)") from e
    log.info("regate: %d calibration and %d test sequences", len(val_seqs), len(test_seqs))
    cfg = net_config(profile, runner.manifest, gate_features)
    phi = runner.configurations
    workers = profile.target_workers
    val = cached_targets(runner, pack, val_seqs, cfg.gate_grid, "val", work, workers=workers, threads=threads)
    test = cached_targets(runner, pack, test_seqs, cfg.gate_grid, "test", work, workers=workers, threads=threads)
    torch.manual_seed(profile.seed)
    net = EcoFusionNet(cfg, n_configs=len(phi), pretrained=False)  # only its gates train
    ck = work / "gates.pt"
    ck.unlink(missing_ok=True)  # the gates always retrain: they are the point of the command
    try:
        net = train_gates(net, val, phi, profile, work)
    except TrainError as e:
        raise RegateError(str(e)) from e
    metrics = evaluate_split(gate_predictions(net, test), test, phi, gate_features=cfg.gate_features)
    metrics["regate_seconds"] = round(time.monotonic() - t0, 1)
    metrics["frames"] = {"val": len(val.dets), "test": len(test.dets)}
    prov = {**(provenance or {}), "gate_features": list(cfg.gate_features), "profile": profile.name, "metrics": _jsonable(metrics)}
    note = (
        f"\nThe learned gates were retrained on the pack's own ONNX stems and branches (`{prov.get('command', 'regate')}`): "
        f"{len(val.dets)} calibration frames, scored here on {len(test.dets)} test frames from the ONNX graphs. "
        "The branches' figures are the pack's, unchanged.\n"
    )
    write_gates(pack, net, len(phi), _jsonable(prov), per_scene_markdown(metrics) + note)
    return _jsonable(metrics)
