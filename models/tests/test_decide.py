"""The decision of ecofusion_models.decide: the shared vectors (which the Rust service's
optimize::decide also passes), and select() as decide() on every frame."""

import json
import math

import numpy as np

from ecofusion_models import decide, manifest as mf, testvectors


def test_every_vector_case_holds():
    doc = json.loads((testvectors.DEFAULT_DIR / "decide.json").read_text())
    names = {c["name"] for c in doc["cases"]}
    assert {"objective_tie_lower_loss", "full_tie_lower_index", "gamma_edge_float32", "negative_zero"} <= names
    for c in doc["cases"]:
        d = decide.decide(
            [math.nan if v is None else v for v in c["losses"]],
            c["energy_j"],
            [mf.configuration_sensors(x) for x in c["configurations"]],
            c["latency_ms"],
            c["gated"],
            c["available"],
            math.inf if c["time_left_ms"] is None else c["time_left_ms"],
            c["gamma"],
            c["lambda_e"],
        )
        assert (d.chosen, d.best, d.wanted, d.candidates, d.excluded) == (
            c["chosen"], c["best"], c["wanted"], c["candidates"], c["excluded"]
        ), c["name"]


def test_select_is_decide_per_frame():
    rng = np.random.default_rng(3)
    phi = mf.all_configurations()
    sensors = [mf.configuration_sensors(c) for c in phi]
    energy = rng.uniform(0.5, 4.0, len(phi)).round(2)  # repeats: objective ties
    pred = rng.choice(np.linspace(0.2, 2.0, 7), (40, len(phi))).astype(np.float32)
    pred[3, :5] = np.nan
    for gamma, lam in [(0.5, 0.01), (0.0, 1.0), (1.0, 0.5)]:
        got = decide.select(pred, energy, gamma, lam)
        want = [decide.decide(row, energy, sensors, gamma=gamma, lambda_e=lam).chosen for row in pred]
        assert got.tolist() == want


def test_float32_losses_are_compared_in_float64():
    # float32(0.6) - float32(0.1) is 0.50000002 in float64: outside a γ of 0.5.
    d = decide.decide(np.array([0.1, 0.6], np.float32), [3.0, 0.5], [{"radar"}, {"camera_right"}], gamma=0.5, lambda_e=1.0)
    assert d.candidates == [0] and d.excluded == [None, "outside_gamma"]
