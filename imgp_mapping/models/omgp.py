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
OM_GP: the occupancy map of one Gaussian process (the paper's "previous approach").

One :class:`~imgp_mapping.gp.expert.GPExpert` over all hit points and free segments,
hyperparameters
learned by the marginal likelihood, probabilities by PLSC (Eq. 8). Timings follow Table 1:
``learning`` is the hyperparameter training plus the factorisation and the PLSC fit,
``prediction`` the map prediction.

Learning can run on a coarser quadrature (``learning_quadrature``, off by default): every step
then costs less, but on the two-robot scenario one node per length-scale biased the learned
length-scale up and cost AUC (docs/results.md, "Measurements behind the design choices", "OM_GP
learning quadrature"); the default learns on ``quadrature`` itself with
the covariance interpolated in ``log l`` between knots (:class:`~imgp_mapping.gp.expert.GPExpert`).
The final factorisation and the prediction always use ``quadrature``.

"""

from __future__ import annotations

from dataclasses import dataclass
import time
from typing import Literal

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.expert import GPExpert, HyperBounds, Hyperparameters
from imgp_mapping.gp.plsc import PLSC, plsc_from_expert
from imgp_mapping.gp.quadrature import QuadratureConfig
import numpy as np
from numpy.typing import NDArray

__all__ = ['OMGP', 'OMGPConfig', 'OMGPError']


class OMGPError(RuntimeError):
    """OM_GP used out of order."""


@dataclass(frozen=True)
class OMGPConfig:
    """
    Settings of OM_GP.

    Attributes
    ----------
    hyper
        initial hyperparameters.
    bounds
        hyperparameter bounds.
    quadrature
        quadrature of the final factorisation and the prediction.
    learning_quadrature
        quadrature during hyperparameter learning; ``None`` means ``quadrature``.
    max_iter
        L-BFGS-B iterations.
    learn_signal_var
        learn ``sf2`` (the paper fixes it at 1).
    block
        test points per prediction block.
    plsc_free
        what the squashing's free class is fitted to (:func:`~imgp_mapping.gp.plsc.class_moments`:
        the segments' LOO moments, or predictions at points along them).

    """

    hyper: Hyperparameters = Hyperparameters()
    bounds: HyperBounds = HyperBounds()
    quadrature: QuadratureConfig = QuadratureConfig()
    learning_quadrature: QuadratureConfig | None = None
    max_iter: int = 50
    learn_signal_var: bool = True
    block: int = 2048
    plsc_free: Literal['segments', 'points'] = 'segments'


class OMGP:
    """
    The single-GP occupancy map.

    Parameters
    ----------
    config
        settings.

    """

    def __init__(self, config: OMGPConfig = OMGPConfig()) -> None:
        self.config = config
        self.expert: GPExpert | None = None
        self.plsc: PLSC | None = None
        self.timings: dict[str, float] = {}

    def fit(self, obs: Observations) -> OMGP:
        """
        Learn the GP and the PLSC squashing on observations (Eqs. 5-8).

        Parameters
        ----------
        obs
            hit points and free segments.

        Returns
        -------
        self
            for chaining; ``timings['learning']`` holds the seconds taken.

        """
        cfg = self.config
        t0 = time.perf_counter()
        hyper = cfg.hyper
        if cfg.max_iter > 0 and cfg.learning_quadrature is not None:
            coarse = GPExpert(obs, hyper=hyper, quadrature=cfg.learning_quadrature,
                              bounds=cfg.bounds, learn_signal_var=cfg.learn_signal_var)
            coarse.fit(max_iter=cfg.max_iter)
            hyper = coarse.hyper
        expert = GPExpert(obs, hyper=hyper, quadrature=cfg.quadrature, bounds=cfg.bounds,
                          learn_signal_var=cfg.learn_signal_var)
        if cfg.max_iter > 0 and cfg.learning_quadrature is None:
            expert.fit(max_iter=cfg.max_iter)
        self.expert = expert
        self.plsc = plsc_from_expert(expert, cfg.plsc_free)
        self.timings['learning'] = time.perf_counter() - t0
        return self

    def predict(self,
                points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Return the occupancy probability and latent variance at points (Eq. 8).

        Parameters
        ----------
        points
            ``(m, 2)`` query points [m], e.g. ``GridSpec.cell_centers()``.

        Returns
        -------
        prob, var
            ``(m,)`` ``p(occupied)`` and the latent predictive variance;
            ``timings['prediction']`` holds the seconds taken.

        """
        if self.expert is None or self.plsc is None:
            msg = f'fit OM_GP before predicting ({len(np.asarray(points))} points)'
            raise OMGPError(msg)
        t0 = time.perf_counter()
        mean, var = self.expert.predict(points, block=self.config.block)
        prob = self.plsc.probability(mean, var)
        self.timings['prediction'] = time.perf_counter() - t0
        return prob, var
