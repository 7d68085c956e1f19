"""BLAS threading for small dense algebra.

The calibration's matrices are small (a 950 × 50 SVD, 50 × 50 solves). Multithreaded BLAS
on them costs far more in thread hand-offs than it gains, and on a shared machine it can
cost two orders of magnitude: on a loaded 2-core machine (load average 4.4) that SVD took
23.8 ms with OpenBLAS's two threads and 1.56 ms with one (median of 20). One thread is the
fast path on a quiet workstation too, since nothing here is big enough to split, so the
stages that do this algebra run under :func:`single_threaded_blas`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

__all__ = ["single_threaded_blas"]


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Limit every loaded BLAS (numpy's and scipy's OpenBLAS, MKL, ...) to one thread
    inside the block, and restore the limits after it. Usable as a decorator too.

    A no-op when threadpoolctl is missing, so the results never depend on it.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a declared dependency
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield
