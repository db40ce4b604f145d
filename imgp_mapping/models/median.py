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

"""The element-wise median of sampled maps and its convergence test (Alg. 1, lines 10-11)."""

from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np
from numpy.typing import DTypeLike, NDArray

__all__ = ['MedianError', 'MedianMap']


class MedianError(ValueError):
    """A median map asked for before it holds any map, or an invalid window."""


class MedianMap:
    """
    Element-wise median of maps over iterations after a burn-in (Alg. 1, lines 10-11).

    Parameters
    ----------
    shape
        shape of every map, e.g. ``(H, W)``.
    burn_in
        the first ``burn_in`` maps are not kept.
    tolerance
        converged when the median probability's mean absolute change is below this.
    min_samples
        fewest kept maps before convergence is declared.
    window
        keep only the latest ``window`` maps (None: every map after the burn-in). The online
        session takes its median over such a window, so that old maps of a mixture that kept
        sampling fall out.
    dtype
        precision the kept maps are stored in. float32 halves the memory of a long run; the
        median of float32 maps differs from the float64 one by about 1e-8.

    """

    def __init__(self, shape: tuple[int, ...], *, burn_in: int = 5, tolerance: float = 2e-3,
                 min_samples: int = 5, window: int | None = None,
                 dtype: DTypeLike = np.float32) -> None:
        if window is not None and window < 1:
            msg = f'window must be None or >= 1, got {window!r}'
            raise MedianError(msg)
        self.shape = tuple(shape)
        self.burn_in = burn_in
        self.tolerance = tolerance
        self.min_samples = max(1, min_samples)
        self.window = window
        self.dtype = np.dtype(dtype)
        self._prob: collections.deque[NDArray[Any]] = collections.deque(maxlen=window)
        self._var: collections.deque[NDArray[Any]] = collections.deque(maxlen=window)
        self._latest: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._median: NDArray[np.float64] | None = None
        self._median_var: NDArray[np.float64] | None = None
        self.updates = 0
        self.change = math.inf

    @property
    def samples(self) -> int:
        """Return the number of maps in the median."""
        return len(self._prob)

    @property
    def converged(self) -> bool:
        """Whether the median map has stopped changing (Alg. 1, line 11)."""
        return self.samples >= self.min_samples and self.change < self.tolerance

    @property
    def probability(self) -> NDArray[np.float64]:
        """Return the median occupancy probability, or the latest map during the burn-in."""
        if self._median is not None:
            return self._median
        if self._latest is None:
            msg = f'no map yet (updates={self.updates!r})'
            raise MedianError(msg)
        return self._latest[0]

    @property
    def variance(self) -> NDArray[np.float64]:
        """Return the median variance, or the latest map during the burn-in."""
        if self._median_var is not None:
            return self._median_var
        if self._latest is None:
            msg = f'no map yet (updates={self.updates!r})'
            raise MedianError(msg)
        return self._latest[1]

    def update(self, prob: NDArray[np.float64], var: NDArray[np.float64]) -> float:
        """
        Add one iteration's map.

        Parameters
        ----------
        prob
            map of ``shape`` (probability, or any quantity to take the median of).
        var
            map of ``shape`` (its variance).

        Returns
        -------
        change
            mean absolute change of the median (``inf`` until two maps are kept).

        """
        prob = np.asarray(prob, dtype=float).reshape(self.shape)
        var = np.asarray(var, dtype=float).reshape(self.shape)
        self.updates += 1
        self._latest = (prob, var)
        if self.updates <= self.burn_in:
            return self.change
        self._prob.append(prob.astype(self.dtype))
        self._var.append(var.astype(self.dtype))
        median = np.median(np.stack(self._prob), axis=0).astype(float)
        self._median_var = np.median(np.stack(self._var), axis=0).astype(float)
        if self._median is not None:
            self.change = float(np.mean(np.abs(median - self._median)))
        self._median = median
        return self.change
