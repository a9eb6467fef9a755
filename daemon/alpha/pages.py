"""Small pages for numpy's big transient arrays while the geometry kernels run.

On Linux numpy marks every large array MADV_HUGEPAGE. Where the kernel's transparent huge
pages are `enabled=madvise` and `defrag=madvise` (Debian's and Ubuntu's defaults), a fault
in such a region while no huge page is free stalls on synchronous compaction instead of
falling back to small pages (numpy/numpy#31590). The reconstruction allocates and frees
arrays of hundreds of MB in turn, right after a Delaunay triangulation has fragmented
memory, so it meets that stall again and again (benchmarks/RESULTS.md has the figures).

`small_pages` turns numpy's advice off for the extent of a call and restores it after; it
nests and is safe across threads (the advice is off while any caller is inside). Only
performance changes, never a result. Where numpy lacks the (private) switch, it does
nothing.

What this module does not do: it does not touch the kernel's settings, malloc, or memory
that other libraries allocate.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import ParamSpec, TypeVar

import numpy as np

P = ParamSpec("P")
R = TypeVar("R")


def _advice_switch() -> Callable[[bool], bool] | None:
    """numpy's switch (numpy 2 keeps it in numpy._core, numpy 1.26 in numpy.core), or None."""
    core = getattr(np, "_core", None) or getattr(np, "core", None)
    return getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)


_SET_ADVICE = _advice_switch()
_lock = threading.Lock()
_depth = 0
_saved = True


@contextmanager
def small_pages() -> Iterator[None]:
    """Within the block numpy does not advise huge pages for new arrays."""
    global _depth, _saved
    if _SET_ADVICE is None:
        yield
        return
    with _lock:
        if _depth == 0:
            _saved = _SET_ADVICE(False)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _SET_ADVICE(_saved)


def with_small_pages(func: Callable[P, R]) -> Callable[P, R]:
    """Decorator: `func` runs inside `small_pages()`."""

    @functools.wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        with small_pages():
            return func(*args, **kwargs)

    return wrapper
