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
Stream a log into the online session on the wall clock and measure whether it keeps up.

The scans of a log (every beam offered, the held-out blocks left out) reach a
:class:`~imgp_mapping.online.session.MappingSession` when their time comes at ``--speed`` times
real time, from a thread of their own, as a robot's reach the mapper node's buffer from the
subscription's callback while its worker steps; the session steps as fast as it can, as the
node's worker does with ``iteration_period`` 0, and a step's map counts as published when
``--publish-period`` has passed since the last one (a converged map at once). Reported per
quarter of the stream (by scan): the lag from a scan's arrival (its time in the log, at
``--speed``; the wait for the step under way counts) to the first published map that holds it
(p50 / p95 / max), the step time (p50 / p95) and each of its stages' (``stage_s``: integrate,
clustering, learning, prediction), the backlog (beams buffered, at most), the training set
against the beams offered, and the peak memory. The steps that begin once a published map holds
every scan (the mixing that goes on with no new data, until the map converges or
``--max-seconds``) are reported apart (``after_stream``: their count, step and stage seconds),
not in the last quarter, whose steps they would otherwise outnumber. At the end the held-out
AUC (``--heldout-seed``) of the last map and of the log-odds grid on the same scans. ``--robots
N`` replays the log as N robots at once: its scans in N consecutive parts, each starting at
time 0, interleaved (robots in different parts of the building, as several robots feed one
mapper). ``--stand-still SECONDS`` replaces the log by its first scan as a laser standing still
sends it (``--laser-hz``, range noise and pose jitter): whether the training set and the step
time stay flat. ``--log-step SECONDS`` replays instead of streaming: each step is given exactly
that much of the log (at ``--speed``), with no wall clock in between, so the batches, the map
and its AUC depend on the settings and ``--seed`` only, not on the machine (lags are then in
the log's seconds: how many steps a scan waited). Single process, no ROS: what the node adds
(DDS, messages) is ``demo --log``'s to measure; :func:`per_quarter` computes the per-quarter
figures for both.

"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import pathlib
import resource
import sys
import threading
import time
from typing import Any, Sequence

from imgp_mapping.eval.heldout import heldout_split, score_map
from imgp_mapping.files.logs.base import log_beams, LogScan, select_scans
from imgp_mapping.models.ogm import OccupancyGridMap
from imgp_mapping.online.session import MappingSession, SessionConfig
from imgp_mapping.options import (declarations, load_profile, option_values, PROFILES,
                                  unlimited_as_none)
import numpy as np
from numpy.typing import NDArray

__all__ = ['main', 'per_quarter', 'steps_summary', 'stream']

#: (scans arrived, step seconds, backlog beams, seconds per stage) of one step
Step = tuple[int, float, int, dict[str, float]]


def _quantiles(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {'p50': None, 'p95': None, 'max': None}
    a = np.asarray(values, dtype=float)
    return {'p50': float(np.median(a)), 'p95': float(np.percentile(a, 95)),
            'max': float(a.max())}


def steps_summary(steps: Sequence[Step]) -> dict[str, Any]:
    """Return the number of ``steps``, their seconds' and each stage's p50 / p95 / max."""
    return {'step_s': _quantiles([st[1] for st in steps]), 'steps': len(steps),
            'stage_s': {name: _quantiles([st[3].get(name, 0.0) for st in steps])
                        for name in sorted({k for st in steps for k in st[3]})}}


def per_quarter(lag: NDArray[np.float64], steps: Sequence[Step],
                memory_mb: Sequence[float] = (),
                beams: Sequence[tuple[int, int]] = ()) -> list[dict[str, Any]]:
    """
    Return the figures of each quarter of a stream, by scan.

    Parameters
    ----------
    lag
        ``(n,)`` each scan's lag [s] (NaN: no published map held it).
    steps
        ``(scans arrived, step seconds, backlog beams, seconds per stage)`` of every step; a
        step counts in the quarter of the newest scan that had arrived when it began.
    memory_mb
        peak memory when each quarter's last scan arrived [MB].
    beams
        ``(offered, admitted)`` beams so far when each quarter's last scan arrived.

    """
    n = int(lag.shape[0])
    quarters = []
    for q in range(4):
        lo, hi = n * q // 4, n * (q + 1) // 4
        lags = [float(v) for v in lag[lo:hi] if math.isfinite(v)]
        in_q = [st for st in steps if lo < st[0] <= hi]
        quarters.append({
            'scans': [lo, hi], 'lag_s': _quantiles(lags),
            'scans_never_published': int(np.sum(~np.isfinite(lag[lo:hi]))),
            **steps_summary(in_q),
            'backlog_beams_max': max((st[2] for st in in_q), default=0),
            'peak_rss_mb': memory_mb[q] if q < len(memory_mb) else None,
            'beams_offered': beams[q][0] if q < len(beams) else None,
            'beams_admitted': beams[q][1] if q < len(beams) else None})
    return quarters


def _standing_still(scan: LogScan, seconds: float, laser_hz: float) -> list[LogScan]:
    """
    Return ``scan`` as a laser standing still sends it for ``seconds`` at ``laser_hz``.

    Each copy has its own range noise (1 cm) and pose jitter (2 mm, 1 mrad), as a real laser
    and a localiser give them; no returns stay no returns.
    """
    rng = np.random.default_rng(0)
    n = max(1, int(seconds * laser_hz))
    x, y, theta = scan.pose
    out = []
    for k in range(n):
        ranges = scan.ranges + rng.normal(0.0, 0.01, scan.ranges.shape)
        pose = (x + rng.normal(0.0, 0.002), y + rng.normal(0.0, 0.002),
                theta + rng.normal(0.0, 0.001))
        out.append(dataclasses.replace(scan, index=k, stamp=scan.stamp + k / laser_hz,
                                       pose=pose, ranges=ranges))
    return out


def session_config(profile: str | pathlib.Path, overrides: dict[str, Any]) -> SessionConfig:
    """Return the session settings of a mapper profile or params file (node-only left out)."""
    names = {o.name for o in declarations(SessionConfig)}
    values = {k: v for k, v in load_profile(profile).items() if k in names}
    values.update(overrides)
    return SessionConfig.of(**values)


def stream(path: str, config: SessionConfig, *, speed: float, heldout_seed: int | None,
           publish_period: float = 0.0, max_seconds: float = math.inf, seed: int = 0,
           robots: int = 1, stand_still: float = 0.0, laser_hz: float = 40.0,
           show: bool = True, log_step: float = 0.0) -> dict[str, Any]:
    """
    Stream the log at ``path`` into a session; return the report (see the module).

    ``log_step`` > 0 replays it: each step is given that many seconds of the log (at
    ``speed``) and the clock of the arrivals, lags and ``publish_period`` is the log's.

    """
    if not (math.isfinite(log_step) and log_step >= 0.0):
        msg = f'log_step must be a finite number of seconds >= 0, got {log_step!r}'
        raise ValueError(msg)
    from imgp_mapping.experiments.maplog import heldout_scans, MapLogConfig, read_log

    log = read_log(path, MapLogConfig())
    split = None
    if stand_still > 0.0:
        heldout_seed = None  # the map of one place: nothing to score
    if heldout_seed is not None:
        split = heldout_split(heldout_scans(path, log, MapLogConfig()),
                              rng=np.random.default_rng(heldout_seed))
    chosen = select_scans(len(log), leave_out=() if split is None else split.heldout)
    scans = [log.scans[int(i)] for i in chosen]
    if stand_still > 0.0:
        if robots != 1 or not 0.0 < laser_hz <= 1000.0 or not scans:
            msg = 'stand_still needs one robot, a log with scans and laser_hz in (0, 1000]'
            raise ValueError(msg)
        scans = _standing_still(scans[0], stand_still, laser_hz)
    if not 1 <= robots <= max(len(scans), 1):
        msg = f'robots must be between 1 and the {len(scans)} scans, got {robots!r}'
        raise ValueError(msg)
    # Several robots: the log's scans in ``robots`` consecutive parts, each a robot that
    # starts at time 0, their scans interleaved by time (robots in different parts of the
    # building at once).
    bounds = [len(scans) * r // robots for r in range(robots + 1)]
    times = np.concatenate([np.array([s.stamp for s in scans[a:b]]) - scans[a].stamp
                            for a, b in zip(bounds[:-1], bounds[1:]) if b > a])
    order = np.argsort(times, kind='stable')
    scans, times = [scans[int(k)] for k in order], times[order]
    seen = config.observations
    no_return = unlimited_as_none(seen.no_return_range)  # as the mapper node passes it
    session = MappingSession(config, rng=np.random.default_rng(seed))
    arrival = np.full(len(scans), math.nan)
    held = np.full(len(scans), math.nan)  # wall time of the first published map holding it
    steps: list[Step] = []
    after: list[Step] = []  # the steps that began once a published map held every scan
    quarter_mem: list[float] = []
    quarter_beams: list[tuple[int, int]] = []
    published_upto = 0
    last_pub = -math.inf
    t0 = time.monotonic()
    snap = None
    replay = log_step > 0.0
    clock = 0.0  # replay: the seconds of the stream given to the steps so far
    quarter_ends = {len(scans) * q // 4 for q in (1, 2, 3, 4)}
    arrived = [0]  # scans offered to the session so far
    stop = threading.Event()

    def elapsed() -> float:
        return clock if replay else time.monotonic() - t0

    def offer(k: int) -> None:
        s = scans[k]
        session.add_scan(s.pose, s.angles, s.ranges, range_min=s.range_min,
                         range_max=s.range_max, stamp_ns=k + 1,
                         beam_stride=seen.beam_stride, no_return_range=no_return)
        arrival[k] = times[k] / speed if replay else elapsed()
        arrived[0] = k + 1
        if k + 1 in quarter_ends:
            quarter_mem.append(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
            quarter_beams.append(session.admission_counts[:2])

    def feed() -> None:
        # On the wall clock a scan reaches the session when its time comes, whatever the
        # session is doing, as a robot's reaches the node's buffer from the subscription's
        # callback while the worker steps: its lag counts the wait for the step under way.
        for k in range(len(scans)):
            if (stop.wait(max(0.0, t0 + times[k] / speed - time.monotonic()))
                    or time.monotonic() - t0 > max_seconds):
                return
            offer(k)

    feeder = None if replay else threading.Thread(target=feed, name='stream-feeder',
                                                  daemon=True)
    if feeder is not None:
        feeder.start()
    try:
        while True:
            if time.monotonic() - t0 > max_seconds:
                break
            if replay:
                clock += log_step
                while arrived[0] < len(scans) and times[arrived[0]] / speed <= clock:
                    offer(arrived[0])
            i = arrived[0]
            if session.idle:
                if i >= len(scans):
                    break
                if not replay:
                    time.sleep(min(0.05, max(0.001, times[i] / speed - elapsed())))
                continue
            backlog = session.pending_beams
            done = after if published_upto >= len(scans) else steps
            tic = time.perf_counter()
            out = session.step()
            toc = time.perf_counter()
            if out is None:  # no map; split_sweep's sweeping half says what it did
                done.append((i, toc - tic, backlog, dict(session.last_timings)))
                continue
            done.append((i, toc - tic, backlog, out.stats.timings))
            snap = out
            wall = elapsed()
            if out.stats.converged or wall - last_pub >= publish_period:
                last_pub = wall
                upto = int(out.stamp_ns)
                held[published_upto:upto] = np.where(np.isnan(held[published_upto:upto]),
                                                     wall, held[published_upto:upto])
                published_upto = max(published_upto, upto)
            if show:
                sys.stderr.write(f'\rscan {i}/{len(scans)} step {toc - tic:6.2f} s backlog '
                                 f'{backlog:6d} beams {out.stats.n_beams:7d}   ')
    finally:
        stop.set()
        if feeder is not None:
            feeder.join()
    i = arrived[0]
    if show:
        sys.stderr.write('\n')
    offered, admitted, rejected = session.admission_counts
    n = len(scans)
    quarters = per_quarter(held - arrival, steps, quarter_mem, quarter_beams)
    report: dict[str, Any] = {
        'log': str(path), 'speed': speed, 'robots': robots, 'step': config.online.step,
        'stand_still_s': stand_still, 'laser_hz': laser_hz if stand_still > 0.0 else None,
        'stream_s': float(times[-1] / speed) if len(times) else 0.0,
        'publish_period_s': publish_period, 'log_step_s': log_step or None,
        'scans': n, 'scans_arrived': i,
        'wall_s': time.monotonic() - t0, 'quarters': quarters,
        'after_stream': steps_summary(after),
        'beams_offered': offered, 'beams_admitted': admitted, 'beams_rejected': rejected,
        'training_observations': None if snap is None else snap.stats.n_observations,
        'experts': None if snap is None else snap.stats.n_experts,
        'converged': None if snap is None else snap.stats.converged,
        'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        # the last map's digest: two replays (log_step) of the same settings and seed agree
        'map_sha256': (None if snap is None else
                       hashlib.sha256(np.ascontiguousarray(snap.prob).tobytes()).hexdigest()),
        'settings': option_values(config)}
    if split is not None and snap is not None:
        report['heldout_auc'] = score_map(split, snap.grid, snap.prob)
        # the log-odds grid on every beam of the same scans, on the same grid
        grid_map = OccupancyGridMap(snap.grid)
        grid_map.update(log_beams(scans, range_min=0.0, no_return_range=seen.no_return_range))
        report['grid_heldout_auc'] = score_map(split, snap.grid, grid_map.probability())
    return report


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='python3 -m imgp_mapping stream',
                                description=__doc__.split('\n\n')[1] if __doc__ else None)
    p.add_argument('log', help='CARMEN log file (plain or gzip)')
    p.add_argument('--speed', type=float, default=1.0, help='times real time (default 1)')
    source = p.add_mutually_exclusive_group()
    source.add_argument('--profile', choices=sorted(PROFILES), default='real_laser',
                        help='mapper profile in config/ (default: real_laser)')
    source.add_argument('--params-file', type=pathlib.Path, default=None,
                        help='a ROS params file (mapper: ros__parameters:) to load instead, '
                             'as the mapper node loads it')
    p.add_argument('--step', choices=('local', 'global'), default=None,
                   help="the session's step (default: the profile's)")
    p.add_argument('--publish-period', type=float, default=0.0,
                   help='least seconds between two published maps (default 0)')
    p.add_argument('--heldout-seed', type=int, default=0,
                   help='held-out blocks for the AUC (default 0)')
    p.add_argument('--max-seconds', type=float, default=math.inf,
                   help='stop after this many seconds of wall clock')
    p.add_argument('--seed', type=int, default=0, help="the sampler's seed")
    p.add_argument('--robots', type=int, default=1,
                   help="replay the log's scans as this many robots at once: consecutive "
                        'parts, each from time 0, interleaved (default 1)')
    p.add_argument('--stand-still', type=float, default=0.0, metavar='SECONDS',
                   help='instead of the log, its first scan as a laser standing still sends '
                        'it for this long, with range noise and pose jitter (no AUC)')
    p.add_argument('--laser-hz', type=float, default=40.0,
                   help="the standing laser's scan rate (default 40)")
    p.add_argument('--log-step', type=float, default=0.0, metavar='SECONDS',
                   help='replay instead: give each step this many seconds of the log, with no '
                        'wall clock in between, so that the map and its AUC do not depend on '
                        "the machine (lags in the log's seconds; default 0: the wall clock)")
    p.add_argument('--out', type=pathlib.Path, default=None, help='write report.json here')
    p.add_argument('--quiet', action='store_true', help='no progress line')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``stream``; return the exit code."""
    args = _parser().parse_args(argv)
    overrides = {} if args.step is None else {'step': args.step}
    try:
        config = session_config(args.params_file or args.profile, overrides)
        report = stream(args.log, config, speed=args.speed, heldout_seed=args.heldout_seed,
                        publish_period=args.publish_period, max_seconds=args.max_seconds,
                        seed=args.seed, robots=args.robots, stand_still=args.stand_still,
                        laser_hz=args.laser_hz, show=not args.quiet,
                        log_step=args.log_step)
    except (ValueError, OSError) as err:
        sys.stderr.write(f'stream: {err}\n')
        return 2
    text = json.dumps(report, indent=2, sort_keys=True)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / 'report.json').write_text(text + '\n')
    return 0
