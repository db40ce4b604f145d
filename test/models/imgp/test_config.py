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

"""Tests of the OM_IMGP configuration's validation (Alg. 1 parameters)."""

from __future__ import annotations

import dataclasses
import math

from imgp_mapping.models.imgp.config import IMGPConfig, IMGPError
from imgp_mapping.models.imgp.gates.graph import GateConfig
import pytest


def test_defaults_are_the_documented_ones():
    cfg = IMGPConfig()
    assert (cfg.alpha, cfg.phi, cfg.max_iterations) == (5.0, 1.0, 30)
    assert cfg.gate_config() == GateConfig(alpha=5.0, phi=1.0, cutoff=3.0, location='nodes')


@pytest.mark.parametrize('name, value', [
    ('prediction', 'mean'), ('max_iterations', 0), ('initial_expert_size', 0),
    ('min_samples', 0), ('burn_in', -1), ('learn_iters', -1), ('initial_learn_iters', -1),
    ('min_expert_size', -1), ('max_expert_size', -1), ('sweep_fraction', 0.0),
    ('sweep_fraction', 1.5), ('learn', 'some'), ('sampler', 'hmc'), ('parallel_batches', 0),
    ('proposal', 'uniform'), ('gate_backend', 'tree'), ('tolerance', -1e-3),
    ('tolerance', math.nan), ('alpha', 0.0), ('phi', math.inf), ('gate_cutoff', -1.0),
    ('gate_location', 'ends'),
])
def test_out_of_range_option_is_refused_with_its_name_and_value(name, value):
    with pytest.raises(IMGPError) as err:
        IMGPConfig(**{name: value})
    assert name in str(err.value) and repr(value) in str(err.value)


@pytest.mark.parametrize('value', [0, 2, 300])
def test_max_expert_size_is_zero_or_at_least_two(value):
    assert IMGPConfig(max_expert_size=value).max_expert_size == value


def test_max_expert_size_of_one_is_refused():
    # A one-observation expert cannot be split along a principal axis.
    with pytest.raises(IMGPError, match='max_expert_size must be 0 or >= 2, got 1'):
        IMGPConfig(max_expert_size=1)


@pytest.mark.parametrize('value', [0.0, -0.25, math.inf, math.nan])
def test_bad_gate_spacing_is_refused(value):
    with pytest.raises(IMGPError, match=f'gate_spacing must be None or a finite number > 0, '
                                        f'got {value!r}'):
        IMGPConfig(gate_spacing=value)


def test_gate_spacing_may_be_left_to_the_default_or_set():
    assert IMGPConfig().gate_spacing is None
    assert IMGPConfig(gate_spacing=0.25).gate_spacing == 0.25


def test_lattice_proposal_needs_the_field_gate():
    with pytest.raises(IMGPError, match="needs gate_backend 'field'"):
        IMGPConfig(proposal='lattice', gate_backend='graph')
    assert IMGPConfig(proposal='lattice', gate_backend='field').proposal == 'lattice'
    assert IMGPConfig(proposal='shares', gate_backend='graph').gate_backend == 'graph'


def test_replace_validates_too():
    with pytest.raises(IMGPError, match='max_expert_size'):
        dataclasses.replace(IMGPConfig(), max_expert_size=1)


def test_with_max_length_scale_caps_bounds_and_default():
    cfg = IMGPConfig()
    low, high = cfg.bounds.length_scale
    capped = cfg.with_max_length_scale(0.08)
    assert capped.bounds.length_scale == (min(low, 0.04), 0.08)
    assert capped.hyper.length_scale == min(cfg.hyper.length_scale, 0.08)
    assert capped.bounds.noise_var == cfg.bounds.noise_var
    roomy = cfg.with_max_length_scale(10.0)
    assert roomy.bounds.length_scale == (low, 10.0)
    assert roomy.hyper == cfg.hyper


@pytest.mark.parametrize('top', [0.0, -1.0, math.inf, math.nan])
def test_with_max_length_scale_refuses_a_bad_top(top):
    with pytest.raises(IMGPError, match=f'max length-scale must be a finite number > 0, '
                                        f'got {top!r}'):
        IMGPConfig().with_max_length_scale(top)


def test_min_noise_var_sets_the_experts_noise_floor_and_zero_keeps_the_mixtures_own():
    from imgp_mapping.gp.hyper import floor_noise_var, GPError, HyperBounds, Hyperparameters
    from imgp_mapping.models.options import ExpertOptions

    own = IMGPConfig.from_options(ExpertOptions())
    assert own.bounds == IMGPConfig().bounds and own.bounds.noise_var == (0.1, 10.0)
    assert own.hyper == IMGPConfig().hyper
    raised = IMGPConfig.from_options(ExpertOptions(min_noise_var=0.3, max_length_scale=0.2))
    assert raised.bounds.noise_var == (0.3, 10.0) and raised.hyper.noise_var == 0.3
    assert raised.bounds.length_scale == (0.05, 0.2)  # the other bound still applies
    lowered = IMGPConfig.from_options(ExpertOptions(min_noise_var=0.01))
    assert lowered.bounds.noise_var == (0.01, 10.0) and lowered.hyper.noise_var == 0.1
    # a floor above the upper bound lifts it; a bad floor is refused
    bounds, hyper = floor_noise_var(HyperBounds(noise_var=(1e-4, 0.5)), Hyperparameters(), 2.0)
    assert bounds.noise_var == (2.0, 2.0) and hyper.noise_var == 2.0
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(GPError, match='noise floor must be a finite number > 0'):
            floor_noise_var(HyperBounds(), Hyperparameters(), bad)
