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

"""Smoke tests of the figures, and that the core does not pull in matplotlib."""

import subprocess
import sys

from imgp_mapping.eval.roc import auc, roc_curve
from imgp_mapping.models.ogm import OccupancyGridMap
from imgp_mapping.sim.world import two_robot_scenario
import numpy as np
import pytest

pytest.importorskip('matplotlib')


def test_figures_are_written(tmp_path):
    from imgp_mapping.experiments.plotting import plot_map, plot_roc, plot_scenario, plot_variance

    scenario = two_robot_scenario()
    grid = scenario.grid(0.2)
    m = OccupancyGridMap(grid)
    m.update(scenario.beams())
    prob = m.probability()
    truth = scenario.world.ground_truth(grid)
    fpr, tpr, _ = roc_curve(prob, truth)
    plot_scenario(scenario, tmp_path / 'scenario.png')
    plot_map(prob, grid, tmp_path / 'ogm.png', 'OGM')
    plot_variance(np.abs(prob - 0.5), grid, tmp_path / 'var.png', title='variance')
    plot_roc({'OGM': (fpr, tpr, auc(prob, truth))}, tmp_path / 'roc.png')
    for name in ('scenario', 'ogm', 'var', 'roc'):
        data = (tmp_path / f'{name}.png').read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 5000
    with pytest.raises(ValueError, match='does not match grid'):
        plot_map(prob[:-1], grid, tmp_path / 'bad.png')


def test_core_modules_do_not_import_matplotlib():
    code = ('import sys\n'
            'import imgp_mapping.sim.world, imgp_mapping.models.ogm, imgp_mapping.eval.roc\n'
            'print(any(m.split(".")[0] == "matplotlib" for m in sys.modules))\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == 'False'


def test_the_comparison_zooms_where_the_maps_differ(tmp_path):
    from imgp_mapping.experiments.plotting import plot_comparison, widest_difference
    from imgp_mapping.geometry.grid import GridSpec

    # The grid's map on 0.1 m cells from (-5, -3), the GP's on 0.2 m cells from (-4, -2): they
    # agree but for a 2 m square whose lower left corner is at (3, 4).
    fine = np.full((100, 120), 0.3)
    coarse = np.full((45, 55), 0.3)
    coarse[30:40, 35:45] = 0.9
    grid_map = (GridSpec(-5.0, -3.0, 0.1, 120, 100), fine, None)
    gp_map = (GridSpec(-4.0, -2.0, 0.2, 55, 45), coarse,
              np.linspace(0.0, 1.0, coarse.size).reshape(coarse.shape))
    x0, x1, y0, y1 = widest_difference(grid_map, gp_map, 2.0)
    assert (x1 - x0, y1 - y0) == pytest.approx((2.0, 2.0))
    assert (x0, y0) == pytest.approx((3.0, 4.0))
    # a larger window still holds the whole square
    x0, x1, y0, y1 = widest_difference(grid_map, gp_map, 4.0)
    assert x0 <= 3.0 and x1 >= 5.0 and y0 <= 4.0 and y1 >= 6.0
    box = plot_comparison(grid_map, gp_map, tmp_path / 'compare.png', zoom=2.0, title='t')
    assert box == pytest.approx((3.0, 5.0, 4.0, 6.0))
    assert (tmp_path / 'compare.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    with pytest.raises(ValueError, match='variance'):
        plot_comparison(gp_map, grid_map, tmp_path / 'no.png')


def test_the_before_and_after_tool_draws_two_demo_folders(tmp_path):
    import json
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[2]
    for name, speckles in (('a', 48), ('b', 0)):
        folder = tmp_path / name
        folder.mkdir()
        np.savez(folder / 'map.npz', probability=np.full((20, 30), 0.2),
                 variance=np.ones((20, 30)), origin=np.array([-1.0, 2.0]), resolution=0.2)
        (folder / 'report.json').write_text(json.dumps({'scores': {
            'auc_probability': 0.93, 'free_space': {'speckles': speckles, 'roughness': 0.02}}}))
    out = tmp_path / 'both.png'
    done = subprocess.run([sys.executable, str(root / 'tools' / 'before_after.py'),
                           str(tmp_path / 'a'), 'before', str(tmp_path / 'b'), 'after',
                           str(out)], capture_output=True, text=True, cwd=root, check=False)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    usage = subprocess.run([sys.executable, str(root / 'tools' / 'before_after.py')],
                           capture_output=True, text=True, cwd=root, check=False)
    assert usage.returncode == 2 and 'before_after.py FOLDER_A' in usage.stderr
