"""The EcoFusion networks: stems, the seven branches, the gates, and how they connect.

Feature keys name a stem applied to a sensor (``camera_left`` = camera stem on the left
camera, ``lidar_bev`` = lidar BEV stem on the lidar, ...). Branch and gate inputs are lists
of those keys, in graph-input order, matching ``shared-types/src/manifest.rs``.

>>> cfg = NetConfig(width=8, camera_hw=(94, 168), bev_hw=(101, 101))
>>> net = EcoFusionNet(cfg)
>>> [b for b in BRANCHES]
['radar', 'camera_left', 'camera_right', 'lidar', 'camera_both', 'camera_lidar', 'radar_lidar']
>>> BRANCH_INPUTS["radar_lidar"]
('radar', 'lidar_bev')
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from .branches import NUM_CLASSES, BoxHead, BranchGeometry, DetBranch, ExportBranch
from .gates import AttentionGate, DeepGate, ExportGate, resample
from .lite0 import LAYER_CHANNELS as LITE0_LAYER_CHANNELS, STEM_CHANNELS as LITE0_STEM_CHANNELS, Lite0WeightsError
from .stems import CameraLite0Stem, NativeStem, Stem, StemGeometry, resize_normalise
from .. import preprocess as _pp

#: The seven branches in manifest index order (``ecofusion_types::Branch``).
BRANCHES: tuple[str, ...] = (
    "radar",
    "camera_left",
    "camera_right",
    "lidar",
    "camera_both",
    "camera_lidar",
    "radar_lidar",
)

#: Stem kinds (``ecofusion_types::manifest::StemKind``).
STEMS: tuple[str, ...] = ("camera", "radar", "lidar_bev", "lidar_forward")

#: Feature key -> (stem kind, sensor), in a fixed order (gate inputs follow it).
FEATURES: dict[str, tuple[str, str]] = {
    "camera_left": ("camera", "camera_left"),
    "camera_right": ("camera", "camera_right"),
    "radar": ("radar", "radar"),
    "lidar_bev": ("lidar_bev", "lidar"),
    "lidar_forward": ("lidar_forward", "lidar"),
}

#: Branch -> the feature keys it consumes, in graph-input order.
BRANCH_INPUTS: dict[str, tuple[str, ...]] = {
    "radar": ("radar",),
    "camera_left": ("camera_left",),
    "camera_right": ("camera_right",),
    "lidar": ("lidar_bev",),
    "camera_both": ("camera_left", "camera_right"),
    "camera_lidar": ("camera_right", "lidar_forward"),
    "radar_lidar": ("radar", "lidar_bev"),
}

#: Branch -> its frame (``ecofusion_types::BranchFrame``).
BRANCH_FRAME: dict[str, str] = {b: ("bev" if b in ("radar", "lidar", "radar_lidar") else "camera_right") for b in BRANCHES}

#: Branch -> the sensors it needs (``ecofusion_types::Branch::sensors``).
BRANCH_SENSORS: dict[str, tuple[str, ...]] = {
    b: tuple(dict.fromkeys(FEATURES[k][1] for k in BRANCH_INPUTS[b])) for b in BRANCHES
}

#: The feature keys the learned gates read by default: one camera, the radar and the lidar
#: BEV. The left camera is the right one's stereo twin and the lidar forward image holds
#: the same points as the BEV, so neither tells the gate a context the other does not,
#: and a gate that reads three stems costs three stem runs before it decides, not five
#: (``models/README.md``, "Gate inputs and targets"). Packs from before the choice read all five.
GATE_FEATURES: tuple[str, ...] = ("camera_right", "radar", "lidar_bev")

#: Camera backbones (:attr:`NetConfig.camera_backbone`): the ResNet-18 layout from scratch, or
#: EfficientNet-Lite0 from its ImageNet weights (:mod:`ecofusion_models.nets.lite0`).
CAMERA_BACKBONES: tuple[str, ...] = ("resnet", "efficientnet_lite0")

CAMERA_NATIVE_HW = _pp.NATIVE_SHAPE["camera"][:2]
BEV_NATIVE_HW = _pp.NATIVE_SHAPE["radar"][:2]


@dataclass(frozen=True)
class NetConfig:
    """Widths and resolutions of the whole model (see ``models/README.md`` for why)."""

    width: int = 12
    camera_hw: tuple[int, int] = _pp.STEM_SIZE["camera"]
    bev_hw: tuple[int, int] = _pp.STEM_SIZE["radar"]
    #: The BEV stems' native forward crop (:data:`ecofusion_models.preprocess.STEM_CROP`).
    bev_crop: tuple[int, int, int, int] | None = _pp.STEM_CROP["radar"]
    #: Anchor sizes per pyramid level (model px, finest level first). Camera levels sit at
    #: stride 4, 8, 16 of the half-resolution image (``layer2 .. layer4``: the stem's
    #: stride-2 level is left out, see ``models/README.md``); BEV levels at stride 4, 8,
    #: 16, 32 of 0.347 m/px (a car is about 13 x 5 px).
    camera_anchors: tuple[tuple[int, ...], ...] = ((6, 12), (24, 48), (64, 128))
    bev_anchors: tuple[tuple[int, ...], ...] = ((6, 12), (16, 24), (32, 48), (64, 128))
    #: The first pyramid level camera-frame branches read: 0 the stem's features, 1 ``layer2``.
    camera_first_level: int = 1
    #: The camera stem's and the single-camera branches' backbone (:data:`CAMERA_BACKBONES`):
    #: ``resnet`` (ResNet-18 at ``width``, from scratch) or ``efficientnet_lite0`` (16, 24,
    #: 40, 112 channels at stride 2 to 16, from ImageNet weights). The BEV, lidar and
    #: early-fusion branches are ResNet-18 either way (:meth:`branch_backbone`).
    camera_backbone: str = "resnet"
    head_channels: int = 16
    representation: int = 128
    fpn_channels: int = 32
    gate_grid: int = 24
    gate_hidden: int = 64
    #: The feature keys the learned gates read, in graph-input order (a subset of
    #: :data:`FEATURES`, in its order).
    gate_features: tuple[str, ...] = GATE_FEATURES
    camera_mean: tuple[float, ...] = _pp.MEAN["camera"]
    camera_std: tuple[float, ...] = _pp.STD["camera"]
    radar_mean: tuple[float, ...] = _pp.MEAN["radar"]
    radar_std: tuple[float, ...] = _pp.STD["radar"]
    lidar_bev_mean: tuple[float, ...] = _pp.MEAN["lidar_bev"]
    lidar_bev_std: tuple[float, ...] = _pp.STD["lidar_bev"]
    lidar_forward_mean: tuple[float, ...] = _pp.MEAN["lidar_forward"]
    lidar_forward_std: tuple[float, ...] = _pp.STD["lidar_forward"]

    def to_dict(self) -> dict:
        """JSON-friendly form (stored in checkpoints)."""
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "NetConfig":
        """Inverse of :meth:`to_dict`."""
        def tup(v):
            return tuple(tup(x) for x in v) if isinstance(v, list) else v

        d = dict(d)
        # checkpoints from before the field existed read the camera stem's level too
        d.setdefault("camera_first_level", 0)
        # ... and their gates read every stem, and their cameras are ResNet
        d.setdefault("gate_features", list(FEATURES))
        d.setdefault("camera_backbone", "resnet")
        return NetConfig(**{k: tup(v) for k, v in d.items()})

    def __post_init__(self) -> None:
        keys = tuple(self.gate_features)
        if not keys or any(k not in FEATURES for k in keys) or list(keys) != [k for k in FEATURES if k in keys]:
            raise ValueError(f"gate_features {keys}: a non-empty subset of {tuple(FEATURES)}, in that order")
        if self.camera_backbone not in CAMERA_BACKBONES:
            raise ValueError(f"camera_backbone {self.camera_backbone!r}: one of {CAMERA_BACKBONES}")

    def stem_geometry(self, kind: str) -> StemGeometry:
        """The geometry of stem ``kind``."""
        if kind == "camera":
            return StemGeometry(kind, 3, CAMERA_NATIVE_HW, self.camera_hw, self.camera_mean, self.camera_std, pool=False)
        if kind == "radar":
            return StemGeometry(kind, 1, BEV_NATIVE_HW, self.bev_hw, self.radar_mean, self.radar_std, crop=self.bev_crop)
        if kind == "lidar_bev":
            return StemGeometry(kind, 1, BEV_NATIVE_HW, self.bev_hw, self.lidar_bev_mean, self.lidar_bev_std, crop=self.bev_crop)
        if kind == "lidar_forward":
            return StemGeometry(
                kind, 1, CAMERA_NATIVE_HW, self.camera_hw, self.lidar_forward_mean, self.lidar_forward_std, pool=False
            )
        raise KeyError(f"unknown stem kind {kind!r}, expected one of {STEMS}")

    def branch_geometry(self, name: str) -> BranchGeometry:
        """The geometry of branch ``name``."""
        n = len(BRANCH_INPUTS[name])
        if BRANCH_FRAME[name] == "bev":
            return BranchGeometry(name, n, self.bev_hw, BEV_NATIVE_HW, self.bev_anchors, region=self.bev_crop, stem_stride=4)
        return BranchGeometry(
            name, n, self.camera_hw, CAMERA_NATIVE_HW, self.camera_anchors, stem_stride=2, first_level=self.camera_first_level
        )

    def lite0_cameras(self) -> bool:
        """Whether the camera stem and the camera-frame branches are EfficientNet-Lite0's."""
        return self.camera_backbone == "efficientnet_lite0"

    def feature_channels(self, key: str) -> int:
        """Channels of feature ``key``: ``width``, or Lite0's 16 for the camera stem's.

        >>> NetConfig(width=12, camera_backbone="efficientnet_lite0").feature_channels("camera_left")
        16
        >>> NetConfig(width=12, camera_backbone="efficientnet_lite0").feature_channels("lidar_forward")
        12
        """
        if FEATURES[key][0] == "camera" and self.lite0_cameras():
            return LITE0_STEM_CHANNELS
        return self.width

    def feature_shape(self, key: str) -> tuple[int, int, int, int]:
        """``[1, C, H, W]`` of feature ``key``."""
        h, w = self.stem_geometry(FEATURES[key][0]).feature_hw()
        return (1, self.feature_channels(key), h, w)

    def branch_backbone(self, name: str) -> str:
        """The backbone of branch ``name``: the camera backbone for a single camera's branch,
        ResNet-18 for the rest (BEV, and the early-fusion branches, whose 3x3 fusion conv
        reduces the Lite0 camera features with the other stem's to ``width``).

        Lite0's ``layer2 .. layer4`` hold 0.31 M more weights than ResNet's at width 12 per
        branch; in all four camera-frame branches they would take the pack past its
        24 MiB at float32, and the bars the cameras must reach are the single cameras'.

        >>> cfg = NetConfig(camera_backbone="efficientnet_lite0")
        >>> [cfg.branch_backbone(b) for b in ("camera_left", "camera_both", "camera_lidar", "radar")]
        ['efficientnet_lite0', 'resnet', 'resnet', 'resnet']
        """
        single_camera = BRANCH_INPUTS[name] in (("camera_left",), ("camera_right",))
        return self.camera_backbone if single_camera else "resnet"


class EcoFusionNet(nn.Module):
    """All stems, all seven branches and both gates.

    ``pretrained`` starts a Lite0 camera backbone (:attr:`NetConfig.camera_backbone`) from
    its ImageNet weights; a network whose weights a checkpoint then replaces needs no
    starting point (``False``). The ResNet parts always start from torchvision's
    initialisation.
    """

    def __init__(self, cfg: NetConfig, n_configs: int = 127, pretrained: bool = True) -> None:
        super().__init__()
        self.cfg = cfg

        def stem(kind: str) -> nn.Module:
            if kind == "camera" and cfg.lite0_cameras():
                return CameraLite0Stem(cfg.stem_geometry(kind), pretrained=pretrained)
            return Stem(cfg.stem_geometry(kind), cfg.width)

        self.stems = nn.ModuleDict({k: stem(k) for k in STEMS})
        self.branches = nn.ModuleDict(
            {
                b: DetBranch(
                    cfg.branch_geometry(b),
                    cfg.width,
                    head_channels=cfg.head_channels,
                    representation=cfg.representation,
                    fpn_channels=cfg.fpn_channels,
                    in_channels=tuple(cfg.feature_channels(k) for k in BRANCH_INPUTS[b]),
                    backbone=cfg.branch_backbone(b),
                    pretrained=pretrained,
                )
                for b in BRANCHES
            }
        )
        n_in = len(cfg.gate_features)
        chans = tuple(cfg.feature_channels(k) for k in cfg.gate_features)
        self.gates = nn.ModuleDict(
            {
                "deep": DeepGate(n_in, cfg.width, n_configs, cfg.gate_grid, cfg.gate_hidden, channels=chans),
                "attention": AttentionGate(n_in, cfg.width, n_configs, cfg.gate_grid, cfg.gate_hidden, channels=chans),
            }
        )

    def features(self, inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Model-resolution normalised inputs by feature key -> stem features by feature key."""
        return {k: self.stems[FEATURES[k][0]](x) for k, x in inputs.items()}

    def branch_feats(self, name: str, feats: dict[str, torch.Tensor]) -> list[torch.Tensor]:
        """The features branch ``name`` takes, in order."""
        return [feats[k] for k in BRANCH_INPUTS[name]]


__all__ = [
    "BRANCHES",
    "BRANCH_FRAME",
    "BRANCH_INPUTS",
    "BRANCH_SENSORS",
    "CAMERA_BACKBONES",
    "FEATURES",
    "GATE_FEATURES",
    "LITE0_STEM_CHANNELS",
    "NUM_CLASSES",
    "STEMS",
    "AttentionGate",
    "BoxHead",
    "BranchGeometry",
    "DeepGate",
    "DetBranch",
    "EcoFusionNet",
    "ExportBranch",
    "ExportGate",
    "Lite0WeightsError",
    "NativeStem",
    "NetConfig",
    "Stem",
    "StemGeometry",
    "resample",
    "resize_normalise",
]
