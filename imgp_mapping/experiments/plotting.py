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
Figures of the paper (Figs. 3 and 4), drawn off-screen.

Figures are built as :class:`matplotlib.figure.Figure` objects on the Agg canvas, never through
``pyplot``, so plotting touches no global state and works without a display. Only modules that
plot import this one; the mapping core does not. Others may add functions at the end.

"""

from __future__ import annotations

import os
from typing import Mapping, TYPE_CHECKING

from imgp_mapping.geometry.grid import GridSpec
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from imgp_mapping.experiments.toy import ToyResult  # toy draws with this module
    from imgp_mapping.sim.world import Scenario, World
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ['plot_scenario', 'plot_map', 'plot_variance', 'plot_roc', 'draw_world', 'new_figure',
           'save_figure', 'plot_toy', 'plot_comparison', 'widest_difference']

PathLike = str | os.PathLike[str]


def new_figure(figsize: tuple[float, float] = (6.4, 5.2)) -> tuple[Figure, Axes]:
    """Return a figure on the Agg canvas and its single axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def save_figure(fig: Figure, path: PathLike, *, dpi: int = 120) -> None:
    """Write the figure to ``path`` (format from the suffix)."""
    fig.tight_layout()
    fig.savefig(os.fspath(path), dpi=dpi)


def draw_world(ax: Axes, world: World, *, color: str = '0.35') -> None:
    """Draw the world's boxes as filled rectangles."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    patches = [Rectangle((b.xmin, b.ymin), b.xmax - b.xmin, b.ymax - b.ymin)
               for b in world.boxes]
    ax.add_collection(PatchCollection(patches, facecolor=color, edgecolor=color))


def _world_axes(ax: Axes, extent: tuple[float, float, float, float]) -> None:
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')


def plot_scenario(scenario: Scenario, path: PathLike, *, title: str = 'Simulated data') -> None:
    """
    Draw the world, the robots, their beams and hit points, like Fig. 3a.

    Robots are red circles, beams black lines (no-return beams to the maximum range), hit
    points blue dots.

    """
    from matplotlib.collections import LineCollection

    fig, ax = new_figure()
    draw_world(ax, scenario.world)
    beams = scenario.beams()
    segs = np.stack([beams.origins, beams.endpoints], axis=1)
    ax.add_collection(LineCollection(list(segs), colors='k', linewidths=0.4, alpha=0.6))
    hits = beams.endpoints[beams.hit]
    ax.plot(hits[:, 0], hits[:, 1], '.', color='b', markersize=4, label='hit points')
    poses = scenario.poses
    ax.plot(poses[:, 0], poses[:, 1], 'o', markerfacecolor='none', markeredgecolor='r',
            markersize=6, label='robot poses')
    x0, y0, x1, y1 = scenario.world.bounds
    _world_axes(ax, (x0 - 0.5, x1 + 0.5, y0 - 0.5, y1 + 0.5))
    ax.set_title(f'{title}: {len(poses)} poses, {beams.returns} returns, '
                 f'{beams.no_returns} no returns', fontsize=9)
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize=7)
    save_figure(fig, path)


def _plot_raster(values: NDArray[np.float64], grid: GridSpec, path: PathLike, *, title: str,
                 cmap: str, vmin: float | None, vmax: float | None, label: str) -> None:
    values = np.asarray(values, dtype=float)
    if values.size != grid.size:
        msg = f'raster of {values.size} values does not match grid {grid.shape!r}'
        raise ValueError(msg)
    fig, ax = new_figure()
    im = ax.imshow(values.reshape(grid.shape), origin='lower', extent=grid.extent, cmap=cmap,
                   vmin=vmin, vmax=vmax, interpolation='nearest')
    fig.colorbar(im, ax=ax, label=label, shrink=0.8)
    _world_axes(ax, grid.extent)
    ax.set_title(title, fontsize=9)
    save_figure(fig, path)


def plot_map(prob: NDArray[np.float64], grid: GridSpec, path: PathLike, title: str = '',
             cmap: str = 'jet') -> None:
    """
    Draw an occupancy probability map (Figs. 3b, 3c, 3e): red occupied, blue empty.

    Parameters
    ----------
    prob
        ``(height, width)`` or ``(height * width,)`` occupancy probabilities in [0, 1].
    grid
        the map's grid.
    path
        output image file.
    title
        figure title.
    cmap
        matplotlib colour map with blue at 0 and red at 1 (``'jet'``, ``'RdBu_r'``).

    """
    _plot_raster(prob, grid, path, title=title, cmap=cmap, vmin=0.0, vmax=1.0,
                 label='p(occupied)')


def plot_variance(var: NDArray[np.float64], grid: GridSpec, path: PathLike, title: str = '',
                  cmap: str = 'jet') -> None:
    """Draw a map's predictive variance (Figs. 3d, 3f): red high, blue low."""
    var = np.asarray(var, dtype=float)
    finite = var[np.isfinite(var)]
    vmax = float(finite.max()) if finite.size else 1.0
    _plot_raster(var, grid, path, title=title, cmap=cmap, vmin=0.0, vmax=max(vmax, 1e-12),
                 label='variance')


def plot_roc(curves: Mapping[str, tuple[NDArray[np.float64], NDArray[np.float64], float]],
             path: PathLike, *, title: str = 'ROC curve') -> None:
    """
    Draw ROC curves of several maps, like Fig. 4.

    Parameters
    ----------
    curves
        method name -> ``(fpr, tpr, auc)``.
    path
        output image file.
    title
        figure title.

    """
    fig, ax = new_figure((5.2, 5.0))
    styles = ['k-', 'b-', 'r:', 'g--', 'm-.', 'c-']
    for i, (name, (fpr, tpr, area)) in enumerate(curves.items()):
        ax.plot(fpr, tpr, styles[i % len(styles)], linewidth=1.5,
                label=f'{name} (AUC {area:.3f})')
    ax.plot([0, 1], [0, 1], color='0.7', linewidth=0.8)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect('equal')
    ax.set_xlabel('false positive rate')
    ax.set_ylabel('true positive rate')
    ax.set_title(title, fontsize=9)
    ax.legend(loc='lower right', fontsize=8)
    save_figure(fig, path)


def plot_toy(result: ToyResult, out: PathLike) -> list[str]:
    """
    Draw Figs. 2a-c of the toy example into a directory.

    Parameters
    ----------
    result
        a :class:`imgp_mapping.experiments.toy.ToyResult`.
    out
        output directory; writes ``fig2a_toy_data.png``, ``fig2b_toy_gp.png`` and
        ``fig2c_toy_imgp.png``.

    Returns
    -------
    paths
        the files written.

    """
    out = os.fspath(out)
    grid, truth = result.grid, result.truth
    paths = []
    fig, ax = new_figure((6.4, 3.6))
    for (lo, hi), color in zip(((0.0, 1.0), (1.0, 2.0), (2.0, 3.0)), ('r', 'g', 'b')):
        sel = (grid >= lo) & (grid < hi)
        ax.plot(grid[sel], truth[sel], color=color, linewidth=1.5)
    ax.plot(result.x, result.y, 'k.', markersize=3)
    ax.set_title('(a) ground truth and training data', fontsize=9)
    paths.append(os.path.join(out, 'fig2a_toy_data.png'))
    save_figure(fig, paths[-1])

    fig, ax = new_figure((6.4, 3.6))
    sd = 2.0 * np.sqrt(np.maximum(result.gp_var, 0.0))
    ax.fill_between(grid, result.gp_mean - sd, result.gp_mean + sd, color='r', alpha=0.15,
                    linewidth=0)
    ax.plot(grid, truth, 'g', linewidth=1.2, label='ground truth')
    ax.plot(grid, result.gp_mean, 'r', linewidth=1.2,
            label=f'GP (RMSE {result.rmse_gp:.3f})')
    ax.plot(result.x, result.y, 'k.', markersize=2)
    ax.legend(loc='upper left', fontsize=7)
    ax.set_title('(b) Gaussian process, mean +- 2 sd', fontsize=9)
    paths.append(os.path.join(out, 'fig2b_toy_gp.png'))
    save_figure(fig, paths[-1])

    fig, ax = new_figure((6.4, 3.6))
    samples = np.asarray(result.samples)
    if samples.size:
        xs = np.broadcast_to(grid, samples.shape)
        ax.plot(xs[:, ::4].ravel(), samples[:, ::4].ravel(), '.', color='0.2', markersize=0.6)
    ax.plot(grid, truth, 'g', linewidth=1.2, label='ground truth')
    ax.plot(grid, result.imgp_median, 'r', linewidth=1.2,
            label=f'IMGP median (RMSE {result.rmse_imgp:.3f}, {result.experts} experts)')
    ax.legend(loc='upper left', fontsize=7)
    ax.set_title(f'(c) infinite mixture of GP experts, {result.iterations} iterations',
                 fontsize=9)
    paths.append(os.path.join(out, 'fig2c_toy_imgp.png'))
    save_figure(fig, paths[-1])
    return paths


#: ``(grid, probability, variance or None)`` of a saved map
#: (:func:`imgp_mapping.files.maps.load_arrays` reads one)
SavedMap = tuple[GridSpec, NDArray[np.float64], 'NDArray[np.float64] | None']


def widest_difference(a: SavedMap, b: SavedMap, size: float) -> tuple[float, float, float, float]:
    """
    Return the ``size``-metre square ``(x0, x1, y0, y1)`` where two maps differ most.

    The maps are compared on ``b``'s cells (``a`` is looked up at their centres, 0.5 outside
    it): the square's mean absolute difference of probability is the largest.
    """
    from scipy.ndimage import uniform_filter

    grid_a, pa, _ = a
    grid_b, pb, _ = b
    rows, cols = grid_a.world_to_index(grid_b.cell_centers())
    inside = grid_a.contains(rows, cols)
    flat = np.full(grid_b.size, 0.5)
    flat[inside] = pa[rows[inside], cols[inside]]
    looked = flat.reshape(pb.shape)
    cells = max(1, min(int(round(size / grid_b.resolution)), *pb.shape))
    # the filter's value at a cell is the mean over the window centred there: keep the
    # centres whose window lies inside the map, indexed by the window's first row and column
    score = uniform_filter(np.abs(looked - pb), size=cells, mode='constant')
    half = cells // 2
    starts = (pb.shape[0] - cells + 1, pb.shape[1] - cells + 1)
    inner = score[half:half + starts[0], half:half + starts[1]]
    r, c = np.unravel_index(int(np.argmax(inner)), starts)
    x0 = grid_b.origin_x + c * grid_b.resolution
    y0 = grid_b.origin_y + r * grid_b.resolution
    return (x0, x0 + cells * grid_b.resolution, y0, y0 + cells * grid_b.resolution)


def plot_comparison(grid_map: SavedMap, gp_map: SavedMap, path: PathLike, *, title: str = '',
                    labels: tuple[str, str] = ('log-odds grid', 'OM_IMGP'),
                    zoom: float = 8.0) -> tuple[float, float, float, float]:
    """
    Draw a grid's map, a GP's map and its variance side by side, and the same three zoomed.

    Every panel has the same scale (metres, equal aspect); the maps are drawn as a map viewer
    draws them (white free, black occupied). The zoom is the ``zoom``-metre square where the
    two maps differ most (:func:`widest_difference`), framed in the top row. Return the
    zoom's ``(x0, x1, y0, y1)``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    box = widest_difference(grid_map, gp_map, zoom)
    gp_grid, var = gp_map[0], gp_map[2]
    if var is None:
        msg = 'the GP map needs its variance'
        raise ValueError(msg)
    finite = var[np.isfinite(var)]
    vmax = float(np.quantile(finite, 0.99)) if finite.size else 1.0
    fig = Figure(figsize=(15.0, 5.0 * max(0.6, min(1.6, gp_grid.height / gp_grid.width)) + 5.0))
    FigureCanvasAgg(fig)
    panels = [(grid_map[1], grid_map[0], 'gray_r', 0.0, 1.0, labels[0]),
              (gp_map[1], gp_grid, 'gray_r', 0.0, 1.0, labels[1]),
              (var, gp_grid, 'viridis', 0.0, max(vmax, 1e-12), f'{labels[1]} variance')]
    for i, (values, grid, cmap, lo, hi, name) in enumerate(panels):
        for row, zoomed in ((0, False), (1, True)):
            ax = fig.add_subplot(2, 3, 3 * row + i + 1)
            im = ax.imshow(values, origin='lower', extent=grid.extent, cmap=cmap, vmin=lo,
                           vmax=hi, interpolation='nearest')
            ax.set_aspect('equal')
            if zoomed:
                ax.set_xlim(box[0], box[1])
                ax.set_ylim(box[2], box[3])
                ax.set_title(f'{name}, zoom', fontsize=9)
            else:
                ax.add_patch(Rectangle((box[0], box[2]), box[1] - box[0], box[3] - box[2],
                                       fill=False, edgecolor='tab:red', linewidth=1.0))
                ax.set_title(name, fontsize=9)
            ax.set_xlabel('x [m]', fontsize=8)
            ax.set_ylabel('y [m]', fontsize=8)
            ax.tick_params(labelsize=7)
            fig.colorbar(im, ax=ax, shrink=0.8,
                         label='variance' if cmap == 'viridis' else 'p(occupied)')
    if title:
        fig.suptitle(title, fontsize=10)
    save_figure(fig, path, dpi=90)
    return box
