"""Average precision per distance band: how far out each branch still finds objects.

A branch's mAP mixes near and far objects; the lidar branch in particular has 100 to 550
returns on a car within 20 m and ten or fewer beyond 40 m, so its quality depends on
range. Here each right-camera ground-truth box gets the range of the annotated object it
projects from (metres from the radar, the centre of its BEV box), and a band's AP is VOC
AP with every box outside the band made *difficult*: a detection of such a box counts as
neither a hit nor a false alarm, a detection of nothing counts against every band.
Camera-only boxes (no annotation, so no range) are difficult already.

``python -m ecofusion_models.bands --pack models/pack --data target/data/full`` prints
the pack's per-branch mAP per band on the test sequences as JSON (ONNX Runtime on the
pack's own files, as :mod:`ecofusion_models.rescore`).

>>> import numpy as np
>>> gt = [(np.array([[0., 0., 10., 10.], [20., 0., 30., 10.]]), np.array([1, 1]), np.array([False, False]))]
>>> ranges = [np.array([10.0, 30.0])]
>>> det = [(np.array([[0., 0., 10., 10.]]), np.array([0.9]), np.array([1]))]
>>> {k: round(v, 2) for k, v in band_maps(det, gt, ranges, ((0, 20), (20, 40))).items()}
{'0-20': 1.0, '20-40': 0.0}
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from . import dataset as ds
from . import geometry, groundtruth, radiate
from .evaluate import voc_map

log = logging.getLogger(__name__)

#: Distance bands, metres from the radar.
BANDS: tuple[tuple[float, float], ...] = ((0.0, 20.0), (20.0, 40.0), (40.0, 70.0))

GT = tuple[np.ndarray, np.ndarray, np.ndarray]


def band_name(band: tuple[float, float]) -> str:
    """``"0-20"`` for ``(0, 20)``."""
    return f"{band[0]:g}-{band[1]:g}"


def band_maps(dets: Sequence, gts: Sequence[GT], ranges: Sequence[np.ndarray], bands=BANDS) -> dict[str, float]:
    """mAP per band: ``gts[i]``'s boxes at ``ranges[i]`` metres (NaN: no range, left difficult)."""
    out = {}
    for lo, hi in bands:
        banded = []
        for (boxes, labels, difficult), r in zip(gts, ranges):
            inside = (r >= lo) & (r < hi)
            banded.append((boxes, labels, np.asarray(difficult, bool) | ~inside))
        out[band_name((lo, hi))] = float(voc_map(list(dets), banded)["map"])
    return out


def camera_box_ranges(seq: radiate.Sequence, radar_index: int) -> np.ndarray:
    """Range (m) of each right-camera ground-truth box of a radar frame, in
    :func:`groundtruth.sequence_camera_truth`'s order; NaN for camera-only boxes."""
    boxes, _, _ = groundtruth.sequence_camera_truth(seq, radar_index)
    centre = {}
    for a in seq.annotated_objects(radar_index):
        x, y, w, h = (float(v) for v in a["position"])
        c = geometry.LIDAR_BEV_CELL_M
        half = geometry.RADAR_SIZE_PX / 2
        centre[int(a["id"])] = float(np.hypot((x + w / 2 - half) * c, (half - (y + h / 2)) * c))
    return np.array([centre.get(int(b["id"]), np.nan) for b in boxes], dtype=np.float64)


def pack_bands(pack: Path, data: Path, split: str = "test", max_frames: int = 0, threads: int | None = None) -> dict:
    """Every branch's mAP per band on ``split`` of ``data``, and the ground-truth boxes per band."""
    from .rescore import PackRunner, test_sequences

    runner = PackRunner(pack, threads)
    dets: dict[str, list] = {}
    gts, ranges = [], []
    for d in test_sequences(data, split):
        seq = radiate.Sequence(d)
        frames = list(seq.frames("radar"))[: max_frames or None]
        for f in frames:
            s = ds.load_sample(seq, f.index)
            cam = s.targets["camera_right"]
            r = camera_box_ranges(seq, f.index)
            if len(r) != len(cam.labels):
                raise ValueError(f"{d.name} frame {f.index}: {len(r)} ranges for {len(cam.labels)} boxes")
            gts.append((cam.boxes.astype(np.float64).reshape(-1, 4), cam.labels.astype(np.int64), cam.difficult.astype(bool)))
            ranges.append(r)
            per_branch, _ = runner.run(s.images)
            for b, det in per_branch.items():
                dets.setdefault(b, []).append((det.boxes, det.scores, det.labels))
        log.info("bands: %s (%d frames)", d.name, len(frames))
    counted = {
        band_name(b): int(sum(((r >= b[0]) & (r < b[1]) & ~g[2]).sum() for r, g in zip(ranges, gts))) for b in BANDS
    }
    return {
        "pack": str(pack),
        "frames": len(gts),
        "gt_boxes_per_band": counted,
        "map_per_band": {b: band_maps(v, gts, ranges) for b, v in dets.items()},
    }


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    ap = argparse.ArgumentParser(prog="python -m ecofusion_models.bands", description=__doc__.split("\n")[0])
    ap.add_argument("--pack", type=Path, required=True)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--max-frames", type=int, default=0, help="only the first N radar frames of each sequence (0: all)")
    ap.add_argument("--threads", type=int)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    print(json.dumps(pack_bands(args.pack, args.data, args.split, args.max_frames, args.threads), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
