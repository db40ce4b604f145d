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
Reference implementations for the GP tests (as GPflow's ``tests/gpflow/kernels/reference.py``).

``SquaredExponential`` is a second kernel written only here: that it plugs into the integral
covariances and the expert and passes the same checks as Matern-3/2 shows that a new kernel is
one new class. The other helpers are naive loops the vectorised code is compared with.
"""

from __future__ import annotations

from dataclasses import dataclass

from imgp_mapping.geometry.observations import Beams, beams_to_observations
from imgp_mapping.gp.kernels import Kernel, Matern32
import numpy as np


@dataclass(frozen=True)
class SquaredExponential(Kernel):
    """``k(r) = sf2 exp(-r^2 / (2 l^2))``, ``dk / dlog l = k r^2 / l^2``."""

    length_scale: float = 1.0
    signal_var: float = 1.0

    def evaluate_unit(self, r, *, out, scratch, d_length=None):
        half = np.multiply(r, r, out=scratch)
        half *= 1.0 / self.length_scale ** 2
        np.exp(-0.5 * half, out=out)
        if d_length is not None:
            np.multiply(out, half, out=d_length)
        return out


KERNELS = [Matern32(0.7, 2.3), SquaredExponential(0.9, 1.4)]
KERNEL_IDS = ['matern32', 'squared_exponential']


def profile(kernel, r):
    """Return ``k(r)`` for a scalar distance, written out per kernel (not via the class)."""
    if isinstance(kernel, Matern32):
        a = np.sqrt(3.0) * r / kernel.length_scale
        return kernel.signal_var * (1.0 + a) * np.exp(-a)
    return kernel.signal_var * np.exp(-0.5 * (r / kernel.length_scale) ** 2)


def scan_obs(rng, form='integral', scans=3, per_scan=6):
    """Return beams of a few scans from random origins: hits and free segments."""
    origins = np.repeat(rng.uniform(0.0, 6.0, (scans, 2)), per_scan, axis=0)
    angle = rng.uniform(0.0, 2.0 * np.pi, scans * per_scan)
    reach = rng.uniform(0.3, 6.0, scans * per_scan)
    hit = rng.random(scans * per_scan) < 0.6
    ends = origins + reach[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    return beams_to_observations(Beams(origins, ends, hit), segment_form=form)


def brute_covariance(kernel, ns):
    """Naive double loop over observations and their nodes."""
    n = len(ns)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            for a in range(ns.starts[i], ns.starts[i] + ns.counts[i]):
                for b in range(ns.starts[j], ns.starts[j] + ns.counts[j]):
                    r = np.linalg.norm(ns.nodes[a] - ns.nodes[b])
                    out[i, j] += ns.weights[a] * ns.weights[b] * profile(kernel, r)
    return out
