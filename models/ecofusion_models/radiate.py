"""Reader for sequences in the RADIATE layout (real RADIATE and the simulator's
output), with the same semantics as the Rust reader
(``radiate/src/``): numpy and pillow only.

Layout (docs/design.md §7): ``Navtech_Cartesian/%06d.png`` (1152x1152 Gray8),
``zed_left/`` and ``zed_right/`` (672x376 RGB8), ``velo_lidar/%06d.csv``
(``x,y,z,intensity,ring``, no header), one ``<folder>.txt`` timestamp file per
sensor (``Frame: 000001 Time: 1574859771.744660272``),
``annotations/annotations.json`` and ``meta.json``; the simulator adds
``annotations/sensor_truth.json``.

Semantics shared with Rust:

- A sensor's frames are those its timestamp file lists *and* whose file
  exists, sorted by (time, index); the right camera falls back to
  ``zed_left.txt`` when ``zed_right.txt`` is missing (as the SDK reads it).
- Timestamps are Unix nanoseconds; the fraction is a nanosecond count printed
  without zero padding, so it is left-padded to nine digits (``.5`` is 5 ns).
- Radar frame ``n`` is annotation entry ``n - 1``; longer annotation lists are
  fine, shorter ones mean the object is absent.
- ``sync(n)``: per sensor, the existing frame nearest ``t - offset`` (camera
  and lidar 0.25 s, radar 0; ties to the earlier frame).
- ``difficult``: the rules of ``radiate/src/truth.rs`` (constants below).
- Errors are :class:`ReadError` naming the file and, where the format has
  lines, the line.

>>> from pathlib import Path
>>> seq = Sequence(Path(__file__).resolve().parents[2] / "radiate/testdata/fog_6_0")
>>> [f.index for f in seq.frames("radar")]
[1, 3]
>>> seq.sync(1).get("lidar").index
2
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np
from PIL import Image

__all__ = [
    "ReadError",
    "Meta",
    "FrameRef",
    "RadarObject",
    "CameraBox",
    "BevBox",
    "Track",
    "SyncedFrames",
    "Sequence",
    "parse_time_ns",
    "format_time_ns",
    "parse_timestamps",
    "parse_lidar_csv",
    "SENSORS",
    "FOLDERS",
    "SCENE_KINDS",
    "CLASS_NAMES",
]

#: Sensors in wire-code order (``ecofusion_types::Sensor``).
SENSORS = ("camera_left", "camera_right", "lidar", "radar")
#: RADIATE folder of each sensor.
FOLDERS = {"camera_left": "zed_left", "camera_right": "zed_right", "lidar": "velo_lidar", "radar": "Navtech_Cartesian"}
#: Scene kinds in wire-code order.
SCENE_KINDS = ("city", "fog", "junction", "motorway", "night", "rain", "rural", "snow")
#: Class names, label = position + 1.
CLASS_NAMES = ("car", "van", "truck", "bus", "motorbike", "bicycle", "pedestrian", "group_of_pedestrians")
#: SDK sync offsets in nanoseconds: the frame used for radar time t is the one nearest t - offset.
SYNC_OFFSET_NS = {"camera_left": 250_000_000, "camera_right": 250_000_000, "lidar": 250_000_000, "radar": 0}

#: Path of the simulator's per-sensor truth inside a sequence.
SENSOR_TRUTH_FILE = "annotations/sensor_truth.json"
SENSOR_TRUTH_FORMAT = "ecofusion-sensor-truth"
SENSOR_TRUTH_VERSION = 1
#: Below this visible fraction an object is difficult (mostly occluded).
DIFFICULT_VISIBLE_FRACTION = 0.5
#: Below this visible fraction an object is not visible to the sensor (omitted).
NOT_VISIBLE_FRACTION = 0.05
#: Camera boxes lower than this (pixels at 672x376) are difficult.
CAMERA_DIFFICULT_HEIGHT_PX = 10.0
#: Radar footprints below this many square radar pixels are difficult.
RADAR_DIFFICULT_AREA_PX2 = 24.0
#: Lidar objects with fewer points than this are difficult.
LIDAR_DIFFICULT_POINTS = 10


class ReadError(Exception):
    """A sequence or frame that cannot be read; names the file (and line)."""

    def __init__(self, path: Path | str, msg: str, line: Optional[int] = None, column: Optional[int] = None):
        self.path = Path(path)
        self.line = line
        self.column = column
        self.msg = msg
        where = str(self.path)
        if line is not None:
            where += f":{line}"
            if column is not None:
                where += f":{column}"
        super().__init__(f"{where}: {msg}")


def camera_difficult(bbox, visible_fraction: float) -> bool:
    """The camera difficult rule (as Rust's ``camera_difficult``)."""
    return (bbox[3] - bbox[1]) < CAMERA_DIFFICULT_HEIGHT_PX or visible_fraction < DIFFICULT_VISIBLE_FRACTION


def radar_difficult(position, visible_fraction: float) -> bool:
    """The radar difficult rule (as Rust's ``radar_difficult``, in float32 like Rust)."""
    area = np.float32(position[2]) * np.float32(position[3])
    return bool(area < np.float32(RADAR_DIFFICULT_AREA_PX2)) or visible_fraction < DIFFICULT_VISIBLE_FRACTION


def lidar_difficult(points: int, visible_fraction: float) -> bool:
    """The lidar difficult rule."""
    return points < LIDAR_DIFFICULT_POINTS or visible_fraction < DIFFICULT_VISIBLE_FRACTION


# ---------------------------------------------------------------------------
# Timestamps
# ---------------------------------------------------------------------------


def parse_time_ns(s: str) -> Optional[int]:
    """``sec.frac`` to Unix nanoseconds, the fraction left-padded to nine digits.

    >>> parse_time_ns("1574859771.744660272")
    1574859771744660272
    >>> parse_time_ns("10.5")
    10000000005
    >>> parse_time_ns("1.1234567890") is None
    True
    """
    sec, _, frac = s.partition(".")
    if not _:
        frac = "0"
    if not sec or not sec.isascii() or not sec.isdigit():
        return None
    if not frac or len(frac) > 9 or not frac.isascii() or not frac.isdigit():
        return None
    return int(sec) * 1_000_000_000 + int(frac)


def format_time_ns(t: int) -> str:
    """Unix nanoseconds as RADIATE writes them (nine fraction digits)."""
    return f"{t // 1_000_000_000}.{t % 1_000_000_000:09d}"


def parse_timestamps(path: Path, text: str) -> list[tuple[int, int]]:
    """Lines ``Frame: 000001 Time: <sec>.<frac>`` to ``[(index, time_ns)]``; blank lines skipped."""
    out = []
    for i, raw in enumerate(text.splitlines()):
        line = raw.strip()
        if not line:
            continue
        w = line.split()

        def bad(what: str) -> ReadError:
            return ReadError(path, f"{what} in `{line}` (expected `Frame: 000001 Time: 1574859771.744660272`)", i + 1)

        if len(w) < 1 or w[0] != "Frame:":
            raise bad("no `Frame:`")
        if len(w) < 2 or not (w[1].isascii() and w[1].isdigit()) or int(w[1]) > 0xFFFFFFFF:
            raise bad("bad frame number")
        if len(w) < 3 or w[2] != "Time:":
            raise bad("no `Time:`")
        t = parse_time_ns(w[3]) if len(w) >= 4 else None
        if t is None:
            raise bad("bad time")
        if len(w) > 4:
            raise bad("trailing text")
        out.append((int(w[1]), t))
    return out


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        raise ReadError(path, "missing (file)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ReadError(path, str(e)) from None


# ---------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------


def _parse_lidar_csv_fast(text: str) -> np.ndarray | None:
    """The common case in C speed: ASCII, one point per line, five fields each (``None``: take the slow path)."""
    t = text.strip()
    if not t or "\r" in t or "\n\n" in t or not t.isascii():
        return None
    b = np.frombuffer(t.encode("ascii"), np.uint8)
    ends = np.flatnonzero(b == 10)
    commas = np.cumsum(b == 44)
    per_line = np.diff(np.concatenate(([0], commas[ends], [commas[-1]])))
    if not np.all(per_line == 4):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            vals = np.fromstring(t.replace("\n", ","), dtype=np.float64, sep=",")
        except (ValueError, DeprecationWarning):
            return None
    if vals.size != 5 * len(per_line):
        return None
    return vals.reshape(-1, 5)


def parse_lidar_csv(path: Path, text: str) -> np.ndarray:
    """``x,y,z,intensity,ring`` lines (no header) to ``float32 [N, 5]``; errors name the line."""
    vals = _parse_lidar_csv_fast(text)
    if vals is not None:
        finite = np.all(np.isfinite(vals), axis=1)
        ring = vals[:, 4]
        if np.all(finite) and np.all((ring == np.floor(ring)) & (ring >= 0) & (ring <= 255)):
            return vals.astype(np.float32)
    rows = [(i + 1, ln.strip()) for i, ln in enumerate(text.splitlines()) if ln.strip()]
    for line_no, ln in rows:
        n = ln.count(",") + 1
        if n > 5:
            raise ReadError(path, f"more than 5 fields in `{ln}`", line_no)
        if n < 5:
            raise ReadError(path, f"{n} fields in `{ln}`, expected x,y,z,intensity,ring", line_no)
    if not rows:
        return np.zeros((0, 5), np.float32)
    try:
        vals = np.array(",".join(ln for _, ln in rows).split(","), dtype=np.float64).reshape(-1, 5)
        bad_row = None
    except ValueError:
        vals, bad_row = None, True
    if bad_row is None:
        finite = np.all(np.isfinite(vals), axis=1)
        ring = vals[:, 4]
        ring_ok = (ring == np.floor(ring)) & (ring >= 0) & (ring <= 255)
        if np.all(finite) and np.all(ring_ok):
            return vals.astype(np.float32)
    # Slow path: find and describe the first bad line.
    for line_no, ln in rows:
        fields = [f.strip() for f in ln.split(",")]
        for k, f in enumerate(fields):
            try:
                v = float(f)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise ReadError(path, f"field {k + 1} `{f}` is not a number", line_no)
        r = float(fields[4])
        if r != math.floor(r) or not 0 <= r <= 255:
            raise ReadError(path, f"ring `{fields[4]}` is not an integer 0..=255", line_no)
    raise ReadError(path, "unparseable lidar CSV")  # unreachable in practice


def _decode_png(path: Path, channels: int) -> np.ndarray:
    """PNG to ``uint8 [H, W]`` (channels 1) or ``[H, W, 3]``, converting as the Rust reader:
    gray to RGB by replication, RGB to gray by its first channel, alpha dropped, 16-bit cut to 8."""
    try:
        with Image.open(path) as im:
            im.load()
            mode = im.mode
            arr = np.asarray(im)
    except FileNotFoundError:
        raise ReadError(path, "missing (file)") from None
    except Exception as e:  # PIL raises several types for corrupt / truncated data
        raise ReadError(path, f"PNG: {e}") from None
    if mode == "P":
        with Image.open(path) as im:
            arr = np.asarray(im.convert("RGBA" if "transparency" in im.info else "RGB"))
    if arr.dtype != np.uint8:
        if arr.dtype in (np.uint16, np.int32, np.int16) or mode.startswith("I"):
            arr = (arr.astype(np.int64) >> 8).clip(0, 255).astype(np.uint8)
        elif arr.dtype == bool:
            arr = arr.astype(np.uint8) * 255
        else:
            raise ReadError(path, f"PNG: unsupported pixel type {arr.dtype}")
    if arr.ndim == 2:
        arr = arr[:, :, None]
    src = arr.shape[2]
    if src == channels:
        out = arr
    elif channels == 3 and src in (1, 2):
        out = np.repeat(arr[:, :, :1], 3, axis=2)
    elif channels == 1:
        out = arr[:, :, :1]
    elif channels == 3 and src == 4:
        out = arr[:, :, :3]
    else:
        raise ReadError(path, f"PNG: cannot convert {src} channels to {channels}")
    out = np.ascontiguousarray(out)
    return out[:, :, 0] if channels == 1 else out


# ---------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Meta:
    """``meta.json``: name, scene kind (one of :data:`SCENE_KINDS`) and RADIATE set ('' if absent)."""

    name: str
    scene: str
    set: str


@dataclass(frozen=True)
class FrameRef:
    """One frame of one sensor."""

    sensor: str
    index: int
    timestamp_ns: int
    path: Path


@dataclass(frozen=True)
class BevBox:
    """RADIATE box: ``position = [x, y, w, h]`` radar px, ``rotation`` degrees."""

    position: tuple[float, float, float, float]
    rotation: float


@dataclass(frozen=True)
class Track:
    """One annotated object: per radar frame (entry n - 1 for frame n), a box or None."""

    id: int
    class_name: str
    bboxes: tuple[Optional[BevBox], ...]


@dataclass(frozen=True)
class RadarObject:
    """One object in one radar frame."""

    id: int
    class_name: str
    position: tuple[float, float, float, float]
    rotation_deg: float
    difficult: bool

    @property
    def label(self) -> int:
        return CLASS_NAMES.index(self.class_name) + 1


@dataclass(frozen=True)
class CameraBox:
    """One object's box ``[x1, y1, x2, y2]`` in one camera frame (simulator only)."""

    id: int
    class_name: str
    bbox: tuple[float, float, float, float]
    difficult: bool
    #: The extent of the pixels where the object is front-most (world model 4 on), else None.
    visible_bbox: Optional[tuple[float, float, float, float]] = None

    @property
    def label(self) -> int:
        return CLASS_NAMES.index(self.class_name) + 1


@dataclass(frozen=True)
class SyncedFrames:
    """The frames :meth:`Sequence.sync` picked, by sensor name."""

    frames: dict = field(default_factory=dict)

    def get(self, sensor: str) -> Optional[FrameRef]:
        return self.frames.get(sensor)


def _line_of(text: str, needle: str, start: int = 0) -> int:
    i = text.find(needle, start)
    return text.count("\n", 0, i) + 1 if i >= 0 else 0


def _class_of(name: Any) -> Optional[str]:
    if name == "vehicle":
        return "car"
    return name if name in CLASS_NAMES else None


def _parse_annotations(path: Path, text: str) -> list[Track]:
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as e:
        raise ReadError(path, e.msg, e.lineno, e.colno) from None
    if not isinstance(raw, list):
        raise ReadError(path, "expected a list of objects", 1, 1)
    tracks = []
    search = 0
    for k, t in enumerate(raw):
        where = _line_of(text, '"id"', search)
        if where:
            search = text.find('"id"', search) + 1
        if not isinstance(t, dict):
            raise ReadError(path, f"entry {k}: expected an object", where)
        for key in ("id", "class_name", "bboxes"):
            if key not in t:
                raise ReadError(path, f"entry {k}: missing field `{key}`", where)
        tid = t["id"]
        if not isinstance(tid, int) or isinstance(tid, bool) or not 0 <= tid <= 0xFFFFFFFF:
            raise ReadError(path, f"entry {k}: bad id {tid!r}", where)
        cls = _class_of(t["class_name"])
        if cls is None:
            raise ReadError(path, f"entry {k}: unknown class `{t['class_name']}`", where)
        if not isinstance(t["bboxes"], list):
            raise ReadError(path, f"entry {k}: `bboxes` must be a list", where)
        boxes: list[Optional[BevBox]] = []
        for j, b in enumerate(t["bboxes"]):
            if b is None or b == []:
                boxes.append(None)
                continue
            if isinstance(b, list):
                raise ReadError(path, f"track {tid} bbox {j}: a bbox given as a list must be empty (`[]`)", where)
            if not isinstance(b, dict) or "position" not in b or "rotation" not in b:
                raise ReadError(path, f"track {tid} bbox {j}: expected `[]` or {{position, rotation}}", where)
            pos, rot = b["position"], b["rotation"]
            ok = (
                isinstance(pos, list)
                and len(pos) == 4
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pos)
                and isinstance(rot, (int, float))
                and not isinstance(rot, bool)
            )
            if not ok:
                raise ReadError(path, f"track {tid} bbox {j}: position must be 4 numbers and rotation a number", where)
            if not all(math.isfinite(v) for v in pos) or not math.isfinite(rot):
                raise ReadError(path, f"track {tid} bbox {j}: bbox values must be finite", where)
            if pos[2] < 0 or pos[3] < 0:
                raise ReadError(path, f"track {tid} bbox {j}: bbox width and height must be >= 0", where)
            boxes.append(BevBox(tuple(float(v) for v in pos), float(rot)))
        tracks.append(Track(tid, cls, tuple(boxes)))
    return tracks


def _read_json(path: Path) -> tuple[Any, str]:
    text = _read_text(path)
    try:
        return json.loads(text), text
    except json.JSONDecodeError as e:
        raise ReadError(path, e.msg, e.lineno, e.colno) from None


class Sequence:
    """A RADIATE-layout sequence on disk (see the module docstring for the semantics)."""

    def __init__(self, path: Path | str):
        self.dir = Path(path)
        if not self.dir.is_dir():
            raise ReadError(self.dir, "missing (sequence folder)")
        self.meta = self._read_meta()
        self._frames: dict[str, list[FrameRef]] = {s: self._list_frames(s) for s in SENSORS}
        self._by_index = {s: {f.index: f for f in fl} for s, fl in self._frames.items()}
        ann = self.dir / "annotations" / "annotations.json"
        self._annotations_path = ann
        self._tracks: Optional[list[Track]] = _parse_annotations(ann, _read_text(ann)) if ann.is_file() else None
        self._truth: Optional[dict] = None
        self._camera_boxes: dict = {}
        tp = self.dir / SENSOR_TRUTH_FILE
        if tp.is_file():
            self._read_truth(tp)

    # -- opening -------------------------------------------------------------

    def _read_meta(self) -> Meta:
        p = self.dir / "meta.json"
        folder = self.dir.name
        if not p.is_file():
            prefix = folder.split("_")[0]
            if prefix not in SCENE_KINDS:
                raise ReadError(p, "missing (meta.json (and the folder name does not start with a scene kind))")
            return Meta(folder, prefix, "")
        raw, text = _read_json(p)
        if not isinstance(raw, dict):
            raise ReadError(p, "expected an object", 1, 1)
        kind = raw.get("type")
        if kind not in SCENE_KINDS:
            raise ReadError(p, f"unknown scene kind `{kind}` (expected one of: {', '.join(SCENE_KINDS)})", _line_of(text, '"type"'))
        name = raw.get("name")
        set_ = raw.get("set", "")
        if (name is not None and not isinstance(name, str)) or not isinstance(set_, str):
            raise ReadError(p, "`name` and `set` must be strings", 1)
        return Meta(name if name is not None else folder, kind, set_)

    def _list_frames(self, sensor: str) -> list[FrameRef]:
        folder = self.dir / FOLDERS[sensor]
        if not folder.is_dir():
            raise ReadError(folder, "missing (sensor folder)")
        stamps = self.dir / f"{FOLDERS[sensor]}.txt"
        if not stamps.is_file() and sensor == "camera_right":
            stamps = self.dir / f"{FOLDERS['camera_left']}.txt"
        if not stamps.is_file():
            raise ReadError(stamps, "missing (timestamp file)")
        ext = "csv" if sensor == "lidar" else "png"
        out = []
        for index, t in parse_timestamps(stamps, _read_text(stamps)):
            p = folder / f"{index:06d}.{ext}"
            if p.is_file():
                out.append(FrameRef(sensor, index, t, p))
        out.sort(key=lambda f: (f.timestamp_ns, f.index))
        dedup: list[FrameRef] = []
        for f in out:
            if not dedup or dedup[-1].index != f.index:
                dedup.append(f)
        return dedup

    def _read_truth(self, path: Path) -> None:
        raw, text = _read_json(path)
        if not isinstance(raw, dict) or raw.get("format") != SENSOR_TRUTH_FORMAT or raw.get("version") != SENSOR_TRUTH_VERSION:
            raise ReadError(
                path,
                f"format `{raw.get('format') if isinstance(raw, dict) else None}` version "
                f"{raw.get('version') if isinstance(raw, dict) else None}, this reader reads "
                f"`{SENSOR_TRUTH_FORMAT}` version {SENSOR_TRUTH_VERSION}",
                1,
                1,
            )
        by_folder = {v: k for k, v in FOLDERS.items()}
        truth: dict = {}
        for folder, frames in (raw.get("sensors") or {}).items():
            sensor = by_folder.get(folder)
            if sensor is None:
                raise ReadError(path, f"unknown sensor folder `{folder}` in `sensors`", _line_of(text, f'"{folder}"'))
            for ft in frames:
                try:
                    idx = int(ft["frame"])
                    objs = ft["objects"]
                    for o in objs:
                        if _class_of(o["class_name"]) is None:
                            raise ValueError(f"unknown class `{o['class_name']}`")
                except (KeyError, TypeError, ValueError) as e:
                    raise ReadError(path, f"{folder}: bad frame entry: {e}", _line_of(text, f'"{folder}"')) from None
                truth[(sensor, idx)] = objs
                if sensor in ("camera_left", "camera_right"):
                    self._camera_boxes[(sensor, idx)] = [
                        CameraBox(
                            int(o["id"]),
                            o["class_name"],
                            tuple(float(v) for v in o["bbox"]),
                            bool(o["difficult"]),
                            None if o.get("visible_bbox") is None else tuple(float(v) for v in o["visible_bbox"]),
                        )
                        for o in objs
                        if o.get("bbox") is not None
                    ]
        self._truth = truth

    # -- queries -------------------------------------------------------------

    def frames(self, sensor: str) -> list[FrameRef]:
        """The sensor's frames (name as in :data:`SENSORS` or its RADIATE folder), time-ordered."""
        return self._frames[_sensor_name(sensor)]

    def frame(self, sensor: str, index: int) -> Optional[FrameRef]:
        """The frame of ``sensor`` with RADIATE index ``index``."""
        return self._by_index[_sensor_name(sensor)].get(int(index))

    def load(self, f: FrameRef) -> np.ndarray:
        """Decodes a frame: cameras ``uint8 [376, 672, 3]`` RGB, radar ``uint8 [1152, 1152]``,
        lidar ``float32 [N, 5]`` (x, y, z, intensity, ring)."""
        if f.sensor == "lidar":
            try:
                text = f.path.read_bytes().decode("utf-8")
            except FileNotFoundError:
                raise ReadError(f.path, "missing (file)") from None
            except UnicodeDecodeError as e:
                raise ReadError(f.path, "not UTF-8 text", f.path.read_bytes()[: e.start].count(b"\n") + 1) from None
            return parse_lidar_csv(f.path, text)
        return _decode_png(f.path, 1 if f.sensor == "radar" else 3)

    @property
    def tracks(self) -> Optional[list[Track]]:
        """The annotation tracks (None without ``annotations/annotations.json``)."""
        return self._tracks

    def radar_objects(self, radar_index: int) -> list[RadarObject]:
        """Objects annotated in radar frame ``radar_index`` (entry ``radar_index - 1``)."""
        if self._tracks is None:
            raise ReadError(self._annotations_path, "no annotations in this sequence")
        if radar_index < 1:
            raise ReadError(self.dir, f"radar has no frame {radar_index} in this sequence")
        slot = radar_index - 1
        truth = (self._truth or {}).get(("radar", radar_index))
        out = []
        for t in self._tracks:
            b = t.bboxes[slot] if slot < len(t.bboxes) else None
            if b is None:
                continue
            pos = tuple(float(np.float32(v)) for v in b.position)
            vis = 1.0
            if truth is not None:
                for o in truth:
                    if int(o["id"]) == t.id:
                        vis = float(o["visible_fraction"])
                        break
            out.append(RadarObject(t.id, t.class_name, pos, float(np.float32(b.rotation)), radar_difficult(pos, vis)))
        return out

    def annotated_objects(self, radar_index: int) -> list[dict]:
        """Objects annotated in radar frame ``radar_index`` at the file's precision (as Rust's ``annotated_objects``).

        Dicts ``{"id", "class_name", "position", "rotation"}``, in annotation order;
        the input of :func:`groundtruth.camera_ground_truth`.
        """
        if self._tracks is None:
            raise ReadError(self._annotations_path, "no annotations in this sequence")
        if radar_index < 1:
            raise ReadError(self.dir, f"radar has no frame {radar_index} in this sequence")
        slot = radar_index - 1
        out = []
        for t in self._tracks:
            b = t.bboxes[slot] if slot < len(t.bboxes) else None
            if b is not None:
                out.append({"id": t.id, "class_name": t.class_name, "position": [float(v) for v in b.position], "rotation": float(b.rotation)})
        return out

    def has_sensor_truth(self) -> bool:
        """Whether the sequence has the simulator's sensor truth file (real RADIATE has not)."""
        return self._truth is not None

    def camera_boxes(self, camera: str, index: int) -> Optional[list[CameraBox]]:
        """The simulator's boxes for one camera frame; None for real RADIATE or an unlisted frame."""
        return self._camera_boxes.get((_sensor_name(camera), int(index)))

    def sensor_truth(self, sensor: str, index: int) -> Optional[list[dict]]:
        """The simulator's per-sensor truth for one frame (raw dicts as in the file)."""
        if self._truth is None:
            return None
        return self._truth.get((_sensor_name(sensor), int(index)))

    def sync(self, radar_index: int) -> SyncedFrames:
        """RADIATE's synchronisation: per sensor the existing frame nearest ``t - offset``."""
        r = self.frame("radar", radar_index)
        if r is None:
            return SyncedFrames({})
        out = {}
        for s in SENSORS:
            target = r.timestamp_ns - SYNC_OFFSET_NS[s]
            fl = self._frames[s]
            out[s] = min(fl, key=lambda f: abs(f.timestamp_ns - target)) if fl else None
        return SyncedFrames(out)

    def summary(self) -> dict:
        """The same summary as Rust's ``Sequence::summary_json`` (``ecofusion-sim inspect``)."""
        frames = {s: [[f.index, f.timestamp_ns] for f in self.frames(s)] for s in SENSORS}
        sync = []
        for r in self.frames("radar"):
            sf = self.sync(r.index)
            sync.append({s: (sf.get(s).index if sf.get(s) is not None else None) for s in SENSORS})
        radar_objects = {}
        for r in self.frames("radar"):
            objs = self.radar_objects(r.index) if self._tracks is not None else []
            radar_objects[str(r.index)] = [
                {"id": o.id, "class_name": o.class_name, "position": list(o.position), "rotation": o.rotation_deg, "difficult": o.difficult}
                for o in objs
            ]
        camera_boxes = {}
        for s in ("camera_left", "camera_right"):
            m = {}
            for f in self.frames(s):
                b = self.camera_boxes(s, f.index)
                if b is not None:
                    m[str(f.index)] = [{"id": c.id, "class_name": c.class_name, "bbox": list(c.bbox), "difficult": c.difficult} for c in b]
            camera_boxes[s] = m
        return {
            "meta": {"name": self.meta.name, "type": self.meta.scene, "set": self.meta.set},
            "frames": frames,
            "sync": sync,
            "radar_objects": radar_objects,
            "camera_boxes": camera_boxes,
        }


def _sensor_name(s: str) -> str:
    s = str(getattr(s, "value", s))
    if s in FOLDERS:
        return s
    for k, v in FOLDERS.items():
        if v == s:
            return k
    raise ValueError(f"unknown sensor `{s}` (expected one of: {', '.join(SENSORS)})")
