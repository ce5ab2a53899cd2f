"""Training samples from RADIATE-layout sequences, and an on-disk cache of them.

One :class:`Sample` per radar frame: the radar frame, the camera and lidar
frames RADIATE's synchronisation picks for it (``radiate.Sequence.sync``, the
SDK's offsets), the lidar rasterised (:mod:`ecofusion_models.raster`), and the
ground truth in both branch frames:

- ``bev`` (radar pixels): the axis-aligned box enclosing each annotated
  rotated box's footprint (:func:`geometry.bev_aabb`), clipped to the
  1152 x 1152 image (boxes left with no area are dropped); ``difficult`` as
  the reader says (``radar_difficult``).
- ``camera_right`` (right-camera pixels): RADIATE's camera ground truth, the
  radar frame's annotations projected with the pseudo-3D box and class
  heights; the simulator's sensor truth only adds ``difficult``
  (:mod:`ecofusion_models.groundtruth`, the one definition every stage uses).

Labels are 1..8 (``geometry.CLASS_NAMES``). A sensor without frames in a
sequence gives a zero image and ``present[sensor] = False``.

The cache (:func:`build_cache`, :class:`CachedDataset`) stores per sequence
the inputs **already resized** by :func:`preprocess.resize_for_stem` — the
exact function the exported stems run in-graph — as ``.npy`` arrays read by
memory map, plus the targets as JSON. The arrays are float16 when every
resize factor is an integer (then bilinear values are multiples of 1/4 and
float16 holds them exactly; checked), float32 otherwise. A sequence's cache is
written to a temporary folder and renamed when complete, keyed by a
fingerprint of the preprocessing and raster parameters, so an interrupted or
stale build is redone and a finished one is reused.

>>> import tempfile, pathlib
>>> isinstance(fingerprint(), str) and len(fingerprint()) == 16
True
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np
import torch

from . import geometry, groundtruth, preprocess, raster

log = logging.getLogger(__name__)

#: Sensor names (the wire's ``Sensor`` names).
SENSORS: tuple[str, ...] = ("camera_left", "camera_right", "lidar", "radar")
#: Input images of a sample and the stem kind each goes through.
INPUTS: dict[str, str] = {
    "camera_left": "camera",
    "camera_right": "camera",
    "radar": "radar",
    "lidar_bev": "lidar_bev",
    "lidar_forward": "lidar_forward",
}
#: The branch frames ground truth is given in.
FRAMES: tuple[str, ...] = ("bev", "camera_right")
#: Cache layout and ground-truth definition version; part of the fingerprint.
CACHE_VERSION = 2


class DatasetError(RuntimeError):
    """A sequence or cache that cannot be read (the message names the path and what is wrong)."""


@dataclass
class Target:
    """Ground truth in one branch frame: boxes ``float32 [N, 4]`` (x1, y1, x2, y2 px), labels ``int64 [N]``, difficult ``bool [N]``."""

    boxes: np.ndarray
    labels: np.ndarray
    difficult: np.ndarray

    @staticmethod
    def build(boxes: Sequence, labels: Sequence, difficult: Sequence) -> "Target":
        """From lists (possibly empty)."""
        return Target(
            np.asarray(boxes, dtype=np.float32).reshape(-1, 4),
            np.asarray(labels, dtype=np.int64).reshape(-1),
            np.asarray(difficult, dtype=bool).reshape(-1),
        )

    def to_json(self) -> dict:
        """Plain lists."""
        return {"boxes": self.boxes.tolist(), "labels": self.labels.tolist(), "difficult": self.difficult.tolist()}

    def tensors(self) -> dict[str, torch.Tensor]:
        """``{"boxes": float32 [N, 4], "labels": int64 [N], "difficult": bool [N]}`` (torchvision-style targets)."""
        return {
            "boxes": torch.from_numpy(self.boxes.copy()),
            "labels": torch.from_numpy(self.labels.copy()),
            "difficult": torch.from_numpy(self.difficult.copy()),
        }

    @staticmethod
    def from_json(d: dict) -> "Target":
        """Inverse of :meth:`to_json`."""
        return Target.build(d["boxes"], d["labels"], d["difficult"])


@dataclass
class Sample:
    """One radar frame with its synchronised sensor frames and ground truth."""

    sequence: str
    scene: str
    radar_index: int
    #: uint8 images: camera_left/right (376, 672, 3), radar (1152, 1152, 1), lidar_bev (1152, 1152, 1), lidar_forward (376, 672, 1).
    images: dict[str, np.ndarray]
    #: Branch frame (``bev``, ``camera_right``) -> ground truth.
    targets: dict[str, Target]
    #: Sensor -> whether the sequence had a frame for it.
    present: dict[str, bool] = field(default_factory=dict)
    #: Sensor -> RADIATE frame index used (absent where not present).
    frame_index: dict[str, int] = field(default_factory=dict)

    def __getattr__(self, name: str) -> np.ndarray:
        images = self.__dict__.get("images", {})
        if name in images:
            return images[name]
        raise AttributeError(name)


# ---------------------------------------------------------------------------
# Reader adapter: the only place that knows the reader's API
# ---------------------------------------------------------------------------


def _get(obj: Any, *names: str, default: Any = ...) -> Any:
    """The first of ``names`` that ``obj`` has as attribute or key."""
    for n in names:
        if isinstance(obj, dict):
            if n in obj:
                return obj[n]
        elif hasattr(obj, n):
            return getattr(obj, n)
    if default is not ...:
        return default
    raise DatasetError(f"reader object {type(obj).__name__} has none of {names}")


def _label(obj: Any) -> int:
    """Label 1..8 of a reader object whose class is a label, a class name or an enum of either."""
    c = _get(obj, "label", "class_name", "class_", "cls")
    c = getattr(c, "value", c)
    lab = int(c) if isinstance(c, (int, np.integer)) else geometry.class_label(str(c))
    if not 1 <= lab <= 8:
        raise DatasetError(f"class label {lab} outside 1..8")
    return lab


def open_sequence(path: Path):
    """Opens a sequence with the project's reader (``ecofusion_models.radiate``)."""
    from . import radiate  # the simulator engineer's reader

    try:
        return radiate.Sequence(Path(path))
    except Exception as e:  # the reader's own typed errors name the file
        raise DatasetError(f"{path}: cannot open sequence: {e}") from e


def _meta(seq) -> tuple[str, str, str]:
    meta = _get(seq, "meta", default=seq)
    name = str(_get(meta, "name"))
    scene = _get(meta, "scene", "kind", "type")
    scene = str(getattr(scene, "value", scene))
    if scene.startswith("SceneKind."):
        scene = scene.split(".", 1)[1].lower()
    return name, scene, str(_get(meta, "set", default=""))


def _radar_frames(seq) -> list:
    return list(seq.frames("radar"))


def _synced(seq, radar_index: int) -> dict[str, Any]:
    s = seq.sync(radar_index)
    get = s.get if hasattr(s, "get") else (lambda k: getattr(s, k, None))
    return {sensor: get(sensor) for sensor in SENSORS}


def _load(seq, frame) -> np.ndarray:
    return np.asarray(seq.load(frame))


# ---------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------


def bev_target(objects: Iterable) -> Target:
    """BEV annotations (rotated, radar px) -> axis-aligned enclosing boxes clipped to the radar image."""
    size = float(geometry.RADAR_SIZE_PX)
    boxes, labels, diff = [], [], []
    for o in objects:
        pos = [float(v) for v in _get(o, "position")]
        rot = float(_get(o, "rotation_deg", "rotation"))
        x1, y1, x2, y2 = geometry.bev_aabb(pos, rot)
        x1, y1, x2, y2 = (min(max(v, 0.0), size) for v in (x1, y1, x2, y2))
        if x2 - x1 <= 0.0 or y2 - y1 <= 0.0:
            continue
        boxes.append([x1, y1, x2, y2])
        labels.append(_label(o))
        diff.append(bool(_get(o, "difficult", default=False)))
    return Target.build(boxes, labels, diff)


def camera_target(seq, radar_index: int) -> Target:
    """The right-camera ground truth of radar frame ``radar_index`` (:func:`groundtruth.sequence_camera_truth`)."""
    boxes, _, _ = groundtruth.sequence_camera_truth(seq, radar_index)
    return Target.build([b["bbox"] for b in boxes], [b["label"] for b in boxes], [b["difficult"] for b in boxes])


def load_sample(seq, radar_index: int, raster_params: raster.LidarRaster = raster.DEFAULT) -> Sample:
    """The sample of radar frame ``radar_index`` (RADIATE's 1-based index) of an open sequence."""
    name, scene, _ = _meta(seq)
    synced = _synced(seq, radar_index)
    if synced["radar"] is None:
        raise DatasetError(f"{name}: no radar frame {radar_index}")
    images: dict[str, np.ndarray] = {}
    present: dict[str, bool] = {}
    frame_index: dict[str, int] = {}
    for sensor in SENSORS:
        f = synced[sensor]
        present[sensor] = f is not None
        if f is not None:
            frame_index[sensor] = int(_get(f, "index"))
    for cam in ("camera_left", "camera_right"):
        shape = preprocess.NATIVE_SHAPE["camera"]
        img = _load(seq, synced[cam]) if present[cam] else np.zeros(shape, np.uint8)
        images[cam] = _as_image(img, shape, f"{name} {cam} frame {frame_index.get(cam)}")
    r = _load(seq, synced["radar"])
    images["radar"] = _as_image(r, preprocess.NATIVE_SHAPE["radar"], f"{name} radar frame {radar_index}")
    if present["lidar"]:
        pts = _load(seq, synced["lidar"])
        images["lidar_bev"] = raster.lidar_bev(pts, raster_params)[:, :, None]
        images["lidar_forward"] = raster.lidar_forward(pts, raster_params)[:, :, None]
    else:
        images["lidar_bev"] = np.zeros(preprocess.NATIVE_SHAPE["lidar_bev"], np.uint8)
        images["lidar_forward"] = np.zeros(preprocess.NATIVE_SHAPE["lidar_forward"], np.uint8)
    objects = list(seq.radar_objects(radar_index))
    bev = bev_target(objects)
    cam_t = camera_target(seq, radar_index)
    return Sample(name, scene, radar_index, images, {"bev": bev, "camera_right": cam_t}, present, frame_index)


def _as_image(img: np.ndarray, shape: tuple[int, int, int], what: str) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.shape != shape or img.dtype != np.uint8:
        raise DatasetError(f"{what}: expected uint8 {list(shape)}, got {img.dtype} {list(img.shape)}")
    return img


def iter_samples(path: Path, raster_params: raster.LidarRaster = raster.DEFAULT) -> Iterator[Sample]:
    """Every radar frame of the sequence at ``path`` as a :class:`Sample`, in time order."""
    seq = open_sequence(path)
    for f in _radar_frames(seq):
        yield load_sample(seq, int(_get(f, "index")), raster_params)


# ---------------------------------------------------------------------------
# Cache
# ---------------------------------------------------------------------------


def _lossless_f16(kind: str) -> bool:
    h, w, _ = preprocess.NATIVE_SHAPE[kind]
    if preprocess.STEM_CROP[kind] is not None:
        h, w = preprocess.STEM_CROP[kind][2:]
    sh, sw = preprocess.STEM_SIZE[kind]
    return h % sh == 0 and w % sw == 0


def cache_dtype(kind: str) -> np.dtype:
    """float16 where the stem's resize factors are integers (exact), else float32."""
    return np.dtype(np.float16) if _lossless_f16(kind) else np.dtype(np.float32)


def fingerprint(raster_params: raster.LidarRaster = raster.DEFAULT) -> str:
    """Hash of everything that changes cached arrays: stem sizes, raster parameters, cache version."""
    d = {
        "version": CACHE_VERSION,
        "stem_size": preprocess.STEM_SIZE,
        "stem_crop": preprocess.STEM_CROP,
        "sparse": sorted(preprocess.SPARSE_KINDS),
        "raster": raster_params.to_json(),
    }
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _stem_array(kind: str, img: np.ndarray) -> np.ndarray:
    x = preprocess.resize_for_stem(kind, torch.from_numpy(np.require(img, requirements=["C", "W"]))[None])[0].numpy()
    out = x.astype(cache_dtype(kind))
    if out.dtype == np.float16 and not np.array_equal(out.astype(np.float32), x):
        raise DatasetError(f"{kind}: float16 cache would not be exact (stem size {preprocess.STEM_SIZE[kind]})")
    return out


def model_version_of(meta_path: Path) -> int | None:
    """``simulator_model_version`` of a sequence's or cache's ``meta.json``; None if absent or unreadable."""
    try:
        return json.loads(Path(meta_path).read_text()).get("simulator_model_version")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None


def cache_sequence(path: Path, cache_dir: Path, raster_params: raster.LidarRaster = raster.DEFAULT, force: bool = False) -> Path:
    """Caches one sequence into ``cache_dir/<folder name>/`` (skips a complete cache with the same fingerprint)."""
    seq = open_sequence(path)
    name, scene, set_ = _meta(seq)
    # Named after the sequence folder (RADIATE names folders after the sequence).
    out = Path(cache_dir) / Path(path).name
    fp = fingerprint(raster_params)
    # the simulator's world model (None for recorded RADIATE data): a cache of another is stale
    sim_version = model_version_of(Path(path) / "meta.json")
    meta_path = out / "meta.json"
    if meta_path.exists() and not force:
        try:
            cached = json.loads(meta_path.read_text())
            if cached.get("fingerprint") == fp and cached.get("simulator_model_version") == sim_version:
                log.info("cache %s: up to date", name)
                return out
        except json.JSONDecodeError:
            pass
    radar_frames = [int(_get(f, "index")) for f in _radar_frames(seq)]
    n = len(radar_frames)
    tmp = Path(cache_dir) / f".{out.name}.tmp{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    arrays = {
        key: np.lib.format.open_memmap(
            tmp / f"{key}.npy", mode="w+", dtype=cache_dtype(kind), shape=(n, preprocess.NATIVE_SHAPE[kind][2], *preprocess.STEM_SIZE[kind])
        )
        for key, kind in INPUTS.items()
    }
    records = []
    t0 = time.monotonic()
    for i, ri in enumerate(radar_frames):
        s = load_sample(seq, ri, raster_params)
        for key, kind in INPUTS.items():
            arrays[key][i] = _stem_array(kind, s.images[key])
        records.append(
            {
                "radar_index": ri,
                "frame_index": s.frame_index,
                "present": s.present,
                "targets": {k: t.to_json() for k, t in s.targets.items()},
            }
        )
        if (i + 1) % 20 == 0 or i + 1 == n:
            el = time.monotonic() - t0
            log.info("cache %s: %d/%d frames, %.2f s/frame, ETA %.0f s", name, i + 1, n, el / (i + 1), el / (i + 1) * (n - i - 1))
    for a in arrays.values():
        a.flush()
    del arrays
    (tmp / "samples.json").write_text(json.dumps(records))
    (tmp / "meta.json").write_text(
        json.dumps(
            {
                "name": name,
                "scene": scene,
                "set": set_,
                "source": str(path),
                "fingerprint": fp,
                "simulator_model_version": sim_version,
                "count": n,
                "stem_size": preprocess.STEM_SIZE,
                "raster": raster_params.to_json(),
            },
            indent=1,
        )
    )
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return out


def build_cache(
    sequence_dirs: Iterable[Path],
    cache_dir: Path,
    raster_params: raster.LidarRaster = raster.DEFAULT,
    force: bool = False,
    workers: int = 1,
) -> list[Path]:
    """Caches every sequence (see :func:`cache_sequence`); returns the per-sequence cache folders.

    ``workers`` > 1 caches that many sequences at once on threads (decoding,
    rasterising and resizing release the GIL for most of their time; worker
    processes would pay a fresh torch import each).
    """
    dirs = [Path(p) for p in sequence_dirs]
    if workers <= 1 or len(dirs) <= 1:
        return [cache_sequence(p, Path(cache_dir), raster_params, force) for p in dirs]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(lambda p: cache_sequence(p, Path(cache_dir), raster_params, force), dirs))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ecofusion_models.dataset CACHE_DIR SEQUENCE_DIR...``: builds (or refreshes) the cache."""
    import argparse

    ap = argparse.ArgumentParser(description="Build the preprocessed training cache of RADIATE-layout sequences.")
    ap.add_argument("cache_dir", type=Path)
    ap.add_argument("sequences", type=Path, nargs="+")
    ap.add_argument("--force", action="store_true", help="rebuild even if up to date")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    for d in build_cache(args.sequences, args.cache_dir, force=args.force, workers=args.workers):
        print(d)
    return 0


@dataclass
class CachedItem:
    """One cached sample: resized float inputs (NCHW without N, 0..255 scale) and targets."""

    sequence: str
    scene: str
    radar_index: int
    #: Input name (``INPUTS``) -> float32 tensor ``[C, h, w]`` as :func:`preprocess.resize_for_stem` gives it.
    inputs: dict[str, torch.Tensor]
    targets: dict[str, Target]
    present: dict[str, bool]


class CachedDataset(torch.utils.data.Dataset):
    """All samples of the cached sequences under ``cache_dir`` (or the named ones), memory-mapped.

    Items are :class:`CachedItem`; feed ``inputs`` to ``preprocess.StemPreprocess(kind, from_resized=True)``.
    """

    def __init__(self, cache_dir: Path, sequences: Sequence[str] | None = None, scenes: Sequence[str] | None = None):
        cache_dir = Path(cache_dir)
        names = sorted(sequences) if sequences is not None else sorted(p.name for p in cache_dir.iterdir() if (p / "meta.json").exists())
        fp = fingerprint()
        self.sequences: list[dict] = []
        self.index: list[tuple[int, int]] = []
        for name in names:
            d = cache_dir / name
            try:
                meta = json.loads((d / "meta.json").read_text())
                records = json.loads((d / "samples.json").read_text())
            except FileNotFoundError as e:
                raise DatasetError(f"{d}: not a complete cache ({e.filename} missing)") from None
            if meta.get("fingerprint") != fp:
                raise DatasetError(f"{d}: cache built with other preprocessing (fingerprint {meta.get('fingerprint')}, now {fp}); rebuild it")
            if scenes is not None and meta["scene"] not in scenes:
                continue
            arrays = {k: np.load(d / f"{k}.npy", mmap_mode="r") for k in INPUTS}
            for k, a in arrays.items():
                if a.shape[0] != len(records):
                    raise DatasetError(f"{d / (k + '.npy')}: {a.shape[0]} frames, samples.json has {len(records)}")
            si = len(self.sequences)
            self.sequences.append({"meta": meta, "records": records, "arrays": arrays})
            self.index.extend((si, i) for i in range(len(records)))

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> CachedItem:
        si, k = self.index[i]
        s = self.sequences[si]
        rec = s["records"][k]
        inputs = {key: torch.from_numpy(np.asarray(a[k], dtype=np.float32)) for key, a in s["arrays"].items()}
        return CachedItem(
            sequence=s["meta"]["name"],
            scene=s["meta"]["scene"],
            radar_index=rec["radar_index"],
            inputs=inputs,
            targets={f: Target.from_json(t) for f, t in rec["targets"].items()},
            present=rec["present"],
        )

    def scene_of(self, i: int) -> str:
        """Scene kind of item ``i`` without loading it."""
        return self.sequences[self.index[i][0]]["meta"]["scene"]


def collate(items: list[CachedItem]) -> dict:
    """Batches :class:`CachedItem`s: inputs stacked ``[B, C, h, w]``, targets as lists (for a ``DataLoader``)."""
    return {
        "inputs": {k: torch.stack([it.inputs[k] for it in items]) for k in INPUTS},
        "targets": [it.targets for it in items],
        "present": [it.present for it in items],
        "scene": [it.scene for it in items],
        "sequence": [it.sequence for it in items],
        "radar_index": [it.radar_index for it in items],
    }


if __name__ == "__main__":
    raise SystemExit(main())
