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

"""Options declared once: declarations, profiles, flags, the generated files, no drift."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, fields
import math
import pathlib
from typing import Literal

from imgp_mapping import options
from imgp_mapping.experiments.maplog import _parser as maplog_parser
from imgp_mapping.experiments.maplog import MapLogConfig, profile_config
from imgp_mapping.models.imgp.config import IMGPConfig, IMGPError
from imgp_mapping.online.session import SessionConfig, SessionError
from imgp_mapping.options import (add_arguments, build, carry, declarations, from_arguments, group,
                                  load_profile, option, OptionError, shared)
from imgp_mapping.ros import params
from imgp_mapping.ros.config import (MAPPER_PARAMETERS, MapperConfig, SIMULATOR_PARAMETERS,
                                     SimulatorConfig)
import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = (IMGPConfig, SessionConfig, MapperConfig, SimulatorConfig, MapLogConfig)


@dataclass(frozen=True)
class _Inner:
    gain: float = option(2.0, 'a gain', low=0.0, high=10.0)


@dataclass(frozen=True)
class _Outer:
    mode: Literal['a', 'b'] = option('a', 'a mode')
    count: int = option(3, 'a count', low=1, high=5, dynamic=True)
    names: tuple[str, ...] = option(('x',), 'some names')
    inner: _Inner = group(_Inner)
    internal: float = 1.0


# -- the declarations -----------------------------------------------------------------------

def test_declarations_give_types_choices_ranges_and_dotted_names():
    got = {o.name: o for o in declarations(_Outer)}
    assert list(got) == ['mode', 'count', 'names', 'inner.gain']  # 'internal' is no option
    assert got['mode'].kind is str and got['mode'].choices == ('a', 'b')
    assert (got['count'].kind, got['count'].low, got['count'].high) == (int, 1, 5)
    assert got['count'].dynamic and not got['mode'].dynamic
    assert got['names'].kind is tuple and got['names'].item is str
    assert got['inner.gain'].meaning == 'a gain' and got['inner.gain'].default == 2.0


def test_build_sets_nested_options_and_names_unknown_ones():
    out = build(_Outer, {'mode': 'b', 'inner.gain': 3, 'names': ['p', 'q']})
    assert out == _Outer(mode='b', names=('p', 'q'), inner=_Inner(gain=3.0))
    assert isinstance(out.inner.gain, float)
    with pytest.raises(OptionError, match=r"\['bogus', 'inner.nope'\]"):
        build(_Outer, {'bogus': 1, 'inner.nope': 2, 'mode': 'a'})


@pytest.mark.parametrize('values, match', [
    ({'mode': 'c'}, "mode must be one of \\('a', 'b'\\), got 'c'"),
    ({'count': 9}, r'count must be in \[1, 5\], got 9'),
    ({'count': 2.5}, 'count must be an integer, got 2.5'),
    ({'count': True}, 'count must be an integer, got True'),
    ({'inner.gain': 'x'}, "inner.gain must be a number, got 'x'"),
    ({'inner.gain': math.nan}, 'inner.gain must be in'),
    ({'names': 'p'}, "names must be a list, got 'p'"),
])
def test_values_are_checked_against_the_declaration_with_the_value(values, match):
    with pytest.raises(OptionError, match=match):
        build(_Outer, values)


def test_every_config_validates_its_declared_ranges_in_its_own_error():
    with pytest.raises(IMGPError, match=r'sweep_fraction must be in \[1e-06, 1\], got 1.5'):
        IMGPConfig(sweep_fraction=1.5)
    with pytest.raises(SessionError, match='predict_margin must be in'):
        SessionConfig(predict_margin=-1.0)
    with pytest.raises(OptionError, match='rate must be in'):
        SimulatorConfig(rate=0.0)


def test_declared_options_spell_no_limit_as_inf_never_none():
    for cls in CONFIGS:
        for opt in declarations(cls):
            assert opt.default is not None, f'{cls.__name__}.{opt.name}'
            if opt.kind is float and opt.default == math.inf:
                assert 'inf' in opt.meaning, f'{cls.__name__}.{opt.name} must say what inf is'
                assert opt.high == math.inf


def test_every_default_is_within_its_declaration():
    for cls in CONFIGS:
        for opt in declarations(cls):
            assert opt.check(opt.default) == opt.default, f'{cls.__name__}.{opt.name}'


# -- one declaration per option: shared links and no drift -----------------------------------

def test_shared_copies_the_declaration_and_refuses_unknown_names():
    alpha = {o.name: o for o in declarations(SessionConfig)}['alpha']
    source = {o.name: o for o in declarations(IMGPConfig)}['alpha']
    assert (alpha.meaning, alpha.default, alpha.low, alpha.high) == \
        (source.meaning, source.default, source.low, source.high)
    assert alpha.source == 'IMGPConfig.alpha'
    with pytest.raises(OptionError, match="IMGPConfig declares no option 'hyper'"):
        shared(IMGPConfig, 'hyper')


def test_the_session_and_map_log_carry_every_shared_option_to_the_mixture():
    changed = {'alpha': 2.0, 'phi': 0.5, 'prediction': 'mixture', 'burn_in': 2,
               'tolerance': 1e-3, 'min_samples': 3, 'max_iterations': 7, 'sampler': 'parallel',
               'proposal': 'lattice', 'sweep_fraction': 0.5, 'learn': 'changed'}
    linked = {o.name for o in declarations(SessionConfig) if o.source
              and o.source.startswith('IMGPConfig.')}
    assert linked == set(changed)
    mix = carry(SessionConfig(**changed), IMGPConfig)
    assert {k: getattr(mix, k) for k in changed} == changed
    # Names that differ are linked too, never dropped.
    mix = carry(MapLogConfig(iterations=4, gate='graph', parallel_batches=3), IMGPConfig)
    assert (mix.max_iterations, mix.gate_backend, mix.parallel_batches) == (4, 'graph', 3)


#: Options of the same name that are different options, and why.
SAME_NAME_DIFFERENT_OPTION = {
    'seed': 'the sampler seed of the mapper and map-log, the range-noise seed of the simulator',
    'map_frame': "the mapper's published grids, the simulator's poses and ground truth",
    'no_return_range': "the node can free a no-return beam to its scan's range_max (inf); "
                       'map-log reads no range_max from a CARMEN log, so 0 drops them',
}


def test_an_option_of_the_same_name_is_the_same_option_everywhere():
    seen: dict[str, tuple[str, options.Option]] = {}
    for cls in CONFIGS:
        for opt in declarations(cls):
            if opt.name in seen and opt.name not in SAME_NAME_DIFFERENT_OPTION:
                first_cls, first = seen[opt.name]
                got = (opt.kind, opt.default, opt.low, opt.high, opt.choices, opt.meaning)
                want = (first.kind, first.default, first.low, first.high, first.choices,
                        first.meaning)
                assert got == want, f'{cls.__name__}.{opt.name} drifted from {first_cls}'
            seen.setdefault(opt.name, (cls.__name__, opt))
    for name in SAME_NAME_DIFFERENT_OPTION:
        assert sum(name in {o.name for o in declarations(c)} for c in CONFIGS) >= 2, name


def test_the_mapper_parameters_are_the_session_and_node_options():
    names = [o.name for o in MAPPER_PARAMETERS]
    assert len(names) == len(set(names)) == 44
    assert set(names) == ({f.name for f in fields(SessionConfig)}
                          | {f.name for f in fields(MapperConfig)} - {'session'})
    assert [o.name for o in SIMULATOR_PARAMETERS] == [f.name for f in fields(SimulatorConfig)]


# -- profiles -------------------------------------------------------------------------------

def test_the_default_params_files_are_the_generated_ones():
    """``config/paper.yaml`` and ``config/simulator.yaml``: every declared default."""
    for node, name in (('mapper', 'paper.yaml'), ('simulator', 'simulator.yaml')):
        text = (ROOT / 'config' / name).read_text()
        assert text == params.defaults_file(node), \
            f'regenerate: python3 -m imgp_mapping params --defaults {node} > config/{name}'
        values = yaml.safe_load(text)[node]['ros__parameters']
        declared = MAPPER_PARAMETERS if node == 'mapper' else SIMULATOR_PARAMETERS
        assert values == {o.name: list(o.default) if o.kind is tuple else o.default
                          for o in declared}


def test_the_real_laser_profile_holds_the_measured_settings():
    values = load_profile('real_laser')
    assert values == {'resolution': 0.1, 'max_length_scale': 0.3, 'sampler': 'parallel',
                      'proposal': 'lattice', 'beam_stride': 3, 'stop_short': 0.05,
                      'no_return_range': 0.0, 'predict_margin': 1.0, 'admission': 'both',
                      'admission_cell': 0.1, 'admission_hits': 2, 'admission_crossings': 1,
                      'admission_fresh_cells': 3}
    config = MapperConfig.from_values(values)
    assert config.session.resolution == 0.1 and config.beam_stride == 3
    assert config.session.admission == 'both' and config.session.admission_hits == 2
    offline, node_only = profile_config('real_laser')
    assert node_only == []
    assert {k: getattr(offline, k) for k in values} == values


def test_a_profile_with_unknown_names_is_refused_naming_them(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('mapper:\n  ros__parameters:\n    resolution: 0.1\n    resolutoin: 0.2\n'
                    '    iteration_period: 0.5\n')
    with pytest.raises(OptionError, match=r"\['resolutoin'\]"):
        profile_config(path)
    with pytest.raises(OptionError, match=r"\['resolutoin'\]"):
        MapperConfig.from_values(load_profile(path))
    path.write_text('mapper:\n  ros__parameters:\n    resolution: 0.1\n'
                    '    iteration_period: 0.5\n')
    config, node_only = profile_config(path)
    assert config.resolution == 0.1 and node_only == ['iteration_period']
    with pytest.raises(OptionError, match='no simulator: ros__parameters: section'):
        load_profile(path, node='simulator')
    with pytest.raises(OptionError, match="no profile 'nope'"):
        load_profile('nope')


def test_the_paper_profile_is_every_default():
    assert MapperConfig.from_values(load_profile('paper')) == MapperConfig()
    own = {d.name for d in declarations(MapLogConfig)}
    # max_iterations is map-log's iterations: the same option (IMGPConfig.max_iterations).
    assert profile_config('paper') == (MapLogConfig(), sorted(
        o.name for o in MAPPER_PARAMETERS if o.name not in own | {'max_iterations'}))


# -- command-line flags and the docs --------------------------------------------------------

def test_flags_apply_only_what_was_given_on_top_of_a_base():
    p = argparse.ArgumentParser()
    add_arguments(p, _Outer)
    args = p.parse_args(['--count', '4', '--inner-gain', '0.5', '--names', 'u', 'v'])
    base = _Outer(mode='b')
    assert from_arguments(_Outer, args, base) == _Outer(mode='b', count=4, names=('u', 'v'),
                                                        inner=_Inner(gain=0.5))
    with pytest.raises(SystemExit):
        p.parse_args(['--mode', 'c'])


def test_map_log_has_a_flag_per_option_and_says_which_profile_it_loads():
    parser = maplog_parser()
    flags = {a.dest for a in parser._actions}
    assert {o.name for o in declarations(MapLogConfig)} <= flags
    text = parser.format_help()
    assert 'real_laser' in ' '.join(text.split()) and '--profile' in text
    args = parser.parse_args(['log', '--out', 'o', '--max-length-scale', 'inf',
                              '--sampler', 'gibbs'])
    base, _ = profile_config(args.profile)
    config = from_arguments(MapLogConfig, args, base)
    assert config.max_length_scale == math.inf and config.sampler == 'gibbs'
    assert config.resolution == 0.1  # the profile's, not overridden


def test_the_parameter_docs_are_the_generated_ones():
    text = (ROOT / 'docs' / 'parameters.md').read_text()
    assert text == params.parameters_markdown(), \
        'regenerate: python3 -m imgp_mapping params --markdown > docs/parameters.md'
    for cls in CONFIGS:
        for opt in declarations(cls):
            assert f'| `{opt.name}` |' in text
