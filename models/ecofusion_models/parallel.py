"""Data-parallel training on one machine: forked worker processes that average gradients.

The detectors' training step is dominated by many small operations (seven Faster R-CNN
branches of width 12), which one process's intra-op threads parallelise poorly: on the
project's 2-core machine one process trained 1.87 samples/s with two threads, and two
single-threaded processes side by side trained 1.58 + 1.56. So the detector stage can
run as ``world`` processes, each with its own batch and one thread, that all-reduce
(mean) their gradients over ``torch.distributed``'s gloo backend on the loopback
interface before every optimiser step. Every process applies the same update to the
same parameters, so they stay identical; batch-norm running statistics stay per
process and rank 0's are the ones kept.

Workers are forked from the caller, so they inherit the model and the training frames
without copying or pickling them; rank 0 is the caller itself.

>>> import torch
>>> def double_grad(group, x):
...     p = torch.nn.Parameter(torch.tensor([1.0]))
...     p.grad = torch.tensor([x * (group.rank + 1)])
...     group.average_gradients([p], torch.zeros(1))
...     return float(p.grad)
>>> run(1, double_grad, 3.0)
3.0
"""

from __future__ import annotations

import datetime
import logging
import multiprocessing as mp
import os
import socket
from typing import Any, Callable, Sequence

import torch
import torch.distributed as dist

log = logging.getLogger(__name__)

#: How long a collective may wait for a peer before the run fails (a peer that died).
TIMEOUT = datetime.timedelta(seconds=300)


class ParallelError(RuntimeError):
    """A worker process failed or could not join the group."""


class Group:
    """This process's place in a data-parallel group of ``world`` processes."""

    def __init__(self, rank: int, world: int) -> None:
        self.rank, self.world = rank, world

    @property
    def is_main(self) -> bool:
        """Rank 0: the calling process, the one that logs and writes checkpoints."""
        return self.rank == 0

    def average_gradients(self, params: Sequence[torch.nn.Parameter], extra: torch.Tensor) -> torch.Tensor:
        """Replaces every ``param.grad`` with its mean over the group; returns ``extra``'s mean.

        ``extra`` (for example this step's loss) rides in the same all-reduce, so every
        process sees the same value and takes the same decision on it. A parameter
        without a gradient contributes zeros.
        """
        extra = extra.detach().reshape(-1).to(torch.float32)
        if self.world == 1:
            return extra
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1).to(torch.float32) for g in grads] + [extra])
        dist.all_reduce(flat)
        flat /= self.world
        off = 0
        for p, g in zip(params, grads):
            n = g.numel()
            mean = flat[off : off + n].view_as(p)
            if p.grad is None:
                p.grad = mean.clone()
            else:
                p.grad.copy_(mean)
            off += n
        return flat[off:].clone()

    def broadcast_int(self, value: int) -> int:
        """Rank 0's ``value`` on every process."""
        if self.world == 1:
            return value
        t = torch.tensor([value], dtype=torch.int64)
        dist.broadcast(t, src=0)
        return int(t.item())


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _init(rank: int, world: int, port: int) -> None:
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world, timeout=TIMEOUT)


def _worker(rank: int, world: int, port: int, threads: int, fn: Callable[..., Any], args: tuple) -> None:
    torch.set_num_threads(threads)
    try:
        _init(rank, world, port)
        fn(Group(rank, world), *args)
    except BaseException:  # the parent sees the exit code; the traceback goes to the log
        log.exception("worker %d failed", rank)
        os._exit(1)
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    os._exit(0)


_CHUNK_TASK: tuple[Callable[[list], Any], list[list]] | None = None


def _chunk(i: int) -> Any:
    assert _CHUNK_TASK is not None
    fn, chunks = _CHUNK_TASK
    return fn(chunks[i])


def map_chunks(fn: Callable[[list], Any], items: Sequence[Any], workers: int) -> list[Any]:
    """``fn(chunk)`` for ``workers`` contiguous chunks of ``items`` on forked processes, in order.

    For work with no communication (the gate targets: branches, 127 fusions and losses per
    frame, mostly single-threaded Python). Workers inherit ``fn``'s closure by forking, each
    with ``cores // workers`` threads; results come back pickled, so ``fn`` should return
    plain data (NumPy arrays rather than tensors). ``workers`` 1 (or fewer than two items)
    runs ``fn`` here on everything, as ``[fn(items)]``.

    >>> map_chunks(sum, [1, 2, 3, 4, 5], 2)
    [3, 12]
    """
    items = list(items)
    k = min(max(1, workers), len(items))
    if k <= 1:
        return [fn(items)]
    bounds = [round(i * len(items) / k) for i in range(k + 1)]
    chunks = [items[bounds[i] : bounds[i + 1]] for i in range(k)]
    global _CHUNK_TASK
    _CHUNK_TASK = (fn, chunks)
    try:
        ctx = mp.get_context("fork")
        with ctx.Pool(k, initializer=torch.set_num_threads, initargs=(max(1, (os.cpu_count() or 1) // k),)) as pool:
            return pool.map(_chunk, range(k))
    finally:
        _CHUNK_TASK = None


def run(world: int, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(group, *args)`` on ``world`` processes; returns rank 0's result.

    ``world`` 1 runs ``fn`` here, with no process group. Otherwise ``world - 1`` workers
    are forked, every process uses ``cores // world`` intra-op threads (at least one),
    and a worker that fails makes this raise :class:`ParallelError`.
    """
    if world < 1:
        raise ParallelError(f"world {world}: must be at least 1")
    if world == 1:
        return fn(Group(0, 1), *args)
    threads = max(1, (os.cpu_count() or 1) // world)
    port = _free_port()
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_worker, args=(r, world, port, threads, fn, args), daemon=True) for r in range(1, world)]
    before = torch.get_num_threads()
    for p in procs:
        p.start()
    torch.set_num_threads(threads)
    log.info("data-parallel: %d processes, %d thread(s) each", world, threads)
    try:
        _init(0, world, port)
        out = fn(Group(0, world), *args)
    except BaseException:
        for p in procs:
            if p.is_alive():
                p.terminate()
        raise
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
        torch.set_num_threads(before)
    for p in procs:
        p.join(timeout=60)
        if p.is_alive():
            p.terminate()
    failed = [(r + 1, p.exitcode) for r, p in enumerate(procs) if p.exitcode != 0]
    if failed:
        raise ParallelError(f"worker(s) failed: {', '.join(f'rank {r} exit code {c}' for r, c in failed)} (see the log above)")
    return out
