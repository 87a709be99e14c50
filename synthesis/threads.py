"""One BLAS thread for the observer stage.

The observer's linear algebra works on matrices of a few hundred rows: a second BLAS thread
only adds synchronisation (on a 2-core machine shared with other work, a 211 x 211 Cholesky
factorisation took 104 ms with two OpenBLAS threads against 0.3 ms with one). A library may not
set ``OPENBLAS_NUM_THREADS`` for its caller's process, so :func:`one_blas_thread` limits the
BLAS libraries that are loaded (numpy's, scipy's, CVXOPT's) for the duration of one call and
restores the caller's settings afterwards, with threadpoolctl.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

_controller: Any = None


def _get_controller() -> Any:
    """threadpoolctl's view of the loaded BLAS libraries, built once (0.1 ms per use then,
    against 7 ms for a fresh ``threadpool_limits``), after the libraries it must see."""
    global _controller
    if _controller is None:
        import cvxopt  # noqa: F401  (a dependency of bgc; its own OpenBLAS)
        import scipy.linalg  # noqa: F401  (load scipy's BLAS before looking)
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()
    return _controller


def one_blas_thread(function: F) -> F:
    """Run ``function`` with every loaded BLAS limited to one thread.

    Examples
    --------
    >>> @one_blas_thread
    ... def threads():
    ...     from threadpoolctl import threadpool_info
    ...     return {d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}
    >>> threads()
    {1}
    """

    @functools.wraps(function)
    def limited(*args: Any, **kwargs: Any) -> Any:
        with _get_controller().limit(limits=1, user_api="blas"):
            return function(*args, **kwargs)

    return limited  # type: ignore[return-value]
