"""The per-cycle decision (docs/design.md §5 steps 4-5), as the Rust service makes it.

One function, :func:`decide`, with the same rules, arithmetic and ties as
``service/src/optimize`` (``decide`` there); both pass ``models/testvectors/decide.json``:

1. a configuration is *excluded* when it needs a gated sensor (``gated``), else a sensor with
   no fresh frame (``stale``), else it has no finite predicted loss (``no_prediction``), else
   its profiled latency exceeds the time left (``over_budget``), checked in that order;
2. φ' (``best``) is the feasible configuration of lowest predicted loss (ties: lower index);
   the candidates Φ* are the feasible ones with ``L(φ) - L(φ') <= γ`` (the rest:
   ``outside_gamma``), listed by ascending loss, then index;
3. φ* (``chosen``) minimises ``(1 - λ_E)·L(φ) + λ_E·E(φ)`` over Φ* (ties: lower loss, then
   lower index);
4. ``wanted``: the configuration step 3 would choose were no sensor gated (gated sensors taken
   as fresh): what the clock-gating advisory keeps measuring.

Predicted losses arrive as float32 (the gates' outputs) and are widened to float64 exactly;
every comparison and the objective are float64, as in Rust.

>>> d = decide([1.0, 1.2], energy_j=[0.95, 0.94], sensors=[{"radar"}, {"camera_right"}], gamma=0.5, lambda_e=1.0)
>>> d.chosen, d.best, d.candidates
(1, 0, [0, 1])
>>> decide([1.0, 1.2], energy_j=[0.95, 0.94], sensors=[{"radar"}, {"camera_right"}], gated={"camera_right"}, gamma=0.5, lambda_e=1.0).chosen
0
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

#: docs/design.md §5 defaults.
GAMMA = 0.5
LAMBDA_E = 0.01
#: Why a configuration is not a candidate (the Rust ``Exclusion`` variants, snake_case).
EXCLUSIONS = ("gated", "stale", "no_prediction", "over_budget", "outside_gamma")


@dataclass(frozen=True)
class Decision:
    """One cycle's outcome: ``chosen`` (φ*, ``None`` when nothing is feasible), ``best`` (φ'),
    ``candidates`` (Φ*, by ascending loss), ``excluded`` (per configuration ``None`` or why
    not) and ``wanted`` (the choice without gating)."""

    chosen: int | None
    best: int | None
    candidates: list[int]
    excluded: list[str | None]
    wanted: int | None


def _solve(
    losses: np.ndarray,
    energy: np.ndarray,
    latency: np.ndarray,
    sensors: Sequence[set[str]],
    gated: set[str],
    available: set[str],
    time_left_ms: float,
    gamma: float,
    lambda_e: float,
) -> tuple[int | None, int | None, list[int], list[str | None]]:
    n = len(sensors)
    excluded: list[str | None] = []
    for i in range(n):
        need = sensors[i]
        loss = losses[i] if i < len(losses) else math.nan
        if need & gated:
            why = "gated"
        elif not need <= available:
            why = "stale"
        elif not math.isfinite(loss):
            why = "no_prediction"
        elif (latency[i] if i < len(latency) else math.inf) > time_left_ms:
            why = "over_budget"
        else:
            why = None
        excluded.append(why)
    feasible = [i for i in range(n) if excluded[i] is None]
    if not feasible:
        return None, None, [], excluded
    best = min(feasible, key=lambda i: (losses[i], i))
    l0 = losses[best]
    for i in feasible:
        if losses[i] - l0 > gamma:
            excluded[i] = "outside_gamma"
    candidates = sorted((i for i in range(n) if excluded[i] is None), key=lambda i: (losses[i], i))

    def objective(i: int) -> float:
        return (1.0 - lambda_e) * losses[i] + lambda_e * energy[i]

    chosen = min(candidates, key=lambda i: (objective(i), losses[i], i))
    return chosen, best, candidates, excluded


def decide(
    losses: Iterable[float],
    energy_j: Iterable[float],
    sensors: Sequence[Iterable[str]],
    latency_ms: Iterable[float] | None = None,
    gated: Iterable[str] = (),
    available: Iterable[str] | None = None,
    time_left_ms: float = math.inf,
    gamma: float = GAMMA,
    lambda_e: float = LAMBDA_E,
) -> Decision:
    """Decides one cycle. ``losses``: predicted loss per configuration (float32 values);
    ``energy_j``: E(φ); ``sensors``: the sensors each configuration needs; ``latency_ms``:
    profiled latency still needed (default 0); ``available``: sensors with a fresh frame
    (default all that any configuration needs)."""
    sens = [set(s) for s in sensors]
    n = len(sens)
    ls = np.asarray(list(losses), dtype=np.float32).astype(np.float64)
    en = np.asarray(list(energy_j), dtype=np.float64)
    lat = np.zeros(n) if latency_ms is None else np.asarray(list(latency_ms), dtype=np.float64)
    g = set(gated)
    avail = set().union(*sens) if available is None else set(available)
    chosen, best, candidates, excluded = _solve(ls, en, lat, sens, g, avail, time_left_ms, gamma, lambda_e)
    wanted = _solve(ls, en, lat, sens, set(), avail | g, time_left_ms, gamma, lambda_e)[0]
    return Decision(chosen, best, candidates, excluded, wanted)


def select(pred: np.ndarray, energy: np.ndarray, gamma: float = GAMMA, lambda_e: float = LAMBDA_E) -> np.ndarray:
    """φ* per frame of predicted losses ``pred [N, |Φ|]`` with every sensor fresh, no gating and
    no deadline (how ``ecofusion eval`` scores a gate): :func:`decide`'s rules, vectorised.

    >>> select(np.array([[1.0, 1.2], [1.0, 1.0]], np.float32), np.array([0.95, 0.94]), lambda_e=1.0).tolist()
    [1, 1]
    """
    pred = np.asarray(pred, dtype=np.float32).astype(np.float64)
    energy = np.asarray(energy, dtype=np.float64)
    out = np.full(len(pred), -1, dtype=np.int64)
    idx = np.arange(pred.shape[1])
    for r, row in enumerate(pred):
        finite = np.isfinite(row)
        if not finite.any():
            continue
        l0 = row[finite].min()
        cand = idx[finite & (row - l0 <= gamma)]
        obj = (1.0 - lambda_e) * row[cand] + lambda_e * energy[cand]
        # Lowest objective, then lowest loss, then lowest index (lexsort: last key first).
        out[r] = cand[np.lexsort((cand, row[cand], obj))[0]]
    return out
