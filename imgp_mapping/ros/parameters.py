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
ROS parameters generated from option declarations (:mod:`imgp_mapping.options`).

Each declared option becomes a parameter of the same name with its default and a
``ParameterDescriptor``: the meaning as description, the range as ``integer_range`` or
``floating_point_range``, the choices as ``additional_constraints``, and ``read_only`` unless
the option is dynamic. :func:`values` reads them back for
:func:`imgp_mapping.options.build`.

"""

from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

from imgp_mapping.options import Option
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

__all__ = ['declare', 'descriptor', 'ros_value', 'values']


def ros_value(opt: Option, value: Any) -> Any:
    """Return ``value`` as a ROS parameter holds it (a list for a sequence)."""
    return list(value) if opt.kind is tuple else value


def descriptor(opt: Option) -> ParameterDescriptor:
    """Return the descriptor of ``opt`` (description, range, choices, read-only)."""
    d = ParameterDescriptor(description=opt.meaning, read_only=not opt.dynamic)
    if opt.choices is not None:
        d.additional_constraints = 'one of ' + ', '.join(opt.choices)
    if opt.kind in (int, float) and (opt.low is not None or opt.high is not None):
        low = -math.inf if opt.low is None else opt.low
        high = math.inf if opt.high is None else opt.high
        if opt.kind is int:
            d.integer_range = [IntegerRange(from_value=_int(low), to_value=_int(high), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                         to_value=float(high), step=0.0)]
    return d


def _int(v: float) -> int:
    return int(v) if math.isfinite(v) else int(math.copysign(2**63 - 1, v))


def declare(node: Node, options: Iterable[Option]) -> None:
    """Declare a parameter per option on ``node``."""
    for opt in options:
        node.declare_parameter(opt.name, ros_value(opt, opt.default), descriptor(opt))


def values(node: Node, options: Iterable[Option], changes: Sequence[Parameter] = ()
           ) -> dict[str, Any]:
    """Return ``{name: value}`` of the declared options, with ``changes`` applied."""
    out = {opt.name: node.get_parameter(opt.name).value for opt in options}
    out.update({c.name: c.value for c in changes})
    return out
