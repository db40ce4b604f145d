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
Clenshaw-Curtis quadrature on the unit interval, and its node counts for beam segments.

The integral kernels of Eq. 7 have no closed form for the Matern covariance, so the paper
integrates them numerically by Clenshaw-Curtis quadrature. A segment of length ``L`` is cut into
``P`` equal panels and each panel carries an ``m``-node Clenshaw-Curtis rule (composite rule,
panel ends shared), so the node count follows ``L`` over the length-scale: a 0.3 m segment gets
a few nodes, an 8 m one many. Panels keep the rule accurate where the integrand is only
piecewise smooth (the Matern kink at ``r = 0`` on the diagonal of a segment's self-covariance and
at a scan's shared beam origin).

"""

from __future__ import annotations

from dataclasses import dataclass
import functools

import numpy as np
from numpy.typing import NDArray

__all__ = ['QuadratureConfig', 'QuadratureError', 'clenshaw_curtis', 'composite_clenshaw_curtis',
           'segment_rule']


class QuadratureError(ValueError):
    """A quadrature rule that cannot be built."""


@functools.lru_cache(maxsize=64)
def _cc_cached(n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if n == 1:
        return np.array([0.5]), np.array([1.0])
    big_n = n - 1
    theta = np.pi * np.arange(n) / big_n
    k = np.arange(1, big_n // 2 + 1)
    b = np.where(2 * k == big_n, 1.0, 2.0)
    series = (b[None, :] / (4.0 * k[None, :] ** 2 - 1.0)
              * np.cos(2.0 * k[None, :] * theta[:, None])).sum(axis=1)
    c = np.full(n, 2.0)
    c[0] = c[-1] = 1.0
    w = c / big_n * (1.0 - series)
    # x = cos(theta) runs from 1 to -1; u = (1 - x) / 2 runs from 0 to 1.
    u = 0.5 * (1.0 - np.cos(theta))
    nodes, weights = u, 0.5 * w
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights


def clenshaw_curtis(n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Return the ``n``-node Clenshaw-Curtis rule on [0, 1].

    ``int_0^1 g(u) du ~= sum_j w_j g(u_j)`` with ``u_j = (1 - cos(j pi / (n - 1))) / 2``; exact
    for polynomials of degree ``n - 1``. ``n = 1`` is the midpoint rule.

    Parameters
    ----------
    n
        number of nodes (>= 1).

    Returns
    -------
    nodes, weights
        ``(n,)`` nodes in [0, 1] ascending and ``(n,)`` weights summing to 1 (read-only).

    """
    if n < 1:
        msg = f'need at least one node, got {n!r}'
        raise QuadratureError(msg)
    return _cc_cached(int(n))


def composite_clenshaw_curtis(panels: int,
                              m: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Return a composite Clenshaw-Curtis rule on [0, 1] with equal panels.

    ``int_0^1 g(u) du ~= sum_p sum_j w_j / P * g((p + u_j) / P)``, adjacent panels sharing their
    end node, so the rule has ``P (m - 1) + 1`` nodes for ``m >= 2``.

    Parameters
    ----------
    panels
        number of panels ``P`` (>= 1).
    m
        nodes per panel (>= 2; 1 gives the composite midpoint rule with ``P`` nodes).

    Returns
    -------
    nodes, weights
        nodes in [0, 1] ascending and weights summing to 1.

    """
    if panels < 1:
        msg = f'need at least one panel, got {panels!r}'
        raise QuadratureError(msg)
    u, w = clenshaw_curtis(m)
    if m == 1:
        return (np.arange(panels) + 0.5) / panels, np.full(panels, 1.0 / panels)
    starts = np.arange(panels)[:, None]
    nodes = ((starts + u[None, :]) / panels)[:, :-1].ravel()
    weights = np.tile(w[:-1] / panels, (panels, 1))
    weights[1:, 0] += w[-1] / panels
    weights = weights.ravel()
    return (np.append(nodes, 1.0), np.append(weights, w[-1] / panels))


@dataclass(frozen=True)
class QuadratureConfig:
    """
    How many quadrature nodes a segment gets.

    A segment of length ``L`` is split into ``P = clip(ceil(L / (panel_length * l)),
    1, max_panels)`` panels of ``panel_nodes`` nodes each, ``l`` being the reference
    length-scale, so there are about ``(panel_nodes - 1) / panel_length`` nodes per
    length-scale. A segment that fits in one panel gets
    ``clip(ceil(panel_nodes * L / (panel_length * l)), min_nodes, panel_nodes)`` nodes, so a
    short segment can get fewer. Points get one node with weight 1. The defaults (3 nodes per
    length-scale, at least 7 per segment) keep the relative error of the integral kernels
    below 1e-3 against ``scipy.integrate`` (``test/gp/test_quadrature.py``), also for segments
    that share an end point and for a segment with itself; fewer nodes on short segments
    (``min_nodes=3``) cost accuracy on their self-covariance (docs/results.md,
    "Implementation timings").

    Attributes
    ----------
    panel_length
        panel length in length-scales.
    panel_nodes
        Clenshaw-Curtis nodes per panel (2 to 1023).
    min_nodes
        fewest nodes of a segment (2 <= min_nodes <= panel_nodes; ``None``: panel_nodes).
    max_panels
        cap on the panels per segment.

    """

    panel_length: float = 2.0
    panel_nodes: int = 7
    min_nodes: int | None = None
    max_panels: int = 64

    def __post_init__(self) -> None:
        if not (np.isfinite(self.panel_length) and self.panel_length > 0):
            msg = f'panel_length must be > 0, got {self.panel_length!r}'
            raise QuadratureError(msg)
        if not 2 <= self.panel_nodes <= 1023:
            msg = f'panel_nodes must be in [2, 1023], got {self.panel_nodes!r}'
            raise QuadratureError(msg)
        if self.min_nodes is not None and not 2 <= self.min_nodes <= self.panel_nodes:
            msg = f'need 2 <= min_nodes <= panel_nodes, got {self.min_nodes!r}'
            raise QuadratureError(msg)
        if self.max_panels < 1:
            msg = f'max_panels must be >= 1, got {self.max_panels!r}'
            raise QuadratureError(msg)

    def panels(self, lengths: NDArray[np.float64], length_scale: float) -> NDArray[np.intp]:
        """
        Return the panel counts of segments.

        Parameters
        ----------
        lengths
            ``(n,)`` segment lengths [m].
        length_scale
            reference length-scale [m].

        Returns
        -------
        panels
            ``(n,)`` panels per segment.

        """
        p = np.ceil(np.asarray(lengths, dtype=float) / (self.panel_length * length_scale))
        return np.clip(p, 1, self.max_panels).astype(np.intp)

    def nodes(self, lengths: NDArray[np.float64], length_scale: float) -> NDArray[np.intp]:
        """
        Return the nodes per panel of segments.

        Parameters
        ----------
        lengths
            ``(n,)`` segment lengths [m].
        length_scale
            reference length-scale [m].

        Returns
        -------
        nodes
            ``(n,)`` nodes per panel.

        """
        frac = np.asarray(lengths, dtype=float) / (self.panel_length * length_scale)
        low = self.panel_nodes if self.min_nodes is None else self.min_nodes
        single = np.clip(np.ceil(self.panel_nodes * frac), low, self.panel_nodes)
        return np.where(frac > 1.0, self.panel_nodes, single).astype(np.intp)


def segment_rule(panels: int, m: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the composite rule with ``panels`` panels of ``m`` nodes (cached, read-only)."""
    return _segment_rule_cached(int(panels), int(m))


@functools.lru_cache(maxsize=256)
def _segment_rule_cached(panels: int, m: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    nodes, weights = composite_clenshaw_curtis(panels, m)
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights
