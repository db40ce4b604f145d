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

"""Gates, samplers and proposals are chosen by name from registries the config's names match."""

from imgp_mapping.models.imgp import IMGPConfig, IMGPError, IMGPMap
from imgp_mapping.models.imgp.config import PROPOSALS as PROPOSAL_NAMES
from imgp_mapping.models.imgp.config import SAMPLERS as SAMPLER_NAMES
from imgp_mapping.models.imgp.gates import GATES
from imgp_mapping.models.imgp.gates.field import FieldGate
from imgp_mapping.models.imgp.gates.graph import DirichletGate
from imgp_mapping.models.imgp.registry import Registry
from imgp_mapping.models.imgp.samplers import SAMPLERS
from imgp_mapping.models.imgp.samplers.metropolis import MetropolisSampler
from imgp_mapping.models.imgp.samplers.parallel import ParallelSampler
from imgp_mapping.models.imgp.samplers.proposals import PROPOSALS
import numpy as np
import pytest


def test_every_name_the_config_accepts_is_registered():
    assert SAMPLERS.names() == tuple(sorted(SAMPLER_NAMES))
    assert PROPOSALS.names() == tuple(sorted(PROPOSAL_NAMES))
    assert GATES.names() == ('field', 'graph')


@pytest.mark.parametrize('backend, structure', [('field', FieldGate), ('graph', DirichletGate)])
@pytest.mark.parametrize('sampler, cls', [('metropolis', MetropolisSampler),
                                          ('parallel', ParallelSampler)])
def test_the_map_takes_the_gate_and_sampler_it_names(backend, structure, sampler, cls):
    model = IMGPMap(IMGPConfig(gate_backend=backend, sampler=sampler),
                    rng=np.random.default_rng(0))
    assert isinstance(model.gate, structure)
    assert isinstance(model.sampler, cls)


def test_an_unknown_name_says_which_names_there_are():
    registry: Registry[int] = Registry('colour')
    registry.register('red')(1)
    assert registry['red'] == 1
    with pytest.raises(IMGPError, match=r"colour must be one of \('red',\), got 'blue'"):
        registry['blue']
