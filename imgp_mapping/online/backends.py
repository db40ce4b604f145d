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
The session's mapping backends: one interface (``add``, ``iterate``, ``predict``), two models.

``'imgp'`` wraps :class:`imgp_mapping.models.imgp.mixture.IMGPMap`, ``'ogm'`` the log-odds grid
:class:`imgp_mapping.models.ogm.OccupancyGridMap` (its variance is the Bernoulli variance
``p (1 - p)`` of observed cells and :data:`UNOBSERVED_VARIANCE` elsewhere). Each model is
imported when its backend is made, so a session of one kind never loads the other.

"""

from __future__ import annotations

import math
from typing import Any, TYPE_CHECKING

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, concat_beams
from imgp_mapping.gp.quadrature import QuadratureConfig
from imgp_mapping.options import carry
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from imgp_mapping.online.session import SessionConfig  # the session builds backends

__all__ = ['UNOBSERVED_VARIANCE', 'make_backend']

#: Variance reported by the ``'ogm'`` backend for cells no beam touched (the latent prior's
#: unit signal variance; observed cells have ``p (1 - p) <= 0.25``).
UNOBSERVED_VARIANCE = 1.0


class _ImgpBackend:
    """OM_IMGP through :class:`imgp_mapping.models.imgp.mixture.IMGPMap`."""

    deterministic = False

    def __init__(self, config: SessionConfig, rng: np.random.Generator) -> None:
        # Imported late: the 'ogm' backend does not need it.
        from imgp_mapping.models.imgp import mixture

        # Every option the session shares with the mixture, the offline loop's too.
        mix = carry(config, mixture.IMGPConfig, quadrature=QuadratureConfig(
            panel_length=config.quadrature_panel_length,
            panel_nodes=config.quadrature_panel_nodes))
        if math.isfinite(config.max_length_scale):
            mix = mix.with_max_length_scale(config.max_length_scale)
        self._model = mixture.IMGPMap(mix, rng=rng)

    @property
    def n_experts(self) -> int:
        return int(self._model.n_experts)

    def add(self, beams: Beams, obs: Any) -> None:
        self._model.add(obs)

    def iterate(self) -> dict[str, float]:
        stats = self._model.iterate()
        return {k: float(v) for k, v in getattr(stats, 'timings', {}).items()}

    def predict(self, grid: GridSpec, mask: NDArray[np.bool_] | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if mask is None:
            prob, var = self._model.predict(grid.cell_centers())
            return (np.asarray(prob, dtype=float).reshape(grid.shape),
                    np.asarray(var, dtype=float).reshape(grid.shape))
        flat = np.flatnonzero(mask.ravel())
        out_p = np.full(grid.size, 0.5)
        out_v = np.full(grid.size, UNOBSERVED_VARIANCE)
        if flat.shape[0]:
            prob, var = self._model.predict(grid.cell_centers()[flat])
            out_p[flat] = np.asarray(prob, dtype=float)
            out_v[flat] = np.asarray(var, dtype=float)
            out_v[~mask.ravel()] = max(UNOBSERVED_VARIANCE, float(np.max(out_v[flat])))
        return out_p.reshape(grid.shape), out_v.reshape(grid.shape)


class _OgmBackend:
    """The log-odds grid through :class:`imgp_mapping.models.ogm.OccupancyGridMap`."""

    deterministic = True
    n_experts = 1

    def __init__(self, config: SessionConfig, rng: np.random.Generator) -> None:
        from imgp_mapping.models import ogm

        self._cls = ogm.OccupancyGridMap
        self._beams: list[Beams] = []
        self._applied = 0
        self._grid: GridSpec | None = None
        self._map: Any = None

    def add(self, beams: Beams, obs: Any) -> None:
        self._beams.append(beams)

    def iterate(self) -> dict[str, float]:
        return {}

    def predict(self, grid: GridSpec, mask: NDArray[np.bool_] | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if grid != self._grid:
            self._map, self._grid, self._applied = self._cls(grid), grid, 0
        if self._applied < len(self._beams):
            self._map.update(concat_beams(self._beams[self._applied:]))
            self._applied = len(self._beams)
        prob = np.asarray(self._map.probability(), dtype=float).reshape(grid.shape)
        observed = np.asarray(self._map.observed(), dtype=bool).reshape(grid.shape)
        var = np.where(observed, prob * (1.0 - prob), UNOBSERVED_VARIANCE)
        return prob, var


def make_backend(config: SessionConfig, rng: np.random.Generator) -> Any:
    """Return the backend ``config.backend`` names, drawing its randomness from ``rng``."""
    if config.backend == 'imgp':
        return _ImgpBackend(config, rng)
    return _OgmBackend(config, rng)
