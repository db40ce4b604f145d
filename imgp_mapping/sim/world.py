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
A simulated 2-D world: obstacles, ray casting and ground truth (Section 4.2, Fig. 3a).

Obstacles are axis-aligned boxes; a wall is a box of a given thickness centred on a
horizontal or vertical line segment. The same boxes serve ray casting (slab test, vectorised
over beams x boxes) and the ground-truth raster, so a hit point always lies on the surface of
an occupied region.

:func:`two_robot_scenario` rebuilds the paper's simulated data: a 22 m x 18 m building with
outer walls, an L-shaped wall and a box obstacle, two robots with 13 poses each, and a
180-degree laser with 17 beams and an 8 m range, giving exactly 254 beams with a return and 188
without. The poses were found offline by a seeded random search (numpy seed 0) over two
straight paths of 13 equally spaced poses each, the laser looking along the path plus a fixed
offset; a candidate was kept when it gave exactly 254 returns, every pose stood at least 0.6 m
from any obstacle, no beam's nearest obstacle lay within 0.05 m of the 8 m range, and the
hit / no-hit pattern survived pose jitter of 1 cm and 0.002 rad. The poses, rounded to 1 cm and
1 mrad, are written out below as the scenario's definition (``test/test_world.py`` re-checks
the counts and their stability).

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, concat_beams, scan_to_beams
import numpy as np
from numpy.typing import NDArray

__all__ = ['Box', 'Scan', 'Scenario', 'World', 'WorldError', 'raycast', 'simulate_scan',
           'two_robot_scenario', 'wall', 'TWO_ROBOT_POSES', 'LASER_ANGLES']


class WorldError(ValueError):
    """An invalid world, pose or ray-casting request."""


@dataclass(frozen=True)
class Box:
    """
    An axis-aligned solid box ``[xmin, xmax] x [ymin, ymax]`` [m].

    Attributes
    ----------
    xmin, ymin, xmax, ymax
        corners [m].

    """

    xmin: float
    ymin: float
    xmax: float
    ymax: float

    def __post_init__(self) -> None:
        vals = (self.xmin, self.ymin, self.xmax, self.ymax)
        if not all(math.isfinite(v) for v in vals) or not (
                self.xmax > self.xmin and self.ymax > self.ymin):
            msg = f'box needs finite xmin < xmax and ymin < ymax, got {vals!r}'
            raise WorldError(msg)


def wall(x0: float, y0: float, x1: float, y1: float, thickness: float = 0.25) -> Box:
    """
    Return the box of an axis-aligned wall centred on the segment ``(x0, y0)-(x1, y1)`` [m].

    The wall extends ``thickness / 2`` beyond each end too, so walls meeting at a corner close
    it.

    """
    if not (thickness > 0):
        msg = f'wall thickness must be > 0, got {thickness!r}'
        raise WorldError(msg)
    if x0 != x1 and y0 != y1:
        msg = f'wall must be horizontal or vertical, got {(x0, y0, x1, y1)!r}'
        raise WorldError(msg)
    h = 0.5 * thickness
    return Box(min(x0, x1) - h, min(y0, y1) - h, max(x0, x1) + h, max(y0, y1) + h)


@dataclass(frozen=True)
class World:
    """
    A static world made of solid axis-aligned boxes.

    Attributes
    ----------
    boxes
        the obstacles.

    """

    boxes: tuple[Box, ...]

    def __post_init__(self) -> None:
        if not self.boxes:
            msg = f'a world needs at least one box, got {self.boxes!r}'
            raise WorldError(msg)

    @property
    def lo(self) -> NDArray[np.float64]:
        """``(k, 2)`` lower-left corners of the boxes [m]."""
        return np.array([[b.xmin, b.ymin] for b in self.boxes], dtype=float)

    @property
    def hi(self) -> NDArray[np.float64]:
        """``(k, 2)`` upper-right corners of the boxes [m]."""
        return np.array([[b.xmax, b.ymax] for b in self.boxes], dtype=float)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of all obstacles [m]."""
        lo, hi = self.lo.min(axis=0), self.hi.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def grid(self, resolution: float, *, margin: float = 0.0) -> GridSpec:
        """Return the grid covering the world's bounds at ``resolution`` [m]."""
        return GridSpec.covering(*self.bounds, resolution, margin=margin)

    def occupied(self, xy: NDArray[np.float64]) -> NDArray[np.bool_]:
        """``(n,)`` True where the ``(n, 2)`` points [m] lie inside (or on) an obstacle."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        lo, hi = self.lo, self.hi
        inside = np.all((xy[:, None, :] >= lo[None]) & (xy[:, None, :] <= hi[None]), axis=2)
        return np.asarray(np.any(inside, axis=1), dtype=bool)

    def ground_truth(self, grid: GridSpec, *, rule: str = 'overlap') -> NDArray[np.bool_]:
        """
        Return the ground-truth occupancy raster.

        Parameters
        ----------
        grid
            the raster's grid.
        rule
            ``'overlap'`` (default): a cell is occupied if an obstacle overlaps it with
                positive area, so the cell holding a hit point is occupied;
                ``'centre'``: a cell is occupied if its centre lies inside an obstacle
                (then a wall's surface cell can be free: at 0.1 m, with surfaces at
                k +- 0.125 m, no cell a beam observes is occupied).

        Returns
        -------
        occupied
            ``(height, width)`` bool, row-major as :class:`GridSpec`.

        """
        if rule not in ('overlap', 'centre'):
            msg = f"rule must be 'overlap' or 'centre', got {rule!r}"
            raise WorldError(msg)
        res = grid.resolution
        # Cell edges along each axis; a box covers a contiguous range of rows and columns.
        x_lo = grid.origin_x + np.arange(grid.width) * res
        y_lo = grid.origin_y + np.arange(grid.height) * res
        lo, hi = self.lo, self.hi
        if rule == 'overlap':
            cols = (x_lo[None, :] < hi[:, 0:1]) & (x_lo[None, :] + res > lo[:, 0:1])
            rows = (y_lo[None, :] < hi[:, 1:2]) & (y_lo[None, :] + res > lo[:, 1:2])
        else:
            xc, yc = x_lo + 0.5 * res, y_lo + 0.5 * res
            cols = (xc[None, :] >= lo[:, 0:1]) & (xc[None, :] <= hi[:, 0:1])
            rows = (yc[None, :] >= lo[:, 1:2]) & (yc[None, :] <= hi[:, 1:2])
        out = np.zeros(grid.shape, dtype=bool)
        for r, c in zip(rows, cols):          # one outer product per box, not per cell
            out |= r[:, None] & c[None, :]
        return out

    def raycast(self, origins: NDArray[np.float64], angles: NDArray[np.float64],
                max_range: float) -> NDArray[np.float64]:
        """Return :func:`raycast` in this world."""
        return raycast(self, origins, angles, max_range)


def raycast(world: World, origins: NDArray[np.float64], angles: NDArray[np.float64],
            max_range: float, *, block: int = 8192) -> NDArray[np.float64]:
    """
    Cast rays against the world's boxes (slab test, vectorised over rays x boxes).

    Parameters
    ----------
    world
        the obstacles.
    origins
        ``(n, 2)`` ray origins [m] (a single ``(2,)`` origin is broadcast).
    angles
        ``(n,)`` ray directions in the world frame [rad].
    max_range
        longest range that counts as a return [m].
    block
        rays per block, bounding memory at ``block x boxes``.

    Returns
    -------
    ranges
        ``(n,)`` distance to the first obstacle [m], ``+inf`` where none lies within
        ``max_range`` (no return); 0 for an origin inside an obstacle.

    """
    angles = np.asarray(angles, dtype=float).ravel()
    origins = np.broadcast_to(np.asarray(origins, dtype=float), (angles.shape[0], 2))
    if not (max_range > 0):
        msg = f'max_range must be > 0, got {max_range!r}'
        raise WorldError(msg)
    if not (np.isfinite(origins).all() and np.isfinite(angles).all()):
        msg = 'origins and angles must be finite'
        raise WorldError(msg)
    lo, hi = world.lo, world.hi
    out = np.empty(angles.shape[0])
    for start in range(0, angles.shape[0], block):
        o = origins[start:start + block, None, :]                 # (b, 1, 2)
        d = np.stack([np.cos(angles[start:start + block]),
                      np.sin(angles[start:start + block])], axis=1)[:, None, :]
        parallel = np.abs(d) < 1e-15
        with np.errstate(divide='ignore', invalid='ignore'):
            t1 = (lo[None] - o) / d                               # (b, k, 2)
            t2 = (hi[None] - o) / d
        t_near = np.minimum(t1, t2)
        t_far = np.maximum(t1, t2)
        # A ray parallel to a slab is inside it for all t, or never.
        in_slab = (o >= lo[None]) & (o <= hi[None])
        t_near = np.where(parallel, np.where(in_slab, -np.inf, np.inf), t_near)
        t_far = np.where(parallel, np.where(in_slab, np.inf, -np.inf), t_far)
        enter = t_near.max(axis=2)                                 # (b, k)
        leave = t_far.min(axis=2)
        hit = (leave >= np.maximum(enter, 0.0)) & (enter <= max_range)
        dist = np.where(hit, np.maximum(enter, 0.0), np.inf).min(axis=1)
        out[start:start + block] = dist
    return out


@dataclass(frozen=True)
class Scan:
    """
    One simulated laser scan.

    Attributes
    ----------
    robot
        robot id (0 or 1 in the two-robot scenario).
    pose
        laser pose ``(x [m], y [m], yaw [rad])`` in the world frame.
    angles
        ``(n,)`` beam angles relative to the laser's x axis [rad].
    ranges
        ``(n,)`` readings [m], ``+inf`` for no return (REP 117).
    range_min
        shortest valid reading [m].
    range_max
        longest valid reading [m].
    stamp
        acquisition time [s].

    """

    robot: int
    pose: tuple[float, float, float]
    angles: NDArray[np.float64]
    ranges: NDArray[np.float64]
    range_min: float
    range_max: float
    stamp: float

    def beams(self) -> Beams:
        """Return the scan's beams in the world frame."""
        return scan_to_beams(self.pose, self.angles, self.ranges,
                             range_min=self.range_min, range_max=self.range_max)


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def simulate_scan(world: World, pose: tuple[float, float, float],
                  angles: NDArray[np.float64], *, range_min: float = 0.1,
                  range_max: float = 8.0, noise_std: float = 0.0,
                  rng: np.random.Generator | None = None, robot: int = 0,
                  stamp: float = 0.0) -> Scan:
    """
    Simulate one scan from ``pose``.

    Range noise is Gaussian with standard deviation ``noise_std`` [m] on returns only, and
    the noisy range is clipped to ``[range_min, range_max]``, so noise never turns a return
    into a no-return (the scenario's counts hold at any noise level).

    """
    if noise_std < 0:
        msg = f'noise_std must be >= 0, got {noise_std!r}'
        raise WorldError(msg)
    if noise_std > 0 and rng is None:
        msg = f'range noise (noise_std={noise_std!r}) needs an rng'
        raise WorldError(msg)
    x, y, yaw = (float(v) for v in pose)
    angles = np.asarray(angles, dtype=float).ravel()
    ranges = raycast(world, np.array([x, y]), yaw + angles, range_max)
    if noise_std > 0 and rng is not None:
        finite = np.isfinite(ranges)
        noisy = ranges[finite] + noise_std * rng.standard_normal(int(finite.sum()))
        ranges[finite] = np.clip(noisy, range_min, range_max)
    return Scan(robot=robot, pose=(x, y, yaw), angles=_readonly(angles),
                ranges=_readonly(ranges), range_min=float(range_min),
                range_max=float(range_max), stamp=float(stamp))


@dataclass(frozen=True)
class Scenario:
    """
    A world and the scans taken in it.

    Attributes
    ----------
    world
        the obstacles.
    scans
        the scans, in time order.

    """

    world: World
    scans: tuple[Scan, ...]

    def beams(self) -> Beams:
        """Return all scans' beams in the world frame, in scan order."""
        return concat_beams([s.beams() for s in self.scans])

    @property
    def poses(self) -> NDArray[np.float64]:
        """``(n_scans, 3)`` laser poses ``(x [m], y [m], yaw [rad])``."""
        return np.array([s.pose for s in self.scans], dtype=float)

    @property
    def extent_m(self) -> tuple[float, float]:
        """``(width, height)`` of the world's bounds [m]."""
        x0, y0, x1, y1 = self.world.bounds
        return (x1 - x0, y1 - y0)

    def grid(self, resolution: float, *, margin: float = 0.0) -> GridSpec:
        """Return the grid covering the world at ``resolution`` [m]."""
        return self.world.grid(resolution, margin=margin)


WALL_THICKNESS = 0.25

# The building of Fig. 3a: outer walls on x = 0, 22 and y = 0, 18 (wall centre lines), a
# free-standing L-shaped wall and a 2 m box. Surfaces sit at k +- 0.125 m, off the 0.05, 0.1
# and 0.2 m lattices, so hit points never land on a cell boundary.
TWO_ROBOT_WORLD = World(boxes=(
    wall(0.0, 0.0, 22.0, 0.0, WALL_THICKNESS),
    wall(22.0, 0.0, 22.0, 18.0, WALL_THICKNESS),
    wall(0.0, 18.0, 22.0, 18.0, WALL_THICKNESS),
    wall(0.0, 0.0, 0.0, 18.0, WALL_THICKNESS),
    # L-shaped wall: a long horizontal leg and a vertical leg down from its right end.
    wall(5.0, 12.0, 13.0, 12.0, WALL_THICKNESS),
    wall(13.0, 6.0, 13.0, 12.0, WALL_THICKNESS),
    # Box obstacle.
    Box(15.875, 3.875, 18.125, 6.125),
))

#: 180-degree laser with 17 beams over ``[-pi/2, pi/2]`` [rad].
LASER_ANGLES = np.linspace(-0.5 * math.pi, 0.5 * math.pi, 17)

#: ``(robot, x [m], y [m], yaw [rad])`` of the 26 poses, 13 per robot, in path order.
TWO_ROBOT_POSES: tuple[tuple[int, float, float, float], ...] = (
    # Robot 0 drives east along the south of the building, looking ahead and north.
    (0, 3.65, 2.12, 0.300),
    (0, 4.52, 2.11, 0.300),
    (0, 5.39, 2.10, 0.300),
    (0, 6.27, 2.09, 0.300),
    (0, 7.14, 2.08, 0.300),
    (0, 8.01, 2.07, 0.300),
    (0, 8.89, 2.06, 0.300),
    (0, 9.76, 2.05, 0.300),
    (0, 10.63, 2.04, 0.300),
    (0, 11.50, 2.03, 0.300),
    (0, 12.38, 2.02, 0.300),
    (0, 13.25, 2.01, 0.300),
    (0, 14.12, 2.00, 0.300),
    # Robot 1 drives west above the L-shaped wall, looking ahead and south-west.
    (1, 19.41, 12.09, 3.323),
    (1, 18.61, 12.18, 3.323),
    (1, 17.81, 12.28, 3.323),
    (1, 17.01, 12.37, 3.323),
    (1, 16.21, 12.47, 3.323),
    (1, 15.42, 12.56, 3.323),
    (1, 14.62, 12.65, 3.323),
    (1, 13.82, 12.75, 3.323),
    (1, 13.02, 12.84, 3.323),
    (1, 12.23, 12.94, 3.323),
    (1, 11.43, 13.03, 3.323),
    (1, 10.63, 13.13, 3.323),
    (1, 9.83, 13.22, 3.323),
)


def two_robot_scenario(*, noise_std: float = 0.0, rng: np.random.Generator | None = None,
                       poses: Sequence[tuple[int, float, float, float]] | None = None,
                       world: World | None = None, period: float = 1.0) -> Scenario:
    """
    Rebuild the paper's simulated data (Section 4.2, Fig. 3a).

    Parameters
    ----------
    noise_std
        standard deviation of Gaussian range noise on returns [m] (0: exact ranges).
    rng
        random generator for the noise (required when ``noise_std > 0``).
    poses
        ``(robot, x, y, yaw)`` poses [m, rad] (default :data:`TWO_ROBOT_POSES`).
    world
        obstacles (default the paper's building).
    period
        time between a robot's consecutive scans [s].

    Returns
    -------
    scenario
        the world and 26 scans (254 beams with a return, 188 without), ordered by stamp, then
        robot.

    """
    world = TWO_ROBOT_WORLD if world is None else world
    poses = TWO_ROBOT_POSES if poses is None else poses
    step: dict[int, int] = {}
    scans = []
    for robot, x, y, yaw in poses:
        k = step.get(robot, 0)
        step[robot] = k + 1
        scans.append(simulate_scan(world, (x, y, yaw), LASER_ANGLES, range_min=0.1,
                                   range_max=8.0, noise_std=noise_std, rng=rng,
                                   robot=int(robot), stamp=k * period))
    scans.sort(key=lambda s: (s.stamp, s.robot))
    return Scenario(world=world, scans=tuple(scans))
