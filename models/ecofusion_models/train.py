"""The training pipeline: detectors, gate targets, gates, knowledge table, evaluation, pack.

Stages (each resumable from ``<work>/``):

1. ``det``: stems and all seven branches trained jointly (paper §5: "with all of the stems
   and branches enabled"), SGD with warm-up and cosine decay over a wall-clock budget;
   checkpoint ``det.pt``. Then, when the profile gives it a budget, ``camera``: the four
   camera-frame branches alone on the frozen stems, a second cosine schedule; ``camera.pt``.
2. ``calibration`` (when the profile's ``score_calibration`` is on): each branch's score map
   (Platt scaling) fitted on the validation frames (:mod:`ecofusion_models.calibration`),
   stored in the branch, so everything after it (and the exported graphs) sees calibrated
   scores; ``calibration.pt``.
3. ``targets``: every branch on every frame, every configuration of Φ fused and scored
   (:mod:`ecofusion_models.targets`); also the gates' resampled input features; ``targets.pt``.
4. ``gates``: deep and attention gates on the training frames' targets, with sensor dropout
   (radar and/or lidar features zeroed, configurations needing them masked out of the loss);
   ``gates.pt``.
5. knowledge table (validation frames), evaluation (test frames: per-branch and late-fusion
   mAP in the right camera's frame, per-scene table, gate Spearman rho), export of the pack.

Data comes as :class:`Frame` lists per split (``train``, ``val``, ``test``); see
:func:`ecofusion_models.cli.load_frames` for the RADIATE-layout source.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from . import calibration, evaluate, manifest as mf, parallel, preprocess, targets as tg
from .decide import GAMMA, LAMBDA_E, select
from .fusion import Detections
from .nets import BRANCH_FRAME, BRANCH_INPUTS, BRANCHES, FEATURES, EcoFusionNet, NetConfig, resample
from .profiles import Profile

log = logging.getLogger(__name__)


@dataclass
class Frame:
    """One synchronised sample at model resolution.

    ``inputs``: feature key -> ``float32 [C, h, w]`` on the 0..255 scale, i.e.
    :func:`ecofusion_models.preprocess.resize_for_stem` of the native frame (not normalised).
    ``targets``: branch frame (``bev``, ``camera_right``) -> ``boxes [K, 4]`` native px and
    ``labels [K]``; ``difficult`` flags the camera boxes VOC ignores.
    """

    inputs: dict[str, torch.Tensor]
    targets: dict[str, dict[str, torch.Tensor]]
    scene: str
    sequence: str
    index: int = 0
    difficult: np.ndarray | None = None

    def camera_gt(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Right-camera ground truth: boxes, labels, difficult flags."""
        t = self.targets["camera_right"]
        boxes = t["boxes"].numpy().astype(np.float64).reshape(-1, 4)
        labels = t["labels"].numpy().astype(np.int64)
        diff = self.difficult if self.difficult is not None else np.zeros(len(labels), dtype=bool)
        return boxes, labels, np.asarray(diff, dtype=bool)


class TrainError(RuntimeError):
    """The pipeline cannot go on (no data, a broken checkpoint, ...); the message says why."""


# ----------------------------------------------------------------------------- helpers


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _fmt_s(s: float) -> str:
    s = max(0, int(s))
    return f"{s // 60}m{s % 60:02d}s"


def spaced(frames: list, n: int | None) -> list:
    """At most ``n`` evenly spaced items of ``frames`` (``None``: all).

    >>> spaced(list(range(10)), 4)
    [0, 2, 5, 7]
    """
    if n is None or len(frames) <= n:
        return list(frames)
    step = len(frames) / n
    return [frames[int(i * step)] for i in range(n)]


def normalised(kind: str, x: torch.Tensor) -> torch.Tensor:
    """Cached 0..255 input -> what the stem's ``conv1`` sees."""
    return preprocess.normalise(kind, x)


def batch_inputs(frames: list[Frame]) -> dict[str, torch.Tensor]:
    """Stacked, normalised inputs by feature key."""
    return {k: normalised(FEATURES[k][0], torch.stack([f.inputs[k] for f in frames]).float()) for k in FEATURES}


#: State-dict keys a checkpoint may lack: buffers later stages set (the gates' input
#: standardisation, a branch's score map), so a detector checkpoint written before they
#: existed still loads; they keep their identity defaults until their stage runs.
_LATE_BUFFERS = (".in_mean", ".in_std", ".score_calibration")


def load_state(net: torch.nn.Module, state: dict, what: str) -> None:
    """``net.load_state_dict(state)``, tolerating only missing :data:`_LATE_BUFFERS`."""
    try:
        missing, unexpected = net.load_state_dict(state, strict=False)
    except RuntimeError as e:  # tensors of other shapes: another network configuration
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        raise TrainError(f"{what}: does not fit this network ({lines[-1] if lines else e})") from None
    bad = [k for k in missing if not k.endswith(_LATE_BUFFERS)]
    if bad or unexpected:
        raise TrainError(f"{what}: does not fit this network (missing {bad}, unexpected {list(unexpected)})")


def check_net_config(state: dict, cfg: NetConfig, path: Path) -> None:
    """Refuses to resume from a checkpoint written for another network configuration
    (another profile, or a profile since changed), naming the fields that differ and the fix."""
    if "net_cfg" not in state:
        return
    theirs = NetConfig.from_dict(state["net_cfg"]).to_dict()
    ours = cfg.to_dict()
    diff = [f"{k} {theirs.get(k)!r} -> {ours.get(k)!r}" for k in ours if theirs.get(k) != ours.get(k)]
    if diff:
        raise TrainError(
            f"{path} was written for another network ({'; '.join(diff)}): remove the work folder's checkpoints "
            "or pass another --work to train this one from the start"
        )


def load_net(path: str | Path) -> EcoFusionNet:
    """An :class:`EcoFusionNet` from a ``det.pt`` / ``gates.pt`` / ``final.pt`` checkpoint."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if "net_cfg" not in ck or "model" not in ck:
        raise TrainError(f"{path}: not an EcoFusion checkpoint (no net_cfg/model)")
    net = EcoFusionNet(NetConfig.from_dict(ck["net_cfg"]), n_configs=ck.get("n_configs", 127), pretrained=False)
    load_state(net, ck["model"], str(path))
    return net.eval()


class Progress:
    """Logs progress with an ETA at most every ``every_s`` seconds."""

    def __init__(self, what: str, total: int, every_s: float = 10.0, start: int = 0) -> None:
        self.what, self.total, self.every_s, self.start = what, max(1, total), every_s, start
        self.t0 = time.monotonic()
        self.last = 0.0

    def update(self, done: int, extra: str = "", force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last < self.every_s:
            return
        self.last = now
        el = now - self.t0
        eta = el / max(done - self.start, 1) * (self.total - done)
        log.info("%s %d/%d (%.0f%%) elapsed %s eta %s %s", self.what, done, self.total, 100 * done / self.total, _fmt_s(el), _fmt_s(eta), extra)


# ----------------------------------------------------------------------------- stage 1


#: The branches that detect in the right camera's frame, which the ``camera`` stage trains on.
CAMERA_FRAME_BRANCHES: tuple[str, ...] = tuple(b for b in BRANCHES if BRANCH_FRAME[b] != "bev")

#: What a detector stage invalidates when it trains: everything computed from its weights.
_DOWNSTREAM = ("calibration.pt", "targets.pt", "gates.pt", "final.pt", "metrics.json")


@dataclass(frozen=True)
class BranchStage:
    """One detector training stage: which branches learn, whether the stems do, for how long.

    >>> from ecofusion_models.profiles import PROFILES
    >>> [(s.name, s.checkpoint, len(s.branches), s.train_stems) for s in detector_stages(PROFILES["full"])]
    [('det', 'det.pt', 7, True), ('camera', 'camera.pt', 4, False)]
    """

    name: str
    #: Checkpoint file in the work folder.
    checkpoint: str
    branches: tuple[str, ...]
    #: ``False``: the stems run frozen (eval mode, no gradient), so every branch that shares
    #: them and is not trained here keeps the features it learned on.
    train_stems: bool
    budget_s: float
    lr: float
    warmup_steps: int
    min_steps: int
    max_steps: int
    #: Added to the seeds of the stage's batch sampling, so a later stage does not replay
    #: the batches of an earlier one.
    seed_offset: int = 0

    def inputs(self) -> tuple[str, ...]:
        """The feature keys this stage's branches read."""
        return tuple(dict.fromkeys(k for b in self.branches for k in BRANCH_INPUTS[b]))


def detector_stages(profile: Profile) -> list[BranchStage]:
    """The profile's detector stages, in order: ``det`` (stems and all seven branches,
    jointly, as the paper trains them), then, when ``profile.camera_budget_s`` is set,
    ``camera`` (the camera-frame branches alone on the frozen stems: they converge far
    slower than the BEV branches, see ``models/README.md``).

    A stage's step bounds are the profile's, or both its fixed step count
    (``profile.det_steps`` / ``camera_steps``) when one is set:

    >>> from dataclasses import replace
    >>> from ecofusion_models.profiles import PROFILES
    >>> [(s.name, s.min_steps, s.max_steps) for s in detector_stages(replace(PROFILES["full"], camera_steps=1382))]
    [('det', 10, 100000), ('camera', 1382, 1382)]
    """

    def bounds(fixed: int) -> tuple[int, int]:
        return (fixed, fixed) if fixed > 0 else (profile.det_min_steps, profile.det_max_steps)

    stages = [BranchStage("det", "det.pt", BRANCHES, True, profile.det_budget_s, profile.lr, profile.warmup_steps, *bounds(profile.det_steps))]
    if profile.camera_budget_s > 0:
        stages.append(
            BranchStage(
                "camera", "camera.pt", CAMERA_FRAME_BRANCHES, False, profile.camera_budget_s, profile.camera_lr,
                profile.camera_warmup_steps, *bounds(profile.camera_steps), seed_offset=1_000_003,
            )
        )
    return stages


def train_detectors(net: EcoFusionNet, frames: list[Frame], profile: Profile, work: Path) -> EcoFusionNet:
    """Stage 1: every detector stage of :func:`detector_stages` in turn; each resumes from
    its checkpoint. A stage that trains first removes the checkpoints computed from the
    weights it changes (the later stages', calibration, targets, gates)."""
    stages = detector_stages(profile)
    for i, stage in enumerate(stages):
        later = [s.checkpoint for s in stages[i + 1:]] + list(_DOWNSTREAM)
        net = train_stage(net, frames, profile, stage, work, invalidate=later)
    return net


def train_stage(net: EcoFusionNet, frames: list[Frame], profile: Profile, stage: BranchStage, work: Path, invalidate: list[str] = ()) -> EcoFusionNet:
    """One detector stage; resumes from ``work/<stage.checkpoint>``.

    With ``profile.det_workers`` above 1 the steps run data-parallel
    (:mod:`ecofusion_models.parallel`): each process takes its own ``profile.batch``
    frames, so a step sees ``det_workers * batch`` frames.
    """
    if not frames:
        raise TrainError("no training frames")
    ck_path = work / stage.checkpoint
    state = None
    if ck_path.is_file():
        state = torch.load(ck_path, map_location="cpu", weights_only=False)
        check_net_config(state, net.cfg, ck_path)
        load_state(net, state["model"], str(ck_path))
        if state.get("done"):
            log.info("%s: %s is complete (%d steps), skipping", stage.name, ck_path, state["step"])
            return net.eval()
        if state.get("workers", 1) != profile.det_workers:
            raise TrainError(f"{stage.name}: {ck_path} was written by {state.get('workers', 1)} worker(s), the profile has {profile.det_workers}; remove it to start over")
        log.info("%s: resuming at step %d of %s", stage.name, state["step"], state["total"])
    for name in invalidate:
        if (work / name).is_file():
            log.info("%s: removing %s, computed from the weights this stage changes", stage.name, work / name)
            (work / name).unlink()
    parallel.run(profile.det_workers, _stage_loop, net, frames, profile, stage, work, state)
    # rank 0 (this process) trained ``net`` in place and wrote the final checkpoint
    return net.eval()


def pretrained_prefixes(cfg: NetConfig) -> tuple[str, ...]:
    """Parameter-name prefixes of the parts that start from pretrained weights
    (:attr:`Profile.pretrained_lr` caps their learning rate).

    >>> pretrained_prefixes(NetConfig(camera_backbone="efficientnet_lite0"))
    ('stems.camera.', 'branches.camera_left.', 'branches.camera_right.')
    >>> pretrained_prefixes(NetConfig())
    ()
    """
    if not cfg.lite0_cameras():
        return ()
    return ("stems.camera.",) + tuple(f"branches.{b}." for b in BRANCHES if cfg.branch_backbone(b) == "efficientnet_lite0")


def param_groups(net: EcoFusionNet, stage: BranchStage, profile: Profile) -> list[dict]:
    """The stage's trained parameters as optimiser groups, each with the ``lr_scale`` its
    learning rate follows the schedule by: 1 for the parts trained from scratch, and for
    the pretrained ones (:func:`pretrained_prefixes`) what keeps them at
    ``profile.pretrained_lr`` at most."""
    prefixes = tuple(f"branches.{b}." for b in stage.branches) + (("stems.",) if stage.train_stems else ())
    named = [(n, p) for n, p in net.named_parameters() if n.startswith(prefixes)]
    pre = pretrained_prefixes(net.cfg)
    groups = [
        {"params": [p for n, p in named if not n.startswith(pre)], "lr_scale": 1.0},
        {"params": [p for n, p in named if pre and n.startswith(pre)], "lr_scale": min(1.0, profile.pretrained_lr / stage.lr)},
    ]
    return [g for g in groups if g["params"]]


#: Detector steps left out of the rate measurement, then the steps it is measured over.
_RATE_WARMUP_STEPS, _RATE_STEPS = 5, 20


def schedule_steps(step: int, rate: float, elapsed_s: float, stage: BranchStage) -> int:
    """The stage's schedule length: ``step`` steps done in ``elapsed_s``, then ``rate`` steps/s
    for the rest of ``stage.budget_s``, within the stage's step bounds.

    >>> from ecofusion_models.profiles import PROFILES
    >>> det = detector_stages(PROFILES["full"])[0]
    >>> schedule_steps(25, 0.5, 60.0, det)  # 25 + 0.5 * (2400 - 60)
    1195
    >>> schedule_steps(25, 0.5, 3000.0, det)  # over budget already: stop here
    25
    >>> from dataclasses import replace
    >>> fixed = detector_stages(replace(PROFILES["full"], det_steps=1296))[0]
    >>> schedule_steps(25, 0.1, 60.0, fixed), schedule_steps(25, 9.0, 3000.0, fixed)  # whatever the rate
    (1296, 1296)
    """
    left = max(0.0, stage.budget_s - elapsed_s)
    return int(min(stage.max_steps, max(stage.min_steps, step, step + rate * left)))


def _stage_loop(group: parallel.Group, net: EcoFusionNet, frames: list[Frame], profile: Profile, stage: BranchStage, work: Path, state: dict | None) -> None:
    ck_path = work / stage.checkpoint
    groups = param_groups(net, stage, profile)
    params = [p for g in groups for p in g["params"]]
    opt = torch.optim.SGD(groups, lr=stage.lr, momentum=0.9, weight_decay=profile.weight_decay)
    step, total, spent = 0, None, 0.0
    if state is not None:
        opt.load_state_dict(state["opt"])
        step, total, spent = state["step"], state["total"], state["spent_s"]
    salt = stage.seed_offset
    rng = random.Random(profile.seed + salt + step + 100_003 * group.rank)
    if group.world > 1:  # forked workers start from the same torch RNG state: give each its own
        torch.manual_seed(profile.seed + salt + step + 7_919 * group.rank)
    net.train()
    if not stage.train_stems:
        net.stems.eval()  # frozen: no batch-norm statistics move either
    keys = stage.inputs()
    t_start = time.monotonic() - spent
    last_ck = time.monotonic()
    # The step rate is measured after a few warm-up steps: the first ones also pay one-off
    # costs (allocator, a cold page cache), and counting them fixed too short a schedule
    # (measured on a freshly copied cache: 0.35 steps/s over the first 10 steps, about 0.48
    # steady).
    warm_at, warm_t = step + _RATE_WARMUP_STEPS, None
    running: dict[str, float] = {}
    prog = Progress(stage.name, total or stage.max_steps, start=step)

    def checkpoint(done: bool) -> None:
        _atomic_save(
            {"model": net.state_dict(), "opt": opt.state_dict(), "step": step, "total": total, "spent_s": time.monotonic() - t_start,
             "net_cfg": net.cfg.to_dict(), "workers": group.world, "done": done, "running_loss": running, "stage": stage.name},
            ck_path,
        )

    while total is None or step < total:
        if total is None and step == warm_at:
            warm_t = time.monotonic()
        if total is None and warm_t is not None and step >= warm_at + _RATE_STEPS:
            now = time.monotonic()
            rate = (step - warm_at) / (now - warm_t)
            total = group.broadcast_int(schedule_steps(step, rate, now - t_start, stage))
            prog.total = total
            if group.is_main:
                log.info("%s: %.2f steps/s measured (%d frames per step), fixing the schedule at %d steps", stage.name, rate, group.world * profile.batch, total)
        horizon = total or stage.max_steps
        if step < stage.warmup_steps:
            lr = stage.lr * (0.1 + 0.9 * step / stage.warmup_steps)
        else:
            lr = 0.5 * stage.lr * (1 + math.cos(math.pi * min(1.0, (step - stage.warmup_steps) / max(1, horizon - stage.warmup_steps))))
        for g in opt.param_groups:
            g["lr"] = lr * g.get("lr_scale", 1.0)
        batch = [frames[rng.randrange(len(frames))] for _ in range(profile.batch)]
        inputs = {k: v for k, v in batch_inputs(batch).items() if k in keys}
        with (contextlib.nullcontext() if stage.train_stems else torch.no_grad()):
            feats = net.features(inputs)
        loss = torch.zeros(())
        for b in stage.branches:
            tgts = [f.targets[BRANCH_FRAME[b]] for f in batch]
            parts = net.branches[b].losses(net.branch_feats(b, feats), tgts)
            lb = sum(parts.values())
            lv = float(lb.detach())
            running[b] = 0.9 * running.get(b, lv) + 0.1 * lv
            loss = loss + lb
        opt.zero_grad(set_to_none=True)
        if torch.isfinite(loss):
            loss.backward()
        mean_loss = float(group.average_gradients(params, loss.reshape(1))[0])
        if not math.isfinite(mean_loss):
            raise TrainError(f"{stage.name}: loss is {mean_loss} at step {step}")
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
        step += 1
        if group.is_main:
            prog.update(step, f"lr {lr:.4f} loss {mean_loss:.3f} " + " ".join(f"{b}={v:.2f}" for b, v in running.items()))
            if time.monotonic() - last_ck > profile.checkpoint_s:
                checkpoint(False)
                last_ck = time.monotonic()
    if group.is_main:
        prog.update(step, "done", force=True)
        checkpoint(True)


# ----------------------------------------------------------------------------- stage 2


@torch.no_grad()
def calibrate_branches(net: EcoFusionNet, frames: list[Frame], work: Path, max_frames: int | None = None, workers: int = 1) -> dict[str, calibration.PlattFit]:
    """Stage 2: each branch's score map, fitted on ``frames`` (validation); resumes from ``work/calibration.pt``.

    Sets every branch's ``score_calibration`` buffer, so the gate targets, the evaluation
    and the exported graphs all see calibrated scores. ``max_frames`` evenly spaced frames
    at most, on ``workers`` forked processes.
    """
    ck_path = work / "calibration.pt"
    if ck_path.is_file():
        fits = {b: calibration.PlattFit(**d) for b, d in torch.load(ck_path, map_location="cpu", weights_only=False).items()}
        log.info("calibration: loaded %s", ck_path)
    else:
        net.eval()
        for b in BRANCHES:
            net.branches[b].score_calibration.copy_(torch.tensor([1.0, 0.0]))
        frames = spaced(frames, max_frames)

        def chunk(part: list[Frame]) -> list:
            out = []
            prog = Progress("calibration", len(part))
            with torch.no_grad():
                for i, f in enumerate(part):
                    out.append((tg.run_branches(net, net.features(batch_inputs([f])))[0], f.camera_gt()))
                    prog.update(i + 1)
            prog.update(len(part), "done", force=True)
            return out

        pairs = [p for part in parallel.map_chunks(chunk, frames, workers) for p in part]
        fits = calibration.fit_branches(pairs, BRANCHES)
        _atomic_save({b: f.to_dict() for b, f in fits.items()}, ck_path)
    for b, f in fits.items():
        net.branches[b].score_calibration.copy_(torch.tensor([f.a, f.b], dtype=torch.float32))
    return fits


# ----------------------------------------------------------------------------- stage 3


@dataclass
class Targets:
    """Per frame of one split: gate input (resampled features), true losses, branch detections."""

    #: ``[N, 5*width, grid, grid]``: every stem's features in :data:`FEATURES` order, whatever
    #: the gates read (:func:`gate_input` takes their channels)
    gate_in: torch.Tensor
    losses: np.ndarray  # [N, |Φ|]
    dets: list[dict[str, Detections]]
    scenes: list[str]
    gt: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    #: Each frame's sequence; a sequence's frames are consecutive, in time order.
    sequences: list[str] = field(default_factory=list)


def smoothed_losses(t: Targets, k: int) -> np.ndarray:
    """``t.losses`` with each frame's row the mean over the frames at most ``k`` places
    before and after it in the same sequence (fewer at a sequence's ends).

    A frame's true loss is one draw of what its configuration would score in that context
    (which objects a branch happens to find); the gate can only predict the expected value
    from the stem features, and the decision needs no more. Averaging neighbouring frames
    (radar frames come at 4 Hz, so ``k`` 2 spans 1.25 s) takes some of that noise out of
    the target without mixing contexts. ``k`` 0 returns the losses as they are.

    >>> t = Targets(torch.zeros(0), np.array([[0.0], [3.0], [6.0], [9.0]]), [{}] * 4, ["fog"] * 4, sequences=["a", "a", "a", "b"])
    >>> smoothed_losses(t, 1)[:, 0].tolist()
    [1.5, 3.0, 4.5, 9.0]
    """
    if k <= 0 or len(t.losses) == 0:
        return t.losses
    seqs = getattr(t, "sequences", None) or []
    if len(seqs) != len(t.losses):
        raise TrainError(f"gate target smoothing needs each frame's sequence ({len(seqs)} for {len(t.losses)} frames): compute the targets again")
    out = np.empty_like(t.losses)
    start = 0
    for i in range(len(seqs)):
        if seqs[i] != seqs[start]:
            start = i
        end = i + 1
        while end < len(seqs) and end <= i + k and seqs[end] == seqs[i]:
            end += 1
        out[i] = t.losses[max(start, i - k) : end].mean(axis=0)
    return out


def gate_targets(t: Targets, k: int, frame_weight: float = 1.0) -> np.ndarray:
    """What the gates learn to predict per frame: its scene kind's mean loss over ``t`` plus
    ``frame_weight`` times the frame's own deviation from it, the frame's losses smoothed
    over ``k`` frames each side (:func:`smoothed_losses`).

    A gate sees one frame's stem features and has to predict what each configuration is
    expected to score in that context. Over a few calibration sequences per scene kind, the
    part of a frame's loss that differs from its scene kind's mean is mostly which objects
    a branch happened to find there and which sequence it came from, and a gate that fits
    it learns those sequences. Shrinking the target toward the scene kind's mean keeps
    what the features can tell apart (fog from a clear motorway) and damps what they
    cannot. The scene kind is read at training time only; the gate still reads features
    alone. ``frame_weight`` 1 returns :func:`smoothed_losses` unchanged.

    >>> t = Targets(torch.zeros(0), np.array([[0.0], [4.0], [1.0], [3.0]]), [{}] * 4, ["fog", "fog", "city", "city"], sequences=["a", "a", "b", "b"])
    >>> gate_targets(t, 0, 0.25)[:, 0].tolist()
    [1.5, 2.5, 1.75, 2.25]
    >>> gate_targets(t, 0, 1.0)[:, 0].tolist()
    [0.0, 4.0, 1.0, 3.0]
    """
    if not 0.0 <= frame_weight <= 1.0:
        raise TrainError(f"gate target frame weight {frame_weight}: must lie in [0, 1]")
    own = smoothed_losses(t, k)
    if frame_weight == 1.0:
        return own
    scenes = np.asarray(t.scenes)
    if len(scenes) != len(t.losses):
        raise TrainError(f"gate targets toward the scene mean need each frame's scene kind ({len(scenes)} for {len(t.losses)} frames): compute the targets again")
    out = np.empty_like(own)
    for s in np.unique(scenes):
        m = scenes == s
        mean = t.losses[m].mean(axis=0)
        out[m] = mean + frame_weight * (own[m] - mean)
    return out


@torch.no_grad()
def _targets_chunk(net: EcoFusionNet, frames: list[Frame], phi: list[list[int]], what: str) -> tuple:
    """Stage 3 on some frames: gate inputs as NumPy (they travel back from a worker), the rest as is."""
    net.eval()
    gate_in, losses, dets, scenes, gts, seqs = [], [], [], [], [], []
    prog = Progress(f"targets[{what}]", len(frames))
    for i, f in enumerate(frames):
        feats = net.features(batch_inputs([f]))
        gate_in.append(resample([feats[k] for k in FEATURES], net.cfg.gate_grid)[0].numpy())
        d = tg.run_branches(net, feats)[0]
        gt = f.camera_gt()
        losses.append(tg.configuration_losses(d, gt[0], gt[1], gt[2], phi))
        dets.append(d)
        scenes.append(f.scene)
        gts.append(gt)
        seqs.append(f.sequence)
        prog.update(i + 1)
    prog.update(len(frames), "done", force=True)
    return gate_in, losses, dets, scenes, gts, seqs


@torch.no_grad()
def compute_targets(net: EcoFusionNet, frames: list[Frame], phi: list[list[int]], what: str, workers: int = 1) -> Targets:
    """Stage 3 for one split, on ``workers`` forked processes (:func:`ecofusion_models.parallel.map_chunks`)."""
    if not frames:
        return Targets(torch.zeros(0), np.zeros((0, len(phi)), np.float32), [], [], [])
    parts = parallel.map_chunks(lambda chunk: _targets_chunk(net, chunk, phi, what), frames, workers)
    gate_in, losses, dets, scenes, gts, seqs = ([x for p in parts for x in p[j]] for j in range(6))
    return Targets(
        gate_in=torch.from_numpy(np.stack(gate_in)),
        losses=np.stack(losses),
        dets=dets,
        scenes=scenes,
        gt=gts,
        sequences=seqs,
    )


# ----------------------------------------------------------------------------- stage 4


def sensor_masks(phi: list[list[int]]) -> dict[str, torch.Tensor]:
    """Per gateable sensor, ``bool [|Φ|]``: which configurations need it."""
    return {s: torch.tensor([s in mf.configuration_sensors(c) for c in phi]) for s in ("radar", "lidar")}


def feature_channels(width: int | NetConfig, keys: Sequence[str] = tuple(FEATURES)) -> dict[str, slice]:
    """Channel range of each feature key in a concatenated gate input of ``keys``: every
    feature ``width`` channels, or each its own (:meth:`NetConfig.feature_channels`) for a config.

    >>> feature_channels(4, ("radar", "lidar_bev"))
    {'radar': slice(0, 4, None), 'lidar_bev': slice(4, 8, None)}
    >>> feature_channels(NetConfig(width=4, camera_backbone="efficientnet_lite0"), ("camera_right", "radar"))
    {'camera_right': slice(0, 16, None), 'radar': slice(16, 20, None)}
    """
    out, at = {}, 0
    for k in keys:
        c = width.feature_channels(k) if isinstance(width, NetConfig) else width
        out[k] = slice(at, at + c)
        at += c
    return out


def gate_input(t: Targets, cfg: NetConfig) -> torch.Tensor:
    """The channels of ``t.gate_in`` (every feature key, :data:`FEATURES` order) that the
    gates of ``cfg`` read (``cfg.gate_features``, in order).

    Targets keep every stem's resampled features, so one cached targets file serves gates
    of any input choice.
    """
    if len(t.gate_in) == 0:
        return t.gate_in
    ch = feature_channels(cfg)
    want = ch[list(FEATURES)[-1]].stop
    if t.gate_in.shape[1] != want:
        raise TrainError(f"targets: gate input has {t.gate_in.shape[1]} channels, expected {want} (every stem's features, {cfg.camera_backbone} cameras)")
    return torch.cat([t.gate_in[:, ch[k]] for k in cfg.gate_features], dim=1)


def sensor_dropout(
    x: torch.Tensor,
    valid: torch.Tensor,
    width: int | NetConfig,
    masks: dict[str, torch.Tensor],
    p: float,
    rng: torch.Generator,
    features: Sequence[str] = tuple(FEATURES),
) -> tuple[torch.Tensor, torch.Tensor]:
    """Zeroes radar and/or lidar features of random samples (``x`` holds the keys
    ``features``, in order, each ``width`` channels or as a config says); returns inputs
    and the loss mask."""
    x = x.clone()
    valid = valid.clone()
    ch = feature_channels(width, features)
    keys = {s: [k for k in features if FEATURES[k][1] == s] for s in ("radar", "lidar")}
    for i in range(x.shape[0]):
        if float(torch.rand((), generator=rng)) >= p:
            continue
        choice = int(torch.randint(1, 4, (), generator=rng))  # 1 radar, 2 lidar, 3 both
        for bit, sensor in ((1, "radar"), (2, "lidar")):
            if choice & bit:
                for k in keys[sensor]:
                    x[i, ch[k]] = 0
                valid[i] &= ~masks[sensor]
    return x, valid


def train_gates(net: EcoFusionNet, train_t: Targets, phi: list[list[int]], profile: Profile, work: Path) -> EcoFusionNet:
    """Stage 4: deep and attention gates, masked smooth-L1 on the true losses."""
    ck_path = work / "gates.pt"
    if ck_path.is_file():
        ck = torch.load(ck_path, map_location="cpu", weights_only=False)
        if ck.get("done"):
            net.gates.load_state_dict(ck["gates"])
            log.info("gates: %s is complete, skipping", ck_path)
            return net
    if len(train_t.losses) == 0:
        raise TrainError("gates: no training targets")
    masks = sensor_masks(phi)
    x_all = gate_input(train_t, net.cfg)
    y_all = torch.from_numpy(gate_targets(train_t, profile.gate_target_smoothing, profile.gate_target_frame_weight)).float()
    n = x_all.shape[0]
    for kind in ("deep", "attention"):
        gate = net.gates[kind]
        gate.train()
        if profile.gate_standardise:
            with torch.no_grad():
                gate.in_mean.copy_(x_all.float().mean(dim=(0, 2, 3)))
                gate.in_std.copy_(x_all.float().std(dim=(0, 2, 3)).clamp(min=1e-3))
                gate.fc.bias.copy_(y_all.mean(dim=0))
        opt = torch.optim.AdamW(gate.parameters(), lr=profile.gate_lr, weight_decay=profile.gate_weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=profile.gate_epochs)
        g = torch.Generator().manual_seed(profile.seed + (0 if kind == "deep" else 1))
        prog = Progress(f"gate[{kind}]", profile.gate_epochs, every_s=5.0)
        for ep in range(profile.gate_epochs):
            perm = torch.randperm(n, generator=g)
            tot = 0.0
            for s in range(0, n, profile.gate_batch):
                idx = perm[s : s + profile.gate_batch]
                x, valid = sensor_dropout(
                    x_all[idx], torch.ones(len(idx), len(phi), dtype=torch.bool), net.cfg, masks, profile.sensor_dropout, g, net.cfg.gate_features
                )
                pred = gate.trunk(x)
                err = torch.nn.functional.smooth_l1_loss(pred, y_all[idx], reduction="none", beta=0.5)
                loss = (err * valid).sum() / valid.sum().clamp(min=1)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                tot += float(loss.detach()) * len(idx)
            sched.step()
            prog.update(ep + 1, f"loss {tot / n:.4f}")
        prog.update(profile.gate_epochs, "done", force=True)
        gate.eval()
    _atomic_save({"gates": net.gates.state_dict(), "done": True}, ck_path)
    return net


@torch.no_grad()
def predict_losses(net: EcoFusionNet, t: Targets, kind: str) -> np.ndarray:
    """Gate ``kind``'s predictions for every frame of ``t``."""
    if len(t.losses) == 0:
        return np.zeros_like(t.losses)
    return net.gates[kind].eval().trunk(gate_input(t, net.cfg)).numpy()


# ----------------------------------------------------------------------------- stage 5


def knowledge_table(t: Targets, fallback: Targets | None = None) -> tuple[dict[str, int], dict[str, list[float]]]:
    """Per scene kind: the configuration with the lowest mean loss, and the mean losses.

    Scenes without validation frames fall back to ``fallback`` (training frames).
    """
    table: dict[str, int] = {}
    rows: dict[str, list[float]] = {}
    for src in (t, fallback):
        if src is None:
            continue
        scenes = np.array(src.scenes)
        for s in mf.SCENES:
            if s in rows:
                continue
            m = scenes == s
            if m.any():
                mean = src.losses[m].mean(axis=0)
                rows[s] = [float(v) for v in mean]
                table[s] = int(np.argmin(mean))
    return table, rows


def _config_dets(t: Targets, config: list[int]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each frame's fused output of ``config``. A one-branch configuration goes through weighted
    boxes fusion too, as the service and ``ecofusion eval`` fuse it and as the gate targets
    score it: fusion merges a branch's overlapping boxes of one class, which moves its mAP."""
    out = []
    for d in t.dets:
        f = tg.fuse(d, config)
        out.append((f.boxes, f.scores, f.labels))
    return out


def spearman(pred: np.ndarray, true: np.ndarray) -> dict:
    """Spearman's rho, pooled over (frame, configuration) and mean per frame."""
    from scipy.stats import spearmanr

    if pred.size < 3 or np.std(true) == 0 or np.std(pred) == 0:
        return {"pooled": float("nan"), "per_frame_mean": float("nan")}
    pooled = float(spearmanr(pred.reshape(-1), true.reshape(-1)).statistic)
    per = [spearmanr(p, y).statistic for p, y in zip(pred, true) if np.std(y) > 0 and np.std(p) > 0]
    return {"pooled": pooled, "per_frame_mean": float(np.nanmean(per)) if per else float("nan")}


def configuration_energy(config: list[int], profile: dict | None = None, stems_ran: Sequence[str] = ()) -> float:
    """E(φ) on the px2 profile: the stems φ's branches need (each feature once) plus its branches.

    ``stems_ran``: feature keys whose stems ran before the decision (a learned gate's
    inputs); they count once, whether φ needs them or not, as ``ecofusion eval`` counts them.
    """
    from .nets import BRANCH_INPUTS

    p = profile or mf.px2_energy()
    keys = sorted({k for b in config for k in BRANCH_INPUTS[BRANCHES[b]]} | set(stems_ran))  # a fixed order: float sums repeat
    return float(sum(p["stems"][FEATURES[k][0]]["energy_j"] for k in keys) + sum(p["branches"][BRANCHES[b]]["energy_j"] for b in config))


def gate_predictions(net: EcoFusionNet, t: Targets) -> dict[str, np.ndarray]:
    """Both learned gates' predicted losses ``[N, |Φ|]`` for every frame of ``t``."""
    return {kind: predict_losses(net, t, kind) for kind in ("deep", "attention")}


def selection_metrics(
    gates: dict[str, np.ndarray],
    t: Targets,
    phi: list[list[int]],
    gamma: float = GAMMA,
    lambda_e: float = LAMBDA_E,
    gate_features: Sequence[str] = tuple(FEATURES),
) -> dict:
    """What EcoFusion would run on the test frames with each gate (its predicted losses in ``gates``): mAP, true loss, energy.

    ``mean_energy_j`` is E(φ*) alone; a learned gate's ``mean_energy_run_j`` adds the stems it
    ran first (``gate_features``) that φ* does not need: what the service spends.
    """
    energy = np.array([configuration_energy(c) for c in phi])
    energy_run = np.array([configuration_energy(c, stems_ran=gate_features) for c in phi])
    preds = {
        "attention": gates["attention"],
        "deep": gates["deep"],
        "loss_based": t.losses,
    }
    out = {
        "gamma": gamma,
        "lambda_e": lambda_e,
        "energy_note": "px2 J per frame: stems the chosen branches need + the branches (mean_energy_run_j: + the gate's other stems)",
        "gate_features": list(gate_features),
    }
    for name, pred in preds.items():
        chosen = select(pred, energy, gamma, lambda_e)
        dets = []
        for d, c in zip(t.dets, chosen):
            f = tg.fuse(d, phi[c])  # one branch too, as the service fuses it
            dets.append((f.boxes, f.scores, f.labels))
        out[name] = {
            "map": evaluate.voc_map(dets, t.gt)["map"],
            "mean_loss": float(t.losses[np.arange(len(chosen)), chosen].mean()),
            "mean_energy_j": float(energy[chosen].mean()),
            "mean_energy_run_j": float((energy if name == "loss_based" else energy_run)[chosen].mean()),
            "most_chosen": [phi[int(c)] for c in np.bincount(chosen, minlength=len(phi)).argsort()[::-1][:3]],
        }
    li = mf.configuration_index(mf.LATE_FUSION)
    out["late_fusion"] = {"mean_loss": float(t.losses[:, li].mean()), "mean_energy_j": float(energy[li])}
    return out


#: The single-sensor branches the issue's premise compares per scene kind.
PREMISE_BRANCHES: tuple[str, ...] = ("radar", "camera_left", "camera_right", "lidar")


def _best(row: dict[str, float], among: Sequence[str]) -> str:
    """The branch of ``among`` with the highest figure in ``row`` (NaN counts as lowest).

    >>> _best({"radar": 0.57, "camera_left": 0.85, "lidar": float("nan")}, ("radar", "camera_left", "lidar"))
    'camera_left'
    """
    return max(among, key=lambda b: row[b] if not math.isnan(row[b]) else -1.0)


def evaluate_split(gates: dict[str, np.ndarray], t: Targets, phi: list[list[int]], gate_features: Sequence[str] = tuple(FEATURES)) -> dict:
    """Test-split metrics: mAP per branch and late fusion, per scene, gate correlation.

    ``gates``: each learned gate's predicted losses on ``t`` (:func:`gate_predictions`, or
    the exported gates' outputs when a pack is re-scored).
    """
    late = mf.LATE_FUSION
    singles = {b: [i] for i, b in enumerate(BRANCHES)}
    metrics: dict = {"map_implementation": evaluate.IMPLEMENTATION, "frames": len(t.dets)}
    metrics["map_branch"] = {b: evaluate.voc_map(_config_dets(t, c), t.gt)["map"] for b, c in singles.items()}
    late_voc = evaluate.voc_map(_config_dets(t, late), t.gt)
    metrics["map_late_fusion"] = late_voc["map"]
    # mAP is the mean over classes: say which classes hold it down
    metrics["ap_late_fusion_per_class"] = {
        mf.CLASSES[c - 1]: {"ap": late_voc["ap"].get(c, float("nan")), "n_gt": late_voc["n_gt"][c]} for c in late_voc["n_gt"]
    }
    per_scene: dict[str, dict] = {}
    scenes = np.array(t.scenes)
    li = mf.configuration_index(late)
    for s in sorted(set(t.scenes)):
        idx = np.where(scenes == s)[0]
        sub = Targets(t.gate_in[idx] if len(t.gate_in) else t.gate_in, t.losses[idx], [t.dets[i] for i in idx], [t.scenes[i] for i in idx], [t.gt[i] for i in idx])
        voc = {b: evaluate.voc_map(_config_dets(sub, c), sub.gt) for b, c in singles.items()}
        row = {b: r["map"] for b, r in voc.items()}
        row["late_fusion"] = evaluate.voc_map(_config_dets(sub, late), sub.gt)["map"]
        # every configuration is scored on the same ground truth, so one result names the sparse classes
        sparse = evaluate.sparse_classes(voc["radar"])
        supported = {b: evaluate.supported_map(r) for b, r in voc.items()}
        loss = {b: float(sub.losses[:, mf.configuration_index(c)].mean()) for b, c in singles.items()}
        loss["late_fusion"] = float(sub.losses[:, li].mean())
        best = int(np.argmin(sub.losses.mean(axis=0)))
        per_scene[s] = {
            "frames": len(idx),
            "map": row,
            "mean_loss": loss,
            "best_configuration": phi[best],
            "best_branch_by_map": _best(row, list(singles)),
            "sparse_classes": {mf.CLASSES[c - 1]: n for c, n in sparse.items()},
            "map_supported": supported,
            "best_sensor_by_map": _best(row, PREMISE_BRANCHES),
            "best_sensor_by_supported_map": _best(supported, PREMISE_BRANCHES),
        }
    metrics["per_scene"] = per_scene
    for kind in ("deep", "attention"):
        metrics[f"gate_{kind}_spearman"] = spearman(gates[kind], t.losses)
    if len(t.losses):
        metrics["ecofusion_selection"] = selection_metrics(gates, t, phi, gate_features=gate_features)
    metrics["loss_late_fusion_mean"] = float(t.losses[:, li].mean()) if len(t.losses) else float("nan")
    metrics["loss_oracle_mean"] = float(t.losses.min(axis=1).mean()) if len(t.losses) else float("nan")
    return metrics


def _f(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def _support_markdown(per_scene: dict) -> list[str]:
    """The single-sensor premise per scene, with and without the scene's sparse classes.

    Empty for metrics written before the split reported its class support.
    """
    rows = [(s, r) for s, r in per_scene.items() if "map_supported" in r]
    if not rows:
        return []
    lines = [
        "",
        f"The premise among the single-sensor branches, and how much it rests on sparse classes: mAP is the mean "
        f"over the classes a scene holds, so a class with a handful of boxes weighs as much as its cars. "
        f"Each cell: mAP / mAP over the classes with at least {evaluate.MIN_SUPPORT} ground-truth boxes in the scene.",
        "",
        "| scene | sparse classes (boxes) | " + " | ".join(PREMISE_BRANCHES) + " | best | best without sparse classes |",
        "|---|---|" + "---|" * len(PREMISE_BRANCHES) + "---|---|",
    ]
    for s, r in rows:
        sparse = ", ".join(f"{c} ({n})" for c, n in r["sparse_classes"].items()) or "none"
        cells = [f"{_f(r['map'][b])} / {_f(r['map_supported'][b])}" for b in PREMISE_BRANCHES]
        same = r["best_sensor_by_map"] == r["best_sensor_by_supported_map"]
        lines.append(
            f"| {s} | {sparse} | " + " | ".join(cells) + f" | {r['best_sensor_by_map']} | {r['best_sensor_by_supported_map']}{'' if same else ' (differs)'} |"
        )
    return lines


def per_scene_markdown(metrics: dict) -> str:
    """The per-scene table committed with the pack (``SCENES.md``)."""
    cols = list(BRANCHES) + ["late_fusion"]
    lines = [
        "# Per-scene results on held-out test sequences",
        "",
        f"mAP@0.5 in the right camera's frame ({metrics['map_implementation']}); "
        "each cell: mAP / mean fusion loss. Best single branch per row in bold.",
        "",
        "| scene | frames | " + " | ".join(cols) + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    for s, r in metrics["per_scene"].items():
        best = r["best_branch_by_map"]
        cells = []
        for c in cols:
            cell = f"{_f(r['map'][c])} / {_f(r['mean_loss'][c])}"
            cells.append(f"**{cell}**" if c == best else cell)
        lines.append(f"| {s} | {r['frames']} | " + " | ".join(cells) + " |")
    lines += _support_markdown(metrics["per_scene"])
    lines.append("")
    lines.append("All test frames: " + ", ".join(f"{b} {_f(v)}" for b, v in metrics["map_branch"].items()) + f", late fusion {_f(metrics['map_late_fusion'])}.")
    per_class = metrics.get("ap_late_fusion_per_class")
    if per_class:
        lines.append("Late fusion AP per class (ground-truth boxes): " + ", ".join(f"{c} {_f(r['ap'])} ({r['n_gt']})" for c, r in per_class.items()) + ".")
    for kind in ("deep", "attention"):
        r = metrics[f"gate_{kind}_spearman"]
        lines.append(f"Gate `{kind}` Spearman rho vs true loss: pooled {_f(r['pooled'])}, mean per frame {_f(r['per_frame_mean'])}.")
    sel = metrics.get("ecofusion_selection")
    if sel:
        lines += [
            "",
            f"EcoFusion selection on the same frames (gamma {sel['gamma']}, lambda_E {sel['lambda_e']}; {sel['energy_note']}):",
            "",
            "| gate | mAP | mean fusion loss | mean energy (J) | with the gate's stems (J) |",
            "|---|---|---|---|---|",
        ]
        for g in ("attention", "deep", "loss_based"):
            r = sel[g]
            lines.append(f"| {g} | {_f(r['map'])} | {_f(r['mean_loss'])} | {_f(r['mean_energy_j'])} | {_f(r.get('mean_energy_run_j'))} |")
        lf = sel["late_fusion"]
        lines.append(f"| late fusion (no gate) | {_f(metrics['map_late_fusion'])} | {_f(lf['mean_loss'])} | {_f(lf['mean_energy_j'])} | {_f(lf['mean_energy_j'])} |")
        if sel.get("gate_features"):
            lines.append("")
            lines.append(f"The learned gates read the stems of {', '.join(f'`{k}`' for k in sel['gate_features'])}, which run before the gate decides.")
    return "\n".join(lines) + "\n"


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return None if math.isnan(float(o)) else float(o)
    if isinstance(o, np.integer):
        return int(o)
    return o


class StageTimes:
    """Wall-clock seconds per stage, kept in the work folder so a resumed run reports the
    time each stage took when it ran, not the moment it took to load its checkpoint.

    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "timing.json"
    >>> StageTimes(path).record("targets", 331.96)
    >>> t = StageTimes(path)  # a later, resumed run
    >>> with t.stage("targets", cached=True):
    ...     pass  # loads the checkpoint: the recorded time stands
    >>> t.as_dict()
    {'targets': 332.0}
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.seconds: dict[str, float] = json.loads(path.read_text()) if path.is_file() else {}

    def record(self, name: str, seconds: float) -> None:
        """Sets ``name``'s time and saves the ledger."""
        self.seconds[name] = round(float(seconds), 1)
        self.path.write_text(json.dumps(self.seconds, indent=1) + "\n")

    def add(self, name: str, seconds: float) -> None:
        """Adds to ``name``'s time (a stage that resumes where a cut-off run stopped) and saves."""
        self.record(name, self.seconds.get(name, 0.0) + float(seconds))

    @contextlib.contextmanager
    def stage(self, name: str, cached: bool):
        """Times the block as ``name`` unless ``cached`` (the stage only loads its checkpoint;
        a ledger without the stage, from before it existed, then leaves its time out)."""
        t = time.monotonic()
        yield
        if not cached:
            self.record(name, time.monotonic() - t)

    def as_dict(self) -> dict[str, float]:
        """Stage -> seconds."""
        return dict(self.seconds)


def run_pipeline(
    splits: dict[str, list[Frame]],
    profile: Profile,
    work: Path,
    out: Path,
    *,
    fixture: Callable[[], tuple[dict[str, np.ndarray], dict]],
    provenance: dict,
) -> dict:
    """All stages; writes the pack into ``out`` and returns its manifest."""
    work.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(profile.seed)
    phi = mf.all_configurations()
    net = EcoFusionNet(profile.net, n_configs=len(phi))
    t0 = time.monotonic()
    times = StageTimes(work / "timing.json")
    log.info("frames: %s", {k: len(v) for k, v in splits.items()})
    net = train_detectors(net, splits["train"], profile, work)
    steps = {}
    for stage in detector_stages(profile):  # each checkpoint carries its time over resumes
        ck = torch.load(work / stage.checkpoint, map_location="cpu", weights_only=False)
        times.record("detectors" if stage.name == "det" else stage.name, ck["spent_s"])
        steps[stage.name] = ck["step"]

    if profile.score_calibration:
        with times.stage("calibration", cached=(work / "calibration.pt").is_file()):
            fits = calibrate_branches(net, splits.get("val") or splits["train"], work, profile.calibration_frames, profile.target_workers)
    else:
        fits = {}

    tpath = work / "targets.pt"
    cached = tpath.is_file()
    with times.stage("targets", cached=cached):
        if cached:
            targets = torch.load(tpath, map_location="cpu", weights_only=False)
            log.info("targets: loaded %s", tpath)
        else:
            targets = {}
            # The gates learn from the validation frames, which the detectors never saw
            # (on their own training frames the branches' losses are far lower than on
            # any new frame); the training frames are scored only when there is no
            # validation split.
            scored = ("val", "test") if splits.get("val") else ("train", "val", "test")
            for split in ("train", "val", "test"):
                frames = spaced(splits.get(split, []) if split in scored else [], profile.target_frames)
                targets[split] = compute_targets(net, frames, phi, split, workers=profile.target_workers)
            _atomic_save(targets, tpath)

    gate_train = targets["val"] if len(targets["val"].dets) else targets["train"]
    with times.stage("gates", cached=(work / "gates.pt").is_file()):
        net = train_gates(net, gate_train, phi, profile, work)
    knowledge, knowledge_losses = knowledge_table(targets["val"], targets["train"])
    test = targets["test"] if len(targets["test"].dets) else targets["val"]
    metrics = evaluate_split(gate_predictions(net, test), test, phi, gate_features=net.cfg.gate_features)
    metrics["split_frames"] = {k: len(v) for k, v in splits.items()}
    metrics["timing_s"] = {**times.as_dict(), "this_run_before_export": round(time.monotonic() - t0, 1)}
    metrics["det_steps"] = steps["det"]
    if "camera" in steps:
        metrics["camera_steps"] = steps["camera"]
    metrics["det_batch"] = profile.batch
    metrics["det_workers"] = ck.get("workers", 1)
    if fits:
        metrics["score_calibration"] = {b: f.to_dict() for b, f in fits.items()}
    metrics = _jsonable(metrics)
    _atomic_save({"model": net.state_dict(), "net_cfg": net.cfg.to_dict(), "n_configs": len(phi)}, work / "final.pt")
    (work / "metrics.json").write_text(json.dumps(metrics, indent=1) + "\n")
    log.info("metrics: late fusion mAP %s, branches %s", metrics["map_late_fusion"], metrics["map_branch"])

    from .export import write_pack

    inputs, fixture_desc = fixture()
    prov = {**provenance, "profile": profile.name, "metrics": metrics}
    m = write_pack(
        net,
        out,
        name=f"ecofusion-{profile.name}",
        knowledge={s: int(v) for s, v in knowledge.items()},
        knowledge_losses=knowledge_losses,
        provenance=prov,
        fixture_inputs=inputs,
        fixture=fixture_desc,
        configurations=phi,
    )
    (out / "SCENES.md").write_text(per_scene_markdown(metrics))
    from . import parity

    problems = parity.check_pack(out)
    if problems:
        raise TrainError("parity failed after export:\n" + "\n".join(problems))
    log.info("pack written to %s (parity holds)", out)
    return m
