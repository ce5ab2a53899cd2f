"""VOC mAP by an established implementation, to check the Rust evaluator's.

The reference is the PyPI package ``mean-average-precision`` (2024.1.5.0,
``MeanAveragePrecision2d``: VOC "greedy" matching, difficult boxes ignored,
all-point AP when no recall thresholds are given). Its conventions differ
from ours (``eval/src/map.rs``, :func:`ecofusion_models.evaluate.voc_map`)
in three places, each bridged here without touching its algorithm:

* IoU with the +1-pixel convention: boxes go in as ``[x1, y1, x2 - 1, y2 - 1]``,
  which makes its widths, heights and intersections exactly the continuous ones;
* it counts difficult boxes as positives (VOC does not): each image's per-class
  positive count is reduced by its difficult boxes after ``add``;
* its mAP averages over all ``num_classes``: labels are remapped to the classes
  with non-difficult ground truth (VOC scores only those);
* its match table tiles the ground truth's ``difficult``/``crowd`` flags with
  ``np.repeat(...).reshape(n_preds, -1)``, which gives prediction row ``i`` the
  flag of ground truth ``i`` for every box (wrong as soon as an image has several
  predictions and mixed flags); :func:`_match_table` re-sets those two columns to
  each ground truth's own flag and leaves the IoUs and everything else as computed.

It matches at IoU strictly above the threshold where VOC takes at least; test
cases avoid IoU exactly 0.5.

CLI: ``python -m ecofusion_models.map_check CASE.json`` prints
``{"map": ..., "ap": {label: ...}}``; ``CASE.json`` is
``{"iou": 0.5, "images": [{"detections": {"boxes", "scores", "labels"},
"ground_truth": {"boxes", "labels", "difficult"}}]}``.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

REFERENCE = "mean-average-precision 2024.1.5.0 (MeanAveragePrecision2d, greedy VOC matching, all-point AP)"


def _match_table(original):
    import pandas as pd

    def fixed(preds, gt, img_id):
        t = original(preds, gt, img_id)
        if gt.shape[0] > 0:
            for k, col in ((5, "difficult"), (6, "crowd")):
                t[col] = pd.Series([gt[:, k].tolist() for _ in range(preds.shape[0])], index=t.index, dtype=object)
        return t

    fixed.patched = True
    return fixed


def reference_map(images: list[dict], iou: float = 0.5) -> dict:
    """mAP of ``images`` (the CLI's format) by ``mean_average_precision``."""
    import mean_average_precision.mean_average_precision_2d as m2d
    from mean_average_precision import MetricBuilder

    if not getattr(m2d.compute_match_table, "patched", False):
        m2d.compute_match_table = _match_table(m2d.compute_match_table)

    def arr(v, cols):
        return np.asarray(v, dtype=np.float64).reshape(-1, cols)

    labels = sorted(
        {
            int(l)
            for im in images
            for l, d in zip(im["ground_truth"]["labels"], im["ground_truth"].get("difficult") or [False] * len(im["ground_truth"]["labels"]))
            if not d
        }
    )
    if not labels:
        return {"map": None, "ap": {}}
    cid = {l: k for k, l in enumerate(labels)}
    metric = MetricBuilder.build_evaluation_metric("map_2d", async_mode=False, num_classes=len(labels))
    for im in images:
        d, g = im["detections"], im["ground_truth"]
        db, ds, dl = arr(d["boxes"], 4), np.asarray(d["scores"], dtype=np.float64), list(d["labels"])
        gb, gl = arr(g["boxes"], 4), list(g["labels"])
        gd = list(g.get("difficult") or [False] * len(gl))
        preds = [[b[0], b[1], b[2] - 1.0, b[3] - 1.0, cid[int(l)], s] for b, s, l in zip(db, ds, dl) if int(l) in cid]
        gts = [[b[0], b[1], b[2] - 1.0, b[3] - 1.0, cid[int(l)], float(bool(x)), 0.0] for b, l, x in zip(gb, gl, gd) if int(l) in cid]
        metric.add(np.asarray(preds, dtype=np.float64).reshape(-1, 6), np.asarray(gts, dtype=np.float64).reshape(-1, 7))
        # VOC: difficult boxes are not positives.
        for row in gts:
            if row[5]:
                metric.metric_fn.class_counter[-1, int(row[4])] -= 1
    out = metric.value(iou_thresholds=iou, mpolicy="greedy")
    ap = {labels[k]: float(out[iou][k]["ap"]) for k in range(len(labels))}
    return {"map": float(out["mAP"]), "ap": ap}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ecofusion_models.map_check", description=__doc__.splitlines()[0])
    ap.add_argument("case", help="JSON case file")
    a = ap.parse_args(argv)
    with open(a.case) as f:
        case = json.load(f)
    r = reference_map(case["images"], float(case.get("iou", 0.5)))
    json.dump({"reference": REFERENCE, **r}, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
