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
An expert's cross-covariance in float64 and float32, side by side (issue 14, point 7).

A seeded expert of returned beams in a 4 m room 36 m from the origin (the real_laser
profile's 0.3 m length-scale and 3-length-scale panels), against grids of points around it;
prints each size's milliseconds per call in both precisions, their ratio and the largest
entry error. Usage, from the repository root:

    PYTHONPATH=. python3 tools/cross_precision.py

"""

import time

from imgp_mapping.geometry.observations import Beams, beams_to_observations
from imgp_mapping.gp.covariances import cross_covariance, expand_observations
from imgp_mapping.gp.kernels import Matern32
from imgp_mapping.gp.quadrature import QuadratureConfig
import numpy as np


def main() -> None:
    rng = np.random.default_rng(0)
    centre = np.array([30.0, 20.0])
    for beams, points in ((150, 1024), (150, 300), (20, 50)):
        origins = centre + rng.uniform(-1, 1, (beams, 2))
        angle = rng.uniform(0, 2 * np.pi, beams)
        reach = rng.uniform(0.5, 4.0, beams)
        ends = origins + reach[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
        obs = beams_to_observations(Beams(origins, ends, np.ones(beams, dtype=bool)),
                                    stop_short=0.05)
        ns = expand_observations(obs, length_scale=0.3,
                                 quadrature=QuadratureConfig(panel_length=3.0))
        x = centre + rng.uniform(-4, 4, (points, 2))
        got = []
        for kernel in (Matern32(0.3, 1.0), Matern32(0.3, 1.0, 'float32')):
            cross_covariance(kernel, x, ns)
            reps = max(3, 2000 // beams)
            t0 = time.perf_counter()
            for _ in range(reps):
                k = cross_covariance(kernel, x, ns)
            got.append(((time.perf_counter() - t0) / reps * 1e3, k))
        print(f'{len(ns)} observations, {ns.n_nodes} nodes x {points} points: float64 '
              f'{got[0][0]:.2f} ms, float32 {got[1][0]:.2f} ms, ratio '
              f'{got[0][0] / got[1][0]:.2f}, largest entry error '
              f'{np.abs(got[0][1] - got[1][1]).max():.1e}')


if __name__ == '__main__':
    main()
