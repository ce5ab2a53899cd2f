"""Detection metrics: PASCAL VOC mean average precision at IoU 0.5.

The implementation is this module's own, the VOC2010+ definition (the one of the
``devkit``'s ``VOCevalcls``/``voc_eval.py`` with ``use_07_metric=False``): per class,
detections of all images sorted by descending score, each a true positive if its best
IoU with a not-yet-matched ground truth of the same class in its image is at least 0.5;
a detection whose best match is a *difficult* box counts as neither (VOC ignores it);
AP is the area under the all-point interpolated precision/recall curve; mAP is the mean
over classes that have at least one non-difficult ground-truth box. IoU is continuous
(no +1 pixel), as :func:`ecofusion_models.fusion.box_iou`.

>>> import numpy as np
>>> gt = [(np.array([[0., 0., 10., 10.]]), np.array([1]), np.array([False]))]
>>> det = [(np.array([[0., 0., 10., 10.], [50., 50., 60., 60.]]), np.array([0.9, 0.8]), np.array([1, 1]))]
>>> round(voc_map(det, gt)["map"], 3)
1.0
>>> det = [(np.array([[50., 50., 60., 60.], [0., 0., 10., 10.]]), np.array([0.9, 0.8]), np.array([1, 1]))]
>>> round(voc_map(det, gt)["map"], 3)
0.5
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

#: The name reported in provenance.
IMPLEMENTATION = "ecofusion_models.evaluate.voc_map (PASCAL VOC2010+ all-point AP, IoU 0.5, difficult ignored)"

#: A class with fewer non-difficult ground-truth boxes than this in a scene is *sparse*
#: there: its AP rests on a handful of objects (one bus can move a four-class mAP by 0.25),
#: so the per-scene table also reports the mAP without it (:func:`supported_map`).
MIN_SUPPORT = 10

Dets = tuple[np.ndarray, np.ndarray, np.ndarray]  # boxes [N,4], scores [N], labels [N]
Gts = tuple[np.ndarray, np.ndarray, np.ndarray]  # boxes [M,4], labels [M], difficult [M]


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """All-point interpolated AP (VOC2010+)."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    idx = np.where(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))


def voc_map(
    detections: Sequence[Dets], ground_truth: Sequence[Gts], iou_thr: float = 0.5, classes: Sequence[int] = range(1, 9)
) -> dict:
    """mAP over images; returns ``{"map", "ap": {label: AP}, "n_gt": {label: count}}``.

    ``detections[i]`` and ``ground_truth[i]`` belong to the same image.
    """
    if len(detections) != len(ground_truth):
        raise ValueError(f"{len(detections)} detection lists for {len(ground_truth)} images")
    ap: dict[int, float] = {}
    n_gt_by: dict[int, int] = {}
    for c in classes:
        recs = []
        n_gt = 0
        for i, (gb, gl, gd) in enumerate(ground_truth):
            gb = np.asarray(gb, dtype=np.float64).reshape(-1, 4)
            gl = np.asarray(gl).reshape(-1)
            gd = np.asarray(gd, dtype=bool).reshape(-1) if gd is not None else np.zeros(len(gl), bool)
            m = gl == c
            n_gt += int(np.sum(m & ~gd))
            db, ds, dl = detections[i]
            db = np.asarray(db, dtype=np.float64).reshape(-1, 4)
            ds = np.asarray(ds, dtype=np.float64).reshape(-1)
            dm = np.asarray(dl).reshape(-1) == c
            recs.append((db[dm], ds[dm], gb[m], gd[m]))
        n_gt_by[c] = n_gt
        if n_gt == 0:
            continue
        entries = [(s, i, j) for i, r in enumerate(recs) for j, s in enumerate(r[1])]
        entries.sort(key=lambda e: -e[0])
        taken = [np.zeros(len(r[2]), dtype=bool) for r in recs]
        ious = [_iou(r[0], r[2]) for r in recs]
        tp, fp = [], []
        for _, i, j in entries:
            row = ious[i][j] if ious[i].shape[1] else np.zeros(0)
            k = int(np.argmax(row)) if row.size else -1
            if k >= 0 and row[k] >= iou_thr:
                if recs[i][3][k]:
                    continue  # matched a difficult box: ignored
                if not taken[i][k]:
                    taken[i][k] = True
                    tp.append(1.0)
                    fp.append(0.0)
                else:
                    tp.append(0.0)
                    fp.append(1.0)
            else:
                tp.append(0.0)
                fp.append(1.0)
        ctp, cfp = np.cumsum(tp), np.cumsum(fp)
        rec = ctp / n_gt if len(ctp) else np.zeros(0)
        prec = ctp / np.maximum(ctp + cfp, np.finfo(np.float64).eps) if len(ctp) else np.zeros(0)
        ap[c] = average_precision(rec, prec)
    value = float(np.mean(list(ap.values()))) if ap else float("nan")
    return {"map": value, "ap": ap, "n_gt": n_gt_by}


def sparse_classes(result: dict, min_gt: int = MIN_SUPPORT) -> dict[int, int]:
    """Classes of a :func:`voc_map` result with ground truth but fewer than ``min_gt`` boxes, and their counts.

    >>> sparse_classes({"map": 0.5, "ap": {1: 1.0, 4: 0.0}, "n_gt": {1: 133, 4: 1, 5: 0}})
    {4: 1}
    """
    return {c: n for c, n in result["n_gt"].items() if 0 < n < min_gt}


def supported_map(result: dict, min_gt: int = MIN_SUPPORT) -> float:
    """The mean AP of a :func:`voc_map` result over the classes with at least ``min_gt`` boxes (NaN if none).

    The same detections and matching as ``result["map"]``; only the classes averaged differ.

    >>> r = {"map": 0.5, "ap": {1: 1.0, 4: 0.0}, "n_gt": {1: 133, 4: 1}}
    >>> supported_map(r), supported_map(r, min_gt=1)
    (1.0, 0.5)
    """
    aps = [ap for c, ap in result["ap"].items() if result["n_gt"].get(c, 0) >= min_gt]
    return float(np.mean(aps)) if aps else float("nan")


def onnx_latency(pack, inputs: dict, runs: int = 20, threads: int = 2) -> dict:
    """Median ONNX Runtime latency (ms) of every model of a pack on fixture ``inputs``.

    One session per model, ``threads`` intra-op threads, spinning off (PITFALLS: spinning
    pools on 2 cores were 2.5x slower). Also the late-fusion pass: the camera stem twice, the
    radar and lidar BEV stems, and the four single-sensor branches, run back to back.
    """
    import json
    import time
    from pathlib import Path

    import onnxruntime as ort

    from .nets import BRANCH_INPUTS, FEATURES

    pack = Path(pack)
    m = json.loads((pack / "manifest.json").read_text())
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    sess = {}
    for s in m["stems"]:
        sess["stem_" + s["kind"]] = ort.InferenceSession(str(pack / s["file"]), so, providers=["CPUExecutionProvider"])
    for b in m["branches"]:
        sess[b["branch"]] = ort.InferenceSession(str(pack / b["file"]), so, providers=["CPUExecutionProvider"])
    for g in ("deep", "attention"):
        sess["gate_" + g] = ort.InferenceSession(str(pack / m["gates"][g]["file"]), so, providers=["CPUExecutionProvider"])
    feats = {k: sess["stem_" + FEATURES[k][0]].run(None, {"image": inputs[k]})[0] for k in FEATURES}
    calls = {f"stem_{FEATURES[k][0]}": (lambda k=k: sess["stem_" + FEATURES[k][0]].run(None, {"image": inputs[k]})) for k in FEATURES}
    calls.update({b: (lambda b=b: sess[b].run(None, {k: feats[k] for k in BRANCH_INPUTS[b]})) for b in BRANCH_INPUTS})
    calls.update({f"gate_{g}": (lambda g=g: sess["gate_" + g].run(None, feats)) for g in ("deep", "attention")})

    def late():
        for k in ("camera_left", "camera_right", "radar", "lidar_bev"):
            sess["stem_" + FEATURES[k][0]].run(None, {"image": inputs[k]})
        for b in ("radar", "camera_left", "camera_right", "lidar"):
            calls[b]()

    calls["late_fusion_pass"] = late
    out = {}
    for name, fn in calls.items():
        fn()
        ts = []
        for _ in range(runs):
            t = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t) * 1000)
        out[name] = round(float(np.median(ts)), 2)
    return out


def _main(argv=None) -> int:
    """``python -m ecofusion_models.evaluate --pack DIR [--record]``: ORT latencies of a pack."""
    import argparse
    import json
    import os
    from pathlib import Path

    ap = argparse.ArgumentParser(prog="python -m ecofusion_models.evaluate", description="ONNX Runtime latency of a model pack")
    ap.add_argument("--pack", type=Path, required=True)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--record", action="store_true", help="store the figures in manifest.json provenance.metrics.host_ort_latency_ms")
    args = ap.parse_args(argv)
    from . import manifest as mf
    from .parity import load_inputs

    lat = onnx_latency(args.pack, load_inputs(args.pack), args.runs, args.threads)
    lat["conditions"] = (
        f"python onnxruntime CPU, {args.threads} intra-op threads, spinning off, median of {args.runs}, "
        f"fixture frame, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(json.dumps(lat, indent=1))
    if args.record:
        m = mf.load(args.pack / "manifest.json")
        m["provenance"]["metrics"]["host_ort_latency_ms"] = lat
        mf.write(m, args.pack / "manifest.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
