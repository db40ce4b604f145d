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
The option machinery at its edges: every kind of value, flag parsing, params files, profiles.

A small config of every option kind (:class:`_Kinds`) drives the checks, the flags, the
generated tables and params files; the installed layout (profiles in the package's share
folder, no ``config/`` beside the sources) is reproduced with a temporary folder.
"""

from __future__ import annotations

import argparse
import array
from dataclasses import dataclass, make_dataclass
import math
import pathlib
from typing import Union

from imgp_mapping import options
from imgp_mapping.options import (add_arguments, build, declarations, from_arguments, group,
                                  load_profile, markdown, option, OptionError, params_file,
                                  profile_dir, profile_path, unlimited_as_none, validate)
import pytest
import yaml


@dataclass(frozen=True)
class _Leaf:
    gain: float = option(0.5, 'a gain | a pipe', low=0.0, high=1.0)


@dataclass(frozen=True)
class _Kinds:
    flag: bool = option(False, 'a switch')
    label: str = option('x', 'a label, 50% free')
    ratio: float = option(1, 'an integer default of a number', low=0, high=math.inf)
    count: int | None = option(2, 'an optional count', low=-3, high=9, dynamic=True)
    values: tuple[float, ...] = option((0.5, 2.0), 'numbers', low=0.0, high=math.inf)
    floor: float = option(-math.inf, 'no lower limit: -inf', low=-math.inf, high=0.0)
    leaf: _Leaf = group(_Leaf, flat=False)


class _OwnError(ValueError):
    pass


def _decl() -> dict[str, options.Option]:
    return {o.name: o for o in declarations(_Kinds)}


# -- values -----------------------------------------------------------------------------------

@pytest.mark.parametrize('values, match', [
    ({'flag': 1}, 'flag must be true or false, got 1'),
    ({'flag': 'true'}, "flag must be true or false, got 'true'"),
    ({'label': 3}, 'label must be a string, got 3'),
    ({'label': None}, 'label must be a string, got None'),
    ({'values': 2.0}, 'values must be a list, got 2.0'),
    ({'values': b'12'}, "values must be a list, got b'12'"),
    ({'values': [1.0, -1]}, r'values must be in \[0, inf\], got -1.0'),
    ({'count': 10}, r'count must be in \[-3, 9\], got 10'),
    ({'leaf.gain': 1.5}, r'leaf.gain must be in \[0, 1\], got 1.5'),
])
def test_each_kind_refuses_what_it_is_not(values, match) -> None:
    with pytest.raises(OptionError, match=match):
        build(_Kinds, values)


def test_each_kind_takes_what_it_is_in_its_own_type() -> None:
    got = build(_Kinds, {'flag': True, 'label': 'y', 'ratio': 3, 'count': 4.0,
                         'values': array.array('d', [0.25, 7.0]), 'floor': -2,
                         'leaf.gain': 1})
    assert got == _Kinds(True, 'y', 3.0, 4, (0.25, 7.0), -2.0, _Leaf(1.0))
    assert type(got.count) is int and type(got.ratio) is float and type(got.values) is tuple
    assert type(got.leaf.gain) is float


def test_declarations_resolve_optional_and_int_defaults_of_numbers() -> None:
    d = _decl()
    assert (d['count'].kind, d['count'].default, d['count'].dynamic) == (int, 2, True)
    # an integer default of a float option is declared as the float
    assert d['ratio'].default == 1.0 and type(d['ratio'].default) is float
    assert d['values'].kind is tuple and d['values'].item is float
    assert d['ratio'].range_text() == '[0, inf]' and d['floor'].range_text() == '[-inf, 0]'
    assert d['count'].range_text() == '[-3, 9]' and d['label'].range_text() == ''


@pytest.mark.parametrize('annotation', [list[int], Union[int, str], bytes, dict])
def test_an_option_of_another_type_is_refused_when_declared(annotation) -> None:
    bad = make_dataclass('Bad', [('x', annotation, option((), 'an unsupported type'))],
                         frozen=True)
    with pytest.raises(OptionError, match='an option must be bool, int, float, str, a Literal '
                                          'or a tuple, got'):
        list(declarations(bad))


def test_validate_names_the_nested_option_in_the_config_s_own_error() -> None:
    validate(_Kinds())
    with pytest.raises(_OwnError, match=r'leaf.gain must be in \[0, 1\], got 2.0'):
        validate(_Kinds(leaf=_Leaf(gain=2.0)), _OwnError)
    with pytest.raises(OptionError, match='flag must be true or false'):
        validate(_Kinds(flag='no'))  # type: ignore[arg-type]


def test_no_limit_is_none_only_where_a_function_spells_it_so() -> None:
    assert unlimited_as_none(math.inf) is None
    assert unlimited_as_none(2.5) == 2.5 and unlimited_as_none(0.0) == 0.0


# -- flags ------------------------------------------------------------------------------------

@pytest.mark.parametrize('text, value', [('true', True), ('YES', True), ('1', True),
                                         ('False', False), ('no', False), ('0', False)])
def test_a_bool_flag_reads_the_usual_spellings(text, value) -> None:
    p = argparse.ArgumentParser()
    add_arguments(p, _Kinds)
    assert from_arguments(_Kinds, p.parse_args(['--flag', text])).flag is value


def test_a_bool_flag_refuses_anything_else(capsys) -> None:
    p = argparse.ArgumentParser()
    add_arguments(p, _Kinds)
    with pytest.raises(SystemExit) as stop:
        p.parse_args(['--flag', 'maybe'])
    assert stop.value.code == 2
    assert "want true or false, got 'maybe'" in capsys.readouterr().err


def test_flags_can_be_picked_skipped_and_default_to_the_declaration() -> None:
    p = argparse.ArgumentParser()
    add_arguments(p, _Kinds, only=['flag', 'ratio', 'label', 'leaf.gain'], skip=['label'],
                  defaults=True)
    dests = {a.dest for a in p._actions if a.option_strings} - {'help'}
    assert dests == {'flag', 'ratio', 'leaf.gain'}
    args = p.parse_args([])
    assert (args.flag, args.ratio, getattr(args, 'leaf.gain')) == (False, 1.0, 0.5)
    text = ' '.join(p.format_help().split())
    assert 'an integer default of a number [0, inf] (default: 1.0)' in text
    assert '--leaf-gain' in text
    # the flags without defaults: only what was given changes the base, skipped ones never
    q = argparse.ArgumentParser()
    add_arguments(q, _Kinds)
    assert '50% free' in q.format_help()  # a literal % in a meaning is not a format
    args = q.parse_args(['--label', 'z', '--values', '1', '2', '--count', '-1'])
    base = _Kinds(ratio=5.0)
    assert from_arguments(_Kinds, args, base, skip=['label']) == _Kinds(
        ratio=5.0, count=-1, values=(1.0, 2.0))


# -- generated text ---------------------------------------------------------------------------

def test_the_markdown_table_writes_each_kind_of_default() -> None:
    text = markdown([('Kinds', 'Every kind.', _Kinds)])
    rows = {line.split(' | ')[0]: line for line in text.splitlines() if line.startswith('| `')}
    assert rows['| `flag`'] == '| `flag` | bool | `false` |  |  | a switch |'
    assert rows['| `label`'] == "| `label` | str | `'x'` |  |  | a label, 50% free |"
    assert rows['| `values`'] == ('| `values` | list of float | `[0.5, 2.0]` | [0, inf] |  | '
                                  'numbers |')
    assert rows['| `count`'].startswith('| `count` | int | `2` | [-3, 9] | yes |')
    assert rows['| `floor`'].startswith('| `floor` | float | `-.inf` | [-inf, 0] |')
    assert rows['| `leaf.gain`'].endswith('| a gain / a pipe |')
    assert '## Kinds\n\nEvery kind.\n' in text


def test_a_params_file_holds_the_options_given_and_reads_back() -> None:
    opts = list(declarations(_Kinds))
    text = params_file('node', opts, {'values': [1, 3], 'flag': True, 'floor': -math.inf,
                                      'label': 'two words'}, header='made here\n\nby a test')
    assert text.startswith('# made here\n#\n# by a test\nnode:\n  ros__parameters:\n')
    data = yaml.safe_load(text)['node']['ros__parameters']
    assert data == {'flag': True, 'label': 'two words', 'values': [1.0, 3.0],
                    'floor': -math.inf}
    assert build(_Kinds, data) == _Kinds(flag=True, label='two words', values=(1.0, 3.0))
    every = yaml.safe_load(params_file('node', opts))['node']['ros__parameters']
    assert list(every) == [o.name for o in opts] and every['count'] == 2
    text = params_file('node', opts)
    assert '    # an optional count [-3, 9] (dynamic)\n    count: 2\n' in text
    with pytest.raises(OptionError, match=r"unknown option\(s\) \['nope'\] for node 'node'"):
        params_file('node', opts, {'nope': 1})
    with pytest.raises(OptionError, match='count must be in'):
        params_file('node', opts, {'count': 99})


# -- profiles ---------------------------------------------------------------------------------

def test_an_installed_package_reads_its_profiles_from_its_share_folder(tmp_path,
                                                                       monkeypatch) -> None:
    import ament_index_python.packages as ament

    # the module installed without config/ beside it, the profiles in share/imgp_mapping/config
    site = tmp_path / 'site' / 'imgp_mapping'
    site.mkdir(parents=True)
    share = tmp_path / 'share' / 'imgp_mapping'
    (share / 'config').mkdir(parents=True)
    (share / 'config' / 'paper.yaml').write_text('mapper:\n  ros__parameters:\n    seed: 7\n')
    monkeypatch.setattr(options.generate, '__file__', str(site / 'options' / 'generate.py'))
    asked = []

    def share_of(package: str) -> str:
        asked.append(package)
        return str(share)

    monkeypatch.setattr(ament, 'get_package_share_directory', share_of)
    assert profile_dir() == share / 'config' and asked == ['imgp_mapping']
    assert profile_path('paper') == share / 'config' / 'paper.yaml'
    assert load_profile('paper') == {'seed': 7}


def test_the_source_tree_reads_the_profiles_beside_the_package() -> None:
    root = pathlib.Path(options.__file__).resolve().parents[2]
    assert profile_dir() == root / 'config'
    assert profile_path('real_laser') == root / 'config' / 'real_laser.yaml'


@pytest.mark.parametrize('text', ['', 'mapper: 3\n', 'simulator:\n  ros__parameters: {}\n',
                                  'mapper:\n  other: {}\n'])
def test_a_params_file_without_the_node_s_section_is_refused(tmp_path, text) -> None:
    path = tmp_path / 'p.yaml'
    path.write_text(text)
    with pytest.raises(OptionError, match=f'{path} has no mapper: ros__parameters: section'):
        load_profile(path)


def test_an_empty_section_is_no_values(tmp_path) -> None:
    path = tmp_path / 'p.yaml'
    path.write_text('mapper:\n  ros__parameters:\n')
    assert load_profile(path) == {}
    assert load_profile(str(path)) == {}
