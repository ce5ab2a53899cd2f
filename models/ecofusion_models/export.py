"""ONNX export of stems, branches and gates (TorchScript exporter, opset 17, batch 1).

Graph names, which ``manifest.json`` repeats and the service checks:

* stem: input ``image`` (``uint8 [1, H, W, C]``, native resolution), output ``features``
  (``float32 [1, width, h, w]``);
* branch: one input per feature key it consumes (``camera_right``, ``lidar_bev``, ...),
  outputs ``boxes [N, 4]``, ``scores [N]``, ``labels [N]`` (int64), native pixels;
* gate: one input per feature key it reads (``NetConfig.gate_features``, in
  :data:`~ecofusion_models.nets.FEATURES` order), output ``losses [1, |Φ|]``.

>>> import tempfile, os
>>> from ecofusion_models.nets import NetConfig, EcoFusionNet
>>> net = EcoFusionNet(NetConfig(width=8, camera_hw=(94, 168), bev_hw=(101, 101)), n_configs=3).eval()
>>> d = tempfile.mkdtemp()
>>> export_stem(net.stems["radar"], os.path.join(d, "s.onnx"))["output"]["shape"]
[1, 8, 24, 24]
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Sequence

import onnx
import torch

from .nets import BRANCH_INPUTS, FEATURES, DetBranch, DeepGate, ExportBranch, ExportGate, NativeStem, Stem

log = logging.getLogger(__name__)

#: ONNX opset of every exported graph.
OPSET = 17


class ExportError(RuntimeError):
    """An export failed or produced a graph that does not match its spec."""


def _export(module: torch.nn.Module, args: tuple, path: str | Path, inputs: list[str], outputs: list[str]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = module.eval()
    with torch.no_grad(), warnings.catch_warnings():
        # The tracer warns about every Python-level size computation in torchvision's
        # detection heads; with fixed input shapes those are constants by design.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=inputs,
            output_names=outputs,
            opset_version=OPSET,
            dynamo=False,
            do_constant_folding=True,
        )
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    names = [i.name for i in model.graph.input]
    if names != inputs:
        raise ExportError(f"{path}: graph inputs {names}, expected {inputs}")
    log.info("exported %s (%.2f MiB)", path, path.stat().st_size / 2**20)


def _spec(name: str, dtype: str, shape) -> dict:
    return {"name": name, "dtype": dtype, "shape": [int(s) for s in shape]}


def stem_example(stem: Stem) -> torch.Tensor:
    """A zero ``uint8`` frame of the stem's native input shape."""
    g = stem.geometry
    return torch.zeros(1, g.native_hw[0], g.native_hw[1], g.channels, dtype=torch.uint8)


def export_stem(stem: Stem, path: str | Path) -> dict:
    """Exports one stem; returns its ``input`` / ``output`` tensor specs (manifest form)."""
    x = stem_example(stem)
    stem = stem.eval()
    with torch.no_grad():
        y = NativeStem(stem)(x)
    _export(NativeStem(stem), (x,), path, ["image"], ["features"])
    return {"input": _spec("image", "uint8", x.shape), "output": _spec("features", "float32", y.shape)}


def export_branch(branch: DetBranch, name: str, feature_shapes: dict[str, tuple], path: str | Path) -> dict:
    """Exports branch ``name``; returns its ``inputs`` and ``outputs`` specs (manifest form)."""
    keys = list(BRANCH_INPUTS[name])
    args = tuple(torch.randn(*feature_shapes[k]).abs() for k in keys)
    _export(ExportBranch(branch), args, path, keys, ["boxes", "scores", "labels"])
    return {
        "inputs": [_spec(k, "float32", feature_shapes[k]) for k in keys],
        "outputs": [_spec("boxes", "float32", [-1, 4]), _spec("scores", "float32", [-1]), _spec("labels", "int64", [-1])],
    }


def export_gate(gate: DeepGate, feature_shapes: dict[str, tuple], n_configs: int, path: str | Path, gate_features: Sequence[str]) -> dict:
    """Exports a gate reading the feature keys ``gate_features``; returns its ``inputs`` and
    ``output`` specs (manifest form; each input is named by its feature key)."""
    keys = list(gate_features)
    args = tuple(torch.randn(*feature_shapes[k]) for k in keys)
    _export(ExportGate(gate), args, path, keys, ["losses"])
    return {"inputs": [_spec(k, "float32", feature_shapes[k]) for k in keys], "output": _spec("losses", "float32", [1, n_configs])}


def write_pack(
    net,
    out: str | Path,
    *,
    name: str,
    knowledge: dict[str, int],
    knowledge_losses: dict[str, list[float]],
    provenance: dict,
    fixture_inputs: dict,
    fixture: dict,
    configurations: list[list[int]] | None = None,
    extra_energy: dict | None = None,
) -> dict:
    """Exports every stem, branch and gate of ``net`` into ``out`` and writes ``manifest.json``,
    ``parity.json`` and ``parity_inputs.npz``; returns the manifest.
    """
    from . import manifest as mf
    from . import parity
    from .nets import BRANCHES, STEMS

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    cfg = net.cfg
    shapes = {k: cfg.feature_shape(k) for k in FEATURES}
    phi = configurations if configurations is not None else mf.all_configurations()
    stem_specs = {k: export_stem(net.stems[k], out / mf.stem_file(k)) for k in STEMS}
    for k in FEATURES:
        got = tuple(stem_specs[FEATURES[k][0]]["output"]["shape"])
        if got != tuple(shapes[k]):
            raise ExportError(f"stem {FEATURES[k][0]}: output {got}, the branches expect {shapes[k]}")
    branch_specs = {b: export_branch(net.branches[b], b, shapes, out / mf.branch_file(b)) for b in BRANCHES}
    gate_specs = {g: export_gate(net.gates[g], shapes, len(phi), out / mf.gate_file(g), cfg.gate_features) for g in ("deep", "attention")}
    m = mf.build_manifest(
        name=name,
        stem_specs=stem_specs,
        branch_specs=branch_specs,
        gate_specs=gate_specs,
        knowledge=knowledge,
        knowledge_losses=knowledge_losses,
        provenance=provenance,
        configurations=phi,
        extra_energy=extra_energy,
    )
    mf.write(m, out / "manifest.json")
    parity.write_reference(out, net, fixture_inputs, fixture)
    return m
