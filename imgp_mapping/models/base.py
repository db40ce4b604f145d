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
The interface every map model offers the mapping pipeline (:mod:`imgp_mapping.models.pipeline`).

A map model takes beams and their observations (:meth:`MapModel.add`), improves itself one
step at a time (:meth:`MapModel.iterate`: a Gibbs sweep and expert training for OM_IMGP, the
hyperparameter fit for OM_GP, nothing for the log-odds grid) and predicts the occupancy
probability and latent variance of grid cells (:meth:`MapModel.predict`). A ``deterministic``
model gives the same map at every iteration, so neither more iterations nor the median of
Alg. 1, line 10 change it. The models themselves, behind this interface, are registered by
name in :mod:`imgp_mapping.models.adapters`.

"""

from __future__ import annotations

from typing import Mapping, Protocol

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, Observations
import numpy as np
from numpy.typing import NDArray

__all__ = ['MapModel', 'ModelError', 'UNOBSERVED_VARIANCE', 'cell_centres']

#: Variance of a cell no model predicted: the latent prior's unit signal variance, so that the
#: cell reads as unknown (the log-odds grid's observed cells have ``p (1 - p) <= 0.25``).
UNOBSERVED_VARIANCE = 1.0


class ModelError(ValueError):
    """A map model used out of order, or an unknown model name."""


class MapModel(Protocol):
    """
    A map model as the pipeline runs it.

    Attributes
    ----------
    deterministic
        True when every iteration gives the same map (no median is taken over its maps).

    """

    deterministic: bool

    @property
    def n_experts(self) -> int:
        """Return the number of experts (1 for a single GP or the grid)."""
        ...

    @property
    def stats(self) -> Mapping[str, int]:
        """Return counts of the last iteration (e.g. OM_IMGP's ``moves``); empty for none."""
        ...

    def add(self, beams: Beams | None, observations: Observations) -> None:
        """
        Add training data.

        Parameters
        ----------
        beams
            the beams (the log-odds grid maps these); None when only the observations are
            known, which the GP models are built on.
        observations
            the beams' hit points and free segments.

        """
        ...

    def iterate(self) -> dict[str, float]:
        """Improve the model one step; return seconds per phase (``'learning'``, ...)."""
        ...

    def predict(self, grid: GridSpec, cells: NDArray[np.intp] | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Predict cells of a grid (Eq. 8 for the GP models).

        Parameters
        ----------
        grid
            the grid.
        cells
            ``(m,)`` flat row-major indices of the cells to predict; None for every cell.

        Returns
        -------
        prob, var
            ``(m,)`` (or ``(H * W,)``) occupancy probability and latent variance.

        """
        ...


def cell_centres(grid: GridSpec, cells: NDArray[np.intp] | None) -> NDArray[np.float64]:
    """
    Return ``(m, 2)`` centres [m] of flat cells, equal to ``grid.cell_centers()[cells]``.

    Computed from the indices alone, so a block of cells costs its size, not the grid's.

    """
    if cells is None:
        return grid.cell_centers()
    cells = np.asarray(cells, dtype=np.intp)
    # The same float operations as GridSpec.cell_centers, so the centres are bit-identical.
    xs = grid.origin_x + (cells % grid.width + 0.5) * grid.resolution
    ys = grid.origin_y + (cells // grid.width + 0.5) * grid.resolution
    return np.column_stack([xs, ys])
