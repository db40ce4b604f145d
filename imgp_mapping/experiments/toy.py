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
The one-dimensional toy example of Section 4.1 (Fig. 2).

Three functions with different length-scales on ``[0, 1)``, ``[1, 2)`` and ``[2, 3)``; 50
random inputs per region with noise variances 1, 1.5 and 1. The paper says a single GP, with
one length-scale, misfits the third region and the infinite mixture (alpha = 1, phi = 0.01,
50 iterations) fits all three with the element-wise median of its sampled predictions (see
:func:`toy_config` for the gating length-scale).

The 1-D inputs are embedded as points ``(x, 0)`` so the 2-D experts and gate serve unchanged.

What the measurements say (RMSE against the truth per region over seeds 0-9, for the two
readings of theta, :func:`toy_config`'s ``theta``; ``python3 -m imgp_mapping reproduce --out DIR
--methods imgp --toy-seeds 10`` prints them in ``report.md``; the figures, with their commits,
are in docs/results.md, "The toy example (Fig. 2)"). ``learned`` (the default) learns
``{sf2, sn2, l}`` within the GP's default bounds; ``paper`` is the paper's ``theta = {sn2, l}``
with ``sf2`` fixed at 1, for the GP and for every expert. The GP rows are deterministic; the
IMGP rows are Gibbs chains that amplify rounding, so small differences between runs are noise
(results.md gives the size seen).

- Neither reading reproduces both halves of the paper's claim. With the paper's theta the
  single GP does misfit the third region, as Fig. 2b says; but so does every zero-mean GP with
  ``sf2 = 1``, the mixture's experts and three GPs trained on the true regions included: an
  offset of 7 is seven prior standard deviations, so each GP's marginal likelihood explains
  it with a long length-scale (the third region's GP mostly ends on the upper bound of ``l``)
  and calls much of the sinusoid of amplitude 2 noise (``sn2`` well above the true 1); the
  quartic of the second region (range -10.4 to 6) gets an ``sn2`` well above the true 1.5.
  So the paper's claim does not reproduce at phi = 0.01 nor at 0.1 under either reading:
  Fig. 2c's fit of the third region needs a GP that can reach 7, i.e. a learned (or
  data-scaled) ``sf2``, and then the single GP fits it too. Bounding ``l`` at 1 (the map's
  bound) changes nothing. The paper implies no mean function, so we add none; centring the
  data on its mean would shift it little against offsets of 7 and -5 (not measured), and
  ``sf2`` fixed at the data's variance (i.e. standardised data) gives about the learned
  column.
- With ``sf2`` learned, the single GP fits the third region honestly (its ``l`` is short
  enough for the period 0.25; its optimum is the same from ``l`` = 0.1, 0.3, 1 and 3, so it
  is not a local minimum): three GPs on the true regions gain little there, and nothing in
  the second. scikit-learn's GP with the same kernel and bounds learns the same length-scale
  and misses each region by the same RMSE within 5%, under either reading (``test_toy``).
  What a mixture wins is the first region, where one expert can learn a long, flat fit the
  single GP's short length-scale cannot.
- At phi = 0.01, a tenth of the mean spacing of the inputs (0.02), the gate of Eq. 15 is a
  nearest-neighbour rule: singletons opened by Eq. 16 grow by their neighbours into experts
  of a few points (more experts than at phi = 0.1), too small to learn from, and each test
  point near them is gated to them. Their zero-mean fits of a few noisy points (noise
  variance 1 and 1.5) make the steps of Fig. 2c and cost the second region; started from the
  true regions the sampler still fragments them, so it is not the k-means start; a prior
  cut-off of 0 or a cut-off of 5 phi change nothing, training experts down to 3 points
  neither, and more iterations fragment further. With phi = 0.1 the gate pools about five
  neighbours and the mixture comes close to the true-region fit everywhere.
- The paper's Eq. 15 writes ``K_phi`` with ``phi_d^2``; a reading with 0.01 as ``phi^2``
  (``exp(-d^2 / (2 * 0.01))``) is our phi = 0.1, the default column. Either way phi is
  :func:`toy_config`'s one change from the paper.

"""

from __future__ import annotations

from dataclasses import dataclass
import math
import pathlib
from typing import Any, Literal

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.expert import GPExpert, HyperBounds, Hyperparameters
from imgp_mapping.models.imgp import IMGPConfig, IMGPMap, MedianMap
import numpy as np
from numpy.typing import NDArray

__all__ = ['THETAS', 'ToyResult', 'fit_toy', 'fit_true_regions', 'run_toy', 'toy_config',
           'toy_data', 'toy_function']

REGIONS = ((0.0, 1.0), (1.0, 2.0), (2.0, 3.0))
NOISE_VARS = (1.0, 1.5, 1.0)
THETAS = ('learned', 'paper')


def toy_function(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """
    Return the ground truth of Fig. 2a.

    ``0.1 sin(4 pi x)`` on ``[0, 1)``, ``40 x^4 - 141 x^3 + 131 x^2 - 30`` on ``[1, 2)`` and
    ``2 sin(8 pi x - 16) + 7`` on ``[2, 3)``.

    Parameters
    ----------
    x
        ``(m,)`` inputs in ``[0, 3)``.

    Returns
    -------
    y
        ``(m,)`` function values.

    """
    x = np.asarray(x, dtype=float)
    return np.select([x < 1.0, x < 2.0],
                     [0.1 * np.sin(4 * np.pi * x), 40 * x ** 4 - 141 * x ** 3 + 131 * x ** 2 - 30],
                     2 * np.sin(8 * np.pi * x - 16) + 7)


def toy_data(rng: np.random.Generator, *, per_region: int = 50
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Draw the training set of Fig. 2a.

    Parameters
    ----------
    rng
        random generator.
    per_region
        inputs per region.

    Returns
    -------
    x, y
        ``(3 * per_region,)`` sorted inputs and noisy outputs.

    """
    xs, ys = [], []
    for (lo, hi), nv in zip(REGIONS, NOISE_VARS):
        x = rng.uniform(lo, hi, per_region)
        xs.append(x)
        ys.append(toy_function(x) + math.sqrt(nv) * rng.standard_normal(per_region))
    x, y = np.concatenate(xs), np.concatenate(ys)
    order = np.argsort(x)
    return x[order], y[order]


def _points(x: NDArray[np.float64], y: NDArray[np.float64] | None = None) -> Observations:
    xy = np.column_stack([x, np.zeros_like(x)])
    labels = np.zeros(x.shape[0]) if y is None else np.asarray(y, dtype=float)
    return Observations(xy, xy.copy(), labels, np.zeros(x.shape[0], dtype=bool))


def toy_config(*, theta: Literal['learned', 'paper'] = 'learned', **changes: Any) -> IMGPConfig:
    """
    Return the mixture settings of Fig. 2c: alpha = 1, 50 iterations, phi = 0.1.

    The paper's phi = 0.01 is a tenth of the mean spacing of the inputs (0.02), so most
    points gate on their one or two nearest neighbours and the mixture breaks into many small
    experts with jumps between them (see the module docstring): over seeds 0-9 its RMSE
    over all three regions is below the single GP's but above phi = 0.1's, the lowest of
    the values tried, so 0.1 is the default (docs/results.md, "The toy example (Fig. 2)");
    ``toy_config(phi=0.01)`` is the paper's setting. ``prediction='mixture'``
    (gate-weighted, instead of sampled test indicators) is an option too.

    One indicator per point; k-means starts three experts (Alg. 1, line 3); experts of at
    least 10 points learn their hyperparameters within the GP's default bounds from an
    initial guess scaled to the data (the map's bounds on ``l`` and ``sn2`` are for
    occupancy data). :func:`fit_toy` gives the single GP the same ``hyper``, ``bounds`` and
    ``learn_signal_var``.

    Parameters
    ----------
    theta
        ``'learned'``: every GP learns ``{sf2, sn2, l}`` from ``sf2`` = 100; ``'paper'``: the
        paper's ``theta = {sn2, l}`` with ``sf2`` fixed at 1 (Section 2.1). The paper's
        reading makes the single GP misfit the third region as Fig. 2b says, but the experts
        too (module docstring), so ``'learned'`` is the default.
    **changes
        further :class:`~imgp_mapping.models.imgp.config.IMGPConfig` fields (they override
        ``theta``).

    Returns
    -------
    config
        the mixture settings.

    Raises
    ------
    ValueError
        ``theta`` is not one of :data:`THETAS`.

    """
    if theta not in THETAS:
        msg = f'theta must be one of {THETAS}, got {theta!r}'
        raise ValueError(msg)
    sf2 = 100.0 if theta == 'learned' else 1.0
    base: dict[str, Any] = {
        'alpha': 1.0, 'phi': 0.1, 'gate_location': 'midpoint', 'units': 'observation',
        'max_iterations': 50, 'burn_in': 10, 'tolerance': 0.0, 'learn_iters': 5,
        'initial_learn_iters': 50, 'min_expert_size': 10, 'initial_expert_size': 50,
        'max_expert_size': 0, 'initial_partition': 'midpoints', 'plsc': 'expert',
        'hyper': Hyperparameters(length_scale=0.3, signal_var=sf2, noise_var=1.0),
        'bounds': HyperBounds(), 'learn_signal_var': theta == 'learned',
        # The paper's sampler and the exact (disk) gate: the toy's figures were measured so,
        # and 150 points need neither the fields nor Metropolis-Hastings of a real log.
        'sampler': 'gibbs', 'gate_backend': 'graph',
    }
    base.update(changes)
    return IMGPConfig(**base)


def fit_true_regions(x: NDArray[np.float64], y: NDArray[np.float64], grid: NDArray[np.float64],
                     *, config: IMGPConfig) -> NDArray[np.float64]:
    """
    Predict with one GP per true region, trained on that region's data (the reference).

    Parameters
    ----------
    x, y
        ``(n,)`` training inputs and outputs.
    grid
        ``(m,)`` test inputs in ``[0, 3)``.
    config
        the GPs' ``hyper``, ``bounds``, ``quadrature`` and ``learn_signal_var``.

    Returns
    -------
    mean
        ``(m,)`` each test input's predictive mean under its own region's GP.

    """
    mean = np.zeros(grid.shape[0])
    for lo, hi in REGIONS:
        train, test = (x >= lo) & (x < hi), (grid >= lo) & (grid < hi)
        gp = GPExpert(_points(x[train], y[train]), hyper=config.hyper, bounds=config.bounds,
                      quadrature=config.quadrature, learn_signal_var=config.learn_signal_var)
        gp.fit(max_iter=200)
        mean[test] = gp.predict(np.column_stack([grid[test], np.zeros(np.count_nonzero(test))]))[0]
    return mean


@dataclass(frozen=True)
class ToyResult:
    """
    The data and fits of Fig. 2.

    Attributes
    ----------
    x, y
        ``(n,)`` training inputs and outputs.
    grid
        ``(m,)`` dense test inputs.
    truth
        ``(m,)`` true function on ``grid``.
    gp_mean, gp_var
        ``(m,)`` single GP's predictive mean and latent variance (Fig. 2b).
    true_mean
        ``(m,)`` the reference: one GP per true region (:func:`fit_true_regions`).
    samples
        ``(iterations - burn_in, m)`` the mixture's sampled predictions (Fig. 2c, dots).
    imgp_median
        ``(m,)`` their element-wise median (Fig. 2c, red).
    rmse_gp, rmse_imgp
        root-mean-square errors against ``truth``.
    experts
        experts at the end.
    iterations
        Gibbs iterations.
    gp_hyper
        the single GP's learned hyperparameters.

    """

    x: NDArray[np.float64]
    y: NDArray[np.float64]
    grid: NDArray[np.float64]
    truth: NDArray[np.float64]
    gp_mean: NDArray[np.float64]
    gp_var: NDArray[np.float64]
    true_mean: NDArray[np.float64]
    samples: NDArray[np.float64]
    imgp_median: NDArray[np.float64]
    rmse_gp: float
    rmse_imgp: float
    experts: int
    iterations: int
    gp_hyper: Hyperparameters


def fit_toy(rng: np.random.Generator, *, config: IMGPConfig | None = None,
            grid_points: int = 600) -> ToyResult:
    """
    Fit a single GP and the infinite mixture to the toy data (Figs. 2b, 2c).

    Parameters
    ----------
    rng
        random generator (data and sampler).
    config
        mixture settings (default :func:`toy_config`).
    grid_points
        dense test inputs on ``[0, 3)``.

    Returns
    -------
    result
        data, fits and errors.

    """
    cfg = toy_config() if config is None else config
    x, y = toy_data(rng)
    obs = _points(x, y)
    grid = (np.arange(grid_points, dtype=np.float64) + 0.5) * (3.0 / grid_points)
    pts = np.column_stack([grid, np.zeros_like(grid)])
    truth = toy_function(grid)

    gp = GPExpert(obs, hyper=cfg.hyper, bounds=cfg.bounds, quadrature=cfg.quadrature,
                  learn_signal_var=cfg.learn_signal_var)
    gp.fit(max_iter=200)
    gp_mean, gp_var = gp.predict(pts)
    true_mean = fit_true_regions(x, y, grid, config=cfg)

    model = IMGPMap(cfg, rng=rng)
    model.add(obs)
    median = MedianMap((grid_points,), burn_in=cfg.burn_in, tolerance=cfg.tolerance,
                       min_samples=cfg.min_samples)
    samples = []
    for it in range(cfg.max_iterations):
        model.iterate()
        mean, var, _ = model.predict_latent(pts)
        median.update(mean, var)
        if it >= cfg.burn_in:
            samples.append(mean)
        if median.converged:
            break
    imgp = median.probability
    return ToyResult(
        x=x, y=y, grid=grid, truth=truth, gp_mean=gp_mean, gp_var=gp_var, true_mean=true_mean,
        samples=np.array(samples).reshape(-1, grid_points), imgp_median=imgp,
        rmse_gp=float(np.sqrt(np.mean((gp_mean - truth) ** 2))),
        rmse_imgp=float(np.sqrt(np.mean((imgp - truth) ** 2))),
        experts=model.n_experts, iterations=median.updates, gp_hyper=gp.hyper)


def run_toy(*, rng: np.random.Generator, out: pathlib.Path | None = None,
            config: IMGPConfig | None = None) -> dict[str, Any]:
    """
    Run the toy example for ``reproduce`` and draw Figs. 2a-c into ``out``.

    Parameters
    ----------
    rng
        random generator.
    out
        output directory for ``fig2a_toy_data.png``, ``fig2b_toy_gp.png`` and
        ``fig2c_toy_imgp.png``; ``None`` draws nothing.
    config
        mixture settings (default :func:`toy_config`).

    Returns
    -------
    report
        ``rmse_gp``, ``rmse_imgp``, ``experts``, ``iterations``, ``alpha``, ``phi``,
        ``learn_signal_var``, the per-region RMSEs ``rmse_gp_regions``, ``rmse_imgp_regions``
        and ``rmse_true_regions`` (the reference of :func:`fit_true_regions`), and the single
        GP's ``gp_length_scale`` and ``gp_signal_var``.

    """
    result = fit_toy(rng, config=config)
    cfg = toy_config() if config is None else config
    regions: dict[str, list[float]] = {}
    for name, pred in (('gp', result.gp_mean), ('imgp', result.imgp_median),
                       ('true', result.true_mean)):
        regions[name] = [
            float(np.sqrt(np.mean((pred[sel] - result.truth[sel]) ** 2)))
            for sel in ((result.grid >= lo) & (result.grid < hi) for lo, hi in REGIONS)]
    if out is not None:
        _plot(result, pathlib.Path(out))
    return {'rmse_gp': result.rmse_gp, 'rmse_imgp': result.rmse_imgp,
            'experts': result.experts, 'iterations': result.iterations,
            'alpha': cfg.alpha, 'phi': cfg.phi, 'learn_signal_var': cfg.learn_signal_var,
            'rmse_gp_regions': regions['gp'], 'rmse_imgp_regions': regions['imgp'],
            'rmse_true_regions': regions['true'],
            'gp_length_scale': result.gp_hyper.length_scale,
            'gp_signal_var': result.gp_hyper.signal_var}


def _plot(result: ToyResult, out: pathlib.Path) -> None:
    from imgp_mapping.experiments.plotting import plot_toy

    out.mkdir(parents=True, exist_ok=True)
    plot_toy(result, out)
