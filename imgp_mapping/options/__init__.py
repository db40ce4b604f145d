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
Options declared once: type, default, range and meaning on a group dataclass's field.

Each user-facing option is declared with :func:`option` on a small *option group*
(:class:`OptionGroup`), one responsibility each, in the layer it belongs to: the grid and the
observations in :mod:`imgp_mapping.geometry.options`, log reading in
:mod:`imgp_mapping.files.logs.options`, the experts, the gate, the sampler and the convergence
of Alg. 1 in :mod:`imgp_mapping.models.options`, the online session's growth and pace and the
scan/pose pairing in :mod:`imgp_mapping.online.options`. The user-facing configs (the session,
``map-log``, the nodes) *compose* groups as fields declared with :func:`group`, and may declare
options of their own that nothing else has (``map-log``'s ``method``, the node's ``robots``).

A composed group is *flat* by default: its options keep their own names (``resolution``, not
``grid.resolution``), so the ROS parameters and the flags are flat and unique;
:func:`declarations` refuses a config where two groups declare the same name. A group can
rename an option for one config (``map-log``'s ``--iterations`` is
:class:`~imgp_mapping.models.options.ConvergenceOptions`'s ``max_iterations``).
:func:`declarations` yields an :class:`Option` per declared field with its name and its
attribute path (``('grid', 'resolution')``): the ROS parameters of the nodes
(:mod:`imgp_mapping.ros.parameters`), the command-line flags (:func:`add_arguments`) and
``docs/parameters.md`` (:func:`markdown`) are generated from them. :class:`Configurable` gives a
composed config ``of(**flat_names)`` and ``replace(**flat_names)``.

A flat parameter object that a model reads (``IMGPConfig``) declares its fields with
:func:`shared`, a link to the group's declaration, and :func:`carry` fills it from a composed
config.

Named profiles are YAML files in ``config/`` in the ROS params-file shape
(``<node>: ros__parameters: {name: value}``); :func:`load_profile` reads one and
:func:`build` turns values into a validated config. Unknown names are an error that lists
them, never dropped.

"No limit" is spelled ``inf`` (YAML ``.inf``) in every layer: a distance, a length or a bound
that is infinite is not applied. ROS parameters cannot be None, and ``inf`` is the value the
option means, not a sentinel.

"""

from imgp_mapping.options.declare import (build, carry, Configurable, declarations, group, groups,
                                          Option, option, option_values, OptionError,
                                          OptionGroup, PROFILES, shared, unlimited_as_none,
                                          validate)
from imgp_mapping.options.generate import (add_arguments, from_arguments, load_profile,
                                           markdown, params_file, profile_dir, profile_path)

__all__ = ['add_arguments', 'build', 'carry', 'Configurable', 'declarations', 'from_arguments',
           'group', 'groups', 'load_profile', 'markdown', 'Option', 'option', 'option_values',
           'OptionError', 'OptionGroup', 'PROFILES', 'params_file', 'profile_dir', 'profile_path',
           'shared', 'unlimited_as_none', 'validate']
