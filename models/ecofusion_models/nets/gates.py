"""Learned gates: predict the fusion loss of every configuration in Φ from the stem features.

Both gates first resample every stem's features to a common ``grid x grid`` (bilinear,
a fixed function: training caches its output) and concatenate them along channels.

* :class:`DeepGate`: three conv layers and one linear layer (paper §4.2, "Deep Gating").
* :class:`AttentionGate`: the same plus a self-attention layer over the spatial positions
  of the last conv layer ("Attention Gating").

A clock-gated sensor's features are fed as zeros; the gates are trained with that
(sensor dropout), see :mod:`ecofusion_models.train`.

>>> import torch
>>> g = AttentionGate(n_inputs=2, width=8, n_configs=3).eval()
>>> tuple(g([torch.zeros(1, 8, 10, 20), torch.zeros(1, 8, 30, 30)]).shape)
(1, 3)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def resample(feats: list[torch.Tensor], grid: int) -> torch.Tensor:
    """Every feature map bilinearly resampled to ``grid x grid``, concatenated on channels."""
    return torch.cat(
        [F.interpolate(f, size=(grid, grid), mode="bilinear", align_corners=False, antialias=False) for f in feats],
        dim=1,
    )


class SelfAttention(nn.Module):
    """Single-head scaled dot-product self-attention over positions, with a residual."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.q = nn.Linear(channels, channels)
        self.k = nn.Linear(channels, channels)
        self.v = nn.Linear(channels, channels)
        self.scale = channels**-0.5

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: ``[N, C, H, W]`` -> same shape."""
        n, c, h, w = x.shape
        t = x.flatten(2).transpose(1, 2)  # [N, HW, C]
        att = torch.softmax(torch.bmm(self.q(t), self.k(t).transpose(1, 2)) * self.scale, dim=-1)
        t = t + torch.bmm(att, self.v(t))
        return t.transpose(1, 2).reshape(n, c, h, w)


class DeepGate(nn.Module):
    """Three conv layers and one linear layer: features -> ``[N, |Φ|]`` predicted losses."""

    def __init__(
        self, n_inputs: int, width: int, n_configs: int, grid: int = 24, hidden: int = 64, channels: tuple[int, ...] | None = None
    ) -> None:
        super().__init__()
        self.grid = grid
        # ``channels``: each input's own channel count, where the stems differ in width
        if channels is not None and len(channels) != n_inputs:
            raise ValueError(f"gate: {len(channels)} channel counts for {n_inputs} inputs")
        c = sum(channels) if channels is not None else n_inputs * width
        self.convs = nn.Sequential(
            nn.Conv2d(c, hidden, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden // 2, 3, padding=1),
            nn.ReLU(inplace=True),
        )
        cells = ((grid + 1) // 2 + 1) // 2
        self.attention: nn.Module = nn.Identity()
        self.fc = nn.Linear(hidden // 2 * cells * cells, n_configs)
        #: Per-channel standardisation of the input, ``(x - mean) / std`` (identity until
        #: training sets it from the training frames' features; part of the exported graph).
        self.register_buffer("in_mean", torch.zeros(c))
        self.register_buffer("in_std", torch.ones(c))

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        """Resampled, concatenated features (``[N, sum of the inputs' channels, grid, grid]``) -> losses."""
        x = (x - self.in_mean[None, :, None, None]) / self.in_std[None, :, None, None]
        return self.fc(self.attention(self.convs(x)).flatten(1))

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        return self.trunk(resample(feats, self.grid))


class AttentionGate(DeepGate):
    """:class:`DeepGate` with a self-attention layer after the third conv layer."""

    def __init__(
        self, n_inputs: int, width: int, n_configs: int, grid: int = 24, hidden: int = 64, channels: tuple[int, ...] | None = None
    ) -> None:
        super().__init__(n_inputs, width, n_configs, grid, hidden, channels)
        self.attention = SelfAttention(hidden // 2)


class ExportGate(nn.Module):
    """Positional-argument wrapper for ONNX export."""

    def __init__(self, gate: DeepGate) -> None:
        super().__init__()
        self.gate = gate

    def forward(self, *feats: torch.Tensor) -> torch.Tensor:
        return self.gate(list(feats))
