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
Hyperparameters ``theta = (l, sf2, sn2)`` of a GP expert, their bounds, and the GP error.

The optimiser works on ``(log l, log sf2, log sn2)`` within finite bounds (Section 2.4).

"""

from __future__ import annotations

from dataclasses import dataclass, replace

from imgp_mapping.gp.kernels import Matern32
import numpy as np
from numpy.typing import NDArray

__all__ = ['GPError', 'HyperBounds', 'Hyperparameters', 'cap_length_scale', 'floor_noise_var']


class GPError(ValueError):
    """Invalid GP settings or a factorisation that failed beyond repair."""


@dataclass(frozen=True)
class Hyperparameters:
    """
    Hyperparameters theta of one expert (Eq. 6 and Section 2.4).

    Attributes
    ----------
    length_scale
        kernel length-scale ``l`` [m].
    signal_var
        signal variance ``sf2`` (1 in the paper).
    noise_var
        noise variance ``sn2``.

    """

    length_scale: float = 1.0
    signal_var: float = 1.0
    noise_var: float = 0.1

    def __post_init__(self) -> None:
        for name in ('length_scale', 'signal_var', 'noise_var'):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                msg = f'{name} must be finite and > 0, got {v!r}'
                raise GPError(msg)

    def to_log(self) -> NDArray[np.float64]:
        """Return ``(3,)`` ``(log l, log sf2, log sn2)``."""
        return np.log([self.length_scale, self.signal_var, self.noise_var])

    @staticmethod
    def from_log(v: NDArray[np.float64]) -> Hyperparameters:
        """Return the hyperparameters of ``(3,)`` ``(log l, log sf2, log sn2)``."""
        e = np.exp(np.asarray(v, dtype=float))
        return Hyperparameters(float(e[0]), float(e[1]), float(e[2]))

    @property
    def kernel(self) -> Matern32:
        """Return the default point kernel at ``l`` and ``sf2`` (:attr:`GPExpert.kernel`)."""
        return Matern32(self.length_scale, self.signal_var)


@dataclass(frozen=True)
class HyperBounds:
    """Bounds of the hyperparameters (linear scale) for L-BFGS-B."""

    length_scale: tuple[float, float] = (0.05, 20.0)
    signal_var: tuple[float, float] = (1e-2, 1e2)
    noise_var: tuple[float, float] = (1e-4, 10.0)

    def log_bounds(self) -> NDArray[np.float64]:
        """Return ``(3, 2)`` bounds of ``(log l, log sf2, log sn2)``."""
        b: NDArray[np.float64] = np.log(np.array(
            [self.length_scale, self.signal_var, self.noise_var], dtype=float))
        if not np.all(np.isfinite(b)) or np.any(b[:, 0] > b[:, 1]):
            msg = f'bounds must be positive and ordered, got {self!r}'
            raise GPError(msg)
        return b


def cap_length_scale(bounds: HyperBounds, hyper: Hyperparameters, top: float
                     ) -> tuple[HyperBounds, Hyperparameters]:
    """
    Return ``bounds`` and ``hyper`` with the length-scale at most ``top`` [m].

    The lower bound drops to ``top / 2`` if it was higher, and the initial length-scale is
    capped to ``top``.

    """
    low = min(bounds.length_scale[0], 0.5 * top)
    return (replace(bounds, length_scale=(low, top)),
            replace(hyper, length_scale=min(hyper.length_scale, top)))


def floor_noise_var(bounds: HyperBounds, hyper: Hyperparameters, floor: float
                    ) -> tuple[HyperBounds, Hyperparameters]:
    """
    Return ``bounds`` and ``hyper`` with the noise variance's lower bound at ``floor``.

    The upper bound rises to ``floor`` if it was lower, and the initial noise variance is
    raised to ``floor`` if it was below it (it is kept where it is above).

    """
    if not (np.isfinite(floor) and floor > 0):
        msg = f'the noise floor must be a finite number > 0, got {floor!r}'
        raise GPError(msg)
    top = max(bounds.noise_var[1], floor)
    return (replace(bounds, noise_var=(floor, top)),
            replace(hyper, noise_var=max(hyper.noise_var, floor)))
