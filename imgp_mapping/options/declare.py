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

"""The declarations: options, groups, composed configs and their validation (see the package)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, Field, field, fields, MISSING
import functools
import math
import numbers
import types
import typing
from typing import Any, ClassVar, Iterator, Mapping, Self, Sequence, TypeVar, Union

__all__ = ['build', 'carry', 'Configurable', 'declarations', 'group', 'groups', 'Option', 'option',
           'option_values', 'OptionError', 'OptionGroup', 'PROFILES', 'shared',
           'unlimited_as_none', 'validate']

_KEY = 'imgp_mapping.option'
_GROUP = 'imgp_mapping.group'
_T = TypeVar('_T')

#: Profiles shipped in ``config/``: what each holds.
PROFILES: dict[str, str] = {
    'paper': "the paper's two-robot scenario at 0.2 m (every declared default)",
    'real_laser': 'real 2-D lasers (the CARMEN logs) at 0.1 m: the settings measured on Intel',
}


class OptionError(ValueError):
    """An unknown option, a value of the wrong type or out of its declared range."""


@dataclass(frozen=True)
class _Meta:
    meaning: str
    low: float | None
    high: float | None
    dynamic: bool
    source: tuple[type, str] | None = None


@dataclass(frozen=True)
class _Group:
    flat: bool
    names: Mapping[str, str]


@dataclass(frozen=True)
class Option:
    """
    One declared option.

    Attributes
    ----------
    name
        the option's name: its field's (or the name its group gives it), flat for a flat
        group, ``group.option`` for a dotted one.
    kind
        ``bool``, ``int``, ``float``, ``str`` or ``tuple`` (a sequence of ``item``).
    default
        the declared default.
    meaning
        one line, with the unit.
    choices
        the allowed strings of a ``Literal`` option, else None.
    low, high
        inclusive range of a number (or of each item of a sequence), else None.
    dynamic
        may change while a node runs (a read-only ROS parameter otherwise).
    item
        item type of a ``tuple`` option.
    source
        ``'Class.field'`` where the option is declared: the group's field, or the one a
        :func:`shared` field links to; None for a config's own option.
    path
        attribute path from the config (``('grid', 'resolution')``).

    """

    name: str
    kind: type
    default: Any
    meaning: str
    choices: tuple[str, ...] | None = None
    low: float | None = None
    high: float | None = None
    dynamic: bool = False
    item: type | None = None
    source: str | None = None
    path: tuple[str, ...] = ()

    def check(self, value: Any) -> Any:
        """Return ``value`` coerced to the option's type; raise :class:`OptionError`."""
        if self.kind is tuple:
            # ROS hands arrays back as array.array, not as a Sequence.
            if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
                msg = f'{self.name} must be a list, got {value!r}'
                raise OptionError(msg)
            item = dataclasses.replace(self, kind=self.item or str, item=None)
            return tuple(item.check(v) for v in value)
        if self.kind is bool:
            if not isinstance(value, bool):
                msg = f'{self.name} must be true or false, got {value!r}'
                raise OptionError(msg)
            return value
        if self.kind in (int, float):
            ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
            if self.kind is int and ok and not float(value).is_integer():
                ok = False
            if not ok:
                msg = f'{self.name} must be {"an integer" if self.kind is int else "a number"}, ' \
                      f'got {value!r}'
                raise OptionError(msg)
            value = self.kind(value)
            if math.isnan(value) or (self.low is not None and value < self.low) \
                    or (self.high is not None and value > self.high):
                msg = f'{self.name} must be in {self.range_text()}, got {value!r}'
                raise OptionError(msg)
            return value
        if not isinstance(value, str):
            msg = f'{self.name} must be a string, got {value!r}'
            raise OptionError(msg)
        if self.choices is not None and value not in self.choices:
            msg = f'{self.name} must be one of {self.choices}, got {value!r}'
            raise OptionError(msg)
        return value

    def range_text(self) -> str:
        """Return the range as ``[low, high]`` (``inf`` where unbounded), or ``''``."""
        if self.low is None and self.high is None:
            return ''
        return f'[{self._number(self.low, -math.inf)}, {self._number(self.high, math.inf)}]'

    def _number(self, v: float | None, missing: float) -> str:
        v = missing if v is None else v
        return str(int(v)) if self.kind is int and math.isfinite(v) else f'{v:g}'


def option(default: Any, meaning: str, *, low: float | None = None, high: float | None = None,
           dynamic: bool = False) -> Any:
    """
    Declare a config field as an option.

    Parameters
    ----------
    default
        the default value (a tuple for a sequence option).
    meaning
        one line with the unit; says what ``inf`` means where it is allowed.
    low, high
        inclusive range of a number (``high=math.inf`` to allow "no limit").
    dynamic
        may change while a node runs.

    """
    return field(default=default, metadata={_KEY: _Meta(meaning, low, high, dynamic)})


def shared(cls: type, name: str, *, default: Any = MISSING, dynamic: bool | None = None
           ) -> Any:
    """
    Declare a field as the same option as ``cls.name`` (its meaning, range and default).

    For a flat parameter object that a model reads (``IMGPConfig.alpha`` is
    ``GateOptions.alpha``); a config that users set composes the group instead
    (:func:`group`). The field may have another name; :func:`carry` follows the links either
    way. ``default`` overrides the default only where the field's owner documents why;
    ``dynamic`` says whether a node may change it while running (a node's choice, not the
    option's).

    """
    source = {f.name: f for f in fields(cls)}.get(name)
    if source is None or _KEY not in source.metadata:
        msg = f'{cls.__name__} declares no option {name!r}'
        raise OptionError(msg)
    meta: _Meta = source.metadata[_KEY]
    meta = dataclasses.replace(meta, source=(cls, name),
                               dynamic=meta.dynamic if dynamic is None else dynamic)
    return field(default=source.default if default is MISSING else default,
                 metadata={_KEY: meta})


def unlimited_as_none(value: float) -> float | None:
    """Return ``value``, or None where it is ``inf`` (no limit), for functions that spell it so."""
    return value if math.isfinite(value) else None


def carry(config: Any, target: type[_T], **changes: Any) -> _T:
    """
    Build ``target`` from the options of ``config``, its composed groups included.

    A field of ``target`` declared with :func:`shared` takes the value of the option it links
    to wherever ``config`` holds it (``IMGPConfig.alpha`` from the session's
    ``gating.alpha``); a field of ``config`` declared as ``shared(target, name)`` sets
    ``target.name``. Every link names a declared field (checked where it is declared), so no
    option is dropped because its name differs. Fields ``config`` does not hold keep
    ``target``'s defaults; ``changes`` come last.

    """
    held: dict[tuple[type, str], Any] = {}
    _held(config, held)
    values: dict[str, Any] = {}
    for f in fields(typing.cast(Any, target)):
        meta = f.metadata.get(_KEY)
        for key in ((meta.source if meta is not None else None), (target, f.name)):
            if key is not None and key in held:
                values[f.name] = held[key]
                break
    values.update(changes)
    return target(**values)


def _held(config: Any, out: dict[tuple[type, str], Any]) -> None:
    """Collect ``{(declaring class, field): value}`` of ``config`` and its groups."""
    for f in fields(config):
        meta = f.metadata.get(_KEY)
        value = getattr(config, f.name)
        if meta is not None:
            out[meta.source or (type(config), f.name)] = value
        elif _GROUP in f.metadata:
            _held(value, out)


def _resolve(tp: Any) -> tuple[type, tuple[str, ...] | None, type | None]:
    """Return ``(type, choices, item type)`` of an annotation."""
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return str, tuple(str(a) for a in typing.get_args(tp)), None
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return _resolve(args[0])
    if origin is tuple:
        return tuple, None, _resolve(typing.get_args(tp)[0])[0]
    if tp in (bool, int, float, str):
        return tp, None, None
    msg = f'an option must be bool, int, float, str, a Literal or a tuple, got {tp!r}'
    raise OptionError(msg)


def _default(f: Field[Any]) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return MISSING


def declarations(cls: type, prefix: str = '') -> Iterator[Option]:
    """
    Yield the options of a config dataclass in field order, its composed groups' included.

    A field declared with :func:`group` holds a group: its options follow in its own field
    order, under their own names (flat) or as ``field.name`` (dotted). Fields neither declared
    nor a group are internal and skipped. Two options of the same name are an
    :class:`OptionError` naming both places: a flat parameter or flag must say one thing.

    """
    yield from _declared(cls, prefix)


@functools.lru_cache(maxsize=None)
def _declared(cls: type, prefix: str) -> tuple[Option, ...]:
    """Return the options of ``cls`` (a class's declarations do not change: computed once)."""
    seen: dict[str, str] = {}
    out = []
    for opt in _walk(cls, prefix, (), {}, False):
        where = '.'.join(opt.path)
        if opt.name in seen:
            msg = f'{cls.__name__} declares option {opt.name!r} twice: as {seen[opt.name]} ' \
                  f'and as {where}'
            raise OptionError(msg)
        seen[opt.name] = where
        out.append(opt)
    return tuple(out)


def _walk(cls: type, prefix: str, path: tuple[str, ...], names: Mapping[str, str],
          grouped: bool) -> Iterator[Option]:
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        meta = f.metadata.get(_KEY)
        tp = hints[f.name]
        if meta is None:
            g: _Group | None = f.metadata.get(_GROUP)
            if g is not None:
                yield from _walk(tp, prefix if g.flat else f'{prefix}{f.name}.',
                                 (*path, f.name), g.names, True)
            continue
        kind, choices, item = _resolve(tp)
        default = _default(f)
        if kind is float and isinstance(default, int):
            default = float(default)
        source = meta.source if meta.source is not None else (cls, f.name) if grouped else None
        text = None if source is None else f'{source[0].__name__}.{source[1]}'
        yield Option(f'{prefix}{names.get(f.name, f.name)}', kind, default, meta.meaning,
                     choices, meta.low, meta.high, meta.dynamic, item, text, (*path, f.name))


def group(factory: type, *, flat: bool = True, names: Mapping[str, str] | None = None
          ) -> Any:
    """
    Declare a field that holds a composed option group, or a composed config.

    Parameters
    ----------
    factory
        the group's dataclass; the field defaults to ``factory()``.
    flat
        its options keep their names (``resolution``); else they are ``<field>.<option>``.
    names
        ``{field: name}``: options this config gives another name (a flag kept from before
        the groups, ``{'max_iterations': 'iterations'}``).

    """
    declared = {f.name for f in fields(factory) if _KEY in f.metadata}
    unknown = sorted(set(names or ()) - declared)
    if unknown:
        msg = f'{factory.__name__} declares no option(s) {unknown}'
        raise OptionError(msg)
    return field(default_factory=factory, metadata={_GROUP: _Group(flat, dict(names or {}))})


def groups(cls: type) -> Iterator[tuple[tuple[str, ...], type, Mapping[str, str]]]:
    """Yield ``(path, group class, names)`` of every :class:`OptionGroup` ``cls`` composes."""
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        g: _Group | None = f.metadata.get(_GROUP)
        if g is None:
            continue
        tp = hints[f.name]
        if isinstance(tp, type) and issubclass(tp, OptionGroup):
            yield (f.name,), tp, g.names
        else:
            for path, inner, names in groups(tp):
                yield (f.name, *path), inner, names


def _get(config: Any, path: Sequence[str]) -> Any:
    value = config
    for part in path:
        value = getattr(value, part)
    return value


def option_values(config: Any) -> dict[str, Any]:
    """Return ``{name: value}`` of every declared option of ``config`` (flat names)."""
    return {opt.name: _get(config, opt.path) for opt in declarations(type(config))}


def validate(config: Any, error: type[ValueError] = OptionError) -> None:
    """
    Check every declared option of ``config`` against its type, choices and range.

    Raises ``error`` (a config's own exception family) with the option's name and value.

    """
    for opt in declarations(type(config)):
        try:
            opt.check(_get(config, opt.path))
        except OptionError as e:
            raise error(str(e)) from None


class OptionGroup:
    """
    Base of an option group: a frozen dataclass of options with one responsibility.

    A group validates its options on construction (:class:`OptionError`); the configs that
    compose it (:func:`group`) validate them again in their own exception family.

    """

    def __post_init__(self) -> None:
        """Check the declared options."""
        validate(self)


class Configurable:
    """
    A config that composes groups, built and changed by its options' (flat) names.

    ``SessionConfig.of(resolution=0.1, sampler='parallel')`` and
    ``config.replace(beam_stride=3)`` route each option name to its group; the config's
    fields that are no option (``map-log``'s ``exclude``) are set by their names too. Unknown
    names and bad values raise :attr:`error`, the config's own exception family.

    """

    #: the exception family of the config's errors
    error: ClassVar[type[ValueError]] = OptionError

    @classmethod
    def of(cls, **values: Any) -> Self:
        """Return the config with ``values`` (option names) set, the rest at the defaults."""
        return cls._build(values, None)

    def replace(self, **values: Any) -> Self:
        """Return a copy with ``values`` (option names) changed."""
        return self._build(values, self)

    @classmethod
    def _build(cls, values: dict[str, Any], base: Self | None) -> Self:
        plain = {f.name for f in fields(typing.cast(Any, cls))
                 if _KEY not in f.metadata and _GROUP not in f.metadata}
        direct = {k: values.pop(k) for k in sorted(plain & set(values))}
        try:
            config = build(cls, values, base)
        except OptionError as e:
            if cls.error is OptionError:
                raise
            raise cls.error(str(e)) from None
        return dataclasses.replace(typing.cast(Any, config), **direct) if direct else config


def build(cls: type[_T], values: Mapping[str, Any], base: _T | None = None) -> _T:
    """
    Return ``cls`` (or ``base`` with changes) with the options in ``values`` set.

    ``values`` maps declared names (dotted for nested configs) to values, as a profile or
    ROS parameters hold them; unknown names raise an :class:`OptionError` that lists them.

    """
    declared = {o.name: o for o in declarations(cls)}
    unknown = sorted(set(values) - set(declared))
    if unknown:
        msg = f'unknown option(s) {unknown} for {cls.__name__}'
        raise OptionError(msg)
    nested: dict[str, Any] = {}
    for name, value in values.items():
        node = nested
        *parts, leaf = declared[name].path
        for g in parts:
            node = node.setdefault(g, {})
        node[leaf] = declared[name].check(value)
    return _apply(cls, nested, base)


def _apply(cls: type[_T], changes: Mapping[str, Any], base: _T | None) -> _T:
    out: dict[str, Any] = {}
    for name, value in changes.items():
        if isinstance(value, dict):
            inner = getattr(base, name) if base is not None else None
            value = _apply(typing.get_type_hints(cls)[name], value, inner)
        out[name] = value
    if base is None:
        return cls(**out)
    return dataclasses.replace(base, **out)  # type: ignore[type-var]
