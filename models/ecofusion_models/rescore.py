"""Re-scores an exported pack on held-out sequences with the pack's own ONNX files.

``python -m ecofusion_models.cli rescore --pack models/pack --data target/data/full``
runs every stem, branch and learned gate of the pack in ONNX Runtime on each radar frame
of the ``test`` split (the sequences whose ``meta.json`` set is ``test``), scores them
against the ground truth of :mod:`ecofusion_models.groundtruth` with the training
pipeline's own evaluation (:func:`ecofusion_models.train.evaluate_split`), and rewrites
the pack's ``SCENES.md`` and ``rescore.json``. The pack's weights are untouched; its
``manifest.json`` keeps the figures training measured (``provenance.metrics``).

It is how a pack's figures follow a change of the evaluation (the ground-truth
definition) without retraining, and it needs no checkpoint: only the pack.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import onnxruntime as ort
import torch

from . import dataset as ds
from . import groundtruth, radiate
from . import targets as tg
from .nets import BRANCH_INPUTS, BRANCHES, FEATURES
from .parity import session_options
from .train import Targets, _jsonable, evaluate_split, per_scene_markdown

log = logging.getLogger(__name__)


class RescoreError(RuntimeError):
    """A pack or data folder that cannot be re-scored (the message names the path)."""


class PackRunner:
    """The pack's stems, branches and gates as ONNX Runtime sessions (CPU)."""

    def __init__(self, pack: Path, threads: int | None = None):
        path = pack / "manifest.json"
        if not path.is_file():
            raise RescoreError(f"{path}: missing (export a pack with `cargo xtask train`)")
        self.manifest = json.loads(path.read_text())
        so = session_options(threads)

        def session(file: str) -> ort.InferenceSession:
            p = pack / file
            if not p.is_file():
                raise RescoreError(f"{p}: missing (named in {path})")
            return ort.InferenceSession(str(p), so, providers=["CPUExecutionProvider"])

        m = self.manifest
        self.stems = {s["kind"]: session(s["file"]) for s in m["stems"]}
        self.branches = {b["branch"]: (session(b["file"]), [i["tensor"]["name"] for i in b["inputs"]]) for b in m["branches"]}
        self.gates = {g: (session(m["gates"][g]["file"]), [i["tensor"]["name"] for i in m["gates"][g]["inputs"]]) for g in ("deep", "attention")}
        self.configurations = [list(c) for c in m["configurations"]]

    @property
    def gate_features(self) -> list[str]:
        """The feature keys the attention gate reads (its graph inputs are named by them)."""
        return list(self.gates["attention"][1])

    def features(self, images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Native uint8 ``images`` (HWC, as :func:`dataset.load_sample` gives them) -> every
        stem's features by feature key."""
        return {k: self.stems[FEATURES[k][0]].run(None, {"image": np.ascontiguousarray(images[k][None])})[0] for k in FEATURES}

    def run(self, images: dict[str, np.ndarray], feats: dict[str, np.ndarray] | None = None) -> tuple[dict, dict[str, np.ndarray]]:
        """Native uint8 ``images`` -> per-branch camera-frame detections and each gate's
        predicted losses ``[|Φ|]`` (``feats``: the stems' output, when already run)."""
        feats = self.features(images) if feats is None else feats
        dets = {}
        for b in BRANCHES:
            sess, names = self.branches[b]
            boxes, scores, labels = sess.run(None, dict(zip(names, [feats[k] for k in BRANCH_INPUTS[b]])))
            dets[b] = tg.to_camera(b, boxes, scores, labels)
        gates = {}
        for g, (sess, names) in self.gates.items():
            gates[g] = np.asarray(sess.run(None, {n: feats[n] for n in names})[0], np.float32).reshape(-1)
        return dets, gates


def test_sequences(data: Path, split: str = "test") -> list[Path]:
    """The sequences under ``data`` whose ``meta.json`` set is ``split``, sorted."""
    out = []
    for p in sorted(data.iterdir()) if data.is_dir() else []:
        meta = p / "meta.json"
        if meta.is_file() and json.loads(meta.read_text()).get("set") == split:
            out.append(p)
    if not out:
        raise RescoreError(f"{data}: no sequence whose meta.json set is `{split}`")
    return out


def radar_frames(seqs: Sequence[Path], max_frames: int = 0) -> list[tuple[Path, int]]:
    """(sequence folder, radar frame index) of every frame to score, in order (``max_frames``:
    only the first N radar frames of each sequence, 0 all)."""
    out = []
    for d in seqs:
        fs = list(radiate.Sequence(d).frames("radar"))
        out += [(d, f.index) for f in (fs[:max_frames] if max_frames else fs)]
    return out


def camera_truth(sample: ds.Sample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A loaded sample's right-camera ground truth as the losses and mAP take it: boxes,
    labels, difficult flags."""
    cam = sample.targets["camera_right"]
    return cam.boxes.astype(np.float64).reshape(-1, 4), cam.labels.astype(np.int64), cam.difficult.astype(bool)


def rescore(pack: Path, data: Path, split: str = "test", threads: int | None = None, max_frames: int = 0) -> dict:
    """Metrics of ``pack`` on ``split`` (the training pipeline's test metrics), plus what was scored."""
    runner = PackRunner(pack, threads)
    phi = runner.configurations
    dets, losses, scenes, gts = [], [], [], []
    preds: dict[str, list[np.ndarray]] = {"deep": [], "attention": []}
    sources = set()
    t0 = time.monotonic()
    for d in test_sequences(data, split):
        seq = radiate.Sequence(d)
        frames = radar_frames([d], max_frames)
        for _, index in frames:
            s = ds.load_sample(seq, index)
            boxes, source, _ = groundtruth.sequence_camera_truth(seq, index)
            sources.add(source)
            gt = camera_truth(s)
            d_frame, g_frame = runner.run(s.images)
            dets.append(d_frame)
            losses.append(tg.configuration_losses(d_frame, gt[0], gt[1], gt[2], phi))
            scenes.append(s.scene)
            gts.append(gt)
            for k in preds:
                preds[k].append(g_frame[k])
        log.info("rescore: %s (%d frames, %.0f s so far)", d.name, len(frames), time.monotonic() - t0)
    t = Targets(torch.zeros(0), np.stack(losses), dets, scenes, gts)
    metrics = evaluate_split({k: np.stack(v) for k, v in preds.items()}, t, phi, gate_features=runner.gate_features)
    metrics["ground_truth"] = sorted(sources)
    metrics["rescored"] = {"pack": str(pack), "data": str(data), "split": split, "seconds": round(time.monotonic() - t0, 1)}
    return _jsonable(metrics)


def write(pack: Path, metrics: dict) -> None:
    """``SCENES.md`` (the per-scene table, with a note on how it was made) and ``rescore.json``."""
    note = (
        "\nRe-scored from the pack's ONNX files (`python -m ecofusion_models.cli rescore`) under RADIATE's "
        f"camera ground truth ({', '.join(metrics['ground_truth'])}; docs/ground-truth.md). The figures training "
        "measured are in manifest.json (`provenance.metrics`), under the ground truth of its time.\n"
    )
    (pack / "SCENES.md").write_text(per_scene_markdown(metrics) + note)
    (pack / "rescore.json").write_text(json.dumps(metrics, indent=1) + "\n")
