# Copyright 2026 The imgp_mapping Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.
"""
Dense linear algebra of the GP experts: one BLAS thread, jittered Cholesky, factor downdates.

The experts' dense linear algebra runs on one BLAS thread (through ``threadpoolctl`` where it
is installed; it comes with scikit-learn). Their matrices have hundreds of rows, where one
thread is as fast as two, and a multi-threaded OpenBLAS on a busy two-core machine was seen to
stall on each Cholesky after its threads had idled through the element-wise kernel work
(docs/results.md, "Implementation timings"). :func:`one_blas_thread` is the one cap,
:func:`single_blas` its decorator form; nested uses cost nothing.

"""

from __future__ import annotations

import contextlib
import functools
import threading
from typing import Any, Callable, Iterator, ParamSpec, TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import cholesky, LinAlgError, qr_delete

__all__ = ['cholesky_jitter', 'delete_factor_rows', 'one_blas_thread', 'single_blas']

try:
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
    ThreadpoolController = None

_P = ParamSpec('_P')
_R = TypeVar('_R')


@functools.lru_cache(maxsize=1)
def _blas_libraries() -> tuple[Any, ...]:
    if ThreadpoolController is None:
        return ()
    return tuple(lc for lc in ThreadpoolController().lib_controllers if lc.user_api == 'blas')


_DEPTH = threading.local()


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Limit BLAS to one thread inside the block (see the module docstring)."""
    if getattr(_DEPTH, 'value', 0):
        yield
        return
    # Direct calls to the libraries' setters cost a fraction of threadpoolctl's own context
    # manager, and the Gibbs sweep comes in here often (docs/results.md, "Implementation
    # timings").
    libs = _blas_libraries()
    saved = [lc.num_threads for lc in libs]
    for lc, n in zip(libs, saved):
        if n != 1:
            lc.set_num_threads(1)
    _DEPTH.value = 1
    try:
        yield
    finally:
        _DEPTH.value = 0
        for lc, n in zip(libs, saved):
            if n != 1:
                lc.set_num_threads(n)


def single_blas(func: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run ``func`` under :func:`one_blas_thread`."""
    @functools.wraps(func)
    def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with one_blas_thread():
            return func(*args, **kwargs)
    return wrapper


def cholesky_jitter(a: NDArray[np.float64], *, max_tries: int = 6
                    ) -> tuple[NDArray[np.float64], float]:
    """
    Return the lower Cholesky factor of ``a``, adding diagonal jitter only if needed.

    Parameters
    ----------
    a
        ``(n, n)`` symmetric positive (semi-)definite matrix.
    max_tries
        jitter tries, from ``1e-10`` times the mean diagonal up by factors of 10.

    Returns
    -------
    L, jitter
        ``(n, n)`` lower factor of ``a + jitter I``, and the jitter added.

    Raises
    ------
    LinAlgError
        if ``a`` stays indefinite.

    """
    if a.shape[0] == 0:
        return np.zeros((0, 0)), 0.0
    try:
        return cholesky(a, lower=True, check_finite=False), 0.0
    except LinAlgError:
        pass
    scale = float(np.mean(np.diag(a)))
    if not np.isfinite(scale) or scale <= 0:
        msg = f'matrix diagonal is not positive (mean {scale!r})'
        raise LinAlgError(msg)
    jitter = 1e-10 * scale
    for _ in range(max_tries):
        try:
            return (cholesky(a + jitter * np.eye(a.shape[0]), lower=True, check_finite=False),
                    jitter)
        except LinAlgError:
            jitter *= 10.0
    msg = f'matrix not positive definite even with jitter {jitter / 10.0!r}'
    raise LinAlgError(msg)


def delete_factor_rows(lower: NDArray[np.float64], index: NDArray[np.intp]) -> NDArray[np.float64]:
    """
    Return the factor of ``L L^T`` without the rows and columns ``index`` (sorted, unique).

    With ``R = L^T``, ``L L^T = R^T R`` is the Gram matrix of ``R``'s columns, so dropping
    observation ``p`` is dropping column ``p`` of ``R`` and re-triangularising by Givens
    rotations: LAPACK-backed :func:`scipy.linalg.qr_delete` (``Q = I``), O(n^2) per row instead
    of a rank-one update in Python.

    """
    r = lower.T
    for count, p in enumerate(index[::-1].tolist()):
        m = r.shape[0]
        if m == 1:
            return np.zeros((0, 0))
        # The caller's factor is never overwritten, only the copies made here.
        _, r = qr_delete(np.eye(m), r, p, 1, which='col', overwrite_qr=count > 0,
                         check_finite=False)
        r = r[:m - 1]
    # Rows of R may come back with negative diagonals; flipping a row keeps R^T R.
    sign = np.where(np.diag(r) < 0.0, -1.0, 1.0)
    return np.ascontiguousarray((r * sign[:, None]).T)
