"""How many threads numpy's BLAS may use while a command runs.

The product's linear algebra is small: 3x3 and n x 3 fits, small least-squares
problems per break and per station, many thousand times a scan. On such calls
OpenBLAS's thread start-up and hand-over cost more than the arithmetic, and on a
busy machine (a scanner's small computer, a CI runner) its threads wait for cores
the process is already using, so one thread is faster than several. A user who
sets the thread count (OPENBLAS_NUM_THREADS, OMP_NUM_THREADS, MKL_NUM_THREADS) is
obeyed. This module only limits BLAS; it does not touch the tiled reconstruction's
worker processes.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from threadpoolctl import threadpool_limits

USER_SETTINGS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Inside: BLAS on one thread, unless the environment sets a count."""
    if any(os.environ.get(name) for name in USER_SETTINGS):
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield
