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
The map models behind the one interface of :mod:`imgp_mapping.models.base`, by method name.

``'ogm'``: the log-odds grid (:class:`OGMModel`), ``'gp'``: OM_GP (:class:`GPModel`),
``'imgp'``: OM_IMGP (:class:`imgp_mapping.models.imgp.mixture.IMGPModel`, next to the mixture
it wraps). :func:`make_model` builds one from its name; a new method is one class and one entry
in :data:`MODELS`. Each model is imported when it is made, so a user of one never loads the
others.

"""

from __future__ import annotations

import time
from typing import Any, Callable, Mapping, TYPE_CHECKING

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, concat_beams, Observations
from imgp_mapping.models.base import cell_centres, MapModel, ModelError, UNOBSERVED_VARIANCE
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from imgp_mapping.models.imgp.config import IMGPConfig
    from imgp_mapping.models.ogm import OccupancyGridMap, SensorModel
    from imgp_mapping.models.omgp import OMGP, OMGPConfig

__all__ = ['GPModel', 'METHODS', 'MODELS', 'OGMModel', 'make_model']


class OGMModel:
    """
    The log-odds grid (:class:`~imgp_mapping.models.ogm.OccupancyGridMap`) as a map model.

    Beams are counted on the grid of the first prediction (again from the start when a later
    prediction asks for another grid, as the online session's growing grid does). Its variance
    is the Bernoulli variance ``p (1 - p)`` of observed cells and
    :data:`~imgp_mapping.models.base.UNOBSERVED_VARIANCE` elsewhere.

    Parameters
    ----------
    config
        inverse sensor model (default: OctoMap's bounds, see
        :class:`~imgp_mapping.models.ogm.SensorModel`).
    rng
        unused: the grid is deterministic.

    """

    deterministic = True
    n_experts = 1

    def __init__(self, config: SensorModel | None = None, *,
                 rng: np.random.Generator | None = None) -> None:
        from imgp_mapping.models.ogm import SensorModel

        self.config = SensorModel() if config is None else config
        self._beams: list[Beams] = []
        self._applied = 0
        self._map: OccupancyGridMap | None = None

    @property
    def stats(self) -> Mapping[str, int]:
        """Return no counts: the grid does not iterate."""
        return {}

    @property
    def grid_map(self) -> OccupancyGridMap:
        """Return the grid of the last prediction, every beam added counted."""
        if self._map is None:
            msg = f'predict before reading the map ({len(self._beams)} beam batches added)'
            raise ModelError(msg)
        return self._map

    def add(self, beams: Beams | None, observations: Observations) -> None:
        """Keep the beams; they are counted on the grid of the next prediction."""
        if beams is None:
            msg = f'the log-odds grid maps beams, got only {len(observations)} observations'
            raise ModelError(msg)
        self._beams.append(beams)

    def iterate(self) -> dict[str, float]:
        """Do nothing: the counts are the map."""
        return {}

    def predict(self, grid: GridSpec, cells: NDArray[np.intp] | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the probability and variance of cells (every cell if None), flat."""
        from imgp_mapping.models.ogm import OccupancyGridMap

        if self._map is None or self._map.grid != grid:
            m = self.config
            self._map = OccupancyGridMap(grid, p_hit=m.p_hit, p_miss=m.p_miss, clamp=m.clamp)
            self._applied = 0
        if self._applied < len(self._beams):
            self._map.update(concat_beams(self._beams[self._applied:]))
            self._applied = len(self._beams)
        prob = np.asarray(self._map.probability(), dtype=float).ravel()
        observed = np.asarray(self._map.observed(), dtype=bool).ravel()
        var = np.where(observed, prob * (1.0 - prob), UNOBSERVED_VARIANCE)
        if cells is None:
            return prob, var
        return prob[cells], var[cells]


class GPModel:
    """
    OM_GP (:class:`~imgp_mapping.models.omgp.OMGP`) as a map model.

    An iteration learns the GP on every observation added (``'learning'``), if any were added
    since the last one; more iterations change nothing, so the model is deterministic.

    Parameters
    ----------
    config
        OM_GP's settings.
    rng
        unused: the fit is deterministic.

    """

    deterministic = True
    n_experts = 1

    def __init__(self, config: OMGPConfig | None = None, *,
                 rng: np.random.Generator | None = None) -> None:
        from imgp_mapping.models.omgp import OMGPConfig

        self.config = OMGPConfig() if config is None else config
        self._parts: list[Observations] = []
        self._fitted = 0
        self._model: OMGP | None = None

    @property
    def stats(self) -> Mapping[str, int]:
        """Return no counts: one fit is all OM_GP does."""
        return {}

    @property
    def model(self) -> OMGP:
        """Return the fitted OM_GP."""
        if self._model is None:
            msg = f'iterate before reading the model ({len(self._parts)} batches added)'
            raise ModelError(msg)
        return self._model

    def add(self, beams: Beams | None, observations: Observations) -> None:
        """Keep observations for the next fit."""
        self._parts.append(observations)

    def iterate(self) -> dict[str, float]:
        """Learn the GP and its squashing (Eqs. 5-8) on everything added, once."""
        from imgp_mapping.models.omgp import OMGP

        if self._fitted == len(self._parts) and self._model is not None:
            return {}
        if not self._parts:
            msg = 'no observations to learn OM_GP on'
            raise ModelError(msg)
        obs = self._parts[0] if len(self._parts) == 1 else Observations.concat(self._parts)
        t0 = time.perf_counter()
        self._model = OMGP(self.config).fit(obs)
        self._fitted = len(self._parts)
        return {'learning': time.perf_counter() - t0}

    def predict(self, grid: GridSpec, cells: NDArray[np.intp] | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the probability and latent variance of cells (every cell if None), flat."""
        return self.model.predict(cell_centres(grid, cells))


def _imgp(config: IMGPConfig | None = None, *, rng: np.random.Generator) -> MapModel:
    # Late, as every model here: a user of the grid never loads the mixture.
    from imgp_mapping.models.imgp.mixture import IMGPModel

    return IMGPModel(config, rng=rng)


#: map model factories by method name: ``factory(config or None, rng=...)``
MODELS: dict[str, Callable[..., MapModel]] = {'ogm': OGMModel, 'gp': GPModel, 'imgp': _imgp}
METHODS: tuple[str, ...] = tuple(MODELS)


def make_model(method: str, config: Any = None, *, rng: np.random.Generator) -> MapModel:
    """
    Return a fresh map model of a method.

    Parameters
    ----------
    method
        ``'ogm'``, ``'gp'`` or ``'imgp'``.
    config
        the model's config (:class:`~imgp_mapping.models.ogm.SensorModel`,
        :class:`~imgp_mapping.models.omgp.OMGPConfig`,
        :class:`~imgp_mapping.models.imgp.config.IMGPConfig`); None for its defaults.
    rng
        the model's only source of randomness.

    """
    try:
        factory = MODELS[method]
    except KeyError:
        msg = f'method must be one of {METHODS}, got {method!r}'
        raise ModelError(msg) from None
    return factory(config, rng=rng)
