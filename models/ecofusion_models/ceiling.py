"""What a perfect detector scores under the project's evaluation: the ceiling of every bar.

Two perfect detectors, each scored with :func:`ecofusion_models.evaluate.voc_map` against the
right-camera ground truth every stage uses (:mod:`ecofusion_models.groundtruth`):

- **perfect BEV**: the radar frame's annotations themselves, taken as BEV detections
  (axis-aligned box, right class, score 1) and projected as the service projects a BEV
  branch (:func:`ecofusion_models.fusion.branch_to_camera`);
- **perfect camera**: the simulator's boxes of the synchronised right-camera frame (every
  object it renders, with its class, score 1). These are the pseudo-3D projections of each
  object's annotation at the camera's capture instant, the ground truth's own boxes, so
  this ceiling measures only the radar-to-camera synchronisation.
- **perfect camera pixels** (world model 4 on): the same objects boxed by the pixels where
  each is front-most in the rendered image, score 1, or 0.5 for an object the camera's
  truth marks difficult: what a camera detector that boxes exactly what the camera shows,
  and is surest of what it sees well, would output. This is the camera's real ceiling; an object whose drawn
  shape does not fill its annotated box lowers it (before world model 4, a group of
  pedestrians' pixels overlapped its annotated box at a median IoU under 0.5). None where
  the sequence's sensor truth has no pixel boxes.

Simulated sequences only (real RADIATE has no rendered boxes).

A ceiling well under 1 would mean the evaluation, not the detector, caps a branch (as the
camera-frame ground truth once capped the BEV branches: ``docs/ground-truth.md``).
Weather does not lower these ceilings: the rendered boxes are geometric, so an object fog
hides from the camera is still in them.

``python -m ecofusion_models.ceiling --data target/data/full [--max-frames N]`` prints both
ceilings per scene kind on the test split as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import dataset as ds
from . import fusion, geometry, radiate
from .evaluate import voc_map

__all__ = ["perfect_bev", "perfect_camera", "perfect_camera_pixels", "ceilings", "main"]

Dets = tuple[np.ndarray, np.ndarray, np.ndarray]


def perfect_bev(seq: radiate.Sequence, radar_index: int) -> Dets:
    """The radar frame's annotations as a BEV branch's output, in right-camera pixels."""
    objs = seq.annotated_objects(radar_index)
    boxes = [list(geometry.bev_aabb(o["position"], o["rotation"])) for o in objs]
    labels = [geometry.CLASS_NAMES.index(o["class_name"]) + 1 for o in objs]
    d = fusion.branch_to_camera("bev", fusion.Detections(np.array(boxes, np.float64).reshape(-1, 4), np.ones(len(boxes)), np.array(labels, np.int64)))
    return d.boxes, d.scores, d.labels


def perfect_camera(seq: radiate.Sequence, radar_index: int) -> Dets | None:
    """The simulator's boxes of the right-camera frame synchronised to ``radar_index``; None without them."""
    right = seq.sync(radar_index).get("camera_right")
    rendered = None if right is None else seq.camera_boxes("camera_right", right.index)
    if rendered is None:
        return None
    boxes = np.array([b.bbox for b in rendered], np.float64).reshape(-1, 4)
    return boxes, np.ones(len(rendered)), np.array([b.label for b in rendered], np.int64)


def perfect_camera_pixels(seq: radiate.Sequence, radar_index: int) -> Dets | None:
    """The rendered objects of the synchronised right-camera frame boxed by their visible pixels.

    None without pixel boxes (real RADIATE, or sensor truth older than world model 4).
    """
    right = seq.sync(radar_index).get("camera_right")
    rendered = None if right is None else seq.camera_boxes("camera_right", right.index)
    if rendered is None or any(b.visible_bbox is None for b in rendered):
        return None
    boxes = np.array([b.visible_bbox for b in rendered], np.float64).reshape(-1, 4)
    # Sure of what it sees well, unsure of the rest: a sliver of a far or hidden object
    # (difficult, so its box is not counted) ranks after every counted one.
    scores = np.array([0.5 if b.difficult else 1.0 for b in rendered])
    return boxes, scores, np.array([b.label for b in rendered], np.int64)


def ceilings(seq_dirs: list[Path], max_frames: int = 0) -> dict:
    """Per scene kind (and ``all``): ``{"perfect_bev", "perfect_camera", "perfect_camera_pixels",
    "perfect_camera_pixels_ap", "frames", "counted_boxes"}``; the two pixel entries are None
    unless every frame has pixel boxes, and the ``_ap`` one holds the AP per class name."""
    empty = (np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64))
    per: dict[str, dict[str, list]] = {}
    for d in seq_dirs:
        seq = radiate.Sequence(d)
        acc = per.setdefault(seq.meta.scene, {"bev": [], "cam": [], "pix": [], "gt": []})
        frames = seq.frames("radar")
        for f in frames[:max_frames] if max_frames else frames:
            t = ds.camera_target(seq, f.index)
            acc["gt"].append((t.boxes, t.labels, t.difficult))
            acc["bev"].append(perfect_bev(seq, f.index))
            cam = perfect_camera(seq, f.index)
            acc["cam"].append(cam if cam is not None else empty)
            acc["pix"].append(perfect_camera_pixels(seq, f.index))
    per["all"] = {k: [x for a in per.values() for x in a[k]] for k in ("bev", "cam", "pix", "gt")}
    out = {}
    for scene, a in per.items():
        bev = voc_map(a["bev"], a["gt"])
        pix = None if any(p is None for p in a["pix"]) else voc_map(a["pix"], a["gt"])
        out[scene] = {
            "perfect_bev": bev["map"],
            "perfect_camera": voc_map(a["cam"], a["gt"])["map"],
            "perfect_camera_pixels": None if pix is None else pix["map"],
            "perfect_camera_pixels_ap": None
            if pix is None
            else {geometry.CLASS_NAMES[c - 1]: ap for c, ap in pix["ap"].items() if pix["n_gt"].get(c, 0) > 0},
            "frames": len(a["gt"]),
            "counted_boxes": int(sum(bev["n_gt"].values())),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    """CLI entry point (see the module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m ecofusion_models.ceiling", description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="RADIATE-layout folder of simulated sequences")
    ap.add_argument("--split", default="test", help="meta.json set to score (default test)")
    ap.add_argument("--max-frames", type=int, default=0, help="only the first N radar frames of each sequence (0: all)")
    args = ap.parse_args(argv)
    dirs = [d for d in sorted(args.data.iterdir()) if (d / "meta.json").is_file() and json.loads((d / "meta.json").read_text()).get("set") == args.split]
    if not dirs:
        print(f"ceiling: no sequence of set {args.split!r} in {args.data}", file=sys.stderr)
        return 2
    print(json.dumps({"data": str(args.data), "split": args.split, "sequences": len(dirs), "ceilings": ceilings(dirs, args.max_frames)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
