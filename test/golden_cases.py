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
Seeded outputs that a refactor must reproduce (the redesign issue, point 9).

Each case maps fixed data with a fixed seed and returns named arrays. The values were
recorded once, before the code was moved, with ``python3 test/golden_cases.py --record``
(from the package folder, the package importable); ``test_golden.py`` recomputes them with the
code as it is and compares to 1e-9. Recording again is only for an intended change of
behaviour, and the commit that does it says which case changed and why.
"""

from __future__ import annotations

import pathlib
import sys
from typing import Callable

import numpy as np

GOLDEN = pathlib.Path(__file__).with_name('golden')
ITERATIONS = 3


def _scenario():
    from imgp_mapping.sim.world import two_robot_scenario
    return two_robot_scenario()


def _observations(scenario):
    from imgp_mapping.geometry.observations import beams_to_observations
    return beams_to_observations(scenario.beams())


def case_ogm() -> dict[str, np.ndarray]:
    from imgp_mapping.models.ogm import OccupancyGridMap
    sc = _scenario()
    ogm = OccupancyGridMap(sc.grid(0.2))
    ogm.update(sc.beams())
    return {'prob': ogm.probability()}


def case_omgp() -> dict[str, np.ndarray]:
    from imgp_mapping.models.omgp import OMGP
    sc = _scenario()
    grid = sc.grid(0.2)
    prob, var = OMGP().fit(_observations(sc)).predict(grid.cell_centers())
    return {'prob': prob, 'var': var}


def _imgp(**options: object) -> dict[str, np.ndarray]:
    from imgp_mapping.models.imgp import IMGPConfig, run_imgp
    sc = _scenario()
    config = IMGPConfig(max_iterations=ITERATIONS, **options)  # type: ignore[arg-type]
    result = run_imgp(_observations(sc), sc.grid(0.2), config, rng=np.random.default_rng(0))
    return {'prob': result.probability, 'var': result.variance,
            'experts': np.array([result.experts], dtype=float)}


def case_imgp_gibbs() -> dict[str, np.ndarray]:
    return _imgp(sampler='gibbs')


def case_imgp_metropolis() -> dict[str, np.ndarray]:
    return _imgp(sampler='metropolis')


def case_imgp_metropolis_graph() -> dict[str, np.ndarray]:
    return _imgp(sampler='metropolis', gate_backend='graph')


def case_imgp_parallel_shares() -> dict[str, np.ndarray]:
    return _imgp(sampler='parallel', proposal='shares')


def case_imgp_parallel_lattice() -> dict[str, np.ndarray]:
    return _imgp(sampler='parallel', proposal='lattice')


def case_imgp_mixture_prediction() -> dict[str, np.ndarray]:
    return _imgp(sampler='parallel', prediction='mixture')


def case_session() -> dict[str, np.ndarray]:
    """Map the scenario with the online session: scans in three bursts, two steps each."""
    from imgp_mapping.online.session import MappingSession, SessionConfig
    sc = _scenario()
    # Recorded when the session's convergence defaults were its own (2e-3, 5); they are the
    # mixture's now (options declared once), so the case states the old ones; and with the
    # global step of every unit, expert and cell, the session's default then (the local step,
    # issue 14, is checked against it in test/online/test_session.py).
    config = SessionConfig.of(sampler='parallel', tolerance=2e-3, min_samples=5,
                              step='global')
    session = MappingSession(config, rng=np.random.default_rng(0))
    out: dict[str, np.ndarray] = {}
    thirds = np.array_split(np.arange(len(sc.scans)), 3)
    for part, index in enumerate(thirds):
        for i in index.tolist():
            scan = sc.scans[i]
            session.add_scan(scan.pose, scan.angles, scan.ranges, range_min=scan.range_min,
                             range_max=scan.range_max, stamp_ns=(i + 1) * 10**9)
        for _ in range(2):
            snap = session.step()
        assert snap is not None
        out[f'prob{part}'] = snap.prob
        out[f'var{part}'] = snap.var
    return out


#: map-log's own defaults when the cases were recorded. They are the real_laser profile's now
#: (except its lattice proposal and beam stride 3), loaded by the command, not MapLogConfig's
#: defaults, which are the paper's; the cases state them so the recorded numbers still hold.
MAP_LOG_RECORDED = {'resolution': 0.1, 'stop_short': 0.05, 'no_return_range': 0.0,
                    'predict_margin': 1.0, 'sampler': 'parallel', 'max_length_scale': 0.3}


def case_map_log_simulated() -> dict[str, np.ndarray]:
    """``map-log`` on a small CARMEN log written from the simulated scenario."""
    from imgp_mapping.experiments.maplog import map_log, MapLogConfig
    import tempfile
    sc = _scenario()
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / 'sim.log'
        lines = []
        for i, scan in enumerate(sc.scans):
            # A closed 180-degree fan as CARMEN writes it; no return: the 8 m range limit.
            ranges = np.where(np.isfinite(scan.ranges), scan.ranges, scan.range_max)
            x, y, yaw = scan.pose
            values = ' '.join(f'{r:.4f}' for r in ranges)
            lines.append(f'FLASER {ranges.size} {values} {x:.6f} {y:.6f} {yaw:.6f} '
                         f'{x:.6f} {y:.6f} {yaw:.6f} {float(i):.3f} sim {float(i):.3f}')
        path.write_text('\n'.join(lines) + '\n')
        config = MapLogConfig.of(**{**MAP_LOG_RECORDED, 'resolution': 0.2}, method='imgp',
                                 angles='closed', iterations=ITERATIONS, heldout_seed=1)
        result = map_log(path, config, show_progress=False)
    return {'prob': result.probability, 'var': result.variance,
            'auc': np.array([result.report['heldout']['auc']], dtype=float)}


def case_map_log_intel() -> dict[str, np.ndarray]:
    """``map-log`` on a slice of Intel (every 20th scan, every 6th beam)."""
    from imgp_mapping.experiments.maplog import map_log, MapLogConfig
    path = _data_dir() / 'intel-corrected.log.gz'
    result = map_log(path, MapLogConfig.of(**MAP_LOG_RECORDED, method='imgp', scan_stride=20,
                                           beam_stride=6, iterations=ITERATIONS, heldout_seed=0),
                     show_progress=False)
    return {'prob': result.probability, 'var': result.variance,
            'auc': np.array([result.report['heldout']['auc']], dtype=float)}


def _data_dir() -> pathlib.Path:
    from imgp_mapping.files.logs.carmen import data_dir
    return data_dir()


CASES: dict[str, Callable[[], dict[str, np.ndarray]]] = {
    name.removeprefix('case_'): fn for name, fn in sorted(globals().items())
    if name.startswith('case_') and callable(fn)}
DATA_CASES = ('map_log_intel',)


def golden_path(name: str) -> pathlib.Path:
    return GOLDEN / f'{name}.npz'


#: The CPU kernels the cases were recorded with. A sampler's random choices follow the last
#: bits of its floating-point sums, and OpenBLAS and numpy pick their kernels by the CPU they
#: run on (AVX-512 ones on a machine that has it), so an unpinned run on another CPU draws
#: another chain: the same distribution, other numbers. The cases therefore run with the
#: AVX2 kernels they were recorded with, in a process started for it (numpy and OpenBLAS read
#: these variables once, when they load).
PINNED_KERNELS = {'OPENBLAS_CORETYPE': 'Haswell'}
#: numpy's dispatch targets above AVX2 (turned off where the CPU has them).
NUMPY_ABOVE_AVX2 = ('X86_V4', 'AVX512_SKX', 'AVX512_CLX', 'AVX512_CNL', 'AVX512_ICL',
                    'AVX512_SPR')


def pinned_environment() -> dict[str, str] | None:
    """Return the environment that runs the cases on the recorded kernels, or None."""
    import os
    from numpy._core._multiarray_umath import __cpu_features__ as features
    if not (features.get('AVX2') and features.get('FMA3')):
        return None
    above = [name for name in NUMPY_ABOVE_AVX2 if features.get(name)]
    env = dict(os.environ, **PINNED_KERNELS)
    if above:
        env['NPY_DISABLE_CPU_FEATURES'] = ' '.join(above)
    return env


def compute(name: str, out: pathlib.Path) -> None:
    """Compute case ``name`` and save its arrays to ``out`` (run with the pinned kernels)."""
    np.savez(out, **CASES[name]())


def record(names: list[str]) -> None:
    GOLDEN.mkdir(exist_ok=True)
    for name in names:
        arrays = CASES[name]()
        np.savez_compressed(golden_path(name), **arrays)
        finite = {k: float(np.nansum(v)) for k, v in arrays.items()}
        print(f'{name}: {finite}')


if __name__ == '__main__':
    if sys.argv[1:2] == ['--compute'] and len(sys.argv) == 4:
        compute(sys.argv[2], pathlib.Path(sys.argv[3]))
    elif sys.argv[1:2] == ['--record']:
        record(sys.argv[2:] or list(CASES))
    else:
        sys.exit('usage: golden_cases.py --record [CASE ...] | --compute CASE OUT.npz '
                 '(with the environment of pinned_environment())')
