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
The code reproduces the seeded outputs recorded before the redesign (to 1e-9).

Three cases changed on purpose and are checked another way (:data:`CHANGED`).

"""

import os
import pathlib
import subprocess
import sys

import golden_cases
import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
#: Cases whose random stream changed on purpose, and why. Each is checked by the AUC of its
#: map against the scenario's ground truth instead (within :data:`AUC_TOLERANCE` of the
#: recorded map's), and the sampler by the invariance tests of
#: test/models/imgp/test_mixture.py (``test_sampler_step_keeps_eq17_conditional``: the step
#: keeps Eq. 17's conditional, written from scratch, for every sampler and gate).
CHANGED = dict.fromkeys(
    ('imgp_metropolis', 'imgp_metropolis_graph'),
    "the 'metropolis' step became the parallel sampler's batch of one unit (issue 13, point 4): "
    'it draws its proposal and acceptance uniforms for every unit, where the old step skipped '
    'the acceptance draw of a move it accepted outright and both draws of a unit with nothing '
    'to propose; the same target, another random stream')
CHANGED['imgp_mixture_prediction'] = (
    "the 'mixture' prediction's threshold became a share of each point's largest gate weight, "
    'and the weights are lowered by it (issue 17, point 4): an absolute threshold dropped every '
    'expert of a point where none reached it (that point read 0) and made a step where one '
    'crossed it; at the default 1e-3 the map moves by at most 0.003')
# Seeds of the recorded map's sampler score within about 0.012 of each other on this scenario.
AUC_TOLERANCE = 0.02


def _params():
    for name in golden_cases.CASES:
        marks = [pytest.mark.data] if name in golden_cases.DATA_CASES else []
        yield pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize('name', list(_params()))
def test_reproduces_the_recorded_outputs(name, tmp_path):
    if name in golden_cases.DATA_CASES and not golden_cases._data_dir().is_dir():
        pytest.skip(f'real logs not found in {golden_cases._data_dir()} (IMGP_DATA_DIR)')
    with np.load(golden_cases.golden_path(name)) as saved:
        want = {key: saved[key] for key in saved.files}
    env = golden_cases.pinned_environment()
    if env is None:
        pytest.skip('this CPU lacks the AVX2/FMA kernels the cases were recorded with')
    # The package under test first on the path, as in this process.
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(ROOT), env.get('PYTHONPATH')]))
    out = tmp_path / f'{name}.npz'
    subprocess.run([sys.executable, golden_cases.__file__, '--compute', name, str(out)],
                   cwd=ROOT, env=env, check=True, timeout=1800)
    with np.load(out) as computed:
        got = {key: computed[key] for key in computed.files}
    assert sorted(got) == sorted(want)
    if name in CHANGED:
        _check_changed(name, got, want)
        return
    for key, value in want.items():
        assert got[key].shape == value.shape, key
        np.testing.assert_allclose(got[key], value, rtol=0, atol=1e-9, equal_nan=True,
                                   err_msg=f'{name}: {key}')


def _check_changed(name, got, want):
    """Compare a case of :data:`CHANGED` by its map's AUC and its experts, not its numbers."""
    from imgp_mapping.eval.roc import auc
    scenario = golden_cases._scenario()
    truth = scenario.world.ground_truth(scenario.grid(0.2))
    for key, value in want.items():
        assert got[key].shape == value.shape, key
    assert np.all((got['prob'] >= 0) & (got['prob'] <= 1)) and np.all(got['var'] >= 0)
    recorded, now = auc(want['prob'], truth), auc(got['prob'], truth)
    assert abs(now - recorded) <= AUC_TOLERANCE, (name, now, recorded, CHANGED[name])
    assert abs(float(got['experts'][0]) - float(want['experts'][0])) <= 2, name
