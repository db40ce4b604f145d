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
from imgp_mapping.experiments.maplog import MapLogConfig, MapLogError, profile_config
from imgp_mapping.files.logs.options import LogOptions
from imgp_mapping.geometry.admission import AdmissionOptions
from imgp_mapping.geometry.options import GridOptions, ObservationOptions
from imgp_mapping.models.imgp.config import IMGPConfig, IMGPError
from imgp_mapping.models.options import (ConvergenceOptions, ExpertOptions, GateOptions,
                                         SamplerOptions)
from imgp_mapping.online.options import OnlineOptions, PairingOptions
from imgp_mapping.online.session import SessionConfig, SessionError
from imgp_mapping.options import (add_arguments, build, carry, Configurable, declarations,
                                  from_arguments, group, groups, load_profile, option,
                                  option_values, OptionError, OptionGroup, shared)
from imgp_mapping.ros import params
from imgp_mapping.ros.config import (MAPPER_PARAMETERS, MapperConfig, SIMULATOR_PARAMETERS,
                                     SimulatorConfig)
import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = (IMGPConfig, SessionConfig, MapperConfig, SimulatorConfig, MapLogConfig)
GROUPS = (GridOptions, ObservationOptions, LogOptions, ExpertOptions, GateOptions,
          SamplerOptions, ConvergenceOptions, OnlineOptions, PairingOptions)


@dataclass(frozen=True)
class _Inner:
    gain: float = option(2.0, 'a gain', low=0.0, high=10.0)


@dataclass(frozen=True)
class _Outer:
    mode: Literal['a', 'b'] = option('a', 'a mode')
    count: int = option(3, 'a count', low=1, high=5, dynamic=True)
    names: tuple[str, ...] = option(('x',), 'some names')
    inner: _Inner = group(_Inner, flat=False)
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
        SessionConfig.of(predict_margin=-1.0)
    with pytest.raises(MapLogError, match=r"unknown option\(s\) \['max_iterations'\]"):
        MapLogConfig.of(max_iterations=3)  # map-log calls it iterations
    with pytest.raises(OptionError, match='rate must be in'):
        SimulatorConfig(rate=0.0)
    # a group checks itself
    with pytest.raises(OptionError, match='resolution must be in'):
        GridOptions(resolution=0.0)
    with pytest.raises(OptionError, match='pose_wait must be in'):
        PairingOptions(pose_wait=-1.0)


def test_a_composed_config_refuses_what_the_mixture_refuses_in_its_own_error():
    with pytest.raises(SessionError, match="proposal 'lattice' draws from the field gate"):
        SessionConfig.of(proposal='lattice', gate_backend='graph')
    with pytest.raises(MapLogError, match='max_expert_size must be 0 or >= 2'):
        MapLogConfig.of(max_expert_size=1)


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
    alpha = {o.name: o for o in declarations(IMGPConfig)}['alpha']
    source = {o.name: o for o in declarations(GateOptions)}['alpha']
    assert (alpha.meaning, alpha.default, alpha.low, alpha.high) == \
        (source.meaning, source.default, source.low, source.high)
    assert alpha.source == 'GateOptions.alpha'
    with pytest.raises(OptionError, match="GateOptions declares no option 'hyper'"):
        shared(GateOptions, 'hyper')


def test_every_option_is_declared_on_exactly_one_group():
    """The configs declare only what no group has; IMGPConfig declares nothing, it links."""
    declared: dict[str, str] = {}
    for g in GROUPS:
        assert issubclass(g, OptionGroup)
        for f in fields(g):
            assert f.name not in declared, f'{g.__name__}.{f.name} and {declared[f.name]}'
            declared[f.name] = g.__name__
    assert all(o.source and o.source.split('.')[0] in {g.__name__ for g in GROUPS}
               for o in declarations(IMGPConfig))
    for cls in (SessionConfig, MapLogConfig, MapperConfig, SimulatorConfig):
        for o in declarations(cls):
            own = o.source is None or o.source.split('.')[0] in {'SessionConfig'}
            # an option of a config's own is one no group declares
            assert not own or o.name not in declared, f'{cls.__name__}.{o.name}'


def test_the_configs_compose_the_groups_of_their_layers():
    def composed(cls):
        return [g for _, g, _ in groups(cls)]
    model = [ExpertOptions, GateOptions, SamplerOptions, ConvergenceOptions]
    assert composed(SessionConfig) == [GridOptions, ObservationOptions, OnlineOptions, *model,
                                       AdmissionOptions]
    assert composed(MapLogConfig) == [LogOptions, GridOptions, ObservationOptions, *model,
                                      AdmissionOptions]
    assert composed(MapperConfig) == [*composed(SessionConfig), PairingOptions]
    assert composed(SimulatorConfig) == [LogOptions]
    for g in GROUPS:  # each in the layer it belongs to
        layer = g.__module__.split('.')[1]
        assert layer in {'geometry', 'files', 'models', 'online'}, g


@dataclass(frozen=True)
class _Other(OptionGroup):
    resolution: float = option(0.5, 'another resolution', low=0.1, high=1.0)


@dataclass(frozen=True)
class _Twice:
    grid: GridOptions = group(GridOptions)
    other: _Other = group(_Other)


@dataclass(frozen=True)
class _Renamed:
    grid: GridOptions = group(GridOptions)
    other: _Other = group(_Other, names={'resolution': 'other_resolution'})


def test_two_groups_declaring_one_name_are_refused_naming_both():
    with pytest.raises(OptionError, match="option 'resolution' twice: as grid.resolution "
                                          'and as other.resolution'):
        list(declarations(_Twice))
    with pytest.raises(OptionError, match="option 'resolution' twice"):
        build(_Twice, {'resolution': 0.5})
    assert [o.name for o in declarations(_Renamed)] == ['resolution', 'predict_margin',
                                                        'other_resolution']
    with pytest.raises(OptionError, match=r"_Other declares no option\(s\) \['nope'\]"):
        group(_Other, names={'nope': 'x'})
    for cls in CONFIGS:  # the shipped ones: every name once (declarations raises otherwise)
        names = [o.name for o in declarations(cls)]
        assert len(names) == len(set(names)), cls


def test_flat_names_reach_their_groups_and_back():
    config = SessionConfig.of(resolution=0.1, sampler='parallel', beam_stride=3,
                              max_iterations=7)
    assert (config.grid.resolution, config.sampling.sampler, config.observations.beam_stride,
            config.convergence.max_iterations) == (0.1, 'parallel', 3, 7)
    changed = config.replace(alpha=2.0)
    assert changed.gating.alpha == 2.0 and changed.grid == config.grid
    values = option_values(changed)
    assert values['alpha'] == 2.0 and values['resolution'] == 0.1
    assert SessionConfig.of(**values) == changed
    log = MapLogConfig.of(iterations=4, gate='graph', exclude=((1, 2),))
    assert (log.convergence.max_iterations, log.gating.gate_backend, log.exclude) == \
        (4, 'graph', ((1, 2),))
    assert issubclass(MapLogConfig, Configurable)


def test_the_session_and_map_log_carry_every_model_option_to_the_mixture():
    changed = {'alpha': 2.0, 'phi': 0.5, 'gate_cutoff': 2.0, 'gate_location': 'midpoint',
               'prediction': 'mixture', 'burn_in': 2, 'tolerance': 1e-3, 'min_samples': 3,
               'max_iterations': 7, 'sampler': 'parallel', 'proposal': 'lattice',
               'sweep_fraction': 0.5, 'learn': 'changed', 'parallel_batches': 2,
               'prior_floor': 0.1, 'units': 'observation', 'learn_iters': 3,
               'initial_learn_iters': 4, 'min_expert_size': 5, 'max_expert_size': 50,
               'initial_expert_size': 60, 'initial_partition': 'midpoints', 'plsc': 'expert',
               'plsc_free': 'points', 'mixture_threshold': 0.01, 'mixture_experts': 3,
               'learn_signal_var': True, 'hyper_sharing': 'pooled', 'cross_precision': 'float32'}
    linked = {o.name for o in declarations(IMGPConfig)}
    assert linked == set(changed) | {'gate_backend'}
    mix = IMGPConfig.from_options(SessionConfig.of(**changed, quadrature_panel_nodes=7,
                                                   max_length_scale=0.4))
    assert {k: getattr(mix, k) for k in changed} == changed
    assert mix.quadrature.panel_nodes == 7 and mix.bounds.length_scale[1] == 0.4
    assert carry(SessionConfig.of(**changed), IMGPConfig) == \
        IMGPConfig.from_options(SessionConfig.of(**changed))
    # Names that differ are linked too, never dropped.
    mix = IMGPConfig.from_options(MapLogConfig.of(iterations=4, gate='graph',
                                                  parallel_batches=3))
    assert (mix.max_iterations, mix.gate_backend, mix.parallel_batches) == (4, 'graph', 3)
    # The defaults: the mixture's own, whatever carries them.
    assert IMGPConfig.from_options(SessionConfig()) == IMGPConfig()
    assert IMGPConfig.from_options(MapLogConfig()) == IMGPConfig()


#: Options of the same name that are different options, and why.
SAME_NAME_DIFFERENT_OPTION = {
    'seed': 'the sampler seed of the mapper and map-log, the range-noise seed of the simulator',
    'map_frame': "the mapper's published grids, the simulator's poses and ground truth",
    'record_bag': "the bag of the mapper's maps (under output_dir), of the simulator's scans "
                  'and poses',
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


def test_the_mapper_parameters_are_the_session_groups_and_node_options():
    names = [o.name for o in MAPPER_PARAMETERS]
    # 39 before the groups; the session now composes every model group whole (+16)
    # and the admission group (+5); the local step's and publication's options (+5);
    # the local step's bounds and how later batches join (+3); stamps that jump back or
    # lie far from the clock (+2); the folder the node writes in (+1); the state file,
    # resume and checkpoints (+3); the pose types robots publish and the laser's mount, and
    # the bag of the maps published (+3); the Foxglove live view's port and address (+2);
    # poses from tf (+1); the sweeps owed to new units and to the units near them, and the
    # experts a step trains (+3); the squashing's moments a step recomputes and the radius
    # new data restart tiles within (+2)
    assert len(names) == len(set(names)) == 96
    in_groups = {names.get(f.name, f.name) for _, g, names in groups(MapperConfig)
                 for f in fields(g)}
    own = {'backend'} | {f.name for f in fields(MapperConfig)} - {'session', 'pairing'}
    assert set(names) == in_groups | own
    assert [o.name for o in SIMULATOR_PARAMETERS] == [
        'rate', 'time_scale', 'loop', 'log_path', 'noise_std', 'seed',
        'ground_truth_resolution', 'map_frame', 'exclude', 'scan_stride', 'angles',
        'range_min', 'max_scans', 'wait_for_subscribers', 'start_delay', 'record_bag',
        'min_subscribers']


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
                      'admission_fresh_cells': 3, 'settle_units': 200,
                      'background_units': 50, 'new_sweeps': 5, 'nearby_sweeps': 2,
                      'train_experts': 4, 'plsc_experts': 16, 'restart_radius': 0.5,
                      'predict_tiles': 8, 'restart_cells': True, 'quadrature_panel_length': 3.0,
                      'cross_precision': 'float32', 'prediction': 'mixture',
                      'mixture_threshold': 0.4, 'plsc_free': 'points',
                      'end_piece_length': 0.5, 'join': 'gate', 'split_step': True,
                      'keep_free_below': 0.2, 'split_sweep': True, 'phi': 0.5}
    config = MapperConfig.from_values(values)
    assert config.session.grid.resolution == 0.1
    assert config.session.observations.beam_stride == 3
    assert config.session.admission.rule == 'both' and config.session.admission.hits == 2
    assert (config.session.online.settle_units, config.session.online.join) == (200, 'gate')
    offline, node_only = profile_config('real_laser')
    # the online session's (node, stream)
    assert node_only == ['background_units', 'join', 'keep_free_below', 'nearby_sweeps',
                         'new_sweeps', 'plsc_experts', 'predict_tiles', 'restart_cells',
                         'restart_radius', 'settle_units', 'split_step', 'split_sweep',
                         'train_experts']
    assert {k: option_values(offline)[k] for k in values if k not in node_only} == {
        k: v for k, v in values.items() if k not in node_only}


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
    assert config.grid.resolution == 0.1 and node_only == ['iteration_period']
    with pytest.raises(OptionError, match='no simulator: ros__parameters: section'):
        load_profile(path, node='simulator')
    with pytest.raises(OptionError, match="no profile 'nope'"):
        load_profile('nope')


def test_the_paper_profile_is_every_default():
    assert MapperConfig.from_values(load_profile('paper')) == MapperConfig()
    own = {d.name for d in declarations(MapLogConfig)}
    # map-log's iterations and gate are the node's max_iterations and gate_backend.
    node_only = sorted(o.name for o in MAPPER_PARAMETERS
                       if o.name not in own | {'max_iterations', 'gate_backend'})
    assert profile_config('paper') == (MapLogConfig(), node_only)
    assert node_only == ['backend', 'background_units', 'bounds', 'checkpoint_period',
                         'foxglove_host', 'foxglove_port', 'grow_margin',
                         'integrate_last', 'integration_delay', 'iteration_period', 'join',
                         'keep_free_below',
                         'laser_offset',
                         'map_frame', 'map_save_path', 'max_beams', 'max_cells', 'max_stamp_skew',
                         'median_window', 'nearby_sweeps', 'new_sweeps', 'output_dir',
                         'plsc_experts', 'pose_tolerance', 'pose_topic', 'pose_types',
                         'pose_wait', 'predict_tiles',
                         'publish_period', 'record_bag', 'refresh_tiles', 'restart_cells',
                         'restart_radius', 'resume', 'robots',
                         'scan_topic', 'settle_units', 'split_step', 'split_sweep',
                         'state_file', 'step',
                         'tile_size',
                         'time_jump', 'train_experts',
                         'unknown_variance', 'use_tf',
                         'variance_scale']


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
    assert config.experts.max_length_scale == math.inf and config.sampling.sampler == 'gibbs'
    assert config.grid.resolution == 0.1  # the profile's, not overridden


def test_the_parameter_docs_are_the_generated_ones():
    text = (ROOT / 'docs' / 'parameters.md').read_text()
    assert text == params.parameters_markdown(), \
        'regenerate: python3 -m imgp_mapping params --markdown > docs/parameters.md'
    groups_part = text.split('## Option groups', 1)[1]
    for g in GROUPS:  # each group's table once, a row per option
        assert groups_part.count(f'### {g.__name__}\n') == 1
        for opt in declarations(g):
            assert groups_part.count(f'| `{opt.name}` |') == 1, opt.name
    for cls in CONFIGS:
        for opt in declarations(cls):
            assert f'`{opt.name}`' in text
