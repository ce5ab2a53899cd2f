"""Training profiles: how much data, how many steps, which widths.

``smoke`` proves the pipeline end to end in under 3 minutes on 2 cores (random-quality
weights); ``full`` builds the reference pack, data generation included, within the
150-minute budget on 2 cores. Detector training
is budgeted in wall-clock seconds: after a short warm-up the step count is fixed from the
measured throughput, so the cosine schedule ends when the budget does (and a resumed run
keeps the step count it fixed).

>>> PROFILES["smoke"].det_budget_s < PROFILES["full"].det_budget_s
True
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from .dataplan import DataPlan
from .nets import NetConfig


@dataclass(frozen=True)
class Profile:
    """One training profile."""

    name: str
    #: The sequences to simulate, by purpose (:mod:`ecofusion_models.dataplan`).
    data: DataPlan
    #: Network widths and resolutions.
    net: NetConfig = field(default_factory=NetConfig)
    #: Detector (stems + branches) training: wall-clock budget, step cap, batch size.
    det_budget_s: float = 60.0
    det_max_steps: int = 100_000
    det_min_steps: int = 10
    #: A fixed step count for the ``det`` / ``camera`` stage instead of one fixed from the
    #: measured step rate and the budget (0): a pack's schedules then do not depend on the
    #: machine's speed on the day (``cli train --det-steps / --camera-steps``).
    det_steps: int = 0
    camera_steps: int = 0
    batch: int = 4
    #: The ``camera`` stage after ``det`` (:func:`ecofusion_models.train.detector_stages`):
    #: the camera-frame branches alone on the frozen stems; 0 leaves it out.
    camera_budget_s: float = 0.0
    camera_lr: float = 0.01
    camera_warmup_steps: int = 20
    #: Data-parallel detector processes (:mod:`ecofusion_models.parallel`), each with its own batch.
    det_workers: int = 1
    #: Fit each branch's score map on the validation frames (:mod:`ecofusion_models.calibration`).
    score_calibration: bool = False
    lr: float = 0.02
    #: Peak learning rate, in any detector stage, of the parts that start from pretrained
    #: weights (a Lite0 camera stem and branches, :attr:`NetConfig.camera_backbone`): the
    #: rate they were measured at. At the detector stage's 0.02 the smoke run's first steps
    #: killed a Lite0 branch's RoI head (every RoI then scores alike), and a batch-normed
    #: pyramid, which kept it alive, scored 0.190 against 0.284 (models/README.md).
    pretrained_lr: float = 0.01
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    #: Frames per split the gate targets are computed on (``None``: all).
    target_frames: int | None = None
    #: Validation frames the score maps are fitted on (``None``: all).
    calibration_frames: int | None = None
    #: Forked processes the gate targets are computed on (:func:`ecofusion_models.parallel.map_chunks`).
    target_workers: int = 1
    #: Forked processes the data plan is simulated and cached on (:func:`ecofusion_models.dataplan.prepare`).
    data_workers: int = 1
    #: Gate training epochs and batch size.
    gate_epochs: int = 40
    gate_batch: int = 32
    gate_lr: float = 1e-3
    #: AdamW weight decay of the gates.
    gate_weight_decay: float = 0.0
    #: Standardise the gates' input per channel (statistics of the training frames) and
    #: start the output layer's bias at the mean training loss of each configuration.
    gate_standardise: bool = False
    #: Frames each side, within a sequence, whose true losses are averaged into a frame's
    #: gate target (:func:`ecofusion_models.train.smoothed_losses`; 0: none).
    gate_target_smoothing: int = 0
    #: Weight of a frame's own (smoothed) losses in its gate target against its scene kind's
    #: mean loss over the gate's training frames (:func:`ecofusion_models.train.gate_targets`;
    #: 1: the frame's losses alone, 0: the scene kind's mean alone).
    gate_target_frame_weight: float = 1.0
    #: Probability that a gate training sample has some radar/lidar features zeroed.
    sensor_dropout: float = 0.5
    #: Checkpoint interval, seconds.
    checkpoint_s: float = 60.0
    seed: int = 0

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        d = asdict(self)
        d["data"] = self.data.to_dict()
        return d


PROFILES: dict[str, Profile] = {
    "smoke": Profile(
        name="smoke",
        data=DataPlan(train=1, calib=1, test=1, seconds=1.0, seed=7, keep_raw=("train", "calib", "test")),
        # the reference pack's camera backbone, so CI trains, exports and serves it
        net=NetConfig(width=8, head_channels=8, representation=64, camera_backbone="efficientnet_lite0"),
        det_budget_s=35.0,
        det_min_steps=8,
        camera_budget_s=10.0,
        camera_warmup_steps=2,
        batch=2,
        # data-parallel detectors, which the reference pack does not use, so CI runs them
        det_workers=2,
        score_calibration=True,
        target_workers=2,
        data_workers=2,
        warmup_steps=5,
        target_frames=12,
        gate_epochs=5,
        # the full profile's targets shrunk toward the scene kinds' means, so CI trains on them
        gate_target_frame_weight=0.25,
        gate_weight_decay=0.05,
        gate_standardise=True,
        checkpoint_s=15.0,
    ),
    "full": Profile(
        name="full",
        # 20 detector-training sequences per scene kind (7680 frames, ten times the last
        # pack's 768), 4 for score calibration, gate targets and the knowledge table,
        # 3 held out; 12 s each
        data=DataPlan(train=20, calib=4, test=3, seconds=12.0, seed=1),
        # the camera stem and the single-camera branches start from EfficientNet-Lite0's
        # ImageNet weights: trained for the same 20 minutes on one core, camera_right alone
        # scored held-out mAP 0.284 so, 0.155 in the ResNet layout from scratch
        # (models/README.md, "A pretrained camera backbone")
        net=NetConfig(camera_backbone="efficientnet_lite0"),
        # 40 minutes: the whole run (data, detectors, calibration, targets, gates, export)
        # then fits a 150-minute budget with room for a loaded machine; the previous
        # pack's 60 minutes made 840 steps with the costlier stride-2 camera heads
        det_budget_s=40 * 60.0,
        # then 30 minutes for the camera-frame branches alone: after the joint 40 minutes
        # their losses were still falling (camera_left 1.38 at step 153, 1.15 at 531) while
        # the BEV branches' had levelled off at 0.43 to 0.57, and after 20 minutes of this
        # stage they still were (camera_left 1.11 -> 1.06 over its second half)
        camera_budget_s=30 * 60.0,
        # two single-threaded data-parallel processes train 1.7x the samples per second
        # of one with two threads (models/README.md); with ten times the frames the run
        # is short of samples, not of frames
        batch=4,
        det_workers=2,
        warmup_steps=100,
        score_calibration=True,
        calibration_frames=768,
        # gate targets on all 1536 validation frames (1024 before: the gates scored
        # within-frame Spearman 0.53 and EcoFusion sat 0.04 mAP under late fusion at
        # 56 % of its energy, where the loss-based oracle beat it at 36 %); about
        # 6 minutes more than 1024
        target_frames=None,
        target_workers=2,
        data_workers=2,
        # 20 epochs on targets smoothed over +-4 radar frames (+-1 s) of the same sequence:
        # in 4-fold cross-validation over the calibration sequences (models/README.md,
        # "Gate inputs and targets") the attention gate's mAP rose 0.688 to 0.696 and its
        # within-frame Spearman 0.53 to 0.61 against 60 epochs on the raw targets, which
        # it fitted to a training loss of 0.03 (it learned each frame's draw)
        gate_epochs=20,
        gate_target_smoothing=4,
        # a frame's target is its scene kind's mean loss plus a quarter of its own smoothed
        # deviation from it: in the same 4-fold cross-validation on the committed pack's
        # calibration targets (models/README.md, "Gate targets shrunk toward the scene's
        # mean") the attention gate's mAP rose 0.727 to 0.744 and its within-frame Spearman
        # 0.45 to 0.48 against the frame's own smoothed losses (weight 1); weight 0 and 0.5
        # scored 0.742 and 0.735
        gate_target_frame_weight=0.25,
        gate_weight_decay=0.05,
        gate_standardise=True,
    ),
}
