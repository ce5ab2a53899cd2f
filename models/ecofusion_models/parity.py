"""Parity between PyTorch and the exported ONNX files, and the reference file the Rust service checks.

``python -m ecofusion_models.parity --pack DIR`` runs every ONNX file of a pack in ONNX
Runtime on the pack's fixture frame and compares with the PyTorch outputs recorded in
``DIR/parity.json`` at export (and, with ``--checkpoint``, with a live PyTorch run of that
checkpoint): stem features within 1e-4 (absolute), the same detections (labels equal,
scores within 1e-4, boxes within 0.01 px), gate losses within 1e-4. Exit status 0 when
everything matches, 1 otherwise (each mismatch is printed).

``parity.json`` (for the Rust side, which runs the same frame through its own pipeline):

* ``fixture``: where the frame comes from (simulator command and seed, sequence, frame
  index) and the SHA-256 of every native input (cameras RGB8, radar Gray8, and the two lidar
  rasters), so a consumer can check it fed identical bytes; the inputs themselves are in
  ``parity_inputs.npz`` beside it (uint8 NHWC arrays, one per feature key);
* ``features``: per feature key, shape, ``stride`` and ``samples`` = the flattened feature
  tensor at indices ``0, stride, 2*stride, ...`` (256 samples), plus sum and mean;
* ``branches``: per branch, its native-frame detections;
* ``gates``: deep and attention predicted losses;
* ``configurations``: for a few configurations (each single branch, late fusion, all
  seven), the branches' camera-frame detections fused with WBF;
* ``tolerance``: the bounds above.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from .fusion import Detections
from .manifest import LATE_FUSION, configuration_index
from .nets import BRANCH_INPUTS, BRANCHES, FEATURES, EcoFusionNet, NativeStem
from .targets import fuse, to_camera

log = logging.getLogger(__name__)

TOLERANCE = {"features": 1e-4, "scores": 1e-4, "boxes_px": 0.01, "gate": 1e-4}
N_SAMPLES = 256
#: Configurations whose fused detections parity.json records.
PARITY_CONFIGS: list[list[int]] = [[b] for b in range(7)] + [LATE_FUSION, list(range(7))]


class ParityError(RuntimeError):
    """A pack or fixture is missing or malformed."""


def sha256(a: np.ndarray) -> str:
    """SHA-256 of an array's raw bytes (C order)."""
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _dets_json(boxes, scores, labels) -> dict:
    return {
        "boxes": np.asarray(boxes, dtype=np.float64).reshape(-1, 4).round(4).tolist(),
        "scores": np.asarray(scores, dtype=np.float64).reshape(-1).round(6).tolist(),
        "labels": np.asarray(labels, dtype=np.int64).reshape(-1).tolist(),
    }


def _outputs(stem_fn, branch_fn, gate_fn, inputs: dict[str, np.ndarray]) -> dict:
    feats = {k: stem_fn(FEATURES[k][0], inputs[k]) for k in FEATURES}
    branches = {b: branch_fn(b, [feats[k] for k in BRANCH_INPUTS[b]]) for b in BRANCHES}
    gates = {g: gate_fn(g, [feats[k] for k in FEATURES]) for g in ("deep", "attention")}
    cam = {b: to_camera(b, *branches[b]) for b in BRANCHES}
    configs = {}
    for c in PARITY_CONFIGS:
        f = fuse(cam, c)
        configs[str(configuration_index(c))] = {"branches": c, **_dets_json(f.boxes, f.scores, f.labels)}
    return {"feats": feats, "branches": branches, "gates": gates, "configurations": configs}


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
    def gate(kind, fs):
        return net.gates[kind]([torch.from_numpy(f) for f in fs]).numpy()

    return _outputs(stem, branch, gate, inputs)


def onnx_outputs(pack: Path, manifest: dict, inputs: dict[str, np.ndarray], threads: int = 2) -> dict:
    """The same outputs from the pack's ONNX files in ONNX Runtime (CPU)."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads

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

    def gate(kind, fs):
        sess, names = gates[kind]
        return sess.run(None, dict(zip(names, fs)))[0]

    return _outputs(stem, branch, gate, inputs)


def reference_json(out: dict, fixture: dict, inputs: dict[str, np.ndarray]) -> dict:
    """The ``parity.json`` document for outputs ``out`` of fixture ``inputs``."""
    feats = {}
    for k, f in out["feats"].items():
        flat = f.reshape(-1).astype(np.float64)
        stride = max(1, flat.size // N_SAMPLES)
        feats[k] = {
            "shape": list(f.shape),
            "stride": stride,
            "samples": flat[::stride][:N_SAMPLES].tolist(),
            "sum": float(flat.sum()),
            "mean": float(flat.mean()),
        }
    return {
        "fixture": {**fixture, "inputs": {k: {"shape": list(v.shape), "sha256": sha256(v)} for k, v in inputs.items()}},
        "tolerance": TOLERANCE,
        "features": feats,
        "branches": {b: _dets_json(*d) for b, d in out["branches"].items()},
        "gates": {g: np.asarray(v).reshape(-1).tolist() for g, v in out["gates"].items()},
        "configurations": out["configurations"],
    }


def write_reference(pack: Path, net: EcoFusionNet, inputs: dict[str, np.ndarray], fixture: dict) -> dict:
    """Writes ``parity.json`` and ``parity_inputs.npz`` into ``pack`` from a PyTorch run."""
    ref = reference_json(torch_outputs(net, inputs), fixture, inputs)
    (pack / "parity.json").write_text(json.dumps(ref, indent=1) + "\n")
    np.savez_compressed(pack / "parity_inputs.npz", **inputs)
    return ref


def _cmp_dets(what: str, a: dict, b: dict, tol: dict, problems: list[str]) -> None:
    la, lb = np.asarray(a["labels"]), np.asarray(b["labels"])
    if la.shape != lb.shape or not np.array_equal(la, lb):
        problems.append(f"{what}: labels {la.tolist()[:10]}... vs {lb.tolist()[:10]}... ({la.size} vs {lb.size})")
        return
    ds = np.max(np.abs(np.asarray(a["scores"]) - np.asarray(b["scores"])), initial=0.0)
    db = np.max(np.abs(np.asarray(a["boxes"]).reshape(-1, 4) - np.asarray(b["boxes"]).reshape(-1, 4)), initial=0.0)
    if ds > tol["scores"]:
        problems.append(f"{what}: scores differ by {ds:.3g} > {tol['scores']}")
    if db > tol["boxes_px"]:
        problems.append(f"{what}: boxes differ by {db:.3g} px > {tol['boxes_px']}")


def compare(ref: dict, got: dict, tol: dict = TOLERANCE) -> list[str]:
    """Mismatches between two ``parity.json``-form documents (empty: parity holds)."""
    problems: list[str] = []
    for k, r in ref["features"].items():
        g = got["features"].get(k)
        if g is None or g["shape"] != r["shape"]:
            problems.append(f"features {k}: shape {None if g is None else g['shape']} vs {r['shape']}")
            continue
        d = np.max(np.abs(np.asarray(r["samples"]) - np.asarray(g["samples"])), initial=0.0)
        if d > tol["features"]:
            problems.append(f"features {k}: samples differ by {d:.3g} > {tol['features']}")
    for b, r in ref["branches"].items():
        _cmp_dets(f"branch {b}", r, got["branches"][b], tol, problems)
    for g, r in ref["gates"].items():
        d = np.max(np.abs(np.asarray(r) - np.asarray(got["gates"][g])), initial=0.0)
        if d > tol["gate"]:
            problems.append(f"gate {g}: losses differ by {d:.3g} > {tol['gate']}")
    for c, r in ref["configurations"].items():
        _cmp_dets(f"configuration {c} {r['branches']}", r, got["configurations"][c], tol, problems)
    return problems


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


def check_pack(pack: Path, checkpoint: Path | None = None) -> list[str]:
    """Runs the pack in ONNX Runtime and compares with ``parity.json`` (and a checkpoint's PyTorch run)."""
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
    got = reference_json(onnx_outputs(pack, m, inputs), ref["fixture"], inputs)
    problems = [f"onnx vs parity.json: {p}" for p in compare(ref, got)]
    if checkpoint is not None:
        from .train import load_net

        net = load_net(checkpoint)
        live = reference_json(torch_outputs(net, inputs), ref["fixture"], inputs)
        problems += [f"onnx vs pytorch checkpoint: {p}" for p in compare(live, got)]
    return problems


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    ap = argparse.ArgumentParser(prog="python -m ecofusion_models.parity", description=__doc__.split("\n")[0])
    ap.add_argument("--pack", type=Path, required=True, help="model pack folder (manifest.json, *.onnx, parity.json)")
    ap.add_argument("--checkpoint", type=Path, help="also compare with a live PyTorch run of this checkpoint")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        problems = check_pack(args.pack, args.checkpoint)
    except (ParityError, ValueError, OSError) as e:
        print(f"parity: {e}", file=sys.stderr)
        return 2
    for p in problems:
        print(f"MISMATCH {p}")
    if problems:
        print(f"parity: {len(problems)} mismatches in {args.pack}")
        return 1
    print(f"parity: {args.pack}: every stem, branch, gate and fused configuration matches")
    return 0


if __name__ == "__main__":
    sys.exit(main())
