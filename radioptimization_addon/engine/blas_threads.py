"""One BLAS thread while the engine computes (numpy's and scipy's OpenBLAS, through threadpoolctl).

Why: OpenBLAS splits a product's sums over its threads, so the rounding of the Gram–Schmidt, the
warm-start fits and the optimizers' linear algebra depends on how many threads it has: with 2 BLAS threads
instead of 1 the conference room's *clear* study (seed 0) ended at another design (objective −1.116
instead of −0.928), and its optimization took 4.4× the CPU (302 s against 68 s: OpenBLAS's threads spin
beside the engine's own ray and product threads on small vector operations). OpenBLAS starts with one
thread per core, so the same study would give different designs on different machines. The CLI sets
``OPENBLAS_NUM_THREADS=1`` before numpy loads (scripts/radioptimize.py), but inside Blender numpy is
loaded before the add-on; threadpoolctl sets the loaded libraries' thread count for the span of a job
and restores it after (~0.3 ms per use).
"""

from __future__ import annotations

import functools

from threadpoolctl import threadpool_limits


def one_blas_thread():
    """A context manager: one BLAS thread in every loaded BLAS library while it is open (process-wide;
    the previous counts are restored on exit)."""
    return threadpool_limits(limits=1, user_api="blas")


def with_one_blas_thread(function):
    """``function`` run inside ``one_blas_thread()``."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with one_blas_thread():
            return function(*args, **kwargs)

    return wrapper
