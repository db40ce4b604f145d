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

"""What is generated from the declarations: profiles read, flags, the parameter tables."""

from __future__ import annotations

import argparse
from dataclasses import fields
import math
import os
import pathlib
import textwrap
from typing import Any, Mapping, Sequence

from imgp_mapping.options.declare import (_KEY, _T, build, declarations, groups, Option,
                                          OptionError, OptionGroup, PROFILES)

__all__ = ['add_arguments', 'from_arguments', 'load_profile', 'markdown', 'params_file',
           'profile_dir', 'profile_path']


def profile_dir() -> pathlib.Path:
    """Return the folder of the shipped profiles (the package's share, or ``config/``)."""
    here = pathlib.Path(__file__).resolve().parents[2] / 'config'
    if here.is_dir():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:  # pragma: no cover - only without ROS and outside the source tree
        return here
    return pathlib.Path(get_package_share_directory('imgp_mapping')) / 'config'


def profile_path(name: str | os.PathLike[str]) -> pathlib.Path:
    """Return the path of profile ``name`` (a name in :data:`PROFILES` or a file path)."""
    if str(name) in PROFILES:
        return profile_dir() / f'{name}.yaml'
    path = pathlib.Path(name)
    if not path.is_file():
        msg = f'no profile {str(name)!r}: want one of {sorted(PROFILES)} or a YAML file'
        raise OptionError(msg)
    return path


def load_profile(name: str | os.PathLike[str], node: str = 'mapper') -> dict[str, Any]:
    """
    Return the values of profile ``name`` for ``node`` (``<node>: ros__parameters:``).

    ``name`` is one of :data:`PROFILES` or the path of a params file.

    """
    import yaml

    path = profile_path(name)
    data = yaml.safe_load(path.read_text()) or {}
    try:
        values = data[node]['ros__parameters']
    except (KeyError, TypeError):
        msg = f'{path} has no {node}: ros__parameters: section'
        raise OptionError(msg) from None
    return dict(values or {})


def _flag(name: str) -> str:
    return '--' + name.replace('.', '-').replace('_', '-')


def _parse_bool(text: str) -> bool:
    if text.lower() in ('true', '1', 'yes'):
        return True
    if text.lower() in ('false', '0', 'no'):
        return False
    msg = f'want true or false, got {text!r}'
    raise argparse.ArgumentTypeError(msg)


def add_arguments(parser: argparse.ArgumentParser | Any, cls: type, *,
                  only: Sequence[str] | None = None, defaults: bool = False,
                  skip: Sequence[str] = ()) -> None:
    """
    Add a ``--flag`` per option of ``cls`` (``max_length_scale`` -> ``--max-length-scale``).

    ``only`` picks options by name. The flags default to None, so :func:`from_arguments`
    applies only what was given, on top of a profile; with ``defaults`` they default to the
    declared default instead (commands without profiles). Help texts carry the meaning, the
    range, the choices and the default.

    """
    for opt in declarations(cls):
        if opt.name in skip or (only is not None and opt.name not in only):
            continue
        parsers: dict[type, Any] = {bool: _parse_bool, tuple: opt.item or str}
        kind: Any = parsers.get(opt.kind, opt.kind)
        extra: dict[str, Any] = {'nargs': '+'} if opt.kind is tuple else {}
        text = opt.meaning.replace('%', '%%')
        if opt.range_text():
            text += f' {opt.range_text()}'
        if defaults:
            text += f' (default: {opt.default})'
        parser.add_argument(_flag(opt.name), dest=opt.name, type=kind, choices=opt.choices,
                            default=opt.default if defaults else None, help=text, **extra)


def from_arguments(cls: type[_T], args: argparse.Namespace, base: _T | None = None,
                   *, skip: Sequence[str] = ()) -> _T:
    """Return ``base`` (or ``cls()``) with the flags of :func:`add_arguments` that were given."""
    given = {o.name: getattr(args, o.name) for o in declarations(cls)
             if o.name not in skip and getattr(args, o.name, None) is not None}
    return build(cls, given, base if base is not None else cls())


def _cell(v: Any) -> str:
    if isinstance(v, str):
        return f"`'{v}'`"
    if isinstance(v, bool):
        return f'`{str(v).lower()}`'
    if isinstance(v, tuple):
        return '`[' + ', '.join(_cell(x).strip('`') for x in v) + ']`'
    if isinstance(v, float) and math.isinf(v):
        return '`.inf`' if v > 0 else '`-.inf`'
    return f'`{v!r}`'


_COLUMNS = ['| name | type | default | range | dynamic | meaning |',
            '| --- | --- | --- | --- | --- | --- |']


def _row(o: Option) -> str:
    kind = o.kind.__name__ if o.item is None else f'list of {o.item.__name__}'
    rng = ' / '.join(f"`'{c}'`" for c in o.choices) if o.choices else o.range_text()
    return (f'| `{o.name}` | {kind} | {_cell(o.default)} | {rng} | '
            f'{"yes" if o.dynamic else ""} | {o.meaning.replace("|", "/")} |')


def _linked(cls: type) -> dict[str, type]:
    """Return ``{field: group}`` of ``cls``'s :func:`shared` links to an option group."""
    out: dict[str, type] = {}
    for f in fields(cls):
        meta = f.metadata.get(_KEY)
        source = None if meta is None else meta.source
        if source is not None and issubclass(source[0], OptionGroup):
            out[f.name] = source[0]
    return out


def markdown(tables: Sequence[tuple[str, str, type]]) -> str:
    """
    Return the parameter tables of ``docs/parameters.md``.

    ``tables`` holds ``(title, text, config class)``; each becomes a section that names the
    option groups the config composes (with the names it gives them) and has a row per option
    of its own: name, type, default, range or choices, dynamic, meaning. Every group follows
    once, with a row per option.

    """
    out = ['<!-- Generated by `python3 -m imgp_mapping params --markdown`; do not edit. -->',
           '', '# Parameters', '',
           'Every option is declared once, on an option group: a small dataclass with one '
           'responsibility in the layer it belongs to (`imgp_mapping.options`). The nodes, the '
           'online session and `map-log` compose these groups and add options of their own; '
           'the node parameters, the command-line flags (`max_length_scale` is '
           '`--max-length-scale`) and this page are generated from the declarations. Names '
           "are flat: a node parameter or a flag is the option's name, whichever group "
           'declares it. "No limit" is spelled `inf` (YAML `.inf`) everywhere.', '',
           'Profiles in `config/` (ROS params files, `<node>: ros__parameters:`): '
           + '; '.join(f'`{k}.yaml`: {v}' for k, v in PROFILES.items()) + '.', '']
    every: dict[type, None] = {}
    for title, text, cls in tables:
        composed = list(groups(cls))
        paths = {path for path, _, _ in composed}
        links = _linked(cls)
        linked = list(dict.fromkeys(links.values()))
        own = [o for o in declarations(cls)
               if o.path[:-1] not in paths and o.path[0] not in links]
        out += [f'## {title}', '', text, '']
        if composed or linked:
            items = []
            for path, g, names in composed:
                every[g] = None
                renamed = ''.join(f'; `{k}` is `{v}` here' for k, v in names.items())
                items.append(f'[`{g.__name__}`](#{g.__name__.lower()}) '
                             f'(`{".".join(path)}`{renamed})')
            for g in linked:
                every[g] = None
                items.append(f'[`{g.__name__}`](#{g.__name__.lower()})')
            verb = 'Composes' if composed else 'Shares the declarations of'
            out += [f'{verb}: ' + ', '.join(items) + '.', '']
        if own:
            out += ['Its own options:' if composed or linked else 'Options:', '', *_COLUMNS,
                    *(_row(o) for o in own), '']
    out += ['## Option groups', '',
            'Each option once, on the group that declares it; the sections above say which '
            'configs compose a group. *dynamic*: a node may change it while it runs (a '
            'read-only parameter otherwise).', '']
    for g in every:
        doc = (g.__doc__ or '').strip().split('\n\n', 1)[0].replace('\n', ' ')
        out += [f'### {g.__name__}', '', f'`{g.__module__}`: {doc}', '', *_COLUMNS,
                *(_row(o) for o in declarations(g)), '']
    return '\n'.join(out)


def _yaml_scalar(v: Any) -> str:
    import yaml

    if isinstance(v, tuple):
        return '[' + ', '.join(_yaml_scalar(x) for x in v) + ']'
    text = str(yaml.safe_dump(v, default_flow_style=True))
    return text.split('\n...', 1)[0].strip()


def params_file(node: str, options: Sequence[Option], values: Mapping[str, Any] | None = None,
                header: str = '') -> str:
    """
    Return a ROS params file (``<node>: ros__parameters:``) of ``options``.

    With ``values``, only those options are written (a profile); without, every option with
    its default. Each is preceded by its meaning, range and whether it is dynamic; the
    options of each group follow a comment that names it.

    """
    by_name = {o.name: o for o in options}
    unknown = sorted(set(values or ()) - set(by_name))
    if unknown:
        msg = f'unknown option(s) {unknown} for node {node!r}'
        raise OptionError(msg)
    lines = [f'# {line}'.rstrip() for line in header.splitlines()]
    lines += [f'{node}:', '  ros__parameters:']
    last: str | None = None
    for opt in options:
        if values is not None and opt.name not in values:
            continue
        label = opt.source.split('.', 1)[0] if opt.source else f'the {node} node'
        if label != last:
            lines.append(f'    # -- {label} --')
            last = label
        note = ' '.join(t for t in (opt.range_text(), '(dynamic)' if opt.dynamic else '') if t)
        lines += textwrap.wrap(opt.meaning + (f' {note}' if note else ''), 99,
                               initial_indent='    # ', subsequent_indent='    # ')
        value = opt.default if values is None else opt.check(values[opt.name])
        lines.append(f'    {opt.name}: {_yaml_scalar(value)}')
    return '\n'.join(lines) + '\n'
