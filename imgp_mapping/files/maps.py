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
Maps on disk in the nav2 ``map_server`` format, plus the float arrays behind them.

:func:`save_map` writes, for a stem ``path/name``:

- ``name.pgm`` and ``name.yaml``: a trinary nav2 map (``mode: trinary``, ``negate: 0``,
  ``occupied_thresh: 0.65``, ``free_thresh: 0.25``). Pixels are 0 (occupied), 254 (free) and
  :data:`UNKNOWN_PIXEL` (unknown). PGM row 0 is the *top* of the map, so rows are flipped with
  respect to :class:`~imgp_mapping.geometry.grid.GridSpec` (row 0 at the origin's y).
- ``name_variance.pgm``: the variance on a linear scale, ``round(255 * min(var / var_max, 1))``
  (black = certain, white = ``var_max`` or more), same orientation.
- ``name.npz``: ``probability`` and ``variance`` ``(H, W)`` float arrays (grid layout, row 0 at
  the origin), ``origin`` ``(2,)`` [m] and ``resolution`` [m].

nav2's own saver writes unknown cells as 205, which its loader reads back as *free* with
``free_thresh: 0.25`` (``1 - 205/255 = 0.196``); we write 128, which reads back as unknown.
:func:`load_map` implements the nav2 loader's trinary rule, so tests check what nav2 would see.

"""

from __future__ import annotations

from dataclasses import dataclass
import math
import os
import pathlib

from imgp_mapping.geometry.grid import GridSpec
import numpy as np
from numpy.typing import NDArray
import yaml

__all__ = ['MapIOError', 'SavedMap', 'NavMap', 'FREE_PIXEL', 'OCCUPIED_PIXEL', 'UNKNOWN_PIXEL',
           'occupancy_values', 'variance_values', 'save_map', 'load_map', 'write_pgm',
           'read_pgm', 'load_arrays']

OCCUPIED_PIXEL = 0
FREE_PIXEL = 254
UNKNOWN_PIXEL = 128
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.25


class MapIOError(ValueError):
    """A map that cannot be written or read."""


@dataclass(frozen=True)
class SavedMap:
    """Paths written by :func:`save_map`."""

    yaml: pathlib.Path
    pgm: pathlib.Path
    variance_pgm: pathlib.Path
    npz: pathlib.Path

    @classmethod
    def of(cls, stem: os.PathLike[str] | str) -> SavedMap:
        """Return the paths :func:`save_map` writes for ``stem``."""
        stem = pathlib.Path(stem)
        return cls(yaml=stem.with_suffix('.yaml'), pgm=stem.with_suffix('.pgm'),
                   variance_pgm=stem.with_name(stem.name + '_variance.pgm'),
                   npz=stem.with_suffix('.npz'))


@dataclass(frozen=True)
class NavMap:
    """
    A map read back as nav2's ``map_server`` would serve it.

    Attributes
    ----------
    grid
        the grid (origin from the YAML, size from the image).
    data
        ``(H, W)`` int8 occupancy in grid layout (row 0 at the origin): 100, 0 or -1.
    meta
        the parsed YAML.

    """

    grid: GridSpec
    data: NDArray[np.int8]
    meta: dict[str, object]


def occupancy_values(prob: NDArray[np.float64],
                     unknown: NDArray[np.bool_] | None = None) -> NDArray[np.int8]:
    """
    Return ``OccupancyGrid`` values ``round(100 p)``, -1 where ``unknown``.

    Parameters
    ----------
    prob
        ``(H, W)`` occupancy probability in [0, 1]; NaN counts as unknown.
    unknown
        ``(H, W)`` mask of unobserved cells, or None.

    """
    prob = np.asarray(prob, dtype=float)
    values = np.rint(100.0 * np.clip(np.nan_to_num(prob, nan=0.5), 0.0, 1.0)).astype(np.int8)
    mask = ~np.isfinite(prob)
    if unknown is not None:
        mask |= np.asarray(unknown, dtype=bool)
    values[mask] = -1
    return values


def variance_values(var: NDArray[np.float64], *, var_max: float) -> NDArray[np.int8]:
    """
    Return the ``map_variance`` scale ``round(100 * min(var / var_max, 1))`` as int8.

    NaN maps to 100 (as uncertain as the scale shows).
    """
    scaled = np.clip(np.nan_to_num(np.asarray(var, dtype=float) / var_max, nan=1.0), 0.0, 1.0)
    return np.rint(100.0 * scaled).astype(np.int8)


def write_pgm(path: os.PathLike[str] | str, image: NDArray[np.uint8]) -> None:
    """Write an ``(H, W)`` uint8 image as binary PGM (P5), row 0 at the top."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim != 2:
        msg = f'a PGM image must be 2-D, got shape {image.shape!r}'
        raise MapIOError(msg)
    height, width = image.shape
    with open(path, 'wb') as f:
        f.write(f'P5\n{width} {height}\n255\n'.encode('ascii'))
        f.write(image.tobytes())


def read_pgm(path: os.PathLike[str] | str) -> NDArray[np.uint8]:
    """Read a binary PGM (P5, maxval <= 255); return ``(H, W)`` uint8, row 0 at the top."""
    raw = pathlib.Path(path).read_bytes()
    fields: list[bytes] = []
    pos = 0
    while len(fields) < 4:
        while pos < len(raw) and raw[pos:pos + 1].isspace():
            pos += 1
        if raw[pos:pos + 1] == b'#':
            newline = raw.find(b'\n', pos)
            if newline < 0:
                msg = f'truncated PGM header (a comment runs to the end) in {str(path)!r}'
                raise MapIOError(msg)
            pos = newline + 1
            continue
        end = pos
        while end < len(raw) and not raw[end:end + 1].isspace():
            end += 1
        if end == pos:
            msg = f'truncated PGM header in {str(path)!r}'
            raise MapIOError(msg)
        fields.append(raw[pos:end])
        pos = end
    if fields[0] != b'P5':
        msg = f'not a binary PGM (P5): magic {fields[0]!r} in {str(path)!r}'
        raise MapIOError(msg)
    try:
        width, height, maxval = (int(v) for v in fields[1:])
    except ValueError:
        msg = f'PGM header fields must be integers, got {fields[1:]!r} in {str(path)!r}'
        raise MapIOError(msg) from None
    if width <= 0 or height <= 0 or maxval <= 0:
        msg = (f'PGM size and maxval must be positive, got {width!r} x {height!r}, '
               f'maxval {maxval!r} in {str(path)!r}')
        raise MapIOError(msg)
    if maxval > 255:
        msg = f'16-bit PGM not supported, maxval {maxval!r}'
        raise MapIOError(msg)
    if len(raw) - (pos + 1) < width * height:
        msg = (f'PGM pixel data short: {len(raw) - (pos + 1)!r} bytes for {width!r} x '
               f'{height!r} in {str(path)!r}')
        raise MapIOError(msg)
    pixels = np.frombuffer(raw, dtype=np.uint8, count=width * height, offset=pos + 1)
    return pixels.reshape(height, width).copy()


def save_map(stem: os.PathLike[str] | str, grid: GridSpec, prob: NDArray[np.float64],
             var: NDArray[np.float64], *, unknown: NDArray[np.bool_] | None = None,
             var_max: float = 1.0, occupied_thresh: float = OCCUPIED_THRESH,
             free_thresh: float = FREE_THRESH) -> SavedMap:
    """
    Write a nav2 map, a variance image and the float arrays under ``stem``.

    Parameters
    ----------
    stem
        path without extension, e.g. ``maps/office``; parent folders are created.
    grid
        the grid of ``prob`` and ``var``.
    prob
        ``(H, W)`` occupancy probability in [0, 1], grid layout (row 0 at the origin).
    var
        ``(H, W)`` predictive variance of the latent occupancy (unitless).
    unknown
        ``(H, W)`` mask of unobserved cells (written as unknown), or None.
    var_max
        variance drawn white in the variance image.
    occupied_thresh, free_thresh
        trinary thresholds written to the YAML and used to classify cells.

    """
    prob = np.asarray(prob, dtype=float)
    var = np.asarray(var, dtype=float)
    if prob.shape != grid.shape or var.shape != grid.shape:
        msg = (f'prob {prob.shape!r} and var {var.shape!r} must match the grid '
               f'{grid.shape!r}')
        raise MapIOError(msg)
    if not (0.0 <= free_thresh < occupied_thresh <= 1.0):
        msg = f'need 0 <= free_thresh < occupied_thresh <= 1, got {free_thresh!r}, ' \
              f'{occupied_thresh!r}'
        raise MapIOError(msg)
    if not (math.isfinite(var_max) and var_max > 0):
        msg = f'var_max must be a finite number > 0, got {var_max!r}'
        raise MapIOError(msg)
    stem = pathlib.Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    values = occupancy_values(prob, unknown)
    # The nav2 saver's integer thresholds (map_io.cpp): free <= rint(100 f), occ >= rint(100 o).
    free_int, occ_int = round(100 * free_thresh), round(100 * occupied_thresh)
    image = np.full(grid.shape, UNKNOWN_PIXEL, dtype=np.uint8)
    image[(values >= 0) & (values <= free_int)] = FREE_PIXEL
    image[values >= occ_int] = OCCUPIED_PIXEL
    paths = SavedMap.of(stem)
    write_pgm(paths.pgm, image[::-1])
    scaled = np.clip(np.nan_to_num(var, nan=var_max) / var_max, 0.0, 1.0)
    write_pgm(paths.variance_pgm, np.rint(255.0 * scaled).astype(np.uint8)[::-1])
    meta = {
        'image': paths.pgm.name,
        'mode': 'trinary',
        'resolution': float(grid.resolution),
        'origin': [float(grid.origin_x), float(grid.origin_y), 0.0],
        'negate': 0,
        'occupied_thresh': float(occupied_thresh),
        'free_thresh': float(free_thresh),
    }
    paths.yaml.write_text(yaml.safe_dump(meta, default_flow_style=None, sort_keys=False))
    np.savez_compressed(paths.npz, probability=prob, variance=var,
                        origin=np.array([grid.origin_x, grid.origin_y]),
                        resolution=np.array(grid.resolution))
    return paths


def load_map(yaml_path: os.PathLike[str] | str) -> NavMap:
    """
    Read a nav2 map YAML + image as ``map_server`` would (trinary and negate rules).

    Returns
    -------
    NavMap
        grid and ``(H, W)`` int8 data in grid layout (rows flipped back from the image).

    """
    yaml_path = pathlib.Path(yaml_path)
    meta = yaml.safe_load(yaml_path.read_text())
    if not isinstance(meta, dict):
        msg = f'map YAML is not a mapping: {str(yaml_path)!r}'
        raise MapIOError(msg)
    required = ('image', 'resolution', 'origin', 'negate', 'occupied_thresh', 'free_thresh')
    missing = [k for k in required if k not in meta]
    if missing:
        msg = f'map YAML {str(yaml_path)!r} lacks {missing!r}'
        raise MapIOError(msg)
    mode = str(meta.get('mode', 'trinary')).lower()
    if mode != 'trinary':
        msg = f'only mode trinary is supported, got {mode!r}'
        raise MapIOError(msg)
    image_path = pathlib.Path(str(meta['image']))
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    image = read_pgm(image_path)
    shade = image.astype(float) / 255.0
    occ = shade if int(meta['negate']) else 1.0 - shade
    data = np.full(image.shape, -1, dtype=np.int8)
    data[occ > float(meta['occupied_thresh'])] = 100
    data[occ < float(meta['free_thresh'])] = 0
    origin = [float(v) for v in meta['origin']]
    grid = GridSpec(origin[0], origin[1], float(meta['resolution']),
                    image.shape[1], image.shape[0])
    return NavMap(grid=grid, data=data[::-1].copy(), meta=meta)


def load_arrays(npz_path: os.PathLike[str] | str) -> tuple[GridSpec, NDArray[np.float64],
                                                           NDArray[np.float64]]:
    """Read the ``.npz`` of :func:`save_map`: grid, ``(H, W)`` probability and variance."""
    with np.load(npz_path) as z:
        prob = np.asarray(z['probability'], dtype=float)
        var = np.asarray(z['variance'], dtype=float)
        origin = z['origin']
        resolution = float(z['resolution'])
    grid = GridSpec(float(origin[0]), float(origin[1]), resolution, prob.shape[1], prob.shape[0])
    return grid, prob, var
