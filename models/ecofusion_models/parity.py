"""Parity of a model pack: PyTorch vs its ONNX export, and the Python pipeline the Rust service must match.

``python -m ecofusion_models.parity --pack DIR`` runs every ONNX file of a pack in ONNX Runtime
on the pack's fixture frame (``parity_inputs.npz``) with the session options of the Rust
service, then

1. **export parity** (issue 4): compares with the PyTorch outputs recorded in
   ``DIR/parity.json`` at export (and, with ``--checkpoint``, with a live PyTorch run of that
   checkpoint): stem features within 1e-4 (absolute), the same detections (labels equal,
   scores within 1e-4, boxes within 0.01 px), gate losses within 1e-4, and records the
   measured largest differences in ``parity.json["export_parity"]``. Detections are compared
   as sets (:func:`match_detections`): where two scores lie within the bound, float error
   may exchange their order and so what NMS and the top-k cut keep, which is counted in
   ``export_parity["near_ties"]``, not failed; a fused configuration whose inputs hold such
   a near tie is counted as undecidable and not compared (an untrained pack's branches give
   many equal scores; a trained one, few or none);
2. **pipeline reference** (issue 5): runs the Python pipeline (BEV->camera projection of
   :func:`ecofusion_models.fusion.branch_to_camera`, weighted boxes fusion via
   ``ensemble_boxes`` with the parameters of docs/design.md §5) on the *ONNX Runtime* branch outputs, for
   every configuration of the manifest's Φ, and writes them to
   ``parity.json["pipeline"]``: the reference the Rust service's own projection and fusion
   must equal within 1e-4 px (boxes) and 1e-5 (scores), same labels, count and order. Both
   sides fuse the same ONNX branch outputs, so the comparison is of the pipelines, not of
   PyTorch's and ONNX Runtime's float32 kernels.

The command rewrites ``parity.json`` with both (the PyTorch sections are kept as recorded).
Exit status 0 when export parity holds, 1 otherwise (each mismatch is printed), 2 when the
pack or fixture is missing or malformed. ``--check-only`` writes nothing and also fails when
the recorded pipeline section no longer matches the pack (``check_pack``, as the trainer runs
after export).

``parity.json`` (for the Rust side, ``service/tests/parity.rs``):

* ``fixture``: where the frame comes from (simulator command and seed, sequence, frame
  index) and the SHA-256 of every native input (cameras RGB8, radar Gray8, and the two lidar
  rasters), so a consumer can check it fed identical bytes; the inputs themselves are in
  ``parity_inputs.npz`` beside it (uint8 NHWC arrays, one per feature key);
* ``features``: per feature key, shape, ``stride`` and ``samples`` = the flattened feature
  tensor at indices ``0, stride, 2*stride, ...`` (256 samples), plus sum and mean (PyTorch);
* ``branches``: per branch, its native-frame detections (PyTorch);
* ``gates``: deep and attention predicted losses (PyTorch);
* ``configurations``: for a few configurations (each single branch, late fusion, all
  seven), the PyTorch branches' camera-frame detections fused with WBF;
* ``tolerance``: the export-parity bounds above; ``rounding``: how the PyTorch detections
  are rounded (``null``: exact float64 of the float32 outputs; files without the key rounded
  boxes to 1e-4 px and scores to 1e-6);
* ``export_parity``: what the ONNX files were compared with, the largest differences
  measured, and whether they are within ``tolerance``;
* ``pipeline``: ``session`` (the ONNX Runtime options used), ``wbf`` (the fusion
  parameters), ``tolerance`` (``boxes_px`` 1e-4, ``scores`` 1e-5), ``features`` and ``gates``
  (ONNX Runtime, same form as above), ``branches`` (ONNX Runtime native-frame detections,
  exact float32 values), ``configurations`` (a list in Φ order of ``{index, branches, boxes,
  scores, labels}``: the Python pipeline on those branch outputs; boxes rounded to 1e-6 px,
  scores to 1e-9).

>>> opts = session_options(2)
>>> opts.intra_op_num_threads, opts.inter_op_num_threads
(2, 1)
>>> opts.get_session_config_entry("session.intra_op.allow_spinning")
'0'
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
from pathlib import Path
from typing import Sequence

import numpy as np
import onnxruntime as ort
import torch

from . import fusion
from .manifest import LATE_FUSION, configuration_index
from .nets import BRANCH_INPUTS, BRANCHES, FEATURES, EcoFusionNet, NativeStem
from .targets import fuse, to_camera

log = logging.getLogger(__name__)

#: Export parity (ONNX Runtime vs PyTorch) bounds.
TOLERANCE = {"features": 1e-4, "scores": 1e-4, "boxes_px": 0.01, "gate": 1e-4}
#: Pipeline parity (Rust vs this module's pipeline, both on ONNX Runtime branch outputs) bounds.
PIPELINE_TOLERANCE = {"boxes_px": 1e-4, "scores": 1e-5}
#: How parity.json files written before the ``rounding`` key rounded their PyTorch detections.
LEGACY_ROUNDING = {"boxes_px": 1e-4, "scores": 1e-6}
N_SAMPLES = 256
#: What ``export_parity`` compares the ONNX Runtime run with, unless ``--checkpoint`` names a live run.
RECORDED = "the PyTorch outputs recorded in this file at export"
#: Configurations whose PyTorch-fused detections parity.json records (the pipeline section has all of Φ).
PARITY_CONFIGS: list[list[int]] = [[b] for b in range(7)] + [LATE_FUSION, list(range(7))]


class ParityError(RuntimeError):
    """A pack or fixture is missing or malformed."""


def sha256(a: np.ndarray) -> str:
    """SHA-256 of an array's raw bytes (C order)."""
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _dets_json(boxes, scores, labels, box_digits: int | None = None, score_digits: int | None = None) -> dict:
    """Detections as plain lists; ``None`` digits keep the exact float64 value (float32 outputs stay exact)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    return {
        "boxes": (b if box_digits is None else b.round(box_digits)).tolist(),
        "scores": (s if score_digits is None else s.round(score_digits)).tolist(),
        "labels": np.asarray(labels, dtype=np.int64).reshape(-1).tolist(),
    }


def _features_json(feats: dict[str, np.ndarray]) -> dict:
    out = {}
    for k, f in feats.items():
        flat = f.reshape(-1).astype(np.float64)
        stride = max(1, flat.size // N_SAMPLES)
        out[k] = {
            "shape": list(f.shape),
            "stride": stride,
            "samples": flat[::stride][:N_SAMPLES].tolist(),
            "sum": float(flat.sum()),
            "mean": float(flat.mean()),
        }
    return out


def _cores() -> int:
    """The CPUs this process may run on (what Rust's ``available_parallelism`` sizes the service's pool to)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def session_options(threads: int | None = None) -> ort.SessionOptions:
    """ONNX Runtime options equal to the Rust service's (``service/src/runtime``).

    The service runs every session on one global pool: intra-op threads = the cores
    (``threads`` overrides), one inter-op thread, spinning off, default (``ORT_ENABLE_ALL``)
    graph optimisation, sequential execution, CPU provider. Python has no global pool; a
    per-session pool of the same size computes the same kernels with the same partitioning.
    """
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads or _cores()
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.add_session_config_entry("session.inter_op.allow_spinning", "0")
    so.log_severity_level = 2
    return so


def _session_json(so: ort.SessionOptions) -> dict:
    return {
        "runtime": f"onnxruntime {ort.__version__} (Python), CPUExecutionProvider",
        "intra_op_threads": so.intra_op_num_threads,
        "inter_op_threads": so.inter_op_num_threads,
        "spinning": False,
        "graph_optimization": "ORT_ENABLE_ALL",
        "execution_mode": "sequential",
    }


def _raw_outputs(stem_fn, branch_fn, gate_fn, inputs: dict[str, np.ndarray]) -> dict:
    feats = {k: stem_fn(FEATURES[k][0], inputs[k]) for k in FEATURES}
    branches = {b: branch_fn(b, [feats[k] for k in BRANCH_INPUTS[b]]) for b in BRANCHES}
    gates = {g: gate_fn(g, feats) for g in ("deep", "attention")}
    return {"feats": feats, "branches": branches, "gates": gates}


def _fused(branches: dict, configs: Sequence[Sequence[int]]) -> dict[int, fusion.Detections]:
    """The Python pipeline: every branch into the camera frame, then WBF per configuration."""
    cam = {b: to_camera(b, *branches[b]) for b in BRANCHES}
    return {i: fuse(cam, c) for i, c in enumerate(configs)}


def _outputs(stem_fn, branch_fn, gate_fn, inputs: dict[str, np.ndarray]) -> dict:
    out = _raw_outputs(stem_fn, branch_fn, gate_fn, inputs)
    fused = _fused(out["branches"], PARITY_CONFIGS)
    out["configurations"] = {
        str(configuration_index(c)): {"branches": c, **_dets_json(fused[i].boxes, fused[i].scores, fused[i].labels)}
        for i, c in enumerate(PARITY_CONFIGS)
    }
    return out


def torch_outputs(net: EcoFusionNet, inputs: dict[str, np.ndarray]) -> dict:
    """PyTorch reference outputs of ``net`` (eval mode) on native uint8 ``inputs``."""
    net = net.eval()

    @torch.no_grad()
    def stem(kind, x):
        return NativeStem(net.stems[kind])(torch.from_numpy(x)).numpy()

    @torch.no_grad()
    def branch(name, fs):
        b, s, l = net.branches[name]([torch.from_numpy(f) for f in fs])
        return b.numpy(), s.numpy(), l.numpy()

    @torch.no_grad()
    def gate(kind, feats):
        return net.gates[kind]([torch.from_numpy(feats[k]) for k in net.cfg.gate_features]).numpy()

    return _outputs(stem, branch, gate, inputs)


def onnx_outputs(pack: Path, manifest: dict, inputs: dict[str, np.ndarray], threads: int | None = None) -> dict:
    """The same outputs from the pack's ONNX files in ONNX Runtime (CPU, :func:`session_options`)."""
    so = session_options(threads)

    def session(file: str) -> ort.InferenceSession:
        path = pack / file
        if not path.is_file():
            raise ParityError(f"{path}: missing (named in manifest.json)")
        return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

    stems = {s["kind"]: session(s["file"]) for s in manifest["stems"]}
    branches = {b["branch"]: (session(b["file"]), [i["tensor"]["name"] for i in b["inputs"]]) for b in manifest["branches"]}
    gates = {
        g: (session(manifest["gates"][g]["file"]), [i["tensor"]["name"] for i in manifest["gates"][g]["inputs"]])
        for g in ("deep", "attention")
    }

    def stem(kind, x):
        return stems[kind].run(None, {"image": x})[0]

    def branch(name, fs):
        sess, names = branches[name]
        b, s, l = sess.run(None, dict(zip(names, fs)))
        return b, s, l

    def gate(kind, feats):
        sess, names = gates[kind]  # each gate input is named by its feature key
        return sess.run(None, {n: feats[n] for n in names})[0]

    out = _outputs(stem, branch, gate, inputs)
    out["session"] = _session_json(so)
    return out


def reference_json(out: dict, fixture: dict, inputs: dict[str, np.ndarray]) -> dict:
    """The PyTorch-form sections of ``parity.json`` for outputs ``out`` of fixture ``inputs``."""
    return {
        "fixture": {**fixture, "inputs": {k: {"shape": list(v.shape), "sha256": sha256(v)} for k, v in inputs.items()}},
        "tolerance": TOLERANCE,
        "rounding": {"boxes_px": None, "scores": None},
        "features": _features_json(out["feats"]),
        "branches": {b: _dets_json(*d) for b, d in out["branches"].items()},
        "gates": {g: np.asarray(v).reshape(-1).tolist() for g, v in out["gates"].items()},
        "configurations": out["configurations"],
    }


def pipeline_json(out: dict, configurations: Sequence[Sequence[int]]) -> dict:
    """``parity.json["pipeline"]``: the Python pipeline on ONNX Runtime outputs ``out``, every configuration.

    >>> from ecofusion_models.nets import BRANCHES
    >>> z = (np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64))
    >>> br = {b: z for b in BRANCHES}
    >>> br["camera_right"] = (np.array([[10, 10, 50, 50]], np.float32), np.array([0.9], np.float32), np.array([1]))
    >>> p = pipeline_json({"feats": {}, "gates": {}, "branches": br, "session": {}}, [[2], [0], [0, 2]])
    >>> [(c["index"], len(c["scores"])) for c in p["configurations"]]
    [(0, 1), (1, 0), (2, 1)]
    >>> p["configurations"][2]["scores"]  # float32 0.9, avg confidence rescaled by min(T, n) / T
    [0.449999988]
    """
    fused = _fused(out["branches"], configurations)
    return {
        "description": (
            "the Python pipeline (fusion.branch_to_camera, then fusion.weighted_boxes_fusion = ensemble_boxes) "
            "on the ONNX Runtime outputs of this pack's files on the fixture frame"
        ),
        "session": out["session"],
        "wbf": {
            "iou_thr": fusion.IOU_THR,
            "skip_box_thr": fusion.SKIP_BOX_THR,
            "conf_type": fusion.CONF_TYPE,
            "image_size": list(fusion.CAMERA_SIZE),
        },
        "tolerance": PIPELINE_TOLERANCE,
        "features": _features_json(out["feats"]),
        "gates": {g: np.asarray(v).reshape(-1).tolist() for g, v in out["gates"].items()},
        "branches": {b: _dets_json(*d) for b, d in out["branches"].items()},
        "configurations": [
            {"index": i, "branches": list(c), **_dets_json(fused[i].boxes, fused[i].scores, fused[i].labels, 6, 9)}
            for i, c in enumerate(configurations)
        ],
    }


# -- comparison ------------------------------------------------------------------------------


def _max_abs(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.size == 0 and b.size == 0:
        return 0.0
    return float(np.max(np.abs(a.reshape(b.shape) - b)))


def _box_iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


#: Two detections that non-maximum suppression could have exchanged overlap at least this much
#: (the RoI heads' NMS threshold, ``nets.branches.DetBranch``).
NMS_IOU = 0.5
#: Two detections closer than this (px, any coordinate) are one candidate, not two exchanged.
EXCHANGE_PX = 1.0
#: At most this share of a list's detections (and at least one) may be exchanged at near ties:
#: float error exchanges a few; an export defect moves most of them.
MAX_EXCHANGED = 0.1


def match_detections(a: dict, b: dict, score_tol: float, box_tol: float, exchanges: bool = True) -> dict:
    """Matches two detection lists as sets, as float error allows them to differ.

    Float error (PyTorch against ONNX Runtime, one CPU against another) moves scores by up to
    ``score_tol`` and boxes by up to ``box_tol``; it cannot move a detection further, but where
    two scores lie within ``score_tol`` it may exchange their order, and with it which one
    non-maximum suppression keeps and which ones the top-k cut keeps. So:

    1. the order is free: each detection of ``a`` is paired with an unpaired one of ``b`` of the
       same label, score within ``score_tol`` and box within ``box_tol`` (closest box first);
    2. with ``exchanges``, a detection left over on each side is an *exchange* when both have
       the same label and scores within ``score_tol``, are different candidates (boxes at least
       ``EXCHANGE_PX`` apart: float error moves a box by ``box_tol`` at most) and either overlap
       as NMS would have compared them (IoU >= ``NMS_IOU``) or both sit at the bottom of lists of
       equal length (within ``score_tol`` of each list's lowest score: the top-k cut);
    3. anything else left over is a real difference.

    Without ``exchanges`` (two runs of one pipeline on the same inputs) only step 1 applies.

    Returns ``pairs`` (index pairs of step 1), ``exchanged`` (pairs of step 2), ``only_a`` and
    ``only_b`` (indices left over).

    >>> a = {"boxes": [[0, 0, 10, 10], [50, 50, 60, 60]], "scores": [0.5, 0.5], "labels": [1, 1]}
    >>> b = {"boxes": [[50, 50, 60, 60], [0, 0, 10, 10]], "scores": [0.50001, 0.5], "labels": [1, 1]}
    >>> m = match_detections(a, b, 1e-4, 0.01)
    >>> m["pairs"], m["only_a"], m["only_b"]
    ([(0, 1), (1, 0)], [], [])
    >>> b["boxes"][0] = [200, 200, 210, 210]  # moved far: not float error, and no near tie explains it
    >>> b["scores"] = [0.7, 0.5]
    >>> m = match_detections(a, b, 1e-4, 0.01)
    >>> m["only_a"], m["only_b"]
    ([1], [0])
    """
    la, lb = np.asarray(a["labels"]).reshape(-1), np.asarray(b["labels"]).reshape(-1)
    sa, sb = np.asarray(a["scores"], dtype=np.float64).reshape(-1), np.asarray(b["scores"], dtype=np.float64).reshape(-1)
    ba = np.asarray(a["boxes"], dtype=np.float64).reshape(-1, 4)
    bb = np.asarray(b["boxes"], dtype=np.float64).reshape(-1, 4)
    free = set(range(len(lb)))
    pairs: list[tuple[int, int]] = []
    left_a: list[int] = []
    for i in range(len(la)):
        best, best_d = None, np.inf
        for j in free:
            if lb[j] != la[i] or abs(sb[j] - sa[i]) > score_tol:
                continue
            d = float(np.max(np.abs(bb[j] - ba[i])))
            if d <= box_tol and d < best_d:
                best, best_d = j, d
        if best is None:
            left_a.append(i)
        else:
            free.discard(best)
            pairs.append((i, best))
    left_b = sorted(free)
    floor_a = sa.min() if len(sa) else np.inf
    floor_b = sb.min() if len(sb) else np.inf
    exchanged: list[tuple[int, int]] = []
    only_a: list[int] = []
    for i in left_a if exchanges else []:
        pick = None
        for j in left_b:
            if lb[j] != la[i] or abs(sb[j] - sa[i]) > score_tol or np.max(np.abs(bb[j] - ba[i])) < EXCHANGE_PX:
                continue
            at_cut = len(la) == len(lb) and sa[i] - floor_a <= score_tol and sb[j] - floor_b <= score_tol
            if at_cut or _box_iou(ba[i], bb[j]) >= NMS_IOU:
                pick = j
                break
        if pick is None:
            only_a.append(i)
        else:
            left_b.remove(pick)
            exchanged.append((i, pick))
    if not exchanges:
        only_a = left_a
    return {"pairs": pairs, "exchanged": exchanged, "only_a": only_a, "only_b": left_b}


def _cmp_dets(
    what: str, a: dict, b: dict, score_tol: float, box_tol: float, problems: list[str], worst: dict, key: str, exchanges: bool = True
) -> None:
    """Appends to ``problems`` what :func:`match_detections` cannot explain by float error."""
    m = match_detections(a, b, score_tol, box_tol, exchanges)
    allowed = max(1, int(MAX_EXCHANGED * max(len(m["pairs"]) + len(m["exchanged"]), 1)))
    if len(m["exchanged"]) > allowed:
        problems.append(f"{what}: {len(m['exchanged'])} detections exchanged at near ties, more than float error explains ({allowed})")
        return
    if m["only_a"] or m["only_b"]:
        la, lb = np.asarray(a["labels"]).reshape(-1), np.asarray(b["labels"]).reshape(-1)
        problems.append(
            f"{what}: {len(m['only_a'])} of {la.size} detections without a counterpart among the other's {lb.size} "
            f"(labels {la[m['only_a']].tolist()[:10]} vs {lb[m['only_b']].tolist()[:10]}; "
            f"scores within {score_tol}, boxes within {box_tol} px)"
        )
        worst["label_mismatches"] = worst.get("label_mismatches", 0) + 1
        return
    if m["exchanged"]:
        worst[f"{key}_exchanged"] = worst.get(f"{key}_exchanged", 0) + len(m["exchanged"])
    sa, sb = np.asarray(a["scores"], dtype=np.float64).reshape(-1), np.asarray(b["scores"], dtype=np.float64).reshape(-1)
    ba = np.asarray(a["boxes"], dtype=np.float64).reshape(-1, 4)
    bb = np.asarray(b["boxes"], dtype=np.float64).reshape(-1, 4)
    ds = max((abs(sa[i] - sb[j]) for i, j in m["pairs"]), default=0.0)
    db = max((float(np.max(np.abs(ba[i] - bb[j]))) for i, j in m["pairs"]), default=0.0)
    worst[f"{key}_scores"] = max(worst.get(f"{key}_scores", 0.0), ds)
    worst[f"{key}_boxes_px"] = max(worst.get(f"{key}_boxes_px", 0.0), db)


def _overlap_components(boxes: np.ndarray) -> np.ndarray:
    """Component index per box of the graph "boxes overlap" (positive intersection area)."""
    n = len(boxes)
    ix = np.minimum(boxes[:, None, 2], boxes[None, :, 2]) - np.maximum(boxes[:, None, 0], boxes[None, :, 0])
    iy = np.minimum(boxes[:, None, 3], boxes[None, :, 3]) - np.maximum(boxes[:, None, 1], boxes[None, :, 1])
    adj = (ix > 0) & (iy > 0)
    comp = np.full(n, -1)
    for start in range(n):
        if comp[start] >= 0:
            continue
        comp[start] = start
        todo = [start]
        while todo:
            k = todo.pop()
            for m in np.flatnonzero(adj[k] & (comp < 0)):
                comp[m] = start
                todo.append(m)
    return comp


def undecidable(cfg: Sequence[int], branches: dict, tol: float) -> bool:
    """Whether float error of ``tol`` in the scores could change a fused configuration.

    Weighted boxes fusion visits a label's boxes in score order and each joins the cluster it
    overlaps best: two inputs of one label whose scores lie within ``tol`` may be visited in
    either order, which can build other clusters when they overlap, directly or through
    other boxes of that label (one connected group of overlapping camera-frame boxes). Such a
    configuration is counted, not compared. ``branches``: native-frame detections per branch
    name, as in ``parity.json``.

    >>> z = {"boxes": [], "scores": [], "labels": []}
    >>> br = {b: z for b in BRANCHES}
    >>> br["camera_right"] = {"boxes": [[0, 0, 10, 10], [5, 0, 15, 10], [100, 0, 110, 10]], "scores": [0.5, 0.5, 0.6], "labels": [1, 1, 1]}
    >>> undecidable([2], br, 1e-4)
    True
    >>> br["camera_right"]["boxes"][1] = [50, 0, 60, 10]  # tied but apart: either order fuses the same
    >>> undecidable([2], br, 1e-4)
    False
    """
    dets = [to_camera(BRANCHES[i], np.asarray(branches[BRANCHES[i]]["boxes"], dtype=np.float64).reshape(-1, 4),
                      branches[BRANCHES[i]]["scores"], branches[BRANCHES[i]]["labels"]) for i in cfg]
    if not dets:
        return False
    boxes = np.concatenate([d.boxes for d in dets]).reshape(-1, 4)
    scores = np.concatenate([d.scores for d in dets])
    labels = np.concatenate([d.labels for d in dets])
    for lab in np.unique(labels):
        sel = labels == lab
        comp = _overlap_components(boxes[sel])
        s = scores[sel]
        order = np.argsort(s, kind="stable")
        near = np.flatnonzero(np.diff(s[order]) <= tol)
        if any(comp[order[k]] == comp[order[k + 1]] for k in near):
            return True
    return False


def _cmp_features(ref: dict, got: dict, tol: float, problems: list[str], worst: dict, what: str = "features") -> None:
    for k, r in ref.items():
        g = got.get(k)
        if g is None or g["shape"] != r["shape"]:
            problems.append(f"{what} {k}: shape {None if g is None else g['shape']} vs {r['shape']}")
            continue
        d = _max_abs(r["samples"], g["samples"])
        worst["features"] = max(worst.get("features", 0.0), d)
        if d > tol:
            problems.append(f"{what} {k}: samples differ by {d:.3g} > {tol}")


def compare(ref: dict, got: dict, tol: dict = TOLERANCE, worst: dict | None = None) -> list[str]:
    """Mismatches between two ``parity.json``-form documents (empty: parity holds).

    ``worst``, if given, receives the largest differences seen (``features``, ``gate``,
    ``branch_scores``, ``branch_boxes_px``, ``configuration_scores``, ``configuration_boxes_px``),
    the score gap taken for a near tie (``tie_scores``) and the :data:`TIE_COUNTS`. Branch outputs
    are compared with :func:`match_detections`; a configuration that :func:`undecidable` finds
    open to float error at the branches' measured score differences is counted, not compared.
    """
    worst = {} if worst is None else worst
    problems: list[str] = []
    _cmp_features(ref["features"], got["features"], tol["features"], problems, worst)
    for b, r in ref["branches"].items():
        _cmp_dets(f"branch {b}", r, got["branches"][b], tol["scores"], tol["boxes_px"], problems, worst, "branch")
    for g, r in ref["gates"].items():
        d = _max_abs(r, got["gates"][g])
        worst["gate"] = max(worst.get("gate", 0.0), d)
        if d > tol["gate"]:
            problems.append(f"gate {g}: losses differ by {d:.3g} > {tol['gate']}")
    # Float error moved each branch score by at most worst["branch_scores"]: two scores that lie
    # within twice that may have been exchanged (one float32 step at 1.0 is 6e-8).
    tie = max(2.0 * worst.get("branch_scores", 0.0), 1.2e-7)
    worst["tie_scores"] = tie
    for c, r in ref["configurations"].items():
        if undecidable(r["branches"], ref["branches"], tie) or undecidable(r["branches"], got["branches"], tie):
            worst["configurations_undecidable"] = worst.get("configurations_undecidable", 0) + 1
            continue
        what = f"configuration {c} {r['branches']}"
        _cmp_dets(what, r, got["configurations"][c], tol["scores"], tol["boxes_px"], problems, worst, "configuration")
    return problems


def compare_pipeline(ref: dict, got: dict) -> list[str]:
    """Mismatches between two ``pipeline`` sections (the recorded one and a fresh run)."""
    tol = ref.get("tolerance", PIPELINE_TOLERANCE)
    worst: dict = {}
    problems: list[str] = []
    _cmp_features(ref["features"], got["features"], TOLERANCE["features"], problems, worst, "pipeline features")
    for b, r in ref["branches"].items():
        _cmp_dets(f"pipeline branch {b}", r, got["branches"][b], tol["scores"], tol["boxes_px"], problems, worst, "branch", False)
    rc, gc = ref["configurations"], got["configurations"]
    if [c["branches"] for c in rc] != [c["branches"] for c in gc]:
        return problems + [f"pipeline configurations: {len(rc)} recorded, {len(gc)} in the manifest's Φ (or another order)"]
    for r, g in zip(rc, gc):
        what = f"pipeline configuration {r['index']} {r['branches']}"
        _cmp_dets(what, r, g, tol["scores"], tol["boxes_px"], problems, worst, "configuration", False)
    return problems


# -- pack I/O --------------------------------------------------------------------------------


def load_inputs(pack: Path) -> dict[str, np.ndarray]:
    """The fixture inputs stored beside ``parity.json``."""
    path = pack / "parity_inputs.npz"
    if not path.is_file():
        raise ParityError(f"{path}: missing (written by the training pipeline's export step)")
    with np.load(path) as z:
        inputs = {k: z[k] for k in z.files}
    missing = set(FEATURES) - inputs.keys()
    if missing:
        raise ParityError(f"{path}: no array for {sorted(missing)}")
    return inputs


def _dump(obj, indent: int = 0) -> str:
    """JSON with one key per line but number lists (and lists of them) on one line: readable, and a
    fraction of ``indent=1``'s size for the pipeline's thousands of boxes."""
    pad = " " * (indent + 1)
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        items = [f"{pad}{json.dumps(k)}: {_dump(v, indent + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"
    if isinstance(obj, list) and any(isinstance(v, dict) for v in obj):
        return "[\n" + ",\n".join(pad + _dump(v, indent + 1) for v in obj) + "\n" + " " * indent + "]"
    return json.dumps(obj, separators=(",", ":"))


def _write_json(path: Path, doc: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(_dump(doc) + "\n")
    tmp.replace(path)


#: Counts :func:`compare` keeps beside the largest differences: detections exchanged at a near
#: tie, fused configurations left undecided by one (:func:`match_detections`), and the score gap
#: taken for a near tie.
TIE_COUNTS = ("branch_exchanged", "configuration_exchanged", "configurations_undecidable", "tie_scores")


def _export_parity_json(against: str, problems: list[str], worst: dict) -> dict:
    return {
        "description": "ONNX Runtime (this pack's files, pipeline.session options) vs PyTorch, issue 4",
        "against": against,
        "max_abs_diff": {k: worst[k] for k in sorted(worst) if k not in TIE_COUNTS},
        "near_ties": {k: worst.get(k, 0) for k in TIE_COUNTS},
        "tolerance": TOLERANCE,
        "holds": not problems,
        "mismatches": problems,
    }


def _manifest_configurations(m: dict) -> list[list[int]]:
    return [list(c) for c in m["configurations"]]


def write_reference(pack: Path, net: EcoFusionNet, inputs: dict[str, np.ndarray], fixture: dict) -> dict:
    """Writes ``parity.json`` and ``parity_inputs.npz`` into ``pack`` (its ONNX files and
    ``manifest.json`` already written): the PyTorch run of ``net``, the export parity of the
    ONNX files against it, and the pipeline reference on their ONNX Runtime outputs.
    """
    from . import manifest as mf

    pack = Path(pack)
    ref = reference_json(torch_outputs(net, inputs), fixture, inputs)
    np.savez_compressed(pack / "parity_inputs.npz", **inputs)
    m = mf.load(pack / "manifest.json")
    ort_out = onnx_outputs(pack, m, inputs)
    worst: dict = {}
    problems = compare(ref, reference_json(ort_out, fixture, inputs), worst=worst)
    ref["export_parity"] = _export_parity_json(RECORDED, problems, worst)
    ref["pipeline"] = pipeline_json(ort_out, _manifest_configurations(m))
    _write_json(pack / "parity.json", ref)
    return ref


def _load_checked(pack: Path) -> tuple[dict, dict, dict[str, np.ndarray]]:
    from . import manifest as mf

    m = mf.load(pack / "manifest.json")
    ref_path = pack / "parity.json"
    if not ref_path.is_file():
        raise ParityError(f"{ref_path}: missing")
    ref = json.loads(ref_path.read_text())
    inputs = load_inputs(pack)
    for k, v in inputs.items():
        want = ref["fixture"]["inputs"][k]["sha256"]
        if sha256(v) != want:
            raise ParityError(f"parity_inputs.npz[{k}]: SHA-256 {sha256(v)} differs from parity.json's {want}")
    return m, ref, inputs


def _export_problems(ref: dict, got: dict, inputs, checkpoint: Path | None, worst: dict) -> tuple[list[str], str]:
    problems = [f"onnx vs parity.json: {p}" for p in compare(ref, got, worst=worst)]
    against = RECORDED
    if checkpoint is not None:
        from .train import load_net

        live = reference_json(torch_outputs(load_net(checkpoint), inputs), ref["fixture"], inputs)
        worst.clear()
        problems += [f"onnx vs pytorch checkpoint: {p}" for p in compare(live, got, worst=worst)]
        against = f"a live PyTorch run of checkpoint {checkpoint.name} (and the recorded outputs)"
    return problems, against


def check_pack(pack: Path, checkpoint: Path | None = None) -> list[str]:
    """Runs the pack in ONNX Runtime and compares with ``parity.json`` (and a checkpoint's PyTorch
    run): export parity, and the recorded pipeline section against a fresh pipeline run. Writes nothing.
    """
    pack = Path(pack)
    m, ref, inputs = _load_checked(pack)
    ort_out = onnx_outputs(pack, m, inputs)
    problems, _ = _export_problems(ref, reference_json(ort_out, ref["fixture"], inputs), inputs, checkpoint, {})
    if "pipeline" not in ref:
        problems.append(f"parity.json has no pipeline section: run `python -m ecofusion_models.parity --pack {pack}`")
    else:
        problems += compare_pipeline(ref["pipeline"], pipeline_json(ort_out, _manifest_configurations(m)))
    return problems


def regenerate(pack: Path, checkpoint: Path | None = None) -> tuple[dict, list[str]]:
    """Rewrites ``parity.json``'s ``export_parity`` and ``pipeline`` sections from a fresh ONNX
    Runtime run of ``pack`` (the PyTorch sections stay); returns the document and the export
    parity mismatches.
    """
    pack = Path(pack)
    m, ref, inputs = _load_checked(pack)
    ort_out = onnx_outputs(pack, m, inputs)
    worst: dict = {}
    problems, against = _export_problems(ref, reference_json(ort_out, ref["fixture"], inputs), inputs, checkpoint, worst)
    rounding = ref.get("rounding", LEGACY_ROUNDING)
    if any(v is not None for v in rounding.values()):
        against += (
            f" (recorded rounded: boxes to {rounding['boxes_px']:g} px, scores to {rounding['scores']:g}; "
            "the differences include that rounding)"
        )
    ref["export_parity"] = _export_parity_json(against, problems, worst)
    ref["pipeline"] = pipeline_json(ort_out, _manifest_configurations(m))
    _write_json(pack / "parity.json", ref)
    return ref, problems


def _summary(ref: dict) -> str:
    ep = ref["export_parity"]["max_abs_diff"]
    ties = ref["export_parity"].get("near_ties", {})
    n = sum(len(c["scores"]) for c in ref["pipeline"]["configurations"])
    return (
        f"export parity (ONNX vs PyTorch): features {ep.get('features', 0):.2e}, gates {ep.get('gate', 0):.2e}, "
        f"branch scores {ep.get('branch_scores', 0):.2e}, branch boxes {ep.get('branch_boxes_px', 0):.2e} px, "
        f"fused scores {ep.get('configuration_scores', 0):.2e}, fused boxes {ep.get('configuration_boxes_px', 0):.2e} px "
        f"({ties.get('configurations_undecidable', 0)} of {len(ref['configurations'])} configurations open to float error "
        f"at near ties, not compared; {ties.get('branch_exchanged', 0)} branch detections exchanged at near ties); "
        f"pipeline reference: {len(ref['pipeline']['configurations'])} configurations, {n} fused boxes"
    )


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    ap = argparse.ArgumentParser(prog="python -m ecofusion_models.parity", description=__doc__.split("\n")[0])
    ap.add_argument("--pack", type=Path, required=True, help="model pack folder (manifest.json, *.onnx, parity.json)")
    ap.add_argument("--checkpoint", type=Path, help="also compare with a live PyTorch run of this checkpoint")
    ap.add_argument("--check-only", action="store_true", help="compare only; do not rewrite parity.json")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.check_only:
            problems = check_pack(args.pack, args.checkpoint)
        else:
            ref, problems = regenerate(args.pack, args.checkpoint)
            print(f"parity: wrote {args.pack / 'parity.json'}: {_summary(ref)}")
    except (ParityError, ValueError, OSError, KeyError) as e:
        print(f"parity: {e!r}" if isinstance(e, KeyError) else f"parity: {e}", file=sys.stderr)
        return 2
    for p in problems:
        print(f"MISMATCH {p}")
    if problems:
        print(f"parity: {len(problems)} mismatches in {args.pack}")
        return 1
    print(f"parity: {args.pack}: every stem, branch, gate and fused configuration matches "
          "(configurations open to float error at near ties excepted: export_parity.near_ties)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
