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
Point kernels: one interface, and the Matern covariance of Eq. 6 as its implementation.

A kernel is a stationary isotropic covariance ``k(r) = sf2 g(r / l)`` of the distance ``r``
between two points, with hyperparameters ``theta = (log l, log sf2)`` in log space. A kernel
writes only its unit profile ``g`` and ``d g / dlog l`` (:meth:`Kernel.evaluate_unit`, in
preallocated memory, the hot path); the point covariance in scikit-learn's call shape
``k(X, Y=None, eval_gradient=False)``, the integral covariances of
:mod:`imgp_mapping.gp.covariances` and the learning of :class:`~imgp_mapping.gp.expert.GPExpert`
follow from it, so a second kernel is one new class.

The node sets and integral covariances are re-exported here for the modules that import them
from this one.

"""

from __future__ import annotations

from abc import ABC, abstractmethod
import dataclasses
from dataclasses import dataclass
import functools
from typing import Callable, cast, Literal, overload, TYPE_CHECKING

from imgp_mapping.gp.covariances import (cross_covariance, expand_observations,
                                         node_cross_covariance, node_distance_blocks, NodeSet,
                                         observation_covariance, self_covariance,
                                         unit_covariance)
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.distance import cdist

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = ['Kernel', 'Matern32', 'NodeSet', 'SQRT3', 'cross_covariance', 'expand_observations',
           'kernel_factory', 'node_cross_covariance', 'node_distance_blocks',
           'observation_covariance', 'self_covariance', 'unit_covariance']

SQRT3 = float(np.sqrt(3.0))


class Kernel(ABC):
    """
    A stationary isotropic point kernel ``k(r) = sf2 g(r / l)``.

    Implementations are frozen dataclasses with the fields ``length_scale`` (``l`` [m]) and
    ``signal_var`` (``sf2``), and any fixed settings of their own, and they define
    :meth:`evaluate_unit`; everything else is derived here.

    """

    length_scale: float
    signal_var: float

    @abstractmethod
    def evaluate_unit(self, r: NDArray[np.float64], *, out: NDArray[np.float64],
                      scratch: NDArray[np.float64],
                      d_length: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """
        Evaluate ``k(r) / sf2`` into preallocated memory (the hot path of the integral kernels).

        The covariance is linear in ``sf2``, so callers scale the reduced matrices instead of
        the node matrices.

        Parameters
        ----------
        r
            distances [m]; only read.
        out
            array of ``r``'s shape for ``k``; may be ``r`` itself.
        scratch
            array of ``r``'s shape, overwritten.
        d_length
            if given, array of ``r``'s shape that receives ``(dk / dlog l) / sf2``.

        Returns
        -------
        k
            ``out``.

        """

    @property
    def theta(self) -> NDArray[np.float64]:
        """``(2,)`` log hyperparameters ``(log l, log sf2)``."""
        return np.log([self.length_scale, self.signal_var])

    def clone_with_theta(self, theta: NDArray[np.float64]) -> Kernel:
        """Return this kernel with the ``(2,)`` log hyperparameters ``(log l, log sf2)``."""
        e = np.exp(np.asarray(theta, dtype=float))
        # Implementations are dataclasses (see the class docstring); mypy sees only Kernel.
        this = cast('DataclassInstance', self)
        return cast(Kernel, dataclasses.replace(this, length_scale=float(e[0]),
                                                signal_var=float(e[1])))

    @overload
    def from_distance(self, r: NDArray[np.float64],
                      eval_gradient: Literal[False] = False) -> NDArray[np.float64]: ...

    @overload
    def from_distance(self, r: NDArray[np.float64], eval_gradient: Literal[True]
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...

    def from_distance(self, r: NDArray[np.float64], eval_gradient: bool = False
                      ) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Return the covariance of distances, and its gradient in ``(log l, log sf2)``.

        Parameters
        ----------
        r
            distances [m], any shape ``S``.
        eval_gradient
            also return the gradient.

        Returns
        -------
        K or (K, dK)
            ``S`` covariances; ``S + (2,)`` derivatives w.r.t. ``log l`` and ``log sf2``.

        """
        if eval_gradient:
            k, d_l = self.value_and_length_derivative(r)
            return k, np.stack([d_l, k], axis=-1)
        r = np.asarray(r, dtype=float)
        k = self.evaluate_unit(r, out=np.empty_like(r), scratch=np.empty_like(r))
        k *= self.signal_var
        return k

    def value_and_length_derivative(self, r: NDArray[np.float64]
                                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return ``k(r)`` and ``dk / dlog l`` of distances ``r`` [m] (same shape)."""
        r = np.asarray(r, dtype=float)
        d_l = np.empty_like(r)
        k = self.evaluate_unit(r, out=np.empty_like(r), scratch=np.empty_like(r), d_length=d_l)
        k *= self.signal_var
        d_l *= self.signal_var
        return k, d_l

    @overload
    def __call__(self, x: NDArray[np.float64], y: NDArray[np.float64] | None = None,
                 eval_gradient: Literal[False] = False) -> NDArray[np.float64]: ...

    @overload
    def __call__(self, x: NDArray[np.float64], y: NDArray[np.float64] | None,
                 eval_gradient: Literal[True]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...

    def __call__(self, x: NDArray[np.float64], y: NDArray[np.float64] | None = None,
                 eval_gradient: bool = False
                 ) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Return the covariance matrix of points, and optionally its gradient.

        Parameters
        ----------
        x
            ``(n, d)`` points [m].
        y
            ``(m, d)`` points [m]; ``None`` means ``x``.
        eval_gradient
            also return ``dK``, ``(n, m, 2)`` w.r.t. ``(log l, log sf2)``.

        Returns
        -------
        K or (K, dK)
            ``(n, m)`` covariance, and its gradient.

        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        r = cdist(x, x if y is None else np.atleast_2d(np.asarray(y, dtype=float)))
        if eval_gradient:
            return self.from_distance(r, True)
        return self.from_distance(r)

    def diag(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return the ``(n,)`` prior variances ``sf2`` at ``(n, d)`` points (``g(0) = 1``)."""
        return np.full(np.asarray(x).shape[0], self.signal_var)


@dataclass(frozen=True)
class Matern32(Kernel):
    """
    Matern covariance with ``nu = 3/2`` and a signal variance (Eq. 6).

    ``k(r) = sf2 (1 + sqrt(3) r / l) exp(-sqrt(3) r / l)``.

    Attributes
    ----------
    length_scale
        ``l`` [m].
    signal_var
        ``sf2``.
    precision
        of :func:`~imgp_mapping.gp.covariances.cross_covariance` with this kernel:
        ``'float32'`` computes the distances (from a centre near the points), the kernel and
        the reduction to observations in single precision, about twice as fast; every other
        covariance stays in double precision.

    """

    length_scale: float = 1.0
    signal_var: float = 1.0
    precision: Literal['float64', 'float32'] = 'float64'

    def evaluate_unit(self, r: NDArray[np.float64], *, out: NDArray[np.float64],
                      scratch: NDArray[np.float64],
                      d_length: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """
        Evaluate ``(1 + a r) exp(-a r)``, ``a = sqrt(3) / l`` (see :class:`Kernel`).

        ``r`` may be float32 (the cross-covariances' ``precision``): the work stays in it.
        """
        neg = np.multiply(r, -SQRT3 / self.length_scale, out=out)
        e = np.exp(neg, out=scratch)
        if d_length is not None:
            # d/dlog l of (1 + a r) exp(-a r) is (a r)^2 exp(-a r).
            np.multiply(neg, neg, out=d_length)
            d_length *= e
        np.subtract(1.0, neg, out=neg)
        neg *= e
        return neg


def kernel_factory(precision: Literal['float64', 'float32'] = 'float64'
                   ) -> Callable[[float, float], Kernel]:
    """Return an expert's ``(l, sf2) -> Matern32`` factory, cross-covariances in ``precision``."""
    if precision == 'float64':
        return Matern32
    if precision == 'float32':
        return functools.partial(Matern32, precision='float32')
    msg = f"precision must be 'float64' or 'float32', got {precision!r}"
    raise ValueError(msg)
