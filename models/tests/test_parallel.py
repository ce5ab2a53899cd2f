"""Data-parallel training: gradients are averaged, parameters stay identical, failures surface."""

import doctest

import pytest
import torch

from ecofusion_models import parallel


def _train(group: parallel.Group, steps: int):
    torch.manual_seed(0)  # same initial weights on every rank, as after a fork
    model = torch.nn.Linear(3, 1)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    g = torch.Generator().manual_seed(100 + group.rank)  # each rank its own data
    losses = []
    for _ in range(steps):
        x = torch.randn(8, 3, generator=g)
        loss = (model(x) - x.sum(1, keepdim=True)).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        losses.append(float(group.average_gradients(list(model.parameters()), loss.reshape(1))[0]))
        opt.step()
    flat = torch.cat([p.detach().reshape(-1) for p in model.parameters()])
    # every rank must hold the same parameters: compare against rank 0's
    ref = flat.clone()
    if group.world > 1:
        torch.distributed.broadcast(ref, src=0)
    if not torch.equal(ref, flat):
        raise AssertionError(f"rank {group.rank} diverged from rank 0")
    return flat, losses


def test_two_workers_average_gradients_and_stay_identical():
    flat, losses = parallel.run(2, _train, 5)
    assert losses[-1] < losses[0]
    # the reference: one process averaging the same two ranks' gradients by hand
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    gens = [torch.Generator().manual_seed(100 + r) for r in range(2)]
    for _ in range(5):
        grads = []
        for g in gens:
            x = torch.randn(8, 3, generator=g)
            opt.zero_grad()
            (model(x) - x.sum(1, keepdim=True)).pow(2).mean().backward()
            grads.append([p.grad.clone() for p in model.parameters()])
        for p, a, b in zip(model.parameters(), *grads):
            p.grad = (a + b) / 2
        opt.step()
    want = torch.cat([p.detach().reshape(-1) for p in model.parameters()])
    assert torch.allclose(flat, want, atol=1e-6)


def test_one_worker_runs_in_process():
    group_seen = parallel.run(1, lambda g: (g.rank, g.world, g.is_main))
    assert group_seen == (0, 1, True)


def _fails_on_rank_1(group: parallel.Group):
    if group.rank == 1:
        raise ValueError("boom")
    return "rank 0 done"


def test_a_failing_worker_is_reported():
    with pytest.raises(parallel.ParallelError, match="rank 1 exit code 1"):
        parallel.run(2, _fails_on_rank_1)


def test_world_must_be_positive():
    with pytest.raises(parallel.ParallelError):
        parallel.run(0, _fails_on_rank_1)


def test_doctests():
    res = doctest.testmod(parallel)
    assert res.attempted > 0 and res.failed == 0


def test_map_chunks_keeps_order_and_covers_every_item():
    import numpy as np

    items = list(range(11))
    for workers in (1, 2, 3):
        parts = parallel.map_chunks(lambda chunk: np.array(chunk) * 2, items, workers)
        assert len(parts) == min(workers, len(items))
        assert np.concatenate(parts).tolist() == [2 * i for i in items]
    assert parallel.map_chunks(len, [7], 2) == [1]
