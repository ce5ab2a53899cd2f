"""The right-camera ground truth every stage scores against, as RADIATE defines it.

RADIATE's camera annotations are its radar annotations projected into the
camera with the SDK's pseudo-3D box and class heights, which is what the paper
evaluated on. One radar frame ``n`` and the right-camera frame ``c`` that
RADIATE's synchronisation pairs with it give (``docs/ground-truth.md``):

- every object annotated in radar frame ``n`` whose projection lands in the
  image is a box of its class (:func:`geometry.bev_box_to_camera`, class
  heights car 1.5 m, van 2, truck 2.5, bus 3, pedestrian and group 1.8,
  motorbike and bicycle 1.5);
- it is ``difficult`` if it is under :data:`CAMERA_DIFFICULT_HEIGHT_PX` tall or,
  where the simulator's sensor truth exists, its unoccluded share in camera
  frame ``c`` is below :data:`DIFFICULT_VISIBLE_FRACTION` (not listed at all:
  no visible pixel, so difficult too);
- with sensor truth, every object camera frame ``c`` sees that the annotations
  do not hold (a nearer vehicle's radar shadow, beyond the radar's range) is
  added as a ``difficult`` box, so detecting it is no false positive;
- an object hidden only by the weather keeps its counted box (the sensor
  truth's visible fraction is geometric occlusion), so missing it in fog or
  at night is that sensor's loss.

The Rust reader implements the same rules
(``radiate/src/ground_truth.rs``); both pass the shared vectors in
``models/testvectors/camera_truth.json``.

>>> car = {"id": 1, "class_name": "car", "position": [570.0, 430.0, 11.0, 25.0], "rotation": 0.0}
>>> [b["difficult"] for b in camera_ground_truth([car], None)]
[False]
>>> seen = {"id": 1, "class_name": "car", "bbox": [300.0, 180.0, 360.0, 230.0], "visible_fraction": 0.2}
>>> [b["difficult"] for b in camera_ground_truth([car], [seen])]
[True]
"""

from __future__ import annotations

from typing import Any, Iterable, Optional, Sequence

import numpy as np

from . import geometry
from .radiate import CAMERA_DIFFICULT_HEIGHT_PX, DIFFICULT_VISIBLE_FRACTION

__all__ = [
    "CAMERA_DIFFICULT_HEIGHT_PX",
    "DIFFICULT_VISIBLE_FRACTION",
    "SOURCE_ANNOTATIONS",
    "SOURCE_WITH_SENSOR_TRUTH",
    "class_height_m",
    "camera_ground_truth",
    "sequence_camera_truth",
]

#: Ground truth from the annotations alone (real RADIATE).
SOURCE_ANNOTATIONS = "annotations"
#: Ground truth from the annotations, difficult also from the simulator's sensor truth.
SOURCE_WITH_SENSOR_TRUTH = "annotations+sensor_truth"


def _get(o: Any, *names: str, default: Any = None) -> Any:
    for n in names:
        if isinstance(o, dict) and n in o:
            return o[n]
        if hasattr(o, n):
            return getattr(o, n)
    return default


def class_height_m(label: int) -> float:
    """The class height in metres at float32 precision, as the Rust side and the simulator use it."""
    return float(np.float32(geometry.CLASS_HEIGHT_M[label]))


def camera_ground_truth(annotated: Iterable[Any], camera_truth: Optional[Sequence[Any]]) -> list[dict]:
    """Right-camera ground truth of one radar frame.

    ``annotated``: the radar frame's annotated objects (``id``, ``class_name``,
    ``position`` ``[x, y, w, h]`` radar px, ``rotation`` degrees; dicts or
    objects). ``camera_truth``: the synchronised right-camera frame's sensor
    truth objects (``id``, ``class_name``, ``bbox``, ``visible_fraction``), or
    ``None`` for real RADIATE. Returns dicts ``{"id", "label", "bbox",
    "difficult"}``, annotated objects first, then the camera-only ones.
    """
    annotated = list(annotated)
    seen = {int(_get(o, "id")): o for o in camera_truth} if camera_truth is not None else None
    out: list[dict] = []
    for a in annotated:
        label = geometry.CLASS_NAMES.index(str(_get(a, "class_name"))) + 1
        pos = [float(v) for v in _get(a, "position")]
        rot = float(_get(a, "rotation", "rotation_deg"))
        b = geometry.bev_box_to_camera(pos, rot, class_height_m(label), geometry.Camera.RIGHT)
        if b is None:
            continue
        bbox = [float(np.float32(v)) for v in b]
        difficult = bool(np.float32(bbox[3]) - np.float32(bbox[1]) < np.float32(CAMERA_DIFFICULT_HEIGHT_PX))
        if seen is not None:
            o = seen.get(int(_get(a, "id")))
            if o is None or np.float32(_get(o, "visible_fraction")) < np.float32(DIFFICULT_VISIBLE_FRACTION):
                difficult = True
        out.append({"id": int(_get(a, "id")), "label": label, "bbox": bbox, "difficult": difficult})
    if camera_truth is not None:
        ids = {int(_get(a, "id")) for a in annotated}
        for o in camera_truth:
            bbox = _get(o, "bbox")
            if int(_get(o, "id")) in ids or bbox is None:
                continue
            label = geometry.CLASS_NAMES.index(str(_get(o, "class_name"))) + 1
            out.append({"id": int(_get(o, "id")), "label": label, "bbox": [float(v) for v in bbox], "difficult": True})
    return out


def sequence_camera_truth(seq, radar_index: int) -> tuple[list[dict], str, Optional[int]]:
    """The ground truth of radar frame ``radar_index`` of an open :class:`radiate.Sequence`.

    Returns ``(boxes, source, camera_index)``: the boxes of
    :func:`camera_ground_truth` on the frame's annotations (at the file's
    precision) and, for simulated sequences, the sensor truth of the
    right-camera frame synchronised to it; which source that was; and that
    camera frame's index (``None`` without right-camera frames).
    """
    annotated = seq.annotated_objects(radar_index)
    right = seq.sync(radar_index).get("camera_right")
    camera_index = None if right is None else int(right.index)
    if seq.has_sensor_truth() and camera_index is not None:
        truth = seq.sensor_truth("camera_right", camera_index) or []
        return camera_ground_truth(annotated, truth), SOURCE_WITH_SENSOR_TRUTH, camera_index
    return camera_ground_truth(annotated, None), SOURCE_ANNOTATIONS, camera_index
