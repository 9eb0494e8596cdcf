"""The BLAS threads of a block of code, set one way for the whole package (threadpoolctl).

The reference solver, the out-of-plane operator, the fold map, the recorder, the fit and the
figures all run their dense linear algebra (100-400 unknowns) on one BLAS thread: threaded LAPACK
at these sizes is slower, up to 25x on a loaded machine (measured: 99 s against 4 s for the n = 5
branch). ``threadpoolctl.threadpool_limits`` finds the loaded BLAS libraries anew on every entry
(~1-5 ms; a fit or a ramp enters it hundreds of times), so :func:`blas_threads` keeps one
``ThreadpoolController`` and rebuilds it only when modules have been imported since (a new native
library, e.g. scipy's own OpenBLAS, comes with an import); entering its limit costs ~30 us.
Sits at the bottom of the layers with quantities.py and status.py.
"""

from __future__ import annotations

import contextlib
import sys
import threading

__all__ = ["blas_threads"]

_lock = threading.Lock()
_cached: list = [None, -1]  # [ThreadpoolController, len(sys.modules) when it was made]


def _controller():
    with _lock:
        if _cached[0] is None or _cached[1] != len(sys.modules):
            from threadpoolctl import ThreadpoolController

            _cached[0] = ThreadpoolController()
            _cached[1] = len(sys.modules)
        return _cached[0]


@contextlib.contextmanager
def blas_threads(count: int | None = 1):
    """Run the block with ``count`` BLAS threads (None: leave them alone), then restore the
    previous setting (nested blocks restore in turn)."""
    if count is None:
        yield
        return
    with _controller().limit(limits=int(count), user_api="blas"):
        yield
