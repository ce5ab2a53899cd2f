"""Score calibration: the fit, the true-positive rule it is fitted on, and the branch's map."""

import doctest

import numpy as np
import torch

from ecofusion_models import calibration, fusion
from ecofusion_models.fusion import Detections
from ecofusion_models.nets.branches import BranchGeometry, DetBranch


def test_fit_recovers_a_known_map():
    rng = np.random.default_rng(1)
    z = rng.normal(0.0, 2.0, size=20000)
    y = rng.random(z.size) < 1 / (1 + np.exp(-(0.7 * z - 1.5)))
    fit = calibration.fit_platt(1 / (1 + np.exp(-z)), y)
    assert fit.used
    assert abs(fit.a - 0.7) < 0.05 and abs(fit.b + 1.5) < 0.05
    assert abs(fit.mean_calibrated - y.mean()) < 0.01


def test_too_few_examples_keep_the_identity():
    fit = calibration.fit_platt(np.full(100, 0.9), np.zeros(100, bool))
    assert not fit.used and (fit.a, fit.b) == (1.0, 0.0)
    assert calibration.fit_platt([], []).detections == 0


def test_the_map_is_monotone_even_when_bounds_bite():
    s = np.linspace(0.01, 0.99, 50)
    fit = calibration.fit_platt(np.r_[s, s], np.r_[np.zeros(50, bool), np.ones(50, bool)][::-1])
    out = calibration.apply(s, fit.a, fit.b)
    assert fit.a >= calibration.A_RANGE[0]
    assert np.all(np.diff(out) >= 0)


def test_true_positives_follow_the_fusion_loss_matching():
    gt = np.array([[0.0, 0.0, 100.0, 100.0], [200.0, 0.0, 300.0, 100.0], [400.0, 0.0, 500.0, 100.0]])
    labels = np.array([1, 2, 3])
    difficult = np.array([False, False, True])
    dets = Detections(
        np.array([[0.0, 0.0, 100.0, 100.0], [2.0, 0.0, 100.0, 100.0], [200.0, 0.0, 300.0, 100.0], [400.0, 0.0, 500.0, 100.0]]),
        np.array([0.9, 0.8, 0.7, 0.6]),
        np.array([1, 1, 1, 3]),
    )
    tp, counts = calibration.true_positives(dets, gt, labels, difficult)
    # first matches gt 0 (right class); second finds gt 0 taken: a false positive;
    # third matches gt 1 with the wrong class; fourth matches a difficult box and is left out
    assert tp.tolist() == [True, False, False, False]
    assert counts.tolist() == [True, True, True, False]


def test_fit_branches_fits_each_branch_on_its_own_detections():
    rng = np.random.default_rng(2)
    frames = []
    for _ in range(60):
        gt = np.array([[10.0, 10.0, 60.0, 60.0]])
        good = Detections(np.array([[10.0, 10.0, 60.0, 60.0], [300.0, 10.0, 350.0, 60.0]]), rng.uniform(0.3, 0.9, 2), np.array([1, 1]))
        frames.append(({"a": good, "b": Detections.empty()}, (gt, np.array([1]), np.array([False]))))
    fits = calibration.fit_branches(frames, ["a", "b"])
    assert fits["a"].used and abs(fits["a"].tp_rate - 0.5) < 1e-9
    assert not fits["b"].used and fits["b"].detections == 0


def test_branch_applies_its_calibration_and_defaults_to_the_identity():
    torch.manual_seed(0)
    b = DetBranch(BranchGeometry("radar", 1, (64, 64), (256, 256), ((4,), (8,), (16,))), width=8).eval()
    scores = torch.tensor([0.05, 0.3, 0.9])
    assert torch.allclose(b.calibrate(scores), scores, atol=1e-6)
    b.score_calibration.copy_(torch.tensor([0.8, -2.0]))
    expect = calibration.apply(scores.numpy(), 0.8, -2.0)
    assert np.allclose(b.calibrate(scores).numpy(), expect, atol=1e-6)
    assert "score_calibration" in b.state_dict()


def test_doctests():
    res = doctest.testmod(calibration)
    assert res.attempted > 0 and res.failed == 0
