"""How many threads the reconstruction uses: one for spconv, the process's budget for KD-trees.

Measured here: with more than one torch thread, spconv's CPU ``SubMConv3d`` returns wrong values
for a few output sites in about one call in six (a race; 5 of 30 random 8^3 grids at 2 threads,
0 of 30 at 1 thread), and the backward of the strided conv likewise. Every sparse forward and
backward therefore runs inside :func:`single_thread`. scipy's KD-tree queries have no such race
(each query point is answered on its own), so the sampler's queries use :func:`query_workers`
threads: the same neighbours with any count. What a second thread buys is measured, not
assumed: ``bench_sampler(threads=2)`` against ``threads=1`` in ``tab4_runtime``.
"""

from __future__ import annotations

import contextlib

import torch

_OUTER_THREADS: list[int] = []
"""torch's thread counts on entry to the open :func:`single_thread` contexts, outermost first."""


@contextlib.contextmanager
def single_thread():
    """Run the enclosed torch ops on one thread (spconv's CPU convolutions race otherwise)."""
    n = torch.get_num_threads()
    _OUTER_THREADS.append(n)
    if n > 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        _OUTER_THREADS.pop()
        if n > 1:
            torch.set_num_threads(n)


def query_workers() -> int:
    """Threads for the sampler's KD-tree queries (scipy's ``workers``): torch's thread count
    outside :func:`single_thread`. The race is spconv's alone; a KD-tree answers each query point
    on its own, so the neighbours do not depend on the number of workers. One thread per process
    (the study's ``OMP_NUM_THREADS=1``) gives 1."""
    return _OUTER_THREADS[0] if _OUTER_THREADS else torch.get_num_threads()
