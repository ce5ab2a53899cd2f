"""``manifest.json``: the model-pack contract (``shared-types/src/manifest.rs``, docs/design.md §4).

:func:`build_manifest` assembles the JSON from the export specs; :func:`validate` repeats
the Rust ``Manifest::validate`` checks (plus key sets, so a renamed field fails here, not in
the service). Φ is every non-empty subset of the seven branches, configuration ``i`` being
the branch bitmask ``i + 1`` (``ecofusion_types::BranchSet`` bits).

>>> phi = all_configurations()
>>> len(phi), phi[0], phi[3], phi[-1]
(127, [0], [2], [0, 1, 2, 3, 4, 5, 6])
>>> configuration_index([0, 1, 2, 3])
14
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .nets import BRANCH_FRAME, BRANCH_INPUTS, BRANCHES, FEATURES, STEMS

FORMAT_VERSION = 1

CLASSES = ["car", "van", "truck", "bus", "motorbike", "bicycle", "pedestrian", "group_of_pedestrians"]
SCENES = ["city", "fog", "junction", "motorway", "night", "rain", "rural", "snow"]
SENSORS = ["camera_left", "camera_right", "lidar", "radar"]

#: The stem kind -> sensors it serves.
STEM_SENSORS: dict[str, list[str]] = {
    "camera": ["camera_left", "camera_right"],
    "radar": ["radar"],
    "lidar_bev": ["lidar"],
    "lidar_forward": ["lidar"],
}

#: The late-fusion configuration (the four single-sensor branches).
LATE_FUSION = [0, 1, 2, 3]

#: Power of the Drive PX2 under load (paper Table 2 footnote), W.
PX2_POWER_W = 45.4


class ManifestError(ValueError):
    """The manifest breaks the contract; the message names the field."""


def all_configurations() -> list[list[int]]:
    """Φ: configuration ``i`` is the set of branches whose bits are set in ``i + 1``."""
    return [[b for b in range(7) if (mask >> b) & 1] for mask in range(1, 128)]


def configuration_index(branches: list[int]) -> int:
    """The index in :func:`all_configurations` of a set of branch indices."""
    mask = sum(1 << b for b in set(branches))
    if not 0 < mask < 128:
        raise ManifestError(f"configuration {branches}: not a non-empty subset of the 7 branches")
    return mask - 1


def configuration_sensors(config: list[int]) -> set[str]:
    """Sensors a configuration needs."""
    from .nets import BRANCH_SENSORS

    return {s for b in config for s in BRANCH_SENSORS[BRANCHES[b]]}


def px2_energy() -> dict:
    """The ``px2`` profile (docs/design.md §6, solved from the paper's Table 2).

    ``lidar_forward`` has no row in the paper (HydraFusion's camera_lidar branch feeds it);
    it is costed as the lidar stem (0.226 J / 5.2 ms), the same topology on the same sensor.
    """
    cam = {"latency_ms": 4.9, "energy_j": 0.217}
    bev = {"latency_ms": 5.2, "energy_j": 0.226}
    return {
        "platform_power_w": PX2_POWER_W,
        "stems": {"camera": cam, "radar": bev, "lidar_bev": bev, "lidar_forward": dict(bev)},
        "branches": {b: {"latency_ms": 16.7, "energy_j": 0.728} for b in BRANCHES},
        "source": "paper Table 2 (Drive PX2, 45.4 W), solved per stem and branch as docs/design.md §6; "
        "lidar_forward costed as the lidar stem",
    }


def calibration() -> dict:
    """RADIATE's ``default-calib.yaml`` (docs/design.md §8), from :mod:`ecofusion_models.geometry`."""
    from . import geometry

    return geometry.calibration_json()


def lidar_raster() -> dict:
    """The rasterisation parameters, from :mod:`ecofusion_models.raster`."""
    from . import raster

    return raster.DEFAULT.to_json()


def stem_file(kind: str) -> str:
    """File name of stem ``kind`` in a pack."""
    return f"stem_{kind}.onnx"


def branch_file(name: str) -> str:
    """File name of branch ``name`` in a pack."""
    return f"branch_{name}.onnx"


def gate_file(kind: str) -> str:
    """File name of gate ``kind`` in a pack."""
    return f"gate_{kind}.onnx"


def _feature_input(key: str, tensor: dict) -> dict:
    stem, sensor = FEATURES[key]
    return {"stem": stem, "sensor": sensor, "tensor": tensor}


def gate_entry(kind: str, spec: dict) -> dict:
    """``gates.<kind>`` of a manifest from :func:`ecofusion_models.export.export_gate`'s spec
    (each input is named by its feature key)."""
    return {"file": gate_file(kind), "inputs": [_feature_input(t["name"], t) for t in spec["inputs"]], "output": spec["output"]}


def build_manifest(
    *,
    name: str,
    stem_specs: dict[str, dict],
    branch_specs: dict[str, dict],
    gate_specs: dict[str, dict],
    knowledge: dict[str, int],
    knowledge_losses: dict[str, list[float]],
    provenance: dict,
    configurations: list[list[int]] | None = None,
    extra_energy: dict[str, dict] | None = None,
) -> dict:
    """The manifest as a JSON-ready dict (``ecofusion_types::manifest::Manifest``)."""
    phi = configurations if configurations is not None else all_configurations()
    stems = [
        {
            "kind": k,
            "file": stem_file(k),
            "sensors": STEM_SENSORS[k],
            "input": stem_specs[k]["input"],
            "output": stem_specs[k]["output"],
        }
        for k in STEMS
    ]
    branches = []
    for b in BRANCHES:
        spec = branch_specs[b]
        frame = BRANCH_FRAME[b]
        branches.append(
            {
                "branch": b,
                "file": branch_file(b),
                "frame": frame,
                "inputs": [_feature_input(k, t) for k, t in zip(BRANCH_INPUTS[b], spec["inputs"])],
                "outputs": spec["outputs"],
                "frame_size": [1152, 1152] if frame == "bev" else [672, 376],
            }
        )
    gates: dict[str, Any] = {kind: gate_entry(kind, gate_specs[kind]) for kind in ("deep", "attention")}
    gates["knowledge"] = dict(knowledge)
    gates["knowledge_losses"] = {k: [float(v) for v in row] for k, row in knowledge_losses.items()}
    energy = {"px2": px2_energy(), **(extra_energy or {})}
    m = {
        "format_version": FORMAT_VERSION,
        "name": name,
        "classes": CLASSES,
        "stems": stems,
        "branches": branches,
        "gates": gates,
        "configurations": phi,
        "energy": energy,
        "calibration": calibration(),
        "lidar_raster": lidar_raster(),
        "provenance": provenance,
    }
    validate(m)
    return m


_TOP_KEYS = {
    "format_version",
    "name",
    "classes",
    "stems",
    "branches",
    "gates",
    "configurations",
    "energy",
    "calibration",
    "lidar_raster",
    "provenance",
}


def _keys(obj: dict, expected: set[str], where: str, optional: set[str] = frozenset()) -> None:
    if not isinstance(obj, dict):
        raise ManifestError(f"{where}: expected an object, found {type(obj).__name__}")
    missing, extra = expected - obj.keys(), obj.keys() - expected - optional
    if missing or extra:
        raise ManifestError(f"{where}: missing keys {sorted(missing)}, unknown keys {sorted(extra)}")


def _tensor(t: dict, where: str) -> None:
    _keys(t, {"name", "dtype", "shape"}, where)
    if t["dtype"] not in ("uint8", "float32", "int64"):
        raise ManifestError(f"{where}.dtype: {t['dtype']!r} is not uint8, float32 or int64")
    if not all(isinstance(s, int) for s in t["shape"]):
        raise ManifestError(f"{where}.shape: {t['shape']} must be integers")


def validate(m: dict) -> None:
    """The checks of Rust ``Manifest::validate`` plus the key sets serde expects."""
    _keys(m, _TOP_KEYS, "manifest")
    if m["format_version"] != FORMAT_VERSION:
        raise ManifestError(f"format_version {m['format_version']}, expected {FORMAT_VERSION}")
    if m["classes"] != CLASSES:
        raise ManifestError(f"classes {m['classes']} must be {CLASSES}")
    kinds = [s["kind"] for s in m["stems"]]
    if sorted(kinds) != sorted(STEMS):
        raise ManifestError(f"stems: kinds {kinds}, expected each of {list(STEMS)} once")
    for i, s in enumerate(m["stems"]):
        _keys(s, {"kind", "file", "sensors", "input", "output"}, f"stems[{i}]")
        _tensor(s["input"], f"stems[{i}].input")
        _tensor(s["output"], f"stems[{i}].output")
        if not set(s["sensors"]) <= set(SENSORS):
            raise ManifestError(f"stems[{i}].sensors: {s['sensors']}")
    if [b["branch"] for b in m["branches"]] != list(BRANCHES):
        raise ManifestError(f"branches: {[b['branch'] for b in m['branches']]}, expected {list(BRANCHES)}")
    for i, b in enumerate(m["branches"]):
        _keys(b, {"branch", "file", "frame", "inputs", "outputs", "frame_size"}, f"branches[{i}]")
        if b["frame"] not in ("bev", "camera_right"):
            raise ManifestError(f"branches[{i}].frame: {b['frame']!r}")
        for j, fi in enumerate(b["inputs"]):
            _keys(fi, {"stem", "sensor", "tensor"}, f"branches[{i}].inputs[{j}]")
            _tensor(fi["tensor"], f"branches[{i}].inputs[{j}].tensor")
        if [o["name"] for o in b["outputs"]] != ["boxes", "scores", "labels"]:
            raise ManifestError(f"branches[{i}].outputs: must be boxes, scores, labels")
    g = m["gates"]
    _keys(g, {"deep", "attention", "knowledge", "knowledge_losses"}, "gates")
    for kind in ("deep", "attention"):
        _keys(g[kind], {"file", "inputs", "output"}, f"gates.{kind}")
        _tensor(g[kind]["output"], f"gates.{kind}.output")
    phi = m["configurations"]
    for i, c in enumerate(phi):
        if not c:
            raise ManifestError(f"configurations[{i}]: empty")
        if any(not isinstance(b, int) or not 0 <= b < 7 for b in c):
            raise ManifestError(f"configurations[{i}] {c}: branch index out of range")
        if len(set(c)) != len(c):
            raise ManifestError(f"configurations[{i}] {c}: repeated branch")
    for scene, idx in g["knowledge"].items():
        if scene not in SCENES:
            raise ManifestError(f"gates.knowledge: unknown scene kind {scene!r}")
        if not 0 <= idx < len(phi):
            raise ManifestError(f"gates.knowledge[{scene}] = {idx}, but Φ has {len(phi)}")
    for scene, row in g["knowledge_losses"].items():
        if scene not in SCENES:
            raise ManifestError(f"gates.knowledge_losses: unknown scene kind {scene!r}")
        if len(row) != len(phi):
            raise ManifestError(f"gates.knowledge_losses[{scene}] has {len(row)} entries, Φ has {len(phi)}")
    for name, prof in m["energy"].items():
        _keys(prof, {"platform_power_w", "stems", "branches", "source"}, f"energy.{name}")
        for k in STEMS:
            if k not in prof["stems"]:
                raise ManifestError(f"energy.{name}: no cost for stem {k}")
        for b in BRANCHES:
            if b not in prof["branches"]:
                raise ManifestError(f"energy.{name}: no cost for branch {b}")
    _keys(
        m["calibration"],
        {"radar", "lidar", "camera_left", "camera_right", "camera_left_intrinsics", "camera_right_intrinsics", "stereo_tx"},
        "calibration",
    )
    _keys(
        m["lidar_raster"],
        {"bev_size_px", "bev_cell_m", "ground_z_m", "forward_size_px", "forward_max_range_m"},
        "lidar_raster",
    )
    # ``regate``: the gates were retrained after training (ecofusion_models.regate)
    _keys(m["provenance"], {"dataset", "command", "commit", "profile", "metrics"}, "provenance", {"regate"})


def write(m: dict, path: str | Path) -> None:
    """Validates and writes ``manifest.json``."""
    validate(m)
    Path(path).write_text(json.dumps(m, indent=1, sort_keys=False) + "\n")


def load(path: str | Path) -> dict:
    """Reads and validates a manifest."""
    try:
        m = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ManifestError(f"{path}:{e.lineno}:{e.colno}: {e.msg}") from e
    validate(m)
    return m


def late_fusion_index() -> int:
    """Index of the late-fusion configuration in the default Φ."""
    return configuration_index(LATE_FUSION)


__all__ = [
    "CLASSES",
    "LATE_FUSION",
    "SCENES",
    "ManifestError",
    "all_configurations",
    "build_manifest",
    "configuration_index",
    "configuration_sensors",
    "load",
    "px2_energy",
    "validate",
    "write",
]
